//! # Distributed memory: slabs of the grid over ranks
//!
//! The building blocks of running one scene on many processes (MPI ranks), each holding a slab
//! of the grid: the planes k0..k1 along z (the slowest index, so a slab and its ghost planes
//! are contiguous), plus `ghosts` planes copied from each neighbour.
//!
//! - [`Comm`]: what the numerics need of a communicator — rank and size, a sum over ranks, the
//!   exchange of boundary planes with the two neighbours, and an abort that ends every rank.
//!   [`Single`] is the one-process communicator (no neighbours, sums are the identity); with
//!   the `mpi` feature, `mpi::World` wraps an MPI communicator.
//! - [`Slabs`]: the balanced split of nz planes over `size` ranks (the first nz mod size ranks
//!   get one plane more).
//! - [`SlabField`]: one rank's slab of a cell-centred field with its ghost planes, and
//!   [`SlabField::fill_ghosts`].
//! - [`plane_sum`]: a global sum independent of the number of ranks, bit for bit: each rank
//!   sums its own planes one by one in a fixed order, the per-plane partial sums are placed in
//!   a vector of nz entries (zero elsewhere) and summed over ranks — every entry then has one
//!   non-zero contribution, so the reduction adds only exact zeros — and every rank adds the
//!   nz partial sums in plane order. The reductions of a Krylov solver built on it give the
//!   same iterates on 1, 2 or N ranks.
//! - [`ib`]: the immersed-boundary operators on a slab — markers owned by the slab that holds
//!   them, interpolation after a ghost fill (the one-process bits), spreading and the ghost
//!   planes added to their owners, migration of the markers that leave.
//! - [`poisson`]: the 7-point Poisson operator and conjugate gradients on slabs, plain or
//!   preconditioned by the [`multigrid`] V-cycle (smoothing and transfers on every rank, the
//!   coarse levels gathered onto every rank once slabs get thin), tested equal bit for bit on
//!   1 to 4 ranks.

pub mod ib;
pub mod multigrid;
pub mod poisson;
#[cfg(feature = "mpi")]
pub mod mpi;

use std::fmt;

/// Why a distributed operation could not go on.
#[derive(Debug, Clone, PartialEq)]
pub enum ParallelError {
    /// A slab decomposition that cannot be made.
    Decomposition(String),
    /// A buffer of the wrong length.
    Length { what: &'static str, got: usize, want: usize },
}

impl fmt::Display for ParallelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParallelError::Decomposition(s) => write!(f, "slab decomposition: {s}"),
            ParallelError::Length { what, got, want } => write!(f, "{what}: {got} values given, {want} expected"),
        }
    }
}

impl std::error::Error for ParallelError {}

/// What the distributed numerics need of a communicator (module doc).
pub trait Comm {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    /// Element-wise sum over all ranks, in place; every rank gets the result.
    fn sum(&self, x: &mut [f64]);
    /// Send `to_lower` to rank − 1 and `to_upper` to rank + 1, and receive from them into
    /// `from_lower` and `from_upper`. At the ends (rank 0 has no lower neighbour, the last rank
    /// no upper one) nothing is sent or received there. Buffers pair by length: what rank r
    /// sends up has the length rank r + 1 receives from below.
    fn exchange(&self, to_lower: &[f64], to_upper: &[f64], from_lower: &mut [f64], from_upper: &mut [f64]);
    /// Rank 0's `x` on every rank.
    fn broadcast(&self, x: &mut [f64]);
    /// Ends every rank of the job with `message` (a rank that errs must not leave the others
    /// waiting in a collective).
    fn abort(&self, message: &str) -> !;
    /// Messages and bytes this rank has sent so far (point to point and its share of the
    /// reductions, counted as one message of the vector's size each).
    fn traffic(&self) -> (u64, u64) {
        (0, 0)
    }
}

/// The one-process communicator: size 1, no neighbours.
#[derive(Debug, Clone, Copy, Default)]
pub struct Single;

impl Comm for Single {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn sum(&self, _x: &mut [f64]) {}
    fn exchange(&self, _: &[f64], _: &[f64], _: &mut [f64], _: &mut [f64]) {}
    fn broadcast(&self, _x: &mut [f64]) {}
    fn abort(&self, message: &str) -> ! {
        eprintln!("error: {message}");
        std::process::exit(1)
    }
}

/// The split of `nz` planes over `size` ranks (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slabs {
    pub nz: usize,
    pub size: usize,
}

impl Slabs {
    /// Every rank needs at least `min_planes` planes (the ghost depth of the widest stencil).
    pub fn new(nz: usize, size: usize, min_planes: usize) -> Result<Slabs, ParallelError> {
        if size == 0 {
            return Err(ParallelError::Decomposition("0 ranks; valid: at least 1".into()));
        }
        let min = min_planes.max(1);
        if nz < size * min {
            let valid = if nz >= min { format!("at most {} ranks for this grid", nz / min) } else { format!("a grid of at least {min} planes along z") };
            return Err(ParallelError::Decomposition(format!("{nz} planes along z cannot give each of {size} ranks {min} plane(s); valid: {valid}")));
        }
        Ok(Slabs { nz, size })
    }

    /// The planes k0..k1 that rank `r` owns.
    pub fn range(&self, r: usize) -> std::ops::Range<usize> {
        let (q, rem) = (self.nz / self.size, self.nz % self.size);
        let k0 = r * q + r.min(rem);
        k0..k0 + q + usize::from(r < rem)
    }
}

/// One rank's slab of a cell-centred field on an nx × ny × nz grid: owned planes k0..k1 and
/// `ghosts` planes on each side (zero beyond the grid's ends).
#[derive(Debug, Clone, PartialEq)]
pub struct SlabField {
    pub nx: usize,
    pub ny: usize,
    pub k0: usize,
    pub k1: usize,
    pub ghosts: usize,
    /// Planes k0 − ghosts .. k1 + ghosts, each nx·ny values, x fastest.
    pub data: Vec<f64>,
}

impl SlabField {
    pub fn zeros(nx: usize, ny: usize, planes: std::ops::Range<usize>, ghosts: usize) -> SlabField {
        let n = nx * ny * (planes.len() + 2 * ghosts);
        SlabField { nx, ny, k0: planes.start, k1: planes.end, ghosts, data: vec![0.0; n] }
    }

    pub fn plane_len(&self) -> usize {
        self.nx * self.ny
    }

    /// Local index of cell (i, j, k), k global, within the slab or its ghosts.
    #[inline(always)]
    pub fn at(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.nx * (j + self.ny * (k + self.ghosts - self.k0))
    }

    /// The owned planes as one slice.
    pub fn owned(&self) -> &[f64] {
        let p = self.plane_len();
        &self.data[self.ghosts * p..(self.ghosts + self.k1 - self.k0) * p]
    }

    pub fn owned_mut(&mut self) -> &mut [f64] {
        let p = self.plane_len();
        let (g, m) = (self.ghosts, self.k1 - self.k0);
        &mut self.data[g * p..(g + m) * p]
    }

    /// Copies the neighbours' boundary planes into the ghost planes (module doc). Ghosts
    /// beyond the grid's ends stay as they are (the caller's boundary condition: zero here).
    pub fn fill_ghosts(&mut self, comm: &dyn Comm, buf: &mut GhostBuffers) {
        let (p, g, m) = (self.plane_len(), self.ghosts, self.k1 - self.k0);
        if g == 0 {
            return;
        }
        let has_lower = comm.rank() > 0;
        let has_upper = comm.rank() + 1 < comm.size();
        buf.resize(if has_lower { g * p } else { 0 }, if has_upper { g * p } else { 0 });
        if has_lower {
            buf.to_lower.copy_from_slice(&self.data[g * p..2 * g * p]);
        }
        if has_upper {
            buf.to_upper.copy_from_slice(&self.data[m * p..(m + g) * p]);
        }
        comm.exchange(&buf.to_lower, &buf.to_upper, &mut buf.from_lower, &mut buf.from_upper);
        if has_lower {
            self.data[..g * p].copy_from_slice(&buf.from_lower);
        }
        if has_upper {
            self.data[(m + g) * p..(m + 2 * g) * p].copy_from_slice(&buf.from_upper);
        }
    }
}

/// Reused send and receive buffers of [`SlabField::fill_ghosts`].
#[derive(Debug, Clone, Default)]
pub struct GhostBuffers {
    to_lower: Vec<f64>,
    to_upper: Vec<f64>,
    from_lower: Vec<f64>,
    from_upper: Vec<f64>,
}

impl GhostBuffers {
    fn resize(&mut self, lower: usize, upper: usize) {
        self.to_lower.resize(lower, 0.0);
        self.from_lower.resize(lower, 0.0);
        self.to_upper.resize(upper, 0.0);
        self.from_upper.resize(upper, 0.0);
    }
}

/// Σ over the owned cells of `f(i)` (the local index of each owned cell), the same bit for
/// bit on any number of ranks (module doc). `partial` is scratch of nz values.
pub fn plane_sum(comm: &dyn Comm, field: &SlabField, nz: usize, partial: &mut Vec<f64>, f: impl Fn(usize) -> f64 + Sync) -> f64 {
    use rayon::prelude::*;
    partial.clear();
    partial.resize(nz, 0.0);
    let p = field.plane_len();
    // planes in parallel (this rank's threads), each plane summed in order
    partial[field.k0..field.k1].par_iter_mut().enumerate().for_each(|(kk, out)| {
        let base = field.at(0, 0, field.k0 + kk);
        let mut s = 0.0;
        for q in base..base + p {
            s += f(q);
        }
        *out = s;
    });
    comm.sum(partial);
    partial.iter().sum()
}

/// Every rank's `mine`, placed at `offset` in `out` (zero elsewhere) and summed over ranks:
/// where the ranks' pieces do not overlap every entry has one non-zero contribution, so every
/// rank gets the pieces exactly (a gather in place of MPI's, through the one reduction [`Comm`]
/// has).
pub fn gather_into(comm: &dyn Comm, mine: &[f64], offset: usize, out: &mut [f64]) {
    out.fill(0.0);
    out[offset..offset + mine.len()].copy_from_slice(mine);
    comm.sum(out);
}

/// Every rank's `row` (the same length on every rank), as rank-ordered rows of `out`
/// (`out[r·w..(r+1)·w]` is rank r's, w = row.len()), exactly ([`gather_into`]).
pub fn gather_rows(comm: &dyn Comm, row: &[f64], out: &mut Vec<f64>) {
    out.resize(comm.size() * row.len(), 0.0);
    gather_into(comm, row, comm.rank() * row.len(), out);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slabs_cover_the_planes_once_and_balance() {
        for (nz, size) in [(64, 1), (64, 2), (64, 3), (10, 4), (7, 7)] {
            let s = Slabs::new(nz, size, 1).unwrap();
            let mut next = 0;
            for r in 0..size {
                let rg = s.range(r);
                assert_eq!(rg.start, next);
                assert!(rg.len() == nz / size || rg.len() == nz / size + 1);
                next = rg.end;
            }
            assert_eq!(next, nz);
        }
        let e = Slabs::new(6, 4, 2).unwrap_err().to_string();
        assert!(e.contains("6 planes") && e.contains("at most 3 ranks"), "{e}");
        assert!(Slabs::new(6, 0, 1).unwrap_err().to_string().contains("0 ranks"));
        let e = Slabs::new(2, 1, 4).unwrap_err().to_string();
        assert!(e.contains("2 planes") && e.contains("at least 4 planes along z"), "{e}");
    }

    #[test]
    fn one_rank_sums_planes_in_order() {
        let mut f = SlabField::zeros(3, 2, 0..4, 1);
        for k in 0..4 {
            for q in 0..6 {
                let i = f.at(q % 3, q / 3, k);
                f.data[i] = (k * 6 + q) as f64 * 0.1;
            }
        }
        let mut part = Vec::new();
        let s = plane_sum(&Single, &f, 4, &mut part, |i| f.data[i]);
        let want: f64 = (0..4).map(|k| (0..6).fold(0.0, |a, q| a + (k * 6 + q) as f64 * 0.1)).sum();
        assert_eq!(s.to_bits(), want.to_bits());
    }
}

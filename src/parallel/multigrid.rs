//! A geometric multigrid V-cycle on z-slabs, the preconditioner of [`super::poisson::pcg`].
//!
//! Levels halve every axis while all of them stay even. On each level the cells are smoothed
//! by red–black Gauss–Seidel — red then black on the way down, black then red on the way up, so
//! the cycle is a symmetric preconditioner — with the ghost planes filled after each colour; a
//! coarse cell takes the mean of its eight children's residuals (restriction), a fine cell adds
//! its parent's correction (prolongation, piecewise constant: R = Pᵀ/8). Each level keeps the
//! 7-point operator of its spacing, zero outside the box.
//!
//! A coarse plane K belongs to the rank owning the fine plane 2K, so a rank's coarse planes are
//! ⌈k0/2⌉..⌈k1/2⌉ of its fine ones. Once a level would leave some rank fewer than two planes,
//! or has fewer than [`GATHER_BELOW`] cells, that level and all coarser ones are gathered onto
//! every rank (an exact sum of slabs placed in
//! zeros) and cycled redundantly there: every rank computes the same numbers, so nothing is
//! sent until the correction is cut back into slabs. The coarsest level gets a fixed number of
//! symmetric sweeps.
//!
//! Every operation is the same on any number of ranks: a colour's cells depend only on the other
//! colour, restriction and prolongation read only ghost planes filled from their owners, and
//! the gathered levels are the one-process levels. The V-cycle is therefore the same bit for
//! bit on 1 or N ranks.

use super::poisson::Box3;
use super::{Comm, GhostBuffers, ParallelError, SlabField, Single};
use std::ops::Range;

/// Smoothing sweeps (one sweep: both colours) before and after the coarse correction.
pub const SWEEPS: usize = 2;
/// Symmetric sweeps on the coarsest level.
pub const COARSEST_SWEEPS: usize = 16;
/// Levels with fewer cells than this are gathered onto every rank even where the slabs could
/// hold them: their sweeps would exchange many tiny messages for little work (measured on
/// 96 × 96 × 160 cells over 2 ranks: 137 messages an iteration when every level is split).
pub const GATHER_BELOW: usize = 16_384;

/// One level: its grid, this rank's planes, and its iterate, right-hand side and residual.
struct Level {
    grid: Box3,
    x: SlabField,
    b: SlabField,
    r: SlabField,
}

impl Level {
    fn new(grid: Box3, planes: Range<usize>) -> Level {
        let f = SlabField::zeros(grid.n[0], grid.n[1], planes, 1);
        Level { grid, x: f.clone(), b: f.clone(), r: f }
    }
}

/// The V-cycle's levels on this rank (module doc).
pub struct Multigrid {
    /// Distributed levels, finest first.
    slabs: Vec<Level>,
    /// Gathered levels (whole grid on every rank), the first one coarser than the last
    /// distributed level; empty when the coarsest level is distributed.
    gathered: Vec<Level>,
    /// This rank's slab of the first gathered level (its restriction and the parents of its
    /// planes); unused when nothing is gathered.
    part: Level,
    bufs: GhostBuffers,
}

/// The planes ⌈k0/2⌉..⌈k1/2⌉ a rank owns on the next coarser level.
fn coarser(r: &Range<usize>) -> Range<usize> {
    r.start.div_ceil(2)..r.end.div_ceil(2)
}

impl Multigrid {
    /// The levels for `grid` with this rank owning `planes` of it; the planes of every rank are
    /// `all` (the same on every rank, from `Slabs`).
    pub fn new(grid: Box3, all: &[Range<usize>], rank: usize) -> Result<Multigrid, ParallelError> {
        if all.iter().any(|r| r.is_empty()) || all.get(rank).is_none() {
            return Err(ParallelError::Decomposition(format!("multigrid: rank {rank} of {} slabs, each must hold a plane", all.len())));
        }
        let mut ranges: Vec<Range<usize>> = all.to_vec();
        let mut g = grid;
        let mut slabs = vec![Level::new(g, ranges[rank].clone())];
        let mut gathered = Vec::new();
        let mut distributed = true;
        while g.n.iter().all(|&n| n % 2 == 0 && n >= 4) {
            g = Box3 { n: g.n.map(|n| n / 2), h: 2.0 * g.h };
            ranges = ranges.iter().map(coarser).collect();
            if distributed && ranges.iter().all(|r| r.len() >= 2) && g.n.iter().product::<usize>() >= GATHER_BELOW {
                slabs.push(Level::new(g, ranges[rank].clone()));
            } else {
                distributed = false;
                gathered.push(Level::new(g, 0..g.n[2]));
            }
        }
        // the last distributed level's planes, one level coarser
        let last = slabs.last().map_or(0..0, |l| l.x.k0..l.x.k1);
        let part = match gathered.first() {
            Some(g) => Level::new(g.grid, coarser(&last)),
            None => Level::new(grid, 0..0),
        };
        Ok(Multigrid { slabs, gathered, part, bufs: GhostBuffers::default() })
    }

    /// (distributed levels, gathered levels, coarsest dims).
    pub fn shape(&self) -> (usize, usize, [usize; 3]) {
        let last = self.gathered.last().or(self.slabs.last()).map_or([0; 3], |l| l.grid.n);
        (self.slabs.len(), self.gathered.len(), last)
    }

    /// z = M⁻¹ r: one V-cycle from zero for the right-hand side `r` (this rank's slab of the
    /// finest level; ghosts ignored), into `z`'s owned planes.
    pub fn apply(&mut self, comm: &dyn Comm, r: &SlabField, z: &mut SlabField) {
        let fine = &mut self.slabs[0];
        fine.b.owned_mut().copy_from_slice(r.owned());
        vcycle(comm, &mut self.slabs, &mut self.gathered, &mut self.part, &mut self.bufs);
        z.owned_mut().copy_from_slice(self.slabs[0].x.owned());
    }
}

/// Raw pointer to a level's iterate for the threaded half sweep: a task writes only the cells
/// of one colour in its own plane and reads only cells of the other colour (in its plane and
/// the two next to it), so no value is read and written concurrently.
#[derive(Clone, Copy)]
struct Shared(*mut f64);
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

/// One red–black half sweep of colour `c` on the owned cells of `lv`: x = (h²b + Σ nbrs)/6,
/// the planes in parallel (this rank's threads). Within a colour every update reads only the
/// other colour, so the order of the planes does not change a bit.
fn half_sweep(lv: &mut Level, c: usize) {
    use rayon::prelude::*;
    let [nx, ny, nz] = lv.grid.n;
    let h2 = lv.grid.h * lv.grid.h;
    let p = lv.x.plane_len();
    let (k0, k1) = (lv.x.k0, lv.x.k1);
    let len = lv.x.data.len();
    let base0 = lv.x.at(0, 0, k0);
    let x = Shared(lv.x.data.as_mut_ptr());
    let b = &lv.b.data;
    (k0..k1).into_par_iter().for_each(|k| {
        let x = x;
        let base = base0 + (k - k0) * p;
        for j in 0..ny {
            let i0 = (c + j + k) % 2;
            for i in (i0..nx).step_by(2) {
                let q = base + i + nx * j;
                // SAFETY: every index read or written is within the slab's `len` values (the
                // ghost planes hold k0 − 1 and k1); this task writes only cell q of colour c in
                // plane k, and reads only cells of colour 1 − c, which no task writes now.
                let get = |o: usize| unsafe { *x.0.add(o) };
                debug_assert!(q + p < len || k + 1 >= nz);
                let mut s = h2 * b[q];
                if i > 0 {
                    s += get(q - 1);
                }
                if i + 1 < nx {
                    s += get(q + 1);
                }
                if j > 0 {
                    s += get(q - nx);
                }
                if j + 1 < ny {
                    s += get(q + nx);
                }
                if k > 0 {
                    s += get(q - p);
                }
                if k + 1 < nz {
                    s += get(q + p);
                }
                // SAFETY: as above; q < len.
                unsafe { *x.0.add(q) = s * (1.0 / 6.0) };
            }
        }
    });
}

fn sweep(comm: &dyn Comm, lv: &mut Level, bufs: &mut GhostBuffers, order: [usize; 2]) {
    for c in order {
        half_sweep(lv, c);
        lv.x.fill_ghosts(comm, bufs);
    }
}

/// r = b − S x on the owned cells (x's ghosts filled), then r's ghosts filled.
fn residual(comm: &dyn Comm, lv: &mut Level, bufs: &mut GhostBuffers) {
    super::poisson::apply(&lv.grid, &lv.x, &mut lv.r);
    for (r, b) in lv.r.owned_mut().iter_mut().zip(lv.b.owned()) {
        *r = b - *r;
    }
    lv.r.fill_ghosts(comm, bufs);
}

/// coarse.b = mean of the eight children of each owned coarse cell in fine.r (fine.r's ghosts
/// filled: a child plane 2K + 1 may be the next rank's).
fn restrict(fine: &Level, coarse: &mut Level) {
    let [nx, ny, _] = coarse.grid.n;
    for k in coarse.b.k0..coarse.b.k1 {
        for j in 0..ny {
            for i in 0..nx {
                let mut s = 0.0;
                for dk in 0..2 {
                    for dj in 0..2 {
                        let q = fine.r.at(2 * i, 2 * j + dj, 2 * k + dk);
                        s += fine.r.data[q] + fine.r.data[q + 1];
                    }
                }
                let c = coarse.b.at(i, j, k);
                coarse.b.data[c] = 0.125 * s;
            }
        }
    }
}

/// fine.x += the parent's value of coarse.x for every owned fine cell (coarse.x's ghosts
/// filled: the parent of plane k0 may be the previous rank's).
fn prolong(coarse: &Level, fine: &mut Level) {
    let [nx, ny, _] = fine.grid.n;
    for k in fine.x.k0..fine.x.k1 {
        for j in 0..ny {
            for i in 0..nx {
                let c = coarse.x.data[coarse.x.at(i / 2, j / 2, k / 2)];
                let q = fine.x.at(i, j, k);
                fine.x.data[q] += c;
            }
        }
    }
}

fn vcycle(comm: &dyn Comm, slabs: &mut [Level], gathered: &mut [Level], part: &mut Level, bufs: &mut GhostBuffers) {
    let (lv, rest) = slabs.split_first_mut().expect("a level");
    lv.x.data.fill(0.0);
    if rest.is_empty() && gathered.is_empty() {
        for _ in 0..COARSEST_SWEEPS {
            sweep(comm, lv, bufs, [0, 1]);
            sweep(comm, lv, bufs, [1, 0]);
        }
        return;
    }
    for _ in 0..SWEEPS {
        sweep(comm, lv, bufs, [0, 1]);
    }
    residual(comm, lv, bufs);
    if let Some(next) = rest.first_mut() {
        restrict(lv, next);
        vcycle(comm, rest, gathered, part, bufs);
        rest[0].x.fill_ghosts(comm, bufs);
        prolong(&rest[0], lv);
    } else {
        // gather: every rank places its coarse planes in zeros, the sum is the whole level
        restrict(lv, part);
        let p = part.b.plane_len();
        let next = &mut gathered[0];
        super::gather_into(comm, part.b.owned(), (1 + part.b.k0) * p, &mut next.b.data);
        // the gathered levels are cycled alike on every rank (`part` is not reached there:
        // nothing below them is gathered)
        vcycle(&Single, gathered, &mut [], part, bufs);
        // the parents of this rank's planes, ghost plane included
        let g = &gathered[0];
        for k in part.x.k0.saturating_sub(1)..(part.x.k1 + 1).min(g.grid.n[2]) {
            let (src, dst) = (g.x.at(0, 0, k), part.x.at(0, 0, k));
            part.x.data[dst..dst + p].copy_from_slice(&g.x.data[src..src + p]);
        }
        prolong(part, lv);
    }
    lv.x.fill_ghosts(comm, bufs);
    for _ in 0..SWEEPS {
        sweep(comm, lv, bufs, [1, 0]);
    }
}

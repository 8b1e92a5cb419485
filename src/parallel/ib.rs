//! Markers and face-centred fields on z-slabs: the immersed-boundary operators on one rank's
//! slab.
//!
//! - [`SlabGrid`]: the whole MAC grid, this rank's cells k0..k1 and its local grid — the cell
//!   planes lo..hi = max(k0 − g, 0)..min(k1 + g, nz), g = [`GHOSTS`] — on which the existing
//!   interpolation and spreading (`ib::interp`) run unchanged. Component a's array holds the
//!   local grid's Face(a) samples; z-faces are owned as cells are, the last rank also owning the
//!   top face nz.
//! - [`fill_ghosts`] copies the owners' values into the ghost planes (before interpolation);
//!   [`add_ghosts`] sends what was spread into ghost planes to their owners and adds it there
//!   (after spreading), then zeroes the ghosts.
//! - A marker belongs to the rank that owns the cell plane ⌊(Z − z₀)/h⌋ it lies in
//!   ([`SlabGrid::owner_of`]); its support (5 samples, 2.5 h either side, and the half-cell
//!   shift of the z-faces) then lies within g = 3 planes of the slab. [`migrate`] hands the
//!   markers that left the slab to the neighbour that now owns them.
//!
//! Weights are computed on the whole grid and shifted into the slab
//! (`Stencils::update_slab`), so a marker's interpolation is the one-process value bit for
//! bit; a spread sample near a slab face sums its own rank's markers and then the neighbour's
//! part, one reassociation of the one-process sum (round-off only). Every rank's slab must have
//! at least g + 1 planes, so that ghosts come from the next rank only.

use super::{Comm, GhostBuffers, ParallelError, Slabs};
use crate::grid::{Grid, Loc};
use std::ops::Range;

/// Ghost planes on each side of a slab: the 5-point kernel reaches 2 planes beyond a marker's
/// nearest sample, and the z-faces sit half a cell off the cell planes.
pub const GHOSTS: usize = 3;

/// This rank's slab of the grid (module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct SlabGrid {
    pub global: Grid,
    pub slabs: Slabs,
    pub rank: usize,
    /// The slab's local grid: cell planes `lo`.. of the global grid.
    pub local: Grid,
    pub lo: usize,
}

/// Global plane ranges of one component's local array: all of it, and the part owned.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Layout {
    lo: usize,
    hi: usize,
    o0: usize,
    o1: usize,
}

impl SlabGrid {
    pub fn new(global: Grid, size: usize, rank: usize) -> Result<SlabGrid, ParallelError> {
        let slabs = Slabs::new(global.n[2], size, GHOSTS + 1)?;
        let k = slabs.range(rank);
        let lo = k.start.saturating_sub(GHOSTS);
        let hi = (k.end + GHOSTS).min(global.n[2]);
        let o = global.origin;
        let local = Grid::new([global.n[0], global.n[1], hi - lo], global.h, [o[0], o[1], o[2] + lo as f64 * global.h]);
        Ok(SlabGrid { global, slabs, rank, local, lo })
    }

    fn layout(&self, r: usize, a: usize) -> Layout {
        let nz = self.global.n[2];
        let k = self.slabs.range(r);
        let lo = k.start.saturating_sub(GHOSTS);
        let hi = (k.end + GHOSTS).min(nz);
        if a == 2 {
            Layout { lo, hi: hi + 1, o0: k.start, o1: if r + 1 == self.slabs.size { nz + 1 } else { k.end } }
        } else {
            Layout { lo, hi, o0: k.start, o1: k.end }
        }
    }

    /// Values per z-plane of component `a`.
    pub fn plane_len(&self, a: usize) -> usize {
        let d = self.global.dims(Loc::Face(a));
        d[0] * d[1]
    }

    /// The global z-planes of component `a` this rank owns, and where they start in its local
    /// array.
    pub fn owned(&self, a: usize) -> (Range<usize>, usize) {
        let l = self.layout(self.rank, a);
        (l.o0..l.o1, l.o0 - l.lo)
    }

    /// The rank owning a marker at height `z` (cm); markers on or above the top of the box go to
    /// the last rank.
    pub fn owner_of(&self, z: f64) -> usize {
        let s = ((z - self.global.origin[2]) / self.global.h).floor();
        let k = if s.is_finite() && s > 0.0 { (s as usize).min(self.global.n[2] - 1) } else { 0 };
        let (q, rem) = (self.slabs.nz / self.slabs.size, self.slabs.nz % self.slabs.size);
        // ranks 0..rem have q + 1 planes
        if k < rem * (q + 1) {
            k / (q + 1)
        } else {
            rem + (k - rem * (q + 1)) / q
        }
    }
}

fn copy_planes(f: &[f64], me: &Layout, planes: Range<usize>, p: usize, out: &mut Vec<f64>) {
    out.clear();
    if !planes.is_empty() {
        out.extend_from_slice(&f[(planes.start - me.lo) * p..(planes.end - me.lo) * p]);
    }
}

/// The planes this rank exchanges with its neighbours for component `a`: (to send down, to
/// receive from below, to send up, to receive from above) for the ghost fill; the reverse
/// (ghost add) swaps send and receive.
fn neighbour_planes(sg: &SlabGrid, a: usize) -> [Range<usize>; 4] {
    let me = sg.layout(sg.rank, a);
    let (send_dn, recv_dn) = if sg.rank > 0 {
        let d = sg.layout(sg.rank - 1, a);
        (d.o1..d.hi, me.lo..me.o0)
    } else {
        (0..0, 0..0)
    };
    let (send_up, recv_up) = if sg.rank + 1 < sg.slabs.size {
        let u = sg.layout(sg.rank + 1, a);
        (u.lo..u.o0, me.o1..me.hi)
    } else {
        (0..0, 0..0)
    };
    [send_dn, recv_dn, send_up, recv_up]
}

fn check_len(sg: &SlabGrid, a: usize, f: &[f64]) -> Result<Layout, ParallelError> {
    let me = sg.layout(sg.rank, a);
    let want = (me.hi - me.lo) * sg.plane_len(a);
    if f.len() != want {
        return Err(ParallelError::Length { what: "slab array of a face component", got: f.len(), want });
    }
    Ok(me)
}

/// Sends `send` planes (down, up) of `f` and receives `recv` planes (down, up) into `buf`'s
/// receive buffers: the one exchange of [`fill_ghosts`] and [`add_ghosts`].
fn swap_planes(comm: &dyn Comm, f: &[f64], me: &Layout, p: usize, send: [Range<usize>; 2], recv: [&Range<usize>; 2], buf: &mut GhostBuffers) {
    let [send_dn, send_up] = send;
    copy_planes(f, me, send_dn, p, &mut buf.to_lower);
    copy_planes(f, me, send_up, p, &mut buf.to_upper);
    buf.from_lower.resize(recv[0].len() * p, 0.0);
    buf.from_upper.resize(recv[1].len() * p, 0.0);
    comm.exchange(&buf.to_lower, &buf.to_upper, &mut buf.from_lower, &mut buf.from_upper);
}

/// Copies the owners' values of component `a` into this rank's ghost planes (module doc).
/// `buf` is reused scratch.
pub fn fill_ghosts(comm: &dyn Comm, sg: &SlabGrid, a: usize, f: &mut [f64], buf: &mut GhostBuffers) -> Result<(), ParallelError> {
    let me = check_len(sg, a, f)?;
    let p = sg.plane_len(a);
    let [send_dn, recv_dn, send_up, recv_up] = neighbour_planes(sg, a);
    swap_planes(comm, f, &me, p, [send_dn, send_up], [&recv_dn, &recv_up], buf);
    for (planes, got) in [(recv_dn, &buf.from_lower), (recv_up, &buf.from_upper)] {
        if !planes.is_empty() {
            f[(planes.start - me.lo) * p..(planes.end - me.lo) * p].copy_from_slice(got);
        }
    }
    Ok(())
}

/// Sends what was spread into this rank's ghost planes of component `a` to their owners and
/// adds what the neighbours spread into this rank's planes; the ghosts are then zero. `buf` is
/// reused scratch.
pub fn add_ghosts(comm: &dyn Comm, sg: &SlabGrid, a: usize, f: &mut [f64], buf: &mut GhostBuffers) -> Result<(), ParallelError> {
    let me = check_len(sg, a, f)?;
    let p = sg.plane_len(a);
    // reversed: what was received in the fill is sent, and the other way round
    let [mine_dn, ghost_dn, mine_up, ghost_up] = neighbour_planes(sg, a);
    swap_planes(comm, f, &me, p, [ghost_dn, ghost_up], [&mine_dn, &mine_up], buf);
    for (planes, got) in [(mine_dn, &buf.from_lower), (mine_up, &buf.from_upper)] {
        if !planes.is_empty() {
            for (v, g) in f[(planes.start - me.lo) * p..(planes.end - me.lo) * p].iter_mut().zip(got.iter()) {
                *v += g;
            }
        }
    }
    for planes in [me.lo..me.o0, me.o1..me.hi] {
        f[(planes.start - me.lo) * p..(planes.end - me.lo) * p].fill(0.0);
    }
    Ok(())
}

/// The markers a rank owns: their global numbers, positions (cm) and forces (dyn), kept in
/// increasing number.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Markers {
    pub id: Vec<u64>,
    pub x: Vec<[f64; 3]>,
    pub force: Vec<[f64; 3]>,
}

const RECORD: usize = 7;

/// Hands every marker that has left this rank's slab to the neighbour that owns it now
/// (module doc). Returns how many this rank sent. A marker that moved past a neighbour's
/// whole slab in one step (more than GHOSTS + 1 planes) is an error on every rank, naming it.
pub fn migrate(comm: &dyn Comm, sg: &SlabGrid, m: &mut Markers) -> Result<usize, ParallelError> {
    let r = sg.rank;
    let mut far = [0.0; 2];
    let (mut dn, mut up) = (Vec::new(), Vec::new());
    let mut keep = Markers::default();
    for ((&id, &x), &f) in m.id.iter().zip(&m.x).zip(&m.force) {
        let o = sg.owner_of(x[2]);
        let rec = [f64::from_bits(id), x[0], x[1], x[2], f[0], f[1], f[2]];
        if o == r {
            keep.id.push(id);
            keep.x.push(x);
            keep.force.push(f);
        } else if o + 1 == r {
            dn.extend_from_slice(&rec);
        } else if o == r + 1 {
            up.extend_from_slice(&rec);
        } else if far[0] == 0.0 {
            far = [1.0, id as f64];
        }
    }
    // every rank learns whether any marker moved too far before anyone waits on an exchange
    let mut flag = Vec::new();
    super::gather_rows(comm, &far, &mut flag);
    if let Some(q) = (0..sg.slabs.size).find(|&q| flag[2 * q] != 0.0) {
        return Err(ParallelError::Decomposition(format!(
            "marker {} on rank {q} moved past a neighbouring slab in one step (more than {} planes); valid: at most one slab per step (a smaller Δt)",
            flag[2 * q + 1], GHOSTS + 1
        )));
    }
    let sent = (dn.len() + up.len()) / RECORD;
    let mut counts = [0.0; 2];
    let (c_dn, c_up) = counts.split_at_mut(1);
    comm.exchange(&[(dn.len() / RECORD) as f64], &[(up.len() / RECORD) as f64], &mut c_dn[..usize::from(r > 0)], &mut c_up[..usize::from(r + 1 < sg.slabs.size)]);
    let mut from_dn = vec![0.0; counts[0] as usize * RECORD];
    let mut from_up = vec![0.0; counts[1] as usize * RECORD];
    if r == 0 {
        from_dn.clear();
    }
    if r + 1 == sg.slabs.size {
        from_up.clear();
    }
    comm.exchange(&dn, &up, &mut from_dn, &mut from_up);
    for rec in from_dn.chunks_exact(RECORD).chain(from_up.chunks_exact(RECORD)) {
        keep.id.push(rec[0].to_bits());
        keep.x.push([rec[1], rec[2], rec[3]]);
        keep.force.push([rec[4], rec[5], rec[6]]);
    }
    let mut order: Vec<usize> = (0..keep.id.len()).collect();
    order.sort_by_key(|&i| keep.id[i]);
    *m = Markers { id: order.iter().map(|&i| keep.id[i]).collect(), x: order.iter().map(|&i| keep.x[i]).collect(), force: order.iter().map(|&i| keep.force[i]).collect() };
    Ok(sent)
}

/// What [`check`] measured against the one-process operators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Check {
    pub markers: usize,
    /// Markers whose interpolated velocity differs in any bit from the one-process value.
    pub interp_mismatches: usize,
    /// max |spread on slabs − spread in one process| / max |spread in one process|.
    pub spread_rel_diff: f64,
    /// |Σ_x f h³ − Σ_l F_l| / Σ_l |F_l| (force) and the same for the torque about the origin,
    /// over the slabs' spread field.
    pub force_rel_err: f64,
    pub torque_rel_err: f64,
    /// Markers handed to a neighbour after every marker moved (by up to 0.9 h along z).
    pub migrated: usize,
    /// Markers owned by no rank or by more than one, or by a rank that does not hold their
    /// plane, after the migration.
    pub misplaced: usize,
}

/// The slab operators against the one-process ones on the same markers (`cusp bench slabs`):
/// `m` markers at pseudo-random positions at least 3h inside the box, with pseudo-random
/// forces, interpolating an analytic velocity and spreading their forces; then every marker
/// moves along z and [`migrate`] runs. Every rank also computes the one-process result on the
/// whole grid (keep the grid small).
pub fn check(comm: &dyn Comm, n: [usize; 3], m: usize) -> Result<Check, ParallelError> {
    use crate::ib::interp::{interpolate, spread, Stencils};
    if n.iter().any(|&c| c < 8) {
        return Err(ParallelError::Decomposition(format!("the marker check needs at least 8 cells per axis (markers stay 3 cells inside the box); the grid is {}×{}×{}", n[0], n[1], n[2])));
    }
    let h = 1.0 / n[2] as f64;
    let global = Grid::new(n, h, [0.0, 0.0, 0.0]);
    let sg = SlabGrid::new(global, comm.size(), comm.rank())?;
    let ext = global.extent();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut rnd = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let x: Vec<[f64; 3]> = (0..m).map(|_| [0, 1, 2].map(|d| 3.0 * h + (ext[d] - 6.0 * h) * rnd())).collect();
    let force: Vec<[f64; 3]> = (0..m).map(|_| [0, 1, 2].map(|_| 2.0 * rnd() - 1.0)).collect();
    let u_at = |a: usize, p: [f64; 3]| (3.0 * p[0] + a as f64).sin() * (2.0 * p[1]).cos() + (5.0 * p[2] - a as f64).sin();
    let bad = |e: crate::ib::interp::BadMarker| ParallelError::Decomposition(format!("marker outside the grid: {e:?}"));
    // one process, the whole grid
    let mut st = Stencils::new();
    st.update(&global, &x).map_err(bad)?;
    let u_glob: Vec<Vec<f64>> = (0..3).map(|a| (0..global.len(Loc::Face(a))).map(|i| u_at(a, global.position_at(Loc::Face(a), i))).collect()).collect();
    let mut u_ref = vec![[0.0; 3]; m];
    interpolate(&st, [&u_glob[0], &u_glob[1], &u_glob[2]], &mut u_ref);
    let mut f_ref: Vec<Vec<f64>> = (0..3).map(|a| vec![0.0; global.len(Loc::Face(a))]).collect();
    {
        let [f0, f1, f2] = &mut f_ref[..] else { unreachable!() };
        spread(&st, &force, [&mut f0[..], &mut f1[..], &mut f2[..]]);
    }
    // the slabs: this rank's markers, its owned planes filled, the ghosts from the neighbours
    let mut mine = Markers::default();
    for l in 0..m {
        if sg.owner_of(x[l][2]) == sg.rank {
            mine.id.push(l as u64);
            mine.x.push(x[l]);
            mine.force.push(force[l]);
        }
    }
    let local = sg.local;
    let mut bufs = GhostBuffers::default();
    let mut u_loc: Vec<Vec<f64>> = (0..3).map(|a| vec![f64::NAN; local.len(Loc::Face(a))]).collect();
    for a in 0..3 {
        let (own, at) = sg.owned(a);
        let p = sg.plane_len(a);
        // the owned samples' values as one process has them (positions from the whole grid)
        for (q, v) in u_loc[a][at * p..(at + own.len()) * p].iter_mut().enumerate() {
            *v = u_glob[a][own.start * p + q];
        }
        fill_ghosts(comm, &sg, a, &mut u_loc[a], &mut bufs)?;
    }
    let mut st_loc = Stencils::new();
    st_loc.update_slab(&global, &local, sg.lo, &mine.x).map_err(bad)?;
    let mut u_mine = vec![[0.0; 3]; mine.id.len()];
    interpolate(&st_loc, [&u_loc[0], &u_loc[1], &u_loc[2]], &mut u_mine);
    let mut gathered = vec![0.0; 3 * m];
    for (&id, u) in mine.id.iter().zip(&u_mine) {
        gathered[3 * id as usize..3 * id as usize + 3].copy_from_slice(u);
    }
    comm.sum(&mut gathered);
    let interp_mismatches = (0..m).filter(|&l| (0..3).any(|a| gathered[3 * l + a].to_bits() != u_ref[l][a].to_bits())).count();
    let mut f_loc: Vec<Vec<f64>> = (0..3).map(|a| vec![0.0; local.len(Loc::Face(a))]).collect();
    {
        let [f0, f1, f2] = &mut f_loc[..] else { unreachable!() };
        spread(&st_loc, &mine.force, [&mut f0[..], &mut f1[..], &mut f2[..]]);
    }
    let (mut diff, mut scale) = (0.0f64, 0.0f64);
    let mut tot = [0.0; 6];
    for a in 0..3 {
        add_ghosts(comm, &sg, a, &mut f_loc[a], &mut bufs)?;
        let (own, at) = sg.owned(a);
        let p = sg.plane_len(a);
        let mut full = vec![0.0; global.len(Loc::Face(a))];
        super::gather_into(comm, &f_loc[a][at * p..(at + own.len()) * p], own.start * p, &mut full);
        for (i, (v, r)) in full.iter().zip(&f_ref[a]).enumerate() {
            diff = diff.max((v - r).abs());
            scale = scale.max(r.abs());
            let pos = global.position_at(Loc::Face(a), i);
            let h3 = h * h * h;
            tot[a] += v * h3;
            // torque about the origin: x × (v e_a), with b, c the next axes after a
            let (b, c) = ((a + 1) % 3, (a + 2) % 3);
            tot[3 + c] -= pos[b] * v * h3;
            tot[3 + b] += pos[c] * v * h3;
        }
    }
    let mut want = [0.0; 6];
    let mut norm = [0.0; 2];
    for (p, f) in x.iter().zip(&force) {
        for a in 0..3 {
            want[a] += f[a];
            norm[0] += f[a].abs();
        }
        let t = [p[1] * f[2] - p[2] * f[1], p[2] * f[0] - p[0] * f[2], p[0] * f[1] - p[1] * f[0]];
        for a in 0..3 {
            want[3 + a] += t[a];
            norm[1] += t[a].abs();
        }
    }
    let err = |r: Range<usize>, n: f64| r.map(|i| (tot[i] - want[i]).abs()).fold(0.0, f64::max) / n;
    // move every marker along z (less than a slab) and migrate
    for (id, p) in mine.id.iter().zip(mine.x.iter_mut()) {
        p[2] = (p[2] + 0.9 * h * (*id as f64 * 0.7).sin()).clamp(0.0, ext[2]);
    }
    let sent = migrate(comm, &sg, &mut mine)?;
    let mut owned = vec![0.0; m];
    let mut wrong = 0.0;
    for (&id, p) in mine.id.iter().zip(&mine.x) {
        owned[id as usize] += 1.0;
        if sg.owner_of(p[2]) != sg.rank {
            wrong += 1.0;
        }
    }
    comm.sum(&mut owned);
    let mut counts = Vec::new();
    super::gather_rows(comm, &[sent as f64, wrong], &mut counts);
    let misplaced = owned.iter().filter(|&&c| c != 1.0).count() + counts.iter().skip(1).step_by(2).sum::<f64>() as usize;
    Ok(Check {
        markers: m,
        interp_mismatches,
        spread_rel_diff: if scale > 0.0 { diff / scale } else { 0.0 },
        force_rel_err: err(0..3, norm[0]),
        torque_rel_err: err(3..6, norm[1]),
        migrated: counts.iter().step_by(2).sum::<f64>() as usize,
        misplaced,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owners_follow_the_slabs_and_layouts_tile_the_grid() {
        let g = Grid::new([4, 3, 23], 0.1, [0.0, 0.0, -1.0]);
        for size in [1, 2, 3, 5] {
            let sgs: Vec<SlabGrid> = (0..size).map(|r| SlabGrid::new(g, size, r).unwrap()).collect();
            for k in 0..23 {
                let z = -1.0 + (k as f64 + 0.5) * 0.1;
                let o = sgs[0].owner_of(z);
                assert!(sgs[0].slabs.range(o).contains(&k), "plane {k}: owner {o}");
            }
            for a in 0..3 {
                let mut next = 0;
                for sg in &sgs {
                    let (own, at) = sg.owned(a);
                    assert_eq!(own.start, next);
                    assert_eq!(at, own.start - sg.lo);
                    next = own.end;
                }
                assert_eq!(next, g.dims(Loc::Face(a))[2], "component {a}, {size} ranks");
            }
        }
        assert_eq!(SlabGrid::new(g, 1, 0).unwrap().owner_of(1e9), 0);
        assert!(SlabGrid::new(g, 6, 0).unwrap_err().to_string().contains("at most 5 ranks"));
    }

    /// On one rank the slab is the whole grid: the operators are the one-process ones bit for
    /// bit, force and torque are conserved to round-off (a sum of 125·3 terms per marker of
    /// size ≤ 1: 1e-13 of Σ|F| is ~500 ulps), and no marker moves to another rank.
    #[test]
    fn one_rank_checks_against_itself() {
        let c = check(&crate::parallel::Single, [12, 10, 16], 300).unwrap();
        println!("{c:?}");
        assert_eq!((c.interp_mismatches, c.spread_rel_diff, c.migrated, c.misplaced), (0, 0.0, 0, 0));
        assert!(c.force_rel_err < 1e-13 && c.torque_rel_err < 1e-13, "{c:?}");
    }
}

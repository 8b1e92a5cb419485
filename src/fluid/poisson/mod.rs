//! # Pressure Poisson solver: multigrid-preconditioned conjugate gradients
//!
//! Solves the cell-centred 7-point problem of the projection,
//!
//! ```text
//! S p = Σ_{interior nbrs} (p_c − p_nb) + Σ_{Dirichlet boundary faces} 2 d_f p_c = b
//! ```
//!
//! i.e. S = −h²Δ_h with, per boundary face sample, either a homogeneous Neumann condition
//! (walls, d = 0) or a Dirichlet condition imposed through the ghost value p_g = 2P − p_c
//! (pressure patches, d = 1; the inhomogeneous part 2P is in b). S is symmetric positive
//! definite when at least one face is Dirichlet, and positive semi-definite with the constants
//! as its null space otherwise (then b and every iterate are kept mean-free).
//!
//! Scheme: preconditioned CG (Hestenes–Stiefel) with one symmetric geometric-multigrid V-cycle
//! as the preconditioner (Tatebe 1993, "The multigrid preconditioned conjugate gradient
//! method"). Cell-centred coarsening by 2×2×2 agglomeration while every dimension stays even
//! and ≥ 2 (72×48×112 → 36×24×56 → 18×12×28 → 9×6×14); coarse operators are rediscretised with
//! H = 2h and, on the boundary, the Dirichlet fraction d of a coarse face = mean of its four
//! fine faces. Restriction: b_H = ½ Σ_children r_h (the average, rescaled to the coarse h²);
//! prolongation: piecewise constant. Smoother: red–black Gauss–Seidel, red-then-black before
//! and black-then-red after the coarse correction, so the V-cycle is a symmetric operator and a
//! valid CG preconditioner. Coarsest level: banded Cholesky (f64), factored once.
//!
//! Precision: the CG (iterate, residual, matvec, dots) runs in the storage precision T; the
//! whole V-cycle runs in f32 whatever T is (the preconditioner need not be exact; it halves
//! the memory traffic of the cycle, ≈ 70 % of an iteration's). Since f32 rounding makes the
//! preconditioner slightly input-dependent, β is the flexible (Polak–Ribière) choice, which
//! keeps the convergence of exact MG-PCG (Notay 2000, SIAM J. Sci. Comput. 22:1444). The
//! attainable residual is set by the f64 recurrences, not by the f32 cycle.
//! Smoother kernel: a unit-stride, branch-free loop over each interior row (see
//! [`Op::sweep`]), bitwise equal to the cell-by-cell red–black update.
//!
//! Parallelism: every pass runs over z-planes with rayon; reductions are summed over
//! fixed-size chunks in a fixed order, so results are bitwise identical for any thread count.
//! All work arrays are allocated once in [`Poisson::new`]; [`Poisson::solve`] allocates nothing.

use super::real::Real;
use super::FluidError;
use rayon::prelude::*;

mod coarse;
mod operator;
#[cfg(test)]
mod tests;
mod transfer;

use coarse::BandCholesky;
use operator::{Level, Op};
use transfer::Transfer;

/// Chunk length for deterministic parallel reductions.
const CHUNK: usize = 4096;

/// Red–black sweep pairs before and after the coarse correction.
const SWEEPS: usize = 2;

/// Σ aᵢ·bᵢ in f64 with four interleaved partial sums (lane i mod 4) combined as
/// (s₀ + s₁) + (s₂ + s₃), then the tail: a fixed order, so the result does not depend on the
/// thread count, and four independent add chains instead of one (a plain sequential sum, which
/// the compiler may not reorder, is bound by the latency of one add per element).
#[inline(always)]
fn dot_lanes<A: Real, B: Real>(a: &[A], b: &[B]) -> f64 {
    let n = a.len().min(b.len());
    let m = n - n % 4;
    let mut s = [0.0f64; 4];
    for (x, y) in a[..m].chunks_exact(4).zip(b[..m].chunks_exact(4)) {
        for l in 0..4 {
            s[l] += x[l].to_f64() * y[l].to_f64();
        }
    }
    let mut tail = 0.0f64;
    for (x, y) in a[m..n].iter().zip(&b[m..n]) {
        tail += x.to_f64() * y.to_f64();
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

/// Outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoissonStats {
    pub iterations: usize,
    /// ‖b − S p‖₂ / ‖b‖₂ at exit.
    pub relative_residual: f64,
    /// max |b − S p| at exit (stencil units, i.e. h²·ρ/Δt × divergence).
    pub max_residual: f64,
}

/// MG-preconditioned CG for the pressure, with all work arrays owned.
pub struct Poisson<T: Real> {
    /// The fine operator in the storage precision (matvec and residual of the CG).
    fine: Op<T>,
    /// The multigrid hierarchy of the preconditioner, always in f32 (see [`Poisson::solve`]).
    levels: Vec<Level<f32>>,
    coarse: BandCholesky,
    singular: bool,
    r: Vec<T>,
    z: Vec<T>,
    d: Vec<T>,
    q: Vec<T>,
    partial: Vec<f64>,
    partial2: Vec<f64>,
    plane_partial: Vec<f64>,
    /// Grid transfers between level l and l + 1.
    transfer: Vec<Transfer>,
    /// Red–black sweep pairs before and after the coarse correction on the finest level and
    /// on the coarser ones (default [`SWEEPS`] both).
    sweeps: usize,
    coarse_sweeps: usize,
    /// Always materialise z in the storage precision (the reference path of a test).
    pub(super) eager_z: bool,
}

impl<T: Real> Poisson<T> {
    /// `dirichlet[s]`: per side s (x−, x+, y−, y+, z−, z+), one flag per boundary face sample
    /// (true = pressure prescribed), ordered as `Grid::side_dims`. `n`: cells per axis.
    pub fn new(n: [usize; 3], dirichlet: &[Vec<bool>; 6]) -> Result<Self, FluidError> {
        if n.iter().any(|&m| m < 2) {
            return Err(FluidError::Poisson(format!(
                "grid {}×{}×{}: need at least 2 cells per axis",
                n[0], n[1], n[2]
            )));
        }
        let adj: [Vec<T>; 6] = std::array::from_fn(|s| {
            dirichlet[s]
                .iter()
                .map(|&d| if d { T::ONE } else { -T::ONE })
                .collect()
        });
        let singular = !dirichlet.iter().any(|s| s.iter().any(|&d| d));
        let len = n[0] * n[1] * n[2];
        let fine = Op::new(n, adj);
        let mut levels = vec![Level::new(Op::new(
            n,
            std::array::from_fn(|s| fine.adj[s].iter().map(|v| v.to_f64() as f32).collect()),
        ))];
        loop {
            let l = levels[levels.len() - 1].op.n;
            let even = l.iter().all(|&m| m % 2 == 0 && m >= 4);
            if !even || l[0] * l[1] * l[2] <= 64 {
                break;
            }
            let c = levels[levels.len() - 1].op.coarsen();
            let mut lev = Level::new(c);
            let cn = lev.op.n;
            lev.t1 = vec![0.0; cn[0] * 2 * cn[1] * 2 * cn[2]];
            lev.t2 = vec![0.0; cn[0] * cn[1] * 2 * cn[2]];
            levels.push(lev);
        }
        let last = &levels[levels.len() - 1].op;
        let bw = last.n[0] * last.n[1];
        if last.len() * (bw + 1) > 20_000_000 {
            return Err(FluidError::Poisson(format!(
                "grid {}×{}×{} coarsens only to {}×{}×{}, too large for the direct coarse solve; use cell counts with more factors of two (e.g. multiples of 8)",
                n[0], n[1], n[2], last.n[0], last.n[1], last.n[2]
            )));
        }
        let coarse = BandCholesky::new(last, singular)?;
        let transfer = levels[1..].iter().map(|l| Transfer::new(l.op.n)).collect();
        Ok(Poisson {
            fine,
            levels,
            coarse,
            singular,
            r: vec![T::ZERO; len],
            z: vec![T::ZERO; len],
            d: vec![T::ZERO; len],
            q: vec![T::ZERO; len],
            partial: vec![0.0; len.div_ceil(CHUNK)],
            partial2: vec![0.0; len.div_ceil(CHUNK)],
            plane_partial: vec![0.0; n[2]],
            transfer,
            sweeps: SWEEPS,
            coarse_sweeps: SWEEPS,
            eager_z: false,
        })
    }

    /// Number of multigrid levels and the coarsest dims.
    pub fn levels(&self) -> (usize, [usize; 3]) {
        (self.levels.len(), self.levels[self.levels.len() - 1].op.n)
    }

    pub fn is_singular(&self) -> bool {
        self.singular
    }

    /// y = S x on the fine grid.
    pub fn apply(&self, x: &[T], y: &mut [T]) {
        self.fine.apply(x, None, y);
    }

    /// The fine-level residual of the last solve (b − S p).
    pub fn residual(&self) -> &[T] {
        &self.r
    }

    /// Deterministic f64 dot product (fixed chunks, each summed by [`dot_lanes`], the chunks
    /// summed in order).
    fn dot<A: Real, B: Real>(partial: &mut [f64], a: &[A], b: &[B]) -> f64 {
        partial
            .par_iter_mut()
            .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
            .for_each(|(p, (a, b))| {
                *p = dot_lanes(a, b);
            });
        partial.iter().sum()
    }

    /// (a·b, a·c), deterministic as [`Self::dot`], chunk by chunk (the second dot reads the
    /// chunk of a from cache).
    fn dot2<A: Real, B: Real>(p1: &mut [f64], p2: &mut [f64], a: &[A], b: &[B], c: &[B]) -> (f64, f64) {
        p1.par_iter_mut()
            .zip(p2.par_iter_mut())
            .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK).zip(c.par_chunks(CHUNK))))
            .for_each(|((s1, s2), (a, (b, c)))| {
                *s1 = dot_lanes(a, b);
                *s2 = dot_lanes(a, c);
            });
        (p1.iter().sum(), p2.iter().sum())
    }

    fn mean_free(partial: &mut [f64], v: &mut [T]) {
        partial
            .par_iter_mut()
            .zip(v.par_chunks(CHUNK))
            .for_each(|(p, c)| *p = c.iter().map(|x| x.to_f64()).sum());
        let m = T::from_f64(partial.iter().sum::<f64>() / v.len() as f64);
        v.par_iter_mut().for_each(|x| *x -= m);
    }

    /// levels[0].x = M⁻¹ levels[0].b: one symmetric V-cycle from a zero initial guess.
    fn vcycle(&mut self) {
        let nl = self.levels.len();
        for l in 0..nl - 1 {
            let sweeps = if l == 0 { self.sweeps } else { self.coarse_sweeps };
            let lev = &mut self.levels[l];
            lev.op.sweep(&mut lev.x, &lev.b, 0, true);
            lev.op.sweep(&mut lev.x, &lev.b, 1, false);
            for _ in 1..sweeps {
                lev.op.sweep(&mut lev.x, &lev.b, 0, false);
                lev.op.sweep(&mut lev.x, &lev.b, 1, false);
            }
            lev.op.apply(&lev.x, Some(&lev.b), &mut lev.r);
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            self.transfer[l].restrict(&fine[l], &mut coarse[0]);
        }
        {
            let lev = &mut self.levels[nl - 1];
            self.coarse.solve(&lev.b, &mut lev.x);
        }
        for l in (0..nl - 1).rev() {
            let sweeps = if l == 0 { self.sweeps } else { self.coarse_sweeps };
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            self.transfer[l].prolong_add(&mut coarse[0], &mut fine[l]);
            let lev = &mut fine[l];
            for _ in 0..sweeps {
                lev.op.sweep(&mut lev.x, &lev.b, 1, false);
                lev.op.sweep(&mut lev.x, &lev.b, 0, false);
            }
        }
    }

    /// Set the number of sweep pairs per smoothing step on the finest level and on the coarser
    /// ones (benchmark of cycle cost × iterations).
    #[cfg(test)]
    pub(crate) fn set_sweeps(&mut self, fine: usize, coarse: usize) {
        self.sweeps = fine.max(1);
        self.coarse_sweeps = coarse.max(1);
    }

    /// On-CPU nanoseconds of the calling thread (Linux `/proc/thread-self/schedstat`, first
    /// field), or `None` where that is not available. Used by the benchmarks, which run on a
    /// shared, loaded machine where wall time mostly measures the other users.
    #[cfg(test)]
    pub(crate) fn thread_cpu_ns() -> Option<u64> {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        s.split_whitespace().next()?.parse().ok()
    }

    /// Side-by-side fine-level half sweep, strided scalar (before) vs vectorised (after):
    /// `reps` rounds, each timing one call of each, alternating; returns on-CPU seconds per
    /// call (scalar, vector) of the calling thread, and wall seconds (scalar, vector).
    #[cfg(test)]
    pub(crate) fn sweep_timings(&mut self, reps: usize) -> Option<[f64; 4]> {
        use std::time::Instant;
        let op = &self.fine;
        let b: Vec<T> = (0..op.len())
            .map(|i| T::from_f64(((i * 7919) % 1000) as f64 * 1e-3))
            .collect();
        let mut x = vec![T::ZERO; op.len()];
        let mut acc = [0.0f64; 4];
        for r in 0..reps {
            for which in 0..2 {
                let (c0, t0) = (Self::thread_cpu_ns()?, Instant::now());
                if which == 0 {
                    op.sweep_planes(&mut x, &b, r & 1);
                } else {
                    op.sweep(&mut x, &b, r & 1, false);
                }
                let wall = t0.elapsed().as_secs_f64();
                let cpu = (Self::thread_cpu_ns()? - c0) as f64 * 1e-9;
                acc[which] += cpu / reps as f64;
                acc[2 + which] += wall / reps as f64;
            }
        }
        Some(acc)
    }

    /// Seconds per call of each fine-level kernel, `reps` calls each (benchmark profile).
    #[cfg(test)]
    pub(crate) fn kernel_timings(&mut self, reps: usize) -> Vec<(&'static str, f64)> {
        use std::time::Instant;
        let mut out = Vec::new();
        let time = |f: &mut dyn FnMut()| {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() / reps as f64
        };
        self.r
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = T::from_f64(((i * 7919) % 1000) as f64 * 1e-3));
        self.d.copy_from_slice(&self.r);
        let (d, q) = (&self.d, &mut self.q);
        let op = &self.fine;
        out.push(("matvec S·d", time(&mut || op.apply(d, None, q))));
        let mut x = vec![T::ZERO; op.len()];
        out.push((
            "red–black half sweep (storage precision)",
            time(&mut || op.sweep(&mut x, d, 0, false)),
        ));
        out.push((
            "red–black half sweep, scalar (before)",
            time(&mut || op.sweep_planes(&mut x, d, 0)),
        ));
        let lev = &mut self.levels[0];
        for (o, i) in lev.b.iter_mut().zip(&self.r) {
            *o = i.to_f64() as f32;
        }
        out.push((
            "f32 red–black half sweep (preconditioner)",
            time(&mut || lev.op.sweep(&mut lev.x, &lev.b, 0, false)),
        ));
        out.push((
            "f32 first half sweep from x = 0 (preconditioner)",
            time(&mut || lev.op.sweep(&mut lev.x, &lev.b, 0, true)),
        ));
        out.push((
            "residual b − S x",
            time(&mut || lev.op.apply(&lev.x, Some(&lev.b), &mut lev.r)),
        ));
        if self.levels.len() > 1 {
            let (fine, coarse) = self.levels.split_at_mut(1);
            let tr = &self.transfer[0];
            out.push((
                "restriction",
                time(&mut || tr.restrict(&fine[0], &mut coarse[0])),
            ));
            out.push((
                "prolongation",
                time(&mut || tr.prolong_add(&mut coarse[0], &mut fine[0])),
            ));
        }
        out.push(("whole V-cycle", time(&mut || self.precondition())));
        out
    }

    /// With f32 storage, swap r ↔ levels[0].b and z ↔ levels[0].x (no copy); returns false
    /// (and does nothing) for any other storage type.
    fn swap_f32(&mut self) -> bool {
        use std::any::Any;
        let lev0 = &mut self.levels[0];
        match (
            (&mut self.r as &mut dyn Any).downcast_mut::<Vec<f32>>(),
            (&mut self.z as &mut dyn Any).downcast_mut::<Vec<f32>>(),
        ) {
            (Some(r), Some(z)) => {
                std::mem::swap(r, &mut lev0.b);
                std::mem::swap(z, &mut lev0.x);
                true
            }
            _ => false,
        }
    }

    /// z = M⁻¹ r: one f32 V-cycle. f32 storage swaps its buffers in and out of level 0;
    /// other storage is rounded to f32 on the way in and widened on the way out (benchmark).
    #[cfg(test)]
    fn precondition(&mut self) {
        if self.precondition_lazy(false) {
            self.widen_z();
        }
    }

    /// Whether z may stay in level 0's f32 iterate during a solve: f64 storage of a
    /// non-singular problem (a singular one makes z mean-free in the storage precision).
    fn lazy_z(&self) -> bool {
        T::NAME != "f32" && !self.singular && !self.eager_z
    }

    /// The V-cycle of [`Self::precondition`]. With `b_ready`, level 0's right-hand side already
    /// holds r rounded to f32 (written by the CG update). Returns true when z was left in
    /// level 0's f32 iterate ([`Self::lazy_z`]), to be widened where it is read (exactly, so
    /// that the CG sees the same bits as from a widened copy); false when z is in `self.z`.
    fn precondition_lazy(&mut self, b_ready: bool) -> bool {
        if self.swap_f32() {
            self.vcycle();
            self.swap_f32();
            if self.singular {
                Self::mean_free(&mut self.partial, &mut self.z);
            }
            return false;
        }
        if !b_ready {
            let lev0 = &mut self.levels[0];
            lev0.b
                .par_chunks_mut(CHUNK)
                .zip(self.r.par_chunks(CHUNK))
                .for_each(|(o, i)| o.iter_mut().zip(i).for_each(|(o, i)| *o = i.to_f64() as f32));
        }
        self.vcycle();
        if self.lazy_z() {
            return true;
        }
        self.widen_z();
        if self.singular {
            Self::mean_free(&mut self.partial, &mut self.z);
        }
        false
    }

    /// z = level 0's f32 iterate, widened to the storage precision.
    fn widen_z(&mut self) {
        let lev0 = &self.levels[0];
        self.z
            .par_chunks_mut(CHUNK)
            .zip(lev0.x.par_chunks(CHUNK))
            .for_each(|(o, i)| o.iter_mut().zip(i).for_each(|(o, &i)| *o = T::from_f64(i as f64)));
    }

    /// Solve S p = b to ‖b − S p‖₂ ≤ rtol·‖b‖₂ from the given `p` (warm start), at most
    /// `max_iter` CG iterations. When the problem is singular (no Dirichlet face), `b` is made
    /// mean-free first (it is, up to round-off, whenever the walls carry no net flux).
    pub fn solve(
        &mut self,
        p: &mut [T],
        b: &mut [T],
        rtol: f64,
        max_iter: usize,
    ) -> Result<PoissonStats, FluidError> {
        if self.singular {
            Self::mean_free(&mut self.partial, b);
        }
        let bnorm = Self::dot(&mut self.partial, b, b).sqrt();
        if !bnorm.is_finite() {
            return Err(FluidError::Poisson(format!(
                "right-hand side is not finite (‖b‖₂ = {bnorm})"
            )));
        }
        if bnorm == 0.0 {
            p.par_iter_mut().for_each(|v| *v = T::ZERO);
            self.r.par_iter_mut().for_each(|v| *v = T::ZERO);
            return Ok(PoissonStats::default());
        }
        let tol = rtol * bnorm;
        self.fine.apply(p, Some(b), &mut self.r);
        let mut res = Self::dot(&mut self.partial, &self.r, &self.r).sqrt();
        let mut it = 0;
        if res > tol {
            // With f64 storage z stays in level 0's f32 iterate (`lazy`): it is widened where
            // it is read, and the update below also writes r rounded to f32 into level 0's
            // right-hand side, so neither conversion pass is needed.
            let lazy = self.precondition_lazy(false);
            let mut rz = if lazy {
                let x32 = &self.levels[0].x;
                self.d.par_iter_mut().zip(x32.par_iter()).for_each(|(d, &z)| *d = T::from_f64(z as f64));
                Self::dot(&mut self.partial, &self.r, x32)
            } else {
                self.d.copy_from_slice(&self.z);
                Self::dot(&mut self.partial, &self.r, &self.z)
            };
            loop {
                it += 1;
                let dq = self.fine.apply_dot(
                    &self.d,
                    None,
                    &mut self.q,
                    Some(&mut self.plane_partial),
                );
                if !(dq > 0.0) || !rz.is_finite() {
                    return Err(FluidError::Poisson(format!(
                        "CG breakdown at iteration {it}: dᵀSd = {dq:e}, rᵀz = {rz:e} (non-finite input or an indefinite preconditioner)"
                    )));
                }
                let alpha = T::from_f64(rz / dq);
                // Fused: p += α d, r −= α q, and ‖r‖² per chunk (and, lazy, r in f32 for the
                // next V-cycle).
                let (d, q) = (&self.d, &self.q);
                let b32: &mut [f32] = if lazy { &mut self.levels[0].b } else { &mut [] };
                let update = |pc: &mut [T], rc: &mut [T], dc: &[T], qc: &[T], bc: &mut [f32]| {
                    for i in 0..pc.len() {
                        pc[i] += alpha * dc[i];
                        rc[i] -= alpha * qc[i];
                    }
                    for (b, r) in bc.iter_mut().zip(rc.iter()) {
                        *b = r.to_f64() as f32;
                    }
                    dot_lanes(rc, rc)
                };
                let parts = self.partial.par_iter_mut().zip(p.par_chunks_mut(CHUNK).zip(self.r.par_chunks_mut(CHUNK))).zip(d.par_chunks(CHUNK).zip(q.par_chunks(CHUNK)));
                if lazy {
                    parts.zip(b32.par_chunks_mut(CHUNK)).for_each(|(((acc, (pc, rc)), (dc, qc)), bc)| *acc = update(pc, rc, dc, qc, bc));
                } else {
                    parts.for_each(|((acc, (pc, rc)), (dc, qc))| *acc = update(pc, rc, dc, qc, &mut []));
                }
                res = self.partial.iter().sum::<f64>().sqrt();
                if res <= tol {
                    break;
                }
                if it >= max_iter {
                    return Err(FluidError::Poisson(format!(
                        "pressure solve did not converge: relative residual {:.3e} after {it} iterations (tolerance {rtol:e})",
                        res / bnorm
                    )));
                }
                self.precondition_lazy(lazy);
                // Flexible (Polak–Ribière) β = z⁺·(r⁺ − r)/(z·r) = −α z⁺·q/(z·r): equal to
                // the Fletcher–Reeves z⁺·r⁺/(z·r) for an exactly symmetric preconditioner, and
                // robust to the rounding of the f32 V-cycle (Notay 2000, "Flexible conjugate
                // gradients"). Both dots in one pass.
                let (rz_new, zq) = if lazy {
                    Self::dot2(&mut self.partial, &mut self.partial2, &self.levels[0].x, &self.r, &self.q)
                } else {
                    Self::dot2(&mut self.partial, &mut self.partial2, &self.z, &self.r, &self.q)
                };
                let beta = T::from_f64(-(rz / dq) * zq / rz);
                rz = rz_new;
                if lazy {
                    let x32 = &self.levels[0].x;
                    self.d.par_iter_mut().zip(x32.par_iter()).for_each(|(d, &zv)| *d = T::from_f64(zv as f64) + beta * *d);
                } else {
                    let z = &self.z;
                    self.d.par_iter_mut().zip(z.par_iter()).for_each(|(d, &zv)| *d = zv + beta * *d);
                }
            }
        }
        if self.singular {
            Self::mean_free(&mut self.partial, p);
        }
        let max_residual = super::field::max_abs(&self.r);
        Ok(PoissonStats {
            iterations: it,
            relative_residual: res / bnorm,
            max_residual,
        })
    }
}

//! The 7-point Poisson operator and conjugate gradients on z-slabs.
//!
//! S u = (6u − Σ₆ neighbours)/h² on the cells of an nx × ny × nz grid with u = 0 outside it
//! (homogeneous Dirichlet on every face), applied to one rank's slab after its ghost planes are
//! filled. [`cg`] solves S x = b by unpreconditioned conjugate gradients with [`plane_sum`]
//! reductions, so its iterates — and its iteration count — are the same bit for bit on any
//! number of ranks. Each rank's planes are processed in parallel by its threads (MPI × threads);
//! a plane is always summed in the same order, so threads do not change the bits either.

use super::{plane_sum, Comm, GhostBuffers, ParallelError, SlabField};
use rayon::prelude::*;

/// The grid of the problem: nx × ny × nz cells of spacing h.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Box3 {
    pub n: [usize; 3],
    pub h: f64,
}

/// out = S u on the owned planes (`u`'s ghosts filled; `out` has `u`'s layout).
pub fn apply(grid: &Box3, u: &SlabField, out: &mut SlabField) {
    let [nx, ny, nz] = grid.n;
    let inv_h2 = 1.0 / (grid.h * grid.h);
    let p = u.plane_len();
    let g = u.ghosts;
    let (k0, k1) = (u.k0, u.k1);
    let ud = &u.data;
    out.data[g * p..(g + k1 - k0) * p].par_chunks_mut(p).enumerate().for_each(|(kk, plane)| {
        let k = k0 + kk;
        let base = (kk + g) * p;
        for j in 0..ny {
            for i in 0..nx {
                let c = base + i + nx * j;
                let mut s = 6.0 * ud[c];
                if i > 0 {
                    s -= ud[c - 1];
                }
                if i + 1 < nx {
                    s -= ud[c + 1];
                }
                if j > 0 {
                    s -= ud[c - nx];
                }
                if j + 1 < ny {
                    s -= ud[c + nx];
                }
                if k > 0 {
                    s -= ud[c - p];
                }
                if k + 1 < nz {
                    s -= ud[c + p];
                }
                plane[i + nx * j] = s * inv_h2;
            }
        }
    });
}

/// What [`cg`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CgReport {
    pub iterations: usize,
    /// ‖b − S x‖₂/‖b‖₂ at the end (the recurrence's residual).
    pub relative_residual: f64,
}

/// Solves S x = b to ‖r‖₂ ≤ `tol`·‖b‖₂ (at most `max_iter` iterations), x starting from its
/// given value; `x` and `b` are this rank's slabs with one ghost plane. Unpreconditioned.
pub fn cg(comm: &dyn Comm, grid: &Box3, b: &SlabField, x: &mut SlabField, tol: f64, max_iter: usize) -> Result<CgReport, ParallelError> {
    pcg(comm, grid, b, x, tol, max_iter, None)
}

/// [`cg`] preconditioned by a multigrid V-cycle per iteration (`parallel::multigrid`) when
/// `mg` is given: the same bits on any number of ranks either way.
pub fn pcg(comm: &dyn Comm, grid: &Box3, b: &SlabField, x: &mut SlabField, tol: f64, max_iter: usize, mut mg: Option<&mut super::multigrid::Multigrid>) -> Result<CgReport, ParallelError> {
    if x.data.len() != b.data.len() || x.ghosts < 1 {
        return Err(ParallelError::Length { what: "CG iterate (same slab as b, ≥ 1 ghost plane)", got: x.data.len(), want: b.data.len() });
    }
    let nz = grid.n[2];
    let mut part = Vec::with_capacity(nz);
    let mut bufs = GhostBuffers::default();
    let mut ap = x.clone();
    x.fill_ghosts(comm, &mut bufs);
    apply(grid, x, &mut ap);
    let mut r = b.clone();
    for ((r, b), a) in r.owned_mut().iter_mut().zip(b.owned()).zip(ap.owned()) {
        *r = b - a;
    }
    let mut z = r.clone();
    let mut precondition = |r: &SlabField, z: &mut SlabField| {
        if let Some(m) = mg.as_deref_mut() {
            m.apply(comm, r, z);
        } else {
            z.owned_mut().copy_from_slice(r.owned());
        }
    };
    precondition(&r, &mut z);
    let mut pv = z.clone();
    let bb = plane_sum(comm, b, nz, &mut part, |i| b.data[i] * b.data[i]);
    let mut rr = plane_sum(comm, &r, nz, &mut part, |i| r.data[i] * r.data[i]);
    let mut rz = plane_sum(comm, &r, nz, &mut part, |i| r.data[i] * z.data[i]);
    let target = tol * tol * bb;
    let mut it = 0;
    while rr > target && it < max_iter {
        pv.fill_ghosts(comm, &mut bufs);
        apply(grid, &pv, &mut ap);
        let pap = plane_sum(comm, &pv, nz, &mut part, |i| pv.data[i] * ap.data[i]);
        let alpha = rz / pap;
        x.owned_mut().par_iter_mut().zip(pv.owned().par_iter()).with_min_len(4096).for_each(|(x, p)| *x += alpha * p);
        r.owned_mut().par_iter_mut().zip(ap.owned().par_iter()).with_min_len(4096).for_each(|(r, a)| *r -= alpha * a);
        rr = plane_sum(comm, &r, nz, &mut part, |i| r.data[i] * r.data[i]);
        precondition(&r, &mut z);
        let rz_new = plane_sum(comm, &r, nz, &mut part, |i| r.data[i] * z.data[i]);
        let beta = rz_new / rz;
        pv.owned_mut().par_iter_mut().zip(z.owned().par_iter()).with_min_len(4096).for_each(|(p, z)| *p = z + beta * *p);
        rz = rz_new;
        it += 1;
    }
    Ok(CgReport { iterations: it, relative_residual: if bb > 0.0 { (rr / bb).sqrt() } else { 0.0 } })
}

/// The slab of the manufactured problem: b = S u* for u* = sin(πx/Lx) sin(πy/Ly) sin(πz/Lz)
/// sampled at the cell centres (the discrete solution is then u* exactly), on this rank's
/// planes; returns (b, u*).
pub fn manufactured(grid: &Box3, planes: std::ops::Range<usize>) -> (SlabField, SlabField) {
    let [nx, ny, nz] = grid.n;
    let mut u = SlabField::zeros(nx, ny, planes.clone(), 1);
    let s = |i: usize, n: usize| (std::f64::consts::PI * (i as f64 + 0.5) / n as f64).sin();
    for k in planes {
        for j in 0..ny {
            for i in 0..nx {
                let c = u.at(i, j, k);
                u.data[c] = s(i, nx) * s(j, ny) * s(k, nz) + 0.25 * (i as f64 * 0.37 + j as f64 * 0.11 + k as f64 * 0.05).sin();
            }
        }
    }
    let mut b = u.clone();
    // b = S u with the whole u known locally: fill the ghost planes from the formula
    let g = |f: &mut SlabField, k: usize| {
        for j in 0..ny {
            for i in 0..nx {
                let c = f.at(i, j, k);
                f.data[c] = s(i, nx) * s(j, ny) * s(k, nz) + 0.25 * (i as f64 * 0.37 + j as f64 * 0.11 + k as f64 * 0.05).sin();
            }
        }
    };
    let mut ug = u.clone();
    let (k0, k1) = (ug.k0, ug.k1);
    if k0 > 0 {
        g(&mut ug, k0 - 1);
    }
    if k1 < nz {
        g(&mut ug, k1);
    }
    apply(grid, &ug, &mut b);
    (b, u)
}

#[cfg(test)]
mod tests {
    use super::super::Single;
    use super::*;

    /// S is symmetric positive definite: CG on one rank recovers the manufactured solution
    /// (b = S u* exactly as computed, so the error is the solver's: ≤ κ(S)·tol, κ ≈ 4n²/π²).
    #[test]
    fn cg_recovers_the_manufactured_solution_on_one_rank() {
        let grid = Box3 { n: [12, 10, 16], h: 0.1 };
        let (b, u) = manufactured(&grid, 0..16);
        let mut x = SlabField::zeros(12, 10, 0..16, 1);
        let rep = cg(&Single, &grid, &b, &mut x, 1e-12, 500).unwrap();
        let err = x.owned().iter().zip(u.owned()).fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
        println!("{rep:?}, max error {err:.2e}");
        assert!(rep.relative_residual <= 1e-12 && rep.iterations < 200, "{rep:?}");
        assert!(err < 1e-9, "max error {err:e}");
    }

    /// The V-cycle preconditioner keeps the iteration count nearly flat as the grid is refined
    /// (unpreconditioned CG grows like n), and reaches the same solution.
    #[test]
    fn multigrid_keeps_the_iterations_flat() {
        let mut its = Vec::new();
        for n in [8usize, 16, 32] {
            let grid = Box3 { n: [n, n, 2 * n], h: 1.0 / (2 * n) as f64 };
            let (b, u) = manufactured(&grid, 0..2 * n);
            let mut mg = super::super::multigrid::Multigrid::new(grid, &[0..2 * n], 0).unwrap();
            let mut x = SlabField::zeros(n, n, 0..2 * n, 1);
            let rep = pcg(&Single, &grid, &b, &mut x, 1e-10, 200, Some(&mut mg)).unwrap();
            let mut x0 = SlabField::zeros(n, n, 0..2 * n, 1);
            let plain = cg(&Single, &grid, &b, &mut x0, 1e-10, 2000).unwrap();
            let err = x.owned().iter().zip(u.owned()).fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
            println!("n = {n}: {} PCG iterations ({:?}), {} CG; max error {err:.2e}", rep.iterations, mg.shape(), plain.iterations);
            assert!(rep.relative_residual <= 1e-10 && err < 1e-8, "{rep:?} {err:e}");
            its.push((rep.iterations, plain.iterations));
        }
        // piecewise-constant prolongation: a slow growth (9, 11, 13 measured), far below CG's
        assert!(its[2].0 as f64 <= 1.6 * its[0].0 as f64, "PCG iterations grow: {its:?}");
        assert!(its[2].1 >= 3 * its[0].1, "plain CG should grow with n: {its:?}");
    }
}

//! # Momentum predictor: convection and viscosity on the MAC grid
//!
//! For component a at its faces, the explicit right-hand side
//!
//! ```text
//! N_a(u) = −Σ_b δ_b(u_b u_a) + ν Σ_b δ_b² u_a            (ν = μ/ρ, cm²/s)
//! ```
//!
//! - convection in conservative (divergence) form, second-order centred (Harlow & Welch 1965;
//!   Morinishi et al. 1998, J Comput Phys 143:90, scheme "Div.-S2"): the flux of u_a through
//!   the cell centres, ((u_a(f) + u_a(f+e_a))/2)², and through the edges,
//!   ((u_b + u_b)/2)((u_a + u_a)/2), differenced over h. For a discretely divergence-free u it
//!   conserves momentum and kinetic energy (no numerical dissipation), which is the right
//!   baseline at the tiny CFL numbers the explicit IB step imposes (CFL ≈ 0.03 at Δx = 0.1);
//! - optional upwind bias β ∈ [0, 1] (`FluidParams::upwind`): every convective flux U·φ̄ through
//!   a cell centre or edge gets −β|U|(φ_R − φ_L)/2, i.e. φ at the flux point is
//!   (1 − β)·centred + β·upwind. β = 0 is the centred scheme above (bitwise); β = 1 is
//!   first-order upwind (monotone, numerical viscosity |U|h/2); in between the added viscosity
//!   β|U|h/2 damps the grid-scale oscillations the centred scheme lets grow at cell Reynolds
//!   numbers |U|h/ν ≫ 2 (≈ 1,200 for a 240 cm/s jet at Δx = 0.2 cm). The paper's IBAMR runs use
//!   an upwind-biased PPM advection for the same reason; this is the cheap first-order relative;
//!   the spatial order drops to 1 in the convective term where β > 0 (Ferziger & Perić,
//!   Computational Methods for Fluid Dynamics, §4.4);
//! - viscosity: the 7-point Laplacian of each component.
//!
//! Boundary closure (all six sides: tangential velocity 0, see `boundary`):
//! - a tangential neighbour beyond a side is the ghost −u (u_t = 0 on the side, second order
//!   in the global error);
//! - the convective edge flux of a tangential component u_a through a side is 0 where the
//!   normal velocity there points in (walls: u_n = 0; inflow brings u_t = 0), and u_n·u_a of
//!   the face next to the side where it points out. With u_t = 0 imposed on an outflow patch,
//!   the tangential momentum the flow carries there leaves through a boundary layer of
//!   thickness ν/u_n (4·10⁻⁴ cm for blood at 100 cm/s), far below h, whose wall stress removes
//!   u_n·u_t per unit area. A zero edge flux would leave only the resolved viscous flux
//!   2νu_t/h, three orders smaller at Δx = 0.1 cm: tangential momentum would pile up in the
//!   last cell row and blow up at peak systole, which is what the 0.1 cm beats did before
//!   this closure (BENCHMARKS.md, scenes). The upwind flux is that boundary layer's drag, first
//!   order in the one row it touches;
//! - a wall face has u_n = 0 and is not advanced;
//! - a pressure-patch face advances u_n with ∂u_n/∂n = 0 (ghost = mirror), which also makes
//!   its convective term vanish identically (u_n ∂u_n/∂n = 0 and u_t = 0 along the side).
//!
//! Time discretisation (in `FluidSolver::step`): Adams–Bashforth 2 for N (variable-step
//! coefficients; forward Euler on the first step), the body force at the step's midpoint, then
//! one projection. Because every term is explicit, the projected scheme is exactly AB2 applied
//! to the semi-discrete system on divergence-free fields: no splitting error, second order in
//! time (measured in the tests).
//!
//! Implementation: the faces whose whole stencil is interior run row by row through one loop
//! without bounds checks or branches (the upwind term is a const parameter), compiled for AVX2
//! where the CPU has it (asked at run time; no FMA, so bitwise the baseline build); the faces
//! next to the sides take the general per-face path above.

use super::boundary::WALL;
use super::real::Real;
use crate::grid::{Grid, Loc};
use rayon::prelude::*;

/// Convective term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Convection {
    /// Second-order centred conservative form (default).
    #[default]
    Centred,
    /// No convection (Stokes flow), for verification.
    Off,
}

/// What the predictor needs besides the fields.
pub(crate) struct MomentumCoeffs<T> {
    pub nu: T,
    pub inv_h: T,
    pub inv_h2: T,
    pub dt: T,
    /// AB2 weights: u* = u + dt (c_new N^n − c_old N^{n−1}) + dt f/ρ.
    pub c_new: T,
    pub c_old: T,
    pub dt_over_rho: T,
    pub convection: Convection,
    /// Upwind bias β of the convective fluxes (module doc); 0 = centred.
    pub upwind: T,
    /// Penalty applied in the main loop: u* −= eta·u where `damp_all` or the face is outside.
    pub eta: T,
    pub damp_all: bool,
}

/// Predictor for component `a`: writes u*_a, and N_a^n into `nhist` (replacing N^{n−1}); its
/// interior rows compiled for AVX2 when `avx2` (which the CPU must have: pass
/// [`crate::cpu::avx2_available`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn predict<T: Real>(
    a: usize,
    grid: &Grid,
    u: &[Vec<T>; 3],
    force: &[T],
    faces: &[Vec<u16>; 6],
    outside: Option<&[u8]>,
    co: &MomentumCoeffs<T>,
    nhist: &mut [T],
    ustar: &mut [T],
    avx2: bool,
) {
    let n = grid.n;
    let d = grid.dims(Loc::Face(a));
    let st = [1, d[0], d[0] * d[1]];
    let others = [(a + 1) % 3, (a + 2) % 3];
    let db = others.map(|b| grid.dims(Loc::Face(b)));
    let stb = db.map(|e| [1, e[0], e[0] * e[1]]);
    let ua = &u[a][..];
    let half = T::from_f64(0.5);
    let two = T::from_f64(2.0);
    let pl = d[0] * d[1];
    let cn = [n[0] * n[1], n[0]];
    let conv_on = co.convection == Convection::Centred;
    // Fast-path range along each axis: samples whose whole stencil is interior (no ghost, no
    // side face): 1..=n−1 along the normal axis a, 1..=n−2 along the tangential axes.
    let fast = |b: usize| {
        if b == a {
            (1, n[b])
        } else {
            (1, n[b].saturating_sub(1))
        }
    };
    let (fx, fy, fz) = (fast(0), fast(1), fast(2));
    nhist
        .par_chunks_mut(pl)
        .zip(ustar.par_chunks_mut(pl))
        .enumerate()
        .for_each(|(k, (nh, us))| {
            for j in 0..d[1] {
                let row_fast = j >= fy.0 && j < fy.1 && k >= fz.0 && k < fz.1 && fx.1 > fx.0;
                if row_fast {
                    let (lo, hi) = fx;
                    let len = hi - lo;
                    let base = lo + d[0] * j + pl * k;
                    let li0 = lo + d[0] * j;
                    let c = &ua[base..base + len];
                    let am = &ua[base - st[a]..base - st[a] + len];
                    let ap = &ua[base + st[a]..base + st[a] + len];
                    let [b1, b2] = others;
                    let b1m = &ua[base - st[b1]..base - st[b1] + len];
                    let b1p = &ua[base + st[b1]..base + st[b1] + len];
                    let b2m = &ua[base - st[b2]..base - st[b2] + len];
                    let b2p = &ua[base + st[b2]..base + st[b2] + len];
                    let ubs = |oi: usize| {
                        let ub = &u[others[oi]][..];
                        let ib = Grid::index(db[oi], lo, j, k);
                        let sa = stb[oi][a];
                        let sb = stb[oi][others[oi]];
                        (
                            &ub[ib..ib + len],
                            &ub[ib - sa..ib - sa + len],
                            &ub[ib + sb..ib + sb + len],
                            &ub[ib + sb - sa..ib + sb - sa + len],
                        )
                    };
                    let (u10, u10m, u11, u11m) = ubs(0);
                    let (u20, u20m, u21, u21m) = ubs(1);
                    let rows = FastRow {
                        c,
                        am,
                        ap,
                        b1m,
                        b1p,
                        b2m,
                        b2p,
                        v1: [u10, u10m, u11, u11m],
                        v2: [u20, u20m, u21, u21m],
                        force: &force[base..base + len],
                    };
                    let nhr = &mut nh[li0..li0 + len];
                    let usr = &mut us[li0..li0 + len];
                    fast_row_with(&rows, co, conv_on, nhr, usr, avx2);
                    if let (Some(mask), false) = (outside, co.damp_all) {
                        // Exterior damping on this row: cells q − e_a and q, both rows of
                        // the mask contiguous along x (a select per face, no index
                        // arithmetic).
                        let cq = lo + cn[1] * j + cn[0] * k;
                        let shift = [1, cn[1], cn[0]][a];
                        let (m_lo, m_hi) = (&mask[cq - shift..cq - shift + len], &mask[cq..cq + len]);
                        damp_row_with(usr, c, m_lo, m_hi, co.eta, avx2);
                    }
                }
                for i in 0..d[0] {
                    if row_fast && i >= fx.0 && i < fx.1 {
                        continue;
                    }
                    let q = [i, j, k];
                    let idx = i + d[0] * j + pl * k;
                    let li = i + d[0] * j;
                    let uc = ua[idx];
                    let qa = q[a];
                    let boundary = qa == 0 || qa == n[a];
                    let nval;
                    if boundary {
                        let side = 2 * a + (qa == n[a]) as usize;
                        let t = match a {
                            0 => j + n[1] * k,
                            1 => i + n[0] * k,
                            _ => i + n[0] * j,
                        };
                        if faces[side][t] == WALL {
                            nh[li] = T::ZERO;
                            us[li] = T::ZERO;
                            continue;
                        }
                        // Pressure patch: mirror ghost along a, −u ghosts tangentially; no convection.
                        let inner = if qa == 0 {
                            ua[idx + st[a]]
                        } else {
                            ua[idx - st[a]]
                        };
                        let mut lap = two * (inner - uc);
                        for &b in &others {
                            let m = if q[b] > 0 { ua[idx - st[b]] } else { -uc };
                            let p = if q[b] + 1 < n[b] {
                                ua[idx + st[b]]
                            } else {
                                -uc
                            };
                            lap += m + p - two * uc;
                        }
                        nval = co.nu * lap * co.inv_h2;
                    } else {
                        // Interior face.
                        let um = ua[idx - st[a]];
                        let up = ua[idx + st[a]];
                        let mut lap = um + up - two * uc;
                        let mut conv = T::ZERO;
                        if co.convection == Convection::Centred {
                            let fp = half * (uc + up);
                            let fm = half * (um + uc);
                            conv = fp * fp - fm * fm - co.upwind * half * (fp.abs() * (up - uc) - fm.abs() * (uc - um));
                        }
                        for (oi, &b) in others.iter().enumerate() {
                            let has_m = q[b] > 0;
                            let has_p = q[b] + 1 < n[b];
                            let m = if has_m { ua[idx - st[b]] } else { -uc };
                            let p = if has_p { ua[idx + st[b]] } else { -uc };
                            lap += m + p - two * uc;
                            if co.convection == Convection::Centred {
                                let ubv = &u[b][..];
                                let ib = Grid::index(db[oi], i, j, k);
                                let sa = stb[oi][a];
                                let sb = stb[oi][b];
                                // On a side (no neighbour) the edge lies on the boundary, where
                                // v is the boundary's normal velocity: outflow carries the
                                // interior u_a out (upwind), inflow brings u_t = 0 (module doc).
                                let fup = {
                                    let v = half * (ubv[ib + sb] + ubv[ib + sb - sa]);
                                    if has_p {
                                        v * half * (uc + p) - co.upwind * half * v.abs() * (p - uc)
                                    } else {
                                        if v > T::ZERO { v * uc } else { T::ZERO }
                                    }
                                };
                                let flo = {
                                    let v = half * (ubv[ib] + ubv[ib - sa]);
                                    if has_m {
                                        v * half * (uc + m) - co.upwind * half * v.abs() * (uc - m)
                                    } else {
                                        if v < T::ZERO { v * uc } else { T::ZERO }
                                    }
                                };
                                conv += fup - flo;
                            }
                        }
                        nval = co.nu * lap * co.inv_h2 - conv * co.inv_h;
                    }
                    let mut v = uc
                        + co.dt * (co.c_new * nval - co.c_old * nh[li])
                        + co.dt_over_rho * force[idx];
                    let damp = co.damp_all
                        || match outside {
                            None => false,
                            Some(mask) => {
                                // Outside when both neighbouring cells (or the one, on a side) are outside.
                                let cell = |qq: [usize; 3]| {
                                    mask[qq[0] + cn[1] * qq[1] + cn[0] * qq[2]] != 0
                                };
                                let lo_out = if qa > 0 {
                                    let mut c = q;
                                    c[a] -= 1;
                                    cell(c)
                                } else {
                                    true
                                };
                                let hi_out = if qa < n[a] { cell(q) } else { true };
                                lo_out && hi_out
                            }
                        };
                    if damp {
                        v -= co.eta * uc;
                    }
                    nh[li] = nval;
                    us[li] = v;
                }
            }
        });
}

/// The neighbours of one interior row of u_a (the fast path of [`predict`], every slice as long
/// as the row): u_a at the row and one step down and up each axis (a, then the two others), and
/// for each other component b the four u_b samples whose pairs average to the advecting
/// velocity on the row's lower and upper b-edges: [at, at − e_a, at + e_b, at + e_b − e_a].
struct FastRow<'a, T> {
    c: &'a [T],
    am: &'a [T],
    ap: &'a [T],
    b1m: &'a [T],
    b1p: &'a [T],
    b2m: &'a [T],
    b2p: &'a [T],
    v1: [&'a [T]; 4],
    v2: [&'a [T]; 4],
    force: &'a [T],
}

/// One interior row, with the upwind branch hoisted out of the loop, and for AVX2 where `avx2`.
/// The vector build runs the same IEEE operations in the same order (no FMA): bitwise equal
/// (test `avx2_rows_are_bitwise_the_baseline_ones`).
#[inline(always)]
fn fast_row_with<T: Real>(r: &FastRow<T>, co: &MomentumCoeffs<T>, conv_on: bool, nh: &mut [T], us: &mut [T], avx2: bool) {
    let upwind = co.upwind != T::ZERO;
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is true only where the CPU has AVX2 (`avx2_available`).
        unsafe {
            if upwind {
                fast_row_avx2::<T, true>(r, co, conv_on, nh, us)
            } else {
                fast_row_avx2::<T, false>(r, co, conv_on, nh, us)
            }
        }
        return;
    }
    let _ = avx2;
    if upwind {
        fast_row::<T, true>(r, co, conv_on, nh, us)
    } else {
        fast_row::<T, false>(r, co, conv_on, nh, us)
    }
}

/// The exterior damping of one interior row: u* −= η u where both cells beside the face are
/// outside (`m_lo`, `m_hi` nonzero), a select per face; compiled for AVX2 where `avx2` (the
/// same operations: bitwise equal).
#[inline(always)]
fn damp_row_with<T: Real>(us: &mut [T], c: &[T], m_lo: &[u8], m_hi: &[u8], eta: T, avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is true only where the CPU has AVX2 (`avx2_available`).
        unsafe { damp_row_avx2(us, c, m_lo, m_hi, eta) };
        return;
    }
    let _ = avx2;
    damp_row(us, c, m_lo, m_hi, eta)
}

/// # Safety
/// The CPU must have AVX2 ([`crate::cpu::avx2_available`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn damp_row_avx2<T: Real>(us: &mut [T], c: &[T], m_lo: &[u8], m_hi: &[u8], eta: T) {
    damp_row(us, c, m_lo, m_hi, eta)
}

#[inline(always)]
fn damp_row<T: Real>(us: &mut [T], c: &[T], m_lo: &[u8], m_hi: &[u8], eta: T) {
    for (((v, &uc), &l), &h) in us.iter_mut().zip(c).zip(m_lo).zip(m_hi) {
        let damped = *v - eta * uc;
        *v = if l != 0 && h != 0 { damped } else { *v };
    }
}

/// # Safety
/// The CPU must have AVX2 ([`crate::cpu::avx2_available`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn fast_row_avx2<T: Real, const UPWIND: bool>(r: &FastRow<T>, co: &MomentumCoeffs<T>, conv_on: bool, nh: &mut [T], us: &mut [T]) {
    fast_row::<T, UPWIND>(r, co, conv_on, nh, us)
}

#[inline(always)]
fn fast_row<T: Real, const UPWIND: bool>(r: &FastRow<T>, co: &MomentumCoeffs<T>, conv_on: bool, nh: &mut [T], us: &mut [T]) {
    let len = nh.len().min(us.len());
    // Every slice cut to the row's length up front: no bounds checks in the loop.
    let (c, am, ap) = (&r.c[..len], &r.am[..len], &r.ap[..len]);
    let (b1m, b1p, b2m, b2p) = (&r.b1m[..len], &r.b1p[..len], &r.b2m[..len], &r.b2p[..len]);
    let [u10, u10m, u11, u11m] = r.v1.map(|v| &v[..len]);
    let [u20, u20m, u21, u21m] = r.v2.map(|v| &v[..len]);
    let (fr, nh, us) = (&r.force[..len], &mut nh[..len], &mut us[..len]);
    let six = T::from_f64(6.0);
    let cs = if conv_on { T::ONE } else { T::ZERO };
    let quarter = T::from_f64(0.25);
    let beta = co.upwind;
    for i in 0..len {
        let uc = c[i];
        let lap = am[i] + ap[i] + b1m[i] + b1p[i] + b2m[i] + b2p[i] - six * uc;
        let fp = uc + ap[i];
        let fm = am[i] + uc;
        // Four times each flux: (2U)(2φ̄) − β|2U|(φ_R − φ_L).
        let (v1p, v1m, v2p, v2m) = (u11[i] + u11m[i], u10[i] + u10m[i], u21[i] + u21m[i], u20[i] + u20m[i]);
        let mut conv = fp * fp - fm * fm + v1p * (uc + b1p[i]) - v1m * (uc + b1m[i]) + v2p * (uc + b2p[i]) - v2m * (uc + b2m[i]);
        if UPWIND {
            conv -= beta
                * (fp.abs() * (ap[i] - uc) - fm.abs() * (uc - am[i]) + v1p.abs() * (b1p[i] - uc) - v1m.abs() * (uc - b1m[i]) + v2p.abs() * (b2p[i] - uc)
                    - v2m.abs() * (uc - b2m[i]));
        }
        let nval = co.nu * lap * co.inv_h2 - cs * quarter * conv * co.inv_h;
        let mut v = uc + co.dt * (co.c_new * nval - co.c_old * nh[i]) + co.dt_over_rho * fr[i];
        if co.damp_all {
            v -= co.eta * uc;
        }
        nh[i] = nval;
        us[i] = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::avx2_available;

    /// The predictor with its interior rows compiled for AVX2 gives bitwise the baseline build,
    /// f64 and f32, centred and upwind-biased, with and without the damping, exterior mask,
    /// walls and a pressure patch (checked only where the CPU has AVX2; the assertion that it
    /// ran says so).
    #[test]
    fn avx2_rows_are_bitwise_the_baseline_ones() {
        fn check<T: Real>(n: [usize; 3], beta: f64, damp_all: bool, masked: bool) -> bool {
            if !avx2_available() {
                return false;
            }
            let g = Grid::new(n, 0.1, [0.0; 3]);
            let val = |i: usize, m: usize| T::from_f64(((i * m) % 1009) as f64 * 2e-3 - 1.0);
            let u: [Vec<T>; 3] = [0, 1, 2].map(|a| (0..g.dims(Loc::Face(a)).iter().product()).map(|i| val(i + 31 * a, 7919)).collect());
            // Walls everywhere but a patch (index 0) on every third face of each side.
            let faces: [Vec<u16>; 6] = std::array::from_fn(|s| {
                let m = g.side_dims(crate::grid::Side::ALL[s]);
                (0..m[0] * m[1]).map(|q| if (q + s) % 3 == 0 { 0 } else { WALL }).collect()
            });
            let mask: Vec<u8> = (0..g.cells()).map(|c| (c % 5 < 2) as u8).collect();
            let co = MomentumCoeffs {
                nu: T::from_f64(0.035),
                inv_h: T::from_f64(10.0),
                inv_h2: T::from_f64(100.0),
                dt: T::from_f64(1e-4),
                c_new: T::from_f64(1.5),
                c_old: T::from_f64(0.5),
                dt_over_rho: T::from_f64(1e-4 / 1.06),
                convection: Convection::Centred,
                upwind: T::from_f64(beta),
                eta: T::from_f64(0.25),
                damp_all,
            };
            for a in 0..3 {
                let len = g.dims(Loc::Face(a)).iter().product();
                let force: Vec<T> = (0..len).map(|i| val(i, 104_729)).collect();
                let hist: Vec<T> = (0..len).map(|i| val(i, 1_299_709)).collect();
                let (mut ha, mut hb) = (hist.clone(), hist);
                let (mut sa, mut sb) = (vec![T::ZERO; len], vec![T::ZERO; len]);
                let outside = masked.then_some(mask.as_slice());
                predict(a, &g, &u, &force, &faces, outside, &co, &mut ha, &mut sa, true);
                predict(a, &g, &u, &force, &faces, outside, &co, &mut hb, &mut sb, false);
                let same = |x: &[T], y: &[T]| x.iter().zip(y).all(|(p, q)| p.to_f64().to_bits() == q.to_f64().to_bits());
                assert!(same(&ha, &hb) && same(&sa, &sb), "{} component {a}, grid {n:?}, β {beta}, damp_all {damp_all}, mask {masked}", T::NAME);
                assert!(sa.iter().any(|v| *v != T::ZERO), "the predictor wrote u*");
            }
            true
        }
        let mut ran = false;
        for n in [[7usize, 5, 6], [19, 4, 3]] {
            for (beta, damp_all, masked) in [(0.0, false, false), (0.3, false, true), (0.1, true, false)] {
                ran |= check::<f64>(n, beta, damp_all, masked);
                ran |= check::<f32>(n, beta, damp_all, masked);
            }
        }
        assert_eq!(ran, avx2_available(), "the AVX2 builds ran wherever the CPU has AVX2");
    }
}

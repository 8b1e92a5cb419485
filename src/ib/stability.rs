//! # Time-step limit of the explicit IB method
//!
//! ## The estimate
//! Linearise the explicit IB step (see `ib::integrator`) about an equilibrium and drop
//! viscosity and the pressure projection. A force F on the markers changes the fluid velocity
//! by Δu = (Δt/ρ) S F, which moves the markers by J Δu: the markers see a mass matrix
//! M⁻¹ = J S / ρ. With K the tangent stiffness (−∂F/∂X), the marker displacement obeys
//! X″ = −M⁻¹ K X and the midpoint scheme
//!
//! ```text
//! X^{n+½} = X^n + (Δt/2) U^n,  U^{n+1} = U^n − Δt M⁻¹K X^{n+½},  X^{n+1} = X^n + Δt (U^n + U^{n+1})/2
//! ```
//!
//! has, per mode with a = Δt² ω² (ω² an eigenvalue of M⁻¹K), the amplification matrix
//! [[1 − a/2, 1 − a/4], [−a, 1 − a/2]] (in X, Δt·U): determinant 1, trace 2 − a, so it is
//! stable iff a ≤ 4, i.e.
//!
//! ```text
//! Δt ≤ 2 / ω_max.
//! ```
//!
//! ω²_max is bounded with block Gershgorin: |ω²| ≤ max_i Σ_l ‖(M⁻¹)_il‖ r_l, where r_l is the
//! per-point bound of `ForceModel::stiffness_bound` (tangents at the CURRENT strain: an
//! exponential link stiffens as it stretches) and (M⁻¹)_il = Φ(X_i, X_l)/(ρ h³) with Φ the
//! product of the three 1-D kernel autocorrelations. That sum is computed by the operators
//! themselves: Σ_l Φ(X_i, X_l) r_l / (ρ h³) = (J S r)_i / ρ — spread the stiffnesses as if they
//! were forces, interpolate back (per velocity component, taking the largest of the three).
//!
//! For an isolated marker Φ = C³ (C = Σδ² = 0.3925… for IB_5), which gives the closed form
//!
//! ```text
//! Δt ≤ 2 √(ρ h³ / (C³ k))        (isolated marker, stiffness k; C³ ≈ 0.0605)
//! ```
//!
//! i.e. the marker's effective mass is ρ h³ / C³ ≈ 16.5 ρ h³. Markers closer than h share
//! that fluid mass: a sheet of spacing Δs = h/2 bears ≈ 4× more stiffness per unit of fluid
//! mass, and the estimate sees that through (J S r). The projection (which only removes
//! energy: ‖P‖ ≤ 1) and viscosity (which damps) make the true limit larger, so the estimate is
//! conservative; a test measures how conservative with the fluid solver: ×1.22 for an isolated
//! target (the projection's 3/2 in mass), ×8.9 for a dense pressurised ring, because Gershgorin
//! pairs the stiffest mode (grid-scale alternation, which the kernel hides from the fluid)
//! with the most mobile one.
//!
//! [`stable_dt_power`] estimates ω²_max of (J S/ρ) K itself by power iteration (K v from the
//! analytic force differential): within ×1.73 of the measured limit for the dense ring, and
//! exact for an isolated marker (BENCHMARKS.md, immersed boundary).

use super::interp::{interpolate, spread, Stencils};
use crate::grid::Loc;
use crate::structure::ForceModel;
use crate::structure::StructureError;

/// An a-priori stable time step, and the marker that limits it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StableDt {
    /// Largest stable Δt (s) by the estimate; `f64::INFINITY` for a structure with no stiffness.
    pub dt: f64,
    /// The limiting marker (global index).
    pub point: usize,
    /// ω²_max bound (1/s²).
    pub omega2: f64,
}

impl std::fmt::Display for StableDt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "stable Δt ≤ {:.3e} s (limited by point {}, ω_max ≤ {:.3e} 1/s)", self.dt, self.point, self.omega2.sqrt())
    }
}

/// Closed form for an isolated marker of stiffness `k` (dyn/cm) in fluid of density `rho`
/// (g/cm³) on a grid of spacing `h` (cm): Δt ≤ 2 √(ρ h³ / (C³ k)).
pub fn isolated_marker_dt(rho: f64, h: f64, k: f64) -> f64 {
    let c = super::kernel::IB5_SUM_OF_SQUARES;
    2.0 * (rho * h * h * h / (c * c * c * k)).sqrt()
}

/// Caller-owned scratch for [`stable_dt`] and [`stable_dt_power`].
#[derive(Debug, Clone, Default)]
pub struct StabilityScratch {
    r: Vec<f64>,
    rf: Vec<[f64; 3]>,
    back: Vec<[f64; 3]>,
    grid: [Vec<f64>; 3],
    force: crate::structure::ForceScratch,
}

/// The estimate of the module header at positions `x`, with `stencils` computed at `x`.
pub fn stable_dt(model: &ForceModel, x: &[[f64; 3]], stencils: &Stencils, rho: f64, scratch: &mut StabilityScratch) -> Result<StableDt, StructureError> {
    let n = x.len();
    scratch.r.resize(n, 0.0);
    model.stiffness_bound(x, &mut scratch.r)?;
    let Some(grid) = stencils.grid().copied() else {
        return Ok(StableDt { dt: f64::INFINITY, point: 0, omega2: 0.0 });
    };
    scratch.rf.clear();
    scratch.rf.extend(scratch.r.iter().map(|&r| [r, r, r]));
    for a in 0..3 {
        let g = &mut scratch.grid[a];
        g.clear();
        g.resize(grid.len(Loc::Face(a)), 0.0);
    }
    let [g0, g1, g2] = &mut scratch.grid;
    spread(stencils, &scratch.rf, [g0.as_mut_slice(), g1.as_mut_slice(), g2.as_mut_slice()]);
    scratch.back.resize(n, [0.0; 3]);
    interpolate(stencils, [g0.as_slice(), g1.as_slice(), g2.as_slice()], &mut scratch.back);
    let (point, m) = scratch
        .back
        .iter()
        .enumerate()
        .map(|(i, v)| (i, v[0].max(v[1]).max(v[2])))
        .fold((0, 0.0f64), |best, c| if c.1 > best.1 { c } else { best });
    let omega2 = m / rho;
    let dt = if omega2 > 0.0 { 2.0 / omega2.sqrt() } else { f64::INFINITY };
    Ok(StableDt { dt, point, omega2 })
}

/// The sharper estimate: ω²_max of M⁻¹K = (J S / ρ) K itself by `iterations` steps of power
/// iteration (K v by [`ForceModel::force_differential`], then spread, interpolate, ÷ρ),
/// Δt = 2/ω_max. Only the projection and viscosity are left out, so the limit it gives is
/// still below the true one once converged; the Gershgorin bound of [`stable_dt`] can be far
/// more conservative for dense structures, whose stiffest (grid-scale alternating) modes are
/// the ones the kernel hardly lets the fluid see. Power iteration approaches ω²_max from
/// below, so few iterations err on the unsafe side: use ≥ 30 and a safety factor.
pub fn stable_dt_power(model: &ForceModel, x: &[[f64; 3]], stencils: &Stencils, rho: f64, iterations: usize, scratch: &mut StabilityScratch) -> Result<StableDt, StructureError> {
    stable_dt_power_warm(model, x, stencils, rho, iterations, &mut Vec::new(), scratch)
}

/// [`stable_dt_power`] started from `v` instead of the fixed start, leaving the last iterate
/// (the estimate of the stiffest mode, unit norm) in `v`. An empty `v`, or one of another
/// length, takes the fixed deterministic start, so `stable_dt_power` is this with an empty `v`.
/// The run's time-step policy (`scene::dt_policy`) keeps `v` from one re-estimate to the next:
/// between them the configuration moves little, the stiffest mode with it, and a few
/// iterations from the old mode converge where a cold start needs tens.
pub fn stable_dt_power_warm(model: &ForceModel, x: &[[f64; 3]], stencils: &Stencils, rho: f64, iterations: usize, v: &mut Vec<[f64; 3]>, scratch: &mut StabilityScratch) -> Result<StableDt, StructureError> {
    let n = x.len();
    let Some(grid) = stencils.grid().copied() else {
        return Ok(StableDt { dt: f64::INFINITY, point: 0, omega2: 0.0 });
    };
    if v.len() != n || v.iter().flatten().all(|a| *a == 0.0) {
        // Deterministic start with every component and a spread of wavelengths.
        v.clear();
        v.extend((0..n).map(|p| [0, 1, 2].map(|d| ((p * 3 + d) as f64 * 0.618_033_988_75).fract() - 0.5)));
    }
    scratch.rf.resize(n, [0.0; 3]);
    scratch.back.resize(n, [0.0; 3]);
    let mut omega2 = 0.0;
    for _ in 0..iterations.max(1) {
        let nv = v.iter().flatten().map(|a| a * a).sum::<f64>().sqrt();
        if nv == 0.0 {
            break;
        }
        model.force_differential(x, v, &mut scratch.force, &mut scratch.rf)?;
        for f in scratch.rf.iter_mut() {
            *f = [-f[0], -f[1], -f[2]]; // K v = −δF
        }
        for a in 0..3 {
            let g = &mut scratch.grid[a];
            g.clear();
            g.resize(grid.len(Loc::Face(a)), 0.0);
        }
        let [g0, g1, g2] = &mut scratch.grid;
        spread(stencils, &scratch.rf, [g0.as_mut_slice(), g1.as_mut_slice(), g2.as_mut_slice()]);
        interpolate(stencils, [g0.as_slice(), g1.as_slice(), g2.as_slice()], &mut scratch.back);
        let nb = scratch.back.iter().flatten().map(|a| a * a).sum::<f64>().sqrt();
        omega2 = nb / nv / rho;
        if nb == 0.0 {
            break;
        }
        for (vp, b) in v.iter_mut().zip(&scratch.back) {
            *vp = [b[0] / nb, b[1] / nb, b[2] / nb];
        }
    }
    let point = v
        .iter()
        .enumerate()
        .map(|(i, a)| (i, a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))
        .fold((0, -1.0), |b, c| if c.1 > b.1 { c } else { b })
        .0;
    let dt = if omega2 > 0.0 { 2.0 / omega2.sqrt() } else { f64::INFINITY };
    Ok(StableDt { dt, point, omega2 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::structure::{Structure, Target};

    /// For one isolated target the operator estimate equals the closed form to within the
    /// kernel's lattice-dependence of Σ w² (IB_5: Σδ² is exactly constant per axis, so the two
    /// agree to round-off, 1e-12).
    #[test]
    fn isolated_marker_matches_closed_form() {
        let grid = Grid::new([16, 16, 16], 0.1, [0.0; 3]);
        let x = vec![[0.8137, 0.7771, 0.8023]];
        let s = Structure { name: "one".into(), points: x.clone(), targets: vec![Target { point: 0, position: x[0], stiffness: 5.8e4 }], ..Default::default() };
        let m = ForceModel::new(&[s]).unwrap();
        let mut st = Stencils::new();
        st.update(&grid, &x).unwrap();
        let e = stable_dt(&m, &x, &st, 1.0, &mut StabilityScratch::default()).unwrap();
        let closed = isolated_marker_dt(1.0, 0.1, 5.8e4);
        assert!((e.dt - closed).abs() < 1e-12 * closed, "{} vs {closed}", e.dt);
        // For one target M⁻¹K = (C³k/(ρh³)) I: power iteration is exact after one step.
        let p = stable_dt_power(&m, &x, &st, 1.0, 3, &mut StabilityScratch::default()).unwrap();
        assert!((p.dt - closed).abs() < 1e-12 * closed, "{} vs {closed}", p.dt);
    }

    /// A dense sheet of markers (spacing h/2) has a smaller limit than an isolated marker of
    /// the same stiffness: by the ratio of fluid masses, ≈ √((Δs/h)² C²)... bounded here by
    /// the exact ratio of Gershgorin sums, at least 3× smaller (the sheet shares each marker's
    /// fluid among ≈ 25 neighbours weighted by Φ).
    #[test]
    fn dense_sheets_have_smaller_limits() {
        let h = 0.1;
        let grid = Grid::new([16, 16, 16], h, [0.0; 3]);
        let mut pts = Vec::new();
        for j in 0..20 {
            for i in 0..20 {
                pts.push([0.3 + 0.5 * h * i as f64, 0.3 + 0.5 * h * j as f64, 0.81]);
            }
        }
        let targets = (0..pts.len()).map(|p| Target { point: p as u32, position: pts[p], stiffness: 1.0e3 }).collect();
        let s = Structure { name: "sheet".into(), points: pts.clone(), targets, ..Default::default() };
        let m = ForceModel::new(&[s]).unwrap();
        let mut st = Stencils::new();
        st.update(&grid, &pts).unwrap();
        let e = stable_dt(&m, &pts, &st, 1.0, &mut StabilityScratch::default()).unwrap();
        let lone = isolated_marker_dt(1.0, h, 1.0e3);
        assert!(e.dt < lone / 3.0, "sheet {} vs isolated {lone}", e.dt);
        // Continuum sheet limit: ω² = k C / (ρ Δs² h) per marker (1-D kernel sum across the
        // sheet), so Δt = 2 √(ρ Δs² h / (k C)); the discrete sum agrees to a few per cent
        // away from the sheet's edges (the limiting marker is interior).
        let ds = 0.5 * h;
        let sheet = 2.0 * (ds * ds * h / (1.0e3 * crate::ib::kernel::IB5_SUM_OF_SQUARES)).sqrt();
        assert!((e.dt - sheet).abs() < 0.03 * sheet, "sheet {} vs continuum {sheet}", e.dt);
    }
}

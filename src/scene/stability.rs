//! # The automatic time step of a 3D scene: every explicit limit in one place
//!
//! The explicit IB step (`ib::integrator`) is limited by three independent conditions; `dt =
//! "auto"` takes a safety fraction of the smallest:
//!
//! ```text
//! Δt_IB   = 2 / ω_max,   ω²_max ≤ max_i (J S r)_i / ρ     structure stiffness (ib::stability,
//!                                                         block-Gershgorin bound on (J S/ρ)K)
//! Δt_CFL  = CFL_max · h / u_ref                           convection (fluid::FluidParams::cfl_max,
//!                                                         u_ref a reference jet speed)
//! Δt_visc = ρ h² / (12 μ)                                 explicit AB2 viscosity
//!                                                         (fluid::FluidSolver::dt_viscous)
//! Δt      = safety · min(Δt_IB, Δt_CFL, Δt_visc),  rounded down to whole nanoseconds
//! ```
//!
//! Δt_IB is computed at the configuration the system holds when [`auto_dt`] is called (the
//! initial one for a run). The Gershgorin bound is conservative (it ignores the projection and
//! viscosity and bounds the spectral radius by row sums); the power-iteration estimate
//! (`ib::stability::stable_dt_power`) is reported beside it so a user can see how much room
//! there is. The measured boundary against both is in BENCHMARKS.md, stability limits
//! (tests/stability_boundary.rs).
//!
//! Reference: Peskin, Acta Numerica 11 (2002) §8 for the explicit IB limit; the viscous and
//! CFL limits of the AB2 step are those of `crate::fluid`.

use crate::error::{Error, Result};
use crate::fluid::Real;
use crate::ib::{IbSystem, StableDt};

/// Power iterations for the reported (not the used) sharper estimate.
const REPORT_POWER_ITERATIONS: usize = 40;

/// Which limit set the automatic Δt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DtLimit {
    /// The structure stiffness (explicit IB).
    Ib,
    /// Convection at the reference speed.
    Cfl,
    /// Explicit viscosity.
    Viscous,
}

impl std::fmt::Display for DtLimit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DtLimit::Ib => "IB stiffness",
            DtLimit::Cfl => "CFL",
            DtLimit::Viscous => "viscous",
        })
    }
}

/// The automatic time step and every limit behind it (s), for the run summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutoDt {
    /// safety · min(limits), floored to whole nanoseconds.
    pub dt: f64,
    pub safety: f64,
    /// Reference speed of the CFL limit (cm/s).
    pub u_ref: f64,
    /// The IB limit used: the a-priori Gershgorin bound, or with [`auto_dt_with`]`(…, Some(n))`
    /// the power-iteration estimate.
    pub ib: StableDt,
    /// The power-iteration estimate of the same limit (None if it failed).
    pub ib_power: Option<StableDt>,
    pub cfl: f64,
    pub viscous: f64,
    pub limit: DtLimit,
}

impl AutoDt {
    /// The smallest of the three limits, before the safety factor.
    pub fn min_limit(&self) -> f64 {
        self.ib.dt.min(self.cfl).min(self.viscous)
    }
}

impl std::fmt::Display for AutoDt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Δt = {:.3e} s = {} × min(IB {:.3e} s, CFL {:.3e} s at {} cm/s, viscous {:.3e} s), set by the {} limit",
            self.dt, self.safety, self.ib.dt, self.cfl, self.u_ref, self.viscous, self.limit
        )?;
        if let Some(p) = self.ib_power {
            write!(f, "; power-iteration IB estimate {:.3e} s", p.dt)?;
        }
        Ok(())
    }
}

/// The automatic Δt of the module header for `ib` at its current configuration.
///
/// `safety` must lie in (0, 1]; `u_ref` (cm/s) must be finite and > 0. An estimate that comes
/// out zero, negative or not finite (e.g. no stiffness and no viscosity and an infinite CFL
/// limit) is an error that asks for an explicit Δt.
pub fn auto_dt<T: Real>(ib: &mut IbSystem<T>, safety: f64, u_ref: f64) -> Result<AutoDt> {
    auto_dt_with(ib, safety, u_ref, None)
}

/// [`auto_dt`], with `power = Some(n)`: the IB limit is the power-iteration estimate after n
/// iterations (sharper: the measured limit is 1.07–1.11× it, BENCHMARKS.md, stability limits) instead
/// of the Gershgorin bound. This is `dt_estimate = "power"` of a scene.
pub fn auto_dt_with<T: Real>(ib: &mut IbSystem<T>, safety: f64, u_ref: f64, power: Option<usize>) -> Result<AutoDt> {
    auto_dt_keeping_mode(ib, safety, u_ref, power, &mut Vec::new())
}

/// [`auto_dt_with`], leaving the power iteration's eigenvector in `mode` when `power` is set
/// (a run's time-step policy warm-starts its re-estimates from it, `scene::dt_policy`).
pub fn auto_dt_keeping_mode<T: Real>(ib: &mut IbSystem<T>, safety: f64, u_ref: f64, power: Option<usize>, mode: &mut Vec<[f64; 3]>) -> Result<AutoDt> {
    if !(safety.is_finite() && safety > 0.0 && safety <= 1.0) {
        return Err(Error::Usage(format!("time-step safety factor {safety} is not valid; give a fraction in (0, 1], e.g. 0.5")));
    }
    if !(u_ref.is_finite() && u_ref > 0.0) {
        return Err(Error::Usage(format!("reference speed {u_ref} cm/s is not valid; give a finite speed > 0 cm/s, e.g. 400")));
    }
    let (est, ib_power) = match power {
        None => (ib.stable_dt()?, ib.stable_dt_power(REPORT_POWER_ITERATIONS).ok()),
        Some(n) => {
            mode.clear();
            let p = ib.stable_dt_power_warm(n, mode)?;
            (p, Some(p))
        }
    };
    let fluid = ib.fluid();
    let h = fluid.grid().h;
    let cfl = fluid.params().cfl_max * h / u_ref;
    let viscous = fluid.dt_viscous();
    let (mut limit, mut m) = (DtLimit::Ib, est.dt);
    if cfl < m {
        (limit, m) = (DtLimit::Cfl, cfl);
    }
    if viscous < m {
        (limit, m) = (DtLimit::Viscous, viscous);
    }
    let dt = (safety * m * 1e9).floor() * 1e-9;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::Ib(crate::ib::IbError::TimeStep(format!(
            "automatic Δt = {dt} s from IB estimate {:.3e} s, CFL limit {cfl:.3e} s and viscous limit {viscous:.3e} s is not usable; give the time step explicitly",
            est.dt
        ))));
    }
    Ok(AutoDt { dt, safety, u_ref, ib: est, ib_power, cfl, viscous, limit })
}

/// Explicit-coupling limit of the 0D scene (module doc of `scene::zero_d`): the flow's
/// amplification factor per step is (1 − Δt·R_p/L)/(1 + Δt·R/L), so the loop is stable for
/// Δt < 2L/(R_p − R), with R, L the 0D valve's resistance and inertance and R_p the proximal
/// resistance fed back with one step of lag. R_p is the largest `*.r_p` parameter of `model`
/// (conservative with several RCR blocks); `None` when the model has none or R_p ≤ R (no
/// limit from this mechanism).
pub fn zero_d_coupling_limit(resistance: f64, inertance: f64, model: &lpn::Model) -> Option<f64> {
    let r_p = model.parameters().iter().filter(|p| p.name.ends_with(".r_p")).map(|p| p.value).fold(f64::NEG_INFINITY, f64::max);
    (r_p.is_finite() && r_p > resistance).then(|| 2.0 * inertance / (r_p - resistance))
}

/// Refuses a 0D scene whose Δt is at or above the explicit-coupling limit: past it the loop
/// does not blow up to NaN (the valve's Q ≥ 0 clip bounds the oscillation) but returns finite,
/// unphysical pressures (tests/extremes.rs measures 222 mmHg systolic from a 143 mmHg
/// ventricle at Δt = 20 ms), so the check must come before the run. Returns the limit.
pub fn check_zero_d_dt(scene: &super::zero_d::ZeroDScene, model: &lpn::Model) -> Result<Option<f64>> {
    let limit = zero_d_coupling_limit(scene.valve.resistance, scene.valve.inertance, model);
    if let Some(l) = limit {
        if scene.time.dt >= l {
            return Err(Error::Scene {
                file: scene.origin.clone(),
                message: format!(
                    "`time.dt` = {:.3e} s is at or above the explicit-coupling stability limit 2L/(R_p − R) = {l:.3e} s (L = {} g/cm⁴, R = {} dyn·s/cm⁵, R_p = {:.4} dyn·s/cm⁵); give time.dt below {:.3e} s (half of it keeps the flow monotone)",
                    scene.time.dt,
                    scene.valve.inertance,
                    scene.valve.resistance,
                    2.0 * scene.valve.inertance / l + scene.valve.resistance,
                    l
                ),
            });
        }
    }
    Ok(limit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fluid::{BoundaryBuilder, FluidParams, FluidSolver};
    use crate::grid::Grid;
    use crate::ib::stability::isolated_marker_dt;
    use crate::ib::IbParams;
    use crate::structure::{Structure, Target};

    fn one_target(k: f64, mu: f64) -> IbSystem<f64> {
        let grid = Grid::new([8, 8, 8], 0.1, [0.0; 3]);
        let params = FluidParams { mu, ..Default::default() };
        let fluid = FluidSolver::new(grid, params, BoundaryBuilder::walls(grid).build().unwrap()).unwrap();
        let x = [0.41, 0.38, 0.43];
        let s = Structure { name: "one".into(), points: vec![x], targets: vec![Target { point: 0, position: x, stiffness: k }], ..Default::default() };
        IbSystem::new(fluid, &[s], IbParams::default()).unwrap()
    }

    // Each limit is picked when it is the smallest, and Δt = safety · limit to the nanosecond
    // floor (so within 1e-9 s below). Closed forms: isolated target 2√(ρh³/(C³k)), CFL
    // 0.5·h/u_ref, viscous ρh²/(12μ).
    #[test]
    fn picks_the_smallest_limit() {
        let h = 0.1;
        // Stiff target: IB limit 2√(1e-3/(0.0605·1e8)) ≈ 2.6e-5 s ≪ CFL 1.25e-4 s, viscous 2.1e-2 s.
        let mut s = one_target(1e8, 0.04);
        let a = auto_dt(&mut s, 0.5, 400.0).unwrap();
        assert_eq!(a.limit, DtLimit::Ib, "{a}");
        let ib = isolated_marker_dt(1.0, h, 1e8);
        assert!((a.ib.dt - ib).abs() < 1e-12 * ib);
        assert!(a.dt <= 0.5 * ib && a.dt > 0.5 * ib - 1e-9, "{a}");
        // The power-iteration estimate in place of the bound (`dt_estimate = "power"`): for one
        // marker (J S) = C³/h³ per component (the kernel's sum of squares is position-independent),
        // so the two agree to round-off, and the used limit is the power one.
        let p = auto_dt_with(&mut s, 0.5, 400.0, Some(60)).unwrap();
        assert_eq!(p.limit, DtLimit::Ib, "{p}");
        assert_eq!(Some(p.ib), p.ib_power);
        assert!((p.ib.dt - ib).abs() < 1e-9 * ib, "power {} against {ib}", p.ib.dt);
        // Soft target: the CFL limit 0.5·0.1/400 = 1.25e-4 s.
        let a = auto_dt(&mut one_target(1.0, 0.04), 1.0, 400.0).unwrap();
        assert_eq!(a.limit, DtLimit::Cfl, "{a}");
        assert!((a.cfl - 1.25e-4).abs() < 1e-15);
        // Very viscous fluid: ρh²/(12μ) = 0.01/(12·100) ≈ 8.3e-6 s.
        let a = auto_dt(&mut one_target(1.0, 100.0), 1.0, 400.0).unwrap();
        assert_eq!(a.limit, DtLimit::Viscous, "{a}");
        assert!((a.viscous - 0.01 / 1200.0).abs() < 1e-18);
        assert!(a.to_string().contains("viscous"));
    }

    #[test]
    fn bad_safety_and_speed_are_named() {
        let mut s = one_target(1.0, 0.04);
        for bad in [0.0, -1.0, 1.5, f64::NAN] {
            let e = auto_dt(&mut s, bad, 400.0).unwrap_err().to_string();
            assert!(e.contains("safety") && e.contains("(0, 1]"), "{e}");
        }
        let e = auto_dt(&mut s, 0.5, 0.0).unwrap_err().to_string();
        assert!(e.contains("reference speed") && e.contains("> 0"), "{e}");
    }
}

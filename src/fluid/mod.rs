//! # Incompressible Navier–Stokes on the staggered (MAC) grid
//!
//! ```text
//! ρ(∂u/∂t + ∇·(u u)) = −∇p + μΔu + f,      ∇·u = 0        (CGS: g, cm, s, dyn)
//! ```
//!
//! on the box of [`crate::grid::Grid`], velocity on the faces, pressure at the cell centres
//! (the MAC cell is drawn in `grid`). Each side face sample is a no-slip wall or part of a
//! pressure patch (normal traction −P, tangential velocity 0; see [`boundary`]).
//!
//! ## One step, u^n → u^{n+1} ([`FluidSolver::step`])
//!
//! ```text
//! u* = u^n + Δt [ (1 + r/2) N(u^n) − (r/2) N(u^{n−1}) ] + Δt f/ρ + penalties(u^n)   r = Δt/Δt_prev
//! S p = −(ρh²/Δt) h·(D u*) + Σ_patch faces 2P                                (one Poisson solve)
//! u^{n+1} = u* − (Δt/ρ) G p
//! ```
//!
//! - N: centred conservative convection + viscosity ([`momentum`]), Adams–Bashforth 2
//!   (forward Euler on the first step). Viscosity is explicit: the explicit IB integrator
//!   already forces Δt (2·10⁻⁵ s at Δx = 0.1 cm) three orders of magnitude below the viscous
//!   limit ρh²/(12μ) ≈ 2·10⁻² s, so a Crank–Nicolson Stokes solve (IBAMR's choice, 65–70 % of
//!   its time) buys nothing here; one Poisson solve per step does.
//! - Projection with the full pressure (not an increment): every term of the predictor is
//!   explicit, so the projected scheme is AB2 on the divergence-free subspace, without the
//!   splitting error of Chorin's scheme, second order in time.
//! - G, D: the MAC gradient and divergence (−D is the adjoint of G); on a patch face
//!   G p = ±(p_c − P)/(h/2), the ghost-cell Dirichlet closure. D u^{n+1} = −(Δt/(ρh²))·r
//!   exactly, r the Poisson residual, so the divergence left is the solver's tolerance.
//! - Pressure solver: MG-preconditioned CG ([`poisson`]), warm-started from the last pressure.
//! - Penalties of the paper: [`penalty`].
//! - Stability: before the step Δt is checked against the viscous limit; after it every
//!   velocity value is checked for being finite and the CFL number Δt Σ_a max|u_a| / h against
//!   `cfl_max`; on failure [`FluidError::Unstable`] names the step, time, place and the
//!   largest stable Δt estimate.
//!
//! Space: second order (measured by a manufactured solution in the tests; the ghost-cell
//! closures are first order locally at the sides, second order globally).

mod error;
pub use error::FluidError;
pub mod boundary;
pub mod field;
pub mod momentum;
pub mod penalty;
pub mod poisson;
pub mod real;
pub mod vtk;

#[cfg(test)]
mod bench;
#[cfg(test)]
mod tests;

pub use boundary::{Boundary, BoundaryBuilder, Patch, PatchRole};
pub use field::{divergence, CellField, FaceField};
pub use momentum::Convection;
pub use penalty::Penalties;
pub use poisson::{Poisson, PoissonStats};
pub use real::{f64_view, Real};

use crate::cpu::avx2_available;
use crate::grid::{Grid, Loc, Side};
use lpn::PortKind;
use momentum::MomentumCoeffs;
use penalty::{LayerFace, LayerRule};
use rayon::prelude::*;
use std::time::Instant;

/// Physical and numerical parameters (CGS).
#[derive(Debug, Clone, PartialEq)]
pub struct FluidParams {
    /// Density ρ (g/cm³).
    pub rho: f64,
    /// Dynamic viscosity μ (P = g/(cm·s)).
    pub mu: f64,
    pub convection: Convection,
    /// Upwind bias β ∈ [0, 1] of the convective fluxes (`momentum` module doc): 0 centred
    /// (default), 1 first-order upwind.
    pub upwind: f64,
    /// Largest allowed CFL number Δt Σ_a max|u_a| / h before the step is declared unstable.
    pub cfl_max: f64,
    /// Relative residual ‖b − Sp‖₂/‖b‖₂ of the pressure solve (floored at 100 ε of the
    /// storage type: 1.2·10⁻⁵ for f32). Default 10⁻⁷: at the paper box with zero-pressure faces
    /// this leaves a relative volume change max|∇·u|·Δt of order 10⁻¹⁰ per step (10⁻¹¹ at 10⁻⁹,
    /// 6·10⁻⁸ at 1.2·10⁻⁵; BENCHMARKS.md, fluid solver). With pressurised ports ‖b‖ holds their
    /// 2P terms, so max|∇·u|·Δt = max|r|Δt²/(ρh²) scales with the port pressure: 1.2·10⁻¹¹ per
    /// step in the valve-in-tube scene's first 12 steps (1.1–1.6·10⁻⁴ × rtol from 10⁻¹⁰ to
    /// 10⁻⁵; test `pressure_rtol_sets_the_solve_and_the_summary_counts_its_iterations`), and
    /// ≈ 1.7·10⁻⁹ in the aorta scene at 0.2 cm with its ports at 50–120 mmHg (BENCHMARKS.md,
    /// ladder), against the IB method's own volume error of
    /// ≈ 4·10⁻⁶ per step (`laplace_sweep`).
    pub poisson_rtol: f64,
    pub poisson_max_iter: usize,
    /// Start each pressure solve from the linear extrapolation pⁿ + (Δt/Δt_prev)(pⁿ − pⁿ⁻¹)
    /// instead of pⁿ (default on). Only the initial guess changes: the solve still stops at
    /// `poisson_rtol`, so the answer moves by the tolerance, not by the extrapolation.
    pub pressure_extrapolation: bool,
}

impl Default for FluidParams {
    fn default() -> Self {
        FluidParams {
            rho: 1.0,
            mu: 0.04,
            convection: Convection::Centred,
            upwind: 0.0,
            cfl_max: 0.5,
            poisson_rtol: 1e-7,
            poisson_max_iter: 200,
            pressure_extrapolation: true,
        }
    }
}



/// A copy of a [`FluidSolver`]'s time-dependent state ([`FluidSolver::save_state`]).
#[derive(Debug, Clone)]
pub struct FluidState<T: Real> {
    grid: Grid,
    u: FaceField<T>,
    nhist: FaceField<T>,
    p: CellField<T>,
    p_prev: Option<Vec<T>>,
    patch_pressures: Vec<f64>,
    t_ns: i64,
    steps: u64,
    dt_prev: f64,
}

/// Wall-clock seconds spent in each phase of a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PhaseTimes {
    pub momentum: f64,
    pub penalties: f64,
    pub rhs: f64,
    pub poisson: f64,
    pub projection: f64,
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Step number after the step (1 for the first).
    pub step: u64,
    /// Time after the step (s).
    pub t: f64,
    pub dt: f64,
    /// Δt Σ_a max|u_a| / h of u^{n+1}.
    pub cfl: f64,
    /// max over faces of |u_a| (cm/s).
    pub max_velocity: f64,
    pub poisson: PoissonStats,
    /// max |D u^{n+1}| (1/s), from the Poisson residual.
    pub max_divergence: f64,
    pub times: PhaseTimes,
}

impl std::fmt::Display for StepReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "step {} t = {:.6} s: CFL {:.3}, max|u| {:.3} cm/s, {} CG its (res {:.1e}), max|div u| {:.2e} 1/s",
            self.step, self.t, self.cfl, self.max_velocity, self.poisson.iterations, self.poisson.relative_residual, self.max_divergence
        )
    }
}

/// The incompressible flow solver: owns the fields, the boundary, all scratch memory.
pub struct FluidSolver<T: Real = f64> {
    grid: Grid,
    params: FluidParams,
    boundary: Boundary,
    penalties: Penalties,
    layers: [Vec<LayerFace<T>>; 3],
    /// 1 = outside the vessel (damped), per cell; None = no mask.
    outside: Option<Vec<u8>>,
    u: FaceField<T>,
    ustar: FaceField<T>,
    nhist: FaceField<T>,
    p: CellField<T>,
    /// pⁿ⁻¹ for the extrapolated initial guess (None before the first solve, or when off).
    p_prev: Option<Vec<T>>,
    rhs: Vec<T>,
    poisson: Poisson<T>,
    patch_flux: Vec<f64>,
    t_ns: i64,
    steps: u64,
    dt_prev: f64,
    /// An error from a setter without a Result, reported by the next step.
    pending_error: Option<FluidError>,
}

impl<T: Real> FluidSolver<T> {
    pub fn new(grid: Grid, params: FluidParams, boundary: Boundary) -> Result<Self, FluidError> {
        let chk = |name: &'static str, v: f64, ok: bool, valid: &'static str| {
            if ok && v.is_finite() {
                Ok(())
            } else {
                Err(FluidError::BadParameter {
                    name,
                    value: v,
                    valid,
                })
            }
        };
        chk(
            "rho",
            params.rho,
            params.rho > 0.0,
            "density must be > 0 g/cm³ (blood: 1.0)",
        )?;
        chk(
            "mu",
            params.mu,
            params.mu >= 0.0,
            "viscosity must be ≥ 0 P (blood: 0.04)",
        )?;
        chk(
            "upwind",
            params.upwind,
            (0.0..=1.0).contains(&params.upwind),
            "upwind bias must lie in [0, 1] (0 centred, 1 first-order upwind)",
        )?;
        chk(
            "cfl_max",
            params.cfl_max,
            params.cfl_max > 0.0,
            "must be > 0 (typically 0.3–1)",
        )?;
        chk(
            "poisson_rtol",
            params.poisson_rtol,
            params.poisson_rtol > 0.0 && params.poisson_rtol < 1.0,
            "must lie in (0, 1), e.g. 1e-7",
        )?;
        chk("grid.h", grid.h, grid.h > 0.0, "cell size must be > 0 cm")?;
        if boundary.grid() != &grid {
            return Err(FluidError::GridMismatch {
                expected: grid.to_string(),
                got: boundary.grid().to_string(),
            });
        }
        let poisson = Poisson::new(grid.n, &boundary.dirichlet_flags())?;
        let np = boundary.patches().len();
        let penalties = Penalties::none();
        Ok(FluidSolver {
            grid,
            layers: penalty::layer_faces(&grid, &boundary, &penalties),
            penalties,
            params,
            boundary,
            outside: None,
            u: FaceField::zeros(grid),
            ustar: FaceField::zeros(grid),
            nhist: FaceField::zeros(grid),
            p: CellField::zeros(grid),
            p_prev: None,
            rhs: vec![T::ZERO; grid.cells()],
            poisson,
            patch_flux: vec![0.0; np],
            t_ns: 0,
            steps: 0,
            dt_prev: 0.0,
            pending_error: None,
        })
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    pub fn params(&self) -> &FluidParams {
        &self.params
    }
    pub fn boundary(&self) -> &Boundary {
        &self.boundary
    }
    pub fn velocity(&self) -> &FaceField<T> {
        &self.u
    }
    /// Mutable velocity (initial conditions). Wall faces are reset to 0 by the next step; a
    /// field that is not divergence-free is projected by it.
    pub fn velocity_mut(&mut self) -> &mut FaceField<T> {
        &mut self.u
    }
    /// Pressure (dyn/cm²) at the cell centres, from the last step.
    pub fn pressure(&self) -> &CellField<T> {
        &self.p
    }
    pub fn time(&self) -> f64 {
        self.t_ns as f64 * 1e-9
    }
    /// Time as integer nanoseconds (the interface unit).
    pub fn time_ns(&self) -> i64 {
        self.t_ns
    }
    pub fn step_count(&self) -> u64 {
        self.steps
    }
    /// Multigrid levels and the coarsest grid of the pressure solver.
    pub fn poisson_levels(&self) -> (usize, [usize; 3]) {
        self.poisson.levels()
    }

    pub fn penalties(&self) -> &Penalties {
        &self.penalties
    }

    /// Everything a step changes or reads from the past: velocity, the AB2 history, the
    /// pressure (it warm-starts the next solve), the port pressures and the clock. Restoring it
    /// makes the next step repeat bitwise (the implicit 3D–0D coupling rolls back with it).
    pub fn save_state(&self) -> FluidState<T> {
        FluidState {
            grid: self.grid,
            u: self.u.clone(),
            nhist: self.nhist.clone(),
            p: self.p.clone(),
            p_prev: self.p_prev.clone(),
            patch_pressures: self.boundary.patches.iter().map(|p| p.pressure).collect(),
            t_ns: self.t_ns,
            steps: self.steps,
            dt_prev: self.dt_prev,
        }
    }

    /// [`save_state`](Self::save_state) into an earlier state of this solver, reusing its
    /// buffers; a state of another grid or boundary is refused.
    pub fn save_state_into(&self, s: &mut FluidState<T>) -> Result<(), FluidError> {
        self.check_state(s)?;
        for (dst, src) in [(&mut s.u, &self.u), (&mut s.nhist, &self.nhist)] {
            for (d, c) in dst.c.iter_mut().zip(&src.c) {
                d.copy_from_slice(c);
            }
        }
        s.p.v.copy_from_slice(&self.p.v);
        copy_history(&mut s.p_prev, &self.p_prev);
        for (sp, patch) in s.patch_pressures.iter_mut().zip(&self.boundary.patches) {
            *sp = patch.pressure;
        }
        (s.t_ns, s.steps, s.dt_prev) = (self.t_ns, self.steps, self.dt_prev);
        Ok(())
    }

    fn check_state(&self, s: &FluidState<T>) -> Result<(), FluidError> {
        if s.grid != self.grid || s.patch_pressures.len() != self.boundary.patches.len() {
            return Err(FluidError::GridMismatch {
                expected: format!("{} with {} patches", self.grid, self.boundary.patches.len()),
                got: format!("{} with {} patches", s.grid, s.patch_pressures.len()),
            });
        }
        Ok(())
    }

    /// Back to a state from [`save_state`](Self::save_state) of this solver; a state of another
    /// grid or boundary is refused. A pending setter error is dropped with the step it belonged to.
    pub fn restore_state(&mut self, s: &FluidState<T>) -> Result<(), FluidError> {
        self.check_state(s)?;
        for (dst, src) in [(&mut self.u, &s.u), (&mut self.nhist, &s.nhist)] {
            for (d, c) in dst.c.iter_mut().zip(&src.c) {
                d.copy_from_slice(c);
            }
        }
        self.p.v.copy_from_slice(&s.p.v);
        copy_history(&mut self.p_prev, &s.p_prev);
        for (patch, &pr) in self.boundary.patches.iter_mut().zip(&s.patch_pressures) {
            patch.pressure = pr;
        }
        self.t_ns = s.t_ns;
        self.steps = s.steps;
        self.dt_prev = s.dt_prev;
        self.pending_error = None;
        Ok(())
    }

    /// The time-dependent state for a checkpoint file ([`crate::persist`]): every value exact.
    pub fn encode_state(s: &FluidState<T>, e: &mut crate::persist::Enc) {
        e.str(&s.grid.to_string());
        for f in [&s.u, &s.nhist] {
            for c in &f.c {
                e.reals(c);
            }
        }
        e.reals(&s.p.v);
        e.bool(s.p_prev.is_some());
        if let Some(pp) = &s.p_prev {
            e.reals(pp);
        }
        e.f64s(&s.patch_pressures);
        e.i64(s.t_ns);
        e.u64(s.steps);
        e.f64(s.dt_prev);
    }

    /// Inverse of [`encode_state`](Self::encode_state) into a state of this solver (from
    /// [`save_state`](Self::save_state)); a state of another grid or patch count is refused.
    pub fn decode_state(s: &mut FluidState<T>, d: &mut crate::persist::Dec) -> Result<(), String> {
        let g = d.str("fluid grid")?;
        if g != s.grid.to_string() {
            return Err(format!("the checkpoint's fluid grid is {g}, this run's is {}", s.grid));
        }
        for (f, name) in [(&mut s.u, "velocity"), (&mut s.nhist, "advection history")] {
            for (a, c) in f.c.iter_mut().enumerate() {
                d.reals_into(&format!("{name} component {a}"), c)?;
            }
        }
        d.reals_into("pressure", &mut s.p.v)?;
        s.p_prev = if d.bool("previous pressure present")? {
            let mut pp = vec![T::ZERO; s.p.v.len()];
            d.reals_into("previous pressure", &mut pp)?;
            Some(pp)
        } else {
            None
        };
        let pp = d.f64s("patch pressures")?;
        if pp.len() != s.patch_pressures.len() {
            return Err(format!("the checkpoint has {} pressure patches, this run {}", pp.len(), s.patch_pressures.len()));
        }
        s.patch_pressures = pp;
        s.t_ns = d.i64("fluid time")?;
        s.steps = d.u64("fluid steps")?;
        s.dt_prev = d.f64("previous dt")?;
        Ok(())
    }

    /// Switch the feedback forces (see [`penalty`]).
    pub fn set_penalties(&mut self, p: Penalties) -> Result<(), FluidError> {
        if !(p.eta_factor.is_finite() && p.eta_factor >= 0.0 && p.eta_factor < 2.0) {
            return Err(FluidError::BadParameter {
                name: "eta_factor",
                value: p.eta_factor,
                valid: "must lie in [0, 2) for the explicit penalty to be stable (paper: 0.25)",
            });
        }
        if let Some(r) = p.rate {
            if !(r.is_finite() && r > 0.0) {
                return Err(FluidError::BadParameter {
                    name: "penalty rate",
                    value: r,
                    valid: "η/ρ ([fluid] penalty_rate) must be finite and > 0 1/s; the paper's ¼/Δt at Δt = 3.1e-5 s is 8.1e3",
                });
            }
        }
        if !(p.layer_width.is_finite() && p.layer_width >= 0.0) {
            return Err(FluidError::BadParameter {
                name: "layer_width",
                value: p.layer_width,
                valid: "must be ≥ 0 cm (paper: 0.1)",
            });
        }
        self.layers = penalty::layer_faces(&self.grid, &self.boundary, &p);
        self.penalties = p;
        Ok(())
    }

    /// The interior (vessel lumen) as a cell bitmap, `true` = inside, in the grid's cell
    /// order. Used by the exterior damping.
    pub fn set_interior_mask(&mut self, inside: &[bool]) -> Result<(), FluidError> {
        if inside.len() != self.grid.cells() {
            return Err(FluidError::BadMask {
                expected: self.grid.cells(),
                got: inside.len(),
            });
        }
        self.outside = Some(inside.iter().map(|&b| (!b) as u8).collect());
        Ok(())
    }

    /// The interior mask as set (`true` = inside), if any.
    pub fn interior_mask(&self) -> Option<Vec<bool>> {
        self.outside
            .as_ref()
            .map(|m| m.iter().map(|&o| o == 0).collect())
    }

    /// Set port `port`'s pressure (dyn/cm²), used from the next step on. A bad port index or
    /// a non-finite value is not silently dropped: the pressure is left unchanged and the next
    /// [`step`](Self::step) returns the error ([`try_set_port_pressure`](Self::try_set_port_pressure)
    /// returns it at once).
    pub fn set_port_pressure(&mut self, port: usize, p_dyn_cm2: f64) {
        if let Err(e) = self.try_set_port_pressure(port, p_dyn_cm2) {
            self.pending_error.get_or_insert(e);
        }
    }

    /// [`set_port_pressure`](Self::set_port_pressure) with the error for a bad port or value.
    pub fn try_set_port_pressure(&mut self, port: usize, p_dyn_cm2: f64) -> Result<(), FluidError> {
        let count = self.boundary.port_count();
        let pid = self
            .boundary
            .port_patch(port)
            .ok_or(FluidError::NoSuchPort { port, count })?;
        if !p_dyn_cm2.is_finite() {
            return Err(FluidError::BadParameter {
                name: "port pressure",
                value: p_dyn_cm2,
                valid: "must be finite (dyn/cm²)",
            });
        }
        self.boundary.patches[pid].pressure = p_dyn_cm2;
        Ok(())
    }

    /// Pressure (dyn/cm²) of each port, in port order.
    pub fn port_pressures(&self) -> Vec<f64> {
        (0..self.boundary.port_count())
            .filter_map(|q| self.boundary.port_patch(q))
            .map(|p| self.boundary.patches[p].pressure)
            .collect()
    }

    /// Name and kind of each port, in port order.
    pub fn ports(&self) -> Vec<(String, PortKind)> {
        self.boundary
            .patches()
            .iter()
            .filter_map(|p| match p.role {
                PatchRole::Port { kind, .. } => Some((p.name.clone(), kind)),
                PatchRole::Fixed => None,
            })
            .collect()
    }

    /// Flow (ml/s) through each patch, positive **out of** the domain.
    pub fn patch_outflows(&self) -> Vec<f64> {
        let mut q = vec![0.0; self.boundary.patches().len()];
        patch_outflow(&self.grid, &self.boundary, &self.u, &mut q);
        q
    }

    /// Flow (ml/s) through each port, forward positive: into the domain at an inlet, out of
    /// it at an outlet (the `lpn::circulation` convention), from the current velocity.
    pub fn port_flows(&self) -> Vec<f64> {
        let out = self.patch_outflows();
        self.boundary
            .patches()
            .iter()
            .zip(out)
            .filter_map(|(p, q)| match p.role {
                PatchRole::Port {
                    kind: PortKind::Inlet,
                    ..
                } => Some(-q),
                PatchRole::Port {
                    kind: PortKind::Outlet,
                    ..
                } => Some(q),
                PatchRole::Fixed => None,
            })
            .collect()
    }

    /// Viscous stability limit of the explicit AB2 step, ρh²/(12μ) (s).
    pub fn dt_viscous(&self) -> f64 {
        if self.params.mu > 0.0 {
            self.params.rho * self.grid.h * self.grid.h / (12.0 * self.params.mu)
        } else {
            f64::INFINITY
        }
    }

    /// A step refused before it starts, for a limit that holds everywhere (reported at the box
    /// centre).
    /// The a-priori limits a step of `dt` must respect before it starts: the explicit
    /// viscosity's ρh²/(12μ) and the penalty factor η Δt/ρ < 2. Unlike the detector after a
    /// step, these are known before anything moves: a caller can tell the two apart (a run's
    /// time-step policy rolls back on the detector, and keeps its Δt within these).
    pub fn check_dt(&self, dt: f64) -> Result<(), FluidError> {
        let dtv = self.dt_viscous();
        if dt > dtv {
            return Err(self.unstable_everywhere(dt, dtv, format!("dt exceeds the viscous limit ρh²/(12μ) = {dtv:.3e} s of the explicit step (everywhere)")));
        }
        let kappa = self.penalties.kappa(dt);
        if kappa >= 2.0 {
            let r = self.penalties.rate.unwrap_or(f64::NAN);
            return Err(self.unstable_everywhere(dt, 2.0 / r, format!("the explicit penalty factor η Δt/ρ = {kappa:.3} must stay below 2 (η/ρ = {r:.4e} 1/s held fixed)")));
        }
        Ok(())
    }

    fn unstable_everywhere(&self, dt: f64, dt_stable: f64, what: String) -> FluidError {
        let (g, c) = (self.grid, self.grid.extent());
        FluidError::Unstable {
            step: self.steps + 1,
            t: self.time(),
            location: [g.origin[0] + 0.5 * c[0], g.origin[1] + 0.5 * c[1], g.origin[2] + 0.5 * c[2]],
            cfl: self.u.max_abs() * 3.0 * dt / g.h,
            dt,
            dt_stable,
            what,
        }
    }

    fn dt_stable(&self, umax_sum: f64) -> f64 {
        let adv = if umax_sum > 0.0 {
            self.params.cfl_max * self.grid.h / umax_sum
        } else {
            f64::INFINITY
        };
        adv.min(self.dt_viscous())
    }

    /// u^n → u^{n+1}, with the body force density `body_force` (dyn/cm³ on the faces) held over
    /// the step. Patch pressures are those set before the call.
    pub fn step(&mut self, dt: f64, body_force: &FaceField<T>) -> Result<StepReport, FluidError> {
        self.step_impl(dt, body_force, None)
    }

    /// [`FluidSolver::step`], also writing the mean ½(u^n + u^{n+1}) into `average`, in the
    /// projection's pass over the faces (the IB integrator's full step interpolates it): no
    /// copy of u^n and no second pass. On an error `average` holds nothing meaningful.
    pub fn step_averaging(&mut self, dt: f64, body_force: &FaceField<T>, average: &mut FaceField<T>) -> Result<StepReport, FluidError> {
        if average.grid != self.grid {
            return Err(FluidError::GridMismatch {
                expected: self.grid.to_string(),
                got: average.grid.to_string(),
            });
        }
        self.step_impl(dt, body_force, Some(average))
    }

    fn step_impl(&mut self, dt: f64, body_force: &FaceField<T>, average: Option<&mut FaceField<T>>) -> Result<StepReport, FluidError> {
        if let Some(e) = self.pending_error.take() {
            return Err(e);
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(FluidError::BadParameter {
                name: "dt",
                value: dt,
                valid: "time step must be finite and > 0 s",
            });
        }
        if body_force.grid != self.grid {
            return Err(FluidError::GridMismatch {
                expected: self.grid.to_string(),
                got: body_force.grid.to_string(),
            });
        }
        let g = self.grid;
        let (rho, h) = (self.params.rho, g.h);
        self.check_dt(dt)?;
        let kappa = self.penalties.kappa(dt);
        let mut times = PhaseTimes::default();

        // 1. Predictor.
        let t0 = Instant::now();
        patch_outflow(&g, &self.boundary, &self.u, &mut self.patch_flux);
        let first = self.steps == 0 || self.dt_prev <= 0.0;
        let r = if first { 0.0 } else { dt / self.dt_prev };
        let pen = &self.penalties;
        let damp_all = pen.startup_until > 0.0 && self.time() < pen.startup_until;
        let exterior = pen.exterior_damping && self.outside.is_some();
        let co = MomentumCoeffs {
            nu: T::from_f64(self.params.mu / rho),
            inv_h: T::from_f64(1.0 / h),
            inv_h2: T::from_f64(1.0 / (h * h)),
            dt: T::from_f64(dt),
            c_new: T::from_f64(1.0 + 0.5 * r),
            c_old: T::from_f64(0.5 * r),
            dt_over_rho: T::from_f64(dt / rho),
            convection: self.params.convection,
            upwind: T::from_f64(self.params.upwind),
            eta: T::from_f64(kappa),
            damp_all,
        };
        let outside = if exterior {
            self.outside.as_deref()
        } else {
            None
        };
        for a in 0..3 {
            momentum::predict(
                a,
                &g,
                &self.u.c,
                &body_force.c[a],
                &self.boundary.faces,
                outside,
                &co,
                &mut self.nhist.c[a],
                &mut self.ustar.c[a],
                avx2_available(),
            );
        }
        let t1 = Instant::now();
        times.momentum = (t1 - t0).as_secs_f64();

        // 2. Boundary-layer penalties (replace the main-loop damping on the faces they claim).
        self.apply_layers(&co, damp_all, exterior);
        let t2 = Instant::now();
        times.penalties = (t2 - t1).as_secs_f64();

        // 3. Right-hand side b = −(ρh/Δt) Σ_a (u*_a(c+e_a) − u*_a(c)) + Σ_patch faces 2P.
        // (Σ_a …)·scale equals scale·(Σ_a …) bitwise: IEEE multiplication commutes.
        field::scaled_face_sums(&self.ustar, T::from_f64(-rho * h / dt), &mut self.rhs);
        for side in Side::ALL {
            let m = g.side_dims(side);
            let faces = &self.boundary.faces[side.id()];
            for t1 in 0..m[1] {
                for t0 in 0..m[0] {
                    let v = faces[t0 + m[0] * t1];
                    if v != boundary::WALL {
                        let two_p = T::from_f64(2.0 * self.boundary.patches[v as usize].pressure);
                        let [a0, a1] = side.tangential();
                        let mut q = [0usize; 3];
                        q[side.axis] = if side.high { g.n[side.axis] - 1 } else { 0 };
                        q[a0] = t0;
                        q[a1] = t1;
                        self.rhs[Grid::index(g.n, q[0], q[1], q[2])] += two_p;
                    }
                }
            }
        }
        let t3 = Instant::now();
        times.rhs = (t3 - t2).as_secs_f64();

        // 4. Pressure, from pⁿ or from its extrapolation in time. pⁿ⁻¹ is a solution only from
        // the second step on (p⁰ is the initial field, not a solve's answer).
        if self.params.pressure_extrapolation {
            let cur = &mut self.p.v;
            match &mut self.p_prev {
                Some(prev) if !first && self.steps >= 2 => {
                    let r = T::from_f64(r);
                    cur.par_chunks_mut(4096).zip(prev.par_chunks_mut(4096)).for_each(|(c, pv)| {
                        for (c, pv) in c.iter_mut().zip(pv.iter_mut()) {
                            let now = *c;
                            *c = now + r * (now - *pv);
                            *pv = now;
                        }
                    });
                }
                Some(prev) => prev.copy_from_slice(cur),
                None => self.p_prev = Some(cur.clone()),
            }
        }
        let rtol = self.params.poisson_rtol.max(100.0 * T::EPSILON);
        let stats = match self.poisson.solve(
            &mut self.p.v,
            &mut self.rhs,
            rtol,
            self.params.poisson_max_iter,
        ) {
            Ok(s) => s,
            Err(e) => return Err(self.locate_nonfinite(dt).unwrap_or(e)),
        };
        let t4 = Instant::now();
        times.poisson = (t4 - t3).as_secs_f64();

        // 5. Projection, with the stability scan fused in.
        let scan = project(
            &g,
            &self.boundary,
            &self.ustar,
            &self.p,
            T::from_f64(dt / rho),
            &mut self.u,
            average,
        );
        times.projection = t4.elapsed().as_secs_f64();

        let umax_sum: f64 = scan.iter().map(|s| s.max).sum();
        let cfl = dt * umax_sum / h;
        let t_new_ns = self.t_ns + (dt * 1e9).round() as i64;
        let bad = scan
            .iter()
            .find_map(|s| s.nonfinite.map(|loc| (s.axis, loc)));
        if let Some((a, idx)) = bad {
            let loc = g.position_at(Loc::Face(a), idx);
            return Err(FluidError::Unstable {
                step: self.steps + 1,
                t: t_new_ns as f64 * 1e-9,
                location: loc,
                cfl,
                dt,
                dt_stable: self.dt_stable(0.0).min(dt * 0.5),
                what: format!("non-finite velocity component {a}"),
            });
        }
        if !(cfl <= self.params.cfl_max) {
            let worst = scan
                .iter()
                .max_by(|x, y| x.max.total_cmp(&y.max))
                .copied()
                .unwrap_or_default();
            let loc = g.position_at(Loc::Face(worst.axis), worst.argmax);
            return Err(FluidError::Unstable {
                step: self.steps + 1,
                t: t_new_ns as f64 * 1e-9,
                location: loc,
                cfl,
                dt,
                dt_stable: self.dt_stable(umax_sum),
                what: format!(
                    "CFL {cfl:.3} above cfl_max {} (|u_{}| = {:.4e} cm/s is the largest)",
                    self.params.cfl_max, worst.axis, worst.max
                ),
            });
        }
        self.t_ns = t_new_ns;
        self.steps += 1;
        self.dt_prev = dt;
        Ok(StepReport {
            step: self.steps,
            t: self.time(),
            dt,
            cfl,
            max_velocity: scan.iter().map(|s| s.max).fold(0.0, f64::max),
            poisson: stats,
            max_divergence: stats.max_residual * dt / (rho * h * h),
            times,
        })
    }

    /// After a failed pressure solve: an `Unstable` error at the first non-finite predicted
    /// velocity, if there is one.
    fn locate_nonfinite(&self, dt: f64) -> Option<FluidError> {
        let g = self.grid;
        for a in 0..3 {
            if let Some(idx) = self.ustar.c[a].iter().position(|v| !v.is_finite()) {
                return Some(FluidError::Unstable {
                    step: self.steps + 1,
                    t: self.time() + dt,
                    location: g.position_at(Loc::Face(a), idx),
                    // uⁿ is finite (it passed last step's scan): its CFL number.
                    cfl: dt * (0..3).map(|b| field::max_abs(&self.u.c[b])).sum::<f64>() / g.h,
                    dt,
                    dt_stable: self.dt_stable(self.u.max_abs() * 3.0),
                    what: format!("non-finite predicted velocity component {a} (from the velocity, the body force or a penalty)"),
                });
            }
        }
        None
    }

    fn apply_layers(&mut self, co: &MomentumCoeffs<T>, damp_all: bool, exterior: bool) {
        let g = self.grid;
        let outside = if exterior {
            self.outside.as_deref()
        } else {
            None
        };
        let h2 = g.h * g.h;
        let eta = co.eta;
        for a in 0..3 {
            if self.layers[a].is_empty() {
                continue;
            }
            let d = g.dims(Loc::Face(a));
            let u = &self.u.c[a];
            let us = &mut self.ustar.c[a];
            for lf in &self.layers[a] {
                let idx = lf.idx as usize;
                let uc = u[idx];
                // Undo the main-loop damping on this face (it claimed by a layer).
                let main = damp_all || outside.is_some_and(|m| face_outside(&g, a, d, idx, m));
                if main {
                    us[idx] += eta * uc;
                }
                let pull = match lf.rule {
                    LayerRule::Zero => Some(T::ZERO),
                    LayerRule::Free => None,
                    LayerRule::InletNormal { patch, inward } => {
                        let p = &self.boundary.patches[patch as usize];
                        let area = p.count as f64 * h2;
                        // Mean inflow speed, along the inward normal.
                        let u_in = -self.patch_flux[patch as usize] / area;
                        Some(T::from_f64(u_in * inward as f64))
                    }
                    LayerRule::OutletNormal { patch, outward } => {
                        let q = self.patch_flux[patch as usize];
                        let un = uc.to_f64() * outward as f64;
                        (q * un < 0.0).then_some(T::ZERO)
                    }
                };
                if let Some(goal) = pull {
                    us[idx] -= eta * lf.w * (uc - goal);
                }
            }
        }
    }

    /// Velocity at cell centres (interleaved), pressure and mask, for output.
    pub fn write_vtk(&self, path: impl AsRef<std::path::Path>) -> Result<(), FluidError> {
        vtk::write_fluid(path.as_ref(), self)
    }
}

/// `dst` = `src` for the pressure history, reusing `dst`'s buffer when both have one.
fn copy_history<T: Real>(dst: &mut Option<Vec<T>>, src: &Option<Vec<T>>) {
    match (dst.as_mut(), src) {
        (Some(d), Some(s)) => d.copy_from_slice(s),
        _ => *dst = src.clone(),
    }
}

impl<T: Real> std::fmt::Display for FluidSolver<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (nl, c) = self.poisson.levels();
        write!(
            f,
            "fluid ({}) on {}: ρ = {} g/cm³, μ = {} P, {} ports, MG {} levels to {}×{}×{}, step {}, t = {:.6} s",
            T::NAME,
            self.grid,
            self.params.rho,
            self.params.mu,
            self.boundary.port_count(),
            nl,
            c[0],
            c[1],
            c[2],
            self.steps,
            self.time()
        )
    }
}

/// Whether face `idx` of component `a` lies outside the mask (both neighbouring cells outside).
fn face_outside(g: &Grid, a: usize, d: [usize; 3], idx: usize, outside: &[u8]) -> bool {
    let mut q = Grid::unindex(d, idx);
    let hi = q[a] < g.n[a] && outside[Grid::index(g.n, q[0], q[1], q[2])] != 0 || q[a] == g.n[a];
    if !hi {
        return false;
    }
    if q[a] == 0 {
        return true;
    }
    q[a] -= 1;
    outside[Grid::index(g.n, q[0], q[1], q[2])] != 0
}

/// Flow (ml/s) out of the domain through each patch.
fn patch_outflow<T: Real>(g: &Grid, b: &Boundary, u: &FaceField<T>, out: &mut [f64]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    let h2 = g.h * g.h;
    for side in Side::ALL {
        let a = side.axis;
        let d = g.dims(Loc::Face(a));
        let m = g.side_dims(side);
        let [a0, a1] = side.tangential();
        let faces = &b.faces[side.id()];
        let sgn = side.outward_sign();
        for t1 in 0..m[1] {
            for t0 in 0..m[0] {
                let v = faces[t0 + m[0] * t1];
                if v == boundary::WALL {
                    continue;
                }
                let mut q = [0usize; 3];
                q[a] = if side.high { g.n[a] } else { 0 };
                q[a0] = t0;
                q[a1] = t1;
                out[v as usize] += sgn * u.c[a][Grid::index(d, q[0], q[1], q[2])].to_f64() * h2;
            }
        }
    }
}


/// One row of interior faces of component a for [`project`]: u*, and p in the cells above
/// and below each face along a.
struct ProjectRow<'a, T> {
    us: &'a [T],
    p_hi: &'a [T],
    p_lo: &'a [T],
    /// Δt/(ρh).
    coef: T,
}

/// u = u* − coef (p_hi − p_lo) along one row (and `mean` = ½(u_old + u) where given), compiled
/// for AVX2 where `avx2` (bitwise the baseline build: the same operations, no FMA); returns
/// the row's largest |u| and whether every value is finite.
fn project_row_with<T: Real>(r: &ProjectRow<T>, u: &mut [T], mean: Option<&mut [T]>, avx2: bool) -> (T, bool) {
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is true only where the CPU has AVX2 (`avx2_available`).
        return unsafe { project_row_avx2(r, u, mean) };
    }
    let _ = avx2;
    project_row(r, u, mean)
}

/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn project_row_avx2<T: Real>(r: &ProjectRow<T>, u: &mut [T], mean: Option<&mut [T]>) -> (T, bool) {
    project_row(r, u, mean)
}

#[inline(always)]
fn project_row<T: Real>(r: &ProjectRow<T>, u: &mut [T], mean: Option<&mut [T]>) -> (T, bool) {
    let len = u.len();
    let (us, hi, lo) = (&r.us[..len], &r.p_hi[..len], &r.p_lo[..len]);
    let (coef, half) = (r.coef, T::from_f64(0.5));
    // Four lanes of the running max and of Σ 0·u (NaN exactly when some u is not finite).
    let mut mx = [T::ZERO; 4];
    let mut nan = [T::ZERO; 4];
    let mut lane = |q: usize, v: T| {
        let av = v.abs();
        mx[q % 4] = if av > mx[q % 4] { av } else { mx[q % 4] };
        nan[q % 4] += v * T::ZERO;
    };
    match mean {
        Some(m) => {
            let m = &mut m[..len];
            for q in 0..len {
                let v = us[q] - coef * (hi[q] - lo[q]);
                m[q] = half * (u[q] + v);
                u[q] = v;
                lane(q, v);
            }
        }
        None => {
            for q in 0..len {
                let v = us[q] - coef * (hi[q] - lo[q]);
                u[q] = v;
                lane(q, v);
            }
        }
    }
    let m = mx.iter().fold(T::ZERO, |a, &b| if b > a { b } else { a });
    (m, nan.iter().all(|v| *v == T::ZERO))
}

/// Result of the fused stability scan for one component.
#[derive(Debug, Clone, Copy, Default)]
struct Scan {
    axis: usize,
    max: f64,
    argmax: usize,
    nonfinite: Option<usize>,
}

/// u = u* − (Δt/ρ) G p on every face (walls stay 0); returns max|u_a|, its index and the first
/// non-finite value per component.
fn project<T: Real>(
    g: &Grid,
    b: &Boundary,
    us: &FaceField<T>,
    p: &CellField<T>,
    dt_rho: T,
    u: &mut FaceField<T>,
    mut average: Option<&mut FaceField<T>>,
) -> [Scan; 3] {
    let n = g.n;
    let coef = dt_rho * T::from_f64(1.0 / g.h);
    let two = T::from_f64(2.0);
    let patches = b.patches();
    let avx2 = avx2_available();
    std::array::from_fn(|a| {
        let d = g.dims(Loc::Face(a));
        let pl = d[0] * d[1];
        let st = [1, n[0], n[0] * n[1]][a];
        let faces_lo = &b.faces[2 * a];
        let faces_hi = &b.faces[2 * a + 1];
        let usa = &us.c[a];
        let pv = &p.v;
        let half = T::from_f64(0.5);
        // The scan's rule, face by face in index order: the first largest |u|, the first
        // non-finite value.
        let note = |best: &mut (f64, usize, Option<usize>), v: T, idx: usize| {
            let av = v.to_f64().abs();
            if av > best.0 {
                best.0 = av;
                best.1 = idx;
            }
            if !v.is_finite() && best.2.is_none() {
                best.2 = Some(idx);
            }
        };
        // One plane k of component a; `mean`, when given, gets ½(u^n + u^{n+1}) there.
        let plane_pass = |k: usize, plane: &mut [T], mut mean: Option<&mut [T]>| {
            let mut best = (0.0f64, 0usize, None::<usize>);
            for j in 0..d[1] {
                // The faces of this row between two cells (no side face): [ilo, ihi).
                let inner_row = match a {
                    0 => true,
                    1 => j >= 1 && j < n[1],
                    _ => k >= 1 && k < n[2],
                };
                let (ilo, ihi) = match (inner_row, a) {
                    (false, _) => (0, 0),
                    (true, 0) => (1, n[0]),
                    (true, _) => (0, n[0]),
                };
                let mut i = 0;
                while i < d[0] {
                    if i == ilo && ihi > ilo {
                        let (li0, len) = (ilo + d[0] * j, ihi - ilo);
                        let (idx0, c0) = (li0 + pl * k, Grid::index(n, ilo, j, k));
                        let row = ProjectRow { us: &usa[idx0..idx0 + len], p_hi: &pv[c0..c0 + len], p_lo: &pv[c0 - st..c0 - st + len], coef };
                        let u_row = &mut plane[li0..li0 + len];
                        let (row_max, finite) = project_row_with(&row, u_row, mean.as_deref_mut().map(|m| &mut m[li0..li0 + len]), avx2);
                        // The row can change the scan only if it holds a larger |u| or a
                        // non-finite value: then its faces are noted one by one, in order.
                        if row_max.to_f64() > best.0 || !finite {
                            for (q, &v) in u_row.iter().enumerate() {
                                note(&mut best, v, idx0 + q);
                            }
                        }
                        i = ihi;
                        continue;
                    }
                    let q = [i, j, k];
                    let li = i + d[0] * j;
                    let idx = li + pl * k;
                    let qa = q[a];
                    let v = if qa == 0 || qa == n[a] {
                        let t = match a {
                            0 => j + n[1] * k,
                            1 => i + n[0] * k,
                            _ => i + n[0] * j,
                        };
                        let f = if qa == 0 { faces_lo[t] } else { faces_hi[t] };
                        if f == boundary::WALL {
                            T::ZERO
                        } else {
                            let pb = T::from_f64(patches[f as usize].pressure);
                            if qa == 0 {
                                let pc = pv[Grid::index(n, i, j, k)];
                                usa[idx] - coef * two * (pc - pb)
                            } else {
                                let mut c = q;
                                c[a] -= 1;
                                let pc = pv[Grid::index(n, c[0], c[1], c[2])];
                                usa[idx] - coef * two * (pb - pc)
                            }
                        }
                    } else {
                        let c = Grid::index(n, i, j, k);
                        usa[idx] - coef * (pv[c] - pv[c - st])
                    };
                    if let Some(m) = mean.as_deref_mut() {
                        m[li] = half * (plane[li] + v);
                    }
                    plane[li] = v;
                    note(&mut best, v, idx);
                    i += 1;
                }
            }
            best
        };
        let id = || (0.0, 0, None);
        let join = |x: (f64, usize, Option<usize>), y: (f64, usize, Option<usize>)| {
            let m = if y.0 > x.0 { (y.0, y.1) } else { (x.0, x.1) };
            (m.0, m.1, x.2.or(y.2))
        };
        let res = match average.as_deref_mut() {
            Some(avg) => u.c[a]
                .par_chunks_mut(pl)
                .zip(avg.c[a].par_chunks_mut(pl))
                .enumerate()
                .map(|(k, (plane, mean))| plane_pass(k, plane, Some(mean)))
                .reduce(id, join),
            None => u.c[a].par_chunks_mut(pl).enumerate().map(|(k, plane)| plane_pass(k, plane, None)).reduce(id, join),
        };
        Scan {
            axis: a,
            max: res.0,
            argmax: res.1,
            nonfinite: res.2,
        }
    })
}

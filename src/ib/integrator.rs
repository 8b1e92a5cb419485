//! # The explicit immersed-boundary time step
//!
//! Peskin's formally second-order explicit scheme as the paper (and IBAMR's
//! `IBExplicitHierarchyIntegrator` with the midpoint rule) uses it. With J and S the
//! interpolation and spreading of `ib::interp` at the positions written as their argument:
//!
//! ```text
//! 1. X^{n+½} = X^n + (Δt/2) J(X^n) u^n                        structure half step
//! 2. F^{n+½} = F(X^{n+½})                                      Lagrangian forces (dyn)
//! 3. f^{n+½} = S(X^{n+½}) F^{n+½} + f_extra                   body force density (dyn/cm³)
//! 4. u^{n+1} = fluid step (u^n, f^{n+½}, Δt)                   see below
//! 5. X^{n+1} = X^n + Δt J(X^{n+½}) [(u^n + u^{n+1})/2]         structure full step
//! ```
//!
//! The fluid step (`crate::fluid`, its module header): u* = u^n + Δt[AB2 of convection and
//! viscosity] + Δt f^{n+½}/ρ, one pressure projection, second order in time. The force is held
//! fixed over the step at the midpoint configuration, so the coupled step is second order in
//! time for smooth problems (Peskin 2002 §8; Griffith & Luo 2017).
//!
//! Step 5 interpolates the grid average ½(u^n + u^{n+1}) once, which the fluid's projection
//! writes in the same pass as u^{n+1} (`FluidSolver::step_averaging`): J is linear, so this
//! equals averaging J(X^{n+½})u^n and J(X^{n+½})u^{n+1} to round-off, and saves one of three
//! interpolations per step (a grid pass is far cheaper than 125 kernel weights per marker and
//! component).
//!
//! ## Instability detection
//! After every step the new positions must be finite, inside the box, and no marker may move
//! more than `max_step_displacement` · h in one step (default ¼: at the paper's Δt = 2·10⁻⁵ s,
//! Δx = 0.1 cm a 300 cm/s jet moves a marker 0.06 h). Forces must be finite. On failure the
//! step returns [`IbError`] naming step, time, marker, position, and the a-priori stable Δt
//! of `ib::stability` at the last good configuration — never a silent NaN. Positions are left
//! at X^n then; if the failure came after the fluid step, the fluid has taken it, so treat the
//! system as for inspection only (e.g. `write_vtk`).
//!
//! ## Ownership and memory
//! [`IbSystem`] owns the fluid solver, the force model (every structure's elements indexed
//! into one position array), the positions and all scratch; `step` allocates nothing once the
//! buffers have their sizes. Coupling: after each step the caller reads `fluid().port_flows()`
//! and sets `fluid_mut().set_port_pressure(..)` for the next.

// IbError carries the numbers of a failure (positions, both Δt estimates); it is returned at
// most once per run, never on a hot path, so its size does not matter.
#![allow(clippy::result_large_err)]

use super::interp::{interpolate, interpolate_at, spread, BadMarker, Stencils};
use super::stability::{stable_dt, stable_dt_power, StabilityScratch, StableDt};
use super::error::{IbError, StableDtText};
use crate::fluid::{FaceField, FluidSolver, Real, StepReport};
use crate::structure::{ForceModel, ForceScratch, Structure};
use std::time::Instant;

/// Power iterations spent on the stable-Δt estimate reported with an instability error.
const ERROR_POWER_ITERATIONS: usize = 40;

/// Parameters of the IB coupling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IbParams {
    /// Largest marker displacement per step, as a fraction of h, before the step is declared
    /// unstable.
    pub max_step_displacement: f64,
}

impl Default for IbParams {
    fn default() -> Self {
        IbParams { max_step_displacement: 0.25 }
    }
}

/// Wall-clock seconds of each phase of one IB step.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct IbTimes {
    /// Kernel weights and buckets at X^{n+½} (those at Xⁿ are computed inside their
    /// interpolation and counted there).
    pub stencils: f64,
    /// The interpolations (two per step: at Xⁿ, with its weights, and at X^{n+½}).
    pub interpolate: f64,
    pub forces: f64,
    /// Zeroing the body force and spreading (and the extra-force hook).
    pub spread: f64,
    pub fluid: f64,
    /// Position updates and checks.
    pub update: f64,
}

impl IbTimes {
    pub fn total(&self) -> f64 {
        self.stencils + self.interpolate + self.forces + self.spread + self.fluid + self.update
    }

    pub fn add(&mut self, o: &IbTimes) {
        self.stencils += o.stencils;
        self.interpolate += o.interpolate;
        self.forces += o.forces;
        self.spread += o.spread;
        self.fluid += o.fluid;
        self.update += o.update;
    }
}

/// What one IB step did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IbStepReport {
    pub fluid: StepReport,
    /// Largest marker displacement of the step, in units of h.
    pub max_displacement_h: f64,
    /// Largest |F^{n+½}| of a marker (dyn).
    pub max_force: f64,
    pub times: IbTimes,
}

impl std::fmt::Display for IbStepReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}; markers moved ≤ {:.2e} h, max|F| {:.3e} dyn", self.fluid, self.max_displacement_h, self.max_force)
    }
}

/// A saved [`IbSystem`] state ([`IbSystem::save`]).
#[derive(Debug, Clone)]
pub struct IbState<T: Real> {
    serial: u64,
    fluid: crate::fluid::FluidState<T>,
    x: Vec<[f64; 3]>,
}

/// A fluid with immersed structures, advanced by the explicit IB step.
pub struct IbSystem<T: Real = f64> {
    fluid: FluidSolver<T>,
    model: ForceModel,
    params: IbParams,
    /// X^n (cm).
    x: Vec<[f64; 3]>,
    x_half: Vec<[f64; 3]>,
    /// Marker velocities J(X^n) u^n.
    u_a: Vec<[f64; 3]>,
    /// J(X^{n+½}) (u^n + u^{n+1})/2, the velocity that moved X.
    u_b: Vec<[f64; 3]>,
    /// u^n kept across the fluid step, then (u^n + u^{n+1})/2: interpolation is linear, so one
    /// interpolation of the averaged field replaces two (the same value to round-off).
    u_mid: FaceField<T>,
    force: Vec<[f64; 3]>,
    stencils: Stencils,
    force_scratch: ForceScratch,
    stab_scratch: StabilityScratch,
    body: FaceField<T>,
    /// Serial of the last [`IbSystem::save`].
    saves: u64,
    /// The saved state the system is in (just saved or restored, not stepped since).
    state_of: Option<u64>,
    /// The saved state and Δt (bits) from which X^{n+½}, the forces, the body force and the
    /// stencils at X^{n+½} were computed by the last [`IbSystem::step`], with its largest force.
    prepared: Option<(u64, u64, f64)>,
}

impl<T: Real> IbSystem<T> {
    /// Immerses `structures` (their `points` are the initial positions) in `fluid`.
    pub fn new(fluid: FluidSolver<T>, structures: &[Structure], params: IbParams) -> Result<IbSystem<T>, IbError> {
        if !(params.max_step_displacement.is_finite() && params.max_step_displacement > 0.0) {
            return Err(IbError::Config {
                what: "max_step_displacement",
                message: format!("{} is not valid; give a fraction of h in (0, 2.5], e.g. 0.25", params.max_step_displacement),
            });
        }
        let model = ForceModel::new(structures)?;
        let x: Vec<[f64; 3]> = structures.iter().flat_map(|s| s.points.iter().copied()).collect();
        let n = x.len();
        let grid = *fluid.grid();
        let mut sys = IbSystem {
            body: FaceField::zeros(grid),
            u_mid: FaceField::zeros(grid),
            fluid,
            model,
            params,
            x_half: vec![[0.0; 3]; n],
            u_a: vec![[0.0; 3]; n],
            u_b: vec![[0.0; 3]; n],
            force: vec![[0.0; 3]; n],
            x,
            stencils: Stencils::new(),
            force_scratch: ForceScratch::default(),
            stab_scratch: StabilityScratch::default(),
            saves: 0,
            state_of: None,
            prepared: None,
        };
        if let Err(b) = sys.stencils.update(&grid, &sys.x) {
            return Err(sys.marker_error(b, "initial position"));
        }
        Ok(sys)
    }

    /// The fluid state and the marker positions X^n: all a step depends on besides the
    /// (time-independent) force model, for a rollback ([`IbSystem::restore`]).
    pub fn save(&mut self) -> IbState<T> {
        self.saves += 1;
        self.state_of = Some(self.saves);
        IbState { serial: self.saves, fluid: self.fluid.save_state(), x: self.x.clone() }
    }

    /// [`IbSystem::save`] into an earlier state of this system, reusing its buffers (no
    /// allocation per step in the implicit coupling loop).
    pub fn save_into(&mut self, s: &mut IbState<T>) -> Result<(), IbError> {
        if s.x.len() != self.x.len() {
            return Err(IbError::Config { what: "state", message: format!("a saved state of {} markers cannot hold a system of {}", s.x.len(), self.x.len()) });
        }
        self.fluid.save_state_into(&mut s.fluid).map_err(|e| IbError::Config { what: "state", message: e.to_string() })?;
        s.x.copy_from_slice(&self.x);
        self.saves += 1;
        self.state_of = Some(self.saves);
        s.serial = self.saves;
        Ok(())
    }

    /// Back to a state from [`IbSystem::save`]; the next step then repeats bitwise. A
    /// [`step`](IbSystem::step) of the same Δt from the state the last step started from reuses
    /// that step's structure half (X^{n+½}, forces, spreading), which does not depend on the
    /// port pressures: the implicit 3D–0D coupling's retries cost only the fluid step.
    pub fn restore(&mut self, s: &IbState<T>) -> Result<(), IbError> {
        if s.x.len() != self.x.len() {
            return Err(IbError::Config { what: "state", message: format!("a saved state of {} markers cannot restore a system of {}", s.x.len(), self.x.len()) });
        }
        self.fluid.restore_state(&s.fluid).map_err(|e| IbError::Config { what: "state", message: e.to_string() })?;
        self.x.copy_from_slice(&s.x);
        self.state_of = Some(s.serial);
        Ok(())
    }

    /// A state for a checkpoint file ([`crate::persist`]): the fluid's and X^n, exact.
    pub fn encode_state(s: &IbState<T>, e: &mut crate::persist::Enc) {
        FluidSolver::encode_state(&s.fluid, e);
        e.points(&s.x);
    }

    /// Inverse of [`encode_state`](Self::encode_state) into a state of this system (from
    /// [`save`](Self::save)); another grid or marker count is refused, naming both.
    pub fn decode_state(s: &mut IbState<T>, d: &mut crate::persist::Dec) -> Result<(), String> {
        FluidSolver::decode_state(&mut s.fluid, d)?;
        let x = d.points("marker positions")?;
        if x.len() != s.x.len() {
            return Err(format!("the checkpoint has {} markers, this run {}", x.len(), s.x.len()));
        }
        if let Some(i) = x.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(format!("marker {i} of the checkpoint is not finite: {:?}", x[i]));
        }
        s.x = x;
        Ok(())
    }

    pub fn fluid(&self) -> &FluidSolver<T> {
        &self.fluid
    }

    /// The fluid, for boundary pressures, penalties and initial velocity. (It may change the
    /// state, so a following step does not reuse the last one's structure half; port
    /// pressures alone go through [`IbSystem::try_set_port_pressure`].)
    pub fn fluid_mut(&mut self) -> &mut FluidSolver<T> {
        self.state_of = None;
        &mut self.fluid
    }

    /// Port `port`'s pressure (dyn/cm²) for the next step (`FluidSolver::try_set_port_pressure`).
    /// The pressures do not enter the structure half of a step, so a repeated step still reuses it.
    pub fn try_set_port_pressure(&mut self, port: usize, p_dyn_cm2: f64) -> Result<(), crate::fluid::FluidError> {
        self.fluid.try_set_port_pressure(port, p_dyn_cm2)
    }

    pub fn model(&self) -> &ForceModel {
        &self.model
    }

    /// Mutable force model (e.g. to move target positions between steps).
    pub fn model_mut(&mut self) -> &mut ForceModel {
        self.state_of = None;
        self.prepared = None;
        &mut self.model
    }

    pub fn params(&self) -> &IbParams {
        &self.params
    }

    /// Marker positions X^n (cm), all structures in order.
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.x
    }

    /// Positions of structure `s`.
    pub fn structure_positions(&self, s: usize) -> &[[f64; 3]] {
        &self.x[self.model.range(s)]
    }

    /// F^{n+½} of the last step (dyn), or zero before the first.
    pub fn forces(&self) -> &[[f64; 3]] {
        &self.force
    }

    /// The marker velocity that moved X in the last step, J(X^{n+½})(u^n + u^{n+1})/2 (cm/s).
    pub fn marker_velocities(&self) -> &[[f64; 3]] {
        &self.u_b
    }

    /// Forces F(X^n) at the current positions (dyn), into `out`.
    pub fn current_forces(&mut self, out: &mut [[f64; 3]]) -> Result<(), IbError> {
        Ok(self.model.forces(&self.x, &mut self.force_scratch, out)?)
    }

    /// The a-priori stable Δt at the current configuration (see `ib::stability`).
    pub fn stable_dt(&mut self) -> Result<StableDt, IbError> {
        self.prepared = None;
        let grid = *self.fluid.grid();
        if let Err(b) = self.stencils.update(&grid, &self.x) {
            return Err(self.marker_error(b, "position"));
        }
        Ok(stable_dt(&self.model, &self.x, &self.stencils, self.fluid.params().rho, &mut self.stab_scratch)?)
    }

    /// The sharper stable-Δt estimate (power iteration, see `ib::stability::stable_dt_power`)
    /// at the current configuration.
    pub fn stable_dt_power(&mut self, iterations: usize) -> Result<StableDt, IbError> {
        self.prepared = None;
        let grid = *self.fluid.grid();
        if let Err(b) = self.stencils.update(&grid, &self.x) {
            return Err(self.marker_error(b, "position"));
        }
        Ok(stable_dt_power(&self.model, &self.x, &self.stencils, self.fluid.params().rho, iterations, &mut self.stab_scratch)?)
    }

    /// [`IbSystem::stable_dt_power`] warm-started from `v` (`ib::stability::stable_dt_power_warm`):
    /// `v` holds the previous estimate's eigenvector (empty: the cold start) and is left holding
    /// this one's, so a re-estimate after a small change of the configuration needs a few
    /// iterations instead of tens.
    pub fn stable_dt_power_warm(&mut self, iterations: usize, v: &mut Vec<[f64; 3]>) -> Result<StableDt, IbError> {
        self.prepared = None;
        let grid = *self.fluid.grid();
        if let Err(b) = self.stencils.update(&grid, &self.x) {
            return Err(self.marker_error(b, "position"));
        }
        Ok(super::stability::stable_dt_power_warm(&self.model, &self.x, &self.stencils, self.fluid.params().rho, iterations, v, &mut self.stab_scratch)?)
    }

    /// Writes the structures at X^n with the last step's forces F^{n+½} and marker velocities
    /// as legacy VTK polydata (`ib::vtk`).
    pub fn write_vtk(&self, path: impl AsRef<std::path::Path>) -> Result<(), IbError> {
        let title = format!("cusp structures, step {}, t = {:.9} s", self.fluid.step_count(), self.fluid.time());
        super::vtk::write_structures(path, &title, &self.model, &self.x, &self.force, Some(&self.u_b))
    }

    fn structure_of(&self, point: usize) -> String {
        (0..self.model.names().len())
            .find(|&s| self.model.range(s).contains(&point))
            .map(|s| self.model.names()[s].clone())
            .unwrap_or_default()
    }

    fn marker_error(&self, b: BadMarker, what: &'static str) -> IbError {
        let (step, time) = (self.fluid.step_count(), self.fluid.time());
        match b {
            BadMarker::NonFinite { point, position } => IbError::NonFinite {
                step,
                time,
                point,
                structure: self.structure_of(point),
                what,
                position,
                dt: 0.0,
                stable: StableDtText::default(),
            },
            BadMarker::OutsideGrid { point, position, lo, hi } => IbError::OutsideGrid { step, time, point, structure: self.structure_of(point), position, lo, hi },
        }
    }

    /// Both stable-Δt estimates at X^n, for error messages.
    fn estimate_at_start(&mut self) -> StableDtText {
        self.prepared = None;
        let grid = *self.fluid.grid();
        if self.stencils.update(&grid, &self.x).is_err() {
            return StableDtText::default();
        }
        let rho = self.fluid.params().rho;
        let bound = stable_dt(&self.model, &self.x, &self.stencils, rho, &mut self.stab_scratch).ok();
        let power = stable_dt_power(&self.model, &self.x, &self.stencils, rho, ERROR_POWER_ITERATIONS, &mut self.stab_scratch).ok();
        StableDtText { bound, power }
    }

    /// One IB step of length `dt` (s), without extra body forces.
    pub fn step(&mut self, dt: f64) -> Result<IbStepReport, IbError> {
        let from = self.state_of;
        let reuse = match (from, self.prepared) {
            (Some(s), Some((p, bits, f))) if s == p && bits == dt.to_bits() => Some(f),
            _ => None,
        };
        let r = self.step_impl(dt, |_, _, _| {}, reuse);
        self.prepared = match (&r, from) {
            (Ok(rep), Some(s)) => Some((s, dt.to_bits(), rep.max_force)),
            _ => None,
        };
        r
    }

    /// One IB step; `extra(fluid, x_half, f)` may add body-force density (dyn/cm³) to `f` after
    /// spreading and before the fluid step (e.g. penalty forces computed from u^n).
    pub fn step_with(&mut self, dt: f64, extra: impl FnMut(&FluidSolver<T>, &[[f64; 3]], &mut FaceField<T>)) -> Result<IbStepReport, IbError> {
        self.prepared = None;
        self.step_impl(dt, extra, None)
    }

    /// The step; `reuse` = Some(largest force): X^{n+½}, the forces, the body force and the
    /// stencils at X^{n+½} are those of the last step, which started from this same state.
    // `!(a <= b)` is deliberate below: it is true for NaN as well.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn step_impl(&mut self, dt: f64, mut extra: impl FnMut(&FluidSolver<T>, &[[f64; 3]], &mut FaceField<T>), reuse: Option<f64>) -> Result<IbStepReport, IbError> {
        let grid = *self.fluid.grid();
        let step = self.fluid.step_count() + 1;
        let time = self.fluid.time();
        let mut times = IbTimes::default();
        if !(dt.is_finite() && dt > 0.0) {
            return Err(IbError::Config { what: "dt", message: format!("time step {dt} s is not valid; give a finite Δt > 0 s") });
        }
        // The fluid's a-priori limits first: failing them is a bad Δt, not an instability the
        // step detected (`IbError::is_instability`), and nothing has moved yet.
        self.fluid.check_dt(dt).map_err(|e| IbError::Fluid { step, time, unstable: false, message: e.to_string() })?;
        self.state_of = None;
        let t0 = Instant::now();
        let (t1, t2, t3, t4, t5, t6, max_force) = match reuse {
            Some(f) => (t0, t0, t0, t0, t0, t0, f),
            None => self.structure_half(dt, &mut extra, step, time)?,
        };
        let t7 = Instant::now();
        // 4. Fluid step, which also leaves (u^n + u^{n+1})/2 in u_mid (written in its projection).
        let report = self.fluid.step_averaging(dt, &self.body, &mut self.u_mid).map_err(|e| IbError::Fluid { step, time, unstable: matches!(e, crate::fluid::FluidError::Unstable { .. }), message: e.to_string() })?;
        let t8 = Instant::now();
        // 5. X^{n+1} = X^n + Δt J(X^{n+½}) (u^n + u^{n+1})/2, one interpolation of the average.
        {
            let [m0, m1, m2] = &self.u_mid.c;
            interpolate(&self.stencils, [m0, m1, m2], &mut self.u_b);
        }
        let t9 = Instant::now();
        let limit = self.params.max_step_displacement * grid.h;
        let mut worst = (0usize, 0.0f64);
        for (p, ub) in self.u_b.iter().enumerate() {
            let d = dt * (ub[0] * ub[0] + ub[1] * ub[1] + ub[2] * ub[2]).sqrt();
            // `!(d <= worst)` also catches NaN.
            if !(d <= worst.1) {
                worst = (p, d);
                if !d.is_finite() {
                    break;
                }
            }
        }
        if !(worst.1 <= limit) {
            let p = worst.0;
            let e = if worst.1.is_finite() {
                IbError::MovedTooFar {
                    step,
                    time,
                    point: p,
                    structure: self.structure_of(p),
                    position: self.x[p],
                    moved: worst.1,
                    moved_h: worst.1 / grid.h,
                    limit_h: self.params.max_step_displacement,
                    dt,
                    stable: StableDtText::default(),
                }
            } else {
                IbError::NonFinite { step, time, point: p, structure: self.structure_of(p), what: "velocity", position: self.x[p], dt, stable: StableDtText::default() }
            };
            return Err(self.with_estimate(e, dt));
        }
        for (x, u) in self.x.iter_mut().zip(&self.u_b) {
            *x = [x[0] + dt * u[0], x[1] + dt * u[1], x[2] + dt * u[2]];
        }
        let t10 = Instant::now();
        let s = |a: Instant, b: Instant| (b - a).as_secs_f64();
        times.stencils = s(t0, t1) + s(t3, t4);
        times.interpolate = s(t1, t2) + s(t6, t7) + s(t8, t9);
        times.forces = s(t4, t5);
        times.spread = s(t5, t6);
        times.fluid = s(t7, t8);
        times.update = s(t2, t3) + s(t9, t10);
        Ok(IbStepReport { fluid: report, max_displacement_h: worst.1 / grid.h, max_force, times })
    }

    /// Steps 1–3 of the step (module doc): X^{n+½}, F^{n+½}, f = S F (+ extra). The instants
    /// after each phase and the largest force component.
    #[allow(clippy::type_complexity)]
    fn structure_half(&mut self, dt: f64, extra: &mut impl FnMut(&FluidSolver<T>, &[[f64; 3]], &mut FaceField<T>), step: u64, time: f64) -> Result<(Instant, Instant, Instant, Instant, Instant, Instant, f64), IbError> {
        // 1. X^{n+½} = X^n + (Δt/2) J(X^n) u^n.
        let grid = *self.fluid.grid();
        let t1 = Instant::now();
        {
            // The weights at X^n serve this interpolation only: computed and used marker by
            // marker, not stored.
            let u = &self.fluid.velocity().c;
            if let Err(b) = interpolate_at(&grid, &self.x, [&u[0], &u[1], &u[2]], &mut self.u_a) {
                return Err(self.marker_error(b, "position"));
            }
        }
        let t2 = Instant::now();
        let half = 0.5 * dt;
        for ((xh, x), u) in self.x_half.iter_mut().zip(&self.x).zip(&self.u_a) {
            *xh = [x[0] + half * u[0], x[1] + half * u[1], x[2] + half * u[2]];
        }
        let t3 = Instant::now();
        if let Err(b) = self.stencils.update(&grid, &self.x_half) {
            let e = self.marker_error(b, "half-step position");
            return Err(self.with_estimate(e, dt));
        }
        let t4 = Instant::now();
        // 2. F^{n+½}.
        self.model.forces(&self.x_half, &mut self.force_scratch, &mut self.force)?;
        let mut max_force = 0.0f64;
        for (p, f) in self.force.iter().enumerate() {
            let m = f[0].abs().max(f[1].abs()).max(f[2].abs());
            if !m.is_finite() {
                let e = IbError::NonFinite { step, time, point: p, structure: self.structure_of(p), what: "force", position: self.x_half[p], dt, stable: StableDtText::default() };
                return Err(self.with_estimate(e, dt));
            }
            max_force = max_force.max(m);
        }
        let t5 = Instant::now();
        // 3. f^{n+½} = S F^{n+½} (+ extra).
        self.body.fill_zero();
        {
            let [b0, b1, b2] = &mut self.body.c;
            spread(&self.stencils, &self.force, [b0.as_mut_slice(), b1.as_mut_slice(), b2.as_mut_slice()]);
        }
        extra(&self.fluid, &self.x_half, &mut self.body);
        let t6 = Instant::now();
        Ok((t1, t2, t3, t4, t5, t6, max_force))
    }

    fn with_estimate(&mut self, mut e: IbError, dt_used: f64) -> IbError {
        let est = self.estimate_at_start();
        match &mut e {
            IbError::NonFinite { stable, dt, .. } | IbError::MovedTooFar { stable, dt, .. } => {
                *stable = est;
                *dt = dt_used;
            }
            _ => {}
        }
        e
    }
}

impl<T: Real> std::fmt::Display for IbSystem<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "IB system ({} fields, IB_5 kernel): {}; {}; step {} t = {:.6} s", T::NAME, self.fluid.grid(), self.model, self.fluid.step_count(), self.fluid.time())
    }
}

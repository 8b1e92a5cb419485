//! # The one FSI assembly path and time loop of the 3D scenes
//!
//! A 3D scene (the valve in the aorta, [`super::aorta`]; the valve in a tube, [`super::tube`])
//! builds an [`Assembly`]: a MAC grid whose box faces carry the two ports `lv` (inlet) and
//! `aorta` (outlet) and the paper's fixed zero-pressure faces, the feedback penalties and the
//! interior mask (docs/method.md, "Boundary conditions"), the immersed structures (vessel wall
//! targets, valve leaflets, scaffold), the pressure probes and the metric slices. [`run`] then couples it
//! to any [`lpn::Circulation`] with the paper's explicit scheme (Kaiser et al. §2):
//!
//! ```text
//!   p_0 = circ.initialize(0)
//!   for n = 0, 1, …:
//!       set port pressures p_n on the fluid
//!       IB step (ib::IbSystem::step: interpolate, half step, forces, spread, fluid, interpolate, move)
//!       q_{n+1} = port flows of u^{n+1}
//!       p_{n+1} = circ.advance(t_n, Δt_n, q_{n+1})      Δt_n from the time-step policy
//!       record (CSV), metrics (slices every `metrics_every` steps), VTK at chosen times
//! ```
//!
//! ## Time step
//! `dt = "auto"`: Δt = safety · min(Δt_IB, Δt_CFL, Δt_visc) (`scene::stability`, the one
//! implementation), with Δt_IB the a-priori estimate of `ib::stability` at the initial
//! configuration (the Gershgorin bound on (J S/ρ) K, or with `dt_estimate = "power"` the sharper
//! power-iteration estimate), Δt_CFL = cfl_max · h / u_ref for a reference jet speed u_ref
//! (default 400 cm/s, above the paper's ≈ 300 cm/s peak) and Δt_visc = ρh²/(12μ). Δt is rounded
//! down to whole nanoseconds (the interface unit); the summary says which limit set it.
//!
//! That is where a run starts. From there the time-step policy (`scene::dt_policy`) re-estimates
//! Δt_IB every M steps, rolls back to an in-memory snapshot (≤ K steps old) and halves Δt when
//! the step's instability detector fires, climbs back after stretches of good steps, and stops
//! with the instability error below `time.dt_floor`. Every step has its own Δt_n (integer ns,
//! passed to the circulation); the last is shortened so the run ends at beats · period exactly.
//! A fixed `time.dt` is held (no re-estimate; no rollback unless `time.dt_floor` asks for one).
//! The summary reports the starting Δt and what set it, the smallest and largest Δt used, the
//! re-estimates and every rollback.
//!
//! ## Summary (last complete beat, or the whole run if none is complete)
//! Cardiac output and stroke volume from the net inlet (`lv`) port volume; regurgitant volume
//! its backward part; peak flow; transvalvular gradient P_LV − P_Ao from the probes, its peak
//! and its mean over systole (the samples with inlet flow > 10 % of the peak); aortic systolic /
//! diastolic / mean pressure from the P_Ao probe. Metrics: I1, I2, IR on the slices with U_T
//! formed at the end (`metrics::slice`).

use crate::coupling::scheme::{FixedPoint, Implicit, Scheme};
use crate::error::{Error, Result};
use crate::fluid::{f64_view, FluidSolver, Penalties, Real};
use crate::grid::Grid;
use crate::ib::{IbParams, IbSystem};
use crate::metrics::{pressure_at, BeatAccumulator, Slice};
use crate::scene::checkpoint::{self, Books, Checkpoint, Identity};
use crate::scene::dt_policy::{self, DtPolicy, Estimator, PolicyOptions, PolicySettings};
use crate::output::{chart_grid, heatmap, Chart, CsvWriter, Series};
use crate::structure::Structure;
use lpn::units::MMHG;
use lpn::{Circulation, PortInfo};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Everything a 3D run needs, built by a scene; `T` is the storage type of the grid fields
/// (`[fluid] precision`).
pub struct Assembly<T: Real = f64> {
    pub name: String,
    pub ib: IbSystem<T>,
    /// Probe points (name, position cm): `P_LV` and `P_Ao`.
    pub probes: Vec<(String, [f64; 3])>,
    /// Metric slices (S1…S5 in the aorta).
    pub slices: Vec<Slice>,
    /// The flow meter at the valve ring (the authors' annulus meter), if any.
    pub valve_ring: Option<Slice>,
    /// Human-readable lines of what was built.
    pub built: Vec<String>,
    /// A change of the structures prescribed in time (a stiffening, a moving target), called
    /// before every step with the time the step starts at (ns). It must set the model from the
    /// time alone, not accumulate: a rollback repeats steps and a resumed run calls it first
    /// at the checkpoint's time. None for the shipped scenes.
    pub prescribed: Option<Prescribed>,
}

/// [`Assembly::prescribed`].
pub type Prescribed = Box<dyn FnMut(i64, &mut crate::structure::ForceModel) -> Result<()>>;

/// What every 3D scene kind (aorta, tube) offers: its shared sections, its rung, and how to
/// build its [`Assembly`]; the rest (Δx of a rung, the model path, the f64 build) follows.
pub trait Scene3d {
    /// The file the scene came from (for messages).
    fn origin(&self) -> &str;
    /// Folder that relative paths in the scene start from.
    fn base_dir(&self) -> &Path;
    fn grid(&self) -> &GridSpec;
    fn time(&self) -> &TimeSpec;
    fn circulation(&self) -> &CirculationSpec;
    fn fluid(&self) -> &FluidSpec;
    fn output(&self) -> &OutputSpec;
    /// Build the assembly at spacing `dx` with grid fields stored as `T` (`[fluid] precision`).
    fn build_with<T: Real>(&self, dx: f64) -> Result<Assembly<T>>;

    /// The memory a build at `dx` implies, from the scene's parameters alone: nothing large is
    /// allocated (`scene::budget`).
    fn budget(&self, dx: f64) -> Result<super::budget::Budget>;

    /// [`Self::budget`], refused when it does not fit the machine, then [`Self::build_with`]:
    /// the build a user's run goes through.
    fn build_checked<T: Real>(&self, dx: f64) -> Result<(super::budget::Budget, Assembly<T>)> {
        let b = self.budget(dx)?;
        b.check(self.origin())?;
        let a = self.build_with::<T>(dx)?;
        Ok((b, a))
    }

    /// [`Self::build_with`] in f64.
    fn build(&self, dx: f64) -> Result<Assembly> {
        self.build_with::<f64>(dx)
    }

    /// Δx of the scene's rung, or of `rung_override` (`--rung`).
    fn dx(&self, rung_override: Option<&str>) -> Result<f64> {
        let r = rung_override.unwrap_or(&self.grid().rung);
        rung_dx(r).map_err(|m| Error::Scene { file: self.origin().to_string(), message: format!("rung: {m}") })
    }

    /// The circulation model file.
    fn model_path(&self) -> PathBuf {
        self.base_dir().join(&self.circulation().model)
    }
}

/// The `Scene3d` accessors of a scene struct whose sections have the usual field names.
macro_rules! scene3d_sections {
    () => {
        fn origin(&self) -> &str {
            &self.origin
        }
        fn base_dir(&self) -> &std::path::Path {
            &self.base_dir
        }
        fn grid(&self) -> &crate::scene::fsi::GridSpec {
            &self.grid
        }
        fn time(&self) -> &crate::scene::fsi::TimeSpec {
            &self.time
        }
        fn circulation(&self) -> &crate::scene::fsi::CirculationSpec {
            &self.circulation
        }
        fn fluid(&self) -> &crate::scene::fsi::FluidSpec {
            &self.fluid
        }
        fn output(&self) -> &crate::scene::fsi::OutputSpec {
            &self.output
        }
    };
}
pub(crate) use scene3d_sections;

/// Fluid, boundary and penalties from pieces: a helper for the scenes.
pub fn immerse<T: Real>(grid: Grid, boundary: crate::fluid::Boundary, fluid_spec: &FluidSpec, penalties: Penalties, interior: Option<&[bool]>, structures: &[Structure]) -> Result<IbSystem<T>> {
    let mut params = crate::fluid::FluidParams {
        rho: fluid_spec.rho,
        mu: fluid_spec.mu,
        upwind: fluid_spec.upwind,
        pressure_extrapolation: fluid_spec.pressure_guess == PressureGuess::Extrapolated,
        ..Default::default()
    };
    if let Some(r) = fluid_spec.pressure_rtol {
        if !(r.is_finite() && (PRESSURE_RTOL_RANGE.0..=PRESSURE_RTOL_RANGE.1).contains(&r)) {
            return Err(Error::Fluid(format!(
                "[fluid] pressure_rtol = {r}: the pressure solve's relative residual must lie in [{:e}, {:e}] (unset: {:e})",
                PRESSURE_RTOL_RANGE.0, PRESSURE_RTOL_RANGE.1, params.poisson_rtol
            )));
        }
        params.poisson_rtol = r;
    }
    let mut fluid: FluidSolver<T> = FluidSolver::new(grid, params, boundary)?;
    fluid.set_penalties(Penalties { rate: fluid_spec.penalty_rate, ..penalties })?;
    if let Some(m) = interior {
        fluid.set_interior_mask(m)?;
    }
    Ok(IbSystem::new(fluid, structures, IbParams::default())?)
}

/// How the time step is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DtChoice {
    /// `power`: the sharper power-iteration estimate (`ib::stability::stable_dt_power`, 60
    /// iterations) instead of the Gershgorin bound.
    Auto { safety: f64, u_ref: f64, power: bool },
    Fixed(f64),
}

/// What the run does besides stepping.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub dt: DtChoice,
    pub period: f64,
    pub beats: f64,
    /// CSV row every this many steps.
    pub every: u64,
    /// Slice metrics every this many steps.
    pub metrics_every: u64,
    /// VTK snapshots at these times (s).
    pub vtk_times: Vec<f64>,
    pub plots: bool,
    pub progress: bool,
    /// Stop after this many steps (tests); None: the whole run.
    pub max_steps: Option<u64>,
    /// The 3D–0D coupling: explicit (the paper's, one exchange per step) or implicit (a
    /// fixed point per step with rollback of both sides, `coupling::scheme`).
    pub coupling: Scheme,
    /// Write `<out>/checkpoint.bin` every this many seconds of wall time and at the end of the
    /// run (`scene::checkpoint`); None: never.
    pub checkpoint_every: Option<f64>,
    /// Continue from `<out>/checkpoint.bin` (`run_coupled`) instead of starting at t = 0.
    pub resume: bool,
    /// The time-step policy: floor, snapshot and re-estimate spacing (`scene::dt_policy`).
    pub policy: PolicyOptions,
}

/// The implicit scheme's settings for the 3D loop: 0.1 dyn/cm² (7.5·10⁻⁵ mmHg) absolute and
/// 10⁻⁹ relative. The pressure solve's tolerance leaves a jitter of about 10⁻⁸ of the flow
/// in what the circulation sees, so the library default of 10⁻³ dyn/cm² can sit below what the
/// 3D side can resolve.
pub fn implicit_3d() -> Implicit {
    Implicit { tol_abs: 0.1, tol_rel: 1e-9, ..Implicit::default() }
}

/// The run summary (module doc); also written as `summary.json` (NaN as null) for tools such as
/// `cusp bench ladder`.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FsiSummary {
    pub name: String,
    /// Storage type of the grid fields ("f64" or "f32").
    pub precision: String,
    pub steps: u64,
    pub dt: f64,
    pub dt_ib_estimate: f64,
    pub dt_cfl: f64,
    /// The explicit-viscosity limit ρh²/(12μ) (s).
    pub dt_viscous: f64,
    /// Which limit set Δt ("IB stiffness", "CFL", "viscous", or "fixed by the scene").
    pub dt_limit: String,
    /// The feedback penalties' strength: "η = ρ/(4Δt)" (the paper) or "η/ρ = … 1/s fixed",
    /// with the per-step factor κ = η Δt/ρ at the run's Δt.
    pub penalty: String,
    /// "explicit" or "implicit" 3D–0D coupling, the 3D steps taken (every implicit try
    /// counts) and the most tries in one step.
    pub coupling: String,
    pub coupling_tries: u64,
    pub coupling_max_tries: usize,
    pub simulated: f64,
    /// The time-step policy (`scene::dt_policy`): `dt` above is the starting Δt; its floor,
    /// the smallest and largest Δt of an accepted step (the end-of-run shortening aside), the
    /// Δt the next step would take, the estimator and the latest Δt_IB estimate (s).
    pub dt_floor: f64,
    pub dt_min: f64,
    pub dt_max: f64,
    pub dt_next: f64,
    pub dt_estimator: String,
    pub dt_ib_latest: f64,
    /// Re-estimates of Δt_IB during the run and their wall seconds; in-memory snapshots taken
    /// for rollbacks and their wall seconds.
    pub dt_reestimates: u64,
    pub dt_reestimate_seconds: f64,
    pub dt_snapshots: u64,
    pub dt_snapshot_seconds: f64,
    /// Every rollback: when, where to, the Δt that failed and the one that replaced it, why.
    pub rollbacks: Vec<dt_policy::Rollback>,
    /// Wall seconds of the whole run, every segment of a resumed run included.
    pub wall_seconds: f64,
    /// How many times the run was resumed from a checkpoint (0: in one go).
    pub resumed: u64,
    pub beat_used: String,
    pub cardiac_output_l_min: f64,
    pub stroke_volume_ml: f64,
    pub regurgitant_volume_ml: f64,
    pub peak_flow_ml_s: f64,
    pub peak_gradient_mmhg: f64,
    pub mean_systolic_gradient_mmhg: f64,
    /// The mean gradient while the inlet flow exceeds half its peak (metrics::beats).
    pub sustained_gradient_mmhg: f64,
    /// How long the gradient stays above 10 mmHg in the beat (s).
    pub gradient_above_10_s: f64,
    pub aortic_systolic_mmhg: f64,
    pub aortic_diastolic_mmhg: f64,
    pub aortic_mean_mmhg: f64,
    /// Mean inlet flow while the LV pressure is below the aortic (valve should be closed), ml/s.
    pub closed_leak_ml_s: f64,
    pub max_velocity: f64,
    /// Per structure with target points: the largest |X − X_target| over the run (cm), and the
    /// point that reached it (index within the structure). How far the wall and the tethers give.
    pub max_target_excursion: Vec<(String, f64, usize)>,
    /// Per slice: name, U_T, and the peaks of I1, I2, IR.
    pub slices: Vec<(String, f64, f64, f64, f64)>,
    /// Wall seconds of each IB phase summed over the run, and of everything else per step
    /// (circulation exchange, metrics, output): where the time went.
    pub times: crate::ib::IbTimes,
    /// The pressure solve over the run (every implicit-coupling try counts): its seconds (part
    /// of `times.fluid`), its CG iterations in all and the most in one solve.
    pub pressure_seconds: f64,
    pub pressure_iterations: u64,
    pub pressure_max_iterations: usize,
    /// The largest max|∇·u|·Δt after a projection over the run: the relative volume a cell may
    /// gain or lose per step through the pressure solve's residual.
    pub max_divergence_dt: f64,
    pub other_seconds: f64,
    /// Seconds spent before the first step (the automatic Δt estimate).
    pub setup_seconds: f64,
    /// Eulerian cells and Lagrangian markers (for cell-steps per second).
    pub cells: usize,
    pub markers: usize,
    pub files: Vec<PathBuf>,
    /// The process's command line (`cusp bench ladder --reuse` matches a finished run by it).
    pub command: Vec<String>,
    /// Peak resident memory of the process so far (MiB; NaN where unknown).
    pub peak_mib: f64,
}

/// Peak resident set size of this process (MiB), from getrusage; NaN off Unix.
pub fn peak_rss_mib() -> f64 {
    #[cfg(unix)]
    {
        // SAFETY: an all-zero rusage is a valid value of this plain C struct, and getrusage only
        // writes through the pointer to our local.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } == 0 {
            // ru_maxrss is in KiB on Linux.
            return ru.ru_maxrss as f64 / 1024.0;
        }
    }
    f64::NAN
}

impl std::fmt::Display for FsiSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "scene {} ({}): {} steps starting at Δt = {:.4e} s (IB estimate {:.3e} s, CFL limit {}, viscous limit {:.3e} s; set by: {}), {:.4} s simulated in {:.1} s wall",
            self.name,
            self.precision,
            self.steps,
            self.dt,
            self.dt_ib_estimate,
            // A fixed Δt has no reference speed, so no a-priori CFL limit (the CFL number
            // itself is still checked every step).
            if self.dt_cfl.is_finite() { format!("{:.3e} s", self.dt_cfl) } else { "not set (fixed Δt)".into() },
            self.dt_viscous,
            self.dt_limit,
            self.simulated,
            self.wall_seconds
        )?;
        {
            let at: Vec<String> = self.rollbacks.iter().map(|r| format!("{:.6} s ({:.3e} → {:.3e} s)", r.t, r.from_dt, r.to_dt)).collect();
            writeln!(
                f,
                "  time step: started at {:.4e} s (set by {}; IB estimate by {}), used {:.4e} … {:.4e} s, floor {:.4e} s; {} re-estimate(s) of Δt_IB (latest {:.3e} s, {:.3} s wall), {} rollback(s){}",
                self.dt,
                self.dt_limit,
                self.dt_estimator,
                self.dt_min,
                self.dt_max,
                self.dt_floor,
                self.dt_reestimates,
                self.dt_ib_latest,
                self.dt_reestimate_seconds,
                self.rollbacks.len(),
                if at.is_empty() { String::new() } else { format!(" at t = {}", at.join(", ")) }
            )?;
        }
        if self.resumed > 0 {
            writeln!(f, "  resumed from a checkpoint {} time(s); wall and phase times count every segment", self.resumed)?;
        }
        writeln!(f, "  feedback penalties: {}", self.penalty)?;
        if self.coupling == "implicit" {
            writeln!(f, "  implicit coupling: {} tries for {} steps ({:.2} per step, at most {})", self.coupling_tries, self.steps, self.coupling_tries as f64 / self.steps.max(1) as f64, self.coupling_max_tries)?;
        }
        writeln!(f, "  summary over {}", self.beat_used)?;
        writeln!(f, "  cardiac output {:.3} L/min, stroke volume {:.2} ml, regurgitant volume {:.2} ml, peak flow {:.1} ml/s", self.cardiac_output_l_min, self.stroke_volume_ml, self.regurgitant_volume_ml, self.peak_flow_ml_s)?;
        writeln!(f, "  transvalvular gradient: peak {:.2} mmHg, mean over systole {:.2} mmHg, sustained (flow above half its peak) {:.2} mmHg, above 10 mmHg for {:.3} s", self.peak_gradient_mmhg, self.mean_systolic_gradient_mmhg, self.sustained_gradient_mmhg, self.gradient_above_10_s)?;
        writeln!(f, "  aortic pressure {:.1}/{:.1} mmHg, mean {:.1} mmHg", self.aortic_systolic_mmhg, self.aortic_diastolic_mmhg, self.aortic_mean_mmhg)?;
        writeln!(f, "  valve sealing: mean inlet flow while P_LV < P_Ao {:.2} ml/s; max |u| {:.1} cm/s", self.closed_leak_ml_s, self.max_velocity)?;
        if !self.max_target_excursion.is_empty() {
            let parts: Vec<String> = self.max_target_excursion.iter().map(|(n, e, p)| format!("{n} {e:.2e} cm (point {p})")).collect();
            writeln!(f, "  largest target-point excursion |X − X_target|: {}", parts.join(", "))?;
        }
        for (n, ut, i1, i2, ir) in &self.slices {
            writeln!(f, "  {n}: U_T {ut:.2} cm/s, max I1 {i1:.3}, max I2 {i2:.3}, max IR {ir:.3}")?;
        }
        let t = &self.times;
        let stepping = t.total() + self.other_seconds;
        if self.steps > 0 && stepping > 0.0 {
            let pc = |x: f64| 100.0 * x / stepping;
            writeln!(
                f,
                "  time: setup {:.1} s; {:.1} s stepping = {:.3e} cell-steps/s ({} cells, {} markers): fluid {:.0} %, interpolate {:.0} %, spread {:.0} %, forces {:.0} %, stencils {:.0} %, updates {:.0} %, coupling+metrics+output {:.0} %",
                self.setup_seconds,
                stepping,
                self.cells as f64 * self.steps as f64 / stepping,
                self.cells,
                self.markers,
                pc(t.fluid),
                pc(t.interpolate),
                pc(t.spread),
                pc(t.forces),
                pc(t.stencils),
                pc(t.update),
                pc(self.other_seconds)
            )?;
            writeln!(f, "  memory: peak resident {:.0} MiB", self.peak_mib)?;
            let solves = self.coupling_tries.max(self.steps);
            writeln!(
                f,
                "  pressure solve: {:.0} % of the stepping, {:.1} CG iterations per solve on average (at most {}); max |∇·u|Δt {:.1e}",
                pc(self.pressure_seconds),
                self.pressure_iterations as f64 / solves.max(1) as f64,
                self.pressure_max_iterations,
                self.max_divergence_dt
            )?;
        }
        Ok(())
    }
}

fn out_err(path: &Path, e: std::io::Error) -> Error {
    Error::io(path, e)
}

/// Target excursions per structure: for each structure that has target points, its index and
/// the targets' (global point, position) — built once, evaluated every output row. The running
/// maxima live in the run's books (`Books::excursions`), so checkpoints carry them.
struct Excursions {
    structures: Vec<usize>,
    /// Per entry of `structures`: (global point index, X_target).
    targets: Vec<Vec<(usize, [f64; 3])>>,
}

impl Excursions {
    fn new(model: &crate::structure::ForceModel) -> Excursions {
        let ns = model.names().len();
        let mut per: Vec<Vec<(usize, [f64; 3])>> = vec![Vec::new(); ns];
        for t in model.targets() {
            let p = t.point as usize;
            if let Some(s) = (0..ns).find(|&s| model.range(s).contains(&p)) {
                per[s].push((p, t.position));
            }
        }
        let structures: Vec<usize> = (0..ns).filter(|&s| !per[s].is_empty()).collect();
        let targets: Vec<Vec<(usize, [f64; 3])>> = structures.iter().map(|&s| std::mem::take(&mut per[s])).collect();
        Excursions { structures, targets }
    }

    /// Appends the current largest excursion per structure (cm) to `now`, updating the running
    /// maxima `worst` (per structure: the excursion and the structure-local point that had it).
    fn measure(&self, model: &crate::structure::ForceModel, x: &[[f64; 3]], worst: &mut [(f64, usize)], now: &mut Vec<f64>) {
        for (k, (&s, ts)) in self.structures.iter().zip(&self.targets).enumerate() {
            let off = model.range(s).start;
            let (mut e, mut at) = (0.0f64, 0usize);
            for &(p, xt) in ts {
                let d = ((x[p][0] - xt[0]).powi(2) + (x[p][1] - xt[1]).powi(2) + (x[p][2] - xt[2]).powi(2)).sqrt();
                if d > e {
                    (e, at) = (d, p - off);
                }
            }
            if e > worst[k].0 {
                worst[k] = (e, at);
            }
            now.push(e);
        }
    }

    fn summary(&self, model: &crate::structure::ForceModel, worst: &[(f64, usize)]) -> Vec<(String, f64, usize)> {
        self.structures.iter().zip(worst).map(|(&s, &(e, p))| (model.names()[s].clone(), e, p)).collect()
    }
}

/// Map circulation port i → fluid port index, by name and kind.
fn port_map(circ: &[PortInfo], fluid: &[(String, lpn::PortKind)]) -> Result<Vec<usize>> {
    let names = fluid.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", ");
    if circ.len() != fluid.len() {
        return Err(Error::Coupling(format!("the circulation has {} ports, the 3D side [{names}]", circ.len())));
    }
    circ.iter()
        .map(|c| {
            let j = fluid
                .iter()
                .position(|(n, _)| *n == c.name)
                .ok_or_else(|| Error::Coupling(format!("the circulation's port `{}` has no 3D boundary; the 3D side has [{names}]", c.name)))?;
            if fluid[j].1 != c.kind {
                return Err(Error::Coupling(format!("port `{}` is {:?} in the circulation but {:?} on the 3D side", c.name, c.kind, fluid[j].1)));
            }
            Ok(j)
        })
        .collect()
}

/// The time step of `opts.dt` for this assembly, with the limits behind it when automatic
/// (`scene::stability::auto_dt_with`, the one implementation of `dt = "auto"`).
pub fn choose_dt<T: Real>(a: &mut Assembly<T>, dt: DtChoice) -> Result<DtChosen> {
    choose_dt_keeping_mode(a, dt, &mut Vec::new())
}

/// [`choose_dt`], leaving the power iteration's eigenvector in `mode` (`dt_estimate =
/// "power"`; untouched otherwise) for the run's warm-started re-estimates.
pub fn choose_dt_keeping_mode<T: Real>(a: &mut Assembly<T>, dt: DtChoice, mode: &mut Vec<[f64; 3]>) -> Result<DtChosen> {
    match dt {
        DtChoice::Fixed(d) => {
            let est = a.ib.stable_dt()?.dt;
            Ok(DtChosen { dt: d, ib: est, cfl: f64::NAN, viscous: a.ib.fluid().dt_viscous(), limit: "fixed by the scene".into() })
        }
        DtChoice::Auto { safety, u_ref, power } => {
            let r = super::stability::auto_dt_keeping_mode(&mut a.ib, safety, u_ref, power.then_some(dt_policy::COLD_ITERATIONS), mode)?;
            Ok(DtChosen { dt: r.dt, ib: r.ib.dt, cfl: r.cfl, viscous: r.viscous, limit: r.limit.to_string() })
        }
    }
}

/// A fixed Δt above the a-priori IB bound may still be stable (the bound is conservative), so
/// the run goes ahead; this says so before it starts, with what happens if it is not.
pub fn fixed_dt_warning(dt: DtChoice, ib_bound: f64) -> Option<String> {
    match dt {
        DtChoice::Fixed(d) if d > ib_bound => Some(format!(
            "warning: the fixed time.dt = {d:.3e} s is {:.2}× the a-priori IB stable-Δt bound {ib_bound:.3e} s. The bound is conservative (measured limits are 1.7–2.2× it), so the run goes ahead; an unstable step stops it with an instability error naming the step, the place and a stable Δt, and the state it left is written for ParaView (with time.dt_floor set below it, the run rolls back and halves Δt instead, down to that floor). time.dt = \"auto\" picks Δt from the limits.",
            d / ib_bound
        )),
        _ => None,
    }
}

/// What [`choose_dt`] chose (s) and which limit set it.
#[derive(Debug, Clone, PartialEq)]
pub struct DtChosen {
    pub dt: f64,
    pub ib: f64,
    pub cfl: f64,
    pub viscous: f64,
    pub limit: String,
}

/// A fingerprint of what the run's answer depends on besides the scene name, grid and Δt: the
/// force model, the IB and fluid parameters, the penalties and the initial marker positions
/// (`scene::checkpoint`). Taken before the first step.
fn fingerprint<T: Real>(a: &Assembly<T>) -> u64 {
    use crate::persist::{fnv1a, FnvWriter, FNV_OFFSET};
    use std::fmt::Write as _;
    let mut h = FnvWriter(FNV_OFFSET);
    let _ = write!(h, "{:?}|{:?}|{:?}|{:?}", a.ib.model(), a.ib.params(), a.ib.fluid().params(), a.ib.fluid().penalties());
    let mut v = h.0;
    for x in a.ib.positions() {
        for c in x {
            v = fnv1a(v, &c.to_bits().to_le_bytes());
        }
    }
    v
}

/// The outputs written at CSV rows and slice times: the two tables and what the books keep of
/// them (the history behind the summary and plots, the slice series, the peak-flow image).
struct Rows {
    csv: Option<CsvWriter>,
    slice_csv: Option<CsvWriter>,
    excursions: Excursions,
    /// f64 views of the grid fields for probes and slices (copies only for f32 storage).
    ubuf: [Vec<f64>; 3],
    pbuf: Vec<f64>,
    i_lv: usize,
    i_ao: usize,
    plots: bool,
}

impl Rows {
    /// The row (`row`) and the slice integrals (`metrics`) of the state at `t1`, after a step
    /// whose largest speed was `step.0` and whose pressure solve took `step.1` CG iterations;
    /// `p` and `flows` are the last exchange's.
    #[allow(clippy::too_many_arguments)]
    fn emit<T: Real>(&mut self, a: &Assembly<T>, books: &mut Books, p: &[f64], flows: &[f64], step: (f64, usize), t1: i64, row: bool, metrics: bool) -> Result<()> {
        if !(row || metrics) {
            return Ok(());
        }
        let fl = a.ib.fluid();
        let g = *fl.grid();
        let u = &fl.velocity().c;
        let [b0, b1, b2] = &mut self.ubuf;
        let faces = [f64_view(&u[0], b0), f64_view(&u[1], b1), f64_view(&u[2], b2)];
        let (i_lv, i_ao) = (self.i_lv, self.i_ao);
        if row {
            let pv = f64_view(&fl.pressure().v, &mut self.pbuf);
            let mut probes = Vec::with_capacity(a.probes.len());
            for (_, x) in &a.probes {
                probes.push(pressure_at(&g, pv, *x)?);
            }
            let ring = match &a.valve_ring {
                Some(s) => s.integrate(&g, faces, t1)?.flow,
                None => f64::NAN,
            };
            let mut line = vec![t1 as f64 * 1e-9];
            line.extend(p.iter().map(|v| v / MMHG));
            line.extend(flows.iter().copied());
            line.extend(probes.iter().map(|v| v / MMHG));
            let grad = if probes.len() >= 2 { (probes[0] - probes[1]) / MMHG } else { f64::NAN };
            line.push(grad);
            line.push(ring);
            line.push(step.0);
            line.push(step.1 as f64);
            self.excursions.measure(a.ib.model(), a.ib.positions(), &mut books.excursions, &mut line);
            if let Some(c) = self.csv.as_mut() {
                c.row(&line)?;
            }
            let pl = probes.first().copied().unwrap_or(f64::NAN);
            let pa = probes.get(1).copied().unwrap_or(f64::NAN);
            books.hist.push([t1 as f64 * 1e-9, p[i_lv], p[i_ao], flows[i_lv], flows[i_ao], pl, pa, ring]);
            if flows[i_lv] > books.peak_flow.0 {
                books.peak_flow = (flows[i_lv], t1);
                if self.plots {
                    if let Some(s) = a.slices.get(1).or(a.slices.first()) {
                        books.peak_image = s.raster(&g, faces, 96).ok();
                    }
                }
            }
        }
        if metrics {
            let mut line = vec![t1 as f64 * 1e-9];
            for (s, ser) in a.slices.iter().zip(books.series.iter_mut()) {
                let r = s.integrate(&g, faces, t1)?;
                line.extend([r.flow, r.area, r.normal_sq, r.tangential_sq, r.reverse_area]);
                if let Some(gc) = s.greater_curvature {
                    let j = s.jet(&g, faces, gc, t1)?;
                    line.extend([j.forward_flow, j.moment[0], j.moment[1], j.swirl_1_s]);
                }
                ser.push(r);
            }
            if let Some(c) = self.slice_csv.as_mut() {
                c.row(&line)?;
            }
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        for c in [self.csv.as_mut(), self.slice_csv.as_mut()].into_iter().flatten() {
            c.flush()?;
        }
        Ok(())
    }

    /// Cut the tables back to these lengths (a rollback: rows after its snapshot go).
    fn rewind(&mut self, csv_bytes: u64, slice_csv_bytes: u64) -> Result<()> {
        for (c, keep) in [(self.csv.as_mut(), csv_bytes), (self.slice_csv.as_mut(), slice_csv_bytes)] {
            if let Some(c) = c {
                c.rewind(keep)?;
            }
        }
        Ok(())
    }
}

/// The fluid (`<stem>_fluid.vtk`) and the structures (`<stem>_structures.vtk`: every marker a
/// vertex, every link and spring a line with its tension, the last step's forces and marker
/// velocities, target and structure flags; `ib::vtk`), both legacy VTK, which ParaView opens
/// by the extension.
fn write_snapshot<T: Real>(a: &Assembly<T>, stem: &Path) -> Result<[PathBuf; 2]> {
    let name = stem.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let (f, sf) = (stem.with_file_name(format!("{name}_fluid.vtk")), stem.with_file_name(format!("{name}_structures.vtk")));
    a.ib.fluid().write_vtk(&f)?;
    a.ib.write_vtk(&sf)?;
    Ok([f, sf])
}

/// A step that failed: by its instability detector (`ib::IbError::is_instability`, which the
/// time-step policy answers with a rollback) or otherwise (which stops the run).
enum Failed {
    Unstable(Box<crate::ib::IbError>),
    Other(Error),
}

impl From<crate::ib::IbError> for Failed {
    fn from(e: crate::ib::IbError) -> Failed {
        if e.is_instability() {
            Failed::Unstable(Box::new(e))
        } else {
            Failed::Other(e.into())
        }
    }
}
impl From<Error> for Failed {
    fn from(e: Error) -> Failed {
        Failed::Other(e)
    }
}
impl From<lpn::LpnError> for Failed {
    fn from(e: lpn::LpnError) -> Failed {
        Failed::Other(e.into())
    }
}

/// The instability that stopped a run. The state the failed step left — the velocity that
/// tripped the check, the markers — is written next to the outputs as `failure_fluid.vtk` /
/// `failure_structures.vtk`, and the error names them: where and how a run blew up can be
/// looked at, not just read.
fn dump_failure<T: Real>(a: &Assembly<T>, e: crate::ib::IbError, out: Option<&Path>) -> Error {
    let Some(o) = out else { return e.into() };
    let note = match write_snapshot(a, &o.join("failure")) {
        Ok([f, s]) => format!("; the state it left is in {} and {}", f.display(), s.display()),
        Err(w) => format!("; writing the state it left failed too: {w}"),
    };
    Error::Ib(format!("{e}{note}"))
}

/// `e` with what the time-step policy did before it gave up; `halving`: it stopped because
/// half of its Δt would fall below the floor (rather than because an estimate did).
fn with_policy_note(e: Error, policy: &DtPolicy, s: &PolicySettings, halving: bool) -> Error {
    let Error::Ib(m) = e else { return e };
    let floor = s.floor_ns as f64 * 1e-9;
    let note = if s.estimator == Estimator::Fixed && policy.rollbacks.is_empty() && s.floor_ns >= policy.dt_ns {
        format!("the fixed time.dt is held (set time.dt_floor below it, e.g. {:.3e} s, to let the run halve Δt and retry)", floor / 16.0)
    } else {
        let at: Vec<String> = policy.rollbacks.iter().map(|r| format!("{:.6}", r.t)).collect();
        format!(
            "the time-step policy rolled back {} time(s){}{}",
            policy.rollbacks.len(),
            if at.is_empty() { String::new() } else { format!(" (at t = {} s)", at.join(", ")) },
            if halving { format!("; half of Δt = {:.3e} s is below the floor time.dt_floor = {floor:.3e} s", policy.dt_ns as f64 * 1e-9) } else { String::new() }
        )
    };
    Error::Ib(format!("{m}; {note}"))
}

/// The rollback snapshot of a run with the files written before it, for a rollback to cut the
/// list back.
struct Rewind {
    ck: Checkpoint,
    files: usize,
}

/// Back to the state `ck` (`scene::dt_policy`): the 3D state, the circulation (restored, or
/// initialised again for t = 0), the pressures and flows, the books (but the counts of work
/// done: exchanges, tries, phase times, pressure solves), the tables cut back to their lengths.
#[allow(clippy::too_many_arguments)]
fn rewind<T: Real>(a: &mut Assembly<T>, circ: &mut dyn Circulation, ck: &Checkpoint, books: &mut Books, rows: &mut Rows, p: &mut Vec<f64>, flows: &mut Vec<f64>) -> Result<()> {
    // A state to decode into, dropped after: rollbacks are rare, and the memory is not held.
    let mut st = a.ib.save();
    IbSystem::decode_state(&mut st, &mut crate::persist::Dec::new(&ck.state)).map_err(|m| Error::Output(format!("the rollback snapshot at step {}: {m}", ck.step)))?;
    a.ib.restore(&st)?;
    if ck.circulation.model.is_empty() && ck.circulation.values.is_empty() {
        circ.initialize(0)?;
    } else {
        circ.restore(&ck.circulation)?;
    }
    let live = std::mem::replace(books, ck.books.clone());
    books.exchanges = live.exchanges + 1;
    (books.tries, books.max_tries, books.times, books.pressure) = (live.tries, live.max_tries, live.times, live.pressure);
    (books.wall_seconds, books.loop_seconds, books.resumed) = (live.wall_seconds, live.loop_seconds, live.resumed);
    rows.rewind(ck.csv_bytes, ck.slice_csv_bytes)?;
    p.clone_from(&ck.pressures);
    flows.clone_from(&ck.flows);
    Ok(())
}

/// Run the assembly coupled to `circ` (module doc); writes outputs under `out` if given.
pub fn run<T: Real>(a: &mut Assembly<T>, circ: &mut dyn Circulation, opts: &RunOptions, out: Option<&Path>) -> Result<FsiSummary> {
    run_from(a, circ, opts, out, None)
}

/// [`run`], continuing from `resume`, a checkpoint of this same run (`scene::checkpoint`): the
/// assembly must be freshly built and `circ` not yet initialised. Writes checkpoints to
/// `<out>/checkpoint.bin` when `opts.checkpoint_every` is set. Δt follows the time-step policy
/// (`scene::dt_policy`): re-estimated, rolled back and retried when the step's instability
/// detector fires, and shortened at the end so the run stops exactly at beats · period.
pub fn run_from<T: Real>(a: &mut Assembly<T>, circ: &mut dyn Circulation, opts: &RunOptions, out: Option<&Path>, resume: Option<Checkpoint>) -> Result<FsiSummary> {
    let wall0 = Instant::now();
    let fingerprint = fingerprint(a);
    let mut mode = Vec::new();
    let chosen = choose_dt_keeping_mode(a, opts.dt, &mut mode)?;
    let (dt, dt_est, dt_cfl) = (chosen.dt, chosen.ib, chosen.cfl);
    if let Some(w) = fixed_dt_warning(opts.dt, dt_est) {
        eprintln!("{w}");
    }
    let setup_seconds = wall0.elapsed().as_secs_f64();
    let dt_ns = (dt * 1e9).round() as i64;
    if dt_ns < 1 {
        return Err(Error::Usage(format!("time step {dt:e} s is below 1 ns, the unit simulated time is counted in; give a larger time.dt")));
    }
    let (estimator, safety) = match opts.dt {
        DtChoice::Fixed(_) => (Estimator::Fixed, 1.0),
        DtChoice::Auto { safety, power: true, .. } => (Estimator::Power, safety),
        DtChoice::Auto { safety, power: false, .. } => (Estimator::Bound, safety),
    };
    let settings = PolicySettings::new(estimator, safety, dt_cfl, chosen.viscous, dt_ns, &opts.policy)?;
    let period_ns = (opts.period * 1e9).round() as i64;
    let t_end_ns = (opts.beats * opts.period * 1e9).round() as i64;
    let max_steps = opts.max_steps.unwrap_or(u64::MAX);
    let fports = a.ib.fluid().ports();
    let map = port_map(circ.ports(), &fports)?;
    let cports: Vec<PortInfo> = circ.ports().to_vec();
    let i_lv = cports.iter().position(|p| p.kind == lpn::PortKind::Inlet).unwrap_or(0);
    let i_ao = cports.iter().position(|p| p.kind == lpn::PortKind::Outlet).unwrap_or(cports.len().saturating_sub(1));
    let identity = Identity {
        scene: a.name.clone(),
        precision: T::NAME.to_string(),
        grid: a.ib.fluid().grid().to_string(),
        dt_ns,
        period_ns,
        markers: a.ib.positions().len() as u64,
        coupling: opts.coupling.name().to_string(),
        model: circ.name().to_string(),
        ports: cports.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(","),
        every: opts.every,
        metrics_every: opts.metrics_every,
        policy: settings.describe(),
        fingerprint,
    };

    if let Some(o) = out {
        std::fs::create_dir_all(o).map_err(|e| out_err(o, e))?;
    }
    let mut files = Vec::new();
    let mut cols: Vec<String> = vec!["t_s".into()];
    for p in &cports {
        cols.push(format!("p_{}_mmHg", p.name));
    }
    for p in &cports {
        cols.push(format!("q_{}_ml_s", p.name));
    }
    for (n, _) in &a.probes {
        cols.push(format!("{n}_mmHg"));
    }
    cols.push("gradient_mmHg".into());
    cols.push("q_valve_ring_ml_s".into());
    cols.push("max_u_cm_s".into());
    cols.push("cg_iterations".into());
    let excursions = Excursions::new(a.ib.model());
    for &st in &excursions.structures {
        cols.push(format!("excursion_{}_cm", a.ib.model().names()[st]));
    }
    let col_refs: Vec<&str> = cols.iter().map(String::as_str).collect();
    let mut slice_cols: Vec<String> = vec!["t_s".into()];
    for s in &a.slices {
        for q in ["flow_ml_s", "area_cm2", "normal_sq", "tangential_sq", "reverse_area_cm2"] {
            slice_cols.push(format!("{}:{q}", s.name.split(' ').next().unwrap_or("S")));
        }
        // The jet's side and the swirl where the vessel bends (metrics::slice::Jet).
        if s.greater_curvature.is_some() {
            for q in ["forward_flow_ml_s", "forward_moment_greater", "forward_moment_side", "swirl_1_s"] {
                slice_cols.push(format!("{}:{q}", s.name.split(' ').next().unwrap_or("S")));
            }
        }
    }
    let sc: Vec<&str> = slice_cols.iter().map(String::as_str).collect();
    let csv_path = out.map(|o| o.join("pressures_flows.csv"));
    let slice_path = out.filter(|_| !a.slices.is_empty()).map(|o| o.join("slice_integrals.csv"));
    let ck_path = out.map(|o| o.join(checkpoint::FILE));

    // `snapshot`: the state a rollback returns to (module doc of `scene::dt_policy`).
    let (mut p, mut flows_c, mut books, mut policy, mut snapshot, n0, t0_ns, csv, slice_csv) = match resume {
        None => {
            // A checkpoint left by an earlier run in this directory describes outputs that are
            // about to be overwritten: it must not be resumed into this run's tables.
            if let Some(f) = ck_path.as_ref().filter(|f| f.exists()) {
                std::fs::remove_file(f).map_err(|e| out_err(f, e))?;
            }
            let csv = csv_path.as_ref().map(|f| CsvWriter::create(f, &col_refs)).transpose()?;
            let slice_csv = slice_path.as_ref().map(|f| CsvWriter::create(f, &sc)).transpose()?;
            let p = circ.initialize(0)?;
            let names: Vec<String> = a.slices.iter().map(|s| s.name.clone()).collect();
            let mut books = Books::new(BeatAccumulator::new(period_ns)?, &names, excursions.structures.len());
            books.exchanges = 1;
            // The state at t = 0 opens the first beat (without it beat 1 never counts as complete).
            let q0 = a.ib.fluid().port_flows();
            books.beats.push(0, map.get(i_lv).map_or(0.0, |&fi| q0[fi]))?;
            (p, vec![0.0; cports.len()], books, DtPolicy::new(dt_ns, dt_est, mode), None, 0, 0, csv, slice_csv)
        }
        Some(mut ck) => {
            let path = ck_path.clone().ok_or_else(|| Error::Usage("resuming a run needs its output directory".into()))?;
            ck.identity.check(&identity, &path)?;
            let at = |ck: &Checkpoint| format!("the checkpoint is at step {} (t = {:.6} s)", ck.step, ck.t_ns as f64 * 1e-9);
            if ck.step > max_steps {
                return Err(Error::Usage(format!("{}: {}, past this run's end at step {max_steps}; give --beats at least as large as the interrupted run's", path.display(), at(&ck))));
            }
            if ck.t_ns > t_end_ns {
                return Err(Error::Usage(format!("{}: {}, past this run's end at t = {:.6} s; give --beats at least as large as the interrupted run's", path.display(), at(&ck), t_end_ns as f64 * 1e-9)));
            }
            if ck.books.excursions.len() != excursions.structures.len() || ck.books.series.len() != a.slices.len() {
                return Err(Error::Output(format!("{}: its excursion or slice books do not fit this run", path.display())));
            }
            let mut st = a.ib.save();
            IbSystem::decode_state(&mut st, &mut crate::persist::Dec::new(&ck.state)).map_err(|m| Error::Output(format!("checkpoint {}: {m}", path.display())))?;
            a.ib.restore(&st)?;
            // A resumed recorder does not record this initialize; the restore it records.
            circ.initialize(0)?;
            circ.restore(&ck.circulation)?;
            // The snapshot a rollback returns to: the one the checkpoint carries, or the
            // checkpoint itself when it was taken at a snapshot.
            let back = match ck.rollback.take() {
                Some(r) => *r,
                None => ck.clone(),
            };
            let mut books = ck.books;
            books.exchanges += 1;
            books.resumed += 1;
            let csv = csv_path.as_ref().map(|f| CsvWriter::resume(f, &col_refs, ck.csv_bytes)).transpose()?;
            let slice_csv = slice_path.as_ref().map(|f| CsvWriter::resume(f, &sc, ck.slice_csv_bytes)).transpose()?;
            eprintln!("resumed from {} at step {} (t = {:.6} s)", path.display(), ck.step, ck.t_ns as f64 * 1e-9);
            (ck.pressures, ck.flows, books, ck.policy, Some(Rewind { ck: back, files: 0 }), ck.step, ck.t_ns, csv, slice_csv)
        }
    };
    let mut rows = Rows { csv, slice_csv, excursions, ubuf: Default::default(), pbuf: Vec::new(), i_lv, i_ao, plots: opts.plots };
    let (wall_before, loop_before) = (books.wall_seconds, books.loop_seconds);
    // VTK times not yet written at `t` (ns) with the policy's Δt `d` (ns) then.
    let vtk_after = |t: i64, d: i64, fresh: bool| -> Vec<f64> {
        let mut v: Vec<f64> = opts.vtk_times.iter().copied().filter(|&tv| fresh || (t as f64 * 1e-9) < tv - 0.5 * d as f64 * 1e-9).collect();
        v.sort_by(|x, y| x.total_cmp(y));
        v.reverse();
        v
    };
    let mut vtk_left = vtk_after(t0_ns, policy.dt_ns, n0 == 0);
    let mut last_print = Instant::now();
    let mut last_checkpoint = Instant::now();
    let loop0 = Instant::now();
    // The run's state after `steps` steps at `t_ns` as a checkpoint (the one description of it,
    // for a file and for a rollback): the circulation's snapshot taken (one exchange), except
    // for a rollback snapshot at t = 0, which a rollback reaches by initialising again.
    let take = |a: &mut Assembly<T>, circ: &mut dyn Circulation, rows: &Rows, books: &mut Books, p: &[f64], flows: &[f64], steps: u64, t_ns: i64, policy: &DtPolicy, for_file: bool| -> Result<Checkpoint> {
        let snap = if for_file || t_ns > 0 {
            let s = circ.save();
            books.exchanges += 1;
            if s.model.is_empty() && s.values.is_empty() {
                return Err(Error::Coupling(format!("the circulation gave no snapshot of its state after step {steps}")));
            }
            s
        } else {
            lpn::Snapshot { model: String::new(), t_ns: 0, step: 0, values: Vec::new() }
        };
        let st = a.ib.save();
        let mut e = crate::persist::Enc::default();
        IbSystem::encode_state(&st, &mut e);
        Ok(Checkpoint {
            identity: identity.clone(),
            step: steps,
            t_ns,
            state: e.buf,
            circulation: snap,
            pressures: p.to_vec(),
            flows: flows.to_vec(),
            books: books.clone(),
            policy: policy.clone(),
            csv_bytes: rows.csv.as_ref().map_or(0, CsvWriter::bytes),
            slice_csv_bytes: rows.slice_csv.as_ref().map_or(0, CsvWriter::bytes),
            rollback: None,
        })
    };
    // Write a checkpoint after `steps` steps: tables flushed, the recording made durable, the
    // state taken, then the file replaced atomically; it carries the rollback snapshot when
    // that is older.
    #[allow(clippy::too_many_arguments)]
    let checkpoint = |a: &mut Assembly<T>, circ: &mut dyn Circulation, rows: &mut Rows, books: &mut Books, p: &[f64], flows: &[f64], steps: u64, t_ns: i64, policy: &DtPolicy, back: &mut Option<Rewind>| -> Result<()> {
        let Some(path) = ck_path.as_ref() else { return Ok(()) };
        rows.flush()?;
        circ.flush()?;
        let mut ck = take(a, circ, rows, books, p, flows, steps, t_ns, policy, true)?;
        ck.books.wall_seconds = wall_before + wall0.elapsed().as_secs_f64();
        ck.books.loop_seconds = loop_before + loop0.elapsed().as_secs_f64();
        // The snapshot goes into the file by move and comes back after it: one copy of the 3D
        // state in memory is enough (`scene::budget` counts it once).
        let nested = back.take_if(|r| r.ck.step != steps);
        let files = nested.as_ref().map_or(0, |r| r.files);
        ck.rollback = nested.map(|r| Box::new(r.ck));
        let written = ck.write(path);
        if let Some(r) = ck.rollback.take() {
            *back = Some(Rewind { ck: *r, files });
        }
        written
    };
    let mut snap_3d: Option<crate::ib::IbState<T>> = None;
    let (mut n, mut t_ns) = (n0, t0_ns);
    // The final checkpoint was written before a shortened last step (see below).
    let mut final_written = false;
    while n < max_steps && t_ns < t_end_ns {
        // The rollback snapshot every K steps.
        if n % settings.snapshot_every == 0 && snapshot.as_ref().is_none_or(|s| s.ck.step != n) {
            let w = Instant::now();
            // The old one goes first: at most one is held beside the copy being taken.
            drop(snapshot.take());
            let ck = take(a, circ, &rows, &mut books, &p, &flows_c, n, t_ns, &policy, false)?;
            snapshot = Some(Rewind { ck, files: files.len() });
            policy.snapshots += 1;
            policy.snapshot_seconds += w.elapsed().as_secs_f64();
        }
        if let Some(change) = a.prescribed.as_mut() {
            change(t_ns, a.ib.model_mut())?;
        }
        if policy.reestimate_due(&settings, n) {
            if let Err(e) = policy.reestimate(&settings, &mut a.ib, n, t_ns) {
                return Err(with_policy_note(e, &policy, &settings, false));
            }
        }
        let step_ns = policy.step_ns(t_ns, t_end_ns);
        let dt_s = step_ns as f64 * 1e-9;
        let last = n + 1 >= max_steps || t_ns + step_ns >= t_end_ns;
        // A last step shortened to land on the end: the final checkpoint holds the state
        // before it, so a resume with more beats takes the full step an uninterrupted longer
        // run takes (and a resume of this run repeats the short one).
        if step_ns < policy.dt_ns && opts.checkpoint_every.is_some() {
            checkpoint(a, circ, &mut rows, &mut books, &p, &flows_c, n, t_ns, &policy, &mut snapshot)?;
            last_checkpoint = Instant::now();
            final_written = true;
        }
        let set_pressures = |ib: &mut crate::ib::IbSystem<T>, p: &[f64]| -> Result<()> {
            for (ci, &fi) in map.iter().enumerate() {
                ib.try_set_port_pressure(fi, p[ci])?;
            }
            Ok(())
        };
        let flows_of = |ib: &crate::ib::IbSystem<T>, flows: &mut [f64]| {
            let fq = ib.fluid().port_flows();
            for (ci, &fi) in map.iter().enumerate() {
                flows[ci] = fq[fi];
            }
        };
        let outcome: std::result::Result<crate::ib::IbStepReport, Failed> = (|| match opts.coupling {
            Scheme::Explicit => {
                set_pressures(&mut a.ib, &p)?;
                let rep = a.ib.step(dt_s)?;
                books.times.add(&rep.times);
                books.pressure.add(&rep);
                flows_of(&a.ib, &mut flows_c);
                p = circ.advance(t_ns, step_ns, &flows_c)?;
                books.exchanges += 1;
                books.tries += 1;
                Ok(rep)
            }
            Scheme::Implicit(imp) => {
                // Saving and rolling back both sides is counted in `other_seconds`; the 3D
                // snapshot's buffers are kept from step to step.
                let snap_c = circ.save();
                books.exchanges += 1;
                let snap_d = match snap_3d.as_mut() {
                    Some(s) => {
                        a.ib.save_into(s)?;
                        s
                    }
                    None => snap_3d.insert(a.ib.save()),
                };
                let mut guess = p.clone();
                let mut fp = FixedPoint::new(imp);
                let rep = loop {
                    set_pressures(&mut a.ib, &guess)?;
                    let rep = a.ib.step(dt_s)?;
                    books.times.add(&rep.times);
                    books.pressure.add(&rep);
                    flows_of(&a.ib, &mut flows_c);
                    let p_new = circ.advance(t_ns, step_ns, &flows_c)?;
                    books.exchanges += 1;
                    if fp.converged(&mut guess, &p_new, n + 1, t_ns)? {
                        p = p_new;
                        break rep;
                    }
                    circ.restore(&snap_c)?;
                    books.exchanges += 1;
                    a.ib.restore(snap_d)?;
                };
                books.tries += fp.iterations as u64;
                books.max_tries = books.max_tries.max(fp.iterations);
                Ok(rep)
            }
        })();
        let rep = match outcome {
            Ok(rep) => rep,
            Err(Failed::Other(e)) => return Err(e),
            Err(Failed::Unstable(e)) => {
                let why = dt_policy::short_reason(&e);
                let back = match snapshot.as_ref() {
                    Some(s) => policy.rollback(&settings, &s.ck.policy, step_ns, t_ns, n + 1, s.ck.t_ns, s.ck.step, why.clone()).map(|new| (new, s)),
                    None => None,
                };
                let Some((new, s)) = back else {
                    let e = dump_failure(a, *e, out);
                    return Err(with_policy_note(e, &policy, &settings, true));
                };
                eprintln!(
                    "time step: instability at t = {:.6} s (step {}): {why}; back to t = {:.6} s (step {}), Δt {:.4e} → {:.4e} s (rollback {})",
                    t_ns as f64 * 1e-9,
                    n + 1,
                    s.ck.t_ns as f64 * 1e-9,
                    s.ck.step,
                    step_ns as f64 * 1e-9,
                    new as f64 * 1e-9,
                    policy.rollbacks.len()
                );
                rewind(a, circ, &s.ck, &mut books, &mut rows, &mut p, &mut flows_c)?;
                files.truncate(s.files);
                (n, t_ns) = (s.ck.step, s.ck.t_ns);
                vtk_left = vtk_after(t_ns, s.ck.policy.dt_ns, t_ns == 0);
                final_written = false;
                continue;
            }
        };
        books.max_u = books.max_u.max(rep.fluid.max_velocity);
        books.last_step = (rep.fluid.max_velocity, rep.fluid.poisson.iterations);
        let t1 = t_ns + step_ns;
        books.beats.push(t1, flows_c[i_lv])?;
        // Rows on their spacing only; the run's last state gets its rows after the loop, after
        // the final checkpoint (a resumed or extended run then continues the regular rows).
        let want_row = (n + 1) % opts.every == 0;
        let want_metrics = !a.slices.is_empty() && (n + 1) % opts.metrics_every == 0;
        let step = books.last_step;
        rows.emit(a, &mut books, &p, &flows_c, step, t1, want_row, want_metrics)?;
        if let (Some(o), Some(&tv)) = (out, vtk_left.last()) {
            if t1 as f64 * 1e-9 >= tv - 0.5 * dt_s {
                vtk_left.pop();
                let stem = o.join(format!("snapshot_t{:.4}", tv));
                files.extend(write_snapshot(a, &stem)?);
            }
        }
        policy.accepted(&settings);
        (n, t_ns) = (n + 1, t1);
        if let Some(every) = opts.checkpoint_every {
            if !last && last_checkpoint.elapsed().as_secs_f64() >= every {
                checkpoint(a, circ, &mut rows, &mut books, &p, &flows_c, n, t_ns, &policy, &mut snapshot)?;
                last_checkpoint = Instant::now();
            }
        }
        if opts.progress && (last_print.elapsed().as_secs_f64() > 1.0 || last) {
            last_print = Instant::now();
            let frac = t_ns as f64 / t_end_ns.max(1) as f64;
            let el = wall0.elapsed().as_secs_f64();
            // The ETA from this segment's rate (a resumed run started at t0).
            let seg = (t_ns - t0_ns) as f64 / (t_end_ns - t0_ns).max(1) as f64;
            let eta = if seg > 0.0 { el * (1.0 - seg) / seg } else { 0.0 };
            let w = 30usize;
            let done = ((frac * w as f64) as usize).min(w);
            let bar: String = "#".repeat(done) + &"-".repeat(w - done);
            let mut e = std::io::stderr().lock();
            let _ = write!(
                e,
                "\r[{bar}] {:5.1}% t = {:.4} s / {:.4} s  step {}  Δt {:.3e} s  P_LV {:.1} P_Ao {:.1} mmHg  Q {:.1} ml/s  elapsed {:.0} s  ETA {:.0} s   ",
                100.0 * frac,
                t_ns as f64 * 1e-9,
                t_end_ns as f64 * 1e-9,
                n,
                dt_s,
                p[i_lv] / MMHG,
                p[i_ao] / MMHG,
                flows_c[i_lv],
                el,
                eta
            );
            if last {
                let _ = writeln!(e);
            }
        }
    }
    if opts.checkpoint_every.is_some() {
        if !final_written {
            checkpoint(a, circ, &mut rows, &mut books, &p, &flows_c, n, t_ns, &policy, &mut snapshot)?;
        }
        if let Some(f) = &ck_path {
            files.push(f.clone());
        }
    }
    let steps_total = n;
    let t_last = t_ns;
    let step = books.last_step;
    rows.emit(a, &mut books, &p, &flows_c, step, t_last, steps_total % opts.every != 0, !a.slices.is_empty() && steps_total % opts.metrics_every != 0)?;
    let loop_seconds = loop_before + loop0.elapsed().as_secs_f64();
    rows.flush()?;
    for c in [rows.csv.as_ref(), rows.slice_csv.as_ref()].into_iter().flatten() {
        files.push(c.path().to_path_buf());
    }
    let Books { beats: beats_in, hist, series, max_u, peak_flow: peak_flow_seen, peak_image, tries, max_tries, times, pressure, resumed, excursions: worst, .. } = books;
    let excursions = rows.excursions;

    // Summary over the last complete beat (or the whole run).
    let beats = beats_in.beats();
    let last_complete = beats.iter().rev().find(|b| b.complete).copied();
    let (b_lo, b_hi, beat_used) = match last_complete {
        Some(b) => (b.index as f64 * opts.period, (b.index + 1) as f64 * opts.period, format!("beat {} (complete)", b.index + 1)),
        None => (0.0, f64::INFINITY, format!("the whole run ({:.4} s; no complete beat)", t_last as f64 * 1e-9)),
    };
    let rows: Vec<&[f64; 8]> = hist.iter().filter(|r| r[0] > b_lo && r[0] <= b_hi + 1e-12).collect();
    // Volumes, peaks and aortic pressures as the study measures them (metrics::beats: exact for
    // the rows, linear between them): the beat chosen above, or the whole run as one "beat".
    let hemo = {
        let col = |f: &dyn Fn(&[f64; 8]) -> f64| hist.iter().map(|r| f(r)).collect::<Vec<f64>>();
        let (t, q, g, pa) = (col(&|r| r[0]), col(&|r| r[3]), col(&|r| (r[5] - r[6]) / MMHG), col(&|r| r[6] / MMHG));
        let w = crate::metrics::beats::Waveforms { t: &t, flow: &q, gradient: &g, aortic: &pa };
        let one = |b: Vec<crate::metrics::beats::BeatHemodynamics>, i: usize| b.into_iter().find(|m| m.index == i);
        match last_complete {
            Some(b) => crate::metrics::beats::per_beat(w, opts.period).ok().and_then(|v| one(v, b.index as usize)),
            None => crate::metrics::beats::per_beat(w, (t_last as f64 * 1e-9).max(1e-9) * (1.0 + 1e-12)).ok().and_then(|v| one(v, 0)),
        }
    };
    let hv = |f: fn(&crate::metrics::beats::BeatHemodynamics) -> f64| hemo.as_ref().map_or(f64::NAN, f);
    let peak = hv(|m| m.peak_flow_ml_s);
    let grads: Vec<f64> = rows.iter().map(|r| (r[5] - r[6]) / MMHG).collect();
    // The mean over systole as documented: the rows with inlet flow above 10 % of its peak.
    let sys: Vec<f64> = rows.iter().zip(&grads).filter(|(r, _)| r[3] > 0.1 * peak && peak > 0.0).map(|(_, g)| *g).collect();
    let mean_sys = if sys.is_empty() { f64::NAN } else { sys.iter().sum::<f64>() / sys.len() as f64 };
    let closed: Vec<f64> = rows.iter().filter(|r| r[1] < r[2]).map(|r| r[3]).collect();
    let mut slices_out = Vec::new();
    let mut metrics_all = Vec::new();
    for s in &series {
        match s.metrics() {
            Ok(m) => {
                let mx = |k: usize| m.rows.iter().map(|r| [r.1, r.2, r.3][k]).fold(f64::NEG_INFINITY, f64::max);
                slices_out.push((s.name.clone(), m.u_t, mx(0), mx(1), mx(2)));
                metrics_all.push(m);
            }
            Err(e) => {
                eprintln!("note: {e}");
            }
        }
    }
    let summary = FsiSummary {
        name: a.name.clone(),
        precision: T::NAME.to_string(),
        steps: steps_total,
        dt,
        dt_ib_estimate: dt_est,
        dt_cfl,
        dt_viscous: chosen.viscous,
        dt_limit: chosen.limit.clone(),
        penalty: {
            let pen = a.ib.fluid().penalties();
            match pen.rate {
                Some(r) => format!("η/ρ = {r:.5e} 1/s fixed (κ = {:.4} per step)", pen.kappa(dt)),
                None => format!("η = {}ρ/Δt (the paper; κ = {} per step)", pen.eta_factor, pen.eta_factor),
            }
        },
        coupling: opts.coupling.name().into(),
        coupling_tries: tries,
        coupling_max_tries: max_tries,
        simulated: t_last as f64 * 1e-9,
        dt_floor: settings.floor_ns as f64 * 1e-9,
        dt_min: if policy.max_ns > 0 { policy.min_ns as f64 * 1e-9 } else { f64::NAN },
        dt_max: if policy.max_ns > 0 { policy.max_ns as f64 * 1e-9 } else { f64::NAN },
        dt_next: policy.dt_ns as f64 * 1e-9,
        dt_estimator: match settings.estimator {
            Estimator::Bound => "Gershgorin bound".into(),
            Estimator::Power => "power iteration".into(),
            Estimator::Fixed => "none (fixed Δt)".into(),
        },
        dt_ib_latest: policy.ib,
        dt_reestimates: policy.reestimates,
        dt_reestimate_seconds: policy.reestimate_seconds,
        dt_snapshots: policy.snapshots,
        dt_snapshot_seconds: policy.snapshot_seconds,
        rollbacks: policy.rollbacks.clone(),
        wall_seconds: wall_before + wall0.elapsed().as_secs_f64(),
        resumed,
        beat_used,
        cardiac_output_l_min: hv(|m| m.cardiac_output_l_min),
        stroke_volume_ml: hv(|m| m.stroke_volume_ml),
        regurgitant_volume_ml: hv(|m| m.regurgitant_volume_ml),
        peak_flow_ml_s: peak,
        peak_gradient_mmhg: hv(|m| m.peak_gradient_mmhg),
        mean_systolic_gradient_mmhg: mean_sys,
        sustained_gradient_mmhg: hv(|m| m.sustained_gradient_mmhg),
        gradient_above_10_s: hv(|m| m.gradient_above_10_s),
        aortic_systolic_mmhg: hv(|m| m.aortic_systolic_mmhg),
        aortic_diastolic_mmhg: hv(|m| m.aortic_diastolic_mmhg),
        aortic_mean_mmhg: hv(|m| m.aortic_mean_mmhg),
        closed_leak_ml_s: if closed.is_empty() { f64::NAN } else { closed.iter().sum::<f64>() / closed.len() as f64 },
        max_velocity: max_u,
        max_target_excursion: excursions.summary(a.ib.model(), &worst),
        slices: slices_out,
        times,
        pressure_seconds: pressure.seconds,
        pressure_iterations: pressure.iterations,
        pressure_max_iterations: pressure.max_iterations,
        max_divergence_dt: pressure.max_divergence,
        other_seconds: (loop_seconds - times.total()).max(0.0),
        setup_seconds,
        command: std::env::args().collect(),
        peak_mib: peak_rss_mib(),
        cells: a.ib.fluid().grid().cells(),
        markers: a.ib.positions().len(),
        files,
    };
    let mut summary = summary;
    if let Some(o) = out {
        if !metrics_all.is_empty() {
            let path = o.join("slice_metrics.csv");
            let mut c = CsvWriter::create(&path, &["slice", "t_s", "I1", "I2", "IR", "Q_over_A_cm_s"])?;
            for (k, m) in metrics_all.iter().enumerate() {
                for r in &m.rows {
                    c.row(&[(k + 1) as f64, r.0 as f64 * 1e-9, r.1, r.2, r.3, r.4])?;
                }
            }
            c.flush()?;
            summary.files.push(path);
        }
        if opts.plots && hist.len() >= 2 {
            let t: Vec<f64> = hist.iter().map(|r| r[0]).collect();
            let col = |k: usize, s: f64| hist.iter().map(|r| r[k] * s).collect::<Vec<f64>>();
            let charts = vec![
                Chart {
                    title: "Pressures".into(),
                    x_label: "t (s)".into(),
                    y_label: "p (mmHg)".into(),
                    series: vec![
                        Series::new("P_LV port", t.clone(), col(1, 1.0 / MMHG)),
                        Series::new("P_Ao port", t.clone(), col(2, 1.0 / MMHG)),
                        Series::new("P_LV probe", t.clone(), col(5, 1.0 / MMHG)),
                        Series::new("P_Ao probe", t.clone(), col(6, 1.0 / MMHG)),
                    ],
                },
                Chart {
                    title: "Flows".into(),
                    x_label: "t (s)".into(),
                    y_label: "Q (ml/s)".into(),
                    series: vec![Series::new("inlet", t.clone(), col(3, 1.0)), Series::new("outlet", t.clone(), col(4, 1.0))],
                },
            ];
            let path = o.join("waveforms.png");
            chart_grid(&path, &charts, 2)?;
            summary.files.push(path);
            if !metrics_all.is_empty() {
                let mut charts = Vec::new();
                for (k, label) in ["I1", "I2", "IR"].iter().enumerate() {
                    let series = metrics_all
                        .iter()
                        .map(|m| {
                            let x = m.rows.iter().map(|r| r.0 as f64 * 1e-9).collect();
                            let y = m.rows.iter().map(|r| [r.1, r.2, r.3][k]).collect();
                            Series::new(m.name.split(' ').next().unwrap_or("S"), x, y)
                        })
                        .collect();
                    charts.push(Chart { title: format!("{label} per slice"), x_label: "t (s)".into(), y_label: (*label).into(), series });
                }
                let path = o.join("slice_metrics.png");
                chart_grid(&path, &charts, 3)?;
                summary.files.push(path);
            }
            if let Some(img) = &peak_image {
                let path = o.join("velocity_slice_peak.png");
                let title = format!("u·n on {} at peak inlet flow (t = {:.3} s)", a.slices.get(1).or(a.slices.first()).map_or("slice", |s| s.name.as_str()), peak_flow_seen.1 as f64 * 1e-9);
                heatmap(&path, &title, img.nx, img.ny, &img.values, img.extent, None)?;
                summary.files.push(path);
            }
        }
        let path = o.join("summary.txt");
        std::fs::write(&path, format!("{summary}")).map_err(|e| out_err(&path, e))?;
        summary.files.push(path);
        let path = o.join("summary.json");
        summary.files.push(path.clone());
        let json = serde_json::to_string_pretty(&summary).map_err(|e| Error::Usage(format!("summary.json: {e}")))?;
        std::fs::write(&path, json).map_err(|e| out_err(&path, e))?;
    }
    Ok(summary)
}

// ---------------------------------------------------------------------------------------------
// The scene-file sections shared by the 3D kinds.

/// The resolution ladder: (name, Δx cm).
pub const RUNGS: &[(&str, f64)] = &[("coarsest", 0.2), ("coarse", 0.1), ("medium", 0.075), ("fine", 0.05), ("finest", 0.0375)];

/// Resolve a rung given by name or by Δx (a number that must be on the ladder).
pub fn rung_dx(rung: &str) -> std::result::Result<f64, String> {
    let valid = || RUNGS.iter().map(|(n, d)| format!("{n} ({d})")).collect::<Vec<_>>().join(", ");
    if let Some((_, d)) = RUNGS.iter().find(|(n, _)| *n == rung) {
        return Ok(*d);
    }
    match rung.parse::<f64>() {
        Ok(v) => RUNGS.iter().find(|(_, d)| (d - v).abs() < 1e-9).map(|(_, d)| *d).ok_or_else(|| format!("Δx = {v} cm is not on the ladder; valid: {}", valid())),
        Err(_) => Err(format!("`{rung}` is not a rung; valid: {}", valid())),
    }
}

/// `[grid]`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// A rung of the ladder by name or Δx: "coarsest" (0.2), "coarse" (0.1), "medium" (0.075),
    /// "fine" (0.05), "finest" (0.0375); a number is taken as its Δx.
    #[serde(deserialize_with = "rung_name_or_dx")]
    pub rung: String,
}

/// `grid.rung` as a name or a number (kept as its text, resolved by [`rung_dx`]).
fn rung_name_or_dx<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<String, D::Error> {
    struct V;
    impl serde::de::Visitor<'_> for V {
        type Value = String;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            write!(f, "`grid.rung` as a rung name or its Δx in cm (coarsest 0.2, coarse 0.1, medium 0.075, fine 0.05, finest 0.0375)")
        }
        fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<String, E> {
            Ok(v.to_string())
        }
        fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<String, E> {
            Ok(v.to_string())
        }
        fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<String, E> {
            Ok(v.to_string())
        }
    }
    d.deserialize_any(V)
}

/// `dt = "auto"` or a number of seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DtSpec {
    Seconds(f64),
    Word(AutoWord),
}

impl<'de> serde::Deserialize<'de> for DtSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<DtSpec, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = DtSpec;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "`time.dt` as \"auto\" or a time step in seconds (e.g. 1e-5)")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<DtSpec, E> {
                match v {
                    "auto" => Ok(DtSpec::Word(AutoWord::Auto)),
                    _ => Err(E::custom(format!("`time.dt` = \"{v}\": give \"auto\" (from the stable-Δt estimate) or a time step in seconds, e.g. 1e-5"))),
                }
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<DtSpec, E> {
                Ok(DtSpec::Seconds(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<DtSpec, E> {
                Ok(DtSpec::Seconds(v as f64))
            }
        }
        d.deserialize_any(V)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AutoWord {
    Auto,
}

/// `[time]`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    pub dt: DtSpec,
    /// Fraction of the stable estimate used by `dt = "auto"`.
    #[serde(default = "default_safety")]
    pub dt_safety: f64,
    /// Reference jet speed for the CFL part of `dt = "auto"` (cm/s).
    #[serde(default = "default_u_ref")]
    pub u_ref: f64,
    /// Which IB estimate `dt = "auto"` uses: "bound" (Gershgorin, conservative; default) or
    /// "power" (power iteration on (J S/ρ) K, sharper).
    #[serde(default)]
    pub dt_estimate: DtEstimate,
    /// Smallest Δt (s) the time-step policy may halve down to after instabilities before the
    /// run stops (`scene::dt_policy`); default 1/16 of the starting Δt with `dt = "auto"`, and
    /// the fixed Δt itself with a fixed `dt` (held: no rollback).
    #[serde(default)]
    pub dt_floor: Option<f64>,
    /// Beat length (s).
    pub period: f64,
    /// Number of beats (may be fractional).
    pub beats: f64,
    /// Run with a `period` that is not the circulation's (`scene::consistency`); refused otherwise.
    #[serde(default)]
    pub period_unlike_model: bool,
}

fn default_safety() -> f64 {
    0.5
}
fn default_u_ref() -> f64 {
    400.0
}

/// The IB stable-Δt estimate used by `dt = "auto"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DtEstimate {
    #[default]
    Bound,
    Power,
}

/// How the circulation is reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// A separate `cusp lpn serve` process over Zenoh on loopback (the default).
    Zenoh,
    /// The model in this process.
    InProcess,
}

/// `[circulation]`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CirculationSpec {
    /// An lpn model file (.toml), svZeroD (.json) or FMU, relative to the scene file.
    pub model: String,
    #[serde(default = "default_transport")]
    pub transport: Transport,
    /// Record every exchange to `exchanges.mcap` in the output directory.
    #[serde(default = "yes")]
    pub record: bool,
    /// `explicit` (the paper's: the 3D step sees the pressures of the step before) or
    /// `implicit` (pressures and flows agree within each step; 2–4 tries per step).
    #[serde(default)]
    pub coupling: Coupling,
}

/// `[circulation] coupling`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Coupling {
    #[default]
    Explicit,
    Implicit,
}

fn default_transport() -> Transport {
    Transport::Zenoh
}
fn yes() -> bool {
    true
}

/// `[fluid]`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidSpec {
    /// g/cm³.
    #[serde(default = "default_rho")]
    pub rho: f64,
    /// P.
    #[serde(default = "default_mu")]
    pub mu: f64,
    /// Upwind bias β ∈ [0, 1] of the convective fluxes (`fluid::momentum`): 0 centred (default),
    /// 1 first-order upwind. The centred scheme lets grid-scale oscillations grow where the
    /// cell Reynolds number |u|h/ν is large (a 240 cm/s jet at Δx = 0.2: ≈ 1,200).
    #[serde(default)]
    pub upwind: f64,
    /// Storage type of the grid fields: "f64" (default) or "f32" (half the memory traffic; the
    /// pressure solve then stops at a relative residual of 100 ε₃₂ ≈ 1.2·10⁻⁵; the fluid's
    /// arithmetic is f32). Marker positions, weights and forces stay f64; the IB's AVX2
    /// interpolation and spreading sum in f32 lanes (`ib::interp`).
    #[serde(default)]
    pub precision: Precision,
    /// η/ρ of every feedback penalty held fixed (1/s) instead of the paper's ¼/Δt
    /// (`fluid::penalty`): the model then no longer changes with Δt. Unset: the paper.
    #[serde(default)]
    pub penalty_rate: Option<f64>,
    /// Relative residual ‖b − Sp‖/‖b‖ at which the pressure solve stops (unset: the solver's
    /// 10⁻⁷; f32 fields cannot go below 1.2·10⁻⁵ whatever is asked). Valid: [10⁻¹², 10⁻³].
    #[serde(default)]
    pub pressure_rtol: Option<f64>,
    /// Initial guess of each pressure solve: "extrapolated" (default; pⁿ + (Δt/Δt_prev)(pⁿ − pⁿ⁻¹))
    /// or "previous" (pⁿ, the older start). Only the number of CG iterations
    /// depends on it; the solve stops at the same tolerance either way.
    #[serde(default)]
    pub pressure_guess: PressureGuess,
}

/// `[fluid] pressure_guess`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PressureGuess {
    #[default]
    Extrapolated,
    Previous,
}

/// The `[fluid] pressure_rtol` a scene may ask for. Below 10⁻¹² the f64 recurrences stall; above
/// 10⁻³ the velocity is no longer divergence-free to a useful degree.
pub const PRESSURE_RTOL_RANGE: (f64, f64) = (1e-12, 1e-3);

/// `[fluid] precision`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F64,
    F32,
}

fn default_rho() -> f64 {
    1.0
}
fn default_mu() -> f64 {
    0.04
}
impl Default for FluidSpec {
    fn default() -> Self {
        FluidSpec { rho: 1.0, mu: 0.04, upwind: 0.0, precision: Precision::F64, penalty_rate: None, pressure_rtol: None, pressure_guess: PressureGuess::Extrapolated }
    }
}

/// `[output]`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// CSV row every this many steps.
    #[serde(default = "default_every")]
    pub every: u64,
    /// Slice metrics every this many steps.
    #[serde(default = "default_metrics_every")]
    pub metrics_every: u64,
    /// VTK snapshots at these times (s).
    #[serde(default)]
    pub vtk_times: Vec<f64>,
    #[serde(default = "yes")]
    pub plots: bool,
    /// Write `checkpoint.bin` every this many seconds of wall time and at the end (0: never);
    /// `cusp run --resume` continues from it (`scene::checkpoint`).
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: f64,
}
fn default_checkpoint_every() -> f64 {
    600.0
}

fn default_every() -> u64 {
    10
}
fn default_metrics_every() -> u64 {
    50
}
impl Default for OutputSpec {
    fn default() -> Self {
        OutputSpec { every: 10, metrics_every: 50, vtk_times: Vec::new(), plots: true, checkpoint_every: default_checkpoint_every() }
    }
}

impl OutputSpec {
    pub fn check(&self, origin: &str) -> Result<()> {
        let err = |m: String| Error::Scene { file: origin.to_string(), message: m };
        for (k, v) in [("output.every", self.every), ("output.metrics_every", self.metrics_every)] {
            if v == 0 {
                return Err(err(format!("`{k}` = 0: give a number of steps ≥ 1 between rows")));
            }
        }
        if let Some(t) = self.vtk_times.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
            return Err(err(format!("`output.vtk_times` holds {t}: give simulated times ≥ 0 s")));
        }
        let c = self.checkpoint_every;
        if !(c.is_finite() && c >= 0.0) {
            return Err(Error::Scene { file: origin.to_string(), message: format!("`output.checkpoint_every` = {c}: give seconds of wall time between checkpoints (≥ 0; 0 = never)") });
        }
        Ok(())
    }
}

impl CirculationSpec {
    pub fn check(&self, origin: &str) -> Result<()> {
        if self.model.trim().is_empty() {
            return Err(Error::Scene { file: origin.to_string(), message: "`circulation.model` is empty: give a model file relative to the scene (.toml lpn model, .json svZeroD model or .fmu), e.g. \"../lpn/models/default_circulation.toml\"".into() });
        }
        Ok(())
    }
}

impl TimeSpec {
    pub fn check(&self, origin: &str) -> Result<()> {
        let err = |m: String| Error::Scene { file: origin.to_string(), message: m };
        if let DtSpec::Seconds(d) = self.dt {
            if !(d.is_finite() && d > 0.0) {
                return Err(err(format!("`time.dt` = {d}: give \"auto\" or a positive number of seconds")));
            }
        }
        for (k, v) in [("time.period", self.period), ("time.beats", self.beats), ("time.u_ref", self.u_ref)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(format!("`{k}` = {v}: must be positive")));
            }
        }
        if !(self.dt_safety > 0.0 && self.dt_safety <= 1.0) {
            return Err(err(format!("`time.dt_safety` = {}: must lie in (0, 1]", self.dt_safety)));
        }
        if let Some(f) = self.dt_floor {
            if !(f.is_finite() && f >= 1e-9) {
                return Err(err(format!("`time.dt_floor` = {f}: give the smallest time step in seconds the run may fall to (≥ 1e-9 s, at most the starting Δt), or leave it out for 1/16 of the starting Δt")));
            }
        }
        Ok(())
    }

    pub fn dt_choice(&self) -> DtChoice {
        match self.dt {
            DtSpec::Seconds(d) => DtChoice::Fixed(d),
            DtSpec::Word(AutoWord::Auto) => DtChoice::Auto { safety: self.dt_safety, u_ref: self.u_ref, power: self.dt_estimate == DtEstimate::Power },
        }
    }
}

/// The options of [`run`] from the shared sections.
pub fn run_options(time: &TimeSpec, circulation: &CirculationSpec, output: &OutputSpec, progress: bool) -> RunOptions {
    RunOptions {
        dt: time.dt_choice(),
        period: time.period,
        beats: time.beats,
        every: output.every.max(1),
        metrics_every: output.metrics_every.max(1),
        vtk_times: output.vtk_times.clone(),
        plots: output.plots,
        progress,
        max_steps: None,
        coupling: match circulation.coupling {
            Coupling::Explicit => Scheme::Explicit,
            Coupling::Implicit => Scheme::Implicit(implicit_3d()),
        },
        checkpoint_every: (output.checkpoint_every > 0.0).then_some(output.checkpoint_every),
        resume: false,
        policy: PolicyOptions { floor: time.dt_floor, ..PolicyOptions::default() },
    }
}

/// A port on `side` made of the boundary faces listed in a vessel patch.
pub fn patch_faces_predicate(grid: &Grid, patch: &crate::vessel::Patch) -> impl Fn([f64; 3]) -> bool {
    let side = crate::grid::Side { axis: patch.axis, high: patch.high };
    let [ta, tb] = side.tangential();
    let set: std::collections::HashSet<(usize, usize)> = patch.faces.iter().map(|f| (f[ta], f[tb])).collect();
    let g = *grid;
    move |x: [f64; 3]| {
        let i = ((x[ta] - g.origin[ta]) / g.h).floor();
        let j = ((x[tb] - g.origin[tb]) / g.h).floor();
        i >= 0.0 && j >= 0.0 && set.contains(&(i as usize, j as usize))
    }
}

// ---------------------------------------------------------------------------------------------
// The circulation: in process, or a separate `cusp lpn serve` process over Zenoh; recorded.

/// Couple `a` to the circulation in `model` by `transport`, recording every exchange to
/// `<out>/exchanges.mcap` when `record` (and `out`) are set. `scene_file` is attached to the
/// recording.
pub fn run_coupled<T: Real>(a: &mut Assembly<T>, model: &Path, transport: Transport, record: bool, scene_file: Option<&Path>, opts: &RunOptions, out: Option<&Path>) -> Result<FsiSummary> {
    use crate::coupling::recorder::{Dyn, RecorderOptions};
    let scene_name = a.name.clone();
    let scheme_name = opts.coupling.name();
    let recorder_opts = move |transport: &str| -> Result<RecorderOptions> {
        // Every exchange flushed: a killed run loses none (docs/protocol.md §6), for ≈ 20 µs a
        // step against the milliseconds of a 3D step.
        let mut o = RecorderOptions::default();
        o.metadata.insert("scene".into(), scene_name.clone());
        o.metadata.insert("transport".into(), transport.into());
        o.metadata.insert("scheme".into(), scheme_name.into());
        o = o.attach_model(model)?;
        if let Some(s) = scene_file {
            o = o.attach_file("scene", s)?;
        }
        Ok(o)
    };
    let resume = match (opts.resume, out) {
        (false, _) => None,
        (true, Some(o)) => Some(Checkpoint::read(&o.join(checkpoint::FILE))?),
        (true, None) => return Err(Error::Usage("resuming a run needs its output directory (-o DIR)".into())),
    };
    match transport {
        Transport::InProcess => {
            let circ = crate::coupling::load_circulation(model)?;
            let opts = &fit_to_circulation(circ.as_ref(), opts)?;
            match (record, out) {
                (true, Some(o)) => {
                    std::fs::create_dir_all(o).map_err(|e| Error::io(o, e))?;
                    let path = o.join("exchanges.mcap");
                    let mut rec = recorder(&path, Dyn(circ), recorder_opts("in_process")?, resume.as_ref())?;
                    let mut s = run_from(a, &mut rec, opts, out, resume)?;
                    rec.finish()?;
                    s.files.push(path);
                    Ok(s)
                }
                _ => {
                    let mut circ = circ;
                    run_from(a, circ.as_mut(), opts, out, resume)
                }
            }
        }
        Transport::Zenoh => run_zenoh(a, model, record, opts, out, recorder_opts, resume),
    }
}

/// `opts` as far as `circ` can follow them: a circulation that cannot roll back refuses implicit
/// coupling and resuming (both restore it) with the reason, and runs without checkpoints (a
/// checkpoint is a snapshot to restore), which is said once on stderr.
fn fit_to_circulation(circ: &dyn Circulation, opts: &RunOptions) -> Result<RunOptions> {
    crate::coupling::scheme::check_scheme(circ, opts.coupling)?;
    let mut o = opts.clone();
    if let Err(e) = circ.can_roll_back() {
        let why = crate::coupling::scheme::no_rollback_text(&e);
        if o.resume {
            return Err(Error::Coupling(format!("resuming restores the circulation to the checkpoint's snapshot, but {why}")));
        }
        if o.checkpoint_every.take().is_some() {
            eprintln!("note: no checkpoints in this run: {why}");
        }
    }
    Ok(o)
}

/// A new recording, or the continuation of the one a checkpoint was taken in.
fn recorder<C: Circulation>(path: &Path, circ: C, ropts: crate::coupling::RecorderOptions, resume: Option<&Checkpoint>) -> Result<crate::coupling::Recorder<C>> {
    match resume {
        None => crate::coupling::Recorder::create(path, circ, ropts),
        Some(ck) => crate::coupling::Recorder::resume(path, circ, ropts, ck.books.exchanges),
    }
}

#[cfg(feature = "bus")]
fn run_zenoh<T: Real>(
    a: &mut Assembly<T>,
    model: &Path,
    record: bool,
    opts: &RunOptions,
    out: Option<&Path>,
    recorder_opts: impl Fn(&str) -> Result<crate::coupling::RecorderOptions>,
    resume: Option<Checkpoint>,
) -> Result<FsiSummary> {
    use crate::coupling::bus::{self, BusOptions};
    use std::time::Duration;
    // A free loopback port for the circulation to listen on.
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map_err(|e| Error::Coupling(format!("no free loopback port: {e}")))?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let prefix = format!("cusp/run{}", std::process::id());
    let exe = std::env::current_exe().map_err(|e| Error::Coupling(format!("cannot find the cusp executable to start the circulation: {e}")))?;
    // Tied to this process by pid, not by an idle timeout: a run starved of CPU (or one whose
    // first steps are slow) must not lose its circulation. The child also exits when this
    // side's liveliness token goes, and is killed below if it outlives the run.
    let parent = std::process::id().to_string();
    let mut cmd = std::process::Command::new(&exe);
    cmd.args(["lpn", "serve"]).arg(model).args(["--listen", &endpoint, "--prefix", &prefix, "--parent-pid", &parent, "--quiet"]).stdin(std::process::Stdio::null());
    // Watched while it starts: a model that fails to load ends the child at once, and that is
    // reported with its own words within the next `hello` try, not after the connect timeout.
    let mut child = bus::ServedChild::spawn(cmd, &format!("`cusp lpn serve {}`", model.display()))?;
    let result = (|| -> Result<FsiSummary> {
        let bo = BusOptions::client(&prefix, Vec::new(), vec![endpoint.clone()]);
        let coupling = |e: lpn::protocol::ProtocolError| Error::Coupling(e.to_string());
        let remote = bus::connect_watching(&bo, "cusp run", Duration::from_secs(30), Duration::from_secs(30), &mut || child.check()).map_err(coupling)?;
        eprintln!("circulation: separate process (pid {}) over {}", child.id(), remote.describe());
        let opts = &fit_to_circulation(&remote, opts)?;
        match (record, out) {
            (true, Some(o)) => {
                std::fs::create_dir_all(o).map_err(|e| Error::io(o, e))?;
                let path = o.join("exchanges.mcap");
                let mut rec = recorder(&path, remote, recorder_opts("zenoh")?, resume.as_ref())?;
                let r = run_from(a, &mut rec, opts, out, resume);
                let (mut remote, _) = rec.finish()?;
                let _ = remote.shutdown("run finished");
                let mut s = r?;
                s.files.push(path);
                Ok(s)
            }
            _ => {
                let mut remote = remote;
                let r = run_from(a, &mut remote, opts, out, resume);
                let _ = remote.shutdown("run finished");
                r
            }
        }
    })();
    // A circulation that died mid-run explains the error its absence caused.
    let result = result.map_err(|e| child.explain(e));
    // The server exits after `shutdown`; make sure it is gone either way.
    child.finish(Duration::from_secs(5));
    result
}

#[cfg(not(feature = "bus"))]
fn run_zenoh<T: Real>(
    _a: &mut Assembly<T>,
    _model: &Path,
    _record: bool,
    _opts: &RunOptions,
    _out: Option<&Path>,
    _recorder_opts: impl Fn(&str) -> Result<crate::coupling::RecorderOptions>,
    _resume: Option<Checkpoint>,
) -> Result<FsiSummary> {
    Err(Error::Usage("the circulation over Zenoh needs the `bus` feature; rebuild with default features or run with --in-process".into()))
}

/// `n` rounded up to a multiple of 8 (the pressure multigrid coarsens by halving).
pub fn round_up8(n: usize) -> usize {
    n.div_ceil(8) * 8
}

/// The box grown to multiples of 8 cells per axis, keeping its x+ and z+ faces (inlet and
/// outlet) in place and its y-centre.
pub fn multigrid_friendly(g: Grid) -> Grid {
    let n = g.n.map(round_up8);
    let e = g.extent();
    let h = g.h;
    let origin = [g.origin[0] + e[0] - n[0] as f64 * h, g.origin[1] + 0.5 * e[1] - 0.5 * n[1] as f64 * h, g.origin[2] + e[2] - n[2] as f64 * h];
    Grid::new(n, h, origin)
}

/// A target-point-only structure without the points closer than `clearance` to a box face (or
/// outside the box). Returns the structure and the number dropped. Structures with links or
/// springs are returned unchanged.
pub fn clip_targets(s: &Structure, grid: &Grid, clearance: f64) -> (Structure, usize) {
    if !s.links.is_empty() || !s.springs.is_empty() {
        return (s.clone(), 0);
    }
    let e = grid.extent();
    let inside = |p: &[f64; 3]| (0..3).all(|a| p[a] >= grid.origin[a] + clearance && p[a] <= grid.origin[a] + e[a] - clearance);
    let mut out = Structure { name: s.name.clone(), ..Default::default() };
    let mut new_index = vec![u32::MAX; s.points.len()];
    for (i, p) in s.points.iter().enumerate() {
        if inside(p) {
            new_index[i] = out.points.len() as u32;
            out.points.push(*p);
        }
    }
    for t in &s.targets {
        let ni = new_index[t.point as usize];
        if ni != u32::MAX {
            out.targets.push(crate::structure::Target { point: ni, ..*t });
        }
    }
    let dropped = s.points.len() - out.points.len();
    (out, dropped)
}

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

mod circulation;
mod run;
mod spec;
mod summary;

pub use circulation::run_coupled;
pub use run::{run, run_from, Failed};
pub use spec::*;
pub use summary::{peak_rss_mib, FsiSummary};

use crate::coupling::scheme::{Implicit, Scheme};
use crate::error::{Error, Result};
use crate::fluid::{FluidSolver, Penalties, Real};
use crate::grid::Grid;
use crate::ib::{IbParams, IbSystem};
use crate::metrics::Slice;
use crate::scene::dt_policy::{self, PolicyOptions};
use crate::structure::Structure;
use lpn::PortInfo;
use std::path::{Path, PathBuf};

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
    /// The fluid's ports (name, kind), in its order: the boundaries the coupling sees.
    ports: Vec<PortInfo>,
}

impl<T: Real> Assembly<T> {
    /// An assembly of these parts, with no prescribed change.
    pub fn new(name: String, ib: IbSystem<T>, probes: Vec<(String, [f64; 3])>, slices: Vec<Slice>, valve_ring: Option<Slice>, built: Vec<String>) -> Assembly<T> {
        let ports = ib.fluid().ports().into_iter().map(|(name, kind)| PortInfo { name, kind }).collect();
        Assembly { name, ib, probes, slices, valve_ring, built, prescribed: None, ports }
    }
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

    /// The circulation model file; the scene file itself when ports have their own models (it
    /// is then read as a circulation, `coupling::compose`).
    fn model_path(&self) -> PathBuf {
        if !self.circulation().table().composed() {
            self.base_dir().join(&self.circulation().model)
        } else {
            PathBuf::from(self.origin())
        }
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
            return Err(Error::Usage(format!(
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
    /// Start the circulation from an earlier run's state (`coupling::start`) instead of its
    /// model's initial condition.
    pub circulation_start: Option<crate::coupling::start::StartState>,
}

/// The implicit scheme's settings for the 3D loop: 0.1 dyn/cm² (7.5·10⁻⁵ mmHg) absolute and
/// 10⁻⁹ relative. The pressure solve's tolerance leaves a jitter of about 10⁻⁸ of the flow
/// in what the circulation sees, so the library default of 10⁻³ dyn/cm² can sit below what the
/// 3D side can resolve.
pub fn implicit_3d() -> Implicit {
    Implicit { tol_abs: 0.1, tol_rel: 1e-9, ..Implicit::default() }
}

fn out_err(path: &Path, e: std::io::Error) -> Error {
    Error::io(path, e)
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

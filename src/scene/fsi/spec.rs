//! The scene-file sections shared by the 3D kinds: grid, time, circulation, fluid, output.

use super::{implicit_3d, DtChoice, RunOptions};
use crate::coupling::scheme::Scheme;
use crate::error::{Error, Result};
use crate::scene::dt_policy::PolicyOptions;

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
    /// Fraction of the stable estimate used by `dt = "auto"`: a number in (0, 1], or
    /// `"measured"` (with `dt_estimate = "power"`): the rung's safety from the measured
    /// stability boundary ([`crate::scene::dt_policy::measured_safety`]).
    #[serde(default)]
    pub dt_safety: Safety,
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

/// `time.dt_safety`: a number, or `"measured"`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Safety {
    Fixed(f64),
    /// The per-rung safety of [`crate::scene::dt_policy::measured_safety`].
    Measured,
}

impl Default for Safety {
    fn default() -> Self {
        Safety::Fixed(0.5)
    }
}

impl Safety {
    /// The safety factor at spacing `dx` (cm).
    pub fn at(self, dx: f64) -> f64 {
        match self {
            Safety::Fixed(s) => s,
            Safety::Measured => crate::scene::dt_policy::measured_safety(dx),
        }
    }
}

impl<'de> serde::Deserialize<'de> for Safety {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Safety, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Safety;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "`time.dt_safety` as a number in (0, 1] or \"measured\"")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<Safety, E> {
                match v {
                    "measured" => Ok(Safety::Measured),
                    _ => Err(E::custom(format!("`time.dt_safety` = \"{v}\": give a number in (0, 1] (e.g. 0.5) or \"measured\" (the rung's safety from the measured stability boundary)"))),
                }
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<Safety, E> {
                Ok(Safety::Fixed(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<Safety, E> {
                Ok(Safety::Fixed(v as f64))
            }
        }
        d.deserialize_any(V)
    }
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
    /// An lpn model file (.toml), svZeroD (.json) or FMU, relative to the scene file: the model
    /// of every port without its own `[circulation.port.<name>]` (empty when each has one).
    #[serde(default)]
    pub model: String,
    /// A running circulation instead of `model` (`coupling::attach`): nothing is started.
    #[serde(default)]
    pub peer: Option<crate::coupling::attach::Peer>,
    /// `[circulation.port.<name>]`: a port's own model, an FMU's variables mapped
    /// (`coupling::compose`).
    #[serde(default)]
    pub port: std::collections::BTreeMap<String, crate::coupling::compose::PortSource>,
    #[serde(default = "default_transport")]
    pub transport: Transport,
    /// Record every exchange to `exchanges.mcap` in the output directory.
    #[serde(default = "yes")]
    pub record: bool,
    /// `explicit` (the paper's: the 3D step sees the pressures of the step before) or
    /// `implicit` (pressures and flows agree within each step; 2–4 tries per step).
    #[serde(default)]
    pub coupling: Coupling,
    /// Where the circulation's state at t = 0 comes from: `"model"` (its own initial condition
    /// and start-up ramp) or `{ run = "DIR", beat = N }`, the state an earlier run's circulation
    /// was in at the end of its beat N (`coupling::start`).
    #[serde(default)]
    pub start: CirculationStart,
}

/// `[circulation] start`.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum CirculationStart {
    /// The model's own initial condition, with its start-up ramp if it has one.
    #[default]
    Model,
    /// The state of an earlier run's circulation at the end of its beat `beat` (its last
    /// complete beat when `None`), recovered from that run's recording. `dir` is the run's
    /// output directory, relative to the scene file's directory unless absolute.
    Run { dir: std::path::PathBuf, beat: Option<u32> },
}

impl<'de> serde::Deserialize<'de> for CirculationStart {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<CirculationStart, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct FromRun {
            run: std::path::PathBuf,
            #[serde(default)]
            beat: Option<u32>,
        }
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = CirculationStart;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "`circulation.start` as \"model\" or {{ run = \"DIR\", beat = N }}")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<CirculationStart, E> {
                match v {
                    "model" => Ok(CirculationStart::Model),
                    _ => Err(E::custom(format!(
                        "`circulation.start` = \"{v}\": give \"model\" (the model's own initial condition) or {{ run = \"DIR\", beat = N }} (the state the run in DIR ended its beat N in; N defaults to its last complete beat)"
                    ))),
                }
            }
            fn visit_map<M: serde::de::MapAccess<'de>>(self, map: M) -> std::result::Result<CirculationStart, M::Error> {
                let r = <FromRun as serde::Deserialize>::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
                Ok(CirculationStart::Run { dir: r.run, beat: r.beat })
            }
        }
        d.deserialize_any(V)
    }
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
        crate::coupling::compose::check(&self.table(), origin)
    }

    /// The sources of the circulation: its model or peer and the per-port tables.
    pub fn table(&self) -> crate::coupling::compose::Table {
        crate::coupling::compose::Table { model: self.model.clone(), peer: self.peer.clone(), port: self.port.clone() }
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
        match self.dt_safety {
            Safety::Fixed(s) if !(s > 0.0 && s <= 1.0) => return Err(err(format!("`time.dt_safety` = {s}: must lie in (0, 1], or be \"measured\""))),
            Safety::Measured if self.dt_estimate != DtEstimate::Power => {
                return Err(err("`time.dt_safety` = \"measured\" is measured against the power-iteration estimate: set `time.dt_estimate` = \"power\", or give the safety as a number".into()))
            }
            _ => {}
        }
        if let Some(f) = self.dt_floor {
            if !(f.is_finite() && f >= 1e-9) {
                return Err(err(format!("`time.dt_floor` = {f}: give the smallest time step in seconds the run may fall to (≥ 1e-9 s, at most the starting Δt), or leave it out for 1/16 of the starting Δt")));
            }
        }
        Ok(())
    }

    /// The time-step choice at spacing `dx` (cm).
    pub fn dt_choice(&self, dx: f64) -> DtChoice {
        match self.dt {
            DtSpec::Seconds(d) => DtChoice::Fixed(d),
            DtSpec::Word(AutoWord::Auto) => DtChoice::Auto { safety: self.dt_safety.at(dx), u_ref: self.u_ref, power: self.dt_estimate == DtEstimate::Power },
        }
    }
}

/// The options of [`run`] from the shared sections.
pub fn run_options(time: &TimeSpec, dx: f64, circulation: &CirculationSpec, output: &OutputSpec, progress: bool) -> RunOptions {
    RunOptions {
        dt: time.dt_choice(dx),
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
        circulation_start: None,
    }
}

//! One FMU instance: the FMI state machine, the logger, value dispatch through the variable
//! table, co-simulation stepping, the model-exchange ODE view and FMU state snapshots.
//!
//! This is shared by the FMI 2 and FMI 3 ABIs (`fmi2.rs`, `fmi3.rs`), which only translate
//! C arguments. State machine (both versions; names are FMI 3's where they differ):
//!
//! ```text
//!   instantiate ──▶ Instantiated ──enterInitializationMode──▶ InitializationMode
//!                                                                 │ exitInitializationMode
//!                       ┌─────────────── co-simulation ◀──────────┴──────▶ model exchange ─┐
//!                       ▼                                                                   ▼
//!                  StepComplete ⟲ doStep                 EventMode ⇄ ContinuousTimeMode
//!                       └──────────────▶ terminate ──▶ Terminated ◀───────────────────────┘
//!   reset: any state ──▶ Instantiated          a model failure ──▶ Error (reset or setFMUState)
//! ```
//!
//! A call out of order returns `Error` with a message naming the state and the states where
//! the call is allowed, and leaves the instance as it was.
//!
//! Co-simulation time is integer nanoseconds: `doStep(t, h)` must have `t·1e9` equal to the
//! instance's time (within 0.5 ns + 1e-9 relative, for importers that accumulate `t += h`),
//! and advances it by `round(h·1e9)` ns through one
//! `Circulation::advance`, so an importer stepping at the native step gets the native numbers
//! bit for bit. Outputs are the pressures at the end of the last step (as in the native
//! coupling); an input set now acts over the next step.

use crate::error::{FmuError, Result};
use crate::model::{self, FmuModel};
use crate::vars::{Role, VariableTable};
use crate::xml::FmiVersion;
use lpn::units::s_to_ns;
use lpn::Snapshot;
use std::ffi::{c_char, c_int, c_void, CString};
use std::path::{Path, PathBuf};

/// FMI status codes (identical numbering in FMI 2 and FMI 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(i32)]
pub enum Status {
    Ok = 0,
    Warning = 1,
    Discard = 2,
    Error = 3,
    Fatal = 4,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    CoSimulation,
    ModelExchange,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Instantiated,
    Initialization,
    StepComplete,
    EventMode,
    ContinuousTime,
    Terminated,
    Error,
    Fatal,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Instantiated => "Instantiated",
            Mode::Initialization => "InitializationMode",
            Mode::StepComplete => "StepMode (step complete)",
            Mode::EventMode => "EventMode",
            Mode::ContinuousTime => "ContinuousTimeMode",
            Mode::Terminated => "Terminated",
            Mode::Error => "Error",
            Mode::Fatal => "Fatal",
        }
    }
    fn to_u8(self) -> u8 {
        self as u8
    }
    fn from_u8(b: u8) -> Option<Mode> {
        use Mode::*;
        [Instantiated, Initialization, StepComplete, EventMode, ContinuousTime, Terminated, Error, Fatal].get(b as usize).copied()
    }
}

/// The FMI 2 logger: `printf`-style and variadic. We always pass a message without `%`
/// directives (a `%` in the text is doubled).
pub type Fmi2Logger =
    unsafe extern "C" fn(env: *mut c_void, instance_name: *const c_char, status: c_int, category: *const c_char, message: *const c_char, ...);
/// The FMI 3 logger.
pub type Fmi3Logger = unsafe extern "C" fn(env: *mut c_void, status: c_int, category: *const c_char, message: *const c_char);

#[derive(Debug, Clone)]
pub enum Logger {
    None,
    Fmi2 { cb: Fmi2Logger, env: *mut c_void, name: CString },
    Fmi3 { cb: Fmi3Logger, env: *mut c_void },
}

fn c_text(s: &str) -> CString {
    CString::new(s.replace('\0', " ")).unwrap_or_default()
}

impl Logger {
    pub fn log(&self, status: Status, category: &str, message: &str) {
        let cat = c_text(category);
        match self {
            Logger::None => {}
            Logger::Fmi2 { cb, env, name } => {
                let msg = c_text(&message.replace('%', "%%"));
                // SAFETY: the importer gave us this callback and environment for the lifetime
                // of the instance; all strings are NUL-terminated and outlive the call.
                unsafe { cb(*env, name.as_ptr(), status as c_int, cat.as_ptr(), msg.as_ptr()) }
            }
            Logger::Fmi3 { cb, env } => {
                let msg = c_text(message);
                // SAFETY: as above.
                unsafe { cb(*env, status as c_int, cat.as_ptr(), msg.as_ptr()) }
            }
        }
    }
}

fn category(status: Status) -> &'static str {
    match status {
        Status::Ok => "logCalls",
        Status::Warning | Status::Discard => "logStatusWarning",
        Status::Error => "logStatusError",
        Status::Fatal => "logStatusFatal",
    }
}

/// Model-exchange event information (`fmi2EventInfo` / the out-arguments of
/// `fmi3UpdateDiscreteStates`). This FMU has no events: everything is false.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EventInfo {
    pub new_discrete_states_needed: bool,
    pub terminate_simulation: bool,
    pub nominals_changed: bool,
    pub values_changed: bool,
    pub next_event_time: Option<f64>,
}

/// A saved FMU state (`fmi2FMUstate` / `fmi3FMUState`).
#[derive(Debug, Clone, PartialEq)]
pub struct FmuState {
    mode: Mode,
    initialized: bool,
    t_ns: i64,
    t_me: f64,
    flows: Vec<f64>,
    params: Vec<f64>,
    pressures: Vec<f64>,
    snapshot: Snapshot,
}

const STATE_MAGIC: &[u8; 8] = b"CUSPFMU1";

impl FmuState {
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut o = Vec::new();
        o.extend_from_slice(STATE_MAGIC);
        o.push(self.mode.to_u8());
        o.push(self.initialized as u8);
        o.extend_from_slice(&self.t_ns.to_le_bytes());
        o.extend_from_slice(&self.t_me.to_le_bytes());
        for v in [&self.flows, &self.params, &self.pressures] {
            o.extend_from_slice(&(v.len() as u64).to_le_bytes());
            for x in v.iter() {
                o.extend_from_slice(&x.to_le_bytes());
            }
        }
        let s = self.snapshot.to_bytes();
        o.extend_from_slice(&(s.len() as u64).to_le_bytes());
        o.extend_from_slice(&s);
        o
    }

    pub fn from_bytes(b: &[u8]) -> Result<FmuState> {
        let bad = |m: &str| FmuError::BadArgument { arg: "serializedState", reason: format!("not a cusp FMU state: {m}") };
        let mut pos = 0usize;
        let mut take = |n: usize| -> Result<&[u8]> {
            let end = pos.checked_add(n).filter(|&e| e <= b.len()).ok_or_else(|| bad("buffer too short"))?;
            let s = &b[pos..end];
            pos = end;
            Ok(s)
        };
        if take(8)? != STATE_MAGIC {
            return Err(bad("missing CUSPFMU1 magic"));
        }
        let mode = Mode::from_u8(take(1)?[0]).ok_or_else(|| bad("mode byte out of range"))?;
        let initialized = take(1)?[0] != 0;
        let mut w8 = [0u8; 8];
        w8.copy_from_slice(take(8)?);
        let t_ns = i64::from_le_bytes(w8);
        w8.copy_from_slice(take(8)?);
        let t_me = f64::from_le_bytes(w8);
        let mut vecs: [Vec<f64>; 3] = Default::default();
        for v in vecs.iter_mut() {
            w8.copy_from_slice(take(8)?);
            let n = u64::from_le_bytes(w8) as usize;
            if n > b.len() / 8 {
                return Err(bad("vector length out of range"));
            }
            for _ in 0..n {
                w8.copy_from_slice(take(8)?);
                v.push(f64::from_le_bytes(w8));
            }
        }
        w8.copy_from_slice(take(8)?);
        let n = u64::from_le_bytes(w8) as usize;
        let snapshot = Snapshot::from_bytes(take(n)?)?;
        let [flows, params, pressures] = vecs;
        Ok(FmuState { mode, initialized, t_ns, t_me, flows, params, pressures, snapshot })
    }
}

pub struct Instance {
    pub name: String,
    pub version: FmiVersion,
    pub kind: Kind,
    pub logger: Logger,
    pub logging_on: bool,
    model_file: PathBuf,
    model: Box<dyn FmuModel>,
    pub table: VariableTable,
    pub mode: Mode,
    start_ns: i64,
    initialized: bool,
    /// Co-simulation time, ns.
    t_ns: i64,
    /// Model-exchange time, s (the importer's integrator sets it freely).
    t_me: f64,
    flows: Vec<f64>,
    params: Vec<f64>,
    /// Co-simulation outputs: pressures at `t_ns`.
    pressures: Vec<f64>,
}

/// Turn FMI 2's `fmuResourceLocation` (a `file:` URI) or FMI 3's `resourcePath` (a path)
/// into a path.
pub fn resource_dir(location: &str) -> Result<PathBuf> {
    let loc = location.trim();
    if loc.is_empty() {
        return Err(FmuError::Resource("the resource location is empty; expected the FMU's resources folder".into()));
    }
    let path = if let Some(rest) = loc.strip_prefix("file://") {
        // file:///abs, file://localhost/abs
        let rest = rest.strip_prefix("localhost").unwrap_or(rest);
        percent_decode(rest)?
    } else if let Some(rest) = loc.strip_prefix("file:") {
        percent_decode(rest)?
    } else if loc.contains("://") {
        return Err(FmuError::Resource(format!("resource location `{loc}` is not a file: URI or a path")));
    } else {
        loc.to_string()
    };
    Ok(PathBuf::from(path))
}

fn percent_decode(s: &str) -> Result<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = s.get(i + 1..i + 3).and_then(|h| u8::from_str_radix(h, 16).ok());
            match hex {
                Some(v) => out.push(v),
                None => return Err(FmuError::Resource(format!("bad percent escape in resource URI `{s}`"))),
            }
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).map_err(|_| FmuError::Resource(format!("resource URI `{s}` is not UTF-8")))
}

/// The model file inside the resources folder.
pub const MODEL_FILE: &str = "model.toml";

const ANY_AFTER_INIT: &str = "InitializationMode, StepMode, EventMode, ContinuousTimeMode, Terminated";

impl Instance {
    /// Load the model from `<resources>/model.toml`, rebuild the variable table and check it
    /// against the importer's token.
    pub fn new(name: &str, version: FmiVersion, kind: Kind, resource_location: &str, token: &str, logger: Logger, logging_on: bool) -> Result<Instance> {
        let dir = resource_dir(resource_location)?;
        if !dir.is_dir() {
            return Err(FmuError::Resource(format!(
                "resources folder {} (from `{resource_location}`) does not exist",
                dir.display()
            )));
        }
        let model_file = dir.join(MODEL_FILE);
        let bytes = std::fs::read(&model_file).map_err(|e| {
            FmuError::Resource(format!("cannot read the model file {}: {e}", model_file.display()))
        })?;
        let loaded = model::load(&model_file)?;
        let table = VariableTable::from_model(loaded.model.as_ref());
        let expected = table.token(version.as_str(), &bytes);
        if token != expected {
            return Err(FmuError::Token { expected, got: token.to_string() });
        }
        let mut inst = Instance {
            name: name.to_string(),
            version,
            kind,
            logger,
            logging_on,
            model_file,
            model: loaded.model,
            table,
            mode: Mode::Instantiated,
            start_ns: 0,
            initialized: false,
            t_ns: 0,
            t_me: 0.0,
            flows: Vec::new(),
            params: Vec::new(),
            pressures: Vec::new(),
        };
        inst.fresh_values();
        Ok(inst)
    }

    fn fresh_values(&mut self) {
        self.flows = vec![0.0; self.table.n_ports];
        self.pressures = vec![0.0; self.table.n_ports];
        self.params = self.model.parameter_table().iter().map(|p| p.value).collect();
        self.initialized = false;
        self.start_ns = 0;
        self.t_ns = 0;
        self.t_me = 0.0;
    }

    pub fn log(&self, status: Status, message: &str) {
        if status >= Status::Warning || self.logging_on {
            self.logger.log(status, category(status), message);
        }
    }

    /// Report a failed call: log it and decide the status and the resulting state.
    pub fn fail(&mut self, function: &str, e: &FmuError) -> Status {
        self.log(Status::Error, &format!("{function}: {e}"));
        if let FmuError::Lpn(lpn::LpnError::NewtonFailed { .. }) = e {
            // The model state is no longer a solution: only reset or a saved state help.
            self.mode = Mode::Error;
        }
        Status::Error
    }

    fn require(&self, function: &'static str, ok: &[Mode], allowed: &'static str) -> Result<()> {
        if ok.contains(&self.mode) {
            Ok(())
        } else {
            Err(FmuError::IllegalCall { function, state: self.mode.as_str(), allowed })
        }
    }

    fn require_kind(&self, function: &'static str, kind: Kind) -> Result<()> {
        if self.kind == kind {
            Ok(())
        } else {
            Err(FmuError::Unsupported(format!(
                "{function} is a {} function, but this instance was instantiated for {}",
                kind_name(kind),
                kind_name(self.kind)
            )))
        }
    }

    // ---- life cycle -------------------------------------------------------------------

    pub fn setup_experiment(&mut self, start_s: f64) -> Result<Status> {
        self.require("setupExperiment", &[Mode::Instantiated], "Instantiated")?;
        if !start_s.is_finite() {
            return Err(FmuError::BadArgument { arg: "startTime", reason: format!("{start_s} is not finite") });
        }
        self.start_ns = s_to_ns(start_s);
        Ok(Status::Ok)
    }

    pub fn enter_initialization(&mut self, start_s: Option<f64>) -> Result<Status> {
        self.require("enterInitializationMode", &[Mode::Instantiated], "Instantiated")?;
        if let Some(t) = start_s {
            if !t.is_finite() {
                return Err(FmuError::BadArgument { arg: "startTime", reason: format!("{t} is not finite") });
            }
            self.start_ns = s_to_ns(t);
        }
        self.mode = Mode::Initialization;
        self.initialized = false;
        Ok(Status::Ok)
    }

    /// Initialise the model at the start time if parameters changed since (or never done).
    fn ensure_initialized(&mut self) -> Result<()> {
        if !self.initialized {
            let p = self.model.initialize(self.start_ns)?;
            check_finite("initialize", &p)?;
            self.pressures = p;
            self.t_ns = self.start_ns;
            self.t_me = lpn::units::ns_to_s(self.start_ns);
            self.initialized = true;
        }
        Ok(())
    }

    pub fn exit_initialization(&mut self) -> Result<Status> {
        self.require("exitInitializationMode", &[Mode::Initialization], "InitializationMode")?;
        self.ensure_initialized()?;
        self.mode = match self.kind {
            Kind::CoSimulation => Mode::StepComplete,
            Kind::ModelExchange => Mode::EventMode,
        };
        Ok(Status::Ok)
    }

    pub fn terminate(&mut self) -> Result<Status> {
        self.require(
            "terminate",
            &[Mode::StepComplete, Mode::EventMode, Mode::ContinuousTime, Mode::Error],
            "StepMode, EventMode, ContinuousTimeMode, Error",
        )?;
        self.mode = Mode::Terminated;
        Ok(Status::Ok)
    }

    pub fn reset(&mut self) -> Result<Status> {
        let loaded = model::load(&self.model_file)?;
        self.model = loaded.model;
        self.fresh_values();
        self.mode = Mode::Instantiated;
        Ok(Status::Ok)
    }

    // ---- values -----------------------------------------------------------------------

    fn lookup(&self, vr: u32) -> Result<&crate::vars::Variable> {
        self.table.get(vr).ok_or_else(|| FmuError::UnknownValueReference {
            vr,
            ty: "Real/Float64",
            valid: self.table.valid_list(),
        })
    }

    pub fn get_real(&mut self, vrs: &[u32], out: &mut [f64]) -> Result<Status> {
        self.require(
            "getReal",
            &[Mode::Initialization, Mode::StepComplete, Mode::EventMode, Mode::ContinuousTime, Mode::Terminated, Mode::Error],
            "InitializationMode, StepMode, EventMode, ContinuousTimeMode, Terminated, Error",
        )?;
        if vrs.len() != out.len() {
            return Err(FmuError::BadArgument { arg: "nValues", reason: format!("{} values for {} value references", out.len(), vrs.len()) });
        }
        if self.mode == Mode::Initialization {
            self.ensure_initialized()?;
        }
        // Model-exchange quantities computed at most once per call.
        let mut me_p: Option<Vec<f64>> = None;
        let mut der: Option<Vec<f64>> = None;
        let mut x: Option<Vec<f64>> = None;
        for (k, &vr) in vrs.iter().enumerate() {
            let role = self.lookup(vr)?.role;
            out[k] = match role {
                Role::Time => match self.kind {
                    Kind::CoSimulation => lpn::units::ns_to_s(self.t_ns),
                    Kind::ModelExchange => self.t_me,
                },
                Role::Flow(i) => self.flows[i],
                Role::Pressure(i) => match self.kind {
                    Kind::CoSimulation => self.pressures[i],
                    Kind::ModelExchange => {
                        if me_p.is_none() {
                            me_p = Some(self.model.port_pressures_at(self.t_me, &self.flows)?);
                        }
                        me_p.as_ref().and_then(|p| p.get(i).copied()).unwrap_or(f64::NAN)
                    }
                },
                Role::Parameter(i) => self.params[i],
                Role::State(i) => {
                    if x.is_none() {
                        x = Some(self.model.states());
                    }
                    x.as_ref().and_then(|x| x.get(i).copied()).unwrap_or(f64::NAN)
                }
                Role::Derivative(i) => {
                    if der.is_none() {
                        der = Some(self.model.derivatives(self.time_s(), &self.flows)?);
                    }
                    der.as_ref().and_then(|d| d.get(i).copied()).unwrap_or(f64::NAN)
                }
            };
            if !out[k].is_finite() {
                let name = self.table.vars[vr as usize].name.clone();
                return Err(FmuError::Lpn(lpn::LpnError::BadInput(format!(
                    "the model produced a non-finite value {} for `{name}` at t = {} s",
                    out[k],
                    self.time_s()
                ))));
            }
        }
        Ok(Status::Ok)
    }

    fn time_s(&self) -> f64 {
        match self.kind {
            Kind::CoSimulation => lpn::units::ns_to_s(self.t_ns),
            Kind::ModelExchange => self.t_me,
        }
    }

    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> Result<Status> {
        self.require(
            "setReal",
            &[Mode::Instantiated, Mode::Initialization, Mode::StepComplete, Mode::EventMode, Mode::ContinuousTime],
            "Instantiated, InitializationMode, StepMode, EventMode, ContinuousTimeMode",
        )?;
        if vrs.len() != values.len() {
            return Err(FmuError::BadArgument { arg: "nValues", reason: format!("{} values for {} value references", values.len(), vrs.len()) });
        }
        // Check everything first so a rejected call changes nothing.
        for (&vr, &value) in vrs.iter().zip(values) {
            let v = self.lookup(vr)?;
            let not = |when, reason| FmuError::NotSettable { name: v.name.clone(), vr, when, reason };
            match v.role {
                Role::Flow(_) => {}
                Role::Parameter(_) => {
                    if !matches!(self.mode, Mode::Instantiated | Mode::Initialization) {
                        return Err(not("after initialisation", "parameters are fixed; set them in Instantiated or InitializationMode (or reset)"));
                    }
                }
                Role::Time => return Err(not("", "time is the independent variable")),
                Role::Pressure(_) => return Err(not("", "it is an output")),
                Role::State(_) => return Err(not("with setReal", "states are computed; in model exchange use setContinuousStates")),
                Role::Derivative(_) => return Err(not("", "derivatives are computed")),
            }
            if !value.is_finite() {
                return Err(FmuError::NonFinite { name: v.name.clone(), vr, value, unit: v.unit.clone() });
            }
        }
        for (&vr, &value) in vrs.iter().zip(values) {
            match self.table.vars[vr as usize].role {
                Role::Flow(i) => self.flows[i] = value,
                Role::Parameter(i) => {
                    let name = self.table.vars[vr as usize].name.clone();
                    self.model.set_param(&name, value)?;
                    self.params[i] = value;
                    self.initialized = false;
                }
                _ => {}
            }
        }
        Ok(Status::Ok)
    }

    // ---- co-simulation ----------------------------------------------------------------

    pub fn do_step(&mut self, t_s: f64, h_s: f64) -> Result<Status> {
        self.require_kind("doStep", Kind::CoSimulation)?;
        self.require("doStep", &[Mode::StepComplete], "StepMode (after exitInitializationMode)")?;
        if !t_s.is_finite() {
            return Err(FmuError::BadArgument { arg: "currentCommunicationPoint", reason: format!("{t_s} is not finite") });
        }
        if !(h_s.is_finite() && h_s > 0.0) {
            return Err(FmuError::BadArgument {
                arg: "communicationStepSize",
                reason: format!("{h_s} s; the step must be positive and finite"),
            });
        }
        // The importer's time is a float, often accumulated (t += h); accept it as the
        // instance's integer time when within half a nanosecond plus 1e-9 relative (1 ns per
        // simulated second: far above accumulated round-off, far below any step).
        let t_ns = s_to_ns(t_s);
        let tol = 0.5 + 1e-9 * (self.t_ns as f64).abs();
        if (t_s * 1e9 - self.t_ns as f64).abs() > tol {
            return Err(FmuError::BadArgument {
                arg: "currentCommunicationPoint",
                reason: format!(
                    "{t_s} s ({t_ns} ns) is not the FMU's time {} s ({} ns); steps must follow each other (roll back with setFMUState)",
                    lpn::units::ns_to_s(self.t_ns),
                    self.t_ns
                ),
            });
        }
        let dt_ns = s_to_ns(h_s);
        if dt_ns <= 0 {
            return Err(FmuError::BadArgument {
                arg: "communicationStepSize",
                reason: format!("{h_s} s rounds to {dt_ns} ns; the smallest step is 1 ns"),
            });
        }
        let p = self.model.advance(self.t_ns, dt_ns, &self.flows)?;
        check_finite("advance", &p)?;
        self.pressures = p;
        self.t_ns += dt_ns;
        Ok(Status::Ok)
    }

    // ---- model exchange ---------------------------------------------------------------

    pub fn enter_event_mode(&mut self) -> Result<Status> {
        self.require_kind("enterEventMode", Kind::ModelExchange)?;
        self.require("enterEventMode", &[Mode::EventMode, Mode::ContinuousTime], "EventMode, ContinuousTimeMode")?;
        self.mode = Mode::EventMode;
        Ok(Status::Ok)
    }

    pub fn new_discrete_states(&mut self) -> Result<EventInfo> {
        self.require_kind("newDiscreteStates", Kind::ModelExchange)?;
        self.require("newDiscreteStates", &[Mode::EventMode], "EventMode")?;
        Ok(EventInfo::default())
    }

    pub fn enter_continuous_time_mode(&mut self) -> Result<Status> {
        self.require_kind("enterContinuousTimeMode", Kind::ModelExchange)?;
        self.require("enterContinuousTimeMode", &[Mode::EventMode], "EventMode")?;
        self.mode = Mode::ContinuousTime;
        Ok(Status::Ok)
    }

    pub fn completed_integrator_step(&mut self) -> Result<Status> {
        self.require_kind("completedIntegratorStep", Kind::ModelExchange)?;
        self.require("completedIntegratorStep", &[Mode::ContinuousTime], "ContinuousTimeMode")?;
        Ok(Status::Ok)
    }

    pub fn set_time(&mut self, t_s: f64) -> Result<Status> {
        self.require_kind("setTime", Kind::ModelExchange)?;
        self.require("setTime", &[Mode::EventMode, Mode::ContinuousTime], "EventMode, ContinuousTimeMode")?;
        if !t_s.is_finite() {
            return Err(FmuError::BadArgument { arg: "time", reason: format!("{t_s} is not finite") });
        }
        self.t_me = t_s;
        Ok(Status::Ok)
    }

    pub fn n_states(&self) -> usize {
        self.table.n_states
    }

    fn check_n(&self, arg: &'static str, n: usize) -> Result<()> {
        if n != self.table.n_states {
            return Err(FmuError::BadArgument { arg, reason: format!("{n}, but the model has {} continuous states", self.table.n_states) });
        }
        Ok(())
    }

    pub fn set_continuous_states(&mut self, x: &[f64]) -> Result<Status> {
        self.require_kind("setContinuousStates", Kind::ModelExchange)?;
        self.require("setContinuousStates", &[Mode::EventMode, Mode::ContinuousTime], "EventMode, ContinuousTimeMode")?;
        self.check_n("nx", x.len())?;
        if let Some((i, v)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            let name = self.model.state_names().get(i).cloned().unwrap_or_default();
            return Err(FmuError::BadArgument { arg: "x", reason: format!("state {i} (`{name}`) = {v} is not finite") });
        }
        self.model.set_states(x)?;
        Ok(Status::Ok)
    }

    pub fn get_continuous_states(&mut self, out: &mut [f64]) -> Result<Status> {
        self.require_kind("getContinuousStates", Kind::ModelExchange)?;
        self.require("getContinuousStates", &[Mode::Initialization, Mode::EventMode, Mode::ContinuousTime, Mode::Terminated, Mode::Error], ANY_AFTER_INIT)?;
        self.check_n("nx", out.len())?;
        if self.mode == Mode::Initialization {
            self.ensure_initialized()?;
        }
        out.copy_from_slice(&self.model.states());
        Ok(Status::Ok)
    }

    pub fn get_derivatives(&mut self, out: &mut [f64]) -> Result<Status> {
        self.require_kind("getDerivatives", Kind::ModelExchange)?;
        self.require("getDerivatives", &[Mode::Initialization, Mode::EventMode, Mode::ContinuousTime, Mode::Terminated, Mode::Error], ANY_AFTER_INIT)?;
        self.check_n("nx", out.len())?;
        if self.mode == Mode::Initialization {
            self.ensure_initialized()?;
        }
        let d = self.model.derivatives(self.t_me, &self.flows)?;
        check_finite("derivatives", &d)?;
        if d.len() != out.len() {
            return Err(FmuError::BadArgument { arg: "nx", reason: format!("the model returned {} derivatives for {} states", d.len(), out.len()) });
        }
        out.copy_from_slice(&d);
        Ok(Status::Ok)
    }

    pub fn get_nominals(&mut self, out: &mut [f64]) -> Result<Status> {
        self.require_kind("getNominalsOfContinuousStates", Kind::ModelExchange)?;
        self.check_n("nx", out.len())?;
        out.fill(1.0);
        Ok(Status::Ok)
    }

    // ---- FMU state --------------------------------------------------------------------

    pub fn get_state(&mut self) -> Result<FmuState> {
        self.require(
            "getFMUState",
            &[Mode::Instantiated, Mode::Initialization, Mode::StepComplete, Mode::EventMode, Mode::ContinuousTime, Mode::Terminated, Mode::Error],
            "any state but Fatal",
        )?;
        Ok(FmuState {
            mode: self.mode,
            initialized: self.initialized,
            t_ns: self.t_ns,
            t_me: self.t_me,
            flows: self.flows.clone(),
            params: self.params.clone(),
            pressures: self.pressures.clone(),
            snapshot: self.model.save(),
        })
    }

    pub fn set_state(&mut self, s: &FmuState) -> Result<Status> {
        self.require(
            "setFMUState",
            &[Mode::Instantiated, Mode::Initialization, Mode::StepComplete, Mode::EventMode, Mode::ContinuousTime, Mode::Terminated, Mode::Error],
            "any state but Fatal",
        )?;
        if s.flows.len() != self.table.n_ports || s.params.len() != self.table.n_params || s.pressures.len() != self.table.n_ports {
            return Err(FmuError::BadArgument {
                arg: "FMUState",
                reason: format!(
                    "state has {} flows, {} parameters; this model has {} ports, {} parameters",
                    s.flows.len(),
                    s.params.len(),
                    self.table.n_ports,
                    self.table.n_params
                ),
            });
        }
        let names: Vec<String> = self.model.parameter_table().into_iter().map(|p| p.name).collect();
        for (i, (&v, name)) in s.params.iter().zip(&names).enumerate() {
            if v.to_bits() != self.params[i].to_bits() {
                self.model.set_param(name, v)?;
            }
        }
        self.params.clone_from(&s.params);
        self.model.restore(&s.snapshot)?;
        self.mode = s.mode;
        self.initialized = s.initialized;
        self.t_ns = s.t_ns;
        self.t_me = s.t_me;
        self.flows.clone_from(&s.flows);
        self.pressures.clone_from(&s.pressures);
        Ok(Status::Ok)
    }
}

fn kind_name(k: Kind) -> &'static str {
    match k {
        Kind::CoSimulation => "co-simulation",
        Kind::ModelExchange => "model exchange",
    }
}

fn check_finite(what: &str, v: &[f64]) -> Result<()> {
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(FmuError::Lpn(lpn::LpnError::BadInput(format!("model {what} returned a non-finite value {x} at port/state {i}"))));
    }
    Ok(())
}

/// Read a C string argument; `None` for a null pointer.
///
/// # Safety
/// `p` must be null or point to a NUL-terminated string.
pub unsafe fn c_str<'a>(p: *const c_char) -> Option<std::borrow::Cow<'a, str>> {
    if p.is_null() {
        None
    } else {
        Some(unsafe { std::ffi::CStr::from_ptr(p) }.to_string_lossy())
    }
}

/// Run an exported function's body on the instance behind `ptr`, with no panic escaping:
/// an `Err` is logged and becomes `Error`; a panic is logged and becomes `Fatal`.
pub fn guard(ptr: *mut c_void, function: &'static str, f: impl FnOnce(&mut Instance) -> Result<Status>) -> c_int {
    if ptr.is_null() {
        return Status::Error as c_int;
    }
    // SAFETY: non-null instance pointers handed to the importer come from Box::into_raw in
    // instantiate and stay valid until freeInstance.
    let inst = unsafe { &mut *(ptr as *mut Instance) };
    if inst.mode == Mode::Fatal {
        inst.log(Status::Fatal, &format!("{function}: the instance is in state Fatal after an internal error; only freeInstance is allowed"));
        return Status::Fatal as c_int;
    }
    if inst.logging_on {
        inst.log(Status::Ok, function);
    }
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(&mut *inst))) {
        Ok(Ok(s)) => s as c_int,
        Ok(Err(e)) => inst.fail(function, &e) as c_int,
        Err(p) => {
            let what = p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned()).unwrap_or_default();
            inst.mode = Mode::Fatal;
            inst.log(Status::Fatal, &format!("{function}: internal error (panic: {what}); the instance is unusable"));
            Status::Fatal as c_int
        }
    }
}

/// The model file of an instance (for tests and diagnostics).
impl Instance {
    pub fn model_file(&self) -> &Path {
        &self.model_file
    }
}

#[cfg(test)]
mod tests {
    //! The instance state machine, CS stepping, FMU state and resource handling,
    //! on the shipped lpn models (no importer involved; tests/fmu_fmpy.rs covers those).
    use super::*;
    use lpn::{Circulation, Model};

    fn models_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../lpn/models")
    }

    /// A resources folder holding `<name>.toml` as model.toml (and the LV table).
    fn resources(name: &str) -> (lpn::scratch::ScratchDir, String) {
        let dir = lpn::scratch::ScratchDir::new(&format!("fmu-unit-{name}"));
        std::fs::copy(models_dir().join(format!("{name}.toml")), dir.join(MODEL_FILE)).unwrap();
        let _ = std::fs::copy(models_dir().join("lv_pressure.csv"), dir.join("lv_pressure.csv"));
        let m = Model::from_file(&dir.join(MODEL_FILE)).unwrap();
        let token = VariableTable::from_model(&m).token("2.0", &std::fs::read(dir.join(MODEL_FILE)).unwrap());
        (dir, token)
    }

    /// An instance with its resources folder, which `reset` reads again (removed on drop).
    struct TestInstance {
        inst: Instance,
        _dir: lpn::scratch::ScratchDir,
    }

    impl std::ops::Deref for TestInstance {
        type Target = Instance;
        fn deref(&self) -> &Instance {
            &self.inst
        }
    }

    impl std::ops::DerefMut for TestInstance {
        fn deref_mut(&mut self) -> &mut Instance {
            &mut self.inst
        }
    }

    fn instance(name: &str, kind: Kind) -> TestInstance {
        let (dir, token) = resources(name);
        let inst = Instance::new("t", FmiVersion::V2, kind, dir.to_str().unwrap(), &token, Logger::None, false).unwrap();
        TestInstance { inst, _dir: dir }
    }

    fn flow_vrs(i: &Instance) -> Vec<u32> {
        i.table.vars.iter().filter(|v| matches!(v.role, Role::Flow(_))).map(|v| v.vr).collect()
    }
    fn pressure_vrs(i: &Instance) -> Vec<u32> {
        i.table.vars.iter().filter(|v| matches!(v.role, Role::Pressure(_))).map(|v| v.vr).collect()
    }

    #[test]
    fn co_simulation_equals_native_bitwise() {
        let mut inst = instance("default_circulation", Kind::CoSimulation);
        let mut native = Model::from_file(&models_dir().join("default_circulation.toml")).unwrap();
        inst.setup_experiment(0.0).unwrap();
        inst.enter_initialization(None).unwrap();
        inst.exit_initialization().unwrap();
        native.initialize(0).unwrap();
        let (q, p) = (flow_vrs(&inst), pressure_vrs(&inst));
        let mut out = vec![0.0; p.len()];
        for k in 0..300 {
            let f = crate::package::reference_flow(k as f64 * 1e-3);
            inst.set_real(&q, &vec![f; q.len()]).unwrap();
            inst.do_step(k as f64 * 1e-3, 1e-3).unwrap();
            inst.get_real(&p, &mut out).unwrap();
            let want = native.advance(k * 1_000_000, 1_000_000, &vec![f; q.len()]).unwrap();
            // Same calls, same inputs: identical bits, no tolerance.
            assert!(out.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "step {k}: {out:?} vs {want:?}");
        }
    }

    #[test]
    fn parameters_set_before_initialisation_reach_the_model() {
        let mut inst = instance("rcr", Kind::CoSimulation);
        let vr = inst.table.vars.iter().find(|v| v.name == "windkessel.r_d").map(|v| v.vr).unwrap();
        inst.set_real(&[vr], &[900.0]).unwrap();
        inst.enter_initialization(Some(0.0)).unwrap();
        let mut got = [0.0];
        inst.get_real(&[vr], &mut got).unwrap();
        assert_eq!(got[0], 900.0);
        inst.exit_initialization().unwrap();
        let mut native = Model::from_file(&models_dir().join("rcr.toml")).unwrap();
        native.set_parameter("windkessel.r_d", 900.0).unwrap();
        native.initialize(0).unwrap();
        let (q, p) = (flow_vrs(&inst), pressure_vrs(&inst));
        let mut out = [0.0];
        for k in 0..50 {
            inst.set_real(&q, &[80.0]).unwrap();
            inst.do_step(k as f64 * 1e-3, 1e-3).unwrap();
            inst.get_real(&p, &mut out).unwrap();
            let want = native.advance(k * 1_000_000, 1_000_000, &[80.0]).unwrap();
            assert_eq!(out[0].to_bits(), want[0].to_bits(), "step {k}");
        }
        // An out-of-range value is the model's error, with its reason.
        let mut inst = instance("rcr", Kind::CoSimulation);
        assert!(matches!(inst.set_real(&[vr], &[-1.0]), Err(FmuError::Lpn(_))));
    }

    #[test]
    fn out_of_order_and_bad_calls_are_errors_that_change_nothing() {
        let mut inst = instance("rcr", Kind::CoSimulation);
        assert!(matches!(inst.do_step(0.0, 1e-3), Err(FmuError::IllegalCall { .. })));
        assert!(matches!(inst.exit_initialization(), Err(FmuError::IllegalCall { .. })));
        let mut out = [0.0];
        assert!(matches!(inst.get_real(&[2], &mut out), Err(FmuError::IllegalCall { .. })));
        inst.enter_initialization(Some(0.0)).unwrap();
        inst.exit_initialization().unwrap();
        let q = flow_vrs(&inst);
        assert!(matches!(inst.set_real(&q, &[f64::NAN]), Err(FmuError::NonFinite { .. })));
        assert!(matches!(inst.set_real(&[2], &[1.0]), Err(FmuError::NotSettable { .. })));
        assert!(matches!(inst.set_real(&[99], &[1.0]), Err(FmuError::UnknownValueReference { vr: 99, .. })));
        for h in [0.0, -1e-3, f64::NAN, 1e-12] {
            assert!(matches!(inst.do_step(0.0, h), Err(FmuError::BadArgument { .. })), "h = {h}");
        }
        assert!(matches!(inst.do_step(0.002, 1e-3), Err(FmuError::BadArgument { arg: "currentCommunicationPoint", .. })));
        assert!(matches!(inst.do_step(1e-9, 1e-3), Err(FmuError::BadArgument { arg: "currentCommunicationPoint", .. })));
        assert!(matches!(inst.set_time(0.0), Err(FmuError::Unsupported(_))));
        // Nothing above changed the state: the first step still starts at t = 0 with Q = 0.
        assert_eq!(inst.mode, Mode::StepComplete);
        inst.do_step(0.0, 1e-3).unwrap();
        inst.terminate().unwrap();
        assert!(matches!(inst.do_step(1e-3, 1e-3), Err(FmuError::IllegalCall { .. })));
        inst.reset().unwrap();
        assert_eq!(inst.mode, Mode::Instantiated);
    }

    /// An importer that accumulates `t += h` in floats stays on the instance's integer clock.
    #[test]
    fn accumulated_float_time_is_accepted() {
        let mut inst = instance("rcr", Kind::CoSimulation);
        inst.enter_initialization(Some(0.0)).unwrap();
        inst.exit_initialization().unwrap();
        let (h, mut t) = (1e-4, 0.0f64);
        for _ in 0..20_000 {
            inst.do_step(t, h).unwrap();
            t += h;
        }
        let mut now = [0.0];
        inst.get_real(&[0], &mut now).unwrap();
        assert_eq!(now[0], 2.0);
        assert!(t != 2.0, "the float sum drifted ({t}); the test needs that to mean anything");
    }

    #[test]
    fn fmu_state_bytes_round_trip_and_continue_bitwise() {
        let mut inst = instance("windkessel4", Kind::CoSimulation);
        inst.enter_initialization(Some(0.0)).unwrap();
        inst.exit_initialization().unwrap();
        let (q, p) = (flow_vrs(&inst), pressure_vrs(&inst));
        let run = |inst: &mut Instance, k0: i64, k1: i64| -> Vec<u64> {
            let mut bits = Vec::new();
            let mut out = vec![0.0; p.len()];
            for k in k0..k1 {
                inst.set_real(&q, &[crate::package::reference_flow(k as f64 * 1e-3)]).unwrap();
                inst.do_step(k as f64 * 1e-3, 1e-3).unwrap();
                inst.get_real(&p, &mut out).unwrap();
                bits.extend(out.iter().map(|x| x.to_bits()));
            }
            bits
        };
        run(&mut inst, 0, 100);
        let bytes = inst.get_state().unwrap().to_bytes();
        let a = run(&mut inst, 100, 200);
        let s = FmuState::from_bytes(&bytes).unwrap();
        assert_eq!(s.to_bytes(), bytes);
        inst.set_state(&s).unwrap();
        assert_eq!(run(&mut inst, 100, 200), a);
        // Truncated or foreign buffers are errors, not panics.
        for n in [0, 7, 8, 20, bytes.len() - 1] {
            assert!(FmuState::from_bytes(&bytes[..n]).is_err(), "truncated to {n}");
        }
        assert!(FmuState::from_bytes(b"not a cusp state at all").is_err());
    }

    #[test]
    fn model_exchange_view_is_the_models_ode() {
        let mut inst = instance("rcr", Kind::ModelExchange);
        inst.enter_initialization(Some(0.0)).unwrap();
        inst.exit_initialization().unwrap();
        assert_eq!(inst.mode, Mode::EventMode);
        assert_eq!(inst.new_discrete_states().unwrap(), EventInfo::default());
        inst.enter_continuous_time_mode().unwrap();
        let q = flow_vrs(&inst);
        inst.set_real(&q, &[90.0]).unwrap();
        inst.set_time(0.3).unwrap();
        inst.set_continuous_states(&[1.1e5]).unwrap();
        let mut d = [0.0];
        inst.get_derivatives(&mut d).unwrap();
        // RCR: C dp_c/dt = Q − (p_c − p_d)/R_d with the shipped values (p_d = 0); the model
        // solves this linear relation exactly, so agreement is to round-off (a few ulp).
        let (r_d, c) = (1287.646, 1.67055e-3);
        let want = (90.0 - 1.1e5 / r_d) / c;
        assert!((d[0] - want).abs() <= 1e-12 * want.abs().max(1.0), "{} vs {want}", d[0]);
        let mut p = [0.0];
        let vrs = pressure_vrs(&inst);
        inst.get_real(&vrs, &mut p).unwrap();
        let want_p = 1.1e5 + 83.6698 * 90.0;
        assert!((p[0] - want_p).abs() <= 1e-12 * want_p, "{} vs {want_p}", p[0]);
        assert!(matches!(inst.set_continuous_states(&[1.0, 2.0]), Err(FmuError::BadArgument { .. })));
        assert!(matches!(inst.do_step(0.0, 1e-3), Err(FmuError::Unsupported(_))));
    }

    #[test]
    fn resources_and_token_are_checked() {
        let (dir, token) = resources("rcr");
        let new = |loc: &str, tok: &str| Instance::new("t", FmiVersion::V2, Kind::CoSimulation, loc, tok, Logger::None, false);
        assert!(matches!(new(dir.to_str().unwrap(), "{wrong}"), Err(FmuError::Token { .. })));
        // The FMI 3 token differs from the FMI 2 GUID: a description of the other version is refused.
        assert!(Instance::new("t", FmiVersion::V3, Kind::CoSimulation, dir.to_str().unwrap(), &token, Logger::None, false).is_err());
        assert!(matches!(new("/nonexistent/cusp/resources", &token), Err(FmuError::Resource(_))));
        std::fs::remove_file(dir.join(MODEL_FILE)).unwrap();
        assert!(matches!(new(dir.to_str().unwrap(), &token), Err(FmuError::Resource(_))));
        assert!(matches!(new("", &token), Err(FmuError::Resource(_))));
    }

    #[test]
    fn resource_locations_parse() {
        assert_eq!(resource_dir("file:///tmp/a%20b/resources").unwrap(), PathBuf::from("/tmp/a b/resources"));
        assert_eq!(resource_dir("file://localhost/x/resources").unwrap(), PathBuf::from("/x/resources"));
        assert_eq!(resource_dir("file:/x/resources").unwrap(), PathBuf::from("/x/resources"));
        assert_eq!(resource_dir("/x/resources/").unwrap(), PathBuf::from("/x/resources/"));
        assert!(resource_dir("http://example/resources").is_err());
        assert!(resource_dir("file:///bad%zzescape").is_err());
    }

    /// FMI 3 through the C ABI: a missing resource gives a null instance and a logged error;
    /// a null instance gives an error status, never a crash.
    #[test]
    fn c_abi_reports_failures_through_the_logger() {
        use std::sync::Mutex;
        static LOG: Mutex<Vec<(i32, String)>> = Mutex::new(Vec::new());
        unsafe extern "C" fn log(_env: *mut c_void, status: c_int, _cat: *const c_char, msg: *const c_char) {
            let m = unsafe { std::ffi::CStr::from_ptr(msg) }.to_string_lossy().into_owned();
            LOG.lock().unwrap().push((status, m));
        }
        let name = CString::new("t").unwrap();
        let token = CString::new("{x}").unwrap();
        let path = CString::new("/nonexistent/cusp/resources/").unwrap();
        let inst = unsafe {
            crate::fmi3::fmi3InstantiateCoSimulation(
                name.as_ptr(), token.as_ptr(), path.as_ptr(), false, false, false, false,
                std::ptr::null(), 0, std::ptr::null_mut(), Some(log), std::ptr::null_mut(),
            )
        };
        assert!(inst.is_null());
        let logged = LOG.lock().unwrap().clone();
        assert!(logged.iter().any(|(s, m)| *s == Status::Error as c_int && m.contains("does not exist")), "{logged:?}");
        let st = unsafe { crate::fmi3::fmi3DoStep(std::ptr::null_mut(), 0.0, 1e-3, true, std::ptr::null_mut(), std::ptr::null_mut(), std::ptr::null_mut(), std::ptr::null_mut()) };
        assert_eq!(st, Status::Error as c_int);
    }
}

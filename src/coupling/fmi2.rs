//! An FMI 2.0 co-simulation importer: any `.fmu` (cusp's own or a third party's) loaded in
//! process and driven as a [`Circulation`].
//!
//! The FMU is unpacked to a private temporary folder, its `modelDescription.xml` read, and
//! `binaries/linux64/<modelIdentifier>.so` loaded. Ports follow cusp's export convention
//! (fmu/src/vars.rs): a Real input `Q_<port>` (flow, ml/s) and a Real output `P_<port>`
//! (pressure, dyn/cm²) per port; a port is an inlet when the input's description says
//! "inlet", an outlet otherwise. Time crosses into the FMU as `t_s = t_ns·1e-9`, computed from
//! the integer each step, never accumulated.
//!
//! Call mapping (FMI 2.0 standard, §4.2): `initialize` = Instantiate (or Reset) →
//! SetupExperiment → EnterInitializationMode → ExitInitializationMode → GetReal(P);
//! `advance` = SetReal(Q) → DoStep(t, dt) → GetReal(P); `save`/`restore` =
//! GetFMUstate/SetFMUstate. A snapshot refers to an FMU state held by this importer (the 16
//! most recent are kept). An FMU that does not declare `canGetAndSetFMUstate="true"` is never
//! asked for its state, even when its binary exports the functions (FMI 2.0 §4.3.1: the
//! flag, not the symbol, is the promise); [`Circulation::can_roll_back`] then names the FMU and
//! the flag, and `restore` is that error instead of a rollback that did not happen.

use crate::error::{Error, Result};
use lpn::protocol::ProtocolError;
use lpn::{Circulation, LpnError, PortInfo, PortKind, Snapshot};
use std::ffi::{c_char, c_int, c_void, CString};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

type Component = *mut c_void;
type FmuState = *mut c_void;
type Status = c_int;
const OK: Status = 0;
const WARNING: Status = 1;
const CO_SIMULATION: c_int = 1;
const KEEP_STATES: usize = 16;

#[repr(C)]
struct CallbackFunctions {
    logger: extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char),
    allocate_memory: extern "C" fn(usize, usize) -> *mut c_void,
    free_memory: extern "C" fn(*mut c_void),
    step_finished: Option<extern "C" fn(*mut c_void, Status)>,
    component_environment: *mut c_void,
}

// The FMI logger is variadic; the message is printed unformatted (arguments are ignored,
// which the x86-64 and aarch64 C ABIs allow for a callee).
extern "C" fn logger(_env: *mut c_void, name: *const c_char, status: Status, category: *const c_char, message: *const c_char) {
    if status <= WARNING {
        return;
    }
    let s = |p: *const c_char| if p.is_null() { String::new() } else { unsafe { std::ffi::CStr::from_ptr(p) }.to_string_lossy().into_owned() };
    eprintln!("fmu {} [{}] status {status}: {}", s(name), s(category), s(message));
}

extern "C" fn allocate_memory(n: usize, size: usize) -> *mut c_void {
    unsafe { libc_calloc(n, size) }
}

extern "C" fn free_memory(p: *mut c_void) {
    unsafe { libc_free(p) }
}

extern "C" {
    #[link_name = "calloc"]
    fn libc_calloc(n: usize, size: usize) -> *mut c_void;
    #[link_name = "free"]
    fn libc_free(p: *mut c_void);
}

static CALLBACKS: CallbackFunctions = CallbackFunctions {
    logger,
    allocate_memory,
    free_memory,
    step_finished: None,
    component_environment: std::ptr::null_mut(),
};

// SAFETY: the callbacks table is immutable and holds only function pointers and a null pointer.
unsafe impl Sync for CallbackFunctions {}

struct Api {
    instantiate: unsafe extern "C" fn(*const c_char, c_int, *const c_char, *const c_char, *const CallbackFunctions, c_int, c_int) -> Component,
    free_instance: unsafe extern "C" fn(Component),
    setup_experiment: unsafe extern "C" fn(Component, c_int, f64, f64, c_int, f64) -> Status,
    enter_init: unsafe extern "C" fn(Component) -> Status,
    exit_init: unsafe extern "C" fn(Component) -> Status,
    reset: unsafe extern "C" fn(Component) -> Status,
    set_real: unsafe extern "C" fn(Component, *const u32, usize, *const f64) -> Status,
    get_real: unsafe extern "C" fn(Component, *const u32, usize, *mut f64) -> Status,
    do_step: unsafe extern "C" fn(Component, f64, f64, c_int) -> Status,
    get_state: Option<unsafe extern "C" fn(Component, *mut FmuState) -> Status>,
    set_state: Option<unsafe extern "C" fn(Component, FmuState) -> Status>,
    free_state: Option<unsafe extern "C" fn(Component, *mut FmuState) -> Status>,
}

/// The variables and identity read from modelDescription.xml.
#[derive(Debug, Clone, PartialEq)]
pub struct Description {
    pub model_name: String,
    pub guid: String,
    pub model_identifier: String,
    pub can_get_set_state: bool,
    /// `(port, value reference of Q_<port>, value reference of P_<port>)`.
    pub ports: Vec<(PortInfo, u32, u32)>,
}

/// Parse the parts of an FMI 2.0 modelDescription.xml that the importer needs.
pub fn parse_description(xml: &str) -> std::result::Result<Description, String> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| format!("modelDescription.xml is not XML: {e}"))?;
    let root = doc.root_element();
    if root.tag_name().name() != "fmiModelDescription" {
        return Err(format!("root element is <{}>, expected <fmiModelDescription>", root.tag_name().name()));
    }
    let version = root.attribute("fmiVersion").unwrap_or("");
    if version != "2.0" {
        return Err(format!("fmiVersion is {version:?}; this importer reads FMI 2.0 co-simulation FMUs"));
    }
    let cs = root.children().find(|n| n.has_tag_name("CoSimulation")).ok_or("the FMU has no <CoSimulation> element (model exchange only?)")?;
    let model_identifier = cs.attribute("modelIdentifier").ok_or("<CoSimulation> lacks modelIdentifier")?.to_string();
    let can_get_set_state = cs.attribute("canGetAndSetFMUstate") == Some("true");
    let mut inputs: Vec<(String, u32, String)> = Vec::new();
    let mut outputs: Vec<(String, u32)> = Vec::new();
    if let Some(vars) = root.children().find(|n| n.has_tag_name("ModelVariables")) {
        for v in vars.children().filter(|n| n.has_tag_name("ScalarVariable")) {
            if !v.children().any(|c| c.has_tag_name("Real")) {
                continue;
            }
            let name = v.attribute("name").unwrap_or("").to_string();
            let vr: u32 = v.attribute("valueReference").and_then(|s| s.parse().ok()).ok_or_else(|| format!("variable {name} has no valid valueReference"))?;
            match v.attribute("causality") {
                Some("input") => inputs.push((name, vr, v.attribute("description").unwrap_or("").to_string())),
                Some("output") => outputs.push((name, vr)),
                _ => {}
            }
        }
    }
    let mut ports = Vec::new();
    for (name, vr_q, desc) in &inputs {
        let Some(port) = name.strip_prefix("Q_") else { continue };
        let Some((_, vr_p)) = outputs.iter().find(|(n, _)| n.strip_prefix("P_") == Some(port)) else {
            return Err(format!("input {name} has no matching output P_{port}"));
        };
        let kind = if desc.to_lowercase().contains("inlet") { PortKind::Inlet } else { PortKind::Outlet };
        ports.push((PortInfo { name: port.to_string(), kind }, *vr_q, *vr_p));
    }
    if ports.is_empty() {
        let names: Vec<_> = inputs.iter().map(|i| i.0.as_str()).collect();
        return Err(format!("no ports: expected Real inputs Q_<port> with outputs P_<port>; the FMU's inputs are [{}]", names.join(", ")));
    }
    Ok(Description {
        model_name: root.attribute("modelName").unwrap_or(&model_identifier).to_string(),
        guid: root.attribute("guid").unwrap_or("").to_string(),
        model_identifier,
        can_get_set_state,
        ports,
    })
}

static UNPACKED: AtomicU64 = AtomicU64::new(0);

/// An FMI 2.0 co-simulation FMU as a circulation.
pub struct Fmi2Circulation {
    api: Api,
    _lib: libloading::Library,
    dir: PathBuf,
    desc: Description,
    ports: Vec<PortInfo>,
    vr_q: Vec<u32>,
    vr_p: Vec<u32>,
    instance: Component,
    /// `(steps taken, t_ns)`; None before initialize.
    position: Option<(u64, i64)>,
    states: std::cell::RefCell<Vec<(u64, FmuState)>>,
    next_state: std::cell::Cell<u64>,
    out: Vec<f64>,
}

// SAFETY: an FMI 2.0 instance may be used from any one thread at a time; this type is not
// Sync and every call takes &mut self or happens inside one &self call.
unsafe impl Send for Fmi2Circulation {}

impl Fmi2Circulation {
    /// Unpack and load an FMU.
    pub fn open(path: &Path) -> Result<Fmi2Circulation> {
        let err = |m: String| Error::Coupling(format!("FMU {}: {m}", path.display()));
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut zip = zip::ZipArchive::new(file).map_err(|e| err(format!("not a zip archive: {e}")))?;
        let dir = std::env::temp_dir().join(format!("cusp-fmu-{}-{}", std::process::id(), UNPACKED.fetch_add(1, Ordering::Relaxed)));
        zip.extract(&dir).map_err(|e| err(format!("unpacking to {}: {e}", dir.display())))?;
        let result = Self::load(path, &dir);
        if result.is_err() {
            let _ = std::fs::remove_dir_all(&dir);
        }
        result
    }

    fn load(path: &Path, dir: &Path) -> Result<Fmi2Circulation> {
        let err = |m: String| Error::Coupling(format!("FMU {}: {m}", path.display()));
        let xml_path = dir.join("modelDescription.xml");
        let xml = std::fs::read_to_string(&xml_path).map_err(|e| err(format!("no modelDescription.xml ({e})")))?;
        let desc = parse_description(&xml).map_err(err)?;
        let so = dir.join("binaries").join("linux64").join(format!("{}.so", desc.model_identifier));
        // SAFETY: loading a library runs its initialisers; an FMU is trusted code by design.
        let lib = unsafe { libloading::Library::new(&so) }.map_err(|e| err(format!("loading {}: {e}", so.display())))?;
        macro_rules! sym {
            ($name:literal) => {
                *unsafe { lib.get($name.as_bytes()) }.map_err(|e| err(format!("the binary lacks {}: {e}", $name)))?
            };
        }
        macro_rules! opt_sym {
            ($name:literal) => {
                unsafe { lib.get($name.as_bytes()) }.ok().map(|s| *s)
            };
        }
        let api = Api {
            instantiate: sym!("fmi2Instantiate"),
            free_instance: sym!("fmi2FreeInstance"),
            setup_experiment: sym!("fmi2SetupExperiment"),
            enter_init: sym!("fmi2EnterInitializationMode"),
            exit_init: sym!("fmi2ExitInitializationMode"),
            reset: sym!("fmi2Reset"),
            set_real: sym!("fmi2SetReal"),
            get_real: sym!("fmi2GetReal"),
            do_step: sym!("fmi2DoStep"),
            get_state: if desc.can_get_set_state { opt_sym!("fmi2GetFMUstate") } else { None },
            set_state: if desc.can_get_set_state { opt_sym!("fmi2SetFMUstate") } else { None },
            free_state: if desc.can_get_set_state { opt_sym!("fmi2FreeFMUstate") } else { None },
        };
        let ports: Vec<PortInfo> = desc.ports.iter().map(|p| p.0.clone()).collect();
        let vr_q = desc.ports.iter().map(|p| p.1).collect();
        let vr_p = desc.ports.iter().map(|p| p.2).collect();
        let n = ports.len();
        Ok(Fmi2Circulation { api, _lib: lib, dir: dir.to_path_buf(), desc, ports, vr_q, vr_p, instance: std::ptr::null_mut(), position: None, states: Default::default(), next_state: Default::default(), out: vec![0.0; n] })
    }

    pub fn description(&self) -> &Description {
        &self.desc
    }

    fn check(&self, what: &str, status: Status, t_ns: i64) -> std::result::Result<(), LpnError> {
        if status == OK || status == WARNING {
            Ok(())
        } else {
            let s = match status {
                2 => "Discard",
                3 => "Error",
                4 => "Fatal",
                5 => "Pending",
                _ => "unknown status",
            };
            Err(ProtocolError::ModelFailed(format!("FMU `{}`: {what} returned {s} ({status}) at t = {t_ns} ns", self.desc.model_name)).into())
        }
    }

    fn read_pressures(&mut self, t_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        let st = unsafe { (self.api.get_real)(self.instance, self.vr_p.as_ptr(), self.vr_p.len(), self.out.as_mut_ptr()) };
        self.check("fmi2GetReal", st, t_ns)?;
        Ok(self.out.clone())
    }

    fn free_states(&mut self) {
        if let Some(free) = self.api.free_state {
            for (_, mut s) in self.states.get_mut().drain(..) {
                unsafe { free(self.instance, &mut s) };
            }
        }
        self.states.get_mut().clear();
    }
}

impl Drop for Fmi2Circulation {
    fn drop(&mut self) {
        if !self.instance.is_null() {
            self.free_states();
            unsafe { (self.api.free_instance)(self.instance) };
            self.instance = std::ptr::null_mut();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Circulation for Fmi2Circulation {
    fn name(&self) -> &str {
        &self.desc.model_name
    }

    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    fn initialize(&mut self, t0_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        if self.instance.is_null() {
            let name = CString::new("cusp").unwrap_or_default();
            let guid = CString::new(self.desc.guid.clone()).map_err(|_| LpnError::BadInput("FMU guid contains a NUL byte".into()))?;
            let res = format!("file://{}", self.dir.join("resources").display()).replace(' ', "%20");
            let res = CString::new(res).map_err(|_| LpnError::BadInput("resource path contains a NUL byte".into()))?;
            self.instance = unsafe { (self.api.instantiate)(name.as_ptr(), CO_SIMULATION, guid.as_ptr(), res.as_ptr(), &CALLBACKS, 0, 0) };
            if self.instance.is_null() {
                return Err(ProtocolError::ModelFailed(format!("FMU `{}`: fmi2Instantiate failed", self.desc.model_name)).into());
            }
        } else {
            self.free_states();
            let st = unsafe { (self.api.reset)(self.instance) };
            self.check("fmi2Reset", st, t0_ns)?;
        }
        let t0 = lpn::units::ns_to_s(t0_ns);
        let st = unsafe { (self.api.setup_experiment)(self.instance, 0, 0.0, t0, 0, 0.0) };
        self.check("fmi2SetupExperiment", st, t0_ns)?;
        let st = unsafe { (self.api.enter_init)(self.instance) };
        self.check("fmi2EnterInitializationMode", st, t0_ns)?;
        let zeros = vec![0.0; self.vr_q.len()];
        let st = unsafe { (self.api.set_real)(self.instance, self.vr_q.as_ptr(), self.vr_q.len(), zeros.as_ptr()) };
        self.check("fmi2SetReal", st, t0_ns)?;
        let st = unsafe { (self.api.exit_init)(self.instance) };
        self.check("fmi2ExitInitializationMode", st, t0_ns)?;
        let p = self.read_pressures(t0_ns)?;
        self.position = Some((0, t0_ns));
        Ok(p)
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
        let (n, t_n) = self.position.ok_or(ProtocolError::NotInitialized { request: "step".into() })?;
        if t_ns != t_n {
            return Err(ProtocolError::WrongTime { step: n + 1, expected_t_ns: t_n, got_t_ns: t_ns }.into());
        }
        if dt_ns <= 0 {
            return Err(LpnError::BadInput(format!("dt = {dt_ns} ns must be positive")));
        }
        if flows.len() != self.ports.len() {
            return Err(LpnError::PortCount { expected: self.ports.len(), got: flows.len() });
        }
        let st = unsafe { (self.api.set_real)(self.instance, self.vr_q.as_ptr(), self.vr_q.len(), flows.as_ptr()) };
        self.check("fmi2SetReal", st, t_ns)?;
        let st = unsafe { (self.api.do_step)(self.instance, lpn::units::ns_to_s(t_ns), lpn::units::ns_to_s(dt_ns), 0) };
        self.check("fmi2DoStep", st, t_ns)?;
        let p = self.read_pressures(t_ns + dt_ns)?;
        self.position = Some((n + 1, t_ns + dt_ns));
        Ok(p)
    }

    fn can_roll_back(&self) -> std::result::Result<(), LpnError> {
        let reason = if !self.desc.can_get_set_state {
            "its modelDescription.xml does not declare canGetAndSetFMUstate=\"true\"".to_string()
        } else if self.api.get_state.is_none() || self.api.set_state.is_none() {
            "it declares canGetAndSetFMUstate=\"true\" but its binary lacks fmi2GetFMUstate or fmi2SetFMUstate".to_string()
        } else {
            return Ok(());
        };
        Err(ProtocolError::NoRollback { model: self.desc.model_name.clone(), reason }.into())
    }

    fn save(&self) -> Snapshot {
        let (step, t_ns) = self.position.unwrap_or((0, 0));
        if self.can_roll_back().is_err() {
            return Snapshot { model: String::new(), t_ns, step, values: Vec::new() };
        }
        let mut values = Vec::new();
        if let (Some(get), false) = (self.api.get_state, self.instance.is_null()) {
            let mut s: FmuState = std::ptr::null_mut();
            if unsafe { get(self.instance, &mut s) } <= WARNING && !s.is_null() {
                let id = self.next_state.get();
                self.next_state.set(id + 1);
                let mut states = self.states.borrow_mut();
                states.push((id, s));
                if states.len() > KEEP_STATES {
                    let (_, mut old) = states.remove(0);
                    if let Some(free) = self.api.free_state {
                        unsafe { free(self.instance, &mut old) };
                    }
                }
                values.push(id as f64);
            }
        }
        Snapshot { model: self.desc.model_name.clone(), t_ns, step, values }
    }

    fn restore(&mut self, snapshot: &Snapshot) -> std::result::Result<(), LpnError> {
        self.can_roll_back()?;
        if snapshot.model != self.desc.model_name {
            return Err(LpnError::BadSnapshot(format!("snapshot of `{}`, this FMU is `{}`", snapshot.model, self.desc.model_name)));
        }
        let Some(set) = self.api.set_state else {
            return Err(LpnError::BadSnapshot(format!("FMU `{}` cannot set its state", self.desc.model_name)));
        };
        let id = snapshot.values.first().copied().unwrap_or(-1.0);
        let found = self.states.borrow().iter().find(|(i, _)| *i as f64 == id).map(|x| x.1);
        let Some(s) = found else {
            return Err(LpnError::BadSnapshot(format!("FMU state #{id} is not held any more (the {KEEP_STATES} most recent saves are kept)")));
        };
        let st = unsafe { set(self.instance, s) };
        self.check("fmi2SetFMUstate", st, snapshot.t_ns)?;
        self.position = Some((snapshot.step, snapshot.t_ns));
        Ok(())
    }
}

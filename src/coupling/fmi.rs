//! FMU import: any FMI 2.0 or FMI 3.0 co-simulation `.fmu` (cusp's own or a third party's)
//! loaded in process and driven as a [`Circulation`].
//!
//! The FMU is unpacked to a private temporary folder, its `modelDescription.xml` read, and
//! its binary loaded: `binaries/linux64/<modelIdentifier>.so` (FMI 2.0) or
//! `binaries/<arch>-linux/<modelIdentifier>.so` (FMI 3.0).
//!
//! ## Ports: by convention or by mapping
//!
//! Without a mapping, ports follow cusp's export convention (fmu/src/vars.rs): a real input
//! `Q_<port>` (flow) and a real output `P_<port>` (pressure) per port; a port is an inlet when
//! the input's description says "inlet", an outlet otherwise, and the flow is counted in cusp's
//! direction (docs: lpn::circulation, "Sign convention at ports").
//!
//! With a [`PortMapping`] (the scene's `[circulation.port.<name>]` table), one port is served by
//! the FMU variables it names: `flow` (a real input), `pressure` (a real output), the direction in
//! which the FMU counts the flow positive, and the units. A variable's unit is the one the FMU
//! declares (`unit` on the variable or on its `declaredType`) and is converted through the FMU's
//! `<UnitDefinitions>` (`<BaseUnit kg= m= s= factor=>`) when it defines it, or by name from
//! [`KNOWN_UNITS`]; the scene's `flow_unit` / `pressure_unit` are used where the FMU declares
//! none, and must agree where it does. cusp's side is ml/s and dyn/cm².
//!
//! ## Calls
//!
//! FMI 2.0 (§4.2): `initialize` = Instantiate (or Reset) → SetupExperiment →
//! EnterInitializationMode → ExitInitializationMode → GetReal(P); `advance` = SetReal(Q) →
//! DoStep → GetReal(P); `save`/`restore` = GetFMUstate/SetFMUstate. FMI 3.0 (§4): the same with
//! InstantiateCoSimulation, EnterInitializationMode(tolerance, start, stop), Get/SetFloat64,
//! DoStep and Get/SetFMUState.
//!
//! The FMU's own values are kept: no variable is set during initialisation (the inputs keep their
//! start values until the first step, the pressures at t0 are the FMU's own); the default
//! experiment's `tolerance` is passed on, its `startTime` is the FMU's time at cusp's t = 0
//! (FMU time = startTime + t), and a cusp step longer than its `stepSize` is taken as that many
//! equal FMU steps with the flow held. Its `stopTime` is not imposed (cusp's run length decides).
//! Time crosses into the FMU from the integer nanoseconds of each step, never accumulated.
//!
//! Every call that returns Error, Fatal or Discard (or an FMI 3.0 step that asks to terminate)
//! stops the run with the call, the time and the messages the FMU logged. After Fatal no other
//! call is made, as the standard requires.
//!
//! A snapshot refers to an FMU state held by this importer (the 16 most recent are kept). An
//! FMU that does not declare `canGetAndSetFMUstate="true"` (FMI 3.0: `canGetAndSetFMUState`) is
//! never asked for its state, even when its binary exports the functions (the flag, not the
//! symbol, is the promise); [`Circulation::can_roll_back`] then names the FMU and the flag, and
//! `restore` is that error instead of a rollback that did not happen.

use crate::error::{Error, Result};
use lpn::protocol::ProtocolError;
use lpn::{Circulation, LpnError, PortInfo, PortKind, Snapshot};
use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

type Component = *mut c_void;
type FmuState = *mut c_void;
type Status = c_int;
const OK: Status = 0;
const WARNING: Status = 1;
const FATAL: Status = 4;
const CO_SIMULATION: c_int = 1;
const KEEP_STATES: usize = 16;
/// How many of the FMU's most recent log messages an error quotes.
const KEEP_LOG: usize = 8;

/// Which FMI standard an FMU follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiVersion {
    V2,
    V3,
}

impl FmiVersion {
    fn as_str(self) -> &'static str {
        match self {
            FmiVersion::V2 => "2.0",
            FmiVersion::V3 => "3.0",
        }
    }
    fn prefix(self) -> &'static str {
        match self {
            FmiVersion::V2 => "fmi2",
            FmiVersion::V3 => "fmi3",
        }
    }
    fn state_flag(self) -> &'static str {
        match self {
            FmiVersion::V2 => "canGetAndSetFMUstate",
            FmiVersion::V3 => "canGetAndSetFMUState",
        }
    }
}

// ---------------------------------------------------------------------------------------------
// modelDescription.xml

/// One real (FMI 2.0 `Real`, FMI 3.0 scalar `Float64`) variable.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub vr: u32,
    /// `input`, `output`, `parameter`, `local`, ... as written.
    pub causality: String,
    pub description: String,
    /// The unit, from the variable or its declared type.
    pub unit: Option<String>,
    pub start: Option<f64>,
    /// An FMI 3.0 array (`<Dimension>` children): not usable as a port variable.
    pub array: bool,
}

/// A `<Unit>` of `<UnitDefinitions>`.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitDef {
    pub name: String,
    /// Exponents of the SI base units kg, m, s and whether any other base unit (A, K, mol, cd,
    /// rad) appears; None when the unit has no `<BaseUnit>`.
    pub base: Option<BaseUnit>,
}

/// `<BaseUnit>`: value in SI = factor · value + offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseUnit {
    pub kg: i32,
    pub m: i32,
    pub s: i32,
    pub other: bool,
    pub factor: f64,
    pub offset: f64,
}

/// `<DefaultExperiment>`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Experiment {
    pub start_s: Option<f64>,
    pub stop_s: Option<f64>,
    pub tolerance: Option<f64>,
    pub step_s: Option<f64>,
}

/// What the importer reads from modelDescription.xml.
#[derive(Debug, Clone, PartialEq)]
pub struct Description {
    pub version: FmiVersion,
    pub model_name: String,
    /// FMI 2.0 `guid`, FMI 3.0 `instantiationToken`.
    pub guid: String,
    pub model_identifier: String,
    pub can_get_set_state: bool,
    pub variables: Vec<Variable>,
    pub units: Vec<UnitDef>,
    pub experiment: Experiment,
}

fn attr_f64(n: &roxmltree::Node, key: &str) -> std::result::Result<Option<f64>, String> {
    match n.attribute(key) {
        None => Ok(None),
        Some(s) => s.trim().parse::<f64>().map(Some).map_err(|_| format!("<{}> has {key}=\"{s}\", not a number", n.tag_name().name())),
    }
}

/// Parse the parts of an FMI 2.0 or 3.0 modelDescription.xml that the importer needs.
pub fn parse_description(xml: &str) -> std::result::Result<Description, String> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| format!("modelDescription.xml is not XML: {e}"))?;
    let root = doc.root_element();
    if root.tag_name().name() != "fmiModelDescription" {
        return Err(format!("root element is <{}>, expected <fmiModelDescription>", root.tag_name().name()));
    }
    let version = match root.attribute("fmiVersion").unwrap_or("") {
        "2.0" => FmiVersion::V2,
        v if v.starts_with("3.") => FmiVersion::V3,
        v => return Err(format!("fmiVersion is {v:?}; this importer reads FMI 2.0 and 3.0 co-simulation FMUs")),
    };
    let cs = root.children().find(|n| n.has_tag_name("CoSimulation")).ok_or("the FMU has no <CoSimulation> element (model exchange only?); cusp imports co-simulation FMUs")?;
    let model_identifier = cs.attribute("modelIdentifier").ok_or("<CoSimulation> lacks modelIdentifier")?.to_string();
    let can_get_set_state = cs.attribute(version.state_flag()) == Some("true");
    let real_tag = match version {
        FmiVersion::V2 => "Real",
        FmiVersion::V3 => "Float64",
    };
    // Declared types: name → unit.
    let mut types: Vec<(String, Option<String>)> = Vec::new();
    if let Some(td) = root.children().find(|n| n.has_tag_name("TypeDefinitions")) {
        for t in td.children().filter(|n| n.is_element()) {
            let (name, unit) = match version {
                FmiVersion::V2 => match t.children().find(|c| c.has_tag_name("Real")) {
                    Some(r) if t.has_tag_name("SimpleType") => (t.attribute("name"), r.attribute("unit")),
                    _ => continue,
                },
                FmiVersion::V3 if t.has_tag_name("Float64Type") => (t.attribute("name"), t.attribute("unit")),
                FmiVersion::V3 => continue,
            };
            if let Some(n) = name {
                types.push((n.to_string(), unit.map(str::to_string)));
            }
        }
    }
    let mut units = Vec::new();
    if let Some(ud) = root.children().find(|n| n.has_tag_name("UnitDefinitions")) {
        for u in ud.children().filter(|n| n.has_tag_name("Unit")) {
            let name = u.attribute("name").ok_or("a <Unit> has no name")?.to_string();
            let base = match u.children().find(|c| c.has_tag_name("BaseUnit")) {
                None => None,
                Some(b) => {
                    let exp = |k: &str| -> std::result::Result<i32, String> {
                        b.attribute(k).map_or(Ok(0), |s| s.trim().parse().map_err(|_| format!("unit {name}: <BaseUnit {k}=\"{s}\"> is not an integer")))
                    };
                    let mut other = false;
                    for k in ["A", "K", "mol", "cd", "rad"] {
                        other |= exp(k)? != 0;
                    }
                    Some(BaseUnit { kg: exp("kg")?, m: exp("m")?, s: exp("s")?, other, factor: attr_f64(&b, "factor")?.unwrap_or(1.0), offset: attr_f64(&b, "offset")?.unwrap_or(0.0) })
                }
            };
            units.push(UnitDef { name, base });
        }
    }
    let experiment = match root.children().find(|n| n.has_tag_name("DefaultExperiment")) {
        None => Experiment::default(),
        Some(e) => Experiment { start_s: attr_f64(&e, "startTime")?, stop_s: attr_f64(&e, "stopTime")?, tolerance: attr_f64(&e, "tolerance")?, step_s: attr_f64(&e, "stepSize")? },
    };
    let mut variables = Vec::new();
    if let Some(vars) = root.children().find(|n| n.has_tag_name("ModelVariables")) {
        for v in vars.children().filter(|n| n.is_element()) {
            // FMI 2.0: <ScalarVariable ...><Real unit= start= declaredType=/></ScalarVariable>;
            // FMI 3.0: <Float64 name= ... unit= start= declaredType=/>.
            let typed = match version {
                FmiVersion::V2 if v.has_tag_name("ScalarVariable") => match v.children().find(|c| c.has_tag_name(real_tag)) {
                    Some(r) => r,
                    None => continue,
                },
                FmiVersion::V3 if v.has_tag_name(real_tag) => v,
                _ => continue,
            };
            let name = v.attribute("name").unwrap_or("").to_string();
            let vr: u32 = v.attribute("valueReference").and_then(|s| s.trim().parse().ok()).ok_or_else(|| format!("variable {name} has no valid valueReference"))?;
            let declared = typed.attribute("declaredType").and_then(|d| types.iter().find(|t| t.0 == d)).and_then(|t| t.1.clone());
            let unit = typed.attribute("unit").map(str::to_string).or(declared).filter(|u| !u.trim().is_empty());
            // FMI 3.0 arrays may list several start values; a scalar has one.
            let start = match typed.attribute("start") {
                Some(s) => s.split_whitespace().next().and_then(|x| x.parse().ok()),
                None => None,
            };
            variables.push(Variable {
                name,
                vr,
                causality: v.attribute("causality").unwrap_or("local").to_string(),
                description: v.attribute("description").unwrap_or("").to_string(),
                unit,
                start,
                array: v.children().any(|c| c.has_tag_name("Dimension")),
            });
        }
    }
    Ok(Description {
        version,
        model_name: root.attribute("modelName").unwrap_or(&model_identifier).to_string(),
        guid: root.attribute(if version == FmiVersion::V2 { "guid" } else { "instantiationToken" }).unwrap_or("").to_string(),
        model_identifier,
        can_get_set_state,
        variables,
        units,
        experiment,
    })
}

// ---------------------------------------------------------------------------------------------
// Units and mapping

/// What a port variable carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    Flow,
    Pressure,
}

impl Quantity {
    fn word(self) -> &'static str {
        match self {
            Quantity::Flow => "flow",
            Quantity::Pressure => "pressure",
        }
    }
    /// (kg, m, s) exponents.
    fn dims(self) -> (i32, i32, i32) {
        match self {
            Quantity::Flow => (0, 3, -1),
            Quantity::Pressure => (1, -1, -2),
        }
    }
    /// cusp's unit: ml/s and dyn/cm², in SI.
    fn cusp_si(self) -> f64 {
        match self {
            Quantity::Flow => 1e-6,
            Quantity::Pressure => 0.1,
        }
    }
}

/// Units cusp converts by name (value in SI = factor · value), for FMUs that name a unit
/// without defining it and for the scene's `flow_unit` / `pressure_unit`.
pub const KNOWN_UNITS: &[(&str, Quantity, f64)] = &[
    ("m3/s", Quantity::Flow, 1.0),
    ("l/s", Quantity::Flow, 1e-3),
    ("L/s", Quantity::Flow, 1e-3),
    ("l/min", Quantity::Flow, 1e-3 / 60.0),
    ("L/min", Quantity::Flow, 1e-3 / 60.0),
    ("ml/s", Quantity::Flow, 1e-6),
    ("mL/s", Quantity::Flow, 1e-6),
    ("cm3/s", Quantity::Flow, 1e-6),
    ("ml/min", Quantity::Flow, 1e-6 / 60.0),
    ("mL/min", Quantity::Flow, 1e-6 / 60.0),
    ("Pa", Quantity::Pressure, 1.0),
    ("kPa", Quantity::Pressure, 1e3),
    ("bar", Quantity::Pressure, 1e5),
    ("dyn/cm2", Quantity::Pressure, 0.1),
    ("mmHg", Quantity::Pressure, lpn::units::MMHG * 0.1),
];

fn known_units(q: Quantity) -> String {
    KNOWN_UNITS.iter().filter(|u| u.1 == q).map(|u| u.0).collect::<Vec<_>>().join(", ")
}

/// SI factor of a unit named in the scene.
pub fn stated_unit(name: &str, q: Quantity) -> std::result::Result<f64, String> {
    KNOWN_UNITS
        .iter()
        .find(|u| u.0 == name.trim() && u.1 == q)
        .map(|u| u.2)
        .ok_or_else(|| format!("unknown {} unit \"{name}\"; valid: {}", q.word(), known_units(q)))
}

/// In which direction the FMU counts a port's flow positive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowPositive {
    /// Positive when blood enters the FMU (e.g. the inflow of a Windkessel).
    IntoFmu,
    /// Positive when blood leaves the FMU (e.g. the outflow of a ventricle model).
    OutOfFmu,
}

/// How one port is served by named FMU variables (`[circulation.port.<name>]`).
#[derive(Debug, Clone, PartialEq)]
pub struct PortMapping {
    /// The port name on cusp's side (`lv`, `aorta`).
    pub port: String,
    pub kind: PortKind,
    /// The FMU's real input that takes the port's flow.
    pub flow: String,
    /// The FMU's real output that gives the port's pressure.
    pub pressure: String,
    pub flow_positive: FlowPositive,
    /// Units where the FMU declares none (names of [`KNOWN_UNITS`]).
    pub flow_unit: Option<String>,
    pub pressure_unit: Option<String>,
}

/// One port as the importer drives it.
#[derive(Debug, Clone, PartialEq)]
pub struct Port {
    pub info: PortInfo,
    pub vr_flow: u32,
    pub vr_pressure: u32,
    /// FMU flow = `flow_scale` · cusp flow (ml/s), sign included.
    pub flow_scale: f64,
    /// cusp pressure (dyn/cm²) = `pressure_scale` · FMU pressure.
    pub pressure_scale: f64,
}

impl Description {
    fn var(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }

    fn names_of(&self, causality: &str) -> String {
        let v: Vec<&str> = self.variables.iter().filter(|v| v.causality == causality && !v.array).map(|v| v.name.as_str()).collect();
        if v.is_empty() {
            "none".into()
        } else {
            v.join(", ")
        }
    }

    /// SI factor of the unit of `var`: the FMU's declaration (through its `<UnitDefinitions>`,
    /// else by name), or the scene's `stated` one (`key` names it in errors) when it declares
    /// none; `None` when neither says.
    fn unit_factor(&self, var: &Variable, q: Quantity, stated: Option<&str>, key: &str) -> std::result::Result<Option<f64>, String> {
        let stated_si = match stated {
            Some(s) => Some(stated_unit(s, q).map_err(|e| format!("`{key}`: {e}"))?),
            None => None,
        };
        let Some(unit) = &var.unit else { return Ok(stated_si) };
        let (kg, m, s) = q.dims();
        let declared = match self.units.iter().find(|u| &u.name == unit).and_then(|u| u.base) {
            Some(b) => {
                if (b.kg, b.m, b.s, b.other) != (kg, m, s, false) {
                    return Err(format!(
                        "variable `{}` is the port's {}, but its unit `{unit}` is kg^{} m^{} s^{}{} in the FMU's <UnitDefinitions>, not a {} (kg^{kg} m^{m} s^{s})",
                        var.name,
                        q.word(),
                        b.kg,
                        b.m,
                        b.s,
                        if b.other { " with other base units" } else { "" },
                        q.word()
                    ));
                }
                if b.offset != 0.0 {
                    return Err(format!("variable `{}`: unit `{unit}` has an offset ({}) in the FMU's <UnitDefinitions>; cusp converts {} units by a factor only", var.name, b.offset, q.word()));
                }
                if !(b.factor.is_finite() && b.factor > 0.0) {
                    return Err(format!("variable `{}`: unit `{unit}` has factor {} in the FMU's <UnitDefinitions>; it must be positive", var.name, b.factor));
                }
                b.factor
            }
            None => stated_unit(unit, q).map_err(|_| {
                format!(
                    "variable `{}` declares unit `{unit}`, which the FMU's <UnitDefinitions> does not define with a <BaseUnit> and cusp does not know; known {} units: {}",
                    var.name,
                    q.word(),
                    known_units(q)
                )
            })?,
        };
        if let (Some(st), Some(name)) = (stated_si, stated) {
            if ((st - declared) / declared).abs() > 1e-12 {
                return Err(format!("`{key}` = \"{name}\" disagrees with the unit `{unit}` the FMU declares for `{}`; drop the key (the FMU's declaration is used) or correct it", var.name));
            }
        }
        Ok(Some(declared))
    }

    /// The port of `mapping`, or the error naming the key and the valid choices. `key` is the
    /// scene key of the mapping, e.g. `circulation.port.aorta`.
    pub fn mapped_port(&self, m: &PortMapping, key: &str) -> std::result::Result<Port, String> {
        let find = |name: &str, causality: &str, what: &str, k: &str| -> std::result::Result<&Variable, String> {
            let v = self.var(name).ok_or_else(|| {
                format!("`{key}.{k}` = \"{name}\": the FMU has no real variable of that name; its real {causality}s: {}", self.names_of(causality))
            })?;
            if v.causality != causality {
                return Err(format!("`{key}.{k}` = \"{name}\": that variable has causality {}, but the port's {what} must be an {causality}; the FMU's real {causality}s: {}", v.causality, self.names_of(causality)));
            }
            if v.array {
                return Err(format!("`{key}.{k}` = \"{name}\" is an array variable; a port needs a scalar"));
            }
            Ok(v)
        };
        let q = find(&m.flow, "input", "flow", "flow")?;
        let p = find(&m.pressure, "output", "pressure", "pressure")?;
        let need = |what: &str, k: &str, v: &Variable, q: Quantity| {
            format!("the FMU declares no unit for `{}` (the port's {what}); give `{key}.{k}` (valid: {})", v.name, known_units(q))
        };
        let q_si = self.unit_factor(q, Quantity::Flow, m.flow_unit.as_deref(), &format!("{key}.flow_unit"))?.ok_or_else(|| need("flow", "flow_unit", q, Quantity::Flow))?;
        let p_si = self.unit_factor(p, Quantity::Pressure, m.pressure_unit.as_deref(), &format!("{key}.pressure_unit"))?.ok_or_else(|| need("pressure", "pressure_unit", p, Quantity::Pressure))?;
        // cusp's flow is positive forward: out of the circulation at an inlet port (into the 3D
        // domain), into it at an outlet port.
        let into_fmu = match m.kind {
            PortKind::Outlet => 1.0,
            PortKind::Inlet => -1.0,
        };
        let sign = match m.flow_positive {
            FlowPositive::IntoFmu => into_fmu,
            FlowPositive::OutOfFmu => -into_fmu,
        };
        Ok(Port { info: PortInfo { name: m.port.clone(), kind: m.kind }, vr_flow: q.vr, vr_pressure: p.vr, flow_scale: sign * scale(Quantity::Flow.cusp_si(), q_si), pressure_scale: scale(p_si, Quantity::Pressure.cusp_si()) })
    }

    /// The ports of cusp's export convention (`Q_<port>` inputs, `P_<port>` outputs); units as
    /// the FMU declares them, cusp's where it declares none.
    pub fn convention_ports(&self) -> std::result::Result<Vec<Port>, String> {
        let mut ports = Vec::new();
        for q in self.variables.iter().filter(|v| v.causality == "input" && !v.array) {
            let Some(port) = q.name.strip_prefix("Q_") else { continue };
            let Some(p) = self.variables.iter().find(|v| v.causality == "output" && v.name.strip_prefix("P_") == Some(port)) else {
                return Err(format!("input {} has no matching output P_{port}", q.name));
            };
            let kind = if q.description.to_lowercase().contains("inlet") { PortKind::Inlet } else { PortKind::Outlet };
            let q_si = self.unit_factor(q, Quantity::Flow, None, "")?.unwrap_or(Quantity::Flow.cusp_si());
            let p_si = self.unit_factor(p, Quantity::Pressure, None, "")?.unwrap_or(Quantity::Pressure.cusp_si());
            ports.push(Port { info: PortInfo { name: port.to_string(), kind }, vr_flow: q.vr, vr_pressure: p.vr, flow_scale: scale(Quantity::Flow.cusp_si(), q_si), pressure_scale: scale(p_si, Quantity::Pressure.cusp_si()) });
        }
        if ports.is_empty() {
            return Err(format!(
                "no ports: without a mapping cusp expects real inputs Q_<port> with outputs P_<port>; the FMU's real inputs are [{}] and outputs [{}]; map them per port in the scene (`[circulation.port.<name>]` with `flow`, `pressure`, `flow_positive`; docs/scenes.md)",
                self.names_of("input"),
                self.names_of("output")
            ));
        }
        Ok(ports)
    }
}

/// a / b, exactly 1 when the two agree to 12 digits (cusp's own units written and read back).
fn scale(a: f64, b: f64) -> f64 {
    let r = a / b;
    if (r - 1.0).abs() < 1e-12 {
        1.0
    } else {
        r
    }
}

// ---------------------------------------------------------------------------------------------
// The C API

/// The FMU's log: the most recent messages, quoted by errors.
#[derive(Default)]
struct Log {
    lines: Mutex<Vec<String>>,
}

impl Log {
    fn push(&self, status: Status, category: &str, message: &str) {
        let word = match status {
            0 => "ok",
            1 => "warning",
            2 => "discard",
            3 => "error",
            4 => "fatal",
            _ => "status",
        };
        let line = if category.is_empty() { format!("[{word}] {message}") } else { format!("[{word}, {category}] {message}") };
        if status == WARNING {
            eprintln!("fmu: {line}");
        }
        if let Ok(mut l) = self.lines.lock() {
            l.push(line);
            if l.len() > KEEP_LOG {
                l.remove(0);
            }
        }
    }

    fn take(&self) -> Vec<String> {
        self.lines.lock().map(|mut l| std::mem::take(&mut *l)).unwrap_or_default()
    }
}

fn text(p: *const c_char) -> String {
    if p.is_null() {
        String::new()
    } else {
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }
}

#[repr(C)]
struct CallbackFunctions {
    /// The C shim `cusp_fmi2_logger` (variadic: it formats the message and calls
    /// [`cusp_fmi2_log`]).
    logger: unsafe extern "C" fn(*mut c_void, *const c_char, Status, *const c_char, *const c_char, ...),
    allocate_memory: extern "C" fn(usize, usize) -> *mut c_void,
    free_memory: extern "C" fn(*mut c_void),
    step_finished: Option<extern "C" fn(*mut c_void, Status)>,
    component_environment: *mut c_void,
}

extern "C" {
    // src/coupling/c/fmi2_logger.c: formats the printf-style message, then calls cusp_fmi2_log.
    fn cusp_fmi2_logger(env: *mut c_void, instance: *const c_char, status: Status, category: *const c_char, message: *const c_char, ...);
}

/// The FMI 2.0 logger's formatted text, from the C shim.
#[no_mangle]
extern "C" fn cusp_fmi2_log(env: *mut c_void, _instance: *const c_char, status: Status, category: *const c_char, text_: *const c_char) {
    if let Some(log) = unsafe { (env as *const Log).as_ref() } {
        log.push(status, &text(category), &text(text_));
    }
}

extern "C" fn logger3(env: *mut c_void, status: Status, category: *const c_char, message: *const c_char) {
    if let Some(log) = unsafe { (env as *const Log).as_ref() } {
        log.push(status, &text(category), &text(message));
    }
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

type Fmi3Logger = extern "C" fn(*mut c_void, Status, *const c_char, *const c_char);

struct Api2 {
    instantiate: unsafe extern "C" fn(*const c_char, c_int, *const c_char, *const c_char, *const CallbackFunctions, c_int, c_int) -> Component,
    setup_experiment: unsafe extern "C" fn(Component, c_int, f64, f64, c_int, f64) -> Status,
    enter_init: unsafe extern "C" fn(Component) -> Status,
    set_real: unsafe extern "C" fn(Component, *const u32, usize, *const f64) -> Status,
    get_real: unsafe extern "C" fn(Component, *const u32, usize, *mut f64) -> Status,
    do_step: unsafe extern "C" fn(Component, f64, f64, c_int) -> Status,
}

#[allow(clippy::type_complexity)]
struct Api3 {
    instantiate: unsafe extern "C" fn(*const c_char, *const c_char, *const c_char, bool, bool, bool, bool, *const u32, usize, *mut c_void, Option<Fmi3Logger>, *mut c_void) -> Component,
    enter_init: unsafe extern "C" fn(Component, bool, f64, f64, bool, f64) -> Status,
    set_float64: unsafe extern "C" fn(Component, *const u32, usize, *const f64, usize) -> Status,
    get_float64: unsafe extern "C" fn(Component, *const u32, usize, *mut f64, usize) -> Status,
    do_step: unsafe extern "C" fn(Component, f64, f64, bool, *mut bool, *mut bool, *mut bool, *mut f64) -> Status,
}

enum Calls {
    V2(Api2),
    V3(Api3),
}

/// The functions both standards share by signature (names differ by prefix).
struct Api {
    calls: Calls,
    free_instance: unsafe extern "C" fn(Component),
    exit_init: unsafe extern "C" fn(Component) -> Status,
    reset: unsafe extern "C" fn(Component) -> Status,
    get_state: Option<unsafe extern "C" fn(Component, *mut FmuState) -> Status>,
    set_state: Option<unsafe extern "C" fn(Component, FmuState) -> Status>,
    free_state: Option<unsafe extern "C" fn(Component, *mut FmuState) -> Status>,
}

static UNPACKED: AtomicU64 = AtomicU64::new(0);

/// An FMI 2.0 or 3.0 co-simulation FMU as a circulation.
pub struct FmuCirculation {
    api: Api,
    _lib: libloading::Library,
    dir: PathBuf,
    desc: Description,
    ports: Vec<PortInfo>,
    mapped: Vec<Port>,
    vr_q: Vec<u32>,
    vr_p: Vec<u32>,
    instance: Component,
    /// Boxed so that its address, the FMU's environment pointer, never moves.
    log: Box<Log>,
    callbacks: Box<CallbackFunctions>,
    /// Set once a call returned Fatal: nothing more may be called.
    fatal: bool,
    /// `(steps taken, t_ns)`; None before initialize.
    position: Option<(u64, i64)>,
    states: std::cell::RefCell<Vec<(u64, FmuState)>>,
    next_state: std::cell::Cell<u64>,
    /// Why the last `save` holds no state, if it failed.
    save_error: std::cell::RefCell<Option<String>>,
    q_buf: Vec<f64>,
    out: Vec<f64>,
}

// SAFETY: an FMI instance may be used from any one thread at a time; this type is not Sync and
// every call takes &mut self or happens inside one &self call.
unsafe impl Send for FmuCirculation {}

impl FmuCirculation {
    /// Unpack and load an FMU whose ports follow cusp's convention (`Q_<port>`, `P_<port>`).
    pub fn open(path: &Path) -> Result<FmuCirculation> {
        Self::open_with(path, None, "")
    }

    /// Unpack and load an FMU; with `mapping`, the one port it names is served by the FMU
    /// variables it names (`key`, e.g. `circulation.port.aorta`, names it in errors).
    pub fn open_with(path: &Path, mapping: Option<&PortMapping>, key: &str) -> Result<FmuCirculation> {
        let err = |m: String| Error::Coupling(format!("FMU {}: {m}", path.display()));
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut zip = zip::ZipArchive::new(file).map_err(|e| err(format!("not a zip archive: {e}")))?;
        let dir = std::env::temp_dir().join(format!("cusp-fmu-{}-{}", std::process::id(), UNPACKED.fetch_add(1, Ordering::Relaxed)));
        zip.extract(&dir).map_err(|e| err(format!("unpacking to {}: {e}", dir.display())))?;
        let result = Self::load(path, &dir, mapping, key);
        if result.is_err() {
            let _ = std::fs::remove_dir_all(&dir);
        }
        result
    }

    fn load(path: &Path, dir: &Path, mapping: Option<&PortMapping>, key: &str) -> Result<FmuCirculation> {
        let err = |m: String| Error::Coupling(format!("FMU {}: {m}", path.display()));
        let xml_path = dir.join("modelDescription.xml");
        let xml = std::fs::read_to_string(&xml_path).map_err(|e| err(format!("no modelDescription.xml ({e})")))?;
        let desc = parse_description(&xml).map_err(err)?;
        let mapped = match mapping {
            Some(m) => vec![desc.mapped_port(m, key).map_err(err)?],
            None => desc.convention_ports().map_err(err)?,
        };
        let platform = match desc.version {
            FmiVersion::V2 => "linux64".to_string(),
            FmiVersion::V3 => format!("{}-linux", std::env::consts::ARCH),
        };
        let so = dir.join("binaries").join(&platform).join(format!("{}.so", desc.model_identifier));
        if !so.is_file() {
            let have: Vec<String> = std::fs::read_dir(dir.join("binaries")).map(|r| r.filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned())).collect()).unwrap_or_default();
            return Err(err(format!("no binary binaries/{platform}/{}.so for this platform (FMI {}); the FMU has binaries for [{}]", desc.model_identifier, desc.version.as_str(), have.join(", "))));
        }
        // SAFETY: loading a library runs its initialisers; an FMU is trusted code by design.
        let lib = match unsafe { libloading::Library::new(&so) } {
            Ok(l) => l,
            // A PythonFMU-built binary leaves Python's symbols to the host: give it libpython
            // and load it again.
            Err(e) if needs_python(&e.to_string()) => {
                let first = e.to_string();
                let py = host_python().map_err(|why| err(load_error(&so, &format!("{first}; {why}"))))?;
                unsafe { libloading::Library::new(&so) }.map_err(|e| err(load_error(&so, &format!("{e} (with {} loaded)", py.display()))))?
            }
            Err(e) => return Err(err(load_error(&so, &e.to_string()))),
        };
        let pre = desc.version.prefix();
        macro_rules! sym {
            ($name:expr) => {{
                let name = format!("{pre}{}", $name);
                *unsafe { lib.get(name.as_bytes()) }.map_err(|e| err(format!("the binary lacks {name}: {e}")))?
            }};
        }
        let state = desc.can_get_set_state;
        macro_rules! opt_sym {
            ($v2:literal, $v3:literal) => {{
                let name = if desc.version == FmiVersion::V2 { $v2 } else { $v3 };
                if state {
                    unsafe { lib.get(name.as_bytes()) }.ok().map(|s| *s)
                } else {
                    None
                }
            }};
        }
        let calls = match desc.version {
            FmiVersion::V2 => Calls::V2(Api2 {
                instantiate: sym!("Instantiate"),
                setup_experiment: sym!("SetupExperiment"),
                enter_init: sym!("EnterInitializationMode"),
                set_real: sym!("SetReal"),
                get_real: sym!("GetReal"),
                do_step: sym!("DoStep"),
            }),
            FmiVersion::V3 => Calls::V3(Api3 {
                instantiate: sym!("InstantiateCoSimulation"),
                enter_init: sym!("EnterInitializationMode"),
                set_float64: sym!("SetFloat64"),
                get_float64: sym!("GetFloat64"),
                do_step: sym!("DoStep"),
            }),
        };
        let api = Api {
            calls,
            free_instance: sym!("FreeInstance"),
            exit_init: sym!("ExitInitializationMode"),
            reset: sym!("Reset"),
            get_state: opt_sym!("fmi2GetFMUstate", "fmi3GetFMUState"),
            set_state: opt_sym!("fmi2SetFMUstate", "fmi3SetFMUState"),
            free_state: opt_sym!("fmi2FreeFMUstate", "fmi3FreeFMUState"),
        };
        let ports: Vec<PortInfo> = mapped.iter().map(|p| p.info.clone()).collect();
        let vr_q = mapped.iter().map(|p| p.vr_flow).collect();
        let vr_p = mapped.iter().map(|p| p.vr_pressure).collect();
        let n = ports.len();
        let log = Box::<Log>::default();
        let callbacks = Box::new(CallbackFunctions { logger: cusp_fmi2_logger, allocate_memory, free_memory, step_finished: None, component_environment: &*log as *const Log as *mut c_void });
        Ok(FmuCirculation {
            api,
            _lib: lib,
            dir: dir.to_path_buf(),
            desc,
            ports,
            mapped,
            vr_q,
            vr_p,
            instance: std::ptr::null_mut(),
            log,
            callbacks,
            fatal: false,
            position: None,
            states: Default::default(),
            next_state: Default::default(),
            save_error: Default::default(),
            q_buf: vec![0.0; n],
            out: vec![0.0; n],
        })
    }

    pub fn description(&self) -> &Description {
        &self.desc
    }

    /// The ports with their value references and unit factors.
    pub fn mapped_ports(&self) -> &[Port] {
        &self.mapped
    }

    fn failed(&self, what: &str, detail: String, t_ns: i64) -> LpnError {
        let log = self.log.take();
        let said = if log.is_empty() { "; the FMU logged nothing".to_string() } else { format!("; the FMU logged: {}", log.join(" | ")) };
        ProtocolError::ModelFailed(format!("FMU `{}`: {}{what} {detail} at t = {} s{said}", self.desc.model_name, self.desc.version.prefix(), lpn::units::ns_to_s(t_ns))).into()
    }

    fn check(&mut self, what: &str, status: Status, t_ns: i64) -> std::result::Result<(), LpnError> {
        if status == OK || status == WARNING {
            return Ok(());
        }
        let s = match status {
            2 => "Discard",
            3 => "Error",
            4 => "Fatal",
            5 => "Pending",
            _ => "an unknown status",
        };
        if status == FATAL {
            self.fatal = true;
        }
        Err(self.failed(what, format!("returned {s} ({status})"), t_ns))
    }

    fn alive(&self, t_ns: i64) -> std::result::Result<(), LpnError> {
        if self.fatal {
            Err(ProtocolError::ModelFailed(format!("FMU `{}` returned Fatal earlier (t ≤ {} s); no further call is allowed", self.desc.model_name, lpn::units::ns_to_s(t_ns))).into())
        } else {
            Ok(())
        }
    }

    /// FMU time of cusp time `t_ns`.
    fn fmu_time(&self, t_ns: i64) -> f64 {
        self.desc.experiment.start_s.unwrap_or(0.0) + lpn::units::ns_to_s(t_ns)
    }

    fn read_pressures(&mut self, t_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        let n = self.vr_p.len();
        let st = match &self.api.calls {
            Calls::V2(a) => unsafe { (a.get_real)(self.instance, self.vr_p.as_ptr(), n, self.out.as_mut_ptr()) },
            Calls::V3(a) => unsafe { (a.get_float64)(self.instance, self.vr_p.as_ptr(), n, self.out.as_mut_ptr(), n) },
        };
        self.check(if self.desc.version == FmiVersion::V2 { "GetReal" } else { "GetFloat64" }, st, t_ns)?;
        let p: Vec<f64> = self.out.iter().zip(&self.mapped).map(|(v, m)| v * m.pressure_scale).collect();
        if let Some((i, v)) = p.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(self.failed(if self.desc.version == FmiVersion::V2 { "GetReal" } else { "GetFloat64" }, format!("gave the non-finite pressure {v} at port `{}`", self.ports[i].name), t_ns));
        }
        Ok(p)
    }

    fn set_flows(&mut self, flows: &[f64], t_ns: i64) -> std::result::Result<(), LpnError> {
        for ((b, q), m) in self.q_buf.iter_mut().zip(flows).zip(&self.mapped) {
            *b = q * m.flow_scale;
        }
        let n = self.vr_q.len();
        let st = match &self.api.calls {
            Calls::V2(a) => unsafe { (a.set_real)(self.instance, self.vr_q.as_ptr(), n, self.q_buf.as_ptr()) },
            Calls::V3(a) => unsafe { (a.set_float64)(self.instance, self.vr_q.as_ptr(), n, self.q_buf.as_ptr(), n) },
        };
        self.check(if self.desc.version == FmiVersion::V2 { "SetReal" } else { "SetFloat64" }, st, t_ns)
    }

    /// One FMU step from cusp time `t0_ns` to `t1_ns`.
    fn do_step(&mut self, t0_ns: i64, t1_ns: i64) -> std::result::Result<(), LpnError> {
        let (t, h) = (self.fmu_time(t0_ns), lpn::units::ns_to_s(t1_ns - t0_ns));
        let (st, terminate) = match &self.api.calls {
            Calls::V2(a) => (unsafe { (a.do_step)(self.instance, t, h, 0) }, false),
            Calls::V3(a) => {
                let (mut event, mut terminate, mut early, mut last) = (false, false, false, 0.0);
                let st = unsafe { (a.do_step)(self.instance, t, h, false, &mut event, &mut terminate, &mut early, &mut last) };
                if st <= WARNING && early {
                    return Err(self.failed("DoStep", format!("returned early at FMU time {last} s (early return was not allowed)"), t0_ns));
                }
                (st, terminate)
            }
        };
        self.check("DoStep", st, t0_ns)?;
        if terminate {
            return Err(self.failed("DoStep", "asked to terminate the simulation".into(), t0_ns));
        }
        Ok(())
    }

    fn free_states(&mut self) {
        if let Some(free) = self.api.free_state {
            for (_, mut s) in self.states.get_mut().drain(..) {
                unsafe { free(self.instance, &mut s) };
            }
        }
        self.states.get_mut().clear();
    }

    fn instantiate(&mut self, t0_ns: i64) -> std::result::Result<(), LpnError> {
        let name = CString::new("cusp").unwrap_or_default();
        let guid = CString::new(self.desc.guid.clone()).map_err(|_| LpnError::BadInput("FMU guid contains a NUL byte".into()))?;
        let resources = self.dir.join("resources");
        let env = &*self.log as *const Log as *mut c_void;
        self.instance = match &self.api.calls {
            Calls::V2(a) => {
                // FMI 2.0: a file URI.
                let res = format!("file://{}", resources.display()).replace(' ', "%20");
                let res = CString::new(res).map_err(|_| LpnError::BadInput("resource path contains a NUL byte".into()))?;
                unsafe { (a.instantiate)(name.as_ptr(), CO_SIMULATION, guid.as_ptr(), res.as_ptr(), &*self.callbacks, 0, 0) }
            }
            Calls::V3(a) => {
                // FMI 3.0: a native path ending in a separator.
                let res = CString::new(format!("{}/", resources.display())).map_err(|_| LpnError::BadInput("resource path contains a NUL byte".into()))?;
                unsafe { (a.instantiate)(name.as_ptr(), guid.as_ptr(), res.as_ptr(), false, false, false, false, std::ptr::null(), 0, env, Some(logger3), std::ptr::null_mut()) }
            }
        };
        if self.instance.is_null() {
            let what = if self.desc.version == FmiVersion::V2 { "Instantiate" } else { "InstantiateCoSimulation" };
            return Err(self.failed(what, "returned no instance".into(), t0_ns));
        }
        Ok(())
    }
}

fn needs_python(e: &str) -> bool {
    e.contains("_Py") || e.contains("libpython") || e.contains("Py_")
}

/// Load the shared libpython of the host's Python (`$CUSP_LIBPYTHON`, else the one `python3` on
/// the PATH was built with) into the process, its symbols global, once; and point the embedded
/// interpreter at that Python's home (`PYTHONHOME`, unless set). Gives the library's path, or
/// why none could be loaded.
fn host_python() -> std::result::Result<PathBuf, String> {
    static LOADED: std::sync::OnceLock<std::result::Result<PathBuf, String>> = std::sync::OnceLock::new();
    LOADED
        .get_or_init(|| {
            let (lib, home) = match std::env::var_os("CUSP_LIBPYTHON") {
                Some(p) => (PathBuf::from(p), None),
                None => {
                    let code = "import sys, sysconfig, os; print(os.path.join(sysconfig.get_config_var('LIBDIR') or '', sysconfig.get_config_var('LDLIBRARY') or '')); print(sys.base_prefix)";
                    let o = std::process::Command::new("python3").args(["-c", code]).output().map_err(|e| format!("no python3 on the PATH to take libpython from ({e}); set CUSP_LIBPYTHON to the path of libpython3.x.so"))?;
                    let text = String::from_utf8_lossy(&o.stdout).into_owned();
                    let mut lines = text.lines();
                    let (lib, home) = (lines.next().unwrap_or("").trim().to_string(), lines.next().unwrap_or("").trim().to_string());
                    if !o.status.success() || !lib.ends_with(".so") && !lib.contains(".so.") {
                        return Err(format!("python3 on the PATH has no shared libpython (LDLIBRARY `{lib}`: built without --enable-shared); install one with its shared library (e.g. the libpython3.x package) or set CUSP_LIBPYTHON"));
                    }
                    (PathBuf::from(lib), Some(home))
                }
            };
            if let Some(h) = home.filter(|h| !h.is_empty()) {
                if std::env::var_os("PYTHONHOME").is_none() {
                    // Before any thread of the FMU reads the environment; the embedded
                    // interpreter finds its standard library there.
                    std::env::set_var("PYTHONHOME", h);
                }
            }
            // SAFETY: libpython's initialisers are its own; it is kept for the process's life.
            let l = unsafe { libloading::os::unix::Library::open(Some(&lib), libc::RTLD_NOW | libc::RTLD_GLOBAL) }.map_err(|e| format!("loading {}: {e}; set CUSP_LIBPYTHON to a loadable libpython3.x.so", lib.display()))?;
            std::mem::forget(l);
            Ok(lib)
        })
        .clone()
}

/// The loader's error, with what to do when the FMU needs a runtime the process lacks.
fn load_error(so: &Path, e: &str) -> String {
    if needs_python(e) {
        format!(
            "loading {}: {e}. The FMU needs libpython (a PythonFMU-built FMU embeds Python): cusp loads the shared libpython of `python3` on the PATH, or the file $CUSP_LIBPYTHON names; install a Python with its shared library (e.g. the libpython3.x package) or set CUSP_LIBPYTHON, or start cusp with LD_PRELOAD=<path of libpython3.x.so>",
            so.display()
        )
    } else {
        format!("loading {}: {e}", so.display())
    }
}

impl Drop for FmuCirculation {
    fn drop(&mut self) {
        if !self.instance.is_null() && !self.fatal {
            self.free_states();
            unsafe { (self.api.free_instance)(self.instance) };
        }
        self.instance = std::ptr::null_mut();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Circulation for FmuCirculation {
    fn name(&self) -> &str {
        &self.desc.model_name
    }

    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    fn initialize(&mut self, t0_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        self.alive(t0_ns)?;
        if self.instance.is_null() {
            self.instantiate(t0_ns)?;
        } else {
            self.free_states();
            let st = unsafe { (self.api.reset)(self.instance) };
            self.check("Reset", st, t0_ns)?;
        }
        let t0 = self.fmu_time(t0_ns);
        let tol = self.desc.experiment.tolerance;
        let st = match &self.api.calls {
            Calls::V2(a) => {
                let (setup, enter) = (a.setup_experiment, a.enter_init);
                let st = unsafe { setup(self.instance, tol.is_some() as c_int, tol.unwrap_or(0.0), t0, 0, 0.0) };
                self.check("SetupExperiment", st, t0_ns)?;
                unsafe { enter(self.instance) }
            }
            Calls::V3(a) => unsafe { (a.enter_init)(self.instance, tol.is_some(), tol.unwrap_or(0.0), t0, false, 0.0) },
        };
        self.check("EnterInitializationMode", st, t0_ns)?;
        let st = unsafe { (self.api.exit_init)(self.instance) };
        self.check("ExitInitializationMode", st, t0_ns)?;
        let p = self.read_pressures(t0_ns)?;
        self.position = Some((0, t0_ns));
        Ok(p)
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
        let (n, t_n) = self.position.ok_or(ProtocolError::NotInitialized { request: "step".into() })?;
        self.alive(t_ns)?;
        if t_ns != t_n {
            return Err(ProtocolError::WrongTime { step: n + 1, expected_t_ns: t_n, got_t_ns: t_ns }.into());
        }
        if dt_ns <= 0 {
            return Err(LpnError::BadInput(format!("dt = {dt_ns} ns must be positive")));
        }
        if flows.len() != self.ports.len() {
            return Err(LpnError::PortCount { expected: self.ports.len(), got: flows.len() });
        }
        self.set_flows(flows, t_ns)?;
        // A step longer than the FMU's default step size: that many equal FMU steps, the
        // boundaries from integers.
        let sub = match self.desc.experiment.step_s {
            Some(h) if h > 0.0 && h.is_finite() => ((dt_ns as f64 * 1e-9 / h) * (1.0 - 1e-12)).ceil().max(1.0) as i64,
            _ => 1,
        };
        for k in 0..sub {
            let a = t_ns + (dt_ns as i128 * k as i128 / sub as i128) as i64;
            let b = t_ns + (dt_ns as i128 * (k + 1) as i128 / sub as i128) as i64;
            self.do_step(a, b)?;
        }
        let p = self.read_pressures(t_ns + dt_ns)?;
        self.position = Some((n + 1, t_ns + dt_ns));
        Ok(p)
    }

    fn can_roll_back(&self) -> std::result::Result<(), LpnError> {
        let flag = self.desc.version.state_flag();
        let reason = if !self.desc.can_get_set_state {
            format!("its modelDescription.xml does not declare {flag}=\"true\"")
        } else if self.api.get_state.is_none() || self.api.set_state.is_none() {
            let p = self.desc.version.prefix();
            let s = if self.desc.version == FmiVersion::V2 { "state" } else { "State" };
            format!("it declares {flag}=\"true\" but its binary lacks {p}GetFMU{s} or {p}SetFMU{s}")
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
        if let (Some(get), false, false) = (self.api.get_state, self.instance.is_null(), self.fatal) {
            let mut s: FmuState = std::ptr::null_mut();
            let st = unsafe { get(self.instance, &mut s) };
            if st <= WARNING && !s.is_null() {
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
            } else {
                let log = self.log.take();
                *self.save_error.borrow_mut() = Some(format!("{}GetFMU{} at t = {} s returned status {st}{}", self.desc.version.prefix(), if self.desc.version == FmiVersion::V2 { "state" } else { "State" }, lpn::units::ns_to_s(t_ns), if log.is_empty() { String::new() } else { format!("; the FMU logged: {}", log.join(" | ")) }));
            }
        }
        Snapshot { model: self.desc.model_name.clone(), t_ns, step, values }
    }

    fn restore(&mut self, snapshot: &Snapshot) -> std::result::Result<(), LpnError> {
        self.can_roll_back()?;
        self.alive(snapshot.t_ns)?;
        if snapshot.model != self.desc.model_name {
            return Err(LpnError::BadSnapshot(format!("snapshot of `{}`, this FMU is `{}`", snapshot.model, self.desc.model_name)));
        }
        let Some(set) = self.api.set_state else {
            return Err(LpnError::BadSnapshot(format!("FMU `{}` cannot set its state", self.desc.model_name)));
        };
        let Some(&id) = snapshot.values.first() else {
            let why = self.save_error.borrow_mut().take().unwrap_or_else(|| "it was taken before the FMU was initialised".into());
            return Err(LpnError::BadSnapshot(format!("FMU `{}`: the snapshot holds no FMU state: {why}", self.desc.model_name)));
        };
        let found = self.states.borrow().iter().find(|(i, _)| *i as f64 == id).map(|x| x.1);
        let Some(s) = found else {
            return Err(LpnError::BadSnapshot(format!("FMU state #{id} is not held any more (the {KEEP_STATES} most recent saves are kept)")));
        };
        let st = unsafe { set(self.instance, s) };
        self.check(if self.desc.version == FmiVersion::V2 { "SetFMUstate" } else { "SetFMUState" }, st, snapshot.t_ns)?;
        self.position = Some((snapshot.step, snapshot.t_ns));
        Ok(())
    }
}

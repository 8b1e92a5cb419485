//! The variable table: the one source of truth for an FMU's interface.
//!
//! Built from a loaded model, it fixes every variable's name, value reference, causality,
//! variability, initial, unit, start and description. `xml` writes modelDescription.xml from
//! it, and the instance dispatches `Get/SetReal` through it: value reference = index into the
//! table, so the two can never disagree.
//!
//! Layout (value references in this order):
//!
//! ```text
//!   0                  time            independent
//!   1 ..               Q_<port>        input   flow, ml/s       (one per port)
//!   ..                 P_<port>        output  pressure, dyn/cm² (display mmHg)
//!   ..                 <parameter>     parameter, fixed
//!   ..                 <state>         local, continuous (the model-exchange states)
//!   ..                 der(<state>)    local, continuous, derivative of the state
//! ```

use crate::model::FmuModel;
use lpn::units::MMHG;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    Independent,
    Parameter,
    Input,
    Output,
    Local,
}

impl Causality {
    pub fn as_str(self) -> &'static str {
        match self {
            Causality::Independent => "independent",
            Causality::Parameter => "parameter",
            Causality::Input => "input",
            Causality::Output => "output",
            Causality::Local => "local",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variability {
    Fixed,
    Continuous,
}

impl Variability {
    pub fn as_str(self) -> &'static str {
        match self {
            Variability::Fixed => "fixed",
            Variability::Continuous => "continuous",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Initial {
    Exact,
    Calculated,
}

impl Initial {
    pub fn as_str(self) -> &'static str {
        match self {
            Initial::Exact => "exact",
            Initial::Calculated => "calculated",
        }
    }
}

/// What a variable is bound to inside the instance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Time,
    /// Port flow (input), index into the port list.
    Flow(usize),
    /// Port pressure (output), index into the port list.
    Pressure(usize),
    /// Model parameter, index into `parameter_table()`.
    Parameter(usize),
    /// Model-exchange state, index into `states()`.
    State(usize),
    /// Derivative of state `i`.
    Derivative(usize),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub vr: u32,
    pub name: String,
    pub causality: Causality,
    pub variability: Variability,
    /// `None` where FMI forbids the attribute (independent, input).
    pub initial: Option<Initial>,
    /// Unit name as declared in `<UnitDefinitions>`, empty when dimensionless.
    pub unit: String,
    /// Display unit, if any (mmHg for pressures).
    pub display_unit: Option<&'static str>,
    pub start: Option<f64>,
    pub description: String,
    pub role: Role,
}

/// A unit with its SI decomposition, for `<UnitDefinitions>`.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitDef {
    pub name: String,
    /// Exponents of kg, m, s.
    pub kg: i32,
    pub m: i32,
    pub s: i32,
    /// Value in SI = factor · value in this unit.
    pub factor: f64,
    /// (name, factor): value in display unit = factor · value in this unit.
    pub display: Option<(&'static str, f64)>,
}

/// The known CGS units: name, kg, m, s exponents, factor to SI.
const UNITS: &[(&str, i32, i32, i32, f64)] = &[
    ("s", 0, 0, 1, 1.0),
    ("dyn/cm2", 1, -1, -2, 0.1),
    ("ml/s", 0, 3, -1, 1e-6),
    ("ml/s2", 0, 3, -2, 1e-6),
    ("ml", 0, 3, 0, 1e-6),
    ("dyn.s/cm5", 1, -4, -1, 1e5),
    ("dyn.s2/cm5", 1, -4, 0, 1e5),
    ("cm5/dyn", -1, 4, 2, 1e-5),
    ("cm2/dyn", -1, 1, 2, 10.0),
    ("g/cm4", 1, -4, 0, 1e5),
    ("dyn/cm5", 1, -4, -2, 1e5),
    ("cm", 0, 1, 0, 1e-2),
    ("g", 1, 0, 0, 1e-3),
    ("1/s", 0, 0, -1, 1.0),
    ("dyn/cm2/s", 1, -1, -3, 0.1),
];

/// Spellings a model might use for the same unit.
fn canonical_unit(u: &str) -> String {
    let t = u.trim().replace(' ', "");
    match t.as_str() {
        "dyn/cm^2" | "dyn·cm⁻²" | "dyn/cm²" | "Ba" | "barye" => "dyn/cm2".into(),
        "cm3/s" | "cm^3/s" | "mL/s" => "ml/s".into(),
        "cm3" | "cm^3" | "mL" => "ml".into(),
        "dyn*s/cm5" | "dyn·s/cm⁵" | "dyn.s/cm^5" | "dyn*s/cm^5" | "dyn·s·cm⁻⁵" => "dyn.s/cm5".into(),
        "dyn*s2/cm5" | "dyn·s²/cm⁵" | "dyn.s^2/cm^5" | "dyn*s^2/cm^5" => "dyn.s2/cm5".into(),
        "cm5/dyn" | "cm^5/dyn" | "cm⁵/dyn" | "ml/(dyn/cm2)" | "ml/(dyn/cm^2)" => "cm5/dyn".into(),
        "dyn/cm^5" | "dyn/cm⁵" => "dyn/cm5".into(),
        "-" | "1" => String::new(),
        _ => t,
    }
}

pub fn unit_def(name: &str) -> Option<UnitDef> {
    UNITS.iter().find(|u| u.0 == name).map(|&(n, kg, m, s, factor)| UnitDef {
        name: n.to_string(),
        kg,
        m,
        s,
        factor,
        display: (n == "dyn/cm2").then_some(("mmHg", 1.0 / MMHG)),
    })
}

/// A string with FMI-forbidden characters (control characters) replaced, for names.
fn clean_name(s: &str) -> String {
    s.chars().map(|c| if c.is_control() { '_' } else { c }).collect()
}

/// The variable table of one model.
#[derive(Debug, Clone, PartialEq)]
pub struct VariableTable {
    pub vars: Vec<Variable>,
    pub n_ports: usize,
    pub n_params: usize,
    pub n_states: usize,
    /// Units used, in order of first use, for `<UnitDefinitions>`.
    pub units: Vec<UnitDef>,
}

impl VariableTable {
    pub fn from_model(model: &dyn FmuModel) -> VariableTable {
        let mut vars: Vec<Variable> = Vec::new();
        let mut push = |name: String,
                        causality,
                        variability,
                        initial,
                        unit: String,
                        start,
                        description: String,
                        role| {
            let unit = canonical_unit(&unit);
            let display_unit = (unit == "dyn/cm2").then_some("mmHg");
            vars.push(Variable {
                vr: vars.len() as u32,
                name: clean_name(&name),
                causality,
                variability,
                initial,
                unit,
                display_unit,
                start,
                description,
                role,
            })
        };
        push(
            "time".into(),
            Causality::Independent,
            Variability::Continuous,
            None,
            "s".into(),
            None,
            "simulated time".into(),
            Role::Time,
        );
        let ports = model.ports();
        for (i, p) in ports.iter().enumerate() {
            let side = match p.kind {
                lpn::PortKind::Inlet => "inlet of the 3D domain, positive into it",
                lpn::PortKind::Outlet => "outlet of the 3D domain, positive out of it",
            };
            push(
                format!("Q_{}", p.name),
                Causality::Input,
                Variability::Continuous,
                None,
                "ml/s".into(),
                Some(0.0),
                format!("flow at port {} ({side})", p.name),
                Role::Flow(i),
            );
        }
        for (i, p) in ports.iter().enumerate() {
            push(
                format!("P_{}", p.name),
                Causality::Output,
                Variability::Continuous,
                Some(Initial::Calculated),
                "dyn/cm2".into(),
                None,
                format!("pressure at port {}", p.name),
                Role::Pressure(i),
            );
        }
        let params = model.parameter_table();
        for (i, p) in params.iter().enumerate() {
            push(
                p.name.clone(),
                Causality::Parameter,
                Variability::Fixed,
                Some(Initial::Exact),
                p.unit.clone(),
                Some(p.value),
                p.description.clone(),
                Role::Parameter(i),
            );
        }
        let names = model.state_names();
        let units = model.state_units();
        for (i, n) in names.iter().enumerate() {
            push(
                n.clone(),
                Causality::Local,
                Variability::Continuous,
                Some(Initial::Calculated),
                units.get(i).cloned().unwrap_or_default(),
                None,
                format!("state {n} (model exchange: integrated by the importer)"),
                Role::State(i),
            );
        }
        for (i, n) in names.iter().enumerate() {
            let u = units.get(i).map(|u| canonical_unit(u)).unwrap_or_default();
            let du = match u.as_str() {
                "" => "1/s".to_string(),
                "ml" => "ml/s".to_string(),
                "ml/s" => "ml/s2".to_string(),
                "dyn/cm2" => "dyn/cm2/s".to_string(),
                other => format!("{other}/s"),
            };
            push(
                format!("der({n})"),
                Causality::Local,
                Variability::Continuous,
                Some(Initial::Calculated),
                du,
                None,
                format!("time derivative of {n}"),
                Role::Derivative(i),
            );
        }
        // Units: only those that are defined (a unit we cannot decompose is dropped from the
        // variable rather than declared wrongly).
        let mut units: Vec<UnitDef> = Vec::new();
        for v in vars.iter_mut() {
            if v.unit.is_empty() {
                continue;
            }
            match unit_def(&v.unit) {
                Some(d) => {
                    if !units.iter().any(|u| u.name == d.name) {
                        units.push(d);
                    }
                }
                None => {
                    v.description = format!("{} [{}]", v.description, v.unit);
                    v.unit.clear();
                    v.display_unit = None;
                }
            }
        }
        VariableTable { n_ports: ports.len(), n_params: params.len(), n_states: names.len(), vars, units }
    }

    pub fn get(&self, vr: u32) -> Option<&Variable> {
        self.vars.get(vr as usize)
    }

    /// A readable list of the valid value references, for error messages.
    pub fn valid_list(&self) -> String {
        match self.vars.len() {
            0 => "none".into(),
            n => format!("0..={} ({})", n - 1, self.vars.iter().map(|v| format!("{}={}", v.vr, v.name)).collect::<Vec<_>>().join(", ")),
        }
    }

    /// A canonical text of the table (everything that defines the interface).
    pub fn canonical(&self) -> String {
        let mut s = String::new();
        for v in &self.vars {
            s.push_str(&format!(
                "{}|{}|{}|{}|{:?}|{}|{:?}|{:?}\n",
                v.vr,
                v.name,
                v.causality.as_str(),
                v.variability.as_str(),
                v.initial,
                v.unit,
                v.start.map(f64::to_bits),
                v.role
            ));
        }
        s
    }

    /// The GUID (FMI 2) / instantiation token (FMI 3): a hash of the FMI version, the table
    /// and the model file bytes, so the binary can check at instantiate that the
    /// modelDescription.xml and resources/ belong together.
    pub fn token(&self, fmi_version: &str, model_bytes: &[u8]) -> String {
        let a = fnv1a64(0xcbf29ce484222325, fmi_version.as_bytes());
        let a = fnv1a64(a, self.canonical().as_bytes());
        let a = fnv1a64(a, model_bytes);
        let b = fnv1a64(0x84222325cbf29ce4 ^ a.rotate_left(17), self.canonical().as_bytes());
        let b = fnv1a64(b, model_bytes);
        format!(
            "{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}",
            (a >> 32) as u32,
            (a >> 16) as u16,
            a as u16,
            (b >> 48) as u16,
            b & 0xffff_ffff_ffff
        )
    }
}

fn fnv1a64(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_spellings_are_canonical_and_defined() {
        for u in ["dyn/cm^2", "cm^3/s", "dyn*s/cm^5", "cm^5/dyn", "dyn*s^2/cm^5", "mL"] {
            let c = canonical_unit(u);
            assert!(unit_def(&c).is_some(), "{u} -> {c} not defined");
        }
        // mmHg display: 1 mmHg in dyn/cm² shows as 1 (exact up to one rounding of 1/MMHG).
        let d = unit_def("dyn/cm2").and_then(|u| u.display).map(|d| d.1 * MMHG);
        assert!(d.is_some_and(|x| (x - 1.0).abs() <= 2.0 * f64::EPSILON));
    }
}

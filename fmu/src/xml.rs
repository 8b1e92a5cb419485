//! modelDescription.xml, written from the variable table (FMI 2.0 and FMI 3.0).
//!
//! Nothing here knows a variable by name: the table decides, this module only prints it.

use crate::vars::{Causality, Role, VariableTable};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmiVersion {
    V2,
    V3,
}

impl FmiVersion {
    pub fn as_str(self) -> &'static str {
        match self {
            FmiVersion::V2 => "2.0",
            FmiVersion::V3 => "3.0",
        }
    }
    /// Folder of the binary inside the .fmu.
    pub fn platform_dir(self) -> &'static str {
        match self {
            FmiVersion::V2 => "linux64",
            FmiVersion::V3 => "x86_64-linux",
        }
    }
}

/// Which interface types the FMU declares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kinds {
    pub cs: bool,
    pub me: bool,
}

/// The `<DefaultExperiment>` (also written to `<name>_ref.opt`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Experiment {
    pub start_s: f64,
    pub stop_s: f64,
    pub step_s: f64,
    pub tolerance: f64,
}

/// Everything besides the table that goes into the description.
#[derive(Debug, Clone)]
pub struct Header<'a> {
    pub model_name: &'a str,
    pub identifier: &'a str,
    pub description: &'a str,
    pub token: &'a str,
    pub kinds: Kinds,
    pub experiment: Experiment,
}

pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 => o.push(' '),
            c => o.push(c),
        }
    }
    o
}

/// xs:double text that reads back to the same f64.
pub fn num(x: f64) -> String {
    format!("{x:?}")
}

const LOG_CATEGORIES: &[(&str, &str)] = &[
    ("logStatusWarning", "Warnings (always reported)"),
    ("logStatusError", "Errors: misuse of the API, bad inputs, model failures (always reported)"),
    ("logStatusFatal", "Fatal errors: the instance is unusable (always reported)"),
    ("logCalls", "Every FMI call (only with debug logging on)"),
];

/// modelDescription.xml text.
pub fn model_description(version: FmiVersion, h: &Header, t: &VariableTable) -> String {
    match version {
        FmiVersion::V2 => fmi2(h, t),
        FmiVersion::V3 => fmi3(h, t),
    }
}

fn attr(out: &mut String, name: &str, value: &str) {
    out.push_str(&format!(" {name}=\"{}\"", escape(value)));
}

fn units_block(out: &mut String, t: &VariableTable) {
    if t.units.is_empty() {
        return;
    }
    out.push_str("  <UnitDefinitions>\n");
    for u in &t.units {
        out.push_str(&format!("    <Unit name=\"{}\">\n      <BaseUnit", escape(&u.name)));
        for (n, e) in [("kg", u.kg), ("m", u.m), ("s", u.s)] {
            if e != 0 {
                out.push_str(&format!(" {n}=\"{e}\""));
            }
        }
        if u.factor != 1.0 {
            out.push_str(&format!(" factor=\"{}\"", num(u.factor)));
        }
        out.push_str("/>\n");
        if let Some((dn, f)) = u.display {
            out.push_str(&format!("      <DisplayUnit name=\"{dn}\" factor=\"{}\"/>\n", num(f)));
        }
        out.push_str("    </Unit>\n");
    }
    out.push_str("  </UnitDefinitions>\n");
}

fn log_and_experiment(out: &mut String, h: &Header) {
    out.push_str("  <LogCategories>\n");
    for (n, d) in LOG_CATEGORIES {
        out.push_str(&format!("    <Category name=\"{n}\" description=\"{}\"/>\n", escape(d)));
    }
    out.push_str("  </LogCategories>\n");
    let e = h.experiment;
    out.push_str(&format!(
        "  <DefaultExperiment startTime=\"{}\" stopTime=\"{}\" tolerance=\"{}\" stepSize=\"{}\"/>\n",
        num(e.start_s),
        num(e.stop_s),
        num(e.tolerance),
        num(e.step_s)
    ));
}

fn fmi2(h: &Header, t: &VariableTable) -> String {
    let mut o = String::new();
    o.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<fmiModelDescription");
    attr(&mut o, "fmiVersion", "2.0");
    attr(&mut o, "modelName", h.model_name);
    attr(&mut o, "guid", h.token);
    attr(&mut o, "description", h.description);
    attr(&mut o, "generationTool", concat!("cusp ", env!("CARGO_PKG_VERSION")));
    attr(&mut o, "variableNamingConvention", "flat");
    attr(&mut o, "numberOfEventIndicators", "0");
    o.push_str(">\n");
    if h.kinds.me {
        o.push_str(&format!(
            "  <ModelExchange modelIdentifier=\"{}\" completedIntegratorStepNotNeeded=\"true\" canNotUseMemoryManagementFunctions=\"true\" canGetAndSetFMUstate=\"true\" canSerializeFMUstate=\"true\"/>\n",
            escape(h.identifier)
        ));
    }
    if h.kinds.cs {
        o.push_str(&format!(
            "  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" canNotUseMemoryManagementFunctions=\"true\" canGetAndSetFMUstate=\"true\" canSerializeFMUstate=\"true\"/>\n",
            escape(h.identifier)
        ));
    }
    units_block(&mut o, t);
    log_and_experiment(&mut o, h);
    o.push_str("  <ModelVariables>\n");
    for (i, v) in t.vars.iter().enumerate() {
        o.push_str(&format!("    <!-- index {} -->\n    <ScalarVariable", i + 1));
        attr(&mut o, "name", &v.name);
        attr(&mut o, "valueReference", &v.vr.to_string());
        if !v.description.is_empty() {
            attr(&mut o, "description", &v.description);
        }
        attr(&mut o, "causality", v.causality.as_str());
        attr(&mut o, "variability", v.variability.as_str());
        if let Some(init) = v.initial {
            attr(&mut o, "initial", init.as_str());
        }
        o.push_str(">\n      <Real");
        if !v.unit.is_empty() {
            attr(&mut o, "unit", &v.unit);
        }
        if let Some(du) = v.display_unit {
            attr(&mut o, "displayUnit", du);
        }
        if let Role::Derivative(i) = v.role {
            // FMI 2: the 1-based index of the state in ModelVariables.
            attr(&mut o, "derivative", &(state_vr(t, i) + 1).to_string());
        }
        if let Some(s) = v.start {
            attr(&mut o, "start", &num(s));
        }
        o.push_str("/>\n    </ScalarVariable>\n");
    }
    o.push_str("  </ModelVariables>\n  <ModelStructure>\n");
    let outputs: Vec<_> = t.vars.iter().filter(|v| v.causality == Causality::Output).collect();
    if !outputs.is_empty() {
        o.push_str("    <Outputs>\n");
        for v in outputs {
            o.push_str(&format!("      <Unknown index=\"{}\"/>\n", v.vr + 1));
        }
        o.push_str("    </Outputs>\n");
    }
    let ders: Vec<_> = t.vars.iter().filter(|v| matches!(v.role, Role::Derivative(_))).collect();
    if !ders.is_empty() {
        o.push_str("    <Derivatives>\n");
        for v in &ders {
            o.push_str(&format!("      <Unknown index=\"{}\"/>\n", v.vr + 1));
        }
        o.push_str("    </Derivatives>\n");
    }
    let init: Vec<_> = initial_unknowns(t);
    if !init.is_empty() {
        o.push_str("    <InitialUnknowns>\n");
        for vr in init {
            o.push_str(&format!("      <Unknown index=\"{}\"/>\n", vr + 1));
        }
        o.push_str("    </InitialUnknowns>\n");
    }
    o.push_str("  </ModelStructure>\n</fmiModelDescription>\n");
    o
}

fn state_vr(t: &VariableTable, i: usize) -> u32 {
    t.vars.iter().find(|v| v.role == Role::State(i)).map(|v| v.vr).unwrap_or(0)
}

/// Outputs, states and derivatives (all `initial="calculated"`), ascending.
fn initial_unknowns(t: &VariableTable) -> Vec<u32> {
    t.vars
        .iter()
        .filter(|v| matches!(v.role, Role::Pressure(_) | Role::State(_) | Role::Derivative(_)))
        .map(|v| v.vr)
        .collect()
}

fn fmi3(h: &Header, t: &VariableTable) -> String {
    let mut o = String::new();
    o.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<fmiModelDescription");
    attr(&mut o, "fmiVersion", "3.0");
    attr(&mut o, "modelName", h.model_name);
    attr(&mut o, "instantiationToken", h.token);
    attr(&mut o, "description", h.description);
    attr(&mut o, "generationTool", concat!("cusp ", env!("CARGO_PKG_VERSION")));
    attr(&mut o, "variableNamingConvention", "flat");
    o.push_str(">\n");
    if h.kinds.me {
        o.push_str(&format!(
            "  <ModelExchange modelIdentifier=\"{}\" canGetAndSetFMUState=\"true\" canSerializeFMUState=\"true\" needsCompletedIntegratorStep=\"false\"/>\n",
            escape(h.identifier)
        ));
    }
    if h.kinds.cs {
        o.push_str(&format!(
            "  <CoSimulation modelIdentifier=\"{}\" canGetAndSetFMUState=\"true\" canSerializeFMUState=\"true\" canHandleVariableCommunicationStepSize=\"true\" hasEventMode=\"false\"/>\n",
            escape(h.identifier)
        ));
    }
    units_block(&mut o, t);
    log_and_experiment(&mut o, h);
    o.push_str("  <ModelVariables>\n    <!-- value reference = position in this list, from 0 -->\n");
    for v in &t.vars {
        o.push_str("    <Float64");
        attr(&mut o, "name", &v.name);
        attr(&mut o, "valueReference", &v.vr.to_string());
        if !v.description.is_empty() {
            attr(&mut o, "description", &v.description);
        }
        attr(&mut o, "causality", v.causality.as_str());
        attr(&mut o, "variability", v.variability.as_str());
        if let Some(init) = v.initial {
            attr(&mut o, "initial", init.as_str());
        }
        if !v.unit.is_empty() {
            attr(&mut o, "unit", &v.unit);
        }
        if let Some(du) = v.display_unit {
            attr(&mut o, "displayUnit", du);
        }
        if let Role::Derivative(i) = v.role {
            attr(&mut o, "derivative", &state_vr(t, i).to_string());
        }
        if let Some(s) = v.start {
            attr(&mut o, "start", &num(s));
        }
        o.push_str("/>\n");
    }
    o.push_str("  </ModelVariables>\n  <ModelStructure>\n");
    for v in t.vars.iter().filter(|v| v.causality == Causality::Output) {
        o.push_str(&format!("    <Output valueReference=\"{}\"/>\n", v.vr));
    }
    for v in t.vars.iter().filter(|v| matches!(v.role, Role::Derivative(_))) {
        o.push_str(&format!("    <ContinuousStateDerivative valueReference=\"{}\"/>\n", v.vr));
    }
    for vr in initial_unknowns(t) {
        o.push_str(&format!("    <InitialUnknown valueReference=\"{vr}\"/>\n"));
    }
    o.push_str("  </ModelStructure>\n</fmiModelDescription>\n");
    o
}

#[cfg(test)]
mod tests {
    //! `modelDescription.xml` comes from the variable table alone.
    use super::*;
    use crate::vars::VariableTable;

    #[test]
    fn every_variable_appears_once_with_its_value_reference() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../lpn/models/default_circulation.toml");
        let m = lpn::Model::from_file(&path).unwrap();
        let t = VariableTable::from_model(&m);
        let h = Header {
            model_name: "m",
            identifier: "m",
            description: "d <&>",
            token: "{t}",
            kinds: Kinds { cs: true, me: true },
            experiment: crate::package::DEFAULT_EXPERIMENT,
        };
        for v in [FmiVersion::V2, FmiVersion::V3] {
            let x = model_description(v, &h, &t);
            for var in &t.vars {
                let tag = format!("name=\"{}\" valueReference=\"{}\"", escape(&var.name), var.vr);
                assert_eq!(x.matches(&tag).count(), 1, "{} in FMI {}", var.name, v.as_str());
            }
            assert!(x.contains("d &lt;&amp;&gt;"));
            assert_eq!(x.matches("causality=\"output\"").count(), t.n_ports);
        }
        // Value reference = index: the dispatch in instance.rs relies on it.
        assert!(t.vars.iter().enumerate().all(|(i, v)| v.vr as usize == i));
    }
}

//! Models as files: a network read from a strict TOML file, run through [`Circulation`].
//!
//! ## File format
//!
//! ```toml
//! name = "rcr"                          # model name (default: the file stem)
//! description = "free text"             # optional
//!
//! [[port]]                              # where a 3D boundary attaches
//! name = "aorta"
//! kind = "outlet"                       # "inlet" | "outlet" of the 3D domain
//! node = "aorta"                        # optional, default: the port's name
//!
//! [[block]]
//! name = "windkessel"
//! kind = "rcr"                          # see blocks.rs for every kind, its keys and units
//! inlet = "aorta"                       # terminals name nodes; "ground" is pressure 0
//! r_p = 83.6698                         # CGS values: dyn·s/cm⁵, cm⁵/dyn, g/cm⁴, ml/s, s
//! c = 1.67055e-3
//! r_d = 1287.646
//! p0_mmHg = 94                          # a pressure may be given in dyn/cm² (`p0`) or mmHg (`p0_mmHg`)
//!
//! [startup_ramp]                        # optional (docs/method.md, "The circulation")
//! port = "aorta"                        # whose pressure is ramped
//! duration = 0.1                        # s; the network's states are held until then
//! from_port = "lv"                      # start value: that port's pressure at t0 (or `from` / `from_mmHg`)
//! to_mmHg = 94                          # end value (or `to`, dyn/cm²)
//! ```
//!
//! Tables (`table = "file.csv"` on `pressure` / `flow` blocks) are resolved relative to the
//! model file; pressure tables are in mmHg, flow tables in ml/s (table.rs for the CSV form).
//! Every key is checked: an unknown key, a missing or out-of-range parameter, or a bad table
//! is an [`LpnError::ModelKey`] naming the file, the key (`block.key`) and the value.
//!
//! ## The start-up ramp
//!
//! For `t < duration` the ramped port returns `(1 − t/d)·P_from + (t/d)·P_to` and the network's
//! states do not evolve (the Windkessel "starts evolving at 0.1 s from 94 mmHg"); the other
//! ports still return the network's pressures at `t`. A step that crosses `duration` integrates
//! only the part after it. Time is measured from 0, so the ramp is meant for runs that start
//! at `t0 = 0`.

use crate::blocks::{Kind, ParamSpec, Source};
use crate::network::{Block, Network, Port, Work};
use crate::table::{Interpolation, PeriodicTable};
use crate::units::{ns_to_s, MMHG};
use crate::{Circulation, LpnError, PortInfo, PortKind, Snapshot};
use std::fmt;
use std::path::{Path, PathBuf};

/// A named block parameter: `name` is `"block.key"`, `value` in CGS, `unit` as in the catalogue.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    pub name: String,
    pub value: f64,
    pub unit: String,
    pub description: String,
}

/// A span of time the model's behaviour is built on ([`Model::time_features`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TimeFeature {
    /// Where it is set in the model file, e.g. `lv_pressure.table`, `ventricle.t_relax`,
    /// `startup_ramp.duration`.
    pub key: String,
    pub seconds: f64,
    /// A period the model repeats with (a table's, an activation's), not a one-off span.
    pub periodic: bool,
    /// In words, e.g. "the start-up ramp".
    pub what: String,
}

#[derive(Debug, Clone)]
enum RampFrom {
    Port(usize),
    Value(f64),
}

#[derive(Debug, Clone)]
struct Ramp {
    port: usize,
    duration_s: f64,
    from: RampFrom,
    to: f64,
    /// The start value, fixed at initialize.
    p_start: f64,
}

impl Ramp {
    fn end_ns(&self) -> i64 {
        crate::units::s_to_ns(self.duration_s)
    }
    fn value(&self, t_s: f64) -> f64 {
        let s = t_s / self.duration_s;
        (1.0 - s) * self.p_start + s * self.to
    }
}

/// A network from a model file, with its integrator state. Implements [`Circulation`].
#[derive(Debug, Clone)]
pub struct Model {
    name: String,
    description: String,
    files: Vec<PathBuf>,
    sources: Vec<(PathBuf, String)>,
    net: Network,
    port_infos: Vec<PortInfo>,
    ramp: Option<Ramp>,
    // Integrator state (all of it in the snapshot).
    y: Vec<f64>,
    x_prev: Vec<f64>,
    h_prev_ns: i64,
    have_hist: bool,
    valve_open: Vec<bool>,
    t_ns: i64,
    step: u64,
    initialized: bool,
    // Scratch.
    work: Work,
    rhs: Vec<f64>,
    x_old: Vec<f64>,
}

const TOP_KEYS: &[&str] = &["name", "description", "port", "block", "startup_ramp"];
const PORT_KEYS: &[&str] = &["name", "kind", "node"];
const RAMP_KEYS: &[&str] = &["port", "duration", "from_port", "from", "from_mmHg", "to", "to_mmHg"];

const DEFAULT_TOML: &str = include_str!("../models/default_circulation.toml");
const DEFAULT_TABLE: &str = include_str!("../models/lv_pressure.csv");

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, key: impl Into<String>, value: impl fmt::Display, reason: impl Into<String>) -> LpnError {
        LpnError::ModelKey { file: self.file.to_string(), key: key.into(), value: value.to_string(), reason: reason.into() }
    }

    fn check_keys(&self, table: &toml::Table, valid: &[&str], path: &str, what: &str) -> Result<(), LpnError> {
        for (k, v) in table {
            if !valid.contains(&k.as_str()) {
                let key = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                return Err(self.err(key, v, format!("unknown key {what}; valid keys: {}", valid.join(", "))));
            }
        }
        Ok(())
    }

    fn string(&self, table: &toml::Table, key: &str, path: &str) -> Result<Option<String>, LpnError> {
        match table.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s.clone())),
            Some(v) => Err(self.err(join(path, key), v, "must be a string")),
        }
    }

    fn number(&self, table: &toml::Table, key: &str, path: &str) -> Result<Option<f64>, LpnError> {
        match table.get(key) {
            None => Ok(None),
            Some(toml::Value::Float(x)) => Ok(Some(*x)),
            Some(toml::Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(v) => Err(self.err(join(path, key), v, "must be a number")),
        }
    }

    /// A pressure given as `key` (dyn/cm²) or `key_mmHg`, not both.
    fn pressure(&self, table: &toml::Table, key: &str, path: &str) -> Result<Option<f64>, LpnError> {
        let cgs = self.number(table, key, path)?;
        let mm_key = format!("{key}_mmHg");
        let mm = self.number(table, &mm_key, path)?;
        match (cgs, mm) {
            (Some(a), Some(b)) => Err(self.err(
                join(path, key),
                format!("{a} and {mm_key} = {b}"),
                format!("give `{key}` (dyn/cm2) or `{mm_key}`, not both"),
            )),
            (Some(a), None) => Ok(Some(a)),
            (None, Some(b)) => Ok(Some(b * MMHG)),
            (None, None) => Ok(None),
        }
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn param_value(ctx: &Ctx, table: &toml::Table, spec: &ParamSpec, path: &str) -> Result<Option<f64>, LpnError> {
    if spec.pressure {
        ctx.pressure(table, spec.key, path)
    } else {
        ctx.number(table, spec.key, path)
    }
}

type Loader<'a> = dyn Fn(&Path) -> Result<String, LpnError> + 'a;

impl Model {
    /// Read a model file (TOML); tables are resolved relative to the file.
    pub fn from_file(path: &Path) -> Result<Model, LpnError> {
        let text = std::fs::read_to_string(path).map_err(|e| LpnError::Io { path: path.display().to_string(), source: e })?;
        let base = path.parent().unwrap_or_else(|| Path::new("."));
        let mut m = Model::from_toml_str(&text, &path.display().to_string(), base)?;
        m.files.insert(0, path.to_path_buf());
        m.sources.insert(0, (path.to_path_buf(), text));
        Ok(m)
    }

    /// Parse model text; `origin` names it in errors (and gives the default model name),
    /// `base_dir` resolves table paths.
    pub fn from_toml_str(text: &str, origin: &str, base_dir: &Path) -> Result<Model, LpnError> {
        let load = |p: &Path| std::fs::read_to_string(p).map_err(|e| LpnError::Io { path: p.display().to_string(), source: e });
        Model::parse(text, origin, base_dir, &load)
    }

    /// Parse model text whose tables are read by `load` (given each table's path, `base_dir`
    /// joined with the name in the file) instead of from disk: how `cusp replay` builds the
    /// model stored in a recording from its attachments. `origin` names it in errors.
    pub fn from_toml_with(text: &str, origin: &str, base_dir: &Path, load: &dyn Fn(&Path) -> Result<String, LpnError>) -> Result<Model, LpnError> {
        Model::parse(text, origin, base_dir, load)
    }

    /// The shipped default circulation (lpn/models/default_circulation.toml): the ventricular
    /// pressure table on port `lv`, the paper's RCR on port `aorta`, and the start-up ramp.
    pub fn default_circulation() -> Model {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        let load = |p: &Path| {
            if p.file_name().is_some_and(|f| f == "lv_pressure.csv") {
                Ok(DEFAULT_TABLE.to_string())
            } else {
                Err(LpnError::BadInput(format!("the embedded default circulation has no table {}", p.display())))
            }
        };
        let toml_path = dir.join("default_circulation.toml");
        let mut m = Model::parse(DEFAULT_TOML, "default_circulation.toml", &dir, &load)
            .expect("the shipped default circulation parses (checked by lpn's tests)");
        m.files.insert(0, toml_path.clone());
        m.sources.insert(0, (toml_path, DEFAULT_TOML.to_string()));
        m
    }

    fn parse(text: &str, origin: &str, base_dir: &Path, load: &Loader) -> Result<Model, LpnError> {
        let ctx = Ctx { file: origin };
        let top: toml::Table = text
            .parse::<toml::Table>()
            .map_err(|e| LpnError::ModelFile { file: origin.to_string(), message: e.to_string() })?;
        ctx.check_keys(&top, TOP_KEYS, "", "at the top level")?;
        let name = match ctx.string(&top, "name", "")? {
            Some(n) => n,
            None => Path::new(origin).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "model".into()),
        };
        let description = ctx.string(&top, "description", "")?.unwrap_or_default();

        let mut nodes: Vec<String> = Vec::new();
        let node_index = |nodes: &mut Vec<String>, s: &str| -> Option<usize> {
            if s == "ground" {
                return None;
            }
            if let Some(i) = nodes.iter().position(|n| n == s) {
                return Some(i);
            }
            nodes.push(s.to_string());
            Some(nodes.len() - 1)
        };

        // Blocks.
        let block_list = match top.get("block") {
            None => return Err(ctx.err("block", "(missing)", "a model needs at least one [[block]]")),
            Some(toml::Value::Array(a)) => a.clone(),
            Some(v) => return Err(ctx.err("block", v, "must be an array of tables ([[block]])")),
        };
        let mut blocks = Vec::new();
        let mut files = Vec::new();
        let mut sources = Vec::new();
        for (bi, bv) in block_list.iter().enumerate() {
            let bt = match bv {
                toml::Value::Table(t) => t,
                v => return Err(ctx.err(format!("block[{bi}]"), v, "must be a table")),
            };
            let bname = ctx
                .string(bt, "name", &format!("block[{bi}]"))?
                .ok_or_else(|| ctx.err(format!("block[{bi}].name"), "(missing)", "every block needs a name"))?;
            if blocks.iter().any(|b: &Block| b.name == bname) {
                return Err(ctx.err(format!("{bname}.name"), &bname, "block names must be unique"));
            }
            let kind_s = ctx
                .string(bt, "kind", &bname)?
                .ok_or_else(|| ctx.err(format!("{bname}.kind"), "(missing)", format!("valid kinds: {}", Kind::valid_names())))?;
            let kind = Kind::from_name(&kind_s)
                .ok_or_else(|| ctx.err(format!("{bname}.kind"), &kind_s, format!("unknown block kind; valid kinds: {}", Kind::valid_names())))?;
            let spec = kind.spec();
            let mut valid: Vec<String> = vec!["name".into(), "kind".into()];
            valid.extend(spec.terminals.iter().map(|s| s.to_string()));
            for ps in spec.params {
                valid.push(ps.key.to_string());
                if ps.pressure {
                    valid.push(format!("{}_mmHg", ps.key));
                }
            }
            valid.extend(spec.extra_keys.iter().map(|s| s.to_string()));
            let valid_ref: Vec<&str> = valid.iter().map(String::as_str).collect();
            ctx.check_keys(bt, &valid_ref, &bname, &format!("for a `{}` block", spec.name))?;

            let mut terminals = Vec::new();
            for term in spec.terminals {
                let node = ctx
                    .string(bt, term, &bname)?
                    .ok_or_else(|| ctx.err(format!("{bname}.{term}"), "(missing)", "name the node this terminal joins (\"ground\" for pressure 0)"))?;
                terminals.push(node_index(&mut nodes, &node));
            }
            if matches!(kind, Kind::Pressure | Kind::Elastance) && terminals[0].is_none() {
                return Err(ctx.err(format!("{bname}.node"), "ground", "this block sets a node's pressure and cannot sit on ground"));
            }

            // Source (pressure / flow).
            let mut source = Source::Constant;
            let mut params = Vec::new();
            let has_table = bt.contains_key("table");
            for ps in spec.params {
                let v = param_value(&ctx, bt, ps, &bname)?;
                let is_source_value = matches!(kind, Kind::Pressure | Kind::Flow);
                let v = match (v, ps.default) {
                    (Some(v), _) => {
                        if is_source_value && has_table {
                            return Err(ctx.err(format!("{bname}.{}", ps.key), v, "give a constant value or `table`, not both"));
                        }
                        v
                    }
                    (None, _) if is_source_value && has_table => 0.0,
                    (None, Some(d)) => d,
                    (None, None) => {
                        let alt = if ps.pressure { format!(" (or `{}_mmHg`)", ps.key) } else { String::new() };
                        let also = if is_source_value { " or a `table`" } else { "" };
                        return Err(ctx.err(
                            format!("{bname}.{}", ps.key),
                            "(missing)",
                            format!("required: {}, {}{alt}{also}", ps.doc, ps.unit),
                        ));
                    }
                };
                ps.rule.check(v).map_err(|r| ctx.err(format!("{bname}.{}", ps.key), v, format!("{r} ({}, {})", ps.doc, ps.unit)))?;
                params.push(v);
            }
            if has_table {
                let tname = ctx.string(bt, "table", &bname)?.unwrap_or_default();
                let interp_s = ctx.string(bt, "interpolation", &bname)?.unwrap_or_else(|| "linear".into());
                let interp = Interpolation::parse(&interp_s).ok_or_else(|| {
                    ctx.err(format!("{bname}.interpolation"), &interp_s, format!("valid: {}", Interpolation::VALID))
                })?;
                let path = base_dir.join(&tname);
                let text = load(&path)?;
                let tab = PeriodicTable::from_csv(&text, interp)
                    .map_err(|r| ctx.err(format!("{bname}.table"), &tname, format!("{}: {r}", path.display())))?;
                let scale = if kind == Kind::Pressure { MMHG } else { 1.0 };
                let shift = ctx.number(bt, "table_shift", &bname)?.unwrap_or(0.0);
                if !shift.is_finite() {
                    return Err(ctx.err(format!("{bname}.table_shift"), shift, "a finite time in seconds: the table is read that far ahead"));
                }
                source = Source::Table(tab.scaled(scale).shifted(shift));
                files.push(path.clone());
                sources.push((path, text));
            } else if bt.contains_key("interpolation") {
                return Err(ctx.err(format!("{bname}.interpolation"), &bt["interpolation"], "only meaningful with `table`"));
            } else if bt.contains_key("table_shift") {
                return Err(ctx.err(format!("{bname}.table_shift"), &bt["table_shift"], "only meaningful with `table`"));
            }
            if kind == Kind::Elastance && params[6] + params[7] > params[4] {
                return Err(ctx.err(
                    format!("{bname}.t_relax"),
                    params[7],
                    format!("t_contract + t_relax = {} s exceeds the period {} s", params[6] + params[7], params[4]),
                ));
            }
            if kind == Kind::ValveTanh && params[1] < params[0] {
                return Err(ctx.err(format!("{bname}.r_max"), params[1], format!("must be at least r_min = {}", params[0])));
            }
            blocks.push(Block { name: bname, kind, params, terminals, source, s: 0, a: 0, valve: 0 });
        }

        // Ports.
        let port_list = match top.get("port") {
            None => Vec::new(),
            Some(toml::Value::Array(a)) => a.clone(),
            Some(v) => return Err(ctx.err("port", v, "must be an array of tables ([[port]])")),
        };
        let mut ports: Vec<Port> = Vec::new();
        for (pi, pv) in port_list.iter().enumerate() {
            let pt = match pv {
                toml::Value::Table(t) => t,
                v => return Err(ctx.err(format!("port[{pi}]"), v, "must be a table")),
            };
            let path = format!("port[{pi}]");
            ctx.check_keys(pt, PORT_KEYS, &path, "for a port")?;
            let pname = ctx.string(pt, "name", &path)?.ok_or_else(|| ctx.err(format!("{path}.name"), "(missing)", "every port needs a name"))?;
            if ports.iter().any(|p| p.info.name == pname) {
                return Err(ctx.err(format!("{path}.name"), &pname, "port names must be unique"));
            }
            let kind_s = ctx.string(pt, "kind", &path)?.ok_or_else(|| ctx.err(format!("{path}.kind"), "(missing)", "valid: \"inlet\", \"outlet\""))?;
            let kind = match kind_s.as_str() {
                "inlet" => PortKind::Inlet,
                "outlet" => PortKind::Outlet,
                _ => return Err(ctx.err(format!("{path}.kind"), &kind_s, "valid: \"inlet\", \"outlet\"")),
            };
            let node = ctx.string(pt, "node", &path)?.unwrap_or_else(|| pname.clone());
            let idx = nodes.iter().position(|n| *n == node).ok_or_else(|| {
                ctx.err(format!("{path}.node"), &node, format!("no block joins this node; the nodes are: {}", nodes.join(", ")))
            })?;
            ports.push(Port { info: PortInfo { name: pname, kind }, node: idx });
        }

        // Start-up ramp.
        let ramp = match top.get("startup_ramp") {
            None => None,
            Some(toml::Value::Table(rt)) => {
                let path = "startup_ramp";
                ctx.check_keys(rt, RAMP_KEYS, path, "for the start-up ramp")?;
                let pname = ctx.string(rt, "port", path)?.ok_or_else(|| ctx.err("startup_ramp.port", "(missing)", "name the ramped port"))?;
                let port = ports.iter().position(|p| p.info.name == pname).ok_or_else(|| {
                    let names: Vec<&str> = ports.iter().map(|p| p.info.name.as_str()).collect();
                    ctx.err("startup_ramp.port", &pname, format!("no such port; the ports are: {}", names.join(", ")))
                })?;
                let duration_s = ctx.number(rt, "duration", path)?.ok_or_else(|| ctx.err("startup_ramp.duration", "(missing)", "required, s"))?;
                if !(duration_s.is_finite() && duration_s > 0.0) {
                    return Err(ctx.err("startup_ramp.duration", duration_s, "must be positive (s)"));
                }
                let from_port = ctx.string(rt, "from_port", path)?;
                let from_val = ctx.pressure(rt, "from", path)?;
                let from = match (from_port, from_val) {
                    (Some(fp), None) => RampFrom::Port(ports.iter().position(|p| p.info.name == fp).ok_or_else(|| {
                        ctx.err("startup_ramp.from_port", &fp, "no such port")
                    })?),
                    (None, Some(v)) => RampFrom::Value(v),
                    (Some(fp), Some(_)) => return Err(ctx.err("startup_ramp.from_port", fp, "give `from_port` or `from`/`from_mmHg`, not both")),
                    (None, None) => return Err(ctx.err("startup_ramp.from", "(missing)", "give `from_port`, `from` (dyn/cm2) or `from_mmHg`")),
                };
                let to = ctx.pressure(rt, "to", path)?.ok_or_else(|| ctx.err("startup_ramp.to", "(missing)", "give `to` (dyn/cm2) or `to_mmHg`"))?;
                if !to.is_finite() {
                    return Err(ctx.err("startup_ramp.to", to, "must be finite"));
                }
                Some(Ramp { port, duration_s, from, to, p_start: 0.0 })
            }
            Some(v) => return Err(ctx.err("startup_ramp", v, "must be a table ([startup_ramp])")),
        };

        let port_infos = ports.iter().map(|p| p.info.clone()).collect();
        let net = Network::assemble(blocks, nodes, ports);
        let n = net.n;
        let mut m = Model {
            name,
            description,
            files,
            sources,
            y: net.initial_y(),
            x_prev: vec![0.0; net.nx],
            h_prev_ns: 0,
            have_hist: false,
            valve_open: vec![false; net.n_valves],
            t_ns: 0,
            step: 0,
            initialized: false,
            work: Work::new(n),
            rhs: vec![0.0; net.nx],
            x_old: vec![0.0; net.nx],
            net,
            port_infos,
            ramp,
        };
        // Fail at load time, not at the first step, if the network is singular.
        let mut probe = m.clone();
        probe.initialize(0)?;
        m.initialized = false;
        Ok(m)
    }

    /// Model description from the file.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// The model file and every table it uses (the FMU packs them). For
    /// [`Model::default_circulation`] these are the shipped files' paths in the source tree;
    /// for [`Model::from_toml_str`] only the tables (there is no model file).
    pub fn files(&self) -> Vec<PathBuf> {
        self.files.clone()
    }

    /// The text of every file in [`Model::files`], in the same order, as (path, contents):
    /// available even when the files are not on disk (the embedded default circulation).
    pub fn sources(&self) -> Vec<(PathBuf, String)> {
        self.sources.clone()
    }

    fn ramp_spec(&self) -> Vec<(String, f64, &'static str, &'static str)> {
        match &self.ramp {
            None => Vec::new(),
            Some(r) => {
                let mut v = vec![("startup_ramp.duration".to_string(), r.duration_s, "s", "ramp duration")];
                if let RampFrom::Value(p) = r.from {
                    v.push(("startup_ramp.from".to_string(), p, "dyn/cm2", "ramp start pressure"));
                }
                v.push(("startup_ramp.to".to_string(), r.to, "dyn/cm2", "ramp end pressure"));
                v
            }
        }
    }

    /// Every named parameter: `"block.key"`, CGS value, unit.
    pub fn parameters(&self) -> Vec<Parameter> {
        let mut out = Vec::new();
        for b in &self.net.blocks {
            let is_table = matches!(b.source, Source::Table(_));
            for (ps, v) in b.kind.spec().params.iter().zip(&b.params) {
                if is_table && matches!(b.kind, Kind::Pressure | Kind::Flow) {
                    continue;
                }
                out.push(Parameter { name: format!("{}.{}", b.name, ps.key), value: *v, unit: ps.unit.to_string(), description: ps.doc.to_string() });
            }
        }
        for (name, value, unit, doc) in self.ramp_spec() {
            out.push(Parameter { name, value, unit: unit.to_string(), description: doc.to_string() });
        }
        out
    }

    /// The model's time features: every periodic table's and elastance activation's period,
    /// the activation's rise and fall, and the start-up ramp's duration. A scene joining the
    /// model checks its beat against the periods and its step against all of them.
    pub fn time_features(&self) -> Vec<TimeFeature> {
        let mut out = Vec::new();
        for b in &self.net.blocks {
            if let Source::Table(t) = &b.source {
                out.push(TimeFeature { key: format!("{}.table", b.name), seconds: t.period(), periodic: true, what: format!("the period of block `{}`'s table", b.name) });
            }
            if b.kind == Kind::Elastance {
                let p = &b.params;
                out.push(TimeFeature { key: format!("{}.period", b.name), seconds: p[4], periodic: true, what: format!("the activation period of block `{}`", b.name) });
                out.push(TimeFeature { key: format!("{}.t_contract", b.name), seconds: p[6], periodic: false, what: format!("the elastance rise of block `{}`", b.name) });
                out.push(TimeFeature { key: format!("{}.t_relax", b.name), seconds: p[7], periodic: false, what: format!("the elastance fall of block `{}`", b.name) });
            }
        }
        if let Some(r) = &self.ramp {
            out.push(TimeFeature { key: "startup_ramp.duration".into(), seconds: r.duration_s, periodic: false, what: "the start-up ramp".into() });
        }
        out
    }

    /// Set a parameter by name (CGS). Initial values (`p0`, `q0`, `v_init`) take effect at the
    /// next `initialize`; the others immediately.
    pub fn set_parameter(&mut self, name: &str, value: f64) -> Result<(), LpnError> {
        let valid_names = self.parameters().iter().map(|p| p.name.clone()).collect::<Vec<_>>().join(", ");
        let valid = || valid_names.clone();
        let bad = |reason: &str| LpnError::BadParameter {
            block: name.split('.').next().unwrap_or(name).to_string(),
            key: name.split('.').nth(1).unwrap_or("").to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        };
        if let Some(r) = &mut self.ramp {
            match name {
                "startup_ramp.duration" => {
                    if !(value.is_finite() && value > 0.0) {
                        return Err(bad("must be positive (s)"));
                    }
                    r.duration_s = value;
                    return Ok(());
                }
                "startup_ramp.to" => {
                    if !value.is_finite() {
                        return Err(bad("must be finite"));
                    }
                    r.to = value;
                    return Ok(());
                }
                "startup_ramp.from" if matches!(r.from, RampFrom::Value(_)) => {
                    if !value.is_finite() {
                        return Err(bad("must be finite"));
                    }
                    r.from = RampFrom::Value(value);
                    return Ok(());
                }
                _ => {}
            }
        }
        let (bname, key) = name.split_once('.').ok_or_else(|| LpnError::BadInput(format!("unknown parameter `{name}`; valid: {}", valid())))?;
        let Some(bi) = self.net.blocks.iter().position(|b| b.name == bname) else {
            return Err(LpnError::BadInput(format!("unknown parameter `{name}`; valid: {}", valid())));
        };
        let b = &self.net.blocks[bi];
        let spec = b.kind.spec();
        let Some(pi) = spec.params.iter().position(|p| p.key == key) else {
            return Err(LpnError::BadInput(format!("unknown parameter `{name}`; valid: {}", valid())));
        };
        if matches!(b.source, Source::Table(_)) && matches!(b.kind, Kind::Pressure | Kind::Flow) {
            return Err(LpnError::BadInput(format!("`{name}` comes from a table; valid: {}", valid())));
        }
        let ps = spec.params[pi];
        ps.rule.check(value).map_err(|r| bad(&format!("{r} ({}, {})", ps.doc, ps.unit)))?;
        let mut params = b.params.clone();
        params[pi] = value;
        if b.kind == Kind::Elastance && params[6] + params[7] > params[4] {
            return Err(bad(&format!("t_contract + t_relax = {} s exceeds the period {} s", params[6] + params[7], params[4])));
        }
        if b.kind == Kind::ValveTanh && params[1] < params[0] {
            return Err(bad(&format!("r_max = {} must be at least r_min = {}", params[1], params[0])));
        }
        self.net.blocks[bi].params = params;
        self.work.cached = None;
        Ok(())
    }

    /// Names of the continuous states, `"block.state"` (FMI Model Exchange view).
    pub fn state_names(&self) -> Vec<String> {
        self.net.var_name[..self.net.nx].to_vec()
    }

    /// Units of the continuous states, in the order of [`Model::state_names`].
    pub fn state_units(&self) -> Vec<&'static str> {
        self.net.var_kind[..self.net.nx].iter().map(|k| k.unit()).collect()
    }

    /// The continuous states x.
    pub fn states(&self) -> Vec<f64> {
        self.y[..self.net.nx].to_vec()
    }

    /// Overwrite the continuous states (the integrator's history restarts with backward Euler).
    pub fn set_states(&mut self, x: &[f64]) -> Result<(), LpnError> {
        if x.len() != self.net.nx {
            return Err(LpnError::BadInput(format!("expected {} states ({}), got {}", self.net.nx, self.state_names().join(", "), x.len())));
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(LpnError::BadInput(format!("state `{}` = {} is not finite", self.net.var_name[i], x[i])));
        }
        self.y[..self.net.nx].copy_from_slice(x);
        self.have_hist = false;
        Ok(())
    }

    fn check_flows(&self, flows: &[f64]) -> Result<(), LpnError> {
        if flows.len() != self.net.ports.len() {
            return Err(LpnError::PortCount { expected: self.net.ports.len(), got: flows.len() });
        }
        if let Some(i) = flows.iter().position(|v| !v.is_finite()) {
            return Err(LpnError::BadInput(format!("flow at port `{}` is {} (must be finite, ml/s)", self.port_infos[i].name, flows[i])));
        }
        Ok(())
    }

    fn ramp_active(&self, t_s: f64) -> bool {
        self.ramp.as_ref().is_some_and(|r| t_s < r.duration_s)
    }

    /// Solve the algebraic unknowns at fixed states.
    fn solve_algebraic(&mut self, t_s: f64, flows: &[f64]) -> Result<(), LpnError> {
        let nx = self.net.nx;
        self.rhs.copy_from_slice(&self.y[..nx]);
        self.net.solve(t_s, &mut self.y, &self.rhs, 0.0, flows, &mut self.valve_open, &mut self.work)
    }

    /// dx/dt at time `t_s` for the current states and the given port flows (FMI ME).
    /// During the start-up ramp the states are held: all derivatives are zero.
    pub fn derivatives(&mut self, t_s: f64, flows: &[f64]) -> Result<Vec<f64>, LpnError> {
        self.check_flows(flows)?;
        self.solve_algebraic(t_s, flows)?;
        if self.ramp_active(t_s) {
            return Ok(vec![0.0; self.net.nx]);
        }
        let w = &mut self.work;
        self.net.eval(t_s, &self.y, flows, &self.valve_open, &mut w.f, &mut w.jac);
        Ok(w.f[..self.net.nx].to_vec())
    }

    /// Port pressures (dyn/cm²) at time `t_s` for the current states and the given flows.
    pub fn port_pressures_at(&mut self, t_s: f64, flows: &[f64]) -> Result<Vec<f64>, LpnError> {
        self.check_flows(flows)?;
        self.solve_algebraic(t_s, flows)?;
        Ok(self.port_pressures(t_s))
    }

    fn port_pressures(&self, t_s: f64) -> Vec<f64> {
        let mut p: Vec<f64> = self.net.ports.iter().map(|port| self.y[self.net.node_var(port.node)]).collect();
        if let Some(r) = &self.ramp {
            if t_s < r.duration_s {
                p[r.port] = r.value(t_s);
            }
        }
        p
    }

    /// Volume stored in the compliant blocks, ml (constant in a closed network).
    pub fn stored_volume(&self) -> f64 {
        self.net.stored_volume(&self.y)
    }

    /// Current model time, ns.
    pub fn time_ns(&self) -> i64 {
        self.t_ns
    }

    fn snapshot_len(&self) -> usize {
        self.net.n + self.net.nx + 2 + self.net.n_valves + 1
    }
}

impl fmt::Display for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ports: Vec<String> = self.port_infos.iter().map(|p| format!("{} ({:?})", p.name, p.kind).to_lowercase()).collect();
        write!(
            f,
            "model `{}`: {} blocks, {} nodes, {} states, ports {}{}",
            self.name,
            self.net.blocks.len(),
            self.net.nodes.len(),
            self.net.nx,
            ports.join(", "),
            if self.ramp.is_some() { ", with start-up ramp" } else { "" }
        )
    }
}

impl Circulation for Model {
    fn name(&self) -> &str {
        &self.name
    }

    fn ports(&self) -> &[PortInfo] {
        &self.port_infos
    }

    fn initialize(&mut self, t0_ns: i64) -> Result<Vec<f64>, LpnError> {
        self.y = self.net.initial_y();
        self.x_prev.iter_mut().for_each(|v| *v = 0.0);
        self.h_prev_ns = 0;
        self.have_hist = false;
        self.valve_open.iter_mut().for_each(|v| *v = false);
        self.t_ns = t0_ns;
        self.step = 0;
        let t = ns_to_s(t0_ns);
        let zeros = vec![0.0; self.net.ports.len()];
        self.solve_algebraic(t, &zeros)?;
        if let Some(r) = &mut self.ramp {
            r.p_start = match r.from {
                RampFrom::Value(v) => v,
                RampFrom::Port(k) => self.y[self.net.nx + self.net.ports[k].node],
            };
        }
        self.initialized = true;
        Ok(self.port_pressures(t))
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> Result<Vec<f64>, LpnError> {
        if !self.initialized {
            return Err(LpnError::BadInput("advance before initialize".into()));
        }
        if t_ns != self.t_ns {
            return Err(LpnError::BadInput(format!("advance from t = {t_ns} ns but the model is at t = {} ns", self.t_ns)));
        }
        if dt_ns <= 0 {
            return Err(LpnError::BadInput(format!("time step must be positive, got {dt_ns} ns")));
        }
        self.check_flows(flows)?;
        let t1_ns = t_ns.checked_add(dt_ns).ok_or_else(|| LpnError::BadInput("time overflows i64 nanoseconds".into()))?;
        let t1 = ns_to_s(t1_ns);
        let start_ns = match &self.ramp {
            Some(r) => t_ns.max(r.end_ns()),
            None => t_ns,
        };
        let nx = self.net.nx;
        if t1_ns <= start_ns {
            // Inside the start-up ramp: states held, algebraic part at t1.
            self.solve_algebraic(t1, flows)?;
        } else {
            let h_ns = t1_ns - start_ns;
            let h = h_ns as f64 * 1e-9;
            let bdf2 = self.have_hist && start_ns == t_ns && {
                let omega = h_ns as f64 / self.h_prev_ns as f64;
                omega < 1.0 + std::f64::consts::SQRT_2
            };
            let gamma;
            if bdf2 {
                let omega = h_ns as f64 / self.h_prev_ns as f64;
                let d = 1.0 + 2.0 * omega;
                let a1 = (1.0 + omega) * (1.0 + omega) / d;
                let a2 = omega * omega / d;
                gamma = h * (1.0 + omega) / d;
                for i in 0..nx {
                    self.rhs[i] = a1 * self.y[i] - a2 * self.x_prev[i];
                }
            } else {
                gamma = h;
                self.rhs.copy_from_slice(&self.y[..nx]);
            }
            // History: the current x becomes x_{n−1}.
            self.x_old.copy_from_slice(&self.y[..nx]);
            self.net.solve(t1, &mut self.y, &self.rhs, gamma, flows, &mut self.valve_open, &mut self.work)?;
            std::mem::swap(&mut self.x_prev, &mut self.x_old);
            self.h_prev_ns = h_ns;
            self.have_hist = true;
        }
        if let Some(i) = self.y.iter().position(|v| !v.is_finite()) {
            return Err(LpnError::NewtonFailed { t_s: t1, iterations: 0, residual: self.y[i] });
        }
        self.t_ns = t1_ns;
        self.step += 1;
        Ok(self.port_pressures(t1))
    }

    fn save(&self) -> Snapshot {
        let mut values = Vec::with_capacity(self.snapshot_len());
        values.extend_from_slice(&self.y);
        values.extend_from_slice(&self.x_prev);
        values.push(self.h_prev_ns as f64);
        values.push(if self.have_hist { 1.0 } else { 0.0 });
        values.extend(self.valve_open.iter().map(|&o| if o { 1.0 } else { 0.0 }));
        values.push(self.ramp.as_ref().map_or(0.0, |r| r.p_start));
        Snapshot { model: self.name.clone(), t_ns: self.t_ns, step: self.step, values }
    }

    fn restore(&mut self, s: &Snapshot) -> Result<(), LpnError> {
        if s.model != self.name {
            return Err(LpnError::BadSnapshot(format!("snapshot of model `{}`, this is `{}`", s.model, self.name)));
        }
        if s.values.len() != self.snapshot_len() {
            return Err(LpnError::BadSnapshot(format!("{} values, this model keeps {}", s.values.len(), self.snapshot_len())));
        }
        if let Some(i) = s.values.iter().position(|v| !v.is_finite()) {
            return Err(LpnError::BadSnapshot(format!("value {i} is {}", s.values[i])));
        }
        let (n, nx) = (self.net.n, self.net.nx);
        let v = &s.values;
        self.y.copy_from_slice(&v[..n]);
        self.x_prev.copy_from_slice(&v[n..n + nx]);
        self.h_prev_ns = v[n + nx] as i64;
        self.have_hist = v[n + nx + 1] != 0.0;
        for (k, o) in self.valve_open.iter_mut().enumerate() {
            *o = v[n + nx + 2 + k] != 0.0;
        }
        if let Some(r) = &mut self.ramp {
            r.p_start = v[n + nx + 2 + self.net.n_valves];
        }
        self.t_ns = s.t_ns;
        self.step = s.step;
        self.initialized = true;
        Ok(())
    }

    fn observables(&self) -> Vec<(String, f64)> {
        let mut out: Vec<(String, f64)> = self.net.var_name.iter().cloned().zip(self.y.iter().copied()).collect();
        out.push(("volume".into(), self.stored_volume()));
        out
    }
}

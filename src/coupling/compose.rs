//! A circulation composed per port: each of the scene's ports may get its own model.
//!
//! The scene's `[circulation]` table (3D and 0D scenes alike) names a `model` for every port,
//! and `[circulation.port.<name>]` tables give single ports their own model: a cusp TOML model,
//! an svZeroD JSON model or an FMU, the latter either following cusp's `Q_<port>`/`P_<port>`
//! convention or mapped variable by variable (`flow`, `pressure`, `flow_positive`,
//! `flow_unit`, `pressure_unit`; [`crate::coupling::fmi`]). So a user keeps cusp's ventricle
//! table on `lv` and swaps only the aortic Windkessel:
//!
//! ```toml
//! [circulation]
//! model = "../lpn/models/lv_table.toml"     # serves the ports not listed below (here: lv)
//!
//! [circulation.port.aorta]
//! model = "windkessel.fmu"
//! flow = "inflow"               # the FMU's real input that takes the port's flow
//! pressure = "pressure"         # its real output that gives the port's pressure
//! flow_positive = "into_fmu"    # the FMU counts flow entering it as positive
//! ```
//!
//! [`Composite`] routes each port's flow to its own part and gathers the pressures; `save` and
//! `restore` go to every part, and it can roll back only when every part can (the first part
//! that cannot is the reason given).
//!
//! A file whose top level holds a `[circulation]` table (a scene file, or a file holding only
//! that table) is itself a circulation for [`crate::coupling::load_circulation`]: `cusp lpn
//! serve scene.toml` serves the scene's composed circulation, and `cusp run` hands the scene
//! file to the circulation it starts.

use crate::coupling::attach::Peer;
use crate::coupling::fmi::{FlowPositive, FmuCirculation, PortMapping};
use crate::error::{Error, Result};
use lpn::{Circulation, LpnError, PortInfo, PortKind, Snapshot};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// `[circulation.port.<name>]`: one port's own model.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PortSource {
    /// The model file (.toml, .json or .fmu), relative to the file that holds the table; empty
    /// when `peer` names a running circulation instead.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub model: String,
    /// A running circulation serving this port ([`crate::coupling::attach`]), instead of `model`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peer: Option<Peer>,
    /// `inlet` or `outlet`; needed for a mapped FMU at a port other than `lv` (inlet) or
    /// `aorta` (outlet); for any other model it must agree with the model's own port.
    #[serde(default)]
    pub kind: Option<PortKind>,
    /// Mapped FMU: the real input that takes the port's flow.
    #[serde(default)]
    pub flow: Option<String>,
    /// Mapped FMU: the real output that gives the port's pressure.
    #[serde(default)]
    pub pressure: Option<String>,
    /// Mapped FMU: `into_fmu` or `out_of_fmu`, the direction the FMU counts its flow positive.
    #[serde(default)]
    pub flow_positive: Option<FlowPositive>,
    /// Mapped FMU: the flow's unit where the FMU declares none (e.g. `m3/s`, `ml/s`, `l/min`).
    #[serde(default)]
    pub flow_unit: Option<String>,
    /// Mapped FMU: the pressure's unit where the FMU declares none (e.g. `Pa`, `mmHg`).
    #[serde(default)]
    pub pressure_unit: Option<String>,
}

impl PortSource {
    fn mapped(&self) -> bool {
        self.flow.is_some() || self.pressure.is_some() || self.flow_positive.is_some() || self.flow_unit.is_some() || self.pressure_unit.is_some()
    }
}

/// The scene's port names and their kinds: the defaults of `kind`.
fn default_kind(port: &str) -> Option<PortKind> {
    match port {
        "lv" => Some(PortKind::Inlet),
        "aorta" => Some(PortKind::Outlet),
        _ => None,
    }
}

/// Check a `[circulation]` table's `model` and `port` keys without loading anything (the
/// mapping's keys belong together; a mapping needs an FMU). `origin` is the file.
pub fn check(table: &Table, origin: &str) -> Result<()> {
    let (model, peer, ports) = (table.model.as_str(), table.peer.as_ref(), &table.port);
    let err = |m: String| Error::Scene { file: origin.to_string(), message: m };
    if model.trim().is_empty() && peer.is_none() && ports.is_empty() {
        return Err(err("`circulation.model` is empty and no `[circulation.port.<name>]` is given: give a model file relative to the scene (.toml lpn model, .json svZeroD model or .fmu), e.g. \"../lpn/models/default_circulation.toml\", one model per port, or a running circulation as `circulation.peer`".into()));
    }
    one_source(model, peer, "circulation", true).map_err(err)?;
    for (name, p) in ports {
        let key = format!("circulation.port.{name}");
        one_source(&p.model, p.peer.as_ref(), &key, false).map_err(err)?;
        if !p.mapped() {
            continue;
        }
        if !p.model.ends_with(".fmu") {
            return Err(err(format!("`{key}` maps variables (flow, pressure, flow_positive, units), but `{key}.model` = \"{}\" is not an .fmu; a cusp or svZeroD model names its own ports", p.model)));
        }
        for (k, v) in [("flow", p.flow.is_some()), ("pressure", p.pressure.is_some()), ("flow_positive", p.flow_positive.is_some())] {
            if !v {
                let what = match k {
                    "flow" => "the FMU's real input that takes the port's flow",
                    "pressure" => "the FMU's real output that gives the port's pressure",
                    _ => "\"into_fmu\" or \"out_of_fmu\": the direction in which the FMU counts the flow positive",
                };
                return Err(err(format!("`{key}` maps the FMU's variables but lacks `{k}`: give {what}")));
            }
        }
        if p.kind.is_none() && default_kind(name).is_none() {
            return Err(err(format!("`{key}.kind` is missing: port `{name}` is not one of the scene's ports lv (inlet) and aorta (outlet), so say \"inlet\" or \"outlet\"")));
        }
        for (k, u, q) in [("flow_unit", &p.flow_unit, crate::coupling::fmi::Quantity::Flow), ("pressure_unit", &p.pressure_unit, crate::coupling::fmi::Quantity::Pressure)] {
            if let Some(u) = u {
                crate::coupling::fmi::stated_unit(u, q).map_err(|e| err(format!("`{key}.{k}`: {e}")))?;
            }
        }
    }
    Ok(())
}

/// A table's source is a model file or a running peer, not both (the table's root may have
/// neither when every port has its own); the peer's keys checked.
fn one_source(model: &str, peer: Option<&Peer>, key: &str, root: bool) -> std::result::Result<(), String> {
    match (model.trim().is_empty(), peer) {
        (false, Some(_)) => Err(format!("`{key}` names both a model (`{key}.model` = \"{model}\") and a running peer (`{key}.peer`): keep one")),
        (true, None) if !root => Err(format!("`{key}.model` is empty: give the port's model file (.toml, .json or .fmu), or a running circulation as `{key}.peer`")),
        (_, Some(p)) => p.check(&format!("{key}.peer")),
        _ => Ok(()),
    }
}

/// The circulation of a `[circulation]` table: `model` (may be empty when every port is given
/// its own; `"default"` is lpn's built-in default circulation) and the per-port tables, paths
/// relative to `base`; `origin` names the file in errors.
pub fn build(table: &Table, base: &Path, origin: &str) -> Result<Box<dyn Circulation>> {
    check(table, origin)?;
    let (model, peer, ports) = (table.model.as_str(), table.peer.as_ref(), &table.port);
    let err = |m: String| Error::Scene { file: origin.to_string(), message: m };
    let whole = |m: &str| -> Result<Box<dyn Circulation>> {
        if let Some(p) = peer {
            crate::coupling::attach::attach(p, "circulation.peer")
        } else if m == "default" {
            Ok(Box::new(lpn::Model::default_circulation()))
        } else {
            load_part(&base.join(m))
        }
    };
    if ports.is_empty() {
        return whole(model);
    }
    let mut parts: Vec<Box<dyn Circulation>> = Vec::new();
    if !model.trim().is_empty() || peer.is_some() {
        let c = whole(model)?;
        let shared: Vec<&str> = c.ports().iter().map(|p| p.name.as_str()).filter(|n| ports.contains_key(*n)).collect();
        if !shared.is_empty() {
            let rest: Vec<&str> = c.ports().iter().map(|p| p.name.as_str()).filter(|n| !ports.contains_key(*n)).collect();
            let source = if peer.is_some() { format!("`circulation.peer` (`{}`)", c.name()) } else { format!("`circulation.model` = \"{model}\"") };
            return Err(err(format!(
                "{source} has the port{} [{}], which `[circulation.port.{}]` serves too; give `circulation.model` a model with only the other ports{} (e.g. ../lpn/models/lv_table.toml for `lv` alone), or drop it and give every port its own",
                if shared.len() == 1 { "" } else { "s" },
                shared.join(", "),
                shared[0],
                if rest.is_empty() { String::new() } else { format!(" [{}]", rest.join(", ")) }
            )));
        }
        parts.push(c);
    }
    for (name, p) in ports {
        let key = format!("circulation.port.{name}");
        let path = base.join(&p.model);
        let c: Box<dyn Circulation> = if p.mapped() {
            let m = PortMapping {
                port: name.clone(),
                kind: p.kind.or_else(|| default_kind(name)).unwrap_or(PortKind::Outlet),
                flow: p.flow.clone().unwrap_or_default(),
                pressure: p.pressure.clone().unwrap_or_default(),
                flow_positive: p.flow_positive.unwrap_or(FlowPositive::IntoFmu),
                flow_unit: p.flow_unit.clone(),
                pressure_unit: p.pressure_unit.clone(),
            };
            Box::new(FmuCirculation::open_with(&path, Some(&m), &key).map_err(|e| err(format!("`{key}.model`: {e}")))?)
        } else if let Some(peer) = &p.peer {
            crate::coupling::attach::attach(peer, &format!("{key}.peer"))?
        } else {
            load_part(&path).map_err(|e| err(format!("`{key}.model`: {e}")))?
        };
        let names: Vec<String> = c.ports().iter().map(|p| format!("{} ({:?})", p.name, p.kind)).collect();
        let source = if p.peer.is_some() { format!("`{key}.peer` (`{}`)", c.name()) } else { format!("`{key}.model` = \"{}\"", p.model) };
        match c.ports() {
            [only] if only.name == *name => {
                if let Some(k) = p.kind {
                    if k != only.kind {
                        return Err(err(format!("`{key}.kind` = {k:?}, but {source} has port `{name}` as {:?}", only.kind)));
                    }
                }
            }
            _ => {
                return Err(err(format!(
                    "{source} has the ports [{}]; a port's own model must have that one port, `{name}` (map an FMU's variables with `flow`, `pressure`, `flow_positive`)",
                    names.join(", ")
                )))
            }
        }
        parts.push(c);
    }
    if parts.len() == 1 {
        return Ok(parts.pop().expect("one part"));
    }
    Ok(Box::new(Composite::new(parts).map_err(|m| err(m))?))
}

/// A model file as one part (a file that composes a circulation itself is refused: no nesting).
fn load_part(path: &Path) -> Result<Box<dyn Circulation>> {
    if path.extension().is_some_and(|e| e == "toml") && circulation_table(path)?.is_some() {
        return Err(Error::Usage(format!("{}: a file with its own [circulation] table cannot be one model of another; name its models directly", path.display())));
    }
    crate::coupling::load_model_file(path)
}

/// A `[circulation]` table's sources: the model (or running peer) of the ports without their
/// own, and the per-port tables.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Table {
    /// A model file relative to the table's file (.toml lpn model, .json svZeroD model, .fmu),
    /// or `"default"` for lpn's built-in default circulation; it serves the ports without their
    /// own table (empty when each has one, or when `peer` is given).
    #[serde(default)]
    pub model: String,
    /// A running circulation instead of `model` ([`crate::coupling::attach`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peer: Option<Peer>,
    /// `[circulation.port.<name>]`: a port's own model or peer.
    #[serde(default)]
    pub port: BTreeMap<String, PortSource>,
}

impl Table {
    /// Whether any part of the circulation is a running peer (then nothing is started for it).
    pub fn has_peer(&self) -> bool {
        self.peer.is_some() || self.port.values().any(|p| p.peer.is_some())
    }

    /// Whether the circulation is more than one model file (port tables, or a peer): the file
    /// holding the table is then the circulation ([`crate::coupling::load_circulation`]).
    pub fn composed(&self) -> bool {
        !self.port.is_empty() || self.peer.is_some()
    }
}

/// The `[circulation]` table of a TOML file, if it has one at its top level.
pub fn circulation_table(path: &Path) -> Result<Option<Table>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let table: toml::Table = match toml::from_str(&text) {
        Ok(t) => t,
        // Not for this reader to judge: the model loader reports its own errors.
        Err(_) => return Ok(None),
    };
    let Some(toml::Value::Table(c)) = table.get("circulation") else { return Ok(None) };
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Sources {
        #[serde(default)]
        model: String,
        #[serde(default)]
        peer: Option<Peer>,
        #[serde(default)]
        port: BTreeMap<String, PortSource>,
        // The run's own keys, read by the scene.
        #[serde(default, rename = "transport")]
        _transport: Option<toml::Value>,
        #[serde(default, rename = "record")]
        _record: Option<toml::Value>,
        #[serde(default, rename = "coupling")]
        _coupling: Option<toml::Value>,
    }
    let s: Sources = toml::Value::Table(c.clone()).try_into().map_err(|e: toml::de::Error| Error::Scene { file: path.display().to_string(), message: format!("[circulation]: {}", e.message()) })?;
    Ok(Some(Table { model: s.model, peer: s.peer, port: s.port }))
}

/// Write a `[circulation]` table to `path` with its model paths made absolute against `base`:
/// the circulation of a scene whose keys were overridden on the command line, for the process
/// that serves it.
pub fn write_table(table: &Table, base: &Path, path: &Path) -> Result<()> {
    let abs = |m: &str| -> String {
        if m.trim().is_empty() || m == "default" {
            m.to_string()
        } else {
            let p = base.join(m);
            std::path::absolute(&p).unwrap_or(p).display().to_string()
        }
    };
    #[derive(Serialize)]
    struct File {
        circulation: Table,
    }
    let port = table.port.iter().map(|(k, p)| (k.clone(), PortSource { model: abs(&p.model), ..p.clone() })).collect();
    let text = toml::to_string(&File { circulation: Table { model: abs(&table.model), peer: table.peer.clone(), port } }).map_err(|e| Error::Output(format!("{}: {e}", path.display())))?;
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    std::fs::write(path, format!("# The circulation of a run whose scene keys were overridden (--set); paths absolute.\n{text}")).map_err(|e| Error::io(path, e))
}

/// Every file a `[circulation]` table's models read (the table's own file first), for
/// recordings.
pub fn sources(path: &Path) -> Result<Vec<PathBuf>> {
    let mut out = vec![path.to_path_buf()];
    let Some(t) = circulation_table(path)? else { return Ok(out) };
    let base = path.parent().unwrap_or_else(|| Path::new(""));
    // A running peer reads no file of ours.
    let files = std::iter::once(t.model.as_str()).chain(t.port.values().map(|p| p.model.as_str())).filter(|m| !m.trim().is_empty() && *m != "default");
    for m in files {
        let p = base.join(m);
        if p.extension().is_some_and(|e| e == "toml") {
            out.extend(lpn::Model::from_file(&p)?.sources().into_iter().map(|(p, _)| p));
        } else {
            out.push(p);
        }
    }
    Ok(out)
}

/// Several circulations side by side, each serving its own ports.
pub struct Composite {
    name: String,
    parts: Vec<Box<dyn Circulation>>,
    ports: Vec<PortInfo>,
    /// Per part, the indices of its ports in [`Self::ports`].
    index: Vec<Vec<usize>>,
    buf: Vec<f64>,
}

impl Composite {
    /// The parts in order; a port name served twice is an error.
    pub fn new(parts: Vec<Box<dyn Circulation>>) -> std::result::Result<Composite, String> {
        let mut ports: Vec<PortInfo> = Vec::new();
        let mut index = Vec::new();
        for c in &parts {
            let mut idx = Vec::new();
            for p in c.ports() {
                if ports.iter().any(|q| q.name == p.name) {
                    return Err(format!("port `{}` is served by two models (`{}` among them)", p.name, c.name()));
                }
                idx.push(ports.len());
                ports.push(p.clone());
            }
            index.push(idx);
        }
        let name = parts.iter().map(|c| c.name()).collect::<Vec<_>>().join("+");
        Ok(Composite { name, parts, ports, index, buf: Vec::new() })
    }

    /// The parts, in order.
    pub fn parts(&self) -> &[Box<dyn Circulation>] {
        &self.parts
    }
}

impl Circulation for Composite {
    fn name(&self) -> &str {
        &self.name
    }

    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    fn initialize(&mut self, t0_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        let mut p = vec![0.0; self.ports.len()];
        for (c, idx) in self.parts.iter_mut().zip(&self.index) {
            let q = c.initialize(t0_ns)?;
            for (&i, v) in idx.iter().zip(q) {
                p[i] = v;
            }
        }
        Ok(p)
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
        if flows.len() != self.ports.len() {
            return Err(LpnError::PortCount { expected: self.ports.len(), got: flows.len() });
        }
        let mut p = vec![0.0; self.ports.len()];
        for (c, idx) in self.parts.iter_mut().zip(&self.index) {
            self.buf.clear();
            self.buf.extend(idx.iter().map(|&i| flows[i]));
            let q = c.advance(t_ns, dt_ns, &self.buf)?;
            for (&i, v) in idx.iter().zip(q) {
                p[i] = v;
            }
        }
        Ok(p)
    }

    /// Values: per part its value count, then its values.
    fn save(&self) -> Snapshot {
        let snaps: Vec<Snapshot> = self.parts.iter().map(|c| c.save()).collect();
        let (t_ns, step) = snaps.first().map_or((0, 0), |s| (s.t_ns, s.step));
        if self.can_roll_back().is_err() {
            return Snapshot { model: String::new(), t_ns, step, values: Vec::new() };
        }
        let mut values = Vec::new();
        for s in &snaps {
            values.push(s.values.len() as f64);
            values.extend_from_slice(&s.values);
        }
        Snapshot { model: self.name.clone(), t_ns, step, values }
    }

    fn restore(&mut self, snapshot: &Snapshot) -> std::result::Result<(), LpnError> {
        self.can_roll_back()?;
        if snapshot.model != self.name {
            return Err(LpnError::BadSnapshot(format!("snapshot of `{}`, this circulation is `{}`", snapshot.model, self.name)));
        }
        let mut subs = Vec::with_capacity(self.parts.len());
        let mut rest = snapshot.values.as_slice();
        for c in &self.parts {
            let n = rest.first().copied().unwrap_or(-1.0);
            if !(n >= 0.0 && n.fract() == 0.0 && (n as usize) < rest.len()) {
                return Err(LpnError::BadSnapshot(format!("snapshot of `{}` is truncated at the part `{}`", self.name, c.name())));
            }
            let n = n as usize;
            subs.push(Snapshot { model: c.name().to_string(), t_ns: snapshot.t_ns, step: snapshot.step, values: rest[1..1 + n].to_vec() });
            rest = &rest[1 + n..];
        }
        if !rest.is_empty() {
            return Err(LpnError::BadSnapshot(format!("snapshot of `{}` holds {} values past its parts", self.name, rest.len())));
        }
        for (c, s) in self.parts.iter_mut().zip(&subs) {
            c.restore(s)?;
        }
        Ok(())
    }

    fn can_roll_back(&self) -> std::result::Result<(), LpnError> {
        self.parts.iter().try_for_each(|c| c.can_roll_back())
    }

    fn flush(&mut self) -> std::result::Result<(), LpnError> {
        self.parts.iter_mut().try_for_each(|c| c.flush())
    }

    fn observables(&self) -> Vec<(String, f64)> {
        self.parts.iter().flat_map(|c| c.observables()).collect()
    }
}

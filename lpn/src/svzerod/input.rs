//! Reading svZeroDSolver's JSON model format into a [`Model`].
//!
//! Strict: every key is checked against the list that svZeroD reads at that place (keys
//! starting with `_` are comments; `density`, `viscosity`, `model_name`, `vessel_length` and
//! the 3D-coupling simulation keys are accepted and ignored, as upstream ignores them). An
//! unknown key or block type is an error naming the block and listing what is valid.
//!
//! Block and node order follow svZeroD's `load_simulation_model`: blocks are created as
//! vessels, external-coupling blocks, boundary conditions, junctions, the closed-loop heart
//! (with its junctions `J_heart_inlet`, `J_heart_outlet`), valves, chambers; a node is made for
//! each connection, in the order vessels → external coupling → junctions → heart → valves
//! record them. Unknowns are numbered nodes first (`flow:`, `pressure:`), then block internals.

use super::activation::{activation_keys, Activation, ACTIVATION_TYPES};
use super::blocks::{Block, Cap, Kind, CLH_PARAMS, CLH_P_LV, CLH_P_RV, IML, IMR};
use super::param::Parameter;
use super::{Model, Node, Port, SimParams, SvZeroDError};
use crate::PortKind;
use serde_json::{Map, Value};
use std::collections::HashMap;

type Obj = Map<String, Value>;

const TOP_KEYS: &[&str] = &[
    "simulation_parameters",
    "boundary_conditions",
    "vessels",
    "junctions",
    "valves",
    "chambers",
    "closed_loop_blocks",
    "external_solver_coupling_blocks",
    "initial_condition",
    "initial_condition_d",
    "description",
];
const SIM_KEYS: &[&str] = &[
    "number_of_cardiac_cycles",
    "number_of_time_pts_per_cardiac_cycle",
    "cardiac_period",
    "absolute_tolerance",
    "maximum_nonlinear_iterations",
    "rho_infty",
    "steady_initial",
    "output_all_cycles",
    "output_interval",
    "output_variable_based",
    "output_mean_only",
    "output_derivative",
    "use_cycle_to_cycle_error",
    "sim_cycle_to_cycle_percent_error",
    "coupled_simulation",
    "number_of_time_pts",
    "external_step_size",
    "density",
    "viscosity",
    "model_name",
];
const VESSEL_KEYS: &[&str] = &[
    "vessel_id",
    "vessel_name",
    "zero_d_element_type",
    "zero_d_element_values",
    "boundary_conditions",
    "vessel_length",
];
const VESSEL_TYPES: &[&str] = &[
    "BloodVessel",
    "BloodVesselCRL",
    "BloodVesselRC",
    "ChamberSphere",
];
const BC_KEYS: &[&str] = &["bc_name", "bc_type", "bc_values"];
const BC_TYPES: &[&str] = &[
    "FLOW",
    "PRESSURE",
    "RESISTANCE",
    "RCR",
    "CORONARY",
    "CORONARY_VAR_RES",
    "ClosedLoopRCR",
    "ClosedLoopCoronaryLeft",
    "ClosedLoopCoronaryRight",
];
const JUNCTION_KEYS: &[&str] = &[
    "junction_name",
    "junction_type",
    "inlet_vessels",
    "outlet_vessels",
    "inlet_blocks",
    "outlet_blocks",
    "junction_values",
];
const JUNCTION_TYPES: &[&str] = &[
    "NORMAL_JUNCTION",
    "internal_junction",
    "BloodVesselJunction",
    "resistive_junction",
];
const VALVE_KEYS: &[&str] = &["type", "name", "params"];
const VALVE_TYPES: &[&str] = &["ValveTanh", "PiecewiseValve"];
const CHAMBER_KEYS: &[&str] = &["type", "name", "values", "activation_function"];
const CHAMBER_TYPES: &[&str] = &[
    "ChamberElastanceInductor",
    "ChamberElastanceInductorExponential",
    "LinearElastanceChamber",
];
const CLOSED_LOOP_KEYS: &[&str] = &[
    "closed_loop_type",
    "cardiac_cycle_period",
    "parameters",
    "outlet_blocks",
    "name",
];
const EXT_KEYS: &[&str] = &[
    "name",
    "type",
    "location",
    "connected_block",
    "periodic",
    "values",
];

fn list(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn check_keys(obj: &Obj, valid: &[&str], context: &str) -> Result<(), SvZeroDError> {
    for k in obj.keys() {
        if k.starts_with('_') || valid.contains(&k.as_str()) {
            continue;
        }
        return Err(SvZeroDError::UnknownKey {
            context: context.to_string(),
            key: k.clone(),
            valid: list(valid),
        });
    }
    Ok(())
}

fn as_obj<'a>(v: &'a Value, context: &str) -> Result<&'a Obj, SvZeroDError> {
    v.as_object().ok_or_else(|| SvZeroDError::BadValue {
        context: context.to_string(),
        key: String::new(),
        message: format!("expected a JSON object, found {}", short(v)),
    })
}

fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 60 {
        format!("{}…", &s[..60])
    } else {
        s
    }
}

fn get<'a>(obj: &'a Obj, key: &str, context: &str) -> Result<&'a Value, SvZeroDError> {
    obj.get(key).ok_or_else(|| SvZeroDError::MissingKey {
        context: context.to_string(),
        key: key.to_string(),
    })
}

fn get_str(obj: &Obj, key: &str, context: &str) -> Result<String, SvZeroDError> {
    let v = get(obj, key, context)?;
    v.as_str()
        .map(str::to_string)
        .ok_or_else(|| SvZeroDError::BadValue {
            context: context.to_string(),
            key: key.to_string(),
            message: format!("expected a string, found {}", short(v)),
        })
}

fn num(v: &Value, key: &str, context: &str) -> Result<f64, SvZeroDError> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        _ => Err(SvZeroDError::BadValue {
            context: context.to_string(),
            key: key.to_string(),
            message: format!("expected a finite number, found {}", short(v)),
        }),
    }
}

fn num_list(v: &Value, key: &str, context: &str) -> Result<Vec<f64>, SvZeroDError> {
    match v {
        Value::Array(a) => a.iter().map(|x| num(x, key, context)).collect(),
        other => Ok(vec![num(other, key, context)?]),
    }
}

fn get_bool(obj: &Obj, key: &str, default: bool, context: &str) -> Result<bool, SvZeroDError> {
    match obj.get(key) {
        None => Ok(default),
        Some(Value::Bool(b)) => Ok(*b),
        Some(v) => Err(SvZeroDError::BadValue {
            context: context.to_string(),
            key: key.to_string(),
            message: format!("expected true or false, found {}", short(v)),
        }),
    }
}

fn get_uint(
    obj: &Obj,
    key: &str,
    default: Option<u64>,
    context: &str,
) -> Result<u64, SvZeroDError> {
    match obj.get(key) {
        None => default.ok_or_else(|| SvZeroDError::MissingKey {
            context: context.to_string(),
            key: key.to_string(),
        }),
        Some(v) => v.as_u64().ok_or_else(|| SvZeroDError::BadValue {
            context: context.to_string(),
            key: key.to_string(),
            message: format!("expected a non-negative integer, found {}", short(v)),
        }),
    }
}

fn get_f64(obj: &Obj, key: &str, default: f64, context: &str) -> Result<f64, SvZeroDError> {
    obj.get(key).map_or(Ok(default), |v| num(v, key, context))
}

fn array<'a>(obj: &'a Obj, key: &str) -> Result<&'a [Value], SvZeroDError> {
    match obj.get(key) {
        None => Ok(&[]),
        Some(Value::Array(a)) => Ok(a),
        Some(v) => Err(SvZeroDError::BadValue {
            context: "model".into(),
            key: key.to_string(),
            message: format!("expected a list, found {}", short(v)),
        }),
    }
}

/// Builder state while reading.
struct Builder {
    blocks: Vec<Block>,
    by_name: HashMap<String, usize>,
    params: Vec<Parameter>,
    connections: Vec<(String, String)>,
    period: Option<f64>,
    windkessel_tau: Option<f64>,
    ports: Vec<(String, PortKind)>,
}

impl Builder {
    fn note_period(&mut self, p: f64, source: &str) -> Result<(), SvZeroDError> {
        match self.period {
            Some(q) if q != p => Err(SvZeroDError::InconsistentPeriod {
                first: q,
                second: p,
                origin: source.to_string(),
            }),
            _ => {
                self.period = Some(p);
                Ok(())
            }
        }
    }

    /// Read a parameter value (number or list with `t`) and register it.
    fn param(
        &mut self,
        values: &Obj,
        key: &str,
        default: Option<f64>,
        periodic: bool,
        ctx: &str,
    ) -> Result<usize, SvZeroDError> {
        let p = match values.get(key) {
            None => match default {
                Some(d) => Parameter::constant(d),
                None => {
                    return Err(SvZeroDError::MissingKey {
                        context: ctx.to_string(),
                        key: key.to_string(),
                    })
                }
            },
            Some(Value::Array(_)) => {
                let v = num_list(&values[key], key, ctx)?;
                if v.is_empty() {
                    return Err(SvZeroDError::BadValue {
                        context: ctx.into(),
                        key: key.into(),
                        message: "empty list".into(),
                    });
                }
                if v.len() == 1 {
                    Parameter::constant(v[0])
                } else {
                    let t = num_list(get(values, "t", ctx)?, "t", ctx)?;
                    if t.len() != v.len() {
                        return Err(SvZeroDError::BadValue {
                            context: ctx.into(),
                            key: key.into(),
                            message: format!("{} values but `t` has {} times", v.len(), t.len()),
                        });
                    }
                    if t.windows(2).any(|w| !(w[1] > w[0])) {
                        return Err(SvZeroDError::BadValue {
                            context: ctx.into(),
                            key: "t".into(),
                            message: "times must increase strictly".into(),
                        });
                    }
                    let p = Parameter::table(t, v, periodic);
                    if let Some(per) = p.period() {
                        self.note_period(per, ctx)?;
                    }
                    p
                }
            }
            Some(v) => Parameter::constant(num(v, key, ctx)?),
        };
        self.params.push(p);
        Ok(self.params.len() - 1)
    }

    /// Create a block of `kind` whose parameters come from `values`, checking keys.
    fn block(
        &mut self,
        name: &str,
        type_name: &str,
        kind: Kind,
        values: &Obj,
        extra_keys: &[&str],
        periodic: bool,
    ) -> Result<usize, SvZeroDError> {
        let ctx = format!("{type_name} block `{name}`");
        let specs = kind.params();
        // `t` is valid wherever a parameter may be a table.
        let mut valid: Vec<&str> = specs.iter().map(|s| s.name).collect();
        valid.push("t");
        valid.extend_from_slice(extra_keys);
        check_keys(values, &valid, &ctx)?;
        let mut ids = Vec::new();
        for s in specs {
            ids.push(self.param(values, s.name, s.default, periodic, &ctx)?);
        }
        self.add(name, kind, ids)
    }

    fn add(&mut self, name: &str, kind: Kind, params: Vec<usize>) -> Result<usize, SvZeroDError> {
        if self.by_name.contains_key(name) {
            return Err(SvZeroDError::Topology {
                block: name.to_string(),
                message: "two blocks have this name".into(),
            });
        }
        self.blocks.push(Block {
            name: name.to_string(),
            kind,
            params,
            inlets: vec![],
            outlets: vec![],
            vars: vec![],
            eq0: 0,
            activation: None,
            cache: [0.0; 3],
            init: [0.0; 2],
            valves: [1.0; 4],
            cap: Cap::None,
        });
        self.by_name.insert(name.to_string(), self.blocks.len() - 1);
        Ok(self.blocks.len() - 1)
    }
}

/// Parse an svZeroD JSON model.
pub fn read(text: &str) -> Result<Model, SvZeroDError> {
    let root: Value = serde_json::from_str(text).map_err(|e| SvZeroDError::Json(e.to_string()))?;
    let root = as_obj(&root, "model")?;
    check_keys(root, TOP_KEYS, "model")?;
    let sim = as_obj(
        get(root, "simulation_parameters", "model")?,
        "simulation_parameters",
    )?;
    check_keys(sim, SIM_KEYS, "simulation_parameters")?;
    if !root.contains_key("boundary_conditions") {
        return Err(SvZeroDError::MissingKey {
            context: "model".into(),
            key: "boundary_conditions".into(),
        });
    }
    let ctx = "simulation_parameters";
    if get_bool(sim, "coupled_simulation", false, ctx)? {
        return Err(SvZeroDError::Unsupported {
            what: "simulation mode".into(),
            name: "simulation_parameters".into(),
            given: "coupled_simulation: true".into(),
            supported: vec!["a standalone run (use the Circulation interface for coupling)".into()],
        });
    }
    let mut sp = SimParams {
        cycles: get_uint(sim, "number_of_cardiac_cycles", None, ctx)? as usize,
        pts_per_cycle: get_uint(sim, "number_of_time_pts_per_cardiac_cycle", None, ctx)? as usize,
        atol: get_f64(sim, "absolute_tolerance", 1e-8, ctx)?,
        max_iter: get_uint(sim, "maximum_nonlinear_iterations", Some(30), ctx)? as usize,
        rho: get_f64(sim, "rho_infty", 0.5, ctx)?,
        steady_initial: get_bool(sim, "steady_initial", true, ctx)?,
        output_all_cycles: get_bool(sim, "output_all_cycles", false, ctx)?,
        output_interval: get_uint(sim, "output_interval", Some(1), ctx)? as usize,
        output_variable_based: get_bool(sim, "output_variable_based", false, ctx)?,
        output_mean_only: get_bool(sim, "output_mean_only", false, ctx)?,
        output_derivative: get_bool(sim, "output_derivative", false, ctx)?,
        use_cycle_to_cycle_error: get_bool(sim, "use_cycle_to_cycle_error", false, ctx)?,
        cycle_to_cycle_error: get_f64(sim, "sim_cycle_to_cycle_percent_error", 1.0, ctx)? / 100.0,
    };
    if sp.pts_per_cycle < 2 || sp.cycles < 1 {
        return Err(SvZeroDError::BadValue {
            context: ctx.into(),
            key: "number_of_time_pts_per_cardiac_cycle".into(),
            message: format!(
                "need at least 2 points per cycle and 1 cycle (got {} points, {} cycles)",
                sp.pts_per_cycle, sp.cycles
            ),
        });
    }
    if sp.output_interval < 1 {
        return Err(SvZeroDError::BadValue {
            context: ctx.into(),
            key: "output_interval".into(),
            message: "must be ≥ 1".into(),
        });
    }
    if !(0.0..=1.0).contains(&sp.rho) {
        return Err(SvZeroDError::BadValue {
            context: ctx.into(),
            key: "rho_infty".into(),
            message: format!("{} is outside [0, 1]", sp.rho),
        });
    }
    if sp.use_cycle_to_cycle_error && sp.cycles < 2 {
        return Err(SvZeroDError::BadValue {
            context: ctx.into(),
            key: "number_of_cardiac_cycles".into(),
            message: "use_cycle_to_cycle_error needs at least 2 cycles".into(),
        });
    }
    let sim_period = sim
        .get("cardiac_period")
        .map(|v| num(v, "cardiac_period", ctx))
        .transpose()?;

    let mut b = Builder {
        blocks: vec![],
        by_name: HashMap::new(),
        params: vec![],
        connections: vec![],
        period: None,
        windkessel_tau: None,
        ports: vec![],
    };

    // Vessels.
    let mut vessel_ids: HashMap<i64, String> = HashMap::new();
    let mut vessel_caps: Vec<(usize, Cap)> = vec![];
    for (i, v) in array(root, "vessels")?.iter().enumerate() {
        let c0 = format!("vessels[{i}]");
        let vo = as_obj(v, &c0)?;
        check_keys(vo, VESSEL_KEYS, &c0)?;
        let name = get_str(vo, "vessel_name", &c0)?;
        let ctx = format!("vessel `{name}`");
        let id = get(vo, "vessel_id", &ctx)?
            .as_i64()
            .ok_or_else(|| SvZeroDError::BadValue {
                context: ctx.clone(),
                key: "vessel_id".into(),
                message: "expected an integer".into(),
            })?;
        vessel_ids.insert(id, name.clone());
        let ty = get_str(vo, "zero_d_element_type", &ctx)?;
        let kind = match ty.as_str() {
            "BloodVessel" => Kind::BloodVessel,
            "BloodVesselCRL" => Kind::BloodVesselCrl,
            "BloodVesselRC" => Kind::BloodVesselRc,
            "ChamberSphere" => Kind::ChamberSphere,
            _ => {
                return Err(SvZeroDError::Unsupported {
                    what: "zero_d_element_type".into(),
                    name: ctx,
                    given: ty,
                    supported: list(VESSEL_TYPES),
                })
            }
        };
        let values = as_obj(get(vo, "zero_d_element_values", &ctx)?, &ctx)?;
        let id = b.block(&name, &ty, kind, values, &[], true)?;
        if let Some(bc) = vo.get("boundary_conditions") {
            let bco = as_obj(bc, &ctx)?;
            check_keys(
                bco,
                &["inlet", "outlet"],
                &format!("{ctx} boundary_conditions"),
            )?;
            let mut cap = Cap::None;
            if bco.contains_key("inlet") {
                b.connections
                    .push((get_str(bco, "inlet", &ctx)?, name.clone()));
                cap = Cap::Inlet;
            }
            if bco.contains_key("outlet") {
                b.connections
                    .push((name.clone(), get_str(bco, "outlet", &ctx)?));
                cap = Cap::Outlet; // upstream overwrites `both` with `outlet`
            }
            vessel_caps.push((id, cap));
        }
    }
    for (id, cap) in vessel_caps {
        b.blocks[id].cap = cap;
    }

    // Boundary-condition types, for the external coupling blocks.
    let bcs = array(root, "boundary_conditions")?;
    let mut bc_types: HashMap<String, String> = HashMap::new();
    for (i, bc) in bcs.iter().enumerate() {
        let c0 = format!("boundary_conditions[{i}]");
        let o = as_obj(bc, &c0)?;
        bc_types.insert(get_str(o, "bc_name", &c0)?, get_str(o, "bc_type", &c0)?);
    }

    // External coupling blocks.
    for (i, ext) in array(root, "external_solver_coupling_blocks")?
        .iter()
        .enumerate()
    {
        let c0 = format!("external_solver_coupling_blocks[{i}]");
        let o = as_obj(ext, &c0)?;
        check_keys(o, EXT_KEYS, &c0)?;
        let name = get_str(o, "name", &c0)?;
        let ctx = format!("external coupling block `{name}`");
        let ty = get_str(o, "type", &ctx)?;
        let loc = get_str(o, "location", &ctx)?;
        let periodic = get_bool(o, "periodic", true, &ctx)?;
        let values = as_obj(get(o, "values", &ctx)?, &ctx)?;
        let kind = match ty.as_str() {
            "FLOW" => Kind::Flow,
            "PRESSURE" => Kind::Pressure,
            _ => {
                return Err(SvZeroDError::Unsupported {
                    what: "external coupling type".into(),
                    name: ctx,
                    given: ty,
                    supported: list(&["FLOW", "PRESSURE"]),
                })
            }
        };
        if kind == Kind::Pressure {
            return Err(SvZeroDError::Unsupported {
                what: "external coupling type".into(),
                name: ctx,
                given: ty,
                supported: list(&["FLOW (a cusp port takes a flow and returns a pressure)"]),
            });
        }
        b.block(&name, &ty, kind, values, &[], periodic)?;
        let connected = get_str(o, "connected_block", &ctx)?;
        let connected_type = if connected == "ClosedLoopHeartAndPulmonary" {
            connected.clone()
        } else if let Some(t) = bc_types.get(&connected) {
            t.clone()
        } else if vessel_ids.values().any(|v| *v == connected) {
            "BloodVessel".to_string()
        } else {
            return Err(SvZeroDError::UnknownBlock {
                name: connected,
                referenced_by: ctx,
                known: vec![],
            });
        };
        match loc.as_str() {
            "inlet" => {
                let ok = [
                    "RESISTANCE",
                    "RCR",
                    "ClosedLoopRCR",
                    "CORONARY",
                    "ClosedLoopCoronaryLeft",
                    "ClosedLoopCoronaryRight",
                    "BloodVessel",
                ];
                if !ok.contains(&connected_type.as_str()) {
                    return Err(SvZeroDError::Topology {
                        block: name,
                        message: format!("an inlet coupling block cannot connect to a {connected_type}; valid: {}", ok.join(", ")),
                    });
                }
                b.connections.push((name.clone(), connected));
                // Flow from the 3D domain into the 0D model: an outlet of the 3D domain.
                b.ports.push((name, PortKind::Outlet));
            }
            "outlet" => {
                let ok = [
                    "ClosedLoopRCR",
                    "ClosedLoopHeartAndPulmonary",
                    "BloodVessel",
                ];
                if !ok.contains(&connected_type.as_str()) {
                    return Err(SvZeroDError::Topology {
                        block: name,
                        message: format!("an outlet coupling block cannot connect to a {connected_type}; valid: {}", ok.join(", ")),
                    });
                }
                if connected_type != "ClosedLoopHeartAndPulmonary" {
                    b.connections.push((connected, name.clone()));
                }
                b.ports.push((name, PortKind::Inlet));
            }
            other => {
                return Err(SvZeroDError::BadValue {
                    context: ctx,
                    key: "location".into(),
                    message: format!("`{other}`; valid: inlet, outlet"),
                })
            }
        }
    }

    // Boundary conditions.
    let mut closed_loop_bcs = vec![];
    let mut coronaries = vec![];
    for (i, bc) in bcs.iter().enumerate() {
        let c0 = format!("boundary_conditions[{i}]");
        let o = as_obj(bc, &c0)?;
        check_keys(o, BC_KEYS, &c0)?;
        let name = get_str(o, "bc_name", &c0)?;
        let ctx = format!("boundary condition `{name}`");
        let ty = get_str(o, "bc_type", &ctx)?;
        let values = as_obj(get(o, "bc_values", &ctx)?, &ctx)?;
        let kind = match ty.as_str() {
            "FLOW" => Kind::Flow,
            "PRESSURE" => Kind::Pressure,
            "RESISTANCE" => Kind::Resistance,
            "RCR" => Kind::Rcr,
            "CORONARY" => Kind::Coronary,
            "CORONARY_VAR_RES" => Kind::CoronaryVarRes,
            "ClosedLoopRCR" => Kind::ClosedLoopRcr,
            "ClosedLoopCoronaryLeft" => Kind::ClosedLoopCoronary {
                left: true,
                heart_var: 0,
                im_param: 0,
            },
            "ClosedLoopCoronaryRight" => Kind::ClosedLoopCoronary {
                left: false,
                heart_var: 0,
                im_param: 0,
            },
            _ => {
                return Err(SvZeroDError::Unsupported {
                    what: "bc_type".into(),
                    name: ctx,
                    given: ty,
                    supported: list(BC_TYPES),
                })
            }
        };
        let extra: &[&str] = if kind == Kind::ClosedLoopRcr {
            &["closed_loop_outlet"]
        } else {
            &[]
        };
        let id = b.block(&name, &ty, kind.clone(), values, extra, true)?;
        match kind {
            Kind::Rcr => {
                let rd = num(get(values, "Rd", &ctx)?, "Rd", &ctx).unwrap_or(0.0);
                let c = num(get(values, "C", &ctx)?, "C", &ctx).unwrap_or(0.0);
                let tau = rd * c;
                b.windkessel_tau = Some(b.windkessel_tau.map_or(tau, |t: f64| t.max(tau)));
            }
            Kind::ClosedLoopRcr => {
                if get_bool(values, "closed_loop_outlet", false, &ctx)? {
                    closed_loop_bcs.push(name.clone());
                }
            }
            Kind::ClosedLoopCoronary { .. } => {
                closed_loop_bcs.push(name.clone());
                coronaries.push(id);
            }
            _ => {}
        }
    }

    // Junctions.
    for (i, j) in array(root, "junctions")?.iter().enumerate() {
        let c0 = format!("junctions[{i}]");
        let o = as_obj(j, &c0)?;
        check_keys(o, JUNCTION_KEYS, &c0)?;
        let name = get_str(o, "junction_name", &c0)?;
        let ctx = format!("junction `{name}`");
        let ty = get_str(o, "junction_type", &ctx)?;
        let (ins, outs): (Vec<String>, Vec<String>) =
            if o.contains_key("inlet_vessels") || o.contains_key("outlet_vessels") {
                let ids = |key: &str| -> Result<Vec<String>, SvZeroDError> {
                    let mut out = vec![];
                    for x in get(o, key, &ctx)?
                        .as_array()
                        .map(|a| a.as_slice())
                        .unwrap_or(&[])
                    {
                        let id = x.as_i64().ok_or_else(|| SvZeroDError::BadValue {
                            context: ctx.clone(),
                            key: key.into(),
                            message: "expected vessel ids (integers)".into(),
                        })?;
                        out.push(vessel_ids.get(&id).cloned().ok_or_else(|| {
                            SvZeroDError::UnknownBlock {
                                name: format!("vessel_id {id}"),
                                referenced_by: ctx.clone(),
                                known: {
                                    let mut k: Vec<String> =
                                        vessel_ids.keys().map(|k| k.to_string()).collect();
                                    k.sort();
                                    k
                                },
                            }
                        })?);
                    }
                    Ok(out)
                };
                (ids("inlet_vessels")?, ids("outlet_vessels")?)
            } else {
                let names = |key: &str| -> Result<Vec<String>, SvZeroDError> {
                    get(o, key, &ctx)?
                        .as_array()
                        .map(|a| a.as_slice())
                        .unwrap_or(&[])
                        .iter()
                        .map(|x| {
                            x.as_str()
                                .map(str::to_string)
                                .ok_or_else(|| SvZeroDError::BadValue {
                                    context: ctx.clone(),
                                    key: key.into(),
                                    message: "expected block names".into(),
                                })
                        })
                        .collect()
                };
                (names("inlet_blocks")?, names("outlet_blocks")?)
            };
        let empty = Obj::new();
        let jv = match o.get("junction_values") {
            Some(v) => as_obj(v, &ctx)?,
            None => &empty,
        };
        match ty.as_str() {
            "NORMAL_JUNCTION" | "internal_junction" => {
                check_keys(jv, &[], &format!("{ctx} junction_values"))?;
                b.add(&name, Kind::NormalJunction, vec![])?;
            }
            "BloodVesselJunction" => {
                let keys = ["R_poiseuille", "L", "stenosis_coefficient"];
                check_keys(jv, &keys, &format!("{ctx} junction_values"))?;
                let n = outs.len();
                let mut ids = vec![];
                for k in keys {
                    let vals = match jv.get(k) {
                        Some(v) => num_list(v, k, &ctx)?,
                        None if k == "R_poiseuille" => {
                            return Err(SvZeroDError::MissingKey {
                                context: ctx.clone(),
                                key: k.into(),
                            })
                        }
                        None => vec![0.0; n],
                    };
                    if vals.len() != n {
                        return Err(SvZeroDError::BadValue {
                            context: ctx.clone(),
                            key: k.into(),
                            message: format!(
                                "{} values for {} outlets (one per outlet)",
                                vals.len(),
                                n
                            ),
                        });
                    }
                    for x in vals {
                        b.params.push(Parameter::constant(x));
                        ids.push(b.params.len() - 1);
                    }
                }
                b.add(&name, Kind::BloodVesselJunction { outlets: n }, ids)?;
            }
            "resistive_junction" => {
                check_keys(jv, &["R"], &format!("{ctx} junction_values"))?;
                let vals = num_list(get(jv, "R", &ctx)?, "R", &ctx)?;
                if vals.len() != ins.len() + outs.len() {
                    return Err(SvZeroDError::BadValue {
                        context: ctx.clone(),
                        key: "R".into(),
                        message: format!(
                            "{} values for {} inlets + outlets",
                            vals.len(),
                            ins.len() + outs.len()
                        ),
                    });
                }
                let mut ids = vec![];
                for x in vals {
                    b.params.push(Parameter::constant(x));
                    ids.push(b.params.len() - 1);
                }
                b.add(&name, Kind::ResistiveJunction, ids)?;
            }
            _ => {
                return Err(SvZeroDError::Unsupported {
                    what: "junction_type".into(),
                    name: ctx,
                    given: ty,
                    supported: list(JUNCTION_TYPES),
                })
            }
        }
        for x in ins {
            b.connections.push((x, name.clone()));
        }
        for x in outs {
            b.connections.push((name.clone(), x));
        }
    }

    // Closed-loop heart.
    let mut heart = None;
    for (i, cl) in array(root, "closed_loop_blocks")?.iter().enumerate() {
        let c0 = format!("closed_loop_blocks[{i}]");
        let o = as_obj(cl, &c0)?;
        check_keys(o, CLOSED_LOOP_KEYS, &c0)?;
        let ty = get_str(o, "closed_loop_type", &c0)?;
        if ty != "ClosedLoopHeartAndPulmonary" {
            return Err(SvZeroDError::Unsupported {
                what: "closed_loop_type".into(),
                name: c0,
                given: ty,
                supported: list(&["ClosedLoopHeartAndPulmonary"]),
            });
        }
        if heart.is_some() {
            return Err(SvZeroDError::Topology {
                block: "CLH".into(),
                message: "only one ClosedLoopHeartAndPulmonary can be included".into(),
            });
        }
        let ctx = "ClosedLoopHeartAndPulmonary block `CLH`".to_string();
        let per = num(
            get(o, "cardiac_cycle_period", &ctx)?,
            "cardiac_cycle_period",
            &ctx,
        )?;
        b.note_period(per, &ctx)?;
        let params = as_obj(get(o, "parameters", &ctx)?, &ctx)?;
        let valid: Vec<&str> = CLH_PARAMS.iter().map(|s| s.name).collect();
        check_keys(params, &valid, &ctx)?;
        heart = Some(b.block(
            "CLH",
            "ClosedLoopHeartAndPulmonary",
            Kind::ClosedLoopHeart,
            params,
            &[],
            true,
        )?);
        b.connections.push(("J_heart_inlet".into(), "CLH".into()));
        b.add("J_heart_inlet", Kind::NormalJunction, vec![])?;
        for x in &closed_loop_bcs {
            b.connections.push((x.clone(), "J_heart_inlet".into()));
        }
        b.connections.push(("CLH".into(), "J_heart_outlet".into()));
        b.add("J_heart_outlet", Kind::NormalJunction, vec![])?;
        for x in get(o, "outlet_blocks", &ctx)?
            .as_array()
            .map(|a| a.as_slice())
            .unwrap_or(&[])
        {
            let s = x.as_str().ok_or_else(|| SvZeroDError::BadValue {
                context: ctx.clone(),
                key: "outlet_blocks".into(),
                message: "expected block names".into(),
            })?;
            b.connections.push(("J_heart_outlet".into(), s.to_string()));
        }
    }

    // Valves.
    for (i, v) in array(root, "valves")?.iter().enumerate() {
        let c0 = format!("valves[{i}]");
        let o = as_obj(v, &c0)?;
        check_keys(o, VALVE_KEYS, &c0)?;
        let name = get_str(o, "name", &c0)?;
        let ctx = format!("valve `{name}`");
        let ty = get_str(o, "type", &ctx)?;
        let kind = match ty.as_str() {
            "ValveTanh" => Kind::ValveTanh,
            "PiecewiseValve" => Kind::PiecewiseValve,
            _ => {
                return Err(SvZeroDError::Unsupported {
                    what: "valve type".into(),
                    name: ctx,
                    given: ty,
                    supported: list(VALVE_TYPES),
                })
            }
        };
        let params = as_obj(get(o, "params", &ctx)?, &ctx)?;
        b.block(
            &name,
            &ty,
            kind,
            params,
            &["upstream_block", "downstream_block"],
            true,
        )?;
        b.connections
            .push((get_str(params, "upstream_block", &ctx)?, name.clone()));
        b.connections
            .push((name.clone(), get_str(params, "downstream_block", &ctx)?));
    }

    // Chambers.
    let mut activations = vec![];
    for (i, c) in array(root, "chambers")?.iter().enumerate() {
        let c0 = format!("chambers[{i}]");
        let o = as_obj(c, &c0)?;
        check_keys(o, CHAMBER_KEYS, &c0)?;
        let name = get_str(o, "name", &c0)?;
        let ctx = format!("chamber `{name}`");
        let ty = get_str(o, "type", &ctx)?;
        let kind = match ty.as_str() {
            "ChamberElastanceInductor" => Kind::ChamberElastanceInductor,
            "ChamberElastanceInductorExponential" => Kind::ChamberElastanceInductorExponential,
            "LinearElastanceChamber" => Kind::LinearElastanceChamber,
            _ => {
                return Err(SvZeroDError::Unsupported {
                    what: "chamber type".into(),
                    name: ctx,
                    given: ty,
                    supported: list(CHAMBER_TYPES),
                })
            }
        };
        let values = as_obj(get(o, "values", &ctx)?, &ctx)?;
        let id = b.block(&name, &ty, kind, values, &[], true)?;
        let af = as_obj(get(o, "activation_function", &ctx)?, &ctx)?;
        let aty = get_str(af, "type", &format!("{ctx} activation_function"))?;
        let keys = activation_keys(&aty).ok_or_else(|| SvZeroDError::Unsupported {
            what: "activation_function type".into(),
            name: ctx.clone(),
            given: aty.clone(),
            supported: list(ACTIVATION_TYPES),
        })?;
        let mut valid = keys.to_vec();
        valid.push("type");
        check_keys(af, &valid, &format!("{ctx} activation_function"))?;
        let mut vals = vec![];
        for k in keys {
            vals.push(num(
                get(af, k, &format!("{ctx} activation_function"))?,
                k,
                &ctx,
            )?);
        }
        activations.push((id, aty, vals));
    }

    // Period: time-dependent parameters and the heart (checked as they came), then the
    // simulation parameters.
    if let (Some(p), Some(q)) = (b.period, sim_period) {
        if p != q {
            return Err(SvZeroDError::InconsistentPeriod {
                first: p,
                second: q,
                origin: "simulation_parameters.cardiac_period".into(),
            });
        }
    }
    let period = b.period.or(sim_period).unwrap_or(1.0);
    if !(period > 0.0) {
        return Err(SvZeroDError::BadValue {
            context: ctx.into(),
            key: "cardiac_period".into(),
            message: format!("{period} must be > 0"),
        });
    }
    for (id, aty, vals) in activations {
        let name = b.blocks[id].name.clone();
        b.blocks[id].activation = Some(Activation::new(&name, &aty, &vals, period)?);
    }

    // Nodes.
    let mut nodes = vec![];
    for (up, down) in &b.connections {
        let known = || {
            let mut k: Vec<String> = b.by_name.keys().cloned().collect();
            k.sort();
            k
        };
        let iu = *b
            .by_name
            .get(up)
            .ok_or_else(|| SvZeroDError::UnknownBlock {
                name: up.clone(),
                referenced_by: format!("the connection {up} → {down}"),
                known: known(),
            })?;
        let id = *b
            .by_name
            .get(down)
            .ok_or_else(|| SvZeroDError::UnknownBlock {
                name: down.clone(),
                referenced_by: format!("the connection {up} → {down}"),
                known: known(),
            })?;
        let k = nodes.len();
        nodes.push(Node {
            name: format!("{up}:{down}"),
            flow: 0,
            pres: 0,
        });
        b.blocks[iu].outlets.push(k);
        b.blocks[id].inlets.push(k);
    }
    let mut var_names = vec![];
    for n in nodes.iter_mut() {
        n.flow = var_names.len();
        var_names.push(format!("flow:{}", n.name));
        n.pres = var_names.len();
        var_names.push(format!("pressure:{}", n.name));
    }
    let mut n_eq = 0;
    for blk in b.blocks.iter_mut() {
        use super::blocks::NodeRule;
        let (ni, no) = (blk.inlets.len(), blk.outlets.len());
        let ok = match blk.kind.nodes() {
            NodeRule::OneOne => ni == 1 && no == 1,
            NodeRule::Single => ni + no == 1,
            NodeRule::OneToMany => ni == 1 && no >= 1,
            NodeRule::Many => ni >= 1 && no >= 1,
        };
        if !ok {
            let need = match blk.kind.nodes() {
                NodeRule::OneOne => "exactly one inlet and one outlet connection",
                NodeRule::Single => "exactly one connection (it is a boundary condition)",
                NodeRule::OneToMany => "one inlet and at least one outlet",
                NodeRule::Many => "at least one inlet and one outlet",
            };
            return Err(SvZeroDError::Topology {
                block: blk.name.clone(),
                message: format!("has {ni} inlet and {no} outlet connections; it needs {need}"),
            });
        }
        if let Kind::BloodVesselJunction { outlets } = blk.kind {
            if outlets != no {
                return Err(SvZeroDError::Topology {
                    block: blk.name.clone(),
                    message: format!(
                        "junction_values list {outlets} outlets but the junction has {no}"
                    ),
                });
            }
        }
        let mut vars = vec![];
        for &k in blk.inlets.iter().chain(blk.outlets.iter()) {
            vars.push(nodes[k].pres);
            vars.push(nodes[k].flow);
        }
        blk.vars = vars;
        blk.eq0 = n_eq;
        n_eq += blk.kind.n_equations(ni, no);
    }
    for blk in b.blocks.iter_mut() {
        for v in blk.kind.internal() {
            blk.vars.push(var_names.len());
            var_names.push(format!("{v}:{}", blk.name));
        }
    }
    if n_eq != var_names.len() {
        return Err(SvZeroDError::Topology {
            block: "model".into(),
            message: format!(
                "{} equations for {} unknowns; check that every vessel end is connected",
                n_eq,
                var_names.len()
            ),
        });
    }

    // Closed-loop coronaries take P_im from the heart.
    if !coronaries.is_empty() {
        let h = heart.ok_or_else(|| SvZeroDError::Topology {
            block: b.blocks[coronaries[0]].name.clone(),
            message:
                "a ClosedLoopCoronary boundary condition needs a ClosedLoopHeartAndPulmonary block"
                    .into(),
        })?;
        let (hvars, hparams) = (b.blocks[h].vars.clone(), b.blocks[h].params.clone());
        for c in coronaries {
            if let Kind::ClosedLoopCoronary { left, .. } = b.blocks[c].kind {
                let (var, par) = if left {
                    (hvars[CLH_P_LV], hparams[IML])
                } else {
                    (hvars[CLH_P_RV], hparams[IMR])
                };
                b.blocks[c].kind = Kind::ClosedLoopCoronary {
                    left,
                    heart_var: var,
                    im_param: par,
                };
            }
        }
    }

    // Initial condition.
    let n = var_names.len();
    let mut y0 = vec![0.0; n];
    let mut yd0 = vec![0.0; n];
    let mut warnings = vec![];
    if let Some(ic) = root.get("initial_condition") {
        let ic = as_obj(ic, "initial_condition")?;
        let p_all = ic
            .get("pressure_all")
            .map(|v| num(v, "pressure_all", "initial_condition"))
            .transpose()?;
        let q_all = ic
            .get("flow_all")
            .map(|v| num(v, "flow_all", "initial_condition"))
            .transpose()?;
        for (i, name) in var_names.iter().enumerate() {
            y0[i] = match ic.get(name) {
                Some(v) => num(v, name, "initial_condition")?,
                None if p_all.is_some()
                    && (name.starts_with("pressure:") || name.starts_with("P_c:")) =>
                {
                    p_all.unwrap_or(0.0)
                }
                None if q_all.is_some() && name.starts_with("flow:") => q_all.unwrap_or(0.0),
                None => 0.0,
            };
        }
        for k in ic.keys() {
            if k != "pressure_all"
                && k != "flow_all"
                && !k.starts_with('_')
                && !var_names.contains(k)
            {
                // svZeroD ignores these silently (one of its own test cases has such names).
                warnings.push(format!(
                    "initial_condition: `{k}` is not an unknown of this model; ignored"
                ));
            }
        }
    }
    if let Some(ic) = root.get("initial_condition_d") {
        let ic = as_obj(ic, "initial_condition_d")?;
        for (i, name) in var_names.iter().enumerate() {
            if let Some(v) = ic.get(name) {
                yd0[i] = num(v, name, "initial_condition_d")?;
            }
        }
        for k in ic.keys() {
            if !k.starts_with('_') && !var_names.contains(k) {
                warnings.push(format!(
                    "initial_condition_d: `{k}` is not an unknown of this model; ignored"
                ));
            }
        }
    }

    // Cycle-to-cycle error with Windkessel BCs: the number of cycles from the largest time
    // constant (Pfaller et al. 2021, eq. 21).
    if sp.use_cycle_to_cycle_error {
        if let Some(tau) = b.windkessel_tau {
            let c = (-tau / period * sp.cycle_to_cycle_error.ln()).ceil();
            if c.is_finite() && c >= 1.0 {
                sp.cycles = c as usize;
            }
        }
    }

    let ports = b
        .ports
        .iter()
        .map(|(name, kind)| {
            let blk = b.by_name[name];
            let node = b.blocks[blk]
                .inlets
                .first()
                .or(b.blocks[blk].outlets.first())
                .copied()
                .unwrap_or(0);
            Port {
                name: name.clone(),
                kind: *kind,
                block: blk,
                flow_var: nodes[node].flow,
                pres_var: nodes[node].pres,
            }
        })
        .collect();

    Ok(Model {
        sim: sp,
        period,
        blocks: b.blocks,
        params: b.params,
        nodes,
        var_names,
        y0,
        yd0,
        has_windkessel: b.windkessel_tau.is_some(),
        ports,
        warnings,
        pvals: vec![],
        steady: false,
    })
}

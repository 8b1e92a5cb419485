//! The block catalogue: each block's terminals, parameters (CGS, with units), states and
//! constitutive equations.
//!
//! Every block is written in semi-explicit form: a differential equation `ẋ = f(x, z, t)` per
//! state it owns (capacitor pressure, inductor flow, chamber volume) and one algebraic equation
//! `g(x, z, t) = 0` per algebraic unknown it owns (its through-flow). Node pressures are the
//! network's algebraic unknowns, closed by Kirchhoff's flow law at each node (network.rs).
//! Flow `Q` is positive from a block's `inlet` to its `outlet`.
//!
//! | kind | terminals | equations |
//! |---|---|---|
//! | `resistor` | inlet, outlet | `P_in − P_out = R Q` |
//! | `capacitor` | inlet, outlet (`ground` allowed) | `C du/dt = Q`, `u = P_in − P_out` |
//! | `inductor` | inlet, outlet | `L dQ/dt = P_in − P_out` |
//! | `valve` (ideal diode) | inlet, outlet | open: `P_in − P_out = R_open Q`; closed: `Q = 0` (or `P_in − P_out = R_closed Q` with a leak); open ⇔ `Q ≥ 0`, closed ⇔ `P_in ≤ P_out` |
//! | `valve_tanh` | inlet, outlet | `P_in − P_out = R(ΔP) Q`, `R = R_min + (R_max − R_min)·½(1 − tanh(k ΔP))` |
//! | `pressure` | node | `P_node = p(t)` (constant or periodic table, mmHg in the CSV) |
//! | `flow` | inlet, outlet | `Q = q(t)` (constant or periodic table, ml/s in the CSV) |
//! | `rc` | inlet | `P_in = P_c`, `C dP_c/dt = Q − (P_c − P_d)/R` |
//! | `rcr` | inlet | `P_in = P_c + R_p Q`, `C dP_c/dt = Q − (P_c − P_d)/R_d` |
//! | `windkessel4` | inlet | `P_in − P_c = L dQ_L/dt = R_p (Q − Q_L)`, `C dP_c/dt = Q − (P_c − P_d)/R_d` |
//! | `elastance_chamber` | node | `dV/dt = Q`, `P_node = E(t)(V − V_0)` |
//!
//! The four-element Windkessel is the parallel form of Stergiopulos et al., Am J Physiol 276
//! (1999) H81: the inertance `L` in parallel with the characteristic resistance `R_p`, in series
//! with the RC. The ideal valve is a complementarity condition; network.rs resolves its state
//! by switching inside each implicit solve. The tanh valve is a smooth regularisation in the
//! spirit of svZeroD's `ValveTanh` (steepness `k`, 1/pressure); at `ΔP = 0` its resistance is
//! the mean of `R_min` and `R_max`.
//!
//! An ideal valve (`r_closed = 0`) in series with an inductor is an index-2 constraint when
//! closed: the pressures between them are then fixed only by the implicit step (their node
//! pressure is the multiplier that stops the inductor's flow), not by the algebraic equations
//! alone, so `initialize` and the ODE view report the network singular. Give such a valve a
//! leak (`r_closed`, e.g. 1e9 dyn·s/cm⁵: 1e-4 ml/s at 100 mmHg) or use `valve_tanh`.
//!
//! The elastance chamber uses a cosine activation (as in many lumped heart models, e.g.
//! Mynard et al. 2012, Int J Numer Meth Biomed Eng 28:626): with `τ = (t − t_onset) mod T`,
//! `e = ½(1 − cos(πτ/t_contract))` while contracting, `e = ½(1 + cos(π(τ − t_contract)/t_relax))`
//! while relaxing, 0 otherwise; `E = E_min + (E_max − E_min)e`.

use crate::table::PeriodicTable;
use std::f64::consts::PI;

/// What a parameter's value must satisfy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    Positive,
    NonNegative,
    Any,
}

impl Rule {
    pub fn check(self, v: f64) -> Result<(), &'static str> {
        if !v.is_finite() {
            return Err("must be a finite number");
        }
        match self {
            Rule::Positive if v <= 0.0 => Err("must be positive"),
            Rule::NonNegative if v < 0.0 => Err("must be zero or positive"),
            _ => Ok(()),
        }
    }
}

/// One parameter of a block kind.
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    pub key: &'static str,
    pub unit: &'static str,
    pub rule: Rule,
    /// Default when the key is absent; `None` = required.
    pub default: Option<f64>,
    /// Pressures may also be given as `<key>_mmHg` in a model file.
    pub pressure: bool,
    pub doc: &'static str,
}

const fn p(key: &'static str, unit: &'static str, rule: Rule, default: Option<f64>, doc: &'static str) -> ParamSpec {
    ParamSpec { key, unit, rule, default, pressure: false, doc }
}
const fn pr(key: &'static str, default: Option<f64>, doc: &'static str) -> ParamSpec {
    ParamSpec { key, unit: "dyn/cm2", rule: Rule::Any, default, pressure: true, doc }
}

pub const U_R: &str = "dyn.s/cm5";
pub const U_C: &str = "cm5/dyn";
pub const U_L: &str = "g/cm4";
pub const U_E: &str = "dyn/cm5";

/// The block kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Resistor,
    Capacitor,
    Inductor,
    Valve,
    ValveTanh,
    Pressure,
    Flow,
    Rc,
    Rcr,
    Windkessel4,
    Elastance,
}

pub struct KindSpec {
    pub name: &'static str,
    pub terminals: &'static [&'static str],
    pub params: &'static [ParamSpec],
    pub states: &'static [(&'static str, VarKind)],
    /// Number of algebraic unknowns (= algebraic equations) the block owns: its through-flow.
    pub n_alg: usize,
    /// Keys besides name, kind, terminals and parameters.
    pub extra_keys: &'static [&'static str],
}

/// What a variable measures (sets its Newton tolerance and its unit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarKind {
    Pressure,
    Flow,
    Volume,
}

impl VarKind {
    /// Absolute Newton tolerance: 1e-5 dyn/cm² ≈ 1e-8 mmHg, 1e-8 ml/s, 1e-8 ml.
    pub fn atol(self) -> f64 {
        match self {
            VarKind::Pressure => 1e-5,
            VarKind::Flow => 1e-8,
            VarKind::Volume => 1e-8,
        }
    }
    pub fn unit(self) -> &'static str {
        match self {
            VarKind::Pressure => "dyn/cm2",
            VarKind::Flow => "ml/s",
            VarKind::Volume => "ml",
        }
    }
}

pub const ALL_KINDS: [Kind; 11] = [
    Kind::Resistor,
    Kind::Capacitor,
    Kind::Inductor,
    Kind::Valve,
    Kind::ValveTanh,
    Kind::Pressure,
    Kind::Flow,
    Kind::Rc,
    Kind::Rcr,
    Kind::Windkessel4,
    Kind::Elastance,
];

const TWO: &[&str] = &["inlet", "outlet"];
const IN: &[&str] = &["inlet"];
const NODE: &[&str] = &["node"];

impl Kind {
    pub fn from_name(s: &str) -> Option<Kind> {
        ALL_KINDS.iter().copied().find(|k| k.spec().name == s)
    }

    pub fn valid_names() -> String {
        ALL_KINDS.iter().map(|k| k.spec().name).collect::<Vec<_>>().join(", ")
    }

    pub fn spec(self) -> &'static KindSpec {
        match self {
            Kind::Resistor => {
                const S: KindSpec = KindSpec {
                    name: "resistor",
                    terminals: TWO,
                    params: &[p("r", U_R, Rule::Positive, None, "resistance")],
                    states: &[],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
            Kind::Capacitor => {
                const S: KindSpec = KindSpec {
                    name: "capacitor",
                    terminals: TWO,
                    params: &[p("c", U_C, Rule::Positive, None, "compliance"), pr("p0", Some(0.0), "initial pressure difference")],
                    states: &[("p", VarKind::Pressure)],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
            Kind::Inductor => {
                const S: KindSpec = KindSpec {
                    name: "inductor",
                    terminals: TWO,
                    params: &[p("l", U_L, Rule::Positive, None, "inertance"), p("q0", "ml/s", Rule::Any, Some(0.0), "initial flow")],
                    states: &[("q", VarKind::Flow)],
                    n_alg: 0,
                    extra_keys: &[],
                };
                &S
            }
            Kind::Valve => {
                const S: KindSpec = KindSpec {
                    name: "valve",
                    terminals: TWO,
                    params: &[
                        p("r_open", U_R, Rule::NonNegative, None, "resistance when open"),
                        p("r_closed", U_R, Rule::NonNegative, Some(0.0), "leak resistance when closed (0: no backflow at all)"),
                    ],
                    states: &[],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
            Kind::ValveTanh => {
                const S: KindSpec = KindSpec {
                    name: "valve_tanh",
                    terminals: TWO,
                    params: &[
                        p("r_min", U_R, Rule::Positive, None, "resistance when fully open"),
                        p("r_max", U_R, Rule::Positive, None, "resistance when fully closed"),
                        p("steepness", "cm2/dyn", Rule::Positive, None, "k in tanh(k·ΔP)"),
                    ],
                    states: &[],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
            Kind::Pressure => {
                const S: KindSpec = KindSpec {
                    name: "pressure",
                    terminals: NODE,
                    params: &[pr("p", None, "prescribed pressure (or give `table`)")],
                    states: &[],
                    n_alg: 1,
                    extra_keys: &["table", "interpolation", "table_shift"],
                };
                &S
            }
            Kind::Flow => {
                const S: KindSpec = KindSpec {
                    name: "flow",
                    terminals: TWO,
                    params: &[p("q", "ml/s", Rule::Any, None, "prescribed flow (or give `table`)")],
                    states: &[],
                    n_alg: 1,
                    extra_keys: &["table", "interpolation", "table_shift"],
                };
                &S
            }
            Kind::Rc => {
                const S: KindSpec = KindSpec {
                    name: "rc",
                    terminals: IN,
                    params: &[
                        p("r", U_R, Rule::Positive, None, "peripheral resistance"),
                        p("c", U_C, Rule::Positive, None, "compliance"),
                        pr("p_distal", Some(0.0), "distal (venous) pressure"),
                        pr("p0", Some(0.0), "initial capacitor pressure"),
                    ],
                    states: &[("p_c", VarKind::Pressure)],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
            Kind::Rcr => {
                const S: KindSpec = KindSpec {
                    name: "rcr",
                    terminals: IN,
                    params: &[
                        p("r_p", U_R, Rule::Positive, None, "proximal (characteristic) resistance"),
                        p("c", U_C, Rule::Positive, None, "compliance"),
                        p("r_d", U_R, Rule::Positive, None, "distal resistance"),
                        pr("p_distal", Some(0.0), "distal (venous) pressure"),
                        pr("p0", Some(0.0), "initial capacitor pressure"),
                    ],
                    states: &[("p_c", VarKind::Pressure)],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
            Kind::Windkessel4 => {
                const S: KindSpec = KindSpec {
                    name: "windkessel4",
                    terminals: IN,
                    params: &[
                        p("r_p", U_R, Rule::Positive, None, "characteristic resistance (parallel to L)"),
                        p("l", U_L, Rule::Positive, None, "inertance (parallel to r_p)"),
                        p("c", U_C, Rule::Positive, None, "compliance"),
                        p("r_d", U_R, Rule::Positive, None, "distal resistance"),
                        pr("p_distal", Some(0.0), "distal (venous) pressure"),
                        pr("p0", Some(0.0), "initial capacitor pressure"),
                    ],
                    states: &[("p_c", VarKind::Pressure), ("q_l", VarKind::Flow)],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
            Kind::Elastance => {
                const S: KindSpec = KindSpec {
                    name: "elastance_chamber",
                    terminals: NODE,
                    params: &[
                        p("e_max", U_E, Rule::Positive, None, "end-systolic elastance"),
                        p("e_min", U_E, Rule::Positive, None, "diastolic elastance"),
                        p("v0", "ml", Rule::Any, Some(0.0), "unstressed volume"),
                        p("v_init", "ml", Rule::NonNegative, None, "initial volume"),
                        p("period", "s", Rule::Positive, None, "cardiac cycle"),
                        p("t_onset", "s", Rule::NonNegative, Some(0.0), "start of contraction within the cycle"),
                        p("t_contract", "s", Rule::Positive, None, "duration of the elastance rise"),
                        p("t_relax", "s", Rule::Positive, None, "duration of the elastance fall"),
                    ],
                    states: &[("v", VarKind::Volume)],
                    n_alg: 1,
                    extra_keys: &[],
                };
                &S
            }
        }
    }
}

/// A prescribed value: constant or a periodic table (CGS).
#[derive(Debug, Clone)]
pub enum Source {
    Constant,
    Table(PeriodicTable),
}

/// Normalised cosine activation of the elastance chamber, in [0, 1].
pub fn activation(t: f64, period: f64, t_onset: f64, t_contract: f64, t_relax: f64) -> f64 {
    let tau = (t - t_onset).rem_euclid(period);
    if tau < t_contract {
        0.5 * (1.0 - (PI * tau / t_contract).cos())
    } else if tau < t_contract + t_relax {
        0.5 * (1.0 + (PI * (tau - t_contract) / t_relax).cos())
    } else {
        0.0
    }
}

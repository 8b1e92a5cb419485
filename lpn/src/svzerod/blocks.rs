//! svZeroD blocks: their parameters and their residual equations `E·ẏ + F·y + c(y, ẏ, t) = 0`.
//!
//! Every block owns a contiguous range of equations and addresses its unknowns through
//! `vars`: for each inlet node `(P, Q)`, then for each outlet node `(P, Q)`, then its internal
//! unknowns. For the usual one-inlet, one-outlet block that is `[P_in, Q_in, P_out, Q_out, …]`.
//! The equations, their scaling and their linearisation follow svZeroDSolver's
//! `src/model/*.cpp` (commit c7b0ca09) term by term, so that Newton stops at the same iterate;
//! where upstream leaves a term out of the Jacobian (the closed-loop coronary's dependence on
//! the ventricular pressure) we leave it out too. The equations themselves are listed per
//! block in the docs of [`Kind`].

use super::activation::{fourier_raw, wrapping_cosine, Activation};

/// What kind of block, with the data that is not a parameter.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    /// `P_in − P_out − (R + S|Q_in|)Q_in − L·Q̇_out = 0`,
    /// `Q_in − Q_out − C·Ṗ_in + C(R + 2S|Q_in|)·Q̇_in = 0`. Params R, C, L, S.
    BloodVessel,
    /// `P_in − P_out − (R + S|Q_out|)Q_out − L·Q̇_out = 0`, `Q_in − Q_out − C·Ṗ_in = 0`.
    BloodVesselCrl,
    /// `Cp·Ṗ_in + (P_in − P_out)/Rpd − Q_in = 0`, `Q_in − Q_out = 0`. Params Rpd, Cp.
    BloodVesselRc,
    /// Spherical active chamber (listed under `vessels`); internal radius r, velo v, stress S,
    /// tau τ, volume V. With 𝐂 = (1 + r/r0)²: `ρ·d0·v̇ + (d0/r0)(1 + r/r0)S − P_out·𝐂 = 0`,
    /// `−S + τ + 4(1 − 𝐂⁻³)(W1 + 𝐂·W2) + η·𝐂̇(1 + 2𝐂⁻⁶) = 0`, `4π·r0²·𝐂·v − V̇ = 0`,
    /// `τ̇ + |a|τ − σmax·a₊ = 0` (a(t) the tanh-smoothed activation rate), `ṙ = v`,
    /// `Q_in − Q_out = V̇`, `P_in = P_out`.
    ChamberSphere,
    /// All pressures equal, `ΣQ_in = ΣQ_out`.
    NormalJunction,
    /// One inlet; per outlet i `P_in − P_i − (R_i + S_i|Q_i|)Q_i − L_i·Q̇_i = 0`; `Q_in = ΣQ_i`.
    /// Params: all R, then all L, then all S (one per outlet).
    BloodVesselJunction { outlets: usize },
    /// `P_in,i − P_c = R_i·Q_in,i`, `P_c − P_out,j = R_j·Q_out,j`, mass balance; internal P_c.
    ResistiveJunction,
    /// `Q = Q̂(t)`.
    Flow,
    /// `P = P̂(t)`.
    Pressure,
    /// `P − Pd − R·Q = 0`. Params R, Pd.
    Resistance,
    /// `P_in − P_c − Rp·Q_in = 0`, `Rd·Q_in − P_c + Pd − Rd·C·Ṗ_c = 0`. Params Rp, C, Rd, Pd.
    Rcr,
    /// Open-loop coronary (Kim et al. 2010). Params Ra1, Ra2, Rv1, Ca, Cc, Pim, P_v.
    Coronary,
    /// Coronary with `Ram(t) = [(√Ra2_max − √Ra2_min)e(t) + √Ra2_min]²`.
    /// Params Ra1, Ra2_min, Ra2_max, Rv1, Ca, Cc, Pim, P_v, T_vc, T_vr.
    CoronaryVarRes,
    /// `C·Ṗ_c + Q_out − Q_in = 0`, `P_in − P_c − Rp·Q_in = 0`, `P_c − P_out − Rd·Q_out = 0`.
    ClosedLoopRcr,
    /// Closed-loop coronary; `P_im = im·P_ventricle` from the heart block.
    /// Params Ra, Ram, Rv, Ca, Cim. `heart_var` and `im_param` are resolved when the model is
    /// finalised.
    ClosedLoopCoronary {
        left: bool,
        heart_var: usize,
        im_param: usize,
    },
    /// `P_in − P_out − Q_in[Rmin + (Rmax − Rmin)·½(1 + tanh(k(P_out − P_in)))] = 0`,
    /// `Q_in = Q_out`, `s = ½(1 + tanh(k(P_out − P_in)))`. Params Rmax, Rmin, Steepness.
    ValveTanh,
    /// `P_in − P_out − R·Q_in = 0` with `R = Rmin` if `P_out < P_in` else `Rmax`; `Q_in = Q_out`.
    PiecewiseValve,
    /// `P_in = E(t)(Vc − Vrest(t))`, `P_in − P_out = L·Q̇_out`, `Q_in − Q_out = V̇c`.
    /// Params Emax, Emin, Vrd, Vrs, Impedance.
    ChamberElastanceInductor,
    /// `P_in = A·Emax(Vc − Vaso) + (1 − A)·Kxp(e^{Kxv(Vc − Vaso)} − 1)`, inductor, volume.
    /// Params Emax, Impedance, Kxp, Kxv, Vaso.
    ChamberElastanceInductorExponential,
    /// `P_in = (Epass + Emax·A(t))(Vc − Vrest)`, `P_in = P_out`, volume. Params Emax, Epass, Vrest.
    LinearElastanceChamber,
    /// ClosedLoopHeartAndPulmonary (Sankaran et al. 2012; Menon et al. 2023): 12 internal
    /// unknowns, 14 equations.
    ClosedLoopHeart,
}

/// A parameter of a block type: its name and default (`None`: required).
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    pub name: &'static str,
    pub default: Option<f64>,
}

macro_rules! specs {
    ($($e:expr),* $(,)?) => {{
        const S: &[ParamSpec] = &[$($e),*];
        S
    }};
}

const fn req(name: &'static str) -> ParamSpec {
    ParamSpec {
        name,
        default: None,
    }
}
const fn opt(name: &'static str, d: f64) -> ParamSpec {
    ParamSpec {
        name,
        default: Some(d),
    }
}

pub const CLH_PARAMS: &[ParamSpec] = &[
    req("Tsa"),
    req("tpwave"),
    req("Erv_s"),
    req("Elv_s"),
    req("iml"),
    req("imr"),
    req("Lra_v"),
    req("Rra_v"),
    req("Lrv_a"),
    req("Rrv_a"),
    req("Lla_v"),
    req("Rla_v"),
    req("Llv_a"),
    req("Rlv_ao"),
    req("Vrv_u"),
    req("Vlv_u"),
    req("Rpd"),
    req("Cp"),
    req("Cpa"),
    req("Kxp_ra"),
    req("Kxv_ra"),
    req("Kxp_la"),
    req("Kxv_la"),
    req("Emax_ra"),
    req("Emax_la"),
    req("Vaso_ra"),
    req("Vaso_la"),
];
// Indices into CLH_PARAMS.
const TSA: usize = 0;
const TPWAVE: usize = 1;
const ERV_S: usize = 2;
const ELV_S: usize = 3;
pub const IML: usize = 4;
pub const IMR: usize = 5;
const LRA_V: usize = 6;
const RRA_V: usize = 7;
const LRV_A: usize = 8;
const RRV_A: usize = 9;
const LLA_V: usize = 10;
const RLA_V: usize = 11;
const LLV_A: usize = 12;
const RLV_AO: usize = 13;
const VRV_U: usize = 14;
const VLV_U: usize = 15;
const RPD: usize = 16;
const CP: usize = 17;
const CPA: usize = 18;
const KXP_RA: usize = 19;
const KXV_RA: usize = 20;
const KXP_LA: usize = 21;
const KXV_LA: usize = 22;
const EMAX_RA: usize = 23;
const EMAX_LA: usize = 24;
const VASO_RA: usize = 25;
const VASO_LA: usize = 26;
/// Local variable indices of the heart's ventricular pressures.
pub const CLH_P_LV: usize = 13;
pub const CLH_P_RV: usize = 6;

impl Kind {
    /// Parameters in svZeroD's order (list-valued junction parameters are handled apart).
    pub fn params(&self) -> &'static [ParamSpec] {
        match self {
            Kind::BloodVessel | Kind::BloodVesselCrl => {
                specs![
                    req("R_poiseuille"),
                    opt("C", 0.0),
                    opt("L", 0.0),
                    opt("stenosis_coefficient", 0.0)
                ]
            }
            Kind::BloodVesselRc => specs![req("Rpd"), req("Cp")],
            Kind::ChamberSphere => specs![
                req("rho"),
                req("thick0"),
                req("radius0"),
                req("W1"),
                req("W2"),
                req("eta"),
                req("sigma_max"),
                req("alpha_max"),
                req("alpha_min"),
                req("tsys"),
                req("tdias"),
                req("steepness"),
            ],
            Kind::NormalJunction | Kind::BloodVesselJunction { .. } | Kind::ResistiveJunction => {
                specs![]
            }
            Kind::Flow => specs![req("Q")],
            Kind::Pressure => specs![req("P")],
            Kind::Resistance => specs![req("R"), req("Pd")],
            Kind::Rcr => specs![req("Rp"), req("C"), req("Rd"), opt("Pd", 0.0)],
            Kind::Coronary => specs![
                req("Ra1"),
                req("Ra2"),
                req("Rv1"),
                req("Ca"),
                req("Cc"),
                req("Pim"),
                req("P_v")
            ],
            Kind::CoronaryVarRes => specs![
                req("Ra1"),
                req("Ra2_min"),
                req("Ra2_max"),
                req("Rv1"),
                req("Ca"),
                req("Cc"),
                req("Pim"),
                req("P_v"),
                req("T_vc"),
                req("T_vr"),
            ],
            Kind::ClosedLoopRcr => specs![req("Rp"), req("C"), req("Rd")],
            Kind::ClosedLoopCoronary { .. } => {
                specs![req("Ra"), req("Ram"), req("Rv"), req("Ca"), req("Cim")]
            }
            Kind::ValveTanh => specs![req("Rmax"), req("Rmin"), req("Steepness")],
            Kind::PiecewiseValve => specs![req("Rmax"), req("Rmin")],
            Kind::ChamberElastanceInductor => specs![
                req("Emax"),
                req("Emin"),
                req("Vrd"),
                req("Vrs"),
                req("Impedance")
            ],
            Kind::ChamberElastanceInductorExponential => {
                specs![
                    req("Emax"),
                    req("Impedance"),
                    req("Kxp"),
                    req("Kxv"),
                    req("Vaso")
                ]
            }
            Kind::LinearElastanceChamber => specs![req("Emax"), req("Epass"), req("Vrest")],
            Kind::ClosedLoopHeart => CLH_PARAMS,
        }
    }

    /// Names of the internal unknowns (`<name>:<block>` in the output).
    pub fn internal(&self) -> &'static [&'static str] {
        match self {
            Kind::ChamberSphere => &["radius", "velo", "stress", "tau", "volume"],
            Kind::ResistiveJunction => &["pressure_c"],
            Kind::Rcr => &["pressure_c"],
            Kind::Coronary | Kind::CoronaryVarRes | Kind::ClosedLoopCoronary { .. } => {
                &["volume_im"]
            }
            Kind::ClosedLoopRcr => &["P_c"],
            Kind::ValveTanh => &["valve_status"],
            Kind::ChamberElastanceInductor
            | Kind::ChamberElastanceInductorExponential
            | Kind::LinearElastanceChamber => &["Vc"],
            Kind::ClosedLoopHeart => &[
                "V_RA", "Q_RA", "P_RV", "V_RV", "Q_RV", "P_pul", "P_LA", "V_LA", "Q_LA", "P_LV",
                "V_LV", "Q_LV",
            ],
            _ => &[],
        }
    }

    /// Number of equations, given the block's node counts.
    pub fn n_equations(&self, n_in: usize, n_out: usize) -> usize {
        match self {
            Kind::BloodVessel
            | Kind::BloodVesselCrl
            | Kind::BloodVesselRc
            | Kind::PiecewiseValve => 2,
            Kind::ChamberSphere => 7,
            Kind::NormalJunction => n_in + n_out,
            Kind::BloodVesselJunction { outlets } => outlets + 1,
            Kind::ResistiveJunction => n_in + n_out + 1,
            Kind::Flow | Kind::Pressure | Kind::Resistance => 1,
            Kind::Rcr | Kind::Coronary | Kind::CoronaryVarRes => 2,
            Kind::ClosedLoopRcr | Kind::ClosedLoopCoronary { .. } | Kind::ValveTanh => 3,
            Kind::ChamberElastanceInductor
            | Kind::ChamberElastanceInductorExponential
            | Kind::LinearElastanceChamber => 3,
            Kind::ClosedLoopHeart => 14,
        }
    }

    /// Allowed (inlet, outlet) node counts: `None` means "any number ≥ 1".
    pub fn nodes(&self) -> NodeRule {
        match self {
            Kind::NormalJunction | Kind::ResistiveJunction => NodeRule::Many,
            Kind::BloodVesselJunction { .. } => NodeRule::OneToMany,
            Kind::Flow
            | Kind::Pressure
            | Kind::Resistance
            | Kind::Rcr
            | Kind::Coronary
            | Kind::CoronaryVarRes => NodeRule::Single,
            _ => NodeRule::OneOne,
        }
    }

    /// Blocks that get rows in svZeroD's vessel output layout.
    pub fn in_vessel_output(&self) -> bool {
        matches!(
            self,
            Kind::BloodVessel
                | Kind::BloodVesselCrl
                | Kind::ChamberSphere
                | Kind::LinearElastanceChamber
                | Kind::PiecewiseValve
        )
    }

    /// Windkessel BCs whose capacitance (parameter 1) the steady initial condition zeroes.
    pub fn zeroes_capacitance_when_steady(&self) -> bool {
        matches!(self, Kind::Rcr | Kind::ClosedLoopRcr)
    }
}

/// How many nodes a block connects to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeRule {
    /// Exactly one inlet and one outlet.
    OneOne,
    /// One node on either side (a boundary condition).
    Single,
    /// One inlet, at least one outlet.
    OneToMany,
    /// At least one inlet and at least one outlet.
    Many,
}

/// A block of the assembled model.
#[derive(Debug, Clone)]
pub struct Block {
    pub name: String,
    pub kind: Kind,
    /// Global parameter indices, in [`Kind::params`] order (junction lists flattened).
    pub params: Vec<usize>,
    pub inlets: Vec<usize>,
    pub outlets: Vec<usize>,
    /// Global unknown indices: (P, Q) per inlet node, per outlet node, then internals.
    pub vars: Vec<usize>,
    /// First global equation.
    pub eq0: usize,
    pub activation: Option<Activation>,
    /// Time-dependent coefficients, refreshed by [`Block::update_time`].
    pub cache: [f64; 3],
    /// Initial-state-dependent constants (coronary P_im(0) − P_cim(0) offsets).
    pub init: [f64; 2],
    /// Closed-loop-heart valve states (open = 1), set while assembling.
    pub valves: [f64; 4],
    /// Which vessel caps this block has (inlet, outlet), for the cycle-to-cycle check.
    pub cap: Cap,
}

/// svZeroD's `VesselType` of a vessel (note: upstream overwrites `both` with `outlet`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cap {
    None,
    Inlet,
    Outlet,
}

/// The linear-system assembler: accumulates the residual `r = E·ẏ + F·y + c` and the Newton
/// matrix `J = (F + ∂c/∂y)·c_y + (E + ∂c/∂ẏ)·c_ẏ` (row-major, `n × n`).
pub struct Asm<'a> {
    pub y: &'a [f64],
    pub yd: &'a [f64],
    pub r: &'a mut [f64],
    pub jac: &'a mut [f64],
    pub n: usize,
    pub cy: f64,
    pub cyd: f64,
}

impl Asm<'_> {
    /// `F[eq][var] = coef`.
    #[inline]
    pub fn f(&mut self, eq: usize, var: usize, coef: f64) {
        self.r[eq] += coef * self.y[var];
        self.jac[eq * self.n + var] += coef * self.cy;
    }
    /// `E[eq][var] = coef`.
    #[inline]
    pub fn e(&mut self, eq: usize, var: usize, coef: f64) {
        self.r[eq] += coef * self.yd[var];
        self.jac[eq * self.n + var] += coef * self.cyd;
    }
    /// `c[eq] += val`.
    #[inline]
    pub fn c(&mut self, eq: usize, val: f64) {
        self.r[eq] += val;
    }
    /// `∂c/∂y[eq][var] = val`.
    #[inline]
    pub fn dy(&mut self, eq: usize, var: usize, val: f64) {
        self.jac[eq * self.n + var] += val * self.cy;
    }
    /// `∂c/∂ẏ[eq][var] = val`.
    #[inline]
    pub fn dyd(&mut self, eq: usize, var: usize, val: f64) {
        self.jac[eq * self.n + var] += val * self.cyd;
    }
}

/// The resistance factor `e(t)` of the variable-resistance coronary, at time `t`.
fn coronary_e(t: f64, t_vc: f64, t_vr: f64) -> f64 {
    use std::f64::consts::PI;
    if t <= t_vc {
        0.5 * (1.0 - (PI * t / t_vc).cos())
    } else if t <= t_vc + t_vr {
        0.5 * (1.0 + (PI * (t - t_vc) / t_vr).cos())
    } else {
        0.0
    }
}

impl Block {
    #[inline]
    fn p(&self, pv: &[f64], i: usize) -> f64 {
        pv[self.params[i]]
    }

    /// Evaluate the time-dependent coefficients at model time `t` (svZeroD `update_time`).
    pub fn update_time(&mut self, t: f64, period: f64, pv: &[f64]) {
        match self.kind {
            Kind::ChamberElastanceInductor => {
                let a = self.activation.as_ref().map_or(0.0, |a| a.eval(t, period));
                let (emax, emin, vrd, vrs) =
                    (self.p(pv, 0), self.p(pv, 1), self.p(pv, 2), self.p(pv, 3));
                self.cache[0] = (emax - emin) * a + emin;
                self.cache[1] = (1.0 - a) * (vrd - vrs) + vrs;
            }
            Kind::ChamberElastanceInductorExponential => {
                self.cache[0] = self.activation.as_ref().map_or(0.0, |a| a.eval(t, period));
            }
            Kind::LinearElastanceChamber => {
                let a = self.activation.as_ref().map_or(0.0, |a| a.eval(t, period));
                self.cache[0] = self.p(pv, 1) + self.p(pv, 0) * a;
            }
            Kind::ChamberSphere => {
                let (amax, amin, tsys, tdias, steep) = (
                    self.p(pv, 7),
                    self.p(pv, 8),
                    self.p(pv, 9),
                    self.p(pv, 10),
                    self.p(pv, 11),
                );
                let tc = t % period;
                let sp = 0.5 * (1.0 + ((tc - tsys) / steep).tanh());
                let sm = 0.5 * (1.0 - ((tc - tdias) / steep).tanh());
                let f = sp * sm;
                let a = amax * f + amin * (1.0 - f);
                self.cache[0] = a.abs();
                self.cache[1] = a.max(0.0);
            }
            Kind::CoronaryVarRes => {
                let (rmin, rmax, tvc, tvr) =
                    (self.p(pv, 1), self.p(pv, 2), self.p(pv, 8), self.p(pv, 9));
                let e = coronary_e(t % period, tvc, tvr);
                let r = rmin.sqrt() + (rmax.sqrt() - rmin.sqrt()) * e;
                self.cache[0] = r * r;
            }
            Kind::ClosedLoopHeart => {
                let aa = wrapping_cosine(t, period, self.p(pv, TSA), self.p(pv, TPWAVE));
                let e = fourier_raw(t % period, period);
                self.cache[0] = aa;
                self.cache[1] = e * self.p(pv, ELV_S);
                self.cache[2] = e * self.p(pv, ERV_S);
            }
            _ => {}
        }
    }

    /// Set the constants that depend on the initial state (svZeroD
    /// `setup_initial_state_dependent_params`): the coronary's `P_im(0)` and `P_cim(0)`.
    pub fn setup_initial_state(&mut self, y: &[f64], yd: &[f64], pv: &[f64]) {
        let (ram, pim_idx, ca_idx) = match self.kind {
            Kind::Coronary => (self.p(pv, 1), 5, 3),
            Kind::CoronaryVarRes => (self.p(pv, 1), 6, 4),
            _ => return,
        };
        let v = &self.vars;
        let (p_in, q_in, dp_in, dq_in) = (y[v[0]], y[v[1]], yd[v[0]], yd[v[1]]);
        let ra = self.p(pv, 0);
        let ca = self.p(pv, ca_idx);
        let p_ca = p_in - ra * q_in;
        let p_ca_dot = dp_in - ra * dq_in;
        let q_am = q_in - ca * p_ca_dot;
        self.init[0] = self.p(pv, pim_idx); // P_im(0)
        self.init[1] = p_ca - ram * q_am; // P_cim(0)
    }

    /// Add this block's residual and Newton-matrix contributions at `(y, ẏ)` (svZeroD
    /// `update_constant` + `update_time` + `update_solution` in one pass).
    pub fn assemble(&mut self, pv: &[f64], steady: bool, a: &mut Asm) {
        let v = &self.vars;
        let e = self.eq0;
        let y = a.y;
        match self.kind {
            Kind::BloodVessel => {
                let (r, c, l, s) = (self.p(pv, 0), self.p(pv, 1), self.p(pv, 2), self.p(pv, 3));
                a.e(e, v[3], -l);
                a.e(e + 1, v[0], -c);
                a.e(e + 1, v[1], c * r);
                a.f(e, v[0], 1.0);
                a.f(e, v[1], -r);
                a.f(e, v[2], -1.0);
                a.f(e + 1, v[1], 1.0);
                a.f(e + 1, v[3], -1.0);
                if s != 0.0 {
                    let q = y[v[1]];
                    let dq = a.yd[v[1]];
                    let sr = s * q.abs();
                    let sgn = sign(q);
                    a.c(e, -sr * q);
                    a.c(e + 1, sr * 2.0 * c * dq);
                    a.dy(e, v[1], s * sgn * -2.0 * q);
                    a.dy(e + 1, v[1], s * sgn * 2.0 * c * dq);
                    a.dyd(e + 1, v[1], sr * 2.0 * c);
                }
            }
            Kind::BloodVesselCrl => {
                let (r, c, l, s) = (self.p(pv, 0), self.p(pv, 1), self.p(pv, 2), self.p(pv, 3));
                a.e(e, v[3], -l);
                a.e(e + 1, v[0], -c);
                a.f(e, v[0], 1.0);
                a.f(e, v[3], -r);
                a.f(e, v[2], -1.0);
                a.f(e + 1, v[1], 1.0);
                a.f(e + 1, v[3], -1.0);
                if s != 0.0 {
                    let q = y[v[3]];
                    a.c(e, -s * q.abs() * q);
                    a.dy(e, v[3], -2.0 * s * q.abs());
                }
            }
            Kind::BloodVesselRc => {
                let (rpd, cp) = (self.p(pv, 0), self.p(pv, 1));
                a.e(e, v[0], cp);
                a.f(e, v[0], 1.0 / rpd);
                a.f(e, v[2], -1.0 / rpd);
                a.f(e, v[1], -1.0);
                a.f(e + 1, v[1], 1.0);
                a.f(e + 1, v[3], -1.0);
            }
            Kind::ChamberSphere => {
                let (rho, d0, r0, w1, w2, eta, smax) = (
                    self.p(pv, 0),
                    self.p(pv, 1),
                    self.p(pv, 2),
                    self.p(pv, 3),
                    self.p(pv, 4),
                    self.p(pv, 5),
                    self.p(pv, 6),
                );
                let (act, act_plus) = (self.cache[0], self.cache[1]);
                // Constant part.
                a.e(e, v[5], rho * d0);
                a.f(e + 1, v[6], -1.0);
                a.f(e + 1, v[7], 1.0);
                a.e(e + 2, v[8], -1.0);
                a.e(e + 3, v[7], 1.0);
                a.e(e + 4, v[4], 1.0);
                a.f(e + 4, v[5], -1.0);
                a.f(e + 5, v[1], 1.0);
                a.f(e + 5, v[3], -1.0);
                a.e(e + 5, v[8], -1.0);
                a.f(e + 6, v[0], 1.0);
                a.f(e + 6, v[2], -1.0);
                a.f(e + 3, v[7], act);
                // Solution-dependent part.
                let velo = y[v[5]];
                let drdt = a.yd[v[4]];
                let pout = y[v[2]];
                let rad = y[v[4]];
                let stress = y[v[6]];
                let rr = rad + r0;
                let r02 = r0 * r0;
                a.c(e, rr * (-pout * rr + stress * d0) / r02);
                a.dy(e, v[2], -rr * rr / r02);
                a.dy(e, v[4], (-2.0 * pout * rr + stress * d0) / r02);
                a.dy(e, v[6], d0 * rr / r02);
                // Spherical stress: −S + τ + 4(1 − 𝐂⁻³)(W1 + 𝐂·W2) + η·𝐂̇·(1 + 2𝐂⁻⁶) = 0,
                // 𝐂 = (rr/r0)², 𝐂̇ = 2·rr·ṙ/r0².
                let r0_6 = r0.powi(6);
                let rr11 = rr.powi(11);
                let rr12 = rr * rr11;
                a.c(
                    e + 1,
                    4.0 * rr.powi(5) * (rr.powi(6) - r0_6) * (w1 * r02 + w2 * rr * rr)
                        / (r02 * rr11),
                );
                a.dy(
                    e + 1,
                    v[4],
                    24.0 * w1 * r0_6 / rr.powi(7)
                        + 8.0 * w2 * rad / r02
                        + 16.0 * w2 * r0.powi(4) / rr.powi(5)
                        + 8.0 * w2 / r0,
                );
                let r0_10 = r0.powi(10);
                a.c(
                    e + 1,
                    eta * (2.0 * rr * drdt / r02) * (1.0 + 2.0 * r0_10 * r02 / rr12),
                );
                a.dy(e + 1, v[4], eta * drdt * (2.0 / r02 - 44.0 * r0_10 / rr12));
                a.dyd(e + 1, v[4], eta * (2.0 * rr / r02 + 4.0 * r0_10 / rr11));
                let pi = std::f64::consts::PI;
                a.c(e + 2, 4.0 * pi * velo * rr * rr);
                a.dy(e + 2, v[4], 8.0 * pi * velo * rr);
                a.dy(e + 2, v[5], 4.0 * pi * rr * rr);
                a.c(e + 3, -act_plus * smax);
            }
            Kind::NormalJunction => {
                let n_in = self.inlets.len();
                let n_all = n_in + self.outlets.len();
                for k in 1..n_all {
                    a.f(e + k - 1, v[0], 1.0);
                    a.f(e + k - 1, v[2 * k], -1.0);
                }
                let m = e + n_all - 1;
                for k in 0..n_all {
                    a.f(m, v[2 * k + 1], if k < n_in { 1.0 } else { -1.0 });
                }
            }
            Kind::BloodVesselJunction { outlets } => {
                a.f(e, v[1], 1.0);
                for i in 0..outlets {
                    let (pi, qi) = (v[2 + 2 * i], v[3 + 2 * i]);
                    let r = pv[self.params[i]];
                    let l = pv[self.params[outlets + i]];
                    let s = pv[self.params[2 * outlets + i]];
                    a.f(e, qi, -1.0);
                    a.f(e + 1 + i, v[0], 1.0);
                    a.f(e + 1 + i, pi, -1.0);
                    a.f(e + 1 + i, qi, -r);
                    a.e(e + 1 + i, qi, -l);
                    if s != 0.0 {
                        let q = y[qi];
                        a.c(e + 1 + i, -s * q.abs() * q);
                        a.dy(e + 1 + i, qi, -2.0 * s * q.abs());
                    }
                }
            }
            Kind::ResistiveJunction => {
                let n_in = self.inlets.len();
                let n_all = n_in + self.outlets.len();
                let pc = v[2 * n_all];
                for k in 0..n_all {
                    let r = pv[self.params[k]];
                    if k < n_in {
                        a.f(e + k, v[2 * k], 1.0);
                        a.f(e + k, pc, -1.0);
                    } else {
                        a.f(e + k, pc, 1.0);
                        a.f(e + k, v[2 * k], -1.0);
                    }
                    a.f(e + k, v[2 * k + 1], -r);
                    a.f(e + n_all, v[2 * k + 1], if k < n_in { 1.0 } else { -1.0 });
                }
            }
            Kind::Flow => {
                a.f(e, v[1], 1.0);
                a.c(e, -self.p(pv, 0));
            }
            Kind::Pressure => {
                a.f(e, v[0], 1.0);
                a.c(e, -self.p(pv, 0));
            }
            Kind::Resistance => {
                a.f(e, v[0], 1.0);
                a.f(e, v[1], -self.p(pv, 0));
                a.c(e, -self.p(pv, 1));
            }
            Kind::Rcr => {
                let (rp, c, rd, pd) = (self.p(pv, 0), self.p(pv, 1), self.p(pv, 2), self.p(pv, 3));
                a.f(e, v[0], 1.0);
                a.f(e, v[2], -1.0);
                a.f(e + 1, v[2], -1.0);
                a.e(e + 1, v[2], -rd * c);
                a.f(e, v[1], -rp);
                a.f(e + 1, v[1], rd);
                a.c(e + 1, pd);
            }
            Kind::Coronary | Kind::CoronaryVarRes => {
                let var = matches!(self.kind, Kind::CoronaryVarRes);
                let o = if var { 1 } else { 0 };
                let ra = self.p(pv, 0);
                let ram = if var { self.cache[0] } else { self.p(pv, 1) };
                let ram_steady = self.p(pv, 1);
                let (rv, ca, cim, pim, p_v) = (
                    self.p(pv, 2 + o),
                    self.p(pv, 3 + o),
                    self.p(pv, 4 + o),
                    self.p(pv, 5 + o),
                    self.p(pv, 6 + o),
                );
                if steady {
                    a.f(e, v[2], 1.0);
                    a.f(e + 1, v[0], -1.0);
                    a.f(e + 1, v[1], ra + ram_steady + rv);
                    a.c(e + 1, p_v);
                } else {
                    let (pim0, pcim0) = (self.init[0], self.init[1]);
                    a.f(e, v[1], cim * rv);
                    a.f(e, v[2], -1.0);
                    a.f(e + 1, v[0], cim * rv);
                    a.f(e + 1, v[1], -cim * rv * ra);
                    a.f(e + 1, v[2], -(rv + ram));
                    a.e(e, v[0], -ca * cim * rv);
                    a.e(e, v[1], ra * ca * cim * rv);
                    a.e(e, v[2], -cim * rv);
                    a.e(e + 1, v[2], -cim * rv * ram);
                    a.c(e, cim * (-pim + p_v + pim0 - pcim0));
                    a.c(
                        e + 1,
                        ram * cim * p_v - cim * (rv + ram) * (pim + pcim0 - pim0),
                    );
                }
            }
            Kind::ClosedLoopRcr => {
                let (rp, c, rd) = (self.p(pv, 0), self.p(pv, 1), self.p(pv, 2));
                a.f(e, v[1], -1.0);
                a.f(e, v[3], 1.0);
                a.e(e, v[4], c);
                a.f(e + 1, v[0], 1.0);
                a.f(e + 1, v[4], -1.0);
                a.f(e + 1, v[1], -rp);
                a.f(e + 2, v[4], 1.0);
                a.f(e + 2, v[2], -1.0);
                a.f(e + 2, v[3], -rd);
            }
            Kind::ClosedLoopCoronary {
                heart_var,
                im_param,
                ..
            } => {
                let (ra, ram, rv, ca, cim) = (
                    self.p(pv, 0),
                    self.p(pv, 1),
                    self.p(pv, 2),
                    self.p(pv, 3),
                    self.p(pv, 4),
                );
                a.e(e, v[0], -ram * ca);
                a.e(e, v[1], ram * ra * ca);
                a.e(e + 1, v[0], -ca);
                a.e(e + 1, v[1], ca * ra);
                a.e(e + 1, v[4], -1.0);
                a.f(e, v[0], -1.0);
                a.f(e, v[1], ra + ram);
                a.f(e, v[2], 1.0);
                a.f(e, v[3], rv);
                a.f(e + 1, v[1], 1.0);
                a.f(e + 1, v[3], -1.0);
                a.f(e + 2, v[2], cim);
                a.f(e + 2, v[3], cim * rv);
                a.f(e + 2, v[4], -1.0);
                // Upstream leaves ∂c/∂P_ventricle out of the Jacobian; so do we.
                a.c(e + 2, -cim * pv[im_param] * y[heart_var]);
            }
            Kind::ValveTanh => {
                let (rmax, rmin, k) = (self.p(pv, 0), self.p(pv, 1), self.p(pv, 2));
                a.f(e, v[0], 1.0);
                a.f(e, v[2], -1.0);
                a.f(e, v[1], -0.5 * (rmax + rmin));
                a.f(e + 1, v[1], 1.0);
                a.f(e + 1, v[3], -1.0);
                let (p_in, p_out, q) = (y[v[0]], y[v[2]], y[v[1]]);
                let th = (k * (p_out - p_in)).tanh();
                let dth = k * (1.0 - th * th);
                a.c(e, -0.5 * q * (rmax - rmin) * th);
                a.dy(e, v[0], 0.5 * q * (rmax - rmin) * dth);
                a.dy(e, v[1], -0.5 * (rmax - rmin) * th);
                a.dy(e, v[2], -0.5 * q * (rmax - rmin) * dth);
                a.f(e + 2, v[4], 1.0);
                a.c(e + 2, -0.5 * (1.0 + th));
                a.dy(e + 2, v[0], 0.5 * dth);
                a.dy(e + 2, v[2], -0.5 * dth);
            }
            Kind::PiecewiseValve => {
                let (rmax, rmin) = (self.p(pv, 0), self.p(pv, 1));
                a.f(e, v[0], 1.0);
                a.f(e, v[2], -1.0);
                a.f(e + 1, v[1], 1.0);
                a.f(e + 1, v[3], -1.0);
                let r = if y[v[2]] < y[v[0]] { rmin } else { rmax };
                a.f(e, v[1], -r);
            }
            Kind::ChamberElastanceInductor => {
                let l = self.p(pv, 4);
                let (elas, vrest) = (self.cache[0], self.cache[1]);
                a.f(e, v[0], 1.0);
                a.f(e, v[4], -elas);
                a.c(e, elas * vrest);
                a.f(e + 1, v[0], 1.0);
                a.f(e + 1, v[2], -1.0);
                a.e(e + 1, v[3], -l);
                a.f(e + 2, v[1], 1.0);
                a.f(e + 2, v[3], -1.0);
                a.e(e + 2, v[4], -1.0);
            }
            Kind::ChamberElastanceInductorExponential => {
                let (emax, l, kxp, kxv, vaso) = (
                    self.p(pv, 0),
                    self.p(pv, 1),
                    self.p(pv, 2),
                    self.p(pv, 3),
                    self.p(pv, 4),
                );
                let act = self.cache[0];
                a.f(e, v[0], 1.0);
                a.f(e, v[4], -act * emax);
                let ex = (kxv * (y[v[4]] - vaso)).exp();
                let psi = kxp * (ex - 1.0);
                a.c(e, act * emax * vaso + psi * (act - 1.0));
                a.dy(e, v[4], kxp * kxv * ex * (act - 1.0));
                a.f(e + 1, v[0], 1.0);
                a.f(e + 1, v[2], -1.0);
                a.e(e + 1, v[3], -l);
                a.f(e + 2, v[1], 1.0);
                a.f(e + 2, v[3], -1.0);
                a.e(e + 2, v[4], -1.0);
            }
            Kind::LinearElastanceChamber => {
                let elas = self.cache[0];
                a.f(e, v[0], 1.0);
                a.f(e, v[4], -elas);
                a.c(e, elas * self.p(pv, 2));
                a.f(e + 1, v[0], 1.0);
                a.f(e + 1, v[2], -1.0);
                a.f(e + 2, v[1], 1.0);
                a.f(e + 2, v[3], -1.0);
                a.e(e + 2, v[4], -1.0);
            }
            Kind::ClosedLoopHeart => self.assemble_heart(pv, a),
        }
    }

    fn assemble_heart(&mut self, pv: &[f64], a: &mut Asm) {
        let v = &self.vars;
        let e = self.eq0;
        let y = a.y;
        let p = |i: usize| pv[self.params[i]];
        let (aa, elv, erv) = (self.cache[0], self.cache[1], self.cache[2]);
        // Valve states from the current iterate: closed when the pressure does not drive
        // forward flow and the flow is not forward.
        let open = |up: usize, down: usize, q: usize| -> f64 {
            if y[v[up]] <= y[v[down]] && y[v[q]] <= 0.0 {
                0.0
            } else {
                1.0
            }
        };
        let s5 = open(0, 6, 5);
        let s8 = open(6, 9, 8);
        let s12 = open(10, 13, 12);
        let s15 = open(13, 2, 15);
        self.valves = [s5, s8, s12, s15];
        let v = &self.vars;
        // Eq 0: right atrium pressure.
        a.f(e, v[0], 1.0);
        a.f(e, v[4], -aa * p(EMAX_RA));
        let ex_ra = ((y[v[4]] - p(VASO_RA)) * p(KXV_RA)).exp();
        let psi_ra = p(KXP_RA) * (ex_ra - 1.0);
        a.c(e, aa * p(EMAX_RA) * p(VASO_RA) + psi_ra * (aa - 1.0));
        a.dy(e, v[4], p(KXP_RA) * ex_ra * p(KXV_RA) * (aa - 1.0));
        // Eq 1: aortic pressure.
        a.e(e + 1, v[2], p(CPA));
        a.f(e + 1, v[3], 1.0);
        a.f(e + 1, v[15], -s15);
        // Eq 2: right atrium volume.
        a.e(e + 2, v[4], 1.0);
        a.f(e + 2, v[5], s5);
        a.f(e + 2, v[1], -1.0);
        // Eq 3: right atrium outflow.
        a.e(e + 3, v[5], p(LRA_V));
        a.f(e + 3, v[0], -1.0);
        a.f(e + 3, v[6], 1.0);
        a.f(e + 3, v[5], p(RRA_V) * s5);
        // Eq 4: right ventricle pressure.
        a.f(e + 4, v[6], 1.0);
        a.f(e + 4, v[7], -erv);
        a.c(e + 4, erv * p(VRV_U));
        // Eq 5: right ventricle volume.
        a.e(e + 5, v[7], 1.0);
        a.f(e + 5, v[5], -s5);
        a.f(e + 5, v[8], s8);
        // Eq 6: right ventricle outflow.
        a.e(e + 6, v[8], p(LRV_A));
        a.f(e + 6, v[6], -1.0);
        a.f(e + 6, v[9], 1.0);
        a.f(e + 6, v[8], p(RRV_A) * s8);
        // Eq 7: pulmonary pressure.
        a.e(e + 7, v[9], p(CP));
        a.f(e + 7, v[9], 1.0 / p(RPD));
        a.f(e + 7, v[10], -1.0 / p(RPD));
        a.f(e + 7, v[8], -s8);
        // Eq 8: left atrium pressure.
        a.f(e + 8, v[10], 1.0);
        a.f(e + 8, v[11], -aa * p(EMAX_LA));
        let ex_la = ((y[v[11]] - p(VASO_LA)) * p(KXV_LA)).exp();
        let psi_la = p(KXP_LA) * (ex_la - 1.0);
        a.c(e + 8, aa * p(EMAX_LA) * p(VASO_LA) + psi_la * (aa - 1.0));
        a.dy(e + 8, v[11], p(KXP_LA) * ex_la * p(KXV_LA) * (aa - 1.0));
        // Eq 9: left atrium volume.
        a.e(e + 9, v[11], 1.0);
        a.f(e + 9, v[8], -s8);
        a.f(e + 9, v[12], s12);
        // Eq 10: left atrium outflow.
        a.e(e + 10, v[12], p(LLA_V));
        a.f(e + 10, v[10], -1.0);
        a.f(e + 10, v[13], 1.0);
        a.f(e + 10, v[12], p(RLA_V) * s12);
        // Eq 11: left ventricle pressure.
        a.f(e + 11, v[13], 1.0);
        a.f(e + 11, v[14], -elv);
        a.c(e + 11, elv * p(VLV_U));
        // Eq 12: left ventricle volume.
        a.e(e + 12, v[14], 1.0);
        a.f(e + 12, v[12], -s12);
        a.f(e + 12, v[15], s15);
        // Eq 13: left ventricle outflow.
        a.e(e + 13, v[15], p(LLV_A));
        a.f(e + 13, v[2], 1.0);
        a.f(e + 13, v[13], -1.0);
        a.f(e + 13, v[15], p(RLV_AO) * s15);
    }

    /// After a Newton solve and before the update (svZeroD `post_solve`): closed heart valves
    /// carry no flow.
    pub fn post_solve(&self, y: &mut [f64]) {
        if let Kind::ClosedLoopHeart = self.kind {
            for (k, &q) in [5usize, 8, 12, 15].iter().enumerate() {
                if self.valves[k] < 0.5 {
                    y[self.vars[q]] = 0.0;
                }
            }
        }
    }
}

#[inline]
fn sign(x: f64) -> f64 {
    (0.0 < x) as i32 as f64 - (x < 0.0) as i32 as f64
}

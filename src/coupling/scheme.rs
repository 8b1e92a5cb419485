//! Coupling schemes between the 3D side and a circulation.
//!
//! Both schemes take the circulation as `&mut dyn Circulation` — in process, FMU, remote or
//! recorded, the scheme cannot tell — and the 3D side as a [`Domain`]: something that, given
//! the pressures on its ports, advances one step and returns the port flows over that step.
//!
//! **Explicit** (the paper's, Kaiser et al. §2; docs/method.md, "Coupling"): step n+1 of the 3D
//! side sees the pressures the circulation returned at the end of step n, and the circulation
//! is then advanced with the flows of step n+1:
//!
//! ```text
//!   p_0 = circ.initialize(t_0)
//!   for n = 0, 1, ...:   q_{n+1} = domain.step(t_n, dt, p_n);   p_{n+1} = circ.advance(t_n, dt, q_{n+1})
//! ```
//!
//! One exchange per step; the lag makes it only conditionally stable. For the tube stand-in
//! (inertance L, resistance R) against an RCR outlet the proximal resistance R_p is treated
//! explicitly and the amplification factor of the flow is ≈ (1 − Δt R_p/L)/(1 + Δt R/L):
//! unstable beyond Δt ≈ 2L/(R_p − R) (exact 2×2 analysis in the tests).
//!
//! **Implicit** (partitioned fixed point within each step): save both sides, then iterate
//! `q = domain.step(t_n, dt, p^k)`, `p̃ = circ.advance(t_n, dt, q)`, residual r = p̃ − p^k;
//! stop when ‖r‖∞ ≤ tol_abs + tol_rel ‖p̃‖∞, otherwise roll both sides back and relax
//! p^{k+1} = p^k + ω_k r^k, with fixed ω or Aitken's dynamic ω (Küttler & Wall, Comput. Mech.
//! 43:61–72, 2008, eq. 44): ω_k = −ω_{k−1} r^{k−1}·(r^k − r^{k−1}) / ‖r^k − r^{k−1}‖².

use crate::error::{Error, Result};
use lpn::{Circulation, PortInfo};

/// The 3D side as the coupling sees it.
pub trait Domain {
    /// A copy of the 3D state, for rollback in the implicit scheme.
    type State;
    /// The domain's boundaries, matched to the circulation's ports by name.
    fn ports(&self) -> &[PortInfo];
    /// Advance one step from `t_ns` by `dt_ns` with the given boundary pressures (dyn/cm², in
    /// the order of [`Domain::ports`]); return the port flows over the step (ml/s).
    fn step(&mut self, t_ns: i64, dt_ns: i64, pressures: &[f64]) -> Result<Vec<f64>>;
    fn save(&self) -> Self::State;
    fn restore(&mut self, state: &Self::State);
}

/// Which scheme, with its parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scheme {
    Explicit,
    Implicit(Implicit),
}

impl Scheme {
    /// "explicit" or "implicit" (run summaries, recording metadata).
    pub fn name(&self) -> &'static str {
        match self {
            Scheme::Explicit => "explicit",
            Scheme::Implicit(_) => "implicit",
        }
    }
}

/// Parameters of the implicit scheme.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Implicit {
    /// Absolute pressure tolerance, dyn/cm².
    pub tol_abs: f64,
    /// Relative tolerance on ‖p‖∞.
    pub tol_rel: f64,
    /// Iterations per step before giving up.
    pub max_iterations: usize,
    pub relaxation: Relaxation,
}

impl Default for Implicit {
    fn default() -> Self {
        // 1e-3 dyn/cm² ≈ 1e-6 mmHg absolute, 1e-10 relative: far below any reported quantity.
        Implicit { tol_abs: 1e-3, tol_rel: 1e-10, max_iterations: 50, relaxation: Relaxation::Aitken { initial: 0.5, max: 1.0 } }
    }
}

/// Relaxation of the implicit fixed point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Relaxation {
    /// p ← p + ω r with a constant ω in (0, 1].
    Fixed(f64),
    /// Aitken's Δ² dynamic relaxation, starting at `initial`, |ω| capped at `max`.
    Aitken { initial: f64, max: f64 },
}

/// Time grid: `steps` steps of `dt_ns` from `t0_ns`; t_n = t0 + n·dt computed from integers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    pub t0_ns: i64,
    pub dt_ns: i64,
    pub steps: u64,
}

/// What the observer sees after each step, in the circulation's port order.
#[derive(Debug, Clone, PartialEq)]
pub struct StepResult<'a> {
    pub step: u64,
    /// Time at the end of the step.
    pub t_ns: i64,
    pub flows: &'a [f64],
    pub pressures: &'a [f64],
    pub iterations: usize,
}

/// Summary of a coupled run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    pub steps: u64,
    pub total_iterations: u64,
    pub max_iterations: usize,
    /// Pressures at the end, circulation's port order.
    pub pressures: Vec<f64>,
}

/// `perm[i]` = index in the domain's ports of the circulation's port i.
fn port_map(circ: &[PortInfo], dom: &[PortInfo]) -> Result<Vec<usize>> {
    let names = |p: &[PortInfo]| p.iter().map(|q| q.name.as_str()).collect::<Vec<_>>().join(", ");
    if circ.len() != dom.len() {
        return Err(Error::Coupling(format!(
            "the circulation has ports [{}] but the 3D side has boundaries [{}]",
            names(circ),
            names(dom)
        )));
    }
    circ.iter()
        .map(|c| {
            let j = dom.iter().position(|d| d.name == c.name).ok_or_else(|| {
                Error::Coupling(format!("the circulation's port `{}` has no 3D boundary; the 3D side has [{}]", c.name, names(dom)))
            })?;
            if dom[j].kind != c.kind {
                return Err(Error::Coupling(format!("port `{}` is {:?} in the circulation but {:?} on the 3D side", c.name, c.kind, dom[j].kind)));
            }
            Ok(j)
        })
        .collect()
}

fn check_finite(what: &str, step: u64, ports: &[PortInfo], v: &[f64]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::Coupling(format!(
            "{what} at port `{}` is {} at step {step}: the coupled run diverged (try a smaller dt or the implicit scheme)",
            ports[i].name, v[i]
        ))),
    }
}

/// The implicit scheme's fixed point within one step, shared by [`run`] and the 3D loop
/// (`scene::fsi`): after each try with pressures `guess` gave the circulation's answer
/// `p_new`, [`FixedPoint::converged`] says whether to accept it or relaxes `guess` for the next
/// try (the caller rolls both sides back in between).
#[derive(Debug, Clone)]
pub struct FixedPoint {
    opts: Implicit,
    omega: f64,
    aitken_prev: Option<(Vec<f64>, f64)>,
    /// Tries so far in this step.
    pub iterations: usize,
}

impl FixedPoint {
    pub fn new(opts: Implicit) -> FixedPoint {
        let omega = match opts.relaxation {
            Relaxation::Fixed(w) => w,
            Relaxation::Aitken { initial, .. } => initial,
        };
        FixedPoint { opts, omega, aitken_prev: None, iterations: 0 }
    }

    /// True when `p_new` (the circulation's pressures after a try with `guess`) is within the
    /// tolerance of `guess`: accept it. Otherwise `guess` becomes guess + ω r for the next try;
    /// an error after `max_iterations` tries (`step`, `t_ns` name where).
    pub fn converged(&mut self, guess: &mut [f64], p_new: &[f64], step: u64, t_ns: i64) -> Result<bool> {
        self.iterations += 1;
        let r: Vec<f64> = p_new.iter().zip(guess.iter()).map(|(a, b)| a - b).collect();
        let r_inf = r.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let p_inf = p_new.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let tol = self.opts.tol_abs + self.opts.tol_rel * p_inf;
        if r_inf <= tol {
            return Ok(true);
        }
        if self.iterations >= self.opts.max_iterations {
            return Err(Error::Coupling(format!(
                "implicit coupling did not converge at step {step} (t = {t_ns} ns): residual {r_inf:.3e} dyn/cm² after {} iterations (tolerance {tol:.3e}); raise max_iterations or lower dt",
                self.iterations
            )));
        }
        if let Relaxation::Aitken { max, .. } = self.opts.relaxation {
            if let Some((r_prev, w_prev)) = &self.aitken_prev {
                let dr: Vec<f64> = r.iter().zip(r_prev).map(|(a, b)| a - b).collect();
                let den: f64 = dr.iter().map(|x| x * x).sum();
                if den > 0.0 {
                    let num: f64 = r_prev.iter().zip(&dr).map(|(a, b)| a * b).sum();
                    self.omega = (-w_prev * num / den).clamp(-max, max);
                }
            }
            self.aitken_prev = Some((r.clone(), self.omega));
        }
        for (g, ri) in guess.iter_mut().zip(&r) {
            *g += self.omega * ri;
        }
        Ok(false)
    }
}

/// Refuse `scheme` when it needs what `circ` cannot do: implicit coupling restores the
/// circulation's state before every further try within a step, so a circulation that cannot
/// roll back would silently carry each rejected try into the next.
pub fn check_scheme(circ: &dyn Circulation, scheme: Scheme) -> Result<()> {
    match (scheme, circ.can_roll_back()) {
        (Scheme::Implicit(_), Err(e)) => Err(Error::Coupling(format!(
            "implicit coupling rolls the circulation back before every further try within a step, but {}; use explicit coupling (`circulation.coupling = \"explicit\"`) or a circulation that can save and restore its state",
            no_rollback_text(&e)
        ))),
        _ => Ok(()),
    }
}

/// The reason of a [`Circulation::can_roll_back`] refusal without the error-kind prefix.
pub fn no_rollback_text(e: &lpn::LpnError) -> String {
    match e {
        lpn::LpnError::Protocol(p) => p.to_string(),
        other => other.to_string(),
    }
}

/// Run `schedule` with `scheme`, calling `observe` after every step.
pub fn run<D: Domain>(
    circ: &mut dyn Circulation,
    domain: &mut D,
    scheme: Scheme,
    schedule: Schedule,
    mut observe: impl FnMut(&StepResult) -> Result<()>,
) -> Result<RunSummary> {
    if schedule.dt_ns <= 0 {
        return Err(Error::Coupling(format!("dt must be positive, got {} ns", schedule.dt_ns)));
    }
    check_scheme(circ, scheme)?;
    let cports = circ.ports().to_vec();
    let perm = port_map(&cports, domain.ports())?;
    let n = cports.len();
    let to_dom = |c: &[f64], d: &mut [f64]| {
        for i in 0..n {
            d[perm[i]] = c[i];
        }
    };
    let to_circ = |d: &[f64], c: &mut [f64]| {
        for i in 0..n {
            c[i] = d[perm[i]];
        }
    };
    let mut p = circ.initialize(schedule.t0_ns)?;
    check_finite("initial pressure", 0, &cports, &p)?;
    let mut p_dom = vec![0.0; n];
    let mut q_circ = vec![0.0; n];
    let mut total = 0u64;
    let mut worst = 0usize;
    for k in 1..=schedule.steps {
        let t = schedule.t0_ns + (k as i64 - 1) * schedule.dt_ns;
        let iterations = match scheme {
            Scheme::Explicit => {
                to_dom(&p, &mut p_dom);
                let q = domain.step(t, schedule.dt_ns, &p_dom)?;
                to_circ(&q, &mut q_circ);
                check_finite("flow", k, &cports, &q_circ)?;
                p = circ.advance(t, schedule.dt_ns, &q_circ)?;
                1
            }
            Scheme::Implicit(opts) => {
                let snap_c = circ.save();
                let snap_d = domain.save();
                let mut guess = p.clone();
                let mut fp = FixedPoint::new(opts);
                loop {
                    to_dom(&guess, &mut p_dom);
                    let q = domain.step(t, schedule.dt_ns, &p_dom)?;
                    to_circ(&q, &mut q_circ);
                    check_finite("flow", k, &cports, &q_circ)?;
                    let p_new = circ.advance(t, schedule.dt_ns, &q_circ)?;
                    check_finite("pressure", k, &cports, &p_new)?;
                    if fp.converged(&mut guess, &p_new, k, t)? {
                        p = p_new;
                        break;
                    }
                    circ.restore(&snap_c)?;
                    domain.restore(&snap_d);
                }
                fp.iterations
            }
        };
        check_finite("pressure", k, &cports, &p)?;
        total += iterations as u64;
        worst = worst.max(iterations);
        observe(&StepResult { step: k, t_ns: t + schedule.dt_ns, flows: &q_circ, pressures: &p, iterations })?;
    }
    Ok(RunSummary { steps: schedule.steps, total_iterations: total, max_iterations: worst, pressures: p })
}

/// A stand-in for the 3D side: a rigid tube with a diode-like valve between an inlet and an
/// outlet port, `L dQ/dt + (R + R_valve) Q = P_in − P_out`, advanced by backward Euler.
/// `R_valve` is `r_open` while P_in > P_out or Q > 0, `r_closed` otherwise. Both ports carry the
/// same flow Q (incompressible; positive forward at inlet and outlet).
#[derive(Debug, Clone)]
pub struct TubeStandIn {
    ports: Vec<PortInfo>,
    /// Inertance, g/cm⁴.
    pub inertance: f64,
    /// Resistance of the tube, dyn·s/cm⁵.
    pub resistance: f64,
    pub r_open: f64,
    pub r_closed: f64,
    /// Flow, ml/s.
    pub q: f64,
}

impl TubeStandIn {
    pub fn new(inlet: &str, outlet: &str, inertance: f64, resistance: f64) -> TubeStandIn {
        TubeStandIn {
            ports: vec![
                PortInfo { name: inlet.into(), kind: lpn::PortKind::Inlet },
                PortInfo { name: outlet.into(), kind: lpn::PortKind::Outlet },
            ],
            inertance,
            resistance,
            r_open: 0.0,
            r_closed: 0.0,
            q: 0.0,
        }
    }

    /// With a diode-like valve (`r_open` forward, `r_closed` backward).
    pub fn with_valve(mut self, r_open: f64, r_closed: f64) -> TubeStandIn {
        self.r_open = r_open;
        self.r_closed = r_closed;
        self
    }
}

impl Domain for TubeStandIn {
    type State = f64;
    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }
    fn step(&mut self, _t_ns: i64, dt_ns: i64, p: &[f64]) -> Result<Vec<f64>> {
        let dt = lpn::units::ns_to_s(dt_ns);
        let dp = p[0] - p[1];
        let rv = if dp > 0.0 || self.q > 0.0 { self.r_open } else { self.r_closed };
        let l = self.inertance;
        self.q = (self.q + dt / l * dp) / (1.0 + dt * (self.resistance + rv) / l);
        Ok(vec![self.q, self.q])
    }
    fn save(&self) -> f64 {
        self.q
    }
    fn restore(&mut self, s: &f64) {
        self.q = *s;
    }
}

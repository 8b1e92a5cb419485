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

/// The 3D side as the coupling sees it: given the pressures on its ports it advances one step
/// and gives the port flows over that step, and it can save and restore its state (the
/// implicit scheme's tries, the time-step policy's rollbacks). The 3D assembly
/// (`scene::fsi::Assembly`) is one; the tube stand-in below and the tests' are others.
pub trait Domain {
    /// A copy of the state, for rollback.
    type State;
    /// What one try of a step reports (the 3D side: phase times, solver counts); `()` for
    /// stand-ins.
    type Report;
    /// How a step fails; the coupling's own errors (diverged exchange, unconverged fixed
    /// point, the circulation's errors) convert into it.
    type Fail: From<Error>;
    /// The boundaries, matched to the circulation's ports by name and kind.
    fn ports(&self) -> &[PortInfo];
    /// Advance one step from `t_ns` by `dt_ns` with the given boundary pressures (dyn/cm², in
    /// the order of [`Domain::ports`]); write the port flows over the step (ml/s, same order)
    /// to `flows`.
    fn step(&mut self, t_ns: i64, dt_ns: i64, pressures: &[f64], flows: &mut [f64]) -> std::result::Result<Self::Report, Self::Fail>;
    fn save(&mut self) -> Self::State;
    /// [`Domain::save`] into an earlier copy, reusing its buffers.
    fn save_into(&mut self, state: &mut Self::State) -> std::result::Result<(), Self::Fail> {
        *state = self.save();
        Ok(())
    }
    fn restore(&mut self, state: &Self::State) -> std::result::Result<(), Self::Fail>;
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

/// The state of a coupled run between steps, in the circulation's port order: steps taken, the
/// time reached, the pressures the circulation last returned (those the next step sees) and
/// the flows of the last step.
#[derive(Debug, Clone, PartialEq)]
pub struct Coupled {
    pub step: u64,
    pub t_ns: i64,
    pub pressures: Vec<f64>,
    pub flows: Vec<f64>,
}

/// One accepted step: the report of its last try and how many tries it took.
#[derive(Debug)]
pub struct Stepped<R> {
    pub report: R,
    pub iterations: usize,
}

/// What a run does around the coupling's steps: when to step and by how much, what to record
/// after each, what to do when one fails. The tube runs of [`run`] use a fixed schedule; the 3D
/// run (`scene::fsi`) its time-step policy, rollback snapshots, tables, checkpoints and
/// progress — each an observer of the same loop, [`drive`].
pub trait Control<D: Domain> {
    /// Before the step from `s`: its Δt (ns), or `None` to stop. It may act on both sides
    /// first (a rollback snapshot, a prescribed motion, a re-estimate of Δt).
    fn next(&mut self, d: &mut D, circ: &mut dyn Circulation, s: &Coupled) -> std::result::Result<Option<i64>, D::Fail>;
    /// After every try of a step (the implicit scheme tries until its fixed point converges).
    fn tried(&mut self, _report: &D::Report) {}
    /// After every message to the circulation (advance, save, restore): the exchanges.
    fn exchanged(&mut self) {}
    /// The step was accepted; `s` is the state after it.
    fn accepted(&mut self, d: &mut D, circ: &mut dyn Circulation, s: &Coupled, step: &Stepped<D::Report>) -> std::result::Result<(), D::Fail>;
    /// The step of `dt_ns` from `s` failed with `e`: put both sides and `s` back to a state
    /// the loop continues from (a rollback) and return `Ok`, or return the error to stop.
    fn failed(&mut self, _d: &mut D, _circ: &mut dyn Circulation, _s: &mut Coupled, _dt_ns: i64, e: D::Fail) -> std::result::Result<(), D::Fail> {
        Err(e)
    }
}

/// The scheme of one run between a circulation and a domain: the port map (circulation port i
/// is the domain's boundary `perm[i]`), the buffers in the domain's order, and the domain's
/// snapshot kept from step to step by the implicit scheme.
pub struct Coupler<D: Domain> {
    scheme: Scheme,
    ports: Vec<PortInfo>,
    perm: Vec<usize>,
    p_dom: Vec<f64>,
    q_dom: Vec<f64>,
    snapshot: Option<D::State>,
}

impl<D: Domain> Coupler<D> {
    /// Refuses a scheme the circulation cannot follow ([`check_scheme`]) and ports that do not
    /// match by name and kind.
    pub fn new(circ: &dyn Circulation, domain: &D, scheme: Scheme) -> Result<Coupler<D>> {
        check_scheme(circ, scheme)?;
        let ports = circ.ports().to_vec();
        let perm = port_map(&ports, domain.ports())?;
        let n = ports.len();
        Ok(Coupler { scheme, ports, perm, p_dom: vec![0.0; n], q_dom: vec![0.0; n], snapshot: None })
    }

    /// The circulation's ports, in the order of every pressure and flow vector.
    pub fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    /// `perm()[i]`: the domain's boundary that circulation port i is.
    pub fn perm(&self) -> &[usize] {
        &self.perm
    }

    /// One step of `dt_ns` from `s.t_ns`: the explicit exchange, or the implicit fixed point
    /// with both sides rolled back between tries. `s.pressures` and `s.flows` are updated,
    /// `s.step` and `s.t_ns` are not (the caller advances them when it accepts the step).
    pub fn step<C: Control<D> + ?Sized>(&mut self, circ: &mut dyn Circulation, domain: &mut D, s: &mut Coupled, dt_ns: i64, ctl: &mut C) -> std::result::Result<Stepped<D::Report>, D::Fail> {
        let (k, t) = (s.step + 1, s.t_ns);
        match self.scheme {
            Scheme::Explicit => {
                let report = self.try_step(domain, k, t, dt_ns, &s.pressures, &mut s.flows, ctl)?;
                s.pressures = circ.advance(t, dt_ns, &s.flows).map_err(Error::from)?;
                ctl.exchanged();
                check_finite("pressure", k, &self.ports, &s.pressures)?;
                Ok(Stepped { report, iterations: 1 })
            }
            Scheme::Implicit(opts) => {
                let snap_c = circ.save();
                ctl.exchanged();
                match self.snapshot.as_mut() {
                    Some(st) => domain.save_into(st)?,
                    None => self.snapshot = Some(domain.save()),
                }
                let mut guess = s.pressures.clone();
                let mut fp = FixedPoint::new(opts);
                loop {
                    let report = self.try_step(domain, k, t, dt_ns, &guess, &mut s.flows, ctl)?;
                    let p_new = circ.advance(t, dt_ns, &s.flows).map_err(Error::from)?;
                    ctl.exchanged();
                    check_finite("pressure", k, &self.ports, &p_new)?;
                    if fp.converged(&mut guess, &p_new, k, t)? {
                        s.pressures = p_new;
                        return Ok(Stepped { report, iterations: fp.iterations });
                    }
                    circ.restore(&snap_c).map_err(Error::from)?;
                    ctl.exchanged();
                    if let Some(st) = self.snapshot.as_ref() {
                        domain.restore(st)?;
                    }
                }
            }
        }
    }

    /// The domain's step with `pressures` (circulation order); its flows into `flows`.
    #[allow(clippy::too_many_arguments)]
    fn try_step<C: Control<D> + ?Sized>(&mut self, domain: &mut D, k: u64, t: i64, dt_ns: i64, pressures: &[f64], flows: &mut [f64], ctl: &mut C) -> std::result::Result<D::Report, D::Fail> {
        for (i, &j) in self.perm.iter().enumerate() {
            self.p_dom[j] = pressures[i];
        }
        let report = domain.step(t, dt_ns, &self.p_dom, &mut self.q_dom)?;
        ctl.tried(&report);
        for (i, &j) in self.perm.iter().enumerate() {
            flows[i] = self.q_dom[j];
        }
        check_finite("flow", k, &self.ports, flows)?;
        Ok(report)
    }
}

/// The one coupling loop: from `s` (the circulation initialised or restored, the domain in the
/// matching state), step while `ctl` gives a Δt; after each accepted step `ctl` observes it,
/// after a failed one `ctl` rolls back or stops the run.
pub fn drive<D: Domain, C: Control<D> + ?Sized>(circ: &mut dyn Circulation, domain: &mut D, coupler: &mut Coupler<D>, s: &mut Coupled, ctl: &mut C) -> std::result::Result<(), D::Fail> {
    while let Some(dt_ns) = ctl.next(domain, circ, s)? {
        if dt_ns <= 0 {
            return Err(Error::Coupling(format!("dt must be positive, got {dt_ns} ns")).into());
        }
        match coupler.step(circ, domain, s, dt_ns, ctl) {
            Ok(stepped) => {
                s.step += 1;
                s.t_ns += dt_ns;
                ctl.accepted(domain, circ, s, &stepped)?;
            }
            Err(e) => ctl.failed(domain, circ, s, dt_ns, e)?,
        }
    }
    Ok(())
}

/// Run `schedule` with `scheme`, calling `observe` after every step: [`drive`] with a fixed
/// schedule, from the circulation initialised at `schedule.t0_ns`.
pub fn run<D: Domain<Fail = Error>>(
    circ: &mut dyn Circulation,
    domain: &mut D,
    scheme: Scheme,
    schedule: Schedule,
    observe: impl FnMut(&StepResult) -> Result<()>,
) -> Result<RunSummary> {
    if schedule.dt_ns <= 0 {
        return Err(Error::Coupling(format!("dt must be positive, got {} ns", schedule.dt_ns)));
    }
    let mut coupler = Coupler::new(circ, domain, scheme)?;
    let p = circ.initialize(schedule.t0_ns)?;
    check_finite("initial pressure", 0, coupler.ports(), &p)?;
    let n = p.len();
    let mut s = Coupled { step: 0, t_ns: schedule.t0_ns, pressures: p, flows: vec![0.0; n] };
    struct Fixed<F> {
        schedule: Schedule,
        observe: F,
        total: u64,
        worst: usize,
    }
    impl<D: Domain<Fail = Error>, F: FnMut(&StepResult) -> Result<()>> Control<D> for Fixed<F> {
        fn next(&mut self, _: &mut D, _: &mut dyn Circulation, s: &Coupled) -> Result<Option<i64>> {
            Ok((s.step < self.schedule.steps).then_some(self.schedule.dt_ns))
        }
        fn accepted(&mut self, _: &mut D, _: &mut dyn Circulation, s: &Coupled, st: &Stepped<D::Report>) -> Result<()> {
            self.total += st.iterations as u64;
            self.worst = self.worst.max(st.iterations);
            (self.observe)(&StepResult { step: s.step, t_ns: s.t_ns, flows: &s.flows, pressures: &s.pressures, iterations: st.iterations })
        }
    }
    let mut ctl = Fixed { schedule, observe, total: 0, worst: 0 };
    drive(circ, domain, &mut coupler, &mut s, &mut ctl)?;
    Ok(RunSummary { steps: schedule.steps, total_iterations: ctl.total, max_iterations: ctl.worst, pressures: s.pressures })
}

pub use super::stand_in::TubeStandIn;

//! Replay: drive a circulation with the flows of a recording and compare its pressures with
//! the recorded ones, per port (max |Δp| and RMS Δp over the compared steps, dyn/cm²).
//!
//! The recorded call sequence is reproduced exactly — `initialize`, each `step` with its
//! recorded `t_ns`/`dt_ns`/flows, and `save`/`restore` (an implicit run's iterations) — so a
//! replay against the model that made the recording gives bitwise identical pressures.
//! Flows are matched to the circulation's ports by name. A `restore` with no `save` before it in
//! the recording (a run started from another run's state, `coupling::start`) restores the
//! recorded snapshot itself.

use crate::error::{Error, Result};
use lpn::protocol::{PortValues, Reply, Request};
use lpn::{Circulation, Snapshot};
use std::time::{Duration, Instant};

use super::recorder::Recording;

/// What to replay and how fast.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Compare (and pace, and republish) only steps ending at or after this time; earlier
    /// steps are still driven so the circulation reaches the recorded state.
    pub start_ns: Option<i64>,
    /// Stop after the step ending at or after this time.
    pub stop_ns: Option<i64>,
    /// Pace to this many simulated seconds per wall-clock second (None: as fast as possible).
    pub rate: Option<f64>,
    /// Number of passes over the recording (≥ 1); each pass starts from `initialize`.
    pub passes: u32,
}

/// Pressure difference at one port.
#[derive(Debug, Clone, PartialEq)]
pub struct PortDiff {
    pub port: String,
    /// max |p_replay − p_recorded|, dyn/cm².
    pub max_abs: f64,
    /// Step at which the maximum occurred.
    pub max_at_step: u64,
    /// Time (ns) of the pressures at which the maximum occurred.
    pub max_at_t_ns: i64,
    /// RMS of p_replay − p_recorded, dyn/cm².
    pub rms: f64,
    /// Number of compared values that are bitwise identical.
    pub identical: u64,
    pub compared: u64,
}

/// Result of a replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    pub model: String,
    /// Steps driven in the last pass.
    pub steps: u64,
    pub passes: u32,
    pub ports: Vec<PortDiff>,
    /// Why the replay ended before the recording did (a recorded error), if it did.
    pub ended_early: Option<String>,
}

impl ReplayReport {
    /// Every compared pressure is bitwise identical to the recorded one.
    pub fn identical(&self) -> bool {
        self.ports.iter().all(|p| p.identical == p.compared)
    }

    /// The port with the largest difference, if any value differs.
    pub fn largest(&self) -> Option<&PortDiff> {
        self.ports.iter().filter(|p| p.compared > 0 && p.max_abs > 0.0).max_by(|a, b| a.max_abs.total_cmp(&b.max_abs))
    }
}

/// One compared step: the recorded and the replayed pressures (dyn/cm², in port order).
#[derive(Clone, Copy)]
pub struct DiffRow<'a> {
    pub step: u64,
    /// Start of the step, ns (for `initialize`, its time).
    pub t_start_ns: i64,
    /// Time of the pressures, ns.
    pub t_ns: i64,
    pub recorded: &'a [f64],
    pub replayed: &'a [f64],
    /// The replayed circulation, in the state it returned `replayed` in.
    pub circulation: &'a dyn Circulation,
}

impl std::fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "replayed {} steps against `{}` ({} pass{})", self.steps, self.model, self.passes, if self.passes == 1 { "" } else { "es" })?;
        writeln!(f, "{:<16} {:>14} {:>14} {:>14} {:>10}  bitwise identical", "port", "max |dp| mmHg", "RMS dp mmHg", "max dyn/cm2", "at step")?;
        for p in &self.ports {
            writeln!(
                f,
                "{:<16} {:>14.6e} {:>14.6e} {:>14.6e} {:>10}  {}/{}",
                p.port,
                lpn::units::cgs_to_mmhg(p.max_abs),
                lpn::units::cgs_to_mmhg(p.rms),
                p.max_abs,
                p.max_at_step,
                p.identical,
                p.compared
            )?;
        }
        match self.largest() {
            Some(p) => writeln!(
                f,
                "largest difference: {:.6e} mmHg ({:e} dyn/cm2) at port `{}`, step {}, t = {} s",
                lpn::units::cgs_to_mmhg(p.max_abs),
                p.max_abs,
                p.port,
                p.max_at_step,
                lpn::units::ns_to_s(p.max_at_t_ns)
            )?,
            None if self.ports.iter().any(|p| p.compared > 0) => writeln!(f, "no difference: every replayed pressure equals the recorded one")?,
            None => {}
        }
        if let Some(e) = &self.ended_early {
            writeln!(f, "the recording ends with an error: {e}")?;
        }
        Ok(())
    }
}

struct Acc {
    max: f64,
    at: u64,
    at_t: i64,
    sum2: f64,
    identical: u64,
    n: u64,
}

/// Replay `rec` against `circ`. `tap` sees every replayed request with the replayed reply
/// (used to republish onto the bus).
pub fn replay(rec: &Recording, circ: &mut dyn Circulation, opts: &ReplayOptions, tap: impl FnMut(&Request, &Reply) -> Result<()>) -> Result<ReplayReport> {
    replay_with(rec, circ, opts, tap, |_| Ok(()))
}

/// [`replay`], also handing every compared step to `diff` (`cusp replay --diff`).
pub fn replay_with(
    rec: &Recording,
    circ: &mut dyn Circulation,
    opts: &ReplayOptions,
    mut tap: impl FnMut(&Request, &Reply) -> Result<()>,
    mut diff: impl FnMut(&DiffRow) -> Result<()>,
) -> Result<ReplayReport> {
    let ports = circ.ports().to_vec();
    if rec.requests.is_empty() {
        return Err(Error::Coupling("the recording holds no exchanges".into()));
    }
    let passes = opts.passes.max(1);
    let mut acc: Vec<Acc> = ports.iter().map(|_| Acc { max: 0.0, at: 0, at_t: 0, sum2: 0.0, identical: 0, n: 0 }).collect();
    let mut steps = 0;
    let mut ended_early = None;
    let wall0 = Instant::now();
    let mut sim0: Option<i64> = None;
    let mut sim_offset = 0i64;
    for pass in 0..passes {
        steps = 0;
        let mut saved: Vec<Snapshot> = Vec::new();
        let mut last_t = 0i64;
        for (req, rep) in rec.exchanges() {
            let (p, step, t_start, t_end) = match &req.message {
                Request::Hello { .. } | Request::Shutdown { .. } => continue,
                Request::Initialize { t0_ns } => {
                    if matches!(rep.message, Reply::Error(_)) {
                        continue;
                    }
                    saved.clear();
                    (circ.initialize(*t0_ns)?, 0, *t0_ns, *t0_ns)
                }
                Request::Step { step, t_ns, dt_ns, flows } => {
                    if let Reply::Error(e) = &rep.message {
                        ended_early = Some(format!("step {step}: {}", e.message));
                        break;
                    }
                    // Stop after the step ending at or after `stop_ns`: before this one.
                    if opts.stop_ns.is_some_and(|stop| steps > 0 && last_t >= stop) {
                        break;
                    }
                    let q = flows.to_port_order(&ports, "recorded flows").map_err(|e| Error::Coupling(format!("step {step}: {e}")))?;
                    steps += 1;
                    (circ.advance(*t_ns, *dt_ns, &q)?, *step, *t_ns, t_ns + dt_ns)
                }
                Request::Save {} => {
                    saved.push(circ.save());
                    continue;
                }
                Request::Restore { snapshot } => {
                    if matches!(rep.message, Reply::Error(_)) {
                        continue;
                    }
                    // The replayed circulation's own snapshot of that point where it took one;
                    // else (a run started from another run's state) the recorded one.
                    let own = saved.iter().rev().find(|s| s.step == snapshot.step && s.t_ns == snapshot.t_ns).unwrap_or(snapshot);
                    circ.restore(own).map_err(|e| Error::Coupling(format!("the recording restores step {} (t = {} ns): {e}", snapshot.step, snapshot.t_ns)))?;
                    continue;
                }
            };
            last_t = t_end;
            let in_window = opts.start_ns.is_none_or(|s| t_end >= s);
            if let Reply::Pressures { pressures, .. } = &rep.message {
                if in_window {
                    let want = pressures.to_port_order(&ports, "recorded pressures").map_err(|e| Error::Coupling(format!("step {step}: {e}")))?;
                    for ((a, (got, want)), _) in acc.iter_mut().zip(p.iter().zip(&want)).zip(&ports) {
                        let d = got - want;
                        if a.n == 0 || d.abs() > a.max {
                            a.max = d.abs();
                            a.at = step;
                            a.at_t = t_end;
                        }
                        a.sum2 += d * d;
                        a.n += 1;
                        a.identical += u64::from(got.to_bits() == want.to_bits());
                    }
                    diff(&DiffRow { step, t_start_ns: t_start, t_ns: t_end, recorded: &want, replayed: &p, circulation: &*circ })?;
                }
            }
            if in_window {
                if let Some(rate) = opts.rate {
                    let s0 = *sim0.get_or_insert(t_end);
                    let sim = (t_end - s0 + sim_offset) as f64 * 1e-9;
                    let due = Duration::from_secs_f64((sim / rate).max(0.0));
                    let el = wall0.elapsed();
                    if due > el {
                        std::thread::sleep(due - el);
                    }
                }
                let replayed = Reply::Pressures { step, t_ns: t_end, pressures: PortValues::from_ports(&ports, &p).map_err(Error::from)?, observables: circ.observables().into_iter().filter(|(_, v)| v.is_finite()).collect() };
                tap(&req.message, &replayed)?;
            }
        }
        if pass + 1 < passes {
            sim_offset += last_t - sim0.unwrap_or(0) + 1;
            sim0 = Some(0);
        }
    }
    let ports = ports
        .iter()
        .zip(acc)
        .map(|(p, a)| PortDiff { port: p.name.clone(), max_abs: a.max, max_at_step: a.at, max_at_t_ns: a.at_t, rms: if a.n > 0 { (a.sum2 / a.n as f64).sqrt() } else { 0.0 }, identical: a.identical, compared: a.n })
        .collect();
    Ok(ReplayReport { model: circ.name().to_string(), steps, passes, ports, ended_early })
}

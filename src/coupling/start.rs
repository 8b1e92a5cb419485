//! Starting a circulation from the state an earlier run left it in.
//!
//! A run that starts from the model's initial condition spends its first beats letting the
//! circulation settle (the aortic pressure of the RCR relaxes with R_d·C ≈ 2 s, more than two
//! beats). A run can instead start from the state another run's circulation was in at the end
//! of one of its beats, e.g. a fine rung from the periodic state the coarse rung reached:
//!
//! ```toml
//! [circulation]
//! start = { run = "runs/aorta-lc-rc-coarse", beat = 3 }   # beat defaults to the last complete one
//! ```
//!
//! ## How the state is recovered
//!
//! The earlier run's `exchanges.mcap` holds every request its circulation answered. Replaying
//! it against this scene's circulation model ([`crate::coupling::replay`]) reproduces that
//! circulation's state at every exchange, bitwise, so nothing but the recording is needed, and
//! a recording the model does not reproduce bitwise is refused: it was made with another
//! model or other parameters. The state is taken at the first exchange ending at or after
//! `beat · period` (less than one Δt after it); when the earlier run rolled back across that
//! time, the last crossing, the one on the timeline the run kept. Beats are counted on the
//! earlier run's own clock, from its recording's `initialize`, so a run started from a run
//! that was itself started from another's state counts its beats as that run did.
//!
//! ## How the run uses it
//!
//! [`Shifted`] presents the circulation to the 3D side with its clock moved back by the
//! state's time `t_s`: the 3D side starts at t = 0 while the circulation continues at `t_s`.
//! `initialize(0)` initialises the circulation at `t_s`, restores the state and returns the
//! pressures the earlier run's circulation returned there; every later exchange is the
//! earlier circulation's own continuation (`advance(t)` is `advance(t + t_s)`), and snapshots
//! carry the 3D side's time. With `t_s` a whole number of periods (to within one Δt), tables
//! and activations keep their phase, and a start-up ramp, which acts for `t < duration ≤ t_s`,
//! stays off. The recording of the new run is the circulation's own: its exchanges are at the
//! circulation's time, after an `initialize` and a `restore` of the state, so it replays as
//! any other.

use crate::error::{Error, Result};
use lpn::protocol::{Reply, Request};
use lpn::{Circulation, LpnError, PortInfo, Snapshot};
use std::path::{Path, PathBuf};

use super::recorder::Recording;
use super::replay::{replay_with, ReplayOptions};

/// The state a run starts its circulation from.
#[derive(Debug, Clone, PartialEq)]
pub struct StartState {
    /// The run the state comes from (its output directory).
    pub from: PathBuf,
    /// The beat at whose end the state was taken (1 = the first).
    pub beat: u32,
    /// The circulation's state; its `t_ns` is the circulation's time there.
    pub snapshot: Snapshot,
    /// The ports, in the order of `pressures`.
    pub ports: Vec<PortInfo>,
    /// The pressures the circulation returned at `snapshot.t_ns` (dyn/cm²).
    pub pressures: Vec<f64>,
    /// The period the beats were counted with, ns.
    pub period_ns: i64,
    /// That run's t = 0 on its circulation's clock, ns (not 0 when it was itself started from
    /// another run's state).
    pub origin_ns: i64,
}

impl StartState {
    /// The circulation's time at the run's t = 0, ns.
    pub fn offset_ns(&self) -> i64 {
        self.snapshot.t_ns
    }

    /// In words, for logs and the checkpoint identity: the run, the beat and the time.
    pub fn describe(&self) -> String {
        format!(
            "the state of {} at the end of its beat {} (t = {:.9} s on its circulation's clock, {:.3e} s after the beat's end)",
            self.from.display(),
            self.beat,
            self.snapshot.t_ns as f64 * 1e-9,
            (self.snapshot.t_ns - self.origin_ns - self.beat as i64 * self.period_ns) as f64 * 1e-9
        )
    }
}

/// The time of the recording's first `initialize`: the run's t = 0 on its circulation's clock.
fn origin(rec: &Recording) -> Option<i64> {
    rec.requests.iter().find_map(|q| match &q.message {
        Request::Initialize { t0_ns } => Some(*t0_ns),
        _ => None,
    })
}

/// The end time (ns) of the last step the recording holds an answer for: where the run's
/// timeline ended (a step rolled back later is followed by the steps that replaced it).
fn last_step_end(rec: &Recording) -> Option<i64> {
    rec.exchanges()
        .filter_map(|(q, r)| match (&q.message, &r.message) {
            (Request::Step { t_ns, dt_ns, .. }, Reply::Pressures { .. }) => Some(t_ns + dt_ns),
            _ => None,
        })
        .last()
}

/// The state the circulation of the run in `dir` was in at the end of its beat `beat` (its
/// last complete beat when `None`), beats counted with `period` (s), recovered by replaying
/// `dir/exchanges.mcap` against `circ` (this scene's circulation, loaded in process and not
/// yet initialised). Errors name what is missing and what would be valid.
pub fn from_run(dir: &Path, circ: &mut dyn Circulation, period: f64, beat: Option<u32>) -> Result<StartState> {
    let key = "circulation.start.run";
    let path = dir.join("exchanges.mcap");
    if !dir.is_dir() {
        return Err(Error::Usage(format!("{key} = {}: no such directory; give the output directory of an earlier run (one with exchanges.mcap)", dir.display())));
    }
    if !path.is_file() {
        return Err(Error::Usage(format!("{key} = {}: it holds no exchanges.mcap; give the output directory of a run made with circulation.record = true", dir.display())));
    }
    circ.can_roll_back().map_err(|e| Error::Coupling(format!("{key}: starting from a run's state restores the circulation, but {}", super::scheme::no_rollback_text(&e))))?;
    if !(period.is_finite() && period > 0.0) {
        return Err(Error::Usage(format!("{key}: the period {period} s must be positive")));
    }
    let period_ns = (period * 1e9).round() as i64;
    let rec = super::read_recording(&path)?;
    let origin_ns = origin(&rec).ok_or_else(|| Error::Usage(format!("{key} = {}: its recording holds no initialize", dir.display())))?;
    // The run's own clock from here on (a run started from another's state runs on that one's).
    let t_last = last_step_end(&rec).ok_or_else(|| Error::Usage(format!("{key} = {}: its recording holds no step", dir.display())))? - origin_ns;
    // Complete beats; a step ends within a nanosecond of a beat's end only by rounding.
    let complete = ((t_last + 1).max(0) / period_ns) as u32;
    if complete == 0 {
        return Err(Error::Usage(format!(
            "{key} = {}: its recording ends at t = {:.6} s, before the end of its first beat ({period} s); give a run with at least one complete beat",
            dir.display(),
            t_last as f64 * 1e-9
        )));
    }
    let beat = match beat {
        None => complete,
        Some(b) if (1..=complete).contains(&b) => b,
        Some(b) => {
            return Err(Error::Usage(format!(
                "{key} = {}, beat = {b}: that run has {complete} complete beat(s) (its recording ends at t = {:.6} s); give beat between 1 and {complete}, or leave it out for the last",
                dir.display(),
                t_last as f64 * 1e-9
            )))
        }
    };
    let boundary = origin_ns + beat as i64 * period_ns;
    let mut found: Option<(Snapshot, Vec<f64>, i64)> = None;
    let report = replay_with(&rec, circ, &ReplayOptions::default(), |_, _| Ok(()), |row| {
        if row.t_start_ns < boundary && row.t_ns >= boundary {
            found = Some((row.circulation.save(), row.replayed.to_vec(), row.t_ns));
        }
        Ok(())
    })?;
    if let Some(p) = report.largest() {
        return Err(Error::Coupling(format!(
            "{key} = {}: this scene's circulation `{}` does not reproduce that run's recording (pressures differ by up to {:.6e} mmHg at port `{}`, step {}, t = {:.6} s), so it was made with another model or other parameters; start from a run of this circulation, or give `start = \"model\"`",
            dir.display(),
            report.model,
            lpn::units::cgs_to_mmhg(p.max_abs),
            p.port,
            p.max_at_step,
            p.max_at_t_ns as f64 * 1e-9
        )));
    }
    let (snapshot, pressures, t_ns) = found.ok_or_else(|| Error::Coupling(format!("{key} = {}: no recorded step ends at or after t = {:.6} s", dir.display(), (boundary - origin_ns) as f64 * 1e-9)))?;
    if snapshot.t_ns != t_ns || (snapshot.values.is_empty() && snapshot.model.is_empty()) {
        return Err(Error::Coupling(format!("{key} = {}: the circulation's snapshot at t = {:.6} s is not at its time ({} ns)", dir.display(), t_ns as f64 * 1e-9, snapshot.t_ns)));
    }
    Ok(StartState { from: dir.to_path_buf(), beat, snapshot, ports: circ.ports().to_vec(), pressures, period_ns, origin_ns })
}

/// A circulation started from a [`StartState`]: its clock is the 3D side's plus the state's
/// time (module doc).
pub struct Shifted<'a> {
    inner: &'a mut dyn Circulation,
    start: &'a StartState,
}

impl<'a> Shifted<'a> {
    /// `inner` started from `start`; its ports must be the ones the state was taken with.
    pub fn new(inner: &'a mut dyn Circulation, start: &'a StartState) -> Result<Shifted<'a>> {
        let names = |p: &[PortInfo]| p.iter().map(|q| q.name.clone()).collect::<Vec<_>>();
        if names(inner.ports()) != names(&start.ports) {
            return Err(Error::Coupling(format!(
                "circulation.start: the state was taken with ports {:?}, this circulation has {:?}",
                names(&start.ports),
                names(inner.ports())
            )));
        }
        Ok(Shifted { inner, start })
    }

    fn off(&self) -> i64 {
        self.start.offset_ns()
    }
}

impl Circulation for Shifted<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn ports(&self) -> &[PortInfo] {
        self.inner.ports()
    }

    fn initialize(&mut self, t0_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        if t0_ns != 0 {
            return Err(LpnError::BadInput(format!("a circulation started from an earlier run's state starts at t = 0, not {t0_ns} ns")));
        }
        self.inner.initialize(self.off())?;
        self.inner.restore(&self.start.snapshot)?;
        Ok(self.start.pressures.clone())
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
        self.inner.advance(t_ns + self.off(), dt_ns, flows)
    }

    fn save(&self) -> Snapshot {
        let mut s = self.inner.save();
        if !(s.model.is_empty() && s.values.is_empty()) {
            s.t_ns -= self.off();
        }
        s
    }

    fn restore(&mut self, snapshot: &Snapshot) -> std::result::Result<(), LpnError> {
        let mut s = snapshot.clone();
        s.t_ns += self.off();
        self.inner.restore(&s)
    }

    fn can_roll_back(&self) -> std::result::Result<(), LpnError> {
        self.inner.can_roll_back()
    }

    fn flush(&mut self) -> std::result::Result<(), LpnError> {
        self.inner.flush()
    }

    fn observables(&self) -> Vec<(String, f64)> {
        self.inner.observables()
    }
}

//! # The time step of a 3D run: re-estimated limit, rollback and retry
//!
//! The explicit IB step is stable only below Δt_IB = 2/ω_max (`ib::stability`), and ω_max moves
//! during a run: the exponential fibre law stiffens a leaflet as it stretches under load. A Δt
//! chosen once at t = 0 is either paid for with a small safety factor all run long, or the run
//! dies when the structure stiffens past it. The policy here keeps the run going instead:
//!
//! ```text
//!   Δt_policy = safety · min(Δt_IB(X), Δt_CFL, Δt_visc)      re-estimated every M steps
//!   Δt        = min(Δt_policy, cap)                          lowered at once, raised ×1.25
//!                                                            after every S good steps
//!   detector fires at Δt:  back to the last snapshot (≤ K steps ago), Δt ← Δt/2,
//!                          cap ← 0.8 Δt, re-estimate, go on
//!   Δt/2 < floor:          stop with the instability error
//! ```
//!
//! - **Re-estimate.** Every M steps (`reestimate_every`) and after every rollback, Δt_IB is
//!   estimated again at the current configuration by the estimator the run started with:
//!   the Gershgorin bound (`dt_estimate = "bound"`, one spread and one interpolation) or the
//!   power iteration (`"power"`), warm-started from the previous estimate's eigenvector with
//!   a tenth of the cold start mixed in ([`WARM_ITERATIONS`] iterations instead of 60; the
//!   mix lets a newly stiffest mode elsewhere in the structure take over). Δt_CFL (reference
//!   speed) and Δt_visc do not change. A lower value takes effect at once; a higher one is
//!   climbed to by ×[`GROW`] per stretch, so a noisy estimate does not make Δt jitter upwards.
//!   An estimate whose Δt falls below the floor stops the run before the detector fires.
//! - **Rollback.** Every K steps (`snapshot_every`) the run's whole state is kept in memory as
//!   a [`Checkpoint`](super::checkpoint::Checkpoint) (the 3D state, the circulation's
//!   snapshot, the books, the lengths of the output tables, this policy): the one description
//!   of a run's state, which a checkpoint file also holds. When the step's instability
//!   detector fires (`ib::IbError::is_instability`), the run goes back to it, the tables are
//!   cut back to their lengths then (no row appears twice), Δt is halved and capped below the
//!   Δt that failed for the rest of the run (×[`CAP`]), one line goes to stderr, and the
//!   rollback is counted in the summary.
//! - **Floor.** `time.dt_floor` (s); default 1/16 of the starting Δt for `dt = "auto"`. A
//!   fixed `time.dt` is the user's choice and is held: its default floor is that Δt, so an
//!   instability stops the run as before, unless `time.dt_floor` asks for rollbacks.
//!
//! Everything the policy decides is a function of the run's state (step counts, integer
//! nanoseconds, the estimates' bits), never of wall time, so two runs give the same bits, and
//! a checkpoint carries the policy's state (and the snapshot a rollback would return to), so a
//! resumed run is the run that was not interrupted.
//!
//! Δt is integer nanoseconds throughout (the circulation's interface unit). The run ends
//! exactly at beats · period: its last step is shortened to land there.

use crate::error::{Error, Result};
use crate::fluid::Real;
use crate::ib::{IbError, IbSystem, StableDt};
use crate::persist::{Dec, Enc};

/// Δt after a rollback, as a fraction of the Δt that failed.
pub const SHRINK: f64 = 0.5;
/// Δt climbs back by this factor per stretch of good steps.
pub const GROW: f64 = 1.25;
/// After a rollback Δt stays at or below this fraction of the Δt that failed.
pub const CAP: f64 = 0.8;
/// Power iterations of a warm-started re-estimate (a cold start takes [`COLD_ITERATIONS`]).
pub const WARM_ITERATIONS: usize = 8;
/// Power iterations of the first estimate (`dt_estimate = "power"`, as `scene::fsi::choose_dt`).
pub const COLD_ITERATIONS: usize = 60;
/// The share of the cold start vector mixed into a warm start.
const WARM_MIX: f64 = 0.1;
/// Default floor of an automatic Δt, as a fraction of the starting Δt.
pub const DEFAULT_FLOOR_FRACTION: f64 = 1.0 / 16.0;

/// The largest stable Δt measured on the shipped aorta scenes, as a multiple of the
/// power-iteration estimate at the same state: (Δx cm, the smallest ratio over the tricuspid and
/// LC/RC valves, each closed under the peak diastolic load and open at peak systole). Test
/// `aorta_stability_boundary` (tests/stability_boundary.rs); table in BENCHMARKS.md, stability
/// limits.
pub const MEASURED_LIMIT: &[(f64, f64)] = &[(0.2, 0.975), (0.1, 1.0), (0.075, 1.367), (0.05, 1.406)];

/// The share of the measured limit `dt_safety = "measured"` steps at: 20 % below it, because a
/// trial is 150–300 steps and a beat tens of thousands, so an instability that grows by a
/// fraction of a percent per step could pass a trial and not a beat; the rollback catches what
/// still gets through.
pub const MEASURED_MARGIN: f64 = 0.8;

/// `dt_safety = "measured"`: [`MEASURED_MARGIN`] × the measured limit ratio at spacing `dx`.
/// Between two measured spacings the smaller ratio of the two is taken; outside the table the
/// nearest end's.
pub fn measured_safety(dx: f64) -> f64 {
    let t = MEASURED_LIMIT;
    let (first, last) = (t[0], t[t.len() - 1]);
    let ratio = match t.iter().find(|(d, _)| (d - dx).abs() < 1e-12) {
        Some(&(_, r)) => r,
        None if dx > first.0 => first.1,
        None if dx < last.0 => last.1,
        None => t.windows(2).find(|w| dx < w[0].0 && dx > w[1].0).map_or(last.1, |w| w[0].1.min(w[1].1)),
    };
    (MEASURED_MARGIN * ratio).min(1.0)
}

/// How the IB limit is (re-)estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Estimator {
    /// The Gershgorin bound (`dt_estimate = "bound"`).
    Bound,
    /// Warm-started power iteration (`dt_estimate = "power"`).
    Power,
    /// `time.dt` fixed by the scene: no estimate changes it.
    Fixed,
}

/// The run options of the policy (`RunOptions::policy`); the defaults are what a scene gets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyOptions {
    /// `time.dt_floor` (s); None: the default (module doc).
    pub floor: Option<f64>,
    /// K: steps between in-memory snapshots. Its cost is one copy of the 3D state per K steps
    /// (measured in tests/dt_policy.rs: well under 1 % of the stepping at K = 50); a rollback
    /// repeats at most K steps.
    pub snapshot_every: u64,
    /// M: steps between re-estimates of Δt_IB.
    pub reestimate_every: u64,
    /// S: good steps before Δt climbs by [`GROW`].
    pub stretch: u64,
}

impl Default for PolicyOptions {
    fn default() -> Self {
        PolicyOptions { floor: None, snapshot_every: 50, reestimate_every: 100, stretch: 200 }
    }
}

/// The fixed settings of a run's policy, from its options and the starting Δt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicySettings {
    pub estimator: Estimator,
    /// Fraction of the smallest limit (1 for a fixed Δt).
    pub safety: f64,
    /// Δt_CFL and Δt_visc (s): constant over the run.
    pub cfl: f64,
    pub viscous: f64,
    pub floor_ns: i64,
    pub snapshot_every: u64,
    pub reestimate_every: u64,
    pub stretch: u64,
}

impl PolicySettings {
    /// The settings of a run that starts at `start_ns`; `origin` names the scene for errors.
    pub fn new(estimator: Estimator, safety: f64, cfl: f64, viscous: f64, start_ns: i64, o: &PolicyOptions) -> Result<PolicySettings> {
        for (k, v) in [("snapshot_every", o.snapshot_every), ("reestimate_every", o.reestimate_every), ("stretch", o.stretch)] {
            if v == 0 {
                return Err(Error::Usage(format!("time-step policy: {k} = 0; give a number of steps ≥ 1")));
            }
        }
        let floor_ns = match o.floor {
            None if estimator == Estimator::Fixed => start_ns,
            None => ((start_ns as f64 * DEFAULT_FLOOR_FRACTION).floor() as i64).max(1),
            Some(f) => {
                let ns = (f * 1e9).round();
                if !(f.is_finite() && ns >= 1.0 && ns <= start_ns as f64) {
                    return Err(Error::Usage(format!(
                        "`time.dt_floor` = {f:e} s: give a time step in (1 ns, {:.6e} s], at most the starting Δt (the default is {:.6e} s, 1/16 of it)",
                        start_ns as f64 * 1e-9,
                        (start_ns as f64 * DEFAULT_FLOOR_FRACTION).floor() * 1e-9
                    )));
                }
                ns as i64
            }
        };
        Ok(PolicySettings { estimator, safety, cfl, viscous, floor_ns, snapshot_every: o.snapshot_every, reestimate_every: o.reestimate_every, stretch: o.stretch })
    }

    /// One line naming every setting (a checkpoint resumes only a run with the same).
    pub fn describe(&self) -> String {
        format!(
            "{:?} safety {} floor {} ns, snapshot every {}, re-estimate every {}, climb after {} steps",
            self.estimator, self.safety, self.floor_ns, self.snapshot_every, self.reestimate_every, self.stretch
        )
    }
}

/// One rollback: when, the Δt that failed and the one taken instead, and why.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Rollback {
    /// Simulated time of the step that failed (s) and its number.
    pub t: f64,
    pub step: u64,
    /// Where the run went back to (s) and the steps done there.
    pub back_to: f64,
    pub back_step: u64,
    pub from_dt: f64,
    pub to_dt: f64,
    pub why: String,
}

/// The policy's state: what a checkpoint carries and a rollback partly restores.
#[derive(Debug, Clone, PartialEq)]
pub struct DtPolicy {
    /// Δt of the next step (ns), before the end-of-run shortening.
    pub dt_ns: i64,
    /// safety · min(limits) of the latest estimate (ns).
    pub ceiling_ns: i64,
    /// Upper bound after a rollback (ns; i64::MAX before any).
    pub cap_ns: i64,
    /// Good steps since Δt last changed.
    pub good: u64,
    /// Smallest and largest policy Δt of an accepted step (ns).
    pub min_ns: i64,
    pub max_ns: i64,
    /// The latest Δt_IB estimate (s).
    pub ib: f64,
    pub reestimates: u64,
    /// A re-estimate is owed before the next step (after a rollback).
    pub pending: bool,
    /// The step count the latest re-estimate was made at (a run resumed from a checkpoint
    /// written after it, before that step, must not repeat it: the warm start would move).
    pub estimated_at: u64,
    pub rollbacks: Vec<Rollback>,
    /// The power iteration's last eigenvector (empty for the other estimators).
    pub mode: Vec<[f64; 3]>,
    /// Wall seconds spent in re-estimates and in-memory snapshots (not part of the result).
    pub reestimate_seconds: f64,
    pub snapshot_seconds: f64,
    pub snapshots: u64,
}

/// ⌊v·1e9⌋ ns of a time step in seconds, at least 1 ns.
fn floor_ns(seconds: f64) -> i64 {
    ((seconds * 1e9).floor() as i64).max(1)
}

impl DtPolicy {
    /// The policy at the start of a run whose first Δt is `start_ns` (Δt_IB estimate `ib`
    /// s; `mode` the power iteration's eigenvector, if any).
    pub fn new(start_ns: i64, ib: f64, mode: Vec<[f64; 3]>) -> DtPolicy {
        DtPolicy {
            dt_ns: start_ns,
            ceiling_ns: start_ns,
            cap_ns: i64::MAX,
            good: 0,
            min_ns: i64::MAX,
            max_ns: 0,
            ib,
            reestimates: 0,
            pending: false,
            estimated_at: 0,
            rollbacks: Vec::new(),
            mode,
            reestimate_seconds: 0.0,
            snapshot_seconds: 0.0,
            snapshots: 0,
        }
    }

    /// Whether Δt_IB is re-estimated before step `n` (0-based: `n` steps done).
    pub fn reestimate_due(&self, s: &PolicySettings, n: u64) -> bool {
        s.estimator != Estimator::Fixed && (self.pending || (n > 0 && n % s.reestimate_every == 0 && self.estimated_at != n))
    }

    /// Re-estimate Δt_IB at `ib`'s configuration and apply it (module doc). `n`, `t_ns`: the
    /// steps done and the time, for the error when the estimate falls below the floor.
    // `!(a >= b)` is deliberate below: it is true for NaN as well.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn reestimate<T: Real>(&mut self, s: &PolicySettings, ib: &mut IbSystem<T>, n: u64, t_ns: i64) -> Result<()> {
        let w0 = std::time::Instant::now();
        let est: StableDt = match s.estimator {
            Estimator::Fixed => return Ok(()),
            Estimator::Bound => ib.stable_dt()?,
            Estimator::Power => {
                let iterations = if self.mode.len() == ib.positions().len() {
                    mix_in_cold_start(&mut self.mode);
                    WARM_ITERATIONS
                } else {
                    COLD_ITERATIONS
                };
                ib.stable_dt_power_warm(iterations, &mut self.mode)?
            }
        };
        self.reestimates += 1;
        self.pending = false;
        self.estimated_at = n;
        self.ib = est.dt;
        let limit = est.dt.min(s.cfl).min(s.viscous);
        let ceiling = s.safety * limit;
        if !(ceiling * 1e9 >= s.floor_ns as f64) {
            self.reestimate_seconds += w0.elapsed().as_secs_f64();
            return Err(Error::Ib(crate::ib::IbError::TimeStep(format!(
                "unstable at step {} (t = {:.6e} s): the structure's stable Δt is now {:.3e} s ({}, point {}), so safety {} × min(limits) = {ceiling:.3e} s is below the floor time.dt_floor = {:.3e} s; lower time.dt_floor, or make the structure less stiff",
                n + 1,
                t_ns as f64 * 1e-9,
                est.dt,
                if s.estimator == Estimator::Power { "power-iteration re-estimate" } else { "Gershgorin re-estimate" },
                est.point,
                s.safety,
                s.floor_ns as f64 * 1e-9
            ))));
        }
        self.ceiling_ns = floor_ns(ceiling);
        let target = self.ceiling_ns.min(self.cap_ns);
        if self.dt_ns > target {
            self.dt_ns = target;
            self.good = 0;
        }
        self.reestimate_seconds += w0.elapsed().as_secs_f64();
        Ok(())
    }

    /// The length of the step from `t_ns` (ns): the policy's Δt, shortened to end at `t_end_ns`.
    pub fn step_ns(&self, t_ns: i64, t_end_ns: i64) -> i64 {
        self.dt_ns.min(t_end_ns - t_ns)
    }

    /// A step of the policy's Δt was accepted: count it, and climb after a stretch.
    pub fn accepted(&mut self, s: &PolicySettings) {
        self.min_ns = self.min_ns.min(self.dt_ns);
        self.max_ns = self.max_ns.max(self.dt_ns);
        self.good += 1;
        let target = self.ceiling_ns.min(self.cap_ns);
        if self.good >= s.stretch && self.dt_ns < target {
            self.dt_ns = target.min((self.dt_ns as f64 * GROW).floor() as i64);
            self.good = 0;
        }
    }

    /// The step from `t_ns` (step `step`, `failed_ns` long) tripped the detector (`why`); the
    /// run goes back to `snapshot`, the policy's state when the snapshot was taken, at time
    /// `back_ns`. Returns the new Δt (ns), or None when it would fall below the floor (the run
    /// must stop). The rollback log, the counters and the power iteration's vector are kept.
    #[allow(clippy::too_many_arguments)]
    pub fn rollback(&mut self, s: &PolicySettings, snapshot: &DtPolicy, failed_ns: i64, t_ns: i64, step: u64, back_ns: i64, back_step: u64, why: String) -> Option<i64> {
        let new = ((failed_ns as f64 * SHRINK).floor() as i64).max(0);
        if new < s.floor_ns {
            return None;
        }
        let live = std::mem::replace(self, snapshot.clone());
        self.rollbacks = live.rollbacks;
        self.reestimates = live.reestimates;
        self.mode = live.mode;
        self.reestimate_seconds = live.reestimate_seconds;
        self.snapshot_seconds = live.snapshot_seconds;
        self.snapshots = live.snapshots;
        self.cap_ns = live.cap_ns.min(((failed_ns as f64 * CAP).floor() as i64).max(new));
        self.dt_ns = new;
        self.good = 0;
        self.pending = true;
        self.rollbacks.push(Rollback { t: t_ns as f64 * 1e-9, step, back_to: back_ns as f64 * 1e-9, back_step, from_dt: failed_ns as f64 * 1e-9, to_dt: new as f64 * 1e-9, why });
        Some(new)
    }

    pub fn encode(&self, e: &mut Enc) {
        for v in [self.dt_ns, self.ceiling_ns, self.cap_ns, self.min_ns, self.max_ns] {
            e.i64(v);
        }
        e.u64(self.good);
        e.f64(self.ib);
        e.u64(self.reestimates);
        e.bool(self.pending);
        e.u64(self.estimated_at);
        e.u64(self.rollbacks.len() as u64);
        for r in &self.rollbacks {
            e.f64(r.t);
            e.u64(r.step);
            e.f64(r.back_to);
            e.u64(r.back_step);
            e.f64(r.from_dt);
            e.f64(r.to_dt);
            e.str(&r.why);
        }
        e.points(&self.mode);
        e.f64(self.reestimate_seconds);
        e.f64(self.snapshot_seconds);
        e.u64(self.snapshots);
    }

    pub fn decode(d: &mut Dec) -> std::result::Result<DtPolicy, String> {
        let mut i = [0i64; 5];
        for (v, what) in i.iter_mut().zip(["policy Δt", "policy ceiling", "policy cap", "smallest Δt", "largest Δt"]) {
            *v = d.i64(what)?;
        }
        let [dt_ns, ceiling_ns, cap_ns, min_ns, max_ns] = i;
        if dt_ns <= 0 || ceiling_ns <= 0 || cap_ns <= 0 {
            return Err(format!("time-step policy with Δt {dt_ns} ns, ceiling {ceiling_ns} ns, cap {cap_ns} ns: each must be ≥ 1 ns"));
        }
        let good = d.u64("good steps")?;
        let ib = d.f64("IB estimate")?;
        let reestimates = d.u64("re-estimates")?;
        let pending = d.bool("pending re-estimate")?;
        let estimated_at = d.u64("step of the latest re-estimate")?;
        let n = d.len("rollbacks", 40)?;
        let mut rollbacks = Vec::with_capacity(n);
        for _ in 0..n {
            rollbacks.push(Rollback { t: d.f64("rollback time")?, step: d.u64("rollback step")?, back_to: d.f64("rollback target")?, back_step: d.u64("rollback target step")?, from_dt: d.f64("rollback Δt")?, to_dt: d.f64("rollback new Δt")?, why: d.str("rollback reason")? });
        }
        let mode = d.points("power-iteration vector")?;
        Ok(DtPolicy {
            dt_ns,
            ceiling_ns,
            cap_ns,
            good,
            min_ns,
            max_ns,
            ib,
            reestimates,
            pending,
            estimated_at,
            rollbacks,
            mode,
            reestimate_seconds: d.f64("re-estimate seconds")?,
            snapshot_seconds: d.f64("snapshot seconds")?,
            snapshots: d.u64("snapshots")?,
        })
    }
}

/// v ← v/‖v‖ + WARM_MIX · s/‖s‖ with s the cold start of `ib::stability::stable_dt_power_warm`:
/// the old mode, and a little of every other so that a mode that became stiffer elsewhere
/// grows out of it within the warm iterations.
fn mix_in_cold_start(v: &mut [[f64; 3]]) {
    let cold = |p: usize, d: usize| ((p * 3 + d) as f64 * 0.618_033_988_75).fract() - 0.5;
    let nv = v.iter().flatten().map(|a| a * a).sum::<f64>().sqrt();
    let ns = (0..v.len()).flat_map(|p| (0..3).map(move |d| cold(p, d))).map(|a| a * a).sum::<f64>().sqrt();
    if !(nv > 0.0 && nv.is_finite() && ns > 0.0) {
        return;
    }
    for (p, x) in v.iter_mut().enumerate() {
        for (d, c) in x.iter_mut().enumerate() {
            *c = *c / nv + WARM_MIX * cold(p, d) / ns;
        }
    }
}

/// A short reason for a rollback's log line (the full error is long: it carries both
/// stable-Δt estimates).
pub fn short_reason(e: &IbError) -> String {
    match e {
        IbError::MovedTooFar { point, structure, moved_h, limit_h, .. } => format!("point {point} ({structure}) moved {moved_h:.3} h in one step (limit {limit_h} h)"),
        IbError::NonFinite { point, structure, what, .. } => format!("non-finite {what} at point {point} ({structure})"),
        IbError::OutsideGrid { point, structure, .. } => format!("point {point} ({structure}) left the grid box"),
        IbError::Fluid { message, .. } => format!("fluid: {message}"),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(floor: Option<f64>) -> PolicySettings {
        let o = PolicyOptions { floor, snapshot_every: 5, reestimate_every: 10, stretch: 4 };
        PolicySettings::new(Estimator::Bound, 0.5, 1.0, 1.0, 16_000, &o).unwrap()
    }

    // The arithmetic of a rollback and the climb back, in integer ns: halve, cap at 0.8 of the
    // failure, climb ×1.25 per stretch of 4 good steps up to the cap, and stop below the floor.
    #[test]
    fn rollback_halves_caps_and_climbs_back_in_whole_nanoseconds() {
        let s = settings(None);
        assert_eq!(s.floor_ns, 1_000, "default floor 1/16 of 16 µs");
        let snap = DtPolicy::new(16_000, 3.2e-5, Vec::new());
        let mut p = snap.clone();
        assert_eq!(p.rollback(&s, &snap, 16_000, 40_000, 3, 0, 0, "test".into()), Some(8_000));
        assert_eq!((p.dt_ns, p.cap_ns, p.rollbacks.len(), p.pending), (8_000, 12_800, 1, true));
        for _ in 0..4 {
            p.accepted(&s);
        }
        assert_eq!(p.dt_ns, 10_000, "×1.25 after a stretch");
        for _ in 0..4 {
            p.accepted(&s);
        }
        assert_eq!(p.dt_ns, 12_500);
        for _ in 0..40 {
            p.accepted(&s);
        }
        assert_eq!(p.dt_ns, 12_800, "never above the cap");
        assert_eq!((p.min_ns, p.max_ns), (8_000, 12_800));
        // Halving until below the floor of 1000 ns: 12800 → 6400 → 3200 → 1600 → (800: stop).
        let mut q = p.clone();
        for want in [6_400, 3_200, 1_600] {
            let f = q.dt_ns;
            assert_eq!(q.rollback(&s, &q.clone(), f, 0, 0, 0, 0, "again".into()), Some(want));
        }
        assert_eq!(q.rollback(&s, &q.clone(), 1_600, 0, 0, 0, 0, "last".into()), None);
        assert_eq!(q.rollbacks.len(), 4, "the refused rollback is not logged");
    }

    #[test]
    fn the_measured_safety_is_the_margin_below_the_measured_limit_of_its_rung() {
        for &(dx, r) in MEASURED_LIMIT {
            assert_eq!(measured_safety(dx), (MEASURED_MARGIN * r).min(1.0), "Δx {dx}");
        }
        // Between two rungs the smaller ratio; beyond the ends the nearest end's.
        let w = MEASURED_LIMIT.windows(2).next().unwrap();
        assert_eq!(measured_safety(0.5 * (w[0].0 + w[1].0)), (MEASURED_MARGIN * w[0].1.min(w[1].1)).min(1.0));
        let (first, last) = (MEASURED_LIMIT[0], MEASURED_LIMIT[MEASURED_LIMIT.len() - 1]);
        assert_eq!(measured_safety(2.0 * first.0), (MEASURED_MARGIN * first.1).min(1.0));
        assert_eq!(measured_safety(0.5 * last.0), (MEASURED_MARGIN * last.1).min(1.0));
        // Spacings descend and every safety lies in (0, 1].
        assert!(MEASURED_LIMIT.windows(2).all(|w| w[0].0 > w[1].0));
        assert!([0.4, 0.2, 0.15, 0.1, 0.075, 0.05, 0.0375, 0.01].iter().all(|&d| measured_safety(d) > 0.0 && measured_safety(d) <= 1.0));
    }

    #[test]
    fn a_floor_outside_its_range_is_refused_with_the_valid_range() {
        let o = |f: f64| PolicyOptions { floor: Some(f), ..Default::default() };
        for bad in [0.0, -1e-6, f64::NAN, 2e-5] {
            let e = PolicySettings::new(Estimator::Bound, 0.5, 1.0, 1.0, 16_000, &o(bad)).unwrap_err().to_string();
            assert!(e.contains("time.dt_floor") && e.contains("1.600000e-5 s") && e.contains("1.000000e-6 s"), "{e}");
        }
        let s = PolicySettings::new(Estimator::Fixed, 1.0, 1.0, 1.0, 16_000, &PolicyOptions::default()).unwrap();
        assert_eq!(s.floor_ns, 16_000, "a fixed Δt is held by default");
        let e = PolicySettings::new(Estimator::Bound, 0.5, 1.0, 1.0, 16_000, &PolicyOptions { stretch: 0, ..Default::default() }).unwrap_err().to_string();
        assert!(e.contains("stretch = 0"), "{e}");
    }

    #[test]
    fn the_policy_state_reads_back_bitwise() {
        let s = settings(None);
        let snap = DtPolicy::new(16_000, 3.2e-5, vec![[0.5, -0.25, f64::MIN_POSITIVE]]);
        let mut p = snap.clone();
        p.rollback(&s, &snap, 16_000, 40_000, 3, 20_000, 1, "point 7 (leaflet) moved 0.3 h".into());
        p.accepted(&s);
        let mut e = Enc::default();
        p.encode(&mut e);
        let back = DtPolicy::decode(&mut Dec::new(&e.buf)).unwrap();
        assert_eq!(back, p);
    }
}

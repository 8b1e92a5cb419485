//! The time-step policy of a 3D run (`scene::dt_policy`) on the valve-in-tube scene at
//! Δx = 0.2 cm, circulation in process: a structure that stiffens lowers Δt before the
//! detector fires, an instability rolls back and the run goes on (bitwise the same twice), a
//! structure too stiff for the floor stops with the instability error, and a run killed and
//! resumed writes what the uninterrupted run writes while Δt varies.

use cusp::coupling::Scheme;
use cusp::scene::dt_policy::PolicyOptions;
use cusp::scene::fsi::{self, DtChoice, FsiSummary, RunOptions, Scene3d, Transport};
use cusp::scene::tube::TubeScene;
use cusp::scene::Scene;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tube() -> TubeScene {
    match Scene::from_file(&root().join("scenes").join("valve-in-tube.toml")) {
        Ok(Scene::Tube(s)) => *s,
        other => panic!("valve-in-tube.toml: {:?}", other.err()),
    }
}

fn opts(dt: DtChoice, steps: u64, policy: PolicyOptions) -> RunOptions {
    RunOptions { dt, period: 0.8, beats: 1.0, every: 2, metrics_every: 5, vtk_times: vec![], plots: false, progress: false, max_steps: Some(steps), coupling: Scheme::Explicit, checkpoint_every: None, resume: false, policy, circulation_start: None }
}

const POWER: DtChoice = DtChoice::Auto { safety: 0.5, u_ref: 400.0, power: true };

/// One run of the tube scene at Δx = 0.2 into `dir`, with every stiffness of the structures
/// multiplied by `stiffen(t_ns)` before each step (None: as built).
fn run(s: &TubeScene, o: &RunOptions, dir: &Path, stiffen: Option<fn(i64) -> f64>) -> cusp::error::Result<FsiSummary> {
    let mut a = s.build_with::<f64>(0.2)?;
    if let Some(f) = stiffen {
        let base = a.ib.model().clone();
        a.prescribed = Some(Box::new(move |t_ns, m| m.set_stiffness_scaled(&base, f(t_ns)).map_err(|e| cusp::Error::Ib(e.into()))));
    }
    fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, false, None, o, Some(dir))
}

/// The power-iteration estimate of the tube's IB limit at its initial configuration (s).
fn power_limit(s: &TubeScene) -> f64 {
    let mut a = s.build_with::<f64>(0.2).unwrap();
    a.ib.stable_dt_power(60).unwrap().dt
}

fn read(dir: &Path, f: &str) -> String {
    std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

/// The t_s column of pressures_flows.csv.
fn times(dir: &Path) -> Vec<f64> {
    read(dir, "pressures_flows.csv").lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect()
}

/// ×16 on every stiffness, ramped geometrically over 130…530 µs of simulated time (the tube
/// starts at Δt ≈ 27 µs, so the ramp spans about 15 of its starting steps): set from the time
/// alone, so a rollback or a resume sets the same values again.
fn ramp16(t_ns: i64) -> f64 {
    let x = ((t_ns - 130_000) as f64 / 400_000.0).clamp(0.0, 1.0);
    16f64.powf(x)
}

/// A structure that stiffens ×16 mid-run: the policy's re-estimates (every 5 steps, power
/// iteration warm-started) lower Δt by √16 = 4 before the detector ever fires — no rollback —
/// and the same stiffening with re-estimates too rare to see it trips the detector and rolls
/// back (so the first half is not passing by luck). The warm-started estimate at the end agrees
/// with a cold one to 1 %. Tolerance of the ratio: 1 %, for the marker
/// motion between the two estimates (the estimate depends on the configuration through the
/// kernel weights) and the nanosecond rounding of Δt (4·10⁻⁴ at 6.6 µs).
#[test]
fn a_structure_that_stiffens_lowers_dt_before_the_detector_fires() {
    let s = tube();
    let d = lpn::scratch::ScratchDir::new("dtp-stiffen");
    let policy = PolicyOptions { reestimate_every: 5, snapshot_every: 10, ..Default::default() };
    let mut a = s.build_with::<f64>(0.2).unwrap();
    let base = a.ib.model().clone();
    a.prescribed = Some(Box::new(move |t_ns, m| m.set_stiffness_scaled(&base, ramp16(t_ns)).map_err(|e| cusp::Error::Ib(e.into()))));
    let sum = fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, false, None, &opts(POWER, 60, policy), Some(&d)).unwrap();
    assert_eq!(sum.dt_limit, "IB stiffness");
    assert!(sum.rollbacks.is_empty(), "the detector fired: {:?}", sum.rollbacks);
    assert!(sum.simulated > 0.6e-3, "the run ended at {} s, before the ramp did", sum.simulated);
    let ratio = sum.dt_next / sum.dt;
    assert!((ratio - 0.25).abs() < 0.01 * 0.25, "Δt went from {:e} to {:e} s: ×{ratio}, expected ×1/4", sum.dt, sum.dt_next);
    assert!((sum.dt_min / sum.dt - 0.25).abs() < 0.01 * 0.25 && sum.dt_max == sum.dt, "used {:e} … {:e} s", sum.dt_min, sum.dt_max);
    assert!(sum.dt_reestimates >= 60 / 5 - 1, "{} re-estimates in 60 steps", sum.dt_reestimates);
    let t = times(&d);
    assert!(t.windows(2).all(|w| w[1] > w[0]), "CSV times not increasing: {t:?}");
    // The warm-started estimate (8 iterations from the last mode) against a cold start of 60
    // at the final configuration: within 1 %.
    let cold = a.ib.stable_dt_power(60).unwrap().dt;
    assert!((sum.dt_ib_latest - cold).abs() < 0.01 * cold, "warm {:e} s, cold {cold:e} s", sum.dt_ib_latest);
    // What the policy costs, in steps: one re-estimate, one snapshot (printed for the record).
    let step = sum.times.total() / sum.steps as f64;
    eprintln!(
        "stiffening ×16: Δt {:.4e} → {:.4e} s (×{ratio:.4}); a step {:.1} ms, a re-estimate {:.2} steps ({}), a snapshot {:.3} steps ({})",
        sum.dt,
        sum.dt_next,
        1e3 * step,
        sum.dt_reestimate_seconds / sum.dt_reestimates as f64 / step,
        sum.dt_reestimates,
        sum.dt_snapshot_seconds / sum.dt_snapshots as f64 / step,
        sum.dt_snapshots
    );
    // The Gershgorin re-estimate's cost, for the record: one every step for 10 steps.
    let bound = DtChoice::Auto { safety: 0.5, u_ref: 400.0, power: false };
    let b = run(&s, &opts(bound, 10, PolicyOptions { reestimate_every: 1, ..Default::default() }), &d, None).unwrap();
    eprintln!("Gershgorin re-estimate: {:.3} steps ({})", b.dt_reestimate_seconds / b.dt_reestimates as f64 / (b.times.total() / b.steps as f64), b.dt_reestimates);
    let late = PolicyOptions { reestimate_every: 1000, snapshot_every: 10, ..Default::default() };
    let sum = run(&s, &opts(POWER, 60, late), &d, Some(ramp16)).unwrap();
    assert!(!sum.rollbacks.is_empty(), "without re-estimates the stiffened structure should trip the detector at Δt {:e} s", sum.dt);
}

/// A fixed Δt twice the power-iteration limit, with a floor that allows rollbacks: the detector
/// fires, the run goes back to its snapshot (the first time to t = 0, where the circulation is
/// initialised again), halves Δt, climbs back after stretches of 20 good steps, fires again,
/// and completes its 60 steps; the summary counts every rollback. Two such runs write the same
/// bytes, and no CSV row appears twice.
#[test]
fn an_instability_rolls_back_and_the_run_goes_on_bitwise_the_same_twice() {
    let s = tube();
    let lim = power_limit(&s);
    let dt = 2.0 * lim;
    let o = opts(DtChoice::Fixed(dt), 60, PolicyOptions { floor: Some(dt / 64.0), snapshot_every: 10, stretch: 20, ..Default::default() });
    let (d1, d2) = (lpn::scratch::ScratchDir::new("dtp-rollback-1"), lpn::scratch::ScratchDir::new("dtp-rollback-2"));
    let a = run(&s, &o, &d1, None).unwrap();
    let b = run(&s, &o, &d2, None).unwrap();
    assert_eq!(a.steps, 60);
    assert!(!a.rollbacks.is_empty() && a.rollbacks[0].back_step == 0, "{:?}", a.rollbacks);
    assert!(a.rollbacks.iter().any(|r| r.back_step > 0), "no rollback to a later snapshot: {:?}", a.rollbacks);
    assert!(a.dt_min < dt && a.dt_min >= dt / 64.0, "smallest Δt {:e} of {dt:e}", a.dt_min);
    for r in &a.rollbacks {
        assert!(r.to_dt <= 0.5 * r.from_dt + 1e-15 && r.back_step % 10 == 0 && r.back_step < r.step, "{r:?}");
    }
    for f in ["pressures_flows.csv", "slice_integrals.csv"] {
        assert!(read(&d1, f) == read(&d2, f), "{f} differs between two identical runs");
    }
    assert_eq!(a.rollbacks, b.rollbacks);
    let t = times(&d1);
    assert_eq!(t.len(), 30, "a row every 2 steps of 60");
    assert!(t.windows(2).all(|w| w[1] > w[0]), "a row appears twice or out of order: {t:?}");
    let json = read(&d1, "summary.json");
    assert!(json.contains("\"rollbacks\"") && json.contains("\"back_step\"") && json.contains("\"dt_min\""), "{json}");
    let txt = read(&d1, "summary.txt");
    assert!(txt.contains(&format!("{} rollback(s) at t =", a.rollbacks.len())), "{txt}");
    eprintln!("rollbacks: {:?}", a.rollbacks.iter().map(|r| (r.step, r.back_step, r.from_dt, r.to_dt)).collect::<Vec<_>>());
}

/// A structure too stiff for the floor stops the run with the immersed-boundary instability
/// error, not a panic and not NaNs: once through the detector (a fixed Δt 4× the limit whose
/// floor allows one halving, which is not enough), once through the re-estimate (stiffness
/// ×10⁴ at 130 µs: the estimated Δt falls 100× below the start, past the default floor of 1/16).
#[test]
fn a_structure_too_stiff_for_the_floor_stops_with_the_instability_error() {
    let s = tube();
    let lim = power_limit(&s);
    let d = lpn::scratch::ScratchDir::new("dtp-floor");
    let dt = 4.0 * lim;
    let o = opts(DtChoice::Fixed(dt), 60, PolicyOptions { floor: Some(dt / 2.0), snapshot_every: 10, ..Default::default() });
    match run(&s, &o, &d, None) {
        Err(e) if matches!(e.root(), cusp::Error::Ib(_)) => {
            let m = e.to_string();
            assert!(m.contains("unstable") && m.contains("rolled back 1 time(s)") && m.contains("below the floor time.dt_floor"), "{m}");
            assert!(m.contains("failure_fluid.vtk") && d.join("failure_fluid.vtk").exists(), "{m}");
        }
        other => panic!("expected the instability error, got {other:?}"),
    }
    fn jump(t_ns: i64) -> f64 {
        if t_ns >= 130_000 { 1e4 } else { 1.0 }
    }
    match run(&s, &opts(POWER, 60, PolicyOptions { reestimate_every: 5, ..Default::default() }), &d, Some(jump)) {
        Err(e) if matches!(e.root(), cusp::Error::Ib(_)) => {
            let m = e.to_string();
            assert!(m.contains("unstable") && m.contains("below the floor time.dt_floor"), "{m}");
        }
        other => panic!("expected the instability error, got {other:?}"),
    }
    // A floor above the starting Δt is refused before the run, naming the valid range.
    let e = run(&s, &opts(POWER, 5, PolicyOptions { floor: Some(1.0), ..Default::default() }), &d, None).unwrap_err().to_string();
    assert!(e.contains("time.dt_floor") && e.contains("at most the starting Δt"), "{e}");
}

/// Killed and resumed while Δt varies: a run stopped between a snapshot and the rollback that
/// returns to it, then resumed from its checkpoint (which carries the snapshot), writes what
/// the uninterrupted run writes, byte for byte — and so does a run that ends exactly at
/// beats · period on a shortened step and is then extended with more beats.
#[test]
fn a_run_killed_and_resumed_with_varying_dt_is_bitwise_the_uninterrupted_run() {
    let s = tube();
    let lim = power_limit(&s);
    let dt = 2.0 * lim;
    let base = opts(DtChoice::Fixed(dt), 60, PolicyOptions { floor: Some(dt / 64.0), snapshot_every: 10, stretch: 20, ..Default::default() });
    let (d1, d2) = (lpn::scratch::ScratchDir::new("dtp-resume-1"), lpn::scratch::ScratchDir::new("dtp-resume-2"));
    let straight = run(&s, &base, &d1, None).unwrap();
    // Stop one step before a rollback that goes back past the stop.
    let r = straight.rollbacks.iter().find(|r| r.back_step > 0 && r.step > r.back_step + 1).unwrap_or_else(|| panic!("no rollback to resume across: {:?}", straight.rollbacks));
    let stop = r.step - 1;
    let first = run(&s, &RunOptions { max_steps: Some(stop), checkpoint_every: Some(1e9), ..base.clone() }, &d2, None).unwrap();
    assert_eq!(first.steps, stop);
    let resumed = run(&s, &RunOptions { checkpoint_every: Some(1e9), resume: true, ..base.clone() }, &d2, None).unwrap();
    assert_eq!((resumed.steps, resumed.resumed), (60, 1));
    assert_eq!(resumed.rollbacks, straight.rollbacks);
    for f in ["pressures_flows.csv", "slice_integrals.csv"] {
        assert!(read(&d1, f) == read(&d2, f), "{f} differs after the resume at step {stop}");
    }
    // The end exactly at beats · period (160 µs, not a whole number of ≈ 27 µs steps), then
    // more beats from its checkpoint, against the longer run in one go.
    let short = RunOptions { dt: POWER, beats: 0.0002, max_steps: None, checkpoint_every: Some(1e9), ..base.clone() };
    let long = RunOptions { beats: 0.0004, ..short.clone() };
    let (d3, d4) = (lpn::scratch::ScratchDir::new("dtp-resume-3"), lpn::scratch::ScratchDir::new("dtp-resume-4"));
    let one = run(&s, &short, &d3, None).unwrap();
    assert_eq!(one.simulated, 160e-6, "the run must end at beats · period exactly");
    assert_eq!(*times(&d3).last().unwrap(), 160e-6);
    run(&s, &long, &d4, None).unwrap();
    run(&s, &RunOptions { resume: true, ..long.clone() }, &d3, None).unwrap();
    assert!(read(&d3, "pressures_flows.csv") == read(&d4, "pressures_flows.csv"), "extending a run that ended on a shortened step differs from the longer run");
}

/// The implicit 3D–0D coupling under the policy: an instability in one of a step's coupling
/// tries rolls back the whole run (both sides), and two runs are still bitwise the same.
#[test]
fn a_rollback_under_implicit_coupling_repeats_bitwise() {
    let s = tube();
    let dt = 2.0 * power_limit(&s);
    let o = RunOptions { coupling: Scheme::Implicit(fsi::implicit_3d()), ..opts(DtChoice::Fixed(dt), 12, PolicyOptions { floor: Some(dt / 64.0), snapshot_every: 5, ..Default::default() }) };
    let (d1, d2) = (lpn::scratch::ScratchDir::new("dtp-implicit-1"), lpn::scratch::ScratchDir::new("dtp-implicit-2"));
    let a = run(&s, &o, &d1, None).unwrap();
    let b = run(&s, &o, &d2, None).unwrap();
    assert!(!a.rollbacks.is_empty() && a.steps == 12 && a.coupling_tries > 12, "{:?}, {} tries", a.rollbacks, a.coupling_tries);
    assert_eq!(a.rollbacks, b.rollbacks);
    assert!(read(&d1, "pressures_flows.csv") == read(&d2, "pressures_flows.csv"), "two implicit runs with a rollback differ");
}

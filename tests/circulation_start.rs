//! `circulation.start = { run = DIR, beat = N }`: a run's circulation starting from the state an
//! earlier run's circulation ended its beat N in (`cusp::coupling::start`).
//!
//! The state is recovered by replaying the earlier run's recording, so the started circulation
//! must continue exactly as the earlier one did: given the same flows after the beat's end, the
//! same pressures, bitwise (the recording's rolled-back steps included). Then the errors, and a
//! tiny 3D run started from another over Zenoh.

use cusp::coupling::recorder::{read_recording, Recorder, RecorderOptions};
use cusp::coupling::replay::{replay, ReplayOptions};
use cusp::coupling::start::{from_run, Shifted};
use lpn::protocol::Request;
use lpn::{Circulation, Model};
use std::path::{Path, PathBuf};
use std::process::Command;

const PERIOD: f64 = 0.8;
const T_NS: i64 = 800_000_000;

/// The step sizes of the synthetic run: uneven, so no step ends on a beat's end.
fn dt_at(k: i64) -> i64 {
    [900_000, 1_100_000, 1_300_000][(k % 3) as usize]
}

/// Flows into both ports of the default circulation: a half-sine ejection of 0.3 s each beat.
fn flows(t_ns: i64) -> [f64; 2] {
    let ph = (t_ns % T_NS) as f64 * 1e-9;
    let q = if ph < 0.3 { 400.0 * (std::f64::consts::PI * ph / 0.3).sin() } else { 0.0 };
    [q, q]
}

/// The earlier run: the default circulation (LV table, RCR, start-up ramp) driven over `beats`
/// beats and a bit, recorded to `dir/exchanges.mcap`. Around each beat's end it saves, steps
/// past the end with other flows, and rolls back (as the time-step policy does), so the state
/// at the end is the one of the timeline kept. Every kept exchange: (t_start, t_end, pressures).
fn earlier_run(dir: &Path, beats: f64) -> Vec<(i64, i64, Vec<f64>)> {
    std::fs::create_dir_all(dir).unwrap();
    let mut rec = Recorder::create(dir.join("exchanges.mcap"), Model::default_circulation(), RecorderOptions::default()).unwrap();
    let mut kept = vec![(0, 0, rec.initialize(0).unwrap())];
    let (mut t, mut k) = (0i64, 0i64);
    let end = (beats * T_NS as f64) as i64;
    let mut rolled = 0;
    while t < end {
        let dt = dt_at(k);
        if (t + 3 * dt) / T_NS > t / T_NS && (t + 3 * dt) / T_NS > rolled {
            // A try across the beat's end that is thrown away.
            rolled = (t + 3 * dt) / T_NS;
            let snap = rec.save();
            let mut s = t;
            for j in 0..5 {
                let d = dt_at(j + 1);
                rec.advance(s, d, &[900.0, 900.0]).unwrap();
                s += d;
            }
            rec.restore(&snap).unwrap();
        }
        let p = rec.advance(t, dt, &flows(t)).unwrap();
        kept.push((t, t + dt, p));
        t += dt;
        k += 1;
    }
    rec.finish().unwrap();
    kept
}

/// The kept exchange that crosses the end of beat `beat`.
fn crossing(kept: &[(i64, i64, Vec<f64>)], beat: i64) -> usize {
    kept.iter().position(|(a, b, _)| *a < beat * T_NS && *b >= beat * T_NS).unwrap()
}

#[test]
fn a_circulation_started_from_a_run_continues_it_bitwise() {
    let scratch = lpn::scratch::ScratchDir::new("start-bitwise");
    let dir = scratch.join("earlier");
    let kept = earlier_run(&dir, 2.3);
    for (beat, want_beat) in [(Some(1), 1), (None, 2)] {
        let mut model = Model::default_circulation();
        let start = from_run(&dir, &mut model, PERIOD, beat).unwrap();
        assert_eq!(start.beat, want_beat);
        let i = crossing(&kept, want_beat as i64);
        let (_, t_s, p_s) = &kept[i];
        // The state's time is the crossing exchange's, less than one Δt after the beat's end.
        assert_eq!(start.offset_ns(), *t_s);
        assert!(t_s - want_beat as i64 * T_NS < dt_at(0).max(dt_at(1)).max(dt_at(2)));
        assert!(start.describe().contains(&format!("beat {want_beat}")), "{}", start.describe());

        // The started circulation, on the 3D side's clock: at t = 0 the earlier pressures, then
        // the earlier circulation's own continuation, bitwise.
        let mut inner = Model::default_circulation();
        let mut c = Shifted::new(&mut inner, &start).unwrap();
        let p0 = c.initialize(0).unwrap();
        assert_eq!(p0.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), p_s.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        let mut steps = 0;
        for (a, b, p) in &kept[i + 1..] {
            let got = c.advance(a - t_s, b - a, &flows(*a)).unwrap();
            assert_eq!(got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), p.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), "t = {b} ns");
            steps += 1;
            if steps == 40 {
                // Snapshots carry the 3D side's time, and roll back exactly.
                let snap = c.save();
                assert_eq!(snap.t_ns, b - t_s);
                let ahead = c.advance(b - t_s, 1_000_000, &[50.0, 50.0]).unwrap();
                c.restore(&snap).unwrap();
                assert_eq!(c.advance(b - t_s, 1_000_000, &[50.0, 50.0]).unwrap(), ahead);
                c.restore(&snap).unwrap();
            }
        }
        assert!(steps > 200, "{steps} steps compared");
    }
}

#[test]
fn a_recording_of_a_started_run_replays_bitwise() {
    let scratch = lpn::scratch::ScratchDir::new("start-replay");
    let (a, b) = (scratch.join("a"), scratch.join("b"));
    earlier_run(&a, 1.2);
    let start = from_run(&a, &mut Model::default_circulation(), PERIOD, None).unwrap();
    // The started run records the circulation's own exchanges: initialize, the restore of the
    // state, the steps at the circulation's time.
    std::fs::create_dir_all(&b).unwrap();
    let mut rec = Recorder::create(b.join("exchanges.mcap"), Model::default_circulation(), RecorderOptions::default()).unwrap();
    {
        let mut c = Shifted::new(&mut rec, &start).unwrap();
        c.initialize(0).unwrap();
        let mut t = 0;
        for k in 0..300 {
            c.advance(t, dt_at(k), &flows(t + start.offset_ns())).unwrap();
            t += dt_at(k);
        }
    }
    rec.finish().unwrap();
    let r = read_recording(b.join("exchanges.mcap")).unwrap();
    let rep = replay(&r, &mut Model::default_circulation(), &ReplayOptions::default(), |_, _| Ok(())).unwrap();
    assert!(rep.identical() && rep.steps == 300, "{rep}");
    // And a run started from the started run: its end state is found the same way.
    let again = from_run(&b, &mut Model::default_circulation(), PERIOD, None);
    assert!(again.unwrap_err().to_string().contains("before the end of its first beat"));
}

#[test]
fn a_start_from_a_run_says_what_is_wrong() {
    let scratch = lpn::scratch::ScratchDir::new("start-errors");
    let short = scratch.join("short");
    earlier_run(&short, 0.5);
    let two = scratch.join("two");
    earlier_run(&two, 2.1);
    let err = |dir: &Path, beat: Option<u32>, model: &mut Model| from_run(dir, model, PERIOD, beat).unwrap_err().to_string();
    let mut m = Model::default_circulation();
    let e = err(&scratch.join("nowhere"), None, &mut m);
    assert!(e.contains("nowhere") && e.contains("no such directory"), "{e}");
    std::fs::create_dir_all(scratch.join("empty")).unwrap();
    let e = err(&scratch.join("empty"), None, &mut m);
    assert!(e.contains("no exchanges.mcap") && e.contains("circulation.record = true"), "{e}");
    let e = err(&short, None, &mut m);
    assert!(e.contains("before the end of its first beat") && e.contains("0.8 s"), "{e}");
    for b in [0, 3] {
        let e = err(&two, Some(b), &mut m);
        assert!(e.contains(&format!("beat = {b}")) && e.contains("2 complete beat(s)") && e.contains("between 1 and 2"), "{e}");
    }
    // Another circulation (one resistance changed) does not reproduce the recording.
    let mut other = Model::default_circulation();
    other.set_parameter("windkessel.r_d", 1000.0).unwrap();
    let e = err(&two, None, &mut other);
    assert!(e.contains("does not reproduce") && e.contains("another model or other parameters"), "{e}");
    // A circulation with other ports cannot take the state.
    let start = from_run(&two, &mut Model::default_circulation(), PERIOD, None).unwrap();
    let mut rcr = Model::from_file(&root().join("lpn/models/rcr.toml")).unwrap();
    let e = Shifted::new(&mut rcr, &start).err().expect("other ports").to_string();
    assert!(e.contains("ports"), "{e}");
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn cusp_run(scene_sets: &[String], out: &Path) -> (String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cusp"));
    c.current_dir(root()).arg("run").arg("scenes/valve-in-tube.toml").args(["--rung", "coarsest", "--quiet", "-o"]).arg(out);
    for s in scene_sets {
        c.args(["--set", s]);
    }
    let o = c.output().unwrap();
    let (so, se) = (String::from_utf8_lossy(&o.stdout).to_string(), String::from_utf8_lossy(&o.stderr).to_string());
    assert!(o.status.success(), "cusp run failed:\n{so}\n{se}");
    (so, se)
}

/// (t_s, p_lv, p_aorta) of every row of a run's pressures_flows.csv, as written.
fn pressure_rows(out: &Path) -> Vec<(f64, String, String)> {
    let text = std::fs::read_to_string(out.join("pressures_flows.csv")).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap_or_else(|| panic!("no {n} in {head:?}"));
    let (t, lv, ao) = (col("t_s"), col("p_lv_mmHg"), col("p_aorta_mmHg"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[t].parse().unwrap(), f[lv].to_string(), f[ao].to_string())
        })
        .collect()
}

#[test]
fn cusp_run_starts_a_tube_from_another_runs_state_over_zenoh() {
    let scratch = lpn::scratch::ScratchDir::new("start-tube");
    let (a, b) = (scratch.join("a"), scratch.join("b"));
    // Two "beats" of 50 µs (the period shortened, as the tiny study does), a row every step.
    let common: Vec<String> = ["output.plots=false", "output.every=1", "output.checkpoint_every=0", "time.period=5e-5", "time.period_unlike_model=true"].iter().map(|s| s.to_string()).collect();
    let mut sa = common.clone();
    sa.extend(["time.beats=2".to_string(), "circulation.transport=\"in_process\"".to_string()]);
    cusp_run(&sa, &a);
    let mut sb = common.clone();
    sb.extend(["time.beats=1".to_string(), format!("circulation.start.run={:?}", a.display().to_string()), "circulation.start.beat=1".to_string()]);
    let (_, se) = cusp_run(&sb, &b);
    assert!(se.contains("circulation: starts from") && se.contains("beat 1") && se.contains("separate process"), "{se}");
    // B's circulation starts where A's first beat ended: its recording restores A's state at
    // A's step across t = 50 µs and steps on from that time.
    let ra = read_recording(a.join("exchanges.mcap")).unwrap();
    let t_cross = ra
        .exchanges()
        .find_map(|(q, _)| match &q.message {
            Request::Step { t_ns, dt_ns, .. } if *t_ns < 50_000 && t_ns + dt_ns >= 50_000 => Some(t_ns + dt_ns),
            _ => None,
        })
        .unwrap();
    let rb = read_recording(b.join("exchanges.mcap")).unwrap();
    let restored = rb.requests.iter().find_map(|q| match &q.message {
        Request::Restore { snapshot } => Some(snapshot.t_ns),
        _ => None,
    });
    let first_step = rb.requests.iter().find_map(|q| match &q.message {
        Request::Step { t_ns, .. } => Some(*t_ns),
        _ => None,
    });
    assert_eq!((restored, first_step), (Some(t_cross), Some(t_cross)));
    // B's rows run on its own clock, from 0.
    let rows = pressure_rows(&b);
    assert!(rows[0].0 > 0.0 && rows[0].0 < 1e-5 && rows.last().unwrap().0 >= 5e-5 - 1e-9, "{:?} … {:?}", rows[0], rows.last());
    // B's recording replays bitwise against the scene's model.
    let mut m = Model::from_file(&root().join("lpn/models/default_circulation.toml")).unwrap();
    let rep = replay(&rb, &mut m, &ReplayOptions::default(), |_, _| Ok(())).unwrap();
    assert!(rep.identical() && rep.steps > 3, "{rep}");
    // A started run resumed from its checkpoint writes what it writes uninterrupted.
    let (c1, c2) = (scratch.join("c1"), scratch.join("c2"));
    let mut sc = common.clone();
    sc.extend(["circulation.transport=\"in_process\"".to_string(), "output.checkpoint_every=1000".to_string(), format!("circulation.start.run={:?}", a.display().to_string())]);
    let with = |beats: &str| {
        let mut v = sc.clone();
        v.push(format!("time.beats={beats}"));
        v
    };
    cusp_run(&with("2"), &c2);
    cusp_run(&with("0.5"), &c1);
    let mut resume = Command::new(env!("CARGO_BIN_EXE_cusp"));
    resume.current_dir(root()).arg("run").arg("scenes/valve-in-tube.toml").args(["--rung", "coarsest", "--quiet", "--resume", "--beats", "2", "-o"]).arg(&c1);
    for s in with("0.5") {
        resume.args(["--set", &s]);
    }
    let o = resume.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["pressures_flows.csv", "slice_integrals.csv"] {
        assert!(std::fs::read(c1.join(f)).unwrap() == std::fs::read(c2.join(f)).unwrap(), "{f} differs after the resume");
    }
}

#[test]
fn circulation_start_words_are_checked() {
    let scene = std::fs::read_to_string(root().join("scenes/valve-in-tube.toml")).unwrap();
    let dir = root().join("scenes");
    let parse = |set: &str| cusp::scene::Scene::parse_with(&scene, "valve-in-tube.toml", &dir, &[set.to_string()]);
    let e = parse("circulation.start=\"begin\"").unwrap_err().to_string();
    assert!(e.contains("\"begin\"") && e.contains("\"model\"") && e.contains("run = "), "{e}");
    let e = parse("circulation.start={ run = \"x\", bet = 2 }").unwrap_err().to_string();
    assert!(e.contains("bet"), "{e}");
    assert!(parse("circulation.start=\"model\"").is_ok());
    assert!(parse("circulation.start={ run = \"x\" }").is_ok());
}

//! The 0D scene (default circulation closed by a 0D aortic valve) reaches a periodic
//! state with physiological aortic pressures, writes its CSV / PNG / summary, and its scene
//! file is strict.

use cusp::scene::{zero_d, Scene};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scratch(name: &str) -> lpn::scratch::ScratchDir {
    lpn::scratch::ScratchDir::new(&format!("zero-d-{name}"))
}

// Periodic: consecutive beats agree to the scene's 0.01 mmHg. Physiological bands as filed:
// systolic 100–150, diastolic 60–100 mmHg; the design target is 120/80 (mean 96, 5.6 L/min),
// reported alongside. Cardiac output 4–8 L/min and P_LV max = the table's 142.71 mmHg to
// 0.05 mmHg (the 1e-4 s step samples the peak) check that the loop drives the right model.
#[test]
fn zero_d_scene_is_periodic_and_physiological() {
    let Scene::ZeroD(scene) = Scene::from_file(&repo().join("scenes/0d.toml")).unwrap() else {
        panic!("expected a 0d scene")
    };
    let mut circ = scene.circulation().unwrap();
    let out = scratch("run");
    let s = zero_d::run(&scene, &mut circ, Some(&out)).unwrap();
    println!("{s}");
    let b = s.last_beat;
    println!(
        "against the 120/80 design: systolic {:+.1}, diastolic {:+.1}, mean {:+.1} mmHg, CO {:+.2} L/min",
        b.systolic_mmhg - 120.0,
        b.diastolic_mmhg - 80.0,
        b.mean_mmhg - 96.0,
        b.cardiac_output_l_min - 5.6
    );
    assert!(s.periodic, "not periodic after {} beats: change {}", s.beats, s.last_change_mmhg);
    assert!(s.last_change_mmhg < 0.01);
    assert!((100.0..=150.0).contains(&b.systolic_mmhg), "systolic {}", b.systolic_mmhg);
    assert!((60.0..=100.0).contains(&b.diastolic_mmhg), "diastolic {}", b.diastolic_mmhg);
    assert!(b.diastolic_mmhg < b.mean_mmhg && b.mean_mmhg < b.systolic_mmhg);
    assert!((4.0..=8.0).contains(&b.cardiac_output_l_min), "CO {}", b.cardiac_output_l_min);
    assert!((b.p_lv_max_mmhg - 142.71).abs() < 0.05, "P_LV max {}", b.p_lv_max_mmhg);
    // Mass balance of the beat: stroke volume = CO · period.
    assert!((b.stroke_volume_ml * 60.0 / 0.8 / 1000.0 - b.cardiac_output_l_min).abs() < 1e-12);

    // Files: CSV with a header and one row per 10 steps, a PNG, a JSON summary.
    let csv = std::fs::read_to_string(out.join("0d.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), "t_s,P_LV_mmHg,P_Ao_mmHg,Q_valve_ml_per_s");
    assert_eq!(lines.count() as u64, 1 + s.steps / 10);
    let png = std::fs::read(out.join("last_beat.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["periodic"], serde_json::Value::Bool(true));
}

// The same run is reproducible bit for bit (explicit loop, deterministic integrator).
#[test]
fn zero_d_scene_is_deterministic() {
    let Scene::ZeroD(scene) = Scene::from_file(&repo().join("scenes/0d.toml")).unwrap() else {
        panic!("expected a 0d scene")
    };
    let a = zero_d::run(&scene, &mut scene.circulation().unwrap(), None).unwrap();
    let b = zero_d::run(&scene, &mut scene.circulation().unwrap(), None).unwrap();
    assert_eq!(a.per_beat, b.per_beat);
}

fn parse(text: &str) -> Result<Scene, String> {
    Scene::parse(text, "bad.toml", Path::new(".")).map_err(|e| e.to_string())
}

const GOOD: &str = r#"
kind = "0d"
name = "x"
[circulation]
model = "default"
[valve]
resistance = 5.0
inertance = 0.4
[time]
dt = 1e-4
period = 0.8
max_beats = 10
periodic_tolerance_mmHg = 0.01
"#;

#[test]
fn scene_files_are_strict() {
    assert!(parse(GOOD).is_ok());
    let e = parse(&GOOD.replace("inertance = 0.4", "inertance = 0.4\ninertia = 1.0")).unwrap_err();
    assert!(e.contains("bad.toml") && e.contains("inertia") && e.contains("resistance") && e.contains("inertance"), "{e}");
    let e = parse(&GOOD.replace("kind = \"0d\"", "kind = \"3d\"")).unwrap_err();
    assert!(e.contains("3d") && e.contains("0d"), "{e}");
    let e = parse(&GOOD.replace("inertance = 0.4", "inertance = -0.4")).unwrap_err();
    assert!(e.contains("valve.inertance") && e.contains("-0.4") && e.contains("positive"), "{e}");
    let e = parse(&GOOD.replace("dt = 1e-4", "dt = 3e-4")).unwrap_err();
    assert!(e.contains("time.dt") && e.contains("whole number"), "{e}");
    let e = parse(&GOOD.replace("max_beats = 10\n", "")).unwrap_err();
    assert!(e.contains("max_beats"), "{e}");
}

// `cusp run scenes/0d.toml -o DIR` prints the summary numbers and writes the files.
#[test]
fn cusp_run_prints_the_summary() {
    let out = scratch("cli");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_cusp"))
        .args(["run", repo().join("scenes/0d.toml").to_str().unwrap(), "-o", out.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    for want in ["cardiac output", "L/min", "systolic/diastolic", "mean", "periodic"] {
        assert!(stdout.contains(want), "missing `{want}` in:\n{stdout}");
    }
    assert!(out.join("0d.csv").exists() && out.join("last_beat.png").exists());
}

// Benchmark (not a test): steps per second of the 0D scene's loop at the paper's 3D step
// (8 µs), without file output, next to the circulation alone driven by the same flows, in one
// run. `cargo test --no-default-features --test zero_d_scene -- --ignored --nocapture bench`
#[test]
#[ignore = "benchmark: cargo test --test zero_d_scene bench -- --ignored --nocapture"]
fn bench_zero_d_scene_steps_per_second() {
    use lpn::Circulation;
    let text = std::fs::read_to_string(repo().join("scenes/0d.toml")).unwrap();
    let text = text.replace("dt = 1.0e-4", "dt = 8.0e-6").replace("max_beats = 60", "max_beats = 12");
    let Scene::ZeroD(scene) = Scene::parse(&text, "0d-bench.toml", &repo().join("scenes")).unwrap() else {
        panic!("expected a 0d scene")
    };
    for round in 0..3 {
        let s = zero_d::run(&scene, &mut scene.circulation().unwrap(), None).unwrap();
        // The circulation alone, same number of steps, flows from a half-sine.
        let mut m = scene.circulation().unwrap();
        m.initialize(0).unwrap();
        let t0 = std::time::Instant::now();
        let mut acc = 0.0;
        for k in 0..s.steps as i64 {
            let q = 400.0 * (2.0 * std::f64::consts::PI * (k as f64 * 8e-6) / 0.8).sin().max(0.0);
            acc += m.advance(k * 8_000, 8_000, &[q, q]).unwrap()[1];
        }
        let alone = s.steps as f64 / t0.elapsed().as_secs_f64();
        std::hint::black_box(acc);
        println!(
            "round {round}: 0D scene {} steps ({} beats) {:.0} steps/s; circulation alone {:.0} steps/s; ratio {:.2}",
            s.steps,
            s.beats,
            s.steps_per_second(),
            alone,
            s.steps_per_second() / alone
        );
    }
}

// Cross-check of the explicit coupling: the same circuit assembled as ONE lpn network (LV
// table → inertance → resistance → ideal valve → RCR), integrated implicitly without the
// start-up ramp, reaches the same periodic beat. The explicit loop lags the pressures by one
// step (dt = 1e-4 s); the difference is O(dt): observed < 0.01 mmHg and 0.02 % in cardiac
// output. Tolerance 0.1 mmHg on systolic / diastolic / mean and 0.5 % on cardiac output; a
// wrong sign, a missing R_p·Q or a port mix-up moves these by tens of mmHg. (The network's
// valve has a 1e9 dyn·s/cm⁵ leak when closed, 1e-4 ml/s: an ideal valve in series with an
// inductor is index 2, see lpn::blocks.)
#[test]
fn explicit_scene_matches_the_monolithic_network() {
    use lpn::units::MMHG;
    use lpn::Circulation;
    let Scene::ZeroD(scene) = Scene::from_file(&repo().join("scenes/0d.toml")).unwrap() else {
        panic!("expected a 0d scene")
    };
    let s = zero_d::run(&scene, &mut scene.circulation().unwrap(), None).unwrap();
    let text = format!(
        r#"
name = "monolithic"
[[block]]
name = "lv"
kind = "pressure"
node = "lv"
table = "lv_pressure.csv"
interpolation = "smooth"
[[block]]
name = "valve_l"
kind = "inductor"
inlet = "lv"
outlet = "a"
l = {l}
[[block]]
name = "valve_r"
kind = "resistor"
inlet = "a"
outlet = "b"
r = {r}
[[block]]
name = "valve"
kind = "valve"
inlet = "b"
outlet = "ao"
r_open = 0.0
r_closed = 1.0e9
[[block]]
name = "windkessel"
kind = "rcr"
inlet = "ao"
r_p = 83.6698
c = 1.67055e-3
r_d = 1287.646
p0_mmHg = 94.0
"#,
        l = scene.valve.inertance,
        r = scene.valve.resistance
    );
    let mut m = lpn::Model::from_toml_str(&text, "monolithic.toml", &repo().join("lpn/models")).unwrap();
    m.initialize(0).unwrap();
    let dt = 100_000i64;
    let per_beat = 8000i64;
    let beats = 15i64;
    let (mut sys, mut dia, mut mean, mut vol) = (0.0f64, f64::MAX, 0.0, 0.0);
    for k in 0..beats * per_beat {
        m.advance(k * dt, dt, &[]).unwrap();
        if k >= (beats - 1) * per_beat {
            let obs = m.observables();
            let get = |n: &str| obs.iter().find(|o| o.0 == n).unwrap().1;
            let p = get("P_ao") / MMHG;
            sys = sys.max(p);
            dia = dia.min(p);
            mean += p * 1e-4 / 0.8;
            vol += get("Q_valve") * 1e-4;
        }
    }
    let co = vol * 60.0 / 0.8 / 1000.0;
    let b = s.last_beat;
    println!(
        "explicit scene {:.2}/{:.2} mean {:.2} CO {:.3}; monolithic implicit {sys:.2}/{dia:.2} mean {mean:.2} CO {co:.3}",
        b.systolic_mmhg, b.diastolic_mmhg, b.mean_mmhg, b.cardiac_output_l_min
    );
    assert!((b.systolic_mmhg - sys).abs() < 0.1, "systolic {} vs {sys}", b.systolic_mmhg);
    assert!((b.diastolic_mmhg - dia).abs() < 0.1, "diastolic {} vs {dia}", b.diastolic_mmhg);
    assert!((b.mean_mmhg - mean).abs() < 0.1, "mean {} vs {mean}", b.mean_mmhg);
    assert!((b.cardiac_output_l_min / co - 1.0).abs() < 0.005, "CO {} vs {co}", b.cardiac_output_l_min);
}

/// The closed loop (lpn/models/closed_loop.toml) answers a stenosis as a heart does: a valve 20×
/// as resistive raises the ventricular pressure and keeps most of the output, where the
/// prescribed ventricular pressure of the default circulation keeps P_LV and loses the output.
/// Measured (2026-12-22): prescribed 6.42 → 5.25 L/min (−18 %), P_LV max 142.7 → 142.7 mmHg;
/// closed 5.19 → 4.91 L/min (−5 %), P_LV max 142.7 → 167.8 mmHg. The bounds leave room for
/// integrator changes, not for the other behaviour.
#[test]
fn the_closed_loop_answers_a_stenosis_with_pressure_not_lost_output() {
    let run = |file: &str, r: f64| {
        let text = std::fs::read_to_string(repo().join("scenes").join(file)).unwrap();
        let Scene::ZeroD(scene) = Scene::parse_with(&text, file, &repo().join("scenes"), &[format!("valve.resistance={r}")]).unwrap() else {
            panic!("expected a 0d scene")
        };
        let mut circ = scene.circulation().unwrap();
        let s = zero_d::run(&scene, &mut circ, None).unwrap();
        assert!(s.periodic, "{file} R = {r}: not periodic after {} beats", s.beats);
        s.last_beat
    };
    let (open, stenotic) = (run("0d-closed-loop.toml", 5.0), run("0d-closed-loop.toml", 100.0));
    for b in [&open, &stenotic] {
        assert!((100.0..=150.0).contains(&b.systolic_mmhg) && (60.0..=100.0).contains(&b.diastolic_mmhg), "{b:?}");
        assert!((4.0..=8.0).contains(&b.cardiac_output_l_min), "{b:?}");
    }
    let (p_open, p_stenotic) = (run("0d.toml", 5.0), run("0d.toml", 100.0));
    let drop = |a: f64, b: f64| 100.0 * (a - b) / a;
    let (closed_drop, prescribed_drop) = (drop(open.cardiac_output_l_min, stenotic.cardiac_output_l_min), drop(p_open.cardiac_output_l_min, p_stenotic.cardiac_output_l_min));
    assert!(prescribed_drop > 10.0, "prescribed: output falls {prescribed_drop:.1} %");
    assert!(closed_drop < 0.5 * prescribed_drop, "closed: output falls {closed_drop:.1} % against the prescribed {prescribed_drop:.1} %");
    assert!(stenotic.p_lv_max_mmhg > open.p_lv_max_mmhg + 10.0, "closed: P_LV max {} → {}", open.p_lv_max_mmhg, stenotic.p_lv_max_mmhg);
    assert!((p_stenotic.p_lv_max_mmhg - p_open.p_lv_max_mmhg).abs() < 0.1, "prescribed: P_LV max {} → {}", p_open.p_lv_max_mmhg, p_stenotic.p_lv_max_mmhg);
}

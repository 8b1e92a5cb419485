//! Inputs the machine cannot serve, or that mean nothing: each is refused at once with an error
//! that names the key, the value and what would be valid — never an allocation abort, a hang,
//! or a silent accept. Every case runs the `cusp` binary as a user would, with a wall-time
//! bound (a refusal comes before any large allocation, so seconds suffice).

use std::io::Read as _;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Outcome {
    code: Option<i32>,
    stderr: String,
    seconds: f64,
}

/// Runs `cusp ARGS` in a scratch directory, killed after `limit` (a hang fails the test).
fn cusp(args: &[&str], limit: Duration) -> Outcome {
    static RUNS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("cusp-bounded-{}-{k}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let t0 = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_cusp")).args(args).current_dir(&dir).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let code = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st.code();
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("cusp {args:?} still running after {limit:?}: a hang");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = reader.join().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    Outcome { code, stderr, seconds: t0.elapsed().as_secs_f64() }
}

fn scene(name: &str) -> String {
    repo().join("scenes").join(name).display().to_string()
}

/// Refused with exit 1 (not 134, an abort) within `limit`, and the message holds every `needle`.
fn refused(args: &[&str], needles: &[&str], limit: f64) {
    let o = cusp(args, Duration::from_secs_f64(limit + 30.0));
    assert_eq!(o.code, Some(1), "cusp {args:?}: exit {:?}\n{}", o.code, o.stderr);
    assert!(o.seconds < limit, "cusp {args:?} took {:.1} s to refuse (bound {limit} s)\n{}", o.seconds, o.stderr);
    let last = o.stderr.lines().rfind(|l| l.starts_with("error:")).unwrap_or_else(|| panic!("no error line: {}", o.stderr));
    for n in needles {
        assert!(last.contains(n), "cusp {args:?}: `{n}` missing from\n{last}");
    }
}

#[test]
fn a_scene_too_large_for_the_machine_is_refused_before_the_build_with_both_figures() {
    let tube = scene("valve-in-tube.toml");
    let aorta = scene("aorta-lc-rc.toml");
    for set in ["tube.radius=1e6", "tube.radius=1e4", "tube.downstream_length=2e4"] {
        refused(&["run", &tube, "--set", set, "--beats", "0.0001", "--in-process"], &["needs about", "of memory", "available", "cells", "markers"], 10.0);
    }
    // Inside the documented range of `wall_spacing`, but 10¹⁹ wall points: refused before the
    // wall is sampled (it used to print nothing for minutes).
    for set in ["aorta.wall_spacing=1e-6", "aorta.wall_spacing=0.002"] {
        refused(&["run", &aorta, "--rung", "coarse", "--set", set, "--beats", "0.0001", "--in-process"], &["needs about", "markers", "available"], 10.0);
    }
    // A valve lattice the machine cannot hold.
    refused(&["run", &tube, "--set", "valve.n=12288", "--beats", "0.0001", "--in-process"], &["needs about", "markers"], 10.0);
}

#[test]
fn legal_but_meaningless_scene_values_name_the_key_and_what_is_valid() {
    let aorta = scene("aorta-lc-rc.toml");
    let cases: &[(&str, &[&str])] = &[
        ("output.every=0", &["`output.every` = 0", "≥ 1"]),
        ("output.metrics_every=0", &["`output.metrics_every` = 0", "≥ 1"]),
        ("output.vtk_times=[-1, 0.2]", &["`output.vtk_times`", "-1", "≥ 0 s"]),
        ("output.vtk_times=[0.2, nan]", &["`output.vtk_times`", "NaN", "≥ 0 s"]),
        ("aorta.stj_height=1e6", &["stj_height", "1000000", "below"]),
        ("aorta.wall_target_stiffness=-5", &["wall_target_stiffness", "-5", "positive stiffness in dyn/cm"]),
        ("circulation.model=\"\"", &["`circulation.model` is empty", ".toml"]),
        ("time.dt=fast", &["`time.dt` = \"fast\"", "\"auto\"", "seconds"]),
        ("grid.rung=0.3", &["`grid.rung`", "0.3", "coarsest (0.2)"]),
    ];
    for (set, needles) in cases {
        refused(&["run", &aorta, "--set", set, "--in-process"], needles, 10.0);
    }
}

#[test]
fn a_rung_given_as_its_number_is_the_rung() {
    let dir = repo().join("scenes");
    let text = std::fs::read_to_string(dir.join("aorta-lc-rc.toml")).unwrap();
    for (v, dx) in [("0.2", 0.2), ("0.05", 0.05), ("\"coarse\"", 0.1)] {
        let s = cusp::scene::Scene::parse_with(&text, "aorta-lc-rc.toml", &dir, &[format!("grid.rung={v}")]).unwrap();
        let cusp::scene::Scene::Aorta(a) = s else { panic!("not an aorta scene") };
        use cusp::scene::fsi::Scene3d as _;
        assert_eq!(a.dx(None).unwrap(), dx, "{v}");
    }
}

#[test]
fn replay_windows_and_endless_passes_are_checked_against_the_recording() {
    let rec = repo().join("recordings/rcr_explicit.mcap").display().to_string();
    refused(&["replay", &rec, "--passes", "0"], &["--passes 0", "--republish", "--rate"], 10.0);
    refused(&["replay", &rec, "--start", "0.5", "--stop", "0.1"], &["--start 0.5 s is not before --stop 0.1 s"], 10.0);
    refused(&["replay", &rec, "--start", "50"], &["--start 50 s is after the recording's last exchange"], 10.0);
}

#[test]
fn lpn_run_refuses_an_output_the_disk_cannot_take_and_reads_negative_numbers() {
    let rcr = repo().join("lpn/models/rcr.toml").display().to_string();
    refused(&["lpn", "run", &rcr, "--duration", "1e9", "--dt", "1e-9", "-o", "out.csv"], &["10000000000", "steps", "CSV of about", "free"], 5.0);
    refused(&["lpn", "run", &rcr, "--dt", "-0.001", "-o", "out.csv"], &["--dt (-0.001)", "must be positive"], 5.0);
}

/// A long `lpn run` writes its rows as it goes and ends on Ctrl-C with every row written so far
/// complete (it used to hold them all until the end, about 50 MB/s, and lose them on a kill).
#[test]
fn lpn_run_streams_its_rows_and_ends_cleanly_on_ctrl_c() {
    let dir = std::env::temp_dir().join(format!("cusp-bounded-sigint-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("rows.csv");
    let rcr = repo().join("lpn/models/rcr.toml");
    let mut child = Command::new(env!("CARGO_BIN_EXE_cusp"))
        .args(["lpn", "run"])
        .arg(&rcr)
        .args(["--duration", "100", "--dt", "1e-6", "-o"])
        .arg(&csv)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Rows reach the file while the run goes on.
    let t0 = Instant::now();
    while std::fs::metadata(&csv).map_or(0, |m| m.len()) < 1_000_000 {
        assert!(t0.elapsed() < Duration::from_secs(60), "no rows written after 60 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: kill sends a signal to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let st = child.wait().unwrap();
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert_eq!(st.code(), Some(130), "{err}");
    assert!(err.contains("interrupted after") && err.contains("holds the rows up to there"), "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.ends_with('\n'), "the last row is cut");
    let lines: Vec<&str> = text.lines().collect();
    let width = lines[0].split(',').count();
    assert!(lines.len() > 1000);
    for l in &lines[1..] {
        assert_eq!(l.split(',').count(), width, "{l}");
        assert!(l.split(',').all(|v| v.parse::<f64>().is_ok_and(f64::is_finite)), "{l}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The memory estimate a run prints is the scene's own: the coarsest aorta's cells and markers
/// as built, the grid's bytes per cell and the markers' per marker.
#[test]
fn the_budget_counts_the_cells_and_markers_the_build_makes() {
    use cusp::scene::fsi::Scene3d as _;
    let dir = repo().join("scenes");
    for (name, sets) in [("aorta-lc-rc.toml", vec![]), ("aorta-tricuspid.toml", vec!["aorta.wall_spacing=0.5".to_string()]), ("valve-in-tube.toml", vec![])] {
        let text = std::fs::read_to_string(dir.join(name)).unwrap();
        let s = cusp::scene::Scene::parse_with(&text, name, &dir, &sets).unwrap();
        let (b, cells, markers) = match &s {
            cusp::scene::Scene::Aorta(a) => {
                let dx = a.dx(Some("coarsest")).unwrap();
                let asm = a.build(dx).unwrap();
                (a.budget(dx).unwrap(), asm.ib.fluid().grid().cells() as f64, asm.ib.positions().len() as f64)
            }
            cusp::scene::Scene::Tube(t) => {
                let dx = t.dx(Some("coarsest")).unwrap();
                let asm = t.build(dx).unwrap();
                (t.budget(dx).unwrap(), asm.ib.fluid().grid().cells() as f64, asm.ib.positions().len() as f64)
            }
            _ => unreachable!(),
        };
        // The box is the build's (the same formula, sampled more coarsely for the aorta: a
        // cell layer at most); the markers within 5 % (the wall's face clearance drops a few
        // points, the valve's count is a fit within 5 % at N = 96 and 192).
        assert!((b.cells as f64 / cells - 1.0).abs() < 0.05, "{name}: {} cells estimated, {cells} built", b.cells);
        assert!((b.markers as f64 / markers - 1.0).abs() < 0.05, "{name}: {} markers estimated, {markers} built", b.markers);
    }
}

/// Start `cmd`, press Ctrl-C after `ms` milliseconds: it must stop within 5 s with exit 130; its
/// stderr.
fn ctrl_c_after(cmd: &mut Command, ms: u64) -> String {
    let mut child = cmd.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    std::thread::sleep(Duration::from_millis(ms));
    // SAFETY: kill sends a signal to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let t0 = Instant::now();
    let st = child.wait().unwrap();
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert_eq!(st.code(), Some(130), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(5), "took {:?} to stop", t0.elapsed());
    err
}

/// An svZeroD model whose kept states cannot fit, or whose step count cannot be counted, is
/// refused before it allocates (it used to abort in the allocator or overflow); a merely long
/// one runs with progress and stops cleanly on Ctrl-C.
#[test]
fn svzerod_runs_the_machine_cannot_hold_are_refused_and_long_ones_stop_on_ctrl_c() {
    let dir = std::env::temp_dir().join(format!("cusp-bounded-svzerod-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(repo().join("lpn/tests/svzerod_models/external_inlet_rcr.json")).unwrap()).unwrap();
    let with = |name: &str, pts: u64, cycles: u64, all: bool| {
        let mut m = base.clone();
        let sp = &mut m["simulation_parameters"];
        sp["number_of_time_pts_per_cardiac_cycle"] = pts.into();
        sp["number_of_cardiac_cycles"] = cycles.into();
        sp["output_all_cycles"] = all.into();
        let p = dir.join(name);
        std::fs::write(&p, serde_json::to_string(&m).unwrap()).unwrap();
        p.display().to_string()
    };
    let out = dir.join("out.csv").display().to_string();
    let huge = with("huge.json", 1_000_000_000_000, 3, false);
    refused(&["lpn", "run", &huge, "-o", &out], &["svZeroD run", "states of", "number_of_time_pts_per_cardiac_cycle 1000000000000"], 10.0);
    let uncountable = with("uncountable.json", 1_000_000_000_000, 1_000_000_000_000_000, false);
    refused(&["lpn", "run", &uncountable, "-o", &out], &["past the 2⁶³", "number_of_cardiac_cycles 1000000000000000"], 10.0);
    let all = with("all.json", 1001, 100_000_000_000, true);
    refused(&["lpn", "run", &all, "-o", &out], &["svZeroD run", "output_all_cycles true"], 10.0);

    let long = with("long.json", 1001, 1_000_000_000, false);
    let err = ctrl_c_after(Command::new(env!("CARGO_BIN_EXE_cusp")).args(["lpn", "run", &long, "-o", &out]), 2500);
    assert!(err.contains("stopped at time step") && err.contains("of 1000000000001"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The 0D scene at a nanosecond step: a CSV the disk cannot take is refused up front; without
/// output rows' worth of disk in question (a large output.every) it runs with progress and stops
/// cleanly on Ctrl-C, saying how far it got (exit 130).
#[test]
fn the_0d_scene_at_a_tiny_step_is_refused_or_stops_cleanly_on_ctrl_c() {
    let zero_d = scene("0d.toml");
    refused(&["run", &zero_d, "--set", "time.dt=1e-9", "--set", "output.every=1"], &["time.dt = 0.000000001 s", "more than the", "free in"], 10.0);
    let dir = std::env::temp_dir().join(format!("cusp-bounded-0d-{}", std::process::id()));
    let err = ctrl_c_after(Command::new(env!("CARGO_BIN_EXE_cusp")).args(["run", &zero_d, "--set", "time.dt=1e-9", "--set", "output.every=1000000", "-o"]).arg(&dir), 3000);
    assert!(err.contains("steps/s") && err.contains("interrupted: 0d: stopped at t = ") && err.contains("holds the rows up to there"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A scene's beat must be its circulation's period: a 1.0 s beat over the 0.8 s LV table (it
/// used to run 60 beats and report a cardiac output of 9.54 L/min) or the closed loop's 0.8 s
/// activation is refused with both periods and the model key; `time.period_unlike_model = true`
/// runs it anyway and says so.
#[test]
fn a_beat_unlike_the_circulations_period_is_refused_naming_both() {
    let (zero_d, closed, aorta) = (scene("0d.toml"), scene("0d-closed-loop.toml"), scene("aorta-lc-rc.toml"));
    let table = ["`time.period` = 1 s", "repeats every 0.8 s", "`lv_pressure.table`", "valid: time.period = 0.8", "time.period_unlike_model = true"];
    refused(&["run", &zero_d, "--set", "time.period=1.0"], &table, 10.0);
    refused(&["run", &aorta, "--set", "time.period=1.0", "--in-process"], &table, 10.0);
    refused(&["run", &closed, "--set", "time.period=0.6"], &["`time.period` = 0.6 s", "repeats every 0.8 s", "`ventricle.period`", "valid: time.period = 0.8"], 10.0);
    let o = cusp(&["run", &zero_d, "--set", "time.period=1.0", "--set", "time.period_unlike_model=true", "--set", "time.max_beats=3"], Duration::from_secs(120));
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    assert!(o.stderr.contains("warning:") && o.stderr.contains("repeats every 0.8 s") && o.stderr.contains("run as asked"), "{}", o.stderr);
}

/// `lpn run --dt` against the model's time features: a step longer than half the 0.1 s ramp (or
/// the 0.8 s table) is refused, naming each feature and a step that resolves them; a step with
/// fewer than 20 steps across the ramp runs with a warning that says so.
#[test]
fn an_lpn_step_that_cannot_resolve_the_models_features_is_refused_or_warned() {
    let model = repo().join("lpn/models/default_circulation.toml").display().to_string();
    refused(&["lpn", "run", &model, "--dt", "1", "-o", "out.csv"], &["--dt 1 s", "`startup_ramp.duration` = 0.1 s", "`lv_pressure.table` = 0.8 s", "fewer than 2 steps", "valid: --dt ≤ 0.005 s"], 10.0);
    refused(&["lpn", "run", &model, "--dt", "0.06", "-o", "out.csv"], &["--dt 0.06 s", "(`startup_ramp.duration` = 0.1 s, 1.7 steps) gets fewer than 2 steps", "valid: --dt ≤ 0.005 s"], 10.0);
    let o = cusp(&["lpn", "run", &model, "--dt", "0.02", "--duration", "0.8", "-o", "out.csv"], Duration::from_secs(60));
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let w = o.stderr.lines().find(|l| l.starts_with("warning:")).unwrap_or_else(|| panic!("no warning: {}", o.stderr));
    assert!(w.contains("only 5.0 steps across the start-up ramp") && w.contains("--dt ≤ 0.005 s"), "{w}");
    assert!(!o.stderr.contains("lv_pressure.table"), "the table has 40 steps a period: {}", o.stderr);
}

/// Snapshot times after the run's end are never written: said before the build (here a build
/// then refused for its size, so nothing runs).
#[test]
fn snapshot_times_after_the_runs_end_are_warned_before_the_build() {
    let o = cusp(&["run", &scene("valve-in-tube.toml"), "--set", "output.vtk_times=[0.00005, 0.3]", "--set", "tube.radius=1e4", "--beats", "0.0001", "--in-process"], Duration::from_secs(30));
    assert_eq!(o.code, Some(1), "{}", o.stderr);
    let w = o.stderr.lines().find(|l| l.starts_with("warning:")).unwrap_or_else(|| panic!("no warning: {}", o.stderr));
    assert!(w.contains("`output.vtk_times` 0.3 s come after the run's end at 0.00008 s") && !w.contains("0.00005"), "{w}");
}

/// The synthetic aorta at Δx = 0.2 cm written as STL and imported by a `[mesh]` scene with its
/// five slices, kept in `CARGO_TARGET_TMPDIR/mesh-scene/imported.toml` (BENCHMARKS.md measures
/// its memory from there).
fn mesh_scene() -> PathBuf {
    use cusp::vessel::{Aorta, AortaParams};
    let p = AortaParams::default();
    let a = Aorta::new(&p, &Aorta::suggest_grid(&p, 0.2).unwrap()).unwrap();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mesh-scene");
    std::fs::create_dir_all(&dir).unwrap();
    let s = a.surface(0.1);
    cusp::output::write_stl(dir.join("aorta.stl"), &s.points, &s.triangles).unwrap();
    let pl = a.placement();
    let col = |k: usize| [pl.rotation[0][k], pl.rotation[1][k], pl.rotation[2][k]];
    let v3 = |v: [f64; 3]| format!("[{:?}, {:?}, {:?}]", v[0], v[1], v[2]);
    let mut toml = format!(
        "# The synthetic aorta imported from aorta.stl (tests/bounded_inputs.rs writes both).\nkind = \"aorta\"\nname = \"imported\"\n[valve]\nvariant = \"tricuspid\"\n[grid]\nrung = \"coarsest\"\n\
         [time]\ndt = \"auto\"\ndt_estimate = \"power\"\nperiod = 0.8\nbeats = 1\n[circulation]\nmodel = \"{}\"\ntransport = \"in_process\"\n[fluid]\nupwind = 0.1\n\
         [mesh]\npath = \"aorta.stl\"\nbox_origin = {}\nbox_extent = {}\nannulus_centre = {}\nvalve_axis = {}\ncommissure_direction = {}\n",
        repo().join("lpn/models/default_circulation.toml").display(),
        v3(a.grid.origin),
        v3(a.grid.extent()),
        v3(pl.translation),
        v3(col(2)),
        v3(col(0)),
    );
    for sl in a.slices() {
        toml += &format!("[[mesh.slices]]\nname = \"{}\"\ncentre = {}\nnormal = {}\n", sl.name, v3(sl.centre), v3(sl.normal));
    }
    let path = dir.join("imported.toml");
    std::fs::write(&path, toml).unwrap();
    path
}

/// An imported-mesh scene's estimate counts the box and the wall points its build makes; a box
/// of 2·10⁴ cm a side (it used to abort after 6.3 GB) is refused before the mesh is read.
#[test]
fn an_imported_mesh_scene_is_budgeted_as_built_and_a_huge_box_refused() {
    use cusp::scene::fsi::Scene3d as _;
    let path = mesh_scene();
    let cusp::scene::Scene::Aorta(a) = cusp::scene::Scene::from_file(&path).unwrap() else { panic!("not an aorta scene") };
    let b = a.budget(0.2).unwrap();
    let asm = a.build(0.2).unwrap();
    let (cells, markers) = (asm.ib.fluid().grid().cells() as f64, asm.ib.positions().len() as f64);
    assert!((b.cells as f64 / cells - 1.0).abs() < 0.05, "{} cells estimated, {cells} built", b.cells);
    assert!((b.markers as f64 / markers - 1.0).abs() < 0.05, "{} markers estimated, {markers} built", b.markers);
    let p = path.display().to_string();
    refused(&["run", &p, "--set", "mesh.box_extent=[2e4, 2e4, 2e4]", "--beats", "0.0001"], &["needs about", "cells", "available"], 10.0);
}

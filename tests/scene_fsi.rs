//! The 3D scenes on tiny grids: strict files, what a scene builds, a short coupled run, and a
//! short run over Zenoh with its MCAP recording.
//!
//! Every run here is a few dozen steps on the coarsest rung (Δx = 0.2 cm); the whole file runs
//! in well under a minute on 2 cores.

use cusp::coupling::Scheme;
use cusp::scene::fsi::{self, rung_dx, DtChoice, RunOptions, Scene3d, Transport};
use cusp::scene::Scene;
use std::path::PathBuf;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn scene(name: &str) -> Scene {
    match Scene::from_file(&root().join("scenes").join(name)) {
        Ok(s) => s,
        Err(e) => panic!("{name}: {e}"),
    }
}

fn tiny_opts(steps: u64) -> RunOptions {
    RunOptions { dt: DtChoice::Auto { safety: 0.5, u_ref: 400.0, power: false }, period: 0.8, beats: 1.0, every: 1, metrics_every: 5, vtk_times: vec![], plots: false, progress: false, max_steps: Some(steps), coupling: Scheme::Explicit, checkpoint_every: None, resume: false, policy: Default::default(), circulation_start: None }
}

/// The valve-in-tube scene at Δx = 0.2 with `set` applied, circulation in process: its summary
/// and the inlet flow q_lv of every CSV row (the output directory is removed afterwards).
fn tube_run(set: &[String], opts: &RunOptions, tag: &str) -> (fsi::FsiSummary, Vec<f64>) {
    let path = root().join("scenes").join("valve-in-tube.toml");
    let Scene::Tube(s) = Scene::from_file_with(&path, set).unwrap() else { panic!() };
    let mut a = s.build_with::<f64>(0.2).unwrap();
    let d = lpn::scratch::ScratchDir::new(&format!("scene-{tag}"));
    let sum = fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, false, None, opts, Some(&d)).unwrap();
    let csv = std::fs::read_to_string(d.join("pressures_flows.csv")).unwrap();
    let mut lines = csv.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "q_lv_ml_s").unwrap();
    let q: Vec<f64> = lines.map(|l| l.split(',').nth(col).unwrap().parse().unwrap()).collect();
    (sum, q)
}

#[test]
fn shipped_scenes_parse_with_their_kinds_and_variants() {
    use cusp::valve::Variant;
    for (file, v) in [
        ("aorta-tricuspid.toml", Variant::Tricuspid),
        ("aorta-lc-rc.toml", Variant::FusedLcRc),
        ("aorta-rc-nc.toml", Variant::FusedRcNc),
        ("aorta-nc-lc.toml", Variant::FusedNcLc),
    ] {
        match scene(file) {
            Scene::Aorta(s) => {
                assert_eq!(s.valve.variant, v, "{file}");
                assert_eq!(s.circulation.transport, Transport::Zenoh, "{file}: the default transport is a separate process");
                assert_eq!(s.dx(None).unwrap(), 0.2);
            }
            other => panic!("{file} is not an aorta scene: {other:?}"),
        }
    }
    assert!(matches!(scene("valve-in-tube.toml"), Scene::Tube(_)));
    assert!(matches!(scene("0d.toml"), Scene::ZeroD(_)));
}

#[test]
fn unknown_keys_are_errors_that_list_the_valid_keys() {
    let text = std::fs::read_to_string(root().join("scenes/aorta-tricuspid.toml")).unwrap();
    let bad = text.replace("beats = 1", "beats = 1\nbeat = 2");
    let e = Scene::parse(&bad, "bad.toml", &root().join("scenes")).unwrap_err().to_string();
    assert!(e.contains("beat") && e.contains("period") && e.contains("dt_safety"), "{e}");
    let bad = text.replace("[aorta]", "[aorta]\nsinus_diameter = 3.2");
    let e = Scene::parse(&bad, "bad.toml", &root().join("scenes")).unwrap_err().to_string();
    assert!(e.contains("sinus_diameter") && e.contains("sinus_radius"), "{e}");
    let bad = text.replace("rung = \"coarsest\"", "rung = \"0.3\"");
    let e = Scene::parse(&bad, "bad.toml", &root().join("scenes")).unwrap_err().to_string();
    assert!(e.contains("0.3") && e.contains("coarsest (0.2)") && e.contains("finest (0.0375)"), "{e}");
    let bad = text.replace("kind = \"aorta\"", "kind = \"aortic\"");
    let e = Scene::parse(&bad, "bad.toml", &root().join("scenes")).unwrap_err().to_string();
    assert!(e.contains("0d, aorta, tube"), "{e}");
}

#[test]
fn resolution_ladder_by_name_and_by_dx() {
    for (n, d) in [("coarsest", 0.2), ("coarse", 0.1), ("medium", 0.075), ("fine", 0.05), ("finest", 0.0375)] {
        assert_eq!(rung_dx(n).unwrap(), d);
        assert_eq!(rung_dx(&d.to_string()).unwrap(), d);
    }
    assert!(rung_dx("0.15").is_err());
    assert!(rung_dx("huge").is_err());
}

#[test]
fn aorta_scene_builds_what_it_names_and_the_vessel_is_watertight() {
    let Scene::Aorta(s) = scene("aorta-lc-rc.toml") else { panic!() };
    let a = s.build(0.2).unwrap();
    let names = a.ib.model().names().to_vec();
    assert_eq!(names.len(), 3, "wall, leaflets, scaffold and nothing else: {names:?}");
    assert_eq!(names[0], "aorta");
    assert!(names[1].contains("fused_lc_rc") || names[1].contains("valve"), "{names:?}");
    assert!(names[2].starts_with("scaffold"), "{names:?}");
    let f = a.ib.fluid();
    let ports = f.ports();
    assert_eq!(ports.iter().map(|p| p.0.as_str()).collect::<Vec<_>>(), ["lv", "aorta"]);
    // Watertight: both crossings found (ports on x+ and z+ with faces), the interior fill
    // succeeded (mask set, interior cells present and fewer than half the box).
    let b = f.boundary();
    for (q, side) in [(0, "x+"), (1, "z+")] {
        let p = &b.patches()[b.port_patch(q).unwrap()];
        assert_eq!(p.side.name(), side);
        // Inlet (r = 1.1 cm) ≈ 3.8 cm², outlet (r = 1.45 cm) ≈ 6.6 cm²; at h = 0.2 the face
        // count is the disk area / h² to within the boundary cells (±25 %).
        let area = p.count as f64 * 0.04;
        let exact = if q == 0 { std::f64::consts::PI * 1.1f64.powi(2) } else { std::f64::consts::PI * 1.45f64.powi(2) };
        assert!((area / exact - 1.0).abs() < 0.25, "port {q}: {area} cm² against {exact} cm²");
    }
    let mask = f.interior_mask().expect("interior mask set");
    let inside = mask.iter().filter(|&&m| m).count();
    assert!(inside > 1000 && inside < mask.len() / 2, "{inside} of {}", mask.len());
    assert_eq!(a.slices.len(), 5);
    assert_eq!(a.probes.len(), 2);
    // Penalised wall: no wall structure at all.
    let text = std::fs::read_to_string(root().join("scenes/aorta-lc-rc.toml")).unwrap().replace("wall = \"targets\"", "wall = \"penalty\"");
    let Scene::Aorta(p) = Scene::parse(&text, "penalty.toml", &root().join("scenes")).unwrap() else { panic!() };
    let a = p.build(0.2).unwrap();
    assert_eq!(a.ib.model().names().len(), 2, "{:?}", a.ib.model().names());
    // The wall's face clearance: a wider one drops more of the wall's rim, a bad one is refused
    // by name.
    let wall_points = |c: &str| {
        let t = std::fs::read_to_string(root().join("scenes/aorta-lc-rc.toml")).unwrap().replace("wall_face_clearance = 0.5", &format!("wall_face_clearance = {c}"));
        Scene::parse(&t, "clearance.toml", &root().join("scenes")).and_then(|sc| {
            let Scene::Aorta(s) = sc else { panic!() };
            s.build(0.2).map(|a| a.ib.model().range(0).len())
        })
    };
    let (quarter, one) = (wall_points("0.25").unwrap(), wall_points("1.0").unwrap());
    assert!(one < quarter, "clearance Δx keeps {one} wall points, Δx/4 {quarter}");
    let e = wall_points("3.0").unwrap_err().to_string();
    assert!(e.contains("wall_face_clearance") && e.contains("[0, 2.5]"), "{e}");
}

#[test]
fn tube_scene_short_coupled_run_in_process() {
    let Scene::Tube(s) = scene("valve-in-tube.toml") else { panic!() };
    let mut a = s.build(0.2).unwrap();
    assert_eq!(a.ib.model().names().len(), 3);
    let dir = lpn::scratch::ScratchDir::new("scene-tube");
    let steps = 12;
    // A summary period of 4e-5 s (about 4.5 steps): beats 1 and 2 are complete, and the
    // summary must say it uses the last complete one (the t = 0 state opens beat 1).
    let opts = RunOptions { period: 4e-5, beats: 3.0, ..tiny_opts(steps) };
    let sum = fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, true, None, &opts, Some(&dir)).unwrap();
    assert_eq!(sum.steps, steps);
    assert_eq!(sum.beat_used, "beat 2 (complete)", "{sum}");
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["steps"].as_u64(), Some(steps));
    assert!(json["cells"].as_u64().unwrap_or(0) > 0 && json["markers"].as_u64().unwrap_or(0) > 0, "{json}");
    assert!(sum.dt > 0.0 && sum.dt <= 0.5 * sum.dt_ib_estimate * (1.0 + 1e-9), "dt {} against the IB estimate {}", sum.dt, sum.dt_ib_estimate);
    // The viscous limit ρh²/(12μ) with the defaults ρ = 1, μ = 0.04 at h = 0.2 (the box may not
    // change h), and the summary names the limit that set Δt: the valve's stiffness here.
    assert!((sum.dt_viscous - 0.04 / (12.0 * 0.04)).abs() < 1e-15, "{}", sum.dt_viscous);
    assert_eq!(sum.dt_limit, "IB stiffness");
    assert!(sum.dt_cfl > sum.dt_ib_estimate && sum.dt_viscous > sum.dt_ib_estimate);
    let csv = std::fs::read_to_string(dir.join("pressures_flows.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len() as u64, 1 + steps, "header + one row per step");
    for l in &lines[1..] {
        for v in l.split(',') {
            let x: f64 = v.trim().parse().unwrap();
            assert!(x.is_finite(), "{l}");
        }
    }
    // Target excursions: one column per structure with targets; the last row is max |X − X_t|
    // of the final positions, recomputed here independently.
    let header: Vec<&str> = lines[0].split(',').map(str::trim).collect();
    let last: Vec<f64> = lines[lines.len() - 1].split(',').map(|v| v.trim().parse().unwrap()).collect();
    let model = a.ib.model();
    assert_eq!(sum.max_target_excursion.len(), 3, "{:?}", sum.max_target_excursion);
    for (s_idx, (name, worst, _)) in sum.max_target_excursion.iter().enumerate() {
        let col = header.iter().position(|h| *h == format!("excursion_{name}_cm")).unwrap_or_else(|| panic!("no column for {name}: {header:?}"));
        let r = model.range(s_idx);
        let x = a.ib.positions();
        let now = model.targets().iter().filter(|t| r.contains(&(t.point as usize))).map(|t| {
            let p = x[t.point as usize];
            ((p[0] - t.position[0]).powi(2) + (p[1] - t.position[1]).powi(2) + (p[2] - t.position[2]).powi(2)).sqrt()
        });
        let now = now.fold(0.0f64, f64::max);
        assert!((last[col] - now).abs() <= 1e-12 * now.max(1e-300) + 1e-300, "{name}: CSV {} against {now}", last[col]);
        // Twelve steps move nothing by more than a small fraction of h = 0.2 cm.
        assert!(*worst >= now && *worst < 0.01, "{name}: worst {worst}, now {now}");
    }
    // The shortest fibre per structure with links (the valve's leaflets): its L/R, recomputed
    // here from the final positions, in the CSV's last row and in the summary.
    assert_eq!(sum.shortest_fibre.len(), 1, "{:?}", sum.shortest_fibre);
    let (name, m, k, collapsed) = &sum.shortest_fibre[0];
    let s_idx = model.names().iter().position(|n| n == name).unwrap();
    let r = model.range(s_idx);
    let x = a.ib.positions();
    let mine: Vec<_> = model.links().iter().filter(|l| r.contains(&(l.a as usize))).collect();
    let ratio = |l: &cusp::structure::Link| {
        let (p, q) = (x[l.a as usize], x[l.b as usize]);
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt() / l.rest_length
    };
    let want = mine.iter().map(|l| ratio(l)).fold(f64::INFINITY, f64::min);
    assert_eq!(m.to_bits(), want.to_bits(), "{name}: shortest {m} against {want}");
    assert_eq!(ratio(mine[*k]).to_bits(), want.to_bits());
    assert_eq!(*collapsed, mine.iter().filter(|l| ratio(l) < 0.3).count());
    // twelve steps from the open valve: no row collapsed (the open valve's slackest link is ~0.7)
    assert!(*m > 0.5 && *collapsed == 0, "{:?}", sum.shortest_fibre);
    let col = header.iter().position(|h| *h == format!("shortest_fibre_{name}")).unwrap_or_else(|| panic!("no fibre column: {header:?}"));
    assert_eq!(last[col].to_bits(), want.to_bits());
    assert!(sum.to_string().contains(&format!("{name} {m:.3} (link {k}), 0 below 0.3")), "{sum}");
    let rec = cusp::coupling::read_recording(dir.join("exchanges.mcap")).unwrap();
    assert!(rec.complete);
    // hello-free in process: initialize + one advance per step.
    assert_eq!(rec.exchanges().count() as u64, 1 + steps);
}

#[cfg(feature = "bus")]
#[test]
fn cusp_run_over_zenoh_writes_a_complete_mcap() {
    let dir = lpn::scratch::ScratchDir::new("scene-zenoh");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cusp"))
        .args(["run", "scenes/valve-in-tube.toml", "--beats", "0.0002", "--quiet", "-o"])
        .arg(&dir)
        .current_dir(root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("separate process"), "the circulation must run in another process: {stderr}");
    let rec = cusp::coupling::read_recording(dir.join("exchanges.mcap")).unwrap();
    assert!(rec.complete, "MCAP footer missing");
    assert_eq!(rec.metadata.get("transport").map(String::as_str), Some("zenoh"));
    let csv = std::fs::read_to_string(dir.join("pressures_flows.csv")).unwrap();
    let rows = csv.lines().filter(|l| !l.starts_with('#')).count() as u64 - 1;
    let summary = std::fs::read_to_string(dir.join("summary.txt")).unwrap();
    let steps: u64 = summary.split(": ").nth(1).and_then(|s| s.split(' ').next()).and_then(|s| s.parse().ok()).unwrap();
    assert!(rows >= steps / 10, "{rows} rows for {steps} steps");
    assert_eq!(rec.exchanges().count() as u64, 2 + steps, "initialize + one advance per step + the final checkpoint's save, every one recorded");
    // The final checkpoint's save: the last exchange, or the one just before a last step that
    // was shortened to land on the run's end (the checkpoint then holds the state before that
    // step, so a resume with more beats takes the full step instead; `scene::dt_policy`).
    let kinds: Vec<&str> = rec.exchanges().map(|(q, _)| q.message.kind()).collect();
    assert!(kinds.ends_with(&["save"]) || kinds.ends_with(&["save", "step"]), "{:?}", &kinds[kinds.len().saturating_sub(3)..]);
    assert!(dir.join("checkpoint.bin").exists(), "a run writes a checkpoint at its end by default");
}

/// A step far past the stability limit (10× the tube's IB estimate, fixed) stops the run with
/// the instability error, and the state that tripped it is written next to the outputs for
/// ParaView; the error names both files.
#[test]
fn a_run_that_blows_up_leaves_the_state_that_did_it() {
    let Scene::Tube(s) = scene("valve-in-tube.toml") else { panic!() };
    let mut a = s.build_with::<f64>(0.2).unwrap();
    let est = a.ib.stable_dt().unwrap().dt;
    let d = lpn::scratch::ScratchDir::new("scene-blowup");
    let opts = RunOptions { dt: DtChoice::Fixed(10.0 * est), ..tiny_opts(400) };
    let e = fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, false, None, &opts, Some(&d)).unwrap_err().to_string();
    assert!(e.contains("unstable") || e.contains("marker"), "{e}");
    // Legacy VTK for both (named .vtk so that ParaView picks the legacy reader); the
    // structures with their links as lines.
    for (f, magic) in [("failure_fluid.vtk", &b"DATASET STRUCTURED_POINTS"[..]), ("failure_structures.vtk", &b"DATASET POLYDATA\nPOINTS"[..]), ("failure_structures.vtk", &b"\nLINES "[..])] {
        assert!(e.contains(f), "the error does not name {f}: {e}");
        let bytes = std::fs::read(d.join(f)).unwrap();
        assert!(bytes.windows(magic.len()).any(|w| w == magic), "{f} is not the VTK file it should be");
    }
}

/// A fixed `time.dt` above the a-priori IB bound is allowed (the bound is conservative) but
/// warned about before the run starts, with the ratio; at or below it, no warning.
#[test]
fn a_fixed_dt_above_the_ib_bound_is_warned_about() {
    let Scene::Tube(s) = scene("valve-in-tube.toml") else { panic!() };
    let mut a = s.build_with::<f64>(0.2).unwrap();
    let bound = a.ib.stable_dt().unwrap().dt;
    assert!(fsi::fixed_dt_warning(DtChoice::Fixed(bound), bound).is_none());
    assert!(fsi::fixed_dt_warning(DtChoice::Auto { safety: 0.5, u_ref: 400.0, power: false }, bound).is_none());
    let w = fsi::fixed_dt_warning(DtChoice::Fixed(1.5 * bound), bound).unwrap();
    assert!(w.starts_with("warning:") && w.contains("1.50×") && w.contains("instability error"), "{w}");
    let d = lpn::scratch::ScratchDir::new("scene-fixed-dt");
    let dt = format!("time.dt={:e}", 1.2 * bound);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cusp"))
        .args(["run", "scenes/valve-in-tube.toml", "--quiet", "--in-process", "--rung", "0.2", "--beats", "0.0002", "--set", &dt, "-o"])
        .arg(&*d)
        .current_dir(root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("warning: the fixed time.dt") && stderr.contains("1.20×"), "{stderr}");
}

/// `cusp run --resume` over Zenoh: a run of 11 steps with a checkpoint after every step (the
/// circulation in a separate `cusp lpn serve` saved each time), then resumed with `--beats`
/// doubled, writes the same pressures_flows.csv as one uninterrupted 22-step run; the resume
/// restores a fresh circulation process to the snapshot.
#[cfg(feature = "bus")]
#[test]
fn cusp_run_resumes_over_zenoh_from_its_checkpoint() {
    let run = |extra: &[&str], d: &std::path::Path| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_cusp")).args(["run", "scenes/valve-in-tube.toml", "--quiet", "-o"]).arg(d).args(extra).current_dir(root()).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "cusp run {extra:?}: {stderr}");
        stderr
    };
    let dir = |tag: &str| lpn::scratch::ScratchDir::new(&format!("scene-resume-{tag}"));
    let (d1, d2) = (dir("straight"), dir("resumed"));
    run(&["--beats", "0.0004", "--checkpoint-every", "0"], &d1);
    assert!(!d1.join("checkpoint.bin").exists());
    run(&["--beats", "0.0002", "--checkpoint-every", "1e-9"], &d2);
    let stderr = run(&["--beats", "0.0004", "--checkpoint-every", "1e-9", "--resume"], &d2);
    assert!(stderr.contains("resumed from") && stderr.contains("separate process"), "{stderr}");
    let (a, b) = (std::fs::read_to_string(d1.join("pressures_flows.csv")).unwrap(), std::fs::read_to_string(d2.join("pressures_flows.csv")).unwrap());
    assert!(a == b, "pressures_flows.csv differs:\n{a}\n---\n{b}");
    let rec = cusp::coupling::read_recording(d2.join("exchanges.mcap")).unwrap();
    assert!(rec.complete && rec.metadata.get("transport").map(String::as_str) == Some("zenoh"));
}

/// `[fluid] precision = "f32"`: the same tube run with grid fields in f32 reports f32 and follows
/// the f64 run to well within the discretisation error. Tolerances: the f32 pressure solve stops
/// at a relative residual of 100 ε₃₂ ≈ 1.2·10⁻⁵ (against 10⁻⁷ in f64), so over a dozen steps the
/// port flows may differ by about that fraction of their size; 10⁻³ of the largest |q| leaves
/// room for the accumulation and still fails for any mix-up of fields (which is O(1)). Markers
/// move ≈ 10⁻⁴ cm in these steps; they must agree to 10⁻⁷ cm.
#[test]
fn tube_scene_in_f32_follows_f64() {
    let Scene::Tube(s) = scene("valve-in-tube.toml") else { panic!() };
    let steps = 12;
    let opts = tiny_opts(steps);
    let mut a64 = s.build_with::<f64>(0.2).unwrap();
    let mut a32 = s.build_with::<f32>(0.2).unwrap();
    let d64 = lpn::scratch::ScratchDir::new("scene-f64");
    let d32 = lpn::scratch::ScratchDir::new("scene-f32");
    let s64 = fsi::run_coupled(&mut a64, &s.model_path(), Transport::InProcess, false, None, &opts, Some(&d64)).unwrap();
    let s32 = fsi::run_coupled(&mut a32, &s.model_path(), Transport::InProcess, false, None, &opts, Some(&d32)).unwrap();
    assert_eq!((s64.precision.as_str(), s32.precision.as_str()), ("f64", "f32"));
    assert_eq!(s64.dt, s32.dt, "the Δt estimate does not depend on the field type at this size");
    let q = |d: &std::path::Path| -> Vec<f64> {
        let csv = std::fs::read_to_string(d.join("pressures_flows.csv")).unwrap();
        let mut lines = csv.lines().filter(|l| !l.starts_with('#'));
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = header.iter().position(|h| *h == "q_lv_ml_s").unwrap();
        lines.map(|l| l.split(',').nth(col).unwrap().parse().unwrap()).collect()
    };
    let (q64, q32) = (q(&d64), q(&d32));
    assert_eq!(q64.len() as u64, steps);
    let scale = q64.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 0.0);
    let diff = q64.iter().zip(&q32).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(diff <= 1e-3 * scale, "q_lv: f32 and f64 differ by {diff:e} ml/s (max |q| {scale:e})");
    let dx = a64.ib.positions().iter().zip(a32.ib.positions()).fold(0.0f64, |m, (p, r)| m.max((0..3).map(|k| (p[k] - r[k]).abs()).fold(0.0, f64::max)));
    assert!(dx < 1e-7, "markers differ by {dx:e} cm");
    eprintln!("f32 against f64 over {steps} steps: q_lv differs by {diff:e} of max |q| {scale:e} ml/s; markers by {dx:e} cm");
}

/// `[fluid] penalty_rate` holds η/ρ fixed in physical units. Set to ¼/Δt of the run's own Δt it
/// is the paper's penalty (the per-step factor differs from ¼ by round-off only), so the flows
/// agree to 1e-9 of their size; at ½/Δt the penalties are twice as strong and the flows move by
/// more than 1e-4 of their size (the key acts). The summary names which strength was used.
#[test]
fn fixed_penalty_rate_at_the_runs_dt_is_the_papers_penalty() {
    let path = root().join("scenes").join("valve-in-tube.toml");
    let steps = 12;
    let opts = tiny_opts(steps);
    let run = |set: &[String], tag: &str| tube_run(set, &opts, &format!("rate-{tag}"));
    let (paper, q0) = run(&[], "paper");
    assert!(paper.penalty.contains("the paper"), "{}", paper.penalty);
    let same = format!("fluid.penalty_rate={:?}", 0.25 / paper.dt);
    let (fixed, q1) = run(&[same], "same");
    assert!(fixed.penalty.contains("fixed"), "{}", fixed.penalty);
    assert_eq!(fixed.dt, paper.dt);
    let scale = q0.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(scale > 0.0 && q0.len() as u64 == steps && q1.len() == q0.len());
    let diff = |a: &[f64], b: &[f64]| a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(diff(&q0, &q1) <= 1e-9 * scale, "fixed rate ¼/Δt differs from the paper by {:e} of {scale:e}", diff(&q0, &q1));
    let (_, q2) = run(&[format!("fluid.penalty_rate={:?}", 0.5 / paper.dt)], "double");
    assert!(diff(&q0, &q2) > 1e-4 * scale, "twice the penalty changed q by only {:e} of {scale:e}", diff(&q0, &q2));
    // A rate that makes the first step unstable is refused with the penalty named.
    let Scene::Tube(s) = Scene::from_file_with(&path, &[format!("fluid.penalty_rate={:?}", 3.0 / paper.dt)]).unwrap() else { panic!() };
    let mut a = s.build_with::<f64>(0.2).unwrap();
    let err = fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, false, None, &opts, None).unwrap_err().to_string();
    assert!(err.contains("penalty") && err.contains("largest stable dt"), "{err}");
}

/// `[fluid] pressure_rtol` is the pressure solve's stopping residual, and the summary counts the
/// solve's CG iterations: a tighter tolerance takes more of them, a looser one fewer, and the
/// flows move by no more than the looser tolerance allows (1e-3 of their size for a relative
/// residual of 1e-5 over 12 steps from rest; measured 3.5e-4). Out-of-range values are refused
/// by name.
#[test]
fn pressure_rtol_sets_the_solve_and_the_summary_counts_its_iterations() {
    let path = root().join("scenes").join("valve-in-tube.toml");
    let steps = 12;
    let opts = tiny_opts(steps);
    let run = |set: &[String], tag: &str| tube_run(set, &opts, &format!("rtol-{tag}"));
    let (base, q0) = run(&[], "default");
    let (tight, _) = run(&["fluid.pressure_rtol=1e-10".to_string()], "tight");
    let (loose, q1) = run(&["fluid.pressure_rtol=1e-5".to_string()], "loose");
    let its = |s: &fsi::FsiSummary| s.pressure_iterations;
    assert!(its(&base) > 0 && base.pressure_max_iterations as u64 <= its(&base), "{base:?}");
    assert!(its(&tight) > its(&base) && its(&loose) < its(&base), "CG iterations: 1e-10 {}, 1e-7 {}, 1e-5 {}", its(&tight), its(&base), its(&loose));
    assert!(base.pressure_seconds > 0.0 && base.pressure_seconds <= base.times.fluid);
    assert!(base.to_string().contains("CG iterations per solve"), "{base}");
    // The divergence the solve leaves follows its tolerance: ∇·u = −Δt r/(ρh²) exactly, so
    // max|∇·u|Δt ≤ rtol·‖b‖₂·Δt²/(ρh²), and ‖b‖ holds the port pressures' 2P terms (a relative
    // residual is a pressure-scaled absolute one). Measured here: 1.1e-14, 1.2e-11, 1.6e-9 at
    // rtol 1e-10, 1e-7, 1e-5 (1.1–1.6·10⁻⁴ × rtol). Bound: 10⁻³ × rtol.
    let div = |s: &fsi::FsiSummary| s.max_divergence_dt;
    for (s, r) in [(&tight, 1e-10), (&base, 1e-7), (&loose, 1e-5)] {
        assert!(div(s) > 0.0 && div(s) < 1e-3 * r, "rtol {r:e}: max |div u| dt {:e}", div(s));
    }
    assert!(div(&tight) < div(&base) && div(&base) < div(&loose), "max |div u| dt: 1e-10 {:e}, 1e-7 {:e}, 1e-5 {:e}", div(&tight), div(&base), div(&loose));
    let scale = q0.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = q0.iter().zip(&q1).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(scale > 0.0 && diff <= 1e-3 * scale, "rtol 1e-5 moved q by {diff:e} of {scale:e}");
    eprintln!("pressure solve, {steps} steps: CG iterations 1e-10 {} / 1e-7 {} / 1e-5 {}; max |div u| dt {:e} / {:e} / {:e}; q moved by {:e} of its size at 1e-5", its(&tight), its(&base), its(&loose), div(&tight), div(&base), div(&loose), diff / scale);
    for bad in ["0.5", "0.0", "1e-13", "nan"] {
        let Scene::Tube(s) = Scene::from_file_with(&path, &[format!("fluid.pressure_rtol={bad}")]).unwrap() else { panic!() };
        let err = s.build_with::<f64>(0.2).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("pressure_rtol") && err.contains("[1e-12, 1e-3]"), "{bad}: {err}");
    }
}

/// A rollback of the 3D side repeats a step bitwise: save, step with one set of port
/// pressures, restore, step with another, restore, and step with the first again. The implicit
/// coupling relies on exactly this.
#[test]
fn a_restored_3d_state_repeats_its_step_bitwise() {
    let Scene::Tube(s) = scene("valve-in-tube.toml") else { panic!() };
    let mut a = s.build_with::<f64>(0.2).unwrap();
    let dt = 2e-5;
    let ports = a.ib.fluid().ports().len();
    let set = |a: &mut fsi::Assembly<f64>, p: f64| {
        for i in 0..ports {
            a.ib.fluid_mut().try_set_port_pressure(i, p * (i + 1) as f64).unwrap();
        }
    };
    for _ in 0..3 {
        set(&mut a, 500.0);
        a.ib.step(dt).unwrap();
    }
    let snap = a.ib.save();
    let state = |a: &fsi::Assembly<f64>| (a.ib.fluid().velocity().c.clone(), a.ib.fluid().pressure().v.clone(), a.ib.positions().to_vec(), a.ib.fluid().time_ns(), a.ib.fluid().step_count());
    let run2 = |a: &mut fsi::Assembly<f64>, p: f64| {
        for _ in 0..2 {
            set(a, p);
            a.ib.step(dt).unwrap();
        }
    };
    run2(&mut a, 1000.0);
    let first = state(&a);
    a.ib.restore(&snap).unwrap();
    run2(&mut a, 3000.0);
    let other = state(&a);
    assert_ne!(first.0, other.0, "different port pressures must give a different flow");
    a.ib.restore(&snap).unwrap();
    assert_eq!(a.ib.fluid().step_count(), 3);
    run2(&mut a, 1000.0);
    let again = state(&a);
    assert!(first == again, "the repeated steps differ from the first ones");
    // A repeated step of the same Δt from the same state, with only the port pressures set
    // (as the implicit coupling does), reuses the last step's structure half — and is still
    // bitwise the full step.
    a.ib.restore(&snap).unwrap();
    for i in 0..ports {
        a.ib.try_set_port_pressure(i, 3000.0 * (i + 1) as f64).unwrap();
    }
    let full = a.ib.step(dt).unwrap();
    let one = state(&a);
    a.ib.restore(&snap).unwrap();
    for i in 0..ports {
        a.ib.try_set_port_pressure(i, 1000.0 * (i + 1) as f64).unwrap();
    }
    a.ib.step(dt).unwrap();
    a.ib.restore(&snap).unwrap();
    for i in 0..ports {
        a.ib.try_set_port_pressure(i, 3000.0 * (i + 1) as f64).unwrap();
    }
    let reused = a.ib.step(dt).unwrap();
    assert!(full.times.spread > 0.0 && reused.times.spread == 0.0 && reused.times.forces == 0.0, "the repeat did not reuse the structure half: {:?}", reused.times);
    assert_eq!(reused.max_force, full.max_force);
    assert!(state(&a) == one, "the reused step differs from the full one");
    // save_into reuses an older snapshot's buffers and then restores like a fresh save.
    let mut reused_snap = snap;
    a.ib.save_into(&mut reused_snap).unwrap();
    let fresh = a.ib.save();
    a.ib.step(dt).unwrap();
    let next = state(&a);
    a.ib.restore(&reused_snap).unwrap();
    assert!(state(&a) == one, "save_into did not capture the state");
    a.ib.step(dt).unwrap();
    assert!(state(&a) == next, "a step from the save_into snapshot differs");
    a.ib.restore(&fresh).unwrap();
    assert!(state(&a) == one);
}

/// The implicit 3D–0D coupling: within every step the pressures the 3D side used and the ones
/// the circulation returned for its flows agree to the tolerance (0.1 dyn/cm² + 1e-9 ‖p‖),
/// which takes more than one try per step; the explicit scheme's last pair differs by the
/// one-step lag, far more than that. Both schemes give nearly the same flow over these few
/// steps (within 5 % of its size: the lag is one 2e-5 s step).
#[test]
fn implicit_coupling_agrees_within_each_step() {
    let Scene::Tube(s) = scene("valve-in-tube.toml") else { panic!() };
    let steps = 12;
    let run = |coupling: Scheme, tag: &str| {
        let mut a = s.build_with::<f64>(0.2).unwrap();
        let d = lpn::scratch::ScratchDir::new(&format!("scene-coupling-{tag}"));
        let opts = RunOptions { coupling, ..tiny_opts(steps) };
        let sum = fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, false, None, &opts, Some(&d)).unwrap();
        let csv = std::fs::read_to_string(d.join("pressures_flows.csv")).unwrap();
        let mut lines = csv.lines().filter(|l| !l.starts_with('#'));
        let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
        let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
        // The circulation's last answer against what the 3D side used in the last step (dyn/cm²).
        let used = a.ib.fluid().port_pressures();
        let names: Vec<String> = a.ib.fluid().ports().into_iter().map(|(n, _)| n).collect();
        let last = rows.last().unwrap();
        let gap = names.iter().zip(&used).fold(0.0f64, |m, (n, u)| {
            let c = header.iter().position(|h| *h == format!("p_{n}_mmHg")).unwrap();
            m.max((last[c] * lpn::units::MMHG - u).abs())
        });
        let cq = header.iter().position(|h| h == "q_lv_ml_s").unwrap();
        (sum, gap, rows.iter().map(|r| r[cq]).collect::<Vec<f64>>(), used)
    };
    let (se, gap_e, qe, _) = run(Scheme::Explicit, "explicit");
    let (si, gap_i, qi, used_i) = run(Scheme::Implicit(fsi::implicit_3d()), "implicit");
    assert_eq!((se.coupling.as_str(), si.coupling.as_str()), ("explicit", "implicit"));
    assert_eq!(se.coupling_tries, steps);
    assert!(si.coupling_tries > steps && si.coupling_max_tries >= 2 && si.coupling_max_tries < 50, "tries {} in {steps} steps, at most {}", si.coupling_tries, si.coupling_max_tries);
    let tol = 0.1 + 1e-9 * used_i.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(gap_i <= tol, "implicit: the 3D side used pressures {gap_i:e} dyn/cm² away from the circulation's (tolerance {tol:e})");
    assert!(gap_e > 100.0 * tol, "explicit: the one-step lag is only {gap_e:e} dyn/cm²");
    let scale = qe.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = qe.iter().zip(&qi).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(scale > 0.0 && diff > 0.0 && diff < 0.05 * scale, "implicit against explicit q: {diff:e} of {scale:e}");
    eprintln!("implicit: {} tries for {steps} steps (max {}), last gap {gap_i:e} dyn/cm²; explicit lag {gap_e:e} dyn/cm²; q differs by {diff:e} of {scale:e} ml/s", si.coupling_tries, si.coupling_max_tries);
}

/// Checkpoints (`scene::checkpoint`): a run stopped after 11 of 23 steps and resumed from its
/// checkpoint writes what the uninterrupted run writes — both CSV tables and the I1/I2/IR table
/// byte for byte, the same summary numbers — and its recording, with the checkpoint's `save`
/// and the resume's `restore` in it, replays to bitwise the same pressures. Rows are every 3
/// steps and slices every 5, so the first segment's extra end-of-run rows (step 11) must be
/// dropped on resume; every value is compared exactly, because the resumed run repeats the
/// same floating-point operations on the same bits.
#[test]
fn a_resumed_run_writes_what_the_uninterrupted_run_writes() {
    let Scene::Tube(s) = scene("valve-in-tube.toml") else { panic!() };
    let dir = |tag: &str| lpn::scratch::ScratchDir::new(&format!("scene-ckpt-{tag}"));
    let base = RunOptions { every: 3, metrics_every: 5, ..tiny_opts(23) };
    let go = |opts: &RunOptions, d: &std::path::Path| {
        let mut a = s.build_with::<f64>(0.2).unwrap();
        fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, true, None, opts, Some(d))
    };
    let (d1, d2) = (dir("straight"), dir("resumed"));
    let straight = go(&base, &d1).unwrap();
    assert!(!d1.join("checkpoint.bin").exists(), "checkpoint_every = None writes none");
    let first = go(&RunOptions { max_steps: Some(11), checkpoint_every: Some(1e9), ..base.clone() }, &d2).unwrap();
    assert_eq!((first.steps, first.resumed), (11, 0));
    let rows_first = std::fs::read_to_string(d2.join("pressures_flows.csv")).unwrap().lines().count();
    assert_eq!(rows_first, 1 + 3 + 1, "header, steps 3/6/9 and the end row of step 11");
    let resumed = go(&RunOptions { checkpoint_every: Some(1e9), resume: true, ..base.clone() }, &d2).unwrap();
    assert_eq!((resumed.steps, resumed.resumed), (23, 1));
    for f in ["pressures_flows.csv", "slice_integrals.csv", "slice_metrics.csv"] {
        let (x, y) = (std::fs::read_to_string(d1.join(f)).unwrap(), std::fs::read_to_string(d2.join(f)).unwrap());
        assert!(x == y, "{f} differs after the resume:\n--- uninterrupted\n{x}\n--- resumed\n{y}");
    }
    let nums = |s: &fsi::FsiSummary| {
        (s.stroke_volume_ml, s.regurgitant_volume_ml, s.peak_flow_ml_s, s.peak_gradient_mmhg, s.max_velocity, s.coupling_tries, s.pressure_iterations, s.pressure_max_iterations, s.max_divergence_dt, s.slices.clone(), s.max_target_excursion.clone(), s.beat_used.clone())
    };
    assert_eq!(nums(&straight), nums(&resumed));
    // The recording: the straight run's exchanges, plus the checkpoint's `save` (step 11) and
    // the resume's `restore` (and the first segment's final `save`, which the resume keeps).
    use cusp::coupling::{read_recording, replay::{replay, ReplayOptions}};
    use lpn::protocol::Request;
    let (r1, r2) = (read_recording(d1.join("exchanges.mcap")).unwrap(), read_recording(d2.join("exchanges.mcap")).unwrap());
    assert!(r2.complete && r2.metadata.contains_key("resumed_at_exchange"), "{:?}", r2.metadata);
    let steps_only = |r: &cusp::coupling::Recording| r.exchanges().filter(|(q, _)| !matches!(q.message, Request::Save {} | Request::Restore { .. })).map(|(q, p)| (q.message.clone(), p.message.clone())).collect::<Vec<_>>();
    assert!(steps_only(&r1) == steps_only(&r2), "the resumed recording's steps differ from the uninterrupted run's");
    let kinds: Vec<&str> = r2.exchanges().map(|(q, _)| q.message.kind()).filter(|k| *k != "step").collect();
    assert_eq!(kinds, ["initialize", "save", "restore", "save"], "one initialize, the checkpoints' saves, the resume's restore");
    let mut model = cusp::coupling::load_circulation(&s.model_path()).unwrap();
    let rep = replay(&r2, model.as_mut(), &ReplayOptions { start_ns: None, stop_ns: None, rate: None, passes: 1 }, |_, _| Ok(())).unwrap();
    assert!(rep.identical() && rep.steps == 23, "{rep:?}");

    // Resuming the finished run (its last checkpoint is at its end) takes no step and rewrites
    // the same tables and summary numbers.
    let again = go(&RunOptions { checkpoint_every: Some(1e9), resume: true, ..base.clone() }, &d2).unwrap();
    assert_eq!(nums(&again), nums(&straight));
    assert!(std::fs::read_to_string(d1.join("pressures_flows.csv")).unwrap() == std::fs::read_to_string(d2.join("pressures_flows.csv")).unwrap());
    // Refusals, each naming what is wrong: fewer steps than the checkpoint, another Δt, no checkpoint.
    let e = go(&RunOptions { max_steps: Some(20), resume: true, ..base.clone() }, &d2).unwrap_err().to_string();
    assert!(e.contains("the checkpoint is at step 23") && e.contains("past this run's end at step 20"), "{e}");
    let e = go(&RunOptions { dt: DtChoice::Fixed(1e-5), max_steps: Some(40), resume: true, ..base.clone() }, &d2).unwrap_err().to_string();
    assert!(e.contains("its time step is") && e.contains("this run's is 1.000000e-5 s"), "{e}");
    let e = go(&RunOptions { resume: true, ..base.clone() }, &d1).unwrap_err().to_string();
    assert!(e.contains("no checkpoint at"), "{e}");
    // A fresh run into the directory removes the old checkpoint (its tables are overwritten).
    go(&RunOptions { max_steps: Some(2), ..base.clone() }, &d2).unwrap();
    assert!(!d2.join("checkpoint.bin").exists(), "a stale checkpoint survived a fresh run");
}

#[test]
fn a_loaded_valve_start_places_the_loaded_equilibrium() {
    // valve.start = "loaded": the leaflets start at the valve's loaded equilibrium (one layer,
    // so the structure's points are that configuration itself), moved by the tube's placement
    // (a shift along z by the upstream length); "open" keeps the FSI initial configuration.
    let path = root().join("scenes").join("valve-in-tube.toml");
    let build = |start: &str| {
        let sets = ["valve.layers=1".to_string(), format!("valve.start={start:?}")];
        let Scene::Tube(s) = Scene::from_file_with(&path, &sets).unwrap() else { panic!() };
        let v = cusp::valve::build(&s.valve.spec(cusp::valve::n_for_dx(0.2).unwrap())).unwrap();
        let a = s.build_with::<f64>(0.2).unwrap();
        (s, v, a)
    };
    let (s, v, a) = build("loaded");
    let shift = s.tube.upstream_length;
    // The leaflet structure is named valve_…; its first points are the one layer, then the
    // points that split over-long links (valve::layers).
    let valve_index = |a: &cusp::scene::fsi::Assembly| a.ib.model().names().iter().position(|n| n.starts_with("valve_")).expect("a valve structure");
    let leaflets = &a.ib.structure_positions(valve_index(&a))[..v.loaded.len()];
    let worst = leaflets.iter().zip(&v.loaded).map(|(p, q)| (0..3).map(|k| (p[k] - q[k] - if k == 2 { shift } else { 0.0 }).abs()).fold(0.0, f64::max)).fold(0.0, f64::max);
    // Exact up to the shift's rounding (|x| ≤ 5 cm, so a few ulps of 5: 1e-14 cm).
    assert!(worst < 1e-14, "loaded start differs from the loaded equilibrium by {worst:e} cm");
    let (_, v_open, a_open) = build("open");
    let open = &a_open.ib.structure_positions(valve_index(&a_open))[..v_open.initial.len()];
    let apart = open.iter().zip(leaflets).map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0, f64::max)).fold(0.0, f64::max);
    assert!(apart > 0.1, "open and loaded starts should differ by millimetres, differ by {apart} cm");
    let bad = std::fs::read_to_string(&path).unwrap().replace("[valve]", "[valve]\nstart = \"ajar\"");
    let e = Scene::parse(&bad, "ajar.toml", &root().join("scenes")).unwrap_err().to_string();
    assert!(e.contains("ajar") && e.contains("open") && e.contains("loaded"), "{e}");
    // Why a loaded start cannot open: its leaflets reach past the planes through the axis and
    // the commissures into their neighbours' sectors (the design solve has no contact), by
    // millimetres; the open configuration stays within its own sector.
    let past = |x: &[[f64; 3]]| {
        let lat = &v.lattice;
        let mut worst = 0.0f64;
        for k in 1..lat.kmax {
            for j in (0..lat.n).filter(|&j| !lat.is_commissure(j)) {
                let leaf = j * 3 / lat.n;
                let p = x[lat.idx(j, k)];
                for (c, sign) in [(leaf, 1.0), ((leaf + 1) % 3, -1.0)] {
                    let q = x[lat.idx(c * lat.n / 3, 0)];
                    let th = q[1].atan2(q[0]);
                    worst = worst.max(-sign * (p[1] * th.cos() - p[0] * th.sin()));
                }
            }
        }
        worst
    };
    let (into, own) = (past(&v.loaded), past(&v.initial));
    assert!(into > 0.2 && own <= 0.0, "loaded leaflets reach {into} cm into a neighbour's sector, open ones {own} cm");
}

#[test]
fn a_measured_safety_is_the_rungs_and_needs_the_power_estimate() {
    use cusp::scene::dt_policy::measured_safety;
    let path = root().join("scenes").join("aorta-lc-rc.toml");
    let time = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Scene::from_file_with(&path, &sets).map(|s| match s {
            Scene::Aorta(a) => a.time.clone(),
            _ => panic!("an aorta scene"),
        })
    };
    let t = time(&["time.dt_safety=\"measured\"", "time.dt_estimate=\"power\""]).unwrap();
    for dx in [0.2, 0.1, 0.075, 0.05, 0.0375] {
        assert_eq!(t.dt_choice(dx), DtChoice::Auto { safety: measured_safety(dx), u_ref: t.u_ref, power: true }, "Δx {dx}");
    }
    let t = time(&["time.dt_safety=0.7"]).unwrap();
    assert_eq!(t.dt_choice(0.05), DtChoice::Auto { safety: 0.7, u_ref: t.u_ref, power: true });
    let e = time(&["time.dt_safety=\"measured\"", "time.dt_estimate=\"bound\""]).unwrap_err().to_string();
    assert!(e.contains("dt_estimate") && e.contains("power"), "{e}");
    let e = time(&["time.dt_safety=\"often\""]).unwrap_err().to_string();
    assert!(e.contains("often") && e.contains("measured") && e.contains("(0, 1]"), "{e}");
    let e = time(&["time.dt_safety=1.5"]).unwrap_err().to_string();
    assert!(e.contains("1.5") && e.contains("(0, 1]"), "{e}");
}

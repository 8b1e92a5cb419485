//! The ladder's plan, error maths, run reuse and tables on small cases.

use super::report::{err, COLUMNS};
use super::*;

fn scene(name: &str) -> Scene {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    Scene::from_file(&dir.join(name)).unwrap()
}

/// `--reuse` recognises a run by what it computes, not by how its command was spelled.
#[test]
fn the_same_run_is_recognised_whatever_the_spelling() {
    let v = |s: &str| s.split_whitespace().map(String::from).collect::<Vec<_>>();
    let base = v("run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 -o L/baseline-coarse");
    for same in [
        "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 -o L/baseline-coarse",
        "run scenes/aorta-tricuspid.toml --rung coarse --set aorta.wall_spacing=1.0 -o /elsewhere/tav --resume",
        "run scenes/aorta-tricuspid.toml --rung 0.1 --checkpoint-every 60 --set aorta.wall_spacing=1.0",
    ] {
        assert!(same_run(&base, &v(same)), "{same}");
    }
    for other in [
        "run scenes/aorta-lc-rc.toml --quiet --rung coarse --set aorta.wall_spacing=1.0",
        "run scenes/aorta-tricuspid.toml --quiet --rung coarsest --set aorta.wall_spacing=1.0",
        "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=0.5",
        "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --set fluid.precision=f32",
        "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --in-process",
        "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --beats 0.5",
        "run scenes/aorta-tricuspid.toml --quiet --rung coarse --set aorta.wall_spacing=1.0 --no-such-flag",
        "lpn run scenes/aorta-tricuspid.toml",
    ] {
        assert!(!same_run(&base, &v(other)), "{other}");
    }
}

#[test]
fn identical_series_have_zero_error() {
    let t: Vec<f64> = (0..20).map(|i| 0.01 * i as f64).collect();
    let x: Vec<f64> = t.iter().map(|s| (30.0 * s).sin() + 2.0).collect();
    // x − x is exactly 0 in floating point.
    assert_eq!(rel_l2(&t, &x, &t, &x), 0.0);
    assert_eq!(cumulative_flow_error_pct(&t, &x, &t, &x), 0.0);
}

#[test]
fn constant_offset_gives_known_relative_l2() {
    // x_ref = 2 everywhere, x = 2.5: e = √(n·0.25)/√(n·4) = 0.25 exactly up to round-off.
    let t: Vec<f64> = (0..11).map(|i| 0.1 * i as f64).collect();
    let r = vec![2.0; t.len()];
    let x = vec![2.5; t.len()];
    let e = rel_l2(&t, &x, &t, &r);
    assert!((e - 0.25).abs() < 1e-14, "{e}");
    // x_ref = 1 + t, x = x_ref + c: e = c √n / √Σ(1+tᵢ)².
    let r: Vec<f64> = t.iter().map(|s| 1.0 + s).collect();
    let x: Vec<f64> = r.iter().map(|v| v + 0.3).collect();
    let exact = 0.3 * (t.len() as f64).sqrt() / r.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!((rel_l2(&t, &x, &t, &r) - exact).abs() < 1e-14);
    // A zero reference: undefined, not infinite.
    assert!(rel_l2(&t, &x, &t, &vec![0.0; t.len()]).is_nan());
}

#[test]
fn interpolation_onto_other_times_is_exact_for_lines() {
    // Variant sampled every 0.1 s, reference every 0.03 s, both the same line 3 − 2t:
    // linear interpolation reproduces a line, so the error is round-off only (≤ 1e-14).
    let tv: Vec<f64> = (0..11).map(|i| 0.1 * i as f64).collect();
    let xv: Vec<f64> = tv.iter().map(|s| 3.0 - 2.0 * s).collect();
    let tr: Vec<f64> = (0..40).map(|i| 0.05 + 0.03 * i as f64).collect();
    let xr: Vec<f64> = tr.iter().map(|s| 3.0 - 2.0 * s).collect();
    assert!((interp(&tv, &xv, 0.37) - (3.0 - 0.74)).abs() < 1e-14);
    assert!(interp(&tv, &xv, 1.2).is_nan() && interp(&tv, &xv, -0.1).is_nan());
    assert_eq!(common_window(&tv, &tr), Some((0.05, 1.0)));
    assert!(rel_l2(&tv, &xv, &tr, &xr) < 1e-14);
    // A kink the coarse samples miss: variant = |t − 0.5| sampled at 0, 0.5, 1 is exact at
    // every reference time; sampled at 0 and 1 only it is the constant 0.5, error known.
    let tk = [0.0, 1.0];
    let xk = [0.5, 0.5];
    let trk = [0.0, 0.25, 0.5, 0.75, 1.0];
    let xrk: Vec<f64> = trk.iter().map(|s: &f64| (s - 0.5).abs()).collect();
    let num: f64 = xrk.iter().map(|r| (0.5 - r) * (0.5 - r)).sum::<f64>().sqrt();
    let den: f64 = xrk.iter().map(|r| r * r).sum::<f64>().sqrt();
    assert!((rel_l2(&tk, &xk, &trk, &xrk) - num / den).abs() < 1e-14);
    // No overlap: undefined.
    assert!(rel_l2(&[2.0, 3.0], &[1.0, 1.0], &tv, &xv).is_nan());
}

#[test]
fn cumulative_flow_is_exact_for_linear_q() {
    // q = 4 + 6t on [0.2, 0.9]: ∫ = 4·0.7 + 3(0.81 − 0.04) = 5.11; the trapezoid rule is
    // exact for a line (to round-off, 1e-12), whatever the uneven sample times.
    let t = [0.0, 0.13, 0.2, 0.47, 0.5, 0.88, 1.0];
    let q: Vec<f64> = t.iter().map(|s| 4.0 + 6.0 * s).collect();
    assert!((integral(&t, &q, 0.2, 0.9) - 5.11).abs() < 1e-12);
    assert!((integral(&t, &q, 0.0, 1.0) - 7.0).abs() < 1e-12);
    // Variant q' = 1.1 q on other samples: error +10 % over the common window.
    let tv = [0.1, 0.35, 0.6, 0.95];
    let qv: Vec<f64> = tv.iter().map(|s| 1.1 * (4.0 + 6.0 * s)).collect();
    let e = cumulative_flow_error_pct(&tv, &qv, &t, &q);
    assert!((e - 10.0).abs() < 1e-10, "{e}");
    assert!(integral(&t, &q, 0.5, 1.5).is_nan());
}

#[test]
fn slice_error_is_the_max_over_shared_slices() {
    let t = vec![0.0, 1.0];
    let mk = |k: f64| [vec![k, k], vec![1.0, 1.0], vec![1.0, 1.0]];
    let reference = RunData { slices: vec![(1, t.clone(), mk(1.0)), (2, t.clone(), mk(1.0))], ..Default::default() };
    // Slice 1 off by 10 %, slice 2 by 30 %, slice 3 not in the reference (ignored).
    let run = RunData { slices: vec![(1, t.clone(), mk(1.1)), (2, t.clone(), mk(1.3)), (3, t.clone(), mk(9.0))], ..Default::default() };
    assert!((slice_error(&run, &reference, 0) - 0.3).abs() < 1e-12);
    assert_eq!(slice_error(&run, &reference, 1), 0.0);
    assert!(slice_error(&RunData::default(), &reference, 0).is_nan());
}

#[test]
fn unknown_knob_or_rung_names_it_and_lists_the_valid_ones() {
    let e = parse_knobs("wall,stifness").unwrap_err().to_string();
    assert!(e.contains("stifness") && e.contains("wall_stiffness") && e.contains("transport"), "{e}");
    let e = parse_rungs("coarsest,medum").unwrap_err().to_string();
    assert!(e.contains("medum") && e.contains("finest (0.0375)"), "{e}");
    let e = parse_rungs("0.3").unwrap_err().to_string();
    assert!(e.contains("0.3") && e.contains("coarse (0.1)"), "{e}");
    assert_eq!(parse_knobs("dt,layers,dt").unwrap(), vec![Knob::Dt, Knob::Layers]);
    assert!(parse_knobs("none").unwrap().is_empty());
    // `all` is every knob in its order; a name before it keeps its place.
    assert_eq!(parse_knobs("all").unwrap(), Knob::ALL.to_vec());
    let wa = parse_knobs("penalty,all").unwrap();
    assert_eq!(wa.len(), Knob::ALL.len());
    assert_eq!(wa[0], Knob::Penalty);
    assert!(parse_knobs("al").unwrap_err().to_string().contains("or all, or none"));
    // Sorted coarsest first, numbers resolved to names.
    let r = parse_rungs("0.1,coarsest").unwrap();
    assert_eq!(r, vec![("coarsest".to_string(), 0.2), ("coarse".to_string(), 0.1)]);
}

#[test]
fn only_keeps_the_baselines_and_the_named_variants() {
    let s = scene("aorta-tricuspid.toml");
    let rungs = parse_rungs("coarsest,coarse").unwrap();
    let p = plan(&s, &rungs, &[Knob::WallStiffness, Knob::Layers], &[]).unwrap();
    let kept = select(p.clone(), "layers-1, wall-stiffness-10").unwrap();
    let names: Vec<&str> = kept.variants.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["baseline-coarsest", "baseline-coarse", "wall-stiffness-10", "layers-1"]);
    let e = select(p.clone(), "wall-stiffness-100").unwrap_err().to_string();
    assert!(e.contains("`wall-stiffness-100`") && e.contains("wall-stiffness-10-paper-penalty") && e.contains("layers-1"), "{e}");
    // Baselines are not knob variants; an empty list is refused.
    assert!(select(p.clone(), "baseline-coarse").is_err());
    assert!(select(p, " , ").unwrap_err().to_string().contains("at least one"));
}

#[test]
fn plan_varies_one_thing_per_knob_at_the_coarsest_rung() {
    let s = scene("aorta-tricuspid.toml");
    let rungs = parse_rungs("coarsest,coarse").unwrap();
    let common = vec!["output.plots=false".to_string()];
    let p = plan(&s, &rungs, &Knob::ALL, &common).unwrap();
    let names: Vec<&str> = p.variants.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["baseline-coarsest", "baseline-coarse", "wall-penalty", "layers-1", "layers-1-paper-penalty", "dt-half", "dt-half-paper-penalty", "wall-stiffness-10", "wall-stiffness-10-paper-penalty", "wall-spacing-0.5", "transport-in-process", "precision-f32", "coupling-implicit", "penalty-x2", "pressure-rtol-1e-5"]);
    assert!(p.variants[1].is_reference && !p.variants[0].is_reference);
    let base = &p.variants[0];
    for v in &p.variants[2..] {
        assert_eq!(v.rung, "coarsest");
        assert_eq!(v.sets[0], "output.plots=false");
        // Exactly one difference from the coarsest baseline.
        // (η held at the baseline's, m = 1, is the same model, not a difference)
        let extra = v.sets.len() - base.sets.len() + usize::from(v.in_process) + usize::from(v.penalty_from_baseline.is_some_and(|m| m != 1.0));
        assert_eq!(extra, 1, "{v:?}");
    }
    // The baseline-dependent rate: ¼/Δt (dt-half) and ½/Δt (penalty-x2) of the baseline's Δt.
    let by = |n: &str| p.variants.iter().find(|v| v.name == n).unwrap();
    let half = by("dt-half").resolved(Some(2.5e-5)).unwrap();
    assert_eq!(half.sets.last().unwrap(), "fluid.penalty_rate=10000.0");
    assert_eq!(half.penalty_from_baseline, None);
    assert_eq!(by("penalty-x2").resolved(Some(2.5e-5)).unwrap().sets.last().unwrap(), "fluid.penalty_rate=20000.0");
    assert!(by("penalty-x2").resolved(None).unwrap_err().contains("baseline"));
    // The structure knobs hold η at the baseline's; their twins and the other knobs do not.
    for n in ["wall-penalty", "layers-1", "wall-stiffness-10", "wall-spacing-0.5"] {
        assert_eq!(by(n).penalty_from_baseline, Some(1.0), "{n}");
        assert_eq!(by(n).resolved(Some(2.5e-5)).unwrap().sets.last().unwrap(), "fluid.penalty_rate=10000.0", "{n}");
    }
    for n in ["layers-1-paper-penalty", "wall-stiffness-10-paper-penalty", "precision-f32", "coupling-implicit"] {
        assert_eq!(by(n).resolved(None).unwrap(), *by(n), "{n}");
    }
    let sets: Vec<&str> = p.variants.iter().flat_map(|v| v.sets.iter().skip(1).map(String::as_str)).collect();
    // The scene's dt_safety is "measured", half of it at the coarsest rung (0.2 cm); its wall
    // stiffness 3.5e4 dyn/cm.
    let half = format!("time.dt_safety={:?}", 0.5 * crate::scene::dt_policy::measured_safety(0.2));
    assert_eq!(
        sets,
        ["aorta.wall=penalty", "valve.layers=1", "valve.layers=1", half.as_str(), half.as_str(), "aorta.wall_target_stiffness=350000.0", "aorta.wall_target_stiffness=350000.0", "aorta.wall_spacing=0.5", "fluid.precision=f32", "circulation.coupling=implicit", "fluid.pressure_rtol=1e-5"]
    );
    // Each knob variant's overrides are accepted by the strict scene reader.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/aorta-tricuspid.toml");
    for v in &p.variants {
        Scene::from_file_with(&path, &v.sets).unwrap();
    }
    // The tube's keys are under [tube]; an in-process scene's transport knob goes to zenoh.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/valve-in-tube.toml");
    let sets = vec!["circulation.transport=in_process".to_string()];
    let t = Scene::from_file_with(&path, &sets).unwrap();
    let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::Wall, Knob::Transport], &sets).unwrap();
    assert_eq!(p.variants[1].sets[1], "tube.wall=penalty");
    assert_eq!(p.variants[2].sets[1], "circulation.transport=zenoh");
    for v in &p.variants {
        Scene::from_file_with(&path, &v.sets).unwrap();
    }
    // A penalty wall already: the wall knobs are skipped with a note.
    let sets = vec!["tube.wall=penalty".to_string()];
    let t = Scene::from_file_with(&path, &sets).unwrap();
    let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::Wall, Knob::WallStiffness, Knob::WallSpacing], &sets).unwrap();
    assert_eq!(p.variants.len(), 1);
    assert_eq!(p.notes.len(), 3, "{:?}", p.notes);
    // A wall finer than 1 Δx for the whole ladder: the spacing knob goes to 1 Δx.
    let path_a = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/aorta-tricuspid.toml");
    let sets = vec!["aorta.wall_spacing=0.5".to_string()];
    let t = Scene::from_file_with(&path_a, &sets).unwrap();
    let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::WallSpacing], &sets).unwrap();
    assert_eq!((p.variants.len(), p.notes.len()), (2, 0), "{:?}", p.notes);
    assert_eq!(p.variants[1].name, "wall-spacing-1");
    assert_eq!(p.variants[1].sets.last().unwrap(), "aorta.wall_spacing=1.0");
    // The tolerance knob is relative to the scene's; one too loose to loosen is skipped.
    let sets = vec!["fluid.pressure_rtol=2e-9".to_string()];
    let t = Scene::from_file_with(&path, &sets).unwrap();
    let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::PressureRtol], &sets).unwrap();
    assert_eq!(p.variants[1].sets.last().unwrap(), "fluid.pressure_rtol=2e-7");
    let sets = vec!["fluid.pressure_rtol=1e-4".to_string()];
    let t = Scene::from_file_with(&path, &sets).unwrap();
    let p = plan(&t, &parse_rungs("coarsest").unwrap(), &[Knob::PressureRtol], &sets).unwrap();
    assert_eq!((p.variants.len(), p.notes.len()), (1, 1), "{:?}", p.notes);
    assert!(p.notes[0].contains("1e-3"), "{:?}", p.notes);
}

#[test]
fn run_args_pass_rung_beats_transport_and_sets() {
    let v = Variant {
        name: "dt-half".into(),
        what: String::new(),
        rung: "coarsest".into(),
        dx: 0.2,
        sets: vec!["time.dt_safety=0.25".into()],
        in_process: true,
        is_reference: false,
        penalty_from_baseline: None,
    };
    let a = run_args(Path::new("s.toml"), &v, Some(0.5), Path::new("out/x"));
    assert_eq!(a.join(" "), "run s.toml --quiet --rung coarsest --beats 0.5 --in-process --set time.dt_safety=0.25 -o out/x");
    assert_eq!(shell_line("cusp", &["a b".into(), "x=1".into()]), "cusp 'a b' x=1");
}

#[cfg(unix)]
#[test]
fn a_failing_child_is_an_outcome_with_its_error_not_an_abort() {
    let dir = lpn::scratch::ScratchDir::new("ladder-child");
    let args = vec!["-c".to_string(), "echo built: x >&2; echo 'error: boom 42' >&2; exit 3".to_string()];
    let o = run_child(Path::new("/bin/sh"), &args, &dir, false).unwrap();
    let e = o.result.unwrap_err();
    assert!(e.contains("exit status 3") && e.contains("boom 42") && !e.contains("built"), "{e}");
    // The shell's own resident set: some MiB, surely between 0.1 and 1000.
    assert!(o.peak_mib > 0.1 && o.peak_mib < 1000.0, "{}", o.peak_mib);
    let ok = run_child(Path::new("/bin/sh"), &["-c".to_string(), "exit 0".to_string()], &dir, false).unwrap();
    assert!(ok.result.is_ok() && ok.wall_seconds >= 0.0);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(stderr_tail(&["a", "b", "c", "d"]), "b | c | d");
    assert_eq!(stderr_tail(&[]), "no stderr");
}

#[test]
fn tables_show_missing_numbers_as_n_a() {
    let o = Outcome { wall_seconds: 2.0, peak_mib: 100.0, result: Ok(()) };
    let v = Variant { name: "x".into(), what: "w, with comma".into(), rung: "coarsest".into(), dx: 0.2, sets: vec![], in_process: false, is_reference: false, penalty_from_baseline: None };
    let r = row(&v, &o, None, None, "failed: boom".into());
    let md = markdown_table(std::slice::from_ref(&r));
    assert!(md.contains("| x | 0.2 | n/a |") && md.contains("failed: boom"), "{md}");
    let csv = csv_table(&[r]);
    let line = csv.lines().nth(1).unwrap();
    assert!(line.starts_with("x,0.2,NaN,") && line.ends_with("\"w, with comma\",\"failed: boom\""), "{line}");
    assert_eq!(csv.lines().next().unwrap().split(',').count(), COLUMNS.len());
    // Errors too small for the column's decimals keep two significant digits; zero stays 0.
    assert_eq!((err(8.1e-4, 2), err(-9.0e-5, 3), err(0.0, 2), err(-2.77, 2), err(0.0012, 3)), ("8.1e-4".into(), "-9.0e-5".into(), "0.00".into(), "-2.77".into(), "0.001".into()));
}

//! `cusp bench ladder` end to end on a tiny window of the valve-in-tube scene (in process, no
//! recording, a CSV row every step): four variants, the table files, finite numbers, and the
//! same command again with `--reuse` (nothing reruns). About 30 s on a busy 2-core machine (four
//! runs of 45–90 steps at Δx = 0.2 cm).

use std::path::Path;
use std::process::Command;

fn cusp() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cusp"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// A fresh scratch folder for the ladder to make (the ladder refuses an existing output folder).
fn out_dir(name: &str) -> lpn::scratch::ScratchDir {
    let d = lpn::scratch::ScratchDir::new(&format!("ladder-{name}"));
    std::fs::remove_dir(&d).unwrap();
    d
}

const COMMON: &[&str] = &[
    "--set",
    "output.plots=false",
    "--set",
    "circulation.transport=in_process",
    "--set",
    "circulation.record=false",
    "--set",
    "output.every=1",
    "--set",
    "output.metrics_every=5",
];

fn num(s: &str) -> f64 {
    s.parse::<f64>().unwrap_or(f64::NAN)
}

#[test]
fn tiny_ladder_writes_five_rows_with_a_finite_baseline_and_reuses_them() {
    let dir = out_dir("tiny");
    let ladder = |extra: &[&str]| {
        let o = cusp()
            .args(["bench", "ladder", "scenes/valve-in-tube.toml", "--rungs", "coarsest", "--beats", "0.0005", "--knobs", "layers,dt"])
            .args(COMMON)
            .args(extra)
            .arg("-o")
            .arg(&dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(o.status.success(), "{stderr}");
        (std::fs::read_to_string(dir.join("ladder.csv")).unwrap(), stderr)
    };
    let (csv, _) = ladder(&[]);
    let md = std::fs::read_to_string(dir.join("ladder.md")).unwrap();
    assert!(md.contains("| baseline-coarsest |") && md.contains("nproc"), "{md}");
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 6, "{csv}");
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name} in {}", lines[0]));
    let rows: Vec<Vec<&str>> = lines[1..].iter().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.iter().map(|r| r[0]).collect::<Vec<_>>(), ["baseline-coarsest", "layers-1", "layers-1-paper-penalty", "dt-half", "dt-half-paper-penalty"]);
    for r in &rows {
        assert!(lines[rows.iter().position(|x| x == r).unwrap() + 1].ends_with("\"ok\""), "{r:?}");
        for c in ["dx_cm", "dt_s", "steps", "cells", "markers", "wall_s", "wall_s_per_simulated_s", "peak_MiB", "cell_steps_per_s", "cumulative_inlet_flow_err_pct", "peak_gradient_diff_mmHg"] {
            let v = num(r[col(c)]);
            assert!(v.is_finite(), "{} {c} = {}", r[0], r[col(c)]);
        }
    }
    let base = &rows[0];
    // The reference row compares with itself: exactly 0.
    for c in ["cumulative_inlet_flow_err_pct", "peak_gradient_diff_mmHg", "I1_rel_L2_max", "I2_rel_L2_max", "IR_rel_L2_max"] {
        assert_eq!(num(base[col(c)]), 0.0, "{c}");
    }
    assert_eq!(num(base[col("dx_cm")]), 0.2);
    assert!(num(base[col("peak_MiB")]) > 1.0 && num(base[col("steps")]) >= 10.0);
    // Halving dt_safety halves Δt (the IB estimate is the same grid and structure): twice the
    // steps to within one step of rounding.
    let (s0, s1) = (num(base[col("steps")]), num(rows[3][col("steps")]));
    assert!((s1 - 2.0 * s0).abs() <= 2.0, "steps {s0} → {s1}");
    // Δt is a whole number of nanoseconds (time across interfaces is integer ns), so half of
    // it is exact to within 1 ns.
    let (d0, d1) = (num(base[col("dt_s")]), num(rows[3][col("dt_s")]));
    assert!((d1 - 0.5 * d0).abs() <= 1.0e-9 + 1e-15, "dt {d0} → {d1}");
    // dt-half holds η at the baseline's ρ/(4Δt): κ = ¼ · ½ per step; the paper's variant keeps ¼.
    let penalty = |v: &str| {
        let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join(v).join("summary.json")).unwrap()).unwrap();
        j["penalty"].as_str().unwrap().to_string()
    };
    assert!(penalty("dt-half").contains("fixed (κ = 0.1250"), "{}", penalty("dt-half"));
    assert!(penalty("dt-half-paper-penalty").contains("the paper"), "{}", penalty("dt-half-paper-penalty"));
    // One layer holds η at the baseline's too (κ = ¼ Δt₁/Δt₀ per step); its twin keeps the paper's.
    assert!(penalty("layers-1").contains("fixed (κ = "), "{}", penalty("layers-1"));
    assert!(penalty("layers-1-paper-penalty").contains("the paper"), "{}", penalty("layers-1-paper-penalty"));
    // One layer: fewer markers.
    assert!(num(rows[1][col("markers")]) < num(base[col("markers")]));
    // One rung: the reference is the rung's baseline, so each knob's own price (against the
    // baseline at its rung) is its error against the reference, digit for digit, and its time
    // ratio is its wall time per simulated second over the baseline's. The baseline has none.
    assert!(md.contains("Each knob against `baseline-coarsest`") && md.contains("| layers-1 |"), "{md}");
    for r in &rows[1..] {
        for c in ["cumulative_inlet_flow_err_pct", "peak_gradient_diff_mmHg", "I1_rel_L2_max", "I2_rel_L2_max", "IR_rel_L2_max"] {
            assert_eq!(r[col(c)], r[col(&format!("{c}_vs_rung_baseline"))], "{} {c}", r[0]);
        }
        let ratio = num(r[col("time_ratio_vs_rung_baseline")]);
        let expect = num(r[col("wall_s_per_simulated_s")]) / num(base[col("wall_s_per_simulated_s")]);
        assert!((ratio - expect).abs() <= 1e-12 * expect, "{} time ratio {ratio} vs {expect}", r[0]);
    }
    assert!(num(base[col("time_ratio_vs_rung_baseline")]).is_nan());
    assert!(Path::new(&dir.join("baseline-coarsest/summary.json")).exists());
    // Again with --reuse: nothing runs, every row is the finished run's, the errors unchanged.
    let (again, stderr) = ladder(&["--reuse"]);
    assert_eq!(stderr.matches("reused the finished run").count(), 5, "{stderr}");
    let err_cols = ["cumulative_inlet_flow_err_pct", "peak_gradient_diff_mmHg", "steps", "dt_s"];
    for (l0, l1) in csv.lines().skip(1).zip(again.lines().skip(1)) {
        let (r0, r1): (Vec<&str>, Vec<&str>) = (l0.split(',').collect(), l1.split(',').collect());
        for c in err_cols {
            assert_eq!(r0[col(c)], r1[col(c)], "{c}: {l0} / {l1}");
        }
        assert!(l1.ends_with("\"ok (reused)\""), "{l1}");
    }
    // An interrupted variant: dt-half run by hand to half its beats with a checkpoint after
    // every step, its summary then lost (as when a job is killed mid-run). --reuse continues it
    // from the checkpoint, and its row equals the uninterrupted run's (the resumed run repeats
    // the same arithmetic, so the figures agree to the last digit).
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("dt-half/summary.json")).unwrap()).unwrap();
    let mut args: Vec<String> = j["command"].as_array().unwrap()[1..].iter().map(|v| v.as_str().unwrap().to_string()).collect();
    let b = args.iter().position(|a| a == "--beats").unwrap() + 1;
    args[b] = "0.00025".into();
    args.extend(["--checkpoint-every".to_string(), "1e-9".to_string()]);
    let o = cusp().args(&args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_file(dir.join("dt-half/summary.json")).unwrap();
    let (resumed, stderr) = ladder(&["--reuse"]);
    assert_eq!(stderr.matches("continues the interrupted run from its checkpoint").count(), 1, "{stderr}");
    assert_eq!(stderr.matches("reused the finished run").count(), 4, "{stderr}");
    let row_of = |text: &str, name: &str| text.lines().find(|l| l.starts_with(&format!("{name},"))).unwrap().to_string();
    let (r0, r1) = (row_of(&csv, "dt-half"), row_of(&resumed, "dt-half"));
    let (v0, v1): (Vec<&str>, Vec<&str>) = (r0.split(',').collect(), r1.split(',').collect());
    for c in err_cols.iter().chain(&["I1_rel_L2_max", "IR_rel_L2_max"]) {
        assert_eq!(v0[col(c)], v1[col(c)], "{c}: {r0} / {r1}");
    }
    assert!(r1.ends_with("\"ok (resumed)\""), "{r1}");
    // And once more: the continued run is now a finished one, reused as such.
    let (_, stderr) = ladder(&["--reuse"]);
    assert_eq!(stderr.matches("reused the finished run").count(), 5, "{stderr}");
}

#[test]
fn dry_run_prints_one_command_per_variant_and_runs_nothing() {
    let dir = out_dir("dry");
    let o = cusp().args(["bench", "ladder", "scenes/aorta-tricuspid.toml", "--rungs", "coarse,coarsest", "--dry-run", "-o"]).arg(&dir).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = text.lines().collect();
    // Two baselines and the ten knobs; dt, layers and wall_stiffness give two variants each
    // (η held at the baseline's, and the paper's η at the variant's own Δt).
    assert_eq!(lines.len(), 15, "{text}");
    assert!(lines.iter().any(|l| l.contains("pressure-rtol-1e-5") && l.contains("--set fluid.pressure_rtol=1e-5")), "{text}");
    assert!(lines.iter().any(|l| l.contains("penalty-x2") && l.contains("plus --set fluid.penalty_rate=<2·¼/Δt of baseline-coarsest>")), "{text}");
    assert!(lines[0].contains("--rung coarsest") && lines[1].contains("--rung coarse "), "{text}");
    assert!(lines.iter().any(|l| l.contains("--set aorta.wall=penalty")) && lines.iter().any(|l| l.contains("--in-process")), "{text}");
    assert!(lines.iter().any(|l| l.contains("--set fluid.precision=f32")), "{text}");
    assert!(lines.iter().any(|l| l.contains("wall-spacing-0.5") && l.contains("--set aorta.wall_spacing=0.5")), "{text}");
    assert!(lines.iter().any(|l| l.contains("--set circulation.coupling=implicit")), "{text}");
    assert!(lines.iter().any(|l| l.contains("wall-stiffness-10 ") && l.contains("plus --set fluid.penalty_rate=<1·¼/Δt of baseline-coarsest>")), "{text}");
    assert!(lines.iter().any(|l| l.contains("wall-stiffness-10-paper-penalty") && !l.contains("penalty_rate")), "{text}");
    assert!(!dir.exists());
}

#[test]
fn unknown_knob_is_an_error_listing_the_valid_ones() {
    let o = cusp().args(["bench", "ladder", "scenes/valve-in-tube.toml", "--knobs", "layers,walls", "--dry-run"]).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("`walls`") && e.contains("wall_stiffness"), "{e}");
}

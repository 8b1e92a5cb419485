//! Benchmark (ignored by default): cusp's svZeroD engine versus svZeroDSolver, in process.
//!
//! ```text
//! CUSP_PYTHON=target/venv/bin/python cargo test -p lpn --test svzerod_bench -- --ignored --nocapture
//! ```
//!
//! For each model: the median wall time of `Model::from_json` + `simulate` + CSV text in this
//! process, and the median of `svzerod.simulate(config)` (solve and DataFrame) inside one
//! Python process (`scripts/svzerod_run.py --repeat`), measured back to back in the same run.
//! Models are svZeroD's shared test cases (when present) and `lpn/tests/svzerod_models`.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn svzerod_engine_vs_svzerodsolver() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let py = std::env::var_os("CUSP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo.join("target/venv/bin/python"));
    // A relative CUSP_PYTHON is taken from the repository root (tests run in lpn/).
    let py = if py.is_relative() { repo.join(py) } else { py };
    let repeat: usize = std::env::var("SVZEROD_BENCH_REPEAT")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let mut models = vec![];
    let shared = std::env::var_os("CUSP_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo.join("../shared"));
    for dir in [
        shared.join("data/svzerod/cases"),
        repo.join("lpn/tests/svzerod_models"),
    ] {
        if let Ok(rd) = std::fs::read_dir(&dir) {
            let mut v: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "json"))
                .collect();
            v.sort();
            models.extend(v);
        }
    }
    println!("| model | unknowns | steps | cusp (ms) | svZeroDSolver (ms) | svZeroD / cusp |");
    println!("|---|---:|---:|---:|---:|---:|");
    let tmp = std::env::temp_dir().join("cusp-svzerod-bench.csv");
    let (mut sum_c, mut sum_s, mut logs, mut k) = (0.0, 0.0, 0.0, 0);
    for m in models {
        let name = m
            .file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        let text = std::fs::read_to_string(&m).expect("model");
        let Ok(model) = lpn::svzerod::Model::from_json(&text) else {
            continue;
        };
        let steps = (model.sim.pts_per_cycle - 1) * model.sim.cycles;
        let mut tc = vec![];
        for _ in 0..repeat {
            let t0 = Instant::now();
            let t = lpn::svzerod::Model::from_json(&text)
                .and_then(|m| m.simulate())
                .expect("cusp runs");
            let csv = t.to_csv();
            tc.push(t0.elapsed().as_secs_f64() * 1e3);
            assert!(!csv.is_empty());
        }
        let c = median(tc);
        let o = Command::new(&py)
            .arg(repo.join("scripts/svzerod_run.py"))
            .arg(&m)
            .arg(&tmp)
            .arg("--repeat")
            .arg(repeat.to_string())
            .output();
        let s = match o {
            Ok(o) if o.status.success() => {
                let v: Vec<f64> = String::from_utf8_lossy(&o.stdout)
                    .lines()
                    .filter_map(|l| l.strip_prefix("solve_ms ")?.parse().ok())
                    .collect();
                median(v)
            }
            Ok(o) => {
                let e = String::from_utf8_lossy(&o.stderr);
                println!(
                    "| {name} | {} | {steps} | {c:.2} | n/a: {} | |",
                    model.size(),
                    e.trim().lines().last().unwrap_or("")
                );
                continue;
            }
            Err(e) => panic!("cannot run {}: {e}", py.display()),
        };
        sum_c += c;
        sum_s += s;
        logs += (s / c).ln();
        k += 1;
        println!(
            "| {name} | {} | {steps} | {c:.2} | {s:.2} | {:.1} |",
            model.size(),
            s / c
        );
    }
    if k > 0 {
        println!(
            "| **all {k} both ran** | | | {sum_c:.1} | {sum_s:.1} | {:.1} (geometric mean {:.1}) |",
            sum_s / sum_c,
            (logs / k as f64).exp()
        );
    }
}

//! Benchmark (ignored by default): steps per second of every shipped model natively
//! (`Circulation::advance` in process) and as an FMU under fmpy, side by side in one run.
//!
//! `cargo test --no-default-features --test fmu_bench -- --ignored --nocapture`
//! (needs the Python of scripts/test: `$CUSP_PYTHON` or target/venv/bin/python).

use lpn::{Circulation, Model};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const MODELS: [&str; 5] = ["rcr", "lv_table", "default_circulation", "windkessel4", "elastance_ventricle"];

/// Best of 3: seconds for `n` steps of 1 ms with the reference input.
fn native_seconds(model: &Path, n: usize) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let mut m = Model::from_file(model).expect("model");
        let np = m.ports().len();
        let t0 = Instant::now();
        m.initialize(0).expect("initialize");
        for k in 0..n {
            let q = cusp_fmu::package::reference_flow(k as f64 * 1e-3);
            std::hint::black_box(m.advance(k as i64 * 1_000_000, 1_000_000, &vec![q; np]).expect("advance"));
        }
        best = best.min(t0.elapsed().as_secs_f64());
    }
    best
}

#[test]
#[ignore = "benchmark; run with --ignored --nocapture"]
fn fmu_steps_per_second() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let py = std::env::var_os("CUSP_PYTHON").map(PathBuf::from).unwrap_or_else(|| root.join("target/venv/bin/python"));
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_cusp"));
    let dir = exe.parent().unwrap();
    let binary = [dir.join("libcusp_fmu.so"), dir.join("deps/libcusp_fmu.so")].into_iter().find(|p| p.is_file()).expect("libcusp_fmu.so");
    let out_dir = lpn::scratch::ScratchDir::new("fmu-bench");
    let st = Command::new(&exe).args(["fmu", "--all", "-o"]).arg(&out_dir).arg("--binary").arg(&binary).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let n = 1600;
    let out = Command::new(&py).arg(root.join("tests/python/fmu_bench.py")).arg(&out_dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    println!("| model | native steps/s | FMI | fmpy doStep loop steps/s | fmpy simulate_fmu CS steps/s | fmpy simulate_fmu ME (CVode) output steps/s | native / loop |");
    println!("|---|---:|---|---:|---:|---:|---:|");
    for m in MODELS {
        let native = n as f64 / native_seconds(&root.join(format!("lpn/models/{m}.toml")), n);
        for ver in ["fmi2", "fmi3"] {
            let get = |kind: &str| -> f64 {
                text.lines()
                    .filter_map(|l| {
                        let f: Vec<&str> = l.split_whitespace().collect();
                        (f.len() == 5 && f[0] == m && f[1] == ver && f[2] == kind).then(|| f[3].parse::<f64>().unwrap() / f[4].parse::<f64>().unwrap())
                    })
                    .next()
                    .unwrap_or(f64::NAN)
            };
            let (lp, cs, me) = (get("Loop"), get("CoSimulation"), get("ModelExchange"));
            println!("| {m} | {native:.0} | {ver} | {lp:.0} | {cs:.0} | {me:.0} | {:.0} |", native / lp);
        }
    }
}

//! cusp's svZeroD engine against the real svZeroDSolver, on the project's own models.
//!
//! Every `lpn/tests/svzerod_models/*.json` runs through `lpn::svzerod` and through the Python
//! package `svzerod` (3.2, `svzerod.simulate`) via `scripts/svzerod_run.py`, with the
//! interpreter from `$CUSP_PYTHON` (or `target/venv/bin/python`). The results must have the
//! same rows (names, times) and agree with upstream's rule `|a − e| ≤ 1e-7·(1 + |e|)` on every
//! flow/pressure/`y`/`ydot` column. Without a usable Python the test fails when `CI` is set
//! and prints a skip message otherwise.

use lpn::svzerod::Model;
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("CUSP_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let p = repo().join("target/venv/bin/python");
    p.is_file().then_some(p)
}

fn skip_or_fail(msg: &str) {
    if std::env::var_os("CI").is_some() {
        panic!(
            "{msg} (CI is set, so this is a failure; run scripts/test to install the Python peers)"
        );
    }
    println!("SKIP: {msg}; run scripts/test (or set CUSP_PYTHON) to compare against svZeroDSolver");
}

/// A CSV as (header, rows of fields).
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .filter(|l| !l.is_empty())
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

#[test]
fn own_models_match_svzerodsolver() {
    let Some(py) = python() else {
        return skip_or_fail(
            "no Python interpreter for svZeroDSolver (CUSP_PYTHON unset, target/venv absent)",
        );
    };
    let dir = repo().join("lpn/tests/svzerod_models");
    let mut models: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("svzerod_models folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    models.sort();
    assert!(
        models.len() >= 5,
        "expected the project's svZeroD test models in {}",
        dir.display()
    );
    let tmp = lpn::scratch::ScratchDir::new("svzerod-py");
    // Start every Python run at once (each spends most of its time importing), then check.
    let runs: Vec<_> = models
        .iter()
        .map(|m| {
            let out = tmp.join(format!(
                "{}.csv",
                m.file_stem().unwrap_or_default().to_string_lossy()
            ));
            let child = Command::new(&py)
                .arg(repo().join("scripts/svzerod_run.py"))
                .arg(m)
                .arg(&out)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn();
            (m.clone(), out, child)
        })
        .collect();
    let mut failures = vec![];
    for (model, out, child) in runs {
        let name = model
            .file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        let child = match child {
            Ok(c) => c,
            Err(e) => return skip_or_fail(&format!("cannot start {}: {e}", py.display())),
        };
        let o = child.wait_with_output().expect("python finished");
        if o.status.code() == Some(3) {
            return skip_or_fail(&format!("{} cannot import svzerod", py.display()));
        }
        if !o.status.success() {
            failures.push(format!(
                "{name}: svZeroDSolver failed: {}",
                String::from_utf8_lossy(&o.stderr)
            ));
            continue;
        }
        let ours = match Model::from_path(&model).and_then(|m| m.simulate()) {
            Ok(t) => t,
            Err(e) => {
                failures.push(format!("{name}: cusp failed: {e}"));
                continue;
            }
        };
        let (header, rows) = read_csv(&out);
        assert_eq!(header, ours.columns, "{name}: columns");
        if rows.len() != ours.rows.len() {
            failures.push(format!(
                "{name}: {} rows, svZeroDSolver {}",
                ours.rows.len(),
                rows.len()
            ));
            continue;
        }
        let mut worst = 0.0f64;
        let mut bad = 0;
        for (i, (r, e)) in ours.rows.iter().zip(&rows).enumerate() {
            assert_eq!(r.name, e[0], "{name}: row {i} name");
            match (r.time, e[1].parse::<f64>().ok()) {
                (None, None) => {}
                // Both sides compute t = i·Δt (or the shifted last cycle) in double precision.
                (Some(a), Some(b)) => assert!(
                    (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
                    "{name}: row {i} time {a} vs {b}"
                ),
                (a, b) => panic!("{name}: row {i} time {a:?} vs {b:?}"),
            }
            for (k, col) in ours.columns.iter().enumerate().skip(2) {
                let x = r.values[k - 2];
                let y: f64 = e[k].parse().unwrap_or(f64::NAN);
                let s = (x - y).abs() / (1.0 + y.abs());
                if !(s <= 1e-7) {
                    bad += 1;
                    if bad == 1 {
                        failures.push(format!(
                            "{name}: row {i} ({}) {col}: cusp {x} vs svZeroDSolver {y}",
                            r.name
                        ));
                    }
                }
                worst = worst.max(s);
            }
        }
        println!(
            "{name:24} {:6} rows, worst |a−e|/(1+|e|) = {worst:.1e}",
            rows.len()
        );
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

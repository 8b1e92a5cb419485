//! `lpn` runs svZeroDSolver models and matches svZeroDSolver's answers.
//!
//! Runs every case listed in the shared `svzerod/cases/cases.tsv` (svZeroDSolver's own test
//! inputs and reference results, commit c7b0ca09) and checks it with upstream's rule
//! `|a − e| ≤ tol·(1 + |e|)` on every flow/pressure column (vessel layout) or every `y`
//! (variable layout), with the tolerance the index gives (1e-7; upstream's own pytest value).
//! Rows must also agree in number, name and time. Expected failures must fail with the
//! message upstream gives. Skips (with a message) when the shared folder is absent.

use lpn::svzerod::{Model, Table};
use serde_json::Value;
use std::path::PathBuf;

fn shared() -> Option<PathBuf> {
    let p = std::env::var_os("CUSP_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"));
    let cases = p.join("data/svzerod/cases");
    cases.join("cases.tsv").is_file().then_some(cases)
}

/// Reference JSON (pandas "columns" orientation) → (columns, rows of (name, time, values)).
fn reference(path: &PathBuf) -> (Vec<String>, Vec<(String, Option<f64>, Vec<(String, f64)>)>) {
    let text = std::fs::read_to_string(path).expect("reference readable");
    let v: Value = serde_json::from_str(&text).expect("reference is JSON");
    let obj = v.as_object().expect("object");
    let cols: Vec<String> = obj.keys().cloned().collect();
    let mut idx: Vec<usize> = obj["name"]
        .as_object()
        .expect("name column")
        .keys()
        .map(|k| k.parse().expect("row index"))
        .collect();
    idx.sort_unstable();
    let rows = idx
        .iter()
        .map(|i| {
            let k = i.to_string();
            let name = obj["name"][&k].as_str().expect("name").to_string();
            let time = obj["time"][&k].as_f64();
            let vals = cols
                .iter()
                .filter(|c| *c != "name" && *c != "time")
                .map(|c| (c.clone(), obj[c][&k].as_f64().unwrap_or(f64::NAN)))
                .collect();
            (name, time, vals)
        })
        .collect();
    (cols, rows)
}

/// Compare; returns (checked values, failures, worst scaled error, first failure message).
fn compare(table: &Table, refpath: &PathBuf, tol: f64) -> Result<(usize, f64), String> {
    let (cols, rows) = reference(refpath);
    if table.rows.len() != rows.len() {
        return Err(format!(
            "{} rows, reference has {}",
            table.rows.len(),
            rows.len()
        ));
    }
    let mut checked = 0;
    let mut worst = 0.0f64;
    let mut failures = 0;
    let mut first = None;
    for (i, (row, (name, time, vals))) in table.rows.iter().zip(&rows).enumerate() {
        if &row.name != name {
            return Err(format!("row {i}: name `{}`, reference `{name}`", row.name));
        }
        match (row.time, time) {
            (None, None) => {}
            // Times are written by pandas with ≥10 decimals; 1e-9 s is far below any step.
            (Some(a), Some(e)) if (a - e).abs() <= 1e-9 * (1.0 + e.abs()) => {}
            (a, e) => return Err(format!("row {i} ({name}): time {a:?}, reference {e:?}")),
        }
        for (c, e) in vals {
            let compared = if cols.iter().any(|c| c == "y") {
                c == "y"
            } else {
                c.contains("flow") || c.contains("pressure")
            };
            if !compared {
                continue;
            }
            let k = table
                .column(c)
                .ok_or_else(|| format!("missing column {c}"))?;
            let a = row.values[k];
            let scaled = (a - e).abs() / (1.0 + e.abs());
            checked += 1;
            if !(scaled <= tol) {
                failures += 1;
                if first.is_none() {
                    first = Some(format!(
                        "row {i} {name} t={time:?} {c}: {a} vs {e} (scaled {scaled:.2e})"
                    ));
                }
            }
            if scaled.is_finite() {
                worst = worst.max(scaled);
            } else {
                worst = f64::INFINITY;
            }
        }
    }
    match first {
        Some(f) => Err(format!(
            "{failures}/{checked} values off; worst {worst:.2e}; first: {f}"
        )),
        None => Ok((checked, worst)),
    }
}

#[test]
fn every_svzerod_case_matches_its_reference() {
    let Some(dir) = shared() else {
        println!(
            "SKIP: shared svZeroD cases not found (set CUSP_SHARED or provide <repo>/../shared)"
        );
        return;
    };
    let tsv = std::fs::read_to_string(dir.join("cases.tsv")).expect("cases.tsv");
    let mut lines = tsv.lines();
    let header: Vec<&str> = lines.next().expect("header").split('\t').collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .expect("column in cases.tsv")
    };
    let (c_case, c_in, c_ref, c_exp, c_tol) = (
        col("case"),
        col("input"),
        col("reference"),
        col("expected"),
        col("tolerance"),
    );
    let only = std::env::var("SVZEROD_CASE").ok();
    let mut bad = vec![];
    let mut n = 0;
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split('\t').collect();
        let case = f[c_case];
        if only.as_deref().is_some_and(|o| o != case) {
            continue;
        }
        n += 1;
        let t0 = std::time::Instant::now();
        let result = Model::from_path(dir.join(f[c_in])).and_then(|m| m.simulate());
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let expected = f[c_exp];
        if let Some(msg) = expected.strip_prefix("error: ") {
            match result {
                Err(e) if e.to_string().contains(msg) => {
                    println!("ok    {case:48} expected error: {e}")
                }
                Err(e) => bad.push(format!("{case}: wrong error: {e} (expected `{msg}`)")),
                Ok(_) => bad.push(format!("{case}: ran, but upstream rejects it with `{msg}`")),
            }
            continue;
        }
        let tol: f64 = f[c_tol].parse().expect("tolerance");
        match result {
            Err(e) => bad.push(format!("{case}: {e}")),
            Ok(table) => match compare(&table, &dir.join(f[c_ref]), tol) {
                Ok((k, worst)) => println!(
                    "ok    {case:48} {k:6} values, worst |a−e|/(1+|e|) = {worst:.1e}, {ms:.1} ms"
                ),
                Err(e) => bad.push(format!("{case}: {e}")),
            },
        }
    }
    for b in &bad {
        println!("FAIL  {b}");
    }
    assert!(n > 0, "no case ran");
    assert!(
        bad.is_empty(),
        "{} of {n} svZeroD cases failed:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

//! `cusp lpn run` — svZeroD JSON with svZeroD's columns, native TOML with port flows.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> lpn::scratch::ScratchFile {
    lpn::scratch::ScratchDir::new("lpn-run").file(name)
}

fn cusp(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cusp"))
        .arg("lpn")
        .arg("run")
        .args(args)
        .output()
        .expect("cusp runs")
}

fn csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut l = text.lines();
    let h = l
        .next()
        .unwrap_or_default()
        .split(',')
        .map(String::from)
        .collect();
    (
        h,
        l.map(|r| r.split(',').map(String::from).collect())
            .collect(),
    )
}

#[test]
fn svzerod_json_writes_the_library_table_byte_for_byte() {
    let model = repo().join("lpn/tests/svzerod_models/coronary_junction.json");
    let out = tmp("coronary.csv");
    let o = cusp(&[model.as_os_str(), "-o".as_ref(), out.as_os_str()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let expected = lpn::svzerod::Model::from_path(&model)
        .unwrap()
        .simulate()
        .unwrap()
        .to_csv();
    assert_eq!(std::fs::read_to_string(&out).unwrap(), expected);
    let (h, rows) = csv(&out);
    assert_eq!(h, ["name", "time", "y", "ydot"]);
    assert!(rows.iter().any(|r| r[0] == "volume_im:LCA"));
}

#[test]
fn svzerod_json_matches_the_svzerodsolver_command() {
    // The `svzerodsolver` command of the Python package writes the same CSV layout.
    let py = std::env::var_os("CUSP_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            let p = repo().join("target/venv/bin/python");
            p.is_file().then_some(p)
        });
    let solver = py
        .as_ref()
        .and_then(|p| p.parent().map(|d| d.join("svzerodsolver")))
        .filter(|p| p.is_file());
    let Some(solver) = solver else {
        if std::env::var_os("CI").is_some() {
            panic!("svzerodsolver not found next to CUSP_PYTHON (CI is set); run scripts/test");
        }
        println!("SKIP: svzerodsolver not found (set CUSP_PYTHON or run scripts/test)");
        return;
    };
    let model = repo().join("lpn/tests/svzerod_models/rcr_stenosis.json");
    let (ours, theirs) = (tmp("ours.csv"), tmp("theirs.csv"));
    assert!(cusp(&[model.as_os_str(), "-o".as_ref(), ours.as_os_str()])
        .status
        .success());
    let o = Command::new(&solver)
        .arg(&model)
        .arg(&theirs)
        .output()
        .expect("svzerodsolver runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ((ha, ra), (hb, rb)) = (csv(&ours), csv(&theirs));
    assert_eq!(ha, hb);
    assert_eq!(ra.len(), rb.len());
    for (a, b) in ra.iter().zip(&rb) {
        assert_eq!(a[0], b[0]);
        for k in 1..a.len() {
            let (x, y): (f64, f64) = (a[k].parse().unwrap(), b[k].parse().unwrap());
            // Upstream's own acceptance rule.
            assert!(
                (x - y).abs() <= 1e-7 * (1.0 + y.abs()),
                "{} {}: {x} vs {y}",
                a[0],
                ha[k]
            );
        }
    }
}

#[test]
fn toml_model_is_driven_by_a_flow_csv() {
    let model = repo().join("lpn/models/rcr.toml");
    let flows = tmp("flows.csv");
    std::fs::write(&flows, "time_s,aorta\n0.0,0.0\n0.05,400.0\n0.1,0.0\n").unwrap();
    let out = tmp("rcr.csv");
    let o = cusp(&[
        model.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--flows".as_ref(),
        flows.as_os_str(),
        "--dt".as_ref(),
        "0.001".as_ref(),
        "--duration".as_ref(),
        "0.1".as_ref(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (h, rows) = csv(&out);
    assert_eq!(&h[..3], ["time_s", "flow:aorta", "pressure:aorta"]);
    assert_eq!(rows.len(), 101);
    // The same model driven in process with the same (midpoint) flows gives the same numbers.
    use lpn::Circulation;
    let mut m = lpn::model::Model::from_file(&model).unwrap();
    m.initialize(0).unwrap();
    for (n, r) in rows.iter().enumerate().skip(1) {
        let t_mid = (n as f64 - 0.5) * 1e-3;
        let q = if t_mid < 0.05 {
            400.0 * t_mid / 0.05
        } else {
            400.0 * (0.1 - t_mid) / 0.05
        };
        let p = m
            .advance((n as i64 - 1) * 1_000_000, 1_000_000, &[q])
            .unwrap();
        let (qf, pf): (f64, f64) = (r[1].parse().unwrap(), r[2].parse().unwrap());
        // The CSV carries 17 significant digits; the flow interpolation differs by rounding only.
        assert!(
            (qf - q).abs() <= 1e-9 * (1.0 + q.abs()),
            "row {n}: flow {qf} vs {q}"
        );
        assert!(
            (pf - p[0]).abs() <= 1e-9 * p[0].abs(),
            "row {n}: pressure {pf} vs {}",
            p[0]
        );
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let out = tmp("x.csv");
    let o = cusp(&["model.txt".as_ref(), "-o".as_ref(), out.as_os_str()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains(".json"));
    let bad = tmp("bad.json");
    std::fs::write(&bad, r#"{"simulation_parameters": {"number_of_cardiac_cycles": 1, "number_of_time_pts_per_cardiac_cycle": 5}, "boundary_conditions": [], "vessel": []}"#).unwrap();
    let o = cusp(&[bad.as_os_str(), "-o".as_ref(), out.as_os_str()]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("unknown key `vessel`") && e.contains("vessels"),
        "{e}"
    );
    let flows = tmp("badflows.csv");
    std::fs::write(&flows, "time_s,aortaa\n0,1\n").unwrap();
    let model = repo().join("lpn/models/rcr.toml");
    let o = cusp(&[
        model.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--flows".as_ref(),
        flows.as_os_str(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("aorta") && e.contains("port"), "{e}");
}

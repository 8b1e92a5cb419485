//! The shipped model files load, expose the documented ports and time features, and run.

use lpn::{Circulation, Model, PortKind};
use std::path::Path;

fn models_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/models"))
}

#[test]
fn every_shipped_model_loads_with_its_ports() {
    let expect: &[(&str, &[(&str, PortKind)])] = &[
        ("rcr.toml", &[("aorta", PortKind::Outlet)]),
        ("lv_table.toml", &[("lv", PortKind::Inlet)]),
        ("default_circulation.toml", &[("lv", PortKind::Inlet), ("aorta", PortKind::Outlet)]),
        ("windkessel4.toml", &[("aorta", PortKind::Outlet)]),
        ("elastance_ventricle.toml", &[("lv", PortKind::Inlet)]),
    ];
    for (file, ports) in expect {
        let mut m = Model::from_file(&models_dir().join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let got: Vec<(String, PortKind)> = m.ports().iter().map(|p| (p.name.clone(), p.kind)).collect();
        let want: Vec<(String, PortKind)> = ports.iter().map(|(n, k)| (n.to_string(), *k)).collect();
        assert_eq!(got, want, "{file}");
        let p0 = m.initialize(0).unwrap();
        assert_eq!(p0.len(), ports.len());
        let flows = vec![50.0; ports.len()];
        let mut t = 0;
        for _ in 0..2000 {
            let p = m.advance(t, 1_000_000, &flows).unwrap_or_else(|e| panic!("{file}: {e}"));
            assert!(p.iter().all(|v| v.is_finite()), "{file}: {p:?}");
            t += 1_000_000;
        }
        assert!(m.files().iter().all(|f| f.exists()), "{file}: {:?}", m.files());
    }
}

#[test]
fn default_circulation_matches_its_file() {
    let mut a = Model::default_circulation();
    let mut b = Model::from_file(&models_dir().join("default_circulation.toml")).unwrap();
    assert_eq!(a.parameters(), b.parameters());
    let pa = a.initialize(0).unwrap();
    let pb = b.initialize(0).unwrap();
    assert_eq!(pa, pb);
    for k in 0..300 {
        let q = [100.0 * (k as f64 * 0.01).sin(), 90.0];
        assert_eq!(a.advance(k * 1_000_000, 1_000_000, &q).unwrap(), b.advance(k * 1_000_000, 1_000_000, &q).unwrap());
    }
    assert_eq!(a.files().len(), 2);
    assert_eq!(a.sources()[1].1, std::fs::read_to_string(models_dir().join("lv_pressure.csv")).unwrap());
}

#[test]
fn shipped_lv_table_is_generated_from_the_control_points() {
    // The committed CSV must be exactly what `cargo run -p lpn --example make_lv_table` writes.
    let on_disk = std::fs::read_to_string(models_dir().join("lv_pressure.csv")).unwrap();
    assert_eq!(on_disk, lpn::waveform::lv_table_csv(), "regenerate with `cargo run -p lpn --example make_lv_table`");
}

/// The time features a scene checks its beat and step against: the table's period and the
/// ramp of the default circulation, the elastance's period, rise and fall, none for an RCR.
#[test]
fn shipped_models_name_their_time_features() {
    let features = |file: &str| -> Vec<(String, f64, bool)> {
        let m = Model::from_file(&models_dir().join(file)).unwrap();
        m.time_features().into_iter().map(|f| (f.key, f.seconds, f.periodic)).collect()
    };
    let close = |got: Vec<(String, f64, bool)>, want: &[(&str, f64, bool)]| {
        assert_eq!(got.len(), want.len(), "{got:?}");
        for ((k, s, p), (wk, ws, wp)) in got.iter().zip(want) {
            assert!(k == wk && (s - ws).abs() < 1e-12 && p == wp, "{got:?} against {want:?}");
        }
    };
    close(features("default_circulation.toml"), &[("lv_pressure.table", 0.8, true), ("startup_ramp.duration", 0.1, false)]);
    close(features("elastance_ventricle.toml"), &[("ventricle.period", 0.8, true), ("ventricle.t_contract", 0.22, false), ("ventricle.t_relax", 0.12, false)]);
    assert!(features("rcr.toml").is_empty());
}

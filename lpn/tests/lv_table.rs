//! The project's ventricular pressure table, built from the published control points
//! and smoothing (docs/method.md, "The circulation"), against the shared reference table.

use lpn::waveform::SmoothedPiecewiseLinear;
use std::path::PathBuf;

fn shared_dir() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("CUSP_SHARED").map(PathBuf::from),
        Some(PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared"))),
        Some(PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared"))),
    ];
    candidates.into_iter().flatten().find(|d| d.join("data/aortic_valve_reference").is_dir())
}

// The reference table is the same curve after a 600-term Fourier truncation of a 5 µs sampled
// convolution; we evaluate the convolution exactly and do not truncate. The two agree to
// 4.0e-4 mmHg (measured); tolerance 1e-3 mmHg, 1e-5 of the 143 mmHg peak, far below any
// difference in the control points or the bump (a 1 ms shift of a control point moves the
// curve by ~1 mmHg on the upstroke).
#[test]
fn matches_the_shared_reference_table() {
    let Some(dir) = shared_dir() else {
        println!("SKIP: shared data not found (set CUSP_SHARED or place it at <repo>/../shared)");
        return;
    };
    let path = dir.join("data/aortic_valve_reference/lv_pressure_smoothed_1ms.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let w = SmoothedPiecewiseLinear::lv_reference();
    let mut n = 0;
    let mut worst: f64 = 0.0;
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.starts_with('t')) {
        let mut it = line.split(',').map(|c| c.trim().parse::<f64>().unwrap());
        let (t, p) = (it.next().unwrap(), it.next().unwrap());
        worst = worst.max((w.eval(t) - p).abs());
        n += 1;
    }
    println!("LV table vs shared reference: {n} rows, max |difference| {worst:.2e} mmHg");
    assert!(n >= 800);
    assert!(worst < 1e-3, "{worst}");
}

// The shipped model's table evaluated through the model (smooth interpolation of the 1 ms
// rows) reproduces the exact curve between rows. Observed 7e-7 mmHg; tolerance 1e-5 mmHg,
// which linear interpolation (error about h^2 max|P''|/8, 1e-2 mmHg on the upstroke) or a
// misaligned period would fail.
#[test]
fn model_interpolates_the_exact_curve() {
    use lpn::Circulation;
    let mut m = lpn::Model::from_file(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/models/lv_table.toml"))).unwrap();
    m.initialize(0).unwrap();
    let w = SmoothedPiecewiseLinear::lv_reference();
    let mut worst: f64 = 0.0;
    for k in 0..1600 {
        let t = 0.00037 + k as f64 * 0.0005;
        let p = m.port_pressures_at(t, &[0.0]).unwrap()[0] / lpn::units::MMHG;
        worst = worst.max((p - w.eval(t)).abs());
    }
    println!("shipped table (smooth) vs exact curve between rows: {worst:.2e} mmHg");
    assert!(worst < 1e-5, "{worst}");
}

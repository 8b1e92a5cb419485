//! Steps per second of lpn models, side by side in one run (the machine is shared and noisy:
//! compare the ratios, not the absolute numbers).
//!
//! Run: `cargo run --release -p lpn --example bench_lpn` (or without `--release`: the dev
//! profile is optimised too).
//!
//! Rows:
//! - `rcr closed form`: the paper's hand-written backward-Euler RCR update (the cheapest
//!   possible 0D side; a baseline, not a general network);
//! - `rcr.toml`: the same RCR as a general lpn network (BDF2, dense Newton);
//! - `default_circulation`: LV table (spline) + RCR + start-up ramp;
//! - `elastance_ventricle`: time-varying elastance, ideal mitral valve (state switching);
//! - `closed loop (tanh valve)`: an 8-block closed loop with a smooth valve (Newton iterates).

use lpn::units::MMHG;
use lpn::{Circulation, Model};
use std::hint::black_box;
use std::time::Instant;

const DT_NS: i64 = 8_000; // the paper's 3D step, 8 µs

fn flows_at(t: f64, n: usize) -> Vec<f64> {
    let q = 400.0 * (2.0 * std::f64::consts::PI * t / 0.8).sin().max(0.0);
    vec![q; n]
}

fn bench_model(m: &mut Model, steps: i64) -> f64 {
    m.initialize(0).unwrap();
    let n = m.ports().len();
    // Precompute flows so the loop times the model only.
    let flows: Vec<Vec<f64>> = (0..1000).map(|k| flows_at(k as f64 * 8e-4, n)).collect();
    let start = Instant::now();
    let mut acc = 0.0;
    for k in 0..steps {
        let p = m.advance(k * DT_NS, DT_NS, &flows[(k % 1000) as usize]).unwrap();
        // (`states()` keeps the closed loop, which has no ports, from being optimised away.)
        acc += p.first().copied().unwrap_or(0.0) + m.states()[0];
    }
    black_box(acc);
    steps as f64 / start.elapsed().as_secs_f64()
}

fn bench_closed_form(steps: i64) -> f64 {
    let (rp, c, rd) = (83.6698, 1.67055e-3, 1287.646);
    let dt = DT_NS as f64 * 1e-9;
    let mut pc = 94.0 * MMHG;
    let flows: Vec<f64> = (0..1000).map(|k| flows_at(k as f64 * 8e-4, 1)[0]).collect();
    let start = Instant::now();
    let mut acc = 0.0;
    for k in 0..steps {
        let q = black_box(flows[(k % 1000) as usize]);
        pc = (c / dt * pc + q) / (c / dt + 1.0 / rd);
        acc += pc + rp * q;
    }
    black_box(acc);
    steps as f64 / start.elapsed().as_secs_f64()
}

fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let steps: i64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2_000_000);
    let closed_loop = std::fs::read_to_string(dir.join("../tests/data/closed_loop.toml")).ok();
    println!("lpn steps per second, dt = 8 µs, {steps} steps each (best of 3)");
    println!("{:<28} {:>14} {:>10}", "model", "steps/s", "vs rcr.toml");
    let best = |f: &mut dyn FnMut() -> f64| (0..3).map(|_| f()).fold(0.0, f64::max);
    let mut rcr = Model::from_file(&dir.join("rcr.toml")).unwrap();
    let base = best(&mut || bench_model(&mut rcr, steps));
    let cf = best(&mut || bench_closed_form(steps));
    println!("{:<28} {:>14.0} {:>10.2}", "rcr closed form (baseline)", cf, cf / base);
    println!("{:<28} {:>14.0} {:>10.2}", "rcr.toml", base, 1.0);
    for name in ["default_circulation.toml", "windkessel4.toml", "elastance_ventricle.toml"] {
        let mut m = Model::from_file(&dir.join(name)).unwrap();
        let r = best(&mut || bench_model(&mut m, steps));
        println!("{:<28} {:>14.0} {:>10.2}", name, r, r / base);
    }
    if let Some(text) = closed_loop {
        let mut m = Model::from_toml_str(&text, "closed_loop.toml", &dir).unwrap();
        let r = best(&mut || bench_model(&mut m, steps / 4));
        println!("{:<28} {:>14.0} {:>10.2}", "closed loop (tanh valve)", r, r / base);
    }
}

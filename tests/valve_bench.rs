//! Benchmark: time to build each valve at the resolutions of Δx = 0.1 and 0.05 cm
//! (N = 192, 384), all in one run so the ratios are comparable on a shared machine.
//!
//! ```text
//! cargo test --no-default-features --test valve_bench -- --ignored --nocapture
//! ```
//! (the dev/test profile of this workspace is optimised, opt-level 3).

use cusp::valve::*;

fn cpu_seconds() -> Option<f64> {
    // utime + stime of this process from /proc/self/stat (clock ticks, assumed 100 Hz)
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
}

#[test]
#[ignore = "benchmark; run with --ignored"]
fn valve_build_times() {
    println!("| Δx (cm) | N | unknowns (loaded) | valve | loaded solve (s) | open/fused solve (s) | total wall (s) | process CPU (s) | Newton steps loaded / open |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for dx in [0.1, 0.05] {
        for v in Variant::ALL {
            let spec = ValveSpec::for_dx(v, dx).unwrap();
            let c0 = cpu_seconds().unwrap_or(f64::NAN);
            let t = std::time::Instant::now();
            let valve = build(&spec).unwrap();
            let s = valve.structure().unwrap();
            let sc = valve.scaffold();
            let wall = t.elapsed().as_secs_f64();
            let cpu = cpu_seconds().unwrap_or(f64::NAN) - c0;
            println!(
                "| {dx} | {} | {} | {v} | {:.2} | {:.2} | {wall:.2} | {cpu:.2} | {} / {} |",
                spec.n,
                valve.loaded_stats.unknowns,
                valve.times.loaded,
                valve.times.open,
                valve.loaded_stats.iterations,
                valve.open_stats.iterations
            );
            eprintln!("  {s}; {sc}");
        }
    }
}

//! Benchmarks of the IB operators (ignored in the default test run). Command:
//!
//! ```text
//! cargo test --release --no-default-features --lib ib::bench -- --ignored --nocapture --test-threads=1
//! ```
//!
//! Everything is measured side by side in one run on rayon pools of 1 and 2 threads (the
//! machine is shared; compare ratios). Figures go to docs/bench/ib.md.

use super::interp::{interpolate, spread, spread_thread_buffers, Stencils};
use crate::fluid::Real;
use crate::grid::{Grid, Loc};
use crate::structure::{Family, ForceModel, ForceScratch, Link, Spring, Structure, Target};
use std::time::Instant;

/// The paper's coarse box: Δx = 0.1 cm, 72 × 48 × 112 cells.
pub fn paper_coarse_grid() -> Grid {
    Grid::new([72, 48, 112], 0.1, [-2.5845, -20.8862, -28.2694])
}

/// A stand-in for the valve at Δx = 0.1 (3 layers × 6,336 points of leaflet-like surface with
/// links and inter-layer springs) and an aorta of target points (~31k on a tube): ~50k points.
pub fn synthetic_valve_and_aorta(grid: &Grid) -> Vec<Structure> {
    let e = grid.extent();
    let c = [grid.origin[0] + 0.5 * e[0], grid.origin[1] + 0.5 * e[1], grid.origin[2] + 0.35 * e[2]];
    // Leaflets: a dome r ∈ [0, 1.2] cm, 66 rings × 96 points per layer = 6,336, layers 0.022 cm apart.
    let (nr, nt) = (66usize, 96usize);
    let mut points = Vec::new();
    let mut links = Vec::new();
    let mut springs = Vec::new();
    for layer in 0..3 {
        for i in 0..nr {
            for j in 0..nt {
                let r = 0.05 + 1.15 * i as f64 / (nr - 1) as f64;
                let t = std::f64::consts::TAU * j as f64 / nt as f64;
                let z = c[2] + 0.4 * r * r + 0.022 * layer as f64;
                points.push([c[0] + r * t.cos(), c[1] + r * t.sin(), z]);
                let p = (layer * nr * nt + i * nt + j) as u32;
                let next_t = (layer * nr * nt + i * nt + (j + 1) % nt) as u32;
                links.push(Link { a: p, b: next_t, rest_length: 0.9 * 2.0 * std::f64::consts::PI * r / nt as f64, kappa: 500.0, rate: 57.46, family: Family::Circumferential });
                if i + 1 < nr {
                    links.push(Link { a: p, b: p + nt as u32, rest_length: 0.016, kappa: 500.0, rate: 22.4, family: Family::Radial });
                }
                if layer + 1 < 3 {
                    springs.push(Spring { a: p, b: p + (nr * nt) as u32, rest_length: 0.022, stiffness: 1.0e4 });
                }
            }
        }
    }
    let valve = Structure { name: "valve".into(), points, links, springs, targets: vec![] };
    // Aorta: tube of radius 1.4 cm along z, 9 cm long, spacing ≈ 0.05 cm.
    let (na, nz) = (176usize, 178usize);
    let mut ap = Vec::new();
    for k in 0..nz {
        for j in 0..na {
            let t = std::f64::consts::TAU * j as f64 / na as f64;
            ap.push([c[0] + 1.4 * t.cos(), c[1] + 1.4 * t.sin(), grid.origin[2] + 1.0 + 0.05 * k as f64]);
        }
    }
    let targets = ap.iter().enumerate().map(|(p, x)| Target { point: p as u32, position: *x, stiffness: 5.8e4 }).collect();
    let aorta = Structure { name: "aorta".into(), points: ap, links: vec![], springs: vec![], targets };
    vec![valve, aorta]
}

/// Median wall time (s) of `reps` runs of `f`.
pub fn median_time(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

fn fields<T: Real>(grid: &Grid) -> [Vec<T>; 3] {
    [0, 1, 2].map(|a| (0..grid.len(Loc::Face(a))).map(|i| T::from_f64(((i % 97) as f64) * 0.01)).collect())
}

fn run_operators<T: Real>(label: &str, grid: &Grid, x: &[[f64; 3]], force: &[[f64; 3]], threads: usize) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    pool.install(|| {
        let n = x.len();
        let mut st = Stencils::new();
        let t_st = median_time(9, || st.update(grid, x).expect("markers inside the box"));
        let u = fields::<T>(grid);
        let mut out = vec![[0.0; 3]; n];
        let t_in = median_time(9, || interpolate(&st, [&u[0], &u[1], &u[2]], &mut out));
        let mut f = fields::<T>(grid);
        let t_sp = median_time(9, || {
            let [a, b, c] = &mut f;
            spread(&st, force, [a.as_mut_slice(), b, c])
        });
        let mut bufs = Vec::new();
        let t_tb = median_time(9, || {
            let [a, b, c] = &mut f;
            spread_thread_buffers(&st, force, [a.as_mut_slice(), b, c], &mut bufs)
        });
        let ops = |t: f64| n as f64 / t;
        println!(
            "{label:>4} {threads} thr | stencils {:7.2} ms | interp {:7.2} ms ({:.2e} markers/s, {:.2e} weights/s) | spread plane-gather {:7.2} ms ({:.2e} markers/s) | spread thread-buffers {:7.2} ms ({:.2e} markers/s)",
            1e3 * t_st,
            1e3 * t_in,
            ops(t_in),
            375.0 * ops(t_in),
            1e3 * t_sp,
            ops(t_sp),
            1e3 * t_tb,
            ops(t_tb)
        );
    });
}

/// Kernel operations per second, interpolation and spreading, 1 and 2 threads, f64 and f32
/// fields, at the paper's Δx = 0.1 box with ~50k markers.
#[test]
#[ignore = "benchmark: cargo test --release --no-default-features --lib ib::bench -- --ignored --nocapture --test-threads=1"]
fn interpolation_and_spreading_throughput() {
    let grid = paper_coarse_grid();
    let s = synthetic_valve_and_aorta(&grid);
    let model = ForceModel::new(&s).expect("valid structures");
    let x: Vec<[f64; 3]> = s.iter().flat_map(|s| s.points.iter().cloned()).collect();
    let mut force = vec![[0.0; 3]; x.len()];
    println!("{grid}; {model}");
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
        let mut scratch = ForceScratch::default();
        let t = pool.install(|| median_time(9, || model.forces(&x, &mut scratch, &mut force).expect("sizes match")));
        println!("forces {threads} thr | {:7.2} ms ({:.2e} points/s)", 1e3 * t, x.len() as f64 / t);
    }
    for threads in [1, 2] {
        run_operators::<f64>("f64", &grid, &x, &force, threads);
        run_operators::<f32>("f32", &grid, &x, &force, threads);
    }
}

//! Benchmarks of the IB operators (ignored in the default test run). Command:
//!
//! ```text
//! cargo test --release --no-default-features --lib ib::bench -- --ignored --nocapture --test-threads=1
//! ```
//!
//! Everything is measured side by side in one run on rayon pools of 1 and 2 threads (the
//! machine is shared; compare ratios). Figures go to BENCHMARKS.md, immersed boundary.

use super::baseline::{spread_plane_gather, spread_slabs_by_component, spread_thread_buffers};
use super::interp::{interpolate, interpolate_portable, spread_slabs, spread_slabs_portable, spread_slabs_with, Stencils};
use crate::cpu::fma_available;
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
    // Leaflets: an annular dome r ∈ [0.4, 1.2] cm, 66 rings × 96 points per layer = 6,336
    // (spacing ≈ 0.013–0.08 cm, the paper's leaflet density), layers 0.022 cm apart.
    let (nr, nt) = (66usize, 96usize);
    // Radial spacing along the dome z = 0.4 r² (chord of one ring step, at the mid radius).
    let dr = 0.8 / (nr - 1) as f64;
    let radial = dr * (1.0 + (0.8 * 0.8f64).powi(2)).sqrt();
    let mut points = Vec::new();
    let mut links = Vec::new();
    let mut springs = Vec::new();
    for layer in 0..3 {
        for i in 0..nr {
            for j in 0..nt {
                let r = 0.4 + 0.8 * i as f64 / (nr - 1) as f64;
                let t = std::f64::consts::TAU * j as f64 / nt as f64;
                let z = c[2] + 0.4 * r * r + 0.022 * layer as f64;
                points.push([c[0] + r * t.cos(), c[1] + r * t.sin(), z]);
                let p = (layer * nr * nt + i * nt + j) as u32;
                let next_t = (layer * nr * nt + i * nt + (j + 1) % nt) as u32;
                links.push(Link { a: p, b: next_t, rest_length: 2.0 * r * (std::f64::consts::PI / nt as f64).sin() / 1.01, kappa: 50.0, rate: 57.46, family: Family::Circumferential });
                if i + 1 < nr {
                    links.push(Link { a: p, b: p + nt as u32, rest_length: radial / 1.01, kappa: 50.0, rate: 22.4, family: Family::Radial });
                }
                if layer + 1 < 3 {
                    springs.push(Spring { a: p, b: p + (nr * nt) as u32, rest_length: 0.022, stiffness: 1.0e4 });
                }
            }
        }
    }
    let valve = Structure { name: "valve".into(), points, links, springs, targets: vec![], bends: vec![] };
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
    let aorta = Structure { name: "aorta".into(), points: ap, links: vec![], springs: vec![], targets, bends: vec![] };
    vec![valve, aorta]
}

/// The positions of [`synthetic_valve_and_aorta`] on `grid`, structure after structure.
pub fn synthetic_markers(grid: &Grid) -> Vec<[f64; 3]> {
    synthetic_valve_and_aorta(grid).iter().flat_map(|s| s.points.iter().copied()).collect()
}

/// CPU time (s) this process's threads have spent on a CPU, from /proc/self/task/*/schedstat
/// (Linux; first field, ns). On a shared machine wall time measures the load as much as the
/// code; on-CPU time does not.
pub fn cpu_time() -> f64 {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else { return f64::NAN };
    dir.filter_map(|e| e.ok())
        .filter_map(|e| std::fs::read_to_string(e.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()))
        .sum::<f64>()
        * 1e-9
}

/// (median wall time, mean on-CPU time summed over threads) in s of `reps` runs of `f`.
pub fn median_time(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    f();
    let c0 = cpu_time();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    let cpu = (cpu_time() - c0) / reps as f64;
    t.sort_by(f64::total_cmp);
    (t[reps / 2], cpu)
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
            spread_slabs(&st, force, [a.as_mut_slice(), b, c])
        });
        let t_pg = median_time(9, || {
            let [a, b, c] = &mut f;
            spread_plane_gather(&st, force, [a.as_mut_slice(), b, c])
        });
        let mut bufs = Vec::new();
        let t_tb = median_time(9, || {
            let [a, b, c] = &mut f;
            spread_thread_buffers(&st, force, [a.as_mut_slice(), b, c], &mut bufs)
        });
        let ms = |t: (f64, f64)| format!("{:7.2} ms wall {:7.2} ms cpu", 1e3 * t.0, 1e3 * t.1);
        // Markers per second from CPU time on 1 thread (the work), from wall time otherwise.
        let rate = |t: (f64, f64)| n as f64 / if threads == 1 { t.1 } else { t.0 };
        println!(
            "{label} {threads} thr | stencils {} | interp {} ({:.2e} markers/s = {:.2e} weights/s) | spread slabs {} ({:.2e} markers/s) | spread plane-gather {} ({:.2e} markers/s) | spread thread-buffers {} ({:.2e} markers/s)",
            ms(t_st),
            ms(t_in),
            rate(t_in),
            375.0 * rate(t_in),
            ms(t_sp),
            rate(t_sp),
            ms(t_pg),
            rate(t_pg),
            ms(t_tb),
            rate(t_tb)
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
        println!("forces {threads} thr | {:7.2} ms wall {:7.2} ms cpu", 1e3 * t.0, 1e3 * t.1);
    }
    for threads in [1, 2] {
        run_operators::<f64>("f64", &grid, &x, &force, threads);
        run_operators::<f32>("f32", &grid, &x, &force, threads);
    }
}

/// The full FSI step at the paper's Δx = 0.1 box with ~50k markers: cell-steps per second on 1
/// and 2 threads, f64 and f32 grid fields alternating (two rounds, so that the ratio is read
/// side by side on this shared machine), and where the time goes.
#[test]
#[ignore = "benchmark: cargo test --release --no-default-features --lib ib::bench -- --ignored --nocapture --test-threads=1"]
fn fsi_step_throughput() {
    let grid = paper_coarse_grid();
    let s = synthetic_valve_and_aorta(&grid);
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
        for round in 1..=2 {
            let a = pool.install(|| fsi_steps::<f64>(&grid, &s, threads, round));
            let b = pool.install(|| fsi_steps::<f32>(&grid, &s, threads, round));
            println!("FSI {threads} thr round {round}: f64 / f32 wall per step = {:.2}", a / b);
        }
    }
}

/// Ten timed FSI steps after three warm-up steps (one line of phases); returns wall s per step.
fn fsi_steps<T: Real>(grid: &Grid, s: &[Structure], threads: usize, round: usize) -> f64 {
    use crate::fluid::{BoundaryBuilder, FluidParams, FluidSolver};
    use crate::ib::{IbParams, IbSystem, IbTimes};
    let bnd = BoundaryBuilder::paper(*grid).build().expect("paper boundary");
    let fluid = FluidSolver::<T>::new(*grid, FluidParams::default(), bnd).expect("fluid");
    let mut sys = IbSystem::new(fluid, s, IbParams::default()).expect("IB system");
    let est = sys.stable_dt().expect("estimate");
    let dt = 2.0e-5f64.min(0.5 * est.dt);
    if round == 1 {
        println!("{est}; Δt = {dt:.2e} s");
    }
    for _ in 0..3 {
        sys.step(dt).expect("stable warm-up step");
    }
    let steps = 10;
    let mut times = IbTimes::default();
    let t0 = Instant::now();
    let c0 = cpu_time();
    let mut cg = 0;
    let mut ft = [0.0f64; 5];
    for _ in 0..steps {
        let r = sys.step(dt).expect("stable step");
        times.add(&r.times);
        cg += r.fluid.poisson.iterations;
        let p = &r.fluid.times;
        for (a, b) in ft.iter_mut().zip([p.momentum, p.penalties, p.rhs, p.poisson, p.projection]) {
            *a += b;
        }
    }
    let wall = t0.elapsed().as_secs_f64() / steps as f64;
    let cpu = (cpu_time() - c0) / steps as f64;
    let per = |t: f64| 1e3 * t / steps as f64;
    println!(
        "FSI {} {threads} thr: {:.1} ms/step wall = {:.2e} cell-steps/s ({:.1} ms/step on-CPU = {:.2e} cell-steps per CPU-second) | phases (wall): stencils {:.1} interp {:.1} forces {:.1} spread {:.1} fluid {:.1} (momentum {:.1} penalties {:.1} rhs {:.1} pressure {:.1} projection {:.1}) update {:.1} ms | {:.1} CG its/step | {sys}",
        T::NAME,
        1e3 * wall,
        grid.cells() as f64 / wall,
        1e3 * cpu,
        grid.cells() as f64 / cpu,
        per(times.stencils),
        per(times.interpolate),
        per(times.forces),
        per(times.spread),
        per(times.fluid),
        per(ft[0]),
        per(ft[1]),
        per(ft[2]),
        per(ft[3]),
        per(ft[4]),
        per(times.update),
        cg as f64 / steps as f64
    );
    wall
}

/// What bounds the per-marker cost of the IB operators: ns per marker for the weights
/// (`Stencils::update`), interpolation and slab spreading, 1 thread, f64, with (a) the synthetic
/// valve + aorta in their own order, (b) the same markers sorted along a Morton curve of their
/// cells, (c) every tenth of (b) (a sparse cloud: poor reuse of field rows), and (d) 50,000
/// markers packed into an 8³ grid whose fields fit in L1. If the operators were bound by the
/// memory hierarchy, (b) and (d) would be much cheaper than (a). Interpolation and spreading are
/// timed twice, with the AVX2 + FMA kernels where the CPU has them and with the portable ones. Figures: BENCHMARKS.md,
/// immersed boundary.
#[test]
#[ignore = "benchmark: cargo test --release --no-default-features --lib ib::bench::per_marker_cost -- --ignored --nocapture"]
fn per_marker_cost() {
    let big = paper_coarse_grid();
    let x = synthetic_markers(&big);
    let morton = |grid: &Grid, p: &[f64; 3]| {
        let c = [0, 1, 2].map(|d| ((p[d] - grid.origin[d]) / grid.h) as u64);
        (0..10).fold(0u64, |m, b| m | (0..3).fold(0, |q, d| q | (((c[d] >> b) & 1) << (3 * b + d))))
    };
    let mut sorted = x.clone();
    sorted.sort_by_key(|p| morton(&big, p));
    let sparse: Vec<[f64; 3]> = sorted.iter().step_by(10).cloned().collect();
    let small = Grid::new([8, 8, 8], 0.1, [0.0; 3]);
    let packed: Vec<[f64; 3]> = (0..50_000u64)
        .map(|i| [7919u64, 104_729, 1_299_709].map(|m| 0.3 + 0.2 * ((i * m) % 1000) as f64 / 1000.0))
        .collect();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("thread pool");
    pool.install(|| {
        for (name, grid, pts) in [("valve+aorta, own order", &big, &x), ("Morton order", &big, &sorted), ("every 10th, Morton", &big, &sparse), ("8^3 grid (L1)", &small, &packed)] {
            let force = vec![[1.0, -2.0, 0.5]; pts.len()];
            let mut st = Stencils::new();
            let t_w = median_time(9, || st.update_weights(grid, pts).expect("markers inside the box"));
            let t_st = median_time(9, || st.update(grid, pts).expect("markers inside the box"));
            let u = fields::<f64>(grid);
            let mut out = vec![[0.0; 3]; pts.len()];
            let t_in = median_time(9, || interpolate(&st, [&u[0], &u[1], &u[2]], &mut out));
            let t_inp = median_time(9, || interpolate_portable(&st, [&u[0], &u[1], &u[2]], &mut out));
            let mut f = fields::<f64>(grid);
            let t_sp = median_time(9, || {
                let [a, b, c] = &mut f;
                spread_slabs(&st, &force, [a.as_mut_slice(), b, c])
            });
            let t_spp = median_time(9, || {
                let [a, b, c] = &mut f;
                spread_slabs_portable(&st, &force, [a.as_mut_slice(), b, c])
            });
            let per = |t: (f64, f64)| 1e9 * t.0 / pts.len() as f64;
            println!(
                "{name:24} {:6} markers | ns per marker (wall): weights {:4.0}, + sort {:4.0} | interpolation {:4.0} (portable {:4.0}) | spreading {:4.0} (portable {:4.0}) | AVX2+FMA: {}",
                pts.len(),
                per(t_w),
                per(t_st) - per(t_w),
                per(t_in),
                per(t_inp),
                per(t_sp),
                per(t_spp),
                fma_available()
            );
        }
    });
}

/// The stencil phase's two parts at the paper box (50k markers), 1 and 2 threads, twice each:
/// the weights alone (`Stencils::update_weights`) and with the bucketing for spreading
/// (`Stencils::update`); the difference is the two counting sorts. Figures: BENCHMARKS.md,
/// immersed boundary.
#[test]
#[ignore = "benchmark: cargo test --release --no-default-features --lib ib::bench::stencil_phases -- --ignored --nocapture"]
fn stencil_phases() {
    let grid = paper_coarse_grid();
    let x = synthetic_markers(&grid);
    for threads in [1, 2, 1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut st = Stencils::new();
            let w = median_time(15, || st.update_weights(&grid, &x).unwrap());
            let u = median_time(15, || st.update(&grid, &x).unwrap());
            println!("{threads} thr: weights {:.2} ms (cpu {:.2}) | update {:.2} ms (cpu {:.2})", 1e3 * w.0, 1e3 * w.1, 1e3 * u.0, 1e3 * u.1);
        });
    }
}

/// The earlier slab spreading, component by component (three parallel
/// loops per pass), against the default (one parallel loop over the chunks of all three
/// components per pass): the same sums in the same order, timed alternately in one process.
#[test]
#[ignore = "benchmark: cargo test --release --no-default-features --lib ib::bench::spreading_tasks_joint_vs_by_component -- --ignored --nocapture"]
fn spreading_tasks_joint_vs_by_component() {
    let grid = crate::ib::bench::paper_coarse_grid();
    let x = crate::ib::bench::synthetic_markers(&grid);
    let force: Vec<[f64; 3]> = (0..x.len()).map(|i| [(i % 7) as f64 - 3.0, (i % 5) as f64 - 2.0, 1.0]).collect();
    let mut st = Stencils::new();
    st.update(&grid, &x).expect("markers inside the box");
    let fma = fma_available();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| {
            let mut f = [vec![0.0f64; grid.len(Loc::Face(0))], vec![0.0; grid.len(Loc::Face(1))], vec![0.0; grid.len(Loc::Face(2))]];
            let mut out = [[vec![0.0f64; 0], vec![], vec![]], [vec![], vec![], vec![]]];
            let mut t = [Vec::new(), Vec::new()];
            for r in 0..40 {
                for (v, tv) in t.iter_mut().enumerate() {
                    f.iter_mut().for_each(|c| c.iter_mut().for_each(|x| *x = 0.0));
                    let [a, b, c] = &mut f;
                    let t0 = std::time::Instant::now();
                    if v == 0 {
                        spread_slabs_by_component(&st, &force, [a.as_mut_slice(), b, c], fma);
                    } else {
                        spread_slabs_with(&st, &force, [a.as_mut_slice(), b, c], fma);
                    }
                    if r >= 4 {
                        tv.push(t0.elapsed().as_secs_f64() * 1e3);
                    }
                    if r == 39 {
                        out[v] = f.clone();
                    }
                }
            }
            assert_eq!(out[0], out[1], "the two task orders give the same bits");
            for v in &mut t {
                v.sort_by(f64::total_cmp);
            }
            let m = t[0].len() / 2;
            println!(
                "spreading 72×48×112, {} markers, f64, {threads} thr: by component min {:.2} / median {:.2} ms; joint min {:.2} / median {:.2} ms; median ratio {:.2}",
                x.len(), t[0][0], t[0][m], t[1][0], t[1][m], t[0][m] / t[1][m]
            );
        });
    }
}

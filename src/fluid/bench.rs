//! Fluid-step benchmark at the paper's box (run explicitly; it is not part of the default
//! test run):
//!
//! ```text
//! cargo test --no-default-features --lib fluid::bench -- --ignored --nocapture --test-threads 1
//! ```
//!
//! Sweeps the grid (Δx = 0.2 and 0.1 cm over the 7.2 × 4.8 × 11.2 cm box), the storage type
//! (f64, f32) and the rayon pool size (1, 2 threads), all in one run so the ratios are
//! measured side by side on the same (shared, noisy) machine. Set-up as in the paper: zero-
//! pressure lower faces, an inlet disk on x+ and an outlet disk on z+ as ports, all penalties
//! on, an interior mask (two joined tubes), Δt = 2·10⁻⁵ s. Reports cell-steps per second,
//! the time per phase, CG iterations per step, and the memory-traffic roofline estimate.

use super::*;
use crate::grid::{Grid, Side};
use lpn::PortKind;
use std::time::Instant;

fn setup<T: Real>(h: f64, rtol: f64) -> FluidSolver<T> {
    let n = [
        (7.2 / h).round() as usize,
        (4.8 / h).round() as usize,
        (11.2 / h).round() as usize,
    ];
    let g = Grid::new(n, h, [0.0; 3]);
    let r = 1.2;
    let (yc, zc) = (2.4, 8.0);
    let (xc, yc2) = (3.6, 2.4);
    let bnd = BoundaryBuilder::paper(g)
        .port(Side::X_HI, "lv", PortKind::Inlet, |x| {
            (x[1] - yc).powi(2) + (x[2] - zc).powi(2) < r * r
        })
        .port(Side::Z_HI, "ao", PortKind::Outlet, |x| {
            (x[0] - xc).powi(2) + (x[1] - yc2).powi(2) < r * r
        })
        .build()
        .expect("benchmark boundary");
    let mut s = FluidSolver::<T>::new(
        g,
        FluidParams {
            poisson_rtol: rtol,
            ..FluidParams::default()
        },
        bnd,
    )
    .expect("benchmark solver");
    let mut inside = vec![false; g.cells()];
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let x = g.position(crate::grid::Loc::Cell, i, j, k);
                let tube_x =
                    x[0] > xc && (x[1] - yc).powi(2) + (x[2] - zc).powi(2) < (r + 0.2).powi(2);
                let tube_z =
                    x[2] < zc + r && (x[0] - xc).powi(2) + (x[1] - yc2).powi(2) < (r + 0.2).powi(2);
                inside[Grid::index(n, i, j, k)] =
                    tube_x || tube_z || (x[2] > zc - r && (x[0] - xc).abs() < r);
            }
        }
    }
    s.set_interior_mask(&inside).expect("mask");
    let mut pen = Penalties::paper();
    pen.startup_until = 0.0; // measure the steady-state cost (the clamp only adds a multiply)
    s.set_penalties(pen).expect("penalties");
    s.set_port_pressure(0, 120.0 * lpn::units::MMHG);
    s.set_port_pressure(1, 80.0 * lpn::units::MMHG);
    s
}

struct Row {
    label: String,
    cells: usize,
    threads: usize,
    cell_steps_per_s: f64,
    ms_per_step: f64,
    iters: f64,
    max_div: f64,
    times: PhaseTimes,
    roofline: f64,
}

fn run<T: Real>(h: f64, rtol: f64, threads: usize, warm: usize, steps: usize) -> Row {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| {
        let mut s = setup::<T>(h, rtol);
        let g = *s.grid();
        // A body force like the IB's: smooth, O(10⁴) dyn/cm³ in a band.
        let f = FaceField::<T>::from_fn(g, |a, x| {
            if a == 2 && (x[2] - 6.0).abs() < 0.5 {
                1e4
            } else {
                0.0
            }
        });
        let dt = 2e-5;
        for _ in 0..warm {
            s.step(dt, &f).expect("warm-up step");
        }
        let mut t = PhaseTimes::default();
        let mut its = 0usize;
        let mut max_div: f64 = 0.0;
        let t0 = Instant::now();
        for _ in 0..steps {
            let r = s.step(dt, &f).expect("step");
            its += r.poisson.iterations;
            max_div = max_div.max(r.max_divergence);
            t.momentum += r.times.momentum;
            t.penalties += r.times.penalties;
            t.rhs += r.times.rhs;
            t.poisson += r.times.poisson;
            t.projection += r.times.projection;
        }
        let wall = t0.elapsed().as_secs_f64();
        let cells = g.cells();
        let iters = its as f64 / steps as f64;
        // Traffic model (values moved per cell per step, neighbours assumed cached): predictor
        // 15, rhs 4, initial residual and norm 5, projection 7; per CG iteration ≈ 47: matvec
        // 2, fused update 6, r·z 2, direction update 3, V-cycle ≈ 34 (8 half sweeps ≈ 23,
        // residual 3, transfers 3.5, coarse levels 1/7 of the fine work). Bandwidth: STREAM
        // triad 25 GB/s on 1 core, 40 GB/s on 2 (assumed for the 2-core benchmark machine).
        let bytes = std::mem::size_of::<T>() as f64 * (31.0 + 47.0 * iters);
        let bw = if threads == 1 { 25e9 } else { 40e9 };
        Row {
            label: format!(
                "{}×{}×{} {} rtol {:.0e}",
                g.n[0],
                g.n[1],
                g.n[2],
                T::NAME,
                s.params().poisson_rtol.max(100.0 * T::EPSILON)
            ),
            cells,
            threads,
            cell_steps_per_s: cells as f64 * steps as f64 / wall,
            ms_per_step: 1e3 * wall / steps as f64,
            iters,
            max_div,
            times: PhaseTimes {
                momentum: t.momentum / wall,
                penalties: t.penalties / wall,
                rhs: t.rhs / wall,
                poisson: t.poisson / wall,
                projection: t.projection / wall,
            },
            roofline: bw / bytes,
        }
    })
}

#[test]
#[ignore = "benchmark: cargo test --no-default-features --lib fluid::bench -- --ignored --nocapture --test-threads 1"]
fn bench_fluid_step() {
    let mut rows = Vec::new();
    for &(h, warm, steps) in &[(0.2, 3, 20), (0.1, 3, 10)] {
        for threads in [1, 2] {
            rows.push(run::<f64>(h, 1e-9, threads, warm, steps));
            rows.push(run::<f64>(h, 1e-7, threads, warm, steps));
            // f64 at the tolerance f32 can reach, to separate precision from tolerance.
            rows.push(run::<f64>(
                h,
                100.0 * f32::EPSILON as f64,
                threads,
                warm,
                steps,
            ));
            rows.push(run::<f32>(h, 1e-9, threads, warm, steps));
        }
    }
    println!("| grid | threads | cell-steps/s | ms/step | CG its/step | max div·Δt | momentum | penalties | rhs | Poisson | projection | roofline cell-steps/s |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {} | {:.3e} | {:.1} | {:.1} | {:.1e} | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.2e} |",
            r.label,
            r.threads,
            r.cell_steps_per_s,
            r.ms_per_step,
            r.iters,
            r.max_div * 2e-5,
            100.0 * r.times.momentum,
            100.0 * r.times.penalties,
            100.0 * r.times.rhs,
            100.0 * r.times.poisson,
            100.0 * r.times.projection,
            r.roofline
        );
        let _ = r.cells;
    }
}

/// Where the Poisson time goes: each fine-level kernel at the paper box, f64 and f32, 1 and 2
/// threads, in one run.
#[test]
#[ignore = "benchmark: cargo test --no-default-features --lib fluid::bench -- --ignored --nocapture --test-threads 1"]
fn bench_poisson_kernels() {
    fn one<T: Real>(threads: usize) -> Vec<(&'static str, f64)> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let s = setup::<T>(0.1, 1e-9);
            let n = s.grid().n;
            let dir = s.boundary().dirichlet_flags();
            let mut p = Poisson::<T>::new(n, &dir).expect("poisson");
            p.kernel_timings(10)
        })
    }
    let cells = 72.0 * 48.0 * 112.0;
    let cols = [one::<f64>(1), one::<f64>(2), one::<f32>(1), one::<f32>(2)];
    println!("| kernel (72×48×112) | f64 1 thr ns/cell | f64 2 thr | f32 1 thr | f32 2 thr |");
    println!("|---|---|---|---|---|");
    for i in 0..cols[0].len() {
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} |",
            cols[0][i].0,
            1e9 * cols[0][i].1 / cells,
            1e9 * cols[1][i].1 / cells,
            1e9 * cols[2][i].1 / cells,
            1e9 * cols[3][i].1 / cells
        );
    }
}

/// Smoother and cycle, side by side in one run on 1 thread, timed by on-CPU time of the
/// thread (the machine is shared; wall time is printed alongside): (a) the fine-level
/// red–black half sweep, strided scalar vs vectorised; (b) the whole fluid step at
/// 72×48×112, rtol 10⁻⁷, with several numbers of sweep pairs per smoothing step on the finest
/// and on the coarser levels, the solvers stepped alternately so that all see the same
/// machine state.
#[test]
#[ignore = "benchmark: cargo test --no-default-features --lib fluid::bench::bench_smoother -- --ignored --nocapture --test-threads 1"]
fn bench_smoother() {
    fn sweeps<T: Real>() -> Option<[f64; 4]> {
        let s = setup::<T>(0.1, 1e-7);
        let n = s.grid().n;
        let dir = s.boundary().dirichlet_flags();
        let mut p = Poisson::<T>::new(n, &dir).expect("poisson");
        p.sweep_timings(20)
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    pool.install(|| {
        let cells = 72.0 * 48.0 * 112.0;
        let (Some(a), Some(b)) = (sweeps::<f64>(), sweeps::<f32>()) else {
            println!("SKIP bench_smoother: /proc/thread-self/schedstat not readable");
            return;
        };
        println!("| half sweep, 72×48×112, 1 thread | scalar CPU ns/cell | vector CPU ns/cell | speed-up (CPU) | scalar wall | vector wall |");
        println!("|---|---|---|---|---|---|");
        for (name, t) in [("f64", a), ("f32", b)] {
            println!(
                "| {name} | {:.2} | {:.2} | {:.2}× | {:.2} | {:.2} |",
                1e9 * t[0] / cells,
                1e9 * t[1] / cells,
                t[0] / t[1],
                1e9 * t[2] / cells,
                1e9 * t[3] / cells
            );
        }
        let g = *setup::<f64>(0.1, 1e-7).grid();
        let f = FaceField::<f64>::from_fn(g, |a, x| {
            if a == 2 && (x[2] - 6.0).abs() < 0.5 {
                1e4
            } else {
                0.0
            }
        });
        let dt = 2e-5;
        // Sweep pairs (finest level, coarser levels) per smoothing step; the first is the default.
        let configs = [(2, 2), (1, 1), (2, 3), (3, 2), (3, 3), (3, 4), (4, 4)];
        let mut solvers: Vec<FluidSolver<f64>> = configs
            .iter()
            .map(|&(fs, cs)| {
                let mut s = setup::<f64>(0.1, 1e-7);
                s.poisson.set_sweeps(fs, cs);
                s
            })
            .collect();
        for s in solvers.iter_mut() {
            for _ in 0..3 {
                s.step(dt, &f).expect("warm-up step");
            }
        }
        let steps = 8;
        let m = configs.len();
        let (mut cpu, mut wall, mut its) = (vec![0.0f64; m], vec![0.0f64; m], vec![0usize; m]);
        for _ in 0..steps {
            for (w, s) in solvers.iter_mut().enumerate() {
                let (c0, t0) = (Poisson::<f64>::thread_cpu_ns().unwrap_or(0), Instant::now());
                let r = s.step(dt, &f).expect("step");
                wall[w] += t0.elapsed().as_secs_f64();
                cpu[w] += (Poisson::<f64>::thread_cpu_ns().unwrap_or(0) - c0) as f64 * 1e-9;
                its[w] += r.poisson.iterations;
            }
        }
        println!();
        println!("| fluid step 72×48×112 f64 rtol 1e-7, 1 thread: sweep pairs (finest, coarser) | CG its/step | CPU ms/step | cell-steps/s (CPU) | wall ms/step |");
        println!("|---|---|---|---|---|");
        for (w, (fs, cs)) in configs.iter().enumerate() {
            let ms = 1e3 * cpu[w] / steps as f64;
            println!(
                "| ({fs}, {cs}){} | {:.2} | {:.1} | {:.3e} | {:.1} |",
                if w == 0 { " (default)" } else { "" },
                its[w] as f64 / steps as f64,
                ms,
                cells / (ms * 1e-3),
                1e3 * wall[w] / steps as f64
            );
        }
    });
}

/// The f64 CG with z left in the f32 V-cycle's iterate (and r rounded into its right-hand side
/// by the update) against the one that widens z into its own array: the same solve (bitwise,
/// test `lazy_z_is_bitwise_the_materialised_z`) at 72×48×112 with the paper's boundary, timed
/// alternately in one process, 1 and 2 threads; prints the median of 9 pairs.
#[test]
#[ignore = "benchmark: cargo test --release --no-default-features --lib fluid::bench::bench_cg_lazy_z -- --ignored --nocapture --test-threads 1"]
fn bench_cg_lazy_z() {
    let s = setup::<f64>(0.1, 1e-9);
    let n = s.grid().n;
    let dir = s.boundary().dirichlet_flags();
    let len = n[0] * n[1] * n[2];
    let b0: Vec<f64> = (0..len).map(|i| ((i * 7919) % 1013) as f64 * 1e-3 - 0.5).collect();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| {
            let mut ps = Poisson::<f64>::new(n, &dir).expect("poisson");
            let mut run = |eager: bool| {
                ps.eager_z = eager;
                let (mut p, mut b) = (vec![0.0; len], b0.clone());
                let t = Instant::now();
                let st = ps.solve(&mut p, &mut b, 1e-8, 100).expect("converges");
                (t.elapsed().as_secs_f64() / st.iterations as f64, st.iterations)
            };
            let mut ratios = Vec::new();
            let (mut te, mut tl) = (Vec::new(), Vec::new());
            for _ in 0..9 {
                let (e, ie) = run(true);
                let (l, il) = run(false);
                assert_eq!(ie, il);
                ratios.push(e / l);
                te.push(e);
                tl.push(l);
            }
            let med = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            println!(
                "CG {threads} thr: ms per iteration, z widened {:.3} / z lazy {:.3}; median ratio of pairs {:.3}",
                1e3 * med(&mut te),
                1e3 * med(&mut tl),
                med(&mut ratios)
            );
        });
    }
}

/// The predictor's interior rows compiled for AVX2 against the baseline build of the same
/// code (bitwise the same output), at the paper box, f64 and f32, β = 0 and 0.1, 1 and 2
/// threads: ms for the three components, median of 9 alternated pairs.
#[test]
#[ignore = "benchmark: cargo test --release --no-default-features --lib fluid::bench::bench_predictor -- --ignored --nocapture --test-threads 1"]
fn bench_predictor() {
    fn one<T: Real>(threads: usize, beta: f64) {
        let mut s = setup::<T>(0.1, 1e-7);
        let g = *s.grid();
        for a in 0..3 {
            for (i, v) in s.u.c[a].iter_mut().enumerate() {
                *v = T::from_f64(((i * 7919) % 1013) as f64 * 0.1 - 50.0);
            }
        }
        let co = momentum::MomentumCoeffs {
            nu: T::from_f64(0.035 / 1.06),
            inv_h: T::from_f64(1.0 / g.h),
            inv_h2: T::from_f64(1.0 / (g.h * g.h)),
            dt: T::from_f64(2e-5),
            c_new: T::from_f64(1.5),
            c_old: T::from_f64(0.5),
            dt_over_rho: T::from_f64(2e-5 / 1.06),
            convection: momentum::Convection::Centred,
            upwind: T::from_f64(beta),
            eta: T::from_f64(0.25),
            damp_all: false,
        };
        let force: FaceField<T> = FaceField::zeros(g);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| {
            let mut run = |avx2: bool| {
                let t = Instant::now();
                for a in 0..3 {
                    momentum::predict(a, &g, &s.u.c, &force.c[a], &s.boundary.faces, s.outside.as_deref(), &co, &mut s.nhist.c[a], &mut s.ustar.c[a], avx2);
                }
                t.elapsed().as_secs_f64()
            };
            let (mut tv, mut tb) = (Vec::new(), Vec::new());
            for _ in 0..9 {
                tv.push(run(true));
                tb.push(run(false));
            }
            let med = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                1e3 * v[v.len() / 2]
            };
            let (v, b) = (med(&mut tv), med(&mut tb));
            println!("predictor {} β = {beta}, {threads} thr: AVX2 {v:.2} ms / baseline build {b:.2} ms ({:.2}×)", T::NAME, b / v);
        });
    }
    for threads in [1, 2] {
        for beta in [0.0, 0.1] {
            one::<f64>(threads, beta);
            one::<f32>(threads, beta);
        }
    }
}

//! The measured stability boundary of the explicit IB step against Δx and against the
//! structure's stiffness, beside the a-priori estimates (`scene::stability::auto_dt`: the
//! Gershgorin bound of `ib::stability::stable_dt`, the power-iteration estimate, CFL, viscous).
//!
//! Set-up: a tricuspid valve from `crate::valve` (N = 48, two scaffold layers, its target
//! points), every stiffness (links, springs, targets) times s ∈ {1, 10, 100}, in a walled box of
//! side ≈ 4 cm with the whole z− side a pressure patch at 10 mmHg and z+ at 0, Δx ∈ {0.4, 0.2,
//! 0.1} cm. A trial runs 300 steps at a fixed Δt; it is stable when no step returns an error
//! (the IB checks: non-finite, a marker moving > h/4 in a step; the fluid's CFL ≤ 0.5 and
//! finiteness). The boundary is bracketed by growing Δt ×1.5 from the Gershgorin bound until a
//! trial fails, then bisected 6 times (resolution (hi − lo)/64).
//!
//! Heavy (minutes on 2 cores), so ignored by default:
//!
//! ```text
//! CARGO_TARGET_DIR=target/h-stability cargo test --no-default-features --test stability_boundary -- --ignored --nocapture
//! ```
//!
//! `CUSP_BOUNDARY_DX=0.4,0.2` and `CUSP_BOUNDARY_STIFFNESS=1,10` restrict the spacings and the
//! stiffness factors. Results: BENCHMARKS.md, stability limits.

use cusp::fluid::{BoundaryBuilder, FluidParams, FluidSolver};
use cusp::grid::{Grid, Side};
use cusp::ib::{IbError, IbParams, IbSystem};
use cusp::scene::stability::auto_dt;
use cusp::structure::Structure;
use cusp::valve::{self, ValveSpec, Variant};
use lpn::units::MMHG;

const STEPS: usize = 300;

fn valve_box(v: &valve::Valve, h: f64, stiff: f64) -> IbSystem<f64> {
    let mut structures: Vec<Structure> = vec![v.structure().expect("leaflets"), v.scaffold()];
    for s in &mut structures {
        s.links.iter_mut().for_each(|l| l.kappa *= stiff);
        s.springs.iter_mut().for_each(|l| l.stiffness *= stiff);
        s.targets.iter_mut().for_each(|t| t.stiffness *= stiff);
    }
    let n = (4.0 / h).round() as usize;
    let ext = n as f64 * h;
    let grid = Grid::new([n, n, n], h, [-0.5 * ext, -0.5 * ext, 0.9 - 0.5 * ext]);
    let bnd = BoundaryBuilder::walls(grid).fixed_pressure_side(Side::Z_LO, "lv", 10.0 * MMHG).fixed_pressure_side(Side::Z_HI, "aorta", 0.0).build().expect("boundary");
    let fluid = FluidSolver::new(grid, FluidParams::default(), bnd).expect("fluid");
    IbSystem::new(fluid, &structures, IbParams::default()).expect("valve inside the box")
}

/// None when stable over STEPS steps, else a short name of what stopped it.
fn trial(v: &valve::Valve, h: f64, stiff: f64, dt: f64) -> Option<String> {
    let mut sys = valve_box(v, h, stiff);
    for _ in 0..STEPS {
        if let Err(e) = sys.step(dt) {
            return Some(match e {
                IbError::NonFinite { step, .. } => format!("non-finite at step {step}"),
                IbError::MovedTooFar { step, moved_h, .. } => format!("moved {moved_h:.2} h at step {step}"),
                IbError::Fluid { step, message, .. } => format!("fluid at step {step}: {}", if message.contains("CFL") { "CFL" } else { "non-finite" }),
                other => format!("{other}"),
            });
        }
    }
    None
}

#[test]
#[ignore = "minutes: the measured stability boundary (BENCHMARKS.md, stability limits)"]
fn measured_stability_boundary() {
    let dxs: Vec<f64> = std::env::var("CUSP_BOUNDARY_DX")
        .ok()
        .map(|s| s.split(',').filter_map(|t| t.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![0.4, 0.2, 0.1]);
    let spec = ValveSpec { scaffold_layers: 2, ..ValveSpec::new(Variant::Tricuspid, 48) };
    let v = valve::build(&spec).expect("valve builds");
    let mut unsafe_bounds = Vec::new();
    println!("| Δx (cm) | stiffness | Gershgorin Δt_IB (s) | power Δt_IB (s) | CFL at 400 cm/s (s) | measured largest stable Δt (s) | measured / Gershgorin | measured / power | first failure above |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for &h in &dxs {
        let stiffs: Vec<f64> = std::env::var("CUSP_BOUNDARY_STIFFNESS")
            .ok()
            .map(|s| s.split(',').filter_map(|t| t.trim().parse().ok()).collect())
            .unwrap_or_else(|| vec![1.0, 10.0, 100.0]);
        for &stiff in &stiffs {
            let t0 = std::time::Instant::now();
            let mut sys = valve_box(&v, h, stiff);
            let a = auto_dt(&mut sys, 1.0, 400.0).expect("estimate");
            let est = a.ib.dt;
            let power = a.ib_power.map(|p| p.dt).unwrap_or(f64::NAN);
            let mut lo = est;
            let lo_fail = trial(&v, h, stiff, lo);
            if let Some(f) = &lo_fail {
                // The bound itself failed: bisect below it instead (reported as a ratio < 1).
                println!("<!-- Δx {h} ×{stiff}: the Gershgorin bound {est:.3e} s failed: {f} -->");
                lo = est / 64.0;
            }
            let mut hi = if lo_fail.is_some() { est } else { est * 1.5 };
            let mut why = lo_fail.clone().unwrap_or_default();
            if lo_fail.is_none() {
                let mut grow = 0;
                loop {
                    match trial(&v, h, stiff, hi) {
                        Some(f) => {
                            why = f;
                            break;
                        }
                        None => {
                            lo = hi;
                            hi *= 1.5;
                            grow += 1;
                            if grow > 12 {
                                why = "none up to 130× the bound".into();
                                break;
                            }
                        }
                    }
                }
            }
            for _ in 0..6 {
                let mid = 0.5 * (lo + hi);
                match trial(&v, h, stiff, mid) {
                    None => lo = mid,
                    Some(f) => {
                        hi = mid;
                        why = f;
                    }
                }
            }
            println!(
                "| {h} | ×{stiff} | {est:.3e} | {power:.3e} | {:.3e} | {lo:.3e} (unstable at {hi:.3e}) | {:.2} | {:.2} | {why} |",
                a.cfl,
                lo / est,
                lo / power
            );
            eprintln!("Δx {h} ×{stiff}: {:.1} s", t0.elapsed().as_secs_f64());
            // The Gershgorin bound is meant to be safe: the measured limit must not lie below it.
            if let Some(f) = lo_fail {
                unsafe_bounds.push(format!("Δx {h} ×{stiff}: the a-priori bound {est:.3e} s is not stable ({f})"));
            }
        }
    }
    assert!(unsafe_bounds.is_empty(), "{unsafe_bounds:#?}");
}

/// One aorta-scene state of [`aorta_stability_boundary`]: the valve's configuration at t = 0
/// and the port pressures (mmHg) held over a trial.
struct AortaState {
    name: &'static str,
    start: &'static str,
    p_lv: f64,
    p_ao: f64,
}

/// The two states where the leaflets are stiffest: the closed valve under the peak diastolic
/// load (the loaded equilibrium, P_Ao 95 mmHg as the 0.2 and 0.1 cm beats reach just after
/// closure, P_LV 5) and the open valve at peak systole (the FSI initial configuration, P_LV 125
/// and P_Ao 100 mmHg, so forward flow accelerates through it).
const AORTA_STATES: [AortaState; 2] = [
    AortaState { name: "closed", start: "loaded", p_lv: 5.0, p_ao: 95.0 },
    AortaState { name: "open", start: "open", p_lv: 125.0, p_ao: 100.0 },
];

fn env_list(key: &str, default: &str) -> Vec<String> {
    std::env::var(key).unwrap_or_else(|_| default.to_string()).split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect()
}

/// What a trial of [`aorta_stability_boundary`] measured: None when stable, else what stopped
/// it; the mean wall time of a step and the mean pressure-solve iterations.
fn aorta_trial(ib: &mut cusp::ib::IbSystem<f64>, start: &cusp::ib::IbState<f64>, dt: f64, steps: usize) -> (Option<String>, f64, f64) {
    ib.restore(start).expect("restore");
    let t0 = std::time::Instant::now();
    let mut iters = 0usize;
    for n in 0..steps {
        match ib.step(dt) {
            Ok(r) => iters += r.fluid.poisson.iterations,
            Err(e) => {
                // The policy's one-line reason (the same words a run's rollback logs).
                let what = format!("step {}: {}", n + 1, cusp::scene::dt_policy::short_reason(&e));
                return (Some(what), t0.elapsed().as_secs_f64() / (n + 1) as f64, iters as f64 / (n + 1).max(1) as f64);
            }
        }
    }
    (None, t0.elapsed().as_secs_f64() / steps as f64, iters as f64 / steps as f64)
}

/// The measured stability boundary of the shipped aorta scenes (`scenes/aorta-<valve>.toml`,
/// f64 fields, the rung's valve N and wall) in the two stiffest states of [`AORTA_STATES`],
/// against the power-iteration estimate the run starts from (60 iterations). The start-up
/// clamp is off (the state of a beat after its first 0.1 s). A trial runs `CUSP_AORTA_STEPS`
/// (300) steps at a fixed Δt from the state; the boundary is bracketed from the estimate (×1.25
/// up, ×0.8 down) and bisected three times (resolution 1/8 of the bracket). Heavy (an hour at
/// Δx = 0.05 cm on 2 cores):
///
/// ```text
/// CUSP_AORTA_DX=0.1,0.075,0.05 CUSP_AORTA_VALVES=tricuspid,lc-rc cargo test --release --test stability_boundary aorta -- --ignored --nocapture
/// ```
#[test]
#[ignore = "an hour at 0.05 cm: the measured stability boundary of the aorta scenes (BENCHMARKS.md, stability limits)"]
fn aorta_stability_boundary() {
    use cusp::scene::fsi::Scene3d;
    use cusp::scene::Scene;
    let steps: usize = std::env::var("CUSP_AORTA_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(STEPS);
    let dxs: Vec<f64> = env_list("CUSP_AORTA_DX", "0.1").iter().map(|s| s.parse().expect("CUSP_AORTA_DX: numbers")).collect();
    let valves = env_list("CUSP_AORTA_VALVES", "tricuspid,lc-rc");
    let states = env_list("CUSP_AORTA_STATES", "closed,open");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    println!("| Δx (cm) | valve | state | cells | markers | power Δt_IB (s) | measured largest stable Δt (s) | / power | first failure above | s per step | CG iterations |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut below = Vec::new();
    for &h in &dxs {
        for valve in &valves {
            for st in AORTA_STATES.iter().filter(|s| states.iter().any(|n| n == s.name)) {
                let t0 = std::time::Instant::now();
                let sets = vec![format!("valve.start=\"{}\"", st.start), format!("grid.rung={h}"), "output.plots=false".to_string()];
                let scene = match Scene::from_file_with(&root.join(format!("scenes/aorta-{valve}.toml")), &sets).expect("scene") {
                    Scene::Aorta(a) => a,
                    _ => panic!("an aorta scene"),
                };
                let mut a = scene.build(h).expect("build");
                let mut pen = a.ib.fluid().penalties().clone();
                pen.startup_until = 0.0;
                a.ib.fluid_mut().set_penalties(pen).expect("penalties");
                for (i, (name, _)) in a.ib.fluid().ports().into_iter().enumerate() {
                    let p = if name == "lv" { st.p_lv } else { st.p_ao };
                    a.ib.fluid_mut().set_port_pressure(i, p * lpn::units::MMHG);
                }
                let est = a.ib.stable_dt_power(cusp::scene::dt_policy::COLD_ITERATIONS).expect("power estimate").dt;
                let start = a.ib.save();
                let cells = a.ib.fluid().grid().n.iter().product::<usize>();
                let markers = a.ib.positions().len();
                eprintln!("Δx {h} {valve} {}: built in {:.1} s, {cells} cells, {markers} markers, power Δt {est:.3e} s", st.name, t0.elapsed().as_secs_f64());
                let mut timing = (0.0, 0.0, 0);
                let mut run = |ratio: f64, timing: &mut (f64, f64, usize)| {
                    let (f, s, it) = aorta_trial(&mut a.ib, &start, ratio * est, steps);
                    eprintln!("  {ratio:.4} × power: {} ({s:.3} s/step, {it:.2} CG)", f.as_deref().unwrap_or("stable"));
                    if f.is_none() {
                        timing.0 += s;
                        timing.1 += it;
                        timing.2 += 1;
                    }
                    f
                };
                let (mut lo, mut hi, mut why);
                match run(1.0, &mut timing) {
                    None => {
                        lo = 1.0;
                        hi = 1.25;
                        loop {
                            match run(hi, &mut timing) {
                                Some(f) => {
                                    why = f;
                                    break;
                                }
                                None if hi > 8.0 => {
                                    why = "none up to 8× the estimate".into();
                                    break;
                                }
                                None => {
                                    lo = hi;
                                    hi *= 1.25;
                                }
                            }
                        }
                    }
                    Some(f) => {
                        why = f;
                        hi = 1.0;
                        lo = 0.8;
                        while let Some(f) = run(lo, &mut timing) {
                            why = f;
                            hi = lo;
                            lo *= 0.8;
                            assert!(lo > 0.05, "unstable down to {lo} × the estimate");
                        }
                        below.push(format!("Δx {h} {valve} {}: the power estimate {est:.3e} s is not stable", st.name));
                    }
                }
                for _ in 0..3 {
                    let mid = 0.5 * (lo + hi);
                    match run(mid, &mut timing) {
                        None => lo = mid,
                        Some(f) => {
                            hi = mid;
                            why = f;
                        }
                    }
                }
                let n = timing.2.max(1) as f64;
                println!(
                    "| {h} | {valve} | {} | {cells} | {markers} | {est:.3e} | {:.3e} (unstable at {:.3e}) | {lo:.3} | {why} | {:.3} | {:.2} |",
                    st.name,
                    lo * est,
                    hi * est,
                    timing.0 / n,
                    timing.1 / n
                );
                eprintln!("Δx {h} {valve} {}: {:.1} s", st.name, t0.elapsed().as_secs_f64());
            }
        }
    }
    // Reported, not asserted: where the estimate itself is not stable the safety must cover it.
    for b in &below {
        println!("<!-- {b} -->");
    }
}

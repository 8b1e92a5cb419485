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

//! The extremes matrix. Every case either stays stable with finite, physically sane
//! numbers (bounds stated per case) or stops with the typed instability error whose message
//! names the step, the time, the place and the stable-Δt estimate: never a NaN, never a panic.
//!
//! 0D side: the 0D scene (`scene::zero_d`, the default circulation of lpn/models) with
//! parameters changed through `lpn::Model::set_parameter`. 3D side: a tiny IB system (a
//! tricuspid valve from `crate::valve` with N = 24 and its targets and scaffold, in a 16³ box of
//! walls with a pressure patch below and above), ≤ 200 steps per case.
//!
//! Run: `cargo test --no-default-features --test extremes -- --nocapture` (prints every case).

use cusp::fluid::{BoundaryBuilder, FluidParams, FluidSolver};
use cusp::grid::{Grid, Side};
use cusp::ib::{IbError, IbParams, IbSystem};
use cusp::scene::stability::{auto_dt, check_zero_d_dt, zero_d_coupling_limit};
use cusp::scene::{zero_d, Scene};
use cusp::structure::Structure;
use cusp::valve::{self, ValveSpec, Variant};
use lpn::units::MMHG;
use std::path::PathBuf;

// ---------------------------------------------------------------------------------------------
// 0D side

fn zero_d_scene(dt: f64) -> zero_d::ZeroDScene {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let text = format!(
        "kind = \"0d\"\nname = \"extreme\"\n[circulation]\nmodel = \"lpn/models/default_circulation.toml\"\n\
         [valve]\nresistance = 5.0\ninertance = 0.4\n\
         [time]\ndt = {dt:e}\nperiod = 0.8\nmax_beats = 12\nmin_beats = 3\nperiodic_tolerance_mmHg = 0.01\n"
    );
    match Scene::parse(&text, "extremes", &repo) {
        Ok(Scene::ZeroD(s)) => s,
        Ok(_) => panic!("not a 0D scene"),
        Err(e) => panic!("{e}"),
    }
}

/// Runs the 0D scene with `set` applied to the circulation.
fn run_zero_d(dt: f64, set: &[(&str, f64)]) -> cusp::error::Result<zero_d::ZeroDSummary> {
    let scene = zero_d_scene(dt);
    let mut circ = scene.circulation()?;
    for (name, v) in set {
        circ.set_parameter(name, *v)?;
    }
    zero_d::run(&scene, &mut circ, None)
}

/// Physically sane beat: every number finite; 0 ≤ diastolic ≤ mean ≤ systolic, and the aorta
/// never exceeds the ventricle's table maximum (142.71 mmHg) by more than `over` mmHg (the
/// valve's inertance can carry flow on for a moment after the pressures cross; the default
/// scene measures +0 mmHg at R = 5); cardiac output in [0, 15] L/min (the table's ventricle
/// cannot pump more than its filling allows: SV ≤ 200 ml at 75 bpm).
fn assert_sane_0d(s: &zero_d::ZeroDSummary, over: f64) {
    let b = s.last_beat;
    for v in [b.systolic_mmhg, b.diastolic_mmhg, b.mean_mmhg, b.cardiac_output_l_min, b.peak_flow_ml_s, b.p_lv_max_mmhg] {
        assert!(v.is_finite(), "non-finite number in {b:?}");
    }
    assert!(0.0 <= b.diastolic_mmhg && b.diastolic_mmhg <= b.mean_mmhg && b.mean_mmhg <= b.systolic_mmhg, "{b:?}");
    assert!(b.systolic_mmhg <= 142.71 + over, "systolic {} above P_LV max + {over}", b.systolic_mmhg);
    assert!((0.0..=15.0).contains(&b.cardiac_output_l_min), "CO {}", b.cardiac_output_l_min);
}

/// The 0D instability error names the time and the non-finite pressures.
fn assert_zero_d_instability(e: &cusp::Error) {
    let m = e.to_string();
    assert!(m.contains("non-finite state at t ="), "not the instability error: {m}");
}

// Compliance 1e-6 cm⁵/dyn (1670× stiffer Windkessel, R_d·C = 1.3 ms, 13 steps): the lpn
// integrator is implicit, so this stays stable; the aorta then follows Q·(R_p + R_d) during
// ejection and drops to near 0 in diastole.
#[test]
fn zero_d_capacitance_1e_minus_6() {
    let s = run_zero_d(1e-4, &[("windkessel.c", 1e-6)]);
    println!("C = 1e-6: {s:?}");
    let s = s.expect("implicit lpn integration is stable at any C");
    assert_sane_0d(&s, 1.0);
    // Diastole: P_Ao decays with τ = 1.3 ms over ≈ 0.5 s, to below 1 mmHg.
    assert!(s.last_beat.diastolic_mmhg < 1.0, "{:?}", s.last_beat);
}

// Resistances ×100. The valve's R ×100 (500 dyn·s/cm⁵) is implicit in the valve step: stable
// and sane, and the flow is resistance-limited: peak Q ≤ (P_LV,max − P_Ao,min)/R (the largest
// driving difference over R; inertance only lowers it), and less cardiac output than at R = 5.
// The Windkessel's R_p ×100 (8367) crosses the explicit-coupling limit Δt < 2L/(R_p − R) =
// 9.6e-5 s at Δt = 1e-4 s (module doc of scene::zero_d): `check_zero_d_dt` must refuse it with
// the limit in the message; the run itself must not produce NaN (finite or the error).
#[test]
fn zero_d_resistance_times_100() {
    let scene = zero_d_scene(1e-4);
    let base = run_zero_d(1e-4, &[]).unwrap();
    let mut circ = scene.circulation().unwrap();
    let mut sc = scene.clone();
    sc.valve.resistance *= 100.0;
    let s = zero_d::run(&sc, &mut circ, None);
    println!("valve R ×100: {:?}", s.as_ref().map(|s| s.last_beat));
    let s = s.expect("the valve resistance is implicit");
    assert_sane_0d(&s, 0.0);
    let b = s.last_beat;
    let q_bound = (b.p_lv_max_mmhg - b.diastolic_mmhg) * MMHG / sc.valve.resistance;
    assert!(b.peak_flow_ml_s <= q_bound, "peak Q {} above ΔP/R = {q_bound}", b.peak_flow_ml_s);
    assert!(b.cardiac_output_l_min < base.last_beat.cardiac_output_l_min, "{b:?}");

    let r_p = 83.6698 * 100.0;
    let mut circ = scene.circulation().unwrap();
    circ.set_parameter("windkessel.r_p", r_p).unwrap();
    let limit = zero_d_coupling_limit(5.0, 0.4, &circ).unwrap();
    assert!((limit - 2.0 * 0.4 / (r_p - 5.0)).abs() < 1e-15 && limit < 1e-4, "{limit}");
    let e = check_zero_d_dt(&scene, &circ).expect_err("Δt = 1e-4 s is above the limit").to_string();
    println!("R_p ×100: {e}");
    assert!(e.contains("time.dt") && e.contains("9.567e-5"), "{e}");
    match zero_d::run(&scene, &mut circ, None) {
        Ok(s) => {
            let b = s.last_beat;
            println!("R_p ×100 past the limit ran on: {b:?}");
            for v in [b.systolic_mmhg, b.diastolic_mmhg, b.mean_mmhg, b.cardiac_output_l_min] {
                assert!(v.is_finite());
            }
        }
        Err(e) => assert_zero_d_instability(&e),
    }
    // R_d ×100 (the peripheral resistance: severe afterload) keeps the coupling limit, passes
    // the check, stays stable and sane.
    let mut circ = scene.circulation().unwrap();
    circ.set_parameter("windkessel.r_d", 1287.646 * 100.0).unwrap();
    assert!(check_zero_d_dt(&scene, &circ).is_ok());
    let s = zero_d::run(&scene, &mut circ, None).expect("R_d does not enter the coupling limit");
    assert_sane_0d(&s, 1.0);
}

// Explicit coupling with a large step: 2× and 4× the coupling limit 2L/(R_p − R) ≈ 10.2 ms
// (Δt = 20 ms, 40 ms: whole steps per 0.8 s beat). `check_zero_d_dt` must refuse both; run
// anyway they must not produce NaN. (Measured: at 20 ms the loop runs on to a finite but
// unphysical 222 mmHg systolic from a 143 mmHg ventricle — hence the check.)
#[test]
fn zero_d_explicit_coupling_large_step() {
    let limit = 2.0 * 0.4 / (83.6698 - 5.0);
    for dt in [0.02, 0.04] {
        let scene = zero_d_scene(dt);
        let mut circ = scene.circulation().unwrap();
        let e = check_zero_d_dt(&scene, &circ).expect_err("above the coupling limit").to_string();
        assert!(e.contains("stability limit") && e.contains(&format!("{limit:.3e}")), "{e}");
        match zero_d::run(&scene, &mut circ, None) {
            Ok(s) => {
                println!("Δt = {dt}: ran on past the limit, {:?}", s.last_beat);
                assert!(s.last_beat.systolic_mmhg.is_finite() && s.last_beat.cardiac_output_l_min.is_finite());
            }
            Err(e) => {
                println!("Δt = {dt}: {e}");
                assert_zero_d_instability(&e);
            }
        }
    }
    // Half the limit passes the check, is stable and close to the reference step (1e-4 s):
    // the coupling's one-step lag at Δt = 5 ms moves the systolic pressure by < 10 mmHg.
    let scene = zero_d_scene(0.005);
    assert!(check_zero_d_dt(&scene, &scene.circulation().unwrap()).is_ok());
    let fine = run_zero_d(1e-4, &[]).unwrap();
    let coarse = run_zero_d(0.005, &[]).unwrap();
    println!("Δt = 5 ms: {:?}", coarse.last_beat);
    assert_sane_0d(&coarse, 1.0);
    let d = (coarse.last_beat.systolic_mmhg - fine.last_beat.systolic_mmhg).abs();
    assert!(d < 10.0, "systolic {} vs {}", coarse.last_beat.systolic_mmhg, fine.last_beat.systolic_mmhg);
}

// ---------------------------------------------------------------------------------------------
// 3D side

/// Valve (N = 24, two scaffold layers) in a walled box of n³ cells of spacing h, a pressure
/// patch over the whole z− side (`p_lv`) and z+ side (0); all stiffnesses times `stiff`.
fn valve_box(h: f64, n: usize, p_lv: f64, stiff: f64) -> IbSystem<f64> {
    let spec = ValveSpec { scaffold_layers: 2, ..ValveSpec::new(Variant::Tricuspid, 24) };
    let v = valve::build(&spec).expect("valve builds");
    let mut structures: Vec<Structure> = vec![v.structure().expect("leaflets"), v.scaffold()];
    for s in &mut structures {
        s.links.iter_mut().for_each(|l| l.kappa *= stiff);
        s.springs.iter_mut().for_each(|l| l.stiffness *= stiff);
        s.targets.iter_mut().for_each(|t| t.stiffness *= stiff);
    }
    let ext = n as f64 * h;
    let grid = Grid::new([n, n, n], h, [-0.5 * ext, -0.5 * ext, 0.9 - 0.5 * ext]);
    let bnd = BoundaryBuilder::walls(grid).fixed_pressure_side(Side::Z_LO, "lv", p_lv).fixed_pressure_side(Side::Z_HI, "aorta", 0.0).build().expect("boundary");
    let fluid = FluidSolver::new(grid, FluidParams::default(), bnd).expect("fluid");
    IbSystem::new(fluid, &structures, IbParams::default()).expect("valve inside the box")
}

/// Bernoulli's speed √(2Δp/ρ) bounds what a pressure drop can accelerate fluid to.
fn bernoulli(dp: f64) -> f64 {
    (2.0 * dp / 1.0).sqrt()
}

/// Outcome of `steps` IB steps at `dt`.
fn run_3d(sys: &mut IbSystem<f64>, dt: f64, steps: usize) -> Result<f64, IbError> {
    let mut umax = 0.0f64;
    for _ in 0..steps {
        let r = sys.step(dt)?;
        umax = umax.max(r.fluid.max_velocity);
    }
    Ok(umax)
}

/// Stable and sane: every marker finite and inside the box, max |u| finite and below
/// 2·√(2Δp/ρ) (energy: a pressure drop Δp accelerates fluid to at most √(2Δp/ρ); the factor 2
/// allows for the discrete transients of the first steps), and no marker farther than 0.5 cm
/// from where it started (200 steps of a few 10 µs move a leaflet ≲ 0.2 cm).
fn assert_sane_3d(sys: &IbSystem<f64>, x0: &[[f64; 3]], umax: f64, dp: f64) {
    assert!(umax.is_finite() && umax < 2.0 * bernoulli(dp), "max |u| = {umax} cm/s vs Bernoulli {}", bernoulli(dp));
    let g = *sys.fluid().grid();
    let e = g.extent();
    for (p, (x, a)) in sys.positions().iter().zip(x0).enumerate() {
        for d in 0..3 {
            assert!(x[d].is_finite() && x[d] > g.origin[d] && x[d] < g.origin[d] + e[d], "marker {p} at {x:?}");
        }
        let m = ((x[0] - a[0]).powi(2) + (x[1] - a[1]).powi(2) + (x[2] - a[2]).powi(2)).sqrt();
        assert!(m < 0.5, "marker {p} moved {m} cm");
    }
    for v in sys.fluid().velocity().c.iter().flatten() {
        assert!(v.is_finite());
    }
}

/// The typed instability error: names the step, the time, a place (marker position or grid
/// location) and a stable-Δt estimate.
fn assert_instability(e: &IbError) {
    let m = e.to_string();
    println!("  -> {m}");
    match e {
        IbError::NonFinite { step, stable, .. } | IbError::MovedTooFar { step, stable, .. } => {
            assert!(*step >= 1);
            assert!(stable.bound.is_some() || stable.power.is_some(), "no estimate in {m}");
            assert!(m.contains("stable Δt"), "{m}");
        }
        IbError::Fluid { message, .. } => {
            assert!(message.contains("unstable") && message.contains("largest stable dt"), "{m}");
        }
        other => panic!("not an instability error: {other}"),
    }
    assert!(m.contains("step") && m.contains("t = ") && m.contains(" cm") || m.contains("near ("), "{m}");
}

const DP: f64 = 10.0 * MMHG;

// Δt at 0.5×, 1× and 2× the a-priori estimate (the Gershgorin bound, a guaranteed-stable limit
// for the linearised step): 0.5× and 1× must be stable and sane over 200 steps; 2× may go
// either way (the bound is conservative; BENCHMARKS.md, stability limits measures by how much).
#[test]
fn three_d_dt_at_half_one_and_twice_the_estimate() {
    for (factor, must_hold) in [(0.5, true), (1.0, true), (2.0, false)] {
        let mut sys = valve_box(0.25, 16, DP, 1.0);
        let a = auto_dt(&mut sys, 1.0, 400.0).unwrap();
        let dt = factor * a.min_limit();
        println!("{factor}× estimate: Δt = {dt:.3e} s ({a})");
        let x0 = sys.positions().to_vec();
        match run_3d(&mut sys, dt, 200) {
            Ok(u) => assert_sane_3d(&sys, &x0, u, DP),
            Err(e) => {
                assert!(!must_hold, "{factor}× the estimate must be stable: {e}");
                assert_instability(&e);
            }
        }
    }
}

// A step far past the estimate (30×) must stop with the typed error, not run on or write NaN.
#[test]
fn three_d_large_step_stops_with_the_error() {
    let mut sys = valve_box(0.25, 16, DP, 1.0);
    let a = auto_dt(&mut sys, 1.0, 400.0).unwrap();
    let e = run_3d(&mut sys, 30.0 * a.min_limit(), 200).expect_err("30× the estimate must be unstable");
    assert_instability(&e);
}

// Valve stiffness ×10: its own automatic Δt is stable and sane; the estimate shrinks by about
// √10 when the IB limit binds (Δt_IB ∝ k^{-1/2}, exactly for the Gershgorin bound: 1e-12).
#[test]
fn three_d_stiffness_times_10() {
    let mut soft = valve_box(0.25, 16, DP, 1.0);
    let mut stiff = valve_box(0.25, 16, DP, 10.0);
    let a1 = auto_dt(&mut soft, 0.5, 400.0).unwrap();
    let a10 = auto_dt(&mut stiff, 0.5, 400.0).unwrap();
    println!("×1: {a1}\n×10: {a10}");
    let r = a1.ib.dt / a10.ib.dt;
    assert!((r - 10f64.sqrt()).abs() < 1e-9, "IB estimate ratio {r}");
    let x0 = stiff.positions().to_vec();
    let u = run_3d(&mut stiff, a10.dt, 200).expect("stiff valve at its own automatic Δt");
    assert_sane_3d(&stiff, &x0, u, DP);
}

// Pressures ×2 (hypertension: 20 mmHg across the valve instead of 10) at the automatic Δt:
// stable, and the speeds stay under the doubled Bernoulli bound.
#[test]
fn three_d_pressures_times_2() {
    let mut sys = valve_box(0.25, 16, 2.0 * DP, 1.0);
    let a = auto_dt(&mut sys, 0.5, 400.0).unwrap();
    let x0 = sys.positions().to_vec();
    match run_3d(&mut sys, a.dt, 200) {
        Ok(u) => {
            println!("pressures ×2: max |u| {u:.1} cm/s");
            assert_sane_3d(&sys, &x0, u, 2.0 * DP);
        }
        Err(e) => panic!("pressures ×2 at the automatic Δt must be stable: {e}"),
    }
}

// The coarsest grid: h = 0.4 cm (the valve's 1.25 cm radius spans about 3 cells), 12³ cells,
// at the automatic Δt: stable and sane.
#[test]
fn three_d_coarsest_grid() {
    let mut sys = valve_box(0.4, 12, DP, 1.0);
    let a = auto_dt(&mut sys, 0.5, 400.0).unwrap();
    println!("h = 0.4: {a}");
    let x0 = sys.positions().to_vec();
    let u = run_3d(&mut sys, a.dt, 200).expect("coarsest grid at its automatic Δt");
    assert_sane_3d(&sys, &x0, u, DP);
}

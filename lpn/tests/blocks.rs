//! The remaining blocks against exact solutions — prescribed flow, the RC
//! Windkessel, the isovolumic elastance chamber — and BDF2's variable-step form.

use lpn::units::MMHG;
use lpn::{Circulation, Model};
use std::f64::consts::PI;
use std::path::Path;

fn model(text: &str) -> Model {
    Model::from_toml_str(text, "test.toml", Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

fn obs(m: &Model, name: &str) -> f64 {
    m.observables().into_iter().find(|o| o.0 == name).unwrap_or_else(|| panic!("no observable {name}")).1
}

// A constant prescribed flow into a capacitor: P = P0 + q·t/C is linear in t, which BDF2 and
// backward Euler integrate exactly; only round-off remains (1e-12 relative over 1000 steps).
#[test]
fn prescribed_flow_fills_a_capacitor_exactly() {
    let mut m = model(
        r#"
name = "fill"
[[block]]
name = "pump"
kind = "flow"
inlet = "ground"
outlet = "n"
q = 25.0
[[block]]
name = "cap"
kind = "capacitor"
inlet = "n"
outlet = "ground"
c = 2.0e-3
p0_mmHg = 10.0
"#,
    );
    m.initialize(0).unwrap();
    let dt = 1_000_000;
    for k in 0..1000i64 {
        m.advance(k * dt, dt, &[]).unwrap();
        let t = ((k + 1) * dt) as f64 * 1e-9;
        let exact = 10.0 * MMHG + 25.0 * t / 2.0e-3;
        assert!((obs(&m, "P_n") - exact).abs() < 1e-12 * exact, "t = {t}");
        assert_eq!(obs(&m, "Q_pump"), 25.0);
    }
}

// RC Windkessel under constant inflow: P = Q·R + (P0 − Q·R)·e^{−t/RC}. At dt = 1 ms with
// RC = 2.15 s the BDF2 error is ≈ (dt²/τ²)·|P0 − QR| ≈ 1e-7 × 4e4 dyn/cm²; bound 0.05 dyn/cm².
#[test]
fn rc_windkessel_matches_exact_solution() {
    let (r, c, q, p0) = (1287.646, 1.67055e-3, 93.33, 80.0 * MMHG);
    let mut m = model(&format!(
        r#"
name = "rc"
[[port]]
name = "aorta"
kind = "outlet"
[[block]]
name = "wk"
kind = "rc"
inlet = "aorta"
r = {r}
c = {c}
p0 = {p0}
"#
    ));
    m.initialize(0).unwrap();
    let dt = 1_000_000;
    let mut worst: f64 = 0.0;
    for k in 0..3000i64 {
        let p = m.advance(k * dt, dt, &[q]).unwrap()[0];
        let t = ((k + 1) * dt) as f64 * 1e-9;
        let exact = q * r + (p0 - q * r) * (-t / (r * c)).exp();
        worst = worst.max((p - exact).abs());
    }
    assert!(worst < 0.05, "{worst} dyn/cm2");
}

// An isolated elastance chamber (no flow) keeps its volume and follows P = E(t)(V − V0)
// exactly at every step, with E from the cosine activation: E_min at rest, E_max at the end
// of contraction (t_onset + t_contract).
#[test]
fn isovolumic_elastance_chamber() {
    let mut m = model(
        r#"
name = "iso"
[[block]]
name = "lv"
kind = "elastance_chamber"
node = "lv"
e_max = 3000.0
e_min = 100.0
v0 = 10.0
v_init = 130.0
period = 0.8
t_onset = 0.1
t_contract = 0.3
t_relax = 0.2
[[block]]
name = "closed"
kind = "valve"
inlet = "lv"
outlet = "sink"
r_open = 1.0
[[block]]
name = "sink"
kind = "pressure"
node = "sink"
p_mmHg = 1000.0
"#,
    );
    m.initialize(0).unwrap();
    let dt = 1_000_000;
    for k in 0..1600i64 {
        m.advance(k * dt, dt, &[]).unwrap();
        let t = ((k + 1) * dt) as f64 * 1e-9;
        let tau = (t - 0.1).rem_euclid(0.8);
        let e = if tau < 0.3 {
            0.5 * (1.0 - (PI * tau / 0.3).cos())
        } else if tau < 0.5 {
            0.5 * (1.0 + (PI * (tau - 0.3) / 0.2).cos())
        } else {
            0.0
        };
        let want = (100.0 + 2900.0 * e) * 120.0;
        assert_eq!(m.states()[0], 130.0, "volume kept at step {k}");
        assert!((obs(&m, "P_lv") - want).abs() < 1e-9 * want, "t = {t}: {} vs {want}", obs(&m, "P_lv"));
    }
}

/// Max error of the RCR (paper's values) under sinusoidal inflow with a repeating pattern of
/// step sizes (ns), scaled by `scale`.
fn rcr_error_with_pattern(pattern: &[i64], scale: i64, t_end_ns: i64) -> f64 {
    let (rp, c, rd, p0) = (83.6698, 1.67055e-3, 1287.646, 80000.0);
    let mut m = model(&format!(
        "name = \"rcr\"\n[[port]]\nname = \"aorta\"\nkind = \"outlet\"\n[[block]]\nname = \"wk\"\nkind = \"rcr\"\ninlet = \"aorta\"\nr_p = {rp}\nc = {c}\nr_d = {rd}\np0 = {p0}\n"
    ));
    m.initialize(0).unwrap();
    let w = 2.0 * PI / 0.8;
    let (qc, qs) = (90.0, 150.0);
    let tau = rd * c;
    let d = 1.0 + w * w * tau * tau;
    let (a, b) = (rd * qs / d, -rd * qs * w * tau / d);
    let exact = |t: f64| qc * rd + a * (w * t).sin() + b * (w * t).cos() + (p0 - qc * rd - b) * (-t / tau).exp() + rp * (qc + qs * (w * t).sin());
    let (mut t, mut k, mut err) = (0i64, 0usize, 0.0f64);
    while t < t_end_ns {
        let dt = pattern[k % pattern.len()] / scale;
        let t1 = (t + dt) as f64 * 1e-9;
        let p = m.advance(t, dt, &[qc + qs * (w * t1).sin()]).unwrap()[0];
        err = err.max((p - exact(t1)).abs());
        t += dt;
        k += 1;
    }
    err
}

// Variable steps: a caller whose step alternates (ω = 2, then 1/2, inside the BDF2
// zero-stability bound 1 + √2) keeps second order: halving every step divides the error by
// 4 (band [3.6, 4.4]). Beyond the bound a step falls back to backward Euler, so a caller that
// jumps ×10 every 10th step is first order (ratio 2, band [1.7, 2.3]) yet stays bounded:
// 0.1 mmHg at these steps (measured 0.040 mmHg at the coarser one).
#[test]
fn variable_steps_keep_second_order() {
    let pattern = [1_000_000, 2_000_000];
    let e1 = rcr_error_with_pattern(&pattern, 1, 1_600_000_000);
    let e2 = rcr_error_with_pattern(&pattern, 2, 1_600_000_000);
    println!("alternating 1/2 ms: {e1:.3e}, halved {e2:.3e}");
    assert!((3.6..4.4).contains(&(e1 / e2)), "ratio {} ({e1}, {e2})", e1 / e2);
    let mut jumpy = vec![200_000; 9];
    jumpy.push(2_000_000);
    let j1 = rcr_error_with_pattern(&jumpy, 1, 1_600_000_000);
    let j2 = rcr_error_with_pattern(&jumpy, 2, 1_600_000_000);
    println!("x10 jumps: {j1:.3e} ({:.4} mmHg), halved {j2:.3e}", j1 / MMHG);
    assert!((1.7..2.3).contains(&(j1 / j2)), "ratio {}", j1 / j2);
    assert!(j1 < 0.1 * MMHG, "{j1}");
}

// A closed valve with a leak resistance passes exactly ΔP/r_closed backwards (1e-12
// relative), and opens again with ΔP/r_open forwards when the pressure difference reverses.
#[test]
fn leaky_valve_backflow_is_exact() {
    for (dp_mmhg, want_r) in [(-80.0, 1.0e7), (30.0, 20.0)] {
        let mut m = model(&format!(
            r#"
name = "leak"
[[block]]
name = "up"
kind = "pressure"
node = "a"
p_mmHg = {dp_mmhg}
[[block]]
name = "v"
kind = "valve"
inlet = "a"
outlet = "ground"
r_open = 20.0
r_closed = 1.0e7
"#
        ));
        m.initialize(0).unwrap();
        m.advance(0, 1_000_000, &[]).unwrap();
        let want = dp_mmhg * MMHG / want_r;
        let q = obs(&m, "Q_v");
        assert!((q - want).abs() <= 1e-12 * want.abs(), "ΔP {dp_mmhg} mmHg: {q} vs {want}");
    }
}

//! The network integrator (BDF2 with a backward-Euler start) against exact solutions,
//! its observed order, A-/L-stability at extreme parameters, volume conservation, valves, and
//! exact save/restore.

use lpn::units::{s_to_ns, MMHG};
use lpn::{Circulation, Model, Snapshot};
use std::f64::consts::PI;
use std::path::Path;

fn model(text: &str) -> Model {
    Model::from_toml_str(text, "test.toml", Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

const RCR: &str = r#"
name = "rcr"
[[port]]
name = "aorta"
kind = "outlet"
[[block]]
name = "wk"
kind = "rcr"
inlet = "aorta"
r_p = 83.6698
c = 1.67055e-3
r_d = 1287.646
p0 = 80000.0
"#;

const RP: f64 = 83.6698;
const C: f64 = 1.67055e-3;
const RD: f64 = 1287.646;
const P0: f64 = 80000.0;

/// Exact aortic pressure of the RCR under inflow Q(t) = q_c + q_s sin(ωt), P_c(0) = P0.
fn rcr_exact(t: f64, q_c: f64, q_s: f64, w: f64) -> f64 {
    let tau = RD * C;
    let d = 1.0 + w * w * tau * tau;
    let a = RD * q_s / d;
    let b = -RD * q_s * w * tau / d;
    let pc = q_c * RD + a * (w * t).sin() + b * (w * t).cos() + (P0 - q_c * RD - b) * (-t / tau).exp();
    pc + RP * (q_c + q_s * (w * t).sin())
}

/// Max |P − P_exact| over [0, t_end] for the RCR at step dt; the port flow passed for a step
/// is the inflow at the step's end (the implicit method evaluates its inputs there).
fn rcr_error(dt_ns: i64, t_end_ns: i64, q_c: f64, q_s: f64, w: f64) -> f64 {
    let mut m = model(RCR);
    m.initialize(0).unwrap();
    let mut t = 0;
    let mut err: f64 = 0.0;
    while t < t_end_ns {
        let t1 = (t + dt_ns) as f64 * 1e-9;
        let q = q_c + q_s * (w * t1).sin();
        let p = m.advance(t, dt_ns, &[q]).unwrap()[0];
        err = err.max((p - rcr_exact(t1, q_c, q_s, w)).abs());
        t += dt_ns;
    }
    err
}

// RCR under constant inflow: exact solution is an exponential approach to Q·R_d. At dt = 1 ms
// (τ = 2.15 s) the BDF2 error is O(dt²/τ²)·P ≈ 2e-7·1e5 dyn/cm²; the bound 1e-2 dyn/cm²
// (1e-5 mmHg) holds with margin and would fail for a first-order method (error ≈ 5e-4·P).
#[test]
fn rcr_constant_inflow_matches_exact_solution() {
    let e = rcr_error(1_000_000, 2_000_000_000, 93.33, 0.0, 0.0);
    assert!(e < 1e-2, "max error {e} dyn/cm2");
}

// Observed order from two step sizes with sinusoidal inflow (75 bpm). The asymptotic ratio is
// 4 for a second-order method; [3.7, 4.3] allows the pre-asymptotic term at these steps and
// fails for first order (ratio 2).
#[test]
fn rcr_sinusoidal_inflow_is_second_order() {
    let w = 2.0 * PI / 0.8;
    let e1 = rcr_error(4_000_000, 1_600_000_000, 90.0, 150.0, w);
    let e2 = rcr_error(2_000_000, 1_600_000_000, 90.0, 150.0, w);
    let ratio = e1 / e2;
    let order = ratio.log2();
    println!("RCR sinusoid: err(4 ms) = {e1:.3e}, err(2 ms) = {e2:.3e}, observed order {order:.3}");
    assert!((3.7..4.3).contains(&ratio), "ratio {ratio}, order {order}");
    // And accurate in absolute terms: 5e-3 mmHg at the 2 ms step (observed 1.6e-3).
    assert!(e2 < 5e-3 * MMHG, "{e2}");
}

fn rc_discharge_model(r: f64, c: f64) -> Model {
    // Capacitor and resistor to ground, as separate blocks: exercises KCL at a node.
    model(&format!(
        r#"
name = "rc_discharge"
[[block]]
name = "cap"
kind = "capacitor"
inlet = "n"
outlet = "ground"
c = {c:e}
p0 = 1.0e5
[[block]]
name = "leak"
kind = "resistor"
inlet = "n"
outlet = "ground"
r = {r:e}
"#
    ))
}

// RC discharge against exp(−t/RC) to 1e-10 relative at a fine step (dt = 5 µs, RC = 1 s,
// over one time constant). Expected error: BDF2 global ≈ (dt²/3)·t ≈ 8e-12, the backward-Euler
// first step adds dt²/2 ≈ 1.3e-11, and 2e5 steps of round-off ≈ 2e5·1e-16 = 2e-11.
#[test]
fn rc_discharge_to_1e_minus_10() {
    let mut m = rc_discharge_model(1.0e3, 1.0e-3);
    m.initialize(0).unwrap();
    let dt = 5_000;
    let mut worst: f64 = 0.0;
    for k in 0..200_000i64 {
        m.advance(k * dt, dt, &[]).unwrap();
        let t = ((k + 1) * dt) as f64 * 1e-9;
        let p = m.states()[0];
        worst = worst.max((p / (1.0e5 * (-t).exp()) - 1.0).abs());
    }
    println!("RC discharge: max relative error {worst:.3e}");
    assert!(worst < 1e-10, "{worst}");
}

// A-stability, literally as filed: C = 1e-9, R = 1e9 (RC = 1 s) at dt = 0.01 s stays bounded and
// accurate: the backward-Euler first step leaves dt²/2 = 5e-5 relative, BDF2 adds
// ≈ (2dt²/9)·t·e^{−t} ≤ 1e-5; bound 1e-4 (a first-order method would give 5e-3·t).
#[test]
fn a_stability_c1e_minus9_r1e9() {
    let mut m = rc_discharge_model(1.0e9, 1.0e-9);
    m.initialize(0).unwrap();
    let dt = 10_000_000;
    for k in 0..500i64 {
        m.advance(k * dt, dt, &[]).unwrap();
        let t = ((k + 1) * dt) as f64 * 1e-9;
        let exact = 1.0e5 * (-t).exp();
        let p = m.states()[0];
        assert!(((p - exact) / exact).abs() < 1e-4, "t = {t}: {p} vs {exact}");
    }
}

// The stiff limit: C = 1e-9 behind the paper's R_d (τ = 1.3 µs) at dt = 0.01 s (dt/τ ≈ 8e3).
// An L-stable method lands on the quasi-static solution P = (R_p + R_d)·Q(t) within a step;
// the trapezoidal rule would leave the initial offset alternating in sign with factor ≈ −1.
// Tolerance: the quasi-static lag is τ·R_d·max|dQ/dt| ≈ 1.3e-6·1288·1180 ≈ 2 dyn/cm², and
// BDF2 damps the initial offset (≈ 6e4 dyn/cm²) by ≈ τ/dt ≈ 1e-4 per step; bound 10 dyn/cm²
// (0.0075 mmHg) from the third step on.
#[test]
fn l_stability_in_the_stiff_limit() {
    let text = RCR.replace("c = 1.67055e-3", "c = 1.0e-9");
    let mut m = model(&text);
    m.initialize(0).unwrap();
    let dt = 10_000_000;
    let w = 2.0 * PI / 0.8;
    for k in 0..400i64 {
        let t1 = ((k + 1) * dt) as f64 * 1e-9;
        let q = 90.0 + 150.0 * (w * t1).sin();
        let p = m.advance(k * dt, dt, &[q]).unwrap()[0];
        let limit = (RP + RD) * q;
        assert!(p.is_finite() && p.abs() < 1e7, "unbounded at step {k}: {p}");
        if k >= 2 {
            assert!((p - limit).abs() < 10.0, "step {k}: {p} vs limit {limit}");
        }
    }
    // Huge resistance: R_d = 1e9 makes the RCR a pure compliance, P_c' = Q/C.
    let text = RCR.replace("r_d = 1287.646", "r_d = 1.0e9");
    let mut m = model(&text);
    m.initialize(0).unwrap();
    for k in 0..100i64 {
        m.advance(k * dt, dt, &[50.0]).unwrap();
    }
    let pc = m.states()[0];
    let exact_limit = P0 + 50.0 * 1.0 / C; // 1 s of inflow into C; leak through R_d is 1e-6 of it
    assert!(((pc - exact_limit) / exact_limit).abs() < 1e-5, "{pc} vs {exact_limit}");
}

const CLOSED_LOOP: &str = r#"
name = "closed_loop"
[[block]]
name = "ventricle"
kind = "elastance_chamber"
node = "lv"
e_max = 3333.0
e_min = 106.7
v0 = 10.0
v_init = 120.0
period = 0.8
t_onset = 0.1
t_contract = 0.25
t_relax = 0.15
[[block]]
name = "aortic_valve"
kind = "valve"
inlet = "lv"
outlet = "ao"
r_open = 10.0
[[block]]
name = "aorta_c"
kind = "capacitor"
inlet = "ao"
outlet = "ground"
c = 1.5e-3
p0_mmHg = 80.0
[[block]]
name = "aorta_l"
kind = "inductor"
inlet = "ao"
outlet = "art"
l = 5.0
[[block]]
name = "arterial_c"
kind = "capacitor"
inlet = "art"
outlet = "ground"
c = 2.0e-4
p0_mmHg = 80.0
[[block]]
name = "periphery"
kind = "resistor"
inlet = "art"
outlet = "ven"
r = 1200.0
[[block]]
name = "veins"
kind = "capacitor"
inlet = "ven"
outlet = "ground"
c = 0.05
p0_mmHg = 8.0
[[block]]
name = "mitral"
kind = "valve_tanh"
inlet = "ven"
outlet = "lv"
r_min = 5.0
r_max = 1.0e7
steepness = 0.005
"#;

// A closed network conserves volume to round-off. BDF methods preserve linear invariants, so
// Σ C·u + V changes only by round-off: per step ~1e-16 of the ~600 ml total plus the Newton
// tolerance on flows (1e-9 ml/s × dt). Bound 1e-9 ml over 3 beats (2400 steps), which a
// missing KCL term or a wrong sign (ml per step) would break by orders of magnitude.
#[test]
fn closed_network_conserves_volume() {
    let mut m = model(CLOSED_LOOP);
    m.initialize(0).unwrap();
    let v0 = m.stored_volume();
    let dt = 1_000_000;
    let mut pmax: f64 = 0.0;
    let mut pmin = f64::MAX;
    for k in 0..2400i64 {
        m.advance(k * dt, dt, &[]).unwrap();
        let dv = m.stored_volume() - v0;
        assert!(dv.abs() < 1e-9, "step {k}: volume drift {dv} ml of {v0}");
        let pao = m.observables().iter().find(|o| o.0 == "P_ao").unwrap().1 / MMHG;
        pmax = pmax.max(pao);
        pmin = pmin.min(pao);
    }
    println!("closed loop: V = {v0} ml, aortic {pmin:.1}..{pmax:.1} mmHg");
    // The loop actually pumps (so the conservation test is not vacuous).
    assert!(pmax - pmin > 10.0, "{pmin}..{pmax}");
}

// The ideal valve against its exact (algebraic) solution: a sinusoidal pressure behind a
// valve and a resistance into ground gives Q = max(0, P/(R_open + R)) at every step, to
// round-off (1e-12 relative), with the valve switching twice per period.
#[test]
fn ideal_valve_switches_exactly() {
    let m_text = r#"
name = "diode"
[[block]]
name = "src"
kind = "pressure"
node = "a"
table = "sine.csv"
interpolation = "linear"
[[block]]
name = "v"
kind = "valve"
inlet = "a"
outlet = "b"
r_open = 10.0
[[block]]
name = "r"
kind = "resistor"
inlet = "b"
outlet = "ground"
r = 90.0
"#;
    let dir = lpn::scratch::ScratchDir::new("lpn-diode");
    // A triangle wave in mmHg: linear interpolation reproduces it exactly.
    std::fs::write(dir.join("sine.csv"), "t_s,p_mmHg\n0,-50\n0.5,50\n1.0,-50\n").unwrap();
    let mut m = Model::from_toml_str(m_text, "diode.toml", &dir).unwrap();
    m.initialize(0).unwrap();
    let dt = 7_000_000;
    let mut opened = 0;
    let mut last_open = false;
    for k in 0..300i64 {
        m.advance(k * dt, dt, &[]).unwrap();
        let t = ((k + 1) * dt) as f64 * 1e-9;
        let tau = t.rem_euclid(1.0);
        let p = if tau < 0.5 { -50.0 + 200.0 * tau } else { 50.0 - 200.0 * (tau - 0.5) } * MMHG;
        let q_exact = (p / 100.0).max(0.0);
        let q = m.observables().iter().find(|o| o.0 == "Q_v").unwrap().1;
        assert!((q - q_exact).abs() <= 1e-12 * q_exact.abs().max(1.0), "t = {t}: {q} vs {q_exact}");
        let open = q > 0.0;
        if open && !last_open {
            opened += 1;
        }
        last_open = open;
    }
    assert!(opened >= 2, "valve opened {opened} times");
}

// The tanh valve against its exact algebraic solution ΔP = R(ΔP)·Q, solved by Newton to
// 1e-12 relative, for forward and backward pressure differences.
#[test]
fn tanh_valve_newton_matches_its_law() {
    for dp_mmhg in [-40.0, -1.0, -0.01, 0.0, 0.01, 2.0, 60.0] {
        let text = format!(
            r#"
name = "tanh"
[[block]]
name = "up"
kind = "pressure"
node = "a"
p_mmHg = {dp_mmhg}
[[block]]
name = "v"
kind = "valve_tanh"
inlet = "a"
outlet = "ground"
r_min = 5.0
r_max = 1.0e6
steepness = 0.01
"#
        );
        let mut m = model(&text);
        m.initialize(0).unwrap();
        m.advance(0, 1_000_000, &[]).unwrap();
        let q = m.observables().iter().find(|o| o.0 == "Q_v").unwrap().1;
        let dp = dp_mmhg * MMHG;
        let r = 5.0 + (1.0e6 - 5.0) * 0.5 * (1.0 - (0.01 * dp).tanh());
        assert!((q - dp / r).abs() <= 1e-12 * (dp / r).abs() + 1e-15, "dp {dp_mmhg}: {q} vs {}", dp / r);
    }
}

fn self_convergence_ratio(text: &str, flows: impl Fn(f64) -> Vec<f64>, dt_ns: i64, t_end_ns: i64) -> f64 {
    let run = |dt: i64| -> Vec<f64> {
        let mut m = model(text);
        m.initialize(0).unwrap();
        let mut t = 0;
        while t < t_end_ns {
            m.advance(t, dt, &flows((t + dt) as f64 * 1e-9)).unwrap();
            t += dt;
        }
        m.states()
    };
    let (a, b, c) = (run(dt_ns), run(dt_ns / 2), run(dt_ns / 4));
    let d1: f64 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    let d2: f64 = b.iter().zip(&c).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    d1 / d2
}

// Second order for the other dynamic blocks (4-element Windkessel, smooth elastance chamber),
// by self-convergence over three step sizes: ratio → 4; band [3.6, 4.4].
#[test]
fn windkessel4_and_elastance_are_second_order() {
    let wk4 = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/models/windkessel4.toml")).unwrap();
    let w = 2.0 * PI / 0.8;
    let r = self_convergence_ratio(&wk4, |t| vec![90.0 + 150.0 * (w * t).sin()], 4_000_000, 800_000_000);
    assert!((3.6..4.4).contains(&r), "windkessel4 ratio {r}");
    // Chamber emptying through a resistor into a constant pressure (no valve switching).
    let ch = r#"
name = "chamber"
[[block]]
name = "v"
kind = "elastance_chamber"
node = "lv"
e_max = 3333.0
e_min = 106.7
v_init = 120.0
period = 0.8
t_contract = 0.3
t_relax = 0.2
[[block]]
name = "out"
kind = "resistor"
inlet = "lv"
outlet = "sink"
r = 300.0
[[block]]
name = "sink"
kind = "pressure"
node = "sink"
p_mmHg = 60.0
"#;
    let r = self_convergence_ratio(ch, |_| vec![], 4_000_000, 400_000_000);
    assert!((3.6..4.4).contains(&r), "elastance ratio {r}");
}

fn run_steps(m: &mut Model, from_step: i64, steps: i64, dt: i64) -> Vec<Vec<f64>> {
    (from_step..from_step + steps)
        .map(|k| {
            let t1 = ((k + 1) * dt) as f64 * 1e-9;
            let q = [300.0 * (2.0 * PI * t1 / 0.8).sin().max(0.0), 280.0 * (2.0 * PI * t1 / 0.8).sin().max(0.0) + 1.0];
            let mut p = m.advance(k * dt, dt, &q).unwrap();
            p.extend(m.observables().iter().map(|o| o.1));
            p
        })
        .collect()
}

// Save/restore: N steps, save, M steps, restore, M steps again — bitwise identical (compared
// as bit patterns), across the start-up ramp and through the byte form.
#[test]
fn save_restore_is_bitwise_exact() {
    let mut m = Model::default_circulation();
    m.initialize(0).unwrap();
    let dt = 100_000; // 0.1 ms
    let n = 900; // stops inside the 0.1 s ramp
    let _ = run_steps(&mut m, 0, n, dt);
    let snap = m.save();
    let bytes = snap.to_bytes();
    let first = run_steps(&mut m, n, 1500, dt);
    m.restore(&Snapshot::from_bytes(&bytes).unwrap()).unwrap();
    let second = run_steps(&mut m, n, 1500, dt);
    let bits = |v: &Vec<Vec<f64>>| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<u64>>();
    assert_eq!(bits(&first), bits(&second));
    // A fresh model restored from the snapshot continues identically too.
    let mut fresh = Model::default_circulation();
    fresh.restore(&snap).unwrap();
    assert_eq!(bits(&run_steps(&mut fresh, n, 1500, dt)), bits(&first));
    // A snapshot of another model is refused.
    let mut other = model(RCR);
    assert!(other.restore(&snap).is_err());
}

// The start-up ramp (docs/method.md, "The circulation"): for t < 0.1 s the aortic pressure is
// (1 − t/0.1)·P_LV(0) + (t/0.1)·94 mmHg whatever flows arrive, the Windkessel is held at
// 94 mmHg, and from 0.1 s it evolves from 94 mmHg (P = P_c + R_p·Q).
#[test]
fn startup_ramp_holds_the_windkessel() {
    let mut m = Model::default_circulation();
    let p0 = m.initialize(0).unwrap();
    let plv0 = p0[0];
    assert!((plv0 / MMHG - 23.30).abs() < 0.005, "P_LV(0) = {} mmHg", plv0 / MMHG);
    assert_eq!(p0[1], plv0, "the ramp starts at P_LV(0)");
    let dt = s_to_ns(1e-3);
    for k in 0..100i64 {
        let p = m.advance(k * dt, dt, &[50.0, 400.0]).unwrap();
        let t = ((k + 1) * dt) as f64 * 1e-9;
        assert_eq!(m.states()[0], 94.0 * MMHG, "held at step {k}");
        if t < 0.1 - 1e-12 {
            let want = (1.0 - t / 0.1) * plv0 + (t / 0.1) * 94.0 * MMHG;
            assert!((p[1] - want).abs() < 1e-9 * want, "t = {t}: {} vs {want}", p[1]);
        } else {
            // t = 0.1 exactly: the network takes over, state still 94 mmHg.
            assert!((p[1] - (94.0 * MMHG + RP * 400.0)).abs() < 1e-9 * p[1], "{}", p[1]);
        }
    }
    m.advance(100 * dt, dt, &[0.0, 93.33]).unwrap();
    assert!(m.states()[0] != 94.0 * MMHG, "evolves after the ramp");
}

// The ODE view (FMI Model Exchange) agrees with the network: for the RCR, dP_c/dt =
// (Q − P_c/R_d)/C and P = P_c + R_p·Q exactly (1e-12 relative), at any state set from outside.
#[test]
fn ode_view_matches_the_equations() {
    let mut m = model(RCR);
    m.initialize(0).unwrap();
    assert_eq!(m.state_names(), vec!["wk.p_c".to_string()]);
    m.set_states(&[1.1e5]).unwrap();
    assert_eq!(m.states(), vec![1.1e5]);
    let d = m.derivatives(0.3, &[120.0]).unwrap();
    let want = (120.0 - 1.1e5 / RD) / C;
    assert!((d[0] - want).abs() < 1e-12 * want.abs(), "{} vs {want}", d[0]);
    let p = m.port_pressures_at(0.3, &[120.0]).unwrap();
    assert!((p[0] - (1.1e5 + RP * 120.0)).abs() < 1e-12 * p[0]);
    assert!(m.set_states(&[1.0, 2.0]).is_err());
    assert!(m.set_states(&[f64::NAN]).is_err());
    assert!(m.derivatives(0.0, &[f64::INFINITY]).is_err());
}

// Parameters are listed with CGS values and units, can be set by name, and are validated.
#[test]
fn parameters_by_name() {
    let mut m = Model::default_circulation();
    let ps = m.parameters();
    let get = |ps: &[lpn::Parameter], n: &str| ps.iter().find(|p| p.name == n).cloned().unwrap();
    assert_eq!(get(&ps, "windkessel.r_d").value, RD);
    assert_eq!(get(&ps, "windkessel.r_d").unit, "dyn.s/cm5");
    assert_eq!(get(&ps, "windkessel.c").unit, "cm5/dyn");
    assert_eq!(get(&ps, "windkessel.p0").value, 94.0 * MMHG);
    assert_eq!(get(&ps, "startup_ramp.duration").value, 0.1);
    m.set_parameter("windkessel.r_d", 1000.0).unwrap();
    assert_eq!(get(&m.parameters(), "windkessel.r_d").value, 1000.0);
    let e = m.set_parameter("windkessel.r_d", -1.0).unwrap_err().to_string();
    assert!(e.contains("r_d") && e.contains("-1") && e.contains("positive"), "{e}");
    let e = m.set_parameter("windkessel.rd", 1.0).unwrap_err().to_string();
    assert!(e.contains("windkessel.r_d"), "lists the valid names: {e}");
}

// Bad calls are typed errors, never panics.
#[test]
fn bad_calls_are_errors() {
    let mut m = model(RCR);
    assert!(m.advance(0, 1000, &[1.0]).is_err(), "before initialize");
    m.initialize(0).unwrap();
    assert!(m.advance(5, 1000, &[1.0]).is_err(), "wrong time");
    assert!(m.advance(0, 0, &[1.0]).is_err(), "zero step");
    assert!(m.advance(0, 1000, &[1.0, 2.0]).is_err(), "port count");
    assert!(m.advance(0, 1000, &[f64::NAN]).is_err(), "NaN flow");
    assert!(m.advance(0, 1000, &[1.0]).is_ok());
}

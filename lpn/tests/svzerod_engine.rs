//! The svZeroD engine on its own — exact solutions, observed order, strict input,
//! and the coupled `Circulation` view of a model.

use lpn::svzerod::{Model, SvZeroDCirculation, SvZeroDError};
use lpn::{Circulation, PortKind};
use serde_json::{json, Value};

fn model(v: &Value) -> Result<Model, SvZeroDError> {
    Model::from_json(&v.to_string())
}

/// A Windkessel draining with no inflow: `P_c(t) = P0·exp(−t/(Rd·C))` exactly.
fn decay(pts: usize) -> Value {
    let (p0, rd, c) = (1000.0, 100.0, 2e-3); // τ = 0.2 s
    json!({
        "simulation_parameters": {"number_of_cardiac_cycles": 1, "number_of_time_pts_per_cardiac_cycle": pts,
            "cardiac_period": 1.0, "steady_initial": false, "output_all_cycles": true,
            "output_variable_based": true, "absolute_tolerance": 1e-12},
        "boundary_conditions": [
            {"bc_name": "IN", "bc_type": "FLOW", "bc_values": {"Q": 0.0}},
            {"bc_name": "OUT", "bc_type": "RCR", "bc_values": {"Rp": 10.0, "C": c, "Rd": rd, "Pd": 0.0}}],
        "vessels": [{"vessel_id": 0, "vessel_name": "v", "zero_d_element_type": "BloodVessel",
            "zero_d_element_values": {"R_poiseuille": 5.0}, "boundary_conditions": {"inlet": "IN", "outlet": "OUT"}}],
        "initial_condition": {"pressure_c:OUT": p0, "pressure:v:OUT": p0, "pressure:IN:v": p0},
        "initial_condition_d": {"pressure_c:OUT": -p0 / (rd * c)}
    })
}

#[test]
fn generalized_alpha_is_second_order_on_windkessel_decay() {
    // Error of P_c at t = 1 s (5 time constants) against the exact exponential, for Δt halving.
    let exact = 1000.0 * (-1.0f64 / 0.2).exp();
    let mut errs = vec![];
    for pts in [26, 51, 101, 201] {
        let t = model(&decay(pts)).unwrap().simulate().unwrap();
        let row = t
            .rows
            .iter()
            .filter(|r| r.name == "pressure_c:OUT")
            .last()
            .unwrap();
        assert!((row.time.unwrap() - 1.0).abs() < 1e-12);
        errs.push((row.values[0] - exact).abs());
    }
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        // Generalised-α is second order for every ρ∞; on a smooth linear ODE the observed
        // order sits within ±0.15 of 2 once Δt ≤ τ/5 (asymptotic regime reached at 26 points).
        assert!(
            (order - 2.0).abs() < 0.15,
            "observed order {order:.3} from errors {errs:?}"
        );
    }
    // And the finest run is accurate in absolute terms (error ≈ C·Δt², C = O(P0)).
    assert!(errs[3] < 1e-2 * exact, "{errs:?}");
}

#[test]
fn mean_output_is_the_time_average_of_the_full_output() {
    // Upstream test_io.py identity: the _mean layout equals the mean of the full layout.
    let mut full = decay(51);
    let t_full = model(&full).unwrap().simulate().unwrap();
    full["simulation_parameters"]["output_mean_only"] = json!(true);
    let t_mean = model(&full).unwrap().simulate().unwrap();
    for r in &t_mean.rows {
        let vals: Vec<f64> = t_full
            .rows
            .iter()
            .filter(|x| x.name == r.name)
            .map(|x| x.values[0])
            .collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        assert!(r.time.is_none());
        // Same sums in the same order: equal up to one rounding per term.
        assert!(
            (r.values[0] - mean).abs() <= 1e-12 * (1.0 + mean.abs()),
            "{}: {} vs {mean}",
            r.name,
            r.values[0]
        );
    }
}

fn assert_err(v: &Value, needles: &[&str]) {
    let e = model(v)
        .err()
        .unwrap_or_else(|| panic!("expected an error for {v}"))
        .to_string();
    for n in needles {
        assert!(e.contains(n), "error `{e}` should mention `{n}`");
    }
}

#[test]
fn strict_input_names_the_bad_key_and_the_valid_ones() {
    let mut v = decay(11);
    v["vessels"][0]["zero_d_element_values"]["R_poiseiulle"] = json!(3.0);
    assert_err(
        &v,
        &[
            "BloodVessel block `v`",
            "R_poiseiulle",
            "R_poiseuille",
            "stenosis_coefficient",
        ],
    );

    let mut v = decay(11);
    v["simulation_parameters"]["number_of_cycles"] = json!(3);
    assert_err(
        &v,
        &[
            "simulation_parameters",
            "number_of_cycles",
            "number_of_cardiac_cycles",
        ],
    );

    let mut v = decay(11);
    v["valvs"] = json!([]);
    assert_err(&v, &["valvs", "valves"]);

    let mut v = decay(11);
    v["boundary_conditions"][1]["bc_type"] = json!("WINDKESSEL");
    assert_err(
        &v,
        &[
            "OUT",
            "WINDKESSEL",
            "RCR",
            "CORONARY_VAR_RES",
            "ClosedLoopRCR",
        ],
    );

    let mut v = decay(11);
    v["vessels"][0]["zero_d_element_type"] = json!("BloodVesselA");
    assert_err(&v, &["BloodVesselA", "BloodVesselCRL", "ChamberSphere"]);

    let mut v = decay(11);
    v["vessels"][0]["boundary_conditions"]["outlet"] = json!("OUTT");
    assert_err(&v, &["OUTT", "does not exist", "OUT"]);

    let mut v = decay(11);
    v["boundary_conditions"][1]["bc_values"]
        .as_object_mut()
        .unwrap()
        .remove("Rd");
    assert_err(&v, &["OUT", "missing", "Rd"]);

    let mut v = decay(11);
    v["vessels"][0]["boundary_conditions"]
        .as_object_mut()
        .unwrap()
        .remove("outlet");
    assert_err(&v, &["`v`", "outlet"]);

    let mut v = decay(11);
    v["boundary_conditions"][0]["bc_values"] = json!({"t": [0.0, 0.5], "Q": [1.0, 1.0]});
    assert_err(
        &v,
        &["Inconsistent cardiac cycle period defined in parameters"],
    );
}

#[test]
fn external_coupling_block_is_a_port_and_reproduces_the_standalone_run() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/svzerod_models/external_inlet_rcr.json"
    );
    let m = Model::from_path(path).unwrap();
    let (run, _) = m.run().unwrap();
    let port = m.ports[0].clone();
    let mut c = SvZeroDCirculation::new("ext", m.clone()).unwrap();
    assert_eq!(c.ports().len(), 1);
    assert_eq!(c.ports()[0].name, "aortic_inlet");
    // Flow from the 3D domain into the 0D inlet: an outlet of the 3D domain.
    assert_eq!(c.ports()[0].kind, PortKind::Outlet);
    let p0 = c.initialize(0).unwrap();
    assert_eq!(p0[0], run.states[0].y[port.pres_var]);
    // Feed the flow the standalone run uses in each step: the file's table at t_n + α_f·Δt.
    let flow_param = m.blocks[port.block].params[0];
    let table = m.params[flow_param].clone();
    let af = 1.0 / (1.0 + m.sim.rho);
    let dt_ns = 10_000_000; // T/(N−1) = 1 s / 100
    let dt = 0.01;
    let mut snap = None;
    let mut p_at_150 = 0.0;
    for n in 1..run.states.len() {
        let t_n = dt * (n - 1) as f64;
        let q = table.get(t_n + af * dt);
        let p = c.advance((n as i64 - 1) * dt_ns, dt_ns, &[q]).unwrap();
        let e = run.states[n].y[port.pres_var];
        // The only difference to the standalone run is t = n·10⁷ ns·1e-9 versus n·0.01 in
        // floating point (a few ulp), which moves the table lookup by ~1e-16 s.
        assert!(
            (p[0] - e).abs() <= 1e-9 * e.abs(),
            "step {n}: {} vs {e}",
            p[0]
        );
        if n == 100 {
            snap = Some(c.save());
        }
        if n == 150 {
            p_at_150 = p[0];
        }
    }
    // Restore rolls back exactly: replaying steps 101..150 gives the same bits.
    let s = snap.unwrap();
    c.restore(&s).unwrap();
    let mut p = vec![];
    for n in 101..=150 {
        let q = table.get(dt * (n - 1) as f64 + af * dt);
        p = c.advance((n as i64 - 1) * dt_ns, dt_ns, &[q]).unwrap();
    }
    assert_eq!(p[0].to_bits(), p_at_150.to_bits());
    // Bad calls are errors, never panics.
    assert!(c.advance(0, dt_ns, &[1.0]).is_err());
    assert!(c.advance(150 * dt_ns, dt_ns, &[f64::NAN]).is_err());
    assert!(c.advance(150 * dt_ns, dt_ns, &[1.0, 2.0]).is_err());
}

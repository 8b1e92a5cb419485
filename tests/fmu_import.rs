//! Guards FMU import by mapping and FMI 3.0 import: a third-party-style Windkessel FMU built
//! here from C source (tests/fmu_c/windkessel.c: input `inflow` in m3/s, output `pressure` in
//! Pa, its own integrator) and packaged as FMI 2.0 and FMI 3.0 stands in for the aortic port
//! while cusp keeps its ventricle table on `lv`, under the 0D scene and a short 3D run, and
//! agrees with the same Windkessel as a cusp model (lpn/models/rcr.toml); the mapping's keys,
//! units and signs are checked with clear errors; a state-less FMU is refused by implicit
//! coupling; an FMU's Error stops the run with its logged message.

mod common;

use cusp::coupling::compose::{self, PortSource};
use cusp::scene::{zero_d, Scene};
use lpn::units::MMHG;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn models() -> PathBuf {
    root().join("lpn/models")
}

const TOKEN: &str = "{5b0c2a6e-9d1f-4c43-a7a0-2f1d3c8e9b41}";

/// How the test FMU is packaged.
#[derive(Clone, Copy)]
struct Variant {
    fmi3: bool,
    /// `canGetAndSetFMUstate` (FMI 3.0: `canGetAndSetFMUState`).
    state: bool,
    /// Units declared in modelDescription.xml.
    units: bool,
    /// The time at which the FMU fails (compiled in, and its start value).
    fail_at: Option<f64>,
    /// `DefaultExperiment stepSize`, s.
    step: f64,
    /// The binary refers to libpython (as a PythonFMU-built one does).
    python: bool,
}

const V2: Variant = Variant { fmi3: false, state: true, units: true, fail_at: None, step: 1e-3, python: false };
const V3: Variant = Variant { fmi3: true, state: true, units: true, fail_at: None, step: 1e-3, python: false };

/// The C compiler, or None (with the reason printed) where there is none; under CI a missing
/// compiler fails the test.
fn cc() -> Option<String> {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    if Command::new(&cc).arg("--version").output().is_ok_and(|o| o.status.success()) {
        return Some(cc);
    }
    let msg = format!("SKIP: no C compiler `{cc}` to build the test FMU (set CC)");
    assert!(std::env::var_os("CI").is_none(), "{msg}");
    eprintln!("{msg}");
    None
}

fn model_description(v: Variant) -> String {
    let unit_defs = r#"  <UnitDefinitions>
    <Unit name="m3/s"><BaseUnit m="3" s="-1"/></Unit>
    <Unit name="Pa"><BaseUnit kg="1" m="-1" s="-2"/></Unit>
    <Unit name="Pa.s/m3"><BaseUnit kg="1" m="-4" s="-1"/></Unit>
    <Unit name="m3/Pa"><BaseUnit kg="-1" m="4" s="2"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
"#;
    let fail = v.fail_at.unwrap_or(-1.0);
    let params: [(&str, u32, f64, &str, &str); 6] = [
        ("R_p", 2, 8366980.0, "Pa.s/m3", "proximal resistance"),
        ("C", 3, 1.67055e-8, "m3/Pa", "compliance"),
        ("R_d", 4, 128764600.0, "Pa.s/m3", "distal resistance"),
        ("P_d", 5, 0.0, "Pa", "distal pressure"),
        ("p0", 6, 12532.302592, "Pa", "initial capacitor pressure"),
        ("fail_at", 7, fail, "s", "time at which the model fails (negative: never)"),
    ];
    let u = |unit: &str, attr: &str| if v.units { format!(" {attr}=\"{unit}\"") } else { String::new() };
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    if !v.fmi3 {
        x += &format!("<fmiModelDescription fmiVersion=\"2.0\" modelName=\"Windkessel\" guid=\"{TOKEN}\" generationTool=\"hand-written C\" numberOfEventIndicators=\"0\">\n");
        x += &format!("  <CoSimulation modelIdentifier=\"windkessel\" canGetAndSetFMUstate=\"{}\" canHandleVariableCommunicationStepSize=\"true\"/>\n", v.state);
        if v.units {
            x += unit_defs;
            // Flow and pressure through declared types, the rest on the variables.
            x += "  <TypeDefinitions>\n    <SimpleType name=\"VolumeFlowRate\"><Real quantity=\"VolumeFlowRate\" unit=\"m3/s\"/></SimpleType>\n    <SimpleType name=\"Pressure\"><Real quantity=\"Pressure\" unit=\"Pa\"/></SimpleType>\n  </TypeDefinitions>\n";
        }
        x += &format!("  <DefaultExperiment startTime=\"0\" stopTime=\"10\" stepSize=\"{}\"/>\n  <ModelVariables>\n", v.step);
        let ty = |t: &str| if v.units { format!(" declaredType=\"{t}\"") } else { String::new() };
        x += &format!("    <ScalarVariable name=\"inflow\" valueReference=\"0\" causality=\"input\" variability=\"continuous\" description=\"volume flow into the Windkessel\"><Real{} start=\"0\"/></ScalarVariable>\n", ty("VolumeFlowRate"));
        x += &format!("    <ScalarVariable name=\"pressure\" valueReference=\"1\" causality=\"output\" variability=\"continuous\" initial=\"calculated\" description=\"pressure at the inlet\"><Real{}/></ScalarVariable>\n", ty("Pressure"));
        for (n, vr, start, unit, d) in params {
            x += &format!("    <ScalarVariable name=\"{n}\" valueReference=\"{vr}\" causality=\"parameter\" variability=\"fixed\" initial=\"exact\" description=\"{d}\"><Real{} start=\"{start:e}\"/></ScalarVariable>\n", u(unit, "unit"));
        }
        x += &format!("    <ScalarVariable name=\"p_c\" valueReference=\"8\" causality=\"local\" variability=\"continuous\" initial=\"calculated\"><Real{}/></ScalarVariable>\n", u("Pa", "unit"));
        x += "  </ModelVariables>\n  <ModelStructure>\n    <Outputs><Unknown index=\"2\"/></Outputs>\n    <InitialUnknowns><Unknown index=\"2\"/></InitialUnknowns>\n  </ModelStructure>\n</fmiModelDescription>\n";
    } else {
        x += &format!("<fmiModelDescription fmiVersion=\"3.0\" modelName=\"Windkessel\" instantiationToken=\"{TOKEN}\" generationTool=\"hand-written C\">\n");
        x += &format!("  <CoSimulation modelIdentifier=\"windkessel\" canGetAndSetFMUState=\"{}\" canHandleVariableCommunicationStepSize=\"true\"/>\n", v.state);
        if v.units {
            x += unit_defs;
        }
        x += &format!("  <DefaultExperiment startTime=\"0\" stopTime=\"10\" stepSize=\"{}\"/>\n  <ModelVariables>\n", v.step);
        x += &format!("    <Float64 name=\"inflow\" valueReference=\"0\" causality=\"input\" variability=\"continuous\"{} start=\"0\" description=\"volume flow into the Windkessel\"/>\n", u("m3/s", "unit"));
        x += &format!("    <Float64 name=\"pressure\" valueReference=\"1\" causality=\"output\" variability=\"continuous\"{} description=\"pressure at the inlet\"/>\n", u("Pa", "unit"));
        for (n, vr, start, unit, d) in params {
            x += &format!("    <Float64 name=\"{n}\" valueReference=\"{vr}\" causality=\"parameter\" variability=\"fixed\"{} start=\"{start:e}\" description=\"{d}\"/>\n", u(unit, "unit"));
        }
        x += &format!("    <Float64 name=\"p_c\" valueReference=\"8\" causality=\"local\" variability=\"continuous\"{}/>\n", u("Pa", "unit"));
        x += "  </ModelVariables>\n  <ModelStructure>\n    <Output valueReference=\"1\"/>\n    <InitialUnknown valueReference=\"1\"/>\n  </ModelStructure>\n</fmiModelDescription>\n";
    }
    x
}

/// Compile tests/fmu_c/windkessel.c and package it as `dir/<name>.fmu`.
fn build_fmu(dir: &Path, name: &str, v: Variant) -> Option<PathBuf> {
    let cc = cc()?;
    let platform = if v.fmi3 { format!("{}-linux", std::env::consts::ARCH) } else { "linux64".to_string() };
    let unpacked = dir.join(format!("{name}-unpacked"));
    let bin = unpacked.join("binaries").join(&platform);
    std::fs::create_dir_all(&bin).unwrap();
    let mut c = Command::new(&cc);
    c.args(["-shared", "-fPIC", "-O2", "-Wall", "-Werror", "-o"]).arg(bin.join("windkessel.so")).arg(root().join("tests/fmu_c/windkessel.c")).arg("-lm");
    if v.fmi3 {
        c.arg("-DFMI3");
    }
    if let Some(t) = v.fail_at {
        c.arg(format!("-DFAIL_AT={t:e}"));
    }
    if v.python {
        c.arg("-DNEEDS_PYTHON");
    }
    let out = c.output().unwrap();
    assert!(out.status.success(), "cc failed: {}", String::from_utf8_lossy(&out.stderr));
    let xml = model_description(v);
    let path = dir.join(format!("{name}.fmu"));
    let mut w = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
    let o = zip::write::SimpleFileOptions::default();
    w.start_file("modelDescription.xml", o).unwrap();
    w.write_all(xml.as_bytes()).unwrap();
    w.start_file(format!("binaries/{platform}/windkessel.so"), o).unwrap();
    w.write_all(&std::fs::read(bin.join("windkessel.so")).unwrap()).unwrap();
    w.finish().unwrap();
    Some(path)
}

/// `[circulation]` of a scene: cusp's LV table on `lv`, `aorta` from `aorta` (a table body).
fn circulation_toml(aorta: &str) -> String {
    format!("[circulation]\nmodel = \"{}\"\n\n[circulation.port.aorta]\n{aorta}\n", models().join("lv_table.toml").display())
}

fn mapped(fmu: &Path) -> String {
    format!("model = \"{}\"\nflow = \"inflow\"\npressure = \"pressure\"\nflow_positive = \"into_fmu\"", fmu.display())
}

fn rcr_model() -> String {
    format!("model = \"{}\"", models().join("rcr.toml").display())
}

/// The 0D scene (scenes/0d.toml's valve and time) with the given `[circulation]`.
fn zero_d_scene(circulation: &str) -> Result<zero_d::ZeroDScene, String> {
    let text = format!(
        "kind = \"0d\"\nname = \"fmu-aorta\"\n{circulation}\n[valve]\nresistance = 5.0\ninertance = 0.4\n\n[time]\ndt = 1.0e-4\nperiod = 0.8\nmax_beats = 6\nmin_beats = 6\nperiodic_tolerance_mmHg = 0.01\n\n[output]\nevery = 1\n"
    );
    match Scene::parse(&text, "fmu-aorta.toml", &root()).map_err(|e| e.to_string())? {
        Scene::ZeroD(s) => Ok(s),
        other => panic!("not a 0d scene: {other:?}"),
    }
}

/// Run a 0D scene; the summary, and the P_Ao (mmHg) and valve flow (ml/s) columns of every step.
fn run_zero_d(s: &zero_d::ZeroDScene, tag: &str) -> Result<(zero_d::ZeroDSummary, Vec<f64>, Vec<f64>), String> {
    let d = lpn::scratch::ScratchDir::new(&format!("fmu-import-0d-{tag}"));
    let mut circ = s.open_circulation().map_err(|e| e.to_string())?;
    let sum = zero_d::run(s, circ.as_mut(), Some(&d)).map_err(|e| e.to_string())?;
    let csv = std::fs::read_to_string(d.join("fmu-aorta.csv")).unwrap();
    let col = |i: usize| csv.lines().filter(|l| !l.starts_with('#')).skip(1).map(|l| l.split(',').nth(i).unwrap().trim().parse::<f64>().unwrap()).collect();
    Ok((sum, col(2), col(3)))
}

// The 0D scene with the C Windkessel on `aorta` (FMI 2.0 and 3.0) against the same Windkessel as
// a cusp model, both beside cusp's LV table on `lv`. Tolerance: the FMU solves the RC part
// exactly for the flow held over each step, so its capacitor takes the step's end-point flow for
// the whole step; cusp's model integrates with BDF2, second order in the flow's history. Their
// charges differ by about dt·Q/(2C) while the flow is Q (a right-point sum against a second-order
// one), so the bound is dt·max|Q|/C, twice that, with max|Q| the peak valve flow of the
// reference run (≈ 0.04 mmHg here); a unit (×10) or sign error would be thousands of times
// larger.
#[test]
fn zero_d_scene_fmu_aorta_matches_the_cusp_model() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-0d");
    let Some(fmu2) = build_fmu(&d, "windkessel2", V2) else { return };
    let fmu3 = build_fmu(&d, "windkessel3", Variant { step: 5e-5, ..V3 }).unwrap();
    let (reference, p_ref, q_ref) = run_zero_d(&zero_d_scene(&circulation_toml(&rcr_model())).unwrap(), "toml").unwrap();
    assert_eq!(reference.model, "lv_table+rcr");
    let q_max = q_ref.iter().map(|q| q.abs()).fold(0.0, f64::max);
    let tol = 1e-4 * q_max / 1.67055e-3 / MMHG;
    println!("peak valve flow {q_max:.1} ml/s: tolerance dt·Q/C = {tol:.3e} mmHg");
    assert!(q_max > 100.0 && tol < 0.05, "tolerance {tol} mmHg from a peak flow of {q_max} ml/s");
    for (label, fmu) in [("FMI 2.0", &fmu2), ("FMI 3.0 (stepSize 5e-5 s: two FMU steps per cusp step)", &fmu3)] {
        let (s, p, _) = run_zero_d(&zero_d_scene(&circulation_toml(&mapped(fmu))).unwrap(), "fmu").unwrap();
        assert_eq!(s.model, "lv_table+Windkessel");
        assert_eq!((s.beats, s.steps, p.len()), (reference.beats, reference.steps, p_ref.len()), "{label}");
        let worst = p.iter().zip(&p_ref).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let b = (&s.last_beat, &reference.last_beat);
        println!(
            "{label}: max |ΔP_Ao| over {} steps {worst:.3e} mmHg; last beat {:.4}/{:.4} mmHg (cusp model {:.4}/{:.4}), stroke volume {:.4} ml ({:.4})",
            p.len(),
            b.0.systolic_mmhg,
            b.0.diastolic_mmhg,
            b.1.systolic_mmhg,
            b.1.diastolic_mmhg,
            b.0.stroke_volume_ml,
            b.1.stroke_volume_ml
        );
        assert!(worst < tol, "{label}: P_Ao differs from the cusp model by up to {worst} mmHg (tolerance {tol})");
        assert!((b.0.stroke_volume_ml - b.1.stroke_volume_ml).abs() < 1e-3 * b.1.stroke_volume_ml, "{label}: stroke volume {} against {}", b.0.stroke_volume_ml, b.1.stroke_volume_ml);
        // The start value p0 = 94 mmHg is the FMU's own: nothing overwrote it.
        assert!((p[0] - 94.0).abs() < 1e-9, "{label}: P_Ao at t = 0 is {} mmHg", p[0]);
    }
}

// An FMU that declares no units: the scene states them (and an unknown one is refused, listing
// the valid ones); without them the mapping is refused naming the key to give. Stated units
// give the same pressures as declared ones, bitwise (the same factors).
#[test]
fn units_are_read_from_the_fmu_or_stated_in_the_scene() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-units");
    let Some(declared) = build_fmu(&d, "declared", V2) else { return };
    let bare = build_fmu(&d, "bare", Variant { units: false, ..V2 }).unwrap();
    let e = zero_d_scene(&circulation_toml(&mapped(&bare))).unwrap().open_circulation().err().unwrap().to_string();
    assert!(e.contains("fmu-aorta.toml") && e.contains("declares no unit for `inflow`") && e.contains("circulation.port.aorta.flow_unit") && e.contains("m3/s"), "{e}");
    let e = zero_d_scene(&circulation_toml(&format!("{}\nflow_unit = \"gal/min\"\npressure_unit = \"Pa\"", mapped(&bare)))).unwrap_err();
    assert!(e.contains("circulation.port.aorta.flow_unit") && e.contains("gal/min") && e.contains("valid: m3/s"), "{e}");
    // A stated unit that contradicts the FMU's declaration is an error, not a silent choice.
    let e = zero_d_scene(&circulation_toml(&format!("{}\nflow_unit = \"ml/s\"", mapped(&declared)))).unwrap().open_circulation().err().unwrap().to_string();
    assert!(e.contains("`circulation.port.aorta.flow_unit` = \"ml/s\" disagrees with the unit `m3/s`"), "{e}");
    let mut a = zero_d_scene(&circulation_toml(&format!("{}\nflow_unit = \"m3/s\"\npressure_unit = \"Pa\"", mapped(&bare)))).unwrap().open_circulation().unwrap();
    let mut b = zero_d_scene(&circulation_toml(&mapped(&declared))).unwrap().open_circulation().unwrap();
    let (pa, pb) = (a.initialize(0).unwrap(), b.initialize(0).unwrap());
    assert_eq!(pa, pb);
    for k in 0..50 {
        let q = [0.0, 300.0 * (k as f64 * 0.1).sin()];
        assert_eq!(a.advance(k * 100_000, 100_000, &q).unwrap(), b.advance(k * 100_000, 100_000, &q).unwrap(), "step {k}");
    }
    // Units: 300 ml/s into the Windkessel for one step from p0 raise the pressure by
    // R_p·Q = 83.6698 · 300 dyn/cm² at once (plus the capacitor's charge); the sign and the ×1e-6
    // and ×10 of the conversion all show in it.
    let mut c = zero_d_scene(&circulation_toml(&mapped(&declared))).unwrap().open_circulation().unwrap();
    let i_ao = c.ports().iter().position(|p| p.name == "aorta").unwrap();
    let p0 = c.initialize(0).unwrap()[i_ao];
    let mut q = [0.0; 2];
    q[i_ao] = 300.0;
    let p1 = c.advance(0, 1000, &q).unwrap()[i_ao];
    let (r_p, c_, r_d, dt) = (83.6698, 1.67055e-3, 1287.646, 1e-6);
    let rc = |q: f64| {
        let p_inf = r_d * q;
        p_inf + (94.0 * MMHG - p_inf) * (-dt / (r_d * c_)).exp() + r_p * q
    };
    let expect = rc(300.0);
    assert!((p0 - 94.0 * MMHG).abs() < 1e-6 && (p1 - expect).abs() < 1e-6, "p0 {p0}, p1 {p1}, expected {expect}");
    // `out_of_fmu` flips the sign the FMU sees.
    let text = circulation_toml(&mapped(&declared)).replace("into_fmu", "out_of_fmu");
    let mut c = zero_d_scene(&text).unwrap().open_circulation().unwrap();
    c.initialize(0).unwrap();
    let p1 = c.advance(0, 1000, &q).unwrap()[i_ao];
    assert!((p1 - rc(-300.0)).abs() < 1e-6, "{p1}, expected {}", rc(-300.0));
}

// What a wrong mapping says: the file, the key, the value and what is valid.
#[test]
fn a_wrong_mapping_is_refused_with_the_key_and_the_choices() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-mapping");
    let Some(fmu) = build_fmu(&d, "wk", V3) else { return };
    let open = |aorta: &str| zero_d_scene(&circulation_toml(aorta)).and_then(|s| s.open_circulation().map(|_| ()).map_err(|e| e.to_string()));
    let e = open(&mapped(&fmu).replace("\"inflow\"", "\"Q\"")).unwrap_err();
    assert!(e.contains("fmu-aorta.toml") && e.contains("`circulation.port.aorta.flow` = \"Q\"") && e.contains("real inputs: inflow"), "{e}");
    let e = open(&mapped(&fmu).replace("\"pressure\"", "\"inflow\"")).unwrap_err();
    assert!(e.contains("`circulation.port.aorta.pressure` = \"inflow\"") && e.contains("causality input") && e.contains("real outputs: pressure"), "{e}");
    let e = open(&mapped(&fmu).replace("flow_positive = \"into_fmu\"", "")).unwrap_err();
    assert!(e.contains("lacks `flow_positive`") && e.contains("into_fmu"), "{e}");
    let e = open(&mapped(&fmu).replace("into_fmu", "inward")).unwrap_err();
    assert!(e.contains("inward") && e.contains("into_fmu") && e.contains("out_of_fmu"), "{e}");
    let e = open(&format!("{}\nflow = \"inflow\"\npressure = \"pressure\"\nflow_positive = \"into_fmu\"", rcr_model())).unwrap_err();
    assert!(e.contains("is not an .fmu"), "{e}");
    // Without a mapping the FMU's own names do not follow cusp's convention: the error lists
    // them and says how to map.
    let e = open(&format!("model = \"{}\"", fmu.display())).unwrap_err();
    assert!(e.contains("real inputs are [inflow]") && e.contains("[circulation.port.<name>]"), "{e}");
    // `circulation.model` must leave the mapped port to its own model.
    let text = circulation_toml(&mapped(&fmu)).replace("lv_table.toml", "default_circulation.toml");
    let e = zero_d_scene(&text).unwrap().open_circulation().err().unwrap().to_string();
    assert!(e.contains("has the port [aorta]") && e.contains("lv_table.toml"), "{e}");
    let e = zero_d_scene("[circulation]\nmodel = \"\"\n").unwrap_err();
    assert!(e.contains("`circulation.model` is empty"), "{e}");
}

// The composite rolls back exactly when all its parts can (the FMU through its FMU state), and
// says which part cannot otherwise; the FMI 3.0 flag is named for an FMI 3.0 FMU.
#[test]
fn a_composed_circulation_rolls_back_through_every_part() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-rollback");
    let Some(fmu) = build_fmu(&d, "wk", V3) else { return };
    let mut c = zero_d_scene(&circulation_toml(&mapped(&fmu))).unwrap().open_circulation().unwrap();
    c.can_roll_back().unwrap();
    c.initialize(0).unwrap();
    let flows = |k: i64| [10.0 + k as f64, 200.0 + 5.0 * k as f64];
    for k in 0..10 {
        c.advance(k * 1_000_000, 1_000_000, &flows(k)).unwrap();
    }
    let snap = c.save();
    let first: Vec<Vec<f64>> = (10..20).map(|k| c.advance(k * 1_000_000, 1_000_000, &flows(k)).unwrap()).collect();
    c.restore(&snap).unwrap();
    let again: Vec<Vec<f64>> = (10..20).map(|k| c.advance(k * 1_000_000, 1_000_000, &flows(k)).unwrap()).collect();
    assert_eq!(first, again, "the composite did not roll back exactly");
    let stateless = build_fmu(&d, "wk-nostate", Variant { state: false, ..V3 }).unwrap();
    let mut c = zero_d_scene(&circulation_toml(&mapped(&stateless))).unwrap().open_circulation().unwrap();
    let e = c.can_roll_back().unwrap_err().to_string();
    assert!(e.contains("Windkessel") && e.contains("canGetAndSetFMUState=\"true\""), "{e}");
    c.initialize(0).unwrap();
    let snap = c.save();
    assert!(c.restore(&snap).is_err(), "a composite with a state-less part claimed a rollback");
}

// An FMI call that returns Error stops the run, quoting what the FMU logged (FMI 2.0's message
// printf-formatted with its arguments, FMI 3.0's as given), the call and the time.
#[test]
fn an_fmu_error_stops_the_run_with_its_logged_message() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-error");
    let Some(fmu2) = build_fmu(&d, "wk2", Variant { fail_at: Some(0.05), ..V2 }) else { return };
    let fmu3 = build_fmu(&d, "wk3", Variant { fail_at: Some(0.05), ..V3 }).unwrap();
    for (fmu, call) in [(&fmu2, "fmi2DoStep returned Error (3)"), (&fmu3, "fmi3DoStep returned Error (3)")] {
        let e = run_zero_d(&zero_d_scene(&circulation_toml(&mapped(fmu))).unwrap(), "error").unwrap_err();
        assert!(e.contains(call) && e.contains("the capacitor ruptured at t = 0.050") && e.contains("t = 0.05 s"), "{e}");
    }
}

/// `cusp run` of a one-beat 0D scene file with `circulation` as its `[circulation]`, under the
/// extra environment `env`; the run's P_Ao column (mmHg), or its stderr.
fn zero_d_file_run(d: &Path, tag: &str, circulation: &str, env: &[(&str, &str)]) -> Result<Vec<f64>, String> {
    let scene = d.join(format!("{tag}.toml"));
    let text = format!(
        "kind = \"0d\"\nname = \"{tag}\"\n{circulation}\n[valve]\nresistance = 5.0\ninertance = 0.4\n\n[time]\ndt = 1.0e-4\nperiod = 0.8\nmax_beats = 2\nmin_beats = 2\nperiodic_tolerance_mmHg = 0.01\n\n[output]\nevery = 1\n"
    );
    std::fs::write(&scene, text).unwrap();
    let out = d.join(format!("{tag}-out"));
    let mut c = Command::new(env!("CARGO_BIN_EXE_cusp"));
    c.arg("run").arg(&scene).arg("-o").arg(&out);
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr).into_owned());
    }
    let csv = std::fs::read_to_string(out.join(format!("{tag}.csv"))).unwrap();
    Ok(csv.lines().filter(|l| !l.starts_with('#')).skip(1).map(|l| l.split(',').nth(2).unwrap().trim().parse::<f64>().unwrap()).collect())
}

// An FMU whose binary leaves libpython's symbols to the host (as PythonFMU's do): cusp loads the
// shared libpython of `python3` on the PATH and the FMU runs, its pressures bitwise those of the
// same FMU without the reference; where no libpython can be had (here: $CUSP_LIBPYTHON names a
// file that does not exist) the error names the missing symbol, says that the FMU needs libpython
// and how to provide it.
#[test]
fn an_fmu_that_needs_libpython_is_given_it_or_says_so() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-python");
    let Some(fmu) = build_fmu(&d, "wk-python", Variant { python: true, ..V2 }) else { return };
    let plain = build_fmu(&d, "wk-plain", V2).unwrap();
    let e = zero_d_file_run(&d, "nolib", &circulation_toml(&mapped(&fmu)), &[("CUSP_LIBPYTHON", "/nonexistent/libpython3.so")]).unwrap_err();
    assert!(e.contains("circulation.port.aorta.model") && e.contains("_Py_NoneStruct") && e.contains("needs libpython") && e.contains("CUSP_LIBPYTHON"), "{e}");
    let reference = zero_d_file_run(&d, "plain", &circulation_toml(&mapped(&plain)), &[]).unwrap();
    match zero_d_file_run(&d, "withlib", &circulation_toml(&mapped(&fmu)), &[]) {
        Ok(p) => assert!(p.len() == reference.len() && p.iter().zip(&reference).all(|(a, b)| a.to_bits() == b.to_bits()), "the FMU with libpython loaded computes other pressures"),
        // A python3 built without its shared library: the error says so.
        Err(e) => assert!(e.contains("shared libpython") && e.contains("CUSP_LIBPYTHON"), "{e}"),
    }
}

// A Windkessel written in Python and built by PythonFMU at test time (tests/python/
// windkessel_fmu.py, the integrator of the C Windkessel, SI units stated in the scene) on the
// aortic port of the 0D scene: its embedded Python runs in cusp, and its aortic pressure equals
// the C Windkessel's within 1e-9 relative (the same IEEE operations in the same order, exp from
// the same libm; 1e-9 leaves room for nothing else — a unit or sign slip is off by orders).
#[test]
fn a_pythonfmu_windkessel_serves_the_aortic_port() {
    let Some(py) = common::python_with("a_pythonfmu_windkessel_serves_the_aortic_port", "pythonfmu") else { return };
    let d = lpn::scratch::ScratchDir::new("fmu-import-pythonfmu");
    let o = Command::new(&py).args(["-m", "pythonfmu", "build", "-f"]).arg(root().join("tests/python/windkessel_fmu.py")).arg("-d").arg(&*d).output().unwrap();
    assert!(o.status.success(), "pythonfmu build: {}", String::from_utf8_lossy(&o.stderr));
    let fmu = d.join("Windkessel.fmu");
    let Some(c_fmu) = build_fmu(&d, "wk-c", V2) else { return };
    let units = "\nflow_unit = \"m3/s\"\npressure_unit = \"Pa\"";
    let reference = zero_d_file_run(&d, "c", &circulation_toml(&mapped(&c_fmu)), &[]).unwrap();
    // The embedded interpreter is the one the venv's python3 runs on.
    let path = format!("{}:{}", py.parent().unwrap().display(), std::env::var("PATH").unwrap_or_default());
    let t0 = std::time::Instant::now();
    let got = zero_d_file_run(&d, "py", &circulation_toml(&format!("{}{units}", mapped(&fmu))), &[("PATH", &path)]).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    assert_eq!(got.len(), reference.len());
    let worst = got.iter().zip(&reference).map(|(a, b)| ((a - b) / b).abs()).fold(0.0, f64::max);
    println!("PythonFMU Windkessel: {} steps in {wall:.1} s, max relative |ΔP_Ao| against the C FMU {worst:.1e}", got.len());
    assert!(worst < 1e-9, "the PythonFMU Windkessel differs from the C one by {worst:e} relative");
}


// --------------------------------------------------------------------------------------------
// A short 3D run (the valve-in-tube scene at Δx = 0.2 cm) with the FMU on the aortic port.

fn cusp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cusp"))
}

/// `cusp run` of the tube scene for a few steps with `[circulation]` keys set; the output
/// directory's pressures_flows.csv as (header, rows), or the run's stderr.
fn tube_run(out: &Path, sets: &[String], extra: &[&str]) -> Result<(Vec<String>, Vec<Vec<f64>>), String> {
    let mut c = cusp();
    c.args(["run", "scenes/valve-in-tube.toml", "--rung", "coarsest", "--beats", "0.0001", "--quiet", "--set", "output.plots=false", "--set", "output.every=1", "-o"]).arg(out).current_dir(root());
    for s in sets {
        c.arg("--set").arg(s);
    }
    let o = c.args(extra).output().unwrap();
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr).into_owned());
    }
    let csv = std::fs::read_to_string(out.join("pressures_flows.csv")).unwrap();
    let mut lines = csv.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<String> = lines.next().unwrap().split(',').map(|s| s.trim().to_string()).collect();
    let rows = lines.map(|l| l.split(',').map(|v| v.trim().parse().unwrap()).collect()).collect();
    Ok((header, rows))
}

fn aorta_sets(aorta: &[(&str, String)]) -> Vec<String> {
    let mut v = vec![format!("circulation.model={}", models().join("lv_table.toml").display())];
    v.extend(aorta.iter().map(|(k, val)| format!("circulation.port.aorta.{k}={val}")));
    v
}

fn fmu_sets(fmu: &Path) -> Vec<String> {
    aorta_sets(&[("model", fmu.display().to_string()), ("flow", "inflow".into()), ("pressure", "pressure".into()), ("flow_positive", "into_fmu".into())])
}

// The same run with the C Windkessel (FMI 2.0 in process, FMI 3.0 in the separate circulation
// process over Zenoh) and with cusp's RCR on the aortic port: the aortic pressure of every step
// agrees within 1e-6 relative. Reason: over these ~10 steps of ~1e-5 s the flow into the
// Windkessel changes by a few ml/s a step, so the BDF2 lag dt·ΔQ/(2C) is below 1e-2 dyn/cm² —
// about 1e-7 of the 1.25e5 dyn/cm² pressure; 1e-6 leaves room for the rounding of the unit
// conversions and the 3D solve's response to it.
#[test]
fn a_short_3d_run_with_the_fmu_on_the_aortic_port_matches_the_cusp_model() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-3d");
    let Some(fmu2) = build_fmu(&d, "wk2", V2) else { return };
    let fmu3 = build_fmu(&d, "wk3", V3).unwrap();
    let (h, reference) = tube_run(&d.join("toml"), &aorta_sets(&[("model", models().join("rcr.toml").display().to_string())]), &["--in-process"]).unwrap();
    let col = h.iter().position(|c| c == "p_aorta_mmHg" || c == "p_ao_mmHg").unwrap_or_else(|| panic!("no aortic pressure column in {h:?}"));
    let q_col = h.iter().position(|c| c == "q_aorta_ml_s" || c == "q_ao_ml_s").unwrap_or_else(|| panic!("no aortic flow column in {h:?}"));
    assert!(reference.len() >= 5, "{} rows", reference.len());
    let mut runs = vec![("FMI 2.0 in process", tube_run(&d.join("fmi2"), &fmu_sets(&fmu2), &["--in-process"]).unwrap())];
    if cfg!(feature = "bus") {
        runs.push(("FMI 3.0 over Zenoh", tube_run(&d.join("fmi3"), &fmu_sets(&fmu3), &[]).unwrap()));
    } else {
        runs.push(("FMI 3.0 in process", tube_run(&d.join("fmi3"), &fmu_sets(&fmu3), &["--in-process"]).unwrap()));
    }
    for (label, (h2, rows)) in runs {
        assert_eq!(h2, h);
        assert_eq!(rows.len(), reference.len(), "{label}");
        let mut worst = 0.0f64;
        for (a, b) in rows.iter().zip(&reference) {
            worst = worst.max(((a[col] - b[col]) / b[col]).abs());
        }
        let q_max = reference.iter().map(|r| r[q_col].abs()).fold(0.0, f64::max);
        println!("{label}: {} steps, max relative |ΔP_Ao| {worst:.2e} (P_Ao ≈ {:.2} mmHg, |Q_Ao| up to {q_max:.2} ml/s)", rows.len(), reference[0][col]);
        assert!(worst < 1e-6, "{label}: aortic pressure differs from the cusp model by {worst:e} relative");
    }
    // The recording holds the composed circulation (the table, the LV table and its CSV, the
    // FMU) and replays alone, bitwise.
    let o = cusp().arg("replay").arg(d.join("fmi2/exchanges.mcap")).arg("--exact").output().unwrap();
    assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
}

// Implicit coupling rolls the circulation back each try: with a state-less FMU on the aortic
// port the run is refused before its first step, naming the FMU and the flag.
#[test]
fn implicit_coupling_refuses_a_state_less_fmu_port() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-implicit");
    let Some(fmu) = build_fmu(&d, "wk-nostate", Variant { state: false, ..V2 }) else { return };
    let mut sets = fmu_sets(&fmu);
    sets.push("circulation.coupling=implicit".into());
    let e = tube_run(&d.join("run"), &sets, &["--in-process"]).unwrap_err();
    assert!(e.contains("implicit coupling rolls the circulation back") && e.contains("Windkessel") && e.contains("canGetAndSetFMUstate"), "{e}");
    assert!(!d.join("run/pressures_flows.csv").exists(), "the refused run wrote outputs");
}

// The parsed keys of a port table travel to the serving process unchanged (the table written for
// a run with `--set` reads back as the same circulation), a running peer's keys among them.
#[test]
fn a_written_circulation_table_reads_back_the_same() {
    let d = lpn::scratch::ScratchDir::new("fmu-import-table");
    let mut ports = BTreeMap::new();
    ports.insert(
        "aorta".to_string(),
        PortSource {
            model: "wk.fmu".into(),
            peer: None,
            kind: Some(lpn::PortKind::Outlet),
            flow: Some("inflow".into()),
            pressure: Some("pressure".into()),
            flow_positive: Some(cusp::coupling::fmi::FlowPositive::OutOfFmu),
            flow_unit: Some("l/min".into()),
            pressure_unit: Some("mmHg".into()),
        },
    );
    let peer = cusp::coupling::attach::Peer { connect: vec!["tcp/127.0.0.1:7447".into()], prefix: "lab/lv".into(), connect_timeout: 5.0, ..Default::default() };
    ports.insert("lv".to_string(), PortSource { model: String::new(), peer: Some(peer), kind: None, flow: None, pressure: None, flow_positive: None, flow_unit: None, pressure_unit: None });
    let table = compose::Table { model: String::new(), peer: None, port: ports.clone() };
    let path = d.join("circulation.toml");
    compose::write_table(&table, Path::new("/models"), &path).unwrap();
    let back = compose::circulation_table(&path).unwrap().unwrap();
    let mut expect = table.clone();
    expect.port.get_mut("aorta").unwrap().model = "/models/wk.fmu".into();
    assert_eq!(back, expect);
    assert!(back.has_peer() && back.composed());
}

// cusp's own FMI 3.0 export (Q_<port>/P_<port>, cusp's units declared) imported without a
// mapping gives bitwise the native model's pressures, and rolls back through fmi3Get/SetFMUState.
#[test]
fn cusps_own_fmi3_fmu_imports_bitwise() {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_cusp"));
    let so = exe.parent().unwrap().join("libcusp_fmu.so");
    if !so.exists() {
        assert!(std::env::var_os("CI").is_none(), "CI is set but {} is missing: run `cargo build -p fmu` first", so.display());
        eprintln!("SKIP: {} missing; run `cargo build -p fmu`", so.display());
        return;
    }
    let d = lpn::scratch::ScratchDir::new("fmu-import-cusp3");
    let st = cusp().arg("fmu").arg(models().join("rcr.toml")).arg("-o").arg(&*d).args(["--fmi", "3", "--kind", "cs", "--binary"]).arg(&so).stdout(std::process::Stdio::null()).status().unwrap();
    assert!(st.success(), "cusp fmu failed");
    let fmu = std::fs::read_dir(&*d).unwrap().filter_map(|e| e.ok().map(|e| e.path())).find(|p| p.extension().is_some_and(|x| x == "fmu")).unwrap();
    let mut f = cusp::coupling::load_circulation(&fmu).unwrap();
    let mut native = cusp::coupling::load_circulation(&models().join("rcr.toml")).unwrap();
    assert_eq!(f.ports(), native.ports());
    f.can_roll_back().unwrap();
    assert_eq!(f.initialize(0).unwrap(), native.initialize(0).unwrap());
    let q = |k: i64| [400.0 * (k as f64 * 0.01).sin().max(0.0)];
    let mut snap = None;
    let mut after = Vec::new();
    for k in 0..300 {
        if k == 150 {
            snap = Some(f.save());
        }
        let (a, b) = (f.advance(k * 1_000_000, 1_000_000, &q(k)).unwrap(), native.advance(k * 1_000_000, 1_000_000, &q(k)).unwrap());
        assert_eq!(a[0].to_bits(), b[0].to_bits(), "step {k}: {a:?} against {b:?}");
        if k >= 150 {
            after.push(a[0]);
        }
    }
    f.restore(&snap.unwrap()).unwrap();
    let again: Vec<f64> = (150..300).map(|k| f.advance(k * 1_000_000, 1_000_000, &q(k)).unwrap()[0]).collect();
    assert_eq!(after, again, "fmi3SetFMUState did not roll back exactly");
}

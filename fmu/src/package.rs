//! Write a model as a `.fmu` and its FMI cross-check companions.
//!
//! ```text
//!   <name>.fmu                 zip: modelDescription.xml
//!                                   binaries/<platform>/<name>.so   (this crate's cdylib)
//!                                   resources/model.toml + the model's tables
//!                                   resources/variables.csv   (the variable table, for people;
//!                                                              the binary rebuilds it from model.toml)
//!   <name>_in.csv              the input signal: time, Q_<port> ... at every step
//!   <name>_ref.csv             the native model's result for that input: time, P_<port> ...
//!   <name>_ref.opt             StartTime, StopTime, StepSize, RelTol
//! ```
//!
//! The reference is the native co-simulation run: `initialize(t0)`, then one
//! `Circulation::advance(t_k, Δt, Q(t_k))` per step, the flow held over the step at its value at
//! the step's start (as fmpy applies inputs in co-simulation). Times in the CSVs are
//! `start + k·step` in f64, the same arithmetic fmpy uses, so that an importer reading the
//! input table at its communication points applies exactly the tabulated flows.
//!
//! The input flow, the same at every port (a rigid 3D domain passes what it receives):
//! `Q(t) = Q̄ (1 − cos 2πt/T)`, Q̄ = 90 ml/s (5.4 l/min), T = 0.8 s — smooth, so that model
//! exchange and co-simulation see the same signal. (fmpy's model exchange also holds the input
//! over each output interval at its value at the interval's start, so a reference with
//! `substeps > 1` solves exactly the problem CVode solves.)

use crate::error::{FmuError, Result};
use crate::vars::VariableTable;
use crate::xml::{self, Experiment, FmiVersion, Header, Kinds};
use lpn::{Circulation, Model};
use std::io::Write;
use std::path::{Component, Path, PathBuf};

/// Mean of the reference input flow, ml/s.
pub const REF_FLOW_MEAN: f64 = 90.0;
/// Period of the reference input flow, s.
pub const REF_FLOW_PERIOD: f64 = 0.8;

/// The reference input flow at `t_s` (ml/s).
pub fn reference_flow(t_s: f64) -> f64 {
    REF_FLOW_MEAN * (1.0 - (2.0 * std::f64::consts::PI * t_s / REF_FLOW_PERIOD).cos())
}

/// The default experiment of every exported model: two cardiac cycles at 1 ms.
pub const DEFAULT_EXPERIMENT: Experiment = Experiment { start_s: 0.0, stop_s: 1.6, step_s: 1e-3, tolerance: 1e-6 };

#[derive(Debug, Clone)]
pub struct Options {
    pub version: FmiVersion,
    pub kinds: Kinds,
    /// The cdylib (`libcusp_fmu.so`) to put under binaries/.
    pub binary: PathBuf,
    pub experiment: Experiment,
    /// Internal steps of the native reference per communication step (the input held over
    /// the whole communication step): 1 gives the co-simulation reference at the native step;
    /// more gives a near-exact solution of the same held-input ODE (for model exchange checks).
    pub substeps: u32,
    /// Write the reference as model exchange reports it: the pressure at `t_k` evaluated with
    /// the input at `t_k` (`port_pressures_at`), rather than the co-simulation output (the
    /// pressure at the end of the step into `t_k`, with the flow held over that step).
    pub me_reference: bool,
    /// Replace the pulsatile reference input by this constant flow (ml/s) at every port.
    pub constant_flow: Option<f64>,
}

/// What [`write`] produced.
#[derive(Debug, Clone)]
pub struct Written {
    pub fmu: PathBuf,
    pub input_csv: PathBuf,
    pub ref_csv: PathBuf,
    pub ref_opt: PathBuf,
    pub identifier: String,
    /// Number of steps of the reference run.
    pub steps: usize,
}

/// A C identifier from a model name (the binary's file name and `modelIdentifier`).
pub fn identifier(name: &str) -> String {
    let mut s: String = name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if s.is_empty() || s.starts_with(|c: char| c.is_ascii_digit()) {
        s.insert(0, 'm');
    }
    s
}

/// The model file's tables as (path inside resources/, contents).
fn resource_files(model: &Model, model_file: &Path) -> Result<Vec<(String, Vec<u8>)>> {
    let base = model_file.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (k, (path, text)) in model.sources().into_iter().enumerate() {
        if k == 0 {
            out.push((crate::instance::MODEL_FILE.to_string(), text.into_bytes()));
            continue;
        }
        let rel = path.strip_prefix(base).map(Path::to_path_buf).unwrap_or_else(|_| path.clone());
        let ok = rel.components().all(|c| matches!(c, Component::Normal(_)));
        if !ok {
            return Err(FmuError::Package(format!(
                "table {} is not inside the model's folder {}; an FMU carries tables by their path relative to the model file, so move it next to the model",
                path.display(),
                base.display()
            )));
        }
        let name = rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect::<Vec<_>>().join("/");
        out.push((name, text.into_bytes()));
    }
    Ok(out)
}

/// Export `model_file` to `out_dir`.
pub fn write(model_file: &Path, out_dir: &Path, opts: &Options) -> Result<Written> {
    let e = opts.experiment;
    if !(e.step_s > 0.0 && e.step_s.is_finite() && e.stop_s > e.start_s && e.start_s.is_finite() && e.stop_s.is_finite()) {
        return Err(FmuError::Package(format!(
            "experiment start {} s, stop {} s, step {} s: need a positive step and stop > start",
            e.start_s, e.stop_s, e.step_s
        )));
    }
    if !(opts.kinds.cs || opts.kinds.me) {
        return Err(FmuError::Package("no interface type selected; choose co-simulation, model exchange or both".into()));
    }
    let model = Model::from_file(model_file)?;
    let files = resource_files(&model, model_file)?;
    let binary = std::fs::read(&opts.binary).map_err(|err| {
        FmuError::Package(format!(
            "cannot read the FMU binary {}: {err}; build it with `cargo build -p fmu` (it is target/<profile>/libcusp_fmu.so)",
            opts.binary.display()
        ))
    })?;
    let table = VariableTable::from_model(&model);
    let id = identifier(Circulation::name(&model));
    let token = table.token(opts.version.as_str(), &files[0].1);
    let description = model.description().to_string();
    let header = Header {
        model_name: Circulation::name(&model),
        identifier: &id,
        description: &description,
        token: &token,
        kinds: opts.kinds,
        experiment: e,
    };
    let md = xml::model_description(opts.version, &header, &table);
    let mut files = files;
    files.push(("variables.csv".to_string(), variables_csv(&table).into_bytes()));

    std::fs::create_dir_all(out_dir).map_err(|err| FmuError::io(out_dir, err))?;
    let fmu_path = out_dir.join(format!("{id}.fmu"));
    write_zip(&fmu_path, &md, opts.version, &id, &binary, &files)?;

    // Reference run and companions.
    let (input_csv, ref_csv, steps) = reference(model, e, opts.substeps, opts.me_reference, opts.constant_flow)?;
    let input_path = out_dir.join(format!("{id}_in.csv"));
    let ref_path = out_dir.join(format!("{id}_ref.csv"));
    let opt_path = out_dir.join(format!("{id}_ref.opt"));
    let opt = format!(
        "StartTime, {}\nStopTime, {}\nStepSize, {}\nRelTol, {}\n",
        xml::num(e.start_s),
        xml::num(e.stop_s),
        xml::num(e.step_s),
        xml::num(e.tolerance)
    );
    for (p, text) in [(&input_path, &input_csv), (&ref_path, &ref_csv), (&opt_path, &opt)] {
        std::fs::write(p, text).map_err(|err| FmuError::io(p, err))?;
    }
    Ok(Written { fmu: fmu_path, input_csv: input_path, ref_csv: ref_path, ref_opt: opt_path, identifier: id, steps })
}

/// The variable table as CSV: one row per variable, in value-reference order.
pub fn variables_csv(t: &VariableTable) -> String {
    let q = |s: &str| format!("\"{}\"", s.replace('"', "\"\""));
    let mut o = String::from("value_reference,name,causality,variability,initial,unit,display_unit,start,description\n");
    for v in &t.vars {
        o.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            v.vr,
            q(&v.name),
            v.causality.as_str(),
            v.variability.as_str(),
            v.initial.map(|i| i.as_str()).unwrap_or(""),
            q(&v.unit),
            v.display_unit.unwrap_or(""),
            v.start.map(xml::num).unwrap_or_default(),
            q(&v.description)
        ));
    }
    o
}

fn write_zip(path: &Path, md: &str, version: FmiVersion, id: &str, binary: &[u8], files: &[(String, Vec<u8>)]) -> Result<()> {
    use zip::write::SimpleFileOptions;
    let zerr = |e: zip::result::ZipError| FmuError::Package(format!("writing {}: {e}", path.display()));
    let f = std::fs::File::create(path).map_err(|e| FmuError::io(path, e))?;
    let mut z = zip::ZipWriter::new(f);
    let opts = SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .last_modified_time(zip::DateTime::default());
    let mut put = |name: &str, bytes: &[u8], mode: u32| -> Result<()> {
        z.start_file(name, opts.unix_permissions(mode)).map_err(zerr)?;
        z.write_all(bytes).map_err(|e| FmuError::io(path, e))
    };
    put("modelDescription.xml", md.as_bytes(), 0o644)?;
    put(&format!("binaries/{}/{id}.so", version.platform_dir()), binary, 0o755)?;
    for (name, bytes) in files {
        put(&format!("resources/{name}"), bytes, 0o644)?;
    }
    z.finish().map_err(zerr)?;
    Ok(())
}

/// Run the native model on the reference input; returns (input CSV, reference CSV, steps).
pub fn reference(mut model: Model, e: Experiment, substeps: u32, me_reference: bool, constant_flow: Option<f64>) -> Result<(String, String, usize)> {
    let flow = |t: f64| constant_flow.unwrap_or_else(|| reference_flow(t));
    let ports: Vec<String> = model.ports().iter().map(|p| p.name.clone()).collect();
    let n_steps = ((e.stop_s - e.start_s) / e.step_s).round() as usize;
    let dt_ns = lpn::units::s_to_ns(e.step_s);
    let sub = i64::from(substeps.max(1));
    if dt_ns % sub != 0 {
        return Err(FmuError::Package(format!(
            "step {dt_ns} ns is not divisible into {sub} substeps of whole nanoseconds; pick a substep count that divides it"
        )));
    }
    let dt_sub_ns = dt_ns / sub;
    let mut input = String::from("time");
    let mut out = String::from("time");
    for p in &ports {
        input.push_str(&format!(",Q_{p}"));
        out.push_str(&format!(",P_{p}"));
    }
    input.push('\n');
    out.push('\n');
    let t_at = |k: usize| e.start_s + k as f64 * e.step_s;
    let mut t_ns = lpn::units::s_to_ns(e.start_s);
    let mut p0 = model.initialize(t_ns)?;
    if me_reference {
        p0 = model.clone().port_pressures_at(lpn::units::ns_to_s(t_ns), &vec![flow(t_at(0)); ports.len()])?;
    }
    row(&mut out, t_at(0), &p0);
    for k in 0..=n_steps {
        let q = flow(t_at(k));
        row(&mut input, t_at(k), &vec![q; ports.len()]);
        if k == n_steps {
            break;
        }
        let flows = vec![q; ports.len()];
        let mut p = Vec::new();
        for _ in 0..sub {
            p = model.advance(t_ns, dt_sub_ns, &flows)?;
            t_ns += dt_sub_ns;
        }
        if me_reference {
            // On a copy, so the reference run itself is untouched by the extra evaluation.
            let q_next = flow(t_at(k + 1));
            p = model.clone().port_pressures_at(lpn::units::ns_to_s(t_ns), &vec![q_next; ports.len()])?;
        }
        row(&mut out, t_at(k + 1), &p);
    }
    Ok((input, out, n_steps))
}

fn row(s: &mut String, t: f64, v: &[f64]) {
    s.push_str(&xml::num(t));
    for x in v {
        s.push(',');
        s.push_str(&xml::num(*x));
    }
    s.push('\n');
}

#[cfg(test)]
mod tests {
    //! The .fmu layout and the cross-check companions (no importer needed).
    use super::*;
    use std::io::Read;

    #[test]
    fn writes_fmu_layout_and_companions() {
        let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../lpn/models");
        let out = lpn::scratch::ScratchDir::new("fmu-pkg");
        let fake_so = out.join("libfake.so");
        std::fs::write(&fake_so, b"\x7fELF not really").unwrap();
        let e = Experiment { stop_s: 0.2, ..DEFAULT_EXPERIMENT };
        for (version, dir) in [(FmiVersion::V2, "linux64"), (FmiVersion::V3, "x86_64-linux")] {
            let opts = Options { version, kinds: Kinds { cs: true, me: true }, binary: fake_so.clone(), experiment: e, substeps: 1, me_reference: false, constant_flow: None };
            let w = write(&models.join("default_circulation.toml"), &out.join(version.as_str()), &opts).unwrap();
            let mut z = zip::ZipArchive::new(std::fs::File::open(&w.fmu).unwrap()).unwrap();
            let mut names: Vec<String> = z.file_names().map(str::to_string).collect();
            names.sort();
            assert_eq!(
                names,
                [
                    format!("binaries/{dir}/default_circulation.so"),
                    "modelDescription.xml".into(),
                    "resources/lv_pressure.csv".into(),
                    "resources/model.toml".into(),
                    "resources/variables.csv".into(),
                ]
            );
            let mut md = String::new();
            z.by_name("modelDescription.xml").unwrap().read_to_string(&mut md).unwrap();
            let mut model = Vec::new();
            z.by_name("resources/model.toml").unwrap().read_to_end(&mut model).unwrap();
            // The token in the description is the one the binary will recompute from resources/.
            let m = Model::from_file(&models.join("default_circulation.toml")).unwrap();
            let token = VariableTable::from_model(&m).token(version.as_str(), &model);
            assert!(md.contains(&token), "token {token} not in the FMI {} description", version.as_str());
            // 0.2 s at 1 ms: 201 rows plus the header, in both tables.
            let rows = |p: &Path| std::fs::read_to_string(p).unwrap().lines().count();
            assert_eq!((rows(&w.ref_csv), rows(&w.input_csv), w.steps), (202, 202, 200));
            let opt = std::fs::read_to_string(&w.ref_opt).unwrap();
            assert_eq!(opt, "StartTime, 0.0\nStopTime, 0.2\nStepSize, 0.001\nRelTol, 1e-6\n");
        }
        // A substep count that does not divide the step into whole nanoseconds is refused.
        let opts = Options { version: FmiVersion::V2, kinds: Kinds { cs: true, me: false }, binary: fake_so.clone(), experiment: e, substeps: 7, me_reference: false, constant_flow: None };
        assert!(write(&models.join("rcr.toml"), &out, &opts).is_err());
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn identifiers_are_c_names() {
        assert_eq!(identifier("default_circulation"), "default_circulation");
        assert_eq!(identifier("my model-2"), "my_model_2");
        assert_eq!(identifier("4chamber"), "m4chamber");
    }
}

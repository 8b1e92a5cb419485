//! `cusp fmu`: export lpn models as FMUs (FMI 2.0 / 3.0, co-simulation and/or model exchange)
//! with the FMI cross-check companions (`<name>_in.csv`, `<name>_ref.csv`, `<name>_ref.opt`).
//!
//! ```text
//! cusp fmu lpn/models/rcr.toml -o out            # FMI 2.0, CS + ME, into out/
//! cusp fmu lpn/models/rcr.toml -o out --fmi 3 --kind cs
//! cusp fmu --all -o out                          # every shipped model, out/fmi2/ and out/fmi3/
//! ```

use crate::error::{Error, Result};
use cusp_fmu::package::{self, Options, DEFAULT_EXPERIMENT};
use cusp_fmu::xml::{Experiment, FmiVersion, Kinds};
use std::path::{Path, PathBuf};

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FmiArg {
    #[value(name = "2")]
    V2,
    #[value(name = "3")]
    V3,
    #[value(name = "both")]
    Both,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum KindArg {
    Cs,
    Me,
    Both,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model file (TOML) to export; omit with --all.
    pub model: Option<PathBuf>,
    /// Output folder.
    #[arg(short, long)]
    pub out: PathBuf,
    /// FMI version: 2, 3 or both (both: into <out>/fmi2 and <out>/fmi3). Default: 2 for one
    /// model, both with --all.
    #[arg(long, value_enum)]
    pub fmi: Option<FmiArg>,
    /// Interface type: cs (co-simulation), me (model exchange) or both.
    #[arg(long, value_enum, default_value = "both")]
    pub kind: KindArg,
    /// Export every shipped model (the *.toml files in --models).
    #[arg(long)]
    pub all: bool,
    /// Folder of the shipped models.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/lpn/models"))]
    pub models: PathBuf,
    /// The FMU binary (libcusp_fmu.so); default: $CUSP_FMU_BINARY, else next to this program.
    #[arg(long)]
    pub binary: Option<PathBuf>,
    /// Reference run: stop time, s.
    #[arg(long, default_value_t = DEFAULT_EXPERIMENT.stop_s)]
    pub stop: f64,
    /// Reference run: step (= communication step), s.
    #[arg(long, default_value_t = DEFAULT_EXPERIMENT.step_s)]
    pub step: f64,
    /// Reference run: native steps per communication step, the input held over all of them
    /// (1 = the co-simulation reference; e.g. 100 for a near-exact model-exchange reference).
    #[arg(long, default_value_t = 1)]
    pub substeps: u32,
    /// Write the reference as model exchange reports outputs: the pressure at each time with
    /// the input at that time (instead of the flow held over the step into it).
    #[arg(long)]
    pub me_reference: bool,
    /// Reference input: this constant flow (ml/s) at every port instead of the pulsatile one.
    #[arg(long)]
    pub constant_flow: Option<f64>,
}

/// Where the FMU binary is looked for, in order.
fn binary_candidates(explicit: Option<&Path>) -> Vec<PathBuf> {
    if let Some(p) = explicit {
        return vec![p.to_path_buf()];
    }
    let mut v = Vec::new();
    if let Some(p) = std::env::var_os("CUSP_FMU_BINARY") {
        v.push(PathBuf::from(p));
    }
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            v.push(dir.join("libcusp_fmu.so"));
            v.push(dir.join("deps").join("libcusp_fmu.so"));
            if let Some(up) = dir.parent() {
                v.push(up.join("libcusp_fmu.so"));
            }
        }
    }
    v
}

fn find_binary(explicit: Option<&Path>) -> Result<PathBuf> {
    let c = binary_candidates(explicit);
    c.iter().find(|p| p.is_file()).cloned().ok_or_else(|| {
        Error::Usage(format!(
            "no FMU binary found (looked for {}); build it with `cargo build -p fmu` or pass --binary PATH",
            c.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        ))
    })
}

fn shipped_models(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut v: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "toml")).collect();
    v.sort();
    if v.is_empty() {
        return Err(Error::Usage(format!("no model files (*.toml) in {}", dir.display())));
    }
    Ok(v)
}

pub fn main(args: Args) -> Result<()> {
    let models = match (&args.model, args.all) {
        (Some(_), true) => return Err(Error::Usage("give either a model file or --all, not both".into())),
        (None, false) => return Err(Error::Usage("give a model file to export, or --all for every shipped model".into())),
        (Some(m), false) => vec![m.clone()],
        (None, true) => shipped_models(&args.models)?,
    };
    let fmi = args.fmi.unwrap_or(if args.all { FmiArg::Both } else { FmiArg::V2 });
    let versions: Vec<(FmiVersion, PathBuf)> = match fmi {
        FmiArg::V2 => vec![(FmiVersion::V2, args.out.clone())],
        FmiArg::V3 => vec![(FmiVersion::V3, args.out.clone())],
        FmiArg::Both => vec![(FmiVersion::V2, args.out.join("fmi2")), (FmiVersion::V3, args.out.join("fmi3"))],
    };
    let kinds = match args.kind {
        KindArg::Cs => Kinds { cs: true, me: false },
        KindArg::Me => Kinds { cs: false, me: true },
        KindArg::Both => Kinds { cs: true, me: true },
    };
    let binary = find_binary(args.binary.as_deref())?;
    let experiment = Experiment { stop_s: args.stop, step_s: args.step, ..DEFAULT_EXPERIMENT };
    for (version, dir) in &versions {
        let opts = Options { version: *version, kinds, binary: binary.clone(), experiment, substeps: args.substeps, me_reference: args.me_reference, constant_flow: args.constant_flow };
        for m in &models {
            let w = package::write(m, dir, &opts)?;
            println!(
                "FMI {} {}: {} (+ {}_in.csv, {}_ref.csv over {} steps, {}_ref.opt)",
                version.as_str(),
                w.identifier,
                w.fmu.display(),
                w.identifier,
                w.identifier,
                w.steps,
                w.identifier
            );
        }
    }
    Ok(())
}

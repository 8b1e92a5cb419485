//! The time-step policy of a 3D run (`scene::dt_policy`) on the valve-in-tube scene at
//! Δx = 0.2 cm, circulation in process: a structure that stiffens lowers Δt before the
//! detector fires, an instability rolls back and the run goes on (bitwise the same twice), a
//! structure too stiff for the floor stops with the instability error, and a run killed and
//! resumed writes what the uninterrupted run writes while Δt varies.

use cusp::coupling::Scheme;
use cusp::scene::dt_policy::PolicyOptions;
use cusp::scene::fsi::{self, DtChoice, FsiSummary, RunOptions, Scene3d, Transport};
use cusp::scene::tube::TubeScene;
use cusp::scene::Scene;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tube() -> TubeScene {
    match Scene::from_file(&root().join("scenes").join("valve-in-tube.toml")) {
        Ok(Scene::Tube(s)) => *s,
        other => panic!("valve-in-tube.toml: {:?}", other.err()),
    }
}

fn opts(dt: DtChoice, steps: u64, policy: PolicyOptions) -> RunOptions {
    RunOptions { dt, period: 0.8, beats: 1.0, every: 2, metrics_every: 5, vtk_times: vec![], plots: false, progress: false, max_steps: Some(steps), coupling: Scheme::Explicit, checkpoint_every: None, resume: false, policy }
}

const POWER: DtChoice = DtChoice::Auto { safety: 0.5, u_ref: 400.0, power: true };

/// One run of the tube scene at Δx = 0.2 into `dir`, with every stiffness of the structures
/// multiplied by `stiffen(t_ns)` before each step (None: as built).
fn run(s: &TubeScene, o: &RunOptions, dir: &Path, stiffen: Option<fn(i64) -> f64>) -> cusp::Result<FsiSummary> {
    let mut a = s.build_with::<f64>(0.2)?;
    if let Some(f) = stiffen {
        let base = a.ib.model().clone();
        a.prescribed = Some(Box::new(move |t_ns, m| Ok(m.set_stiffness_scaled(&base, f(t_ns))?)));
    }
    fsi::run_coupled(&mut a, &s.model_path(), Transport::InProcess, false, None, o, Some(dir))
}

/// The power-iteration estimate of the tube's IB limit at its initial configuration (s).
fn power_limit(s: &TubeScene) -> f64 {
    let mut a = s.build_with::<f64>(0.2).unwrap();
    a.ib.stable_dt_power(60).unwrap().dt
}

fn read(dir: &Path, f: &str) -> String {
    std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

/// The t_s column of pressures_flows.csv.
fn times(dir: &Path) -> Vec<f64> {
    read(dir, "pressures_flows.csv").lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect()
}

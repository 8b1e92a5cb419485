//! `cusp run SCENE [-o DIR]`: run a scene file and write its outputs.

use crate::error::Result;
use crate::fluid::Real;
use crate::scene::fsi::{self, Precision, Scene3d, Transport};
use crate::scene::{zero_d, Scene};
use std::io::Write as _;
use std::path::PathBuf;

pub use crate::scene::request::RunArgs as Args;

pub fn main(args: Args) -> Result<()> {
    let sets = args.overrides();
    let scene = Scene::from_file_with(&args.scene, &sets)?;
    let out = args.output.clone().unwrap_or_else(|| PathBuf::from("out").join(scene.name()));
    match &scene {
        Scene::ZeroD(s) => {
            let summary = if s.is_lpn_model() {
                let mut circ = s.circulation()?;
                crate::scene::consistency::check_zero_d(s, &circ)?;
                // Explicit coupling of the 0D valve is only stable below 2L/(R_p − R): refuse a
                // step past it instead of writing finite but wrong pressures.
                crate::scene::stability::check_zero_d_dt(s, &circ)?;
                zero_d::run(s, &mut circ, Some(&out))?
            } else {
                zero_d::run(s, s.open_circulation()?.as_mut(), Some(&out))?
            };
            // A closed stdout (`| head`) is not an error of the run.
            let mut out = std::io::stdout().lock();
            let _ = writeln!(out, "{summary}");
            for f in &summary.files {
                let _ = writeln!(out, "wrote {}", f.display());
            }
            if !summary.periodic {
                eprintln!(
                    "warning: not periodic after {} beats (change {:.4} mmHg > tolerance {} mmHg); raise time.max_beats",
                    summary.beats, summary.last_change_mmhg, s.time.periodic_tolerance_mmhg
                );
            }
        }
        Scene::Aorta(s) => run_scene_3d(s.as_ref(), &args, &sets, &out)?,
        Scene::Tube(s) => run_scene_3d(s.as_ref(), &args, &sets, &out)?,
    }
    Ok(())
}

/// A 3D scene at its (or `--rung`'s) Δx, in the field type of `[fluid] precision`.
fn run_scene_3d(s: &impl Scene3d, args: &Args, sets: &[String], out: &std::path::Path) -> Result<()> {
    let dx = s.dx(args.rung.as_deref())?;
    match s.fluid().precision {
        Precision::F64 => run_3d::<f64>(s, dx, args, sets, out),
        Precision::F32 => run_3d::<f32>(s, dx, args, sets, out),
    }
}

fn run_3d<T: Real>(s: &impl Scene3d, dx: f64, args: &Args, sets: &[String], out: &std::path::Path) -> Result<()> {
    let circulation = s.circulation();
    let table = circulation.table();
    // A running peer is attached from this process: nothing is started for it.
    let transport = if args.in_process || table.has_peer() { Transport::InProcess } else { circulation.transport };
    let (mut model, record, time, output) = (s.model_path(), circulation.record, s.time(), s.output());
    // A circulation composed per port (or a peer) is read from the scene file; with its keys
    // overridden, the table as overridden is written for it instead.
    if table.composed() && sets.iter().any(|k| k.trim_start().starts_with("circulation.")) {
        model = out.join("circulation.toml");
        crate::coupling::compose::write_table(&table, s.base_dir(), &model)?;
    }
    let t0 = std::time::Instant::now();
    crate::scene::consistency::check_3d(s, args.beats.filter(|b| b.is_finite() && *b > 0.0))?;
    let budget = s.budget(dx)?;
    budget.check(s.origin())?;
    eprintln!("{budget}");
    let mut a = s.build_with::<T>(dx)?;
    for line in &a.built {
        eprintln!("built: {line}");
    }
    eprintln!("assembly built in {:.1} s", t0.elapsed().as_secs_f64());
    let mut opts = fsi::run_options(time, dx, circulation, output, !args.quiet);
    if let Some(b) = args.beats {
        if !(b.is_finite() && b > 0.0) {
            return Err(crate::Error::Usage(format!("--beats {b}: must be a positive number of beats")));
        }
        opts.beats = b;
    }
    if let Some(c) = args.checkpoint_every {
        if !(c.is_finite() && c >= 0.0) {
            return Err(crate::Error::Usage(format!("--checkpoint-every {c}: give seconds of wall time (≥ 0; 0 = no checkpoints)")));
        }
        opts.checkpoint_every = (c > 0.0).then_some(c);
    }
    opts.resume = args.resume;
    if let fsi::CirculationStart::Run { dir, beat } = &circulation.start {
        if table.has_peer() {
            return Err(crate::Error::Usage(
                "circulation.start.run: a running peer (circulation.peer) keeps its own state; start it from that state on its side, or give circulation.start = \"model\"".into(),
            ));
        }
        let dir = s.base_dir().join(dir);
        let mut c = crate::coupling::load_circulation(&model)?;
        let st = crate::coupling::start::from_run(&dir, c.as_mut(), opts.period, *beat)?;
        eprintln!("circulation: starts from {}", st.describe());
        opts.circulation_start = Some(st);
    }
    let started = std::time::SystemTime::now();
    let summary = match fsi::run_coupled(&mut a, &model, transport, record, Some(&args.scene), &opts, Some(out)) {
        Ok(s) => s,
        Err(e) => {
            // Nothing is lost past the last checkpoint: say where it is and how to continue.
            let ck = out.join(crate::scene::checkpoint::FILE);
            let this_run = std::fs::metadata(&ck).and_then(|m| m.modified()).is_ok_and(|t| t >= started);
            if let (true, Ok(c)) = (this_run, crate::scene::checkpoint::Checkpoint::read(&ck)) {
                eprintln!("note: {} holds this run at step {} (t = {:.6} s); fix the cause and run the same command with --resume to continue from there", ck.display(), c.step, c.t_ns as f64 * 1e-9);
            }
            return Err(e);
        }
    };
    let mut so = std::io::stdout().lock();
    let _ = write!(so, "{summary}");
    for f in &summary.files {
        let _ = writeln!(so, "wrote {}", f.display());
    }
    Ok(())
}

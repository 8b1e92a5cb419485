//! `cusp bench`: benchmarks. `cusp bench ladder SCENE` runs the speed–accuracy ladder of
//! `ladder` (each variant a child `cusp run`) and writes ladder.md, ladder.csv and
//! ladder.png.

use crate::error::{Error, Result};
use crate::ladder::{self, Outcome, RunData};
use crate::scene::Scene;
use std::io::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: BenchCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// The speed–accuracy price list of a 3D scene: baselines at several rungs, and one
    /// variant per knob at the coarsest, each a child `cusp run`; errors against the finest.
    Ladder(LadderArgs),
    /// The slab-decomposed Poisson solve (`cusp::parallel`) on the ranks of this job: one
    /// process, or every rank `mpirun` starts when cusp is built with the `mpi` feature.
    /// Prints the iterations, residual and error against the manufactured solution, a hash of
    /// the whole solution (the same on any number of ranks), the time per iteration and the
    /// messages and bytes each rank sent per iteration.
    Slabs(SlabsArgs),
}

#[derive(clap::Args, Debug)]
pub struct SlabsArgs {
    /// Cells nx,ny,nz (z is split into slabs).
    #[arg(long, default_value = "24,20,32")]
    pub grid: String,
    /// Relative residual to stop at.
    #[arg(long, default_value_t = 1e-10)]
    pub tol: f64,
    /// Markers of the immersed-boundary check (interpolation, spreading and migration on the
    /// slabs against one process on the whole grid, which every rank also computes); 0 skips it.
    #[arg(long, default_value_t = 2000)]
    pub markers: usize,
    /// A circulation model file: also couple it, on rank 0, to a bundle of tubes spread over
    /// the ranks (`coupling::ranks`) and compare with the same run in one process.
    #[arg(long)]
    pub circulation: Option<PathBuf>,
    /// The coupling scheme of that check: explicit or implicit (the implicit scheme saves and
    /// restores every rank's part).
    #[arg(long, default_value = "implicit")]
    pub scheme: String,
}

#[derive(clap::Args, Debug)]
pub struct LadderArgs {
    /// The 3D scene file (kind aorta or tube).
    pub scene: PathBuf,
    /// Rungs for the baselines (names or Δx); the finest is the reference, the coarsest gets
    /// the knob variants.
    #[arg(long, default_value = "coarsest,coarse")]
    pub rungs: String,
    /// Beats per run (the comparison window), overriding the scene's.
    #[arg(long)]
    pub beats: Option<f64>,
    /// Knob variants at the coarsest rung, comma-separated: all (every knob cusp has, in its
    /// order), none, or names from wall, layers, dt, wall_stiffness, wall_spacing, transport,
    /// precision, coupling, penalty, pressure_rtol.
    #[arg(long, default_value = "all")]
    pub knobs: String,
    /// Run only these knob variants (comma-separated variant names, e.g.
    /// `wall-stiffness-10,layers-1`; the baselines always run): a ladder extended by one
    /// variant need not run the knob's twin.
    #[arg(long, value_name = "VARIANTS")]
    pub only: Option<String>,
    /// A scene override passed to every variant (repeatable), e.g. `--set output.plots=false`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output directory (default out/ladder-<scene name>/); variant runs go to its sub-directories.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Keep a variant whose output directory already holds a finished run of the same scene,
    /// rung, --beats, transport and --set list (its summary records the command line; the
    /// argument order, -o, --quiet, --resume and --checkpoint-every do not matter, so a
    /// `cusp run` copied into the variant's directory counts): extend a ladder by finer rungs or
    /// more knobs without rerunning what is done. Its wall time is then the run's own. A variant
    /// whose directory holds a checkpoint but no summary (the run was interrupted) continues
    /// from the checkpoint (`cusp run --resume`).
    #[arg(long)]
    pub reuse: bool,
    /// Print the variant commands and run nothing.
    #[arg(long)]
    pub dry_run: bool,
}

pub fn main(args: Args) -> Result<()> {
    match args.command {
        BenchCommand::Ladder(a) => run_ladder(a),
        BenchCommand::Slabs(a) => run_slabs(a),
    }
}

fn run_slabs(a: SlabsArgs) -> Result<()> {
    let n: Vec<usize> = a.grid.split(',').map(|v| v.trim().parse::<usize>()).collect::<std::result::Result<_, _>>().map_err(|_| Error::Usage(format!("--grid {}: three cell counts nx,ny,nz expected, e.g. 24,20,32", a.grid)))?;
    let n: [usize; 3] = n.try_into().map_err(|_| Error::Usage(format!("--grid {}: three cell counts nx,ny,nz expected, e.g. 24,20,32", a.grid)))?;
    // every rank also holds the whole solution (its hash), and the marker check whole-grid
    // fields of its own: bounded so that neither can exhaust a node's memory
    if n.contains(&0) || n.iter().product::<usize>() > 1 << 26 {
        return Err(Error::Usage(format!("--grid {}: each count ≥ 1 and at most 2^26 = 67,108,864 cells in all", a.grid)));
    }
    if a.markers > 0 && (a.markers > 1_000_000 || n.iter().product::<usize>() > 1 << 22) {
        return Err(Error::Usage(format!("--markers {} with --grid {}: the marker check takes at most 1,000,000 markers on at most 2^22 = 4,194,304 cells (every rank computes it whole); --markers 0 skips it", a.markers, a.grid)));
    }
    if !(a.tol.is_finite() && a.tol > 0.0 && a.tol < 1.0) {
        return Err(Error::Usage(format!("--tol {}: a relative residual in (0, 1)", a.tol)));
    }
    if a.markers > 0 && n.iter().any(|&c| c < 8) {
        return Err(Error::Usage(format!("--grid {} with --markers {}: the marker check needs at least 8 cells per axis (markers stay 3 cells inside the box); --markers 0 skips it", a.grid, a.markers)));
    }
    let scheme = match a.scheme.as_str() {
        "explicit" => crate::coupling::scheme::Scheme::Explicit,
        "implicit" => crate::coupling::scheme::Scheme::Implicit(Default::default()),
        other => return Err(Error::Usage(format!("--scheme {other}: explicit or implicit"))),
    };
    if let Some(path) = &a.circulation {
        // refused here, before any rank computes anything: a file that is not a model
        crate::coupling::load_model_file(path)?;
    }
    #[cfg(feature = "mpi")]
    let world = crate::parallel::mpi::World::init().ok_or_else(|| Error::Usage("MPI was initialised already in this process".into()))?;
    #[cfg(not(feature = "mpi"))]
    let world = crate::parallel::Single;
    slabs_on(&world, n, a.tol)?;
    if a.markers > 0 {
        let c = crate::parallel::ib::check(&world, n, a.markers).unwrap_or_else(|e| crate::parallel::Comm::abort(&world, &e.to_string()));
        if crate::parallel::Comm::rank(&world) == 0 {
            println!(
                "ib markers {} interp_mismatches {} spread_rel_diff {:.3e} force_rel_err {:.3e} torque_rel_err {:.3e} migrated {} misplaced {}",
                c.markers, c.interp_mismatches, c.spread_rel_diff, c.force_rel_err, c.torque_rel_err, c.migrated, c.misplaced
            );
        }
    }
    if let Some(path) = &a.circulation {
        let load = || crate::coupling::load_model_file(path);
        let got = crate::coupling::ranks::check(&world, &load, 6, scheme, 8000, 100_000).unwrap_or_else(|e| crate::parallel::Comm::abort(&world, &e.to_string()));
        if let Some((diff, p)) = got {
            println!("coupling tubes 6 steps 8000 scheme {} rel_diff {diff:.3e} final_pressures {:.6} {:.6} mmHg", a.scheme, p[0] / lpn::units::MMHG, p[1] / lpn::units::MMHG);
        }
    }
    Ok(())
}

fn slabs_on(world: &dyn crate::parallel::Comm, n: [usize; 3], tol: f64) -> Result<()> {
    use crate::parallel::poisson::{manufactured, Box3};
    use crate::parallel::{SlabField, Slabs};
    let fail = |e: &dyn std::fmt::Display| -> ! { world.abort(&e.to_string()) };
    let grid = Box3 { n, h: 1.0 / n[2] as f64 };
    let slabs = Slabs::new(n[2], world.size(), 1).unwrap_or_else(|e| fail(&e));
    let planes = slabs.range(world.rank());
    let (b, u) = manufactured(&grid, planes.clone());
    let all: Vec<std::ops::Range<usize>> = (0..world.size()).map(|r| slabs.range(r)).collect();
    let mut mg = crate::parallel::multigrid::Multigrid::new(grid, &all, world.rank()).unwrap_or_else(|e| fail(&e));
    for precondition in [false, true] {
        let mut x = SlabField::zeros(n[0], n[1], planes.clone(), 1);
        let traffic0 = world.traffic();
        let t0 = std::time::Instant::now();
        let rep = crate::parallel::poisson::pcg(world, &grid, &b, &mut x, tol, 100_000, precondition.then_some(&mut mg)).unwrap_or_else(|e| fail(&e));
        let secs = t0.elapsed().as_secs_f64();
        let traffic = world.traffic();
        report_solve(world, n, if precondition { "multigrid-pcg" } else { "cg" }, &x, &u, rep, secs, (traffic.0 - traffic0.0, traffic.1 - traffic0.1), planes.clone());
    }
    if world.rank() == 0 {
        let (d, g, c) = mg.shape();
        println!("  multigrid: {d} distributed level(s), {g} gathered onto every rank, coarsest {}x{}x{}", c[0], c[1], c[2]);
    }
    Ok(())
}

/// Rank 0 prints one solve's line (`cusp bench slabs`).
#[allow(clippy::too_many_arguments)]
fn report_solve(world: &dyn crate::parallel::Comm, n: [usize; 3], name: &str, x: &crate::parallel::SlabField, u: &crate::parallel::SlabField, rep: crate::parallel::poisson::CgReport, secs: f64, (msgs, bytes): (u64, u64), planes: std::ops::Range<usize>) {
    let p = n[0] * n[1];
    let mut all = vec![0.0; p * n[2]];
    crate::parallel::gather_into(world, x.owned(), planes.start * p, &mut all);
    // the largest error and traffic over ranks
    let size = world.size();
    let err = x.owned().iter().zip(u.owned()).fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
    let mut per = Vec::new();
    crate::parallel::gather_rows(world, &[err, msgs as f64, bytes as f64], &mut per);
    let max = |c: usize| per.iter().skip(c).step_by(3).cloned().fold(0.0, f64::max);
    let hash = all.iter().fold(crate::persist::FNV_OFFSET, |h, v| crate::persist::fnv1a(h, &v.to_bits().to_le_bytes()));
    if world.rank() == 0 {
        let it = rep.iterations.max(1) as f64;
        println!(
            "ranks {size} {name} grid {}x{}x{} iterations {} relative_residual {:.17e} max_error {:.3e} solution_fnv {hash:016x}",
            n[0], n[1], n[2], rep.iterations, rep.relative_residual, max(0)
        );
        println!(
            "  {:.3} ms per iteration; per rank per iteration at most {:.1} messages, {:.0} bytes sent",
            1e3 * secs / it,
            max(1) / it,
            max(2) / it
        );
    }
}

fn run_ladder(a: LadderArgs) -> Result<()> {
    if let Some(b) = a.beats {
        if !(b.is_finite() && b > 0.0) {
            return Err(Error::Usage(format!("--beats {b}: must be a positive number of beats")));
        }
    }
    let rungs = ladder::parse_rungs(&a.rungs)?;
    let knobs = ladder::parse_knobs(&a.knobs)?;
    let scene = Scene::from_file_with(&a.scene, &a.set)?;
    let mut plan = ladder::plan(&scene, &rungs, &knobs, &a.set)?;
    if let Some(only) = &a.only {
        plan = ladder::select(plan, only)?;
    }
    let dir = a.output.clone().unwrap_or_else(|| PathBuf::from("out").join(format!("ladder-{}", scene.name())));
    let exe = std::env::current_exe().map_err(|e| Error::Usage(format!("cannot find the running cusp executable: {e}")))?;
    let exe_name = exe.display().to_string();
    let commands: Vec<(Vec<String>, PathBuf)> = plan
        .variants
        .iter()
        .map(|v| {
            let out = dir.join(&v.name);
            (ladder::run_args(&a.scene, v, a.beats, &out), out)
        })
        .collect();
    for n in &plan.notes {
        eprintln!("note: {n}");
    }
    if a.dry_run {
        let mut so = std::io::stdout().lock();
        for (v, (args, _)) in plan.variants.iter().zip(&commands) {
            let extra = match v.penalty_from_baseline {
                Some(m) => format!("   # plus --set fluid.penalty_rate=<{m}·¼/Δt of {}>", plan.variants[0].name),
                None => String::new(),
            };
            let _ = writeln!(so, "{}{extra}", ladder::shell_line(&exe_name, args));
        }
        return Ok(());
    }
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let machine = ladder::machine_note();
    let mut results: Vec<(Outcome, Option<RunData>, String)> = Vec::new();
    let total = plan.variants.len();
    for (k, (v, (args, out))) in plan.variants.iter().zip(&commands).enumerate() {
        // A variant that holds η relative to the coarsest baseline gets its rate now.
        let resolved;
        let (v, args) = if v.penalty_from_baseline.is_some() {
            let base_dt = results.first().and_then(|(_, d, _)| d.as_ref()).map(|d| d.dt);
            match v.resolved(base_dt) {
                Ok(r) => {
                    resolved = (ladder::run_args(&a.scene, &r, a.beats, out), r);
                    (&resolved.1, &resolved.0)
                }
                Err(m) => {
                    eprintln!("[{}/{total}] {}: {m}", k + 1, v.name);
                    results.push((ladder::Outcome { wall_seconds: f64::NAN, peak_mib: f64::NAN, result: Err(m.clone()) }, None, m));
                    continue;
                }
            }
        } else {
            (v, args)
        };
        if a.reuse {
            if let Some((o, d)) = ladder::reused(out, args) {
                eprintln!("[{}/{total}] {}: reused the finished run in {}", k + 1, v.name, out.display());
                results.push((o, Some(d), "ok (reused)".to_string()));
                continue;
            }
        }
        // --reuse continues an interrupted run (a checkpoint, no summary) instead of starting over.
        let resuming = a.reuse && ladder::resumable(out);
        let run_args: Vec<String> = args.iter().cloned().chain(resuming.then(|| "--resume".to_string())).collect();
        eprintln!("[{}/{total}] {}: {}{}", k + 1, v.name, ladder::shell_line(&exe_name, &run_args), if resuming { "  (continues the interrupted run from its checkpoint)" } else { "" });
        let mut o = ladder::run_child(&exe, &run_args, out, resuming)?;
        let (data, outcome) = match &o.result {
            Ok(()) => match RunData::read(out) {
                Ok(d) => {
                    if resuming {
                        // The run's own total over its segments, not just this one.
                        o.wall_seconds = d.run_wall_seconds;
                    }
                    (Some(d), if resuming { "ok (resumed)" } else { "ok" }.to_string())
                }
                Err(e) => (None, format!("ran but its outputs are unreadable: {e}")),
            },
            Err(m) => (None, format!("failed ({m})")),
        };
        eprintln!("[{}/{total}] {}: {outcome}; {:.1} s wall, peak {:.0} MiB", k + 1, v.name, o.wall_seconds, o.peak_mib);
        results.push((o, data, outcome));
    }
    let ref_index = plan.variants.iter().position(|v| v.is_reference);
    let reference = ref_index.and_then(|i| results[i].1.clone());
    let mut rows: Vec<ladder::Row> = plan
        .variants
        .iter()
        .zip(&results)
        .map(|(v, (o, d, outcome))| ladder::row(v, o, d.as_ref(), reference.as_ref(), outcome.clone()))
        .collect();
    // The knob variants run at the coarsest rung, whose baseline is the plan's first variant.
    if let Some(base_data) = results.first().and_then(|(_, d, _)| d.clone()) {
        let base_row = rows[0].clone();
        for (r, (_, d, _)) in rows.iter_mut().zip(&results).skip(1) {
            if let (Some(d), false) = (d, r.is_baseline) {
                ladder::compare_with_rung_baseline(r, d, &base_row, &base_data);
            }
        }
    }

    let [md_path, csv_path, png_path] = ladder::output_paths(&dir);
    let table = ladder::markdown_table(&rows);
    let mut md = String::new();
    md.push_str(&format!("# Speed–accuracy ladder: {}\n\n", scene.name()));
    md.push_str(&format!("Machine: {machine}.\n\n"));
    let reference_name = ref_index.map(|i| plan.variants[i].name.clone()).unwrap_or_default();
    md.push_str(&format!(
        "Reference: `{reference_name}`{}. Errors over the common time window of each run and the reference: cumulative inlet flow ∫q_lv dt (relative, %), peak gradient (variant − reference, mmHg), I1/I2/IR relative L2 (max over slices; n/a where a series is missing or undefined). Wall s is measured around the child process; cell-steps/s uses the run's own stepping time; peak MiB is the child's ru_maxrss.\n\n",
        if reference.is_none() { " (failed: no errors computed)" } else { "" }
    ));
    md.push_str(&table);
    let knobs_md = ladder::knob_table(&rows, &plan.variants[0].name);
    if !knobs_md.is_empty() {
        md.push('\n');
        md.push_str(&knobs_md);
    }
    md.push_str("\n| variant | what differs |\n|---|---|\n");
    for v in &plan.variants {
        md.push_str(&format!("| {} | {} |\n", v.name, v.what));
    }
    if !plan.notes.is_empty() {
        md.push('\n');
        for n in &plan.notes {
            md.push_str(&format!("- {n}\n"));
        }
    }
    md.push_str("\nCommands:\n\n```\n");
    let mut top = vec!["bench".to_string(), "ladder".into(), a.scene.display().to_string(), "--rungs".into(), a.rungs.clone(), "--knobs".into(), a.knobs.clone()];
    if let Some(b) = a.beats {
        top.push("--beats".into());
        top.push(format!("{b:?}"));
    }
    if let Some(o) = &a.only {
        top.push("--only".into());
        top.push(o.clone());
    }
    for s in &a.set {
        top.push("--set".into());
        top.push(s.clone());
    }
    top.push("-o".into());
    top.push(dir.display().to_string());
    md.push_str(&format!("{}\n", ladder::shell_line("cusp", &top)));
    for (args, _) in &commands {
        md.push_str(&format!("{}\n", ladder::shell_line("cusp", args)));
    }
    md.push_str("```\n");
    std::fs::write(&md_path, md).map_err(|e| Error::io(&md_path, e))?;
    std::fs::write(&csv_path, ladder::csv_table(&rows)).map_err(|e| Error::io(&csv_path, e))?;
    let plotted = ladder::plot(&png_path, &rows)?;

    let mut so = std::io::stdout().lock();
    let _ = write!(so, "{table}");
    let _ = writeln!(so, "wrote {}", md_path.display());
    let _ = writeln!(so, "wrote {}", csv_path.display());
    if plotted {
        let _ = writeln!(so, "wrote {}", png_path.display());
    } else {
        eprintln!("note: no variant has a finite error to plot; {} not written", png_path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::LadderArgs;
    use crate::ladder::{parse_knobs, Knob};
    use clap::Args;

    /// The `--knobs` help lists the knobs by hand; it must name every one there is, and its
    /// default must parse to all of them.
    #[test]
    fn knobs_help_names_every_knob_and_the_default_is_all() {
        let cmd = LadderArgs::augment_args(clap::Command::new("ladder"));
        let arg = cmd.get_arguments().find(|a| a.get_id() == "knobs").expect("--knobs argument");
        let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
        for k in Knob::ALL {
            assert!(help.contains(k.name()), "--knobs help does not name `{}`: {help}", k.name());
        }
        let default: Vec<String> = arg.get_default_values().iter().map(|v| v.to_string_lossy().into_owned()).collect();
        assert_eq!(parse_knobs(&default.join(",")).unwrap(), Knob::ALL.to_vec());
    }
}

//! `cusp study FILE`: run a study's matrix of runs (continuing what earlier invocations left)
//! and write its report; `--status` says where each run stands without running anything.

use crate::error::Result;
use crate::study::{report, runner, Study};
use std::io::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The study file (e.g. studies/valves.toml).
    pub study: PathBuf,
    /// The runs directory, overriding the study file's (default: $CUSP_RUNS/<name>, else ~/cusp-runs/<name>).
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// List each run with its state, simulated time, rate and time left; run nothing.
    #[arg(long)]
    pub status: bool,
    /// Write the report from what the runs hold now; run nothing.
    #[arg(long)]
    pub report: bool,
    /// Runs computed at once; the cores are shared among them.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Only these runs (comma-separated names, as `--status` lists them).
    #[arg(long)]
    pub only: Option<String>,
    /// Print the `cusp run` command of each run's next segment; run nothing.
    #[arg(long)]
    pub dry_run: bool,
}

pub fn main(a: Args) -> Result<()> {
    let study = Study::load(&a.study, a.runs_dir.as_deref())?;
    let selected = study.select(a.only.as_deref())?;
    let mut so = std::io::stdout().lock();
    if a.status {
        let views = report::views(&study)?;
        let _ = writeln!(so, "study `{}`: runs in {}\n", study.name, study.runs_dir.display());
        let _ = write!(so, "{}", report::status_table(&views));
        return Ok(());
    }
    if a.dry_run {
        for r in &selected {
            let st = crate::study::state::inspect(&study, r)?;
            match runner::next_segment(&study, r, &st)? {
                Some((beats, resume)) => {
                    let mut args = study.args(r, beats);
                    if resume {
                        args.push("--resume".into());
                    }
                    let _ = writeln!(so, "{}", crate::ladder::shell_line("cusp", &args));
                }
                None => {
                    let _ = writeln!(so, "# {}: nothing to run ({st:?})", r.name);
                }
            }
        }
        return Ok(());
    }
    if !a.report {
        if a.jobs == 0 {
            return Err(crate::Error::Usage("--jobs 0: give at least 1 run at a time".into()));
        }
        let exe = std::env::current_exe().map_err(|e| crate::Error::Usage(format!("cannot find this executable to run the study's children: {e}")))?;
        let ended = runner::run(&study, &selected, &runner::Options { jobs: a.jobs, exe, verbose: true })?;
        for (name, e) in &ended {
            let _ = writeln!(so, "{name}: {}", runner::describe(e));
        }
    }
    for f in report::write(&study)? {
        let _ = writeln!(so, "wrote {}", f.display());
    }
    Ok(())
}

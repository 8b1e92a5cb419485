//! # Running a study: each run to its beats, one child `cusp run` per segment
//!
//! A run is computed in segments: a fresh start, then `--resume` from its checkpoint after an
//! interruption, or to more beats once finished (a run with `until_periodic_pct` is extended a
//! beat at a time until two successive complete beats agree). The children run from a copy of
//! the executable in `<runs_dir>/bin/`, so rebuilding cusp does not change a study's build in
//! the middle of a run; each segment logs the build that ran it, and a run is continued by the
//! build that computed it for as long as its copy is kept.

use super::state::{self, Segment, State};
use super::{Planned, Study};
use crate::error::{Error, Result};
use crate::ladder;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// How to run a study.
#[derive(Debug, Clone)]
pub struct Options {
    /// Runs computed at once (each child gets cores / jobs threads).
    pub jobs: usize,
    /// The executable the children run (a copy of it is made in the runs directory).
    pub exe: PathBuf,
    /// Messages to stderr as runs start and end.
    pub verbose: bool,
}

/// What became of one run in this invocation.
#[derive(Debug, Clone, PartialEq)]
pub enum Ended {
    /// Finished, now or before (with the beats it has).
    Finished { beats: f64, segments_now: usize },
    /// Another process computes it; left to it.
    Running { pid: u32 },
    /// The directory holds another run; left alone.
    Foreign { command: String },
    /// A child failed: the error, and whether a checkpoint allows continuing.
    Failed { error: String },
}

/// The next segment of a run: the beats to ask for and whether it continues a checkpoint; None
/// when the run is finished.
pub fn next_segment(study: &Study, r: &Planned, st: &State) -> Result<Option<(f64, bool)>> {
    let dir = study.dir(r);
    Ok(match st {
        State::Fresh => Some((if r.until_periodic_pct.is_some() { r.beats.min(2.0) } else { r.beats }, false)),
        State::Partial => {
            let asked = state::segments(&dir)?.last().map(|s| s.beats).filter(|b| b.is_finite());
            Some((asked.unwrap_or(if r.until_periodic_pct.is_some() { r.beats.min(2.0) } else { r.beats }).min(r.beats), true))
        }
        State::Done { beats } => {
            if *beats >= r.beats {
                None
            } else if let Some(pct) = r.until_periodic_pct {
                let b = super::report::run_beats(&dir, r.period)?;
                let complete: Vec<_> = b.iter().filter(|m| m.complete).collect();
                let periodic = complete.len() >= 2 && {
                    let (x, y) = (complete[complete.len() - 2].stroke_volume_ml, complete[complete.len() - 1].stroke_volume_ml);
                    100.0 * (y - x).abs() <= pct * y.abs()
                };
                if periodic {
                    None
                } else {
                    Some(((beats + 1.0).min(r.beats), true))
                }
            } else {
                Some((r.beats, true))
            }
        }
        State::Running { .. } | State::Foreign { .. } => None,
    })
}

/// Copy `exe` into `<runs_dir>/bin/cusp-<build>` (once per build) and return the copy.
pub fn pinned_exe(study: &Study, exe: &Path) -> Result<(PathBuf, String)> {
    let build = state::build_id(exe);
    let bin = study.runs_dir.join("bin");
    std::fs::create_dir_all(&bin).map_err(|e| Error::io(&bin, e))?;
    let copy = bin.join(format!("cusp-{build}"));
    if !copy.exists() {
        let tmp = bin.join(format!(".cusp-{build}.{}", std::process::id()));
        std::fs::copy(exe, &tmp).map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, &copy).map_err(|e| Error::io(&copy, e))?;
    }
    Ok((copy, build))
}

/// Whether the run `r` starts from (`start_from`) has finished its beats: None when it has (or
/// `r` starts from nothing), else where it stands.
pub fn waiting_for(study: &Study, r: &Planned) -> Result<Option<String>> {
    let Some(src) = &r.start_from else { return Ok(None) };
    let Some(p) = study.runs.iter().find(|q| &q.name == src) else {
        return Ok(Some(format!("`{src}` is not a run of this study")));
    };
    let st = state::inspect(study, p)?;
    Ok(match (&st, next_segment(study, p, &st)?) {
        (State::Running { pid }, _) => Some(format!("`{src}` is being computed (process {pid})")),
        (_, None) => None,
        (State::Fresh, _) => Some(format!("`{src}` has not started")),
        _ => Some(format!("`{src}` has not finished its {} beats", p.beats)),
    })
}

/// Compute one run to its end (or its first failure).
pub fn run_one(study: &Study, r: &Planned, exe: &Path, build: &str, threads: Option<usize>, verbose: bool) -> Result<Ended> {
    let dir = study.dir(r);
    // A fresh run that starts from another's state needs that run finished.
    if matches!(state::inspect(study, r)?, State::Fresh) {
        if let Some(why) = waiting_for(study, r)? {
            return Ok(Ended::Failed { error: format!("starts from the state of another run, but {why}; compute that run first") });
        }
    }
    let mut segments_now = 0;
    loop {
        let st = state::inspect(study, r)?;
        match &st {
            State::Running { pid } => return Ok(Ended::Running { pid: *pid }),
            State::Foreign { command } => return Ok(Ended::Foreign { command: command.clone() }),
            _ => {}
        }
        let Some((beats, resume)) = next_segment(study, r, &st)? else {
            let beats = match st {
                State::Done { beats } => beats,
                _ => r.beats,
            };
            return Ok(Ended::Finished { beats, segments_now });
        };
        log_killed(&dir)?;
        // A run continues with the build that computed it, where its copy is still in the runs
        // directory: a checkpoint resumes bitwise only in the build that wrote it (and a newer
        // build may not read an older checkpoint at all). New runs take this invocation's build.
        let (run_exe, run_build) = match state::segments(&dir)?.iter().rev().find(|s| !s.build.is_empty()) {
            Some(last) if resume && last.build != build => {
                let own = study.runs_dir.join("bin").join(format!("cusp-{}", last.build));
                if own.exists() {
                    (own, last.build.clone())
                } else {
                    eprintln!("note: {}: continued by build {build}; the build that computed it ({}) is no longer in {}, so the continuation is not guaranteed bitwise", r.name, last.build, study.runs_dir.join("bin").display());
                    (exe.to_path_buf(), build.to_string())
                }
            }
            _ => (exe.to_path_buf(), build.to_string()),
        };
        let mut args = study.args(r, beats);
        if resume {
            args.push("--resume".into());
        }
        if verbose {
            eprintln!("study: {} — {} to beat {beats}", r.name, if resume { "continuing" } else { "starting" });
        }
        let from = if resume { state::simulated(&dir) } else { 0.0 };
        let start_unix = state::now_unix();
        let env: Vec<(&str, String)> = threads.map(|t| vec![("RAYON_NUM_THREADS", t.to_string())]).unwrap_or_default();
        let child = ladder::spawn_child(&run_exe, &args, &dir, resume, &env)?;
        let lock = dir.join(state::LOCK);
        std::fs::write(&lock, format!("{} {start_unix} {from} {beats} {run_build}\n", child.pid())).map_err(|e| Error::io(&lock, e))?;
        let outcome = child.wait()?;
        let seg = Segment {
            start_unix,
            wall: outcome.wall_seconds,
            from,
            to: state::simulated(&dir),
            beats,
            outcome: match &outcome.result {
                Ok(()) => "ok".into(),
                Err(e) => e.clone(),
            },
            build: run_build.clone(),
            args: args.clone(),
        };
        state::log_segment(&dir, &seg)?;
        let _ = std::fs::remove_file(&lock);
        segments_now += 1;
        if let Err(e) = outcome.result {
            return Ok(Ended::Failed { error: e });
        }
    }
}

/// A lock left by a child that is gone (the study was killed): its segment is logged as
/// killed, its wall time up to the last write of its table, so the rate stays honest.
fn log_killed(dir: &Path) -> Result<()> {
    let lock = dir.join(state::LOCK);
    let Ok(text) = std::fs::read_to_string(&lock) else { return Ok(()) };
    if state::live_lock(dir).is_some() {
        return Ok(());
    }
    let words: Vec<&str> = text.split_whitespace().collect();
    let v: Vec<f64> = words.iter().map(|x| x.parse().unwrap_or(f64::NAN)).collect();
    let (start, from, beats) = (v.get(1).copied().unwrap_or(f64::NAN), v.get(2).copied().unwrap_or(f64::NAN), v.get(3).copied().unwrap_or(f64::NAN));
    let build = words.get(4).map_or(String::new(), |b| b.to_string());
    let last_write = std::fs::metadata(dir.join("pressures_flows.csv")).and_then(|m| m.modified()).ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok()).map_or(start, |d| d.as_secs_f64());
    let seg = Segment { start_unix: start, wall: (last_write - start).max(0.0), from, to: state::simulated(dir), beats, outcome: "killed".into(), build, args: Vec::new() };
    state::log_segment(dir, &seg)?;
    std::fs::remove_file(&lock).map_err(|e| Error::io(&lock, e))
}

/// Compute the study's runs (`only`: a subset), `jobs` at a time; each run's fate in order.
pub fn run(study: &Study, runs: &[&Planned], opts: &Options) -> Result<Vec<(String, Ended)>> {
    std::fs::create_dir_all(&study.runs_dir).map_err(|e| Error::io(&study.runs_dir, e))?;
    let record = study.runs_dir.join("study.toml");
    std::fs::copy(&study.file, &record).map_err(|e| Error::io(&record, e))?;
    let (exe, build) = pinned_exe(study, &opts.exe)?;
    let jobs = opts.jobs.max(1).min(runs.len().max(1));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (jobs > 1).then(|| (cores / jobs).max(1));
    let taken = Mutex::new(vec![false; runs.len()]);
    let results: Mutex<Vec<Option<Result<Ended>>>> = Mutex::new((0..runs.len()).map(|_| None).collect());
    // The next run to compute: the first not taken whose source run (start_from) is finished;
    // None when every run is taken; Some(None) when the rest wait for a source computed now.
    let pick = || -> Option<Option<usize>> {
        let mut t = taken.lock().unwrap_or_else(|e| e.into_inner());
        let done = results.lock().unwrap_or_else(|e| e.into_inner()).iter().map(Option::is_some).collect::<Vec<_>>();
        let mut waiting = false;
        for (i, r) in runs.iter().enumerate() {
            if t[i] {
                continue;
            }
            // Waits only for a source this invocation is computing now (taken, not yet ended:
            // unfinished by construction); any other case is run_one's to report.
            let src_busy = r.start_from.as_ref().and_then(|s| runs.iter().position(|q| &q.name == s)).is_some_and(|j| t[j] && !done[j]);
            if src_busy {
                waiting = true;
                continue;
            }
            t[i] = true;
            return Some(Some(i));
        }
        waiting.then_some(None)
    };
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| loop {
                let i = match pick() {
                    None => break,
                    Some(None) => {
                        std::thread::sleep(std::time::Duration::from_secs(2));
                        continue;
                    }
                    Some(Some(i)) => i,
                };
                let r = runs[i];
                let res = run_one(study, r, &exe, &build, threads, opts.verbose);
                if opts.verbose {
                    match &res {
                        Ok(e) => eprintln!("study: {} — {}", r.name, describe(e)),
                        Err(e) => eprintln!("study: {} — error: {e}", r.name),
                    }
                }
                results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(res);
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    runs.iter().zip(results).map(|(r, e)| Ok((r.name.clone(), e.unwrap_or_else(|| Err(Error::Usage("not run".into())))?))).collect()
}

/// One line for a run's fate.
pub fn describe(e: &Ended) -> String {
    match e {
        Ended::Finished { beats, segments_now: 0 } => format!("finished ({beats} beats), reused"),
        Ended::Finished { beats, segments_now } => format!("finished ({beats} beats) in {segments_now} segment(s)"),
        Ended::Running { pid } => format!("left to process {pid}, which computes it now"),
        Ended::Foreign { command } => format!("its directory holds another run ({command}); left alone: move it or give another runs_dir"),
        Ended::Failed { error } => format!("failed: {error}"),
    }
}

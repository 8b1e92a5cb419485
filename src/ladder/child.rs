//! Running a variant: each is a `cusp run` child process, its wall time and peak memory its
//! own; a finished run is reused when it is the same run.

use super::RunData;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// `cusp bench ladder --reuse`: a finished run in `dir` that is the same run as `args`
/// (everything after the executable), with its own wall time and peak memory as the outcome.
/// None when there is none, or it was run differently. See [`same_run`].
pub fn reused(dir: &Path, args: &[String]) -> Option<(Outcome, RunData)> {
    let d = RunData::read(dir).ok()?;
    if !same_run(d.command.get(1..)?, args) {
        return None;
    }
    Some((Outcome { wall_seconds: d.run_wall_seconds, peak_mib: d.peak_mib, result: Ok(()) }, d))
}

/// Whether two `cusp run` argument lists make the same run: the same scene file, rung (by name
/// or Δx), `--beats`, transport and `--set` list in order. What does not change the numbers is
/// ignored: the argument order, the output directory (a run moved or copied into a ladder's
/// directory is reused there), `--quiet`, `--resume` (a run continued from its checkpoint) and
/// `--checkpoint-every`. Anything that does not parse as `cusp run` is not the same run.
pub fn same_run(a: &[String], b: &[String]) -> bool {
    #[derive(clap::Parser)]
    struct Run {
        #[command(flatten)]
        args: crate::scene::request::RunArgs,
    }
    use clap::Parser as _;
    let key = |v: &[String]| {
        let (first, rest) = v.split_first()?;
        if first != "run" {
            return None;
        }
        let r = Run::try_parse_from(std::iter::once("run").chain(rest.iter().map(String::as_str))).ok()?.args;
        let scene = std::fs::canonicalize(&r.scene).unwrap_or(r.scene);
        let rung = r.rung.map(|g| crate::scene::fsi::rung_dx(&g).map(|dx| format!("{dx:e}")).unwrap_or(g));
        Some((scene, rung, r.beats.map(f64::to_bits), r.in_process, r.set))
    };
    matches!((key(a), key(b)), (Some(x), Some(y)) if x == y)
}

/// How a child run went: measured around the child, and its outcome.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub wall_seconds: f64,
    /// Peak resident set of the child (MiB; NaN where the platform does not report it).
    pub peak_mib: f64,
    /// Ok, or the failure in words (exit status and the tail of its stderr).
    pub result: std::result::Result<(), String>,
}

/// An interrupted run in `dir` that `--reuse` continues: a checkpoint and no summary.
pub fn resumable(dir: &Path) -> bool {
    dir.join(crate::scene::checkpoint::FILE).exists() && !dir.join("summary.json").exists()
}

/// Run `exe args…` with stdout/stderr to `dir/stdout.txt` / `dir/stderr.txt`; wait for it,
/// measuring its wall time and peak memory. `resuming`: the child continues the tables in
/// `dir` (`cusp run --resume`), so only the summary is cleared first.
pub fn run_child(exe: &Path, args: &[String], dir: &Path, resuming: bool) -> Result<Outcome> {
    spawn_child(exe, args, dir, resuming, &[])?.wait()
}

/// A child `cusp run` started by [`spawn_child`].
pub struct Spawned {
    child: std::process::Child,
    started: std::time::Instant,
    stderr: PathBuf,
}

/// Start `exe args…` as [`run_child`] does, with `env` added to its environment, and return
/// without waiting. Its output files are appended to when `resuming` (the log of every
/// segment of a run is kept), else started afresh. On Linux the child is killed when the
/// thread that started it ends: a killed ladder or study leaves no orphan computing on, and
/// the run resumes from its checkpoint.
pub fn spawn_child(exe: &Path, args: &[String], dir: &Path, resuming: bool, env: &[(&str, String)]) -> Result<Spawned> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    // Stale outputs of an earlier ladder must not pass for this run's.
    let stale: &[&str] = if resuming { &["summary.json"] } else { &["summary.json", "pressures_flows.csv", "slice_metrics.csv"] };
    for f in stale {
        let p = dir.join(f);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    let (so, se) = (dir.join("stdout.txt"), dir.join("stderr.txt"));
    let open = |p: &Path| std::fs::OpenOptions::new().create(true).write(true).append(resuming).truncate(!resuming).open(p).map_err(|e| Error::io(p, e));
    let (fo, fe) = (open(&so)?, open(&se)?);
    let mut cmd = std::process::Command::new(exe);
    cmd.args(args).stdin(std::process::Stdio::null()).stdout(fo).stderr(fe);
    for (k, v) in env {
        cmd.env(k, v);
    }
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt as _;
        // SAFETY: prctl(PR_SET_PDEATHSIG) is async-signal-safe and touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
    }
    let started = std::time::Instant::now();
    let child = cmd.spawn().map_err(|e| Error::io(exe, e))?;
    Ok(Spawned { child, started, stderr: se })
}

impl Spawned {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Wait for the child: its wall time, peak memory and outcome.
    pub fn wait(self) -> Result<Outcome> {
        let (status, peak_mib) = wait_child(self.child)?;
        let wall_seconds = self.started.elapsed().as_secs_f64();
        let result = match status {
            Ok(()) => Ok(()),
            Err(how) => {
                let text = std::fs::read_to_string(&self.stderr).unwrap_or_default();
                let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
                Err(format!("{how}: {}", stderr_tail(&lines)))
            }
        };
        Ok(Outcome { wall_seconds, peak_mib, result })
    }
}

/// The part of a failed child's stderr worth a table cell: from its last `error:` line on, or
/// else its last three lines; at most 400 characters.
pub fn stderr_tail(lines: &[&str]) -> String {
    let from = lines.iter().rposition(|l| l.trim_start().starts_with("error")).unwrap_or(lines.len().saturating_sub(3));
    let s = lines[from..].iter().map(|l| l.trim()).collect::<Vec<_>>().join(" | ");
    if s.is_empty() {
        return "no stderr".into();
    }
    match s.char_indices().nth(400) {
        Some((i, _)) => format!("{}…", &s[..i]),
        None => s,
    }
}

#[cfg(unix)]
fn wait_child(child: std::process::Child) -> Result<(std::result::Result<(), String>, f64)> {
    let pid = child.id() as libc::pid_t;
    let mut status: libc::c_int = 0;
    // SAFETY: an all-zero rusage is a valid value of this plain C struct.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: `pid` is our own un-reaped child (std's `Child` has not waited on it), and
        // both out-pointers point at live locals.
        let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
        if r == pid {
            break;
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(Error::Usage(format!("waiting for child {pid}: {e}")));
        }
    }
    // Linux reports ru_maxrss in KiB, macOS in bytes.
    let kib = if cfg!(target_os = "macos") { ru.ru_maxrss as f64 / 1024.0 } else { ru.ru_maxrss as f64 };
    let outcome = if libc::WIFEXITED(status) {
        match libc::WEXITSTATUS(status) {
            0 => Ok(()),
            c => Err(format!("exit status {c}")),
        }
    } else if libc::WIFSIGNALED(status) {
        Err(format!("killed by signal {}", libc::WTERMSIG(status)))
    } else {
        Err(format!("wait status {status}"))
    };
    Ok((outcome, kib / 1024.0))
}

#[cfg(not(unix))]
fn wait_child(mut child: std::process::Child) -> Result<(std::result::Result<(), String>, f64)> {
    let s = child.wait().map_err(|e| Error::Usage(format!("waiting for child: {e}")))?;
    Ok((if s.success() { Ok(()) } else { Err(format!("{s}")) }, f64::NAN))
}

//! # What a run's directory holds: finished, interrupted, running, or another run's
//!
//! Beside the outputs of `cusp run`, the study keeps two small files in each run's directory:
//!
//! - `running.lock` while a child computes it: `<pid> <start, Unix s> <simulated s at start>
//!   <beats asked> <build>`. A lock whose process is gone is stale (the study was killed) and ignored.
//! - `segments.csv`: one row per child that ran — when it started, its wall seconds, the
//!   simulated interval it covered, the beats asked, how it ended and the build that ran it —
//!   from which `--status` gives the rate and the time left.

use super::{Planned, Study};
use crate::error::{Error, Result};
use crate::ladder;
use std::io::{Read as _, Seek as _};
use std::path::Path;

pub const LOCK: &str = "running.lock";
pub const SEGMENTS: &str = "segments.csv";
const SEGMENTS_HEADER: &str = "start_unix_s,wall_s,simulated_from_s,simulated_to_s,beats,outcome,build";

/// The state of one planned run's directory.
#[derive(Debug, Clone, PartialEq)]
pub enum State {
    /// Nothing computed (or nothing kept: no checkpoint and no summary).
    Fresh,
    /// A checkpoint and no summary: continued with `--resume`.
    Partial,
    /// A summary of this run with `beats` beats (its checkpoint allows extending it).
    Done { beats: f64 },
    /// A child is computing it now.
    Running { pid: u32 },
    /// The directory holds a different run; it is left alone.
    Foreign { command: String },
}

/// A run's progress for `--status`.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    pub state: State,
    /// Simulated seconds reached (the last table row), 0 when none.
    pub simulated: f64,
    /// Wall seconds spent over all segments (the running one included).
    pub wall: f64,
    /// Simulated seconds per wall second over the segments, NaN when none.
    pub rate: f64,
}

/// The `--beats` of a `cusp run` argument list.
fn beats_of(args: &[String]) -> Option<f64> {
    let i = args.iter().position(|a| a == "--beats")?;
    args.get(i + 1)?.parse().ok()
}

/// `args` with its `--beats` replaced: two runs that differ only there are the same run, one
/// longer than the other.
fn with_beats(args: &[String], beats: f64) -> Vec<String> {
    let mut a = args.to_vec();
    if let Some(i) = a.iter().position(|x| x == "--beats") {
        if i + 1 < a.len() {
            a[i + 1] = format!("{beats:?}");
        }
    }
    a
}

/// Whether `pid` is a live process (a zombie or a recycled pid of another program is not ours).
pub fn alive(pid: u32) -> bool {
    let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else { return false };
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let zombie = stat.rsplit_once(')').is_some_and(|(_, rest)| rest.trim_start().starts_with('Z'));
    !zombie && cmd.split(|&b| b == 0).next().is_some_and(|exe| String::from_utf8_lossy(exe).contains("cusp"))
}

/// The lock of a live child: (pid, start Unix s, simulated s at start, beats).
pub fn live_lock(dir: &Path) -> Option<(u32, f64, f64, f64)> {
    let text = std::fs::read_to_string(dir.join(LOCK)).ok()?;
    let v: Vec<&str> = text.split_whitespace().collect();
    let pid: u32 = v.first()?.parse().ok()?;
    let num = |i: usize| v.get(i).and_then(|s| s.parse::<f64>().ok()).unwrap_or(f64::NAN);
    alive(pid).then(|| (pid, num(1), num(2), num(3)))
}

/// A live `cusp run` writing into `dir` that holds no lock (started by hand, or by another
/// tool): its pid. Two writers in one directory would interleave their tables.
pub fn writer(dir: &Path) -> Option<u32> {
    let want = std::fs::canonicalize(dir).ok()?;
    let me = std::process::id();
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        if pid == me || !alive(pid) {
            continue;
        }
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else { continue };
        let args: Vec<String> = cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).to_string()).collect();
        if args.get(1).map(String::as_str) != Some("run") {
            continue;
        }
        let cwd = std::fs::read_link(e.path().join("cwd")).unwrap_or_default();
        let out = args.windows(2).find(|w| w[0] == "-o" || w[0] == "--output").map(|w| w[1].clone());
        if out.is_some_and(|o| std::fs::canonicalize(cwd.join(o)).is_ok_and(|p| p == want)) {
            return Some(pid);
        }
    }
    None
}

pub fn inspect(study: &Study, r: &Planned) -> Result<State> {
    let dir = study.dir(r);
    if let Some((pid, ..)) = live_lock(&dir) {
        return Ok(State::Running { pid });
    }
    if let Some(pid) = writer(&dir) {
        return Ok(State::Running { pid });
    }
    let summary = dir.join("summary.json");
    let planned = study.args(r, r.beats);
    if summary.exists() {
        let text = std::fs::read_to_string(&summary).map_err(|e| Error::io(&summary, e))?;
        let j: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Output(format!("{}: {e}", summary.display())))?;
        let command: Vec<String> = j.get("command").and_then(serde_json::Value::as_array).map(|a| a.iter().filter_map(|v| v.as_str().map(String::from)).collect()).unwrap_or_default();
        let args = command.get(1..).unwrap_or(&[]);
        return Ok(match beats_of(args) {
            Some(b) if ladder::same_run(args, &with_beats(&planned, b)) => State::Done { beats: b },
            _ => State::Foreign { command: ladder::shell_line("cusp", args) },
        });
    }
    if dir.join(crate::scene::checkpoint::FILE).exists() {
        // The checkpoint is checked against the scene by `cusp run --resume` itself; the log
        // says which run made it, where there is one.
        if let Some(last) = segments(&dir)?.iter().rev().find(|s| !s.args.is_empty()) {
            if !ladder::same_run(&last.args, &with_beats(&planned, beats_of(&last.args).unwrap_or(r.beats))) {
                return Ok(State::Foreign { command: ladder::shell_line("cusp", &last.args) });
            }
        }
        return Ok(State::Partial);
    }
    Ok(State::Fresh)
}

/// One row of `segments.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub start_unix: f64,
    pub wall: f64,
    pub from: f64,
    pub to: f64,
    pub beats: f64,
    pub outcome: String,
    pub build: String,
    /// The arguments, from the matching `segments.args` line.
    pub args: Vec<String>,
}

/// The segments logged in `dir` (none when there is no log).
pub fn segments(dir: &Path) -> Result<Vec<Segment>> {
    let path = dir.join(SEGMENTS);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(Vec::new()) };
    let args_text = std::fs::read_to_string(dir.join("segments.args")).unwrap_or_default();
    // A killed segment has no arguments: its line is empty, not one empty argument.
    let args: Vec<Vec<String>> = args_text.lines().map(|l| if l.is_empty() { Vec::new() } else { l.split('\u{1f}').map(String::from).collect() }).collect();
    let mut out = Vec::new();
    for (i, line) in text.lines().skip(1).filter(|l| !l.trim().is_empty()).enumerate() {
        let v: Vec<&str> = line.split(',').collect();
        let num = |k: usize| v.get(k).and_then(|s| s.parse::<f64>().ok()).unwrap_or(f64::NAN);
        out.push(Segment {
            start_unix: num(0),
            wall: num(1),
            from: num(2),
            to: num(3),
            beats: num(4),
            outcome: v.get(5).unwrap_or(&"").to_string(),
            build: v.get(6).unwrap_or(&"").to_string(),
            args: args.get(i).cloned().unwrap_or_default(),
        });
    }
    Ok(out)
}

/// Append a segment to the log (creating it with its header).
pub fn log_segment(dir: &Path, s: &Segment) -> Result<()> {
    use std::io::Write as _;
    let path = dir.join(SEGMENTS);
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&path).map_err(|e| Error::io(&path, e))?;
    if new {
        writeln!(f, "{SEGMENTS_HEADER}").map_err(|e| Error::io(&path, e))?;
    }
    let outcome: String = s.outcome.chars().map(|c| if c == ',' || c == '\n' { ';' } else { c }).collect();
    writeln!(f, "{},{},{},{},{},{},{}", s.start_unix, s.wall, s.from, s.to, s.beats, outcome, s.build).map_err(|e| Error::io(&path, e))?;
    let ap = dir.join("segments.args");
    let mut fa = std::fs::OpenOptions::new().create(true).append(true).open(&ap).map_err(|e| Error::io(&ap, e))?;
    writeln!(fa, "{}", s.args.join("\u{1f}")).map_err(|e| Error::io(&ap, e))
}

/// The simulated time of the last complete row of `pressures_flows.csv` in `dir` (0 when none),
/// read from the file's tail: cheap however long the run.
pub fn simulated(dir: &Path) -> f64 {
    let Ok(mut f) = std::fs::File::open(dir.join("pressures_flows.csv")) else { return 0.0 };
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    let from = len.saturating_sub(8192);
    let mut buf = Vec::new();
    if f.seek(std::io::SeekFrom::Start(from)).is_err() || f.read_to_end(&mut buf).is_err() {
        return 0.0;
    }
    let text = String::from_utf8_lossy(&buf);
    // The last line may be half written: take the last one that ends in a newline.
    let complete = match text.rfind('\n') {
        Some(i) => &text[..i],
        None => return 0.0,
    };
    complete.lines().rev().find_map(|l| l.split(',').next()?.trim().parse::<f64>().ok()).unwrap_or(0.0)
}

pub fn now_unix() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// Where a run stands.
pub fn progress(study: &Study, r: &Planned) -> Result<Progress> {
    let dir = study.dir(r);
    let state = inspect(study, r)?;
    let simulated = simulated(&dir);
    let segs = segments(&dir)?;
    let (mut wall, mut sim) = segs.iter().filter(|s| s.wall.is_finite() && s.to.is_finite() && s.from.is_finite()).fold((0.0, 0.0), |(w, x), s| (w + s.wall, x + (s.to - s.from).max(0.0)));
    if let Some((_, start, from, _)) = live_lock(&dir) {
        if start.is_finite() && from.is_finite() {
            wall += (now_unix() - start).max(0.0);
            sim += (simulated - from).max(0.0);
        }
    }
    let rate = if wall > 0.0 && sim > 0.0 { sim / wall } else { f64::NAN };
    Ok(Progress { state, simulated, wall, rate })
}

/// A short, stable identity of the executable (its size and a hash of its bytes), logged with
/// each segment: a run continued by another build is not guaranteed to continue bitwise.
pub fn build_id(exe: &Path) -> String {
    use std::hash::Hasher as _;
    let Ok(bytes) = std::fs::read(exe) else { return "unknown".into() };
    let mut h = std::collections::hash_map::DefaultHasher::new();
    h.write(&bytes);
    format!("{:016x}", h.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run interrupted twice — its first interruption logged as a killed segment without
    /// arguments — is still this run, to be resumed, not another run's directory.
    #[test]
    fn a_logged_killed_segment_leaves_the_run_resumable() {
        let dir = lpn::scratch::ScratchDir::new("study-state");
        let scene = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/valve-in-tube.toml");
        let text = format!("name = \"t\"\n[[group]]\nscenes = [{scene:?}]\nrungs = [\"coarsest\"]\nbeats = 1\n");
        let study = Study::parse(&text, std::path::Path::new("t.toml"), std::path::Path::new("."), Some(&dir)).unwrap();
        let r = &study.runs[0];
        let run = study.dir(r);
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(run.join(crate::scene::checkpoint::FILE), b"").unwrap();
        let killed = Segment { start_unix: 1.0, wall: 2.0, from: 0.0, to: 0.1, beats: 1.0, outcome: "killed".into(), build: "b".into(), args: Vec::new() };
        log_segment(&run, &killed).unwrap();
        assert_eq!(segments(&run).unwrap()[0].args, Vec::<String>::new());
        assert_eq!(inspect(&study, r).unwrap(), State::Partial);
        // A segment of another run's arguments makes it foreign.
        let other = Segment { outcome: "ok".into(), args: study.args(r, 1.0).into_iter().map(|a| if a == "coarsest" { "coarse".into() } else { a }).collect(), ..killed };
        log_segment(&run, &other).unwrap();
        assert!(matches!(inspect(&study, r).unwrap(), State::Foreign { .. }));
    }
}

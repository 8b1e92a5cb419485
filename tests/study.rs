//! `cusp study` end to end on a tiny study: the valve in a tube at two rungs (0.2 and 0.1 cm),
//! two "beats" of 50 µs each (the scene's period shortened; 6 and 19 steps a beat), a CSV row
//! every step, a checkpoint every 50 ms of wall time. The study runs, reuses what it ran, is
//! killed in the middle of a run and continues it bitwise, and writes its report. About a
//! minute on a busy 2-core machine.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn cusp() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cusp"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn study_file(dir: &Path) -> PathBuf {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/valve-in-tube.toml");
    let text = format!(
        r#"name = "tiny"
description = "two rungs of the valve in a tube, two 50 µs beats"
checkpoint_every = 0.05

[[group]]
scenes = [{scene:?}]
rungs = ["coarsest", "coarse"]
beats = 2
set = ["output.plots=false", "circulation.record=false", "output.every=1", "output.metrics_every=5", "time.period=5e-5", "time.period_unlike_model=true"]
"#
    );
    let f = dir.join("tiny.toml");
    std::fs::write(&f, text).unwrap();
    f
}

fn study(file: &Path, runs: &Path, extra: &[&str]) -> (String, String) {
    let o = cusp().arg("study").arg(file).arg("--runs-dir").arg(runs).args(extra).output().unwrap();
    let (so, se) = (String::from_utf8_lossy(&o.stdout).to_string(), String::from_utf8_lossy(&o.stderr).to_string());
    assert!(o.status.success(), "cusp study failed:\n{so}\n{se}");
    (so, se)
}

fn lines(p: &Path) -> usize {
    std::fs::read_to_string(p).map(|t| t.lines().count()).unwrap_or(0)
}

#[test]
fn a_tiny_study_runs_reuses_is_killed_resumes_bitwise_and_reports() {
    let scratch = lpn::scratch::ScratchDir::new("study");
    let file = study_file(&scratch);
    let (a, b) = (scratch.join("a"), scratch.join("b"));

    // Uninterrupted: both runs, the report.
    let (so, _) = study(&file, &a, &[]);
    assert!(so.contains("valve-in-tube-coarsest: finished (2 beats) in 1 segment(s)") && so.contains("valve-in-tube-coarse: finished (2 beats) in 1 segment(s)"), "{so}");
    for f in ["study.md", "study.csv", "waveforms-coarsest.png", "waveforms-coarse.png", "convergence-valve-in-tube.png"] {
        assert!(a.join(f).exists(), "no {f}: {so}");
    }
    let csv = std::fs::read_to_string(a.join("study.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    // Two complete beats per run, no sliver of a third.
    let beats: Vec<(&str, &str, &str)> = rows.iter().map(|r| (r[0], r[5], r[6])).collect();
    assert_eq!(beats, [("valve-in-tube-coarsest", "1", "true"), ("valve-in-tube-coarsest", "2", "true"), ("valve-in-tube-coarse", "1", "true"), ("valve-in-tube-coarse", "2", "true")], "{csv}");
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    for r in &rows {
        for q in ["stroke_volume_ml", "peak_gradient_mmhg", "aortic_mean_mmhg", "cumulative_volume_ml"] {
            let v: f64 = r[header.iter().position(|h| *h == q).unwrap()].parse().unwrap();
            assert!(v.is_finite(), "{q} in {r:?}");
        }
    }
    let md = std::fs::read_to_string(a.join("study.md")).unwrap();
    assert!(md.contains("## Convergence of `valve-in-tube`") && md.contains("All at beat 2") && md.contains("| Δx 0.2 | Δx 0.1 |"), "{md}");

    // Again: nothing reruns.
    let t0 = Instant::now();
    let (so, _) = study(&file, &a, &[]);
    assert!(so.contains("valve-in-tube-coarsest: finished (2 beats), reused") && so.contains("valve-in-tube-coarse: finished (2 beats), reused"), "{so}");
    assert_eq!(lines(&a.join("valve-in-tube-coarse/segments.csv")), 2, "one segment logged");
    assert!(t0.elapsed() < Duration::from_secs(20), "reuse took {:?}", t0.elapsed());

    // Killed in the middle of the 0.1 cm run (the study and, with it, its child).
    let run = b.join("valve-in-tube-coarse");
    let mut child = cusp().arg("study").arg(&file).arg("--runs-dir").arg(&b).args(["--only", "valve-in-tube-coarse"]).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let t0 = Instant::now();
    loop {
        if run.join("checkpoint.bin").exists() && lines(&run.join("pressures_flows.csv")) > 12 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "no checkpoint after 300 s");
        assert!(child.try_wait().unwrap().is_none(), "the study ended before it could be killed");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!run.join("summary.json").exists(), "the run finished before the kill");
    // Its child dies with it (no orphan goes on writing the tables).
    let pid: u32 = std::fs::read_to_string(run.join("running.lock")).unwrap().split_whitespace().next().unwrap().parse().unwrap();
    let t0 = Instant::now();
    while Path::new(&format!("/proc/{pid}/cmdline")).exists() && std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| !c.is_empty()) {
        assert!(t0.elapsed() < Duration::from_secs(5), "the child {pid} outlived the killed study");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (status, _) = study(&file, &b, &["--status"]);
    assert!(status.contains("| valve-in-tube-coarse | 0.1 | interrupted (checkpoint) |") && status.contains("| valve-in-tube-coarsest | 0.2 | not started |"), "{status}");
    let (dry, _) = study(&file, &b, &["--dry-run", "--only", "valve-in-tube-coarse"]);
    assert!(dry.contains("--beats 2.0") && dry.trim_end().ends_with("--resume"), "{dry}");

    // The run is continued by the build that computed it, while its copy is kept: here that
    // build is named `feedbeef` (a copy of this one).
    let lock = std::fs::read_to_string(run.join("running.lock")).unwrap();
    let mut words: Vec<&str> = lock.split_whitespace().collect();
    let own = b.join("bin").join(format!("cusp-{}", words[4]));
    std::fs::copy(&own, b.join("bin/cusp-feedbeef")).unwrap();
    words[4] = "feedbeef";
    std::fs::write(run.join("running.lock"), words.join(" ") + "\n").unwrap();

    // Continued: the same tables, bitwise, as the uninterrupted run.
    let (so, _) = study(&file, &b, &["--only", "valve-in-tube-coarse"]);
    assert!(so.contains("valve-in-tube-coarse: finished (2 beats) in 1 segment(s)"), "{so}");
    for f in ["pressures_flows.csv", "slice_integrals.csv"] {
        let (x, y) = (std::fs::read(a.join("valve-in-tube-coarse").join(f)).unwrap(), std::fs::read(run.join(f)).unwrap());
        assert!(x == y, "{f} differs after the kill and the resume");
    }
    let segs = std::fs::read_to_string(run.join("segments.csv")).unwrap();
    assert!(segs.lines().nth(1).is_some_and(|l| l.contains(",killed,feedbeef")) && segs.lines().nth(2).is_some_and(|l| l.contains(",ok,feedbeef")), "{segs}");
    assert!(!run.join("running.lock").exists());
}

/// A runs directory that holds another run is left alone, and says so.
#[test]
fn a_directory_holding_another_run_is_left_alone() {
    let scratch = lpn::scratch::ScratchDir::new("study-foreign");
    let file = study_file(&scratch);
    let runs = scratch.join("runs");
    let d = runs.join("valve-in-tube-coarsest");
    std::fs::create_dir_all(&d).unwrap();
    let summary = r#"{"command": ["cusp", "run", "scenes/valve-in-tube.toml", "--rung", "coarsest", "--beats", "2.0", "--set", "fluid.mu=0.05"]}"#;
    std::fs::write(d.join("summary.json"), summary).unwrap();
    std::fs::write(d.join("pressures_flows.csv"), "t_s\n").unwrap();
    let (so, _) = study(&file, &runs, &["--only", "valve-in-tube-coarsest"]);
    assert!(so.contains("valve-in-tube-coarsest: its directory holds another run") && so.contains("fluid.mu=0.05"), "{so}");
    assert_eq!(std::fs::read_to_string(d.join("summary.json")).unwrap(), summary);
    assert_eq!(std::fs::read_to_string(d.join("pressures_flows.csv")).unwrap(), "t_s\n");
}

/// `until_periodic_pct`: a run is computed two beats, then a beat at a time until two successive
/// complete beats agree within the tolerance in stroke volume, or its `beats` are reached. A
/// tolerance no pair meets runs to the most beats, one segment per beat after the second; one
/// every pair meets stops at two.
#[test]
fn until_periodic_extends_a_beat_at_a_time_and_stops_when_two_agree() {
    let scratch = lpn::scratch::ScratchDir::new("study-periodic");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/valve-in-tube.toml");
    let write = |name: &str, pct: &str| {
        let text = format!(
            "name = \"{name}\"\ncheckpoint_every = 600\n[[group]]\nscenes = [{scene:?}]\nrungs = [\"coarsest\"]\nbeats = 4\nuntil_periodic_pct = {pct}\nset = [\"output.plots=false\", \"circulation.record=false\", \"output.every=1\", \"time.period=4e-5\", \"time.period_unlike_model=true\"]\n"
        );
        let f = scratch.join(format!("{name}.toml"));
        std::fs::write(&f, text).unwrap();
        f
    };
    // The start-up beats of 40 µs change by far more than 1e-6 %.
    let strict = write("strict", "1e-6");
    let (so, _) = study(&strict, &scratch.join("strict-runs"), &[]);
    assert!(so.contains("valve-in-tube-coarsest: finished (4 beats) in 3 segment(s)"), "{so}");
    let segs = std::fs::read_to_string(scratch.join("strict-runs/valve-in-tube-coarsest/segments.csv")).unwrap();
    let asked: Vec<&str> = segs.lines().skip(1).map(|l| l.split(',').nth(4).unwrap()).collect();
    assert_eq!(asked, ["2", "3", "4"], "{segs}");
    let loose = write("loose", "1e9");
    let (so, _) = study(&loose, &scratch.join("loose-runs"), &[]);
    assert!(so.contains("valve-in-tube-coarsest: finished (2 beats) in 1 segment(s)"), "{so}");
    // Asked again, the loose study has nothing to do.
    let (so, _) = study(&loose, &scratch.join("loose-runs"), &[]);
    assert!(so.contains("valve-in-tube-coarsest: finished (2 beats), reused"), "{so}");
}

/// `start_from`: a run whose circulation starts from where another run of the same scene ended
/// waits for that run (the other job computes something else meanwhile), is started with
/// `circulation.start`, and its recording restores the other run's state; a `start_from` that
/// names no earlier run is refused with the runs that are.
#[test]
fn a_run_started_from_another_waits_for_it_and_starts_from_its_state() {
    let scratch = lpn::scratch::ScratchDir::new("study-start");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/valve-in-tube.toml");
    let sets = r#"set = ["output.plots=false", "output.every=1", "time.period=4e-5", "time.period_unlike_model=true"]"#;
    let write = |name: &str, from: &str| {
        let text = format!(
            "name = \"{name}\"\ncheckpoint_every = 600\n[[group]]\nscenes = [{scene:?}]\nrungs = [\"coarsest\"]\nbeats = 2\n{sets}\n[[group]]\nscenes = [{scene:?}]\nrungs = [\"coarse\"]\nbeats = 1\nstart_from = \"{from}\"\n{sets}\n"
        );
        let f = scratch.join(format!("{name}.toml"));
        std::fs::write(&f, text).unwrap();
        f
    };
    let bad = write("bad", "medium");
    let o = cusp().arg("study").arg(&bad).arg("--runs-dir").arg(scratch.join("bad-runs")).arg("--dry-run").output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("start_from = \"medium\"") && e.contains("valve-in-tube-medium") && e.contains("valve-in-tube-coarsest"), "{e}");

    let good = write("good", "coarsest");
    let runs = scratch.join("runs");
    let (status, _) = study(&good, &runs, &["--status"]);
    assert!(status.contains("| valve-in-tube-coarse | 0.1 | not started; starts from where `valve-in-tube-coarsest` ends |"), "{status}");
    let (so, _) = study(&good, &runs, &["--jobs", "2"]);
    assert!(so.contains("valve-in-tube-coarsest: finished (2 beats) in 1 segment(s)") && so.contains("valve-in-tube-coarse: finished (1 beats) in 1 segment(s)"), "{so}");
    // Started after the run it starts from had finished, with its directory.
    let seg = |r: &str| std::fs::read_to_string(runs.join(r).join("segments.csv")).unwrap();
    let (src, dep) = (seg("valve-in-tube-coarsest"), seg("valve-in-tube-coarse"));
    let field = |s: &str, i: usize| -> f64 { s.lines().nth(1).unwrap().split(',').nth(i).unwrap().parse().unwrap() };
    assert!(field(&dep, 0) >= field(&src, 0) + field(&src, 1) - 1.0, "started before its source ended:\n{src}\n{dep}");
    let args = std::fs::read_to_string(runs.join("valve-in-tube-coarse/segments.args")).unwrap();
    assert!(args.contains("circulation.start.run=") && args.contains("valve-in-tube-coarsest"), "{args}");
    let rec = cusp::coupling::read_recording(runs.join("valve-in-tube-coarse/exchanges.mcap")).unwrap();
    assert!(rec.requests.iter().any(|q| matches!(q.message, lpn::protocol::Request::Restore { .. })), "no restore in the started run's recording");
    // Asked again: both reused.
    let (so, _) = study(&good, &runs, &[]);
    assert!(so.contains("valve-in-tube-coarse: finished (1 beats), reused"), "{so}");
}

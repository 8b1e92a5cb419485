//! # The study's report: `study.md`, `study.csv` and figures, from what the runs hold
//!
//! Written at the end of every invocation (and by `cusp study FILE --report` alone), so it
//! always says where the study stands: finished runs in full, running and interrupted runs up
//! to their last complete beat.
//!
//! - **Per beat** ([`crate::metrics::beats`]): every run's beats, with the stroke volume's
//!   change from the previous beat (periodicity).
//! - **Valves side by side** at each rung, each at its *reported beat*: the last complete beat
//!   (the start-up beat only when it is the only one). Each valve's difference from the
//!   reference valve is marked `≈` where it is smaller than the resolution error measured at
//!   that rung (below) — a difference the grid cannot yet tell from zero.
//! - **Convergence** of the convergence valve over its rungs, all at one beat (the last beat
//!   complete at every rung): each quantity per rung, its change to the next rung, and with
//!   three rungs or more the observed order and the Richardson estimate ([`super::convergence`]).
//!   The resolution error of a rung is its distance from the Richardson estimate, or else its
//!   change to the next finer rung.

use super::convergence::Convergence;
use super::state::{self, Progress, State};
use super::{Planned, Study};
use crate::error::{Error, Result};
use crate::metrics::beats::{self, BeatHemodynamics, Waveforms};
use crate::output::{chart_grid, Chart, Series};
use crate::ladder::Table;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Quantities of the comparison tables: (key, label, unit).
const SHOWN: [(&str, &str, &str); 10] = [
    ("stroke_volume_ml", "stroke volume", "ml"),
    ("cardiac_output_l_min", "cardiac output", "L/min"),
    ("regurgitant_volume_ml", "regurgitant volume", "ml"),
    ("peak_flow_ml_s", "peak flow", "ml/s"),
    ("peak_gradient_mmhg", "peak gradient", "mmHg"),
    ("sustained_gradient_mmhg", "sustained gradient", "mmHg"),
    ("gradient_above_10_s", "gradient > 10 mmHg", "s"),
    ("aortic_systolic_mmhg", "aortic systolic", "mmHg"),
    ("aortic_diastolic_mmhg", "aortic diastolic", "mmHg"),
    ("aortic_mean_mmhg", "aortic mean", "mmHg"),
];

/// The rows of `pressures_flows.csv` in `dir` that are complete (a running run's last line may
/// be half written).
fn read_rows(dir: &Path) -> Result<Option<Table>> {
    let path = dir.join("pressures_flows.csv");
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(None) };
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => return Ok(None),
    };
    Table::parse(complete).map(Some).map_err(|m| Error::Output(format!("{}: {m}", path.display())))
}

fn col<'a>(t: &'a Table, dir: &Path, names: &[&str]) -> Result<&'a [f64]> {
    names.iter().find_map(|n| t.column(n)).ok_or_else(|| Error::Output(format!("{}: none of the columns {} (columns: {})", dir.join("pressures_flows.csv").display(), names.join(", "), t.header.join(", "))))
}

/// The per-beat hemodynamics of the run in `dir` (empty when it has no rows yet): inlet flow
/// `q_lv_ml_s`, gradient `gradient_mmHg` (P_LV − P_Ao probes), aortic pressure `P_Ao_mmHg`.
pub fn run_beats(dir: &Path, period: f64) -> Result<Vec<BeatHemodynamics>> {
    match read_rows(dir)? {
        Some(t) => beats_of(&t, dir, period),
        None => Ok(Vec::new()),
    }
}

/// [`run_beats`] of rows already read.
fn beats_of(t: &Table, dir: &Path, period: f64) -> Result<Vec<BeatHemodynamics>> {
    let w = Waveforms {
        t: col(t, dir, &["t_s"])?,
        flow: col(t, dir, &["q_lv_ml_s"])?,
        gradient: col(t, dir, &["gradient_mmHg"])?,
        aortic: col(t, dir, &["P_Ao_mmHg", "p_aorta_mmHg"])?,
    };
    beats::per_beat(w, period).map_err(|e| Error::Metrics(e.into()).noted(format!(" (in {})", dir.join("pressures_flows.csv").display())))
}

/// One run as the report sees it.
pub struct RunView<'a> {
    pub plan: &'a Planned,
    pub progress: Progress,
    pub beats: Vec<BeatHemodynamics>,
    /// Its `pressures_flows.csv`, read once for the tables and the figures.
    rows: Option<Table>,
}

impl RunView<'_> {
    /// The reported beat: the last complete one (index ≥ 1 preferred over the start-up beat).
    pub fn reported(&self) -> Option<&BeatHemodynamics> {
        let complete: Vec<&BeatHemodynamics> = self.beats.iter().filter(|b| b.complete).collect();
        complete.iter().rev().find(|b| b.index >= 1).or(complete.last()).copied()
    }

    fn beat(&self, index: usize) -> Option<&BeatHemodynamics> {
        self.beats.iter().find(|b| b.index == index && b.complete)
    }
}

fn value(b: &BeatHemodynamics, key: &str) -> f64 {
    b.quantities().iter().find(|(k, _)| *k == key).map_or(f64::NAN, |(_, v)| *v)
}

fn fmt(v: f64) -> String {
    if !v.is_finite() {
        "n/a".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

fn state_word(s: &State) -> String {
    match s {
        State::Fresh => "not started".into(),
        State::Partial => "interrupted (checkpoint)".into(),
        State::Done { .. } => "finished".into(),
        State::Running { pid } => format!("running (pid {pid})"),
        State::Foreign { .. } => "directory holds another run".into(),
    }
}

/// The jet's side and the swirl at slices S2–S4 over the final 0.4 s of a run's last complete
/// beat (its systole): the angle of the summed forward-flow moments (the flow-weighted mean
/// side) and the mean swirl, from `slice_integrals.csv`. None where the run has no complete
/// beat or its table has no jet columns.
pub fn jets(dir: &Path, last: &BeatHemodynamics, period: f64) -> Option<Vec<(String, f64, f64)>> {
    let t = Table::read(&dir.join("slice_integrals.csv")).ok()?;
    let tt = t.column("t_s")?;
    let end = (last.index + 1) as f64 * period;
    let keep: Vec<usize> = (0..tt.len()).filter(|&i| tt[i] > end - 0.4 && tt[i] <= end).collect();
    let mut out = Vec::new();
    for k in 2..=4 {
        let c = |q: &str| t.column(&format!("S{k}:{q}"));
        let (Some(g), Some(side), Some(w)) = (c("forward_moment_greater"), c("forward_moment_side"), c("swirl_1_s")) else { continue };
        let (mg, ms, sw): (f64, f64, f64) = keep.iter().fold((0.0, 0.0, 0.0), |a, &i| (a.0 + g[i], a.1 + side[i], a.2 + w[i]));
        if keep.is_empty() {
            continue;
        }
        out.push((format!("S{k}"), crate::metrics::slice::angle_deg([mg, ms]), sw / keep.len() as f64));
    }
    (!out.is_empty()).then_some(out)
}

/// The jet's side and the swirl against time at slice `k` over the rows with `from < t ≤ to`:
/// `(t, angle from the greater curvature in degrees, swirl in 1/s)` per row where the forward
/// flow is at least a tenth of its largest in the window (the side of a vanishing jet is noise).
/// None where the table has no jet columns for `k`.
pub fn jet_trace(t: &Table, k: usize, from: f64, to: f64) -> Option<Vec<(f64, f64, f64)>> {
    let c = |q: &str| t.column(&format!("S{k}:{q}"));
    let (tt, q, g, side, w) = (t.column("t_s")?, c("forward_flow_ml_s")?, c("forward_moment_greater")?, c("forward_moment_side")?, c("swirl_1_s")?);
    let keep: Vec<usize> = (0..tt.len()).filter(|&i| tt[i] > from && tt[i] <= to).collect();
    let qmax = keep.iter().map(|&i| q[i]).fold(0.0f64, f64::max);
    Some(keep.into_iter().filter(|&i| qmax > 0.0 && q[i] >= 0.1 * qmax).map(|i| (tt[i], crate::metrics::slice::angle_deg([g[i], side[i]]), w[i])).collect())
}

/// Load every run of the study for the report.
pub fn views(study: &Study) -> Result<Vec<RunView<'_>>> {
    study
        .runs
        .iter()
        .map(|r| {
            let progress = state::progress(study, r)?;
            let dir = study.dir(r);
            let rows = match &progress.state {
                State::Foreign { .. } => None,
                _ => read_rows(&dir)?,
            };
            let beats = rows.as_ref().map(|t| beats_of(t, &dir, r.period)).transpose()?.unwrap_or_default();
            Ok(RunView { plan: r, progress, beats, rows })
        })
        .collect()
}

/// The `--status` table: each run, its state, simulated time against its target, rate, ETA.
pub fn status_table(views: &[RunView<'_>]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "| run | Δx (cm) | state | beats done / asked | simulated (s) | wall (h) | rate (simulated ms per wall h) | left (h) |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for v in views {
        let r = v.plan;
        let target = r.beats * r.period;
        let done = v.beats.iter().filter(|b| b.complete).count();
        let rate = v.progress.rate;
        let finished = matches!(v.progress.state, State::Done { beats } if beats >= r.beats);
        let left = if finished { 0.0 } else if rate > 0.0 { (target - v.progress.simulated).max(0.0) / rate / 3600.0 } else { f64::NAN };
        let asked = match r.until_periodic_pct {
            Some(p) => format!("{} (until two agree within {p} %)", r.beats),
            None => format!("{}", r.beats),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {done} / {asked} | {} of {} | {:.2} | {} | {} |",
            r.name,
            r.dx,
            match (&v.progress.state, &r.start_from) {
                (State::Fresh, Some(src)) => format!("not started; starts from where `{src}` ends"),
                (st, _) => state_word(st),
            },
            fmt(v.progress.simulated),
            fmt(target),
            v.progress.wall / 3600.0,
            if rate.is_finite() { format!("{:.1}", rate * 1e3 * 3600.0) } else { "n/a".into() },
            if left.is_finite() { format!("{left:.1}") } else { "n/a".into() },
        );
    }
    s
}

/// The rungs present among `runs` (coarse to fine, by Δx) and, per rung, its runs.
fn by_rung<'v, 'a>(runs: &'v [RunView<'a>]) -> Vec<(f64, String, Vec<&'v RunView<'a>>)> {
    let mut rungs: Vec<(f64, String)> = Vec::new();
    for v in runs {
        if !rungs.iter().any(|(d, _)| *d == v.plan.dx) {
            rungs.push((v.plan.dx, v.plan.rung.clone()));
        }
    }
    rungs.sort_by(|a, b| b.0.total_cmp(&a.0));
    rungs.into_iter().map(|(dx, name)| (dx, name, runs.iter().filter(|v| v.plan.dx == dx).collect())).collect()
}

/// The convergence valve's runs (no label), coarse to fine, each with at least one complete
/// beat, and the beat they all have complete.
fn convergence_runs<'v, 'a>(study: &Study, views: &'v [RunView<'a>]) -> (Vec<&'v RunView<'a>>, Option<usize>) {
    let mut runs: Vec<&RunView> = views.iter().filter(|v| v.plan.scene == study.convergence && v.plan.label.is_empty() && v.reported().is_some()).collect();
    runs.sort_by(|a, b| b.plan.dx.total_cmp(&a.plan.dx));
    let common = runs.iter().map(|v| v.reported().map_or(0, |b| b.index)).min();
    let common = common.filter(|&c| runs.iter().all(|v| v.beat(c).is_some()));
    (runs, common)
}

/// Per quantity: (h, f) over the convergence runs at the common beat and its [`Convergence`].
fn convergence(study: &Study, views: &[RunView<'_>]) -> Option<(Vec<f64>, usize, Vec<(&'static str, Vec<f64>, Convergence)>)> {
    let (runs, common) = convergence_runs(study, views);
    let c = common?;
    let h: Vec<f64> = runs.iter().map(|v| v.plan.dx).collect();
    let rows = SHOWN
        .iter()
        .map(|(key, ..)| {
            let f: Vec<f64> = runs.iter().map(|v| v.beat(c).map_or(f64::NAN, |b| value(b, key))).collect();
            let conv = Convergence::of(&h, &f);
            (*key, f, conv)
        })
        .collect();
    Some((h, c, rows))
}

/// Write `study.md`, `study.csv` and the figures into the runs directory; returns their paths.
pub fn write(study: &Study) -> Result<Vec<PathBuf>> {
    let views = views(study)?;
    let dir = &study.runs_dir;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut files = Vec::new();

    // study.csv: one row per run and beat.
    let mut csv = String::from("run,scene,label,rung,dx_cm,beat,complete");
    for k in beats::QUANTITIES {
        let _ = write!(csv, ",{k}");
    }
    csv.push_str(",stroke_volume_change_pct\n");
    for v in &views {
        for (i, b) in v.beats.iter().enumerate() {
            let change = if i > 0 && v.beats[i - 1].complete && b.complete { beats::beat_to_beat_change_pct(&v.beats[i - 1], b)[0].1 } else { f64::NAN };
            let _ = write!(csv, "{},{},{},{},{},{},{}", v.plan.name, v.plan.scene, v.plan.label, v.plan.rung, v.plan.dx, b.index + 1, b.complete);
            for (_, x) in b.quantities() {
                let _ = write!(csv, ",{x}");
            }
            let _ = writeln!(csv, ",{change}");
        }
    }
    let p = dir.join("study.csv");
    std::fs::write(&p, csv).map_err(|e| Error::io(&p, e))?;
    files.push(p);

    let figures = figures(study, &views)?;
    let md = markdown(study, &views, &figures);
    let p = dir.join("study.md");
    std::fs::write(&p, md).map_err(|e| Error::io(&p, e))?;
    files.push(p);
    files.extend(figures);
    Ok(files)
}

fn markdown(study: &Study, views: &[RunView<'_>], figures: &[PathBuf]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Study `{}`\n", study.name);
    if !study.description.is_empty() {
        let _ = writeln!(s, "{}\n", study.description);
    }
    let _ = writeln!(s, "Written by `cusp study {}` at Unix time {:.0}; {}.\n", study.file.display(), state::now_unix(), crate::ladder::machine_note());
    let _ = writeln!(s, "## Runs\n\n{}", status_table(views));

    let _ = writeln!(s, "## Per beat\n\nBeat 1 is the start-up beat (the circulation and the fluid start at rest). ΔSV: the stroke volume's change from the previous beat.\n");
    for v in views.iter().filter(|v| !v.beats.is_empty()) {
        let _ = writeln!(s, "### {}\n", v.plan.name);
        let _ = writeln!(s, "| beat | SV (ml) | CO (L/min) | RV (ml) | peak Q (ml/s) | peak ΔP (mmHg) | sustained ΔP (mmHg) | ΔP > 10 (s) | P_Ao sys/dia/mean (mmHg) | ΔSV (%) |");
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
        for (i, b) in v.beats.iter().enumerate() {
            let change = if i > 0 && v.beats[i - 1].complete && b.complete { beats::beat_to_beat_change_pct(&v.beats[i - 1], b)[0].1 } else { f64::NAN };
            let _ = writeln!(
                s,
                "| {}{} | {} | {} | {} | {} | {} | {} | {} | {}/{}/{} | {} |",
                b.index + 1,
                if b.complete { "" } else { " (partial)" },
                fmt(b.stroke_volume_ml),
                fmt(b.cardiac_output_l_min),
                fmt(b.regurgitant_volume_ml),
                fmt(b.peak_flow_ml_s),
                fmt(b.peak_gradient_mmhg),
                fmt(b.sustained_gradient_mmhg),
                fmt(b.gradient_above_10_s),
                fmt(b.aortic_systolic_mmhg),
                fmt(b.aortic_diastolic_mmhg),
                fmt(b.aortic_mean_mmhg),
                fmt(change)
            );
        }
        s.push('\n');
    }

    let conv = convergence(study, views);
    let _ = writeln!(s, "## Convergence of `{}`\n", study.convergence);
    match &conv {
        None => {
            let _ = writeln!(s, "No beat is complete at any rung of `{}` yet.\n", study.convergence);
        }
        Some((h, c, rows)) => {
            let _ = writeln!(s, "All at beat {} (the last beat complete at every rung). Δ: the change to the next finer rung. Order and Richardson estimate from the finest three rungs where they converge monotonically.\n", c + 1);
            let _ = write!(s, "| quantity |");
            for x in h {
                let _ = write!(s, " Δx {x} |");
            }
            for w in h.windows(2) {
                let _ = write!(s, " Δ {}→{} |", w[0], w[1]);
            }
            let _ = writeln!(s, " order | Richardson |");
            let _ = writeln!(s, "|{}", "---|".repeat(1 + h.len() + h.len().saturating_sub(1) + 2));
            for (key, f, cv) in rows {
                let (label, unit) = SHOWN.iter().find(|(k, ..)| k == key).map_or(("", ""), |(_, l, u)| (*l, *u));
                let _ = write!(s, "| {label} ({unit}) |");
                for x in f {
                    let _ = write!(s, " {} |", fmt(*x));
                }
                for d in &cv.changes {
                    let _ = write!(s, " {} |", fmt(*d));
                }
                let _ = writeln!(s, " {} | {} |", cv.order.map_or("n/a".into(), |p| format!("{p:.2}")), cv.extrapolated.map_or("n/a".into(), fmt));
            }
            s.push('\n');
        }
    }

    let _ = writeln!(s, "## Valves side by side\n\nEach run at its reported beat (the last complete beat). Differences are from `{}` at the same rung and circulation; `≈` marks a difference smaller than the resolution error of `{}` at that rung (its distance from the Richardson estimate, else its change to the next finer rung); `?` where that error is not measured yet.\n", study.reference, study.convergence);
    for (dx, rung, runs) in by_rung(views) {
        let runs: Vec<&RunView> = runs.into_iter().filter(|v| v.reported().is_some()).collect();
        if runs.is_empty() {
            continue;
        }
        let k = conv.as_ref().and_then(|(h, ..)| h.iter().position(|x| *x == dx));
        let _ = writeln!(s, "### Δx = {dx} cm ({rung})\n");
        let _ = write!(s, "| quantity |");
        for v in &runs {
            let _ = write!(s, " {} (beat {}) |", v.plan.name, v.reported().map_or(0, |b| b.index + 1));
        }
        let _ = writeln!(s, " resolution error |");
        let _ = writeln!(s, "|{}", "---|".repeat(runs.len() + 2));
        for (key, label, unit) in SHOWN {
            let err = match (&conv, k) {
                (Some((_, _, rows)), Some(k)) => rows.iter().find(|r| r.0 == key).and_then(|(_, f, c)| c.error_at(f, k)),
                _ => None,
            };
            let _ = write!(s, "| {label} ({unit}) |");
            for v in &runs {
                let x = v.reported().map_or(f64::NAN, |b| value(b, key));
                let reference = runs.iter().find(|o| o.plan.scene == study.reference && o.plan.label == v.plan.label).and_then(|o| o.reported()).map(|b| value(b, key));
                match reference {
                    Some(rf) if v.plan.scene != study.reference => {
                        let d = x - rf;
                        let mark = match err {
                            Some(e) if d.abs() < e => " ≈",
                            Some(_) => "",
                            None => " ?",
                        };
                        let _ = write!(s, " {} ({}{}{mark}) |", fmt(x), if d >= 0.0 { "+" } else { "" }, fmt(d));
                    }
                    _ => {
                        let _ = write!(s, " {} |", fmt(x));
                    }
                }
            }
            let _ = writeln!(s, " {} |", err.map_or("n/a".into(), fmt));
        }
        s.push('\n');
    }
    let _ = writeln!(s, "## Jet side and swirl\n\nOver the final 0.4 s of each run's reported beat (its systole): the side of the forward jet at S2–S4 as an angle from the greater curvature (0°: the greater curvature, ±180°: the lesser, positive towards n × g), the flow-weighted mean over the window; and the mean swirl Ω (1/s; positive: right-handed about the downstream normal, anticlockwise seen from downstream). Definitions: docs/method.md, \"Jet side and swirl\".\n");
    let _ = writeln!(s, "| run (beat) | S2 angle (°) | S3 angle (°) | S4 angle (°) | S2 Ω (1/s) | S3 Ω (1/s) | S4 Ω (1/s) |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for v in views {
        let Some(b) = v.reported() else { continue };
        let Some(j) = jets(&study.dir(v.plan), b, v.plan.period) else { continue };
        let cell = |k: &str, f: &dyn Fn(&(String, f64, f64)) -> f64| j.iter().find(|x| x.0 == k).map_or("n/a".into(), |x| format!("{:.1}", f(x)));
        let _ = writeln!(
            s,
            "| {} ({}) | {} | {} | {} | {} | {} | {} |",
            v.plan.name,
            b.index + 1,
            cell("S2", &|x| x.1),
            cell("S3", &|x| x.1),
            cell("S4", &|x| x.1),
            cell("S2", &|x| x.2),
            cell("S3", &|x| x.2),
            cell("S4", &|x| x.2)
        );
    }
    s.push('\n');
    if !figures.is_empty() {
        let _ = writeln!(s, "## Figures\n");
        for f in figures {
            let name = f.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            let _ = writeln!(s, "![{name}]({name})\n");
        }
    }
    s
}

/// (t, column) of a run's table over [lo, hi] (empty when missing).
fn window(v: &RunView<'_>, names: &[&str], lo: f64, hi: f64) -> Vec<(f64, f64)> {
    let Some(t) = v.rows.as_ref() else { return Vec::new() };
    let (Some(tt), Some(x)) = (t.column("t_s"), names.iter().find_map(|n| t.column(n))) else { return Vec::new() };
    tt.iter().zip(x).filter(|(t, _)| **t >= lo && **t <= hi).map(|(t, x)| (*t, *x)).collect()
}

fn figures(study: &Study, views: &[RunView<'_>]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let waves: [(&str, &[&str], &str); 3] = [("Inlet flow", &["q_lv_ml_s"], "ml/s"), ("Transvalvular gradient", &["gradient_mmHg"], "mmHg"), ("Aortic pressure", &["P_Ao_mmHg", "p_aorta_mmHg"], "mmHg")];
    // Waveforms per rung: beats 2–3 (from beat 2 to the end of what exists), valves overlaid.
    for (_, rung, runs) in by_rung(views) {
        let charts: Vec<Chart> = waves
            .iter()
            .map(|(title, cols, unit)| Chart {
                title: format!("{title}, beats 2-3, {rung}"),
                x_label: "t (s)".into(),
                y_label: unit.to_string(),
                series: runs
                    .iter()
                    .filter_map(|v| {
                        let p = v.plan.period;
                        let w = window(v, cols, p, 3.0 * p);
                        (!w.is_empty()).then(|| Series::new(v.plan.name.clone(), w.iter().map(|x| x.0).collect(), w.iter().map(|x| x.1).collect()))
                    })
                    .collect(),
            })
            .filter(|c| !c.series.is_empty())
            .collect();
        if !charts.is_empty() {
            let p = study.runs_dir.join(format!("waveforms-{rung}.png"));
            chart_grid(&p, &charts, 3)?;
            out.push(p);
        }
    }
    // Convergence: the convergence valve's waveforms over the common beat, one series per rung.
    let (runs, common) = convergence_runs(study, views);
    if let (Some(c), true) = (common, runs.len() >= 2) {
        let charts: Vec<Chart> = waves
            .iter()
            .map(|(title, cols, unit)| Chart {
                title: format!("{title}, beat {}", c + 1),
                x_label: "t (s)".into(),
                y_label: unit.to_string(),
                series: runs
                    .iter()
                    .map(|v| {
                        let p = v.plan.period;
                        let w = window(v, cols, c as f64 * p, (c + 1) as f64 * p);
                        Series::new(format!("h = {} cm", v.plan.dx), w.iter().map(|x| x.0).collect(), w.iter().map(|x| x.1).collect())
                    })
                    .collect(),
            })
            .collect();
        let p = study.runs_dir.join(format!("convergence-{}.png", study.convergence));
        chart_grid(&p, &charts, 3)?;
        out.push(p);
    }
    // Integral metrics over the final 0.4 s of each finished run (its systole), valves side by side.
    for (_, rung, runs) in by_rung(views) {
        let mut charts = Vec::new();
        for slice in 1..=5usize {
            for (m, name) in ["I1", "I2", "IR"].iter().enumerate() {
                let series: Vec<Series> = runs
                    .iter()
                    .filter_map(|v| {
                        let path = study.dir(v.plan).join("slice_metrics.csv");
                        let t = Table::read(&path).ok()?;
                        let (k, tt, x) = (t.column("slice")?, t.column("t_s")?, t.column(["I1", "I2", "IR"][m])?);
                        let end = v.progress.simulated;
                        let pts: Vec<(f64, f64)> = k.iter().zip(tt).zip(x).filter(|((s, t), _)| **s as usize == slice && **t >= end - 0.4).map(|((_, t), x)| (*t, *x)).collect();
                        (!pts.is_empty()).then(|| Series::new(v.plan.name.clone(), pts.iter().map(|p| p.0).collect(), pts.iter().map(|p| p.1).collect()))
                    })
                    .collect();
                if !series.is_empty() {
                    charts.push(Chart { title: format!("{name} at S{slice} ({rung})"), x_label: "t (s)".into(), y_label: name.to_string(), series });
                }
            }
        }
        if !charts.is_empty() {
            let p = study.runs_dir.join(format!("slice-metrics-{rung}.png"));
            chart_grid(&p, &charts, 3)?;
            out.push(p);
        }
    }
    // The jet's side and the swirl against time at S2–S4 over the final 0.4 s of each run's
    // last complete beat (its systole), valves side by side.
    for (_, rung, runs) in by_rung(views) {
        let traces: Vec<(&str, Table, f64)> = runs
            .iter()
            .filter_map(|v| {
                let last = v.beats.iter().rev().find(|b| b.complete)?;
                let t = Table::read(&study.dir(v.plan).join("slice_integrals.csv")).ok()?;
                Some((v.plan.name.as_str(), t, (last.index + 1) as f64 * v.plan.period))
            })
            .collect();
        let mut charts = Vec::new();
        for (what, y_label, pick) in [("jet side", "angle from the greater curvature (deg)", 1usize), ("swirl", "Ω (1/s)", 2)] {
            for k in 2..=4 {
                let series: Vec<Series> = traces
                    .iter()
                    .filter_map(|(name, t, end)| {
                        let tr = jet_trace(t, k, end - 0.4, *end).filter(|tr| !tr.is_empty())?;
                        Some(Series::new(name.to_string(), tr.iter().map(|p| p.0).collect(), tr.iter().map(|p| if pick == 1 { p.1 } else { p.2 }).collect()))
                    })
                    .collect();
                if !series.is_empty() {
                    charts.push(Chart { title: format!("{what} at S{k} ({rung})"), x_label: "t (s)".into(), y_label: y_label.into(), series });
                }
            }
        }
        if !charts.is_empty() {
            let p = study.runs_dir.join(format!("jet-side-{rung}.png"));
            chart_grid(&p, &charts, 3)?;
            out.push(p);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An off-centre jet whose side turns at a known rate, in both senses, through the table
    /// the runs write: the trace gives the angle of every row back exactly (to the round-off of
    /// atan2), keeps the window, and drops rows whose forward flow is below a tenth of the peak.
    #[test]
    fn the_jet_trace_gives_the_side_of_an_analytic_jet_and_its_swirl() {
        for sense in [1.0f64, -1.0] {
            let mut csv = String::from("t_s,S3:forward_flow_ml_s,S3:forward_moment_greater,S3:forward_moment_side,S3:swirl_1_s\n");
            let rows: Vec<(f64, f64, f64)> = (0..=40).map(|i| {
                let t = 0.4 + 0.01 * i as f64;
                // The jet's side turns from −60° to +60° (or back), its flow a half sine.
                let angle = sense * (-60.0 + 3.0 * i as f64);
                let q = 300.0 * (std::f64::consts::PI * i as f64 / 40.0).sin();
                (t, angle, q)
            }).collect();
            for (t, a, q) in &rows {
                let r = 0.4 * q; // moment = flow × offset (cm)
                csv += &format!("{t},{q},{},{},{}\n", r * a.to_radians().cos(), r * a.to_radians().sin(), sense * 12.5);
            }
            let table = Table::parse(&csv).unwrap();
            let tr = jet_trace(&table, 3, 0.45, 0.75).unwrap();
            let want: Vec<&(f64, f64, f64)> = rows.iter().filter(|(t, _, q)| *t > 0.45 && *t <= 0.75 && *q >= 30.0).collect();
            assert_eq!(tr.len(), want.len());
            for ((t, a, w), (tw, aw, _)) in tr.iter().zip(want) {
                assert_eq!(t, tw);
                assert!((a - aw).abs() < 1e-9, "{a} against {aw} at t = {t}");
                assert_eq!(*w, sense * 12.5);
            }
            // Rows of a vanishing jet are left out; a slice without jet columns gives nothing.
            // sin(πi/40) ≥ 0.1 for i = 2…38.
            let all = jet_trace(&table, 3, 0.3, 0.9).unwrap();
            assert_eq!((all.len(), all[0].0, all[36].0), (37, rows[2].0, rows[38].0));
            assert!(jet_trace(&table, 2, 0.0, 1.0).is_none());
        }
    }
}

//! The run summary: what a 3D run reports at its end (module doc of `scene::fsi`), as text
//! and as `summary.json`, with its tables and figures.

use super::{out_err, Assembly, DtChosen, RunOptions};
use crate::error::{Error, Result};
use crate::fluid::Real;
use crate::output::{chart_grid, heatmap, Chart, CsvWriter, Series};
use crate::scene::checkpoint::Books;
use crate::scene::dt_policy::{self, DtPolicy, Estimator, PolicySettings};
use lpn::units::MMHG;
use std::path::{Path, PathBuf};

/// The run summary (module doc); also written as `summary.json` (NaN as null) for tools such as
/// `cusp bench ladder`.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FsiSummary {
    pub name: String,
    /// Storage type of the grid fields ("f64" or "f32").
    pub precision: String,
    pub steps: u64,
    pub dt: f64,
    pub dt_ib_estimate: f64,
    pub dt_cfl: f64,
    /// The explicit-viscosity limit ρh²/(12μ) (s).
    pub dt_viscous: f64,
    /// Which limit set Δt ("IB stiffness", "CFL", "viscous", or "fixed by the scene").
    pub dt_limit: String,
    /// The feedback penalties' strength: "η = ρ/(4Δt)" (the paper) or "η/ρ = … 1/s fixed",
    /// with the per-step factor κ = η Δt/ρ at the run's Δt.
    pub penalty: String,
    /// "explicit" or "implicit" 3D–0D coupling, the 3D steps taken (every implicit try
    /// counts) and the most tries in one step.
    pub coupling: String,
    pub coupling_tries: u64,
    pub coupling_max_tries: usize,
    pub simulated: f64,
    /// The time-step policy (`scene::dt_policy`): `dt` above is the starting Δt; its floor,
    /// the smallest and largest Δt of an accepted step (the end-of-run shortening aside), the
    /// Δt the next step would take, the estimator and the latest Δt_IB estimate (s).
    pub dt_floor: f64,
    pub dt_min: f64,
    pub dt_max: f64,
    pub dt_next: f64,
    pub dt_estimator: String,
    pub dt_ib_latest: f64,
    /// Re-estimates of Δt_IB during the run and their wall seconds; in-memory snapshots taken
    /// for rollbacks and their wall seconds.
    pub dt_reestimates: u64,
    pub dt_reestimate_seconds: f64,
    pub dt_snapshots: u64,
    pub dt_snapshot_seconds: f64,
    /// Every rollback: when, where to, the Δt that failed and the one that replaced it, why.
    pub rollbacks: Vec<dt_policy::Rollback>,
    /// Wall seconds of the whole run, every segment of a resumed run included.
    pub wall_seconds: f64,
    /// How many times the run was resumed from a checkpoint (0: in one go).
    pub resumed: u64,
    pub beat_used: String,
    pub cardiac_output_l_min: f64,
    pub stroke_volume_ml: f64,
    pub regurgitant_volume_ml: f64,
    pub peak_flow_ml_s: f64,
    pub peak_gradient_mmhg: f64,
    pub mean_systolic_gradient_mmhg: f64,
    /// The mean gradient while the inlet flow exceeds half its peak (metrics::beats).
    pub sustained_gradient_mmhg: f64,
    /// How long the gradient stays above 10 mmHg in the beat (s).
    pub gradient_above_10_s: f64,
    pub aortic_systolic_mmhg: f64,
    pub aortic_diastolic_mmhg: f64,
    pub aortic_mean_mmhg: f64,
    /// Mean inlet flow while the LV pressure is below the aortic (valve should be closed), ml/s.
    pub closed_leak_ml_s: f64,
    pub max_velocity: f64,
    /// Per structure with target points: the largest |X − X_target| over the run (cm), and the
    /// point that reached it (index within the structure). How far the wall and the tethers give.
    pub max_target_excursion: Vec<(String, f64, usize)>,
    /// Per structure with fibres, at the run's end: the smallest L/R of its links (L its
    /// length, R its rest length), that link (index within the structure), and how many links
    /// are below `COLLAPSED` of their rest length. Rows of a leaflet lying on each other show
    /// here (docs/study.md, the valve at 0.2 cm).
    pub shortest_fibre: Vec<(String, f64, usize, usize)>,
    /// Per slice: name, U_T, and the peaks of I1, I2, IR.
    pub slices: Vec<(String, f64, f64, f64, f64)>,
    /// Wall seconds of each IB phase summed over the run, and of everything else per step
    /// (circulation exchange, metrics, output): where the time went.
    pub times: crate::ib::IbTimes,
    /// The pressure solve over the run (every implicit-coupling try counts): its seconds (part
    /// of `times.fluid`), its CG iterations in all and the most in one solve.
    pub pressure_seconds: f64,
    pub pressure_iterations: u64,
    pub pressure_max_iterations: usize,
    /// The largest max|∇·u|·Δt after a projection over the run: the relative volume a cell may
    /// gain or lose per step through the pressure solve's residual.
    pub max_divergence_dt: f64,
    pub other_seconds: f64,
    /// Seconds spent before the first step (the automatic Δt estimate).
    pub setup_seconds: f64,
    /// Eulerian cells and Lagrangian markers (for cell-steps per second).
    pub cells: usize,
    pub markers: usize,
    pub files: Vec<PathBuf>,
    /// The process's command line (`cusp bench ladder --reuse` matches a finished run by it).
    pub command: Vec<String>,
    /// Peak resident memory of the process so far (MiB; NaN where unknown).
    pub peak_mib: f64,
}

/// Peak resident set size of this process (MiB), from getrusage; NaN off Unix.
pub fn peak_rss_mib() -> f64 {
    #[cfg(unix)]
    {
        // SAFETY: an all-zero rusage is a valid value of this plain C struct, and getrusage only
        // writes through the pointer to our local.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } == 0 {
            // ru_maxrss is in KiB on Linux.
            return ru.ru_maxrss as f64 / 1024.0;
        }
    }
    f64::NAN
}

impl std::fmt::Display for FsiSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "scene {} ({}): {} steps starting at Δt = {:.4e} s (IB estimate {:.3e} s, CFL limit {}, viscous limit {:.3e} s; set by: {}), {:.4} s simulated in {:.1} s wall",
            self.name,
            self.precision,
            self.steps,
            self.dt,
            self.dt_ib_estimate,
            // A fixed Δt has no reference speed, so no a-priori CFL limit (the CFL number
            // itself is still checked every step).
            if self.dt_cfl.is_finite() { format!("{:.3e} s", self.dt_cfl) } else { "not set (fixed Δt)".into() },
            self.dt_viscous,
            self.dt_limit,
            self.simulated,
            self.wall_seconds
        )?;
        {
            let at: Vec<String> = self.rollbacks.iter().map(|r| format!("{:.6} s ({:.3e} → {:.3e} s)", r.t, r.from_dt, r.to_dt)).collect();
            writeln!(
                f,
                "  time step: started at {:.4e} s (set by {}; IB estimate by {}), used {:.4e} … {:.4e} s, floor {:.4e} s; {} re-estimate(s) of Δt_IB (latest {:.3e} s, {:.3} s wall), {} rollback(s){}",
                self.dt,
                self.dt_limit,
                self.dt_estimator,
                self.dt_min,
                self.dt_max,
                self.dt_floor,
                self.dt_reestimates,
                self.dt_ib_latest,
                self.dt_reestimate_seconds,
                self.rollbacks.len(),
                if at.is_empty() { String::new() } else { format!(" at t = {}", at.join(", ")) }
            )?;
        }
        if self.resumed > 0 {
            writeln!(f, "  resumed from a checkpoint {} time(s); wall and phase times count every segment", self.resumed)?;
        }
        writeln!(f, "  feedback penalties: {}", self.penalty)?;
        if self.coupling == "implicit" {
            writeln!(f, "  implicit coupling: {} tries for {} steps ({:.2} per step, at most {})", self.coupling_tries, self.steps, self.coupling_tries as f64 / self.steps.max(1) as f64, self.coupling_max_tries)?;
        }
        writeln!(f, "  summary over {}", self.beat_used)?;
        writeln!(f, "  cardiac output {:.3} L/min, stroke volume {:.2} ml, regurgitant volume {:.2} ml, peak flow {:.1} ml/s", self.cardiac_output_l_min, self.stroke_volume_ml, self.regurgitant_volume_ml, self.peak_flow_ml_s)?;
        writeln!(f, "  transvalvular gradient: peak {:.2} mmHg, mean over systole {:.2} mmHg, sustained (flow above half its peak) {:.2} mmHg, above 10 mmHg for {:.3} s", self.peak_gradient_mmhg, self.mean_systolic_gradient_mmhg, self.sustained_gradient_mmhg, self.gradient_above_10_s)?;
        writeln!(f, "  aortic pressure {:.1}/{:.1} mmHg, mean {:.1} mmHg", self.aortic_systolic_mmhg, self.aortic_diastolic_mmhg, self.aortic_mean_mmhg)?;
        writeln!(f, "  valve sealing: mean inlet flow while P_LV < P_Ao {:.2} ml/s; max |u| {:.1} cm/s", self.closed_leak_ml_s, self.max_velocity)?;
        if !self.max_target_excursion.is_empty() {
            let parts: Vec<String> = self.max_target_excursion.iter().map(|(n, e, p)| format!("{n} {e:.2e} cm (point {p})")).collect();
            writeln!(f, "  largest target-point excursion |X − X_target|: {}", parts.join(", "))?;
        }
        if !self.shortest_fibre.is_empty() {
            let parts: Vec<String> = self.shortest_fibre.iter().map(|(n, m, k, c)| format!("{n} {m:.3} (link {k}), {c} below {}", super::run::COLLAPSED)).collect();
            writeln!(f, "  fibres at the end, shortest L/R (rest length R): {}", parts.join("; "))?;
        }
        for (n, ut, i1, i2, ir) in &self.slices {
            writeln!(f, "  {n}: U_T {ut:.2} cm/s, max I1 {i1:.3}, max I2 {i2:.3}, max IR {ir:.3}")?;
        }
        let t = &self.times;
        let stepping = t.total() + self.other_seconds;
        if self.steps > 0 && stepping > 0.0 {
            let pc = |x: f64| 100.0 * x / stepping;
            writeln!(
                f,
                "  time: setup {:.1} s; {:.1} s stepping = {:.3e} cell-steps/s ({} cells, {} markers): fluid {:.0} %, interpolate {:.0} %, spread {:.0} %, forces {:.0} %, stencils {:.0} %, updates {:.0} %, coupling+metrics+output {:.0} %",
                self.setup_seconds,
                stepping,
                self.cells as f64 * self.steps as f64 / stepping,
                self.cells,
                self.markers,
                pc(t.fluid),
                pc(t.interpolate),
                pc(t.spread),
                pc(t.forces),
                pc(t.stencils),
                pc(t.update),
                pc(self.other_seconds)
            )?;
            writeln!(f, "  memory: peak resident {:.0} MiB", self.peak_mib)?;
            let solves = self.coupling_tries.max(self.steps);
            writeln!(
                f,
                "  pressure solve: {:.0} % of the stepping, {:.1} CG iterations per solve on average (at most {}); max |∇·u|Δt {:.1e}",
                pc(self.pressure_seconds),
                self.pressure_iterations as f64 / solves.max(1) as f64,
                self.pressure_max_iterations,
                self.max_divergence_dt
            )?;
        }
        Ok(())
    }
}

/// What a finished run leaves for its summary: the time step chosen at its start and the
/// policy's record since, the books, the files written, how far it got and how long it took.
pub(super) struct RunEnd {
    pub chosen: DtChosen,
    pub settings: PolicySettings,
    pub policy: DtPolicy,
    pub books: Books,
    pub excursions: super::run::Excursions,
    pub files: Vec<PathBuf>,
    pub steps: u64,
    pub t_last_ns: i64,
    pub wall_seconds: f64,
    pub loop_seconds: f64,
    pub setup_seconds: f64,
}

/// The summary of a finished run (module doc of `scene::fsi`) over its last complete beat (or
/// the whole run); with `out`, written as summary.txt and summary.json beside the slice
/// metrics table and the figures.
pub(super) fn summarize<T: Real>(a: &Assembly<T>, opts: &RunOptions, out: Option<&Path>, end: RunEnd) -> Result<FsiSummary> {
    let RunEnd { chosen, settings, policy, books, excursions, files, steps: steps_total, t_last_ns: t_last, wall_seconds, loop_seconds, setup_seconds } = end;
    let (dt, dt_est, dt_cfl) = (chosen.dt, chosen.ib, chosen.cfl);
    let Books { beats: beats_in, hist, series, max_u, peak_flow: peak_flow_seen, peak_image, tries, max_tries, times, pressure, resumed, excursions: worst, .. } = books;

    // Summary over the last complete beat (or the whole run).
    let beats = beats_in.beats();
    let last_complete = beats.iter().rev().find(|b| b.complete).copied();
    let (b_lo, b_hi, beat_used) = match last_complete {
        Some(b) => (b.index as f64 * opts.period, (b.index + 1) as f64 * opts.period, format!("beat {} (complete)", b.index + 1)),
        None => (0.0, f64::INFINITY, format!("the whole run ({:.4} s; no complete beat)", t_last as f64 * 1e-9)),
    };
    let rows: Vec<&[f64; 8]> = hist.iter().filter(|r| r[0] > b_lo && r[0] <= b_hi + 1e-12).collect();
    // Volumes, peaks and aortic pressures as the study measures them (metrics::beats: exact for
    // the rows, linear between them): the beat chosen above, or the whole run as one "beat".
    let hemo = {
        let col = |f: &dyn Fn(&[f64; 8]) -> f64| hist.iter().map(|r| f(r)).collect::<Vec<f64>>();
        let (t, q, g, pa) = (col(&|r| r[0]), col(&|r| r[3]), col(&|r| (r[5] - r[6]) / MMHG), col(&|r| r[6] / MMHG));
        let w = crate::metrics::beats::Waveforms { t: &t, flow: &q, gradient: &g, aortic: &pa };
        let one = |b: Vec<crate::metrics::beats::BeatHemodynamics>, i: usize| b.into_iter().find(|m| m.index == i);
        match last_complete {
            Some(b) => crate::metrics::beats::per_beat(w, opts.period).ok().and_then(|v| one(v, b.index as usize)),
            None => crate::metrics::beats::per_beat(w, (t_last as f64 * 1e-9).max(1e-9) * (1.0 + 1e-12)).ok().and_then(|v| one(v, 0)),
        }
    };
    let hv = |f: fn(&crate::metrics::beats::BeatHemodynamics) -> f64| hemo.as_ref().map_or(f64::NAN, f);
    let peak = hv(|m| m.peak_flow_ml_s);
    let grads: Vec<f64> = rows.iter().map(|r| (r[5] - r[6]) / MMHG).collect();
    // The mean over systole as documented: the rows with inlet flow above 10 % of its peak.
    let sys: Vec<f64> = rows.iter().zip(&grads).filter(|(r, _)| r[3] > 0.1 * peak && peak > 0.0).map(|(_, g)| *g).collect();
    let mean_sys = if sys.is_empty() { f64::NAN } else { sys.iter().sum::<f64>() / sys.len() as f64 };
    let closed: Vec<f64> = rows.iter().filter(|r| r[1] < r[2]).map(|r| r[3]).collect();
    let mut slices_out = Vec::new();
    let mut metrics_all = Vec::new();
    for s in &series {
        match s.metrics() {
            Ok(m) => {
                let mx = |k: usize| m.rows.iter().map(|r| [r.1, r.2, r.3][k]).fold(f64::NEG_INFINITY, f64::max);
                slices_out.push((s.name.clone(), m.u_t, mx(0), mx(1), mx(2)));
                metrics_all.push(m);
            }
            Err(e) => {
                eprintln!("note: {e}");
            }
        }
    }
    let summary = FsiSummary {
        name: a.name.clone(),
        precision: T::NAME.to_string(),
        steps: steps_total,
        dt,
        dt_ib_estimate: dt_est,
        dt_cfl,
        dt_viscous: chosen.viscous,
        dt_limit: chosen.limit.clone(),
        penalty: {
            let pen = a.ib.fluid().penalties();
            match pen.rate {
                Some(r) => format!("η/ρ = {r:.5e} 1/s fixed (κ = {:.4} per step)", pen.kappa(dt)),
                None => format!("η = {}ρ/Δt (the paper; κ = {} per step)", pen.eta_factor, pen.eta_factor),
            }
        },
        coupling: opts.coupling.name().into(),
        coupling_tries: tries,
        coupling_max_tries: max_tries,
        simulated: t_last as f64 * 1e-9,
        dt_floor: settings.floor_ns as f64 * 1e-9,
        dt_min: if policy.max_ns > 0 { policy.min_ns as f64 * 1e-9 } else { f64::NAN },
        dt_max: if policy.max_ns > 0 { policy.max_ns as f64 * 1e-9 } else { f64::NAN },
        dt_next: policy.dt_ns as f64 * 1e-9,
        dt_estimator: match settings.estimator {
            Estimator::Bound => "Gershgorin bound".into(),
            Estimator::Power => "power iteration".into(),
            Estimator::Fixed => "none (fixed Δt)".into(),
        },
        dt_ib_latest: policy.ib,
        dt_reestimates: policy.reestimates,
        dt_reestimate_seconds: policy.reestimate_seconds,
        dt_snapshots: policy.snapshots,
        dt_snapshot_seconds: policy.snapshot_seconds,
        rollbacks: policy.rollbacks.clone(),
        wall_seconds,
        resumed,
        beat_used,
        cardiac_output_l_min: hv(|m| m.cardiac_output_l_min),
        stroke_volume_ml: hv(|m| m.stroke_volume_ml),
        regurgitant_volume_ml: hv(|m| m.regurgitant_volume_ml),
        peak_flow_ml_s: peak,
        peak_gradient_mmhg: hv(|m| m.peak_gradient_mmhg),
        mean_systolic_gradient_mmhg: mean_sys,
        sustained_gradient_mmhg: hv(|m| m.sustained_gradient_mmhg),
        gradient_above_10_s: hv(|m| m.gradient_above_10_s),
        aortic_systolic_mmhg: hv(|m| m.aortic_systolic_mmhg),
        aortic_diastolic_mmhg: hv(|m| m.aortic_diastolic_mmhg),
        aortic_mean_mmhg: hv(|m| m.aortic_mean_mmhg),
        closed_leak_ml_s: if closed.is_empty() { f64::NAN } else { closed.iter().sum::<f64>() / closed.len() as f64 },
        max_velocity: max_u,
        max_target_excursion: excursions.summary(a.ib.model(), &worst),
        shortest_fibre: excursions.shortest(a.ib.model(), a.ib.positions()).into_iter().map(|(s, m, k, c)| (a.ib.model().names()[s].clone(), m, k, c)).collect(),
        slices: slices_out,
        times,
        pressure_seconds: pressure.seconds,
        pressure_iterations: pressure.iterations,
        pressure_max_iterations: pressure.max_iterations,
        max_divergence_dt: pressure.max_divergence,
        other_seconds: (loop_seconds - times.total()).max(0.0),
        setup_seconds,
        command: std::env::args().collect(),
        peak_mib: peak_rss_mib(),
        cells: a.ib.fluid().grid().cells(),
        markers: a.ib.positions().len(),
        files,
    };
    let mut summary = summary;
    if let Some(o) = out {
        if !metrics_all.is_empty() {
            let path = o.join("slice_metrics.csv");
            let mut c = CsvWriter::create(&path, &["slice", "t_s", "I1", "I2", "IR", "Q_over_A_cm_s"])?;
            for (k, m) in metrics_all.iter().enumerate() {
                for r in &m.rows {
                    c.row(&[(k + 1) as f64, r.0 as f64 * 1e-9, r.1, r.2, r.3, r.4])?;
                }
            }
            c.flush()?;
            summary.files.push(path);
        }
        if opts.plots && hist.len() >= 2 {
            let t: Vec<f64> = hist.iter().map(|r| r[0]).collect();
            let col = |k: usize, s: f64| hist.iter().map(|r| r[k] * s).collect::<Vec<f64>>();
            let charts = vec![
                Chart {
                    title: "Pressures".into(),
                    x_label: "t (s)".into(),
                    y_label: "p (mmHg)".into(),
                    series: vec![
                        Series::new("P_LV port", t.clone(), col(1, 1.0 / MMHG)),
                        Series::new("P_Ao port", t.clone(), col(2, 1.0 / MMHG)),
                        Series::new("P_LV probe", t.clone(), col(5, 1.0 / MMHG)),
                        Series::new("P_Ao probe", t.clone(), col(6, 1.0 / MMHG)),
                    ],
                },
                Chart {
                    title: "Flows".into(),
                    x_label: "t (s)".into(),
                    y_label: "Q (ml/s)".into(),
                    series: vec![Series::new("inlet", t.clone(), col(3, 1.0)), Series::new("outlet", t.clone(), col(4, 1.0))],
                },
            ];
            let path = o.join("waveforms.png");
            chart_grid(&path, &charts, 2)?;
            summary.files.push(path);
            if !metrics_all.is_empty() {
                let mut charts = Vec::new();
                for (k, label) in ["I1", "I2", "IR"].iter().enumerate() {
                    let series = metrics_all
                        .iter()
                        .map(|m| {
                            let x = m.rows.iter().map(|r| r.0 as f64 * 1e-9).collect();
                            let y = m.rows.iter().map(|r| [r.1, r.2, r.3][k]).collect();
                            Series::new(m.name.split(' ').next().unwrap_or("S"), x, y)
                        })
                        .collect();
                    charts.push(Chart { title: format!("{label} per slice"), x_label: "t (s)".into(), y_label: (*label).into(), series });
                }
                let path = o.join("slice_metrics.png");
                chart_grid(&path, &charts, 3)?;
                summary.files.push(path);
            }
            if let Some(img) = &peak_image {
                let path = o.join("velocity_slice_peak.png");
                let title = format!("u·n on {} at peak inlet flow (t = {:.3} s)", a.slices.get(1).or(a.slices.first()).map_or("slice", |s| s.name.as_str()), peak_flow_seen.1 as f64 * 1e-9);
                heatmap(&path, &title, img.nx, img.ny, &img.values, img.extent, None)?;
                summary.files.push(path);
            }
        }
        let path = o.join("summary.txt");
        std::fs::write(&path, format!("{summary}")).map_err(|e| out_err(&path, e))?;
        summary.files.push(path);
        let path = o.join("summary.json");
        summary.files.push(path.clone());
        let json = serde_json::to_string_pretty(&summary).map_err(|e| Error::Usage(format!("summary.json: {e}")))?;
        std::fs::write(&path, json).map_err(|e| out_err(&path, e))?;
    }
    Ok(summary)
}

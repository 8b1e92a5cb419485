//! The ladder's table: one row per variant with its cost and its errors against the reference,
//! as Markdown, CSV and a chart.

use super::{cumulative_flow_error_pct, slice_error, Outcome, RunData, Variant};
use crate::error::Result;
use crate::output::{chart_grid, Chart, Series};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One row of the ladder.
#[derive(Debug, Clone)]
pub struct Row {
    pub variant: String,
    pub what: String,
    pub dx: f64,
    pub dt: f64,
    pub steps: f64,
    pub cells: f64,
    pub markers: f64,
    pub wall_s: f64,
    pub wall_per_simulated: f64,
    pub peak_mib: f64,
    pub cell_steps_per_s: f64,
    pub flow_err_pct: f64,
    pub peak_gradient_diff_mmhg: f64,
    pub i1_err: f64,
    pub i2_err: f64,
    pub ir_err: f64,
    /// A knob variant against the baseline at its own rung (the coarsest): its wall seconds per
    /// simulated second over the baseline's, then the five errors as above (flow %, gradient
    /// mmHg, I1, I2, IR). NaN for the baselines. This is the knob's own price; the errors
    /// against the reference add the rung's.
    pub vs_rung_baseline: [f64; 6],
    /// A rung's baseline ([`Variant::is_baseline`]), not a knob variant.
    pub is_baseline: bool,
    /// "ok" or the failure.
    pub outcome: String,
}

/// The row of a variant from its outcome and data (None if it failed or left no data), against
/// the reference's data.
pub fn row(v: &Variant, o: &Outcome, data: Option<&RunData>, reference: Option<&RunData>, outcome: String) -> Row {
    let nan = f64::NAN;
    let mut r = Row {
        variant: v.name.clone(),
        what: v.what.clone(),
        dx: v.dx,
        dt: nan,
        steps: nan,
        cells: nan,
        markers: nan,
        wall_s: o.wall_seconds,
        wall_per_simulated: nan,
        peak_mib: o.peak_mib,
        cell_steps_per_s: nan,
        flow_err_pct: nan,
        peak_gradient_diff_mmhg: nan,
        i1_err: nan,
        i2_err: nan,
        ir_err: nan,
        vs_rung_baseline: [nan; 6],
        is_baseline: v.is_baseline(),
        outcome,
    };
    if let Some(d) = data {
        r.dt = d.dt;
        r.steps = d.steps;
        r.cells = d.cells;
        r.markers = d.markers;
        r.wall_per_simulated = if d.simulated > 0.0 { o.wall_seconds / d.simulated } else { nan };
        r.cell_steps_per_s = if d.run_wall_seconds > 0.0 { d.cells * d.steps / d.run_wall_seconds } else { nan };
        if let Some(rf) = reference {
            [r.flow_err_pct, r.peak_gradient_diff_mmhg, r.i1_err, r.i2_err, r.ir_err] = errors(d, rf);
        }
    }
    r
}

/// Cumulative inlet flow error (%), peak gradient difference (mmHg) and the I1, I2, IR
/// relative L2 errors (max over slices) of `d` against `rf` (module doc).
pub fn errors(d: &RunData, rf: &RunData) -> [f64; 5] {
    [
        cumulative_flow_error_pct(&d.inlet.0, &d.inlet.1, &rf.inlet.0, &rf.inlet.1),
        d.peak_gradient_mmhg - rf.peak_gradient_mmhg,
        slice_error(d, rf, 0),
        slice_error(d, rf, 1),
        slice_error(d, rf, 2),
    ]
}

/// Fills `r.vs_rung_baseline` of a knob variant with data `d` against the baseline at its rung
/// (its row `base_row` and data `base_data`).
pub fn compare_with_rung_baseline(r: &mut Row, d: &RunData, base_row: &Row, base_data: &RunData) {
    let e = errors(d, base_data);
    r.vs_rung_baseline = [r.wall_per_simulated / base_row.wall_per_simulated, e[0], e[1], e[2], e[3], e[4]];
}

/// The second Markdown table: each knob variant against the baseline at its rung. Empty when
/// no row has such a comparison.
pub fn knob_table(rows: &[Row], baseline: &str) -> String {
    let knob_rows: Vec<&Row> = rows.iter().filter(|r| !r.is_baseline).collect();
    if knob_rows.is_empty() {
        return String::new();
    }
    let mut s = String::new();
    let _ = writeln!(s, "Each knob against `{baseline}`, the baseline at its rung (the knob's own price; n/a where either run failed):\n");
    let _ = writeln!(s, "| variant | time × baseline | ∫q_lv Δ % | peak grad Δ mmHg | I1 rel L2 | I2 rel L2 | IR rel L2 | outcome |");
    let _ = writeln!(s, "|{}", "---|".repeat(8));
    for r in knob_rows {
        let b = &r.vs_rung_baseline;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            r.variant,
            cell(b[0], 2),
            err(b[1], 2),
            err(b[2], 3),
            err(b[3], 3),
            err(b[4], 3),
            err(b[5], 3),
            r.outcome.replace('|', "\\|"),
        );
    }
    s
}

fn cell(v: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:.prec$}")
    } else {
        "n/a".into()
    }
}

/// An error column: fixed to `prec` decimals, or two significant digits where that would
/// round a nonzero error to 0 (a knob whose price is 10⁻⁵ must not read as free).
pub(super) fn err(v: f64, prec: usize) -> String {
    if v.is_finite() && v != 0.0 && v.abs() < 0.5 * 10f64.powi(-(prec as i32)) {
        format!("{v:.1e}")
    } else {
        cell(v, prec)
    }
}

fn sci(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3e}")
    } else {
        "n/a".into()
    }
}

pub(super) const COLUMNS: [&str; 23] = [
    "variant",
    "dx_cm",
    "dt_s",
    "steps",
    "cells",
    "markers",
    "wall_s",
    "wall_s_per_simulated_s",
    "peak_MiB",
    "cell_steps_per_s",
    "cumulative_inlet_flow_err_pct",
    "peak_gradient_diff_mmHg",
    "I1_rel_L2_max",
    "I2_rel_L2_max",
    "IR_rel_L2_max",
    "time_ratio_vs_rung_baseline",
    "cumulative_inlet_flow_err_pct_vs_rung_baseline",
    "peak_gradient_diff_mmHg_vs_rung_baseline",
    "I1_rel_L2_max_vs_rung_baseline",
    "I2_rel_L2_max_vs_rung_baseline",
    "IR_rel_L2_max_vs_rung_baseline",
    "what",
    "outcome",
];

/// The Markdown table.
pub fn markdown_table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| variant | Δx (cm) | Δt (s) | steps | cells | markers | wall s | wall s / sim s | peak MiB | cell-steps/s | ∫q_lv err % | peak grad Δ mmHg | I1 rel L2 | I2 rel L2 | IR rel L2 | outcome |"
    );
    let _ = writeln!(s, "|{}", "---|".repeat(16));
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.variant,
            r.dx,
            sci(r.dt),
            cell(r.steps, 0),
            cell(r.cells, 0),
            cell(r.markers, 0),
            cell(r.wall_s, 1),
            sci(r.wall_per_simulated),
            cell(r.peak_mib, 0),
            sci(r.cell_steps_per_s),
            err(r.flow_err_pct, 2),
            err(r.peak_gradient_diff_mmhg, 3),
            err(r.i1_err, 3),
            err(r.i2_err, 3),
            err(r.ir_err, 3),
            r.outcome.replace('|', "\\|"),
        );
    }
    s
}

/// The CSV table (NaN written as `NaN`, text fields quoted).
pub fn csv_table(rows: &[Row]) -> String {
    let q = |s: &str| format!("\"{}\"", s.replace('"', "\"\"").replace(['\n', '\r'], " "));
    let n = |v: f64| if v.is_finite() { format!("{v:?}") } else { "NaN".into() };
    let mut s = COLUMNS.join(",");
    s.push('\n');
    for r in rows {
        let nums = [
            r.dx,
            r.dt,
            r.steps,
            r.cells,
            r.markers,
            r.wall_s,
            r.wall_per_simulated,
            r.peak_mib,
            r.cell_steps_per_s,
            r.flow_err_pct,
            r.peak_gradient_diff_mmhg,
            r.i1_err,
            r.i2_err,
            r.ir_err,
        ];
        let nums = nums.iter().chain(&r.vs_rung_baseline).map(|v| n(*v)).collect::<Vec<_>>().join(",");
        let _ = writeln!(s, "{},{},{},{}", r.variant, nums, q(&r.what), q(&r.outcome));
    }
    s
}

/// `ladder.png`: |error| against wall seconds per simulated second, one point per variant,
/// for the cumulative inlet flow and for I1. Returns false (nothing written) when no variant
/// has a finite point to draw.
pub fn plot(path: &Path, rows: &[Row]) -> Result<bool> {
    let chart = |title: &str, y_label: &str, f: &dyn Fn(&Row) -> f64| Chart {
        title: title.into(),
        x_label: "wall s per simulated s".into(),
        y_label: y_label.into(),
        series: rows
            .iter()
            .filter(|r| r.wall_per_simulated.is_finite() && f(r).is_finite())
            .map(|r| Series::new(r.variant.clone(), vec![r.wall_per_simulated], vec![f(r).abs()]))
            .collect(),
    };
    let charts: Vec<Chart> = [
        chart("Cumulative inlet flow", "|error| (%)", &|r| r.flow_err_pct),
        chart("I1 (max over slices)", "relative L2 error", &|r| r.i1_err),
    ]
    .into_iter()
    .filter(|c| !c.series.is_empty())
    .collect();
    if charts.is_empty() {
        return Ok(false);
    }
    let n = charts.len();
    chart_grid(path, &charts, n)?;
    Ok(true)
}

/// The machine: `nproc` (available parallelism), the CPU model from /proc/cpuinfo and the load.
pub fn machine_note() -> String {
    let nproc = std::thread::available_parallelism().map(|n| n.get().to_string()).unwrap_or_else(|_| "?".into());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| c.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, m)| m.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    let load = std::fs::read_to_string("/proc/loadavg").ok().map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" ")).unwrap_or_else(|| "n/a".into());
    format!("nproc {nproc}, {model}, load average at start {load}")
}

/// Output paths of a ladder in `dir`.
pub fn output_paths(dir: &Path) -> [PathBuf; 3] {
    [dir.join("ladder.md"), dir.join("ladder.csv"), dir.join("ladder.png")]
}

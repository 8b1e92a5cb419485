//! The ladder's error maths on sampled series (the module head of `ladder` gives the
//! definitions): interpolation, the common window, the trapezoid integral, the relative L2
//! error; and a run's series as read back from its output directory.

use crate::error::{Error, Result};
use std::path::Path;

/// Linear interpolation of the samples (t, x) (t strictly increasing) at `at`; NaN outside
/// [t₀, t_last] or for no samples.
pub fn interp(t: &[f64], x: &[f64], at: f64) -> f64 {
    let n = t.len().min(x.len());
    if n == 0 || !(at >= t[0] && at <= t[n - 1]) {
        return f64::NAN;
    }
    // First index with t[j] ≥ at.
    let j = t[..n].partition_point(|&s| s < at);
    if t[j] == at {
        return x[j];
    }
    let (t0, t1, x0, x1) = (t[j - 1], t[j], x[j - 1], x[j]);
    x0 + (x1 - x0) * (at - t0) / (t1 - t0)
}

/// [max of the starts, min of the ends] of two sample-time lists, or None if they do not overlap.
pub fn common_window(a: &[f64], b: &[f64]) -> Option<(f64, f64)> {
    let (a0, a1, b0, b1) = (a.first()?, a.last()?, b.first()?, b.last()?);
    let (lo, hi) = (a0.max(*b0), a1.min(*b1));
    (lo <= hi).then_some((lo, hi))
}

/// ∫_lo^hi x dt by the trapezoid rule on the samples inside [lo, hi] and the interpolated ends;
/// NaN if [lo, hi] is not inside the samples' range.
pub fn integral(t: &[f64], x: &[f64], lo: f64, hi: f64) -> f64 {
    let (xl, xh) = (interp(t, x, lo), interp(t, x, hi));
    if !(xl.is_finite() && xh.is_finite()) || hi < lo {
        return f64::NAN;
    }
    let mut pts = vec![(lo, xl)];
    pts.extend(t.iter().zip(x).filter(|(s, _)| **s > lo && **s < hi).map(|(s, v)| (*s, *v)));
    pts.push((hi, xh));
    pts.windows(2).map(|w| 0.5 * (w[1].0 - w[0].0) * (w[0].1 + w[1].1)).sum()
}

/// Relative L2 error of the series (t, x) against (t_ref, x_ref) over the reference's sample
/// times in the common window (module doc); NaN when undefined.
pub fn rel_l2(t: &[f64], x: &[f64], t_ref: &[f64], x_ref: &[f64]) -> f64 {
    let Some((lo, hi)) = common_window(t, t_ref) else {
        return f64::NAN;
    };
    let (mut num, mut den, mut n) = (0.0, 0.0, 0usize);
    for (&s, &r) in t_ref.iter().zip(x_ref) {
        if s < lo || s > hi {
            continue;
        }
        let v = interp(t, x, s);
        num += (v - r) * (v - r);
        den += r * r;
        n += 1;
    }
    if n == 0 || den == 0.0 || !num.is_finite() {
        return f64::NAN;
    }
    (num / den).sqrt()
}

/// Relative error of the cumulative flow of (t, q) against (t_ref, q_ref), in %.
pub fn cumulative_flow_error_pct(t: &[f64], q: &[f64], t_ref: &[f64], q_ref: &[f64]) -> f64 {
    let Some((lo, hi)) = common_window(t, t_ref) else {
        return f64::NAN;
    };
    let (v, r) = (integral(t, q, lo, hi), integral(t_ref, q_ref, lo, hi));
    if r == 0.0 {
        return f64::NAN;
    }
    100.0 * (v - r) / r.abs()
}

// ---------------------------------------------------------------------------------------------
// Reading a run's outputs.

/// A CSV table of numbers: header and columns.
#[derive(Debug, Clone)]
pub struct Table {
    pub header: Vec<String>,
    pub columns: Vec<Vec<f64>>,
}

impl Table {
    pub fn read(path: &Path) -> Result<Table> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Table::parse(&text).map_err(|m| Error::Output(format!("{}: {m}", path.display())))
    }

    pub fn parse(text: &str) -> std::result::Result<Table, String> {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header: Vec<String> = lines.next().ok_or("empty file")?.split(',').map(|s| s.trim().to_string()).collect();
        let mut columns = vec![Vec::new(); header.len()];
        for (i, line) in lines.enumerate() {
            let vals: Vec<&str> = line.split(',').collect();
            if vals.len() != header.len() {
                return Err(format!("row {} has {} values, the header {}", i + 1, vals.len(), header.len()));
            }
            for (c, v) in columns.iter_mut().zip(vals) {
                c.push(v.trim().parse::<f64>().map_err(|_| format!("row {}: `{v}` is not a number", i + 1))?);
            }
        }
        Ok(Table { header, columns })
    }

    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.header.iter().position(|h| h == name).map(|i| self.columns[i].as_slice())
    }
}

/// What one variant's run left behind, as the ladder needs it.
#[derive(Debug, Clone, Default)]
pub struct RunData {
    pub steps: f64,
    pub dt: f64,
    pub simulated: f64,
    pub run_wall_seconds: f64,
    pub cells: f64,
    pub markers: f64,
    pub peak_gradient_mmhg: f64,
    /// The run's command line and peak memory, from its summary (empty / NaN for runs of
    /// builds before they were recorded).
    pub command: Vec<String>,
    pub peak_mib: f64,
    /// (t, q) of the inlet port.
    pub inlet: (Vec<f64>, Vec<f64>),
    /// Per slice index: (t, I1, I2, IR).
    pub slices: Vec<(usize, Vec<f64>, [Vec<f64>; 3])>,
}

impl RunData {
    /// Read `summary.json`, `pressures_flows.csv` and (if present) `slice_metrics.csv` in `dir`.
    pub fn read(dir: &Path) -> Result<RunData> {
        let sp = dir.join("summary.json");
        let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
        let j: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Output(format!("{}: {e}", sp.display())))?;
        let num = |k: &str| j.get(k).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN);
        let pf = Table::read(&dir.join("pressures_flows.csv"))?;
        let t = pf.column("t_s").ok_or_else(|| Error::Output(format!("{}: no column t_s", dir.join("pressures_flows.csv").display())))?;
        let qname = if pf.column("q_lv_ml_s").is_some() {
            Some("q_lv_ml_s".to_string())
        } else {
            pf.header.iter().find(|h| h.starts_with("q_") && h.ends_with("_ml_s") && *h != "q_valve_ring_ml_s").cloned()
        };
        let q = qname.as_deref().and_then(|n| pf.column(n)).ok_or_else(|| Error::Output(format!("{}: no inlet flow column q_lv_ml_s; columns: {}", dir.join("pressures_flows.csv").display(), pf.header.join(", "))))?;
        let mut slices = Vec::new();
        let mp = dir.join("slice_metrics.csv");
        if mp.exists() {
            let m = Table::read(&mp)?;
            let col = |n: &str| m.column(n).ok_or_else(|| Error::Output(format!("{}: no column {n}", mp.display())));
            let (k, tt, i1, i2, ir) = (col("slice")?, col("t_s")?, col("I1")?, col("I2")?, col("IR")?);
            let mut ids: Vec<usize> = k.iter().map(|v| *v as usize).collect();
            ids.sort_unstable();
            ids.dedup();
            for id in ids {
                let pick = |c: &[f64]| k.iter().zip(c).filter(|(s, _)| **s as usize == id).map(|(_, v)| *v).collect::<Vec<f64>>();
                slices.push((id, pick(tt), [pick(i1), pick(i2), pick(ir)]));
            }
        }
        Ok(RunData {
            steps: num("steps"),
            dt: num("dt"),
            simulated: num("simulated"),
            run_wall_seconds: num("wall_seconds"),
            cells: num("cells"),
            markers: num("markers"),
            peak_gradient_mmhg: num("peak_gradient_mmhg"),
            command: j.get("command").and_then(serde_json::Value::as_array).map(|a| a.iter().filter_map(|v| v.as_str().map(String::from)).collect()).unwrap_or_default(),
            peak_mib: num("peak_mib"),
            inlet: (t.to_vec(), q.to_vec()),
            slices,
        })
    }
}

/// Max over the slices both runs have of the relative L2 error of metric `m` (0 = I1, 1 = I2,
/// 2 = IR); NaN if no slice pair gives a defined error.
pub fn slice_error(run: &RunData, reference: &RunData, m: usize) -> f64 {
    let mut worst = f64::NAN;
    for (id, t, x) in &run.slices {
        if let Some((_, tr, xr)) = reference.slices.iter().find(|(i, _, _)| i == id) {
            let e = rel_l2(t, &x[m], tr, &xr[m]);
            if e.is_finite() && !(worst >= e) {
                worst = e;
            }
        }
    }
    worst
}

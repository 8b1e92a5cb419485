//! Periodic tables: a quantity given at times over one period, interpolated and repeated.
//!
//! A table has rows `(t_0, v_0) … (t_N, v_N)` with strictly increasing times; it covers exactly
//! one period `T = t_N − t_0` and must close, `v_N = v_0` (checked to 1e-6 of the table's
//! largest magnitude, i.e. well below the 6–9 digits a hand-written or generated CSV carries).
//! Outside `[t_0, t_N)` the table repeats: `v(t) = v(t_0 + (t − t_0) mod T)`.
//!
//! Two interpolants, both periodic:
//! - [`Interpolation::Linear`]: piecewise linear, C⁰, exact at the rows.
//! - [`Interpolation::Smooth`]: the periodic cubic spline (C², second derivatives continuous
//!   across the period boundary), obtained from the cyclic tridiagonal system
//!   `h_{i−1} M_{i−1} + 2(h_{i−1}+h_i) M_i + h_i M_{i+1} = 6(δ_i − δ_{i−1})`, with
//!   `δ_i = (v_{i+1} − v_i)/h_i` and indices taken modulo N, solved by the Thomas algorithm with
//!   the Sherman–Morrison correction for the corners. Reference: de Boor, *A Practical Guide to
//!   Splines* (2001), ch. IV; Press et al., *Numerical Recipes* 3rd ed. §2.7.2 (cyclic systems).
//!   Error O(h⁴) for smooth periodic data (asserted in the tests).
//!
//! CSV form: `#` comment lines, an optional header line, then `time_s,value` rows.

use serde::{Deserialize, Serialize};

/// How a periodic table is evaluated between its rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    Linear,
    Smooth,
}

impl Interpolation {
    pub fn parse(s: &str) -> Option<Interpolation> {
        match s {
            "linear" => Some(Interpolation::Linear),
            "smooth" => Some(Interpolation::Smooth),
            _ => None,
        }
    }
    pub const VALID: &'static str = "\"linear\", \"smooth\"";
}

/// A periodic table of one quantity against time (seconds).
#[derive(Debug, Clone, PartialEq)]
pub struct PeriodicTable {
    t: Vec<f64>,
    v: Vec<f64>,
    /// Spline second derivatives at the rows (empty for linear).
    m: Vec<f64>,
    interp: Interpolation,
    /// Time shift (s): [`PeriodicTable::eval`] at t reads the table at t + shift.
    shift: f64,
}

impl PeriodicTable {
    /// Build from rows. Errors (as a sentence) when times do not increase, fewer than two
    /// rows are given, a value is not finite, or the table does not close over its period.
    pub fn new(t: Vec<f64>, v: Vec<f64>, interp: Interpolation) -> Result<PeriodicTable, String> {
        if t.len() != v.len() {
            return Err(format!("{} times but {} values", t.len(), v.len()));
        }
        if t.len() < 2 {
            return Err(format!("a periodic table needs at least 2 rows (first and last close the period), got {}", t.len()));
        }
        for i in 0..t.len() {
            if !t[i].is_finite() || !v[i].is_finite() {
                return Err(format!("row {}: ({}, {}) is not finite", i + 1, t[i], v[i]));
            }
            if i > 0 && t[i] <= t[i - 1] {
                return Err(format!(
                    "row {}: time {} s is not greater than the previous row's {} s (times must increase strictly)",
                    i + 1,
                    t[i],
                    t[i - 1]
                ));
            }
        }
        let n = t.len() - 1;
        let vmax = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        if (v[n] - v[0]).abs() > 1e-6 * vmax.max(1e-300) {
            return Err(format!(
                "not periodic: the last row (t = {} s, {}) must repeat the first (t = {} s, {}) to close the period of {} s",
                t[n],
                v[n],
                t[0],
                v[0],
                t[n] - t[0]
            ));
        }
        let mut table = PeriodicTable { t, v, m: Vec::new(), interp, shift: 0.0 };
        // Make the closure exact so the interpolant is exactly periodic.
        table.v[n] = table.v[0];
        if interp == Interpolation::Smooth && n >= 3 {
            table.m = periodic_spline_second_derivatives(&table.t, &table.v);
        }
        Ok(table)
    }

    /// Parse CSV text (see module docs); `reason` strings name the line.
    pub fn from_csv(text: &str, interp: Interpolation) -> Result<PeriodicTable, String> {
        let mut t = Vec::new();
        let mut v = Vec::new();
        let mut seen_data_or_header = false;
        for (lineno, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let cols: Vec<&str> = line.split(',').map(str::trim).collect();
            let parsed: Option<Vec<f64>> = cols.iter().map(|c| c.parse::<f64>().ok()).collect();
            match parsed {
                Some(p) if p.len() == 2 => {
                    t.push(p[0]);
                    v.push(p[1]);
                }
                Some(p) => {
                    return Err(format!("line {}: expected 2 columns (time_s,value), found {}", lineno + 1, p.len()));
                }
                None if !seen_data_or_header => {} // header line
                None => {
                    return Err(format!("line {}: `{}` is not two numbers (time_s,value)", lineno + 1, line));
                }
            }
            seen_data_or_header = true;
        }
        PeriodicTable::new(t, v, interp)
    }

    /// The same table with every value multiplied by `factor` (e.g. mmHg → dyn/cm²). The
    /// interpolants are linear in the values, so the spline moments scale too.
    pub fn scaled(mut self, factor: f64) -> PeriodicTable {
        for v in &mut self.v {
            *v *= factor;
        }
        for m in &mut self.m {
            *m *= factor;
        }
        self
    }

    /// The same table read `shift` seconds ahead: v'(t) = v(t + shift), e.g. to start a run at
    /// another phase of the beat (any finite shift; the table is periodic).
    pub fn shifted(mut self, shift: f64) -> PeriodicTable {
        self.shift = shift;
        self
    }

    /// The time shift of [`PeriodicTable::shifted`] (s).
    pub fn shift(&self) -> f64 {
        self.shift
    }

    /// The period `t_N − t_0`, seconds.
    pub fn period(&self) -> f64 {
        self.t[self.t.len() - 1] - self.t[0]
    }

    pub fn interpolation(&self) -> Interpolation {
        self.interp
    }

    pub fn times(&self) -> &[f64] {
        &self.t
    }

    pub fn values(&self) -> &[f64] {
        &self.v
    }

    /// Value at time `t_s` (periodic).
    pub fn eval(&self, t_s: f64) -> f64 {
        let n = self.t.len() - 1;
        let t0 = self.t[0];
        let period = self.period();
        let mut tau = (t_s + self.shift - t0).rem_euclid(period) + t0;
        if tau >= self.t[n] {
            tau = t0;
        }
        // Interval i with t[i] <= tau < t[i+1].
        let i = self.t.partition_point(|&x| x <= tau).saturating_sub(1).min(n - 1);
        let h = self.t[i + 1] - self.t[i];
        let b = (tau - self.t[i]) / h;
        let a = 1.0 - b;
        let lin = a * self.v[i] + b * self.v[i + 1];
        if self.m.is_empty() {
            return lin;
        }
        let mi = self.m[i % n];
        let mj = self.m[(i + 1) % n];
        lin + ((a * a * a - a) * mi + (b * b * b - b) * mj) * h * h / 6.0
    }
}

/// Second derivatives M_0..M_{N−1} of the periodic cubic spline through (t_i, v_i), v_N = v_0.
fn periodic_spline_second_derivatives(t: &[f64], v: &[f64]) -> Vec<f64> {
    let n = t.len() - 1;
    let h = |i: usize| t[i + 1] - t[i];
    let mut sub = vec![0.0; n];
    let mut diag = vec![0.0; n];
    let mut sup = vec![0.0; n];
    let mut rhs = vec![0.0; n];
    for i in 0..n {
        let im = (i + n - 1) % n;
        let hm = h(im);
        let hi = h(i);
        let dm = (v[i] - v[im]) / hm;
        let di = (v[i + 1] - v[i]) / hi;
        sub[i] = hm;
        diag[i] = 2.0 * (hm + hi);
        sup[i] = hi;
        rhs[i] = 6.0 * (di - dm);
    }
    cyclic_tridiagonal(&sub, &diag, &sup, &rhs)
}

/// Solve a cyclic tridiagonal system: row i is `sub[i]·x[i−1] + diag[i]·x[i] + sup[i]·x[i+1]`
/// with indices modulo n (n ≥ 3). Sherman–Morrison on the two corner entries.
fn cyclic_tridiagonal(sub: &[f64], diag: &[f64], sup: &[f64], rhs: &[f64]) -> Vec<f64> {
    let n = diag.len();
    let alpha = sup[n - 1]; // entry (n−1, 0)
    let beta = sub[0]; // entry (0, n−1)
    let gamma = -diag[0];
    let mut d = diag.to_vec();
    d[0] -= gamma;
    d[n - 1] -= alpha * beta / gamma;
    let x = thomas(sub, &d, sup, rhs);
    let mut u = vec![0.0; n];
    u[0] = gamma;
    u[n - 1] = alpha;
    let z = thomas(sub, &d, sup, &u);
    let fact = (x[0] + beta * x[n - 1] / gamma) / (1.0 + z[0] + beta * z[n - 1] / gamma);
    x.iter().zip(&z).map(|(xi, zi)| xi - fact * zi).collect()
}

fn thomas(sub: &[f64], diag: &[f64], sup: &[f64], rhs: &[f64]) -> Vec<f64> {
    let n = diag.len();
    let mut c = vec![0.0; n];
    let mut x = vec![0.0; n];
    let mut b = diag[0];
    x[0] = rhs[0] / b;
    for i in 1..n {
        c[i] = sup[i - 1] / b;
        b = diag[i] - sub[i] * c[i];
        x[i] = (rhs[i] - sub[i] * x[i - 1]) / b;
    }
    for i in (0..n - 1).rev() {
        let xi1 = x[i + 1];
        x[i] -= c[i + 1] * xi1;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn sampled(n: usize, interp: Interpolation) -> PeriodicTable {
        let t: Vec<f64> = (0..=n).map(|i| 0.8 * i as f64 / n as f64).collect();
        let v: Vec<f64> = t.iter().map(|&t| (2.0 * PI * t / 0.8).sin() + 0.3 * (4.0 * PI * t / 0.8).cos()).collect();
        PeriodicTable::new(t, v, interp).unwrap()
    }

    fn max_err(tab: &PeriodicTable) -> f64 {
        (0..2000)
            .map(|k| {
                let t = -0.8 + 2.4 * k as f64 / 2000.0;
                let exact = (2.0 * PI * t / 0.8).sin() + 0.3 * (4.0 * PI * t / 0.8).cos();
                (tab.eval(t) - exact).abs()
            })
            .fold(0.0, f64::max)
    }

    // Observed orders: linear O(h²), periodic cubic spline O(h⁴), from rows 32 → 64. The
    // asymptotic ratios are 4 and 16; bands [3.6, 4.4] and [14, 18] allow the pre-asymptotic
    // drift at these sizes and would catch an order loss (a non-periodic end condition gives ~4).
    #[test]
    fn observed_orders_of_the_interpolants() {
        let rl = max_err(&sampled(32, Interpolation::Linear)) / max_err(&sampled(64, Interpolation::Linear));
        assert!((3.6..4.4).contains(&rl), "linear ratio {rl}");
        let rs = max_err(&sampled(32, Interpolation::Smooth)) / max_err(&sampled(64, Interpolation::Smooth));
        assert!((14.0..18.0).contains(&rs), "spline ratio {rs}");
    }

    // Identity: both interpolants pass through the rows exactly (to round-off) and repeat.
    #[test]
    fn shift_reads_the_table_ahead() {
        // v'(t) = v(t + s) exactly: same arithmetic path after the shift, any interpolation.
        for interp in [Interpolation::Linear, Interpolation::Smooth] {
            let tab = sampled(16, interp);
            let sh = tab.clone().shifted(0.3);
            for k in 0..50 {
                let t = 0.037 * k as f64;
                assert!((sh.eval(t) - tab.eval(t + 0.3)).abs() < 1e-12, "{interp:?} t = {t}");
            }
            assert_eq!(sh.shift(), 0.3);
        }
    }

    #[test]
    fn interpolates_rows_and_repeats() {
        for interp in [Interpolation::Linear, Interpolation::Smooth] {
            let tab = sampled(10, interp);
            for (t, v) in tab.times().iter().zip(tab.values()) {
                assert!((tab.eval(*t) - v).abs() < 1e-14, "{interp:?} at {t}");
                assert!((tab.eval(*t + 0.8 * 3.0) - v).abs() < 1e-12, "{interp:?} repeat at {t}");
            }
        }
    }

    #[test]
    fn rejects_non_increasing_and_non_periodic() {
        let e = PeriodicTable::new(vec![0.0, 0.5, 0.5, 1.0], vec![1.0, 2.0, 3.0, 1.0], Interpolation::Linear).unwrap_err();
        assert!(e.contains("row 3") && e.contains("0.5"), "{e}");
        let e = PeriodicTable::new(vec![0.0, 0.5, 1.0], vec![1.0, 2.0, 3.0], Interpolation::Linear).unwrap_err();
        assert!(e.contains("not periodic"), "{e}");
        let e = PeriodicTable::from_csv("t,p\n0,1\n0.5,x\n1,1\n", Interpolation::Linear).unwrap_err();
        assert!(e.contains("line 3"), "{e}");
    }
}

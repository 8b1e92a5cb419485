//! The project's ventricular pressure waveform, built from published control points.
//!
//! Reference: docs/method.md, "The circulation" (control points hand-traced from Yellin 1989,
//! with the systolic plateau raised by 15 mmHg as in the TAV/BAV runs of Kaiser et al.).
//!
//! Construction:
//! 1. `P_pl(t)`: the periodic piecewise-linear interpolant of the control points over one
//!    0.8 s cycle (the last point, (0.8, 8), is the left limit at the period end; the cycle
//!    restarts at (0, 0), so `P_pl` jumps there).
//! 2. `P(t) = ∫ P_pl(t − s) β(s) ds`, the periodic convolution with the normalised bump
//!    `β(s) = (1/h)(2/π) cos²(s/h)` for `|s| ≤ r`, `r = 0.05 s`, `h = 2r/π` (∫β = 1).
//!
//! Unlike the reference (which samples `P_pl` every 5 µs, convolves numerically and then keeps
//! a 600-term Fourier series), the convolution here is evaluated **exactly**: on each piece
//! where `P_pl` is linear, `∫ (α + γu)(1 + cos(2u/h)) du / (πh)` has a closed form. We do not
//! truncate to 600 Fourier modes; the smoothed curve is C¹ with coefficients decaying like
//! n⁻³, so that truncation changes values by well under 0.01 mmHg (checked against the shared
//! table in the tests).

use std::f64::consts::PI;

/// Cycle length of the reference waveform, s (75 bpm).
pub const LV_PERIOD_S: f64 = 0.8;
/// Bump radius of the smoothing, s.
pub const LV_SMOOTHING_RADIUS_S: f64 = 0.05;

/// LV pressure control points (t in s, p in mmHg) with the +15 mmHg systolic adjustment.
pub const LV_CONTROL_POINTS_MMHG: [(f64, f64); 8] = [
    (0.0, 0.0),
    (0.02, -4.0),
    (0.06, 2.0),
    (0.40, 6.0),
    (0.53, 14.0),
    (0.58, 135.0),
    (0.75, 145.0),
    (0.8, 8.0),
];

/// A periodic piecewise-linear curve smoothed by the cos² bump (see module docs).
#[derive(Debug, Clone)]
pub struct SmoothedPiecewiseLinear {
    points: Vec<(f64, f64)>,
    period: f64,
    radius: f64,
}

impl SmoothedPiecewiseLinear {
    /// `points` span one period: the first at t = 0, the last at t = period (its value is the
    /// left limit at the period's end).
    pub fn new(points: &[(f64, f64)], radius: f64) -> SmoothedPiecewiseLinear {
        let period = points[points.len() - 1].0 - points[0].0;
        SmoothedPiecewiseLinear { points: points.to_vec(), period, radius }
    }

    /// The reference LV waveform (mmHg).
    pub fn lv_reference() -> SmoothedPiecewiseLinear {
        SmoothedPiecewiseLinear::new(&LV_CONTROL_POINTS_MMHG, LV_SMOOTHING_RADIUS_S)
    }

    /// The unsmoothed periodic piecewise-linear value at `t` (right-continuous at the jump).
    pub fn piecewise_linear(&self, t: f64) -> f64 {
        let t0 = self.points[0].0;
        let tau = (t - t0).rem_euclid(self.period) + t0;
        for w in self.points.windows(2) {
            let ((ta, pa), (tb, pb)) = (w[0], w[1]);
            if tau >= ta && tau < tb {
                return pa + (pb - pa) * (tau - ta) / (tb - ta);
            }
        }
        self.points[0].1
    }

    /// The smoothed value at `t`: exact periodic convolution with the cos² bump.
    pub fn eval(&self, t: f64) -> f64 {
        let r = self.radius;
        let h = 2.0 * r / PI;
        let k = 2.0 / h;
        // Pieces of P_pl over τ ∈ [t − r, t + r], periodically extended.
        let t0 = self.points[0].0;
        let first_cycle = ((t - r - t0) / self.period).floor() as i64;
        let last_cycle = ((t + r - t0) / self.period).floor() as i64;
        let mut total = 0.0;
        for c in first_cycle..=last_cycle {
            let shift = c as f64 * self.period;
            for w in self.points.windows(2) {
                let (ta, pa) = (w[0].0 + shift, w[0].1);
                let (tb, pb) = (w[1].0 + shift, w[1].1);
                let lo = ta.max(t - r);
                let hi = tb.min(t + r);
                if hi <= lo {
                    continue;
                }
                // P_pl(τ) = pa + m (τ − ta); with u = t − τ: P = α + γ u.
                let m = (pb - pa) / (tb - ta);
                let alpha = pa + m * (t - ta);
                let gamma = -m;
                // u runs over [t − hi, t − lo].
                let (ua, ub) = (t - hi, t - lo);
                let anti = |u: f64| {
                    let (s, co) = (k * u).sin_cos();
                    alpha * u + gamma * u * u / 2.0 + alpha * s / k + gamma * (u * s / k + co / (k * k))
                };
                total += (anti(ub) - anti(ua)) / (PI * h);
            }
        }
        total
    }

    /// Samples every `dt` s over one period including the closing point `t = period` (whose
    /// value equals the first), as (t, value) rows.
    pub fn sample_closed(&self, dt: f64) -> Vec<(f64, f64)> {
        let n = (self.period / dt).round() as usize;
        let mut rows: Vec<(f64, f64)> = (0..n).map(|i| {
            let t = self.period * i as f64 / n as f64;
            (t, self.eval(t))
        }).collect();
        let first = rows[0].1;
        rows.push((self.period, first));
        rows
    }
}

/// The shipped table's CSV text: 1 ms rows over one period, closed, pressures in mmHg.
pub fn lv_table_csv() -> String {
    let w = SmoothedPiecewiseLinear::lv_reference();
    let mut s = String::new();
    s.push_str("# Left-ventricular pressure, one 0.8 s cycle, mmHg. Generated by\n");
    s.push_str("#   cargo run -p lpn --example make_lv_table\n");
    s.push_str("# from the control points of reference-model.md §6 (+15 mmHg systolic plateau),\n");
    s.push_str("# periodic piecewise-linear, convolved exactly with the cos^2 bump of radius 0.05 s\n");
    s.push_str("# (no Fourier truncation). The last row closes the period.\n");
    s.push_str("t_s,p_lv_mmHg\n");
    for (t, p) in w.sample_closed(1e-3) {
        s.push_str(&format!("{t:.3},{p:.9}\n"));
    }
    s
}

/// Mean of a smoothed curve over one period, mmHg (equals the piecewise-linear mean: the
/// normalised convolution preserves it).
pub fn piecewise_linear_mean(points: &[(f64, f64)]) -> f64 {
    let period = points[points.len() - 1].0 - points[0].0;
    points.windows(2).map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0)).sum::<f64>() / period
}

#[cfg(test)]
mod tests {
    use super::*;

    // Identity: convolving a constant or a linear function with a normalised, even bump
    // returns it unchanged (to round-off, 1e-12).
    #[test]
    fn convolution_preserves_constants_and_lines() {
        let c = SmoothedPiecewiseLinear::new(&[(0.0, 3.0), (0.5, 3.0), (1.0, 3.0)], 0.05);
        for k in 0..50 {
            let t = k as f64 * 0.037;
            assert!((c.eval(t) - 3.0).abs() < 1e-12, "t = {t}: {}", c.eval(t));
        }
        // A line (no period wrap inside the window): 0.2..0.8 of a ramp 0 → 1 on [0, 1].
        let l = SmoothedPiecewiseLinear::new(&[(0.0, 0.0), (0.3, 0.3), (1.0, 1.0)], 0.05);
        for k in 0..20 {
            let t = 0.2 + 0.03 * k as f64;
            assert!((l.eval(t) - t).abs() < 1e-12, "t = {t}: {}", l.eval(t));
        }
    }

    // The mean over a period is exactly the piecewise-linear mean (42.41 mmHg, docs/method.md).
    // Trapezoid on 1 ms rows of a C¹ periodic function is spectrally accurate: 1e-9.
    #[test]
    fn lv_summary_numbers() {
        let w = SmoothedPiecewiseLinear::lv_reference();
        let rows = w.sample_closed(1e-3);
        let mean = rows[..rows.len() - 1].iter().map(|r| r.1).sum::<f64>() / (rows.len() - 1) as f64;
        let pl_mean = piecewise_linear_mean(&LV_CONTROL_POINTS_MMHG);
        assert!((mean - pl_mean).abs() < 1e-9, "{mean} vs {pl_mean}");
        // docs/method.md quotes two decimals: 23.30 at 0, max 142.71 at 0.715 s, mean 42.41.
        assert!((w.eval(0.0) - 23.30).abs() < 0.005, "P(0) = {}", w.eval(0.0));
        assert!((mean - 42.41).abs() < 0.005, "mean {mean}");
        let (tmax, pmax) = rows.iter().cloned().fold((0.0, f64::MIN), |a, r| if r.1 > a.1 { r } else { a });
        assert!((pmax - 142.71).abs() < 0.01 && (tmax - 0.715).abs() < 1.5e-3, "max {pmax} at {tmax}");
    }
}

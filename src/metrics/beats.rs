//! # Per-beat hemodynamics from sampled waveforms (docs/method.md, "Per-beat metrics")
//!
//! The inputs are a run's table rows: times t (s, strictly increasing), the valve flow Q (ml/s,
//! positive forward), the transvalvular gradient G = P_LV − P_Ao (mmHg) and the aortic pressure
//! P (mmHg). Between samples every series is taken as linear in t, and every quantity below is
//! computed exactly for such piecewise-linear data: an interval crossing a beat boundary is split
//! there (the series interpolated), an interval crossing a threshold is split at the crossing.
//! For smooth waveforms the error is then that of the trapezoid rule, O(Δt²).
//!
//! Beat b spans [b·T, (b+1)·T). Per beat:
//!
//! - forward volume ∫ max(Q, 0) dt, regurgitant volume ∫ max(−Q, 0) dt, stroke volume (net)
//!   ∫ Q dt = forward − regurgitant, cardiac output = stroke volume / T (L/min), peak flow;
//! - peak gradient max G;
//! - **sustained gradient**: the mean of G over the part of the beat where Q exceeds half the
//!   beat's peak flow, ∫_{Q > Qₚ/2} G dt / |{Q > Qₚ/2}| — the gradient the ventricle holds
//!   through the bulk of ejection, not its opening spike; and the time G stays above 10 mmHg
//!   (a normal valve stays below it; a mean gradient under 20 mmHg grades a stenosis mild);
//! - aortic systolic (max P), diastolic (min P) and mean (∫ P dt / T) pressure;
//! - the cumulative net volume from the first sample to the beat's end.
//!
//! A beat is *complete* when the samples reach within 1.5 sample spacings of both its ends (a
//! run's rows begin one output interval after t = 0, so the start-up beat counts as complete).
//! An incomplete beat's integrals are over the part sampled; a last beat sampled over less than
//! 1.5 spacings (a run's final step past its end) is left out.

/// The clinical threshold of [`BeatHemodynamics::gradient_above_10_s`] (mmHg).
pub const GRADIENT_THRESHOLD_MMHG: f64 = 10.0;

/// Sampled waveforms of one run (equal lengths; see the module doc for units).
#[derive(Debug, Clone, Copy)]
pub struct Waveforms<'a> {
    pub t: &'a [f64],
    pub flow: &'a [f64],
    pub gradient: &'a [f64],
    pub aortic: &'a [f64],
}

/// The hemodynamics of one beat.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BeatHemodynamics {
    /// 0-based beat index: beat b spans [b·T, (b+1)·T).
    pub index: usize,
    pub complete: bool,
    pub stroke_volume_ml: f64,
    pub forward_volume_ml: f64,
    pub regurgitant_volume_ml: f64,
    pub cardiac_output_l_min: f64,
    pub peak_flow_ml_s: f64,
    pub peak_gradient_mmhg: f64,
    pub sustained_gradient_mmhg: f64,
    pub gradient_above_10_s: f64,
    pub aortic_systolic_mmhg: f64,
    pub aortic_diastolic_mmhg: f64,
    pub aortic_mean_mmhg: f64,
    pub cumulative_volume_ml: f64,
}

impl BeatHemodynamics {
    /// The reported quantities by name ([`QUANTITIES`]), in table order.
    pub fn quantities(&self) -> [(&'static str, f64); 12] {
        let v = [
            self.stroke_volume_ml,
            self.cardiac_output_l_min,
            self.regurgitant_volume_ml,
            self.peak_flow_ml_s,
            self.peak_gradient_mmhg,
            self.sustained_gradient_mmhg,
            self.gradient_above_10_s,
            self.aortic_systolic_mmhg,
            self.aortic_diastolic_mmhg,
            self.aortic_mean_mmhg,
            self.forward_volume_ml,
            self.cumulative_volume_ml,
        ];
        std::array::from_fn(|i| (QUANTITIES[i], v[i]))
    }
}

/// The names of [`BeatHemodynamics::quantities`], in table order (the study's CSV columns).
pub const QUANTITIES: [&str; 12] = [
    "stroke_volume_ml",
    "cardiac_output_l_min",
    "regurgitant_volume_ml",
    "peak_flow_ml_s",
    "peak_gradient_mmhg",
    "sustained_gradient_mmhg",
    "gradient_above_10_s",
    "aortic_systolic_mmhg",
    "aortic_diastolic_mmhg",
    "aortic_mean_mmhg",
    "forward_volume_ml",
    "cumulative_volume_ml",
];

/// Why waveforms cannot be split into beats.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BeatsError {
    #[error("the beat period must be a positive number of seconds, got {0}")]
    Period(f64),
    #[error("the waveforms have different lengths: t {t}, flow {flow}, gradient {gradient}, aortic pressure {aortic}")]
    Lengths { t: usize, flow: usize, gradient: usize, aortic: usize },
    #[error("{what} is {value} at t = {t} s (row {row}); every sample must be finite")]
    NotFinite { what: &'static str, value: f64, t: f64, row: usize },
    #[error("time {t} s at row {row} is not after the previous row's {prev} s")]
    TimeOrder { t: f64, prev: f64, row: usize },
}

#[derive(Clone, Copy)]
struct Sample {
    t: f64,
    q: f64,
    g: f64,
    p: f64,
}

impl Sample {
    fn lerp(a: Sample, b: Sample, s: f64) -> Sample {
        let l = |x: f64, y: f64| x + (y - x) * s;
        Sample { t: l(a.t, b.t), q: l(a.q, b.q), g: l(a.g, b.g), p: l(a.p, b.p) }
    }
}

/// The fractions [s0, s1] ⊂ [0, 1] of a linear piece from `a` to `b` where the value exceeds
/// `h` (None when nowhere).
fn above(a: f64, b: f64, h: f64) -> Option<(f64, f64)> {
    match (a > h, b > h) {
        (true, true) => Some((0.0, 1.0)),
        (false, false) => None,
        (true, false) => Some((0.0, (a - h) / (a - b))),
        (false, true) => Some(((h - a) / (b - a), 1.0)),
    }
}

/// Each linear piece of the waveforms, split at beat boundaries, with its beat index.
fn pieces(s: &[Sample], period: f64) -> Vec<(usize, Sample, Sample)> {
    let mut out = Vec::with_capacity(s.len());
    for w in s.windows(2) {
        let (a, b) = (w[0], w[1]);
        let mut lo = a;
        loop {
            let beat = (lo.t / period).floor().max(0.0);
            let end = (beat + 1.0) * period;
            if b.t <= end {
                out.push((beat as usize, lo, b));
                break;
            }
            let mid = Sample::lerp(a, b, (end - a.t) / (b.t - a.t));
            out.push((beat as usize, lo, Sample { t: end, ..mid }));
            lo = Sample { t: end, ..mid };
        }
    }
    out
}

/// Split the waveforms into beats of `period_s` and measure each (module doc).
pub fn per_beat(w: Waveforms<'_>, period_s: f64) -> Result<Vec<BeatHemodynamics>, BeatsError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(BeatsError::Period(period_s));
    }
    let n = w.t.len();
    if w.flow.len() != n || w.gradient.len() != n || w.aortic.len() != n {
        return Err(BeatsError::Lengths { t: n, flow: w.flow.len(), gradient: w.gradient.len(), aortic: w.aortic.len() });
    }
    let mut samples = Vec::with_capacity(n);
    for i in 0..n {
        for (what, v) in [("t", w.t[i]), ("flow", w.flow[i]), ("gradient", w.gradient[i]), ("aortic pressure", w.aortic[i])] {
            if !v.is_finite() {
                return Err(BeatsError::NotFinite { what, value: v, t: w.t[i], row: i });
            }
        }
        if i > 0 && w.t[i] <= w.t[i - 1] {
            return Err(BeatsError::TimeOrder { t: w.t[i], prev: w.t[i - 1], row: i });
        }
        samples.push(Sample { t: w.t[i], q: w.flow[i], g: w.gradient[i], p: w.aortic[i] });
    }
    if samples.is_empty() {
        return Ok(Vec::new());
    }
    let pieces = pieces(&samples, period_s);
    let beats = pieces.last().map_or(0, |p| p.0 + 1);
    let (t0, t1) = (samples[0].t, samples[n - 1].t);
    let spacing = if n > 1 { (t1 - t0) / (n - 1) as f64 } else { 0.0 };
    let mut out: Vec<BeatHemodynamics> = (0..beats)
        .map(|index| {
            let (start, end) = (index as f64 * period_s, (index + 1) as f64 * period_s);
            BeatHemodynamics {
                index,
                complete: n > 1 && t0 <= start + 1.5 * spacing && t1 >= end - 1.5 * spacing,
                stroke_volume_ml: 0.0,
                forward_volume_ml: 0.0,
                regurgitant_volume_ml: 0.0,
                cardiac_output_l_min: 0.0,
                peak_flow_ml_s: f64::NEG_INFINITY,
                peak_gradient_mmhg: f64::NEG_INFINITY,
                sustained_gradient_mmhg: f64::NAN,
                gradient_above_10_s: 0.0,
                aortic_systolic_mmhg: f64::NEG_INFINITY,
                aortic_diastolic_mmhg: f64::INFINITY,
                aortic_mean_mmhg: 0.0,
                cumulative_volume_ml: 0.0,
            }
        })
        .collect();
    // Pass 1: the extremes (of the piece ends, which include the interpolated boundary values).
    for &(b, a, z) in &pieces {
        let m = &mut out[b];
        for s in [a, z] {
            m.peak_flow_ml_s = m.peak_flow_ml_s.max(s.q);
            m.peak_gradient_mmhg = m.peak_gradient_mmhg.max(s.g);
            m.aortic_systolic_mmhg = m.aortic_systolic_mmhg.max(s.p);
            m.aortic_diastolic_mmhg = m.aortic_diastolic_mmhg.min(s.p);
        }
    }
    // Pass 2: the integrals.
    let mut covered = vec![0.0; beats];
    let mut sustained = vec![(0.0, 0.0); beats];
    for &(b, a, z) in &pieces {
        let dt = z.t - a.t;
        let m = &mut out[b];
        let (fwd, back) = super::flow::split_signs(a.q, z.q, dt);
        m.forward_volume_ml += fwd;
        m.regurgitant_volume_ml += back;
        m.stroke_volume_ml += 0.5 * (a.q + z.q) * dt;
        m.aortic_mean_mmhg += 0.5 * (a.p + z.p) * dt;
        covered[b] += dt;
        if let Some((s0, s1)) = above(a.q, z.q, 0.5 * m.peak_flow_ml_s) {
            let (g0, g1) = (a.g + (z.g - a.g) * s0, a.g + (z.g - a.g) * s1);
            sustained[b].0 += 0.5 * (g0 + g1) * (s1 - s0) * dt;
            sustained[b].1 += (s1 - s0) * dt;
        }
        if let Some((s0, s1)) = above(a.g, z.g, GRADIENT_THRESHOLD_MMHG) {
            m.gradient_above_10_s += (s1 - s0) * dt;
        }
    }
    let mut cumulative = 0.0;
    for (b, m) in out.iter_mut().enumerate() {
        cumulative += m.stroke_volume_ml;
        m.cumulative_volume_ml = cumulative;
        m.cardiac_output_l_min = m.stroke_volume_ml / period_s * 60.0 / 1000.0;
        m.aortic_mean_mmhg = if covered[b] > 0.0 { m.aortic_mean_mmhg / covered[b] } else { f64::NAN };
        if sustained[b].1 > 0.0 {
            m.sustained_gradient_mmhg = sustained[b].0 / sustained[b].1;
        }
        if covered[b] == 0.0 {
            // A beat boundary exactly at the last sample: nothing of this beat was sampled.
            m.peak_flow_ml_s = f64::NAN;
            m.peak_gradient_mmhg = f64::NAN;
            m.aortic_systolic_mmhg = f64::NAN;
            m.aortic_diastolic_mmhg = f64::NAN;
        }
    }
    // A last beat covered by less than 1.5 sample spacings is the last step's overshoot of the
    // run's end, not a beat begun.
    let sliver = |m: &BeatHemodynamics| m.index + 1 == beats && beats > 1 && covered[m.index] < 1.5 * spacing;
    out.retain(|m| covered[m.index] > 0.0 && !sliver(m));
    Ok(out)
}

/// The relative change (%) of each quantity from beat `prev` to beat `next`: 100 |x₁ − x₀| / |x₁|
/// (NaN where x₁ = 0 or either is not finite).
pub fn beat_to_beat_change_pct(prev: &BeatHemodynamics, next: &BeatHemodynamics) -> Vec<(&'static str, f64)> {
    prev.quantities()
        .iter()
        .zip(next.quantities())
        .map(|(&(name, a), (_, b))| (name, if b != 0.0 && a.is_finite() && b.is_finite() { 100.0 * (b - a).abs() / b.abs() } else { f64::NAN }))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(f: impl Fn(f64) -> [f64; 3], t0: f64, t1: f64, n: usize) -> (Vec<f64>, [Vec<f64>; 3]) {
        let t: Vec<f64> = (0..=n).map(|i| t0 + (t1 - t0) * i as f64 / n as f64).collect();
        let mut cols = [Vec::new(), Vec::new(), Vec::new()];
        for &x in &t {
            let v = f(x);
            for k in 0..3 {
                cols[k].push(v[k]);
            }
        }
        (t, cols)
    }

    fn run(t: &[f64], c: &[Vec<f64>; 3], period: f64) -> Vec<BeatHemodynamics> {
        per_beat(Waveforms { t, flow: &c[0], gradient: &c[1], aortic: &c[2] }, period).unwrap()
    }

    /// A piecewise-linear beat gives every quantity to round-off: a triangle of forward flow
    /// (peak 400 ml/s over 0.3 s: 60 ml), a triangle of backflow (−50 ml/s over 0.1 s: 2.5 ml),
    /// a gradient that is a triangle of peak 40 mmHg on the ejection and an aortic pressure
    /// rising linearly from 80 to 120 mmHg at mid-beat and back. Tolerance 1e-12 relative: the sums of a few hundred terms.
    #[test]
    fn a_piecewise_linear_beat_is_measured_exactly() {
        let period = 0.8;
        let tri = |t: f64, a: f64, b: f64, peak: f64| if t <= a || t >= b { 0.0 } else { peak * (1.0 - ((t - 0.5 * (a + b)) / (0.5 * (b - a))).abs()) };
        let f = |t: f64| {
            let tb = t % period;
            [tri(tb, 0.0, 0.3, 400.0) - tri(tb, 0.3, 0.4, 50.0), tri(tb, 0.0, 0.3, 40.0), 80.0 + 40.0 * (1.0 - (2.0 * tb / period - 1.0).abs())]
        };
        // 1600 samples per beat: every kink (0, 0.15, 0.3, 0.35, 0.4 s) is a sample, so the data
        // is exactly piecewise linear between samples.
        let (t, c) = sample(f, 0.0, 2.0 * period, 3200);
        let b = run(&t, &c, period);
        assert_eq!(b.len(), 2);
        let close = |a: f64, e: f64, what: &str| assert!((a - e).abs() <= 1e-12 * e.abs().max(1.0), "{what}: {a} against {e}");
        for m in &b {
            assert!(m.complete);
            close(m.forward_volume_ml, 60.0, "forward");
            close(m.regurgitant_volume_ml, 2.5, "regurgitant");
            close(m.stroke_volume_ml, 57.5, "stroke volume");
            close(m.cardiac_output_l_min, 57.5 / 0.8 * 0.06, "output");
            close(m.peak_flow_ml_s, 400.0, "peak flow");
            close(m.peak_gradient_mmhg, 40.0, "peak gradient");
            // Q > 200 on [0.075, 0.225]: G is the same triangle scaled, so its mean there is 30.
            close(m.sustained_gradient_mmhg, 30.0, "sustained");
            // G > 10 on [0.0375, 0.2625].
            close(m.gradient_above_10_s, 0.225, "above 10");
            close(m.aortic_systolic_mmhg, 120.0, "systolic");
            close(m.aortic_diastolic_mmhg, 80.0, "diastolic");
            close(m.aortic_mean_mmhg, 100.0, "mean");
        }
        close(b[1].cumulative_volume_ml, 115.0, "cumulative");
    }

    /// A sinusoidal ejection Q = Q₀ sin(πt/Tₛ) on [0, Tₛ) gives SV = 2Q₀Tₛ/π and output
    /// SV/T; the sustained gradient of G = k Q² is k Q₀² times the mean of sin² where sin > ½,
    /// k Q₀² (1/2 + 3√3/(8π)). The error falls at second order with the sample spacing (the
    /// trapezoid rule, the threshold crossings interpolated linearly).
    #[test]
    fn a_sinusoidal_ejection_converges_at_second_order() {
        let (period, ts, q0, k) = (0.8, 0.3, 450.0, 2e-4);
        let f = |t: f64| {
            let tb = t % period;
            let q = if tb < ts { q0 * (std::f64::consts::PI * tb / ts).sin() } else { 0.0 };
            [q, k * q * q, 100.0]
        };
        let sv = 2.0 * q0 * ts / std::f64::consts::PI;
        // sin > 1/2 on θ ∈ (π/6, 5π/6): mean of sin² = 1/2 + (sin(π/3))/(2·(2π/3)) = 1/2 + 3√3/(8π).
        let sustained = k * q0 * q0 * (0.5 + 3.0 * 3f64.sqrt() / (8.0 * std::f64::consts::PI));
        let mut errs = Vec::new();
        for n in [800usize, 1600, 3200] {
            let (t, c) = sample(f, 0.0, period, n);
            let b = run(&t, &c, period);
            assert!((b[0].cardiac_output_l_min - b[0].stroke_volume_ml / period * 0.06).abs() < 1e-12);
            errs.push(((b[0].stroke_volume_ml - sv).abs(), (b[0].sustained_gradient_mmhg - sustained).abs()));
        }
        for w in errs.windows(2) {
            let (p_sv, p_g) = ((w[0].0 / w[1].0).log2(), (w[0].1 / w[1].1).log2());
            assert!(p_sv > 1.9, "stroke volume order {p_sv} ({errs:?})");
            assert!(p_g > 1.8, "sustained gradient order {p_g} ({errs:?})");
        }
        assert!(errs[2].0 < 1e-4 * sv && errs[2].1 < 1e-4 * sustained, "{errs:?}");
    }

    /// Rows beginning one output interval after t = 0 (as a run writes them) still make the
    /// first beat complete; a beat cut short by the run's end is not.
    #[test]
    fn completeness_allows_the_first_row_offset_and_flags_a_cut_beat() {
        let f = |t: f64| [t, 0.0, 0.0];
        let (t, c) = sample(f, 0.001, 1.2, 1199);
        let b = run(&t, &c, 0.8);
        assert_eq!(b.len(), 2);
        assert!(b[0].complete && !b[1].complete);
        // A run ending one step past two beats has two beats, not a third of one sample.
        let (t, c) = sample(f, 0.001, 1.6007, 1600);
        let b = run(&t, &c, 0.8);
        assert_eq!(b.len(), 2, "{b:?}");
        assert!(b[0].complete && b[1].complete);
    }

    #[test]
    fn bad_waveforms_are_named() {
        let t = [0.0, 0.1, 0.1];
        let x = [0.0; 3];
        let e = per_beat(Waveforms { t: &t, flow: &x, gradient: &x, aortic: &x }, 0.8).unwrap_err();
        assert_eq!(e, BeatsError::TimeOrder { t: 0.1, prev: 0.1, row: 2 });
        let q = [0.0, f64::NAN, 0.0];
        let t = [0.0, 0.1, 0.2];
        let e = per_beat(Waveforms { t: &t, flow: &q, gradient: &x, aortic: &x }, 0.8).unwrap_err();
        assert!(e.to_string().contains("flow is NaN at t = 0.1 s (row 1)"), "{e}");
        assert_eq!(per_beat(Waveforms { t: &t, flow: &x, gradient: &x, aortic: &x }, 0.0).unwrap_err(), BeatsError::Period(0.0));
        assert!(matches!(per_beat(Waveforms { t: &t, flow: &x[..2], gradient: &x, aortic: &x }, 0.8), Err(BeatsError::Lengths { .. })));
    }
}

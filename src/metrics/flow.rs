//! # Flow through patches, per-beat volumes and cardiac output
//!
//! - Patch flux: on a box face the normal velocity lives exactly at the face centres, so the
//!   flux through a patch is the exact discrete sum Q = Σ_f (u·n_out)_f h² (ml/s), positive out
//!   of the box (the same sum the projection conserves, no interpolation).
//! - Beats: flow Q(t) sampled at integer-nanosecond times is integrated by the trapezoidal rule
//!   (error O(Δt²) for smooth Q). Beat b spans [b·T, (b+1)·T); an interval crossing a beat
//!   boundary is split there with Q interpolated linearly. Per beat: net volume (stroke volume,
//!   ml), forward and backward (regurgitant) volumes from the positive and negative parts
//!   (each linear piece split at its zero crossing, so the split is exact for piecewise-linear
//!   Q), peak flow, and cardiac output CO = net volume/T (ml/s → L/min: × 60/1000).

use super::{MetricsError, Result};
use crate::grid::{Grid, Loc};

/// Flux (ml/s) out of the box through the faces of a patch on face (`axis`, `high`), from the
/// face-normal velocity array `u_axis` (layout `Loc::Face(axis)`).
pub fn patch_flow(grid: &Grid, u_axis: &[f64], axis: usize, high: bool, faces: &[[usize; 3]]) -> Result<f64> {
    if axis > 2 {
        return Err(MetricsError::Slice {
            name: "patch".into(),
            message: format!("axis {axis} invalid; valid: 0, 1, 2"),
        });
    }
    let d = grid.dims(Loc::Face(axis));
    if u_axis.len() != grid.len(Loc::Face(axis)) {
        return Err(MetricsError::BadLength {
            name: format!("u[{axis}]"),
            len: u_axis.len(),
            expected: grid.len(Loc::Face(axis)),
            grid: grid.to_string(),
        });
    }
    let sign = if high { 1.0 } else { -1.0 };
    let mut q = 0.0;
    for f in faces {
        if f[0] >= d[0] || f[1] >= d[1] || f[2] >= d[2] {
            return Err(MetricsError::Slice {
                name: "patch".into(),
                message: format!("face {f:?} outside the face array {d:?}"),
            });
        }
        q += u_axis[Grid::index(d, f[0], f[1], f[2])];
    }
    Ok(sign * q * grid.h * grid.h)
}

/// Volumes and flows of one beat.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beat {
    pub index: u64,
    /// ∫ Q dt over the beat (ml): the stroke volume for the valve flow.
    pub net_volume: f64,
    /// ∫ max(Q, 0) dt (ml).
    pub forward_volume: f64,
    /// ∫ max(−Q, 0) dt (ml): regurgitant volume.
    pub backward_volume: f64,
    /// max Q over the samples in the beat (ml/s).
    pub peak_flow: f64,
    /// Whether samples cover the whole beat.
    pub complete: bool,
}

impl Beat {
    /// Cardiac output (L/min) for a beat period `period_ns`.
    pub fn cardiac_output_l_per_min(&self, period_ns: i64) -> f64 {
        self.net_volume / (period_ns as f64 * 1e-9) * 60.0 / 1000.0
    }
}

/// Accumulates a flow history Q(t) into beats of period T.
#[derive(Debug, Clone, PartialEq)]
pub struct BeatAccumulator {
    pub period_ns: i64,
    last: Option<(i64, f64)>,
    first_ns: Option<i64>,
    beats: Vec<Beat>,
    /// Total ∫ Q dt since the first sample (ml).
    pub cumulative: f64,
}

impl BeatAccumulator {
    pub fn new(period_ns: i64) -> Result<BeatAccumulator> {
        if period_ns <= 0 {
            return Err(MetricsError::BadPeriod { period_ns });
        }
        Ok(BeatAccumulator { period_ns, last: None, first_ns: None, beats: Vec::new(), cumulative: 0.0 })
    }

    fn beat_mut(&mut self, b: u64) -> &mut Beat {
        while self.beats.len() as u64 <= b {
            let index = self.beats.len() as u64;
            self.beats.push(Beat {
                index,
                net_volume: 0.0,
                forward_volume: 0.0,
                backward_volume: 0.0,
                peak_flow: f64::NEG_INFINITY,
                complete: false,
            });
        }
        &mut self.beats[b as usize]
    }

    /// The whole accumulator for a checkpoint file ([`crate::persist`]), exact.
    pub fn encode(&self, e: &mut crate::persist::Enc) {
        e.i64(self.period_ns);
        e.bool(self.last.is_some());
        if let Some((t, q)) = self.last {
            e.i64(t);
            e.f64(q);
        }
        e.bool(self.first_ns.is_some());
        if let Some(t) = self.first_ns {
            e.i64(t);
        }
        e.u64(self.beats.len() as u64);
        for b in &self.beats {
            e.u64(b.index);
            e.f64s(&[b.net_volume, b.forward_volume, b.backward_volume, b.peak_flow]);
            e.bool(b.complete);
        }
        e.f64(self.cumulative);
    }

    /// Inverse of [`encode`](Self::encode).
    pub fn decode(d: &mut crate::persist::Dec) -> std::result::Result<BeatAccumulator, String> {
        let period_ns = d.i64("beat period")?;
        if period_ns <= 0 {
            return Err(format!("beat period {period_ns} ns is not positive"));
        }
        let last = if d.bool("last sample present")? { Some((d.i64("last sample time")?, d.f64("last sample flow")?)) } else { None };
        let first_ns = if d.bool("first sample present")? { Some(d.i64("first sample time")?) } else { None };
        let n = d.len("beats", 8)?;
        let mut beats = Vec::with_capacity(n);
        for _ in 0..n {
            let index = d.u64("beat index")?;
            let v = d.f64s("beat volumes")?;
            let [net_volume, forward_volume, backward_volume, peak_flow] = v[..] else {
                return Err(format!("a beat holds {} values, expected 4", v.len()));
            };
            beats.push(Beat { index, net_volume, forward_volume, backward_volume, peak_flow, complete: d.bool("beat complete")? });
        }
        Ok(BeatAccumulator { period_ns, last, first_ns, beats, cumulative: d.f64("cumulative volume")? })
    }

    /// Add the sample Q(t) (ml/s) at `t_ns` (strictly increasing).
    pub fn push(&mut self, t_ns: i64, q: f64) -> Result<()> {
        if !q.is_finite() {
            return Err(MetricsError::NotFinite { what: "flow".into(), value: q, t_ns });
        }
        let b = t_ns.div_euclid(self.period_ns) as u64;
        let beat = self.beat_mut(b);
        beat.peak_flow = beat.peak_flow.max(q);
        let Some((t0, q0)) = self.last else {
            self.last = Some((t_ns, q));
            self.first_ns = Some(t_ns);
            return Ok(());
        };
        if t_ns <= t0 {
            return Err(MetricsError::TimeOrder { t_ns, prev_ns: t0 });
        }
        // Split [t0, t] at beat boundaries.
        let mut ta = t0;
        let mut qa = q0;
        while ta < t_ns {
            let bb = ta.div_euclid(self.period_ns);
            let end = ((bb + 1) * self.period_ns).min(t_ns);
            let qb = q0 + (q - q0) * ((end - t0) as f64 / (t_ns - t0) as f64);
            let dt = (end - ta) as f64 * 1e-9;
            let (fwd, back) = split_signs(qa, qb, dt);
            let beat = self.beat_mut(bb as u64);
            beat.net_volume += 0.5 * (qa + qb) * dt;
            beat.forward_volume += fwd;
            beat.backward_volume += back;
            self.cumulative += 0.5 * (qa + qb) * dt;
            ta = end;
            qa = qb;
        }
        self.last = Some((t_ns, q));
        Ok(())
    }

    /// The beats so far; a beat is `complete` when samples span it from start to end.
    pub fn beats(&self) -> Vec<Beat> {
        let (Some(first), Some((last, _))) = (self.first_ns, self.last) else { return Vec::new() };
        self.beats
            .iter()
            .map(|b| {
                let start = b.index as i64 * self.period_ns;
                Beat { complete: first <= start && last >= start + self.period_ns, ..*b }
            })
            .collect()
    }
}

/// Forward and backward volume of a linear piece from qa to qb over dt (exact).
pub fn split_signs(qa: f64, qb: f64, dt: f64) -> (f64, f64) {
    if qa >= 0.0 && qb >= 0.0 {
        (0.5 * (qa + qb) * dt, 0.0)
    } else if qa <= 0.0 && qb <= 0.0 {
        (0.0, -0.5 * (qa + qb) * dt)
    } else {
        let f = qa / (qa - qb); // zero crossing as a fraction of dt
        let (a, b) = (0.5 * qa * f * dt, 0.5 * qb * (1.0 - f) * dt);
        if qa > 0.0 {
            (a, -b)
        } else {
            (b, -a)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stroke_volume_of_a_half_sine_converges_at_second_order() {
        // Q = Q0 sin(πt/Ts) on [0, Ts), then −q_r for a short closing backflow, period 0.8 s.
        // Exact forward volume 2 Q0 Ts/π; backward volume q_r·(window).
        let (q0, ts, period) = (450.0, 0.3, 800_000_000i64);
        let run = |dt_ns: i64| {
            let mut acc = BeatAccumulator::new(period).unwrap();
            let mut t = 0i64;
            while t <= 2 * period {
                let s = (t % period) as f64 * 1e-9;
                let q = if s < ts { q0 * (std::f64::consts::PI * s / ts).sin() } else { 0.0 };
                acc.push(t, q).unwrap();
                t += dt_ns;
            }
            acc.beats()
        };
        let exact = 2.0 * q0 * ts / std::f64::consts::PI;
        let e1 = (run(1_000_000)[0].net_volume - exact).abs();
        let e2 = (run(500_000)[0].net_volume - exact).abs();
        let order = (e1 / e2).log2();
        assert!((1.8..2.2).contains(&order), "trapezoid order {order} ({e1:e}, {e2:e})");
        let beats = run(1_000_000);
        assert!(beats[0].complete && beats[1].complete);
        // Cardiac output at 75 bpm: 60/0.8 beats per minute × stroke volume (ml → L).
        let co = beats[0].cardiac_output_l_per_min(period);
        assert!((co - beats[0].net_volume * 75.0 / 1000.0).abs() < 1e-12);
        // Peak within one sample of q0 (sin at the nearest sample: 1 − O(dt²)).
        assert!((beats[0].peak_flow - q0).abs() < 1e-3);
    }

    #[test]
    fn forward_and_backward_parts_are_exact_for_piecewise_linear_flow() {
        // Q goes 100 → −100 linearly over 1 s then stays: forward ½·100·0.5, backward ½·100·0.5
        // + 100·1, across a beat boundary at 0.7 s.
        let mut acc = BeatAccumulator::new(700_000_000).unwrap();
        acc.push(0, 100.0).unwrap();
        acc.push(1_000_000_000, -100.0).unwrap();
        acc.push(2_000_000_000, -100.0).unwrap();
        let b = acc.beats();
        let fwd: f64 = b.iter().map(|b| b.forward_volume).sum();
        let back: f64 = b.iter().map(|b| b.backward_volume).sum();
        // Round-off only (sums of a few products).
        assert!((fwd - 25.0).abs() < 1e-12 && (back - 125.0).abs() < 1e-12, "{fwd} {back}");
        assert!((acc.cumulative + 100.0).abs() < 1e-12);
        assert!(acc.push(2_000_000_000, 1.0).is_err());
        assert!(acc.push(3_000_000_000, f64::NAN).is_err());
    }
}

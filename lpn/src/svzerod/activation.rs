//! Chamber activation functions A(t) ∈ [0, 1], as svZeroDSolver defines them.
//!
//! With `t_c = fmod(t, T)` the time in the cycle:
//! - `half_cosine {t_active, t_twitch}`: `A = ½ − ½cos(2π·t_k/t_twitch)` for
//!   `t_k = max(0, t_c − t_active) ≤ t_twitch`, else 0.
//! - `piecewise_cosine {contract_start, relax_start, contract_duration, relax_duration}`:
//!   `½(1 − cos(π·φ_C/T_C))` while `0 ≤ φ_C = fmod(t − t_C, T) < T_C`, otherwise
//!   `½(1 + cos(π·φ_R/T_R))` while `0 ≤ φ_R = fmod(t − t_R, T) < T_R`, otherwise 0.
//! - `two_hill {t_shift, tau_1, tau_2, m1, m2}`: `A = C·g₁/(1+g₁)·1/(1+g₂)`,
//!   `g_i = (t_s/τ_i)^{m_i}`, `t_s = (t_c − t_shift) mod T` (non-negative); `C` makes the
//!   maximum over a 1e-5 s grid on `[0, T)` equal to 1 (Kaiser et al. 2022, Ann Biomed Eng).
//! - `fourier`: the 25-mode series `Σ a_i cos(2πi t_c/T) − b_i sin(2πi t_c/T)` of J. Tran's
//!   ventricular elastance (Menon et al. 2023), min–max normalised on a 10 000-point grid.
//! - `wrapping_cosine {Tsa, tpwave}`: the atrial activation of the closed-loop heart
//!   (Sankaran et al. 2012): a raised cosine of length `T_sa = Tsa·T` that ends at
//!   `t_p = T/tpwave` and wraps across the cycle boundary.

use super::SvZeroDError;

/// Fourier coefficients (a_i, b_i) of the normalised ventricular elastance (Tran; Menon 2023).
pub(crate) const FOURIER_ELASTANCE: [[f64; 2]; 25] = [
    [0.283748803, 0.000000000],
    [0.031830626, -0.374299825],
    [-0.209472400, -0.018127770],
    [0.020520047, 0.073971113],
    [0.008316883, -0.047249597],
    [-0.041677660, 0.003212163],
    [0.000867323, 0.019441411],
    [-0.001675379, -0.005565534],
    [-0.011252277, 0.003401432],
    [-0.000414677, 0.008376795],
    [0.000253749, -0.000071880],
    [-0.002584966, 0.001566861],
    [0.000584752, 0.003143555],
    [0.000028502, -0.000024787],
    [0.000022961, -0.000007476],
    [0.000018735, -0.000001281],
    [0.000015573, 0.000001781],
    [0.000013133, 0.000003494],
    [0.000011199, 0.000004507],
    [0.000009634, 0.000005117],
    [0.000008343, 0.000005481],
    [0.000007265, 0.000005687],
    [0.000006354, 0.000005789],
    [0.000005575, 0.000005821],
    [0.000004903, 0.000005805],
];

/// The raw (un-normalised) Fourier elastance series at time-in-cycle `tc`.
pub(crate) fn fourier_raw(tc: f64, period: f64) -> f64 {
    let mut v = 0.0;
    for (i, ab) in FOURIER_ELASTANCE.iter().enumerate() {
        let w = 2.0 * std::f64::consts::PI * i as f64 * tc / period;
        v = v + ab[0] * w.cos() - ab[1] * w.sin();
    }
    v
}

/// The closed-loop heart's atrial activation (wrapping cosine) at time `t`.
pub(crate) fn wrapping_cosine(t: f64, period: f64, tsa: f64, tpwave: f64) -> f64 {
    let tsa = period * tsa;
    let tp = period / tpwave;
    let tc = t % period;
    let pi2 = 2.0 * std::f64::consts::PI;
    if tc <= tp {
        0.5 * (1.0 - (pi2 * (tc - tp + tsa) / tsa).cos())
    } else if tc >= (period - tsa) + tp && tc < period {
        0.5 * (1.0 - (pi2 * (tc - tp - (period - tsa)) / tsa).cos())
    } else {
        0.0
    }
}

/// An activation function with its parameters (and normalisation, where it has one).
#[derive(Debug, Clone, PartialEq)]
pub enum Activation {
    HalfCosine {
        t_active: f64,
        t_twitch: f64,
    },
    PiecewiseCosine {
        contract_start: f64,
        relax_start: f64,
        contract_duration: f64,
        relax_duration: f64,
    },
    TwoHill {
        t_shift: f64,
        tau_1: f64,
        tau_2: f64,
        m1: f64,
        m2: f64,
        scale: f64,
    },
    Fourier {
        min: f64,
        range: f64,
    },
    WrappingCosine {
        tsa: f64,
        tpwave: f64,
    },
}

/// The activation types a chamber accepts, for error messages.
pub const ACTIVATION_TYPES: &[&str] = &[
    "half_cosine",
    "piecewise_cosine",
    "two_hill",
    "fourier",
    "wrapping_cosine",
];

/// The parameter names of each activation type.
pub fn activation_keys(kind: &str) -> Option<&'static [&'static str]> {
    Some(match kind {
        "half_cosine" => &["t_active", "t_twitch"],
        "piecewise_cosine" => &[
            "contract_start",
            "relax_start",
            "contract_duration",
            "relax_duration",
        ],
        "two_hill" => &["t_shift", "tau_1", "tau_2", "m1", "m2"],
        "fourier" => &[],
        "wrapping_cosine" => &["Tsa", "tpwave"],
        _ => return None,
    })
}

impl Activation {
    /// Build from the type name and its parameter values (in [`activation_keys`] order), for a
    /// cardiac period `period` (s). Normalisations are computed here.
    pub fn new(
        block: &str,
        kind: &str,
        v: &[f64],
        period: f64,
    ) -> Result<Activation, SvZeroDError> {
        Ok(match kind {
            "half_cosine" => Activation::HalfCosine {
                t_active: v[0],
                t_twitch: v[1],
            },
            "piecewise_cosine" => Activation::PiecewiseCosine {
                contract_start: v[0],
                relax_start: v[1],
                contract_duration: v[2],
                relax_duration: v[3],
            },
            "two_hill" => {
                let (tau_1, tau_2, m1, m2) = (v[1], v[2], v[3], v[4]);
                let mut max = 0.0f64;
                let mut t = 0.0;
                while t < period {
                    let g1 = (t / tau_1).powf(m1);
                    let g2 = (t / tau_2).powf(m2);
                    max = max.max(g1 / (1.0 + g1) / (1.0 + g2));
                    t += 1e-5;
                }
                if !(max > 0.0) || !max.is_finite() {
                    return Err(SvZeroDError::BadValue {
                        context: block.to_string(),
                        key: "activation_function".into(),
                        message: format!("two_hill maximum is {max}; tau_1, tau_2 must be > 0 and the period positive"),
                    });
                }
                Activation::TwoHill {
                    t_shift: v[0],
                    tau_1,
                    tau_2,
                    m1,
                    m2,
                    scale: 1.0 / max,
                }
            }
            "fourier" => {
                let n = 10_000;
                let dt = period / n as f64;
                let (mut mn, mut mx) = (f64::INFINITY, f64::NEG_INFINITY);
                for k in 0..n {
                    let x = fourier_raw(k as f64 * dt, period);
                    mn = mn.min(x);
                    mx = mx.max(x);
                }
                let range = if mx - mn > 0.0 { mx - mn } else { 1.0 };
                Activation::Fourier { min: mn, range }
            }
            "wrapping_cosine" => Activation::WrappingCosine {
                tsa: v[0],
                tpwave: v[1],
            },
            other => {
                return Err(SvZeroDError::Unsupported {
                    what: "activation_function type".into(),
                    name: block.to_string(),
                    given: other.to_string(),
                    supported: ACTIVATION_TYPES.iter().map(|s| s.to_string()).collect(),
                })
            }
        })
    }

    /// A(t) for cardiac period `period`.
    pub fn eval(&self, t: f64, period: f64) -> f64 {
        use std::f64::consts::PI;
        match *self {
            Activation::HalfCosine { t_active, t_twitch } => {
                let tc = t % period;
                let tk = if tc >= t_active { tc - t_active } else { 0.0 };
                if tk <= t_twitch {
                    -0.5 * (2.0 * PI * tk / t_twitch).cos() + 0.5
                } else {
                    0.0
                }
            }
            Activation::PiecewiseCosine {
                contract_start,
                relax_start,
                contract_duration,
                relax_duration,
            } => {
                let c = (t - contract_start) % period;
                if (0.0..contract_duration).contains(&c) {
                    0.5 * (1.0 - (PI * c / contract_duration).cos())
                } else {
                    let r = (t - relax_start) % period;
                    if (0.0..relax_duration).contains(&r) {
                        0.5 * (1.0 + (PI * r / relax_duration).cos())
                    } else {
                        0.0
                    }
                }
            }
            Activation::TwoHill {
                t_shift,
                tau_1,
                tau_2,
                m1,
                m2,
                scale,
            } => {
                let tc = t % period;
                let mut ts = (tc - t_shift) % period;
                if ts < 0.0 {
                    ts += period;
                }
                let g1 = (ts / tau_1).powf(m1);
                let g2 = (ts / tau_2).powf(m2);
                scale * (g1 / (1.0 + g1)) * (1.0 / (1.0 + g2))
            }
            Activation::Fourier { min, range } => (fourier_raw(t % period, period) - min) / range,
            Activation::WrappingCosine { tsa, tpwave } => wrapping_cosine(t, period, tsa, tpwave),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn activations_stay_in_unit_interval_and_reach_one() {
        // Each normalised activation peaks at 1 on its own normalisation grid; on a 1e-4 s
        // grid the peak is within 1e-3 of 1 (the functions are smooth, curvature O(1/T²)).
        let period = 1.0;
        let acts = [
            Activation::new("c", "half_cosine", &[0.2, 0.3], period).unwrap(),
            Activation::new("c", "two_hill", &[0.1, 0.1, 0.3, 1.3, 13.0], period).unwrap(),
            Activation::new("c", "fourier", &[], period).unwrap(),
            Activation::new("c", "piecewise_cosine", &[0.0, 0.3, 0.3, 0.3], period).unwrap(),
        ];
        for a in &acts {
            let mut mx = 0.0f64;
            for k in 0..10_000 {
                let v = a.eval(k as f64 * 1e-4, period);
                assert!((-1e-12..=1.0 + 1e-12).contains(&v), "{a:?} gave {v}");
                mx = mx.max(v);
            }
            assert!((mx - 1.0).abs() < 1e-3, "{a:?} peaks at {mx}");
        }
    }
}

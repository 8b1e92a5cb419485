//! # The 5-point C³ immersed-boundary kernel (`Kernel::Ib5`)
//!
//! Bao, Kaiser, Kaye & Peskin, *Gaussian-like immersed-boundary kernels with three continuous
//! derivatives and improved translational invariance*, arXiv:1505.07529 (the updated version
//! with the 5-point kernel; IBAMR's `IB_5`). With K = (38 − √69)/60 and, for |r| ≤ ½,
//!
//! ```text
//! φ₀(r) = [136 − 40K − 40r² + √2·√(3123 − 6840K + 3600K² − 12440r² + 25680Kr² − 12600K²r²
//!                                  + 8080r⁴ − 8400Kr⁴ − 1400r⁶)] / 280
//! ```
//!
//! the kernel is, with x = |r|,
//!
//! ```text
//! δ(x) = φ₀(x)                                            x ≤ ½
//!      = (4 − 4φ₀(s) − K − 4s + 3Ks − s² + s³)/6,  s = x−1   ½ < x ≤ 3/2
//!      = (−2 + 2φ₀(s) + 2K + s − 3Ks + 2s² − s³)/12, s = x−2  3/2 < x ≤ 5/2
//!      = 0                                               x > 5/2
//! ```
//!
//! It satisfies, for every offset r (checked in the tests below, to 1e-12):
//! Σⱼ δ(r−j) = 1, Σⱼ (r−j) δ(r−j) = 0, Σⱼ (r−j)² δ(r−j) = K, Σⱼ (r−j)³ δ(r−j) = 0 and
//! Σⱼ δ(r−j)² = C = 0.392547928… (constant). The 3-D weight of a grid sample at x for a marker
//! at X is δ((x−X)/h)·δ((y−Y)/h)·δ((z−Z)/h)/h³.
//!
//! ## Evaluation
//! A marker at grid coordinate s (in units of h, relative to the sample lattice) has the five
//! nearest samples i₀−2 … i₀+2 with i₀ = round(s) and t = s − i₀ ∈ [−½, ½]. All five weights
//! come from one φ₀(t) (one square root per axis), because the offsets from the five samples
//! are t+2, t+1, t, t−1, t−2 and the outer branches are evaluated at s = ±t:
//!
//! ```text
//! w₋₂ = δ(t+2) = (−2 + 2φ + 2K + t − 3Kt + 2t² − t³)/12     w₂ = same with t → −t
//! w₋₁ = δ(t+1) = (4 − 4φ − K − 4t + 3Kt − t² + t³)/6         w₁ = same with t → −t
//! w₀  = δ(t)   = φ
//! ```

/// K = (38 − √69)/60 as a constant (asserted against [`ib5_k`] in the tests).
pub(crate) const K5: f64 = 0.494_889_602_284_698_9;

/// K = (38 − √69)/60: the kernel's (constant) second moment.
pub fn ib5_k() -> f64 {
    (38.0 - 69f64.sqrt()) / 60.0
}

/// The constant sum of squares Σⱼ δ(r−j)² of the 5-point kernel (1-D), 0.39254792818444010688…
/// (evaluated in 30-digit arithmetic from the formula; the tests confirm it to 1e-12). In 3-D the sum of squared weights is C³.
pub const IB5_SUM_OF_SQUARES: f64 = 0.392_547_928_184_440_1;

/// The delta kernels cusp knows. The paper uses [`Kernel::Ib5`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Kernel {
    /// The 5-point C³ kernel of Bao–Kaiser–Kaye–Peskin (IBAMR `IB_5`).
    Ib5,
}

impl Kernel {
    /// Number of samples per axis a marker touches.
    pub const fn width(self) -> usize {
        match self {
            Kernel::Ib5 => 5,
        }
    }

    /// Support radius in units of h.
    pub const fn radius(self) -> f64 {
        match self {
            Kernel::Ib5 => 2.5,
        }
    }

    /// δ(r) at one offset r (units of h).
    pub fn value(self, r: f64) -> f64 {
        match self {
            Kernel::Ib5 => ib5(r),
        }
    }

    /// Σⱼ δ(r−j)², constant for this kernel (1-D).
    pub fn sum_of_squares(self) -> f64 {
        match self {
            Kernel::Ib5 => IB5_SUM_OF_SQUARES,
        }
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Kernel::Ib5 => write!(f, "IB_5 (5-point C³, Bao–Kaiser–Kaye–Peskin)"),
        }
    }
}

/// φ₀(r) for |r| ≤ ½ (the central branch). Uses only r², so it is even in r.
#[inline(always)]
fn phi0(r: f64) -> f64 {
    const K: f64 = K5;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r6 = r4 * r2;
    let disc = 3123.0 - 6840.0 * K + 3600.0 * K * K - 12440.0 * r2 + 25680.0 * K * r2
        - 12600.0 * K * K * r2
        + 8080.0 * r4
        - 8400.0 * K * r4
        - 1400.0 * r6;
    (136.0 - 40.0 * K - 40.0 * r2 + std::f64::consts::SQRT_2 * disc.max(0.0).sqrt()) * (1.0 / 280.0)
}

/// The 5-point kernel δ(r) (r in units of h), piecewise as in the module header.
pub fn ib5(r: f64) -> f64 {
    const K: f64 = K5;
    let x = r.abs();
    if x >= 2.5 {
        return 0.0;
    }
    if x <= 0.5 {
        phi0(x)
    } else if x <= 1.5 {
        let s = x - 1.0;
        (4.0 - 4.0 * phi0(s) - K - 4.0 * s + 3.0 * K * s - s * s + s * s * s) / 6.0
    } else {
        let s = x - 2.0;
        (-2.0 + 2.0 * phi0(s) + 2.0 * K + s - 3.0 * K * s + 2.0 * s * s - s * s * s) / 12.0
    }
}

/// The five weights of a marker at lattice coordinate `s` (units of h): returns `(i0 − 2, w)`
/// with `w[m] = δ(s − (i0 − 2 + m))`, i0 = round(s). One square root.
#[inline(always)]
pub fn ib5_weights(s: f64) -> (i64, [f64; 5]) {
    const K: f64 = K5;
    // round half up, without f64::round (a libm call on baseline x86-64): truncate s + ½ and
    // correct towards −∞ for negative values.
    let shifted = s + 0.5;
    let mut i0 = shifted as i64;
    if (i0 as f64) > shifted {
        i0 -= 1;
    }
    let t = s - i0 as f64;
    let phi = phi0(t);
    let t2 = t * t;
    let t3 = t2 * t;
    // Even and odd parts of the outer and inner branches (multiplications by 1/12 and 1/6: a
    // division costs ~15 cycles, and this runs six times per marker per configuration).
    const I12: f64 = 1.0 / 12.0;
    const I6: f64 = 1.0 / 6.0;
    let outer_even = (-2.0 + 2.0 * phi + 2.0 * K + 2.0 * t2) * I12;
    let outer_odd = (t - 3.0 * K * t - t3) * I12;
    let inner_even = (4.0 - 4.0 * phi - K - t2) * I6;
    let inner_odd = (-4.0 * t + 3.0 * K * t + t3) * I6;
    (
        i0 - 2,
        [outer_even + outer_odd, inner_even + inner_odd, phi, inner_even - inner_odd, outer_even - outer_odd],
    )
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Deterministic pseudo-random offsets (SplitMix64) so a failure is reproducible.
    pub(crate) fn offsets(n: usize, seed: u64) -> Vec<f64> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = x;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                (z >> 11) as f64 / (1u64 << 53) as f64
            })
            .collect()
    }

    fn moments(r: f64) -> [f64; 5] {
        // Σ_j over every lattice point in the support of an offset r ∈ [0, 1).
        let mut m = [0.0; 5];
        for j in -4i64..=4 {
            let d = r - j as f64;
            let w = ib5(d);
            m[0] += w;
            m[1] += d * w;
            m[2] += d * d * w;
            m[3] += d * d * d * w;
            m[4] += w * w;
        }
        m
    }

    /// The moment identities of IB_5 hold for every offset. Tolerance 1e-12: each sum
    /// has ≤ 5 terms of size ≤ 1 evaluated in f64 (errors ~1e-15); 1e-12 leaves room for the
    /// cancellation inside φ₀ without hiding a wrong coefficient (those give errors ≥ 1e-4).
    #[test]
    fn moments_hold_for_random_offsets() {
        let k = ib5_k();
        assert!((k - 0.494889602284699).abs() < 1e-14, "K = {k}");
        // ib5_k() rounds three times (√, −, ÷): the written constant agrees to a few ulps.
        assert!((K5 - k).abs() <= 4.0 * f64::EPSILON * k, "the constant K5 = {K5} is K = {k} to a few ulps");
        let mut rs = offsets(10_000, 7);
        rs.extend([0.0, 0.5, 0.25, 1.0 - 1e-15, 1e-15]);
        for r in rs {
            let m = moments(r);
            assert!((m[0] - 1.0).abs() < 1e-12, "partition of unity at r = {r}: {}", m[0]);
            assert!(m[1].abs() < 1e-12, "first moment at r = {r}: {}", m[1]);
            assert!((m[2] - k).abs() < 1e-12, "second moment at r = {r}: {} vs K = {k}", m[2]);
            assert!(m[3].abs() < 1e-12, "third moment at r = {r}: {}", m[3]);
            assert!((m[4] - IB5_SUM_OF_SQUARES).abs() < 1e-12, "Σδ² at r = {r}: {}", m[4]);
        }
    }

    /// Sample values of docs/method.md, "The kernel" (given there to 6 decimals, hence 5e-7), and
    /// compact support.
    #[test]
    fn sample_values_and_support() {
        let table = [(0.0, 0.540743), (0.5, 0.438778), (1.0, 0.223689), (1.5, 0.061222), (2.0, 0.005939)];
        for (r, v) in table {
            assert!((ib5(r) - v).abs() < 5e-7, "δ({r}) = {} vs {v}", ib5(r));
            assert_eq!(ib5(r), ib5(-r), "δ must be even");
        }
        assert_eq!(ib5(2.5), 0.0);
        assert_eq!(ib5(2.5000001), 0.0);
        assert_eq!(ib5(-3.0), 0.0);
        assert!(ib5(2.4999) > 0.0);
    }

    /// C³ across the breakpoints x = ½, 3/2, 5/2: one-sided derivatives of orders 0–3 agree
    /// from both sides. Each one-sided m-th difference is Richardson-extrapolated from steps e
    /// and e/2 (error O(e²)·δ^(m+2)); with e = 2e-3 that is ≲ 1e-5·|δ^(m+2)|, and round-off is
    /// ~8·1e-16/(e/2)^m ≲ 1e-5 for m = 3. Tolerances 1e-9, 1e-5, 1e-4, 1e-2 (×max(1, |value|))
    /// leave that room; a kernel that is only C² would jump by O(1) in δ‴ (the sample check
    /// below shows the test's power: the fourth derivative, which IB_5 does not make
    /// continuous, is seen to jump at x = ½).
    #[test]
    fn three_continuous_derivatives_at_breakpoints() {
        // m-th one-sided derivative at b with step e in direction sign (±1).
        let one_sided = |b: f64, sign: f64, e: f64, m: usize| {
            let f = |q: usize| ib5(b + sign * q as f64 * e);
            let d = match m {
                0 => f(0),
                1 => f(1) - f(0),
                2 => f(2) - 2.0 * f(1) + f(0),
                3 => f(3) - 3.0 * f(2) + 3.0 * f(1) - f(0),
                _ => f(4) - 4.0 * f(3) + 6.0 * f(2) - 4.0 * f(1) + f(0),
            };
            d / (sign * e).powi(m as i32)
        };
        let rich = |b: f64, sign: f64, m: usize| {
            let e = 2e-3;
            2.0 * one_sided(b, sign, e / 2.0, m) - one_sided(b, sign, e, m)
        };
        for b in [0.5, 1.5, 2.5] {
            for (m, tol) in [1e-9, 1e-5, 1e-4, 1e-2].into_iter().enumerate() {
                let (l, r) = (rich(b, -1.0, m), rich(b, 1.0, m));
                assert!((l - r).abs() < tol * l.abs().max(1.0), "derivative {m} at x = {b}: left {l}, right {r}");
            }
        }
        let (l4, r4) = (rich(0.5, -1.0, 4), rich(0.5, 1.0, 4));
        assert!((l4 - r4).abs() > 1.0, "the check must be able to see a jump: δ⁗ left {l4}, right {r4}");
    }

    /// The one-sqrt five-weight evaluation equals the piecewise formula (1e-14: same algebra,
    /// rearranged), and its base index covers the support.
    #[test]
    fn five_weights_match_piecewise_kernel() {
        for (n, s) in offsets(2000, 11).into_iter().enumerate() {
            let s = (s - 0.5) * 40.0 + n as f64 * 1e-3;
            let (base, w) = ib5_weights(s);
            for (m, wm) in w.iter().enumerate() {
                let r = s - (base + m as i64) as f64;
                assert!((wm - ib5(r)).abs() < 1e-14, "s = {s}, m = {m}: {wm} vs {}", ib5(r));
            }
            // Samples outside the five carry zero weight.
            assert_eq!(ib5(s - (base - 1) as f64), 0.0);
            assert_eq!(ib5(s - (base + 5) as f64), 0.0);
        }
    }
}

//! # Grid convergence from three or more rungs: observed order and Richardson extrapolation
//!
//! For a quantity f computed at cell sizes h₁ > h₂ > h₃ with error C hᵖ, the observed order p
//! solves
//!
//! ```text
//! (f₁ − f₂) / (f₂ − f₃) = (h₁ᵖ − h₂ᵖ) / (h₂ᵖ − h₃ᵖ)
//! ```
//!
//! which for a constant ratio r = h₁/h₂ = h₂/h₃ is the familiar p = ln((f₁ − f₂)/(f₂ − f₃)) / ln r;
//! the study's rungs (0.1, 0.075, 0.05, 0.0375 cm) have ratios 4/3, 3/2, 4/3, so the general
//! form is solved (by bisection: the right side increases with p). The Richardson estimate of
//! the converged value is then f∞ = f₃ + (f₃ − f₂)/((h₂/h₃)ᵖ − 1), and |f₃ − f∞| the estimated
//! error of the finest rung. When the differences change sign (oscillatory convergence) or the
//! order falls outside [0.05, 12] there is no monotone asymptotic range and neither is given.
//!
//! Reference: Roache, *Verification and Validation in Computational Science and Engineering*
//! (1998), ch. 5; Celik et al., J. Fluids Eng. 130:078001 (2008) for non-constant ratios.

/// The bracket of orders searched.
const P_MIN: f64 = 0.05;
const P_MAX: f64 = 12.0;

/// The observed order of f at cell sizes h (both coarse to fine, three values), or None.
pub fn observed_order(h: [f64; 3], f: [f64; 3]) -> Option<f64> {
    if !(h[0] > h[1] && h[1] > h[2] && h[2] > 0.0) || f.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let (d12, d23) = (f[0] - f[1], f[1] - f[2]);
    if d23 == 0.0 || d12 == 0.0 || (d12 > 0.0) != (d23 > 0.0) {
        return None;
    }
    let target = d12 / d23;
    let g = |p: f64| (h[0].powf(p) - h[1].powf(p)) / (h[1].powf(p) - h[2].powf(p)) - target;
    let (mut lo, mut hi) = (P_MIN, P_MAX);
    if g(lo) > 0.0 || g(hi) < 0.0 {
        return None;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
        if hi - lo <= 1e-14 * hi {
            break;
        }
    }
    Some(0.5 * (lo + hi))
}

/// The Richardson estimate of the converged value from the two finest rungs at order p.
pub fn richardson(h: [f64; 2], f: [f64; 2], p: f64) -> f64 {
    f[1] + (f[1] - f[0]) / ((h[0] / h[1]).powf(p) - 1.0)
}

/// One quantity across rungs (coarse to fine): the change to the next rung, and where three
/// rungs exist the observed order and the Richardson estimate from the finest three.
#[derive(Debug, Clone, PartialEq)]
pub struct Convergence {
    /// f(rung k+1) − f(rung k), one fewer than the rungs.
    pub changes: Vec<f64>,
    pub order: Option<f64>,
    pub extrapolated: Option<f64>,
}

impl Convergence {
    pub fn of(h: &[f64], f: &[f64]) -> Convergence {
        let changes = f.windows(2).map(|w| w[1] - w[0]).collect();
        let n = h.len().min(f.len());
        let (order, extrapolated) = if n >= 3 {
            let (hh, ff) = ([h[n - 3], h[n - 2], h[n - 1]], [f[n - 3], f[n - 2], f[n - 1]]);
            match observed_order(hh, ff) {
                Some(p) => (Some(p), Some(richardson([hh[1], hh[2]], [ff[1], ff[2]], p))),
                None => (None, None),
            }
        } else {
            (None, None)
        };
        Convergence { changes, order, extrapolated }
    }

    /// The estimated error of rung k: against the Richardson value where there is one, else
    /// the change to the next finer rung (None for the finest rung without an extrapolation).
    pub fn error_at(&self, f: &[f64], k: usize) -> Option<f64> {
        match self.extrapolated {
            Some(x) => Some((f[k] - x).abs()),
            None => self.changes.get(k).map(|c| c.abs()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f(h) = f∞ + C hᵖ exactly: the order and the limit come back to round-off, for the
    /// study's non-constant ratios and for both signs of C. Tolerance: the bisection stops at
    /// 1e-14 relative; the ratio of differences of O(1) numbers loses ~1e-13.
    #[test]
    fn an_exact_power_law_gives_its_order_and_limit() {
        for (p, c) in [(1.0, 3.0), (1.7, -2.0), (2.0, 0.5), (3.3, 40.0)] {
            let h = [0.1, 0.075, 0.05];
            let f = h.map(|x: f64| 2.0 + c * x.powf(p));
            let got = observed_order(h, f).unwrap();
            assert!((got - p).abs() < 1e-9, "order {got} against {p}");
            let x = richardson([h[1], h[2]], [f[1], f[2]], got);
            assert!((x - 2.0).abs() < 1e-10, "limit {x}");
        }
        // Four rungs: the finest three are used.
        let h = [0.1, 0.075, 0.05, 0.0375];
        let f: Vec<f64> = h.iter().map(|x| 7.0 - x * x).collect();
        let c = Convergence::of(&h, &f);
        assert_eq!(c.changes.len(), 3);
        assert!((c.order.unwrap() - 2.0).abs() < 1e-8 && (c.extrapolated.unwrap() - 7.0).abs() < 1e-10, "{c:?}");
        assert!((c.error_at(&f, 0).unwrap() - 0.01).abs() < 1e-10);
    }

    #[test]
    fn oscillating_or_flat_sequences_have_no_order() {
        assert_eq!(observed_order([0.1, 0.075, 0.05], [1.0, 1.2, 1.1]), None);
        assert_eq!(observed_order([0.1, 0.075, 0.05], [1.0, 1.0, 1.0]), None);
        assert_eq!(observed_order([0.05, 0.075, 0.1], [1.0, 2.0, 2.5]), None, "h must fall");
        // Differences growing as h falls: diverging, no order in the bracket.
        assert_eq!(observed_order([0.1, 0.075, 0.05], [1.0, 2.0, 4.0]), None);
        let c = Convergence::of(&[0.1, 0.05], &[1.0, 1.5]);
        assert_eq!((c.order, c.extrapolated), (None, None));
        assert_eq!(c.error_at(&[1.0, 1.5], 0), Some(0.5));
        assert_eq!(c.error_at(&[1.0, 1.5], 1), None);
    }
}

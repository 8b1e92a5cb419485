//! # A planar centreline of straight pieces and circular arcs
//!
//! The curve lies in the x–z plane and is given by its heading φ(s), the angle of the unit
//! tangent from +z toward −x: t(s) = (−sin φ, 0, cos φ). Each piece has a constant curvature
//! k = dφ/ds (k = 0: straight), so position is closed-form, with no quadrature error:
//!
//!     straight:  c(s) = c₀ + (s − s₀) t₀
//!     arc:       x(s) = x₀ + (cos φ − cos φ₀)/k,   z(s) = z₀ + (sin φ − sin φ₀)/k,   φ = φ₀ + k(s − s₀)
//!
//! The cross-section frame is (e₁, e₂, t) with e₁ = (cos φ, 0, sin φ) in the plane and e₂ = ŷ,
//! right-handed (e₁ × e₂ = t). For a planar curve this frame is rotation-minimising (Bishop
//! 1975): sections do not twist, so the angle θ around the vessel means the same thing
//! everywhere. Where k < 0 the centre of curvature lies along +e₁ (the lesser curvature) and
//! the greater curvature along −e₁.

/// One piece of constant curvature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    /// Arc length at the piece's start (cm).
    pub s0: f64,
    pub length: f64,
    /// Heading at the start (rad).
    pub phi0: f64,
    /// Curvature dφ/ds (1/cm); 0 for a straight piece.
    pub k: f64,
    /// Position at the start (cm).
    pub c0: [f64; 3],
}

/// A planar centreline, pieces in order from the inlet (s = 0) to the outlet.
#[derive(Debug, Clone, PartialEq)]
pub struct Centreline {
    pub pieces: Vec<Piece>,
}

impl Centreline {
    /// Start at `c0` with heading `phi0` and append pieces given as (length, turn Δφ).
    pub fn from_turns(c0: [f64; 3], phi0: f64, turns: &[(f64, f64)]) -> Centreline {
        let mut pieces = Vec::with_capacity(turns.len());
        let (mut s, mut c, mut phi) = (0.0, c0, phi0);
        for &(len, dphi) in turns {
            let k = if len > 0.0 { dphi / len } else { 0.0 };
            let p = Piece { s0: s, length: len, phi0: phi, k, c0: c };
            c = p.position(s + len);
            phi += if len > 0.0 { dphi } else { 0.0 };
            s += len;
            pieces.push(p);
        }
        Centreline { pieces }
    }

    /// Total length (cm).
    pub fn length(&self) -> f64 {
        self.pieces.last().map(|p| p.s0 + p.length).unwrap_or(0.0)
    }

    fn piece(&self, s: f64) -> &Piece {
        let i = self.pieces.partition_point(|p| p.s0 + p.length < s);
        &self.pieces[i.min(self.pieces.len() - 1)]
    }

    pub fn position(&self, s: f64) -> [f64; 3] {
        self.piece(s).position(s)
    }

    pub fn heading(&self, s: f64) -> f64 {
        let p = self.piece(s);
        p.phi0 + p.k * (s - p.s0)
    }

    pub fn curvature(&self, s: f64) -> f64 {
        self.piece(s).k
    }

    /// (e₁, e₂, t) at s.
    pub fn frame(&self, s: f64) -> ([f64; 3], [f64; 3], [f64; 3]) {
        let phi = self.heading(s);
        let (sn, cs) = phi.sin_cos();
        ([cs, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, cs])
    }
}

impl Piece {
    pub fn position(&self, s: f64) -> [f64; 3] {
        let u = s - self.s0;
        let [x0, y0, z0] = self.c0;
        if self.k == 0.0 {
            let (sn, cs) = self.phi0.sin_cos();
            [x0 - u * sn, y0, z0 + u * cs]
        } else {
            let phi = self.phi0 + self.k * u;
            [x0 + (phi.cos() - self.phi0.cos()) / self.k, y0, z0 + (phi.sin() - self.phi0.sin()) / self.k]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tangent_is_the_derivative_of_position_and_pieces_join() {
        let c = Centreline::from_turns([0.0; 3], 1.2, &[(1.0, 0.0), (2.0, -0.9), (0.5, 0.0), (3.0, 0.4)]);
        for i in 1..70 {
            let s = i as f64 * 0.09;
            let e = 1e-5;
            let (a, b) = (c.position(s - e), c.position(s + e));
            let d = [(b[0] - a[0]) / (2.0 * e), (b[1] - a[1]) / (2.0 * e), (b[2] - a[2]) / (2.0 * e)];
            let t = c.frame(s).2;
            // Central difference: O(e²·k²) ≈ 1e-11 plus round-off ε/e ≈ 1e-11.
            for k in 0..3 {
                assert!((d[k] - t[k]).abs() < 1e-8, "s = {s}: dc/ds = {d:?}, t = {t:?}");
            }
        }
        // Continuity at the joints.
        for w in c.pieces.windows(2) {
            let end = w[0].position(w[1].s0);
            for k in 0..3 {
                assert!((end[k] - w[1].c0[k]).abs() < 1e-14);
            }
        }
        // Total turn: 1.2 − 0.9 + 0.4.
        assert!((c.heading(c.length()) - 0.7).abs() < 1e-14);
    }
}

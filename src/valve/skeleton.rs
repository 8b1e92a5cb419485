//! # The valve lattice and its skeleton
//!
//! (Design-based model, Kaiser et al. 2021 §2; docs/method.md, "The valve".)
//!
//! One periodic (j, k) lattice carries all three leaflets: j = 0…N−1 runs around the annulus
//! (θ_j = 2πj/N, counter-clockwise seen from +z, the downstream/aortic side), k = 0…k_max−1 runs
//! from the annulus (k = 0) to the free edge (k = k_max − 1), k_max = N/6 + 1. Node (j, k) has the
//! linear index j + N·k. Leaflet m ∈ {0, 1, 2} owns the columns strictly between the commissure
//! columns j = m·N/3 and j = (m+1)·N/3. The parameter spacing is du = 1/N in both directions.
//!
//! ```text
//!   k = k_max−1  ·  ·  ·  ·  ·  ·  ·  ·  ·   free edge (Neumann in the loaded solve)
//!        ⋮       |  ·  ·  ·  |  ·  ·  ·  |
//!   k = 1        |  ·  ·  ·  |  ·  ·  ·  |   "|" = commissure column (Dirichlet, all k)
//!   k = 0        o  o  o  o  o  o  o  o  o   annulus row (Dirichlet)
//!              j=0        N/3        2N/3 …  (periodic in j)
//! ```
//!
//! Skeleton (all in cm, valve frame: axis +z, cusp nadirs at z = 0):
//! - annulus: (r cos θ, r sin θ, h₁·8|s − ½|³), s ∈ [0, 1] the fraction across the cusp;
//! - commissure column j = m·N/3: the vertical post at radius r from z = h₁ to z = h₁ + h_c,
//!   linear in k;
//! - initial free edge: two straight segments per leaflet from each commissure tip to the
//!   centre (0, 0, z_c), z_c = ℓ + ½(h₁ + h_c − ℓ), ℓ = 2πr/6; interior rows linear in k.
//!
//! r = 1.25 cm, h₁ = 0.9 r, h_c = 0.5 r (docs/method.md, "The valve": skeleton).

use super::error::ValveError;

/// Annulus (and commissure) radius r (cm), a 25 mm valve.
pub const RADIUS: f64 = 1.25;
/// Height of the lowest commissure attachment above the nadirs, h₁ = 0.9 r (cm).
pub const H1: f64 = 0.9 * RADIUS;
/// Length of the commissure attachment (the post), h_c = 0.5 r (cm).
pub const HC: f64 = 0.5 * RADIUS;
/// Height of the commissure tips, h₁ + h_c = 1.75 cm.
pub const TIP_HEIGHT: f64 = H1 + HC;

/// The (j, k) lattice of one leaflet layer; see the module doc for the numbering.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lattice {
    /// Points around the annulus N (a multiple of 3 with N/3 a power of two).
    pub n: usize,
    /// Columns per leaflet N/3 (commissure to commissure).
    pub n_each: usize,
    /// Rows k_max = N/6 + 1 (annulus to free edge).
    pub kmax: usize,
}

impl Lattice {
    /// Smallest supported N: N/3 = 4 (k_max = 3) is the coarsest lattice with an interior row.
    pub const MIN_N: usize = 12;
    /// Largest supported N (N = 3·2¹²; beyond it the sparse solve needs tens of GiB).
    pub const MAX_N: usize = 12288;

    pub fn new(n: usize) -> Result<Lattice, ValveError> {
        let ok = n % 3 == 0 && (n / 3).is_power_of_two() && (Self::MIN_N..=Self::MAX_N).contains(&n);
        if !ok {
            return Err(ValveError::BadResolution { n, valid: valid_n_list() });
        }
        Ok(Lattice { n, n_each: n / 3, kmax: n / 6 + 1 })
    }

    /// Points per layer, N·k_max.
    pub fn nodes(&self) -> usize {
        self.n * self.kmax
    }

    /// Linear index of node (j, k).
    #[inline(always)]
    pub fn idx(&self, j: usize, k: usize) -> usize {
        j + self.n * k
    }

    /// (j, k) of a linear index.
    #[inline(always)]
    pub fn jk(&self, i: usize) -> (usize, usize) {
        (i % self.n, i / self.n)
    }

    #[inline(always)]
    pub fn jp(&self, j: usize) -> usize {
        (j + 1) % self.n
    }

    #[inline(always)]
    pub fn jm(&self, j: usize) -> usize {
        (j + self.n - 1) % self.n
    }

    /// Parameter spacing du = 1/N.
    pub fn du(&self) -> f64 {
        1.0 / self.n as f64
    }

    pub fn is_commissure(&self, j: usize) -> bool {
        j % self.n_each == 0
    }

    /// The leaflet owning column j (None on a commissure column).
    pub fn leaflet(&self, j: usize) -> Option<usize> {
        if self.is_commissure(j) {
            None
        } else {
            Some(j / self.n_each)
        }
    }

    /// Annulus row and commissure columns: the Dirichlet nodes of every solve.
    pub fn is_boundary(&self, j: usize, k: usize) -> bool {
        k == 0 || self.is_commissure(j)
    }

    /// The fraction s ∈ [0, 1) of column j across its cusp (0 at the commissure below it).
    pub fn s(&self, j: usize) -> f64 {
        (j % self.n_each) as f64 / self.n_each as f64
    }

    /// Angle θ_j = 2πj/N of column j.
    pub fn theta(&self, j: usize) -> f64 {
        std::f64::consts::TAU * j as f64 / self.n as f64
    }

    /// Structure spacing around the annulus, ds = 2πr/N (cm).
    pub fn ds(&self) -> f64 {
        std::f64::consts::TAU * RADIUS / self.n as f64
    }
}

/// The valid N up to [`Lattice::MAX_N`], for error messages.
pub fn valid_n_list() -> String {
    let mut v = Vec::new();
    let mut n = Lattice::MIN_N;
    while n <= Lattice::MAX_N {
        v.push(n.to_string());
        n *= 2;
    }
    v.join(", ")
}

/// N for a fluid spacing Δx: the smallest admissible N with ds = 2πr/N ≤ Δx/2
/// (N = 192 at Δx = 0.1 cm, 384 at 0.05 cm).
pub fn n_for_dx(dx: f64) -> Result<usize, ValveError> {
    if !(dx.is_finite() && dx > 0.0) {
        return Err(ValveError::BadParameter { name: "dx", value: dx, valid: "a finite fluid spacing > 0 cm".into() });
    }
    let need = std::f64::consts::TAU * RADIUS / (0.5 * dx);
    let mut n = Lattice::MIN_N;
    while (n as f64) < need - 1e-9 {
        n *= 2;
        if n > Lattice::MAX_N {
            return Err(ValveError::BadParameter {
                name: "dx",
                value: dx,
                valid: format!(
                    "dx ≥ {:.5} cm (N = {} is the largest supported lattice)",
                    2.0 * std::f64::consts::TAU * RADIUS / Lattice::MAX_N as f64,
                    Lattice::MAX_N
                ),
            });
        }
    }
    Ok(n)
}

/// Annulus height z(s) = h₁·8|s − ½|³ at fraction s across a cusp.
pub fn annulus_height(s: f64) -> f64 {
    H1 * 8.0 * (s - 0.5).abs().powi(3)
}

/// Position of boundary node (j, k): annulus row or commissure post.
pub fn boundary_position(lat: &Lattice, j: usize, k: usize) -> [f64; 3] {
    let th = lat.theta(j);
    let z = if lat.is_commissure(j) { H1 + HC * k as f64 / (lat.kmax - 1) as f64 } else { annulus_height(lat.s(j)) };
    [RADIUS * th.cos(), RADIUS * th.sin(), z]
}

/// Commissure tip m (0, 1, 2) at θ = 2πm/3, z = h₁ + h_c.
pub fn commissure_tip(lat: &Lattice, m: usize) -> [f64; 3] {
    boundary_position(lat, (m % 3) * lat.n_each, lat.kmax - 1)
}

/// The skeleton initial guess for the loaded solve (see the module doc).
pub fn initial_guess(lat: &Lattice) -> Vec<[f64; 3]> {
    let ell = std::f64::consts::TAU * RADIUS / 6.0;
    let zc = ell + 0.5 * (TIP_HEIGHT - ell);
    let centre = [0.0, 0.0, zc];
    let mut x = vec![[0.0; 3]; lat.nodes()];
    let kf = lat.kmax - 1;
    for j in 0..lat.n {
        if lat.is_commissure(j) {
            for k in 0..lat.kmax {
                x[lat.idx(j, k)] = boundary_position(lat, j, k);
            }
            continue;
        }
        let m = j / lat.n_each;
        let s = lat.s(j);
        let free = if s <= 0.5 {
            lerp(commissure_tip(lat, m), centre, 2.0 * s)
        } else {
            lerp(centre, commissure_tip(lat, m + 1), 2.0 * s - 1.0)
        };
        let ann = boundary_position(lat, j, 0);
        for k in 0..lat.kmax {
            x[lat.idx(j, k)] = lerp(ann, free, k as f64 / kf as f64);
        }
    }
    x
}

/// The leaflet links of one layer: circumferential (j, k)–(j+1, k) for k ≥ 1 (each fibre runs
/// leaflet → commissure node → leaflet), radial (j, k)–(j, k+1) off the commissure columns.
/// No link joins two boundary nodes.
pub fn link_topology(lat: &Lattice) -> Vec<(usize, usize, crate::structure::Family)> {
    use crate::structure::Family;
    let mut v = Vec::with_capacity(2 * lat.nodes());
    for k in 1..lat.kmax {
        for j in 0..lat.n {
            v.push((lat.idx(j, k), lat.idx(lat.jp(j), k), Family::Circumferential));
        }
    }
    for k in 0..lat.kmax - 1 {
        for j in 0..lat.n {
            if !lat.is_commissure(j) {
                v.push((lat.idx(j, k), lat.idx(j, k + 1), Family::Radial));
            }
        }
    }
    v
}

pub(crate) fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])]
}

#[cfg(test)]
mod tests {
    use super::*;

    // The resolution rule (N = 192 at Δx = 0.1, 384 at 0.05).
    #[test]
    fn n_from_dx_matches_the_paper() {
        assert_eq!(n_for_dx(0.1).unwrap(), 192);
        assert_eq!(n_for_dx(0.05).unwrap(), 384);
        assert_eq!(n_for_dx(0.075).unwrap(), 384);
        assert!(n_for_dx(0.0).is_err());
        assert!(n_for_dx(f64::NAN).is_err());
    }

    #[test]
    fn lattice_rejects_bad_n_and_names_valid_ones() {
        for n in [0, 6, 100, 144, 190] {
            let e = Lattice::new(n).unwrap_err().to_string();
            assert!(e.contains("192") && e.contains(&n.to_string()), "{e}");
        }
        let l = Lattice::new(192).unwrap();
        assert_eq!((l.n_each, l.kmax, l.nodes()), (64, 33, 6336));
        let l = Lattice::new(384).unwrap();
        assert_eq!((l.n_each, l.kmax, l.nodes()), (128, 65, 24960));
    }

    #[test]
    fn skeleton_meets_its_boundary() {
        let l = Lattice::new(48).unwrap();
        let x = initial_guess(&l);
        // nadir of cusp 0 at z = 0 exactly, commissure tips at 1.75 cm.
        assert_eq!(x[l.idx(l.n_each / 2, 0)][2], 0.0);
        for m in 0..3 {
            let t = commissure_tip(&l, m);
            assert!((t[2] - 1.75).abs() < 1e-15);
            // the annulus meets the post at h₁ (|s − ½| = ½ gives h₁ exactly)
            assert!((x[l.idx(m * l.n_each, 0)][2] - H1).abs() < 1e-15);
        }
    }
}

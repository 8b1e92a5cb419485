//! # Reference configuration and constitutive law
//!
//! (Kaiser et al. 2021 §2.3; docs/method.md, "The valve": material.)
//!
//! The loaded strains are prescribed, ε*_circ = 0.15 and ε*_rad = 0.54. For each link with
//! loaded length L and loaded tension t (dyn) from the closed equilibrium:
//!
//! ```text
//!   R = L/(1 + ε*),     κ = t/(e^{λε*} − 1),     so   κ(e^{λ(L/R − 1)} − 1) = t   exactly,
//! ```
//!
//! with the exponential law F(E) = κ(e^{λE} − 1) for E > 0 and 0 for E ≤ 0, E = L/R − 1,
//! λ_circ = 57.4565, λ_rad = 22.3972 (May-Newman et al. 2009 fits).
//!
//! ## Tangent modulus (our definition)
//!
//! A circumferential link stands for a strip of the membrane whose width is the local radial
//! spacing w = du·|X_v| (and a radial link for w = du·|X_u|), both taken in the loaded
//! configuration by central differences (one-sided at the annulus and free edge) and averaged
//! over the link's two end nodes. With thickness h = 0.044 cm, the membrane stress is
//! σ = F/(w·h) and the tangent modulus at the loaded strain is
//!
//! ```text
//!   dσ/dE = κλ e^{λε*}/(w·h)    (dyn/cm²).
//! ```

use crate::structure::Family;

use super::skeleton::{link_topology, Lattice};
use super::ValveSpec;

/// One leaflet link with its reference state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefLink {
    pub a: usize,
    pub b: usize,
    pub family: Family,
    /// Rest length R (cm).
    pub rest: f64,
    /// κ (dyn).
    pub kappa: f64,
    /// λ.
    pub rate: f64,
    /// Prescribed loaded strain ε*.
    pub strain: f64,
}

impl RefLink {
    /// F(L) = κ(e^{λ(L/R−1)} − 1), 0 in compression (dyn).
    pub fn force(&self, len: f64) -> f64 {
        let e = len / self.rest - 1.0;
        if e <= 0.0 {
            0.0
        } else {
            self.kappa * ((self.rate * e).exp() - 1.0)
        }
    }
}

/// The leaflet material: one [`RefLink`] per link of one layer.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    pub links: Vec<RefLink>,
}

/// Summary statistics of the tangent moduli of one family (dyn/cm²).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ModulusStats {
    pub min: f64,
    pub mean: f64,
    pub max: f64,
    /// At the belly: the centre column of leaflet 0 (s = ½), middle row.
    pub belly: f64,
    pub count: usize,
}

impl Material {
    /// R and κ per link from the loaded positions and tensions.
    pub fn from_loaded(lat: &Lattice, spec: &ValveSpec, x: &[[f64; 3]], tension: &[f64]) -> Material {
        let links = link_topology(lat)
            .into_iter()
            .zip(tension.iter())
            .map(|((a, b, family), &t)| {
                let (strain, rate) = match family {
                    Family::Circumferential => (spec.strain_circ, spec.rate_circ),
                    _ => (spec.strain_rad, spec.rate_rad),
                };
                let l = dist(x[a], x[b]);
                RefLink { a, b, family, rest: l / (1.0 + strain), kappa: t / ((rate * strain).exp() - 1.0), rate, strain }
            })
            .collect();
        Material { links }
    }

    /// Per-link tangent modulus dσ/dE at the loaded strain (module doc), same order as `links`.
    pub fn tangent_moduli(&self, lat: &Lattice, x: &[[f64; 3]], thickness: f64) -> Vec<f64> {
        let du = lat.du();
        let xu = |i: usize| -> f64 {
            let (j, k) = lat.jk(i);
            dist(x[lat.idx(lat.jp(j), k)], x[lat.idx(lat.jm(j), k)]) / (2.0 * du)
        };
        let xv = |i: usize| -> f64 {
            let (j, k) = lat.jk(i);
            let (kp, km) = if k == 0 {
                (1, 0)
            } else if k == lat.kmax - 1 {
                (k, k - 1)
            } else {
                (k + 1, k - 1)
            };
            dist(x[lat.idx(j, kp)], x[lat.idx(j, km)]) / ((kp - km) as f64 * du)
        };
        self.links
            .iter()
            .map(|l| {
                let w = match l.family {
                    Family::Circumferential => 0.5 * du * (xv(l.a) + xv(l.b)),
                    _ => 0.5 * du * (xu(l.a) + xu(l.b)),
                };
                l.kappa * l.rate * (l.rate * l.strain).exp() / (w * thickness)
            })
            .collect()
    }

    /// min / mean / max / belly of the tangent moduli of one family.
    pub fn modulus_stats(&self, lat: &Lattice, x: &[[f64; 3]], thickness: f64, family: Family) -> ModulusStats {
        let m = self.tangent_moduli(lat, x, thickness);
        let (jb, kb) = (lat.n_each / 2, (lat.kmax - 1) / 2);
        let belly_node = lat.idx(jb, kb);
        let mut s = ModulusStats { min: f64::INFINITY, max: f64::NEG_INFINITY, ..Default::default() };
        let mut sum = 0.0;
        let mut belly = Vec::new();
        for (l, e) in self.links.iter().zip(m.iter()) {
            if l.family != family {
                continue;
            }
            s.min = s.min.min(*e);
            s.max = s.max.max(*e);
            sum += e;
            s.count += 1;
            // the links leaving the belly node along +j (circ) or +k (radial), and the ones arriving
            if l.a == belly_node || l.b == belly_node {
                belly.push(*e);
            }
        }
        s.mean = sum / s.count.max(1) as f64;
        s.belly = belly.iter().sum::<f64>() / belly.len().max(1) as f64;
        s
    }
}

pub(crate) fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

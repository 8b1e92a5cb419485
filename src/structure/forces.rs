//! # Forces of the Lagrangian elements
//!
//! Two-point elements between points a and b, with d = X_b − X_a, L = |d|, e = d/L, exert
//! F_a = t(L)·e on a and F_b = −F_a on b, where the tension t is
//!
//! ```text
//! link   (FibreLaw::Exponential)  t = κ (e^{λE} − 1) for E = L/R − 1 > 0,  t = 0 for E ≤ 0
//! spring (linear)                 t = k (L − R)
//! ```
//!
//! and a target point feels F = −k (X − X_target). Each is the negative gradient of a stored
//! energy W (a test checks F = −∂W/∂X by finite differences):
//!
//! ```text
//! link    W = κ R [ (e^{λE} − 1)/λ − E ]   (E > 0; 0 otherwise)
//! spring  W = k (L − R)² / 2
//! target  W = k |X − X_target|² / 2
//! ```
//!
//! Tangent stiffness (∂F_a/∂X_b) of a two-point element, used by the stability estimate:
//! K_e = t′(L) e eᵀ + (t/L)(I − e eᵀ), with t′ = κλ e^{λE}/R for a stretched link and k for a
//! spring; ∂F_a/∂X_a = −K_e. Its eigenvalues are t′ (along e) and t/L (twice, across e).
//!
//! ## Assembly
//! [`ForceModel`] holds every element of a list of structures with indices into one global
//! point array (structure s owns the points `offset(s)..offset(s+1)`) and a point → element
//! adjacency (CSR). [`ForceModel::forces`] first evaluates every element's force vector in
//! parallel into caller-owned scratch, then sums per point in parallel: race-free, no atomics,
//! and the result does not depend on the number of threads.
//!
//! Degenerate geometry: a link or spring of zero length with R > 0 exerts no force (its
//! direction is undefined); a link with L = 0 has E = −1 and exerts none anyway.

use super::{Bend, Link, Spring, Structure, Target};
use crate::geometry::{norm, sub};
use rayon::prelude::*;

/// An invalid structure, naming the structure, the element and what would be valid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StructureError {
    #[error("structure `{structure}`: {kind} {element} refers to point {index}, but the structure has {points} points (valid: 0..{points})")]
    PointOutOfRange { structure: String, kind: &'static str, element: usize, index: u32, points: usize },
    #[error("structure `{structure}`: {kind} {element} has {name} = {value}; valid: {valid}")]
    BadParameter { structure: String, kind: &'static str, element: usize, name: &'static str, value: f64, valid: &'static str },
    #[error("structure `{structure}`: point {point} is at {position:?} (not finite)")]
    NonFinitePoint { structure: String, point: usize, position: [f64; 3] },
    #[error("{what}: {got} points given, the model has {want}")]
    LengthMismatch { what: &'static str, got: usize, want: usize },
}

/// The constitutive law of a link (one name per law; the paper's valve uses the exponential).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FibreLaw {
    /// t = κ (e^{λE} − 1), E = L/R − 1, zero in compression.
    Exponential,
}

/// Tension t (dyn) and its derivative dt/dL (dyn/cm) of a link at length `l`.
#[inline(always)]
pub fn link_tension(link: &Link, l: f64) -> (f64, f64) {
    let e = l / link.rest_length - 1.0;
    if e <= 0.0 {
        (0.0, 0.0)
    } else {
        let x = (link.rate * e).exp();
        (link.kappa * (x - 1.0), link.kappa * link.rate * x / link.rest_length)
    }
}

/// Stored energy (erg) of a link at length `l`.
pub fn link_energy(link: &Link, l: f64) -> f64 {
    let e = l / link.rest_length - 1.0;
    if e <= 0.0 {
        0.0
    } else {
        link.kappa * link.rest_length * (((link.rate * e).exp() - 1.0) / link.rate - e)
    }
}

/// Tension t (dyn) and dt/dL (dyn/cm) of a spring at length `l`.
#[inline(always)]
pub fn spring_tension(s: &Spring, l: f64) -> (f64, f64) {
    (s.stiffness * (l - s.rest_length), s.stiffness)
}

/// t/L times d for a two-point element with tension function `t(L)`; zero when L = 0 unless the
/// element has zero rest length (then t/L is finite: the linear spring with R = 0 gives k).
#[inline(always)]
fn two_point_force(d: [f64; 3], t_over_l: f64) -> [f64; 3] {
    [t_over_l * d[0], t_over_l * d[1], t_over_l * d[2]]
}

/// The tangent block K_e = ∂F_a/∂X_b of a two-point element with tension `t` and derivative
/// `dt` at direction `d` (see the module header).
pub fn two_point_tangent(d: [f64; 3], t: f64, dt: f64) -> [[f64; 3]; 3] {
    let l = norm(d);
    let mut k = [[0.0; 3]; 3];
    if l == 0.0 {
        return k;
    }
    let e = [d[0] / l, d[1] / l, d[2] / l];
    for i in 0..3 {
        for j in 0..3 {
            let eij = e[i] * e[j];
            k[i][j] = dt * eij + (t / l) * ((i == j) as u8 as f64 - eij);
        }
    }
    k
}

/// Every element of a set of structures, addressed into one global point array.
#[derive(Clone, Default)]
pub struct ForceModel {
    n_points: usize,
    /// Structure s owns points offsets[s]..offsets[s+1].
    offsets: Vec<usize>,
    names: Vec<String>,
    links: Vec<Link>,
    springs: Vec<Spring>,
    targets: Vec<Target>,
    /// CSR adjacency: for point p, entries adj[adj_start[p]..adj_start[p+1]], each an element
    /// index into [links, springs, targets] with the top bit set when the point is the element's
    /// `b` end (force sign −).
    adj_start: Vec<u32>,
    adj: Vec<u32>,
    bends: Vec<Bend>,
    /// CSR adjacency of the bends: for point p, entries bend_adj[bend_adj_start[p]..], each
    /// (bend index << 2) | role, role 0, 1, 2 for the bend's a, b, c (coefficient 1, −2, 1).
    bend_adj_start: Vec<u32>,
    bend_adj: Vec<u32>,
}

/// Coefficient of the point in role r (a, b, c) in D = X_a − 2X_b + X_c.
const BEND_COEFF: [f64; 3] = [1.0, -2.0, 1.0];

/// As the derived form, with the bends only when there are any (so a model without bends
/// prints, and fingerprints, as it did before bends existed).
impl std::fmt::Debug for ForceModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut d = f.debug_struct("ForceModel");
        d.field("n_points", &self.n_points)
            .field("offsets", &self.offsets)
            .field("names", &self.names)
            .field("links", &self.links)
            .field("springs", &self.springs)
            .field("targets", &self.targets)
            .field("adj_start", &self.adj_start)
            .field("adj", &self.adj);
        if !self.bends.is_empty() {
            d.field("bends", &self.bends);
        }
        d.finish()
    }
}

const SIGN_BIT: u32 = 1 << 31;

/// Caller-owned scratch of [`ForceModel::forces`].
#[derive(Debug, Clone, Default)]
pub struct ForceScratch {
    element_force: Vec<[f64; 3]>,
    /// k(D − D₀) (or k·δD) per bend.
    bend_force: Vec<[f64; 3]>,
}

impl ForceModel {
    /// Collects and checks the elements of `structures` (indices in range, rest lengths > 0 for
    /// links and ≥ 0 for springs, finite non-negative stiffnesses, finite positions).
    pub fn new(structures: &[Structure]) -> Result<ForceModel, StructureError> {
        let mut m = ForceModel::default();
        m.offsets.push(0);
        for s in structures {
            let off = m.n_points as u32;
            let np = s.points.len();
            let name = || s.name.clone();
            if let Some((p, x)) = s.points.iter().enumerate().find(|(_, x)| !x.iter().all(|v| v.is_finite())) {
                return Err(StructureError::NonFinitePoint { structure: name(), point: p, position: *x });
            }
            let check_index = |kind, e, i: u32| {
                if (i as usize) < np {
                    Ok(i + off)
                } else {
                    Err(StructureError::PointOutOfRange { structure: name(), kind, element: e, index: i, points: np })
                }
            };
            let bad = |kind, e, name: &'static str, value: f64, valid| StructureError::BadParameter { structure: s.name.clone(), kind, element: e, name, value, valid };
            for (e, l) in s.links.iter().enumerate() {
                let (a, b) = (check_index("link", e, l.a)?, check_index("link", e, l.b)?);
                if !(l.rest_length > 0.0 && l.rest_length.is_finite()) {
                    return Err(bad("link", e, "rest_length", l.rest_length, "finite and > 0 cm"));
                }
                if !(l.kappa >= 0.0 && l.kappa.is_finite()) {
                    return Err(bad("link", e, "kappa", l.kappa, "finite and ≥ 0 dyn"));
                }
                if !(l.rate > 0.0 && l.rate.is_finite()) {
                    return Err(bad("link", e, "rate", l.rate, "finite and > 0"));
                }
                m.links.push(Link { a, b, ..*l });
            }
            for (e, sp) in s.springs.iter().enumerate() {
                let (a, b) = (check_index("spring", e, sp.a)?, check_index("spring", e, sp.b)?);
                if !(sp.rest_length >= 0.0 && sp.rest_length.is_finite()) {
                    return Err(bad("spring", e, "rest_length", sp.rest_length, "finite and ≥ 0 cm"));
                }
                if !(sp.stiffness >= 0.0 && sp.stiffness.is_finite()) {
                    return Err(bad("spring", e, "stiffness", sp.stiffness, "finite and ≥ 0 dyn/cm"));
                }
                m.springs.push(Spring { a, b, ..*sp });
            }
            for (e, t) in s.targets.iter().enumerate() {
                let p = check_index("target", e, t.point)?;
                if !(t.stiffness >= 0.0 && t.stiffness.is_finite()) {
                    return Err(bad("target", e, "stiffness", t.stiffness, "finite and ≥ 0 dyn/cm"));
                }
                if let Some(v) = t.position.iter().find(|v| !v.is_finite()) {
                    return Err(bad("target", e, "position", *v, "finite (cm)"));
                }
                m.targets.push(Target { point: p, ..*t });
            }
            for (e, bd) in s.bends.iter().enumerate() {
                let (a, b, c) = (check_index("bend", e, bd.a)?, check_index("bend", e, bd.b)?, check_index("bend", e, bd.c)?);
                if a == b || b == c || a == c {
                    return Err(bad("bend", e, "distinct points", b as f64, "three different points a, b, c"));
                }
                if !(bd.stiffness >= 0.0 && bd.stiffness.is_finite()) {
                    return Err(bad("bend", e, "stiffness", bd.stiffness, "finite and ≥ 0 dyn/cm"));
                }
                if let Some(v) = bd.rest.iter().find(|v| !v.is_finite()) {
                    return Err(bad("bend", e, "rest", *v, "finite (cm)"));
                }
                m.bends.push(Bend { a, b, c, ..*bd });
            }
            m.n_points += np;
            m.offsets.push(m.n_points);
            m.names.push(s.name.clone());
        }
        m.build_adjacency();
        Ok(m)
    }

    fn build_adjacency(&mut self) {
        let n = self.n_points;
        let mut count = vec![0u32; n + 1];
        let nl = self.links.len() as u32;
        let ns = self.springs.len() as u32;
        let mut ends: Vec<(u32, u32)> = Vec::with_capacity(2 * (self.links.len() + self.springs.len()) + self.targets.len());
        for (e, l) in self.links.iter().enumerate() {
            ends.push((l.a, e as u32));
            ends.push((l.b, e as u32 | SIGN_BIT));
        }
        for (e, s) in self.springs.iter().enumerate() {
            ends.push((s.a, nl + e as u32));
            ends.push((s.b, (nl + e as u32) | SIGN_BIT));
        }
        for (e, t) in self.targets.iter().enumerate() {
            ends.push((t.point, nl + ns + e as u32));
        }
        for &(p, _) in &ends {
            count[p as usize + 1] += 1;
        }
        for p in 0..n {
            count[p + 1] += count[p];
        }
        let mut next = count.clone();
        let mut adj = vec![0u32; ends.len()];
        for &(p, e) in &ends {
            adj[next[p as usize] as usize] = e;
            next[p as usize] += 1;
        }
        self.adj_start = count;
        self.adj = adj;
        let mut count = vec![0u32; n + 1];
        for bd in &self.bends {
            for p in [bd.a, bd.b, bd.c] {
                count[p as usize + 1] += 1;
            }
        }
        for p in 0..n {
            count[p + 1] += count[p];
        }
        let mut next = count.clone();
        let mut adj = vec![0u32; 3 * self.bends.len()];
        for (e, bd) in self.bends.iter().enumerate() {
            for (r, p) in [bd.a, bd.b, bd.c].into_iter().enumerate() {
                adj[next[p as usize] as usize] = (e as u32) << 2 | r as u32;
                next[p as usize] += 1;
            }
        }
        self.bend_adj_start = count;
        self.bend_adj = adj;
    }

    /// k(D(x) − D₀) per bend into `out` (`rest`: subtract D₀; false for a differential).
    fn bend_terms(&self, x: &[[f64; 3]], rest: bool, out: &mut Vec<[f64; 3]>) {
        out.resize(self.bends.len(), [0.0; 3]);
        out.par_iter_mut().zip(self.bends.par_iter()).with_min_len(512).for_each(|(f, bd)| {
            let (a, b, c) = (x[bd.a as usize], x[bd.b as usize], x[bd.c as usize]);
            *f = [0, 1, 2].map(|i| bd.stiffness * (a[i] - 2.0 * b[i] + c[i] - if rest { bd.rest[i] } else { 0.0 }));
        });
    }

    /// Adds −c_r·k(D − D₀) of every bend at point `p` to `f` (force = −∂E/∂X_p).
    #[inline(always)]
    fn add_bends(&self, p: usize, terms: &[[f64; 3]], f: &mut [f64; 3]) {
        for &e in &self.bend_adj[self.bend_adj_start[p] as usize..self.bend_adj_start[p + 1] as usize] {
            let g = terms[(e >> 2) as usize];
            let c = BEND_COEFF[(e & 3) as usize];
            for i in 0..3 {
                f[i] -= c * g[i];
            }
        }
    }

    pub fn n_points(&self) -> usize {
        self.n_points
    }

    /// Global point range of structure `s`.
    pub fn range(&self, s: usize) -> std::ops::Range<usize> {
        self.offsets[s]..self.offsets[s + 1]
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn links(&self) -> &[Link] {
        &self.links
    }

    pub fn springs(&self) -> &[Spring] {
        &self.springs
    }

    pub fn targets(&self) -> &[Target] {
        &self.targets
    }

    pub fn bends(&self) -> &[Bend] {
        &self.bends
    }

    /// Mutable targets (e.g. to move target positions with a prescribed motion).
    pub fn targets_mut(&mut self) -> &mut [Target] {
        &mut self.targets
    }

    /// Every stiffness of `base` (link κ, spring and target k) times `factor`, into this model,
    /// which must have `base`'s elements (a copy of it, possibly with moved targets): a
    /// prescribed stiffening or softening in time that is set, not accumulated, so applying it
    /// twice for the same time gives the same bits. `factor` must be finite and ≥ 0.
    pub fn set_stiffness_scaled(&mut self, base: &ForceModel, factor: f64) -> Result<(), StructureError> {
        let name = || self.names.first().cloned().unwrap_or_default();
        if !(factor.is_finite() && factor >= 0.0) {
            return Err(StructureError::BadParameter { structure: name(), kind: "model", element: 0, name: "stiffness factor", value: factor, valid: "finite and ≥ 0" });
        }
        if (base.links.len(), base.springs.len(), base.targets.len(), base.bends.len()) != (self.links.len(), self.springs.len(), self.targets.len(), self.bends.len()) {
            let got = (base.links.len() + base.springs.len() + base.targets.len() + base.bends.len()) as f64;
            return Err(StructureError::BadParameter { structure: name(), kind: "model", element: 0, name: "element count of the base model", value: got, valid: "the links, springs and targets of this model (a copy of it)" });
        }
        for (l, b) in self.links.iter_mut().zip(&base.links) {
            l.kappa = b.kappa * factor;
        }
        for (s, b) in self.springs.iter_mut().zip(&base.springs) {
            s.stiffness = b.stiffness * factor;
        }
        for (t, b) in self.targets.iter_mut().zip(&base.targets) {
            t.stiffness = b.stiffness * factor;
        }
        for (t, b) in self.bends.iter_mut().zip(&base.bends) {
            t.stiffness = b.stiffness * factor;
        }
        Ok(())
    }

    fn check_len(&self, what: &'static str, got: usize) -> Result<(), StructureError> {
        if got == self.n_points {
            Ok(())
        } else {
            Err(StructureError::LengthMismatch { what, got, want: self.n_points })
        }
    }

    /// Force on every point (dyn) at positions `x` (cm), into `out`. Parallel, no allocation
    /// once `scratch` has grown.
    pub fn forces(&self, x: &[[f64; 3]], scratch: &mut ForceScratch, out: &mut [[f64; 3]]) -> Result<(), StructureError> {
        self.check_len("positions", x.len())?;
        self.check_len("forces", out.len())?;
        let nl = self.links.len();
        let ns = self.springs.len();
        let ef = &mut scratch.element_force;
        ef.resize(nl + ns + self.targets.len(), [0.0; 3]);
        let (fl, rest) = ef.split_at_mut(nl);
        let (fs, ft) = rest.split_at_mut(ns);
        fl.par_iter_mut().zip(self.links.par_iter()).with_min_len(512).for_each(|(f, l)| {
            let d = sub(x[l.b as usize], x[l.a as usize]);
            let len = norm(d);
            let (t, _) = link_tension(l, len);
            *f = if t == 0.0 { [0.0; 3] } else { two_point_force(d, t / len) };
        });
        fs.par_iter_mut().zip(self.springs.par_iter()).with_min_len(512).for_each(|(f, s)| {
            let d = sub(x[s.b as usize], x[s.a as usize]);
            let len = norm(d);
            let t_over_l = if s.rest_length == 0.0 {
                s.stiffness
            } else if len == 0.0 {
                0.0
            } else {
                s.stiffness * (1.0 - s.rest_length / len)
            };
            *f = two_point_force(d, t_over_l);
        });
        ft.par_iter_mut().zip(self.targets.par_iter()).with_min_len(512).for_each(|(f, t)| {
            let d = sub(t.position, x[t.point as usize]);
            *f = [t.stiffness * d[0], t.stiffness * d[1], t.stiffness * d[2]];
        });
        self.bend_terms(x, true, &mut scratch.bend_force);
        let ef = &*ef;
        let bf = &scratch.bend_force[..];
        out.par_iter_mut().enumerate().with_min_len(512).for_each(|(p, o)| {
            let mut f = [0.0; 3];
            for &e in &self.adj[self.adj_start[p] as usize..self.adj_start[p + 1] as usize] {
                let g = ef[(e & !SIGN_BIT) as usize];
                if e & SIGN_BIT == 0 {
                    f[0] += g[0];
                    f[1] += g[1];
                    f[2] += g[2];
                } else {
                    f[0] -= g[0];
                    f[1] -= g[1];
                    f[2] -= g[2];
                }
            }
            self.add_bends(p, bf, &mut f);
            *o = f;
        });
        Ok(())
    }

    /// The force differential δF = (∂F/∂X)·v = −K v at positions `x` for displacements `v`
    /// (dyn per cm of `v`), into `out`: each two-point element contributes K_e (v_b − v_a) to
    /// its `a` end and the negative to its `b` end, each target −k v. Parallel, like
    /// [`ForceModel::forces`].
    pub fn force_differential(&self, x: &[[f64; 3]], v: &[[f64; 3]], scratch: &mut ForceScratch, out: &mut [[f64; 3]]) -> Result<(), StructureError> {
        self.check_len("positions", x.len())?;
        self.check_len("displacements", v.len())?;
        self.check_len("force differentials", out.len())?;
        let nl = self.links.len();
        let ns = self.springs.len();
        let ef = &mut scratch.element_force;
        ef.resize(nl + ns + self.targets.len(), [0.0; 3]);
        let (fl, rest) = ef.split_at_mut(nl);
        let (fs, ft) = rest.split_at_mut(ns);
        let apply = |a: u32, b: u32, t: f64, dt: f64| {
            let d = sub(x[b as usize], x[a as usize]);
            let k = two_point_tangent(d, t, dt);
            let dv = sub(v[b as usize], v[a as usize]);
            [0, 1, 2].map(|i| k[i][0] * dv[0] + k[i][1] * dv[1] + k[i][2] * dv[2])
        };
        fl.par_iter_mut().zip(self.links.par_iter()).with_min_len(512).for_each(|(f, l)| {
            let (t, dt) = link_tension(l, norm(sub(x[l.b as usize], x[l.a as usize])));
            *f = apply(l.a, l.b, t, dt);
        });
        fs.par_iter_mut().zip(self.springs.par_iter()).with_min_len(512).for_each(|(f, s)| {
            let (t, dt) = spring_tension(s, norm(sub(x[s.b as usize], x[s.a as usize])));
            *f = apply(s.a, s.b, t, dt);
        });
        ft.par_iter_mut().zip(self.targets.par_iter()).with_min_len(512).for_each(|(f, t)| {
            let d = v[t.point as usize];
            *f = [-t.stiffness * d[0], -t.stiffness * d[1], -t.stiffness * d[2]];
        });
        self.bend_terms(v, false, &mut scratch.bend_force);
        let ef = &*ef;
        let bf = &scratch.bend_force[..];
        out.par_iter_mut().enumerate().with_min_len(512).for_each(|(p, o)| {
            let mut f = [0.0; 3];
            for &e in &self.adj[self.adj_start[p] as usize..self.adj_start[p + 1] as usize] {
                let g = ef[(e & !SIGN_BIT) as usize];
                let sign = if e & SIGN_BIT == 0 { 1.0 } else { -1.0 };
                for i in 0..3 {
                    f[i] += sign * g[i];
                }
            }
            self.add_bends(p, bf, &mut f);
            *o = f;
        });
        Ok(())
    }

    /// Total stored energy (erg) at positions `x`.
    pub fn energy(&self, x: &[[f64; 3]]) -> Result<f64, StructureError> {
        self.check_len("positions", x.len())?;
        let wl: f64 = self.links.par_iter().map(|l| link_energy(l, norm(sub(x[l.b as usize], x[l.a as usize])))).sum();
        let ws: f64 = self
            .springs
            .par_iter()
            .map(|s| {
                let dl = norm(sub(x[s.b as usize], x[s.a as usize])) - s.rest_length;
                0.5 * s.stiffness * dl * dl
            })
            .sum();
        let wt: f64 = self
            .targets
            .par_iter()
            .map(|t| {
                let d = sub(x[t.point as usize], t.position);
                0.5 * t.stiffness * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            })
            .sum();
        let wb: f64 = self
            .bends
            .par_iter()
            .map(|bd| {
                let (a, b, c) = (x[bd.a as usize], x[bd.b as usize], x[bd.c as usize]);
                let d = [0, 1, 2].map(|i| a[i] - 2.0 * b[i] + c[i] - bd.rest[i]);
                0.5 * bd.stiffness * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            })
            .sum();
        Ok(wl + ws + wt + wb)
    }

    /// Per-point Gershgorin bound r_p (dyn/cm) of the tangent stiffness at `x`: the sum over
    /// the point's block row of the blocks' spectral norms, r_p = Σ_{e ∋ p} 2‖K_e‖ + Σ k_target,
    /// with ‖K_e‖ = max(|t′|, |t/L|), and for each bend the point's block row k|c_r|·(1+2+1)
    /// (K_bend = k·ccᵀ ⊗ I, c = (1, −2, 1)). The largest eigenvalue of the global stiffness is at most
    /// max_p r_p. Tangents are taken at the current strain (stiffening links count as stiff as
    /// they are now).
    pub fn stiffness_bound(&self, x: &[[f64; 3]], out: &mut [f64]) -> Result<(), StructureError> {
        self.check_len("positions", x.len())?;
        self.check_len("stiffness bounds", out.len())?;
        let nl = self.links.len();
        let ns = self.springs.len();
        out.par_iter_mut().enumerate().with_min_len(512).for_each(|(p, o)| {
            let mut r = 0.0;
            for &e in &self.adj[self.adj_start[p] as usize..self.adj_start[p + 1] as usize] {
                let e = (e & !SIGN_BIT) as usize;
                r += if e < nl {
                    let l = &self.links[e];
                    let len = norm(sub(x[l.b as usize], x[l.a as usize]));
                    let (t, dt) = link_tension(l, len);
                    2.0 * dt.abs().max(if len > 0.0 { (t / len).abs() } else { 0.0 })
                } else if e < nl + ns {
                    let s = &self.springs[e - nl];
                    let len = norm(sub(x[s.b as usize], x[s.a as usize]));
                    let t_over_l = if s.rest_length == 0.0 { s.stiffness } else if len > 0.0 { s.stiffness * (1.0 - s.rest_length / len) } else { 0.0 };
                    2.0 * s.stiffness.max(t_over_l.abs())
                } else {
                    self.targets[e - nl - ns].stiffness
                };
            }
            for &e in &self.bend_adj[self.bend_adj_start[p] as usize..self.bend_adj_start[p + 1] as usize] {
                r += 4.0 * BEND_COEFF[(e & 3) as usize].abs() * self.bends[(e >> 2) as usize].stiffness;
            }
            *o = r;
        });
        Ok(())
    }
}

impl std::fmt::Display for ForceModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} structures, {} points, {} links, {} springs, {} targets",
            self.names.len(),
            self.n_points,
            self.links.len(),
            self.springs.len(),
            self.targets.len()
        )?;
        if !self.bends.is_empty() {
            write!(f, ", {} bends", self.bends.len())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::structure::Family;

    fn jitter(seed: u64, n: usize) -> Vec<f64> {
        let mut x = seed;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect()
    }

    /// A small mixed structure: a stretched chain of links, springs (one with R = 0) and targets.
    fn sample() -> Structure {
        let r = jitter(0x1234_5678, 30);
        let points: Vec<[f64; 3]> = (0..8).map(|i| [0.11 * i as f64 + 0.02 * r[i], 0.03 * r[i + 8], 0.05 * (i % 3) as f64 + 0.01 * r[i + 16]]).collect();
        let links = (0..7)
            .map(|i| Link { a: i, b: i + 1, rest_length: 0.09 + 0.004 * i as f64, kappa: 1.0e3, rate: 57.46, family: Family::Circumferential })
            .chain([Link { a: 0, b: 7, rest_length: 1.5, kappa: 3.0, rate: 22.4, family: Family::Radial }]) // compressed: no force
            .collect();
        let springs = vec![
            Spring { a: 0, b: 2, rest_length: 0.3, stiffness: 2.0e4 },
            Spring { a: 3, b: 6, rest_length: 0.0, stiffness: 5.0e2 },
        ];
        let targets = vec![Target { point: 4, position: [0.5, 0.1, -0.05], stiffness: 5.8e4 }];
        let bends = vec![
            Bend { a: 1, b: 2, c: 3, rest: [0.0; 3], stiffness: 3.0e3 },
            Bend { a: 5, b: 4, c: 6, rest: [0.01, -0.02, 0.005], stiffness: 7.0e3 },
        ];
        Structure { name: "sample".into(), points, links, springs, targets, bends }
    }

    /// Forces are the negative energy gradient (checks every law's force against its
    /// energy, and the assembly's signs). Central differences with step ε = 1e-7 cm have
    /// truncation error ~ε²·W‴ and round-off ~1e-16·W/ε; relative tolerance 1e-5 of the largest
    /// force separates a correct force from a sign or factor error (which is O(1)).
    #[test]
    fn forces_are_the_negative_energy_gradient() {
        let s = sample();
        let m = ForceModel::new(std::slice::from_ref(&s)).unwrap();
        let x = s.points.clone();
        let mut f = vec![[0.0; 3]; x.len()];
        m.forces(&x, &mut ForceScratch::default(), &mut f).unwrap();
        let fmax = f.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!(fmax > 1.0, "the sample must be loaded: max |F| = {fmax}");
        let eps = 1e-7;
        for p in 0..x.len() {
            for d in 0..3 {
                let mut xp = x.clone();
                let mut xm = x.clone();
                xp[p][d] += eps;
                xm[p][d] -= eps;
                let g = (m.energy(&xp).unwrap() - m.energy(&xm).unwrap()) / (2.0 * eps);
                assert!((f[p][d] + g).abs() < 1e-5 * fmax, "point {p} axis {d}: F = {}, −∂W/∂X = {}", f[p][d], -g);
            }
        }
        // Newton's third law: no net force from internal elements (targets excluded).
        let mut free = s.clone();
        free.targets.clear();
        let m = ForceModel::new(&[free]).unwrap();
        m.forces(&x, &mut ForceScratch::default(), &mut f).unwrap();
        for d in 0..3 {
            let sum: f64 = f.iter().map(|v| v[d]).sum();
            assert!(sum.abs() < 1e-10 * fmax, "net internal force {d}: {sum}");
        }
    }

    /// Analytic tangents: K_e = ∂F_a/∂X_b matches central differences of the element force, for
    /// a stretched link, a compressed link (zero), and springs in tension and compression.
    /// Tolerance 1e-6 relative to ‖K_e‖ (ε = 1e-6·L: truncation ε²t‴ ≲ 1e-9 relative).
    #[test]
    fn analytic_tangents_match_finite_differences() {
        let d0 = [0.07, -0.031, 0.052];
        let l0 = norm(d0);
        let link = Link { a: 0, b: 1, rest_length: 0.8 * l0, kappa: 1.0e3, rate: 57.46, family: Family::Radial };
        let slack = Link { rest_length: 1.2 * l0, ..link };
        let spring_t = Spring { a: 0, b: 1, rest_length: 0.7 * l0, stiffness: 2.0e4 };
        let spring_c = Spring { rest_length: 1.4 * l0, ..spring_t };
        let laws: Vec<(&str, Box<dyn Fn(f64) -> (f64, f64)>)> = vec![
            ("stretched link", Box::new(move |l| link_tension(&link, l))),
            ("slack link", Box::new(move |l| link_tension(&slack, l))),
            ("spring in tension", Box::new(move |l| spring_tension(&spring_t, l))),
            ("spring in compression", Box::new(move |l| spring_tension(&spring_c, l))),
        ];
        for (name, law) in laws {
            let force = |d: [f64; 3]| {
                let l = norm(d);
                let (t, _) = law(l);
                [t * d[0] / l, t * d[1] / l, t * d[2] / l]
            };
            let (t, dt) = law(l0);
            let k = two_point_tangent(d0, t, dt);
            let scale = k.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs())).max(1e-30);
            let eps = 1e-6 * l0;
            for j in 0..3 {
                let mut dp = d0;
                let mut dm = d0;
                dp[j] += eps;
                dm[j] -= eps;
                let (fp, fm) = (force(dp), force(dm));
                for i in 0..3 {
                    let fd = (fp[i] - fm[i]) / (2.0 * eps);
                    assert!((k[i][j] - fd).abs() <= 1e-6 * scale, "{name}: K[{i}][{j}] = {}, FD = {fd}", k[i][j]);
                }
            }
            if name == "slack link" {
                assert_eq!(scale, 1e-30, "a slack link has zero stiffness");
            }
        }
        // dt/dL of the exponential law against a difference quotient of t.
        let (_, dt) = link_tension(&link, l0);
        let fd = (link_tension(&link, l0 * (1.0 + 1e-7)).0 - link_tension(&link, l0 * (1.0 - 1e-7)).0) / (2e-7 * l0);
        assert!((dt - fd).abs() < 1e-6 * dt, "dt/dL = {dt}, FD = {fd}");
    }

    /// The Gershgorin bound is an upper bound on the largest eigenvalue of the assembled
    /// tangent (checked by power iteration on the exact matrix-vector product, built from the
    /// tangent blocks) and is attained for a single target (r = k).
    #[test]
    fn stiffness_bound_bounds_the_tangent_spectrum() {
        let s = sample();
        let m = ForceModel::new(std::slice::from_ref(&s)).unwrap();
        let x = s.points.clone();
        let n = x.len();
        let mut r = vec![0.0; n];
        m.stiffness_bound(&x, &mut r).unwrap();
        // Assemble −∂F/∂X as a dense 3n×3n matrix.
        let mut a = vec![vec![0.0; 3 * n]; 3 * n];
        let mut add = |p: usize, q: usize, k: &[[f64; 3]; 3], sign: f64| {
            for i in 0..3 {
                for j in 0..3 {
                    a[3 * p + i][3 * q + j] += sign * k[i][j];
                }
            }
        };
        for l in m.links() {
            let d = sub(x[l.b as usize], x[l.a as usize]);
            let (t, dt) = link_tension(l, norm(d));
            let k = two_point_tangent(d, t, dt);
            let (p, q) = (l.a as usize, l.b as usize);
            add(p, p, &k, 1.0);
            add(q, q, &k, 1.0);
            add(p, q, &k, -1.0);
            add(q, p, &k, -1.0);
        }
        for s in m.springs() {
            let d = sub(x[s.b as usize], x[s.a as usize]);
            let (t, dt) = spring_tension(s, norm(d));
            let k = two_point_tangent(d, t, dt);
            let (p, q) = (s.a as usize, s.b as usize);
            add(p, p, &k, 1.0);
            add(q, q, &k, 1.0);
            add(p, q, &k, -1.0);
            add(q, p, &k, -1.0);
        }
        for t in m.targets() {
            let k = [[t.stiffness, 0.0, 0.0], [0.0, t.stiffness, 0.0], [0.0, 0.0, t.stiffness]];
            add(t.point as usize, t.point as usize, &k, 1.0);
        }
        assert!(!m.bends().is_empty());
        for bd in m.bends() {
            let ends = [bd.a as usize, bd.b as usize, bd.c as usize];
            for (r, &p) in ends.iter().enumerate() {
                for (q_r, &q) in ends.iter().enumerate() {
                    let c = BEND_COEFF[r] * BEND_COEFF[q_r] * bd.stiffness;
                    add(p, q, &[[c, 0.0, 0.0], [0.0, c, 0.0], [0.0, 0.0, c]], 1.0);
                }
            }
        }
        let mut v: Vec<f64> = jitter(99, 3 * n);
        let mut lambda = 0.0;
        for _ in 0..500 {
            let w: Vec<f64> = a.iter().map(|row| row.iter().zip(&v).map(|(p, q)| p * q).sum()).collect();
            let nw = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            lambda = nw / v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v = w.iter().map(|x| x / nw).collect();
        }
        let bound = r.iter().cloned().fold(0.0, f64::max);
        assert!(lambda <= bound * (1.0 + 1e-12), "largest |eigenvalue| {lambda} exceeds the bound {bound}");
        assert!(lambda > 0.1 * bound, "the bound should not be vacuous: λ = {lambda}, bound = {bound}");
        let lone = Structure { name: "t".into(), points: vec![[0.0; 3]], targets: vec![Target { point: 0, position: [0.1, 0.0, 0.0], stiffness: 7.0 }], ..Default::default() };
        let m = ForceModel::new(&[lone]).unwrap();
        let mut r = vec![0.0];
        m.stiffness_bound(&[[0.0; 3]], &mut r).unwrap();
        assert_eq!(r[0], 7.0);
    }

    /// Bad input names the structure, the element and what is valid.
    #[test]
    fn invalid_structures_are_refused_with_names() {
        let mut s = sample();
        s.links[2].b = 99;
        let e = ForceModel::new(&[s]).unwrap_err();
        assert!(e.to_string().contains("link 2 refers to point 99") && e.to_string().contains("0..8"), "{e}");
        let mut s = sample();
        s.springs[1].stiffness = -1.0;
        let e = ForceModel::new(&[s]).unwrap_err();
        assert!(e.to_string().contains("spring 1 has stiffness = -1"), "{e}");
        let mut s = sample();
        s.links[0].rest_length = 0.0;
        assert!(matches!(ForceModel::new(&[s]), Err(StructureError::BadParameter { name: "rest_length", .. })));
    }

    /// Global indexing: two structures, forces of each equal the forces computed alone.
    #[test]
    fn structures_are_offset_in_the_global_array() {
        let a = sample();
        let mut b = sample();
        b.name = "b".into();
        for p in &mut b.points {
            p[2] += 1.0;
        }
        let both = ForceModel::new(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(both.range(1), 8..16);
        let x: Vec<[f64; 3]> = a.points.iter().chain(&b.points).cloned().collect();
        let mut f = vec![[0.0; 3]; 16];
        both.forces(&x, &mut ForceScratch::default(), &mut f).unwrap();
        let alone = ForceModel::new(&[b.clone()]).unwrap();
        let mut fb = vec![[0.0; 3]; 8];
        alone.forces(&b.points, &mut ForceScratch::default(), &mut fb).unwrap();
        assert_eq!(&f[8..], &fb[..]);
        assert!(both.forces(&x[..3], &mut ForceScratch::default(), &mut f).is_err());
    }

    /// The force differential equals the directional derivative of the assembled forces
    /// (central differences, ε = 1e-7 cm; tolerance 1e-5 of the largest entry, as for the
    /// energy-gradient test).
    #[test]
    fn force_differential_matches_finite_differences() {
        let s = sample();
        let m = ForceModel::new(std::slice::from_ref(&s)).unwrap();
        let x = s.points.clone();
        let v: Vec<[f64; 3]> = jitter(5, 3 * x.len()).chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        let mut df = vec![[0.0; 3]; x.len()];
        let mut sc = ForceScratch::default();
        m.force_differential(&x, &v, &mut sc, &mut df).unwrap();
        let eps = 1e-7;
        let shifted = |sign: f64| {
            let xs: Vec<[f64; 3]> = x.iter().zip(&v).map(|(p, d)| [p[0] + sign * eps * d[0], p[1] + sign * eps * d[1], p[2] + sign * eps * d[2]]).collect();
            let mut f = vec![[0.0; 3]; x.len()];
            m.forces(&xs, &mut ForceScratch::default(), &mut f).unwrap();
            f
        };
        let (fp, fm) = (shifted(1.0), shifted(-1.0));
        let scale = df.iter().flatten().fold(0.0f64, |a, b| a.max(b.abs()));
        assert!(scale > 0.0);
        for p in 0..x.len() {
            for d in 0..3 {
                let fd = (fp[p][d] - fm[p][d]) / (2.0 * eps);
                assert!((df[p][d] - fd).abs() < 1e-5 * scale, "point {p} axis {d}: {} vs FD {fd}", df[p][d]);
            }
        }
    }
}

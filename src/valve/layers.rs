//! # Export to the FSI model: layers, target points, scaffold
//!
//! (docs/method.md, "The valve": layers and scaffold.)
//!
//! - **Thickening.** The one-layer membrane becomes `layers` copies (3 over h = 0.044 cm, so a
//!   spacing of h/(layers − 1) = 0.022 cm). Layer c is X − c·δ·n̂, n̂ = X_u × X_v/|X_u × X_v|
//!   by central differences (one-sided at the annulus and free edge), pointing to the aortic
//!   side, so the layers grow toward the ventricle. At a fused commissure tip, where X_u = 0,
//!   n̂ = −e_r(θ_c). Every link keeps its rest length and rate, with κ divided by `layers`,
//!   except where the normals jump: a link of a layer c ≥ 1 that the offset stretches beyond
//!   the largest strain ε_max of its fibre family on the mid-surface (layer 0) gets the rest
//!   length ℓ_c/(1 + ε_max) (ℓ_c its length in layer c), so it starts at that strain and no
//!   higher. The tricuspid valve has a few such links, barely above ε_max (12 of 30,000 at
//!   N = 96; test `valve_construction`). The bicuspid constructions have many, at the kink of the
//!   fused free edge at the axis and at the unfused commissures, where the leaflets meet at a
//!   fold of ≈ 150° between their normals. There the outer layer's free-edge fibres started at
//!   55–63 % strain at N = 192, against at most 15 % on the mid-surface: 10¹¹ times the
//!   tricuspid valve's largest fibre stiffness, and no usable Δt at Δx = 0.1 cm. (The paper
//!   smooths the axis kink with a spline, and makes the columns next to the commissures
//!   target points, which this keeps.)
//! - **Cross-layer springs**: linear, joining (j, k) of layers c and c+1, rest length δ,
//!   k = (10⁴/256²)·tension_base/layers (8.53·10⁵ dyn/cm for 3 layers), tension_base = p/0.00477.
//! - **Target points**: every boundary node (annulus row, commissure columns) in every layer, and
//!   in layers ≥ 2 also the columns next to each commissure (k ≥ 1), where the normals jump.
//!   κ_t = (8/N)(192/N)·tension_base/layers (5.823·10⁴ dyn/cm at N = 384), no damping; the
//!   target is the point's initial position.
//! - **Scaffold**: a separate structure of target points sealing the valve to the vessel: rings
//!   at radius r + l·ds, l = 0…L−1 (L = 7), at the lattice angles θ_j, from z = 0 in steps of ds
//!   up to z_top(θ) = 0.2 + 1.55|cos(3θ/2)|²⁰ cm (a 0.2 cm band with posts reaching the
//!   commissure tips at 1.75 cm); every point a target with κ_t, linear springs along θ, r and
//!   z with k = tension_base·du/(layers·length), rest length = initial length.
//!
//! - **Bending** (off by default, as in the paper's runs): with `bending` = B > 0, every point
//!   of a layer with exactly two neighbours along one fibre family (through the split links
//!   below, so the lines are the marker chains) gets a bend on (previous, point, next) with
//!   k_b = B·(192/N)/layers and its rest second difference D₀ taken in the configuration the
//!   structure is built in, so the built valve carries no bending force. Points where more
//!   than two links of a family meet (none on this lattice) get none.
//! - **Link splitting**, so that IB markers stay about ds apart: a link whose initial length L is
//!   at least 2·ds (ds = 2πr/N) becomes p = ⌊L/ds⌋ links in series through p − 1 new points
//!   evenly spaced on it, each with the same κ and λ and rest length R/p. Every piece then has
//!   the original strain E = L/R − 1, so the chain carries exactly the original force
//!   κ(e^{λE} − 1). (The radial links, about 1.5·ds long on average, are the ones split.) The new
//!   points follow all lattice points in `Structure::points`; they carry no target.

use crate::structure::{Link, Spring, Structure, Target};

use super::skeleton::{Lattice, RADIUS};
use super::error::ValveError;
use super::{Valve, ValveSpec};

/// Export parameters derived from a spec.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LayerParams {
    pub layers: usize,
    /// Layer spacing δ (cm).
    pub spacing: f64,
    /// Cross-layer spring stiffness (dyn/cm), per spring.
    pub cross_stiffness: f64,
    /// Target stiffness (dyn/cm), per point per layer.
    pub target_stiffness: f64,
}

impl LayerParams {
    pub fn from_spec(spec: &ValveSpec, lat: &Lattice) -> LayerParams {
        let base = spec.load_pressure / 0.00477;
        let l = spec.layers as f64;
        let n = lat.n as f64;
        LayerParams {
            layers: spec.layers,
            spacing: if spec.layers > 1 { spec.thickness / (l - 1.0) } else { 0.0 },
            cross_stiffness: 1e4 / (256.0 * 256.0) * base / l,
            target_stiffness: (8.0 / n) * (192.0 / n) * base / l,
        }
    }
}

/// Unit normals n̂ = X_u × X_v/|·| of one layer (see the module doc).
pub fn normals(lat: &Lattice, x: &[[f64; 3]], fused_commissure: Option<usize>) -> Result<Vec<[f64; 3]>, ValveError> {
    let mut nrm = vec![[0.0; 3]; lat.nodes()];
    for k in 0..lat.kmax {
        for j in 0..lat.n {
            let i = lat.idx(j, k);
            if let Some(c) = fused_commissure {
                if j == c * lat.n_each && k == lat.kmax - 1 {
                    let th = lat.theta(j);
                    nrm[i] = [-th.cos(), -th.sin(), 0.0];
                    continue;
                }
            }
            let a = x[lat.idx(lat.jp(j), k)];
            let b = x[lat.idx(lat.jm(j), k)];
            let (kp, km) = if k == 0 {
                (1, 0)
            } else if k == lat.kmax - 1 {
                (k, k - 1)
            } else {
                (k + 1, k - 1)
            };
            let p = x[lat.idx(j, kp)];
            let q = x[lat.idx(j, km)];
            let u = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
            let v = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
            let c = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            let len = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            if !(len > 1e-14) {
                return Err(ValveError::Geometry(format!(
                    "degenerate normal at node (j, k) = ({j}, {k}): |X_u × X_v| = {len:.3e}"
                )));
            }
            nrm[i] = [c[0] / len, c[1] / len, c[2] / len];
        }
    }
    Ok(nrm)
}

/// The layered leaflet structure at positions `x` (one layer) of valve `v`.
pub fn leaflet_structure(v: &Valve, x: &[[f64; 3]], p: &LayerParams) -> Result<Structure, ValveError> {
    leaflet_structure_counted(v, x, p).map(|(s, _)| s)
}

/// Outer-layer links whose rest length was lengthened so they start at their family's largest
/// mid-surface strain (module doc).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Relaxed {
    pub links: usize,
    /// The largest relative lengthening of a rest length.
    pub max_lengthening: f64,
}

/// [`leaflet_structure`], with what the strain cap changed (module doc).
pub fn leaflet_structure_counted(v: &Valve, x: &[[f64; 3]], p: &LayerParams) -> Result<(Structure, Relaxed), ValveError> {
    let lat = &v.lattice;
    let nrm = normals(lat, x, v.spec.variant.fused_commissure())?;
    let np = lat.nodes();
    let mut s = Structure { name: format!("valve_{}_n{}", v.spec.variant, lat.n), ..Default::default() };
    for c in 0..p.layers {
        let off = c as f64 * p.spacing;
        s.points.extend(x.iter().zip(nrm.iter()).map(|(a, n)| [a[0] - off * n[0], a[1] - off * n[1], a[2] - off * n[2]]));
    }
    let l = p.layers as f64;
    let ds = lat.ds();
    let mut extra: Vec<[f64; 3]> = Vec::new();
    let mut split_links = Vec::new();
    let dist = |p: [f64; 3], q: [f64; 3]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
    // The largest strain of each fibre family on the mid-surface (layer 0).
    let mut strain0: Vec<(crate::structure::Family, f64)> = Vec::new();
    for r in &v.material.links {
        let e = dist(x[r.a], x[r.b]) / r.rest - 1.0;
        match strain0.iter_mut().find(|(f, _)| *f == r.family) {
            Some((_, m)) => *m = m.max(e),
            None => strain0.push((r.family, e)),
        }
    }
    let max_strain = |f: crate::structure::Family| strain0.iter().find(|(g, _)| *g == f).map_or(f64::INFINITY, |(_, m)| *m);
    let mut relaxed = Relaxed::default();
    for c in 0..p.layers {
        let o = c * np;
        for r in &v.material.links {
            let (a, b) = (r.a + o, r.b + o);
            let (pa, pb) = (s.points[a], s.points[b]);
            let len = dist(pa, pb);
            // Where the normals jump (a kink or a fold of the mid-surface), an offset layer can
            // stretch a link beyond any strain of the mid-surface design: such a link starts at
            // that largest strain instead (rest length ℓ_c/(1 + ε_max); module doc).
            let cap = max_strain(r.family);
            let rest = if c >= 1 && len / r.rest - 1.0 > cap {
                let new = len / (1.0 + cap);
                relaxed.links += 1;
                relaxed.max_lengthening = relaxed.max_lengthening.max(new / r.rest - 1.0);
                new
            } else {
                r.rest
            };
            let pieces = if len >= 2.0 * ds { (len / ds).floor() as usize } else { 1 };
            let link = |a: usize, b: usize| Link {
                a: a as u32,
                b: b as u32,
                rest_length: rest / pieces as f64,
                kappa: r.kappa / l,
                rate: r.rate,
                family: r.family,
            };
            if pieces == 1 {
                s.links.push(link(a, b));
                continue;
            }
            // chain a → new points → b; new points are numbered after all lattice points
            let mut prev = a;
            for q in 1..pieces {
                let t = q as f64 / pieces as f64;
                extra.push([pa[0] + t * (pb[0] - pa[0]), pa[1] + t * (pb[1] - pa[1]), pa[2] + t * (pb[2] - pa[2])]);
                let id = p.layers * np + extra.len() - 1;
                split_links.push(link(prev, id));
                prev = id;
            }
            split_links.push(link(prev, b));
        }
        if c + 1 < p.layers {
            s.springs.extend((0..np).map(|i| Spring {
                a: (i + c * np) as u32,
                b: (i + (c + 1) * np) as u32,
                rest_length: p.spacing,
                stiffness: p.cross_stiffness,
            }));
        }
        for k in 0..lat.kmax {
            for j in 0..lat.n {
                let next_to = !lat.is_commissure(j) && (lat.is_commissure(lat.jp(j)) || lat.is_commissure(lat.jm(j)));
                if lat.is_boundary(j, k) || (c >= 1 && k >= 1 && next_to) {
                    let i = lat.idx(j, k) + c * np;
                    s.targets.push(Target { point: i as u32, position: s.points[i], stiffness: p.target_stiffness });
                }
            }
        }
    }
    s.points.extend(extra);
    s.links.extend(split_links);
    if v.spec.bending > 0.0 {
        s.bends = fibre_bends(&s, v.spec.bending * (192.0 / lat.n as f64) / l);
    }
    Ok((s, relaxed))
}

/// Bends along the fibre lines of `s` (module doc, "Bending"), each of stiffness `k`, at rest
/// in the current positions.
pub fn fibre_bends(s: &Structure, k: f64) -> Vec<crate::structure::Bend> {
    use crate::structure::Family;
    let fam = |f: Family| match f {
        Family::Circumferential => 0usize,
        Family::Radial => 1,
        Family::Other => 2,
    };
    let mut nb: Vec<[Vec<u32>; 3]> = vec![Default::default(); s.points.len()];
    for lk in &s.links {
        let f = fam(lk.family);
        nb[lk.a as usize][f].push(lk.b);
        nb[lk.b as usize][f].push(lk.a);
    }
    let mut out = Vec::new();
    for (b, lists) in nb.iter().enumerate() {
        for l in lists {
            if let [a, c] = l[..] {
                let (xa, xb, xc) = (s.points[a as usize], s.points[b], s.points[c as usize]);
                let rest = [0, 1, 2].map(|i| xa[i] - 2.0 * xb[i] + xc[i]);
                out.push(crate::structure::Bend { a, b: b as u32, c, rest, stiffness: k });
            }
        }
    }
    out
}

/// The scaffold structure and its ring layout.
#[derive(Debug, Clone)]
pub struct Scaffold {
    pub structure: Structure,
    /// Points per (ring layer, column): the column heights.
    pub heights: Vec<usize>,
}

/// z_top(θ) = 0.2 + 1.55|cos(3θ/2)|²⁰ (cm).
pub fn scaffold_top(theta: f64) -> f64 {
    0.2 + 1.55 * (1.5 * theta).cos().abs().powi(20)
}

/// Build the scaffold (module doc).
pub fn scaffold(lat: &Lattice, spec: &ValveSpec) -> Scaffold {
    let p = LayerParams::from_spec(spec, lat);
    let base = spec.load_pressure / 0.00477;
    let ds = lat.ds();
    let heights: Vec<usize> = (0..lat.n).map(|j| (scaffold_top(lat.theta(j)) / ds + 1e-9).floor() as usize + 1).collect();
    let mut s = Structure { name: format!("scaffold_n{}", lat.n), ..Default::default() };
    let mut id = vec![Vec::new(); spec.scaffold_layers];
    for (l, ring) in id.iter_mut().enumerate() {
        let r = RADIUS + l as f64 * ds;
        for (j, h) in heights.iter().enumerate() {
            let th = lat.theta(j);
            let col: Vec<u32> = (0..*h)
                .map(|q| {
                    s.points.push([r * th.cos(), r * th.sin(), q as f64 * ds]);
                    (s.points.len() - 1) as u32
                })
                .collect();
            ring.push(col);
        }
    }
    let du = lat.du();
    let spring = |s: &mut Structure, a: u32, b: u32| {
        let (pa, pb) = (s.points[a as usize], s.points[b as usize]);
        let len = ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2) + (pa[2] - pb[2]).powi(2)).sqrt();
        s.springs.push(Spring { a, b, rest_length: len, stiffness: base * du / (spec.layers as f64 * len) });
    };
    for l in 0..spec.scaffold_layers {
        for j in 0..lat.n {
            let h = heights[j];
            for q in 0..h {
                let a = id[l][j][q];
                if q + 1 < h {
                    spring(&mut s, a, id[l][j][q + 1]);
                }
                let jn = lat.jp(j);
                if q < heights[jn] {
                    spring(&mut s, a, id[l][jn][q]);
                }
                if l + 1 < spec.scaffold_layers {
                    spring(&mut s, a, id[l + 1][j][q]);
                }
            }
        }
    }
    s.targets =
        (0..s.points.len()).map(|i| Target { point: i as u32, position: s.points[i], stiffness: p.target_stiffness }).collect();
    Scaffold { structure: s, heights }
}

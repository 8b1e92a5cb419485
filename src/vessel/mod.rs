//! # The aorta: a synthetic anatomically sized root and ascending aorta, or a user's mesh
//!
//! Everything the fluid and the immersed boundary need from a vessel, from one surface:
//!
//! 1. a triangulated lumen surface, open at exactly two boundary loops (inlet, outlet)
//!    ([`Surface`]);
//! 2. wall points at spacing ≈ Δx/2 in layers, each a target point F = −k(X − X_target)
//!    ([`crate::structure::Structure`]; docs/method.md, "The aorta");
//! 3. the interior cell mask ([`lumen::CellMask`]): cells holding a wall vertex and their +1
//!    neighbours are wall, the interior is flood-filled with 26-connectivity from the cell of
//!    the outlet polygon's centroid, everything else is exterior and damped (docs/method.md,
//!    "Feedback forces");
//! 4. the inlet and outlet patches: the box-face cells inside the vessel's cross-sections on
//!    the box faces, where the fluid applies the circulation's pressures ([`lumen::Patch`]).
//!
//! Sources: [`synthetic`] builds a parametric aorta (LVOT inflow, annulus, three sinuses of
//! Valsalva, sinotubular junction, curved ascending aorta, flow extenders; docs/method.md,
//! "The aorta"); [`import`] reads a patient's surface from STL (ASCII or binary) or VTP. The valve is placed
//! in the root by a rigid [`Placement`] from the valve frame (axis +z, nadirs at z = 0,
//! commissures at θ = 0, 2π/3, 4π/3; see `valve`) to the box.

mod error;
pub use error::VesselError;
pub mod centreline;
pub mod import;
pub mod lumen;
pub mod synthetic;

use serde::{Deserialize, Serialize};

use crate::geometry::{cross, dot, norm, sub};

pub use lumen::{CellKind, CellMask, Lumen, Patch};
pub use synthetic::{Aorta, AortaParams, SliceSpec};



pub type Result<T> = std::result::Result<T, VesselError>;

/// How the vessel wall acts on the fluid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallModel {
    /// Lagrangian target points at ≈ Δx/2 spacing, in layers (as in the paper).
    #[default]
    Targets,
    /// No wall structure: the interior mask alone, flow outside damped (cheaper).
    Penalty,
}

/// A triangulated surface with its open boundary loops (closed polylines of vertex indices).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Surface {
    pub points: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Boundary loops in order; for a vessel, `loops[inlet]` and `loops[outlet]`.
    pub loops: Vec<Vec<u32>>,
}

impl Surface {
    /// Edges used by exactly one triangle, and whether any edge is used more than twice or
    /// twice in the same direction (a non-manifold or inconsistently oriented mesh).
    pub fn boundary_edges(&self) -> (Vec<[u32; 2]>, usize) {
        use std::collections::HashMap;
        let mut count: HashMap<(u32, u32), (u32, u32)> = HashMap::with_capacity(self.triangles.len() * 2);
        for t in &self.triangles {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                let key = (a.min(b), a.max(b));
                let c = count.entry(key).or_insert((0, 0));
                if a < b {
                    c.0 += 1;
                } else {
                    c.1 += 1;
                }
            }
        }
        let mut bad = 0;
        let mut open = Vec::new();
        for (&(a, b), &(fwd, back)) in &count {
            match (fwd, back) {
                (1, 0) => open.push([a, b]),
                (0, 1) => open.push([b, a]),
                (1, 1) => {}
                _ => bad += 1,
            }
        }
        open.sort_unstable();
        (open, bad)
    }

    /// Chain the boundary edges into closed loops (each loop in the orientation of its
    /// triangles). Errors if an edge chain does not close or a vertex has two outgoing edges.
    pub fn find_loops(&self) -> std::result::Result<Vec<Vec<u32>>, String> {
        let (open, bad) = self.boundary_edges();
        if bad > 0 {
            return Err(format!("{bad} edges are shared by more than two triangles or inconsistently oriented"));
        }
        let mut next = std::collections::HashMap::with_capacity(open.len());
        for [a, b] in &open {
            if next.insert(*a, *b).is_some() {
                return Err(format!("vertex {a} starts two boundary edges (the boundary touches itself)"));
            }
        }
        let mut loops = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for [start, _] in &open {
            if seen.contains(start) {
                continue;
            }
            let mut lp = vec![*start];
            seen.insert(*start);
            let mut v = next[start];
            while v != *start {
                if !seen.insert(v) {
                    return Err(format!("boundary chain through vertex {v} does not close"));
                }
                lp.push(v);
                v = *next.get(&v).ok_or_else(|| format!("boundary chain ends at vertex {v} without closing"))?;
            }
            loops.push(lp);
        }
        Ok(loops)
    }

    /// The cross-section of the surface by the plane through `centre` with normal `normal`:
    /// the closed intersection polyline that encloses `centre` (the smallest, if several do),
    /// for slices of an imported vessel. Each crossing of a triangle edge is one vertex,
    /// identified by the edge, so neighbouring triangles' segments chain exactly. `None` if no
    /// closed section encloses `centre`.
    pub fn section(&self, centre: [f64; 3], normal: [f64; 3]) -> Option<Vec<[f64; 3]>> {
        use std::collections::HashMap;
        let nn = norm(normal);
        if !(nn > 0.0) {
            return None;
        }
        let n = normal.map(|c| c / nn);
        // Signed distances, with exact zeros nudged to one side so every crossing is proper.
        let d: Vec<f64> = self
            .points
            .iter()
            .map(|p| {
                let v = dot(sub(*p, centre), n);
                if v == 0.0 {
                    f64::MIN_POSITIVE
                } else {
                    v
                }
            })
            .collect();
        let key = |a: u32, b: u32| (a.min(b), a.max(b));
        // Each crossed triangle gives a segment between its two cut edges; chain them.
        let mut adj: HashMap<(u32, u32), Vec<(u32, u32)>> = HashMap::new();
        for t in &self.triangles {
            let cuts: Vec<_> = (0..3)
                .map(|e| (t[e], t[(e + 1) % 3]))
                .filter(|&(a, b)| (d[a as usize] > 0.0) != (d[b as usize] > 0.0))
                .map(|(a, b)| key(a, b))
                .collect();
            if cuts.len() == 2 {
                adj.entry(cuts[0]).or_default().push(cuts[1]);
                adj.entry(cuts[1]).or_default().push(cuts[0]);
            }
        }
        let point = |k: (u32, u32)| {
            let (pa, pb) = (self.points[k.0 as usize], self.points[k.1 as usize]);
            let (da, db) = (d[k.0 as usize], d[k.1 as usize]);
            let t = da / (da - db);
            [0, 1, 2].map(|c| pa[c] + t * (pb[c] - pa[c]))
        };
        let a0 = if n[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let e1 = {
            let v = sub(a0, n.map(|c| c * dot(a0, n)));
            let l = norm(v);
            v.map(|c| c / l)
        };
        let e2 = cross(n, e1);
        let mut seen = std::collections::HashSet::new();
        let mut best: Option<(f64, Vec<[f64; 3]>)> = None;
        let mut starts: Vec<_> = adj.keys().copied().collect();
        starts.sort_unstable();
        for s0 in starts {
            if seen.contains(&s0) {
                continue;
            }
            let mut lp = vec![s0];
            seen.insert(s0);
            let (mut prev, mut cur) = (s0, *adj[&s0].first()?);
            let mut closed = false;
            while seen.insert(cur) {
                lp.push(cur);
                let nb = &adj[&cur];
                let nxt = if nb[0] != prev {
                    nb[0]
                } else if nb.len() > 1 {
                    nb[1]
                } else {
                    break;
                };
                prev = cur;
                cur = nxt;
            }
            if cur == s0 && lp.len() >= 3 {
                closed = true;
            }
            if !closed {
                continue;
            }
            let poly: Vec<[f64; 3]> = lp.iter().map(|&k| point(k)).collect();
            let p2: Vec<(f64, f64)> =
                poly.iter().map(|p| (dot(sub(*p, centre), e1), dot(sub(*p, centre), e2))).collect();
            let mut inside = false;
            for i in 0..p2.len() {
                let (a, b) = (p2[i], p2[(i + 1) % p2.len()]);
                if (a.1 <= 0.0) != (b.1 <= 0.0) && 0.0 < a.0 + (0.0 - a.1) / (b.1 - a.1) * (b.0 - a.0) {
                    inside = !inside;
                }
            }
            if !inside {
                continue;
            }
            let area: f64 = (0..p2.len())
                .map(|i| p2[i].0 * p2[(i + 1) % p2.len()].1 - p2[i].1 * p2[(i + 1) % p2.len()].0)
                .sum::<f64>()
                .abs()
                / 2.0;
            if best.as_ref().is_none_or(|b| area < b.0) {
                best = Some((area, poly));
            }
        }
        best.map(|b| b.1)
    }

    /// Centroid of a loop's polygon (area-weighted by Newell's method) and its unit normal,
    /// oriented by the loop order (right-hand rule), and its area.
    pub fn loop_plane(&self, lp: &[u32]) -> ([f64; 3], [f64; 3], f64) {
        polygon_plane(&lp.iter().map(|&i| self.points[i as usize]).collect::<Vec<_>>())
    }
}

/// Centroid, unit normal (right-hand rule) and area of a closed polygon in 3D (Newell 1972).
pub fn polygon_plane(p: &[[f64; 3]]) -> ([f64; 3], [f64; 3], f64) {
    let n = p.len().max(1) as f64;
    let mean = p.iter().fold([0.0; 3], |a, q| [a[0] + q[0] / n, a[1] + q[1] / n, a[2] + q[2] / n]);
    let mut nrm = [0.0; 3];
    let mut c = [0.0; 3];
    let mut wsum = 0.0;
    for i in 0..p.len() {
        let (a, b) = (sub(p[i], mean), sub(p[(i + 1) % p.len()], mean));
        let x = cross(a, b);
        for k in 0..3 {
            nrm[k] += x[k];
        }
    }
    let area2 = norm(nrm);
    let un = if area2 > 0.0 { [nrm[0] / area2, nrm[1] / area2, nrm[2] / area2] } else { [0.0; 3] };
    for i in 0..p.len() {
        let (a, b) = (sub(p[i], mean), sub(p[(i + 1) % p.len()], mean));
        let w = dot(cross(a, b), un);
        for k in 0..3 {
            c[k] += w * (a[k] + b[k]) / 3.0;
        }
        wsum += w;
    }
    let centroid =
        if wsum.abs() > 0.0 { [mean[0] + c[0] / wsum, mean[1] + c[1] / wsum, mean[2] + c[2] / wsum] } else { mean };
    (centroid, un, 0.5 * area2)
}

/// A rigid map from the valve frame to the box: x_box = R·x_valve + translation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    /// Rotation matrix, row-major; its columns are the valve frame's x, y, z axes in the box.
    pub rotation: [[f64; 3]; 3],
    /// Annulus centre in the box (cm).
    pub translation: [f64; 3],
}

impl Placement {
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let mut q = self.translation;
        for i in 0..3 {
            q[i] += r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2];
        }
        q
    }

    /// The rotation alone (for directions).
    pub fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
    }

    /// Apply to every point of a structure (positions and target positions).
    pub fn apply_structure(&self, s: &mut crate::structure::Structure) {
        for p in &mut s.points {
            *p = self.apply(*p);
        }
        for t in &mut s.targets {
            t.position = self.apply(t.position);
        }
    }
}

impl std::fmt::Display for Placement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let z = self.rotate([0.0, 0.0, 1.0]);
        let x = self.rotate([1.0, 0.0, 0.0]);
        write!(
            f,
            "valve placement: annulus centre ({:.4}, {:.4}, {:.4}) cm, axis ({:.4}, {:.4}, {:.4}), θ = 0 toward ({:.4}, {:.4}, {:.4})",
            self.translation[0], self.translation[1], self.translation[2], z[0], z[1], z[2], x[0], x[1], x[2]
        )
    }
}

/// A vessel ready for a run: its surface, wall structure (None for [`WallModel::Penalty`]),
/// interior mask and patches.
#[derive(Debug, Clone)]
pub struct Vessel {
    pub name: String,
    pub surface: Surface,
    pub wall: Option<crate::structure::Structure>,
    pub lumen: Lumen,
}

impl std::fmt::Display for Vessel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "vessel `{}`: {} surface triangles, {}, {}",
            self.name,
            self.surface.triangles.len(),
            match &self.wall {
                Some(w) => format!("{} wall targets", w.targets.len()),
                None => "penalised wall (mask only)".to_string(),
            },
            self.lumen
        )
    }
}

//! # Planar slices: flow, I1, I2, IR (docs/method.md, "What is measured")
//!
//! A slice is a polygon P (the lumen's cross-section) in a plane with unit normal n. With
//! A = |P| and u the velocity interpolated from the MAC faces ([`super::interp`]):
//!
//!     Q    = ∬ u·n dA                                   flow (ml/s)
//!     I1   = ( (1/(U_T² A)) ∬ (u·n)² dA )^{1/2}          streamwise momentum
//!     I2   = ( (1/(U_T² A)) ∬ |u − (u·n)n|² dA )^{1/2}   secondary flow
//!     IR   = (1/A) ∬ 1{u·n < 0} dA                       reverse-flow fraction
//!     U_T  = max over output times of Q/A                per slice, per run
//!
//! Because U_T is known only at the end, each output time keeps the raw integrals
//! ([`SliceIntegrals`]) and [`SliceSeries::metrics`] forms I1, I2 afterwards.
//!
//! Quadrature: the plane is covered by squares of side δ (≈ h/2). A square whose centre is
//! farther than δ/√2 from the polygon's boundary is wholly in or out; an inside one gets the
//! 2 × 2 Gauss–Legendre rule (exact for bicubics). A square near the boundary is clipped to the
//! polygon (Sutherland–Hodgman against the square's four half-planes), the piece fanned into
//! triangles, and each triangle gets the 3-point rule at barycentres (⅔, ⅙, ⅙) (exact for
//! quadratics; Strang & Fix 1973). So Σ weights = |P| to round-off, constant and affine
//! integrands are exact, quadratic ones too; smooth ones converge at third order in δ, well
//! below the O(h²) interpolation error.

use super::interp::{check_faces, trilinear, Faces};
use super::{MetricsError, Result};
use crate::geometry::{cross, dot, norm, point_in_polygon, sub};
use crate::grid::{Grid, Loc};

/// A planar polygonal slice with its quadrature rule.
#[derive(Debug, Clone, PartialEq)]
pub struct Slice {
    pub name: String,
    pub centre: [f64; 3],
    /// Unit normal (the direction counted as forward flow).
    pub normal: [f64; 3],
    pub polygon: Vec<[f64; 3]>,
    /// Quadrature points (cm) and weights (cm²).
    pub points: Vec<[f64; 3]>,
    pub weights: Vec<f64>,
    /// In-plane orthonormal axes (e₁, e₂), with e₁ × e₂ = n.
    pub basis: [[f64; 3]; 2],
    /// The direction of the vessel's greater curvature, where the vessel has a bend ([`Jet`]).
    pub greater_curvature: Option<[f64; 3]>,
}

/// Normal velocity on a regular raster of the slice plane, for a heat map: `values[i + nx·j]`
/// at in-plane coordinates inside `extent = [u_min, u_max, v_min, v_max]` (cm along e₁, e₂),
/// NaN outside the lumen polygon.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceImage {
    pub nx: usize,
    pub ny: usize,
    pub values: Vec<f64>,
    pub extent: [f64; 4],
}

/// The raw integrals at one output time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SliceIntegrals {
    pub t_ns: i64,
    /// A = Σ w (cm²).
    pub area: f64,
    /// ∬ u·n dA (ml/s).
    pub flow: f64,
    /// ∬ (u·n)² dA (cm⁴/s²).
    pub normal_sq: f64,
    /// ∬ |u − (u·n)n|² dA (cm⁴/s²).
    pub tangential_sq: f64,
    /// ∬ 1{u·n < 0} dA (cm²).
    pub reverse_area: f64,
}

impl Slice {
    /// A slice over `polygon` (points in the plane through `centre` normal to `normal`),
    /// quadrature squares of side `spacing`.
    pub fn new(name: &str, centre: [f64; 3], normal: [f64; 3], polygon: Vec<[f64; 3]>, spacing: f64) -> Result<Slice> {
        let err = |m: String| MetricsError::Slice { name: name.to_string(), message: m };
        let nn = norm(normal);
        if !(nn.is_finite() && nn > 0.0) {
            return Err(err(format!("normal {normal:?} has no direction")));
        }
        let n = normal.map(|c| c / nn);
        if polygon.len() < 3 {
            return Err(err(format!("polygon has {} vertices (need ≥ 3)", polygon.len())));
        }
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(err(format!("quadrature spacing {spacing} must be positive")));
        }
        let scale = polygon.iter().map(|p| norm(sub(*p, centre))).fold(0.0, f64::max).max(1e-300);
        for (i, p) in polygon.iter().enumerate() {
            let off = dot(sub(*p, centre), n);
            if !(off.abs() <= 1e-9 * scale) {
                return Err(err(format!("vertex {i} is {off:e} cm off the plane (must lie in it)")));
            }
        }
        // In-plane basis.
        let a = if n[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let e1 = normalize(sub(a, n.map(|c| c * dot(a, n))));
        let e2 = cross(n, e1);
        let mut p2: Vec<(f64, f64)> =
            polygon.iter().map(|p| (dot(sub(*p, centre), e1), dot(sub(*p, centre), e2))).collect();
        // Counter-clockwise in (e1, e2), so clipped pieces and whole squares have positive area.
        let shoelace: f64 = (0..p2.len())
            .map(|i| {
                let (a, b) = (p2[i], p2[(i + 1) % p2.len()]);
                a.0 * b.1 - a.1 * b.0
            })
            .sum();
        if shoelace < 0.0 {
            p2.reverse();
        }
        let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
        for q in &p2 {
            lo = (lo.0.min(q.0), lo.1.min(q.1));
            hi = (hi.0.max(q.0), hi.1.max(q.1));
        }
        let d = spacing;
        let (nu, nv) = (((hi.0 - lo.0) / d).ceil() as usize + 1, ((hi.1 - lo.1) / d).ceil() as usize + 1);
        let mut pts2: Vec<(f64, f64)> = Vec::new();
        let mut wts: Vec<f64> = Vec::new();
        let g = 0.5 / 3f64.sqrt();
        let near = d * std::f64::consts::FRAC_1_SQRT_2 * (1.0 + 1e-9);
        for jv in 0..nv {
            for iu in 0..nu {
                let (u0, v0) = (lo.0 + iu as f64 * d, lo.1 + jv as f64 * d);
                let c = (u0 + 0.5 * d, v0 + 0.5 * d);
                if dist_to_boundary(c, &p2) > near {
                    if point_in_polygon(c, &p2) {
                        for (su, sv) in [(-g, -g), (g, -g), (-g, g), (g, g)] {
                            pts2.push((c.0 + su * d, c.1 + sv * d));
                            wts.push(0.25 * d * d);
                        }
                    }
                    continue;
                }
                let piece = clip_to_square(&p2, u0, v0, u0 + d, v0 + d);
                if piece.len() < 3 {
                    continue;
                }
                for t in 1..piece.len() - 1 {
                    let (a, b, c) = (piece[0], piece[t], piece[t + 1]);
                    let area = 0.5 * ((b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0));
                    if area == 0.0 {
                        continue;
                    }
                    for (wa, wb, wc) in [
                        (4.0 / 6.0, 1.0 / 6.0, 1.0 / 6.0),
                        (1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0),
                        (1.0 / 6.0, 1.0 / 6.0, 4.0 / 6.0),
                    ] {
                        pts2.push((wa * a.0 + wb * b.0 + wc * c.0, wa * a.1 + wb * b.1 + wc * c.1));
                        wts.push(area / 3.0);
                    }
                }
            }
        }
        let total: f64 = wts.iter().sum();
        if wts.is_empty() || !(total > 0.0) {
            return Err(err("polygon has zero area".into()));
        }
        let points = pts2.iter().map(|&(u, v)| [0, 1, 2].map(|k| centre[k] + u * e1[k] + v * e2[k])).collect();
        Ok(Slice { name: name.to_string(), centre, normal: n, polygon, points, weights: wts, basis: [e1, e2], greater_curvature: None })
    }

    /// A disk of `radius` as a regular `n_vertices`-gon (inscribed).
    pub fn disk(
        name: &str,
        centre: [f64; 3],
        normal: [f64; 3],
        radius: f64,
        n_vertices: usize,
        spacing: f64,
    ) -> Result<Slice> {
        let nn = norm(normal);
        if !(nn > 0.0) || !(radius > 0.0) || n_vertices < 3 {
            return Err(MetricsError::Slice {
                name: name.to_string(),
                message: format!(
                    "disk needs a normal, radius > 0 and ≥ 3 vertices (got {normal:?}, {radius}, {n_vertices})"
                ),
            });
        }
        let n = normal.map(|c| c / nn);
        let a = if n[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let e1 = normalize(sub(a, n.map(|c| c * dot(a, n))));
        let e2 = cross(n, e1);
        let poly = (0..n_vertices)
            .map(|i| {
                let t = i as f64 * std::f64::consts::TAU / n_vertices as f64;
                [0, 1, 2].map(|k| centre[k] + radius * (t.cos() * e1[k] + t.sin() * e2[k]))
            })
            .collect();
        Slice::new(name, centre, n, poly, spacing)
    }

    /// The valve ring (the authors' flow meter at the annulus): the disk of `radius` at the
    /// valve frame's z = 0, mapped by the valve placement, normal along the valve axis.
    pub fn valve_ring(placement: &crate::vessel::Placement, radius: f64, spacing: f64) -> Result<Slice> {
        let n = 256;
        let poly = (0..n)
            .map(|i| {
                let t = i as f64 * std::f64::consts::TAU / n as f64;
                placement.apply([radius * t.cos(), radius * t.sin(), 0.0])
            })
            .collect();
        Slice::new("valve ring", placement.translation, placement.rotate([0.0, 0.0, 1.0]), poly, spacing)
    }

    /// From a vessel's slice description.
    pub fn from_spec(spec: &crate::vessel::SliceSpec, spacing: f64) -> Result<Slice> {
        let mut s = Slice::new(&spec.name, spec.centre, spec.normal, spec.polygon.clone(), spacing)?;
        s.greater_curvature = Some(spec.greater_curvature);
        Ok(s)
    }

    /// Area A = Σ w (cm²): the polygon's area to round-off.
    pub fn area(&self) -> f64 {
        self.weights.iter().sum()
    }

    /// Area of the polygon by the shoelace formula in its plane (cm²), for checks.
    pub fn polygon_area(&self) -> f64 {
        let mut s = [0.0; 3];
        for i in 0..self.polygon.len() {
            let c =
                cross(sub(self.polygon[i], self.centre), sub(self.polygon[(i + 1) % self.polygon.len()], self.centre));
            for k in 0..3 {
                s[k] += c[k];
            }
        }
        0.5 * dot(s, self.normal).abs()
    }

    /// Sample u·n on an `nx`-wide raster of the polygon's bounding box in the plane (pixel
    /// centres), NaN outside the polygon.
    pub fn raster(&self, grid: &Grid, u: Faces<'_>, nx: usize) -> Result<SliceImage> {
        check_faces(grid, u)?;
        let [e1, e2] = self.basis;
        let p2: Vec<(f64, f64)> =
            self.polygon.iter().map(|p| (dot(sub(*p, self.centre), e1), dot(sub(*p, self.centre), e2))).collect();
        let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
        for q in &p2 {
            lo = (lo.0.min(q.0), lo.1.min(q.1));
            hi = (hi.0.max(q.0), hi.1.max(q.1));
        }
        let nx = nx.max(2);
        let px = (hi.0 - lo.0) / nx as f64;
        let ny = (((hi.1 - lo.1) / px).round() as usize).max(2);
        let py = (hi.1 - lo.1) / ny as f64;
        let e = grid.extent();
        let mut values = vec![f64::NAN; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let q = (lo.0 + (i as f64 + 0.5) * px, lo.1 + (j as f64 + 0.5) * py);
                if !point_in_polygon(q, &p2) {
                    continue;
                }
                let x = [0, 1, 2].map(|k| self.centre[k] + q.0 * e1[k] + q.1 * e2[k]);
                if (0..3).any(|a| !(x[a] >= grid.origin[a] && x[a] <= grid.origin[a] + e[a])) {
                    return Err(MetricsError::Outside { x: x[0], y: x[1], z: x[2], grid: grid.to_string() });
                }
                let v = [0, 1, 2].map(|a| trilinear(grid, Loc::Face(a), u[a], x));
                values[i + nx * j] = dot(v, self.normal);
            }
        }
        Ok(SliceImage { nx, ny, values, extent: [lo.0, hi.0, lo.1, hi.1] })
    }

    /// Integrate a velocity field over the slice at time `t_ns`.
    pub fn integrate(&self, grid: &Grid, u: Faces<'_>, t_ns: i64) -> Result<SliceIntegrals> {
        check_faces(grid, u)?;
        let e = grid.extent();
        let n = self.normal;
        let mut r =
            SliceIntegrals { t_ns, area: 0.0, flow: 0.0, normal_sq: 0.0, tangential_sq: 0.0, reverse_area: 0.0 };
        for (x, &w) in self.points.iter().zip(&self.weights) {
            for a in 0..3 {
                if !(x[a] >= grid.origin[a] && x[a] <= grid.origin[a] + e[a]) {
                    return Err(MetricsError::Outside { x: x[0], y: x[1], z: x[2], grid: grid.to_string() });
                }
            }
            let v = [0, 1, 2].map(|a| trilinear(grid, Loc::Face(a), u[a], *x));
            let un = dot(v, n);
            let vt = [v[0] - un * n[0], v[1] - un * n[1], v[2] - un * n[2]];
            r.area += w;
            r.flow += w * un;
            r.normal_sq += w * un * un;
            r.tangential_sq += w * dot(vt, vt);
            if un < 0.0 {
                r.reverse_area += w;
            }
        }
        for (what, v) in [("flow", r.flow), ("∬(u·n)²", r.normal_sq), ("∬|u_t|²", r.tangential_sq)] {
            if !v.is_finite() {
                return Err(MetricsError::NotFinite { what: format!("slice `{}` {what}", self.name), value: v, t_ns });
            }
        }
        Ok(r)
    }
}

/// Where the forward jet crosses a slice and which way the secondary flow turns
/// (docs/method.md, "Jet side and swirl").
///
/// With r = x − centre in the slice plane, u_n = u·n and u_t the in-plane velocity:
///
/// ```text
/// c     = ∬_{u_n > 0} r u_n dA / ∬_{u_n > 0} u_n dA      forward-flow centroid (cm)
/// angle = atan2(c·(n × g), c·g)                          from the greater curvature g (degrees)
/// Ω     = ∬ (r × u_t)·n dA / ∬ |r|² dA                   mean swirl (1/s)
/// ```
///
/// g is the unit direction of the greater curvature in the slice plane (from the centreline's
/// bend: away from its centre of curvature). The angle is 0 for a jet on the greater curvature,
/// ±180° on the lesser, positive towards n × g. Ω is the angular velocity of the rigid rotation
/// with the same angular momentum — exact for a rigid rotation under any quadrature — positive
/// when the secondary flow turns right-handed about the downstream normal n (anticlockwise seen
/// from downstream, looking back at the valve).
///
/// The raw integrals are kept (finite at every time, like [`SliceIntegrals`]): the forward flow
/// and its first moments along g and n × g; the centroid and its angle are formed from them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jet {
    pub t_ns: i64,
    /// ∬_{u·n > 0} u·n dA (ml/s).
    pub forward_flow: f64,
    /// ∬_{u·n > 0} (r·g) u·n dA and ∬_{u·n > 0} (r·(n × g)) u·n dA (cm·ml/s).
    pub moment: [f64; 2],
    pub swirl_1_s: f64,
}

impl Jet {
    /// |c_f| (cm); NaN without forward flow.
    pub fn centroid_offset_cm(&self) -> f64 {
        if self.forward_flow > 0.0 {
            self.moment[0].hypot(self.moment[1]) / self.forward_flow
        } else {
            f64::NAN
        }
    }

    /// The side of the jet from the greater curvature (degrees, (−180, 180]); NaN without
    /// forward flow.
    pub fn angle_deg(&self) -> f64 {
        if self.forward_flow > 0.0 {
            angle_deg(self.moment)
        } else {
            f64::NAN
        }
    }
}

/// atan2 of a jet's moments along (n × g, g), in degrees.
pub fn angle_deg(moment: [f64; 2]) -> f64 {
    moment[1].atan2(moment[0]).to_degrees()
}

impl Slice {
    /// [`Jet`] of the velocity field `u` on `grid`, with `greater` the greater-curvature
    /// direction (projected into the slice plane here; it must not be along the normal).
    pub fn jet(&self, grid: &Grid, u: Faces<'_>, greater: [f64; 3], t_ns: i64) -> Result<Jet> {
        check_faces(grid, u)?;
        let e = grid.extent();
        for x in &self.points {
            for a in 0..3 {
                if !(x[a] >= grid.origin[a] && x[a] <= grid.origin[a] + e[a]) {
                    return Err(MetricsError::Outside { x: x[0], y: x[1], z: x[2], grid: grid.to_string() });
                }
            }
        }
        self.jet_of(|x| [0, 1, 2].map(|a| trilinear(grid, Loc::Face(a), u[a], x)), greater, t_ns)
    }

    /// [`Jet`] of any velocity field given as a function of position.
    pub fn jet_of(&self, velocity: impl Fn([f64; 3]) -> [f64; 3], greater: [f64; 3], t_ns: i64) -> Result<Jet> {
        let n = self.normal;
        let gp = sub(greater, n.map(|c| c * dot(greater, n)));
        if !(norm(gp) > 1e-9 * norm(greater).max(f64::MIN_POSITIVE)) {
            return Err(MetricsError::Slice { name: self.name.clone(), message: format!("the greater-curvature direction {greater:?} has no component in the slice plane (normal {n:?})") });
        }
        let g = normalize(gp);
        let side = cross(n, g);
        let (mut fwd, mut c, mut ang, mut r2) = (0.0, [0.0; 3], 0.0, 0.0);
        for (x, &w) in self.points.iter().zip(&self.weights) {
            let r = sub(*x, self.centre);
            let r = sub(r, n.map(|k| k * dot(r, n)));
            let v = velocity(*x);
            let un = dot(v, n);
            if un > 0.0 {
                fwd += w * un;
                for k in 0..3 {
                    c[k] += w * un * r[k];
                }
            }
            let vt = sub(v, n.map(|k| k * un));
            ang += w * dot(cross(r, vt), n);
            r2 += w * dot(r, r);
        }
        let moment = [dot(c, g), dot(c, side)];
        let swirl = if r2 > 0.0 { ang / r2 } else { f64::NAN };
        for v in [fwd, moment[0], moment[1], swirl] {
            if !v.is_finite() {
                return Err(MetricsError::NotFinite { what: format!("slice `{}` jet", self.name), value: v, t_ns });
            }
        }
        Ok(Jet { t_ns, forward_flow: fwd, moment, swirl_1_s: swirl })
    }
}

/// The history of one slice's raw integrals over a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SliceSeries {
    pub name: String,
    pub records: Vec<SliceIntegrals>,
}

/// I1, I2, IR per output time, formed with the run's U_T.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceMetrics {
    pub name: String,
    /// U_T = max_t Q/A (cm/s) and when it occurred.
    pub u_t: f64,
    pub t_ns_of_u_t: i64,
    /// (t_ns, I1, I2, IR, Q/A) per output time.
    pub rows: Vec<(i64, f64, f64, f64, f64)>,
}

impl SliceSeries {
    pub fn new(name: &str) -> SliceSeries {
        SliceSeries { name: name.to_string(), records: Vec::new() }
    }

    pub fn push(&mut self, r: SliceIntegrals) {
        self.records.push(r);
    }

    /// Form I1, I2, IR with U_T = max over the records of Q/A.
    pub fn metrics(&self) -> Result<SliceMetrics> {
        let mut best = (f64::NEG_INFINITY, 0i64);
        for r in &self.records {
            let m = r.flow / r.area;
            if m > best.0 {
                best = (m, r.t_ns);
            }
        }
        let u_t = best.0;
        if !(u_t > 0.0) {
            return Err(MetricsError::NoForwardFlow {
                name: self.name.clone(),
                u_t: if self.records.is_empty() { 0.0 } else { u_t },
            });
        }
        let rows = self
            .records
            .iter()
            .map(|r| {
                let d = u_t * u_t * r.area;
                (
                    r.t_ns,
                    (r.normal_sq / d).sqrt(),
                    (r.tangential_sq / d).sqrt(),
                    r.reverse_area / r.area,
                    r.flow / r.area,
                )
            })
            .collect();
        Ok(SliceMetrics { name: self.name.clone(), u_t, t_ns_of_u_t: best.1, rows })
    }
}

fn dist_to_boundary(q: (f64, f64), poly: &[(f64, f64)]) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let l2 = dx * dx + dy * dy;
        let t = if l2 > 0.0 { (((q.0 - a.0) * dx + (q.1 - a.1) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
        let (ex, ey) = (a.0 + t * dx - q.0, a.1 + t * dy - q.1);
        best = best.min(ex * ex + ey * ey);
    }
    best.sqrt()
}

/// Sutherland–Hodgman: the part of `poly` inside the axis-aligned square.
fn clip_to_square(poly: &[(f64, f64)], u0: f64, v0: f64, u1: f64, v1: f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = poly.to_vec();
    // Each half-plane as (axis, bound, keep_greater).
    for (axis, bound, greater) in [(0, u0, true), (0, u1, false), (1, v0, true), (1, v1, false)] {
        let inp = std::mem::take(&mut out);
        if inp.is_empty() {
            break;
        }
        let coord = |p: (f64, f64)| if axis == 0 { p.0 } else { p.1 };
        let keep = |p: (f64, f64)| if greater { coord(p) >= bound } else { coord(p) <= bound };
        for i in 0..inp.len() {
            let (a, b) = (inp[i], inp[(i + 1) % inp.len()]);
            let (ka, kb) = (keep(a), keep(b));
            if ka {
                out.push(a);
            }
            if ka != kb {
                let t = (bound - coord(a)) / (coord(b) - coord(a));
                let mut p = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                if axis == 0 {
                    p.0 = bound;
                } else {
                    p.1 = bound;
                }
                out.push(p);
            }
        }
    }
    out
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    a.map(|c| c / n)
}

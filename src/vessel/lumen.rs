//! # The lumen on the grid: interior cell mask and the inlet/outlet patches
//!
//! Following the authors' feedback forcer (docs/method.md, "Feedback forces"):
//!
//! 1. the surface is sampled at spacing ≤ h/2 (each triangle on a barycentric lattice of
//!    n = ⌈longest edge / (h/2)⌉ steps, so no two neighbouring samples are more than h/2 apart);
//! 2. every cell holding a sample is *wall*, together with its +1 neighbours along each index
//!    direction (the 2 × 2 × 2 block): the wall is then at least two cells thick, so a
//!    26-connected fill cannot slip through it diagonally;
//! 3. the *interior* is flood-filled with 26-connectivity (breadth first) from the cell holding
//!    the centroid of the outlet polygon; all other cells are *exterior* (damped by the fluid).
//!
//! The inlet and outlet polygons (boundary loops of the surface lying on box faces) give the
//! pressure patches: the boundary faces whose centres lie inside the polygon (even–odd rule in
//! the face's plane). After the fill the mask is checked: an interior cell touching the box
//! boundary must do so through a patch face, or the fill leaked (a hole in the surface, or a
//! loop that is not on the face it claims) and construction fails with the cell named.

use std::collections::HashSet;

use super::error::VesselError;
use super::{polygon_plane, Result, Surface};
use crate::geometry::{norm, point_in_polygon, sub};
use crate::grid::Grid;

/// What a cell is, for the fluid's damping and for the metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum CellKind {
    /// Outside the vessel: flow is damped.
    Exterior = 0,
    /// Holds (or neighbours) a wall sample.
    Wall = 1,
    /// Inside the lumen (flood-filled).
    Interior = 2,
}

/// A cell classification on a grid, first index fastest.
#[derive(Debug, Clone, PartialEq)]
pub struct CellMask {
    pub grid: Grid,
    pub kind: Vec<CellKind>,
}

impl CellMask {
    pub fn at(&self, i: usize, j: usize, k: usize) -> CellKind {
        self.kind[Grid::index(self.grid.n, i, j, k)]
    }

    pub fn count(&self, kind: CellKind) -> usize {
        self.kind.iter().filter(|&&c| c == kind).count()
    }

    /// `true` for interior cells, as a plain array for the fluid's damping mask.
    pub fn interior(&self) -> Vec<bool> {
        self.kind.iter().map(|&c| c == CellKind::Interior).collect()
    }
}

/// A pressure patch: the box-face faces inside a vessel cross-section.
#[derive(Debug, Clone, PartialEq)]
pub struct Patch {
    pub name: String,
    /// The face's normal axis (0, 1, 2) and side (`high` = the face at origin + n·h).
    pub axis: usize,
    pub high: bool,
    /// Indices (i, j, k) of the patch's faces in the `Loc::Face(axis)` array.
    pub faces: Vec<[usize; 3]>,
    /// The cross-section polygon on the face (cm).
    pub polygon: Vec<[f64; 3]>,
    pub centroid: [f64; 3],
    /// Area of the polygon (cm²); the discrete area is `faces.len()·h²`.
    pub polygon_area: f64,
}

impl Patch {
    /// Outward unit normal of the box face.
    pub fn outward_normal(&self) -> [f64; 3] {
        let mut n = [0.0; 3];
        n[self.axis] = if self.high { 1.0 } else { -1.0 };
        n
    }

    /// Discrete area `faces.len()·h²` (cm²).
    pub fn area(&self, h: f64) -> f64 {
        self.faces.len() as f64 * h * h
    }

    pub fn face_name(&self) -> String {
        format!("{}{}", ["x", "y", "z"][self.axis], if self.high { "+" } else { "−" })
    }
}

/// The interior mask and both patches.
#[derive(Debug, Clone, PartialEq)]
pub struct Lumen {
    pub mask: CellMask,
    pub inlet: Patch,
    pub outlet: Patch,
}

impl std::fmt::Display for Lumen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let h = self.mask.grid.h;
        write!(
            f,
            "lumen: {} interior / {} wall / {} exterior cells; inlet on {} ({} faces, {:.3} cm²), outlet on {} ({} faces, {:.3} cm²)",
            self.mask.count(CellKind::Interior),
            self.mask.count(CellKind::Wall),
            self.mask.count(CellKind::Exterior),
            self.inlet.face_name(),
            self.inlet.faces.len(),
            self.inlet.area(h),
            self.outlet.face_name(),
            self.outlet.faces.len(),
            self.outlet.area(h)
        )
    }
}

/// Samples on every triangle at spacing ≤ `spacing` (the vertices included), in a fixed order
/// that depends only on the triangles' coordinates and vertex order.
pub fn resample(surface: &Surface, spacing: f64, mut f: impl FnMut([f64; 3])) {
    for t in &surface.triangles {
        let [a, b, c] = t.map(|i| surface.points[i as usize]);
        let e = [norm(sub(b, a)), norm(sub(c, b)), norm(sub(a, c))];
        let n = (e.iter().cloned().fold(0.0, f64::max) / spacing).ceil().max(1.0) as usize;
        for i in 0..=n {
            for j in 0..=(n - i) {
                let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                let w = 1.0 - u - v;
                f([0, 1, 2].map(|k| w * a[k] + u * b[k] + v * c[k]));
            }
        }
    }
}

/// Which box face a loop lies on (axis, high), within `tol` (cm).
fn loop_face(grid: &Grid, poly: &[[f64; 3]], name: &str, tol: f64) -> Result<(usize, bool)> {
    let ext = grid.extent();
    let mut best = (f64::INFINITY, 0usize, false);
    for axis in 0..3 {
        for high in [false, true] {
            let plane = grid.origin[axis] + if high { ext[axis] } else { 0.0 };
            let d = poly.iter().map(|p| (p[axis] - plane).abs()).fold(0.0, f64::max);
            if d < best.0 {
                best = (d, axis, high);
            }
        }
    }
    let (d, axis, high) = best;
    if !(d <= tol) {
        return Err(VesselError::DoesNotFit {
            what: format!(
                "the {name} loop is not on a box face: nearest is {}{} with a vertex {d:.4} cm off it (tolerance {tol:.4} cm = h/4); extend the vessel to the face or move the box",
                ["x", "y", "z"][axis],
                if high { "+" } else { "−" }
            ),
            grid: grid.to_string(),
        });
    }
    Ok((axis, high))
}

/// The patch for a loop polygon on a box face.
pub fn make_patch(grid: &Grid, name: &str, poly: Vec<[f64; 3]>) -> Result<Patch> {
    let (axis, high) = loop_face(grid, &poly, name, 0.25 * grid.h)?;
    let (b, c) = ((axis + 1) % 3, (axis + 2) % 3);
    let (b, c) = (b.min(c), b.max(c));
    let p2: Vec<(f64, f64)> = poly.iter().map(|p| (p[b], p[c])).collect();
    let n = grid.n;
    let fi = if high { n[axis] } else { 0 };
    let mut faces = Vec::new();
    for jc in 0..n[c] {
        for jb in 0..n[b] {
            let q = (grid.origin[b] + (jb as f64 + 0.5) * grid.h, grid.origin[c] + (jc as f64 + 0.5) * grid.h);
            if point_in_polygon(q, &p2) {
                let mut idx = [0; 3];
                idx[axis] = fi;
                idx[b] = jb;
                idx[c] = jc;
                faces.push(idx);
            }
        }
    }
    if faces.is_empty() {
        return Err(VesselError::DoesNotFit {
            what: format!("the {name} polygon on the box face covers no face centre (too small for h = {} cm)", grid.h),
            grid: grid.to_string(),
        });
    }
    let (centroid, _, area) = polygon_plane(&poly);
    Ok(Patch { name: name.to_string(), axis, high, faces, polygon: poly, centroid, polygon_area: area })
}

/// Classify the grid's cells and find the patches for a surface whose loops `inlet` and
/// `outlet` lie on box faces.
pub fn build_lumen(grid: &Grid, surface: &Surface, inlet: usize, outlet: usize) -> Result<Lumen> {
    if grid.n.contains(&0) || !(grid.h.is_finite() && grid.h > 0.0) {
        return Err(VesselError::DoesNotFit {
            what: "the grid has no cells or a non-positive h".into(),
            grid: grid.to_string(),
        });
    }
    let nl = surface.loops.len();
    if inlet >= nl || outlet >= nl || inlet == outlet {
        return Err(VesselError::Fill(format!(
            "inlet loop {inlet} / outlet loop {outlet} invalid: the surface has {nl} loops (need two distinct)"
        )));
    }
    let h = grid.h;
    let n = grid.n;
    let poly = |l: usize| surface.loops[l].iter().map(|&i| surface.points[i as usize]).collect::<Vec<_>>();
    let inlet_p = make_patch(grid, "inlet", poly(inlet))?;
    let outlet_p = make_patch(grid, "outlet", poly(outlet))?;

    // 1–2: mark wall cells.
    let mut kind = vec![CellKind::Exterior; grid.cells()];
    let mut outside: Option<[f64; 3]> = None;
    let cell_of = |p: [f64; 3]| -> Option<[usize; 3]> {
        let mut c = [0usize; 3];
        for a in 0..3 {
            let u = (p[a] - grid.origin[a]) / h;
            // Samples on the box faces (the loops) belong to the boundary cells.
            if !(u >= -0.5 && u <= n[a] as f64 + 0.5) {
                return None;
            }
            c[a] = (u.floor().max(0.0) as usize).min(n[a] - 1);
        }
        Some(c)
    };
    resample(surface, 0.5 * h, |p| match cell_of(p) {
        Some([i, j, k]) => {
            for dk in 0..2 {
                for dj in 0..2 {
                    for di in 0..2 {
                        let (ii, jj, kk) = (i + di, j + dj, k + dk);
                        if ii < n[0] && jj < n[1] && kk < n[2] {
                            kind[Grid::index(n, ii, jj, kk)] = CellKind::Wall;
                        }
                    }
                }
            }
        }
        None => {
            outside.get_or_insert(p);
        }
    });
    if let Some(p) = outside {
        return Err(VesselError::DoesNotFit {
            what: format!("surface point ({:.4}, {:.4}, {:.4}) cm is outside the box", p[0], p[1], p[2]),
            grid: grid.to_string(),
        });
    }

    // 3: flood fill from the outlet centroid's cell.
    let seed = cell_of(outlet_p.centroid)
        .ok_or_else(|| VesselError::Fill(format!("outlet centroid {:?} outside the box", outlet_p.centroid)))?;
    let s = Grid::index(n, seed[0], seed[1], seed[2]);
    if kind[s] == CellKind::Wall {
        return Err(VesselError::Fill(format!(
            "the outlet centroid's cell {seed:?} is a wall cell: the outlet is too small for h = {h} cm (radius must exceed about 2h)"
        )));
    }
    let mut stack = vec![s];
    kind[s] = CellKind::Interior;
    while let Some(c) = stack.pop() {
        let (i, j, k) = (c % n[0], (c / n[0]) % n[1], c / (n[0] * n[1]));
        for dk in -1i64..=1 {
            let kk = k as i64 + dk;
            if kk < 0 || kk >= n[2] as i64 {
                continue;
            }
            for dj in -1i64..=1 {
                let jj = j as i64 + dj;
                if jj < 0 || jj >= n[1] as i64 {
                    continue;
                }
                for di in -1i64..=1 {
                    let ii = i as i64 + di;
                    if ii < 0 || ii >= n[0] as i64 {
                        continue;
                    }
                    let q = Grid::index(n, ii as usize, jj as usize, kk as usize);
                    if kind[q] == CellKind::Exterior {
                        kind[q] = CellKind::Interior;
                        stack.push(q);
                    }
                }
            }
        }
    }

    // Leak check: interior cells on the boundary must touch it through a patch face.
    let patch_faces: [HashSet<[usize; 3]>; 2] =
        [inlet_p.faces.iter().copied().collect(), outlet_p.faces.iter().copied().collect()];
    let patches = [&inlet_p, &outlet_p];
    let mut inlet_reached = false;
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let ijk = [i, j, k];
                if ![0, 1, 2].iter().any(|&a| ijk[a] == 0 || ijk[a] == n[a] - 1)
                    || kind[Grid::index(n, i, j, k)] != CellKind::Interior
                {
                    continue;
                }
                for axis in 0..3 {
                    for high in [false, true] {
                        let on = if high { ijk[axis] == n[axis] - 1 } else { ijk[axis] == 0 };
                        if !on {
                            continue;
                        }
                        let mut f = ijk;
                        if high {
                            f[axis] += 1;
                        }
                        let hit = (0..2).find(|&p| {
                            patches[p].axis == axis && patches[p].high == high && patch_faces[p].contains(&f)
                        });
                        match hit {
                            Some(0) => inlet_reached = true,
                            Some(_) => {}
                            None => {
                                return Err(VesselError::Fill(format!(
                                    "the interior leaks to the box face {}{} at cell ({i}, {j}, {k}), outside the inlet and outlet patches: the surface has a hole there or does not fit the box",
                                    ["x", "y", "z"][axis],
                                    if high { "+" } else { "−" }
                                )))
                            }
                        }
                    }
                }
            }
        }
    }
    if !inlet_reached {
        return Err(VesselError::Fill(format!(
            "the fill from the outlet never reaches the inlet patch on {} ({} faces): the lumen is blocked (h = {h} cm too coarse for the narrowest section?)",
            inlet_p.face_name(),
            inlet_p.faces.len()
        )));
    }
    Ok(Lumen { mask: CellMask { grid: *grid, kind }, inlet: inlet_p, outlet: outlet_p })
}

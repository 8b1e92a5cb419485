//! Grid fields: face-centred vectors ([`FaceField`], one array per component, component a on
//! the faces normal to a) and cell-centred scalars ([`CellField`]). Layout and index
//! conventions are those of [`crate::grid`]; the MAC cell is drawn there.
//!
//! Discrete operators defined here (second order on the uniform grid):
//! - divergence, face → cell: (D u)_c = Σ_a (u_a(c + e_a) − u_a(c)) / h;
//! - interpolation face → cell centre: ū_a(c) = ½ (u_a(c) + u_a(c + e_a)).

use super::real::Real;
use crate::grid::{Grid, Loc};
use rayon::prelude::*;

/// A vector field on the faces: `c[a]` holds component a at the faces normal to axis a, with
/// dims `grid.dims(Loc::Face(a))`.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceField<T: Real = f64> {
    pub grid: Grid,
    pub c: [Vec<T>; 3],
}

/// A scalar field at the cell centres, dims `grid.n`.
#[derive(Debug, Clone, PartialEq)]
pub struct CellField<T: Real = f64> {
    pub grid: Grid,
    pub v: Vec<T>,
}

impl<T: Real> FaceField<T> {
    pub fn zeros(grid: Grid) -> Self {
        FaceField {
            grid,
            c: [0, 1, 2].map(|a| vec![T::ZERO; grid.len(Loc::Face(a))]),
        }
    }

    /// Sample `f(axis, position)` at every face centre (`f` returns component `axis`).
    pub fn from_fn(grid: Grid, f: impl Fn(usize, [f64; 3]) -> f64 + Sync) -> Self {
        let c = [0, 1, 2].map(|a| {
            (0..grid.len(Loc::Face(a)))
                .into_par_iter()
                .map(|idx| T::from_f64(f(a, grid.position_at(Loc::Face(a), idx))))
                .collect()
        });
        FaceField { grid, c }
    }

    /// Array dims of component `a`.
    pub fn dims(&self, a: usize) -> [usize; 3] {
        self.grid.dims(Loc::Face(a))
    }

    /// Set every value to zero (keeps the allocation).
    pub fn fill_zero(&mut self) {
        for c in &mut self.c {
            c.par_iter_mut().for_each(|x| *x = T::ZERO);
        }
    }

    /// Largest |value| over all components.
    pub fn max_abs(&self) -> f64 {
        self.c.iter().map(|c| max_abs(c)).fold(0.0, f64::max)
    }

    /// Velocity interpolated to cell centres, interleaved `[u0, v0, w0, u1, …]` in f64 (for
    /// output and metrics).
    pub fn cell_centred(&self) -> Vec<f64> {
        let g = self.grid;
        let n = g.n;
        let mut out = vec![0.0; 3 * g.cells()];
        out.par_chunks_mut(3 * n[0] * n[1])
            .enumerate()
            .for_each(|(k, plane)| {
                for j in 0..n[1] {
                    for i in 0..n[0] {
                        let o = 3 * (i + n[0] * j);
                        for a in 0..3 {
                            let d = g.dims(Loc::Face(a));
                            let lo = Grid::index(d, i, j, k);
                            let step = [1, d[0], d[0] * d[1]][a];
                            plane[o + a] =
                                0.5 * (self.c[a][lo].to_f64() + self.c[a][lo + step].to_f64());
                        }
                    }
                }
            });
        out
    }
}

impl<T: Real> CellField<T> {
    pub fn zeros(grid: Grid) -> Self {
        CellField {
            grid,
            v: vec![T::ZERO; grid.cells()],
        }
    }

    /// Sample `f(position)` at every cell centre.
    pub fn from_fn(grid: Grid, f: impl Fn([f64; 3]) -> f64 + Sync) -> Self {
        let n = grid.n;
        let v = (0..grid.cells())
            .into_par_iter()
            .map(|idx| {
                let (i, j, k) = (idx % n[0], (idx / n[0]) % n[1], idx / (n[0] * n[1]));
                T::from_f64(f(grid.position(Loc::Cell, i, j, k)))
            })
            .collect();
        CellField { grid, v }
    }

    pub fn max_abs(&self) -> f64 {
        max_abs(&self.v)
    }
}

/// Largest |x| of a slice (f64), in parallel.
pub fn max_abs<T: Real>(x: &[T]) -> f64 {
    x.par_iter()
        .map(|v| v.to_f64().abs())
        .reduce(|| 0.0, f64::max)
}

/// (D u)_c = Σ_a (u_a(c + e_a) − u_a(c)) / h into `out` (1/s), every cell.
pub fn divergence<T: Real>(u: &FaceField<T>, out: &mut CellField<T>) {
    scaled_face_sums(u, T::from_f64(1.0 / u.grid.h), &mut out.v);
}

/// out_c = (Σ_a (u_a(c + e_a) − u_a(c))) · scale, every cell of u's grid (x fastest): h·(D u)
/// times `scale`; the divergence and the projection's right-hand side.
pub(crate) fn scaled_face_sums<T: Real>(u: &FaceField<T>, scale: T, out: &mut [T]) {
    let g = u.grid;
    let n = g.n;
    let d = [0, 1, 2].map(|a| g.dims(Loc::Face(a)));
    out.par_chunks_mut(n[0] * n[1])
        .enumerate()
        .for_each(|(k, plane)| {
            for j in 0..n[1] {
                let ux = &u.c[0][Grid::index(d[0], 0, j, k)..];
                let vy0 = &u.c[1][Grid::index(d[1], 0, j, k)..];
                let vy1 = &u.c[1][Grid::index(d[1], 0, j + 1, k)..];
                let wz0 = &u.c[2][Grid::index(d[2], 0, j, k)..];
                let wz1 = &u.c[2][Grid::index(d[2], 0, j, k + 1)..];
                let row = &mut plane[n[0] * j..n[0] * (j + 1)];
                for i in 0..n[0] {
                    row[i] = (ux[i + 1] - ux[i] + vy1[i] - vy0[i] + wz1[i] - wz0[i]) * scale;
                }
            }
        });
}

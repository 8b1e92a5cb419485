//! # Trilinear interpolation on the MAC grid
//!
//! A quantity sampled at x_ijk = origin + h·(i + o₀, j + o₁, k + o₂) — o = (½, ½, ½) for cell
//! centres, o_a = 0 on the a-faces for velocity component a (see `grid`) — is interpolated at
//! x by
//!
//!     q(x) = Σ_{corners} w₀ w₁ w₂ q_ijk,   w = 1 − ξ or ξ,   ξ_b = (x_b − origin_b)/h − o_b − ⌊·⌋,
//!
//! exact for fields linear in each coordinate (so for any affine field), second-order accurate
//! for smooth ones (error ≤ h²/8 · max|∂²q|, per axis). Within half a cell of a box face, where
//! a sample lattice ends, the nearest samples are used (constant extrapolation normal to the
//! face); points outside the box are an error.

use super::error::MetricsError;
use super::Result;
use crate::grid::{Grid, Loc};

/// The three face-velocity arrays of a MAC field, `Loc::Face(0)`, `Face(1)`, `Face(2)`.
pub type Faces<'a> = [&'a [f64]; 3];

/// Check a face field's lengths against the grid (which must have cells).
pub fn check_faces(grid: &Grid, u: Faces<'_>) -> Result<()> {
    check_grid(grid)?;
    for a in 0..3 {
        let expected = grid.len(Loc::Face(a));
        if u[a].len() != expected {
            return Err(MetricsError::BadLength {
                name: format!("u[{a}]"),
                len: u[a].len(),
                expected,
                grid: grid.to_string(),
            });
        }
    }
    Ok(())
}

fn check_grid(grid: &Grid) -> Result<()> {
    if grid.n.contains(&0) || !(grid.h.is_finite() && grid.h > 0.0) {
        return Err(MetricsError::EmptyGrid { grid: grid.to_string() });
    }
    Ok(())
}

fn inside(grid: &Grid, x: [f64; 3]) -> Result<()> {
    check_grid(grid)?;
    let e = grid.extent();
    for a in 0..3 {
        let tol = 1e-12 * (1.0 + e[a]);
        if !(x[a] >= grid.origin[a] - tol && x[a] <= grid.origin[a] + e[a] + tol) {
            return Err(MetricsError::Outside { x: x[0], y: x[1], z: x[2], grid: grid.to_string() });
        }
    }
    Ok(())
}

/// Trilinear interpolation of `data` (at `loc`) to x. No bounds check on x (callers check).
#[inline]
pub fn trilinear(grid: &Grid, loc: Loc, data: &[f64], x: [f64; 3]) -> f64 {
    let d = grid.dims(loc);
    let mut i0 = [0usize; 3];
    let mut w1 = [0.0f64; 3];
    for b in 0..3 {
        let off = match loc {
            Loc::Face(a) if a == b => 0.0,
            _ => 0.5,
        };
        let u = (x[b] - grid.origin[b]) / grid.h - off;
        if d[b] == 1 {
            i0[b] = 0;
            w1[b] = 0.0;
            continue;
        }
        let fl = u.floor();
        let i = (fl.max(0.0) as usize).min(d[b] - 2);
        i0[b] = i;
        w1[b] = (u - i as f64).clamp(0.0, 1.0);
    }
    let mut q = 0.0;
    for dk in 0..2 {
        let wk = if dk == 0 { 1.0 - w1[2] } else { w1[2] };
        if wk == 0.0 {
            continue;
        }
        for dj in 0..2 {
            let wj = if dj == 0 { 1.0 - w1[1] } else { w1[1] };
            if wj == 0.0 {
                continue;
            }
            for di in 0..2 {
                let wi = if di == 0 { 1.0 - w1[0] } else { w1[0] };
                if wi == 0.0 {
                    continue;
                }
                q += wi * wj * wk * data[Grid::index(d, i0[0] + di, i0[1] + dj, i0[2] + dk)];
            }
        }
    }
    q
}

/// Velocity (cm/s) at x from the MAC faces, each component interpolated on its own lattice.
pub fn velocity_at(grid: &Grid, u: Faces<'_>, x: [f64; 3]) -> Result<[f64; 3]> {
    check_faces(grid, u)?;
    inside(grid, x)?;
    Ok([0, 1, 2].map(|a| trilinear(grid, Loc::Face(a), u[a], x)))
}

/// Cell-centred pressure (dyn/cm²) at x: a pressure probe.
pub fn pressure_at(grid: &Grid, p: &[f64], x: [f64; 3]) -> Result<f64> {
    if p.len() != grid.cells() {
        return Err(MetricsError::BadLength {
            name: "p".into(),
            len: p.len(),
            expected: grid.cells(),
            grid: grid.to_string(),
        });
    }
    inside(grid, x)?;
    Ok(trilinear(grid, Loc::Cell, p, x))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(grid: &Grid, loc: Loc, f: impl Fn([f64; 3]) -> f64) -> Vec<f64> {
        let d = grid.dims(loc);
        let mut v = vec![0.0; d[0] * d[1] * d[2]];
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    v[Grid::index(d, i, j, k)] = f(grid.position(loc, i, j, k));
                }
            }
        }
        v
    }

    #[test]
    fn affine_fields_are_exact_and_quadratics_converge_at_second_order() {
        // Affine: exact to round-off (≈ 1e-13 relative for values of order 10).
        let aff = |x: [f64; 3]| 3.0 + 2.0 * x[0] - 1.5 * x[1] + 0.25 * x[2];
        let g = Grid::new([7, 5, 6], 0.3, [-1.0, 0.2, 0.5]);
        let p = fill(&g, Loc::Cell, aff);
        let u: Vec<Vec<f64>> = (0..3).map(|a| fill(&g, Loc::Face(a), |x| aff(x) * (a as f64 + 1.0))).collect();
        // Points inside the hull of every sample lattice (beyond it values are held constant).
        for q in [[-0.5, 0.5, 0.9], [0.7, 1.1, 2.0], [0.9, 0.8, 1.55]] {
            assert!((pressure_at(&g, &p, q).unwrap() - aff(q)).abs() < 1e-12);
            let v = velocity_at(&g, [&u[0], &u[1], &u[2]], q).unwrap();
            for a in 0..3 {
                assert!((v[a] - aff(q) * (a as f64 + 1.0)).abs() < 1e-12);
            }
        }
        assert!(pressure_at(&g, &p, [5.0, 0.5, 0.9]).is_err());
        // Quadratic: error ∝ h²; halving h must cut it by ≈ 4 (observed order in [1.8, 2.2]).
        let quad = |x: [f64; 3]| (x[0] * x[0] + 0.5 * x[1] * x[2]).sin();
        // Max over scattered points: a single point's error constant depends on where it falls
        // in its cell, which changes with n.
        let pts: Vec<[f64; 3]> = (0..64)
            .map(|i| [0, 1, 2].map(|a| 0.1 + 0.8 * ((i * (3 + 2 * a) + 1) as f64 * 0.6180339887).fract()))
            .collect();
        let err = |n: usize| {
            let g = Grid::new([n, n, n], 1.0 / n as f64, [0.0; 3]);
            let p = fill(&g, Loc::Cell, quad);
            pts.iter().map(|&q| (pressure_at(&g, &p, q).unwrap() - quad(q)).abs()).fold(0.0, f64::max)
        };
        let (e1, e2, e3) = (err(16), err(32), err(64));
        let (o1, o2) = ((e1 / e2).log2(), (e2 / e3).log2());
        assert!(
            (1.6..2.4).contains(&o1) && (1.6..2.4).contains(&o2),
            "orders {o1}, {o2} (errors {e1:e}, {e2:e}, {e3:e})"
        );
    }
}

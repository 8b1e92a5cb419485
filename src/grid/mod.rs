//! # The uniform staggered (MAC) grid
//!
//! A box `[origin, origin + n·h]` split into `n[0] × n[1] × n[2]` cubic cells of side `h` (cm).
//! Pressure lives at cell centres; each velocity component lives at the centres of the cell
//! faces normal to it (Harlow & Welch 1965). One cell, seen along z:
//!
//! ```text
//!            y
//!            ^      v(i, j+1, k)
//!            |   +------^------+
//!            |   |             |
//!            |   |             |
//!   u(i,j,k) |   >   p(i,j,k)  >  u(i+1, j, k)
//!            |   |             |
//!            |   |             |
//!            |   +------^------+
//!            |      v(i, j, k)
//!            +-------------------> x
//! ```
//!
//! Index conventions (used by every module):
//! - cell (i, j, k), 0 ≤ i < n0 …, centre at origin + h·(i + ½, j + ½, k + ½);
//! - x-face (i, j, k), 0 ≤ i ≤ n0, 0 ≤ j < n1, 0 ≤ k < n2, centre at origin + h·(i, j + ½, k + ½);
//!   y- and z-faces likewise. Face (i, …) on axis a is the low face of cell i along a.
//! - Linear index: first index fastest, `i + nx·(j + ny·k)` with the array's own dims.

use serde::{Deserialize, Serialize};

/// Location of a grid quantity: visible in names and types wherever fields are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Loc {
    Cell,
    /// Faces normal to axis 0, 1 or 2.
    Face(usize),
}

/// Geometry of a uniform MAC grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// Cells per axis.
    pub n: [usize; 3],
    /// Cell side (cm).
    pub h: f64,
    /// Low corner of the box (cm).
    pub origin: [f64; 3],
}

impl Grid {
    pub fn new(n: [usize; 3], h: f64, origin: [f64; 3]) -> Grid {
        Grid { n, h, origin }
    }

    /// Total number of cells.
    pub fn cells(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    /// Array dimensions of a quantity at `loc`.
    pub fn dims(&self, loc: Loc) -> [usize; 3] {
        match loc {
            Loc::Cell => self.n,
            Loc::Face(a) => {
                let mut d = self.n;
                d[a] += 1;
                d
            }
        }
    }

    /// Number of values stored at `loc`.
    pub fn len(&self, loc: Loc) -> usize {
        let d = self.dims(loc);
        d[0] * d[1] * d[2]
    }

    /// Linear index of (i, j, k) in an array with dims `d`.
    #[inline(always)]
    pub fn index(d: [usize; 3], i: usize, j: usize, k: usize) -> usize {
        i + d[0] * (j + d[1] * k)
    }

    /// (i, j, k) of the linear index `idx` in an array with dims `d` (the inverse of
    /// [`Grid::index`]).
    #[inline]
    pub fn unindex(d: [usize; 3], idx: usize) -> [usize; 3] {
        [idx % d[0], (idx / d[0]) % d[1], idx / (d[0] * d[1])]
    }

    /// Physical position (cm) of the sample with linear index `idx` in the array at `loc`.
    pub fn position_at(&self, loc: Loc, idx: usize) -> [f64; 3] {
        let [i, j, k] = Self::unindex(self.dims(loc), idx);
        self.position(loc, i, j, k)
    }

    /// Physical position (cm) of the sample (i, j, k) at `loc`.
    pub fn position(&self, loc: Loc, i: usize, j: usize, k: usize) -> [f64; 3] {
        let mut off = [0.5, 0.5, 0.5];
        if let Loc::Face(a) = loc {
            off[a] = 0.0;
        }
        [
            self.origin[0] + self.h * (i as f64 + off[0]),
            self.origin[1] + self.h * (j as f64 + off[1]),
            self.origin[2] + self.h * (k as f64 + off[2]),
        ]
    }

    /// Box extent (cm) along each axis.
    pub fn extent(&self) -> [f64; 3] {
        [self.n[0] as f64 * self.h, self.n[1] as f64 * self.h, self.n[2] as f64 * self.h]
    }
}

impl std::fmt::Display for Grid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let e = self.extent();
        write!(
            f,
            "MAC grid {}×{}×{} cells, h = {} cm, box {:.3}×{:.3}×{:.3} cm at ({}, {}, {})",
            self.n[0], self.n[1], self.n[2], short(self.h), e[0], e[1], e[2], short(self.origin[0]), short(self.origin[1]), short(self.origin[2])
        )
    }
}

/// A length for people: at most 9 decimals, trailing zeros dropped, so that the float noise of
/// a sum (−2.4000000000000004) does not reach the page.
fn short(x: f64) -> String {
    let s = format!("{x:.9}");
    let s = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { &s };
    if s == "-0" { "0".into() } else { s.to_string() }
}

/// One of the six faces of the box: `axis` (0, 1, 2) and which end (`high` = the face at
/// origin + n·h along that axis). Boundary-face samples on a side are indexed by the two
/// tangential cell indices (t0, t1) in increasing axis order, linear index `t0 + m0·t1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Side {
    pub axis: usize,
    pub high: bool,
}

impl Side {
    pub const X_LO: Side = Side { axis: 0, high: false };
    pub const X_HI: Side = Side { axis: 0, high: true };
    pub const Y_LO: Side = Side { axis: 1, high: false };
    pub const Y_HI: Side = Side { axis: 1, high: true };
    pub const Z_LO: Side = Side { axis: 2, high: false };
    pub const Z_HI: Side = Side { axis: 2, high: true };
    /// All six, in the order used for per-side arrays: x−, x+, y−, y+, z−, z+.
    pub const ALL: [Side; 6] = [Side::X_LO, Side::X_HI, Side::Y_LO, Side::Y_HI, Side::Z_LO, Side::Z_HI];

    /// Position of this side in [`Side::ALL`].
    pub fn id(self) -> usize {
        2 * self.axis + self.high as usize
    }

    /// The two tangential axes, in increasing order.
    pub fn tangential(self) -> [usize; 2] {
        match self.axis {
            0 => [1, 2],
            1 => [0, 2],
            _ => [0, 1],
        }
    }

    /// Sign of the outward normal along `axis`: −1 on a low side, +1 on a high side.
    pub fn outward_sign(self) -> f64 {
        if self.high {
            1.0
        } else {
            -1.0
        }
    }

    /// Short name, e.g. "x-" or "z+".
    pub fn name(self) -> &'static str {
        ["x-", "x+", "y-", "y+", "z-", "z+"][self.id()]
    }
}

impl std::fmt::Display for Side {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Grid {
    /// Number of boundary-face samples on `side` along its two tangential axes.
    pub fn side_dims(&self, side: Side) -> [usize; 2] {
        let [a, b] = side.tangential();
        [self.n[a], self.n[b]]
    }

    /// Centre (cm) of the boundary face on `side` with tangential cell indices (t0, t1).
    pub fn side_face_position(&self, side: Side, t0: usize, t1: usize) -> [f64; 3] {
        let [a, b] = side.tangential();
        let mut x = [0.0; 3];
        x[side.axis] = self.origin[side.axis] + if side.high { self.extent()[side.axis] } else { 0.0 };
        x[a] = self.origin[a] + self.h * (t0 as f64 + 0.5);
        x[b] = self.origin[b] + self.h * (t1 as f64 + 0.5);
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box origin that is the sum of lengths prints as the length, not its float noise.
    #[test]
    fn printed_lengths_carry_no_float_noise() {
        let g = Grid::new([4, 3, 2], 0.1, [-8.0, -0.8 - 1.6, 0.1 + 0.2]);
        assert_eq!(g.origin[1], -2.4000000000000004);
        let s = g.to_string();
        assert!(s.ends_with("h = 0.1 cm, box 0.400×0.300×0.200 cm at (-8, -2.4, 0.3)"), "{s}");
        assert_eq!(short(-0.0), "0");
        assert_eq!(short(1.5e-10), "0");
        assert_eq!(short(0.0375), "0.0375");
    }
}

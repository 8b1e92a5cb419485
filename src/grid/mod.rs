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
            self.n[0], self.n[1], self.n[2], self.h, e[0], e[1], e[2], self.origin[0], self.origin[1], self.origin[2]
        )
    }
}

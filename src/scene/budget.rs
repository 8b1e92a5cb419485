//! # Budget: what a 3D scene will take, before anything large is allocated
//!
//! Every 3D scene first works out its grid (cells) and its markers (wall points, valve and
//! scaffold points) from its parameters alone — no field, mask or point array is allocated —
//! and turns them into a memory estimate:
//!
//! ```text
//!   bytes ≈ cells · B_cell(precision) + valve points · B_valve(N) + wall points · B_marker + process
//! ```
//!
//! - B_cell counts the arrays the run holds per cell: velocity, predicted velocity and
//!   convective history (3 face fields, 9 values), pressure, previous pressure and the
//!   divergence (3), the preconditioned CG's r, z, d, q (4), the IB body force and mid-step
//!   velocity (2 face fields, 6), the flow-averaging field of the inlet penalty (3); in f32
//!   the multigrid's levels (x, b, r, two transfer scratch arrays and the face coefficients,
//!   8/7 of the fine level over all levels); the masks (outside, interior, lumen: 1 byte
//!   each); and the checkpoint written at the end, which copies u, N, p, pⁿ⁻¹ (8 values) into
//!   a saved state and encodes that as f64 into one buffer before it goes to disk; and the
//!   time-step policy's rollback snapshot (`scene::dt_policy`), the same encoding (8 values),
//!   held all run.
//! - B_marker counts a marker's position, target position, velocity, force, the midpoint
//!   position and two interpolated velocities (7 × 24 bytes), its interpolation weights (3
//!   components × 3 axes × 5 kernel values in f64 and their base indices), the bucketing keys
//!   and its share of the links, springs and targets. A wall point (a target, nothing else)
//!   measures about that; a valve or scaffold point measures more, [`valve_marker_bytes`].
//! - What the arrays above do not itemise is measured and added (BENCHMARKS.md, "Memory",
//!   short runs of the aorta and tube scenes and of the valve alone at N = 96, 192, 384):
//!   [`CELL_REMAINDER_F64`] / [`CELL_REMAINDER_F32`] per cell, and per valve point a remainder
//!   that grows with N (a valve point carries about 1.8 links and a scaffold point 2.7 springs,
//!   where a wall point has none; the valve's build solves for its loaded state with a sparse
//!   LU whose fill grows with N). Not itemised further: the figures are the measured ones.
//! - `process` is the resident set of the process before the build (code, libraries, the
//!   thread pool), read at the start.
//!
//! The estimate is set beside the measured peak resident set of the aorta rungs, the tube and an
//! imported-mesh scene in BENCHMARKS.md ("Memory"): within 20 % of each. A scene whose estimate
//! does not fit the machine's available memory ([`crate::memory::check_fits`]) is refused
//! before the build, with both figures.

use crate::error::{Error, Result};
use crate::memory::Bytes;
use crate::scene::fsi::Precision;

/// Bytes per grid cell of a 3D run whose grid fields are f64 (module doc).
pub const BYTES_PER_CELL_F64: u64 = 9 * 8 + 3 * 8 + 4 * 8 + 6 * 8 + 3 * 8 + MULTIGRID_BYTES_PER_CELL + 3 + 8 * 8 + 8 * 8 + 8 * 8 + CELL_REMAINDER_F64;
/// Bytes per grid cell with f32 grid fields.
pub const BYTES_PER_CELL_F32: u64 = 9 * 4 + 3 * 4 + 4 * 4 + 6 * 4 + 3 * 4 + MULTIGRID_BYTES_PER_CELL + 3 + 8 * 4 + 8 * 8 + 8 * 8 + CELL_REMAINDER_F32;
/// Measured per cell beyond the itemised arrays (module doc): the aorta at Δx = 0.1 cm peaks at
/// 470 B a cell in f64 and 359 B in f32 once its markers are taken off.
pub const CELL_REMAINDER_F64: u64 = 44;
pub const CELL_REMAINDER_F32: u64 = 65;
/// The f32 multigrid hierarchy per fine cell: x, b, r, the two transfer scratch arrays (½ and
/// ¼ of a level) and three face-coefficient arrays, 4 bytes each, times 8/7 for the coarser
/// levels: 4·(3 + 0.75 + 3)·8/7 ≈ 31.
pub const MULTIGRID_BYTES_PER_CELL: u64 = 31;
/// Bytes per marker (module doc): 7 three-vectors of f64, the weights 3·3·5 f64 and 9 base
/// indices, keys and the structure's own lists (about two links or springs and one target per
/// point: 2·24 + 40), and the position in the rollback snapshot and the power iteration's
/// vector of the time-step policy (2 · 24).
pub const BYTES_PER_MARKER: u64 = 7 * 24 + 3 * 3 * 5 * 8 + 9 * 8 + 16 + 2 * 24 + 40 + 2 * 24;

/// Bytes per valve or scaffold point of a valve with `n` points around the annulus: the marker's
/// [`BYTES_PER_MARKER`] and the measured remainder, 750 B + 1.3 B·N (about 1.6, 1.75 and 2.0 kB
/// a point at N = 96, 192 and 384; module doc).
pub fn valve_marker_bytes(n: usize) -> u64 {
    BYTES_PER_MARKER + 750 + (13 * n as u64).div_ceil(10)
}

/// A 3D scene's estimate.
#[derive(Debug, Clone)]
pub struct Budget {
    /// What is estimated, e.g. "aorta-lc-rc at Δx = 0.05 cm".
    pub label: String,
    pub cells: u64,
    /// Every marker: the valve's and its scaffold's, then the wall's.
    pub markers: u64,
    /// The valve's and scaffold's share of `markers`, and the valve's N.
    pub valve_markers: u64,
    pub valve_n: usize,
    pub precision: Precision,
    /// Resident bytes of the process before the build.
    pub process: u64,
}

impl Budget {
    /// `grid` and `markers` as f64 so that an absurd scene gives a finite figure to refuse
    /// (the conversion saturates), never an overflow.
    pub fn new(label: String, grid: [f64; 3], valve: (usize, f64), wall_markers: f64, precision: Precision) -> Budget {
        let cells = (grid[0] * grid[1] * grid[2]) as u64;
        let (valve_n, valve_markers) = (valve.0, valve.1 as u64);
        let markers = valve_markers.saturating_add(wall_markers as u64);
        let process = std::fs::read_to_string("/proc/self/statm")
            .ok()
            .and_then(|t| t.split_whitespace().nth(1).and_then(|p| p.parse::<u64>().ok()))
            .map_or(0, |pages| pages * 4096);
        Budget { label, cells, markers, valve_markers, valve_n, precision, process }
    }

    pub fn bytes_per_cell(&self) -> u64 {
        match self.precision {
            Precision::F64 => BYTES_PER_CELL_F64,
            Precision::F32 => BYTES_PER_CELL_F32,
        }
    }

    /// The grid's and markers' bytes (the heap the run allocates).
    pub fn heap_bytes(&self) -> u64 {
        let wall = self.markers - self.valve_markers;
        self.cells
            .saturating_mul(self.bytes_per_cell())
            .saturating_add(self.valve_markers.saturating_mul(valve_marker_bytes(self.valve_n)))
            .saturating_add(wall.saturating_mul(BYTES_PER_MARKER))
    }

    /// The whole estimate: heap and the process as it started.
    pub fn bytes(&self) -> u64 {
        self.heap_bytes().saturating_add(self.process)
    }

    /// Refuse the build when the estimate does not fit the machine (module doc).
    pub fn check(&self, origin: &str) -> Result<()> {
        crate::memory::check_fits(&format!("{} ({})", self.label, self.parts()), self.bytes())
            .map_err(|message| Error::Scene { file: origin.to_string(), message })
    }

    fn parts(&self) -> String {
        format!(
            "{} cells × {} B + {} valve markers × {} B + {} wall markers × {} B + the process {}",
            count(self.cells),
            self.bytes_per_cell(),
            count(self.valve_markers),
            valve_marker_bytes(self.valve_n),
            count(self.markers - self.valve_markers),
            BYTES_PER_MARKER,
            Bytes(self.process as f64)
        )
    }
}

impl std::fmt::Display for Budget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let avail = crate::memory::available().binding().map_or(String::new(), |(b, which)| format!("; {} {which}", Bytes(b as f64)));
        write!(f, "memory estimate {} for {}: {}{avail}", Bytes(self.bytes() as f64), self.label, self.parts())
    }
}

/// A count at three significant figures with k / M / G (e.g. 2.82 M).
pub fn count(n: u64) -> String {
    let v = n as f64;
    let (x, unit) = if v >= 1e15 {
        return format!("{v:.2e}");
    } else if v >= 1e12 {
        (v / 1e12, " T")
    } else if v >= 1e9 {
        (v / 1e9, " G")
    } else if v >= 1e6 {
        (v / 1e6, " M")
    } else if v >= 1e4 {
        (v / 1e3, " k")
    } else {
        return n.to_string();
    };
    let digits = if x >= 100.0 { 0 } else if x >= 10.0 { 1 } else { 2 };
    format!("{x:.digits$}{unit}")
}

/// Markers of a valve with `n` points around the annulus and `layers` leaflet layers, with its
/// scaffold: the lattice's N·(N/6 + 1) points per layer (`valve::skeleton`), the points the
/// layers add at the free edge and commissures (about N²/18), and the scaffold's rings of N
/// points (about 0.40 N² + 5.25 N). The last two are fits to the built valves at N = 96 and
/// 192 (leaflets 5,373 / 21,147, scaffold 4,221 / 15,876 points), checked in the tests.
pub fn valve_markers(n: usize, layers: usize) -> u64 {
    let n = n as u64;
    let leaflets = n * (n / 6 + 1) * layers as u64 + n * n / 18;
    let scaffold = n * n * 2 / 5 + n * 21 / 4;
    leaflets + scaffold
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_print_at_three_figures() {
        for (n, s) in [(0, "0"), (9999, "9999"), (68_131, "68.1 k"), (2_820_000, "2.82 M"), (123_456_789_012, "123 G"), (4_000_013_000_000_000, "4.00e15")] {
            assert_eq!(count(n), s);
        }
    }

    #[test]
    fn the_valve_count_matches_the_built_valves() {
        // Built at the coarsest and coarse rungs (fused_lc_rc; `built:` lines of a run):
        // leaflets 5,373 / 21,147 points (fusion adds a few), scaffold 4,221 / 15,876.
        for (n, built) in [(96usize, 5373u64 + 4221), (192, 21147 + 15876)] {
            let e = valve_markers(n, 3) as f64;
            assert!((e / built as f64 - 1.0).abs() < 0.05, "N = {n}: {e} against {built}");
        }
    }
}

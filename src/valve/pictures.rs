//! # Valve output: VTK legacy polydata and the triangles for pictures
//!
//! - [`write_vtk`]: one layer of the lattice as quads (POLYGONS) between (j, k), (j+1, k),
//!   (j+1, k+1), (j, k+1), so each leaflet is a surface a ParaView user can colour; point data
//!   `leaflet` (0 = LC, 1 = NC, 2 = RC; −1 on a commissure column).
//! - [`triangles_by_leaflet`]: the same cells split into triangles, grouped by leaflet, for the
//!   renderer in `crate::output::render` (the PNG pictures are drawn by `tests/valve_pictures.rs`,
//!   which keeps this module free of a dependency on `output`, downstream of `valve`).

use std::io::Write;

use super::skeleton::Lattice;
use super::error::ValveError;

/// The quads of one layer: (j, k) cells with at least one leaflet column.
pub fn quads(lat: &Lattice) -> Vec<[usize; 4]> {
    let mut q = Vec::new();
    for k in 0..lat.kmax - 1 {
        for j in 0..lat.n {
            let jn = lat.jp(j);
            q.push([lat.idx(j, k), lat.idx(jn, k), lat.idx(jn, k + 1), lat.idx(j, k + 1)]);
        }
    }
    q
}

/// Write one layer as legacy VTK ASCII polydata.
pub fn write_vtk(path: &std::path::Path, lat: &Lattice, x: &[[f64; 3]], title: &str) -> Result<(), ValveError> {
    let io = |e: std::io::Error| ValveError::Io { path: path.display().to_string(), message: e.to_string() };
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = std::io::BufWriter::new(f);
    let q = quads(lat);
    writeln!(w, "# vtk DataFile Version 3.0\n{}\nASCII\nDATASET POLYDATA\nPOINTS {} double", title.replace('\n', " "), x.len())
        .map_err(io)?;
    for p in x {
        writeln!(w, "{:.12e} {:.12e} {:.12e}", p[0], p[1], p[2]).map_err(io)?;
    }
    writeln!(w, "POLYGONS {} {}", q.len(), 5 * q.len()).map_err(io)?;
    for c in &q {
        writeln!(w, "4 {} {} {} {}", c[0], c[1], c[2], c[3]).map_err(io)?;
    }
    writeln!(w, "POINT_DATA {}\nSCALARS leaflet int 1\nLOOKUP_TABLE default", x.len()).map_err(io)?;
    for i in 0..x.len() {
        let (j, _) = lat.jk(i);
        writeln!(w, "{}", lat.leaflet(j).map(|m| m as i64).unwrap_or(-1)).map_err(io)?;
    }
    w.flush().map_err(io)
}

/// Triangles of one layer grouped by leaflet m = 0, 1, 2 (the cell (j, k) belongs to the
/// leaflet of column j, or of j + 1 when j is a commissure column).
pub fn triangles_by_leaflet(lat: &Lattice) -> [Vec<[u32; 3]>; 3] {
    let mut t: [Vec<[u32; 3]>; 3] = Default::default();
    for k in 0..lat.kmax - 1 {
        for j in 0..lat.n {
            let jn = lat.jp(j);
            let m = lat.leaflet(j).or(lat.leaflet(jn)).unwrap_or(0);
            let (a, b, c, d) = (lat.idx(j, k), lat.idx(jn, k), lat.idx(jn, k + 1), lat.idx(j, k + 1));
            t[m].push([a as u32, b as u32, c as u32]);
            t[m].push([a as u32, c as u32, d as u32]);
        }
    }
    t
}

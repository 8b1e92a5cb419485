//! # Structure output for ParaView: legacy VTK polydata
//!
//! One `.vtk` file (legacy format, "VTK File Formats", Kitware, §"Simple Legacy Formats",
//! `DATASET POLYDATA`, ASCII) per output time with every marker as a vertex cell, every link and
//! spring as a line cell, and
//!
//! - point data: `force` (dyn, 3 components), `velocity` (cm/s) when given, `target` (1 where
//!   the point is tethered), `structure` (the structure's index; the header line lists the
//!   names, e.g. `0 valve, 1 aorta`);
//! - cell data: `element` (0 vertex, 1 link, 2 spring), `tension` (dyn; 0 on vertices).
//!
//! This writer lives here rather than in `output` because `ib` sits below `output` in the
//! module order (nothing imports upward); `output` may wrap it.

// IbError carries the numbers of a failure (positions, both Δt estimates); it is returned at
// most once per run, never on a hot path, so its size does not matter.
#![allow(clippy::result_large_err)]

use super::error::IbError;
use crate::structure::forces::{link_tension, spring_tension};
use crate::structure::ForceModel;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// Writes the structures of `model` at positions `x` with point forces `force` (and optional
/// marker velocities) to `path` as legacy VTK polydata.
pub fn write_structures(path: impl AsRef<Path>, title: &str, model: &ForceModel, x: &[[f64; 3]], force: &[[f64; 3]], velocity: Option<&[[f64; 3]]>) -> Result<(), IbError> {
    let path = path.as_ref();
    let n = model.n_points();
    if x.len() != n || force.len() != n || velocity.is_some_and(|v| v.len() != n) {
        return Err(IbError::Output { path: path.display().to_string(), message: format!("{n} points in the model, {} positions, {} forces given", x.len(), force.len()) });
    }
    let mut s = String::with_capacity(64 * n + 64 * (model.links().len() + model.springs().len()));
    // The legacy header line holds at most 256 characters: the title, then the structures'
    // names in the order of the `structure` scalar.
    let names: Vec<String> = model.names().iter().enumerate().map(|(k, n)| format!("{k} {n}")).collect();
    let title = format!("{title}; structure: {}", names.join(", "));
    let title: String = title.chars().filter(|c| *c != '\n' && *c != '\r').take(255).collect();
    let _ = writeln!(s, "# vtk DataFile Version 3.0\n{title}\nASCII\nDATASET POLYDATA");
    let _ = writeln!(s, "POINTS {n} double");
    for p in x {
        let _ = writeln!(s, "{:?} {:?} {:?}", p[0], p[1], p[2]);
    }
    let _ = writeln!(s, "VERTICES {n} {}", 2 * n);
    for p in 0..n {
        let _ = writeln!(s, "1 {p}");
    }
    let (nl, ns) = (model.links().len(), model.springs().len());
    let lines = nl + ns;
    if lines > 0 {
        let _ = writeln!(s, "LINES {lines} {}", 3 * lines);
        for l in model.links() {
            let _ = writeln!(s, "2 {} {}", l.a, l.b);
        }
        for sp in model.springs() {
            let _ = writeln!(s, "2 {} {}", sp.a, sp.b);
        }
    }
    let len = |a: u32, b: u32| {
        let (p, q) = (x[a as usize], x[b as usize]);
        ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt()
    };
    let _ = writeln!(s, "CELL_DATA {}\nSCALARS element int 1\nLOOKUP_TABLE default", n + lines);
    for _ in 0..n {
        s.push_str("0\n");
    }
    for _ in 0..nl {
        s.push_str("1\n");
    }
    for _ in 0..ns {
        s.push_str("2\n");
    }
    s.push_str("SCALARS tension double 1\nLOOKUP_TABLE default\n");
    for _ in 0..n {
        s.push_str("0\n");
    }
    for l in model.links() {
        let _ = writeln!(s, "{:?}", link_tension(l, len(l.a, l.b)).0);
    }
    for sp in model.springs() {
        let _ = writeln!(s, "{:?}", spring_tension(sp, len(sp.a, sp.b)).0);
    }
    let _ = writeln!(s, "POINT_DATA {n}\nVECTORS force double");
    for f in force {
        let _ = writeln!(s, "{:?} {:?} {:?}", f[0], f[1], f[2]);
    }
    if let Some(v) = velocity {
        s.push_str("VECTORS velocity double\n");
        for u in v {
            let _ = writeln!(s, "{:?} {:?} {:?}", u[0], u[1], u[2]);
        }
    }
    let mut tethered = vec![0u8; n];
    for t in model.targets() {
        tethered[t.point as usize] = 1;
    }
    s.push_str("SCALARS target int 1\nLOOKUP_TABLE default\n");
    for t in tethered {
        s.push_str(if t == 1 { "1\n" } else { "0\n" });
    }
    s.push_str("SCALARS structure int 1\nLOOKUP_TABLE default\n");
    for k in 0..model.names().len() {
        for _ in model.range(k) {
            let _ = writeln!(s, "{k}");
        }
    }
    let io = |e: std::io::Error| IbError::Output { path: path.display().to_string(), message: e.to_string() };
    let mut f = std::fs::File::create(path).map_err(io)?;
    f.write_all(s.as_bytes()).map_err(io)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::structure::{Family, Link, Spring, Structure, Target};

    /// The file has the sections and counts the legacy format requires (each section's count
    /// matches the number of records that follow it), and values round-trip.
    #[test]
    fn writes_consistent_legacy_polydata() {
        let s = Structure {
            name: "tri".into(),
            points: vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]],
            links: vec![Link { a: 0, b: 1, rest_length: 0.05, kappa: 2.0, rate: 10.0, family: Family::Other }],
            springs: vec![Spring { a: 1, b: 2, rest_length: 0.1, stiffness: 3.0 }],
            targets: vec![Target { point: 2, position: [0.0, 0.1, 0.0], stiffness: 1.0 }],
            bends: vec![],
        };
        let m = ForceModel::new(std::slice::from_ref(&s)).unwrap();
        let f = vec![[1.0, 2.0, 3.0], [0.5, -0.25, 0.0], [0.0, 0.0, 1e-300]];
        let dir = lpn::scratch::ScratchDir::new("ib-vtk");
        let path = dir.join("tri.vtk");
        write_structures(&path, "test", &m, &s.points, &f, None).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "# vtk DataFile Version 3.0");
        assert_eq!(lines[3], "DATASET POLYDATA");
        let at = |key: &str| lines.iter().position(|l| l.starts_with(key)).unwrap_or_else(|| panic!("no {key}"));
        assert_eq!(lines[at("POINTS")], "POINTS 3 double");
        assert_eq!(lines[at("VERTICES")], "VERTICES 3 6");
        assert_eq!(lines[at("LINES")], "LINES 2 6");
        assert_eq!(lines[at("LINES") + 1], "2 0 1");
        assert_eq!(lines[at("CELL_DATA")], "CELL_DATA 5");
        let ten = at("SCALARS tension") + 2;
        // link: κ(e^{λE} − 1) with E = 0.1/0.05 − 1 = 1; spring: k(√0.02 − 0.1).
        let t: f64 = lines[ten + 3].parse().unwrap();
        assert!((t - 2.0 * (10f64.exp() - 1.0)).abs() < 1e-9 * t);
        let ts: f64 = lines[ten + 4].parse().unwrap();
        assert!((ts - 3.0 * (0.02f64.sqrt() - 0.1)).abs() < 1e-12);
        let fv = at("VECTORS force") + 1;
        let row: Vec<f64> = lines[fv + 2].split(' ').map(|v| v.parse().unwrap()).collect();
        assert_eq!(row, vec![0.0, 0.0, 1e-300]);
        assert_eq!(lines[at("SCALARS target") + 4], "1");
        let e = write_structures(&path, "bad", &m, &s.points[..2], &f, None).unwrap_err();
        assert!(e.to_string().contains("3 points"), "{e}");
    }
}

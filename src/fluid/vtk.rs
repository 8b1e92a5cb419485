//! Legacy-VTK output of the fluid fields (ParaView: File → Open, `*.vtk`).
//!
//! `STRUCTURED_POINTS` with the grid's cell corners as points (dimensions n + 1, origin the box
//! corner, spacing h), so each cell is drawn as its voxel; `CELL_DATA`: `velocity` (faces
//! averaged to the centre, cm/s), `pressure` (dyn/cm²) and, when set, `interior` (1 inside the
//! vessel mask). Binary, big-endian Float32/Float64 as the legacy format requires (VTK file
//! formats, "Simple Legacy Formats"). The generic XML writers live in `crate::output::vtk`,
//! which sits above this module in the dependency order.

use super::error::FluidError;
use super::{FluidSolver, Real};
use std::io::Write;
use std::path::Path;

pub(crate) fn write_fluid<T: Real>(path: &Path, s: &FluidSolver<T>) -> Result<(), FluidError> {
    let io = |e: std::io::Error| FluidError::Io(format!("writing {}: {e}", path.display()));
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = std::io::BufWriter::new(f);
    let g = s.grid();
    let n = g.n;
    write!(
        w,
        "# vtk DataFile Version 3.0\ncusp fluid t = {:.9} s step {}\nBINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS {} {} {}\nORIGIN {} {} {}\nSPACING {} {} {}\nCELL_DATA {}\n",
        s.time(),
        s.step_count(),
        n[0] + 1,
        n[1] + 1,
        n[2] + 1,
        g.origin[0],
        g.origin[1],
        g.origin[2],
        g.h,
        g.h,
        g.h,
        g.cells()
    )
    .map_err(io)?;
    let vel = s.velocity().cell_centred();
    write!(w, "VECTORS velocity double\n").map_err(io)?;
    for v in &vel {
        w.write_all(&v.to_be_bytes()).map_err(io)?;
    }
    write!(w, "\nSCALARS pressure double 1\nLOOKUP_TABLE default\n").map_err(io)?;
    for v in &s.pressure().v {
        w.write_all(&v.to_f64().to_be_bytes()).map_err(io)?;
    }
    if let Some(mask) = s.interior_mask() {
        write!(w, "\nSCALARS interior float 1\nLOOKUP_TABLE default\n").map_err(io)?;
        for &m in &mask {
            w.write_all(&(m as u8 as f32).to_be_bytes()).map_err(io)?;
        }
    }
    w.write_all(b"\n").map_err(io)?;
    w.flush().map_err(io)
}

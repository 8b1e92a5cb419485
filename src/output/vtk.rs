//! # VTK XML and STL writers (ParaView, SimVascular, any mesh tool)
//!
//! - [`write_image_data`]: a `.vti` `ImageData` file for the MAC grid, one piece, fields at
//!   **cell centres** (`CellData`). The image's points are the grid's cell corners, so the
//!   `WholeExtent` is `0 n0 0 n1 0 n2`, `Origin` the box corner and `Spacing` h; ParaView then
//!   draws each cell as the voxel it is. Velocity must be averaged from the faces to the centres
//!   by the caller and passed with 3 components.
//! - [`write_polydata`]: a `.vtp` `PolyData` file with points, line cells, polygon cells and
//!   point fields; every point that no line or polygon uses is a vertex cell (so ParaView,
//!   which draws cells, shows it).
//! - [`write_stl`] / [`write_stl_ascii`]: triangle meshes.
//!
//! Layout follows the VTK XML file format ("VTK File Formats", Kitware, VTK 9 user guide §19):
//! `byte_order="LittleEndian"`, `header_type="UInt64"`. In [`Encoding::Base64`] each
//! `DataArray` is `format="binary"`: the base64 encoding (RFC 4648, with padding) of one
//! stream made of a UInt64 byte count followed by the little-endian values. Real data are
//! Float64, connectivity and offsets Int64. Cell and point ordering is the grid's: first index
//! fastest.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::error::{Error, Result};
use crate::grid::Grid;

/// How a `DataArray` is stored in an XML VTK file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Encoding {
    /// Human-readable numbers (shortest round-trip decimal form).
    Ascii,
    /// Inline base64 of the raw little-endian bytes: exact and about 4× smaller than ASCII.
    #[default]
    Base64,
}

/// A named field with `ncomp` components per sample, interleaved (`[x0, y0, z0, x1, …]`).
pub type Field<'a> = (&'a str, &'a [f64], usize);

/// Write `grid` and its cell-centred fields as a `.vti` file (base64 binary).
pub fn write_image_data(path: impl AsRef<Path>, grid: &Grid, cell_fields: &[Field<'_>]) -> Result<()> {
    write_image_data_with(path, grid, cell_fields, Encoding::Base64)
}

/// [`write_image_data`] with a chosen [`Encoding`].
pub fn write_image_data_with(
    path: impl AsRef<Path>,
    grid: &Grid,
    cell_fields: &[Field<'_>],
    encoding: Encoding,
) -> Result<()> {
    let path = path.as_ref();
    if !(grid.h.is_finite() && grid.h > 0.0) || grid.n.contains(&0) {
        return Err(Error::Output(format!("VTI {}: invalid grid ({grid})", path.display())));
    }
    check_fields(path, "cell", grid.cells(), cell_fields)?;
    let mut w = XmlOut::create(path)?;
    let [n0, n1, n2] = grid.n;
    let o = grid.origin;
    let h = grid.h;
    w.line("<?xml version=\"1.0\"?>")?;
    w.line("<VTKFile type=\"ImageData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">")?;
    w.line(&format!(
        "  <ImageData WholeExtent=\"0 {n0} 0 {n1} 0 {n2}\" Origin=\"{:?} {:?} {:?}\" Spacing=\"{h:?} {h:?} {h:?}\">",
        o[0], o[1], o[2]
    ))?;
    w.line(&format!("    <Piece Extent=\"0 {n0} 0 {n1} 0 {n2}\">"))?;
    w.line("      <PointData>\n      </PointData>")?;
    w.line("      <CellData>")?;
    for (name, data, ncomp) in cell_fields {
        w.f64_array(name, *ncomp, data, encoding)?;
    }
    w.line("      </CellData>")?;
    w.line("    </Piece>\n  </ImageData>\n</VTKFile>")?;
    w.finish()
}

/// Write points, line cells, polygon cells and point fields as a `.vtp` file (base64 binary);
/// the points no line or polygon uses become vertex cells.
pub fn write_polydata(
    path: impl AsRef<Path>,
    points: &[[f64; 3]],
    lines: &[[u32; 2]],
    polys: &[Vec<u32>],
    point_fields: &[Field<'_>],
) -> Result<()> {
    write_polydata_with(path, points, lines, polys, point_fields, Encoding::Base64)
}

/// [`write_polydata`] with a chosen [`Encoding`].
pub fn write_polydata_with(
    path: impl AsRef<Path>,
    points: &[[f64; 3]],
    lines: &[[u32; 2]],
    polys: &[Vec<u32>],
    point_fields: &[Field<'_>],
    encoding: Encoding,
) -> Result<()> {
    let path = path.as_ref();
    let np = points.len();
    if let Some((i, p)) = points.iter().enumerate().find(|(_, p)| !p.iter().all(|c| c.is_finite())) {
        return Err(Error::Output(format!("VTP {}: point {i} is not finite: {p:?}", path.display())));
    }
    for (c, l) in lines.iter().enumerate() {
        if let Some(&v) = l.iter().find(|&&v| v as usize >= np) {
            return Err(Error::Output(format!("VTP {}: line {c} uses point {v}, only {np} points", path.display())));
        }
    }
    for (c, poly) in polys.iter().enumerate() {
        if poly.len() < 3 {
            return Err(Error::Output(format!(
                "VTP {}: polygon {c} has {} vertices (need ≥ 3)",
                path.display(),
                poly.len()
            )));
        }
        if let Some(&v) = poly.iter().find(|&&v| v as usize >= np) {
            return Err(Error::Output(format!("VTP {}: polygon {c} uses point {v}, only {np} points", path.display())));
        }
    }
    check_fields(path, "point", np, point_fields)?;
    // A point that no line or polygon uses gets a vertex cell: ParaView draws cells, so a bare
    // point (a wall target, a marker without links) would otherwise be invisible.
    let mut used = vec![false; np];
    lines.iter().flatten().chain(polys.iter().flatten()).for_each(|&v| used[v as usize] = true);
    let verts: Vec<i64> = (0..np as i64).filter(|&i| !used[i as usize]).collect();

    let mut w = XmlOut::create(path)?;
    w.line("<?xml version=\"1.0\"?>")?;
    w.line("<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">")?;
    w.line("  <PolyData>")?;
    w.line(&format!(
        "    <Piece NumberOfPoints=\"{np}\" NumberOfVerts=\"{}\" NumberOfLines=\"{}\" NumberOfStrips=\"0\" NumberOfPolys=\"{}\">",
        verts.len(),
        lines.len(),
        polys.len()
    ))?;
    w.line("      <PointData>")?;
    for (name, data, ncomp) in point_fields {
        w.f64_array(name, *ncomp, data, encoding)?;
    }
    w.line("      </PointData>")?;
    w.line("      <Points>")?;
    let flat: Vec<f64> = points.iter().flatten().copied().collect();
    w.f64_array("Points", 3, &flat, encoding)?;
    w.line("      </Points>")?;
    w.line("      <Verts>")?;
    let offs: Vec<i64> = (1..=verts.len() as i64).collect();
    w.i64_array("connectivity", &verts, encoding)?;
    w.i64_array("offsets", &offs, encoding)?;
    w.line("      </Verts>")?;
    w.line("      <Lines>")?;
    let conn: Vec<i64> = lines.iter().flatten().map(|&v| v as i64).collect();
    let offs: Vec<i64> = (1..=lines.len() as i64).map(|c| 2 * c).collect();
    w.i64_array("connectivity", &conn, encoding)?;
    w.i64_array("offsets", &offs, encoding)?;
    w.line("      </Lines>")?;
    w.line("      <Polys>")?;
    let conn: Vec<i64> = polys.iter().flatten().map(|&v| v as i64).collect();
    let mut offs = Vec::with_capacity(polys.len());
    let mut acc = 0i64;
    for p in polys {
        acc += p.len() as i64;
        offs.push(acc);
    }
    w.i64_array("connectivity", &conn, encoding)?;
    w.i64_array("offsets", &offs, encoding)?;
    w.line("      </Polys>")?;
    w.line("    </Piece>\n  </PolyData>\n</VTKFile>")?;
    w.finish()
}

/// Write a binary STL (80-byte header, u32 count, per facet: f32 normal, three f32 vertices,
/// u16 attribute 0). The normal is the right-handed one of (v1 − v0) × (v2 − v0), or zero for a
/// degenerate facet, as the format allows.
pub fn write_stl(path: impl AsRef<Path>, points: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<()> {
    let path = path.as_ref();
    check_triangles(path, points, triangles)?;
    let n = u32::try_from(triangles.len()).map_err(|_| {
        Error::Output(format!("STL {}: {} triangles exceed the format's u32 count", path.display(), triangles.len()))
    })?;
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    let mut header = [b' '; 80];
    let tag = b"binary STL written by cusp (units: cm)";
    header[..tag.len()].copy_from_slice(tag);
    let mut buf = Vec::with_capacity(84 + 50 * triangles.len());
    buf.extend_from_slice(&header);
    buf.extend_from_slice(&n.to_le_bytes());
    for t in triangles {
        let v = t.map(|i| points[i as usize]);
        for c in facet_normal(&v) {
            buf.extend_from_slice(&(c as f32).to_le_bytes());
        }
        for p in v {
            for c in p {
                buf.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        buf.extend_from_slice(&0u16.to_le_bytes());
    }
    out.write_all(&buf).map_err(|e| Error::io(path, e))?;
    out.flush().map_err(|e| Error::io(path, e))
}

/// Write an ASCII STL (`solid name … endsolid name`), full f64 precision.
pub fn write_stl_ascii(path: impl AsRef<Path>, name: &str, points: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<()> {
    let path = path.as_ref();
    check_triangles(path, points, triangles)?;
    if name.contains(char::is_whitespace) {
        return Err(Error::Output(format!("STL {}: solid name {name:?} must not contain whitespace", path.display())));
    }
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = BufWriter::new(file);
    let mut s = format!("solid {name}\n");
    for t in triangles {
        let v = t.map(|i| points[i as usize]);
        let nrm = facet_normal(&v);
        s.push_str(&format!("  facet normal {:e} {:e} {:e}\n    outer loop\n", nrm[0], nrm[1], nrm[2]));
        for p in v {
            s.push_str(&format!("      vertex {:e} {:e} {:e}\n", p[0], p[1], p[2]));
        }
        s.push_str("    endloop\n  endfacet\n");
    }
    s.push_str(&format!("endsolid {name}\n"));
    out.write_all(s.as_bytes()).map_err(|e| Error::io(path, e))?;
    out.flush().map_err(|e| Error::io(path, e))
}

fn facet_normal(v: &[[f64; 3]; 3]) -> [f64; 3] {
    let a = [v[1][0] - v[0][0], v[1][1] - v[0][1], v[1][2] - v[0][2]];
    let b = [v[2][0] - v[0][0], v[2][1] - v[0][1], v[2][2] - v[0][2]];
    let c = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let l = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    if l > 0.0 {
        [c[0] / l, c[1] / l, c[2] / l]
    } else {
        [0.0; 3]
    }
}

fn check_triangles(path: &Path, points: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<()> {
    if let Some((i, p)) = points.iter().enumerate().find(|(_, p)| !p.iter().all(|c| c.is_finite())) {
        return Err(Error::Output(format!("STL {}: point {i} is not finite: {p:?}", path.display())));
    }
    for (c, t) in triangles.iter().enumerate() {
        if let Some(&v) = t.iter().find(|&&v| v as usize >= points.len()) {
            return Err(Error::Output(format!(
                "STL {}: triangle {c} uses point {v}, only {} points",
                path.display(),
                points.len()
            )));
        }
    }
    Ok(())
}

fn check_fields(path: &Path, what: &str, n: usize, fields: &[Field<'_>]) -> Result<()> {
    for (k, (name, data, ncomp)) in fields.iter().enumerate() {
        if name.is_empty() || name.contains(['"', '<', '>', '&', '\'']) {
            return Err(Error::Output(format!(
                "{}: field {k} name {name:?} is invalid (non-empty, no quotes, <, > or &)",
                path.display()
            )));
        }
        if *ncomp == 0 {
            return Err(Error::Output(format!("{}: field `{name}` has 0 components", path.display())));
        }
        if data.len() != n * ncomp {
            return Err(Error::Output(format!(
                "{}: field `{name}` has {} values, expected {n} {what}s × {ncomp} components = {}",
                path.display(),
                data.len(),
                n * ncomp
            )));
        }
        if let Some((i, v)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::Output(format!(
                "{}: field `{name}` is {v} at {what} {} component {}",
                path.display(),
                i / ncomp,
                i % ncomp
            )));
        }
        if fields[..k].iter().any(|f| f.0 == *name) {
            return Err(Error::Output(format!("{}: field name `{name}` appears twice", path.display())));
        }
    }
    Ok(())
}

/// Buffered XML writer with the two DataArray encodings.
struct XmlOut {
    out: BufWriter<File>,
    path: std::path::PathBuf,
}

impl XmlOut {
    fn create(path: &Path) -> Result<XmlOut> {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        Ok(XmlOut { out: BufWriter::with_capacity(1 << 20, file), path: path.to_path_buf() })
    }

    fn raw(&mut self, b: &[u8]) -> Result<()> {
        self.out.write_all(b).map_err(|e| Error::io(&self.path, e))
    }

    fn line(&mut self, s: &str) -> Result<()> {
        self.raw(s.as_bytes())?;
        self.raw(b"\n")
    }

    fn f64_array(&mut self, name: &str, ncomp: usize, data: &[f64], enc: Encoding) -> Result<()> {
        let (lo, hi) = data.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        let range = if data.is_empty() { String::new() } else { format!(" RangeMin=\"{lo:?}\" RangeMax=\"{hi:?}\"") };
        self.array_open("Float64", name, ncomp, enc, &range)?;
        match enc {
            Encoding::Ascii => self.ascii(data.iter().map(|v| format!("{v:?}")))?,
            Encoding::Base64 => self.base64(data.len() * 8, data.iter().flat_map(|v| v.to_le_bytes()))?,
        }
        self.line("        </DataArray>")
    }

    fn i64_array(&mut self, name: &str, data: &[i64], enc: Encoding) -> Result<()> {
        self.array_open("Int64", name, 1, enc, "")?;
        match enc {
            Encoding::Ascii => self.ascii(data.iter().map(|v| v.to_string()))?,
            Encoding::Base64 => self.base64(data.len() * 8, data.iter().flat_map(|v| v.to_le_bytes()))?,
        }
        self.line("        </DataArray>")
    }

    fn array_open(&mut self, ty: &str, name: &str, ncomp: usize, enc: Encoding, extra: &str) -> Result<()> {
        let fmt = match enc {
            Encoding::Ascii => "ascii",
            Encoding::Base64 => "binary",
        };
        self.line(&format!(
            "        <DataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{ncomp}\" format=\"{fmt}\"{extra}>"
        ))
    }

    fn ascii(&mut self, items: impl Iterator<Item = String>) -> Result<()> {
        let mut s = String::from("         ");
        for (i, v) in items.enumerate() {
            s.push(' ');
            s.push_str(&v);
            if i % 12 == 11 {
                s.push_str("\n         ");
            }
            if s.len() > 1 << 16 {
                self.raw(s.as_bytes())?;
                s.clear();
            }
        }
        s.push('\n');
        self.raw(s.as_bytes())
    }

    fn base64(&mut self, nbytes: usize, bytes: impl Iterator<Item = u8>) -> Result<()> {
        let mut enc = Base64::default();
        let mut text = Vec::with_capacity(1 << 16);
        text.extend_from_slice(b"          ");
        for b in (nbytes as u64).to_le_bytes().into_iter().chain(bytes) {
            enc.push(b, &mut text);
            if text.len() >= 1 << 16 {
                self.raw(&text)?;
                text.clear();
            }
        }
        enc.finish(&mut text);
        text.push(b'\n');
        self.raw(&text)
    }

    fn finish(mut self) -> Result<()> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))
    }
}

/// Streaming base64 encoder (RFC 4648 standard alphabet, `=` padding).
#[derive(Default)]
struct Base64 {
    buf: [u8; 3],
    n: usize,
}

const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

impl Base64 {
    fn push(&mut self, b: u8, out: &mut Vec<u8>) {
        self.buf[self.n] = b;
        self.n += 1;
        if self.n == 3 {
            let [a, b, c] = self.buf;
            out.extend_from_slice(&[
                B64[(a >> 2) as usize],
                B64[(((a & 3) << 4) | (b >> 4)) as usize],
                B64[(((b & 15) << 2) | (c >> 6)) as usize],
                B64[(c & 63) as usize],
            ]);
            self.n = 0;
        }
    }

    fn finish(&mut self, out: &mut Vec<u8>) {
        let a = self.buf[0];
        match self.n {
            1 => out.extend_from_slice(&[B64[(a >> 2) as usize], B64[((a & 3) << 4) as usize], b'=', b'=']),
            2 => {
                let b = self.buf[1];
                out.extend_from_slice(&[
                    B64[(a >> 2) as usize],
                    B64[(((a & 3) << 4) | (b >> 4)) as usize],
                    B64[((b & 15) << 2) as usize],
                    b'=',
                ]);
            }
            _ => {}
        }
        self.n = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        // RFC 4648 §10 test vectors.
        for (input, expect) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            let mut e = Base64::default();
            let mut out = Vec::new();
            for b in input.bytes() {
                e.push(b, &mut out);
            }
            e.finish(&mut out);
            assert_eq!(String::from_utf8(out).unwrap(), expect);
        }
    }
}

/// Velocity at the cell centres from MAC faces, interleaved `[u, v, w]` per cell (for
/// [`write_image_data`]): each component is the mean of the two faces normal to it that bound
/// the cell, u_c(i, j, k) = ½(u(i, j, k) + u(i+1, j, k)), which is exact for fields affine along
/// that component's axis.
pub fn cell_centred_velocity(grid: &Grid, u: [&[f64]; 3]) -> Result<Vec<f64>> {
    use crate::grid::Loc;
    for a in 0..3 {
        if u[a].len() != grid.len(Loc::Face(a)) {
            return Err(Error::Output(format!(
                "velocity component {a} has {} values, the grid needs {} ({grid})",
                u[a].len(),
                grid.len(Loc::Face(a))
            )));
        }
    }
    let n = grid.n;
    let mut out = vec![0.0; 3 * grid.cells()];
    for a in 0..3 {
        let d = grid.dims(Loc::Face(a));
        let mut step = [0usize; 3];
        step[a] = 1;
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let lo = Grid::index(d, i, j, k);
                    let hi = Grid::index(d, i + step[0], j + step[1], k + step[2]);
                    out[3 * Grid::index(n, i, j, k) + a] = 0.5 * (u[a][lo] + u[a][hi]);
                }
            }
        }
    }
    Ok(out)
}

/// A structure as `.vtp`: its points, links and springs as line cells, and point fields
/// `is_target` (1 for target points) and `target_offset_cm` (|X − X_target|, 0 elsewhere).
pub fn write_structure(path: impl AsRef<Path>, s: &crate::structure::Structure) -> Result<()> {
    let lines: Vec<[u32; 2]> = s.links.iter().map(|l| [l.a, l.b]).chain(s.springs.iter().map(|l| [l.a, l.b])).collect();
    let mut is_target = vec![0.0; s.points.len()];
    let mut offset = vec![0.0; s.points.len()];
    for t in &s.targets {
        let i = t.point as usize;
        if i >= s.points.len() {
            return Err(Error::Output(format!(
                "structure `{}`: target on point {i}, only {} points",
                s.name,
                s.points.len()
            )));
        }
        is_target[i] = 1.0;
        let p = s.points[i];
        offset[i] =
            ((p[0] - t.position[0]).powi(2) + (p[1] - t.position[1]).powi(2) + (p[2] - t.position[2]).powi(2)).sqrt();
    }
    write_polydata(path, &s.points, &lines, &[], &[("is_target", &is_target, 1), ("target_offset_cm", &offset, 1)])
}

/// Everything about a vessel for ParaView, written into `dir` as `<stem>_surface.vtp`,
/// `<stem>_wall.vtp` (if it has a target wall), `<stem>_mask.vti` (cell field `kind`: 0
/// exterior, 1 wall, 2 interior) and `<stem>_patches.vtp` (the inlet and outlet polygons, point
/// field `patch`: 0 inlet, 1 outlet). Returns the paths written.
pub fn write_vessel(dir: impl AsRef<Path>, stem: &str, v: &crate::vessel::Vessel) -> Result<Vec<std::path::PathBuf>> {
    let dir = dir.as_ref();
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let p = dir.join(format!("{stem}_surface.vtp"));
    let polys: Vec<Vec<u32>> = v.surface.triangles.iter().map(|t| t.to_vec()).collect();
    write_polydata(&p, &v.surface.points, &[], &polys, &[])?;
    written.push(p);
    if let Some(w) = &v.wall {
        let p = dir.join(format!("{stem}_wall.vtp"));
        write_structure(&p, w)?;
        written.push(p);
    }
    let p = dir.join(format!("{stem}_mask.vti"));
    let kind: Vec<f64> = v.lumen.mask.kind.iter().map(|&k| k as u8 as f64).collect();
    write_image_data(&p, &v.lumen.mask.grid, &[("kind", &kind, 1)])?;
    written.push(p);
    let p = dir.join(format!("{stem}_patches.vtp"));
    let mut pts = Vec::new();
    let mut polys = Vec::new();
    let mut tag = Vec::new();
    for (i, patch) in [&v.lumen.inlet, &v.lumen.outlet].iter().enumerate() {
        let base = pts.len() as u32;
        pts.extend_from_slice(&patch.polygon);
        tag.extend(std::iter::repeat_n(i as f64, patch.polygon.len()));
        polys.push((0..patch.polygon.len() as u32).map(|k| base + k).collect());
    }
    write_polydata(&p, &pts, &[], &polys, &[("patch", &tag, 1)])?;
    written.push(p);
    Ok(written)
}

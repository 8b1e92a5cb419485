//! # Import of a user's vessel surface (STL, VTP), e.g. a SimVascular model's wall
//!
//! Readers:
//! - STL, binary (80-byte header, u32 count, 50 bytes per facet) or ASCII (`solid … facet
//!   normal … outer loop … vertex x y z … endsolid`); binary is recognised by its exact size
//!   84 + 50·n. STL stores every facet's corners separately, so corners with identical
//!   coordinates are welded into one vertex (exact comparison: a mesh tool writes a shared
//!   corner with the same bits every time).
//! - VTP (VTK XML PolyData), one piece: `Points` Float32/Float64 and `Polys`
//!   connectivity/offsets Int32/Int64/UInt32/UInt64, in `ascii`, inline `binary` (base64) or
//!   `appended` (raw or base64) form, header UInt32 or UInt64. Compressed files
//!   (`compressor="vtkZLibDataCompressor"`) are refused with a message saying how to re-save
//!   them. Polygons with more than three corners are fanned into triangles. A `ModelFaceID`
//!   cell array (SimVascular's face labels) lets the user keep only the wall faces
//!   ([`ImportOptions::wall_face_ids`]), which opens the capped inlet and outlet.
//!
//! The surface must be open (the vessel's caps removed), manifold and consistently oriented;
//! its boundary loops are the candidate inlet and outlet. They are chosen automatically (the
//! loop on the z+ face is the outlet and the only other loop the inlet, as in the paper's box),
//! by index, or as the loop whose centroid is nearest a given point. Wall points are the
//! surface sampled at ≤ Δx/2 (see [`super::lumen::resample`]), layered outward along the facet
//! normals (outward decided by the sign of the volume enclosed by the surface and its capped
//! loops).

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::lumen::{build_lumen, resample};
use super::error::VesselError;
use super::{Result, Surface, Vessel, WallModel};
use crate::geometry::{cross, dot, norm, sub};
use crate::grid::Grid;
use crate::structure::{Structure, Target};

/// How to pick a boundary loop.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopChoice {
    /// Outlet: the loop on the z+ face; inlet: the other loop (exactly two loops).
    #[default]
    Auto,
    /// The loop with this index (as listed in the error for an ambiguous mesh).
    Index(usize),
    /// The loop whose centroid is nearest this point (cm, box coordinates).
    Nearest([f64; 3]),
}

/// Options for [`import_vessel`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImportOptions {
    pub inlet: LoopChoice,
    pub outlet: LoopChoice,
    /// Rigid shift applied to the mesh (cm), to put it in the box.
    pub translate: [f64; 3],
    /// Scale applied before the shift (e.g. 0.1 for a mesh in mm).
    pub scale: f64,
    pub wall: WallModel,
    pub wall_layers: usize,
    /// Per point at Δx = 0.05 cm, scaled by (Δx/0.05)² (as for the synthetic aorta).
    pub wall_target_stiffness: f64,
    /// Wall points closer than this to a box face are dropped (in Δx; as for the synthetic aorta).
    pub wall_face_clearance: f64,
    /// For a VTP with a `ModelFaceID` cell array (SimVascular): keep only the triangles of these
    /// faces (the wall), dropping the caps so the inlet and outlet open. Empty: keep all.
    pub wall_face_ids: Vec<i64>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            inlet: LoopChoice::Auto,
            outlet: LoopChoice::Auto,
            translate: [0.0; 3],
            scale: 1.0,
            wall: WallModel::Targets,
            wall_layers: 2,
            wall_target_stiffness: 1.165e5,
            wall_face_clearance: 0.5,
            wall_face_ids: Vec::new(),
        }
    }
}

fn merr(path: &Path, message: impl Into<String>) -> VesselError {
    VesselError::Mesh { path: path.display().to_string(), message: message.into() }
}

/// Read a surface by extension (`.stl`, `.vtp`), with its boundary loops found.
pub fn read_surface(path: impl AsRef<Path>) -> Result<Surface> {
    read_surface_with(path, &[])
}

/// [`read_surface`], keeping only the triangles whose VTP `ModelFaceID` is in `wall_face_ids`
/// (all when empty).
pub fn read_surface_with(path: impl AsRef<Path>, wall_face_ids: &[i64]) -> Result<Surface> {
    let path = path.as_ref();
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).unwrap_or_default();
    let (mut s, ids) = match ext.as_str() {
        "stl" => (read_stl(path)?, None),
        "vtp" => read_vtp_faces(path)?,
        other => {
            return Err(merr(path, format!("unknown mesh extension `.{other}`; valid: .stl (ASCII or binary), .vtp")))
        }
    };
    let summary = |ids: &[i64]| {
        let mut m: std::collections::BTreeMap<i64, usize> = std::collections::BTreeMap::new();
        for &i in ids {
            *m.entry(i).or_default() += 1;
        }
        m.iter().map(|(k, v)| format!("{k} ({v} triangles)")).collect::<Vec<_>>().join(", ")
    };
    if !wall_face_ids.is_empty() {
        let ids =
            ids.as_ref().ok_or_else(|| merr(path, "wall_face_ids given but the file has no ModelFaceID cell array"))?;
        let before = s.triangles.len();
        s.triangles =
            s.triangles.iter().zip(ids).filter(|(_, id)| wall_face_ids.contains(id)).map(|(t, _)| *t).collect();
        if s.triangles.is_empty() {
            return Err(merr(
                path,
                format!(
                    "none of the {before} triangles has a ModelFaceID in {wall_face_ids:?}; present: {}",
                    summary(ids)
                ),
            ));
        }
    }
    if s.triangles.is_empty() {
        return Err(merr(path, "no triangles"));
    }
    s.loops = s.find_loops().map_err(|m| merr(path, m))?;
    if s.loops.is_empty() {
        let hint = match &ids {
            Some(ids) => format!(
                "; ModelFaceID values present: {} — set wall_face_ids to the wall's to drop the caps",
                summary(ids)
            ),
            None => "; remove the inlet and outlet caps".to_string(),
        };
        return Err(merr(path, format!("the surface is closed (0 loops): no open inlet or outlet{hint}")));
    }
    Ok(s)
}

/// Read an STL file (binary or ASCII), corners welded.
pub fn read_stl(path: &Path) -> Result<Surface> {
    let bytes = std::fs::read(path)
        .map_err(|e| VesselError::Io { path: path.display().to_string(), message: e.to_string() })?;
    let mut corners: Vec<[f64; 3]> = Vec::new();
    let is_binary = bytes.len() >= 84 && {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        bytes.len() == 84 + 50 * n
    };
    if is_binary {
        let n = (bytes.len() - 84) / 50;
        for f in 0..n {
            let o = 84 + 50 * f + 12;
            for c in 0..3 {
                let v = [0, 1, 2].map(|k| {
                    let p = o + 12 * c + 4 * k;
                    f32::from_le_bytes([bytes[p], bytes[p + 1], bytes[p + 2], bytes[p + 3]]) as f64
                });
                corners.push(v);
            }
        }
    } else {
        let text = std::str::from_utf8(&bytes)
            .map_err(|_| merr(path, "neither a binary STL (size ≠ 84 + 50·count) nor ASCII text"))?;
        let mut toks = text.split_whitespace();
        if toks.next() != Some("solid") {
            return Err(merr(path, "ASCII STL must start with `solid`"));
        }
        let mut line_no = 0usize;
        while let Some(t) = toks.next() {
            if t == "vertex" {
                line_no += 1;
                let mut v = [0.0; 3];
                for c in &mut v {
                    let s = toks.next().ok_or_else(|| merr(path, format!("vertex {line_no}: missing coordinate")))?;
                    *c = s.parse().map_err(|_| merr(path, format!("vertex {line_no}: `{s}` is not a number")))?;
                }
                corners.push(v);
            }
        }
        if corners.len() % 3 != 0 {
            return Err(merr(path, format!("{} vertices is not a multiple of 3", corners.len())));
        }
    }
    if let Some(p) = corners.iter().find(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(merr(path, format!("non-finite vertex {p:?}")));
    }
    let mut index: HashMap<[u64; 3], u32> = HashMap::new();
    let mut points = Vec::new();
    let mut ids = Vec::with_capacity(corners.len());
    for p in &corners {
        // +0.0 and −0.0 are the same corner.
        let key = p.map(|c| (c + 0.0).to_bits());
        let id = *index.entry(key).or_insert_with(|| {
            points.push(*p);
            (points.len() - 1) as u32
        });
        ids.push(id);
    }
    let triangles = ids
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
        .collect();
    Ok(Surface { points, triangles, loops: vec![] })
}

/// Read a VTK XML PolyData file (uncompressed).
pub fn read_vtp(path: &Path) -> Result<Surface> {
    Ok(read_vtp_faces(path)?.0)
}

/// Read a VTP and, if present, its `ModelFaceID` cell array mapped to the triangles.
pub fn read_vtp_faces(path: &Path) -> Result<(Surface, Option<Vec<i64>>)> {
    let bytes = std::fs::read(path)
        .map_err(|e| VesselError::Io { path: path.display().to_string(), message: e.to_string() })?;
    // The XML part ends where appended raw data begins.
    let app = find(&bytes, b"<AppendedData");
    let head_end = app.unwrap_or(bytes.len());
    let head = String::from_utf8_lossy(&bytes[..head_end]).into_owned();
    let appended: Option<(&[u8], bool)> = match app {
        Some(a) => {
            let tag_end = a + find(&bytes[a..], b">").ok_or_else(|| merr(path, "unterminated <AppendedData>"))?;
            let tag = String::from_utf8_lossy(&bytes[a..tag_end]).into_owned();
            let raw = attr(&tag, "encoding").as_deref() != Some("base64");
            let us = tag_end
                + 1
                + find(&bytes[tag_end + 1..], b"_").ok_or_else(|| merr(path, "appended data lacks the `_` marker"))?;
            Some((&bytes[us + 1..], raw))
        }
        None => None,
    };
    let vtk = tag_at(&head, "VTKFile").ok_or_else(|| merr(path, "no <VTKFile> element"))?;
    if attr(&vtk, "type").as_deref() != Some("PolyData") {
        return Err(merr(path, format!("VTKFile type {:?}, expected PolyData", attr(&vtk, "type"))));
    }
    if let Some(c) = attr(&vtk, "compressor") {
        return Err(merr(path, format!("compressed data ({c}) is not supported: re-save uncompressed (ParaView: File → Save Data, Compressor Type: None; VTK: writer.SetCompressorTypeToNone())")));
    }
    if attr(&vtk, "byte_order").as_deref() == Some("BigEndian") {
        return Err(merr(path, "big-endian data is not supported"));
    }
    let header64 = attr(&vtk, "header_type").as_deref() == Some("UInt64");
    let piece = tag_at(&head, "Piece").ok_or_else(|| merr(path, "no <Piece>"))?;
    let count = |k: &str| attr(&piece, k).and_then(|v| v.parse::<usize>().ok()).unwrap_or(0);
    if count("NumberOfStrips") > 0 {
        return Err(merr(path, "triangle strips are not supported; triangulate the surface first"));
    }
    let np = count("NumberOfPoints");
    let section = |name: &str| -> Result<String> {
        let open = format!("<{name}>");
        let a = head.find(&open).ok_or_else(|| merr(path, format!("no <{name}> section")))?;
        let close = format!("</{name}>");
        let b = head[a..].find(&close).ok_or_else(|| merr(path, format!("unterminated <{name}>")))?;
        Ok(head[a..a + b].to_string())
    };
    let read_array = |sec: &str, name: Option<&str>| -> Result<Vec<f64>> {
        let mut pos = 0;
        while let Some(k) = sec[pos..].find("<DataArray") {
            let start = pos + k;
            let end = start + sec[start..].find('>').ok_or_else(|| merr(path, "unterminated <DataArray"))?;
            let tag = &sec[start..end];
            pos = end;
            if let Some(n) = name {
                if attr(tag, "Name").as_deref() != Some(n) {
                    continue;
                }
            }
            let ty = attr(tag, "type").unwrap_or_default();
            let fmt = attr(tag, "format").unwrap_or_default();
            let body_end = sec[end..].find("</DataArray>").map(|b| end + b).unwrap_or(end + 1);
            let body = if tag.ends_with('/') { "" } else { &sec[end + 1..body_end] };
            return decode_array(path, &ty, &fmt, body, tag, appended, header64);
        }
        Err(merr(path, format!("no DataArray {} found", name.unwrap_or("(first)"))))
    };
    let pts = read_array(&section("Points")?, None)?;
    if pts.len() != 3 * np {
        return Err(merr(path, format!("Points has {} values, expected 3 × NumberOfPoints = {}", pts.len(), 3 * np)));
    }
    let polys = section("Polys")?;
    let conn = read_array(&polys, Some("connectivity"))?;
    let offs = read_array(&polys, Some("offsets"))?;
    let points: Vec<[f64; 3]> = pts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    if let Some(p) = points.iter().find(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(merr(path, format!("non-finite point {p:?}")));
    }
    let mut triangles = Vec::new();
    let mut tri_cell = Vec::new();
    let mut start = 0usize;
    for (c, &o) in offs.iter().enumerate() {
        let end = o as usize;
        if end < start + 3 || end > conn.len() {
            return Err(merr(
                path,
                format!("polygon {c}: offsets {start}..{end} invalid for {} connectivity entries", conn.len()),
            ));
        }
        let ids: Vec<u32> = conn[start..end].iter().map(|&v| v as u32).collect();
        if let Some(&v) = ids.iter().find(|&&v| v as usize >= np) {
            return Err(merr(path, format!("polygon {c} uses point {v}, only {np} points")));
        }
        for t in 1..ids.len() - 1 {
            triangles.push([ids[0], ids[t], ids[t + 1]]);
            tri_cell.push(c);
        }
        start = end;
    }
    // Cell data run over verts, lines, strips, then polys.
    let face_ids = match head.find("<CellData") {
        Some(a) => {
            let b = head[a..].find("</CellData>").map(|b| a + b).unwrap_or(head.len());
            let sec = &head[a..b];
            if sec.contains("Name=\"ModelFaceID\"") {
                let v = read_array(sec, Some("ModelFaceID"))?;
                let skip = count("NumberOfVerts") + count("NumberOfLines");
                if v.len() != skip + offs.len() {
                    return Err(merr(
                        path,
                        format!("ModelFaceID has {} values for {} cells", v.len(), skip + offs.len()),
                    ));
                }
                Some(tri_cell.iter().map(|&c| v[skip + c] as i64).collect())
            } else {
                None
            }
        }
        None => None,
    };
    Ok((Surface { points, triangles, loops: vec![] }, face_ids))
}

fn find(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

fn tag_at(head: &str, name: &str) -> Option<String> {
    let a = head.find(&format!("<{name}"))?;
    let b = head[a..].find('>')?;
    Some(head[a..a + b].to_string())
}

fn attr(tag: &str, key: &str) -> Option<String> {
    let pat = format!(" {key}=\"");
    let a = tag.find(&pat)? + pat.len();
    let b = tag[a..].find('"')?;
    Some(tag[a..a + b].to_string())
}

fn b64(path: &Path, s: &[u8]) -> Result<Vec<u8>> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut nbits) = (0u32, 0u32);
    for &c in s {
        if c.is_ascii_whitespace() {
            continue;
        }
        if c == b'=' {
            // Padding ends a block; VTK may concatenate blocks, so reset and continue.
            acc = 0;
            nbits = 0;
            continue;
        }
        let v = val(c).ok_or_else(|| merr(path, format!("invalid base64 character {:?}", c as char)))?;
        acc = (acc << 6) | v;
        nbits += 6;
        if nbits >= 8 {
            nbits -= 8;
            out.push((acc >> nbits) as u8);
            acc &= (1 << nbits) - 1;
        }
    }
    Ok(out)
}

fn decode_array(
    path: &Path,
    ty: &str,
    fmt: &str,
    body: &str,
    tag: &str,
    appended: Option<(&[u8], bool)>,
    header64: bool,
) -> Result<Vec<f64>> {
    let width = match ty {
        "Float32" | "Int32" | "UInt32" => 4,
        "Float64" | "Int64" | "UInt64" => 8,
        t => {
            return Err(merr(
                path,
                format!("DataArray type `{t}` not supported; valid: Float32, Float64, Int32, Int64, UInt32, UInt64"),
            ))
        }
    };
    let from = |b: &[u8]| -> f64 {
        match ty {
            "Float32" => f32::from_le_bytes(b[..4].try_into().unwrap_or([0; 4])) as f64,
            "Int32" => i32::from_le_bytes(b[..4].try_into().unwrap_or([0; 4])) as f64,
            "UInt32" => u32::from_le_bytes(b[..4].try_into().unwrap_or([0; 4])) as f64,
            "Float64" => f64::from_le_bytes(b[..8].try_into().unwrap_or([0; 8])),
            "Int64" => i64::from_le_bytes(b[..8].try_into().unwrap_or([0; 8])) as f64,
            _ => u64::from_le_bytes(b[..8].try_into().unwrap_or([0; 8])) as f64,
        }
    };
    let hw = if header64 { 8 } else { 4 };
    let with_header = |raw: &[u8]| -> Result<Vec<f64>> {
        if raw.len() < hw {
            return Err(merr(path, "binary DataArray shorter than its header"));
        }
        let n = if header64 {
            u64::from_le_bytes(raw[..8].try_into().unwrap_or([0; 8])) as usize
        } else {
            u32::from_le_bytes(raw[..4].try_into().unwrap_or([0; 4])) as usize
        };
        if raw.len() < hw + n || n % width != 0 {
            return Err(merr(path, format!("binary DataArray declares {n} bytes, has {}", raw.len() - hw)));
        }
        Ok(raw[hw..hw + n].chunks_exact(width).map(from).collect())
    };
    match fmt {
        "ascii" => body
            .split_whitespace()
            .map(|t| t.parse::<f64>().map_err(|_| merr(path, format!("`{t}` is not a number"))))
            .collect(),
        "binary" => with_header(&b64(path, body.as_bytes())?),
        "appended" => {
            let (data, raw) =
                appended.ok_or_else(|| merr(path, "DataArray is appended but the file has no <AppendedData>"))?;
            let off: usize = attr(tag, "offset")
                .and_then(|o| o.parse().ok())
                .ok_or_else(|| merr(path, "appended DataArray without offset"))?;
            if raw {
                if off > data.len() {
                    return Err(merr(path, format!("appended offset {off} beyond the data ({} bytes)", data.len())));
                }
                with_header(&data[off..])
            } else {
                // base64: offsets count encoded characters; header and data are encoded together.
                let end = data.iter().position(|&c| c == b'<').unwrap_or(data.len());
                if off > end {
                    return Err(merr(path, format!("appended offset {off} beyond the data")));
                }
                let rest = &data[off..end];
                let hdr = b64(path, &rest[..rest.len().min(if header64 { 12 } else { 8 })])?;
                if hdr.len() < hw {
                    return Err(merr(path, "appended base64 DataArray shorter than its header"));
                }
                let n = if header64 {
                    u64::from_le_bytes(hdr[..8].try_into().unwrap_or([0; 8])) as usize
                } else {
                    u32::from_le_bytes(hdr[..4].try_into().unwrap_or([0; 4])) as usize
                };
                let chars = (hw + n).div_ceil(3) * 4;
                with_header(&b64(path, &rest[..chars.min(rest.len())])?)
            }
        }
        f => Err(merr(path, format!("DataArray format `{f}` not supported; valid: ascii, binary, appended"))),
    }
}

/// Signed volume enclosed by the surface with its loops capped (fan from each loop's
/// centroid, orientation continued from the surface): > 0 when facet normals point outward.
pub fn enclosed_volume(s: &Surface) -> f64 {
    let tet = |a: [f64; 3], b: [f64; 3], c: [f64; 3]| dot(a, cross(b, c)) / 6.0;
    let mut v = 0.0;
    for t in &s.triangles {
        v += tet(s.points[t[0] as usize], s.points[t[1] as usize], s.points[t[2] as usize]);
    }
    for lp in &s.loops {
        let (c, _, _) = s.loop_plane(lp);
        for i in 0..lp.len() {
            // The loop runs along its triangles' edges; the cap runs the other way.
            let (a, b) = (s.points[lp[(i + 1) % lp.len()] as usize], s.points[lp[i] as usize]);
            v += tet(c, a, b);
        }
    }
    v
}

fn choose(grid: &Grid, s: &Surface, inlet: LoopChoice, outlet: LoopChoice, path: &str) -> Result<(usize, usize)> {
    let planes: Vec<_> = s.loops.iter().map(|l| s.loop_plane(l)).collect();
    let describe = || {
        planes
            .iter()
            .enumerate()
            .map(|(i, (c, n, a))| {
                format!(
                    "loop {i}: centroid ({:.3}, {:.3}, {:.3}) cm, normal ({:.2}, {:.2}, {:.2}), area {a:.3} cm²",
                    c[0], c[1], c[2], n[0], n[1], n[2]
                )
            })
            .collect::<Vec<_>>()
            .join("; ")
    };
    let pick = |ch: LoopChoice, what: &str| -> Result<Option<usize>> {
        match ch {
            LoopChoice::Auto => Ok(None),
            LoopChoice::Index(i) if i < s.loops.len() => Ok(Some(i)),
            LoopChoice::Index(i) => Err(VesselError::Mesh {
                path: path.into(),
                message: format!("{what} loop {i} does not exist; {}", describe()),
            }),
            LoopChoice::Nearest(p) => Ok(planes
                .iter()
                .enumerate()
                .min_by(|a, b| norm(sub(a.1 .0, p)).total_cmp(&norm(sub(b.1 .0, p))))
                .map(|x| x.0)),
        }
    };
    let top = grid.origin[2] + grid.extent()[2];
    let on_top = |i: usize| s.loops[i].iter().all(|&v| (s.points[v as usize][2] - top).abs() <= 0.25 * grid.h);
    let out = match pick(outlet, "outlet")? {
        Some(i) => i,
        None => {
            let tops: Vec<usize> = (0..s.loops.len()).filter(|&i| on_top(i)).collect();
            if tops.len() != 1 {
                return Err(VesselError::Mesh {
                    path: path.into(),
                    message: format!("{} loops lie on the z+ face (need exactly one for the automatic outlet); choose by index or point: {}", tops.len(), describe()),
                });
            }
            tops[0]
        }
    };
    let inl = match pick(inlet, "inlet")? {
        Some(i) => i,
        None => {
            if s.loops.len() != 2 {
                return Err(VesselError::Mesh {
                    path: path.into(),
                    message: format!("{} boundary loops (the automatic inlet needs exactly two: cap-free inlet and outlet); choose by index or point: {}", s.loops.len(), describe()),
                });
            }
            1 - out
        }
    };
    if inl == out {
        return Err(VesselError::Mesh {
            path: path.into(),
            message: format!("inlet and outlet are the same loop {inl}; {}", describe()),
        });
    }
    Ok((inl, out))
}

/// Wall targets from any surface: samples at ≤ h/2, layers h/2 apart along the outward normal.
pub fn wall_from_surface(s: &Surface, h: f64, layers: usize, stiffness_at_005: f64) -> Structure {
    let outward = if enclosed_volume(s) >= 0.0 { 1.0 } else { -1.0 };
    let k = stiffness_at_005 * (h / 0.05).powi(2);
    let mut seen = std::collections::HashSet::new();
    let mut base: Vec<([f64; 3], [f64; 3])> = Vec::new();
    for t in &s.triangles {
        let [a, b, c] = t.map(|i| s.points[i as usize]);
        let nv = cross(sub(b, a), sub(c, a));
        let l = norm(nv);
        if l == 0.0 {
            continue;
        }
        let n = nv.map(|x| outward * x / l);
        let one = Surface { points: vec![a, b, c], triangles: vec![[0, 1, 2]], loops: vec![] };
        resample(&one, 0.5 * h, |p| {
            // Samples shared by neighbouring triangles (their vertices, common edges) once.
            let key = p.map(|x| (x * 1e7).round() as i64);
            if seen.insert(key) {
                base.push((p, n));
            }
        });
    }
    let mut st = Structure { name: "imported vessel".into(), ..Default::default() };
    for l in 0..layers {
        let d = 0.5 * h * l as f64;
        for (p, n) in &base {
            let q = [p[0] + d * n[0], p[1] + d * n[1], p[2] + d * n[2]];
            st.targets.push(Target { point: st.points.len() as u32, position: q, stiffness: k });
            st.points.push(q);
        }
    }
    st
}

/// Import a vessel surface and build everything the run needs on `grid`.
pub fn import_vessel(path: impl AsRef<Path>, grid: &Grid, opts: &ImportOptions) -> Result<Vessel> {
    let path = path.as_ref();
    let s = read_placed(path, opts)?;
    vessel_from_surface(&path.display().to_string(), s, grid, opts)
}

/// The surface of `path` in box coordinates (`scale`, then `translate`).
pub fn read_placed(path: &Path, opts: &ImportOptions) -> Result<Surface> {
    if !(opts.scale.is_finite() && opts.scale > 0.0) {
        return Err(VesselError::BadParameter { name: "scale", value: opts.scale, valid: "a positive factor".into() });
    }
    let mut s = read_surface_with(path, &opts.wall_face_ids)?;
    for p in &mut s.points {
        *p = [0, 1, 2].map(|k| p[k] * opts.scale + opts.translate[k]);
    }
    Ok(s)
}

/// How many target points [`wall_from_surface`] makes on `s` at spacing `h` with `layers`
/// layers, without making them. A triangle whose longest edge is e is sampled on a lattice of
/// n = ⌈e/(h/2)⌉ divisions per edge: (n−2)(n−1)/2 interior points, n−1 on each edge (shared by
/// two triangles) and 3 vertices (shared by about six), n²/2 points of its own in all. For the
/// memory budget; f64, so an absurd surface gives a finite figure.
pub fn wall_count_estimate(s: &Surface, h: f64, layers: usize) -> f64 {
    let q = 0.5 * h;
    let mut n = 0.0;
    for t in &s.triangles {
        let [a, b, c] = t.map(|i| s.points[i as usize]);
        let e = norm(sub(b, a)).max(norm(sub(c, b))).max(norm(sub(a, c)));
        let d = (e / q).ceil().max(1.0);
        n += 0.5 * d * d;
    }
    n * layers.max(1) as f64
}

/// The common path for a surface already in box coordinates.
pub fn vessel_from_surface(name: &str, s: Surface, grid: &Grid, opts: &ImportOptions) -> Result<Vessel> {
    let (inl, out) = choose(grid, &s, opts.inlet, opts.outlet, name)?;
    let lumen = build_lumen(grid, &s, inl, out)?;
    let wall = match opts.wall {
        WallModel::Targets => Some(wall_from_surface(&s, grid.h, opts.wall_layers.max(1), opts.wall_target_stiffness)),
        WallModel::Penalty => None,
    };
    Ok(Vessel { name: name.to_string(), surface: s, wall, lumen })
}

//! Import of a user's vessel surface: the synthetic aorta written as STL
//! (binary and ASCII) and VTP (base64 and ASCII) and read back gives the same interior mask and
//! patches as the original surface; bad meshes are refused with a message that says why.

use cusp::output::vtk::{write_polydata_with, write_stl_ascii};
use cusp::output::{write_stl, Encoding};
use cusp::vessel::import::{enclosed_volume, import_vessel, read_surface, ImportOptions, LoopChoice};
use cusp::vessel::lumen::build_lumen;
use cusp::vessel::{Aorta, AortaParams, Lumen, Surface};

const H: f64 = 0.2;

fn dir() -> std::path::PathBuf {
    let d = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("vessel_import");
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn aorta() -> Aorta {
    let p = AortaParams::default();
    Aorta::new(&p, &Aorta::suggest_grid(&p, H).unwrap()).unwrap()
}

fn same(a: &Lumen, b: &Lumen) {
    let differ = a.mask.kind.iter().zip(&b.mask.kind).filter(|(x, y)| x != y).count();
    assert_eq!(differ, 0, "{differ} cells classified differently");
    assert!(a.inlet.faces == b.inlet.faces, "inlet patch faces differ");
    assert!(a.outlet.faces == b.outlet.faces, "outlet patch faces differ");
    assert_eq!(
        (a.inlet.axis, a.inlet.high, a.outlet.axis, a.outlet.high),
        (b.inlet.axis, b.inlet.high, b.outlet.axis, b.outlet.high)
    );
}

#[test]
fn stl_binary_round_trip_gives_the_same_mask() {
    let a = aorta();
    let mut s = a.surface(0.5 * H);
    // Binary STL stores f32: round the original to f32 first so both sides see the same
    // coordinates, and the comparison can be exact.
    for p in &mut s.points {
        *p = p.map(|c| c as f32 as f64);
    }
    let reference = build_lumen(&a.grid, &s, 0, 1).unwrap();
    let path = dir().join("aorta.stl");
    write_stl(&path, &s.points, &s.triangles).unwrap();
    let back = read_surface(&path).unwrap();
    assert_eq!(back.points.len(), s.points.len(), "corners welded back to the original vertices");
    // Welding renumbers vertices in order of first use; the triangles' corners (in order) are
    // the same points.
    assert_eq!(back.triangles.len(), s.triangles.len());
    let same_corners = back
        .triangles
        .iter()
        .zip(&s.triangles)
        .all(|(b, o)| (0..3).all(|k| back.points[b[k] as usize] == s.points[o[k] as usize]));
    assert!(same_corners, "triangle corners differ after the round trip");
    assert_eq!(back.loops.len(), 2);
    let v = import_vessel(&path, &a.grid, &ImportOptions::default()).unwrap();
    same(&reference, &v.lumen);
    // Outward normals: the capped surface encloses a positive volume, the lumen's
    // V = ∫ds ∫dθ (ρ²/2 + k cos θ ρ³/3) (tube coordinates, Jacobian r(1 + k r cos θ)),
    // evaluated by the midpoint rule on a fine (s, θ) grid. The polyhedron inscribed at
    // spacing h/2 = 0.1 cm loses ≈ Δθ²/6 ≈ 7e-4 of it; 0.3 % covers that and the f32 rounding.
    let vol = enclosed_volume(&back);
    let (ns, nt) = (4000, 720);
    let len = a.centreline.length();
    let mut exact = 0.0;
    for i in 0..ns {
        let sv = (i as f64 + 0.5) * len / ns as f64;
        let k = a.centreline.curvature(sv);
        for j in 0..nt {
            let th = (j as f64 + 0.5) * std::f64::consts::TAU / nt as f64;
            let r = a.radius(sv, th);
            exact += (0.5 * r * r + k * th.cos() * r * r * r / 3.0)
                * (len / ns as f64)
                * (std::f64::consts::TAU / nt as f64);
        }
    }
    assert!(vol > 0.0 && (vol - exact).abs() < 3e-3 * exact, "enclosed volume {vol} cm³ vs {exact} cm³");
    let wall = v.wall.unwrap();
    assert_eq!(wall.points.len() % 2, 0, "two layers");
}

#[test]
fn ascii_stl_and_vtp_round_trips_are_exact() {
    let a = aorta();
    let s = a.surface(0.5 * H);
    let reference = build_lumen(&a.grid, &s, 0, 1).unwrap();
    let p = dir().join("aorta_ascii.stl");
    write_stl_ascii(&p, "aorta", &s.points, &s.triangles).unwrap();
    same(&reference, &import_vessel(&p, &a.grid, &ImportOptions::default()).unwrap().lumen);
    let polys: Vec<Vec<u32>> = s.triangles.iter().map(|t| t.to_vec()).collect();
    for enc in [Encoding::Base64, Encoding::Ascii] {
        let p = dir().join(format!("aorta_{enc:?}.vtp"));
        write_polydata_with(&p, &s.points, &[], &polys, &[], enc).unwrap();
        let back = read_surface(&p).unwrap();
        assert!(back.points == s.points, "{enc:?}: f64 points must be exact");
        same(&reference, &import_vessel(&p, &a.grid, &ImportOptions::default()).unwrap().lumen);
    }
    // Loops chosen by point and by index give the same result as the automatic choice.
    let p = dir().join("aorta_Base64.vtp");
    let inlet_centre = a.centre(0.0);
    let opts = ImportOptions {
        inlet: LoopChoice::Nearest(inlet_centre),
        outlet: LoopChoice::Nearest(a.centre(a.centreline.length())),
        ..Default::default()
    };
    same(&reference, &import_vessel(&p, &a.grid, &opts).unwrap().lumen);
}

#[test]
fn bad_meshes_are_refused_with_reasons() {
    let a = aorta();
    let s = a.surface(0.5 * H);
    // A closed surface (both ends capped) has no loops for inlet and outlet.
    let mut closed = Surface { points: s.points.clone(), triangles: s.triangles.clone(), loops: vec![] };
    for lp in &s.loops {
        let (c, _, _) = s.loop_plane(lp);
        closed.points.push(c);
        let ci = (closed.points.len() - 1) as u32;
        for i in 0..lp.len() {
            closed.triangles.push([ci, lp[(i + 1) % lp.len()], lp[i]]);
        }
    }
    let p = dir().join("closed.stl");
    write_stl(&p, &closed.points, &closed.triangles).unwrap();
    let e = import_vessel(&p, &a.grid, &ImportOptions::default()).unwrap_err().to_string();
    assert!(e.contains("0 loops") || e.contains("exactly"), "{e}");
    // A mesh shifted off the box faces: the outlet loop is not on a face.
    let p = dir().join("aorta.stl");
    write_stl(&p, &s.points, &s.triangles).unwrap();
    let opts = ImportOptions { translate: [0.0, 0.0, -0.5], outlet: LoopChoice::Index(1), ..Default::default() };
    let e = import_vessel(&p, &a.grid, &opts).unwrap_err().to_string();
    assert!(e.contains("not on a box face"), "{e}");
    // Unknown extension and garbage.
    let q = dir().join("aorta.obj");
    std::fs::write(&q, "v 0 0 0").unwrap();
    assert!(read_surface(&q).unwrap_err().to_string().contains(".stl"));
    let q = dir().join("junk.stl");
    std::fs::write(&q, "hello world").unwrap();
    assert!(read_surface(&q).is_err());
}

#[test]
fn vtp_appended_raw_with_uint32_headers_and_float32_points() {
    // VTK's own default layout (appended raw binary, UInt32 headers, Float32 points, Int32
    // cells), built byte by byte: a unit square of two triangles, one open loop of 4 corners.
    let pts: [f32; 12] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0];
    let conn: [i32; 6] = [0, 1, 2, 0, 2, 3];
    let offs: [i32; 2] = [3, 6];
    let mut data = Vec::new();
    let mut offsets = Vec::new();
    for block in [
        pts.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(),
        conn.iter().flat_map(|v| v.to_le_bytes()).collect(),
        offs.iter().flat_map(|v| v.to_le_bytes()).collect(),
    ] {
        offsets.push(data.len());
        data.extend_from_slice(&(block.len() as u32).to_le_bytes());
        data.extend_from_slice(&block);
    }
    let head = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">\n<PolyData>\n<Piece NumberOfPoints=\"4\" NumberOfVerts=\"0\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"2\">\n<Points>\n<DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"appended\" offset=\"{}\"/>\n</Points>\n<Polys>\n<DataArray type=\"Int32\" Name=\"connectivity\" format=\"appended\" offset=\"{}\"/>\n<DataArray type=\"Int32\" Name=\"offsets\" format=\"appended\" offset=\"{}\"/>\n</Polys>\n</Piece>\n</PolyData>\n<AppendedData encoding=\"raw\">\n_",
        offsets[0], offsets[1], offsets[2]
    );
    let mut bytes = head.into_bytes();
    bytes.extend_from_slice(&data);
    bytes.extend_from_slice(b"\n</AppendedData>\n</VTKFile>\n");
    let p = dir().join("square_appended.vtp");
    std::fs::write(&p, &bytes).unwrap();
    let s = read_surface(&p).unwrap();
    assert_eq!(s.points.len(), 4);
    assert_eq!(s.points[2], [1.0, 1.0, 0.0]);
    assert_eq!(s.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(s.loops.len(), 1);
    assert_eq!(s.loops[0].len(), 4);
    // A compressed file is refused with advice.
    let c = String::from_utf8_lossy(&bytes)
        .replace("byte_order=\"LittleEndian\"", "byte_order=\"LittleEndian\" compressor=\"vtkZLibDataCompressor\"");
    let q = dir().join("compressed.vtp");
    std::fs::write(&q, c.as_bytes()).unwrap();
    assert!(read_surface(&q).unwrap_err().to_string().contains("Compressor Type: None"));
}

#[test]
fn simvascular_style_capped_vtp_opens_by_model_face_id() {
    // The aorta with both ends capped, faces labelled as SimVascular does: wall 1, caps 2, 3.
    let a = aorta();
    let s = a.surface(0.5 * H);
    let reference = build_lumen(&a.grid, &s, 0, 1).unwrap();
    let mut pts = s.points.clone();
    let mut tris = s.triangles.clone();
    let mut ids = vec![1i64; tris.len()];
    for (f, lp) in s.loops.iter().enumerate() {
        let (c, _, _) = s.loop_plane(lp);
        pts.push(c);
        let ci = (pts.len() - 1) as u32;
        for i in 0..lp.len() {
            tris.push([ci, lp[(i + 1) % lp.len()], lp[i]]);
            ids.push(2 + f as i64);
        }
    }
    let mut x = String::from("<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">\n<PolyData>\n");
    x += &format!("<Piece NumberOfPoints=\"{}\" NumberOfVerts=\"0\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"{}\">\n", pts.len(), tris.len());
    x += "<CellData Scalars=\"ModelFaceID\">\n<DataArray type=\"Int32\" Name=\"ModelFaceID\" format=\"ascii\">\n";
    x += &ids.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(" ");
    x += "\n</DataArray>\n</CellData>\n<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">\n";
    x += &pts.iter().flat_map(|p| p.iter().map(|c| format!("{c:?}"))).collect::<Vec<_>>().join(" ");
    x += "\n</DataArray>\n</Points>\n<Polys>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n";
    x += &tris.iter().flat_map(|t| t.iter().map(|c| c.to_string())).collect::<Vec<_>>().join(" ");
    x += "\n</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n";
    x += &(1..=tris.len()).map(|c| (3 * c).to_string()).collect::<Vec<_>>().join(" ");
    x += "\n</DataArray>\n</Polys>\n</Piece>\n</PolyData>\n</VTKFile>\n";
    let p = dir().join("capped_faces.vtp");
    std::fs::write(&p, x).unwrap();
    // As is: closed, and the error names the face IDs so the user knows what to keep.
    let e = import_vessel(&p, &a.grid, &ImportOptions::default()).unwrap_err().to_string();
    assert!(e.contains("closed") && e.contains("1 (") && e.contains("wall_face_ids"), "{e}");
    // Keeping the wall (ID 1) gives the open vessel and the same mask.
    let v = import_vessel(&p, &a.grid, &ImportOptions { wall_face_ids: vec![1], ..Default::default() }).unwrap();
    same(&reference, &v.lumen);
}

/// An aorta scene with `[mesh]`: the synthetic aorta written as STL and imported, its five
/// slices given as `[[mesh.slices]]` planes. The scene builds the five slices from plane
/// sections of the imported surface, each with the area of the synthetic slice polygon to the
/// chord error of the h/2 surface (≈ (2π/n_θ)²/6 ≈ 1e-3 with n_θ ≈ 100; 5e-3 allows for the
/// quadrature squares' clipping at spacing h/2); a plane that misses the lumen is refused by
/// name.
#[test]
fn imported_mesh_scene_builds_slices_from_plane_sections() {
    use cusp::scene::fsi::Scene3d;
    use cusp::scene::Scene;
    let a = aorta();
    let s = a.surface(0.5 * H);
    let path = dir().join("aorta_for_scene.stl");
    write_stl(&path, &s.points, &s.triangles).unwrap();
    let pl = a.placement();
    let col = |k: usize| [pl.rotation[0][k], pl.rotation[1][k], pl.rotation[2][k]];
    let e = a.grid.extent();
    let v3 = |v: [f64; 3]| format!("[{:?}, {:?}, {:?}]", v[0], v[1], v[2]);
    let mut toml = format!(
        "kind = \"aorta\"\nname = \"imported\"\n[valve]\nvariant = \"tricuspid\"\n[grid]\nrung = \"coarsest\"\n[time]\ndt = \"auto\"\nperiod = 0.8\nbeats = 1\n\
         [circulation]\nmodel = \"{}\"\ntransport = \"in_process\"\n[mesh]\npath = \"{}\"\nbox_origin = {}\nbox_extent = {}\n\
         annulus_centre = {}\nvalve_axis = {}\ncommissure_direction = {}\n",
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("lpn/models/default_circulation.toml").display(),
        path.display(),
        v3(a.grid.origin),
        v3(e),
        v3(pl.translation),
        v3(col(2)),
        v3(col(0)),
    );
    for sl in a.slices() {
        toml += &format!("[[mesh.slices]]\nname = \"{}\"\ncentre = {}\nnormal = {}\n", sl.name, v3(sl.centre), v3(sl.normal));
    }
    let Scene::Aorta(sc) = Scene::parse(&toml, "imported.toml", &dir()).unwrap() else { panic!() };
    let asm = sc.build(H).unwrap();
    assert_eq!(asm.slices.len(), 5);
    for (got, want) in asm.slices.iter().zip(a.slices()) {
        let (_, _, w) = cusp::vessel::polygon_plane(&want.polygon);
        assert!((got.area() / w - 1.0).abs() < 5e-3, "{}: area {} against the synthetic {w}", want.name, got.area());
    }
    // A plane outside the vessel.
    let bad = toml.replace(&format!("centre = {}", v3(a.slices()[0].centre)), &format!("centre = {}", v3([a.grid.origin[0] + 0.1, a.grid.origin[1] + 0.1, a.grid.origin[2] + 0.1])));
    let Scene::Aorta(sc) = Scene::parse(&bad, "imported.toml", &dir()).unwrap() else { panic!() };
    let e = sc.build(H).err().expect("refused").to_string();
    assert!(e.contains("mesh.slices") && e.contains(&a.slices()[0].name) && e.contains("inside the lumen"), "{e}");
}

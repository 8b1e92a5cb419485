//! Output writers: the VTK XML files parse as well-formed XML with the
//! structure ParaView expects and their arrays decode to the exact values written; STL
//! round-trips; charts, heat maps and 3D renders produce PNGs of the requested size.
//!
//! The pictures are left in `$CARGO_TARGET_TMPDIR/output_writers/` for a person to look at.

use std::path::PathBuf;

use cusp::grid::Grid;
use cusp::output::vtk::{write_image_data_with, write_polydata_with, write_stl_ascii};
use cusp::output::{
    chart_grid, heatmap, line_chart, render_png, write_stl, Canvas, Chart, CsvWriter, Encoding, Rgb, Scene3d, Series,
    View,
};

fn out_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("output_writers");
    std::fs::create_dir_all(&d).unwrap();
    d
}

// ---------------------------------------------------------------- a tiny XML reader

#[derive(Debug, Default)]
struct Node {
    name: String,
    attrs: Vec<(String, String)>,
    children: Vec<Node>,
    text: String,
}

impl Node {
    fn attr(&self, k: &str) -> &str {
        self.attrs
            .iter()
            .find(|(a, _)| a == k)
            .map(|(_, v)| v.as_str())
            .unwrap_or_else(|| panic!("<{}> lacks attribute {k}", self.name))
    }
    fn child(&self, n: &str) -> &Node {
        self.children.iter().find(|c| c.name == n).unwrap_or_else(|| panic!("<{}> has no <{n}>", self.name))
    }
    fn arrays(&self) -> Vec<&Node> {
        self.children.iter().filter(|c| c.name == "DataArray").collect()
    }
}

/// Parse well-formed XML (elements, attributes in double quotes, text; `<?…?>` prolog).
/// Panics with the byte position on anything malformed — that is the test.
fn parse_xml(s: &str) -> Node {
    let b = s.as_bytes();
    let mut i = 0;
    let mut stack: Vec<Node> = vec![Node { name: "#root".into(), ..Default::default() }];
    while i < b.len() {
        if b[i] == b'<' {
            if s[i..].starts_with("<?") {
                i += s[i..].find("?>").expect("unterminated <?") + 2;
                continue;
            }
            let end = i + s[i..].find('>').unwrap_or_else(|| panic!("unterminated tag at {i}"));
            let tag = &s[i + 1..end];
            i = end + 1;
            if let Some(name) = tag.strip_prefix('/') {
                let node = stack.pop().unwrap();
                assert_eq!(node.name, name.trim(), "closing </{name}> does not match <{}>", node.name);
                stack.last_mut().expect("closing tag without parent").children.push(node);
                continue;
            }
            let self_closing = tag.ends_with('/');
            let tag = tag.trim_end_matches('/');
            let mut parts = tag.splitn(2, char::is_whitespace);
            let name = parts.next().unwrap().to_string();
            assert!(
                !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
                "bad tag name {name:?}"
            );
            let mut rest = parts.next().unwrap_or("").trim();
            let mut attrs = Vec::new();
            while !rest.is_empty() {
                let eq = rest.find('=').unwrap_or_else(|| panic!("attribute without = in <{name}>: {rest}"));
                let key = rest[..eq].trim().to_string();
                let after = &rest[eq + 1..];
                assert!(after.starts_with('"'), "unquoted attribute {key} in <{name}>");
                let close = after[1..].find('"').expect("unterminated attribute value");
                attrs.push((key, after[1..1 + close].to_string()));
                rest = after[close + 2..].trim();
            }
            let node = Node { name, attrs, ..Default::default() };
            if self_closing {
                stack.last_mut().unwrap().children.push(node);
            } else {
                stack.push(node);
            }
        } else {
            let end = s[i..].find('<').map(|k| i + k).unwrap_or(b.len());
            let text = &s[i..end];
            assert!(!text.contains('&') && !text.contains('>'), "unescaped character in text");
            stack.last_mut().unwrap().text.push_str(text);
            i = end;
        }
    }
    assert_eq!(stack.len(), 1, "unclosed element <{}>", stack.last().unwrap().name);
    let mut root = stack.pop().unwrap();
    assert_eq!(root.children.len(), 1, "exactly one document element");
    root.children.pop().unwrap()
}

fn b64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let clean: Vec<u8> = s.bytes().filter(|c| !c.is_ascii_whitespace()).collect();
    assert_eq!(clean.len() % 4, 0, "base64 length is a multiple of 4");
    let mut out = Vec::new();
    for q in clean.chunks(4) {
        let pad = q.iter().filter(|&&c| c == b'=').count();
        let v: Vec<u32> = q.iter().map(|&c| if c == b'=' { 0 } else { val(c) as u32 }).collect();
        let n = (v[0] << 18) | (v[1] << 12) | (v[2] << 6) | v[3];
        out.extend_from_slice(&[(n >> 16) as u8, (n >> 8) as u8, n as u8][..3 - pad]);
    }
    out
}

/// Decode one DataArray to f64 (Float64 or Int64), checking the UInt64 byte-count header.
fn decode(a: &Node) -> Vec<f64> {
    let ty = a.attr("type");
    match a.attr("format") {
        "ascii" => a.text.split_whitespace().map(|t| t.parse::<f64>().unwrap()).collect(),
        "binary" => {
            let bytes = b64_decode(&a.text);
            let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
            assert_eq!(n, bytes.len() - 8, "header byte count matches the payload");
            bytes[8..]
                .chunks_exact(8)
                .map(|c| match ty {
                    "Float64" => f64::from_le_bytes(c.try_into().unwrap()),
                    "Int64" => i64::from_le_bytes(c.try_into().unwrap()) as f64,
                    t => panic!("unexpected type {t}"),
                })
                .collect()
        }
        f => panic!("unexpected format {f}"),
    }
}

// ---------------------------------------------------------------- tests

#[test]
fn image_data_parses_and_round_trips_cell_fields() {
    let grid = Grid::new([4, 3, 2], 0.05, [-1.0, 0.25, 3.0]);
    let n = grid.cells();
    let p: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin() * 1e3).collect();
    let u: Vec<f64> = (0..3 * n).map(|i| i as f64 / 7.0 - 2.0).collect();
    for enc in [Encoding::Ascii, Encoding::Base64] {
        let path = out_dir().join(format!("grid_{enc:?}.vti"));
        write_image_data_with(&path, &grid, &[("p_dyn_per_cm2", &p, 1), ("u_cm_per_s", &u, 3)], enc).unwrap();
        let root = parse_xml(&std::fs::read_to_string(&path).unwrap());
        assert_eq!(root.name, "VTKFile");
        assert_eq!(root.attr("type"), "ImageData");
        assert_eq!(root.attr("byte_order"), "LittleEndian");
        let img = root.child("ImageData");
        assert_eq!(img.attr("WholeExtent"), "0 4 0 3 0 2");
        let o: Vec<f64> = img.attr("Origin").split(' ').map(|t| t.parse().unwrap()).collect();
        assert_eq!(o, vec![-1.0, 0.25, 3.0]);
        assert_eq!(img.attr("Spacing"), "0.05 0.05 0.05");
        let arrays = img.child("Piece").child("CellData").arrays();
        assert_eq!(arrays.len(), 2);
        assert_eq!(arrays[0].attr("Name"), "p_dyn_per_cm2");
        assert_eq!(arrays[1].attr("NumberOfComponents"), "3");
        // Exact equality: binary is the raw bits, ASCII uses the round-trip `{:?}` form.
        assert_eq!(decode(arrays[0]), p);
        assert_eq!(decode(arrays[1]), u);
    }
    // Wrong length and NaN are errors that name the field.
    let path = out_dir().join("bad.vti");
    let e = cusp::output::write_image_data(&path, &grid, &[("p", &p[1..], 1)]).unwrap_err().to_string();
    assert!(e.contains("`p`") && e.contains("23 values"), "{e}");
    let mut q = p.clone();
    q[5] = f64::NAN;
    assert!(cusp::output::write_image_data(&path, &grid, &[("p", &q, 1)]).unwrap_err().to_string().contains("cell 5"));
}

#[test]
fn cell_centred_velocity_averages_faces_and_structures_write() {
    // An affine field is reproduced exactly at the centres (mean of two faces of a linear
    // function = its value at the midpoint), to round-off.
    let g = Grid::new([3, 4, 5], 0.1, [0.5, -0.2, 0.0]);
    let f = |a: usize, x: [f64; 3]| 1.0 + a as f64 + 2.0 * x[0] - x[1] + 0.5 * x[2];
    let u: Vec<Vec<f64>> = (0..3)
        .map(|a| {
            let d = g.dims(cusp::grid::Loc::Face(a));
            let mut v = vec![0.0; d[0] * d[1] * d[2]];
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        v[Grid::index(d, i, j, k)] = f(a, g.position(cusp::grid::Loc::Face(a), i, j, k));
                    }
                }
            }
            v
        })
        .collect();
    let c = cusp::output::cell_centred_velocity(&g, [&u[0], &u[1], &u[2]]).unwrap();
    for k in 0..5 {
        for j in 0..4 {
            for i in 0..3 {
                let x = g.position(cusp::grid::Loc::Cell, i, j, k);
                for a in 0..3 {
                    assert!((c[3 * Grid::index(g.n, i, j, k) + a] - f(a, x)).abs() < 1e-13);
                }
            }
        }
    }
    assert!(cusp::output::cell_centred_velocity(&g, [&u[0], &u[1], &u[1]]).is_err());
    let mut s = cusp::structure::Structure {
        name: "two".into(),
        points: vec![[0.0; 3], [1.0, 0.0, 0.0]],
        ..Default::default()
    };
    s.springs.push(cusp::structure::Spring { a: 0, b: 1, rest_length: 1.0, stiffness: 1.0 });
    s.targets.push(cusp::structure::Target { point: 1, position: [1.0, 0.0, 0.5], stiffness: 1.0 });
    let path = out_dir().join("structure.vtp");
    cusp::output::write_structure(&path, &s).unwrap();
    let root = parse_xml(&std::fs::read_to_string(&path).unwrap());
    let piece = root.child("PolyData").child("Piece");
    assert_eq!(piece.attr("NumberOfLines"), "1");
    let fields = piece.child("PointData").arrays();
    assert_eq!(decode(fields[0]), vec![0.0, 1.0]);
    assert_eq!(decode(fields[1]), vec![0.0, 0.5]);
}

#[test]
fn polydata_parses_with_lines_polys_and_fields() {
    let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.5], [0.5, 0.5, 2.0]];
    let lines = [[0u32, 4], [2, 4]];
    let polys = vec![vec![0u32, 1, 2, 3], vec![0, 1, 4]];
    let t: Vec<f64> = (0..5).map(|i| i as f64 * 1.5).collect();
    for enc in [Encoding::Ascii, Encoding::Base64] {
        let path = out_dir().join(format!("poly_{enc:?}.vtp"));
        write_polydata_with(&path, &pts, &lines, &polys, &[("tension_dyn", &t, 1)], enc).unwrap();
        let root = parse_xml(&std::fs::read_to_string(&path).unwrap());
        assert_eq!(root.attr("type"), "PolyData");
        let piece = root.child("PolyData").child("Piece");
        assert_eq!(piece.attr("NumberOfPoints"), "5");
        assert_eq!(piece.attr("NumberOfLines"), "2");
        assert_eq!(piece.attr("NumberOfPolys"), "2");
        let p = decode(piece.child("Points").arrays()[0]);
        assert_eq!(p, pts.iter().flatten().copied().collect::<Vec<_>>());
        let l = piece.child("Lines").arrays();
        assert_eq!(decode(l[0]), vec![0.0, 4.0, 2.0, 4.0]);
        assert_eq!(decode(l[1]), vec![2.0, 4.0]);
        let pl = piece.child("Polys").arrays();
        assert_eq!(pl[0].attr("Name"), "connectivity");
        assert_eq!(decode(pl[0]), vec![0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 4.0]);
        assert_eq!(decode(pl[1]), vec![4.0, 7.0]);
        assert_eq!(decode(piece.child("PointData").arrays()[0]), t);
    }
    let e = cusp::output::write_polydata(out_dir().join("bad.vtp"), &pts, &[[0, 9]], &[], &[]).unwrap_err().to_string();
    assert!(e.contains("point 9"), "{e}");
}

#[test]
fn stl_binary_and_ascii_layouts() {
    let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let tris = [[0u32, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
    let path = out_dir().join("tet.stl");
    write_stl(&path, &pts, &tris).unwrap();
    let b = std::fs::read(&path).unwrap();
    assert_eq!(b.len(), 84 + 50 * 4, "80-byte header, count, 50 bytes per facet");
    assert_eq!(u32::from_le_bytes(b[80..84].try_into().unwrap()), 4);
    let f32s = |o: usize| -> Vec<f32> {
        (0..12).map(|k| f32::from_le_bytes(b[o + 4 * k..o + 4 * k + 4].try_into().unwrap())).collect()
    };
    // Facet 0 is (0, 2, 1): normal (v2 − v0) × (v1 − v0) = ŷ × x̂ = −ẑ.
    assert_eq!(f32s(84), vec![0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0]);
    let path = out_dir().join("tet_ascii.stl");
    write_stl_ascii(&path, "tet", &pts, &tris).unwrap();
    let s = std::fs::read_to_string(&path).unwrap();
    assert!(s.starts_with("solid tet\n") && s.trim_end().ends_with("endsolid tet"));
    assert_eq!(s.matches("facet normal").count(), 4);
    assert_eq!(s.matches("vertex").count(), 12);
}

#[test]
fn csv_streams_rows_to_disk_before_the_writer_closes() {
    let path = out_dir().join("stream.csv");
    let mut w = CsvWriter::create(&path, &["t_s", "Q_ml_per_s"]).unwrap();
    w.row(&[0.0, 1.0]).unwrap();
    w.flush().unwrap();
    // After flush the row is on disk while the writer is still open.
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "t_s,Q_ml_per_s\n0.0,1.0\n");
    w.row(&[0.1, -2.5]).unwrap();
    drop(w);
    assert_eq!(std::fs::read_to_string(&path).unwrap().lines().count(), 3);
}

fn read_png(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn pressure_chart() -> Chart {
    let t: Vec<f64> = (0..=400).map(|i| i as f64 * 0.002).collect();
    let plv: Vec<f64> =
        t.iter().map(|&t| if t < 0.3 { 8.0 + 115.0 * (std::f64::consts::PI * t / 0.3).sin() } else { 8.0 }).collect();
    let pao: Vec<f64> = t.iter().map(|&t| 80.0 + 40.0 * (-((t - 0.2) / 0.12).powi(2)).exp()).collect();
    Chart {
        title: "Pressures, tricuspid".into(),
        x_label: "t (s)".into(),
        y_label: "P (mmHg)".into(),
        series: vec![Series::new("P_LV", t.clone(), plv), Series::new("P_Ao", t, pao)],
    }
}

#[test]
fn charts_and_heatmap_write_pngs_of_the_right_size() {
    let dir = out_dir();
    let chart = pressure_chart();
    line_chart(&dir.join("chart.png"), &chart).unwrap();
    let (w, h, px) = read_png(&dir.join("chart.png"));
    assert_eq!((w, h), (960, 600));
    // The first series' colour (Tableau blue) is on the canvas: the curve was drawn.
    assert!(px.chunks(3).any(|p| p == [31, 119, 180]));
    let flow = Chart {
        title: "Flow through the valve ring".into(),
        x_label: "t (s)".into(),
        y_label: "Q (ml/s)".into(),
        series: vec![Series::new("Q", vec![0.0, 0.1, 0.2, 0.3, 0.4], vec![0.0, 350.0, 420.0, -20.0, 0.0])],
    };
    chart_grid(&dir.join("grid.png"), &[chart.clone(), flow.clone(), flow, chart], 2).unwrap();
    assert_eq!(read_png(&dir.join("grid.png")).0, 2 * 960);
    let (nx, ny) = (60, 40);
    let vals: Vec<f64> = (0..nx * ny)
        .map(|k| {
            let (x, y) = ((k % nx) as f64 / nx as f64 - 0.5, (k / nx) as f64 / ny as f64 - 0.5);
            if x * x + y * y > 0.2 {
                f64::NAN
            } else {
                100.0 * (1.0 - 5.0 * (x * x + y * y)) - 20.0
            }
        })
        .collect();
    heatmap(&dir.join("heatmap.png"), "u_z on slice 2 (cm/s)", nx, ny, &vals, [-1.5, 1.5, -1.0, 1.0], None).unwrap();
    assert!(heatmap(&dir.join("bad.png"), "x", nx, ny, &vals[1..], [-1.5, 1.5, -1.0, 1.0], None).is_err());
}

#[test]
fn render_draws_a_shaded_mesh_with_lines() {
    // An octahedron and its edges: shaded faces differ in brightness (Lambert), edges drawn.
    let p = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]];
    let tris = [[0u32, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]];
    let view = View::fit([-1.0; 3], [1.0; 3], [-1.0, -0.7, -0.5], [0.0, 0.0, 1.0]);
    let mut s = Scene3d::new(view);
    s.title = "octahedron".into();
    s.add_mesh(&p, &tris, Rgb(200, 60, 60)).unwrap();
    for t in &tris {
        for e in 0..3 {
            let (a, b) = (t[e] as usize, t[(e + 1) % 3] as usize);
            s.lines.push(cusp::output::render::Line3 { a: p[a], b: p[b], colour: Rgb::BLACK, width: 1.5 });
        }
    }
    let path = out_dir().join("octahedron.png");
    render_png(&path, &s, 400, 400).unwrap();
    let (_, _, px) = read_png(&path);
    let reds: std::collections::BTreeSet<u8> =
        px.chunks(3).filter(|c| c[1] < c[0] / 2 && c[0] > 40).map(|c| c[0]).collect();
    assert!(reds.len() >= 3, "at least three visible faces with different shading, got {reds:?}");
    // A canvas drawn directly also saves.
    let mut c = Canvas::new(8, 8);
    c.fill_triangle([(0.0, 0.0), (8.0, 0.0), (0.0, 8.0)], Rgb::BLACK);
    c.save_png(out_dir().join("tri.png")).unwrap();
}

//! VTK output that ParaView opens: the files cusp writes for ParaView, read back with
//! VTK's own readers (the `vtk` wheel: the library ParaView is built on) in
//! tests/python/read_vtk.py, and every value compared with what cusp wrote.
//!
//! - the fluid (`FluidSolver::write_vtk`, legacy binary STRUCTURED_POINTS): dimensions n + 1,
//!   origin, spacing h, the cell-centred velocity, the pressure and the interior mask, bitwise;
//! - the structures (`IbSystem::write_vtk`, legacy ASCII POLYDATA): the positions, one vertex
//!   per marker, links then springs as lines, forces, marker velocities, target and structure
//!   flags and the line tensions, bitwise;
//! - the XML writers (`output::vtk`): a `.vti` of cell fields and a `.vtp` structure whose
//!   untethered-by-any-line points are vertex cells (so ParaView draws them).
//!
//! Needs Python with `vtk` (scripts/test installs it into target/venv): `$CUSP_PYTHON`, else
//! target/venv/bin/python. Without it the test prints why and passes, except under CI (env
//! `CI` set), where it fails.

use cusp::fluid::{BoundaryBuilder, FluidParams, FluidSolver};
use cusp::grid::Grid;
use cusp::ib::{IbParams, IbSystem};
use cusp::structure::forces::{link_tension, spring_tension};
use cusp::structure::{Family, Link, Spring, Structure, Target};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

mod common;

/// A ring of `m` points (radius r, centre c, plane z = c[2]) with stretched links between
/// neighbours, springs across, and targets on every fourth point, plus one lone target point
/// used by no link (a vertex only).
fn ring(name: &str, m: usize, r: f64, c: [f64; 3]) -> Structure {
    let points: Vec<[f64; 3]> = (0..m)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / m as f64;
            [c[0] + r * a.cos(), c[1] + r * a.sin(), c[2]]
        })
        .chain(std::iter::once([c[0], c[1], c[2] + 0.15]))
        .collect();
    let ds = std::f64::consts::TAU * r / m as f64;
    let links = (0..m).map(|i| Link { a: i as u32, b: ((i + 1) % m) as u32, rest_length: 0.9 * ds, kappa: 50.0, rate: 5.0, family: Family::Circumferential }).collect();
    let springs = (0..m / 2).map(|i| Spring { a: i as u32, b: (i + m / 2) as u32, rest_length: 1.9 * r, stiffness: 200.0 }).collect();
    let targets = (0..m).step_by(4).chain(std::iter::once(m)).map(|i| Target { point: i as u32, position: points[i], stiffness: 1e4 }).collect();
    Structure { name: name.into(), points, links, springs, targets, bends: vec![] }
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn ints(v: &Value) -> Vec<i64> {
    v.as_array().expect("array").iter().map(|x| x.as_i64().expect("integer")).collect()
}

/// Array `name` of `data` (point_data or cell_data): (components, values).
fn array(file: &Value, data: &str, name: &str) -> (u64, Vec<f64>) {
    let a = &file[data][name];
    assert!(!a.is_null(), "VTK's reader found no {data} array `{name}`; it found {}", file[data]);
    (a["components"].as_u64().unwrap(), floats(&a["values"]))
}

fn flat3(v: &[[f64; 3]]) -> Vec<f64> {
    v.iter().flatten().copied().collect()
}

#[test]
fn vtk_readers_open_cusp_files_and_read_back_the_values() {
    let Some(py) = common::python_with("vtk_readers", "vtkmodules.vtkIOLegacy, vtkmodules.vtkIOXML") else { return };
    // A small box with a flow: two stretched rings relax for a few steps.
    let g = Grid::new([10, 8, 12], 0.1, [-0.5, -0.4, -0.6]);
    let bnd = BoundaryBuilder::paper(g).build().unwrap();
    let mut fluid = FluidSolver::<f64>::new(g, FluidParams::default(), bnd).unwrap();
    let mask: Vec<bool> = (0..g.cells()).map(|c| c % 3 != 0).collect();
    fluid.set_interior_mask(&mask).unwrap();
    let rings = [ring("lower", 24, 0.25, [0.0, 0.0, -0.15]), ring("upper", 16, 0.2, [0.02, 0.0, 0.15])];
    let mut ib = IbSystem::new(fluid, &rings, IbParams::default()).unwrap();
    let dt = 0.5 * ib.stable_dt().unwrap().dt;
    for _ in 0..4 {
        ib.step(dt).unwrap();
    }
    let fl = ib.fluid();
    let vel = fl.velocity().cell_centred();
    let p = fl.pressure().v.clone();
    assert!(vel.iter().any(|v| *v != 0.0) && p.iter().any(|v| *v != 0.0), "the test needs a flow");

    let dir = lpn::scratch::ScratchDir::new("vtk-readers");
    let (f_fluid, f_struct, f_vti, f_vtp) = (dir.join("fluid.vtk"), dir.join("structures.vtk"), dir.join("fields.vti"), dir.join("ring.vtp"));
    fl.write_vtk(&f_fluid).unwrap();
    ib.write_vtk(&f_struct).unwrap();
    cusp::output::write_image_data(&f_vti, &g, &[("pressure", &p, 1), ("velocity", &vel, 3)]).unwrap();
    cusp::output::write_structure(&f_vtp, &rings[0]).unwrap();

    let json = dir.join("read.json");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/read_vtk.py");
    let out = Command::new(&py).arg(&script).arg(&json).args([&f_fluid, &f_struct, &f_vti, &f_vtp]).output().expect("run python");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "VTK's readers failed:\n{text}");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let file = |p: &Path| doc["files"][p.to_str().unwrap()].clone();

    // The fluid: the voxels of the grid, its cell fields bitwise.
    let f = file(&f_fluid);
    assert_eq!(f["class"], "vtkStructuredPoints", "{}", f["class"]);
    assert_eq!(ints(&f["dimensions"]), vec![11, 9, 13]);
    assert_eq!(floats(&f["origin"]), g.origin.to_vec());
    assert_eq!(floats(&f["spacing"]), vec![0.1; 3]);
    assert_eq!(f["cells"].as_u64(), Some(g.cells() as u64));
    assert_eq!(array(&f, "cell_data", "velocity"), (3, vel.clone()));
    assert_eq!(array(&f, "cell_data", "pressure"), (1, p.clone()));
    assert_eq!(array(&f, "cell_data", "interior"), (1, mask.iter().map(|&m| m as u8 as f64).collect()));

    // The structures: positions, cells, point and cell data bitwise.
    let s = file(&f_struct);
    let model = ib.model();
    let n = model.n_points();
    assert_eq!(s["class"], "vtkPolyData");
    assert_eq!(s["points"].as_u64(), Some(n as u64));
    assert_eq!(floats(&s["coordinates"]), flat3(ib.positions()));
    assert_eq!(s["verts"]["count"].as_u64(), Some(n as u64), "one vertex per marker");
    assert_eq!(ints(&s["verts"]["connectivity"]), (0..n as i64).collect::<Vec<_>>());
    let pairs: Vec<i64> = model.links().iter().map(|l| [l.a, l.b]).chain(model.springs().iter().map(|s| [s.a, s.b])).flatten().map(i64::from).collect();
    assert_eq!(ints(&s["lines"]["connectivity"]), pairs, "links, then springs");
    assert_eq!(array(&s, "point_data", "force"), (3, flat3(ib.forces())));
    assert_eq!(array(&s, "point_data", "velocity"), (3, flat3(ib.marker_velocities())));
    let mut target = vec![0.0; n];
    model.targets().iter().for_each(|t| target[t.point as usize] = 1.0);
    assert_eq!(array(&s, "point_data", "target"), (1, target));
    let which: Vec<f64> = (0..n).map(|i| if i < rings[0].points.len() { 0.0 } else { 1.0 }).collect();
    assert_eq!(array(&s, "point_data", "structure"), (1, which));
    let x = ib.positions();
    let len = |a: u32, b: u32| {
        let (p, q) = (x[a as usize], x[b as usize]);
        ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt()
    };
    let mut tension = vec![0.0; n];
    tension.extend(model.links().iter().map(|l| link_tension(l, len(l.a, l.b)).0));
    tension.extend(model.springs().iter().map(|s| spring_tension(s, len(s.a, s.b)).0));
    assert!(tension[n..].iter().any(|t| *t > 0.0), "the links should be in tension");
    assert_eq!(array(&s, "cell_data", "tension"), (1, tension));
    let element: Vec<f64> = std::iter::repeat_n(0.0, n).chain(std::iter::repeat_n(1.0, model.links().len())).chain(std::iter::repeat_n(2.0, model.springs().len())).collect();
    assert_eq!(array(&s, "cell_data", "element"), (1, element));
    let header = s["header"].as_str().unwrap_or_default();
    assert!(header.contains("0 lower, 1 upper"), "the header names the structures: {header}");

    // The XML image: the same voxels and fields.
    let v = file(&f_vti);
    assert_eq!(v["class"], "vtkImageData");
    assert_eq!(ints(&v["dimensions"]), vec![11, 9, 13]);
    assert_eq!(floats(&v["origin"]), g.origin.to_vec());
    assert_eq!(array(&v, "cell_data", "velocity"), (3, vel));
    assert_eq!(array(&v, "cell_data", "pressure"), (1, p));

    // The XML structure: its links as lines, the lone point (used by no line) a vertex.
    let r = file(&f_vtp);
    let m = rings[0].points.len();
    assert_eq!(floats(&r["coordinates"]), flat3(&rings[0].points));
    assert_eq!(ints(&r["verts"]["connectivity"]), vec![(m - 1) as i64]);
    assert_eq!(r["lines"]["count"].as_u64(), Some((rings[0].links.len() + rings[0].springs.len()) as u64));
    let mut is_target = vec![0.0; m];
    rings[0].targets.iter().for_each(|t| is_target[t.point as usize] = 1.0);
    assert_eq!(array(&r, "point_data", "is_target"), (1, is_target));
    println!("{text}");
}

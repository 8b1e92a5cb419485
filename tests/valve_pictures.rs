//! Pictures of the four valves, each open (the FSI initial state) and closed under
//! 60 mmHg (the tricuspid design, and each bicuspid valve loaded through its material).
//!
//! `pictures_render` (default run) draws a coarse valve and checks the image shows it.
//! The committed pictures docs/img/valve_*.png come from the ignored test:
//!
//! ```text
//! cargo test --no-default-features --test valve_pictures -- --ignored --nocapture
//! ```

use cusp::output::{Canvas, Rgb, Scene3d, View};
use cusp::valve::skeleton::Lattice;
use cusp::valve::*;

/// LC red, NC grey, RC blue (leaflets 0, 1, 2 in the valve frame).
const CUSP_COLOUR: [Rgb; 3] = [Rgb(205, 70, 60), Rgb(150, 150, 150), Rgb(60, 110, 205)];

fn scene(lat: &Lattice, x: &[[f64; 3]], direction: [f64; 3], up: [f64; 3], title: &str) -> Scene3d {
    let lo = [-1.3, -1.3, -0.05];
    let hi = [1.3, 1.3, 1.8];
    let mut s = Scene3d::new(View::fit(lo, hi, direction, up));
    s.title = title.to_string();
    for (m, t) in pictures::triangles_by_leaflet(lat).iter().enumerate() {
        s.add_mesh(x, t, CUSP_COLOUR[m]).unwrap();
    }
    // annulus and commissure posts in black
    let seg = |s: &mut Scene3d, a: usize, b: usize| {
        s.lines.push(cusp::output::render::Line3 { a: x[a], b: x[b], colour: Rgb::BLACK, width: 1.5 });
    };
    for j in 0..lat.n {
        seg(&mut s, lat.idx(j, 0), lat.idx(lat.jp(j), 0));
    }
    for m in 0..3 {
        for k in 0..lat.kmax - 1 {
            seg(&mut s, lat.idx(m * lat.n_each, k), lat.idx(m * lat.n_each, k + 1));
        }
    }
    s
}

/// Side view (from the NC side, slightly above) and the view from the aorta, side by side.
fn picture(lat: &Lattice, x: &[[f64; 3]], title: &str, px: usize) -> Canvas {
    let side = scene(lat, x, [1.0, 0.0, -0.45], [0.0, 0.0, 1.0], &format!("{title}: side"));
    let top = scene(lat, x, [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], &format!("{title}: from the aorta"));
    let a = cusp::output::render::render(&side, px, px).unwrap();
    let b = cusp::output::render::render(&top, px, px).unwrap();
    let mut c = Canvas::new(2 * px, px);
    for y in 0..px {
        for xx in 0..px {
            c.set(xx as i64, y as i64, a.get(xx, y).unwrap());
            c.set((px + xx) as i64, y as i64, b.get(xx, y).unwrap());
        }
    }
    c
}

fn coloured_pixels(c: &Canvas) -> usize {
    c.pixels().iter().filter(|p| p.0.abs_diff(p.2) > 60).count()
}

/// The renderer shows a valve: red (LC) and blue (RC) leaflets cover a good part of the image.
#[test]
fn pictures_render() {
    let v = build(&ValveSpec::new(Variant::FusedLcRc, 48)).unwrap();
    let c = picture(&v.lattice, &v.initial, "fused LC/RC", 160);
    let n = coloured_pixels(&c);
    // at least 5 % of the 2·160² pixels are leaflet (the valve fills ~30 % of each view)
    assert!(n > 2 * 160 * 160 / 20, "only {n} coloured pixels");
    let dir = std::env::temp_dir().join(format!("cusp_valve_png_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    c.save_png(dir.join("v.png")).unwrap();
    assert!(std::fs::metadata(dir.join("v.png")).unwrap().len() > 1000);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
#[ignore = "writes docs/img/valve_*.png; run with --ignored"]
fn write_docs_pictures() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let img = root.join("docs/img");
    std::fs::create_dir_all(&img).unwrap();
    let n = 96;
    let tri = build(&ValveSpec::new(Variant::Tricuspid, n)).unwrap();
    let lat = tri.lattice;
    picture(&lat, &tri.loaded, "tricuspid, closed (60 mmHg)", 360).save_png(img.join("valve_tricuspid_closed.png")).unwrap();
    picture(&lat, &tri.initial, "tricuspid, open", 360).save_png(img.join("valve_tricuspid_open.png")).unwrap();
    for (v, name) in [(Variant::FusedLcRc, "LC/RC"), (Variant::FusedRcNc, "RC/NC"), (Variant::FusedNcLc, "NC/LC")] {
        let b = build(&ValveSpec::new(v, n)).unwrap();
        let path = img.join(format!("valve_{}_open.png", v.name()));
        picture(&lat, &b.initial, &format!("bicuspid {name}, initial"), 360).save_png(&path).unwrap();
        println!("wrote {}", path.display());
        let (closed, _) = fusion::solve_closed(&b).unwrap();
        let path = img.join(format!("valve_{}_closed.png", v.name()));
        picture(&lat, &closed, &format!("bicuspid {name}, closed (60 mmHg)"), 360).save_png(&path).unwrap();
        println!("wrote {}", path.display());
    }
    // VTK of each, for ParaView (not committed)
    let out = std::env::temp_dir().join("cusp_valve_vtk");
    std::fs::create_dir_all(&out).unwrap();
    pictures::write_vtk(&out.join("valve_tricuspid_closed.vtk"), &lat, &tri.loaded, "tricuspid closed").unwrap();
    pictures::write_vtk(&out.join("valve_tricuspid_open.vtk"), &lat, &tri.initial, "tricuspid open").unwrap();
    println!("VTK in {}", out.display());
}

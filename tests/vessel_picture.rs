//! Pictures of the synthetic aorta: a shaded 3D view with the valve ring, commissure posts and
//! slices, and the cell mask on the mid-plane y = const. The default run writes them under
//! `$CARGO_TARGET_TMPDIR/vessel_picture/` (and checks they are made); the documentation copies
//! are regenerated with
//!
//!     cargo test --no-default-features --test vessel_picture -- --ignored
//!
//! which writes docs/img/aorta.png and docs/img/aorta_mask.png.

use std::path::{Path, PathBuf};

use cusp::output::plot::{heatmap_with, Heatmap};
use cusp::output::render::Line3;
use cusp::output::{render_png, write_polydata, Rgb, Scene3d, View};
use cusp::vessel::{Aorta, AortaParams, CellKind};

fn draw(dir: &Path, h: f64) {
    draw_view(dir, h, false);
    draw_view(dir, h, true);
}

fn draw_view(dir: &Path, h: f64, cutaway: bool) {
    std::fs::create_dir_all(dir).unwrap();
    let p = AortaParams::default();
    let g = Aorta::suggest_grid(&p, h).unwrap();
    let a = Aorta::new(&p, &g).unwrap();
    let s = a.surface(0.08);
    let o = g.origin;
    let e = g.extent();
    let hi = [o[0] + e[0], o[1] + e[1], o[2] + e[2]];
    let view = View::fit(o, hi, [0.35, 1.0, -0.25], [0.0, 0.0, 1.0]);
    let mut sc = Scene3d::new(view);
    sc.title = if cutaway {
        "cut open: valve ring and commissure posts (blue), slices S1-S5 (green)".into()
    } else {
        "synthetic aorta: LVOT, sinuses, STJ, ascending; inlet on x+, outlet on z+".into()
    };
    // Colour the wall by region along the centreline: LVOT, root (sinuses), ascending.
    let nt = s.loops[0].len();
    let (rings, _) = a.sampling(0.08);
    let s_stj = a.s_annulus + p.stj_height;
    let y_mid = o[1] + 0.5 * e[1];
    for t in &s.triangles {
        if cutaway && t.iter().all(|&i| s.points[i as usize][1] < y_mid) {
            continue;
        }
        let ring = (t[0] as usize) / nt;
        let sv = rings[ring.min(rings.len() - 1)];
        let c = if sv < p.inlet_extender_length || sv > a.centreline.length() - p.outlet_extender_length {
            Rgb(170, 170, 170)
        } else if sv < a.s_annulus {
            Rgb(200, 120, 110)
        } else if sv < s_stj {
            Rgb(230, 170, 90)
        } else {
            Rgb(215, 95, 90)
        };
        sc.triangles.push(cusp::output::render::Triangle3 { p: t.map(|i| s.points[i as usize]), colour: c });
    }
    // Box wireframe.
    let corner = |b: usize| {
        [
            if b & 1 == 0 { o[0] } else { hi[0] },
            if b & 2 == 0 { o[1] } else { hi[1] },
            if b & 4 == 0 { o[2] } else { hi[2] },
        ]
    };
    for b in 0..8usize {
        for bit in [1, 2, 4] {
            if b & bit == 0 {
                sc.lines.push(Line3 { a: corner(b), b: corner(b | bit), colour: Rgb(90, 90, 90), width: 1.0 });
            }
        }
    }
    // Centreline, valve ring and commissure posts (valve frame → box).
    let len = a.centreline.length();
    for i in 0..200 {
        let (s0, s1) = (len * i as f64 / 200.0, len * (i + 1) as f64 / 200.0);
        sc.lines.push(Line3 { a: a.centre(s0), b: a.centre(s1), colour: Rgb(30, 30, 30), width: 1.5 });
    }
    let pl = a.placement();
    for i in 0..96 {
        let (t0, t1) = (i as f64 * std::f64::consts::TAU / 96.0, (i + 1) as f64 * std::f64::consts::TAU / 96.0);
        sc.lines.push(Line3 {
            a: pl.apply([1.25 * t0.cos(), 1.25 * t0.sin(), 0.0]),
            b: pl.apply([1.25 * t1.cos(), 1.25 * t1.sin(), 0.0]),
            colour: Rgb(20, 60, 200),
            width: 2.5,
        });
    }
    for m in 0..3 {
        let th = m as f64 * std::f64::consts::TAU / 3.0;
        let (c, sn) = (th.cos(), th.sin());
        sc.lines.push(Line3 {
            a: pl.apply([1.25 * c, 1.25 * sn, 0.0]),
            b: pl.apply([1.25 * c, 1.25 * sn, 1.75]),
            colour: Rgb(20, 60, 200),
            width: 2.5,
        });
    }
    for sl in a.slices() {
        let n = sl.polygon.len();
        for i in 0..n {
            sc.lines.push(Line3 { a: sl.polygon[i], b: sl.polygon[(i + 1) % n], colour: Rgb(20, 140, 60), width: 2.0 });
        }
    }
    render_png(dir.join(if cutaway { "aorta_cutaway.png" } else { "aorta.png" }), &sc, 1000, 1100).unwrap();
    if cutaway {
        return;
    }
    write_polydata(
        dir.join("aorta_surface.vtp"),
        &s.points,
        &[],
        &s.triangles.iter().map(|t| t.to_vec()).collect::<Vec<_>>(),
        &[],
    )
    .unwrap();

    // The mask on the mid-plane through the centreline (y = box centre).
    let lumen = a.lumen().unwrap();
    let n = g.n;
    let j = n[1] / 2;
    let vals: Vec<f64> = (0..n[2])
        .flat_map(|k| (0..n[0]).map(move |i| (i, k)))
        .map(|(i, k)| match lumen.mask.at(i, j, k) {
            CellKind::Exterior => 0.0,
            CellKind::Wall => 1.0,
            CellKind::Interior => 2.0,
        })
        .collect();
    let title = format!("cell mask, mid-plane y = {:.2} cm, h = {h} cm", o[1] + (j as f64 + 0.5) * h);
    heatmap_with(
        &dir.join("aorta_mask.png"),
        &Heatmap {
            title: &title,
            x_label: "x (cm)",
            y_label: "z (cm)",
            value_label: "0 ext 1 wall 2 int",
            nx: n[0],
            ny: n[2],
            values: &vals,
            extent: [o[0], hi[0], o[2], hi[2]],
            range: Some([0.0, 2.0]),
        },
    )
    .unwrap();
}

#[test]
fn pictures_are_written() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("vessel_picture");
    draw(&dir, 0.2);
    // The ParaView set: surface, wall targets, mask, patches.
    let p = AortaParams::default();
    let a = Aorta::new(&p, &Aorta::suggest_grid(&p, 0.2).unwrap()).unwrap();
    let files = cusp::output::write_vessel(&dir, "aorta", &a.vessel().unwrap()).unwrap();
    assert_eq!(files.len(), 4);
    let mask = std::fs::read_to_string(dir.join("aorta_mask.vti")).unwrap();
    assert!(mask.contains("Name=\"kind\"") && mask.contains("RangeMax=\"2.0\""));
    for f in
        ["aorta.png", "aorta_cutaway.png", "aorta_mask.png", "aorta_surface.vtp", "aorta_wall.vtp", "aorta_patches.vtp"]
    {
        assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 1000, "{f} written");
    }
}

#[test]
#[ignore = "regenerates docs/img/aorta*.png"]
fn regenerate_docs_pictures() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/img");
    draw(&dir, 0.05);
    std::fs::remove_file(dir.join("aorta_surface.vtp")).ok();
}

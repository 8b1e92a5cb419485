//! Timings of the geometry, metrics and writers at the paper's resolution (Δx = 0.05 cm), side
//! by side in one run. Not part of the default suite:
//!
//!     cargo test --no-default-features --test output_bench -- --ignored --nocapture
//!
//! Figures go to BENCHMARKS.md, output, vessel and metrics.

use std::time::Instant;

use cusp::grid::Loc;
use cusp::metrics::{Slice, SliceSeries};
use cusp::output::vtk::write_image_data_with;
use cusp::output::{line_chart, Chart, Encoding, Series};
use cusp::vessel::{Aorta, AortaParams};

fn time<T>(what: &str, f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let r = f();
    let s = t.elapsed().as_secs_f64();
    println!("{what:<58} {s:>9.3} s");
    (r, s)
}

#[test]
#[ignore = "benchmark; run with --ignored --nocapture"]
fn geometry_metrics_and_writers_at_paper_resolution() {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("output_bench");
    std::fs::create_dir_all(&dir).unwrap();
    let p = AortaParams::default();
    for h in [0.1, 0.05] {
        let g = Aorta::suggest_grid(&p, h).unwrap();
        println!("--- h = {h} cm: {g}");
        let a = Aorta::new(&p, &g).unwrap();
        let (s, _) = time("surface at h/2", || a.surface(0.5 * h));
        println!("    {} vertices, {} triangles", s.points.len(), s.triangles.len());
        let (l, _) = time("lumen: wall marking + 26-connected fill + patches", || {
            cusp::vessel::lumen::build_lumen(&g, &s, 0, 1).unwrap()
        });
        println!("    {l}");
        let (w, _) = time("wall targets (layers at h/2)", || a.wall_structure());
        println!("    {} wall targets", w.targets.len());
        // A smooth divergence-free-looking field to integrate: a uniform jet along z.
        let u: Vec<Vec<f64>> =
            (0..3).map(|ax| vec![if ax == 2 { 100.0 } else { 10.0 }; g.len(Loc::Face(ax))]).collect();
        let slices: Vec<Slice> = a.slices().iter().map(|sp| Slice::from_spec(sp, 0.5 * h).unwrap()).collect();
        let npts: usize = slices.iter().map(|s| s.points.len()).sum();
        let (_, t) = time("five slices: integrate u (one output time)", || {
            let mut out = Vec::new();
            for s in &slices {
                let mut ser = SliceSeries::new(&s.name);
                ser.push(s.integrate(&g, [&u[0], &u[1], &u[2]], 0).unwrap());
                out.push(ser);
            }
            out
        });
        println!("    {npts} quadrature points, {:.1} ns per point", t / npts as f64 * 1e9);
        let n = g.cells();
        let pvals: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let uc: Vec<f64> = (0..3 * n).map(|i| (i as f64 * 0.1).cos()).collect();
        let fields = [("p_dyn_per_cm2", &pvals[..], 1), ("u_cm_per_s", &uc[..], 3)];
        let (_, tb) = time("VTI p + u, base64", || {
            write_image_data_with(dir.join("f_b64.vti"), &g, &fields, Encoding::Base64).unwrap()
        });
        let (_, ta) = time("VTI p + u, ASCII", || {
            write_image_data_with(dir.join("f_ascii.vti"), &g, &fields, Encoding::Ascii).unwrap()
        });
        let sb = std::fs::metadata(dir.join("f_b64.vti")).unwrap().len() as f64 / 1e6;
        let sa = std::fs::metadata(dir.join("f_ascii.vti")).unwrap().len() as f64 / 1e6;
        println!(
            "    base64 {sb:.1} MB ({:.0} MB/s), ASCII {sa:.1} MB ({:.0} MB/s); ASCII/base64 time ratio {:.2}",
            sb / tb,
            sa / ta,
            ta / tb
        );
    }
    let t: Vec<f64> = (0..=8000).map(|i| i as f64 * 1e-4).collect();
    let y: Vec<f64> = t.iter().map(|t| (t * 20.0).sin()).collect();
    let chart = Chart {
        title: "bench".into(),
        x_label: "t (s)".into(),
        y_label: "y".into(),
        series: vec![Series::new("a", t.clone(), y.clone()), Series::new("b", t, y.iter().map(|v| -v).collect())],
    };
    time("line chart, 2 series × 8001 points, 960×600 PNG", || line_chart(&dir.join("bench.png"), &chart).unwrap());
}

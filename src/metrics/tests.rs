//! Slice metrics against analytic fields. Plug, reversed and swirl fields are
//! affine, so trilinear interpolation reproduces them and the quadrature (exact for quadratics)
//! integrates them exactly: those checks hold to round-off. Poiseuille is quadratic in space:
//! its interpolation error is O(h²), asserted as an observed order.

use super::slice::{Slice, SliceSeries};
use super::{patch_flow, Faces};
use crate::geometry::cross;
use crate::grid::{Grid, Loc};

fn faces(grid: &Grid, f: impl Fn([f64; 3]) -> [f64; 3]) -> [Vec<f64>; 3] {
    [0, 1, 2].map(|a| {
        let d = grid.dims(Loc::Face(a));
        let mut v = vec![0.0; d[0] * d[1] * d[2]];
        for k in 0..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    v[Grid::index(d, i, j, k)] = f(grid.position(Loc::Face(a), i, j, k))[a];
                }
            }
        }
        v
    })
}

fn view(u: &[Vec<f64>; 3]) -> Faces<'_> {
    [&u[0], &u[1], &u[2]]
}

/// A tilted normal like the annulus's (40° from z toward −x, a little y).
fn normal() -> [f64; 3] {
    let n = [-0.644, 0.05, 0.765];
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) as f64;
    n.map(|c| c / l.sqrt())
}

const C: [f64; 3] = [0.03, -0.02, 0.01];

/// ∫_P |x − c|² dA for a polygon star-shaped about c: Σ over fan triangles (c, a, b) of
/// (area/6)(|a|² + |b|² + a·b) (exact).
fn polar_moment(s: &Slice) -> f64 {
    let n = s.polygon.len();
    let mut j = 0.0;
    for i in 0..n {
        let a = [0, 1, 2].map(|k| s.polygon[i][k] - s.centre[k]);
        let b = [0, 1, 2].map(|k| s.polygon[(i + 1) % n][k] - s.centre[k]);
        let x = cross(a, b);
        let area = 0.5 * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        let d = |p: [f64; 3], q: [f64; 3]| p[0] * q[0] + p[1] * q[1] + p[2] * q[2];
        j += area / 6.0 * (d(a, a) + d(b, b) + d(a, b));
    }
    j
}

#[test]
fn plug_and_reversed_flow_give_exact_indices() {
    let g = Grid::new([24, 24, 24], 0.125, [-1.5; 3]);
    let n = normal();
    let s = Slice::disk("disk", C, n, 1.0, 256, 0.5 * g.h).unwrap();
    // Quadrature weights sum to the polygon's area (round-off, ~1e-15 relative per weight).
    assert!((s.area() - s.polygon_area()).abs() < 1e-12 * s.area(), "{} vs {}", s.area(), s.polygon_area());
    let u_plug = 80.0;
    let fwd = faces(&g, |_| n.map(|c| u_plug * c));
    let back = faces(&g, |_| n.map(|c| -u_plug * c));
    let mut series = SliceSeries::new("disk");
    series.push(s.integrate(&g, view(&fwd), 0).unwrap());
    series.push(s.integrate(&g, view(&back), 1_000_000).unwrap());
    let m = series.metrics().unwrap();
    // Round-off tolerances: sums of ~2·10⁴ terms of order 1, relative ε·√N ≈ 1e-14.
    assert!((m.u_t - u_plug).abs() < 1e-11 * u_plug, "U_T = {}", m.u_t);
    assert_eq!(m.t_ns_of_u_t, 0);
    let (_, i1, i2, ir, mean) = m.rows[0];
    assert!((i1 - 1.0).abs() < 1e-13 && i2 < 1e-7 && ir == 0.0 && (mean - u_plug).abs() < 1e-11 * u_plug);
    let (_, i1, i2, ir, mean) = m.rows[1];
    assert!(
        (i1 - 1.0).abs() < 1e-13 && i2 < 1e-7 && (ir - 1.0).abs() < 1e-14 && (mean + u_plug).abs() < 1e-11 * u_plug
    );
    // With reverse flow only, I1 and I2 are undefined: a typed error, not NaN.
    let mut only_back = SliceSeries::new("disk");
    only_back.push(s.integrate(&g, view(&back), 0).unwrap());
    assert!(only_back.metrics().unwrap_err().to_string().contains("no forward flow"));
}

#[test]
fn swirl_gives_the_exact_secondary_flow_index() {
    // u = U n + ω n × (x − c): axial plug plus solid-body rotation about the slice axis.
    // I1 = 1, IR = 0, I2 = ω √(J/A) / U with J the polygon's polar moment about c.
    let g = Grid::new([24, 24, 24], 0.125, [-1.5; 3]);
    let n = normal();
    let (u0, omega) = (50.0, 30.0);
    let f = faces(&g, |x| {
        let r = [x[0] - C[0], x[1] - C[1], x[2] - C[2]];
        let w = cross(n, r);
        [0, 1, 2].map(|k| u0 * n[k] + omega * w[k])
    });
    for spacing in [0.0625, 0.04] {
        let s = Slice::disk("disk", C, n, 1.0, 200, spacing).unwrap();
        let mut series = SliceSeries::new("disk");
        series.push(s.integrate(&g, view(&f), 0).unwrap());
        let m = series.metrics().unwrap();
        let (_, i1, i2, ir, _) = m.rows[0];
        let exact = omega * (polar_moment(&s) / s.area()).sqrt() / u0;
        // Round-off: the field is affine (interpolation exact) and |u_t|² quadratic
        // (quadrature exact).
        assert!((i1 - 1.0).abs() < 1e-12, "I1 = {i1}");
        assert!((i2 - exact).abs() < 1e-12 * exact, "I2 = {i2}, exact {exact}");
        assert_eq!(ir, 0.0);
        // And the polygon's I2 is the disk's ω R/√2 /U up to the 200-gon's moment deficit
        // (relative ≈ (2π/N)²/3 ≈ 3e-4).
        assert!((i2 - omega / 2f64.sqrt() / u0).abs() < 3e-4 * i2);
    }
}

#[test]
fn poiseuille_indices_converge_at_second_order() {
    // u = 2U(1 − ρ²/R²) n, ρ the distance from the axis through c along n. Disk analytic:
    // mean U, so U_T = U and I1 = (∫4(1 − ρ²)² dA/A)^{1/2} = 2/√3; I2 = 0; IR = 0.
    let n = normal();
    let (u0, r) = (60.0, 1.0);
    let field = |x: [f64; 3]| {
        let d = [x[0] - C[0], x[1] - C[1], x[2] - C[2]];
        let along = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
        let rho2 = d.iter().map(|c| c * c).sum::<f64>() - along * along;
        let s = 2.0 * u0 * (1.0 - rho2 / (r * r));
        n.map(|c| s * c)
    };
    let analytic = 2.0 / 3f64.sqrt();
    let mut errs = Vec::new();
    for m in [16usize, 32, 64] {
        let h = 3.0 / m as f64;
        let g = Grid::new([m, m, m], h, [-1.5; 3]);
        let f = faces(&g, field);
        let s = Slice::disk("disk", C, n, r, 512, 0.5 * h).unwrap();
        let mut interp = SliceSeries::new("interpolated");
        interp.push(s.integrate(&g, view(&f), 0).unwrap());
        let i1 = interp.metrics().unwrap().rows[0].1;
        // The same quadrature on the exact field: isolates the interpolation error.
        let (mut q, mut m2, mut a) = (0.0, 0.0, 0.0);
        for (x, w) in s.points.iter().zip(&s.weights) {
            let v = field(*x);
            let un = v[0] * n[0] + v[1] * n[1] + v[2] * n[2];
            q += w * un;
            m2 += w * un * un;
            a += w;
        }
        let ut = q / a;
        let i1_exact_field = (m2 / (ut * ut * a)).sqrt();
        // Quadrature of the exact field vs the disk: the 512-gon's deficit (≈ 1e-5) plus the
        // O(δ³) quadrature error at the boundary pieces; 1e-4 covers both at δ ≤ 0.094 cm.
        assert!((i1_exact_field - analytic).abs() < 1e-4, "δ = {}: I1 = {i1_exact_field} vs {analytic}", 0.5 * h);
        errs.push((i1 - i1_exact_field).abs());
    }
    // A picture of the finest field on the slice (for a person; the values are checked).
    let g = Grid::new([64, 64, 64], 3.0 / 64.0, [-1.5; 3]);
    let f = faces(&g, field);
    let s = Slice::disk("disk", C, n, r, 512, 0.5 * g.h).unwrap();
    let img = s.raster(&g, view(&f), 80).unwrap();
    let centre = img.values[img.nx / 2 + img.nx * (img.ny / 2)];
    // The pixel nearest the axis: 2U(1 − ρ²) with ρ ≤ one pixel diagonal (≈ 0.018 cm), plus the
    // O(h²) interpolation error ≈ 2U·h²/4 ≈ 0.07 cm/s.
    assert!((centre - 2.0 * u0).abs() < 0.2, "centre {centre}");
    assert!(img.values[0].is_nan(), "corner outside the disk is masked");
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target").join("metrics-test");
    std::fs::create_dir_all(&dir).unwrap();
    crate::output::heatmap(
        &dir.join("poiseuille_slice.png"),
        "Poiseuille u.n (cm/s)",
        img.nx,
        img.ny,
        &img.values,
        img.extent,
        None,
    )
    .unwrap();
    let o1 = (errs[0] / errs[1]).log2();
    let o2 = (errs[1] / errs[2]).log2();
    println!("Poiseuille I1 interpolation errors {errs:?}, observed orders {o1:.3}, {o2:.3}");
    // Trilinear interpolation of a quadratic: second order.
    assert!(o1 > 1.8 && o2 > 1.8, "observed orders {o1:.3}, {o2:.3} (errors {errs:?})");
}

#[test]
fn patch_flow_sums_face_velocities() {
    let g = Grid::new([4, 5, 6], 0.1, [0.0; 3]);
    let f = faces(&g, |_| [1.0, 2.0, 3.0]);
    let faces_top: Vec<[usize; 3]> = (0..5).flat_map(|j| (0..4).map(move |i| [i, j, 6])).collect();
    // 20 faces × 0.01 cm² × 3 cm/s out of the top = 0.6 ml/s (round-off).
    assert!((patch_flow(&g, &f[2], 2, true, &faces_top).unwrap() - 0.6).abs() < 1e-14);
    let faces_in: Vec<[usize; 3]> = (0..6).flat_map(|k| (0..5).map(move |j| [0, j, k])).collect();
    // Into the box through x−: outward flux −(30 × 0.01 × 1).
    assert!((patch_flow(&g, &f[0], 0, false, &faces_in).unwrap() + 0.3).abs() < 1e-14);
}

#[test]
fn aorta_slices_have_the_lumen_areas() {
    let p = crate::vessel::AortaParams::default();
    let g = crate::vessel::Aorta::suggest_grid(&p, 0.2).unwrap();
    let a = crate::vessel::Aorta::new(&p, &g).unwrap();
    let sl = a.slices();
    let s1 = Slice::from_spec(&sl[0], 0.1).unwrap();
    // S1 is the annulus wall circle r = 1.25 + 0.1 cm, a 256-gon: area deficit ≈ (2π/256)²/6.
    let disk = std::f64::consts::PI * 1.35f64.powi(2);
    assert!((s1.area() - disk).abs() < 2e-4 * disk, "{} vs {disk}", s1.area());
    // The velocity field must cover the slice: a uniform field along the S1 normal.
    let f = faces(&g, |_| sl[0].normal.map(|c| 10.0 * c));
    let r = s1.integrate(&g, view(&f), 0).unwrap();
    assert!((r.flow - 10.0 * r.area).abs() < 1e-10 * r.flow);
    // The valve ring: a 256-gon of radius 1.25 in the annulus plane; a uniform flow along the
    // valve axis gives Q = U·A; probes lie inside the box.
    let ring = Slice::valve_ring(&a.placement(), 1.25, 0.1).unwrap();
    let ring_disk = std::f64::consts::PI * 1.25f64.powi(2);
    assert!((ring.area() - ring_disk).abs() < 2e-4 * ring_disk);
    let r = ring.integrate(&g, view(&f), 0).unwrap();
    assert!((r.flow - 10.0 * ring.area()).abs() < 1e-10 * r.flow);
    let p = vec![1.0; g.cells()];
    for (_, x) in a.probes() {
        assert_eq!(super::pressure_at(&g, &p, x).unwrap(), 1.0);
    }
}

/// The jet side and the swirl on an analytic off-centre jet, both senses of rotation:
/// u = n (U₀ + β (x − c)·d) + ω n × (x − c), d = cos θ g + sin θ (n × g). Affine, so the grid
/// interpolation is exact; the centroid's integrand is quadratic, so the quadrature is exact,
/// and the regular polygon's second-moment tensor is isotropic: the centroid lies exactly along
/// d at |c| = β J /(2 U₀ A) (J the polar moment), the angle is θ and the swirl ω, to round-off.
#[test]
fn an_off_centre_jet_gives_its_side_and_its_sense_of_rotation() {
    let grid = Grid::new([24, 24, 24], 0.125, [-1.5; 3]);
    let n = normal();
    // The greater curvature: any direction with a component in the plane (here +x, projected).
    let greater = [1.0, 0.0, 0.0];
    let gp = {
        let d = greater[0] * n[0];
        let v = [1.0 - d * n[0], -d * n[1], -d * n[2]];
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|c| c / l)
    };
    let side = cross(n, gp);
    let s = Slice::disk("S3", C, n, 1.0, 256, 0.0625).unwrap();
    let (u0, beta) = (100.0, 40.0);
    for theta in [0.0f64, 60.0, 135.0, -100.0, 179.0] {
        for omega in [3.0, -7.5] {
            let t = theta.to_radians();
            let d = [0, 1, 2].map(|k| t.cos() * gp[k] + t.sin() * side[k]);
            let f = faces(&grid, |x| {
                let r = [x[0] - C[0], x[1] - C[1], x[2] - C[2]];
                let w = cross(n, r);
                let a = u0 + beta * (r[0] * d[0] + r[1] * d[1] + r[2] * d[2]);
                [0, 1, 2].map(|k| a * n[k] + omega * w[k])
            });
            let j = s.jet(&grid, view(&f), greater, 7).unwrap();
            assert!((j.angle_deg() - theta).abs() < 1e-9, "θ = {theta}: angle {}", j.angle_deg());
            assert!((j.swirl_1_s - omega).abs() < 1e-12 * omega.abs(), "ω = {omega}: swirl {}", j.swirl_1_s);
            let offset = beta * polar_moment(&s) / (2.0 * u0 * s.area());
            assert!((j.centroid_offset_cm() - offset).abs() < 1e-12, "offset {} against {offset}", j.centroid_offset_cm());
        }
    }
    // A greater-curvature direction along the normal names what is wrong.
    let f = faces(&grid, |_| [0.0, 0.0, 1.0]);
    let e = s.jet(&grid, view(&f), n, 0).unwrap_err();
    assert!(e.to_string().contains("no component in the slice plane"), "{e}");
    // No forward flow: no side (NaN), the swirl still defined.
    let f = faces(&grid, |_| n.map(|c| -c));
    let j = s.jet(&grid, view(&f), greater, 0).unwrap();
    assert!(j.angle_deg().is_nan() && j.forward_flow == 0.0 && j.swirl_1_s.abs() < 1e-12);
}

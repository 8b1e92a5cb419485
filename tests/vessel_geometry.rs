//! The synthetic aorta: the surface is a watertight tube open at exactly the
//! inlet and outlet loops, which lie on the x+ and z+ box faces; the flood fill finds the lumen
//! without leaking to the box; the interior agrees with the analytic shape; the valve placement
//! puts the commissures where the sinus bulges vanish.

use cusp::grid::Grid;
use cusp::vessel::lumen::build_lumen;
use cusp::vessel::{Aorta, AortaParams, CellKind, Surface, WallModel};

/// Coarse enough for a fast test (h = 0.2 cm: about 35 × 22 × 55 cells), fine enough that the
/// 2-cell wall leaves a lumen (smallest radius 1.1 cm = 5.5 h).
const H: f64 = 0.2;

fn aorta() -> Aorta {
    let p = AortaParams::default();
    let g = Aorta::suggest_grid(&p, H).unwrap();
    Aorta::new(&p, &g).unwrap()
}

#[test]
fn surface_is_a_watertight_tube_with_two_loops_on_the_right_faces() {
    let a = aorta();
    let s = a.surface(0.5 * H);
    let (open, bad) = s.boundary_edges();
    assert_eq!(bad, 0, "no edge shared by more than two triangles or twice in one direction");
    let loops = s.find_loops().unwrap();
    assert_eq!(loops.len(), 2, "exactly two open boundary loops");
    assert_eq!(open.len(), s.loops[0].len() + s.loops[1].len());
    // The loops found are the inlet and outlet rings (as vertex sets).
    let set = |l: &Vec<u32>| l.iter().copied().collect::<std::collections::BTreeSet<_>>();
    let found: Vec<_> = loops.iter().map(set).collect();
    assert!(found.contains(&set(&s.loops[0])) && found.contains(&set(&s.loops[1])));
    // Euler characteristic of an open tube (a cylinder): V − E + F = 0.
    let e = (3 * s.triangles.len() + open.len()) / 2;
    assert_eq!(s.points.len() as i64 - e as i64 + s.triangles.len() as i64, 0);
    let l = build_lumen(&a.grid, &s, 0, 1).unwrap();
    println!("{a}\n{l}");
    assert_eq!((l.inlet.axis, l.inlet.high), (0, true), "inlet on the x+ face");
    assert_eq!((l.outlet.axis, l.outlet.high), (2, true), "outlet on the z+ face");
    // Patch areas: the discrete area (face count · h²) approximates the disk; at h = 0.2 cm
    // with r = 1.1 cm the lattice-point count error is O(perimeter·h) ≈ 2πr·h/2 ≈ 0.7 cm².
    let disk = std::f64::consts::PI * 1.1f64.powi(2);
    assert!(
        (l.inlet.polygon_area - disk).abs() < 0.01 * disk,
        "inlet polygon area {} vs πr² {disk}",
        l.inlet.polygon_area
    );
    assert!((l.inlet.area(H) - disk).abs() < 0.7, "inlet discrete area {} vs {disk}", l.inlet.area(H));
}

#[test]
fn interior_matches_the_analytic_lumen_and_never_touches_other_faces() {
    let a = aorta();
    let lumen = a.lumen().unwrap();
    let g = a.grid;
    let n = g.n;
    let len = a.centreline.length();
    let ns = 800;
    let cl: Vec<(f64, [f64; 3])> = (0..=ns).map(|i| len * i as f64 / ns as f64).map(|s| (s, a.centre(s))).collect();
    let (mut interior, mut deep_missing, mut outside) = (0, 0, 0);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let x = g.position(cusp::grid::Loc::Cell, i, j, k);
                // Nearest centreline sample, then the local polar coordinates.
                let (s, c) = cl.iter().min_by(|p, q| d2(p.1, x).total_cmp(&d2(q.1, x))).unwrap();
                let (e1, e2, t) = a.centreline.frame(*s);
                let d = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
                let along = dot(d, t);
                let (u, v) = (dot(d, e1), dot(d, e2));
                let r = (u * u + v * v).sqrt();
                let rho = a.radius(*s, v.atan2(u));
                let kind = lumen.mask.at(i, j, k);
                if kind == CellKind::Interior {
                    interior += 1;
                    // An interior centre is inside the surface: r < ρ + half a cell diagonal
                    // (+ the centreline sample spacing for the nearest-point error).
                    if r > rho + 0.87 * H + along.abs() {
                        outside += 1;
                    }
                } else if r < rho - 3.0 * H && along.abs() < 0.5 * len / ns as f64 + 1e-9 && *s > 0.1 && *s < len - 0.1
                {
                    // More than 3h inside the surface (2-cell wall + half diagonal) must be interior.
                    deep_missing += 1;
                }
                // Interior cells on the box boundary only at the patch faces (the build checks
                // this too; here it is checked independently of that code).
                if kind == CellKind::Interior {
                    let at = [i, j, k];
                    for ax in 0..3 {
                        assert!(at[ax] > 0, "interior cell ({i},{j},{k}) on a low face");
                    }
                    assert!(j < n[1] - 1, "interior cell on the y+ face");
                }
            }
        }
    }
    assert!(interior > 1000, "{interior} interior cells");
    assert_eq!(outside, 0, "interior cells outside the analytic lumen");
    assert_eq!(deep_missing, 0, "cells deep inside the lumen not reached by the fill");
}

fn d2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[test]
fn a_hole_in_the_wall_is_reported_as_a_leak() {
    let a = aorta();
    let mut s = a.surface(0.5 * H);
    // Cut a window of about 1 × 1 cm out of the ascending aorta's wall (it faces a box face
    // 0.3 cm + 2h away, so the fill escapes to that face).
    let c = a.centre(a.s_annulus + 4.0);
    s.triangles.retain(|t| {
        let p = s.points[t[0] as usize];
        !(d2(p, c) < 4.0 && p[1] > c[1] + 0.8)
    });
    let e = build_lumen(&a.grid, &s, 0, 1).unwrap_err().to_string();
    assert!(e.contains("leaks"), "{e}");
}

/// Largest distance between neighbours (along θ and along s) on the first layer.
fn largest_neighbour_spacing(w: &cusp::structure::Structure, rings: usize, nt: usize) -> f64 {
    let mut worst: f64 = 0.0;
    for i in 0..rings {
        for j in 0..nt {
            let p = w.points[i * nt + j];
            let q = w.points[i * nt + (j + 1) % nt];
            worst = worst.max(d2(p, q).sqrt());
            if i + 1 < rings {
                worst = worst.max(d2(p, w.points[(i + 1) * nt + j]).sqrt());
            }
        }
    }
    worst
}

/// `wall_spacing` = 1: neighbours at most Δx apart, about a quarter of the points, and each
/// point 4× as stiff, so the stiffness per wall area (Σ k over the points of a layer, divided by
/// the same area) is the default's within the rounding of the ring counts (5 %). A spacing
/// outside (0, 1] is refused, naming the key and the valid range.
#[test]
fn a_coarser_wall_spacing_keeps_the_stiffness_per_area() {
    let a = aorta();
    let fine = a.wall_structure();
    let coarse_params = AortaParams { wall_spacing: 1.0, ..a.params.clone() };
    let c = Aorta::new(&coarse_params, &a.grid).unwrap();
    let coarse = c.wall_structure();
    let (rings, nt) = c.sampling(H);
    assert_eq!(coarse.points.len(), c.params.wall_layers * rings.len() * nt);
    let worst = largest_neighbour_spacing(&coarse, rings.len(), nt);
    assert!(worst <= H * 1.05, "largest neighbour spacing {worst} cm > h = {H}");
    let ratio = fine.points.len() as f64 / coarse.points.len() as f64;
    assert!((3.6..=4.4).contains(&ratio), "points {} → {} (×{ratio:.2})", fine.points.len(), coarse.points.len());
    let total = |w: &cusp::structure::Structure| w.targets.iter().map(|t| t.stiffness).sum::<f64>();
    let areal = total(&coarse) / total(&fine);
    assert!((areal - 1.0).abs() < 0.05, "Σk coarse / Σk fine = {areal}");
    assert!((coarse.targets[0].stiffness - 4.0 * fine.targets[0].stiffness).abs() < 1e-6 * fine.targets[0].stiffness);
    for bad in [0.0, 1.5, f64::NAN] {
        let e = Aorta::new(&AortaParams { wall_spacing: bad, ..a.params.clone() }, &a.grid).map(|_| ()).unwrap_err().to_string();
        assert!(e.contains("wall_spacing") && e.contains("(0, 1]"), "{e}");
    }
}

#[test]
fn wall_points_are_at_half_cell_spacing_in_layers() {
    let a = aorta();
    let w = a.wall_structure();
    assert_eq!(w.points.len(), w.targets.len());
    let (rings, nt) = a.sampling(0.5 * H);
    assert_eq!(w.points.len(), a.params.wall_layers * rings.len() * nt);
    // Neighbours on layer 0 (along θ and along s) are at most h/2 apart; the 5 % allows for the
    // chord of the 96-direction search in `sampling` missing the exact maximum.
    let worst = largest_neighbour_spacing(&w, rings.len(), nt);
    assert!(worst <= 0.5 * H * 1.05, "largest neighbour spacing {worst} cm > h/2 = {}", 0.5 * H);
    // Stiffness scales with (h/0.05)².
    assert!((w.targets[0].stiffness - 1.165e5 * 16.0).abs() < 1e-6);
    let pen = AortaParams { wall: WallModel::Penalty, ..AortaParams::default() };
    let v = Aorta::new(&pen, &a.grid).unwrap().vessel().unwrap();
    assert!(v.wall.is_none());
}

#[test]
fn valve_placement_is_a_rotation_onto_the_root_with_commissures_between_the_sinuses() {
    let a = aorta();
    let pl = a.placement();
    let r = pl.rotation;
    // Orthonormal with determinant +1 (a proper rotation: no mirror), to round-off.
    for i in 0..3 {
        for j in 0..3 {
            let d: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
            assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-14);
        }
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    assert!((det - 1.0).abs() < 1e-14);
    // The valve axis is the annulus tangent: 40° from +z toward −x.
    let z = pl.rotate([0.0, 0.0, 1.0]);
    let tilt = 40f64.to_radians();
    assert!((z[0] + tilt.sin()).abs() < 1e-12 && (z[2] - tilt.cos()).abs() < 1e-12);
    let (e1, e2, _) = a.centreline.frame(a.s_annulus);
    for m in 0..3 {
        // A commissure tip (valve frame r = 1.25, θ = 2πm/3, z = 1.75) lands at the angle
        // where the sinus bulge vanishes: ρ there equals the bulge-free base radius.
        let th = m as f64 * std::f64::consts::TAU / 3.0;
        let tip = pl.apply([1.25 * th.cos(), 1.25 * th.sin(), 1.75]);
        let s = a.s_annulus + 1.75;
        let c = a.centre(s);
        let d = [tip[0] - c[0], tip[1] - c[1], tip[2] - c[2]];
        let ang = dot(d, e2).atan2(dot(d, e1));
        let base = {
            let p = &a.params;
            let rw = p.annulus_radius + p.annulus_wall_gap;
            let u = 1.75 / p.stj_height;
            rw + (p.stj_radius - rw) * u * u * (3.0 - 2.0 * u)
        };
        assert!((a.radius(s, ang) - base).abs() < 1e-9, "commissure {m}: ρ = {} vs base {base}", a.radius(s, ang));
        // And a cusp centre (θ + 60°) is where the sinus bulges most.
        let mid = pl.rotate([(th + std::f64::consts::FRAC_PI_3).cos(), (th + std::f64::consts::FRAC_PI_3).sin(), 0.0]);
        let ang = dot(mid, e2).atan2(dot(mid, e1));
        assert!(a.radius(a.s_annulus + 1.0, ang) > a.params.sinus_radius - 1e-4);
    }
    // The annulus ring sits inside the wall by the scaffold gap.
    let p = pl.apply([1.25, 0.0, 0.0]);
    let c = pl.translation;
    assert!((d2(p, c).sqrt() - 1.25).abs() < 1e-12);
    assert!(a.radius(a.s_annulus, 0.0) - 1.25 > 0.099);
    // S1 is the annulus plane.
    let sl = a.slices();
    assert_eq!(sl.len(), 5);
    assert!(d2(sl[0].centre, c) < 1e-24);
}

#[test]
fn parameters_are_strict() {
    let e = AortaParams::from_toml("sinus_radius = 1.7\nsinus_radius_typo = 2.0").unwrap_err().to_string();
    assert!(e.contains("sinus_radius_typo") && e.contains("stj_height"), "lists the valid keys: {e}");
    let p = AortaParams::from_toml("sinus_radius = 1.7\nwall = \"penalty\"").unwrap();
    assert_eq!(p.sinus_radius, 1.7);
    let e = AortaParams::from_toml("lvot_bend_radius = 0.5").unwrap_err().to_string();
    assert!(e.contains("lvot_bend_radius") && e.contains("0.5"), "{e}");
    // A box that is too small is refused with the offending point.
    let g = Grid::new([20, 20, 40], H, [-4.0, -2.0, 0.0]);
    assert!(Aorta::new(&AortaParams::default(), &g).unwrap_err().to_string().contains("box"));
}

#[test]
fn plane_sections_of_the_surface_recover_the_slices() {
    // Cutting the triangulated surface with each slice plane gives a closed polygon of the
    // same area as the analytic cross-section. The surface is a polyhedron inscribed at spacing
    // h/4 = 0.05 cm (n_θ ≈ 200): its chords lose ≈ (2π/n_θ)²/6 ≈ 2e-4 of the area, and the
    // 256-gon of the analytic slice ≈ 1e-4; 1e-3 covers both.
    let a = aorta();
    let s = a.surface(0.25 * H);
    for sl in a.slices() {
        let poly = s.section(sl.centre, sl.normal).expect("a closed section around the centre");
        let area = |p: &[[f64; 3]]| {
            let c = cusp::vessel::polygon_plane(p);
            c.2
        };
        let (got, want) = (area(&poly), area(&sl.polygon));
        assert!((got - want).abs() < 1e-3 * want, "{}: section area {got} vs {want}", sl.name);
    }
    // A plane outside the vessel has no section around its point.
    assert!(s.section([a.grid.origin[0] + 0.1, 0.0, a.grid.origin[2] + 0.1], [0.0, 0.0, 1.0]).is_none());
}

/// An open tube of radius r along z: `m` vertices round, rings at z = 0, 1, …, `rings` − 1.
fn prism(r: f64, m: usize, rings: usize) -> Surface {
    let mut points = Vec::new();
    for k in 0..rings {
        for i in 0..m {
            let a = 2.0 * std::f64::consts::PI * i as f64 / m as f64;
            points.push([r * a.cos(), r * a.sin(), k as f64]);
        }
    }
    let mut triangles = Vec::new();
    for k in 0..rings - 1 {
        for i in 0..m {
            let (a, b) = ((k * m + i) as u32, (k * m + (i + 1) % m) as u32);
            let (c, d) = (a + m as u32, b + m as u32);
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    Surface { points, triangles, loops: Vec::new() }
}

#[test]
fn sections_of_a_prism_have_the_exact_area() {
    // Every plane cut of a straight prism with an m-gon cross-section is that m-gon stretched by
    // 1/cos θ along the tilt (the cut's vertices lie on the prism's straight, planar faces), so
    // its area is (m/2) r² sin(2π/m) / cos θ: an identity, checked to 1e-12 (round-off of a
    // 96-term shoelace sum of O(1) terms).
    let (r, m) = (1.3, 48);
    let s = prism(r, m, 6);
    let base = 0.5 * m as f64 * r * r * (2.0 * std::f64::consts::PI / m as f64).sin();
    for (deg, c) in [(0.0f64, [0.0, 0.0, 2.5]), (0.0, [0.2, -0.1, 0.37]), (30.0, [0.1, 0.0, 2.5]), (50.0, [0.0, 0.0, 2.6])] {
        let th = deg.to_radians();
        let n = [th.sin(), 0.0, th.cos()];
        let p = s.section(c, n).unwrap_or_else(|| panic!("θ = {deg}°: no section"));
        let (_, _, area) = cusp::vessel::polygon_plane(&p);
        let exact = base / th.cos();
        assert!((area / exact - 1.0).abs() < 1e-12, "θ = {deg}°: area {area} against {exact}");
        for q in &p {
            assert!(dot([q[0] - c[0], q[1] - c[1], q[2] - c[2]], n).abs() < 1e-12, "a section point is off the plane");
        }
    }
    // Through a ring of vertices: still the m-gon.
    let p = s.section([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]).expect("section through vertices");
    assert!((cusp::vessel::polygon_plane(&p).2 / base - 1.0).abs() < 1e-12);
    // Along the axis the plane cuts the sides in open strips: no closed section around the axis.
    assert!(s.section([0.0, 0.0, 2.5], [1.0, 0.0, 0.0]).is_none());
    // A point outside the tube: no section around it.
    assert!(s.section([3.0, 0.0, 2.5], [0.0, 0.0, 1.0]).is_none());
}

/// The greater curvature points away from the ascending bend's centre of curvature, found
/// here independently as the circumcentre of three centreline points around the bend's middle;
/// it is a unit vector in every slice's plane.
#[test]
fn the_greater_curvature_points_away_from_the_bend_centre() {
    let a = aorta();
    let p = &a.params;
    let s_mid = a.s_annulus + p.root_length + 0.5 * p.ascending_length;
    let (x0, x1, x2) = (a.centre(s_mid - 0.3), a.centre(s_mid), a.centre(s_mid + 0.3));
    // Circumcentre of the three points (they lie in the x–z plane).
    let (ax, az, bx, bz, cx, cz) = (x0[0], x0[2], x1[0], x1[2], x2[0], x2[2]);
    let d = 2.0 * (ax * (bz - cz) + bx * (cz - az) + cx * (az - bz));
    let sq = |x: f64, z: f64| x * x + z * z;
    let ux = (sq(ax, az) * (bz - cz) + sq(bx, bz) * (cz - az) + sq(cx, cz) * (az - bz)) / d;
    let uz = (sq(ax, az) * (cx - bx) + sq(bx, bz) * (ax - cx) + sq(cx, cz) * (bx - ax)) / d;
    let g = a.greater_curvature(s_mid);
    let away = [x1[0] - ux, 0.0, x1[2] - uz];
    let l = (away[0] * away[0] + away[2] * away[2]).sqrt();
    let cos = (g[0] * away[0] + g[2] * away[2]) / l;
    assert!(cos > 1.0 - 1e-9, "greater curvature {g:?} against the outward {away:?} (cos {cos})");
    for sl in a.slices() {
        let g = sl.greater_curvature;
        let dot = g[0] * sl.normal[0] + g[1] * sl.normal[1] + g[2] * sl.normal[2];
        let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        assert!(dot.abs() < 1e-12 && (len - 1.0).abs() < 1e-12, "{}: {g:?}", sl.name);
    }
}

//! # Bicuspid valves by commissure fusion (docs/method.md, "The valve": fusion)
//!
//! Same material and reference state as the tricuspid valve (the [`Material`] of the loaded
//! tricuspid solve is used unchanged); only the initial (FSI) configuration differs. Fusing
//! commissure c (θ_c = 2πc/3) joins the free-edge halves of the two leaflets that meet there.
//! The construction works in a local frame rotated by −θ_c, so the fused commissure lies at
//! θ = 0 and the fused edge in the plane y = 0; leaflet A is the one at θ > 0, leaflet B its
//! mirror image at θ < 0, leaflet C the third (unfused) one.
//!
//! With stretch s = 1 + ε*_rad, R_rad the radial rest lengths, r the annulus radius:
//! - rest radius ρ_free = Σ circumferential rest lengths along half of A's free edge;
//! - h_c = s·(radial rest length of the centre fibre), z* = √(h_c² − r²): the axis point
//!   (0, 0, z*) lies at distance h_c from the centre fibre's annulus node;
//! - f = √(r² + (1.75 − z*)²), the straight distance from the commissure tip to the axis point;
//!   required f < ρ_free so the fused free edge starts slack (else [`ValveError::Fusion`]);
//! - fused node i = 1…N_each/2 of A (and its mirror on B) lies in the plane y = 0 on the
//!   intersection of the sphere about its annulus node of radius s·(its cumulative radial rest
//!   length) — equidistant from A's and B's mirrored annulus nodes, so that one sphere stands for
//!   two — and the sphere about the tip of radius i·f/(N_each/2); of the two intersections the
//!   one nearer the axis is taken. Both nodes of a pair are assigned the same `[f64; 3]`, so they
//!   coincide bit for bit;
//! - A's other free-edge half is the fused half rotated by 2π/3 (it lies in the plane of the
//!   next commissure); B's free edge is A's mirrored (y → −y). (The authors blend nodes
//!   N_each/2+1…3N_each/4 with a spline; we keep the kink at the axis point — the free-edge
//!   circumferential fibres are slack there, f < ρ_free, so it carries no force.)
//! - interior nodes of A and B: straight lines from the annulus toward their free-edge node at
//!   s·(cumulative rest length); leaflet C: the tricuspid open scheme of [`super::open`].
//!
//! Then the equilibrium at p → 0 with the whole free edge held (continuation from p₀/10, as in
//! the open solve), and the free edge is released for the FSI. No springs join the fused pairs:
//! in the FSI they move together because the IB method interpolates the same velocity to two
//! coincident markers.

use crate::structure::Family;

use super::loaded::SolveStats;
use super::open::{cumulative_rest, place_column, radial_rest, relax_to_zero, tricuspid_column};
use super::reference::Material;
use super::skeleton::{boundary_position, Lattice, RADIUS, TIP_HEIGHT};
use super::error::ValveError;
use super::ValveSpec;

/// Geometry of the fused free edge, for reports and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionGeometry {
    pub rest_radius: f64,
    pub h_c: f64,
    pub z_star: f64,
    pub f: f64,
    /// Fused nodes placed on the exact three-sphere intersection (the rest use the nearest point).
    pub exact: usize,
    pub half: usize,
}

fn rot_z(p: [f64; 3], th: f64) -> [f64; 3] {
    let (s, c) = th.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]]
}

/// Intersection of the circles |P − c1| = r1 and |P − c2| = r2 in the (x, z) plane, the one with
/// smaller x; when they do not meet, the point of circle 2 (x ≤ r) nearest to satisfying circle 1.
fn circle_meet(c1: [f64; 2], r1: f64, c2: [f64; 2], r2: f64) -> ([f64; 2], bool) {
    let d = ((c2[0] - c1[0]).powi(2) + (c2[1] - c1[1]).powi(2)).sqrt();
    if d > 0.0 && d <= r1 + r2 && d >= (r1 - r2).abs() {
        let a = (r1 * r1 - r2 * r2 + d * d) / (2.0 * d);
        let h = (r1 * r1 - a * a).max(0.0).sqrt();
        let e = [(c2[0] - c1[0]) / d, (c2[1] - c1[1]) / d];
        let p0 = [c1[0] + a * e[0], c1[1] + a * e[1]];
        let pa = [p0[0] - h * e[1], p0[1] + h * e[0]];
        let pb = [p0[0] + h * e[1], p0[1] - h * e[0]];
        return (if pa[0] <= pb[0] { pa } else { pb }, true);
    }
    let mut best = (f64::INFINITY, c2);
    for q in 0..=3600 {
        let phi = std::f64::consts::PI * (0.5 + q as f64 / 3600.0); // x ≤ c2.x half circle
        let p = [c2[0] + r2 * phi.cos(), c2[1] + r2 * phi.sin()];
        let res = (((p[0] - c1[0]).powi(2) + (p[1] - c1[1]).powi(2)).sqrt() - r1).abs();
        if res < best.0 {
            best = (res, p);
        }
    }
    (best.1, false)
}

/// Build the bicuspid initial configuration fusing commissure `c`; returns positions, the fused
/// node pairs (global indices), and the solve statistics.
pub fn solve_fused(
    lat: &Lattice,
    spec: &ValveSpec,
    mat: &Material,
    c: usize,
) -> Result<(Vec<[f64; 3]>, Vec<(usize, usize)>, SolveStats), ValveError> {
    let (x, pairs, _) = fused_guess(lat, spec, mat, c)?;
    let mut x = x;
    let stats = relax_to_zero(lat, spec, mat, &mut x)?;
    Ok((x, pairs, stats))
}

/// The fused construction before the p → 0 solve (also returns its geometry).
pub fn fused_guess(
    lat: &Lattice,
    spec: &ValveSpec,
    mat: &Material,
    c: usize,
) -> Result<(Vec<[f64; 3]>, Vec<(usize, usize)>, FusionGeometry), ValveError> {
    if c > 2 {
        return Err(ValveError::Fusion(format!("commissure index {c} out of range; valid: 0, 1, 2")));
    }
    let n = lat.n;
    let ne = lat.n_each;
    let half = ne / 2;
    let kf = lat.kmax - 1;
    let shift = c * ne;
    let g = |jl: usize| (jl + shift) % n; // local column → global column
    let mirror = |jl: usize| (n - jl) % n;
    let th_c = std::f64::consts::TAU * c as f64 / 3.0;
    let stretch = 1.0 + spec.strain_rad;
    let rr = radial_rest(lat, mat);

    // rest radius: circumferential rest lengths along half of A's free edge (mean with B's)
    let mut circ_rest = vec![0.0; lat.nodes()];
    for l in &mat.links {
        if l.family == Family::Circumferential {
            circ_rest[l.a] = l.rest; // link (j, k)–(j+1, k) indexed by (j, k)
        }
    }
    let rest_a: f64 = (0..half).map(|jl| circ_rest[lat.idx(g(jl), kf)]).sum();
    let rest_b: f64 = (0..half).map(|jl| circ_rest[lat.idx(g(mirror(jl + 1)), kf)]).sum();
    let rest_radius = 0.5 * (rest_a + rest_b);
    let cum = |jl: usize| 0.5 * (cumulative_rest(lat, &rr, g(jl), kf) + cumulative_rest(lat, &rr, g(mirror(jl)), kf));
    let h_c = stretch * cum(half);
    if h_c <= RADIUS {
        return Err(ValveError::Fusion(format!(
            "centre fibre too short: h_c = {h_c:.4} cm ≤ r = {RADIUS} cm, the fused edge cannot reach the axis"
        )));
    }
    let z_star = (h_c * h_c - RADIUS * RADIUS).sqrt();
    let f = (RADIUS * RADIUS + (TIP_HEIGHT - z_star).powi(2)).sqrt();
    if f >= rest_radius {
        return Err(ValveError::Fusion(format!(
            "fused free edge would start taut: straight length f = {f:.4} cm ≥ rest length {rest_radius:.4} cm of half a free edge"
        )));
    }

    // fused half in the local frame: node i = 0 (tip) … half (axis point)
    let mut fused = vec![[RADIUS, 0.0, TIP_HEIGHT]; half + 1];
    let mut exact = 0;
    for (i, p) in fused.iter_mut().enumerate().skip(1) {
        let a = boundary_position(lat, i, 0);
        let rho = stretch * cum(i);
        let off = a[1]; // distance of the annulus node from the plane y = 0
        let rho_in = (rho * rho - off * off).max(0.0).sqrt();
        let q = i as f64 * f / half as f64;
        let (pt, ok) = circle_meet([a[0], a[2]], rho_in, [RADIUS, TIP_HEIGHT], q);
        exact += ok as usize;
        *p = [pt[0], 0.0, pt[1]];
    }
    // A's free edge (local columns 0…ne), then the mirror for B
    let mut free_a = vec![[0.0; 3]; ne + 1];
    for (jl, p) in free_a.iter_mut().enumerate() {
        *p = if jl <= half { fused[jl] } else { rot_z(fused[ne - jl], std::f64::consts::TAU / 3.0) };
    }

    let mut x = super::skeleton::initial_guess(lat);
    let mut pairs = Vec::new();
    // leaflets A and B
    for jl in 1..ne {
        let fa = rot_z(free_a[jl], th_c);
        let fb = if jl <= half { fa } else { rot_z([free_a[jl][0], -free_a[jl][1], free_a[jl][2]], th_c) };
        let (ja, jb) = (g(jl), g(mirror(jl)));
        place_column(lat, &rr, &mut x, ja, fa, stretch, Some(fa));
        place_column(lat, &rr, &mut x, jb, fb, stretch, Some(fb));
        if jl <= half {
            pairs.push((lat.idx(ja, kf), lat.idx(jb, kf)));
        }
    }
    // leaflet C (local leaflet 1): tricuspid scheme
    for jl in ne + 1..2 * ne {
        tricuspid_column(lat, &rr, &mut x, g(jl), stretch);
    }
    let geom = FusionGeometry { rest_radius, h_c, z_star, f, exact, half };
    Ok((x, pairs, geom))
}

/// The closed configuration of a built valve under its load pressure, with the exponential law
/// and the valve's own material: annulus and commissures fixed, free edge free, each fused pair
/// one point (shared unknowns, so it stays bit-identical). Newton at the full load first, then
/// pressure continuation from p = 0 (the valve's initial state). For the tricuspid valve the
/// answer must be the designed loaded configuration (the material was built to make it an
/// equilibrium); for a bicuspid valve it is its closed state.
pub fn solve_closed(valve: &super::Valve) -> Result<(Vec<[f64; 3]>, SolveStats), ValveError> {
    use super::loaded::{Membrane, NewtonOptions, NewtonSolver};
    let lat = valve.lattice;
    let links = super::open::exponential_links(&valve.material);
    let fixed: Vec<bool> = (0..lat.nodes())
        .map(|i| {
            let (j, k) = lat.jk(i);
            lat.is_boundary(j, k)
        })
        .collect();
    let m = Membrane::with_merged(lat, &links, &fixed, &valve.fused_pairs);
    let solver = NewtonSolver::new(&m, NewtonOptions { tol: valve.spec.tol, ..Default::default() })?;
    let p0 = -valve.spec.load_pressure;
    let mut x = valve.initial.clone();
    let stats = match solver.solve(&mut x, p0) {
        Ok(s) => s,
        Err(_) => solver.continuation(&mut x, 0.0, p0, false, 40)?,
    };
    Ok((x, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::valve::loaded::solve_loaded;
    use crate::valve::{ValveSpec, Variant};

    // The fused free edge starts slack (f < rest radius), reaches the axis, and every
    // fused node lies on the three-sphere intersection (exact) with its pair bit-identical.
    #[test]
    fn fused_edge_geometry() {
        let spec = ValveSpec::new(Variant::FusedLcRc, 48);
        let lat = spec.validate().unwrap();
        let l = solve_loaded(&lat, &spec).unwrap();
        let mat = Material::from_loaded(&lat, &spec, &l.x, &l.tension);
        let (x, pairs, g) = fused_guess(&lat, &spec, &mat, 0).unwrap();
        println!("{g:?}");
        assert!(g.f < g.rest_radius && g.h_c > RADIUS);
        assert_eq!(g.exact, g.half, "{} of {} fused nodes off the sphere intersection", g.half - g.exact, g.half);
        for &(a, b) in &pairs {
            assert_eq!(x[a], x[b]);
            assert_eq!(x[a][1], 0.0); // on the symmetry plane y = 0 of commissure 0
        }
        // the last pair is the axis point (0, 0, z*) to round-off of the circle intersection
        let p = x[pairs[pairs.len() - 1].0];
        assert!(p[0].abs() < 1e-9 && (p[2] - g.z_star).abs() < 1e-9, "{p:?} vs z* = {}", g.z_star);
        assert!(fused_guess(&lat, &spec, &mat, 3).is_err());
    }
}

//! # The open configuration: the tricuspid FSI initial condition
//!
//! (docs/method.md, "The valve": open state.)
//!
//! Same membrane equations as [`super::loaded`], now with the exponential law and the reference
//! state of [`super::reference`] (F = κ(e^{λ(L/R−1)} − 1), no compression), and the free edge
//! held (Dirichlet):
//!
//! 1. each interior column j of leaflet m is a straight line from its annulus node toward the
//!    point at fraction s_j on the chord between the commissure tips m and m+1; node k sits on
//!    it at distance (1 + ε*_rad)·Σ_{k′<k} R_rad(j, k′) — radial fibres exactly at their loaded
//!    strain. This places the free edge and is the initial guess;
//! 2. the equilibrium at p = 0: Newton straight at p = 0 first (it converges in 11–16 steps at
//!    N = 48…192, half the authors' path), falling back to their pressure continuation from
//!    p₀/10 (p = 6 mmHg toward the ventricle) to p = 0, at most 6 continuation tries. Both paths
//!    end on the same equilibrium (asserted in the tests below);
//! 3. the free edge is released again (Neumann) for the FSI; commissure tips stay targets.

use crate::structure::Family;

use super::loaded::{by_leaflet, Law, MLink, NewtonOptions, SolveStats};
use super::reference::Material;
use super::skeleton::{commissure_tip, lerp, Lattice};
use super::error::ValveError;
use super::ValveSpec;

/// The leaflet links with the exponential law of the material.
pub fn exponential_links(mat: &Material) -> Vec<MLink> {
    mat.links
        .iter()
        .map(|l| MLink { a: l.a, b: l.b, law: Law::Exponential { kappa: l.kappa, rate: l.rate, rest: l.rest } })
        .collect()
}

/// Radial rest length of the link (j, k)–(j, k+1), indexed by the node (j, k) (0 elsewhere).
pub fn radial_rest(lat: &Lattice, mat: &Material) -> Vec<f64> {
    let mut r = vec![0.0; lat.nodes()];
    for l in &mat.links {
        if l.family == Family::Radial {
            r[l.a] = l.rest;
        }
    }
    r
}

/// Cumulative radial rest length from the annulus to row k of column j.
pub fn cumulative_rest(lat: &Lattice, rr: &[f64], j: usize, k: usize) -> f64 {
    (0..k).map(|q| rr[lat.idx(j, q)]).sum()
}

/// Place column j on the straight line from its annulus node toward `aim`, node k at
/// `stretch`·(cumulative rest length); the free-edge node goes to `free` when given.
pub fn place_column(
    lat: &Lattice,
    rr: &[f64],
    x: &mut [[f64; 3]],
    j: usize,
    aim: [f64; 3],
    stretch: f64,
    free: Option<[f64; 3]>,
) {
    let a = x[lat.idx(j, 0)];
    let d = [aim[0] - a[0], aim[1] - a[1], aim[2] - a[2]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(f64::MIN_POSITIVE);
    let u = [d[0] / len, d[1] / len, d[2] / len];
    let mut s = 0.0;
    for k in 1..lat.kmax {
        s += rr[lat.idx(j, k - 1)];
        x[lat.idx(j, k)] = [a[0] + stretch * s * u[0], a[1] + stretch * s * u[1], a[2] + stretch * s * u[2]];
    }
    if let Some(f) = free {
        x[lat.idx(j, lat.kmax - 1)] = f;
    }
}

/// Dirichlet mask: annulus, commissures and the free edge.
pub fn fixed_with_free_edge(lat: &Lattice) -> Vec<bool> {
    (0..lat.nodes())
        .map(|i| {
            let (j, k) = lat.jk(i);
            lat.is_boundary(j, k) || k == lat.kmax - 1
        })
        .collect()
}

/// Tricuspid open configuration for column j of the straight-line scheme (step 1).
pub fn tricuspid_column(lat: &Lattice, rr: &[f64], x: &mut [[f64; 3]], j: usize, stretch: f64) {
    let m = j / lat.n_each;
    let aim = lerp(commissure_tip(lat, m), commissure_tip(lat, m + 1), lat.s(j));
    place_column(lat, rr, x, j, aim, stretch, None);
}

/// Equilibrium at p = 0 with the free edge held (step 2): direct Newton, else continuation from
/// p₀/10; the three leaflets solved independently ([`by_leaflet`]).
pub fn relax_to_zero(lat: &Lattice, spec: &ValveSpec, mat: &Material, x: &mut [[f64; 3]]) -> Result<SolveStats, ValveError> {
    let fixed = fixed_with_free_edge(lat);
    let links = exponential_links(mat);
    let opts = NewtonOptions { tol: spec.tol, ..Default::default() };
    let p_start = -spec.load_pressure / 10.0;
    by_leaflet(lat, &links, &fixed, x, opts, |solver, x| match solver.solve(x, 0.0) {
        Ok(s) => Ok(s),
        Err(_) => solver.continuation(x, p_start, 0.0, true, 6),
    })
}

/// The tricuspid open configuration from the loaded positions' boundary and the material.
pub fn solve_open(lat: &Lattice, spec: &ValveSpec, mat: &Material) -> Result<(Vec<[f64; 3]>, SolveStats), ValveError> {
    let rr = radial_rest(lat, mat);
    let stretch = 1.0 + spec.strain_rad;
    let mut x = super::skeleton::initial_guess(lat); // boundary nodes exact; interior replaced
    for j in 0..lat.n {
        if !lat.is_commissure(j) {
            tricuspid_column(lat, &rr, &mut x, j, stretch);
        }
    }
    let stats = relax_to_zero(lat, spec, mat, &mut x)?;
    Ok((x, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::valve::loaded::{solve_loaded, Membrane, NewtonSolver};
    use crate::valve::{ValveSpec, Variant};

    // The direct p = 0 solve and the authors' continuation from p₀/10 reach the same
    // equilibrium. Both stop at ‖F‖₂ < 1e-3 dyn; with link stiffnesses κλ/R ≳ 1e3 dyn/cm that
    // bounds the position difference by ~1e-6 cm, the tolerance used.
    #[test]
    fn direct_and_continuation_paths_agree() {
        let spec = ValveSpec::new(Variant::Tricuspid, 48);
        let lat = spec.validate().unwrap();
        let l = solve_loaded(&lat, &spec).unwrap();
        let mat = Material::from_loaded(&lat, &spec, &l.x, &l.tension);
        let (direct, s) = solve_open(&lat, &spec, &mat).unwrap();
        assert_eq!(s.continuation_steps, 1, "direct solve expected to succeed at N = 48");
        let rr = radial_rest(&lat, &mat);
        let mut x = crate::valve::skeleton::initial_guess(&lat);
        for j in 0..lat.n {
            if !lat.is_commissure(j) {
                tricuspid_column(&lat, &rr, &mut x, j, 1.0 + spec.strain_rad);
            }
        }
        let links = exponential_links(&mat);
        let fixed = fixed_with_free_edge(&lat);
        let m = Membrane::new(lat, &links, &fixed);
        let solver = NewtonSolver::new(&m, NewtonOptions::default()).unwrap();
        let c = solver.continuation(&mut x, -spec.load_pressure / 10.0, 0.0, true, 6).unwrap();
        assert!(c.continuation_steps >= 2);
        let d = direct.iter().zip(x.iter()).map(|(a, b)| crate::valve::reference::dist(*a, *b)).fold(0.0, f64::max);
        println!("direct vs continuation: max |ΔX| = {d:.3e} cm");
        assert!(d < 1e-6, "{d}");
    }
}

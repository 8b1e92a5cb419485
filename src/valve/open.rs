//! # The open configuration: the tricuspid FSI initial condition (reference-model §1.6)
//!
//! Same membrane equations as [`super::loaded`], now with the exponential law and the reference
//! state of [`super::reference`] (F = κ(e^{λ(L/R−1)} − 1), no compression), and the free edge
//! held (Dirichlet):
//!
//! 1. each interior column j of leaflet m is a straight line from its annulus node toward the
//!    point at fraction s_j on the chord between the commissure tips m and m+1; node k sits on
//!    it at distance (1 + ε*_rad)·Σ_{k′<k} R_rad(j, k′) — radial fibres exactly at their loaded
//!    strain. This places the free edge and is the initial guess;
//! 2. Newton with pressure continuation from p₀/10 (p = 6 mmHg toward the ventricle) to p = 0,
//!    at most 6 continuation tries;
//! 3. the free edge is released again (Neumann) for the FSI; commissure tips stay targets.

use crate::structure::Family;

use super::loaded::{by_leaflet, Law, MLink, NewtonOptions, SolveStats};
use super::reference::Material;
use super::skeleton::{commissure_tip, lerp, Lattice};
use super::{ValveError, ValveSpec};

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
pub fn place_column(lat: &Lattice, rr: &[f64], x: &mut [[f64; 3]], j: usize, aim: [f64; 3], stretch: f64, free: Option<[f64; 3]>) {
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

/// Equilibrium with the free edge held, continuation from p₀/10 to 0 (steps 2–3), the three
/// leaflets solved independently ([`by_leaflet`]).
pub fn relax_to_zero(lat: &Lattice, spec: &ValveSpec, mat: &Material, x: &mut [[f64; 3]]) -> Result<SolveStats, ValveError> {
    let fixed = fixed_with_free_edge(lat);
    let links = exponential_links(mat);
    let opts = NewtonOptions { tol: spec.tol, ..Default::default() };
    let p_start = -spec.load_pressure / 10.0;
    by_leaflet(lat, &links, &fixed, x, opts, |solver, x| solver.continuation(x, p_start, 0.0, true, 6))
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

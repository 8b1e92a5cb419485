//! Verification of the fluid solver: identities of the operators, exact discrete solutions,
//! observed orders of convergence, and the failure modes. Every tolerance is justified where
//! it is asserted. All grids are small enough for the default test run.

use super::*;
use crate::grid::{Grid, Loc, Side};
use lpn::PortKind;
use std::f64::consts::PI;

fn unit_grid(n: [usize; 3]) -> Grid {
    let h = 1.0 / n[1] as f64;
    Grid::new(n, h, [0.0; 3])
}

/// Deterministic pseudo-random numbers in [−1, 1) (SplitMix64), so tests are reproducible.
fn noise(seed: u64, len: usize) -> Vec<f64> {
    let mut s = seed;
    (0..len)
        .map(|_| {
            s = s.wrapping_add(0x9E3779B97F4A7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        })
        .collect()
}

fn mixed_dirichlet(n: [usize; 3]) -> [Vec<bool>; 6] {
    // Dirichlet on half of x− and on a square patch of z+, Neumann elsewhere.
    let g = unit_grid(n);
    std::array::from_fn(|s| {
        let side = Side::ALL[s];
        let m = g.side_dims(side);
        let mut v = vec![false; m[0] * m[1]];
        for t1 in 0..m[1] {
            for t0 in 0..m[0] {
                v[t0 + m[0] * t1] = match s {
                    0 => t0 < m[0] / 2,
                    5 => {
                        (m[0] / 4..3 * m[0] / 4).contains(&t0)
                            && (m[1] / 4..3 * m[1] / 4).contains(&t1)
                    }
                    _ => false,
                };
            }
        }
        v
    })
}

// ---------------------------------------------------------------------------------------------
// Pressure solver

/// S is symmetric: ⟨Sx, y⟩ = ⟨x, Sy⟩ to round-off (the CG requirement), for mixed conditions.
#[test]
fn poisson_operator_is_symmetric() {
    let n = [8, 6, 10];
    let ps = Poisson::<f64>::new(n, &mixed_dirichlet(n)).unwrap();
    let len = n.iter().product();
    let (x, y) = (noise(1, len), noise(2, len));
    let (mut sx, mut sy) = (vec![0.0; len], vec![0.0; len]);
    ps.apply(&x, &mut sx);
    ps.apply(&y, &mut sy);
    let a: f64 = sx.iter().zip(&y).map(|(p, q)| p * q).sum();
    let b: f64 = x.iter().zip(&sy).map(|(p, q)| p * q).sum();
    // Sums of ~500 O(1) products: round-off ~1e-13; 1e-11 relative leaves margin.
    assert!(
        (a - b).abs() <= 1e-11 * a.abs().max(1.0),
        "⟨Sx,y⟩ = {a}, ⟨x,Sy⟩ = {b}"
    );
}

/// The solve recovers a known discrete solution (b = S p_exact) to the requested tolerance,
/// and the multigrid preconditioner keeps the iteration count small and grid-independent
/// (plain CG would need O(n) = hundreds of iterations at 32³).
#[test]
fn poisson_recovers_discrete_solution_with_few_iterations() {
    let mut iters = Vec::new();
    for &m in &[16usize, 32] {
        let n = [m, m, m];
        let ps_d = mixed_dirichlet(n);
        let mut ps = Poisson::<f64>::new(n, &ps_d).unwrap();
        let len = m * m * m;
        let exact = noise(7, len);
        let mut b = vec![0.0; len];
        ps.apply(&exact, &mut b);
        let mut p = vec![0.0; len];
        let st = ps.solve(&mut p, &mut b, 1e-10, 200).unwrap();
        assert!(st.relative_residual <= 1e-10);
        // Error ≤ κ(S)·rtol·‖p‖: κ ≈ (2m/π)² ≈ 400 at m = 32 (Neumann-dominated), so 1e-6 holds.
        let err = p
            .iter()
            .zip(&exact)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "m = {m}: max error {err:e}");
        iters.push(st.iterations);
    }
    eprintln!("MG-PCG iterations for 1e-10 at 16³, 32³: {iters:?}");
    // MG-PCG on the Poisson problem: ~10 iterations for 10 orders of magnitude (measured: 9 at
    // 16³, 10 at 32³), growing at most mildly with m. 15 is a ceiling that an unpreconditioned
    // CG (hundreds of iterations) or a V-cycle with a broken transfer (≥ 16 measured with the
    // cruder constant transfers) cannot meet.
    assert!(iters.iter().all(|&i| i <= 15), "iterations {iters:?}");
    assert!(
        iters[1] <= iters[0] + 3,
        "iterations grow with the grid: {iters:?}"
    );
}

/// All-Neumann (walls everywhere): singular; the solver removes the mean and still converges.
#[test]
fn poisson_all_neumann_is_solved_up_to_a_constant() {
    let n = [16, 8, 12];
    let none: [Vec<bool>; 6] = std::array::from_fn(|s| {
        let g = unit_grid(n);
        let m = g.side_dims(Side::ALL[s]);
        vec![false; m[0] * m[1]]
    });
    let mut ps = Poisson::<f64>::new(n, &none).unwrap();
    assert!(ps.is_singular());
    let len: usize = n.iter().product();
    let mut exact = noise(3, len);
    let mean = exact.iter().sum::<f64>() / len as f64;
    exact.iter_mut().for_each(|v| *v -= mean);
    let mut b = vec![0.0; len];
    ps.apply(&exact, &mut b);
    let mut p = vec![0.0; len];
    ps.solve(&mut p, &mut b, 1e-10, 200).unwrap();
    let err = p
        .iter()
        .zip(&exact)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(err < 1e-6, "max error {err:e}");
}

// ---------------------------------------------------------------------------------------------
// Manufactured solution: second order in space, second order in time

/// u = a(t) U(x) with U = curl-type fields that vanish (with ∂U_n/∂n on x−) on every side:
/// U = (ψ_y g(z), −ψ_x g(z), 0) + (0, φ_z g(x), −φ_y g(x)), ψ = sin²πx sin²πy,
/// φ = sin²πy sin²πz, g(s) = sin²πs — divergence-free by construction.
/// p = b(t) sin(πx/2) cos πy cos πz, zero on the x− side (a zero-pressure patch there).
struct Mms {
    rho: f64,
    mu: f64,
}

impl Mms {
    fn a(t: f64) -> f64 {
        1.0 + 0.5 * (2.0 * t).sin()
    }
    fn da(t: f64) -> f64 {
        (2.0 * t).cos()
    }
    fn b(t: f64) -> f64 {
        1.0 + t
    }

    fn vel(x: [f64; 3]) -> [f64; 3] {
        let s = |v: f64| (PI * v).sin();
        let c = |v: f64| (PI * v).cos();
        let g = |v: f64| s(v) * s(v);
        let dg = |v: f64| 2.0 * PI * s(v) * c(v);
        // ψ = g(x) g(y): ψ_x = g'(x) g(y), ψ_y = g(x) g'(y)
        let (gx, gy, gz) = (g(x[0]), g(x[1]), g(x[2]));
        let (dgx, dgy, dgz) = (dg(x[0]), dg(x[1]), dg(x[2]));
        let a = [gx * dgy * gz, -dgx * gy * gz, 0.0];
        let b = [0.0, gy * dgz * gx, -dgy * gz * gx];
        // Scaled so that max|U| ≈ 1 cm/s.
        [
            0.25 * (a[0] + b[0]),
            0.25 * (a[1] + b[1]),
            0.25 * (a[2] + b[2]),
        ]
    }

    fn pres(x: [f64; 3]) -> f64 {
        (0.5 * PI * x[0]).sin() * (PI * x[1]).cos() * (PI * x[2]).cos()
    }

    /// Spatial parts at face (a, x): U_a, ((U·∇)U)_a, (ΔU)_a, (∇P)_a, by 4th-order central
    /// differences of the closed forms (δ = 1e-3: truncation ~δ⁴π⁶ ≈ 1e-9, round-off
    /// ~ε/δ² ≈ 1e-10, both far below the discretisation errors measured, ≥ 1e-5).
    fn parts(a: usize, x: [f64; 3]) -> [f64; 4] {
        let dlt = 1e-3;
        let at = |b: usize, s: f64| {
            let mut y = x;
            y[b] += s;
            y
        };
        let d1 = |f: &dyn Fn([f64; 3]) -> f64, b: usize| {
            (8.0 * (f(at(b, dlt)) - f(at(b, -dlt))) - (f(at(b, 2.0 * dlt)) - f(at(b, -2.0 * dlt))))
                / (12.0 * dlt)
        };
        let d2 = |f: &dyn Fn([f64; 3]) -> f64, b: usize| {
            (16.0 * (f(at(b, dlt)) + f(at(b, -dlt)))
                - (f(at(b, 2.0 * dlt)) + f(at(b, -2.0 * dlt)))
                - 30.0 * f(x))
                / (12.0 * dlt * dlt)
        };
        let ua = |y: [f64; 3]| Mms::vel(y)[a];
        let u = Mms::vel(x);
        let adv: f64 = (0..3).map(|b| u[b] * d1(&ua, b)).sum();
        let lap: f64 = (0..3).map(|b| d2(&ua, b)).sum();
        let gp = d1(&Mms::pres, a);
        [u[a], adv, lap, gp]
    }
}

struct MmsFields {
    u: FaceField<f64>,
    adv: FaceField<f64>,
    lap: FaceField<f64>,
    gp: FaceField<f64>,
}

fn mms_fields(g: Grid) -> MmsFields {
    let f = |k: usize| FaceField::<f64>::from_fn(g, move |a, x| Mms::parts(a, x)[k]);
    MmsFields {
        u: f(0),
        adv: f(1),
        lap: f(2),
        gp: f(3),
    }
}

/// Run the manufactured problem on grid g to time t_end with nsteps steps; returns the
/// velocity error at t_end (max norm, RMS over faces) and the final velocity.
fn run_mms<T: Real>(
    g: Grid,
    t_end: f64,
    nsteps: usize,
    m: &Mms,
    fields: &MmsFields,
) -> ([f64; 2], FaceField<f64>) {
    run_mms_upwind::<T>(g, t_end, nsteps, m, fields, 0.0)
}

fn run_mms_upwind<T: Real>(
    g: Grid,
    t_end: f64,
    nsteps: usize,
    m: &Mms,
    fields: &MmsFields,
    upwind: f64,
) -> ([f64; 2], FaceField<f64>) {
    let params = FluidParams {
        rho: m.rho,
        mu: m.mu,
        upwind,
        poisson_rtol: 1e-11,
        ..FluidParams::default()
    };
    let (e, u, _) = run_mms_with::<T>(g, t_end, nsteps, fields, params);
    (e, u)
}

/// The manufactured problem with the given parameters (ρ, μ from `params`): the velocity errors
/// (max, rms) at `t_end`, the velocity, and the CG iterations of all steps.
fn run_mms_with<T: Real>(
    g: Grid,
    t_end: f64,
    nsteps: usize,
    fields: &MmsFields,
    params: FluidParams,
) -> ([f64; 2], FaceField<f64>, usize) {
    let m = Mms { rho: params.rho, mu: params.mu };
    let bnd = BoundaryBuilder::walls(g)
        .fixed_pressure_side(Side::X_LO, "open", 0.0)
        .build()
        .unwrap();
    let mut s = FluidSolver::<T>::new(g, params, bnd).unwrap();
    let mut its = 0;
    for a in 0..3 {
        for (v, e) in s.velocity_mut().c[a].iter_mut().zip(&fields.u.c[a]) {
            *v = T::from_f64(Mms::a(0.0) * e);
        }
    }
    let dt = t_end / nsteps as f64;
    let mut force = FaceField::<T>::zeros(g);
    for n in 0..nsteps {
        let t = (n as f64 + 0.5) * dt;
        let (a, da, b) = (Mms::a(t), Mms::da(t), Mms::b(t));
        for c in 0..3 {
            for i in 0..force.c[c].len() {
                let f = m.rho * (da * fields.u.c[c][i] + a * a * fields.adv.c[c][i])
                    - m.mu * a * fields.lap.c[c][i]
                    + b * fields.gp.c[c][i];
                force.c[c][i] = T::from_f64(f);
            }
        }
        its += s.step(dt, &force).unwrap().poisson.iterations;
    }
    let a_end = Mms::a(t_end);
    let mut err: f64 = 0.0;
    let (mut sq, mut cnt) = (0.0, 0usize);
    let mut out = FaceField::<f64>::zeros(g);
    for c in 0..3 {
        for i in 0..fields.u.c[c].len() {
            let v = s.velocity().c[c][i].to_f64();
            out.c[c][i] = v;
            let e = (v - a_end * fields.u.c[c][i]).abs();
            err = err.max(e);
            sq += e * e;
            cnt += 1;
        }
    }
    ([err, (sq / cnt as f64).sqrt()], out, its)
}

/// The extrapolated initial guess pⁿ + (Δt/Δt_prev)(pⁿ − pⁿ⁻¹) only changes where the pressure
/// solve starts. On the manufactured problem (pressure ∝ b(t), smooth in time), 16³, 64 steps
/// at rtol 10⁻⁹: fewer CG iterations than starting from pⁿ, and the two answers differ by less
/// than 10⁻⁶ of the discretisation error, i.e. by what the tolerance allows, not by a change of
/// method. The error against the exact solution is the same to 3 digits.
#[test]
fn extrapolated_pressure_guess_saves_iterations_and_keeps_the_answer() {
    let g = unit_grid([16, 16, 16]);
    let fields = mms_fields(g);
    let run = |extrapolate: bool| {
        let params = FluidParams { rho: 1.0, mu: 0.05, poisson_rtol: 1e-9, pressure_extrapolation: extrapolate, ..FluidParams::default() };
        run_mms_with::<f64>(g, 0.2, 64, &fields, params)
    };
    let (e_off, u_off, its_off) = run(false);
    let (e_on, u_on, its_on) = run(true);
    let diff = (0..3)
        .flat_map(|c| u_on.c[c].iter().zip(&u_off.c[c]).map(|(a, b)| (a - b).abs()).collect::<Vec<_>>())
        .fold(0.0, f64::max);
    eprintln!("CG iterations: from pⁿ {its_off}, extrapolated {its_on}; max |Δu| {diff:.3e}, errors {:.4e} / {:.4e}", e_off[0], e_on[0]);
    assert!(its_on < its_off, "extrapolated {its_on} vs {its_off} CG iterations");
    assert!(diff < 1e-6 * e_off[0], "answers differ by {diff:e}, discretisation error {:e}", e_off[0]);
    assert!((e_on[0] / e_off[0] - 1.0).abs() < 1e-3);
}

/// Velocity converges at second order in space: errors on 8³, 16³, 32³ (Δt ∝ h² so the time
/// error is negligible), observed orders log₂(e_2h/e_h) asserted ≥ 1.8 (the scheme is
/// second order; the ghost-cell closures at the sides are O(h²) globally, and 1.8 leaves room
/// for the pre-asymptotic range on an 8³ grid without admitting a first-order scheme, which
/// would show ≈ 1).
#[test]
fn manufactured_solution_second_order_in_space() {
    let m = Mms { rho: 1.0, mu: 0.05 };
    let t_end = 0.1;
    let mut errs = Vec::new();
    for &n in &[8usize, 16, 32] {
        let g = unit_grid([n, n, n]);
        let h = g.h;
        // Δt = ¼ of the viscous limit h²/(12ν), rounded to a whole number of steps.
        let dt_target = 0.25 * h * h / (12.0 * m.mu / m.rho);
        let steps = (t_end / dt_target).ceil() as usize;
        let (e, _) = run_mms::<f64>(g, t_end, steps, &m, &mms_fields(g));
        errs.push(e);
    }
    let order = |k: usize| -> Vec<f64> {
        errs.windows(2)
            .map(|w: &[[f64; 2]]| (w[0][k] / w[1][k]).log2())
            .collect()
    };
    let (omax, orms) = (order(0), order(1));
    eprintln!(
        "MMS velocity errors [max, rms] {errs:?}; observed orders max {omax:.3?}, rms {orms:.3?}"
    );
    assert!(
        orms.iter().all(|&p| p >= 1.8),
        "errors {errs:?}, rms orders {orms:?}"
    );
    assert!(omax[1] >= 1.8, "errors {errs:?}, max-norm orders {omax:?}");
}

/// The upwind bias: β = 1 (first-order upwind fluxes) turns the observed spatial order of the
/// same manufactured problem to ≈ 1 — asserted in [0.6, 1.5] on 8³/16³/32³, which a centred
/// scheme (≥ 1.8 above) fails — with larger errors than the centred scheme on the finest grid;
/// β = 0.2 stays between the two. Measured: orders 0.70, 0.86 (approaching 1 from below: on
/// 8³ the numerical viscosity |U|h/2 ≈ 0.06 exceeds ν = 0.05, so the error is pre-asymptotic),
/// rms error 1.1e-2 at 16³ and 6.2e-3 at 32³; at 16³ centred and β = 0.2 are compared.
#[test]
fn upwind_bias_is_first_order_and_between_centred_and_upwind() {
    let m = Mms { rho: 1.0, mu: 0.05 };
    let t_end = 0.1;
    let run = |n: usize, beta: f64| {
        let g = unit_grid([n, n, n]);
        let h = g.h;
        let steps = (t_end / (0.25 * h * h / (12.0 * m.mu / m.rho))).ceil() as usize;
        run_mms_upwind::<f64>(g, t_end, steps, &m, &mms_fields(g), beta).0[1]
    };
    let up: Vec<f64> = [8usize, 16, 32].iter().map(|&n| run(n, 1.0)).collect();
    let orders: Vec<f64> = up.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    let centred = run(16, 0.0);
    let blend = run(16, 0.2);
    eprintln!("upwind β = 1 rms errors {up:?}, orders {orders:.3?}; 16³: centred {centred:.3e}, β = 0.2 {blend:.3e}");
    assert!(orders.iter().all(|&p| (0.6..=1.5).contains(&p)), "β = 1 orders {orders:?} (errors {up:?})");
    assert!(up[1] > 2.0 * centred, "upwind error {} not above centred {centred}", up[1]);
    assert!(blend > centred && blend < up[1], "β = 0.2 error {blend} not between centred {centred} and upwind {}", up[1]);
}

/// Second order in time: on one grid (16³) with Δt, Δt/2, Δt/4, the differences between
/// successive solutions shrink by 2^p with p ≥ 1.8 (AB2 with the midpoint force is second
/// order; forward Euler would give p ≈ 1). The spatial error cancels in the differences.
#[test]
fn manufactured_solution_second_order_in_time() {
    let m = Mms { rho: 1.0, mu: 0.05 };
    let g = unit_grid([16, 16, 16]);
    let fields = mms_fields(g);
    let t_end = 0.2;
    let base = 64; // Δt = 3.1e-3 ≈ 0.5 of the viscous limit h²/(12ν) = 6.5e-3 s
    let sols: Vec<FaceField<f64>> = [base, 2 * base, 4 * base]
        .iter()
        .map(|&k| run_mms::<f64>(g, t_end, k, &m, &fields).1)
        .collect();
    let diff = |x: &FaceField<f64>, y: &FaceField<f64>| {
        (0..3)
            .flat_map(|c| {
                x.c[c]
                    .iter()
                    .zip(&y.c[c])
                    .map(|(a, b)| (a - b).abs())
                    .collect::<Vec<_>>()
            })
            .fold(0.0, f64::max)
    };
    let d1 = diff(&sols[0], &sols[1]);
    let d2 = diff(&sols[1], &sols[2]);
    let p = (d1 / d2).log2();
    eprintln!("time refinement differences {d1:.3e}, {d2:.3e}: observed order {p:.3}");
    assert!(p >= 1.8, "observed temporal order {p}");
}

/// f32 storage gives the f64 answer to within its rounding: on 16³ the two runs differ by far
/// less than the discretisation error (here < 5 % of it; f32 round-off is ~1e-7 relative).
#[test]
fn f32_matches_f64_below_discretisation_error() {
    let m = Mms { rho: 1.0, mu: 0.05 };
    let g = unit_grid([16, 16, 16]);
    let fields = mms_fields(g);
    let ([e64, _], u64) = run_mms::<f64>(g, 0.05, 10, &m, &fields);
    let (_, u32_) = run_mms::<f32>(g, 0.05, 10, &m, &fields);
    let d = (0..3)
        .flat_map(|c| {
            u64.c[c]
                .iter()
                .zip(&u32_.c[c])
                .map(|(a, b)| (a - b).abs())
                .collect::<Vec<_>>()
        })
        .fold(0.0, f64::max);
    eprintln!("f64 error {e64:.3e}, |f32 − f64| {d:.3e}");
    assert!(
        d < 0.05 * e64,
        "f32 differs by {d:e}, discretisation error {e64:e}"
    );
}

// ---------------------------------------------------------------------------------------------
// Poiseuille flow in a square duct between two pressure patches

/// Square duct [0, a]², −μΔu = G, u = 0 on the walls (White, Viscous Fluid Flow, §3.3.3):
/// u = (16 G a²/(μ π⁴)) Σ_{m,n odd} sin(mπy/a) sin(nπz/a) / (m n (m² + n²)),
/// Q = (64 G a⁴/(μ π⁶)) Σ_{m,n odd} 1/(m² n² (m² + n²)).
fn duct_exact(g_over_mu: f64, a: f64, y: f64, z: f64) -> f64 {
    let mut s = 0.0;
    for m in (1..200).step_by(2) {
        for n in (1..200).step_by(2) {
            let (mf, nf) = (m as f64, n as f64);
            s +=
                (mf * PI * y / a).sin() * (nf * PI * z / a).sin() / (mf * nf * (mf * mf + nf * nf));
        }
    }
    16.0 * g_over_mu * a * a / PI.powi(4) * s
}

fn duct_flow_exact(g_over_mu: f64, a: f64) -> f64 {
    let mut s = 0.0;
    for m in (1..2001).step_by(2) {
        for n in (1..2001).step_by(2) {
            let (mf, nf) = (m as f64, n as f64);
            s += 1.0 / (mf * mf * nf * nf * (mf * mf + nf * nf));
        }
    }
    64.0 * g_over_mu * a.powi(4) / PI.powi(6) * s
}

/// Ports on x− (inlet, P_in) and x+ (outlet, 0), walls on y± and z±; start at rest, run to
/// steady state. Returns (relative flow error at the outlet port, max profile error relative
/// to the peak velocity, |Q_in − Q_out|/Q).
fn duct_run(m: usize) -> (f64, f64, f64) {
    let g = Grid::new([4, m, m], 1.0 / m as f64, [0.0; 3]);
    let bnd = BoundaryBuilder::walls(g)
        .port_side(Side::X_LO, "inlet", PortKind::Inlet)
        .port_side(Side::X_HI, "outlet", PortKind::Outlet)
        .build()
        .unwrap();
    let (rho, mu) = (1.0, 1.0);
    let mut s = FluidSolver::<f64>::new(
        g,
        FluidParams {
            rho,
            mu,
            poisson_rtol: 1e-10,
            ..FluidParams::default()
        },
        bnd,
    )
    .unwrap();
    let dp = 8.0;
    s.set_port_pressure(0, dp);
    s.set_port_pressure(1, 0.0);
    let len = g.extent()[0];
    let gm = dp / len / mu;
    let f = FaceField::zeros(g);
    let dt = 0.5 * s.dt_viscous();
    // Slowest mode decays as exp(−2π²ν t): t = 1.2 leaves e^{−23.7} ≈ 5e-11 of the transient.
    let steps = (1.2 / dt).ceil() as usize;
    for _ in 0..steps {
        s.step(dt, &f).unwrap();
    }
    let q = s.port_flows();
    let qe = duct_flow_exact(gm, 1.0);
    let d = g.dims(Loc::Face(0));
    let mut perr: f64 = 0.0;
    let umax = duct_exact(gm, 1.0, 0.5, 0.5);
    for k in 0..m {
        for j in 0..m {
            for i in 0..=4 {
                let x = g.position(Loc::Face(0), i, j, k);
                let v = s.velocity().c[0][Grid::index(d, i, j, k)];
                perr = perr.max((v - duct_exact(gm, 1.0, x[1], x[2])).abs() / umax);
            }
        }
    }
    ((q[1] - qe).abs() / qe, perr, (q[0] - q[1]).abs() / qe)
}

/// Steady pressure-driven flow through the paper-style boundaries reproduces the series
/// solution, converging at second order in the flow rate between 8² and 16² (order ≥ 1.8),
/// with inflow = outflow to the solver tolerance. Magnitudes on 16²: the ghost-cell no-slip
/// closure shifts the profile by O(h²) (for plane Poiseuille exactly h²G/(8μ), a relative flow
/// error of 1.5 h² = 0.6 % at h = 1/16; the duct has two wall pairs and corners), so the flow
/// rate is asserted to 2.5 % and the profile to 1.5 % of the peak.
#[test]
fn poiseuille_square_duct_between_pressure_patches() {
    let (q8, p8, _) = duct_run(8);
    let (q16, p16, mass) = duct_run(16);
    eprintln!("duct: flow error {q8:.3e} (8²), {q16:.3e} (16²); profile error {p8:.3e}, {p16:.3e}; |Qin−Qout|/Q {mass:.1e}");
    assert!(q16 < 0.025, "flow error {q16}");
    assert!(p16 < 0.015, "profile error {p16}");
    assert!(
        (q8 / q16).log2() >= 1.8,
        "flow-rate order {}",
        (q8 / q16).log2()
    );
    // Steady and divergence-free: the two port flows agree to the Poisson tolerance (1e-10
    // relative) plus the remaining transient (5e-11); 1e-7 leaves margin.
    assert!(mass < 1e-7, "inflow − outflow = {mass:e} of Q");
}

// ---------------------------------------------------------------------------------------------
// Projection and stability

/// After one step from a velocity that is far from divergence-free, max |D u| is at the
/// pressure solver's tolerance: it equals the reported value (which is computed from the
/// residual) and is ≤ rtol·‖b‖₂ · Δt/(ρh²), many orders below the initial divergence.
#[test]
fn divergence_after_projection_is_at_solver_tolerance() {
    let g = unit_grid([12, 16, 20]);
    let bnd = BoundaryBuilder::paper(g)
        .port(Side::Z_HI, "outlet", PortKind::Outlet, |x| {
            x[0] > 0.3 && x[1] > 0.3
        })
        .build()
        .unwrap();
    let mut s = FluidSolver::<f64>::new(
        g,
        FluidParams {
            poisson_rtol: 1e-10,
            ..FluidParams::default()
        },
        bnd,
    )
    .unwrap();
    s.set_port_pressure(0, 100.0);
    for a in 0..3 {
        let r = noise(10 + a as u64, s.velocity().c[a].len());
        for (v, x) in s.velocity_mut().c[a].iter_mut().zip(r) {
            *v = x;
        }
    }
    let mut div = CellField::zeros(g);
    divergence(s.velocity(), &mut div);
    let before = div.max_abs();
    let rep = s.step(1e-3, &FaceField::zeros(g)).unwrap();
    divergence(s.velocity(), &mut div);
    let after = div.max_abs();
    eprintln!(
        "max|div u| {before:.3e} → {after:.3e} (reported {:.3e}, {} CG its)",
        rep.max_divergence, rep.poisson.iterations
    );
    // The reported value is the residual identity D u = −Δt/(ρh²) r; the direct computation
    // agrees up to the round-off of forming D u (1e-10 of the O(1/h) velocity differences).
    assert!(
        (after - rep.max_divergence).abs() <= 1e-9 * before,
        "{after:e} vs reported {:e}",
        rep.max_divergence
    );
    assert!(
        after < 1e-7 * before,
        "divergence only reduced from {before:e} to {after:e}"
    );
}

/// `step_averaging` is `step` plus ½(uⁿ + uⁿ⁺¹) written in the projection's pass: the same
/// uⁿ⁺¹ and report, and the mean equal bitwise to the one formed from copies (the same
/// arithmetic, half·(uⁿ + uⁿ⁺¹), on every face, patch and wall faces included). A mean field on
/// another grid is refused and nothing is advanced.
#[test]
fn step_averaging_is_step_plus_the_mean_of_both_velocities() {
    let g = unit_grid([10, 12, 14]);
    let bnd = || {
        BoundaryBuilder::paper(g)
            .port(Side::Z_LO, "inlet", PortKind::Inlet, |x| x[0] > 0.3 && x[1] > 0.3)
            .port(Side::Z_HI, "outlet", PortKind::Outlet, |x| x[0] < 0.7)
            .build()
            .unwrap()
    };
    let mk = || {
        let mut s = FluidSolver::<f64>::new(g, FluidParams::default(), bnd()).unwrap();
        s.set_port_pressure(0, 300.0);
        s.set_port_pressure(1, 100.0);
        for a in 0..3 {
            let r = noise(20 + a as u64, s.velocity().c[a].len());
            for (v, x) in s.velocity_mut().c[a].iter_mut().zip(r) {
                *v = x;
            }
        }
        s
    };
    let (mut plain, mut fused) = (mk(), mk());
    let body = FaceField::zeros(g);
    let mut mean = FaceField::zeros(g);
    for step in 0..3 {
        let before = plain.velocity().clone();
        let r0 = plain.step(1e-3, &body).unwrap();
        let r1 = fused.step_averaging(1e-3, &body, &mut mean).unwrap();
        assert_eq!(r0.max_velocity, r1.max_velocity, "step {step}");
        for a in 0..3 {
            assert_eq!(plain.velocity().c[a], fused.velocity().c[a], "step {step} component {a}");
            for (i, ((m, u0), u1)) in mean.c[a].iter().zip(&before.c[a]).zip(&plain.velocity().c[a]).enumerate() {
                assert_eq!(m.to_bits(), (0.5 * (u0 + u1)).to_bits(), "step {step} component {a} face {i}");
            }
        }
    }
    let mut other = FaceField::zeros(unit_grid([10, 12, 16]));
    let steps = fused.step_count();
    let e = fused.step_averaging(1e-3, &body, &mut other).unwrap_err();
    assert!(matches!(e, FluidError::GridMismatch { .. }), "{e}");
    assert_eq!(fused.step_count(), steps);
}

/// A time step above the viscous limit is refused with the instability error, naming the
/// largest stable Δt; nothing is advanced.
#[test]
fn too_large_dt_is_an_instability_error_not_a_nan() {
    let g = unit_grid([8, 8, 8]);
    let bnd = BoundaryBuilder::walls(g).build().unwrap();
    let mut s = FluidSolver::<f64>::new(
        g,
        FluidParams {
            mu: 1.0,
            ..FluidParams::default()
        },
        bnd,
    )
    .unwrap();
    let lim = s.dt_viscous();
    match s.step(3.0 * lim, &FaceField::zeros(g)) {
        Err(FluidError::Unstable {
            step, dt_stable, ..
        }) => {
            assert_eq!(step, 1);
            assert!((dt_stable - lim).abs() <= 1e-15 * lim);
        }
        other => panic!("expected Unstable, got {other:?}"),
    }
    assert_eq!(s.step_count(), 0);
}

/// A flow driven ever faster (a huge pressure drop, almost no viscosity) stops with the
/// instability error as soon as the CFL limit is crossed, with a location inside the box and
/// a finite stable-Δt estimate below the Δt used — never with a NaN in the fields.
#[test]
fn runaway_flow_stops_at_the_cfl_limit() {
    let g = Grid::new([8, 8, 8], 0.1, [0.0; 3]);
    let bnd = BoundaryBuilder::walls(g)
        .port_side(Side::X_LO, "in", PortKind::Inlet)
        .port_side(Side::X_HI, "out", PortKind::Outlet)
        .build()
        .unwrap();
    let mut s = FluidSolver::<f64>::new(
        g,
        FluidParams {
            mu: 1e-4,
            ..FluidParams::default()
        },
        bnd,
    )
    .unwrap();
    s.set_port_pressure(0, 1e4);
    let f = FaceField::zeros(g);
    let dt = 1e-3;
    let mut failed = None;
    for _ in 0..1000 {
        match s.step(dt, &f) {
            Ok(_) => {}
            Err(e) => {
                failed = Some(e);
                break;
            }
        }
    }
    match failed {
        Some(FluidError::Unstable {
            step,
            location,
            cfl,
            dt_stable,
            ..
        }) => {
            assert!(step > 1, "failed at step {step}");
            assert!(cfl > 0.5 && cfl.is_finite());
            assert!(dt_stable < dt && dt_stable > 0.0);
            let e = g.extent();
            assert!(
                (0..3).all(|a| location[a] >= 0.0 && location[a] <= e[a]),
                "location {location:?}"
            );
        }
        other => panic!("expected an Unstable error, got {other:?}"),
    }
    assert!(s
        .velocity()
        .c
        .iter()
        .all(|c| c.iter().all(|v| v.is_finite())));
}

/// A non-finite body force (e.g. from a broken structure) is reported as an instability at its
/// location, not propagated.
#[test]
fn non_finite_force_is_located() {
    let g = unit_grid([8, 8, 8]);
    let bnd = BoundaryBuilder::paper(g).build().unwrap();
    let mut s = FluidSolver::<f64>::new(g, FluidParams::default(), bnd).unwrap();
    let mut f = FaceField::<f64>::zeros(g);
    let d = g.dims(Loc::Face(1));
    f.c[1][Grid::index(d, 3, 4, 5)] = f64::NAN;
    match s.step(1e-4, &f) {
        Err(e @ FluidError::Unstable { .. }) => {
            let FluidError::Unstable { location, cfl, dt_stable, ref what, .. } = e else { unreachable!() };
            let x = g.position(Loc::Face(1), 3, 4, 5);
            assert_eq!(location, x, "{what}");
            // uⁿ = 0 here: its CFL number is 0, and the message carries no NaN.
            assert_eq!(cfl, 0.0, "{e}");
            assert!(dt_stable.is_finite() && dt_stable > 0.0, "{e}");
            assert!(!e.to_string().contains("NaN"), "{e}");
        }
        other => panic!("expected Unstable, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Ports, penalties, parallel determinism, output

/// Port flow signs follow lpn: forward flow from an inlet on a high side to an outlet on a
/// low side is positive at both ports; fixed patches are not ports.
#[test]
fn port_flow_signs_follow_the_circulation_convention() {
    let g = unit_grid([8, 8, 8]);
    let bnd = BoundaryBuilder::walls(g)
        .port_side(Side::Y_HI, "lv", PortKind::Inlet)
        .port_side(Side::Y_LO, "ao", PortKind::Outlet)
        .fixed_pressure(Side::Z_LO, "vent", 0.0, |x| x[0] < 0.25)
        .build()
        .unwrap();
    let mut s = FluidSolver::<f64>::new(
        g,
        FluidParams {
            mu: 0.5,
            poisson_rtol: 1e-11,
            ..FluidParams::default()
        },
        bnd,
    )
    .unwrap();
    assert_eq!(s.ports().len(), 2);
    s.set_port_pressure(0, 50.0);
    s.set_port_pressure(1, 50.0);
    assert!(s.try_set_port_pressure(2, 1.0).is_err());
    assert!(s.try_set_port_pressure(0, f64::NAN).is_err());
    // The Result-less setter reports the bad value at the next step instead of dropping it.
    s.set_port_pressure(5, 1.0);
    assert!(matches!(
        s.step(1e-3, &FaceField::zeros(g)),
        Err(FluidError::NoSuchPort { port: 5, count: 2 })
    ));
    let f = FaceField::zeros(g);
    for _ in 0..20 {
        s.step(1e-3, &f).unwrap();
    }
    // Both ports at 50 push fluid out through the 0-pressure vent: inflow at the inlet is
    // positive, "forward" flow at the outlet (out of the domain) is negative.
    let q = s.port_flows();
    let vent = s.patch_outflows()[2];
    assert!(
        q[0] > 0.0 && q[1] < 0.0 && vent > 0.0,
        "flows {q:?}, vent {vent}"
    );
    // Mass balance over all patches: Σ outflow = 0 to the solver tolerance.
    let total: f64 = s.patch_outflows().iter().sum();
    assert!(total.abs() < 1e-8 * vent, "net outflow {total:e}");
}

/// Flow averaging pulls the inlet's normal velocity toward its mean and its tangential
/// velocity toward 0; backflow stabilisation damps only the faces that oppose the net flux.
#[test]
fn penalties_average_the_inlet_and_damp_only_backflow() {
    let g = unit_grid([8, 8, 8]);
    let bnd = BoundaryBuilder::walls(g)
        .port_side(Side::X_LO, "in", PortKind::Inlet)
        .port_side(Side::X_HI, "out", PortKind::Outlet)
        .build()
        .unwrap();
    let params = FluidParams {
        mu: 1e-3,
        convection: Convection::Off,
        ..FluidParams::default()
    };
    let mut s = FluidSolver::<f64>::new(g, params, bnd).unwrap();
    let pen = Penalties {
        inlet_averaging: true,
        outlet_backflow: true,
        ..Penalties::none()
    };
    s.set_penalties(pen).unwrap();
    // Non-uniform inflow at x−; at x+ a net outflow with one backflowing face.
    let d = g.dims(Loc::Face(0));
    for k in 0..8 {
        for j in 0..8 {
            s.velocity_mut().c[0][Grid::index(d, 0, j, k)] = 1.0 + 0.5 * ((j + k) % 2) as f64;
            s.velocity_mut().c[0][Grid::index(d, 8, j, k)] =
                if (j, k) == (3, 3) { -1.0 } else { 1.0 };
        }
    }
    let spread = |s: &FluidSolver<f64>| {
        let v: Vec<f64> = (0..64)
            .map(|t| s.velocity().c[0][Grid::index(d, 0, t % 8, t / 8)])
            .collect();
        let mean = v.iter().sum::<f64>() / 64.0;
        v.iter().map(|x| (x - mean).abs()).fold(0.0, f64::max)
    };
    let before = spread(&s);
    // Isolate the penalties: compare one step with and without them.
    let mut plain = FluidSolver::<f64>::new(g, s.params().clone(), s.boundary().clone()).unwrap();
    plain.velocity_mut().c = s.velocity().c.clone();
    let f = FaceField::zeros(g);
    let dt = 1e-4;
    s.step(dt, &f).unwrap();
    plain.step(dt, &f).unwrap();
    let (with, without) = (spread(&s), spread(&plain));
    eprintln!("inlet non-uniformity {before:.3} → {with:.3} with averaging, {without:.3} without");
    // κ_f = ¼ removes a quarter of the deviation at the boundary face in one step (weight 1
    // there); the projection redistributes, so require a clear reduction: < 0.9 of the
    // unpenalised result.
    assert!(with < 0.9 * without, "{with} vs {without}");
}

/// Results are bitwise identical on 1 and 2 threads (fixed-order reductions, one writer per
/// value).
#[test]
fn bitwise_identical_on_one_and_two_threads() {
    let g = unit_grid([8, 12, 16]);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let bnd = BoundaryBuilder::paper(g)
                .port(Side::X_HI, "in", PortKind::Inlet, |x| x[2] < 0.5)
                .port(Side::Z_HI, "out", PortKind::Outlet, |x| x[0] < 0.3)
                .build()
                .unwrap();
            let mut s = FluidSolver::<f64>::new(g, FluidParams::default(), bnd).unwrap();
            s.set_penalties(Penalties::paper()).unwrap();
            s.set_port_pressure(0, 200.0);
            s.set_port_pressure(1, 20.0);
            let f = FaceField::from_fn(g, |a, x| if a == 2 { 10.0 * x[0] } else { 0.0 });
            for _ in 0..5 {
                s.step(2e-4, &f).unwrap();
            }
            (s.velocity().clone(), s.pressure().clone())
        })
    };
    let (u1, p1) = run(1);
    let (u2, p2) = run(2);
    assert!(u1 == u2 && p1 == p2, "results differ between thread counts");
}

/// The VTK file has the legacy header, the grid's dimensions and the right payload size.
#[test]
fn vtk_output_has_header_and_payload() {
    let g = Grid::new([4, 3, 2], 0.5, [1.0, 2.0, 3.0]);
    let bnd = BoundaryBuilder::walls(g).build().unwrap();
    let mut s = FluidSolver::<f64>::new(g, FluidParams::default(), bnd).unwrap();
    s.set_interior_mask(&[true; 24]).unwrap();
    assert!(s.set_interior_mask(&[true; 3]).is_err());
    let path = std::env::temp_dir().join(format!("cusp-fluid-test-{}.vtk", std::process::id()));
    s.write_vtk(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    let text = String::from_utf8_lossy(&bytes);
    assert!(text.starts_with("# vtk DataFile Version 3.0"));
    assert!(
        text.contains("DIMENSIONS 5 4 3")
            && text.contains("SPACING 0.5 0.5 0.5")
            && text.contains("CELL_DATA 24")
    );
    // 24 cells: velocity 3×8 bytes, pressure 8 bytes, mask 4 bytes each, plus headers.
    assert!(bytes.len() > 24 * (24 + 8 + 4));
}

/// Bad input is refused with what would be valid.
#[test]
fn bad_parameters_are_named() {
    {
        let g = unit_grid([8, 8, 8]);
        let p = FluidParams { upwind: 1.5, ..FluidParams::default() };
        let e = FluidSolver::<f64>::new(g, p, BoundaryBuilder::walls(g).build().unwrap()).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("upwind") && e.contains("[0, 1]"), "{e}");
    }
    let g = unit_grid([8, 8, 8]);
    let bnd = BoundaryBuilder::walls(g).build().unwrap();
    let e = FluidSolver::<f64>::new(
        g,
        FluidParams {
            rho: -1.0,
            ..FluidParams::default()
        },
        bnd.clone(),
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("rho"), "{e}");
    let e = BoundaryBuilder::walls(g)
        .port(Side::X_LO, "nowhere", PortKind::Inlet, |_| false)
        .build()
        .unwrap_err();
    assert!(e.to_string().contains("nowhere"), "{e}");
    let mut s = FluidSolver::<f64>::new(g, FluidParams::default(), bnd).unwrap();
    assert!(matches!(
        s.step(f64::NAN, &FaceField::zeros(g)),
        Err(FluidError::BadParameter { name: "dt", .. })
    ));
    let other = FaceField::<f64>::zeros(unit_grid([8, 8, 4]));
    assert!(matches!(
        s.step(1e-4, &other),
        Err(FluidError::GridMismatch { .. })
    ));
}

/// Start-up clamp and exterior damping are exact identities on an inviscid, non-convecting,
/// divergence-free flow (the step is then linear and the projection the identity): the clamp,
/// and an all-outside mask, scale every velocity by 1 − κ_f = 0.75 per step; an all-inside
/// mask leaves it unchanged. With η/ρ = r held fixed (`Penalties::rate`) the factor is 1 − r Δt
/// instead (Δt = 1e-3 s here: r = 100 gives 0.9, r = 1500 gives −0.5), and r Δt ≥ 2 is refused
/// as unstable before anything moves. Tolerance 1e-9 of max|u|: the Poisson tolerance (1e-11)
/// times the conditioning, with room for round-off.
#[test]
fn startup_clamp_and_exterior_damping_scale_the_flow_by_three_quarters() {
    let g = unit_grid([8, 8, 8]);
    let fields = mms_fields(g);
    let run = |pen: Penalties, inside: Option<bool>| {
        let bnd = BoundaryBuilder::walls(g).build().unwrap();
        let params = FluidParams {
            mu: 0.0,
            convection: Convection::Off,
            poisson_rtol: 1e-11,
            ..FluidParams::default()
        };
        let mut s = FluidSolver::<f64>::new(g, params, bnd).unwrap();
        s.set_penalties(pen).unwrap();
        if let Some(v) = inside {
            s.set_interior_mask(&vec![v; g.cells()]).unwrap();
        }
        s.velocity_mut().c = fields.u.c.clone();
        s.step(1e-3, &FaceField::zeros(g)).unwrap();
        // Ratio at the largest exact value, then the deviation from that ratio everywhere.
        let (mut best, mut ratio) = (0.0f64, 0.0);
        for c in 0..3 {
            for (v, e) in s.velocity().c[c].iter().zip(&fields.u.c[c]) {
                if e.abs() > best {
                    best = e.abs();
                    ratio = v / e;
                }
            }
        }
        let mut worst: f64 = 0.0;
        for c in 0..3 {
            for (v, e) in s.velocity().c[c].iter().zip(&fields.u.c[c]) {
                worst = worst.max((v - ratio * e).abs());
            }
        }
        (ratio, worst)
    };
    let umax = fields.u.max_abs();
    let mut div = CellField::zeros(g);
    divergence(&fields.u, &mut div);
    // The premise: the sampled field is discretely divergence-free (for g = sin², the MAC
    // differences of g(x)g'(y) and g'(x)g(y) both equal π sin2πx sin2πy · sin(πh)/(πh)).
    assert!(
        div.max_abs() < 1e-12 * umax / g.h,
        "sampled field has divergence {:e}",
        div.max_abs()
    );
    let clamp = Penalties {
        startup_until: 0.1,
        ..Penalties::none()
    };
    let exterior = Penalties {
        exterior_damping: true,
        ..Penalties::none()
    };
    let fixed = |r: f64, p: &Penalties| Penalties { rate: Some(r), ..p.clone() };
    for (name, pen, mask, expect) in [
        ("clamp", clamp.clone(), None, 0.75),
        ("all outside", exterior.clone(), Some(false), 0.75),
        ("all inside", exterior.clone(), Some(true), 1.0),
        ("clamp, η/ρ = 100/s", fixed(100.0, &clamp), None, 0.9),
        ("all outside, η/ρ = 1500/s", fixed(1500.0, &exterior), Some(false), -0.5),
    ] {
        let (ratio, worst) = run(pen, mask);
        assert!(
            (ratio - expect).abs() < 1e-9 && worst < 1e-9 * umax,
            "{name}: ratio {ratio}, deviation {worst:e}"
        );
    }
    // Past the explicit limit Δt < 2ρ/η: refused with the limit named, the state untouched.
    let bnd = BoundaryBuilder::walls(g).build().unwrap();
    let mut s = FluidSolver::<f64>::new(g, FluidParams { mu: 0.0, convection: Convection::Off, ..FluidParams::default() }, bnd).unwrap();
    s.set_penalties(fixed(2500.0, &clamp)).unwrap();
    s.velocity_mut().c = fields.u.c.clone();
    match s.step(1e-3, &FaceField::zeros(g)) {
        Err(FluidError::Unstable { dt_stable, what, .. }) => {
            assert!((dt_stable - 8e-4).abs() < 1e-15, "largest stable Δt {dt_stable}");
            assert!(what.contains("penalty"), "{what}");
        }
        other => panic!("expected the penalty instability error, got {other:?}"),
    }
    assert_eq!(s.velocity().c, fields.u.c, "a refused step must leave the velocity as it was");
    assert_eq!(s.step_count(), 0);
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            s.set_penalties(fixed(bad, &clamp)),
            Err(FluidError::BadParameter { name: "penalty rate", .. })
        ));
    }
}

// ---------------------------------------------------------------------------------------------
// Outflow closure: tangential momentum leaves through an outlet patch

/// A duct (walls on x±, y±; pressure ports at z− and z+, both 0) with a plug flow W = 100 cm/s
/// and a swirl blob near the inlet, blood-like ν = 0.035 cm²/s, h = 0.1 cm (the paper's
/// resolution: cell Reynolds number Wh/ν ≈ 290). The swirl is the discrete curl of a
/// streamfunction on the z-edges, so it is exactly divergence-free. Returns, over a run of
/// three transit times: the largest tangential speed seen (relative to the initial one), the
/// largest tangential speed in the last cell row under the outlet (relative), and the
/// tangential kinetic energy left at the end (relative to the initial).
fn swirl_through_outlet() -> Result<(f64, f64, f64), FluidError> {
    let (m, nz, h) = (16usize, 32usize, 0.1);
    let g = Grid::new([m, m, nz], h, [0.0; 3]);
    let bnd = BoundaryBuilder::walls(g)
        .port_side(Side::Z_LO, "inlet", PortKind::Inlet)
        .port_side(Side::Z_HI, "outlet", PortKind::Outlet)
        .build()
        .unwrap();
    let mut s = FluidSolver::<f64>::new(
        g,
        FluidParams {
            rho: 1.06,
            mu: 0.035 * 1.06,
            poisson_rtol: 1e-10,
            ..FluidParams::default()
        },
        bnd,
    )
    .unwrap();
    s.set_port_pressure(0, 0.0);
    s.set_port_pressure(1, 0.0);
    let w0 = 100.0;
    let side = m as f64 * h;
    let (z0, len) = (0.3, 1.2);
    // ψ at the z-edge (i h, j h, (k + ½) h): zero on the walls, a bump of length `len` in z.
    let psi = |i: usize, j: usize, k: usize| {
        let (x, y, z) = (i as f64 * h, j as f64 * h, (k as f64 + 0.5) * h);
        let bz = if z > z0 && z < z0 + len { (PI * (z - z0) / len).sin().powi(2) } else { 0.0 };
        30.0 * (PI * x / side).sin().powi(2) * (PI * y / side).sin().powi(2) * bz
    };
    let dx = g.dims(Loc::Face(0));
    let dy = g.dims(Loc::Face(1));
    {
        let u = s.velocity_mut();
        for k in 0..nz {
            for j in 0..m {
                for i in 0..=m {
                    u.c[0][Grid::index(dx, i, j, k)] = (psi(i, j + 1, k) - psi(i, j, k)) / h;
                }
            }
            for j in 0..=m {
                for i in 0..m {
                    u.c[1][Grid::index(dy, i, j, k)] = -(psi(i + 1, j, k) - psi(i, j, k)) / h;
                }
            }
        }
        for v in u.c[2].iter_mut() {
            *v = w0;
        }
    }
    let tangential = |s: &FluidSolver<f64>, top_only: bool| {
        let u = s.velocity();
        let (mut umax, mut e): (f64, f64) = (0.0, 0.0);
        for (c, d) in [(0, dx), (1, dy)] {
            for k in 0..nz {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let v = u.c[c][Grid::index(d, i, j, k)];
                        e += v * v;
                        if !top_only || k == nz - 1 {
                            umax = umax.max(v.abs());
                        }
                    }
                }
            }
        }
        (umax, e)
    };
    let (ut0, e0) = tangential(&s, false);
    let f = FaceField::zeros(g);
    let dt = 1e-4; // CFL 0.1 for the plug, far below the viscous limit
    let t_end = 3.0 * nz as f64 * h / w0;
    let (mut ut_max, mut ut_top): (f64, f64) = (0.0, 0.0);
    for _ in 0..(t_end / dt).round() as usize {
        s.step(dt, &f)?;
        ut_max = ut_max.max(tangential(&s, false).0);
        ut_top = ut_top.max(tangential(&s, true).0);
    }
    let e_end = tangential(&s, false).1;
    Ok((ut_max / ut0, ut_top / ut0, e_end / e0))
}

/// The swirl is carried out of the outlet: over three transit times no tangential speed grows
/// beyond the initial one by more than the centred scheme's dispersive overshoot (measured
/// 1.017; 5 % allowed), the last row under the outlet never exceeds the initial maximum
/// (measured 0.68), and less than 1 % of the tangential energy is left (measured 0.24 %).
/// With a zero edge flux at the outlet (the earlier closure) the same run piles the
/// swirl up in the last row, |u_y| = 186 cm/s = 3.2× the initial maximum at z = 3.15 cm, and
/// stops with the CFL error at step 217 — the failure of the 0.1 cm beats at peak systole.
#[test]
fn tangential_momentum_leaves_through_an_outflow_patch() {
    let (all, top, left) = match swirl_through_outlet() {
        Ok(r) => r,
        Err(e) => panic!("the swirl did not get out: {e}"),
    };
    eprintln!("swirl through the outlet: max |u_t| {all:.3} (all), {top:.3} (last row) of the initial; energy left {left:.3e}");
    assert!(all < 1.05, "tangential speed grew to {all} of the initial");
    assert!(top < 1.0, "the last row under the outlet reached {top} of the initial speed");
    assert!(left < 1e-2, "{left} of the tangential energy is left after three transits");
}

/// The projection (interior rows as vector loops, the scan re-run face by face only in rows
/// that can change it) gives bitwise the face-by-face form: u, the mean, and the scan's
/// largest |u|, its face and the first non-finite face, f64 and f32, with pressure patches,
/// walls, a spike and non-finite values placed in interior rows and on a side.
#[test]
fn projection_rows_are_bitwise_the_face_by_face_form() {
    fn check<T: Real>(spike: Option<(usize, usize, f64)>, bad: Option<(usize, usize, f64)>) {
        let g = unit_grid([11, 6, 7]);
        let bnd = BoundaryBuilder::paper(g)
            .port(Side::Z_LO, "inlet", PortKind::Inlet, |x| x[0] > 0.3)
            .port(Side::X_HI, "outlet", PortKind::Outlet, |x| x[1] < 0.5)
            .build()
            .unwrap();
        let mut us: FaceField<T> = FaceField::zeros(g);
        let mut u: FaceField<T> = FaceField::zeros(g);
        for a in 0..3 {
            for (v, x) in us.c[a].iter_mut().zip(noise(3 + a as u64, g.len(Loc::Face(a)))) {
                *v = T::from_f64(x);
            }
            for (v, x) in u.c[a].iter_mut().zip(noise(9 + a as u64, g.len(Loc::Face(a)))) {
                *v = T::from_f64(x);
            }
        }
        for (a, idx, v) in spike.into_iter().chain(bad) {
            us.c[a][idx] = T::from_f64(v);
        }
        let mut p: CellField<T> = CellField::zeros(g);
        for (v, x) in p.v.iter_mut().zip(noise(17, g.cells())) {
            *v = T::from_f64(50.0 * x);
        }
        let dt_rho = T::from_f64(1e-3 / 1.06);
        let (mut mean, u0) = (FaceField::zeros(g), u.clone());
        let scan = project(&g, &bnd, &us, &p, dt_rho, &mut u, Some(&mut mean));
        // The face-by-face form.
        let n = g.n;
        let coef = dt_rho * T::from_f64(1.0 / g.h);
        for a in 0..3 {
            let d = g.dims(Loc::Face(a));
            let st = [1, n[0], n[0] * n[1]][a];
            let mut best = (0.0f64, 0usize, None::<usize>);
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let q = [i, j, k];
                        let idx = Grid::index(d, i, j, k);
                        let v = if q[a] == 0 || q[a] == n[a] {
                            let side = Side::ALL[2 * a + (q[a] == n[a]) as usize];
                            let [t0, t1] = side.tangential();
                            let f = bnd.faces[side.id()][q[t0] + g.side_dims(side)[0] * q[t1]];
                            if f == boundary::WALL {
                                T::ZERO
                            } else {
                                let pb = T::from_f64(bnd.patches()[f as usize].pressure);
                                let two = T::from_f64(2.0);
                                if q[a] == 0 {
                                    us.c[a][idx] - coef * two * (p.v[Grid::index(n, i, j, k)] - pb)
                                } else {
                                    let mut c = q;
                                    c[a] -= 1;
                                    us.c[a][idx] - coef * two * (pb - p.v[Grid::index(n, c[0], c[1], c[2])])
                                }
                            }
                        } else {
                            let c = Grid::index(n, i, j, k);
                            us.c[a][idx] - coef * (p.v[c] - p.v[c - st])
                        };
                        let m = T::from_f64(0.5) * (u0.c[a][idx] + v);
                        assert_eq!((u.c[a][idx].to_f64().to_bits(), mean.c[a][idx].to_f64().to_bits()), (v.to_f64().to_bits(), m.to_f64().to_bits()), "{} face {q:?} of component {a}", T::NAME);
                        let av = v.to_f64().abs();
                        if av > best.0 {
                            best = (av, idx, best.2);
                        }
                        if !v.is_finite() && best.2.is_none() {
                            best.2 = Some(idx);
                        }
                    }
                }
            }
            let s = &scan[a];
            assert_eq!((s.max.to_bits(), s.argmax, s.nonfinite), (best.0.to_bits(), best.1, best.2), "{} scan of component {a}", T::NAME);
        }
    }
    // Interior faces of component 0 (i = 5, j = 2, k = 3, and the same face one plane up,
    // after the spike: its row holds no larger finite |u|), and component 2 on its z = 0 side.
    let interior = Grid::index([12, 6, 7], 5, 2, 3);
    let later = Grid::index([12, 6, 7], 5, 2, 4);
    for (spike, bad) in [
        (None, None),
        (Some((0, interior, 40.0)), None),
        (Some((0, interior, 40.0)), Some((0, later, f64::NAN))),
        (Some((2, 3, 7.0)), Some((0, interior + 1, f64::NAN))),
        (None, Some((1, 40, f64::INFINITY))),
    ] {
        check::<f64>(spike, bad);
        check::<f32>(spike, bad);
    }
}

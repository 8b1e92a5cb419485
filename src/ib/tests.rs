//! Verification of the coupled IB step (fluid + structure), on small grids.

use super::integrator::{IbParams, IbSystem};
use super::stability::isolated_marker_dt;
use super::error::IbError;
use crate::fluid::{BoundaryBuilder, FluidParams, FluidSolver};
use crate::grid::{Grid, Loc};
use crate::structure::forces::link_tension;
use crate::structure::{Family, Link, Structure, Target};

/// A cylinder along z through the whole box: `rings` rings of `n` points of radius `r` about
/// (cx, cy), spaced `dz`, joined around each ring by exponential links pre-stretched to
/// L/R = `stretch`. Returns the structure and the tension t of each link.
fn pressurised_cylinder(grid: &Grid, n: usize, r: f64, dz: f64, stretch: f64, kappa: f64, rate: f64) -> (Structure, f64) {
    let e = grid.extent();
    let (cx, cy) = (grid.origin[0] + 0.5 * e[0], grid.origin[1] + 0.5 * e[1]);
    let rings = (e[2] / dz).round() as usize;
    let mut points = Vec::new();
    let mut links = Vec::new();
    let chord = 2.0 * r * (std::f64::consts::PI / n as f64).sin();
    for k in 0..rings {
        let z = grid.origin[2] + (k as f64 + 0.5) * dz;
        for j in 0..n {
            let t = std::f64::consts::TAU * (j as f64 + 0.5 * (k % 2) as f64) / n as f64;
            points.push([cx + r * t.cos(), cy + r * t.sin(), z]);
            let a = (k * n + j) as u32;
            let b = (k * n + (j + 1) % n) as u32;
            links.push(Link { a, b, rest_length: chord / stretch, kappa, rate, family: Family::Circumferential });
        }
    }
    let tension = kappa * ((rate * (stretch - 1.0)).exp() - 1.0);
    (Structure { name: "cylinder".into(), points, links, springs: vec![], targets: vec![], bends: vec![] }, tension)
}

fn walled_fluid(grid: Grid, params: FluidParams) -> FluidSolver<f64> {
    let bnd = BoundaryBuilder::walls(grid).build().expect("walls everywhere");
    FluidSolver::new(grid, params, bnd).expect("valid fluid")
}

/// Area enclosed by the points of ring `k` (shoelace formula in the x–y plane).
fn ring_area(x: &[[f64; 3]], n: usize, k: usize) -> f64 {
    let ring = &x[k * n..(k + 1) * n];
    0.5 * (0..n).map(|j| {
        let (p, q) = (ring[j], ring[(j + 1) % n]);
        p[0] * q[1] - q[0] * p[1]
    })
    .sum::<f64>()
    .abs()
}

/// Mean pressure over the cells of the mid z-plane whose centre is within radius band [lo, hi).
fn mean_pressure(sys: &IbSystem<f64>, c: [f64; 2], lo: f64, hi: f64) -> f64 {
    let g = *sys.fluid().grid();
    let p = &sys.fluid().pressure().v;
    let k = g.n[2] / 2;
    let (mut s, mut m) = (0.0, 0usize);
    for j in 0..g.n[1] {
        for i in 0..g.n[0] {
            let x = g.position(Loc::Cell, i, j, k);
            let r = ((x[0] - c[0]).powi(2) + (x[1] - c[1]).powi(2)).sqrt();
            if r >= lo && r < hi {
                s += p[Grid::index(g.n, i, j, k)];
                m += 1;
            }
        }
    }
    s / m as f64
}

/// A pressurised elastic cylinder settles with Laplace's pressure jump Δp = T/r
/// (T = t/Δz, tension per unit length; for the discrete ring of N points exactly
/// Δp = N·2t·sin(π/N)/(2π r Δz), the radial force per unit area), and keeps its volume within
/// the method's leakage.
///
/// Set-up: box 3.2 × 3.2 × 3.2 cm, h = 0.1 cm, walls all round, ρ = 1, μ = 0.04; cylinder
/// r = 0.8 cm through the box, 100 points per ring (Δs = h/2), rings Δz = h/2, exponential links
/// (λ = 5) stretched by 11 %: t ≈ 10 dyn, Δp ≈ 250 dyn/cm². Δt = 1e-4 s (≈ ⅕ of the a-priori
/// limit), 60 steps. T and r are taken from the ring as it is at the end.
///
/// Tolerances: the jump is measured between cells more than 3h inside (r < 0.5 cm) and more
/// than 3h outside (r > 1.1 cm) the membrane at mid-height. The diffuse force sits on radii
/// r ± 2.5h, which shifts the jump by O(K h²/r²) ≈ 0.8 %; the no-slip end walls (where the
/// kernel is clipped and the spread force is 23 % short in the first cell row) disturb the
/// mid-plane: measured −2.2 % with 16 cells in z, −0.4 % with 32 (`laplace_sweep`, recorded in
/// BENCHMARKS.md, immersed boundary). 2 % allows that and fails for a wrong h³ scaling, sign or factor.
/// Leakage: IB membranes leak because the interpolated velocity is not exactly divergence-free
/// (Peskin & Printz 1993); measured area loss 5·10⁻⁵ over the run, bounded by 10⁻³.
#[test]
fn pressurised_cylinder_obeys_laplace_law() {
    let c = laplace_case(0.1, 32, 60);
    println!("{c}");
    assert!(c.dt < c.stable_dt, "test Δt {} must be below the estimate {}", c.dt, c.stable_dt);
    assert!((c.dp / c.laplace - 1.0).abs() < 0.02, "{c}");
    assert!(c.leak.abs() < 1e-3, "{c}");
}

/// Outcome of one Laplace-law run.
struct LaplaceCase {
    h: f64,
    nz: usize,
    dt: f64,
    steps: usize,
    stable_dt: f64,
    dp: f64,
    /// T/r from the ring's current tension and radius.
    laplace: f64,
    /// T/r of the initial ring.
    initial: f64,
    /// Relative loss of enclosed area of the mid-height ring.
    leak: f64,
}

impl std::fmt::Display for LaplaceCase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Laplace h = {} cm, {} cells in z: Δp = {:.4} dyn/cm², T/r = {:.4} (error {:+.3} %; initial T/r {:.4}); area loss {:.3e} (relative) over {} steps of {:.1e} s (estimate {:.3e} s)",
            self.h,
            self.nz,
            self.dp,
            self.laplace,
            100.0 * (self.dp / self.laplace - 1.0),
            self.initial,
            self.leak,
            self.steps,
            self.dt,
            self.stable_dt
        )
    }
}

/// The cylinder of the Laplace test at cell size `h` (box 3.2 × 3.2 × nz·h cm, r = 0.8 cm,
/// Δs = Δz = h/2, the same tension), run for `steps` steps of Δt = 1e-4 s · (h/0.1)^{3/2}
/// (the explicit limit scales as h^{3/2} at fixed marker-to-grid ratio).
fn laplace_case(h: f64, nz: usize, steps: usize) -> LaplaceCase {
    let m = (3.2 / h).round() as usize;
    let grid = Grid::new([m, m, nz], h, [0.0, 0.0, 0.0]);
    let r = 0.8;
    let n = (std::f64::consts::TAU * r / (0.5 * h)).round() as usize;
    let dz = 0.5 * h;
    // Same link tension t at every h; T = t/Δz then grows as 1/h, so scale κ with h to keep T.
    let kappa = 13.5 * h / 0.1;
    let (cyl, t) = pressurised_cylinder(&grid, n, r, dz, 1.0 / 0.9, kappa, 5.0);
    let fluid = walled_fluid(grid, FluidParams::default());
    let mut sys = IbSystem::new(fluid, &[cyl], IbParams::default()).expect("valid system");
    let est = sys.stable_dt().expect("estimate");
    let dt = 1e-4 * (h / 0.1f64).powf(1.5);
    let mid = sys.positions().len() / n / 2;
    let a0 = ring_area(sys.positions(), n, mid);
    for _ in 0..steps {
        sys.step(dt).expect("stable step");
    }
    let c = [1.6, 1.6];
    let dp = mean_pressure(&sys, c, 0.0, r - 0.3) - mean_pressure(&sys, c, r + 0.3, 10.0);
    // Laplace's law for the ring as it is now (it may have shrunk a little, which lowers the
    // tension of the stiffening links): mean link tension t and mean radius of the mid ring.
    let x = sys.positions();
    let ring = &x[mid * n..(mid + 1) * n];
    let r_now = ring.iter().map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt()).sum::<f64>() / n as f64;
    let t_now = sys.model().links()[mid * n..(mid + 1) * n]
        .iter()
        .map(|l| {
            let (p, q) = (x[l.a as usize], x[l.b as usize]);
            link_tension(l, ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt()).0
        })
        .sum::<f64>()
        / n as f64;
    let laplace = n as f64 * 2.0 * t_now * (std::f64::consts::PI / n as f64).sin() / (std::f64::consts::TAU * r_now * dz);
    let initial = n as f64 * 2.0 * t * (std::f64::consts::PI / n as f64).sin() / (std::f64::consts::TAU * r * dz);
    let a1 = ring_area(sys.positions(), n, mid);
    LaplaceCase { h, nz, dt, steps, stable_dt: est.dt, dp, laplace, initial, leak: (a0 - a1) / a0 }
}

/// The Laplace error against the length of the box (end-wall effect) and h (diffuse interface).
/// Command: `cargo test --release --no-default-features --lib ib::tests::laplace_sweep -- --ignored --nocapture`
#[test]
#[ignore = "sweep, ~1 min: cargo test --release --no-default-features --lib ib::tests::laplace_sweep -- --ignored --nocapture"]
fn laplace_sweep() {
    for (h, nz, steps) in [(0.1, 16, 60), (0.1, 16, 240), (0.1, 32, 60), (0.1, 32, 240), (0.1, 48, 240), (0.05, 64, 120)] {
        println!("{}", laplace_case(h, nz, steps));
    }
}

/// A time step far above the stable limit stops with the typed instability error
/// (naming step, time, marker, and the stable-Δt estimate), never with a NaN in the state.
#[test]
fn too_large_dt_stops_with_an_instability_error() {
    let h = 0.1;
    let grid = Grid::new([24, 24, 8], h, [0.0; 3]);
    let (cyl, _) = pressurised_cylinder(&grid, 76, 0.6, 0.5 * h, 1.0 / 0.9, 13.5, 5.0);
    // cfl_max large: the structure check, not the fluid's CFL check, must catch it.
    let fluid = walled_fluid(grid, FluidParams { cfl_max: 1e6, ..FluidParams::default() });
    let mut sys = IbSystem::new(fluid, &[cyl], IbParams::default()).unwrap();
    let est = sys.stable_dt().unwrap();
    let dt = 20.0 * est.dt;
    let mut err = None;
    for _ in 0..400 {
        match sys.step(dt) {
            Ok(_) => assert!(sys.positions().iter().flatten().all(|v| v.is_finite()), "NaN must never enter the state"),
            Err(e) => {
                err = Some(e);
                break;
            }
        }
    }
    let e = err.expect("Δt = 20× the stable estimate must be detected as unstable");
    let msg = e.to_string();
    println!("{msg}");
    assert!(matches!(e, IbError::MovedTooFar { .. } | IbError::NonFinite { .. }), "{e:?}");
    assert!(msg.contains("stable Δt ≤") && msg.contains("power iteration: stable Δt ≈"), "the error must carry the estimates: {msg}");
    match e {
        IbError::MovedTooFar { stable, dt: used, .. } | IbError::NonFinite { stable, dt: used, .. } => {
            let (b, p) = (stable.bound.expect("bound"), stable.power.expect("power estimate"));
            assert!(b.dt < used && p.dt < used && b.dt <= p.dt * 1.001, "bound {b}, power {:.3e}, used {used:.3e}", p.dt);
        }
        _ => unreachable!(),
    }
    // The state can still be written for inspection.
    let path = std::env::temp_dir().join(format!("cusp-ib-unstable-{}.vtk", std::process::id()));
    sys.write_vtk(&path).expect("VTK of the last good state");
    assert!(std::fs::read_to_string(&path).unwrap().starts_with("# vtk DataFile"));
    let _ = std::fs::remove_file(&path);
    assert!(sys.positions().iter().flatten().all(|v| v.is_finite()));
}

/// Runs `steps` steps of a single target point displaced by `amp` and reports whether it stayed
/// bounded (no error and final displacement ≤ 2× initial).
fn isolated_target_stable(dt: f64, k: f64, mu: f64, steps: usize) -> bool {
    let h = 0.1;
    let grid = Grid::new([16, 16, 16], h, [0.0; 3]);
    let anchor = [0.8137, 0.7771, 0.8023];
    let amp = 0.01 * h;
    let p0 = [anchor[0] + amp, anchor[1] + 0.5 * amp, anchor[2] - 0.3 * amp];
    let s = Structure { name: "marker".into(), points: vec![p0], targets: vec![Target { point: 0, position: anchor, stiffness: k }], ..Default::default() };
    let fluid = walled_fluid(grid, FluidParams { mu, cfl_max: 1e6, ..FluidParams::default() });
    let Ok(mut sys) = IbSystem::new(fluid, &[s], IbParams { max_step_displacement: 2.0 }) else { return false };
    for _ in 0..steps {
        if sys.step(dt).is_err() {
            return false;
        }
    }
    let x = sys.positions()[0];
    let d = ((x[0] - anchor[0]).powi(2) + (x[1] - anchor[1]).powi(2) + (x[2] - anchor[2]).powi(2)).sqrt();
    let d0 = ((p0[0] - anchor[0]).powi(2) + (p0[1] - anchor[1]).powi(2) + (p0[2] - anchor[2]).powi(2)).sqrt();
    d <= 2.0 * d0
}

/// How close the a-priori estimate is to the real limit: bisect the stable Δt of an isolated
/// target point (k = 5.8·10⁴ dyn/cm, the paper's target stiffness, h = 0.1 cm) in the coupled
/// solver, with blood viscosity. The estimate ignores the projection (for a point force it
/// keeps ⅔ of the velocity response in 3-D, raising the effective mass by 3/2) and viscosity,
/// so the true limit must lie above it: we assert 1 ≤ limit/estimate ≤ 2 and print the ratio.
#[test]
fn stable_dt_estimate_is_conservative_and_close() {
    let k = 5.8e4;
    let est = isolated_marker_dt(1.0, 0.1, k);
    let steps = 150;
    assert!(isolated_target_stable(0.9 * est, k, 0.04, steps), "unstable below the estimate {est}");
    let (mut lo, mut hi) = (0.9 * est, 4.0 * est);
    assert!(!isolated_target_stable(hi, k, 0.04, steps), "stable at 4× the estimate: the estimate is far too conservative");
    for _ in 0..7 {
        let mid = 0.5 * (lo + hi);
        if isolated_target_stable(mid, k, 0.04, steps) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let ratio = lo / est;
    println!("isolated target k = {k}: estimate {est:.4e} s, measured limit ≈ {lo:.4e} s (ratio {ratio:.3})");
    assert!((1.0..2.0).contains(&ratio), "measured limit / estimate = {ratio}");
}

/// The a-priori estimate against the measured limit for a dense structure: the pressurised
/// cylinder (Δs = Δz = h/2, links stiffened by their pre-stretch) of the instability test.
/// Bisects the largest Δt that runs 150 steps without the instability error.
/// Command: `cargo test --release --no-default-features --lib ib::tests::dense_ring_stable_limit -- --ignored --nocapture`
#[test]
#[ignore = "bisection, ~1 min: cargo test --release --no-default-features --lib ib::tests::dense_ring_stable_limit -- --ignored --nocapture"]
fn dense_ring_stable_limit() {
    let h = 0.1;
    let grid = Grid::new([24, 24, 8], h, [0.0; 3]);
    let make = || {
        let (mut cyl, _) = pressurised_cylinder(&grid, 76, 0.6, 0.5 * h, 1.0 / 0.9, 13.5, 5.0);
        // Seed every mode: a deterministic jitter of 10⁻³ h.
        for (p, x) in cyl.points.iter_mut().enumerate() {
            for (d, v) in x.iter_mut().enumerate() {
                *v += 1e-3 * h * ((p * 3 + d) as f64 * 0.754877666).fract() - 0.5e-3 * h;
            }
        }
        let fluid = walled_fluid(grid, FluidParams { cfl_max: 1e6, ..FluidParams::default() });
        IbSystem::new(fluid, &[cyl], IbParams::default()).unwrap()
    };
    let est = make().stable_dt().unwrap().dt;
    let sharp = make().stable_dt_power(60).unwrap().dt;
    let stable = |dt: f64| {
        let mut sys = make();
        (0..150).all(|_| sys.step(dt).is_ok())
    };
    let (mut lo, mut hi) = (0.5 * est, 64.0 * est);
    let (s_lo, s_hi) = (stable(lo), stable(hi));
    assert!(s_lo && !s_hi, "stable at ½ estimate: {s_lo}, at 64×: {s_hi} (estimate {est:.3e} s)");
    for _ in 0..8 {
        let mid = (lo * hi).sqrt();
        if stable(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    println!("dense ring: Gershgorin estimate {est:.4e} s, power-iteration estimate {sharp:.4e} s, measured limit ≈ {lo:.4e} s (ratios {:.3}, {:.3})", lo / est, lo / sharp);
    assert!(lo >= est && lo >= 0.9 * sharp);
}

/// f32 fluid storage runs the same IB step: after 10 steps of the small pressurised ring the
/// pressure agrees with the f64 run to 1e-3 of its range (f32 rounding ~6e-8 per operation and
/// the pressure solver's f32 tolerance floor of 1.2e-5 leave that margin; a unit or conversion
/// error at the grid would give O(1)).
#[test]
fn f32_fields_match_f64() {
    let h = 0.1;
    let grid = Grid::new([24, 24, 8], h, [0.0; 3]);
    let (cyl, _) = pressurised_cylinder(&grid, 76, 0.6, 0.5 * h, 1.0 / 0.9, 13.5, 5.0);
    let bnd = || BoundaryBuilder::walls(grid).build().expect("walls");
    let mut a = IbSystem::new(FluidSolver::<f64>::new(grid, FluidParams::default(), bnd()).unwrap(), std::slice::from_ref(&cyl), IbParams::default()).unwrap();
    let mut b = IbSystem::new(FluidSolver::<f32>::new(grid, FluidParams::default(), bnd()).unwrap(), &[cyl], IbParams::default()).unwrap();
    for _ in 0..10 {
        a.step(1e-4).unwrap();
        b.step(1e-4).unwrap();
    }
    let pa = &a.fluid().pressure().v;
    let pb = &b.fluid().pressure().v;
    let (mean_a, mean_b) = (pa.iter().sum::<f64>() / pa.len() as f64, pb.iter().map(|v| *v as f64).sum::<f64>() / pb.len() as f64);
    let range = pa.iter().fold(0.0f64, |m, v| m.max((v - mean_a).abs()));
    let diff = pa.iter().zip(pb).fold(0.0f64, |m, (p, q)| m.max(((p - mean_a) - (*q as f64 - mean_b)).abs()));
    assert!(range > 10.0, "the ring must be pressurised: range {range}");
    assert!(diff < 1e-3 * range, "f32 vs f64 pressure: max difference {diff}, range {range}");
    println!("{b}");
}

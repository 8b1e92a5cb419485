//! # Membrane equilibrium: the discrete equations, their analytic Jacobian, Newton
//!
//! Continuum statement (Kaiser et al. 2021 §2.2; docs/method.md, "The valve": closed
//! equilibrium), u circumferential, v radial, both dimensionless:
//!
//! ```text
//!   0 = p₀ (X_u × X_v) + ∂_u( S X_u/|X_u| ) + ∂_v( T X_v/|X_v| ),      p₀ = −p
//! ```
//!
//! X_u × X_v points to the aortic side, so p₀ = −p pushes the leaflets toward the ventricle.
//!
//! Discrete form at a free node i = (j, k): with A = X_{j+1} − X_{j−1} and B = X_{k+1} − X_{k−1}
//! (one-sided, X_i itself replacing a missing neighbour),
//!
//! ```text
//!   F_i = p₀ · m · (A × B) + Σ_links t(|ΔX|) ΔX/|ΔX|,      m = m_j·m_k, m_dir = ½ central, 1 one-sided
//! ```
//!
//! Each link carries a force t(L) (dyn) along it:
//! - **decreasing tension** (loaded solve): t(L) = du·S(L/du), S(x) = α x²/(a² + x²), i.e.
//!   t = α du L²/(c² + L²) with c = a·du;
//! - **exponential** (open solve, FSI): t(L) = κ(e^{λ(L/R − 1)} − 1) for L > R, else 0.
//!
//! Jacobian, exact: for f = t(L) d/L, ∂f/∂d = (t/L) I + (t′ − t/L) d̂d̂ᵀ, and
//! ∂(A×B)/∂A = −[B]×, ∂(A×B)/∂B = [A]×. Assembled once into a fixed sparsity pattern whose
//! symbolic LU (faer, column approximate-minimum-degree ordering) is reused by every Newton step.
//!
//! Newton with backtracking (as the authors' solver): step 1, halved up to 20 times until ‖F‖₂
//! decreases; converged when ‖F‖₂ < tol (1e‑3 dyn by default), then up to 2 more steps while
//! ‖F‖₂ keeps falling. Pressure continuation: try the target; on failure divide the increment
//! by 4 and retry from the last converged pressure.
//!
//! Set `CUSP_VALVE_TRACE=1` to print every Newton step (‖F‖₂, step length, time to assemble and
//! factor) to stderr.

use std::sync::Arc;

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::sparse::linalg::lu::{factorize_symbolic_lu, LuSymbolicParams, NumericLu, SymbolicLu};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{Pair, SparseColMat, SymbolicSparseColMat};

use super::skeleton::Lattice;
use super::error::ValveError;
use crate::geometry::{cross, sub};

/// The force law of one link in a membrane solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    /// t(L) = α du L²/(c² + L²), c = a·du (dyn): the decreasing-tension law.
    Decreasing { alpha_du: f64, c: f64 },
    /// t(L) = κ(e^{λ(L/R−1)} − 1) for L > R, else 0 (dyn).
    Exponential { kappa: f64, rate: f64, rest: f64 },
}

impl Law {
    /// Tension t(L) and its derivative dt/dL.
    #[inline]
    pub fn tension(&self, l: f64) -> (f64, f64) {
        match *self {
            Law::Decreasing { alpha_du, c } => {
                let den = c * c + l * l;
                (alpha_du * l * l / den, alpha_du * 2.0 * l * c * c / (den * den))
            }
            Law::Exponential { kappa, rate, rest } => {
                if l <= rest {
                    (0.0, 0.0)
                } else {
                    let e = (rate * (l / rest - 1.0)).exp();
                    (kappa * (e - 1.0), kappa * rate / rest * e)
                }
            }
        }
    }

    /// Tension and the slope used in the Newton matrix: the exact dt/dL, except that a slack
    /// exponential link (dt/dL = 0, no compression) is given `slack`·κλ/R, a fraction of its
    /// slope at E = 0⁺. This changes only the Newton direction, never the residual or the
    /// solution, and keeps a node whose links toggle across E = 0 from stalling the line search.
    #[inline]
    pub fn newton_tangent(&self, l: f64, slack: f64) -> (f64, f64) {
        match *self {
            Law::Exponential { kappa, rate, rest } if l <= rest => (0.0, slack * kappa * rate / rest),
            _ => self.tension(l),
        }
    }
}

/// A link between two lattice nodes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MLink {
    pub a: usize,
    pub b: usize,
    pub law: Law,
}

/// Newton solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NewtonOptions {
    /// ‖F‖₂ tolerance (dyn).
    pub tol: f64,
    pub max_iter: usize,
    /// Halvings of the step in the line search.
    pub max_halvings: usize,
    /// Extra iterations after convergence while ‖F‖₂ keeps falling.
    pub extra: usize,
    /// Fraction of the E = 0⁺ slope given to slack links in the Newton matrix (see
    /// [`Law::newton_tangent`]); 0 gives the exact Jacobian.
    pub slack: f64,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        NewtonOptions { tol: 1e-3, max_iter: 60, max_halvings: 20, extra: 2, slack: 1e-2 }
    }
}

/// What a solve did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SolveStats {
    pub iterations: usize,
    pub residual: f64,
    pub continuation_steps: usize,
    pub unknowns: usize,
}

/// One membrane equilibrium problem on the lattice: which nodes move, the links, the pressure.
pub struct Membrane<'a> {
    pub lat: Lattice,
    pub links: &'a [MLink],
    /// Per node: true where X is prescribed.
    pub fixed: &'a [bool],
    /// Unknown index per node (usize::MAX where fixed).
    unk: Vec<usize>,
    /// The free nodes (a merged pair contributes both nodes, sharing one unknown).
    free: Vec<usize>,
    /// Number of distinct free points.
    nunk: usize,
    /// Indices of the links with at least one free end.
    active: Vec<usize>,
}

/// The pressure stencil of node (j, k): (j+1, j−1, k+1, k−1, m) with one-sided replacements.
#[inline(always)]
fn stencil(lat: &Lattice, i: usize) -> [usize; 4] {
    let (j, k) = lat.jk(i);
    let ja = lat.idx(lat.jp(j), k);
    let jb = lat.idx(lat.jm(j), k);
    let ka = if k + 1 < lat.kmax { lat.idx(j, k + 1) } else { i };
    let kb = if k > 0 { lat.idx(j, k - 1) } else { i };
    [ja, jb, ka, kb]
}

#[inline(always)]
fn weight(lat: &Lattice, i: usize) -> f64 {
    let (_, k) = lat.jk(i);
    // j is periodic, always central (½); k central inside (½), one-sided at the ends (1).
    let mk = if k > 0 && k + 1 < lat.kmax { 0.5 } else { 1.0 };
    0.5 * mk
}

impl<'a> Membrane<'a> {
    pub fn new(lat: Lattice, links: &'a [MLink], fixed: &'a [bool]) -> Membrane<'a> {
        Self::with_merged(lat, links, fixed, &[])
    }

    /// A membrane whose node pairs (a, b) are one point: they share their unknowns, so their
    /// equation is the sum of both nodes' forces and they move together (fused free edges).
    pub fn with_merged(lat: Lattice, links: &'a [MLink], fixed: &'a [bool], merged: &[(usize, usize)]) -> Membrane<'a> {
        let mut unk = vec![usize::MAX; lat.nodes()];
        let mut is_b = vec![false; lat.nodes()];
        for &(a, b) in merged {
            if !fixed[a] && !fixed[b] && a != b {
                is_b[b] = true;
            }
        }
        let mut free = Vec::new();
        let mut nunk = 0;
        for (i, f) in fixed.iter().enumerate() {
            if !f {
                free.push(i);
                if !is_b[i] {
                    unk[i] = nunk;
                    nunk += 1;
                }
            }
        }
        for &(a, b) in merged {
            if is_b[b] {
                unk[b] = unk[a];
            }
        }
        let active = (0..links.len()).filter(|&l| !fixed[links[l].a] || !fixed[links[l].b]).collect();
        Membrane { lat, links, fixed, unk, free, nunk, active }
    }

    pub fn unknowns(&self) -> usize {
        3 * self.nunk
    }

    /// Residual F (length 3·free nodes) at positions x under pressure coefficient p₀.
    pub fn residual(&self, x: &[[f64; 3]], p0: f64, f: &mut [f64]) {
        f.iter_mut().for_each(|v| *v = 0.0);
        let lat = &self.lat;
        for &i in &self.free {
            let u = self.unk[i];
            let [ja, jb, ka, kb] = stencil(lat, i);
            let c = cross(sub(x[ja], x[jb]), sub(x[ka], x[kb]));
            let s = p0 * weight(lat, i);
            for d in 0..3 {
                f[3 * u + d] += s * c[d];
            }
        }
        for l in self.active.iter().map(|&l| &self.links[l]) {
            let d = sub(x[l.b], x[l.a]);
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let (t, _) = l.law.tension(len);
            let g = t / len;
            let (ua, ub) = (self.unk[l.a], self.unk[l.b]);
            for c in 0..3 {
                if ua != usize::MAX {
                    f[3 * ua + c] += g * d[c];
                }
                if ub != usize::MAX {
                    f[3 * ub + c] -= g * d[c];
                }
            }
        }
    }

    /// The (row, col) pattern of the Jacobian, in the order [`Self::jacobian_values`] fills it.
    fn pattern(&self) -> Vec<Pair<usize, usize>> {
        let mut p = Vec::new();
        let lat = &self.lat;
        let block = |r: usize, c: usize, p: &mut Vec<Pair<usize, usize>>| {
            for a in 0..3 {
                for b in 0..3 {
                    p.push(Pair::new(3 * r + a, 3 * c + b));
                }
            }
        };
        for &i in &self.free {
            let u = self.unk[i];
            for n in stencil(lat, i) {
                let v = self.unk[n];
                if v != usize::MAX {
                    block(u, v, &mut p);
                }
            }
        }
        for l in self.active.iter().map(|&l| &self.links[l]) {
            let (ua, ub) = (self.unk[l.a], self.unk[l.b]);
            for (r, c) in [(ua, ua), (ua, ub), (ub, ua), (ub, ub)] {
                if r != usize::MAX && c != usize::MAX {
                    block(r, c, &mut p);
                }
            }
        }
        p
    }

    /// Jacobian values in pattern order.
    fn jacobian_values(&self, x: &[[f64; 3]], p0: f64, slack: f64, vals: &mut Vec<f64>) {
        vals.clear();
        let lat = &self.lat;
        // [v]× as a row-major 3×3
        let skew =
            |v: [f64; 3], s: f64| -> [f64; 9] { [0.0, -v[2] * s, v[1] * s, v[2] * s, 0.0, -v[0] * s, -v[1] * s, v[0] * s, 0.0] };
        for &i in &self.free {
            let st = stencil(lat, i);
            let [ja, jb, ka, kb] = st;
            let a = sub(x[ja], x[jb]);
            let b = sub(x[ka], x[kb]);
            let s = p0 * weight(lat, i);
            // ∂/∂X_ja = −s[B]×, ∂/∂X_jb = +s[B]×, ∂/∂X_ka = s[A]×, ∂/∂X_kb = −s[A]×
            let blocks = [skew(b, -s), skew(b, s), skew(a, s), skew(a, -s)];
            for (n, m) in st.iter().zip(blocks.iter()) {
                if self.unk[*n] != usize::MAX {
                    vals.extend_from_slice(m);
                }
            }
        }
        for l in self.active.iter().map(|&l| &self.links[l]) {
            let (ua, ub) = (self.unk[l.a], self.unk[l.b]);
            let d = sub(x[l.b], x[l.a]);
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let (t, dt) = l.law.newton_tangent(len, slack);
            let g = t / len;
            let h = (dt - g) / (len * len);
            let mut k = [0.0; 9];
            for r in 0..3 {
                for c in 0..3 {
                    k[3 * r + c] = h * d[r] * d[c] + if r == c { g } else { 0.0 };
                }
            }
            let neg = k.map(|v| -v);
            // rows of a get +f(d = X_b − X_a): ∂/∂X_a = −K, ∂/∂X_b = K; rows of b get −f.
            for (r, c, m) in [(ua, ua, &neg), (ua, ub, &k), (ub, ua, &k), (ub, ub, &neg)] {
                if r != usize::MAX && c != usize::MAX {
                    vals.extend_from_slice(m);
                }
            }
        }
    }

    /// The assembled Newton matrix at x (for benchmarks and tests).
    #[doc(hidden)]
    pub fn jacobian_matrix(&self, x: &[[f64; 3]], p0: f64, slack: f64) -> Result<SparseColMat<usize, f64>, ValveError> {
        let n = self.unknowns();
        let pat = self.pattern();
        let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(n, n, &pat)
            .map_err(|e| ValveError::Solver(format!("sparse pattern: {e:?}")))?;
        let mut vals = Vec::new();
        self.jacobian_values(x, p0, slack, &mut vals);
        SparseColMat::new_from_argsort(symbolic, &argsort, &vals).map_err(|e| ValveError::Solver(format!("{e:?}")))
    }

    fn scatter(&self, x: &mut [[f64; 3]], base: &[[f64; 3]], dx: &[f64], step: f64) {
        for &i in &self.free {
            let u = self.unk[i];
            for d in 0..3 {
                x[i][d] = base[i][d] + step * dx[3 * u + d];
            }
        }
    }
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

/// Reusable sparse machinery for one membrane: pattern, argsort, symbolic LU.
pub struct NewtonSolver<'m, 'a> {
    m: &'m Membrane<'a>,
    symbolic: SymbolicSparseColMat<usize>,
    argsort: faer::sparse::Argsort<usize>,
    symlu: Arc<SymbolicLu<usize>>,
    opts: NewtonOptions,
}

impl<'m, 'a> NewtonSolver<'m, 'a> {
    pub fn new(m: &'m Membrane<'a>, opts: NewtonOptions) -> Result<Self, ValveError> {
        let n = m.unknowns();
        if n == 0 {
            return Err(ValveError::Solver("no free nodes to solve for".into()));
        }
        let pat = m.pattern();
        let (symbolic, argsort) = SymbolicSparseColMat::try_new_from_indices(n, n, &pat)
            .map_err(|e| ValveError::Solver(format!("sparse pattern: {e:?}")))?;
        let t = std::time::Instant::now();
        // supernodal LU: 1.3–1.5× faster than faer's automatic choice at N = 384 (measured)
        let params =
            LuSymbolicParams { supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL, ..Default::default() };
        let symlu = Arc::new(
            factorize_symbolic_lu(symbolic.as_ref(), params).map_err(|e| ValveError::Solver(format!("symbolic LU: {e:?}")))?,
        );
        if std::env::var_os("CUSP_VALVE_TRACE").is_some() {
            eprintln!(
                "valve newton: {n} unknowns, {} pattern entries, symbolic LU {:.3} s",
                pat.len(),
                t.elapsed().as_secs_f64()
            );
        }
        Ok(NewtonSolver { m, symbolic, argsort, symlu, opts })
    }

    /// The same sparse machinery for another membrane with the same links and fixed nodes.
    pub fn with_membrane<'n, 'b>(&self, m: &'n Membrane<'b>, opts: NewtonOptions) -> NewtonSolver<'n, 'b> {
        NewtonSolver { m, symbolic: self.symbolic.clone(), argsort: self.argsort.clone(), symlu: self.symlu.clone(), opts }
    }

    /// Newton at a fixed p₀ from x (updated in place on success, restored on failure).
    pub fn solve(&self, x: &mut [[f64; 3]], p0: f64) -> Result<SolveStats, ValveError> {
        self.solve_extra(x, p0, self.opts.extra)
    }

    /// [`Self::solve`] with `extra` iterations after convergence (0 for intermediate stages).
    pub fn solve_extra(&self, x: &mut [[f64; 3]], p0: f64, extra_max: usize) -> Result<SolveStats, ValveError> {
        let m = self.m;
        let n = m.unknowns();
        let mut f = vec![0.0; n];
        let mut ft = vec![0.0; n];
        let mut vals = Vec::new();
        let par = faer::get_global_parallelism();
        let req = StackReq::any_of(&[
            self.symlu.factorize_numeric_lu_scratch::<f64>(par, Default::default()),
            self.symlu.solve_in_place_scratch::<f64>(1, par),
        ]);
        let mut mem =
            MemBuffer::try_new(req).map_err(|_| ValveError::Solver(format!("out of memory for the LU of {n} unknowns")))?;
        let mut numeric = NumericLu::<usize, f64>::new();
        let x0 = x.to_vec();
        let mut base = x.to_vec();
        m.residual(x, p0, &mut f);
        let mut r = norm(&f);
        let mut extra = 0;
        if r < self.opts.tol {
            return Ok(SolveStats { iterations: 0, residual: r, continuation_steps: 1, unknowns: n });
        }
        let mut converged = false;
        let mut it = 0;
        let trace = std::env::var_os("CUSP_VALVE_TRACE").is_some();
        let fail = |x: &mut [[f64; 3]], why: String| {
            x.copy_from_slice(&x0);
            Err(ValveError::NotConverged { pressure: -p0, residual: why })
        };
        while it < self.opts.max_iter {
            if !r.is_finite() {
                return fail(x, format!("‖F‖ = {r} (non-finite) at iteration {it}"));
            }
            if converged && extra >= extra_max {
                break;
            }
            let t_fac = std::time::Instant::now();
            m.jacobian_values(x, p0, self.opts.slack, &mut vals);
            let mat = match SparseColMat::new_from_argsort(self.symbolic.clone(), &self.argsort, &vals) {
                Ok(m) => m,
                Err(e) => return fail(x, format!("Jacobian assembly: {e:?}")),
            };
            let lu = match self.symlu.factorize_numeric_lu(
                &mut numeric,
                mat.as_ref(),
                par,
                MemStack::new(&mut mem),
                Default::default(),
            ) {
                Ok(lu) => lu,
                Err(e) => return fail(x, format!("singular Jacobian at iteration {it}, ‖F‖ = {r:.3e}: {e:?}")),
            };
            let t_lu = std::time::Instant::now();
            let fac_s = t_fac.elapsed().as_secs_f64();
            let mut dx: Vec<f64> = f.iter().map(|v| -v).collect();
            lu.solve_in_place_with_conj(
                faer::Conj::No,
                faer::MatMut::from_column_major_slice_mut(&mut dx, n, 1),
                par,
                MemStack::new(&mut mem),
            );
            if dx.iter().any(|v| !v.is_finite()) {
                return fail(x, format!("non-finite Newton step at iteration {it}, ‖F‖ = {r:.3e}"));
            }
            base.copy_from_slice(x);
            let mut step = 1.0;
            let mut accepted = false;
            let r_before = r;
            for _ in 0..=self.opts.max_halvings {
                m.scatter(x, &base, &dx, step);
                m.residual(x, p0, &mut ft);
                let rt = norm(&ft);
                if rt.is_finite() && rt < r {
                    r = rt;
                    std::mem::swap(&mut f, &mut ft);
                    accepted = true;
                    break;
                }
                step *= 0.5;
            }
            it += 1;
            if trace {
                eprintln!(
                    "valve newton: p = {:.1}, it {it}, |F| = {r:.3e}, step {step:.3e}, accepted {accepted}, assemble+factor {fac_s:.3} s, solve+search {:.3} s",
                    -p0,
                    t_lu.elapsed().as_secs_f64()
                );
            }
            if !accepted {
                x.copy_from_slice(&base);
                if converged {
                    break; // round-off floor reached after convergence
                }
                return fail(x, format!("line search stalled at ‖F‖ = {r:.3e} after {it} iterations"));
            }
            if converged {
                extra += 1;
                if r > 0.5 * r_before {
                    break; // round-off floor: further steps cannot reduce ‖F‖ materially
                }
            } else if r < self.opts.tol {
                converged = true;
            }
        }
        if !converged {
            return fail(x, format!("‖F‖ = {r:.3e} ≥ tol {:.1e} after {it} iterations", self.opts.tol));
        }
        Ok(SolveStats { iterations: it, residual: r, continuation_steps: 1, unknowns: n })
    }

    /// Pressure continuation from p₀ = `p_start` (x is assumed converged there, or is the guess
    /// when `solve_start`) to `p_target`; the increment is divided by 4 on every failure.
    pub fn continuation(
        &self,
        x: &mut [[f64; 3]],
        p_start: f64,
        p_target: f64,
        solve_start: bool,
        max_steps: usize,
    ) -> Result<SolveStats, ValveError> {
        let mut total = SolveStats { unknowns: self.m.unknowns(), ..Default::default() };
        let mut p = p_start;
        if solve_start {
            let s = self.solve_extra(x, p, if p == p_target { self.opts.extra } else { 0 })?;
            total.iterations += s.iterations;
            total.residual = s.residual;
            total.continuation_steps += 1;
        }
        let mut inc = p_target - p;
        let mut attempts = 0;
        while p != p_target {
            if attempts >= max_steps {
                return Err(ValveError::NotConverged {
                    pressure: -p_target,
                    residual: format!("continuation stopped at p = {:.1} dyn/cm² after {attempts} tries (limit {max_steps})", -p),
                });
            }
            attempts += 1;
            let next = if (p_target - p).abs() <= inc.abs() * (1.0 + 1e-12) { p_target } else { p + inc };
            match self.solve_extra(x, next, if next == p_target { self.opts.extra } else { 0 }) {
                Ok(s) => {
                    p = next;
                    total.iterations += s.iterations;
                    total.residual = s.residual;
                    total.continuation_steps += 1;
                    inc *= 2.0;
                }
                Err(e) => {
                    inc /= 4.0;
                    if attempts >= max_steps {
                        return Err(e);
                    }
                }
            }
        }
        Ok(total)
    }
}

/// Solve the three leaflets as three independent problems, in parallel.
///
/// The leaflets touch only through the commissure columns, which are Dirichlet in every solve
/// here, so the equations decouple exactly: leaflet m's residual depends on its own nodes and
/// fixed ones only. Each solve gets tolerance tol/√3, so the combined ‖F‖₂ < tol. `run` is the
/// solve to do on each leaflet (a Newton solve or a continuation).
pub fn by_leaflet<F>(
    lat: &Lattice,
    links: &[MLink],
    fixed: &[bool],
    x: &mut [[f64; 3]],
    opts: NewtonOptions,
    run: F,
) -> Result<SolveStats, ValveError>
where
    F: Fn(&NewtonSolver<'_, '_>, &mut [[f64; 3]]) -> Result<SolveStats, ValveError> + Sync,
{
    use rayon::prelude::*;
    let opts = NewtonOptions { tol: opts.tol / 3f64.sqrt(), ..opts };
    let x0: &[[f64; 3]] = x;
    let results: Vec<Result<(Vec<[f64; 3]>, SolveStats), ValveError>> = (0..3)
        .into_par_iter()
        .map(|m| {
            let fixed_m: Vec<bool> = (0..lat.nodes()).map(|i| fixed[i] || lat.leaflet(lat.jk(i).0) != Some(m)).collect();
            let mem = Membrane::new(*lat, links, &fixed_m);
            let solver = NewtonSolver::new(&mem, opts)?;
            let mut xm = x0.to_vec();
            let s = run(&solver, &mut xm)?;
            Ok((xm, s))
        })
        .collect();
    let mut total = SolveStats::default();
    let mut r2 = 0.0;
    for (m, r) in results.into_iter().enumerate() {
        let (xm, s) = r?;
        for (i, p) in x.iter_mut().enumerate() {
            if lat.leaflet(lat.jk(i).0) == Some(m) {
                *p = xm[i];
            }
        }
        total.iterations = total.iterations.max(s.iterations);
        total.continuation_steps = total.continuation_steps.max(s.continuation_steps);
        total.unknowns += s.unknowns;
        r2 += s.residual * s.residual;
    }
    total.residual = r2.sqrt();
    Ok(total)
}

/// The loaded (closed) equilibrium.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// Positions (cm), N·k_max.
    pub x: Vec<[f64; 3]>,
    /// Link tension t (dyn) per link of [`link_topology`](super::skeleton::link_topology).
    pub tension: Vec<f64>,
    pub stats: SolveStats,
}

/// Decreasing-tension constants (docs/method.md, "The valve") for load pressure p (dyn/cm²):
/// tension_base = p/0.00477, α = 1.6·base, β = 0.055·base, a = 20·c_circ with c_circ linear in k
/// from 1.8 (annulus) to 4.58 (free edge), b = 20·1.2.
pub fn decreasing_laws(lat: &Lattice, p: f64) -> Vec<MLink> {
    use crate::structure::Family;
    let base = p / 0.00477;
    let (alpha, beta) = (1.6 * base, 0.055 * base);
    let du = lat.du();
    super::skeleton::link_topology(lat)
        .into_iter()
        .map(|(a, b, fam)| {
            let law = match fam {
                Family::Circumferential => {
                    let (_, k) = lat.jk(a);
                    let c_circ = 1.8 + (4.58 - 1.8) * k as f64 / (lat.kmax - 1) as f64;
                    Law::Decreasing { alpha_du: alpha * du, c: 20.0 * c_circ * du }
                }
                _ => Law::Decreasing { alpha_du: beta * du, c: 20.0 * 1.2 * du },
            };
            MLink { a, b, law }
        })
        .collect()
}

/// Link tensions t(L) (dyn) at positions x.
pub fn link_tensions(links: &[MLink], x: &[[f64; 3]]) -> Vec<f64> {
    links
        .iter()
        .map(|l| {
            let d = sub(x[l.b], x[l.a]);
            l.law.tension((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()).0
        })
        .collect()
}

/// Solve the closed equilibrium: annulus and commissures fixed, free edge free, p₀ = −p.
/// Tries the full load first; falls back to continuation from p = 0 (the skeleton).
pub fn solve_loaded(lat: &Lattice, spec: &super::ValveSpec) -> Result<Loaded, ValveError> {
    let links = decreasing_laws(lat, spec.load_pressure);
    let fixed: Vec<bool> = (0..lat.nodes())
        .map(|i| {
            let (j, k) = lat.jk(i);
            lat.is_boundary(j, k)
        })
        .collect();
    let opts = NewtonOptions { tol: spec.tol, ..Default::default() };
    let mut x = super::skeleton::initial_guess(lat);
    let p0 = -spec.load_pressure;
    let stats = by_leaflet(lat, &links, &fixed, &mut x, opts, |solver, x| match solver.solve(x, p0) {
        Ok(s) => Ok(s),
        Err(_) => solver.continuation(x, 0.0, p0, false, 40),
    })?;
    let tension = link_tensions(&links, &x);
    Ok(Loaded { x, tension, stats })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::valve::skeleton::{initial_guess, Lattice};

    // The analytic Jacobian must be the derivative of the residual. Central finite
    // differences with h = 1e-6 cm have truncation error O(h²·F''') ≈ 1e-12 relative and
    // round-off ≈ ε|F|/h ≈ 1e-10·|F|; we accept 1e-6 relative to the largest entry.
    #[test]
    fn jacobian_matches_finite_differences() {
        let lat = Lattice::new(24).unwrap();
        let mut x = initial_guess(&lat);
        // perturb so no symmetry hides an error
        for (i, p) in x.iter_mut().enumerate() {
            p[0] += 1e-3 * ((i * 7 % 11) as f64 - 5.0);
            p[1] += 1e-3 * ((i * 3 % 7) as f64 - 3.0);
            p[2] += 1e-3 * ((i * 5 % 13) as f64 - 6.0);
        }
        let fixed: Vec<bool> = (0..lat.nodes())
            .map(|i| {
                let (j, k) = lat.jk(i);
                lat.is_boundary(j, k)
            })
            .collect();
        let mut links = Vec::new();
        for k in 1..lat.kmax {
            for j in 0..lat.n {
                links.push(MLink { a: lat.idx(j, k), b: lat.idx(lat.jp(j), k), law: Law::Decreasing { alpha_du: 1e5, c: 0.3 } });
            }
        }
        for k in 0..lat.kmax - 1 {
            for j in 0..lat.n {
                if !lat.is_commissure(j) {
                    // every third link slack (rest 1.2 L), the others stretched by E = 0.1…0.3
                    let (a, b) = (lat.idx(j, k), lat.idx(j, k + 1));
                    let len = crate::valve::reference::dist(x[a], x[b]);
                    let r = if j % 3 == 0 { 1.2 * len } else { len / (1.1 + 0.2 * (j % 2) as f64) };
                    links.push(MLink { a, b, law: Law::Exponential { kappa: 2e3, rate: 22.4, rest: r } });
                }
            }
        }
        // without and with a merged pair (two free-edge nodes of different leaflets as one point)
        let pair = [(lat.idx(2, lat.kmax - 1), lat.idx(lat.n - 2, lat.kmax - 1))];
        for merged in [&[][..], &pair[..]] {
            let m = Membrane::with_merged(lat, &links, &fixed, merged);
            let n = m.unknowns();
            let p0 = -8.0e4;
            let mut xs = x.clone();
            if let Some(&(a, b)) = merged.first() {
                xs[b] = xs[a]; // a merged pair starts as one point
            }
            let pat = m.pattern();
            let mut vals = Vec::new();
            m.jacobian_values(&xs, p0, 0.0, &mut vals);
            let mut dense = vec![0.0; n * n];
            for (p, v) in pat.iter().zip(vals.iter()) {
                dense[p.row * n + p.col] += v;
            }
            let h = 1e-6;
            let mut fp = vec![0.0; n];
            let mut fm = vec![0.0; n];
            let mut maxabs: f64 = 0.0;
            let mut maxerr: f64 = 0.0;
            for u in 0..n / 3 {
                let nodes: Vec<usize> = (0..lat.nodes()).filter(|&i| m.unk[i] == u).collect();
                for d in 0..3 {
                    let mut xp = xs.clone();
                    for &i in &nodes {
                        xp[i][d] += h;
                    }
                    m.residual(&xp, p0, &mut fp);
                    for &i in &nodes {
                        xp[i][d] -= 2.0 * h;
                    }
                    m.residual(&xp, p0, &mut fm);
                    for r in 0..n {
                        let fd = (fp[r] - fm[r]) / (2.0 * h);
                        let an = dense[r * n + 3 * u + d];
                        maxabs = maxabs.max(an.abs());
                        maxerr = maxerr.max((fd - an).abs());
                    }
                }
            }
            assert!(maxerr < 1e-6 * maxabs, "merged {merged:?}: max |J − J_fd| = {maxerr:.3e}, max |J| = {maxabs:.3e}");
        }
    }
}

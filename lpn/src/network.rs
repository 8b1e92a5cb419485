//! A network of blocks joined at nodes, and its time integrator.
//!
//! ## Equations
//!
//! Unknowns `y = (x, z)`: the states `x` (capacitor pressures, inductor flows, chamber volumes)
//! and the algebraic unknowns `z` (node pressures, block through-flows). The network is the
//! semi-explicit DAE
//!
//! ```text
//!   ẋ = f(x, z, t)                                       one row per state (blocks.rs)
//!   0 = g(x, z, t)  =  { Σ_blocks Q_into_block(node) − Q_port(node)    one row per node (KCL)
//!                      { block constitutive laws                      one row per through-flow
//! ```
//!
//! where a port at an *outlet* of the 3D domain injects its flow into its node and a port at an
//! *inlet* draws its flow out of it (lpn::circulation's sign convention). The node `ground`
//! has pressure 0 and no equation.
//!
//! ## Integrator: BDF2 with a backward-Euler start (variable step)
//!
//! ```text
//!   x_{n+1} − a₁ x_n + a₂ x_{n−1} = γ f(x_{n+1}, z_{n+1}, t_{n+1}),   g(x_{n+1}, z_{n+1}, t_{n+1}) = 0
//!   ω = h_n/h_{n−1},  a₁ = (1+ω)²/(1+2ω),  a₂ = ω²/(1+2ω),  γ = h_n (1+ω)/(1+2ω)
//! ```
//! (ω = 1: the familiar 4/3, 1/3, 2h/3). The first step, the first after a start-up ramp, after
//! `set_states`, and any step whose ratio exceeds the zero-stability bound ω < 1 + √2 use
//! backward Euler (`a₁ = 1, a₂ = 0, γ = h`). Why BDF2 (Hairer & Wanner, *Solving ODEs II*,
//! §V.1 and §VI.1):
//! - A-stable and **L-stable**: a stiff mode (C = 1e-9 cm⁵/dyn behind R = 1e3 dyn·s/cm⁵,
//!   τ ≈ 1 µs, at the 3D step of 10 µs or a 0D step of 10 ms) is damped to its quasi-static limit
//!   in a step, where the trapezoidal rule (A- but not L-stable) would flip its sign every step
//!   and ring. Generalised-α damps too, but needs the derivative as extra state and a tuned ρ∞.
//! - Second order for ODEs and for index-1 DAEs (the algebraic part is solved exactly at each
//!   step), one implicit solve per step at the step the caller chooses.
//! - It preserves linear invariants exactly: a closed network's total volume Σ C·u + Σ V changes
//!   only by round-off (tested).
//!
//! The history a multistep method keeps (x_{n−1}, h_{n−1}, whether it is valid) is part of the
//! saved state, so save/restore is exact.
//!
//! ## Newton and the ideal valve
//!
//! Each step solves the (n × n) system above by Newton with the analytic Jacobian and a small
//! dense LU (dense.rs). A network without smooth nonlinear blocks is linear in `y` for fixed
//! valve states, so one Newton step from any guess is exact; otherwise Newton iterates until
//! every update is below `1e-10|y| + atol` (atol: 1e-5 dyn/cm², 1e-8 ml/s, 1e-8 ml), or until
//! it stops contracting within 1e3 of that (the round-off floor of a stiff step), with
//! backtracking far from the root. Ideal
//! valves are complementarity conditions resolved by state switching: solve with the current
//! open/closed states, close any open valve whose flow came out negative, open any closed valve
//! whose pressure difference came out positive, and re-solve until no state changes (at most
//! 2·#valves + 2 rounds; a cycle is reported as a Newton failure naming the time).

#![allow(clippy::needless_range_loop)] // index loops read like the algorithm

use crate::blocks::{activation, Kind, Source, VarKind};
use crate::dense::Lu;
use crate::{LpnError, PortInfo, PortKind};

/// One block placed in the network.
#[derive(Debug, Clone)]
pub struct Block {
    pub name: String,
    pub kind: Kind,
    /// Parameter values (CGS), in the order of `kind.spec().params`.
    pub params: Vec<f64>,
    /// Terminal nodes, in the order of `kind.spec().terminals`: index into the network's node
    /// list, `None` for ground.
    pub terminals: Vec<Option<usize>>,
    pub source: Source,
    /// First state index (into y).
    pub s: usize,
    /// First algebraic index (into y).
    pub a: usize,
    /// Index into the valve-state vector (ideal valves only).
    pub valve: usize,
}

/// A port: a node where the 3D side's flow enters or leaves.
#[derive(Debug, Clone)]
pub struct Port {
    pub info: PortInfo,
    pub node: usize,
}

/// The assembled network: layout, equations, Jacobian.
#[derive(Debug, Clone)]
pub struct Network {
    pub blocks: Vec<Block>,
    pub nodes: Vec<String>,
    pub ports: Vec<Port>,
    pub nx: usize,
    pub n: usize,
    pub n_valves: usize,
    /// Kind of each unknown (tolerances, units).
    pub var_kind: Vec<VarKind>,
    /// Name of each unknown (for errors and observables).
    pub var_name: Vec<String>,
    /// True when no block is nonlinear in y (valve states fixed).
    pub linear: bool,
    /// True when, in addition, no block's coefficients depend on time (no elastance chamber).
    pub constant_jacobian: bool,
}

/// Scratch memory for the solves, owned by the caller so the step never allocates.
#[derive(Debug, Clone)]
pub struct Work {
    pub f: Vec<f64>,
    pub jac: Vec<f64>,
    pub res: Vec<f64>,
    pub mat: Vec<f64>,
    pub tmp: Vec<f64>,
    pub start: Vec<f64>,
    pub delta: Vec<f64>,
    pub trial: Vec<f64>,
    pub scale: Vec<f64>,
    pub lu: Lu,
    /// The (γ, valve states) the factorisation in `lu` belongs to, when the network's Jacobian
    /// is constant in time (no elastance, no tanh valve): a repeated step reuses it.
    pub cached: Option<(u64, Vec<bool>)>,
}

impl Work {
    pub fn new(n: usize) -> Work {
        Work { f: vec![0.0; n], jac: vec![0.0; n * n], res: vec![0.0; n], mat: vec![0.0; n * n], tmp: vec![0.0; n], start: vec![0.0; n], delta: vec![0.0; n], trial: vec![0.0; n], scale: vec![1.0; n], lu: Lu::new(n), cached: None }
    }
}

impl Network {
    /// Lay out unknowns for blocks whose terminals are already resolved. States first (in block
    /// order), then node pressures, then block through-flows.
    pub fn assemble(mut blocks: Vec<Block>, nodes: Vec<String>, ports: Vec<Port>) -> Network {
        let mut nx = 0;
        let mut var_kind = Vec::new();
        let mut var_name = Vec::new();
        for b in &mut blocks {
            b.s = nx;
            for (st, k) in b.kind.spec().states {
                nx += 1;
                var_kind.push(*k);
                var_name.push(format!("{}.{}", b.name, st));
            }
        }
        for nname in &nodes {
            var_kind.push(VarKind::Pressure);
            var_name.push(format!("P_{nname}"));
        }
        let mut next = nx + nodes.len();
        let mut n_valves = 0;
        let mut linear = true;
        for b in &mut blocks {
            b.a = next;
            for _ in 0..b.kind.spec().n_alg {
                var_kind.push(VarKind::Flow);
                var_name.push(format!("Q_{}", b.name));
                next += 1;
            }
            if b.kind == Kind::Valve {
                b.valve = n_valves;
                n_valves += 1;
            }
            if b.kind == Kind::ValveTanh {
                linear = false;
            }
        }
        let constant_jacobian = linear && !blocks.iter().any(|b| b.kind == Kind::Elastance);
        Network { blocks, nodes, ports, nx, n: next, n_valves, var_kind, var_name, linear, constant_jacobian }
    }

    /// Row / unknown index of node `i`'s pressure.
    pub fn node_var(&self, i: usize) -> usize {
        self.nx + i
    }

    fn pressure(&self, y: &[f64], node: Option<usize>) -> f64 {
        match node {
            Some(i) => y[self.nx + i],
            None => 0.0,
        }
    }

    /// The through-flow unknown of a block (the state for an inductor), if it has one.
    pub fn block_flow_var(&self, b: &Block) -> usize {
        match b.kind {
            Kind::Inductor => b.s,
            _ => b.a,
        }
    }

    /// Evaluate `F(y) = (f, g)` into `f` and its Jacobian `∂F/∂y` (row-major) into `jac`.
    pub fn eval(&self, t: f64, y: &[f64], flows: &[f64], valve_open: &[bool], f: &mut [f64], jac: &mut [f64]) {
        let n = self.n;
        f.iter_mut().for_each(|v| *v = 0.0);
        jac.iter_mut().for_each(|v| *v = 0.0);
        // Helper closures cannot borrow jac mutably twice; use index arithmetic directly.
        let nx = self.nx;
        let pv = |node: Option<usize>| node.map(|i| nx + i);
        // Ports: KCL rows get −(injection).
        for (k, port) in self.ports.iter().enumerate() {
            let row = nx + port.node;
            let inj = match port.info.kind {
                PortKind::Outlet => flows[k],
                PortKind::Inlet => -flows[k],
            };
            f[row] -= inj;
        }
        for b in &self.blocks {
            let par = &b.params;
            // KCL contributions: flow into the block at each terminal.
            let qv = match b.kind {
                Kind::Pressure => Some((b.a, -1.0)), // the source delivers Q into its node
                Kind::Elastance => Some((b.a, 1.0)), // Q flows into the chamber
                Kind::Rc | Kind::Rcr | Kind::Windkessel4 => Some((b.a, 1.0)),
                _ => None,
            };
            match qv {
                Some((q, sign)) => {
                    if let Some(i) = b.terminals[0] {
                        f[nx + i] += sign * y[q];
                        jac[(nx + i) * n + q] += sign;
                    }
                }
                None => {
                    let q = self.block_flow_var(b);
                    if let Some(i) = b.terminals[0] {
                        f[nx + i] += y[q];
                        jac[(nx + i) * n + q] += 1.0;
                    }
                    if let Some(i) = b.terminals[1] {
                        f[nx + i] -= y[q];
                        jac[(nx + i) * n + q] -= 1.0;
                    }
                }
            }
            let t0 = b.terminals[0];
            let t1 = b.terminals.get(1).copied().flatten();
            let dp = self.pressure(y, t0) - self.pressure(y, t1);
            // d(dp)/dy entries: +1 on P_in, −1 on P_out.
            let add_dp = |jac: &mut [f64], row: usize, scale: f64| {
                if let Some(c) = pv(t0) {
                    jac[row * n + c] += scale;
                }
                if let Some(c) = pv(t1) {
                    jac[row * n + c] -= scale;
                }
            };
            match b.kind {
                Kind::Resistor => {
                    let (q, r) = (b.a, par[0]);
                    f[q] = dp - r * y[q];
                    add_dp(jac, q, 1.0);
                    jac[q * n + q] = -r;
                }
                Kind::Capacitor => {
                    let (u, q, c) = (b.s, b.a, par[0]);
                    f[u] = y[q] / c;
                    jac[u * n + q] = 1.0 / c;
                    f[q] = y[u] - dp;
                    jac[q * n + u] = 1.0;
                    add_dp(jac, q, -1.0);
                }
                Kind::Inductor => {
                    let (q, l) = (b.s, par[0]);
                    f[q] = dp / l;
                    add_dp(jac, q, 1.0 / l);
                }
                Kind::Valve => {
                    let q = b.a;
                    if valve_open[b.valve] {
                        let r = par[0];
                        f[q] = dp - r * y[q];
                        add_dp(jac, q, 1.0);
                        jac[q * n + q] = -r;
                    } else if par[1] > 0.0 {
                        let r = par[1];
                        f[q] = dp - r * y[q];
                        add_dp(jac, q, 1.0);
                        jac[q * n + q] = -r;
                    } else {
                        f[q] = y[q];
                        jac[q * n + q] = 1.0;
                    }
                }
                Kind::ValveTanh => {
                    let q = b.a;
                    let (rmin, rmax, k) = (par[0], par[1], par[2]);
                    let th = (k * dp).tanh();
                    let r = rmin + (rmax - rmin) * 0.5 * (1.0 - th);
                    let dr = -(rmax - rmin) * 0.5 * k * (1.0 - th * th);
                    f[q] = dp - r * y[q];
                    add_dp(jac, q, 1.0 - dr * y[q]);
                    jac[q * n + q] = -r;
                }
                Kind::Pressure => {
                    let q = b.a;
                    let pt = match &b.source {
                        Source::Constant => par[0],
                        Source::Table(tab) => tab.eval(t),
                    };
                    f[q] = self.pressure(y, t0) - pt;
                    if let Some(c) = pv(t0) {
                        jac[q * n + c] = 1.0;
                    }
                }
                Kind::Flow => {
                    let q = b.a;
                    let qt = match &b.source {
                        Source::Constant => par[0],
                        Source::Table(tab) => tab.eval(t),
                    };
                    f[q] = y[q] - qt;
                    jac[q * n + q] = 1.0;
                }
                Kind::Rc => {
                    let (pc, q) = (b.s, b.a);
                    let (r, c, pd) = (par[0], par[1], par[2]);
                    f[pc] = (y[q] - (y[pc] - pd) / r) / c;
                    jac[pc * n + q] = 1.0 / c;
                    jac[pc * n + pc] = -1.0 / (r * c);
                    f[q] = self.pressure(y, t0) - y[pc];
                    add_dp(jac, q, 1.0);
                    jac[q * n + pc] = -1.0;
                }
                Kind::Rcr => {
                    let (pc, q) = (b.s, b.a);
                    let (rp, c, rd, pd) = (par[0], par[1], par[2], par[3]);
                    f[pc] = (y[q] - (y[pc] - pd) / rd) / c;
                    jac[pc * n + q] = 1.0 / c;
                    jac[pc * n + pc] = -1.0 / (rd * c);
                    f[q] = self.pressure(y, t0) - y[pc] - rp * y[q];
                    add_dp(jac, q, 1.0);
                    jac[q * n + pc] = -1.0;
                    jac[q * n + q] = -rp;
                }
                Kind::Windkessel4 => {
                    let (pc, ql, q) = (b.s, b.s + 1, b.a);
                    let (rp, l, c, rd, pd) = (par[0], par[1], par[2], par[3], par[4]);
                    f[pc] = (y[q] - (y[pc] - pd) / rd) / c;
                    jac[pc * n + q] = 1.0 / c;
                    jac[pc * n + pc] = -1.0 / (rd * c);
                    f[ql] = (self.pressure(y, t0) - y[pc]) / l;
                    add_dp(jac, ql, 1.0 / l);
                    jac[ql * n + pc] = -1.0 / l;
                    f[q] = self.pressure(y, t0) - y[pc] - rp * (y[q] - y[ql]);
                    add_dp(jac, q, 1.0);
                    jac[q * n + pc] = -1.0;
                    jac[q * n + q] = -rp;
                    jac[q * n + ql] = rp;
                }
                Kind::Elastance => {
                    let (v, q) = (b.s, b.a);
                    let e = elastance(par, t);
                    f[v] = y[q];
                    jac[v * n + q] = 1.0;
                    f[q] = self.pressure(y, t0) - e * (y[v] - par[2]);
                    add_dp(jac, q, 1.0);
                    jac[q * n + v] = -e;
                }
            }
        }
    }

    /// Solve `x − rhs − γ f(x, z, t) = 0, g(x, z, t) = 0` for `y` (in place; `y` holds the
    /// initial guess). `γ = 0` with `rhs = x` is the algebraic solve at fixed states.
    /// Valve states are switched until consistent (module docs).
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &self,
        t: f64,
        y: &mut [f64],
        rhs: &[f64],
        gamma: f64,
        flows: &[f64],
        valve_open: &mut [bool],
        w: &mut Work,
    ) -> Result<(), LpnError> {
        if self.n_valves == 0 {
            return self.newton(t, y, rhs, gamma, flows, valve_open, w);
        }
        let rounds = 2 * self.n_valves + 2;
        w.start.copy_from_slice(y);
        for round in 0..=rounds {
            if round > 0 {
                y.copy_from_slice(&w.start);
            }
            self.newton(t, y, rhs, gamma, flows, valve_open, w)?;
            let mut changed = false;
            for b in self.blocks.iter().filter(|b| b.kind == Kind::Valve) {
                let q = y[b.a];
                let dp = self.pressure(y, b.terminals[0]) - self.pressure(y, b.terminals[1]);
                let open = valve_open[b.valve];
                if open && q < 0.0 {
                    valve_open[b.valve] = false;
                    changed = true;
                } else if !open && dp > 0.0 {
                    valve_open[b.valve] = true;
                    changed = true;
                }
            }
            if !changed {
                return Ok(());
            }
        }
        Err(LpnError::NewtonFailed { t_s: t, iterations: rounds, residual: f64::NAN })
    }

    /// Residual `w.res` and Jacobian `w.mat` of the discretised system at `y`.
    #[allow(clippy::too_many_arguments)]
    fn discretised(&self, t: f64, y: &[f64], rhs: &[f64], gamma: f64, flows: &[f64], valve_open: &[bool], w: &mut Work) {
        let (n, nx) = (self.n, self.nx);
        self.eval(t, y, flows, valve_open, &mut w.f, &mut w.jac);
        for i in 0..nx {
            w.res[i] = y[i] - rhs[i] - gamma * w.f[i];
            for j in 0..n {
                w.mat[i * n + j] = -gamma * w.jac[i * n + j];
            }
            w.mat[i * n + i] += 1.0;
        }
        for i in nx..n {
            w.res[i] = w.f[i];
            w.mat[i * n..(i + 1) * n].copy_from_slice(&w.jac[i * n..(i + 1) * n]);
        }
    }

    /// Newton with backtracking on the row-equilibrated residual `max_i |r_i| / max_j |J_ij|`
    /// (Armijo factor 1e-4, halving down to 1/256; Dennis & Schnabel §6.3). Linear networks
    /// take exactly one full step.
    #[allow(clippy::too_many_arguments)]
    fn newton(
        &self,
        t: f64,
        y: &mut [f64],
        rhs: &[f64],
        gamma: f64,
        flows: &[f64],
        valve_open: &[bool],
        w: &mut Work,
    ) -> Result<(), LpnError> {
        let n = self.n;
        let max_iter = 60;
        let mut last_res = f64::INFINITY;
        let mut r_prev = f64::INFINITY;
        if self.linear {
            // One exact Newton step; the factorisation is reused while (γ, valve states) repeat.
            self.discretised(t, y, rhs, gamma, flows, valve_open, w);
            if !w.res.iter().all(|v| v.is_finite()) {
                let r = w.res.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                return Err(LpnError::NewtonFailed { t_s: t, iterations: 0, residual: r });
            }
            let fresh = match &w.cached {
                Some((g, modes)) => !(self.constant_jacobian && *g == gamma.to_bits() && modes.as_slice() == valve_open),
                None => true,
            };
            if fresh {
                w.cached = None;
                w.lu.factor(&w.mat).map_err(|s| LpnError::SingularNetwork { t_s: t, equation: self.var_name[s.row].clone() })?;
                if self.constant_jacobian {
                    w.cached = Some((gamma.to_bits(), valve_open.to_vec()));
                }
            }
            w.lu.solve(&mut w.res, &mut w.tmp);
            for i in 0..n {
                y[i] -= w.res[i];
            }
            return Ok(());
        }
        for it in 0..max_iter {
            self.discretised(t, y, rhs, gamma, flows, valve_open, w);
            let mut merit0 = 0.0f64;
            for i in 0..n {
                let m = w.mat[i * n..(i + 1) * n].iter().fold(0.0f64, |m, v| m.max(v.abs()));
                w.scale[i] = if m > 0.0 { 1.0 / m } else { 1.0 };
                merit0 = merit0.max(w.res[i].abs() * w.scale[i]);
            }
            last_res = w.res.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if !last_res.is_finite() {
                return Err(LpnError::NewtonFailed { t_s: t, iterations: it, residual: last_res });
            }
            w.lu.factor(&w.mat).map_err(|s| LpnError::SingularNetwork {
                t_s: t,
                equation: self.var_name[s.row].clone(),
            })?;
            w.lu.solve(&mut w.res, &mut w.tmp);
            w.delta.copy_from_slice(&w.res);
            let tol = |i: usize, y: &[f64]| 1e-10 * y[i].abs() + self.var_kind[i].atol();
            // Update size in units of the tolerance.
            let r = (0..n).fold(0.0f64, |m, i| m.max(w.delta[i].abs() / tol(i, y)));
            // Converged: within tolerance; or at the round-off floor: Newton has stopped
            // contracting (θ = r_k/r_{k−1} ≥ ½, where it contracts quadratically otherwise)
            // while already within 1e3 tolerances (1e-7 relative).
            let theta = r / r_prev;
            r_prev = r;
            let converged = r <= 1.0 || (it > 0 && theta >= 0.5 && r <= 1e3);
            // Near the root the full step is taken: the merit there is at round-off and
            // backtracking would only stall.
            if converged || r <= 1e3 {
                for i in 0..n {
                    y[i] -= w.delta[i];
                }
                if converged {
                    return Ok(());
                }
                continue;
            }
            let mut lambda = 1.0;
            loop {
                for i in 0..n {
                    w.trial[i] = y[i] - lambda * w.delta[i];
                }
                let trial = std::mem::take(&mut w.trial);
                self.discretised(t, &trial, rhs, gamma, flows, valve_open, w);
                w.trial = trial;
                let merit = (0..n).fold(0.0f64, |m, i| m.max(w.res[i].abs() * w.scale[i]));
                if merit <= (1.0 - 1e-4 * lambda) * merit0 || lambda < 1.0 / 256.0 {
                    break;
                }
                lambda *= 0.5;
            }
            y.copy_from_slice(&w.trial);
        }
        Err(LpnError::NewtonFailed { t_s: t, iterations: max_iter, residual: last_res })
    }

    /// Volume stored in compliant blocks, ml: Σ C·u over capacitors and Windkessel capacitors
    /// plus Σ V over chambers. Constant in a closed network.
    pub fn stored_volume(&self, y: &[f64]) -> f64 {
        self.blocks
            .iter()
            .map(|b| match b.kind {
                Kind::Capacitor => b.params[0] * y[b.s],
                Kind::Rc => b.params[1] * y[b.s],
                Kind::Rcr | Kind::Windkessel4 => b.params[if b.kind == Kind::Rcr { 1 } else { 2 }] * y[b.s],
                Kind::Elastance => y[b.s],
                _ => 0.0,
            })
            .sum()
    }

    /// Initial states from the blocks' parameters (algebraic part zero).
    pub fn initial_y(&self) -> Vec<f64> {
        let mut y = vec![0.0; self.n];
        for b in &self.blocks {
            match b.kind {
                Kind::Capacitor => y[b.s] = b.params[1],
                Kind::Inductor => y[b.s] = b.params[1],
                Kind::Rc => y[b.s] = b.params[3],
                Kind::Rcr => y[b.s] = b.params[4],
                Kind::Windkessel4 => y[b.s] = b.params[5],
                Kind::Elastance => y[b.s] = b.params[3],
                _ => {}
            }
        }
        y
    }
}

/// E(t) of an elastance chamber from its parameter vector (blocks.rs order).
pub fn elastance(par: &[f64], t: f64) -> f64 {
    let (emax, emin, period, onset, tc, tr) = (par[0], par[1], par[4], par[5], par[6], par[7]);
    emin + (emax - emin) * activation(t, period, onset, tc, tr)
}

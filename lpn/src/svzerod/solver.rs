//! The generalised-α DAE integrator and svZeroD's run loop.
//!
//! The model is the DAE `r(y, ẏ, t) = E·ẏ + F·y + c(y, ẏ, t) = 0`. One step from `(y_n, ẏ_n)`
//! (Jansen, Whiting & Hulbert 2000, CMAME 190:305; svZeroD `Integrator::step`):
//!
//! ```text
//!   α_m = (3 − ρ∞) / (2(1 + ρ∞)),   α_f = 1/(1 + ρ∞),   γ = ½ + α_m − α_f
//!   predictor:  y_{n+1} = y_n,   ẏ_{n+1} = (1 − 1/γ)·ẏ_n
//!   repeat:     y_{n+α_f} = y_n + α_f(y_{n+1} − y_n),   ẏ_{n+α_m} = ẏ_n + α_m(ẏ_{n+1} − ẏ_n)
//!               r = r(y_{n+α_f}, ẏ_{n+α_m}, t_n + α_f·Δt);  stop when max|r| < atol
//!               [(E + ∂c/∂ẏ)·α_m + (F + ∂c/∂y)·α_f·γ·Δt] Δẏ = −r
//!               ẏ_{n+1} += Δẏ,   y_{n+1} += γ·Δt·Δẏ
//! ```
//!
//! Second-order accurate and A-stable for every ρ∞ ∈ [0, 1]; ρ∞ = 0.5 by default. The linear
//! systems are solved by dense LU with partial pivoting after row equilibration (the models
//! this engine runs have tens to a few hundred unknowns) by the sparse LU of [`super::sparse`],
//! whose elimination program is analysed once and replayed under threshold pivoting. The run loop — steady initial
//! condition (31 steps of Δt = T/10 with time-varying parameters at their mean and Windkessel
//! capacitances at 0), output selection, the cycle-to-cycle-error extension — reproduces
//! svZeroD's `Solver::run_integration` step for step, including its bookkeeping of time.

use super::blocks::{Asm, Cap};
use super::sparse::SparseLu;
use super::{Model, SvZeroDError};

/// The state `(y, ẏ)` at one time.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    pub y: Vec<f64>,
    pub yd: Vec<f64>,
}

/// Generalised-α coefficients and the Newton workspace for one step size.
pub struct Integrator {
    am: f64,
    af: f64,
    gamma: f64,
    dt: f64,
    atol: f64,
    max_iter: usize,
    n: usize,
    jac: Vec<f64>,
    r: Vec<f64>,
    d: Vec<f64>,
    y_af: Vec<f64>,
    yd_am: Vec<f64>,
    lu: SparseLu,
    /// Newton iterations taken so far (for statistics).
    pub iterations: u64,
    pub steps: u64,
}

impl Integrator {
    pub fn new(n: usize, dt: f64, rho: f64, atol: f64, max_iter: usize) -> Integrator {
        let am = 0.5 * (3.0 - rho) / (1.0 + rho);
        let af = 1.0 / (1.0 + rho);
        let gamma = 0.5 + am - af;
        Integrator {
            am,
            af,
            gamma,
            dt,
            atol,
            max_iter,
            n,
            jac: vec![0.0; n * n],
            r: vec![0.0; n],
            d: vec![0.0; n],
            y_af: vec![0.0; n],
            yd_am: vec![0.0; n],
            lu: SparseLu::new(n),
            iterations: 0,
            steps: 0,
        }
    }

    pub fn set_dt(&mut self, dt: f64) {
        self.dt = dt;
    }

    /// One step from `old` at time `time` (s); returns the state at `time + Δt`.
    pub fn step(
        &mut self,
        model: &mut Model,
        old: &State,
        time: f64,
    ) -> Result<State, SvZeroDError> {
        let n = self.n;
        let mut new = State {
            y: old.y.clone(),
            yd: old
                .yd
                .iter()
                .map(|v| v * (1.0 - 1.0 / self.gamma))
                .collect(),
        };
        let t = time + self.af * self.dt;
        model.update_time(t);
        let cy = self.af * self.gamma * self.dt;
        let cyd = self.am;
        self.steps += 1;
        for it in 0..self.max_iter {
            for i in 0..n {
                self.y_af[i] = old.y[i] + (new.y[i] - old.y[i]) * self.af;
                self.yd_am[i] = old.yd[i] + (new.yd[i] - old.yd[i]) * self.am;
            }
            self.r.iter_mut().for_each(|v| *v = 0.0);
            self.jac.iter_mut().for_each(|v| *v = 0.0);
            {
                let mut a = Asm {
                    y: &self.y_af,
                    yd: &self.yd_am,
                    r: &mut self.r,
                    jac: &mut self.jac,
                    n,
                    cy,
                    cyd,
                };
                model.assemble(&mut a);
            }
            let mut res = 0.0f64;
            for (i, v) in self.r.iter().enumerate() {
                if !v.is_finite() {
                    return Err(SvZeroDError::NonFinite {
                        t_s: t,
                        variable: model.equation_owner(i),
                    });
                }
                res = res.max(v.abs());
            }
            if res < self.atol {
                break;
            } else if it == self.max_iter - 1 {
                return Err(SvZeroDError::NewtonFailed {
                    t_s: t,
                    iterations: self.max_iter,
                    residual: res,
                });
            }
            for i in 0..n {
                self.d[i] = -self.r[i];
            }
            if let Err(row) = self.lu.solve(&mut self.jac, &mut self.d) {
                return Err(SvZeroDError::Singular {
                    t_s: t,
                    variable: model.var_names.get(row).cloned().unwrap_or_default(),
                });
            }
            model.post_solve(&mut new.y);
            let c = self.gamma * self.dt;
            for i in 0..n {
                new.yd[i] += self.d[i];
                new.y[i] += self.d[i] * c;
            }
            self.iterations += 1;
        }
        Ok(new)
    }
}

/// Solve `A x = b` in place (A row-major n×n, overwritten by its LU factors; b becomes x), by
/// Gaussian elimination with row equilibration and partial pivoting. `Err(col)` names the
/// column whose pivot vanished.
///
/// The Newton matrices of lumped networks have a handful of entries per row, so the
/// elimination visits only the nonzero entries of each pivot row (`cols` is caller-owned
/// scratch of length n): the work is O(n²) for the scans plus O(fill) for the updates,
/// instead of O(n³).
pub fn lu_solve(
    a: &mut [f64],
    b: &mut [f64],
    perm: &mut [usize],
    cols: &mut Vec<usize>,
    n: usize,
) -> Result<(), usize> {
    for i in 0..n {
        let row = &mut a[i * n..(i + 1) * n];
        let m = row.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if m == 0.0 || !m.is_finite() {
            return Err(i);
        }
        let s = 1.0 / m;
        row.iter_mut().for_each(|v| *v *= s);
        b[i] *= s;
        perm[i] = i;
    }
    for k in 0..n {
        let mut p = k;
        let mut best = a[k * n + k].abs();
        for i in k + 1..n {
            let v = a[i * n + k].abs();
            if v > best {
                best = v;
                p = i;
            }
        }
        if best == 0.0 {
            return Err(k);
        }
        if p != k {
            for j in k..n {
                a.swap(k * n + j, p * n + j);
            }
            b.swap(k, p);
            perm.swap(k, p);
        }
        cols.clear();
        for j in k + 1..n {
            if a[k * n + j] != 0.0 {
                cols.push(j);
            }
        }
        let inv = 1.0 / a[k * n + k];
        let bk = b[k];
        for i in k + 1..n {
            let aik = a[i * n + k];
            if aik != 0.0 {
                let f = aik * inv;
                a[i * n + k] = 0.0;
                for &j in cols.iter() {
                    a[i * n + j] -= f * a[k * n + j];
                }
                b[i] -= f * bk;
            }
        }
    }
    for k in (0..n).rev() {
        let mut s = b[k];
        for j in k + 1..n {
            s -= a[k * n + j] * b[j];
        }
        b[k] = s / a[k * n + k];
    }
    Ok(())
}

/// The outcome of a run: the kept times and states.
#[derive(Debug, Clone)]
pub struct Run {
    pub times: Vec<f64>,
    pub states: Vec<State>,
    /// Average Newton iterations per step.
    pub avg_newton: f64,
    /// Extra cycles run for the cycle-to-cycle criterion (no Windkessel).
    pub extra_cycles: usize,
}

/// The steady initial condition (when configured) and the initial-state-dependent constants.
pub fn setup_initial(model: &mut Model) -> Result<State, SvZeroDError> {
    let mut state = State {
        y: model.y0.clone(),
        yd: model.yd0.clone(),
    };
    if model.sim.steady_initial {
        let dt = model.period / 10.0;
        model.to_steady();
        let mut int = Integrator::new(
            model.var_names.len(),
            dt,
            model.sim.rho,
            model.sim.atol,
            model.sim.max_iter,
        );
        for i in 0..31 {
            state = int.step(model, &state, dt * i as f64)?;
        }
        model.to_unsteady();
    }
    model.setup_initial_state(&state);
    Ok(state)
}

/// The time steps of a run and the bytes of the states it keeps, checked before anything is
/// allocated: a step count past 2⁶³, or states that do not fit the memory this process may
/// still take ([`crate::memory`]), are refused with the figures.
fn budget(model: &Model) -> Result<u64, SvZeroDError> {
    let sp = &model.sim;
    let steps = (sp.pts_per_cycle as u128 - 1) * sp.cycles as u128 + 1;
    if steps > i64::MAX as u128 {
        return Err(SvZeroDError::TooLarge {
            message: format!(
                "number_of_time_pts_per_cardiac_cycle {} × number_of_cardiac_cycles {} is {steps} time steps, past the 2⁶³ a run can count; give fewer points or cycles",
                sp.pts_per_cycle, sp.cycles
            ),
        });
    }
    let kept = if sp.output_all_cycles { steps as f64 / sp.output_interval as f64 } else { sp.pts_per_cycle as f64 }
        + if sp.use_cycle_to_cycle_error { 2.0 * sp.pts_per_cycle as f64 } else { 0.0 };
    // Each kept state is y and ẏ; the table then holds one row of the outputs per state.
    let bytes = kept * model.var_names.len().max(1) as f64 * 8.0 * 3.0 + kept * 64.0;
    crate::memory::check_fits("svZeroD run (its kept states and output table)", bytes.min(u64::MAX as f64) as u64)
        .map_err(|m| SvZeroDError::TooLarge { message: format!("{m}; {kept:.3e} states of {} unknowns are kept (number_of_time_pts_per_cardiac_cycle {}, output_all_cycles {})", model.var_names.len(), sp.pts_per_cycle, sp.output_all_cycles) })?;
    Ok(steps as u64)
}

/// Run the whole simulation as svZeroD's `Solver::run` does.
pub fn run(model: &mut Model) -> Result<Run, SvZeroDError> {
    run_with(model, &mut |_, _| true)
}

/// [`run`], calling `progress(step, total)` every 4096 steps; false stops the run.
pub fn run_with(model: &mut Model, progress: &mut dyn FnMut(u64, u64) -> bool) -> Result<Run, SvZeroDError> {
    let total = budget(model)?;
    let mut state = setup_initial(model)?;
    let sp = model.sim.clone();
    let pts = sp.pts_per_cycle;
    let num_steps = total as usize;
    let dt = model.period / (pts as f64 - 1.0);
    let n = model.var_names.len();
    let mut int = Integrator::new(n, dt, sp.rho, sp.atol, sp.max_iter);
    let mut times = vec![];
    let mut states = vec![];
    let mut time = 0.0;
    let start_last = num_steps as i64 - pts as i64;
    if sp.output_all_cycles || 0 >= start_last {
        times.push(time);
        states.push(state.clone());
    }
    let two = 2 * (pts - 1) + 1;
    let mut last_two: Vec<State> = if sp.use_cycle_to_cycle_error {
        vec![state.clone(); two]
    } else {
        vec![]
    };
    let mut counter2 = 0usize;
    let mut interval = 0usize;
    for i in 1..num_steps {
        if sp.use_cycle_to_cycle_error && i as i64 == num_steps as i64 - two as i64 + 1 {
            last_two[counter2] = state.clone();
            counter2 += 1;
        }
        state = int.step(model, &state, time)?;
        if i % 4096 == 0 && !progress(i as u64, total) {
            return Err(SvZeroDError::Interrupted { step: i as u64, total, t_s: time });
        }
        if sp.use_cycle_to_cycle_error && counter2 > 0 && counter2 < two {
            last_two[counter2] = state.clone();
            counter2 += 1;
        }
        interval += 1;
        time = dt * i as f64;
        if interval == sp.output_interval || (!sp.output_all_cycles && i as i64 == start_last) {
            if sp.output_all_cycles || i as i64 >= start_last {
                times.push(time);
                states.push(state.clone());
            }
            interval = 0;
        }
    }
    let mut extra = 0;
    if sp.use_cycle_to_cycle_error && !model.has_windkessel {
        let caps = model.cap_dofs();
        let mut converged = caps_converged(&last_two, &caps, pts, sp.cycle_to_cycle_error);
        while !converged {
            if extra > 10_000 {
                return Err(SvZeroDError::BadValue {
                    context: "simulation_parameters".into(),
                    key: "sim_cycle_to_cycle_percent_error".into(),
                    message: "the caps did not converge in 10 000 extra cycles".into(),
                });
            }
            last_two.rotate_left(pts - 1);
            let mut c = pts;
            for i in 1..pts {
                state = int.step(model, &state, time)?;
                last_two[c] = state.clone();
                c += 1;
                interval += 1;
                time = dt * i as f64;
                if interval == sp.output_interval
                    || (!sp.output_all_cycles && i as i64 == start_last)
                {
                    if sp.output_all_cycles || i as i64 >= start_last {
                        times.push(time);
                        states.push(state.clone());
                    }
                    interval = 0;
                }
            }
            extra += 1;
            converged = caps_converged(&last_two, &caps, pts, sp.cycle_to_cycle_error);
        }
    }
    if !sp.output_all_cycles {
        if let Some(&t0) = times.first() {
            times.iter_mut().for_each(|t| *t -= t0);
        }
    }
    let avg_newton = if int.steps > 0 {
        int.iterations as f64 / int.steps as f64
    } else {
        0.0
    };
    Ok(Run {
        times,
        states,
        avg_newton,
        extra_cycles: extra,
    })
}

/// svZeroD's cap-convergence check: the relative change of the cycle means of flow and
/// pressure at every vessel cap is at most `err`.
fn caps_converged(s: &[State], caps: &[(usize, usize)], pts: usize, err: f64) -> bool {
    for &(q, p) in caps {
        let (mut q0, mut p0, mut q1, mut p1) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..pts {
            q0 += s[i].y[q];
            p0 += s[i].y[p];
            q1 += s[pts - 1 + i].y[q];
            p1 += s[pts - 1 + i].y[p];
        }
        let eq = ((q1 - q0) / q0).abs();
        let ep = ((p1 - p0) / p0).abs();
        if eq > err || ep > err {
            return false;
        }
    }
    true
}

impl Model {
    /// (flow, pressure) unknowns of every vessel cap.
    pub(crate) fn cap_dofs(&self) -> Vec<(usize, usize)> {
        let mut out = vec![];
        for b in &self.blocks {
            match b.cap {
                Cap::Inlet => {
                    let n = &self.nodes[b.inlets[0]];
                    out.push((n.flow, n.pres));
                }
                Cap::Outlet => {
                    let n = &self.nodes[b.outlets[0]];
                    out.push((n.flow, n.pres));
                }
                Cap::None => {}
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lu_solves_a_permuted_system() {
        // A needs a row swap (zero leading pivot); the solution is exact in binary, so the
        // tolerance only covers round-off of O(n·ε).
        let mut a = vec![0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 3.0, 0.0, 1.0];
        let x = [1.0, -2.0, 0.5];
        let mut b = vec![
            a[0] * x[0] + a[1] * x[1] + a[2] * x[2],
            a[3] * x[0] + a[4] * x[1] + a[5] * x[2],
            a[6] * x[0] + a[7] * x[1] + a[8] * x[2],
        ];
        let mut perm = vec![0; 3];
        lu_solve(&mut a, &mut b, &mut perm, &mut vec![], 3).unwrap();
        for i in 0..3 {
            assert!((b[i] - x[i]).abs() < 1e-14, "{b:?}");
        }
    }

    #[test]
    fn lu_reports_a_singular_matrix() {
        let mut a = vec![1.0, 2.0, 2.0, 4.0];
        let mut b = vec![1.0, 2.0];
        let mut perm = vec![0; 2];
        assert!(lu_solve(&mut a, &mut b, &mut perm, &mut vec![], 2).is_err());
    }
}

//! An svZeroD model as a cusp [`Circulation`]: its external-solver coupling blocks are the ports.
//!
//! A coupling block with `location: "inlet"` feeds the 0D model from the 3D domain, so it is an
//! [`PortKind::Outlet`] of the 3D domain; `location: "outlet"` delivers 0D flow into the 3D
//! domain, an [`PortKind::Inlet`]. In both cases svZeroD's node flow (from the upstream block
//! to the downstream one) equals cusp's forward port flow, so flows pass through unchanged.
//! Each `advance` holds the port flows constant over the step and takes one generalised-α
//! step of length `dt` with the model's ρ∞ and Newton settings; the returned pressures are the
//! coupling nodes' pressures at the end of the step.
//!
//! `initialize` starts from the file's initial condition and, when the file asks for it, runs
//! svZeroD's steady initial condition with the coupling blocks' own `values` (their mean) as
//! the port flows; from then on the 3D side's flows replace those values.

use super::solver::{setup_initial, Integrator, State};
use super::{Model, SvZeroDError};
use crate::units::ns_to_s;
use crate::{Circulation, LpnError, PortInfo, Snapshot};

/// A coupled svZeroD circulation.
pub struct SvZeroDCirculation {
    name: String,
    template: Model,
    model: Model,
    ports: Vec<PortInfo>,
    /// Parameter index of each port's prescribed flow.
    port_params: Vec<usize>,
    state: State,
    integrator: Integrator,
    t_ns: i64,
    step: u64,
    initialized: bool,
}

impl SvZeroDCirculation {
    /// Wrap a model; it must have at least one FLOW external coupling block.
    pub fn new(name: &str, model: Model) -> Result<SvZeroDCirculation, SvZeroDError> {
        if model.ports.is_empty() {
            return Err(SvZeroDError::Topology {
                block: "model".into(),
                message: "has no external_solver_coupling_blocks, so it has no ports to couple"
                    .into(),
            });
        }
        let ports = model
            .ports
            .iter()
            .map(|p| PortInfo {
                name: p.name.clone(),
                kind: p.kind,
            })
            .collect();
        let port_params = model
            .ports
            .iter()
            .map(|p| model.blocks[p.block].params[0])
            .collect();
        let n = model.size();
        let s = &model.sim;
        let integrator = Integrator::new(
            n,
            model.period / (s.pts_per_cycle as f64 - 1.0),
            s.rho,
            s.atol,
            s.max_iter,
        );
        let state = State {
            y: model.y0.clone(),
            yd: model.yd0.clone(),
        };
        Ok(SvZeroDCirculation {
            name: name.to_string(),
            template: model.clone(),
            model,
            ports,
            port_params,
            state,
            integrator,
            t_ns: 0,
            step: 0,
            initialized: false,
        })
    }

    fn pressures(&self) -> Vec<f64> {
        self.model
            .ports
            .iter()
            .map(|p| self.state.y[p.pres_var])
            .collect()
    }

    /// The full state vector and its unknown names.
    pub fn state(&self) -> (&[String], &[f64]) {
        (&self.model.var_names, &self.state.y)
    }
}

impl Circulation for SvZeroDCirculation {
    fn name(&self) -> &str {
        &self.name
    }

    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    fn initialize(&mut self, t0_ns: i64) -> Result<Vec<f64>, LpnError> {
        self.model = self.template.clone();
        self.model.pvals = self.model.params.iter().map(|p| p.get(0.0)).collect();
        self.state = setup_initial(&mut self.model)?;
        self.t_ns = t0_ns;
        self.step = 0;
        self.initialized = true;
        Ok(self.pressures())
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> Result<Vec<f64>, LpnError> {
        if !self.initialized {
            return Err(LpnError::BadInput(
                "advance called before initialize".into(),
            ));
        }
        if t_ns != self.t_ns {
            return Err(LpnError::BadInput(format!(
                "advance at t = {t_ns} ns but the model is at {} ns",
                self.t_ns
            )));
        }
        if dt_ns <= 0 {
            return Err(LpnError::BadInput(format!(
                "dt = {dt_ns} ns must be positive"
            )));
        }
        if flows.len() != self.ports.len() {
            return Err(LpnError::PortCount {
                expected: self.ports.len(),
                got: flows.len(),
            });
        }
        if let Some((i, q)) = flows.iter().enumerate().find(|(_, q)| !q.is_finite()) {
            return Err(LpnError::BadInput(format!(
                "flow {q} at port `{}` is not finite",
                self.ports[i].name
            )));
        }
        for (&pid, &q) in self.port_params.iter().zip(flows) {
            self.model.params[pid].set_constant(q);
        }
        self.integrator.set_dt(ns_to_s(dt_ns));
        let new = self
            .integrator
            .step(&mut self.model, &self.state, ns_to_s(t_ns))?;
        self.state = new;
        self.t_ns = t_ns + dt_ns;
        self.step += 1;
        Ok(self.pressures())
    }

    fn save(&self) -> Snapshot {
        let mut values = self.state.y.clone();
        values.extend_from_slice(&self.state.yd);
        for b in &self.model.blocks {
            values.extend_from_slice(&b.init);
        }
        Snapshot {
            model: self.name.clone(),
            t_ns: self.t_ns,
            step: self.step,
            values,
        }
    }

    fn restore(&mut self, s: &Snapshot) -> Result<(), LpnError> {
        let n = self.model.size();
        let want = 2 * n + 2 * self.model.blocks.len();
        if s.model != self.name || s.values.len() != want {
            return Err(LpnError::BadSnapshot(format!(
                "snapshot of `{}` with {} values; this is `{}` with {want}",
                s.model,
                s.values.len(),
                self.name
            )));
        }
        self.state.y.copy_from_slice(&s.values[..n]);
        self.state.yd.copy_from_slice(&s.values[n..2 * n]);
        for (k, b) in self.model.blocks.iter_mut().enumerate() {
            b.init
                .copy_from_slice(&s.values[2 * n + 2 * k..2 * n + 2 * k + 2]);
        }
        self.t_ns = s.t_ns;
        self.step = s.step;
        self.initialized = true;
        Ok(())
    }

    fn observables(&self) -> Vec<(String, f64)> {
        self.model
            .var_names
            .iter()
            .cloned()
            .zip(self.state.y.iter().copied())
            .collect()
    }
}

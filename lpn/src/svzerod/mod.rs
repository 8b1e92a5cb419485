//! # svZeroD models in lpn
//!
//! Reads svZeroDSolver's JSON model format (SimVascular; Menon, Richter, Pfaller et al.,
//! JOSS 2024) and runs it with an engine of our own that assembles the same DAE
//! `E·ẏ + F·y + c(y, ẏ, t) = 0` block by block and integrates it with the same generalised-α
//! scheme (ρ∞, Newton tolerance and iteration limit from the file), so that results agree
//! with svZeroDSolver to its own test tolerance `|a − e| ≤ 1e-7·(1 + |e|)`.
//!
//! - [`input`]: the JSON reader (strict keys; block and node order as upstream).
//! - [`blocks`]: every block's equations and linearisation.
//! - [`solver`]: the generalised-α step, the steady initial condition and the run loop.
//! - [`output`]: the vessel and variable result layouts and their CSV.
//! - [`coupled`]: a [`crate::Circulation`] whose ports are the model's external-solver
//!   coupling blocks, so an svZeroD model can be the circulation of a coupled run.
//!
//! ```no_run
//! let model = lpn::svzerod::Model::from_path("model.json")?;
//! let table = model.simulate()?;
//! std::fs::write("out.csv", table.to_csv()).unwrap();
//! # Ok::<(), lpn::svzerod::SvZeroDError>(())
//! ```
//!
//! Unsupported: 3D-coupled simulation parameters (`coupled_simulation`), PRESSURE-type
//! external coupling blocks (a cusp port takes a flow), parameters given as expressions.
//! `resistive_junction` follows the equations in the shared README but has no upstream test
//! case and could not be cross-checked (svzerod 3.2 rejects or crashes on it).

pub mod activation;
pub mod blocks;
pub mod coupled;
pub mod input;
pub mod output;
pub mod param;
pub mod solver;
pub mod sparse;

use crate::{LpnError, PortKind};
use blocks::{Asm, Block};
pub use coupled::SvZeroDCirculation;
pub use output::{Row, Table};
use param::Parameter;
use solver::State;
use std::path::Path;
use thiserror::Error;

/// Errors of the svZeroD reader and engine.
#[derive(Debug, Error)]
pub enum SvZeroDError {
    #[error("not valid JSON: {0}")]
    Json(String),
    #[error("{context}: unknown key `{key}`; valid keys are: {}", valid.join(", "))]
    UnknownKey {
        context: String,
        key: String,
        valid: Vec<String>,
    },
    #[error("{context}: missing key `{key}`")]
    MissingKey { context: String, key: String },
    #[error("{context}: `{key}`: {message}")]
    BadValue {
        context: String,
        key: String,
        message: String,
    },
    #[error("{name}: unsupported {what} `{given}`; supported: {}", supported.join(", "))]
    Unsupported {
        what: String,
        name: String,
        given: String,
        supported: Vec<String>,
    },
    #[error("{referenced_by} names the block `{name}`, which does not exist{}", if known.is_empty() { String::new() } else { format!("; blocks are: {}", known.join(", ")) })]
    UnknownBlock {
        name: String,
        referenced_by: String,
        known: Vec<String>,
    },
    #[error("Inconsistent cardiac cycle period defined in parameters: {first} s, then {second} s from {origin}")]
    InconsistentPeriod {
        first: f64,
        second: f64,
        origin: String,
    },
    #[error("block `{block}`: {message}")]
    Topology { block: String, message: String },
    #[error("Newton did not converge at t = {t_s} s in {iterations} iterations (max residual {residual:e}); try a smaller time step or a larger maximum_nonlinear_iterations")]
    NewtonFailed {
        t_s: f64,
        iterations: usize,
        residual: f64,
    },
    #[error("singular Newton matrix at t = {t_s} s (at unknown `{variable}`); the model is under-determined there")]
    Singular { t_s: f64, variable: String },
    #[error("non-finite residual at t = {t_s} s in an equation of block `{variable}`")]
    NonFinite { t_s: f64, variable: String },
    #[error("I/O error on {path}: {message}")]
    Io { path: String, message: String },
    #[error("simulation_parameters: {message}")]
    TooLarge { message: String },
    #[error("stopped at time step {step} of {total} (t = {t_s} s); svZeroD's table is the last cycle, so nothing was written")]
    Interrupted { step: u64, total: u64, t_s: f64 },
}

impl From<SvZeroDError> for LpnError {
    fn from(e: SvZeroDError) -> LpnError {
        LpnError::SvZeroD(e.to_string())
    }
}

/// The simulation parameters svZeroD reads (with its defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    pub cycles: usize,
    pub pts_per_cycle: usize,
    pub atol: f64,
    pub max_iter: usize,
    pub rho: f64,
    pub steady_initial: bool,
    pub output_all_cycles: bool,
    pub output_interval: usize,
    pub output_variable_based: bool,
    pub output_mean_only: bool,
    pub output_derivative: bool,
    pub use_cycle_to_cycle_error: bool,
    /// As a fraction (the file gives percent).
    pub cycle_to_cycle_error: f64,
}

/// A connection between two blocks, with its two unknowns.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// `<upstream>:<downstream>`.
    pub name: String,
    pub flow: usize,
    pub pres: usize,
}

/// An external-solver coupling block seen as a port.
#[derive(Debug, Clone, PartialEq)]
pub struct Port {
    pub name: String,
    pub kind: PortKind,
    pub block: usize,
    pub flow_var: usize,
    pub pres_var: usize,
}

/// An assembled svZeroD model.
#[derive(Debug, Clone)]
pub struct Model {
    pub sim: SimParams,
    /// The cardiac period T (s).
    pub period: f64,
    pub blocks: Vec<Block>,
    pub params: Vec<Parameter>,
    pub nodes: Vec<Node>,
    /// Unknown names, in svZeroD's order (`flow:a:b`, `pressure:a:b`, …, `Vc:ventricle`).
    pub var_names: Vec<String>,
    pub y0: Vec<f64>,
    pub yd0: Vec<f64>,
    pub has_windkessel: bool,
    pub ports: Vec<Port>,
    /// Things the reader accepted but a user should hear about.
    pub warnings: Vec<String>,
    // Run-time state.
    #[doc(hidden)]
    pub pvals: Vec<f64>,
    #[doc(hidden)]
    pub steady: bool,
}

impl Model {
    /// Read a model from JSON text.
    pub fn from_json(text: &str) -> Result<Model, SvZeroDError> {
        let mut m = input::read(text)?;
        m.pvals = m.params.iter().map(|p| p.get(0.0)).collect();
        Ok(m)
    }

    /// Read a model file.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Model, SvZeroDError> {
        let p = path.as_ref();
        let text = std::fs::read_to_string(p).map_err(|e| SvZeroDError::Io {
            path: p.display().to_string(),
            message: e.to_string(),
        })?;
        Model::from_json(&text).map_err(|e| match e {
            SvZeroDError::Json(m) => SvZeroDError::Json(format!("{}: {m}", p.display())),
            other => other,
        })
    }

    /// Run the simulation and return svZeroD's result table.
    pub fn simulate(&self) -> Result<Table, SvZeroDError> {
        let (_, t) = self.run()?;
        Ok(t)
    }

    /// Run the simulation; the raw run and its table.
    pub fn run(&self) -> Result<(solver::Run, Table), SvZeroDError> {
        self.run_with(&mut |_, _| true)
    }

    /// [`run`](Self::run), calling `progress(step, total)` every few thousand steps; it returns
    /// false to stop the run ([`SvZeroDError::Interrupted`]).
    pub fn run_with(&self, progress: &mut dyn FnMut(u64, u64) -> bool) -> Result<(solver::Run, Table), SvZeroDError> {
        let mut m = self.clone();
        let run = solver::run_with(&mut m, progress)?;
        let table = Table::from_run(&m, &run);
        Ok((run, table))
    }

    /// Number of unknowns.
    pub fn size(&self) -> usize {
        self.var_names.len()
    }

    pub(crate) fn update_time(&mut self, t: f64) {
        for (v, p) in self.pvals.iter_mut().zip(&self.params) {
            *v = p.get(t);
        }
        let (period, pv) = (self.period, &self.pvals);
        for b in self.blocks.iter_mut() {
            b.update_time(t, period, pv);
        }
    }

    pub(crate) fn assemble(&mut self, a: &mut Asm) {
        let (pv, steady) = (&self.pvals, self.steady);
        for b in self.blocks.iter_mut() {
            b.assemble(pv, steady, a);
        }
    }

    pub(crate) fn post_solve(&self, y: &mut [f64]) {
        for b in &self.blocks {
            b.post_solve(y);
        }
    }

    pub(crate) fn to_steady(&mut self) {
        self.steady = true;
        let mut zero = vec![false; self.params.len()];
        for b in &self.blocks {
            if b.kind.zeroes_capacitance_when_steady() {
                zero[b.params[1]] = true;
            }
        }
        for (p, z) in self.params.iter_mut().zip(zero) {
            p.to_steady(if z { Some(0.0) } else { None });
        }
    }

    pub(crate) fn to_unsteady(&mut self) {
        self.steady = false;
        for p in self.params.iter_mut() {
            p.to_unsteady();
        }
    }

    pub(crate) fn setup_initial_state(&mut self, s: &State) {
        let pv = &self.pvals;
        for b in self.blocks.iter_mut() {
            b.setup_initial_state(&s.y, &s.yd, pv);
        }
    }

    /// The block that owns global equation `eq`.
    pub(crate) fn equation_owner(&self, eq: usize) -> String {
        self.blocks
            .iter()
            .rev()
            .find(|b| b.eq0 <= eq)
            .map(|b| b.name.clone())
            .unwrap_or_default()
    }
}

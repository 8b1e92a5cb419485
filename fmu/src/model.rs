//! What an FMU needs from a circulation model, on top of [`lpn::Circulation`].
//!
//! Co-simulation drives the model only through `Circulation` (`initialize`, `advance`,
//! `save`, `restore`), so a co-simulation FMU gives exactly the native numbers. Model exchange
//! needs the model as an ODE, x' = f(t, x, Q), p = g(t, x, Q), with states x, port flows Q
//! (inputs) and port pressures p (outputs); the importer's integrator does the time stepping.
//! Parameters are exposed by name so an importer can change them before initialisation.

use crate::error::{FmuError, Result};
use lpn::{Circulation, LpnError};
use std::path::{Path, PathBuf};

/// One model parameter as the variable table shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamInfo {
    pub name: String,
    /// Current value, CGS.
    pub value: f64,
    /// Unit string in CGS (`dyn/cm2`, `ml/s`, `dyn.s/cm5`, ...), empty when dimensionless.
    pub unit: String,
    pub description: String,
}

/// A circulation model as the FMU sees it: the co-simulation view (`Circulation`) plus
/// parameters and the model-exchange ODE view.
pub trait FmuModel: Circulation {
    /// The model's parameters in a fixed order (the order of value references).
    fn parameter_table(&self) -> Vec<ParamInfo>;
    /// Change one parameter (before initialisation).
    fn set_param(&mut self, name: &str, value: f64) -> std::result::Result<(), LpnError>;
    /// Names of the ODE states, in the order of `states` / `derivatives`.
    fn state_names(&self) -> Vec<String>;
    /// Units of the ODE states (same order), CGS.
    fn state_units(&self) -> Vec<String>;
    /// Current state vector.
    fn states(&self) -> Vec<f64>;
    /// Overwrite the state vector (model exchange: the importer's integrator owns the states).
    fn set_states(&mut self, x: &[f64]) -> std::result::Result<(), LpnError>;
    /// dx/dt at time `t_s` with port flows `flows`, for the current states.
    fn derivatives(&mut self, t_s: f64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError>;
    /// Port pressures (dyn/cm²) at time `t_s` with port flows `flows`, for the current states.
    fn port_pressures_at(&mut self, t_s: f64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError>;
    /// One-line description for the model description.
    fn describe(&self) -> String;
}

/// A loaded model and the files it was read from (the model file first, then its tables).
pub struct Loaded {
    pub model: Box<dyn FmuModel>,
    pub files: Vec<PathBuf>,
}

/// Load a model file (TOML) and list the files it depends on.
pub fn load(path: &Path) -> Result<Loaded> {
    if !path.is_file() {
        return Err(FmuError::Resource(format!(
            "model file {} does not exist or is not a file",
            path.display()
        )));
    }
    lpn_model::load(path)
}

mod lpn_model {
    use super::*;
    use lpn::Model;

    pub fn load(path: &Path) -> Result<Loaded> {
        let m = Model::from_file(path)?;
        let files = m.files();
        Ok(Loaded { model: Box::new(m), files })
    }

    impl FmuModel for Model {
        fn parameter_table(&self) -> Vec<ParamInfo> {
            self.parameters()
                .into_iter()
                .map(|p| ParamInfo { name: p.name, value: p.value, unit: p.unit, description: p.description })
                .collect()
        }
        fn set_param(&mut self, name: &str, value: f64) -> std::result::Result<(), LpnError> {
            self.set_parameter(name, value)
        }
        fn state_names(&self) -> Vec<String> {
            Model::state_names(self)
        }
        fn state_units(&self) -> Vec<String> {
            Model::state_units(self).into_iter().map(str::to_string).collect()
        }
        fn states(&self) -> Vec<f64> {
            Model::states(self)
        }
        fn set_states(&mut self, x: &[f64]) -> std::result::Result<(), LpnError> {
            Model::set_states(self, x)
        }
        fn derivatives(&mut self, t_s: f64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
            Model::derivatives(self, t_s, flows)
        }
        fn port_pressures_at(&mut self, t_s: f64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
            Model::port_pressures_at(self, t_s, flows)
        }
        fn describe(&self) -> String {
            self.description().to_string()
        }
    }
}

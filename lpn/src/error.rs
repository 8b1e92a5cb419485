//! The lpn crate's one error type. Variants carry what a user needs to fix the problem.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum LpnError {
    /// A model file could not be read or parsed; `key` names the offending key where known.
    #[error("{file}: {message}")]
    ModelFile { file: String, message: String },
    /// A parameter is missing, negative, non-finite or otherwise out of range.
    #[error("{block}: parameter `{key}` = {value}: {reason}")]
    BadParameter { block: String, key: String, value: String, reason: String },
    /// A port name the caller used does not exist.
    #[error("unknown port `{name}`; the model's ports are: {valid}")]
    UnknownPort { name: String, valid: String },
    /// The caller passed the wrong number of port values.
    #[error("expected {expected} port values, got {got}")]
    PortCount { expected: usize, got: usize },
    /// An input (flow, time step) is not finite or not positive where it must be.
    #[error("bad input: {0}")]
    BadInput(String),
    /// Newton did not converge in a step.
    #[error("Newton failed at t = {t_s} s after {iterations} iterations (residual {residual:e})")]
    NewtonFailed { t_s: f64, iterations: usize, residual: f64 },
    /// A key of a model file (or of a table it names) has a bad value.
    #[error("{file}: `{key}` = {value}: {reason}")]
    ModelKey { file: String, key: String, value: String, reason: String },
    /// The network's equations are singular (e.g. a node with no path for its flow, two
    /// pressure sources on one node, an open ideal valve between two prescribed pressures).
    #[error("singular network at t = {t_s} s: the equation for `{equation}` is dependent on the others; check that every node has a path for its flow and that no node has two prescribed pressures")]
    SingularNetwork { t_s: f64, equation: String },
    /// A state snapshot does not fit this model.
    #[error("snapshot does not fit this model: {0}")]
    BadSnapshot(String),
    /// Errors of the svZeroD importer and engine.
    #[error("svZeroD: {0}")]
    SvZeroD(String),
    #[error("co-simulation: {0}")] Protocol(#[from] crate::protocol::ProtocolError),
    #[error("I/O error on {path}: {source}")]
    Io { path: String, #[source] source: std::io::Error },
}

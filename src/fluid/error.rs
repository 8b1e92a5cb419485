//! The fluid solver's errors.

/// Errors of the fluid solver, with the numbers needed to act on them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FluidError {
    #[error(
        "unstable at step {step}, t = {t:.6e} s, near ({:.4}, {:.4}, {:.4}) cm: {what}; CFL = {cfl:.3}, dt = {dt:.3e} s, largest stable dt ≈ {dt_stable:.3e} s",
        location[0], location[1], location[2]
    )]
    Unstable {
        step: u64,
        t: f64,
        location: [f64; 3],
        cfl: f64,
        dt: f64,
        dt_stable: f64,
        what: String,
    },
    #[error("bad parameter {name} = {value}: {valid}")]
    BadParameter {
        name: &'static str,
        value: f64,
        valid: &'static str,
    },
    #[error("field on {got} does not match the solver's {expected}")]
    GridMismatch { expected: String, got: String },
    #[error("bad boundary: {0}")]
    BadBoundary(String),
    #[error("port {port} does not exist ({count} ports)")]
    NoSuchPort { port: usize, count: usize },
    #[error("interior mask has {got} cells, the grid {expected}")]
    BadMask { expected: usize, got: usize },
    #[error("pressure solver: {0}")]
    Poisson(String),
    #[error("{0}")]
    Io(String),
}

//! Why a valve could not be built, with the numbers to act on.

use thiserror::Error;

/// Errors of valve construction; every variant carries the numbers a user needs.
#[derive(Debug, Error)]
pub enum ValveError {
    #[error(
        "N = {n} points around the annulus is not supported: N must be a multiple of 3 with N/3 a power of two; valid: {valid}"
    )]
    BadResolution { n: usize, valid: String },
    #[error("parameter `{name}` = {value} is invalid: expected {valid}")]
    BadParameter { name: &'static str, value: f64, valid: String },
    #[error("equilibrium at p = {pressure:.1} dyn/cm² did not converge: {residual}")]
    NotConverged { pressure: f64, residual: String },
    #[error("sparse solver: {0}")]
    Solver(String),
    #[error("fusion: {0}")]
    Fusion(String),
    #[error("geometry: {0}")]
    Geometry(String),
    #[error("I/O error on {path}: {message}")]
    Io { path: String, message: String },
}

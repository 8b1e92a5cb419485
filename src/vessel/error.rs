//! Why a vessel could not be built or imported.

use thiserror::Error;

/// Errors of vessel construction and import; variants carry the numbers a user needs.
#[derive(Debug, Error)]
pub enum VesselError {
    #[error("parameter `{name}` = {value} is invalid: expected {valid}")]
    BadParameter { name: &'static str, value: f64, valid: String },
    #[error("the vessel does not fit the box: {what} (box {grid})")]
    DoesNotFit { what: String, grid: String },
    #[error("flood fill: {0}")]
    Fill(String),
    #[error("mesh {path}: {message}")]
    Mesh { path: String, message: String },
    #[error("I/O error on {path}: {message}")]
    Io { path: String, message: String },
}

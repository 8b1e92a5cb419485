//! Why a metric could not be measured.

use thiserror::Error;
use super::beats;

/// Errors of the metrics; variants carry the numbers a user needs.
#[derive(Debug, Error)]
pub enum MetricsError {
    #[error(transparent)]
    Beats(#[from] beats::BeatsError),
    #[error("field `{name}` has {len} values, the grid {grid} needs {expected}")]
    BadLength { name: String, len: usize, expected: usize, grid: String },
    #[error("the grid {grid} has no cells or a non-positive cell size")]
    EmptyGrid { grid: String },
    #[error("point ({x:.4}, {y:.4}, {z:.4}) cm is outside the box {grid}")]
    Outside { x: f64, y: f64, z: f64, grid: String },
    #[error("slice `{name}`: {message}")]
    Slice { name: String, message: String },
    #[error("slice `{name}`: no forward flow over the run (max mean normal velocity U_T = {u_t} cm/s), so I1 and I2 are undefined")]
    NoForwardFlow { name: String, u_t: f64 },
    #[error("{what} is {value} at t = {t_ns} ns")]
    NotFinite { what: String, value: f64, t_ns: i64 },
    #[error("flow history: time {t_ns} ns is not after the previous {prev_ns} ns")]
    TimeOrder { t_ns: i64, prev_ns: i64 },
    #[error("beat period {period_ns} ns must be positive")]
    BadPeriod { period_ns: i64 },
}

//! # What a run measures (docs/method.md, "What is measured")
//!
//! - [`interp`]: trilinear interpolation of MAC face velocities and cell-centred pressure to
//!   any point; pressure probes (P_LV 1 cm inside the inlet, P_Ao at the outlet) and the
//!   transvalvular gradient P_LV − P_Ao;
//! - [`slice`]: planar slices of the lumen (a polygon in a plane), quadrature at ≈ h/2, the
//!   flow through them and the integral metrics I1, I2, IR with U_T the maximum over the run of
//!   the mean normal velocity — raw integrals kept per output time, indices formed at the end;
//! - [`flow`]: flux through a box-face patch, and per-beat volumes, peak flow and cardiac
//!   output from a flow history at integer-nanosecond times.
//!
//! Inputs are plain arrays — a [`crate::grid::Grid`], face arrays `[&[f64]; 3]` laid out as
//! `Loc::Face(a)` (first index fastest), cell arrays as `Loc::Cell` — so the metrics do not
//! depend on the fluid solver's types. Units: cm, s, ml/s, dyn/cm².

pub mod beats;
pub mod flow;
pub mod interp;
pub mod slice;

pub use flow::{patch_flow, Beat, BeatAccumulator};
pub use interp::{pressure_at, velocity_at, Faces};
pub use slice::{Slice, SliceImage, SliceIntegrals, SliceMetrics, SliceSeries};

use thiserror::Error;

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


pub type Result<T> = std::result::Result<T, MetricsError>;

/// Transvalvular gradient P_LV − P_Ao (same units as the inputs).
pub fn transvalvular_gradient(p_lv: f64, p_ao: f64) -> f64 {
    p_lv - p_ao
}

/// The gradient in mmHg, for reports, from pressures in dyn/cm².
pub fn transvalvular_gradient_mmhg(p_lv_dyn_per_cm2: f64, p_ao_dyn_per_cm2: f64) -> f64 {
    (p_lv_dyn_per_cm2 - p_ao_dyn_per_cm2) / lpn::units::MMHG
}

#[cfg(test)]
mod tests;

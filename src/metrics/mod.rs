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

mod error;
pub use error::MetricsError;
pub mod beats;
pub mod flow;
pub mod interp;
pub mod slice;

pub use flow::{patch_flow, Beat, BeatAccumulator};
pub use interp::{pressure_at, velocity_at, Faces};
pub use slice::{Slice, SliceImage, SliceIntegrals, SliceMetrics, SliceSeries};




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

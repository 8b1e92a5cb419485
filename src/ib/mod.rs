//! # Immersed-boundary coupling
//!
//! Kernels ([`kernel`]), interpolation and spreading on the MAC grid ([`interp`], with AVX2 + FMA
//! builds of their interior loops in `simd`), the explicit
//! stability estimate ([`stability`]), the IB time integrator ([`integrator`]) and structure
//! output for ParaView ([`vtk`]).

pub mod integrator;
pub mod interp;
pub mod kernel;
#[cfg(target_arch = "x86_64")]
mod simd;
pub mod stability;
pub mod vtk;

#[cfg(test)]
mod baseline;
#[cfg(test)]
mod bench;
#[cfg(test)]
mod tests;

pub use integrator::{IbParams, IbState, IbStepReport, IbSystem, IbTimes};
pub use interp::{interpolate, spread, Stencils};
pub use kernel::Kernel;
pub use stability::{stable_dt, StableDt};

use crate::structure::StructureError;

/// Why an IB step stopped. Every variant names the step, the simulated time and the marker,
/// with the numbers a user needs to choose a smaller time step.
#[derive(Debug, thiserror::Error)]
pub enum IbError {
    #[error(transparent)]
    Structure(#[from] StructureError),
    #[error("unstable at step {step} (t = {time:.6e} s): point {point} ({structure}) {what} at {position:?} cm; Δt = {dt:.3e} s, {stable}; reduce Δt below the estimate")]
    NonFinite { step: u64, time: f64, point: usize, structure: String, what: &'static str, position: [f64; 3], dt: f64, stable: StableDtText },
    #[error("unstable at step {step} (t = {time:.6e} s): point {point} ({structure}) at {position:?} cm moved {moved:.3e} cm = {moved_h:.3} h in one step (limit {limit_h} h); Δt = {dt:.3e} s, {stable}; reduce Δt below the estimate")]
    MovedTooFar { step: u64, time: f64, point: usize, structure: String, position: [f64; 3], moved: f64, moved_h: f64, limit_h: f64, dt: f64, stable: StableDtText },
    #[error("step {step} (t = {time:.6e} s): point {point} ({structure}) at {position:?} cm left the grid box {lo:?}..{hi:?} cm")]
    OutsideGrid { step: u64, time: f64, point: usize, structure: String, position: [f64; 3], lo: [f64; 3], hi: [f64; 3] },
    /// `unstable`: the fluid's own detector (CFL, a non-finite velocity) fired, as opposed to
    /// a bad parameter or a failed solve.
    #[error("fluid step {step} (t = {time:.6e} s) failed: {message}")]
    Fluid { step: u64, time: f64, message: String, unstable: bool },
    #[error("{what}: {message}")]
    Config { what: &'static str, message: String },
    #[error("structure output {path}: {message}")]
    Output { path: String, message: String },
}

impl IbError {
    /// True for the failures a smaller Δt can cure: the step's instability detector (a marker
    /// that moved too far or went non-finite, a non-finite force, a marker thrown out of the
    /// box) or the fluid's own (CFL, non-finite velocity). False for configuration, structure
    /// and output errors, which no Δt changes.
    pub fn is_instability(&self) -> bool {
        match self {
            IbError::NonFinite { .. } | IbError::MovedTooFar { .. } | IbError::OutsideGrid { .. } => true,
            IbError::Fluid { unstable, .. } => *unstable,
            IbError::Structure(_) | IbError::Config { .. } | IbError::Output { .. } => false,
        }
    }
}

/// The stable-Δt estimates carried by an error, computed at the last good configuration: the
/// Gershgorin bound (`stability::stable_dt`, safe but loose for dense structures) and the
/// power-iteration estimate (`stability::stable_dt_power`, close to the real limit). Either may
/// be missing when it cannot be computed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StableDtText {
    pub bound: Option<StableDt>,
    pub power: Option<StableDt>,
}

impl std::fmt::Display for StableDtText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.bound, self.power) {
            (Some(b), Some(p)) => write!(f, "{b}; power iteration: stable Δt ≈ {:.3e} s (estimated at the last good configuration)", p.dt),
            (Some(b), None) => write!(f, "{b} (estimated at the last good configuration)"),
            (None, Some(p)) => write!(f, "power iteration: stable Δt ≈ {:.3e} s (estimated at the last good configuration)", p.dt),
            (None, None) => write!(f, "no stable-Δt estimate available"),
        }
    }
}

impl From<IbError> for crate::Error {
    fn from(e: IbError) -> Self {
        crate::Error::Ib(e.to_string())
    }
}

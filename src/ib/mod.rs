//! # Immersed-boundary coupling
//!
//! Kernels ([`kernel`]), interpolation and spreading on the MAC grid ([`interp`], with AVX2 + FMA
//! builds of their interior loops in `simd`), the explicit
//! stability estimate ([`stability`]), the IB time integrator ([`integrator`]) and structure
//! output for ParaView ([`vtk`]).

mod error;
pub use error::{IbError, StableDtText};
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




//! # cusp FMU export
//!
//! FMI 2.0 (Co-Simulation and Model Exchange) and FMI 3.0 (Co-Simulation and Model Exchange)
//! through the C ABI, for lpn circulation models. One binary serves every model: the model
//! file travels in the FMU's `resources/` and is read at instantiate.
//!
//! - [`vars`]: the variable table, the single source of truth for modelDescription.xml
//!   ([`xml`]) and the value-reference dispatch ([`instance`]).
//! - [`instance`]: the FMI state machine shared by [`fmi2`] and [`fmi3`] (the C ABI).
//! - [`package`]: writes the `.fmu` zip and the FMI cross-check companions.
//!
//! No panic crosses the ABI: every exported function runs under `catch_unwind`, and every
//! failure is a status code plus a message through the importer's logger.

pub mod error;
pub mod fmi2;
pub mod fmi3;
pub mod instance;
pub mod model;
pub mod package;
pub mod vars;
pub mod xml;

pub use error::FmuError;

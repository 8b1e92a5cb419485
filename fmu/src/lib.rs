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
//!
//! ## Use
//!
//! ```text
//! cargo build -p fmu                                   # the binary, target/debug/libcusp_fmu.so
//! cusp fmu lpn/models/rcr.toml -o out                  # out/rcr.fmu (FMI 2.0, CS + ME) + companions
//! cusp fmu --all -o out                                # every shipped model, out/fmi2/ and out/fmi3/
//! python -c "import fmpy; fmpy.dump('out/rcr.fmu')"
//! ```
//!
//! Variables: `Q_<port>` (input, ml/s, positive forward), `P_<port>` (output, dyn/cm², display
//! mmHg), every model parameter as `block.key` (fixed: set before `exitInitializationMode`),
//! the ODE states and their `der(...)`. Co-simulation: one `doStep` = one
//! `Circulation::advance` at the requested step, bitwise the native result; the flow set before
//! a step is held over it, and the output after the step is the pressure at its end. Model
//! exchange: the importer integrates `derivatives`; outputs are `port_pressures_at` with the
//! current inputs. No event indicators and no time events.

pub mod error;
pub mod fmi2;
pub mod fmi3;
pub mod instance;
pub mod model;
pub mod package;
pub mod vars;
pub mod xml;

pub use error::FmuError;

//! The 3D side's view of the circulation: one trait, several transports, the MCAP recorder.
//!
//! The solver side has one notion of a circulation, [`lpn::Circulation`]. Every way of reaching
//! one implements it:
//!
//! | transport | type |
//! |---|---|
//! | a native model in process | `lpn` models (e.g. `lpn::model::Model`) |
//! | the protocol without a network (tests, benchmarks) | [`remote::Remote`]`<`[`remote::Loopback`]`>` |
//! | another process over Zenoh (feature `bus`) | [`remote::Remote`]`<`[`bus::ZenohExchange`]`>` via [`bus::connect`] |
//! | an FMI 2.0 / 3.0 co-simulation FMU in process | [`fmi::FmuCirculation`] |
//! | one model per port, side by side | [`compose::Composite`] |
//! | every exchange recorded to MCAP, around any of these | [`recorder::Recorder`] |
//! | started from an earlier run's state, around any of these | [`start::Shifted`] |
//!
//! The coupling schemes ([`scheme`]) take `&mut dyn Circulation`, so swapping transports needs
//! no change on the solver side. The wire protocol is docs/protocol.md; its messages are
//! `lpn::protocol`. The circulation side of the protocol is [`serve::Server`] (transport-free)
//! driven by [`bus::serve`] in `cusp lpn serve`; [`replay`] drives any circulation with the
//! flows of a recording.

pub mod attach;
pub mod compose;
pub mod fmi;
pub mod ranks;
pub mod recorder;
pub mod remote;
pub mod replay;
pub mod scheme;
pub mod serve;
pub mod stand_in;
pub mod start;

#[cfg(feature = "bus")]
pub mod bus;

pub use recorder::{read_recording, Recorder, RecorderOptions, Recording};
pub use remote::{Exchange, Loopback, Remote};
pub use scheme::{drive, Control, Coupled, Coupler, Domain, Implicit, Relaxation, Scheme, Schedule, Stepped};
pub use serve::Server;

use crate::error::{Error, Result};
use lpn::Circulation;
use std::path::Path;

/// Load a circulation from a file, by extension: `.toml` a native lpn model, or a file whose top
/// level holds a `[circulation]` table (a scene: its circulation, composed per port as
/// [`compose`] describes); `.json` an svZeroD model; `.fmu` an FMI 2.0 or 3.0 co-simulation FMU
/// (loaded in process) following cusp's port convention.
pub fn load_circulation(path: &Path) -> Result<Box<dyn Circulation>> {
    if path.extension().is_some_and(|e| e == "toml") {
        if let Some(t) = compose::circulation_table(path)? {
            let base = path.parent().unwrap_or_else(|| Path::new(""));
            return compose::build(&t, base, &path.display().to_string());
        }
    }
    load_model_file(path)
}

/// [`load_circulation`] for one model file (no `[circulation]` table).
pub fn load_model_file(path: &Path) -> Result<Box<dyn Circulation>> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("toml") => Ok(Box::new(lpn::Model::from_file(path)?)),
        Some("json") => {
            let model = lpn::svzerod::Model::from_path(path).map_err(|e| Error::Lpn(lpn::LpnError::SvZeroD(format!("{}: {e}", path.display()))))?;
            let name = path.file_stem().map_or_else(|| "svzerod".to_string(), |s| s.to_string_lossy().into_owned());
            let c = lpn::svzerod::SvZeroDCirculation::new(&name, model).map_err(|e| Error::Lpn(lpn::LpnError::SvZeroD(format!("{}: {e}", path.display()))))?;
            Ok(Box::new(c))
        }
        Some("fmu") => Ok(Box::new(fmi::FmuCirculation::open(path)?)),
        other => Err(Error::Usage(format!(
            "{}: unknown model kind {:?}; expected a .toml (lpn model), .json (svZeroD) or .fmu (FMI 2.0 or 3.0 co-simulation) file",
            path.display(),
            other.unwrap_or("")
        ))),
    }
}

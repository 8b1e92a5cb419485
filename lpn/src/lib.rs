//! # lpn — lumped-parameter (0D) circulation networks
//!
//! The 0D half of cusp's co-simulation: blocks (resistor, capacitor, inductor, valves,
//! prescribed pressure and flow, Windkessels, elastance chambers) joined at nodes into a
//! network, advanced by one A-stable implicit integrator at the step the caller chooses.
//! A *port* is where a 3D boundary attaches: the 3D side gives the network a flow and the
//! network returns a pressure.
//!
//! Units are CGS throughout (cm, g, s, dyn; pressure dyn/cm², flow ml/s = cm³/s).
//! mmHg appears only at the user's edge (model files, printed summaries) and is converted
//! once with [`units::MMHG`].
//!
//! Every way of running a model — in process, behind the Zenoh server, inside an FMU —
//! goes through the [`Circulation`] trait, so all three give the same numbers.
//!
//! Modules, in dependency order:
//! - [`units`]: the mmHg and nanosecond conversions at the edge;
//! - [`table`]: periodic tables (CSV), linear and periodic-cubic-spline interpolation;
//! - [`waveform`]: the project's LV pressure waveform from the published control points;
//! - [`dense`]: the small equilibrated LU the Newton iterations use;
//! - [`blocks`]: the block catalogue — terminals, parameters with units, equations;
//! - [`network`]: blocks joined at nodes, and the BDF2 integrator with Newton;
//! - [`model`]: strict TOML model files and [`Model`], which implements [`Circulation`];
//! - [`circulation`]: the trait, ports and snapshots shared by every transport.
//!
//! Shipped models (lpn/models/): `rcr.toml`, `lv_table.toml` (+ `lv_pressure.csv`),
//! `default_circulation.toml`, `windkessel4.toml`, `elastance_ventricle.toml`.

pub mod blocks;
pub mod circulation;
pub mod dense;
pub mod error;
pub mod memory;
pub mod model;
pub mod network;
pub mod protocol;
#[doc(hidden)]
pub mod scratch;
pub mod svzerod;
pub mod table;
pub mod units;
pub mod waveform;

pub use circulation::{Circulation, PortInfo, PortKind, Snapshot};
pub use error::LpnError;
pub use model::{Model, Parameter, TimeFeature};

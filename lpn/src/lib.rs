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

pub mod blocks;
pub mod circulation;
pub mod dense;
pub mod error;
pub mod model;
pub mod network;
pub mod protocol;
pub mod svzerod;
pub mod table;
pub mod units;
pub mod waveform;

pub use circulation::{Circulation, PortInfo, PortKind, Snapshot};
pub use error::LpnError;
pub use model::{Model, Parameter};

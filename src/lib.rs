//! # cusp — immersed-boundary FSI of tricuspid and bicuspid aortic valves
//!
//! The 3D side of cusp and its command line. Modules follow dependency order and nothing
//! imports upward:
//!
//! `geometry` / `grid` → `fluid` → `structure` → `ib` → `valve` / `vessel` → `scene` → `coupling` /
//! `metrics` / `output`.
//!
//! Units are CGS throughout (cm, g, s, dyn); mmHg only at the user's edge (see `lpn::units`).

pub mod cpu;
pub mod memory;
pub mod interrupt;
pub mod error;
pub mod persist;
pub(crate) mod geometry;
pub mod grid;
pub mod fluid;
pub mod structure;
pub mod ib;
pub mod valve;
pub mod vessel;
pub mod scene;
pub mod study;
pub mod coupling;
pub mod metrics;
pub mod output;
pub mod cli;

pub use error::Error;

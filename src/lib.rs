//! # cusp — immersed-boundary FSI of tricuspid and bicuspid aortic valves
//!
//! The 3D side of cusp and its command line. Modules follow dependency order, lowest first;
//! each imports only modules of lower levels (tests/module_order.rs holds the code to it):
//!
//! Order: `cpu` · `interrupt` · `memory` · `persist` · `geometry` → `grid` → `structure` → `vessel` → `fluid` → `ib` → `parallel` → `valve` → `metrics` → `error` → `output` → `coupling` → `scene` → `ladder` → `study` → `cli`
//!
//! The foundations (CPU features, Ctrl-C, memory budgets, the checkpoint encoding, vector
//! helpers) need nothing; the grid, the structures and the vessel geometry come next, then the fluid solver,
//! the immersed-boundary coupling of the two, its distributed building blocks (`parallel`: slabs
//! of the grid over MPI ranks), the valves built on it and the metrics read from it. `error` gathers the module errors as sources for everything above it: the output
//! writers, the coupling to a circulation, the scenes that assemble and run a 3D case, the
//! ladder of runs and the study over them, and the command line.
//!
//! Units are CGS throughout (cm, g, s, dyn); mmHg only at the user's edge (see `lpn::units`).

pub mod cpu;
pub mod interrupt;
pub mod memory;
pub mod persist;
pub(crate) mod geometry;
pub mod grid;
pub mod structure;
pub mod vessel;
pub mod fluid;
pub mod ib;
pub mod valve;
pub mod metrics;
pub mod error;
pub mod output;
pub mod coupling;
pub mod scene;
pub mod ladder;
pub mod study;
pub mod cli;
pub mod parallel;

pub use error::Error;

//! The machine's memory and disk, as `lpn::memory` measures them (shared with the lumped side,
//! whose svZeroD runs check their stored states against it).

pub use lpn::memory::*;

//! Subcommands of the `cusp` command: one file each, owning its arguments and its body.

pub mod bench;
pub mod fmu;
pub mod lpn;
pub mod lpn_run;
pub mod lpn_serve;
pub mod replay;
pub mod run;
pub mod study;

//! `cusp lpn serve`: serve a circulation to a 3D side over Zenoh (docs/protocol.md).
//!
//! ```text
//! cusp lpn serve lpn/models/rcr.toml                       # loopback, tcp/127.0.0.1:7447
//! cusp lpn serve model.fmu --listen tcp/127.0.0.1:7450 --prefix run1/circulation
//! cusp lpn serve model.json --connect tcp/router-host:7447 # through a zenoh router
//! ```

use crate::error::{Error, Result};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The model: a cusp model (.toml), an svZeroD model (.json), an FMI 2.0 or 3.0 co-simulation FMU (.fmu), or a file with a `[circulation]` table (a scene: its circulation, composed per port).
    pub model: PathBuf,
    /// Key-expression prefix of this coupling (one per coupled pair).
    #[arg(long, default_value = lpn::protocol::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Zenoh endpoint(s) to listen on (default tcp/127.0.0.1:7447 when neither --listen nor --connect is given).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint(s) to connect to (a router, or a solver that listens).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Exit with an error when no request arrives for this many seconds (default: wait forever).
    #[arg(long)]
    pub idle_timeout: Option<f64>,
    /// Exit when the process with this pid ends (`cusp run` passes its own: the circulation
    /// it starts lives as long as the run, however slowly the run steps).
    #[arg(long, value_name = "PID")]
    pub parent_pid: Option<u32>,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
}

#[cfg(feature = "bus")]
pub fn main(args: Args) -> Result<()> {
    use crate::coupling::bus::{self, BusOptions, ServeEnd, ServeOptions};
    let circ = crate::coupling::load_circulation(&args.model)?;
    let opts = BusOptions::server(&args.prefix, args.listen, args.connect);
    let idle_timeout = match args.idle_timeout {
        Some(s) if s.is_finite() && s > 0.0 => Some(std::time::Duration::from_secs_f64(s)),
        Some(s) => return Err(Error::Usage(format!("--idle-timeout {s}: must be a positive number of seconds"))),
        None => None,
    };
    let end = bus::serve(circ, &opts, &ServeOptions { idle_timeout, parent: args.parent_pid, verbose: !args.quiet })?;
    match end {
        ServeEnd::Shutdown { steps } => {
            if !args.quiet {
                eprintln!("cusp lpn serve: shutdown after {steps} steps");
            }
            Ok(())
        }
        ServeEnd::SolverGone { .. } => Ok(()),
        ServeEnd::ParentGone { steps } => Err(Error::Coupling(format!("the parent process {} ended (after {steps} steps); exiting", args.parent_pid.unwrap_or(0)))),
        ServeEnd::Idle { steps } => Err(Error::Coupling(format!("no request for {} s (after {steps} steps); exiting", args.idle_timeout.unwrap_or(0.0)))),
    }
}

#[cfg(not(feature = "bus"))]
pub fn main(_args: Args) -> Result<()> {
    Err(Error::Usage("`cusp lpn serve` needs the `bus` feature (Zenoh); rebuild without --no-default-features".into()))
}

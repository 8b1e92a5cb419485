//! `cusp lpn run` and `cusp lpn serve`.

use crate::error::{Error, Result};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: LpnCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum LpnCommand {
    /// Run a model file (cusp TOML or svZeroD JSON) and write its results.
    Run(RunArgs),
    /// Serve a model to a 3D side over Zenoh (see docs/protocol.md).
    Serve(ServeArgs),
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

pub fn main(args: Args) -> Result<()> {
    match args.command {
        LpnCommand::Run(_) => Err(Error::Usage("`cusp lpn run` is not available in this build yet".into())),
        LpnCommand::Serve(_) => Err(Error::Usage("`cusp lpn serve` is not available in this build yet".into())),
    }
}

//! `cusp lpn run` (src/cli/lpn_run.rs) and `cusp lpn serve` (src/cli/lpn_serve.rs).

use crate::error::Result;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: LpnCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum LpnCommand {
    /// Run a model file (cusp TOML or svZeroD JSON) and write its results.
    Run(super::lpn_run::Args),
    /// Serve a model to a 3D side over Zenoh (see docs/protocol.md).
    Serve(super::lpn_serve::Args),
}

pub fn main(args: Args) -> Result<()> {
    match args.command {
        LpnCommand::Run(a) => super::lpn_run::main(a),
        LpnCommand::Serve(a) => super::lpn_serve::main(a),
    }
}

//! `cusp lpn serve`.

use crate::error::{Error, Result};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Remaining arguments (this subcommand is being built).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub rest: Vec<String>,
}

pub fn main(_args: Args) -> Result<()> {
    Err(Error::Usage("`cusp lpn serve` is not available in this build yet".into()))
}

//! What a `cusp run` asks for: the scene file, its overrides and how to run it — the command
//! line of `cusp run`, and what the ladder and the study compare to tell whether two runs are
//! the same run.

use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The scene file (e.g. scenes/0d.toml).
    pub scene: PathBuf,
    /// Output directory (default: out/<scene name>/).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// 3D scenes: the resolution rung by name or Δx (coarsest 0.2, coarse 0.1, medium 0.075, fine 0.05, finest 0.0375), overriding the scene's.
    #[arg(long)]
    pub rung: Option<String>,
    /// 3D scenes: run the circulation in this process instead of a separate one over Zenoh.
    #[arg(long)]
    pub in_process: bool,
    /// 3D scenes: number of beats, overriding the scene's.
    #[arg(long)]
    pub beats: Option<f64>,
    /// 3D scenes: no progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Override a scene key before the scene is checked, e.g. `--set aorta.wall=penalty
    /// --set time.dt_safety=0.7` (repeatable; the key must exist in the scene's kind).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// 3D scenes: continue the run in the output directory from its checkpoint.bin (same scene
    /// and `--set` options; `--beats` may be raised to extend a finished run).
    #[arg(long)]
    pub resume: bool,
    /// 3D scenes: seconds of wall time between checkpoints (0: none), overriding
    /// `output.checkpoint_every` (default 600). A run also writes one when it ends.
    #[arg(long, value_name = "SECONDS")]
    pub checkpoint_every: Option<f64>,
}

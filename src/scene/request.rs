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
    /// Attach to a circulation already running (docs/protocol.md) at this Zenoh endpoint
    /// (repeatable; e.g. tcp/127.0.0.1:7447) instead of the scene's model; nothing is started.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Attach to a running circulation that connects to this endpoint (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// The running circulation's key-expression prefix (default cusp/circulation).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Seconds to wait for the running circulation's first answer (default 30).
    #[arg(long, value_name = "SECONDS")]
    pub connect_timeout: Option<f64>,
    /// The running circulation serves this port only (e.g. aorta); the scene's model (or the
    /// port's own table) serves the others.
    #[arg(long, value_name = "PORT")]
    pub peer_port: Option<String>,
}

impl RunArgs {
    /// The scene overrides: `--set` and, for `--connect`/`--listen`/`--prefix`/
    /// `--connect-timeout`/`--peer-port`, the `circulation.peer` (or
    /// `circulation.port.<name>.peer`) keys they stand for.
    pub fn overrides(&self) -> Vec<String> {
        let mut sets = self.set.clone();
        let attach = !self.connect.is_empty() || !self.listen.is_empty() || self.prefix.is_some() || self.connect_timeout.is_some() || self.peer_port.is_some();
        if !attach {
            return sets;
        }
        let table = match &self.peer_port {
            Some(p) => format!("circulation.port.{p}"),
            None => "circulation".into(),
        };
        // The peer replaces the table's model; a TOML array of strings keeps endpoints whole.
        sets.push(format!("{table}.model=\"\""));
        let list = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(", "));
        sets.push(format!("{table}.peer.connect={}", list(&self.connect)));
        sets.push(format!("{table}.peer.listen={}", list(&self.listen)));
        if let Some(p) = &self.prefix {
            sets.push(format!("{table}.peer.prefix={p:?}"));
        }
        if let Some(t) = self.connect_timeout {
            sets.push(format!("{table}.peer.connect_timeout={t:?}"));
        }
        sets
    }
}

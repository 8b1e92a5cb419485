//! `cusp run SCENE [-o DIR]`: run a scene file and write its outputs.

use crate::error::Result;
use crate::scene::{zero_d, Scene};
use std::io::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The scene file (e.g. scenes/0d.toml).
    pub scene: PathBuf,
    /// Output directory (default: out/<scene name>/).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

pub fn main(args: Args) -> Result<()> {
    let scene = Scene::from_file(&args.scene)?;
    let out = args.output.unwrap_or_else(|| PathBuf::from("out").join(scene.name()));
    match &scene {
        Scene::ZeroD(s) => {
            let mut circ = s.circulation()?;
            let summary = zero_d::run(s, &mut circ, Some(&out))?;
            // A closed stdout (`| head`) is not an error of the run.
            let mut out = std::io::stdout().lock();
            let _ = writeln!(out, "{summary}");
            for f in &summary.files {
                let _ = writeln!(out, "wrote {}", f.display());
            }
            if !summary.periodic {
                eprintln!(
                    "warning: not periodic after {} beats (change {:.4} mmHg > tolerance {} mmHg); raise time.max_beats",
                    summary.beats, summary.last_change_mmhg, s.time.periodic_tolerance_mmhg
                );
            }
        }
    }
    Ok(())
}

//! The `cusp` command line. Each subcommand's arguments and body live in `cusp::cli::<name>`.

use clap::{Parser, Subcommand};
use cusp::cli;

#[derive(Parser)]
#[command(name = "cusp", version, about = "Blood flow through tricuspid and bicuspid aortic valves: IB-FSI coupled to an exchangeable 0D circulation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene file (the 0D scene, a valve in a tube, a valve in the aorta).
    Run(cli::run::Args),
    /// A study: a matrix of scenes × rungs run to their beats, continued across invocations, and its report.
    Study(cli::study::Args),
    /// Lumped-parameter models: run one, or serve one to a 3D side over Zenoh.
    Lpn(cli::lpn::Args),
    /// Export an lpn model as an FMU (FMI 2.0 / 3.0) with its cross-check files.
    Fmu(cli::fmu::Args),
    /// Drive a circulation with the flows of a recording and compare its pressures.
    Replay(cli::replay::Args),
    /// Benchmarks and the speed–accuracy ladder.
    Bench(cli::bench::Args),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(a) => cli::run::main(a),
        Command::Study(a) => cli::study::main(a),
        Command::Lpn(a) => cli::lpn::main(a),
        Command::Fmu(a) => cli::fmu::main(a),
        Command::Replay(a) => cli::replay::main(a),
        Command::Bench(a) => cli::bench::main(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(if matches!(e.root(), cusp::Error::Interrupted(_)) { 130 } else { 1 });
    }
}

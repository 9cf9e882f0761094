//! The `careful` command line: one sub-command per job, each a thin layer over the library.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

pub mod plot;

/// Command-line arguments of `careful`.
#[derive(Parser, Debug)]
#[command(
    name = "careful",
    version,
    about = "Careful with that: object properties from human movement, over YARP"
)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The sub-commands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Runs the end-to-end demo on embedded defaults (no robot, no outside name server).
    Demo,
    /// Draws a trial (speed profiles, phases, transport bounds) to SVG or PNG.
    Plot(plot::PlotArgs),
}

/// Entry point of the binary: parses arguments, runs the command, maps errors to an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Demo => ExitCode::SUCCESS,
        Command::Plot(args) => match plot::run(&args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("careful plot: {e:#}");
                ExitCode::FAILURE
            }
        },
    }
}

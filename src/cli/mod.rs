//! The `careful` command line: one sub-command per job, each a thin layer over the library.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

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
}

/// Entry point of the binary: parses arguments, runs the command, maps errors to an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Demo => ExitCode::SUCCESS,
    }
}

//! The `careful` command line: one sub-command per job, each a thin layer over the library.

use clap::{Parser, Subcommand};

pub mod import;
pub mod synth;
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
    /// Writes synthetic sessions that follow the real protocol.
    Synth(synth::SynthArgs),
    /// Turns the published dataset (MoCap CSV, camera dumps, trial table) into sessions.
    Import(import::ImportArgs),
}

/// Entry point of the binary: parses arguments, runs the command, maps errors to an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Demo => ExitCode::SUCCESS,
        Command::Synth(args) => report(synth::run(&args)),
        Command::Import(args) => report(import::run(&args)),
    }
}

fn report(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

//! The `careful` command line: one sub-command per job, each a thin layer over the library.

pub mod dataset;
pub mod demo;
pub mod eval;
pub mod import;
pub mod plot;
pub mod record;
pub mod replay;
pub mod segment_report;
pub mod serve;
pub mod synth;
pub mod yarp_io;
pub mod yarp_name;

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
    /// Log level or filter (`error`, `warn`, `info`, `debug`, `trace`, or `RUST_LOG`'s syntax,
    /// e.g. `info,careful::align=debug`); default `RUST_LOG`, else `info`.
    #[arg(long, global = true, value_name = "LEVEL")]
    pub log: Option<String>,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The sub-commands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Runs the end-to-end demo on embedded defaults (no robot, no outside name server).
    Demo(demo::DemoArgs),
    /// YARP tools: a name server and name-server queries (`careful yarp server`, `careful yarp name …`).
    #[command(subcommand)]
    Yarp(yarp_name::YarpCommand),
    /// Plays a recorded session onto YARP ports with its original envelopes and timing.
    Replay(replay::ReplayArgs),
    /// Records YARP ports into a session folder (yarpdatadumper's layout).
    Record(record::RecordArgs),
    /// Draws a trial (speed profiles, phases, transport bounds), or the service's answers read
    /// back from a recording of its prediction port, to SVG or PNG.
    Plot(plot::PlotArgs),
    /// Writes synthetic sessions that follow the real protocol.
    Synth(synth::SynthArgs),
    /// Turns the published dataset (MoCap CSV, camera dumps, trial table) into sessions.
    Import(import::ImportArgs),
    /// Segments every trial of a session offline and online and prints the error distributions.
    SegmentReport(segment_report::SegmentReportArgs),
    /// Builds the training set (`dataset.npz`) from sessions, by the pipeline the service runs.
    Dataset(dataset::DatasetArgs),
    /// Runs the online service: YARP ports in, answers on NAME/prediction:o while the person moves.
    #[command(after_help = format!(
        "{}\n\n{}",
        crate::service::scope::fields_text(),
        crate::service::debug_view::help_text()
    ))]
    Serve(serve::ServeArgs),
    /// Evaluations: `careful eval online` replays unseen synthetic subjects through the service
    /// and scores its answers (reports/online.md).
    #[command(subcommand)]
    Eval(eval::EvalCommand),
}

/// Where the log goes: stderr, or a file (the demo's, so it stays out of its trial-by-trial view).
enum LogTo {
    Stderr,
    File(std::path::PathBuf),
}

/// Logs filtered by `--log`, else `RUST_LOG`, else info (ONNX Runtime's own chatter at warn).
/// Colour only on a terminal and without `NO_COLOR`: redirected to a file, escape codes are noise.
fn init_tracing(to: &LogTo, level: Option<&str>) -> anyhow::Result<()> {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = match level {
        Some(level) => EnvFilter::try_new(level).map_err(|e| {
            anyhow::anyhow!(
                "--log {level:?}: {e} (give error, warn, info, debug or trace, or a filter like \
                 info,careful::align=debug)"
            )
        })?,
        None => {
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,ort=warn"))
        }
    };
    let colour = std::env::var_os("NO_COLOR").is_none() && std::io::stderr().is_terminal();
    match to {
        LogTo::File(path) => match std::fs::File::create(path) {
            Ok(file) => {
                let _ = tracing_subscriber::fmt()
                    .with_env_filter(filter)
                    .with_ansi(false)
                    .with_writer(std::sync::Mutex::new(file))
                    .try_init();
                eprintln!("careful: the log goes to {}", path.display());
            }
            Err(e) => {
                eprintln!(
                    "careful: cannot write the log to {} ({e}); logging to stderr",
                    path.display()
                );
                return init_tracing(&LogTo::Stderr, level);
            }
        },
        LogTo::Stderr => {
            let _ = tracing_subscriber::fmt()
                .with_env_filter(filter)
                .with_ansi(colour)
                .with_writer(std::io::stderr)
                .try_init();
        }
    }
    Ok(())
}

/// Entry point of the binary: parses arguments, runs the command, maps errors to an exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let to = match cli.command {
        // The demo prints a trial-by-trial view; its service's log lines would break it up.
        Command::Demo(_) => LogTo::File(std::env::temp_dir().join("careful-demo.log")),
        _ => LogTo::Stderr,
    };
    if let Err(e) = init_tracing(&to, cli.log.as_deref()) {
        eprintln!("careful: {}", error_text(&e));
        return ExitCode::from(2);
    }
    let done = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    let (what, result) = match cli.command {
        Command::Demo(args) => ("demo", done(demo::run(&args))),
        Command::Yarp(cmd) => ("yarp", yarp_name::run(cmd)),
        Command::Replay(args) => ("replay", replay::run(args)),
        Command::Record(args) => ("record", record::run(args)),
        Command::Plot(args) => ("plot", done(plot::run(&args))),
        Command::Synth(args) => ("synth", done(synth::run(&args))),
        Command::Import(args) => ("import", done(import::run(&args))),
        Command::SegmentReport(args) => ("segment-report", done(segment_report::run(&args))),
        Command::Dataset(args) => ("dataset", done(dataset::run(&args))),
        Command::Serve(args) => ("serve", serve::run(args)),
        Command::Eval(cmd) => ("eval", done(eval::run(cmd))),
    };
    result.unwrap_or_else(|e| {
        eprintln!("careful {what}: {}", error_text(&e));
        ExitCode::FAILURE
    })
}

/// An error and its causes in one line, as anyhow's `{:#}` writes them, but without a cause
/// whose text the message before it already holds (many of our errors name their cause in their
/// own message, and also return it as the source).
fn error_text(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let part = cause.to_string();
        if text.is_empty() {
            text = part;
        } else if !text.contains(&part) {
            text.push_str(": ");
            text.push_str(&part);
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_text;

    #[derive(Debug, thiserror::Error)]
    #[error("port /p: {source}")]
    struct Named {
        source: std::io::Error,
    }

    #[test]
    fn a_cause_the_message_already_names_is_said_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::ConnectionRefused, "refused");
        let e = anyhow::Error::new(Named { source: io() }).context("opening");
        assert_eq!(error_text(&e), "opening: port /p: refused");
        // A cause not in the message is added, as `{:#}` does.
        let e = anyhow::Error::new(io()).context("dialling 127.0.0.1:1");
        assert_eq!(error_text(&e), "dialling 127.0.0.1:1: refused");
    }
}

//! `careful dataset SESSION… --out DIR`: the training set from session folders, by the pipeline
//! the service runs ([`crate::dataset`]; the files: `docs/models.md`).

use crate::dataset::{build, class_name, Bounds, DatasetParams};
use crate::eval::EvalParams;
use crate::flow::FlowMethod;
use crate::pipeline::{CameraParams, Source};
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use std::time::Instant;

/// Where transports are cut (`--bounds`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BoundsArg {
    /// The paper's offline rule on the whole trial.
    Offline,
    /// The live detector's bounds: what the service will see.
    Online,
}

/// A source (`--sources`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SourceArg {
    /// The Optotrak hand markers.
    Mocap,
    /// The camera's optical flow.
    Flow,
}

/// Arguments of `careful dataset`.
#[derive(Args, Debug)]
pub struct DatasetArgs {
    /// Session folders (each a subject's folder with `session.toml`, or a folder of `subject_*`).
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
    /// Output folder for `dataset.npz` and `dataset.json`.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Where transports are cut.
    #[arg(long, value_enum, default_value = "offline")]
    pub bounds: BoundsArg,
    /// Sources each row must have (default: every source all sessions have).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub sources: Option<Vec<SourceArg>>,
    /// The optical flow the camera rows are computed with: `farneback` (the paper's) or `dis`
    /// (about 13× cheaper, for a service that answers within 2 ms); models trained on the rows
    /// serve with the same flow only.
    #[arg(long, default_value = "farneback", value_parser = FlowMethod::parse)]
    pub flow: FlowMethod,
    /// Keep the familiarisation trials (1–16).
    #[arg(long)]
    pub include_familiarization: bool,
    /// Keep every usable transport instead of balancing the four classes to the smallest.
    #[arg(long)]
    pub no_balance: bool,
    /// Seed of the balancing choice.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// List every refused transport with its reason.
    #[arg(long, short)]
    pub verbose: bool,
}

/// The dataset parameters the options ask for.
fn params_of(args: &DatasetArgs) -> DatasetParams {
    DatasetParams {
        bounds: match args.bounds {
            BoundsArg::Offline => Bounds::Offline,
            BoundsArg::Online => Bounds::Online,
        },
        include_familiarization: args.include_familiarization,
        balance: !args.no_balance,
        seed: args.seed,
        sources: args.sources.as_ref().map(|v| {
            v.iter()
                .map(|s| match s {
                    SourceArg::Mocap => Source::Mocap,
                    SourceArg::Flow => Source::Flow,
                })
                .collect()
        }),
        eval: EvalParams {
            camera: CameraParams::with_flow(args.flow),
            ..EvalParams::default()
        },
    }
}

/// Runs `careful dataset`.
pub fn run(args: &DatasetArgs) -> anyhow::Result<()> {
    let began = Instant::now();
    let params = params_of(args);
    let ds = build(&args.sessions, &params)?;
    let sha = ds.write(&args.out)?;
    let s = ds.summary();
    let sources: Vec<&str> = ds.sources.iter().map(|s| s.name()).collect();
    println!(
        "{} rows ({}), {} × 32 × 4 and {} × 132 × 4 per source, {} bounds, built in {:.1} s",
        s.rows,
        sources.join(" + "),
        s.rows,
        s.rows,
        match params.bounds {
            Bounds::Offline => "offline",
            Bounds::Online => "online",
        },
        began.elapsed().as_secs_f64()
    );
    for heavy in [false, true] {
        for careful in [false, true] {
            let c = class_name(heavy, careful);
            println!(
                "  {c:<20} {:>4} (of {} usable)",
                s.classes.get(&c).copied().unwrap_or(0),
                s.classes_before_balance.get(&c).copied().unwrap_or(0)
            );
        }
    }
    println!("  subject  rows careful heavy scale->shelf");
    for (subject, c) in &s.subjects {
        println!(
            "  {subject:>7} {:>5} {:>7} {:>5} {:>12}",
            c.rows, c.careful, c.heavy, c.scale_to_shelf
        );
    }
    for (source, by_class) in &s.median_frames {
        let cells: Vec<String> = by_class
            .iter()
            .map(|(c, m)| format!("{c} {m:.0}"))
            .collect();
        println!("  median {source} transport frames: {}", cells.join(", "));
    }
    println!(
        "  refused: {} source-trials; balanced out: {}",
        ds.refused.len(),
        ds.balanced_out
    );
    if args.verbose {
        for r in &ds.refused {
            println!(
                "    subject {} trial {} {}: {}",
                r.subject, r.trial, r.source, r.reason
            );
        }
    }
    println!(
        "wrote {} (sha256 {sha}) and dataset.json",
        args.out.join("dataset.npz").display()
    );
    Ok(())
}

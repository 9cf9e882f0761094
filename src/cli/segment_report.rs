//! `careful segment-report <session dir> [--json]`: segments every trial of a session offline
//! and online (MoCap, and flow when there is a camera) and prints the distributions of online vs
//! offline bound error, offline vs truth and announcement delay, plus the trials left out and
//! why ([`crate::segment::evaluate`]).

use crate::segment::evaluate::{evaluate_session, EvalParams, SourceSummary, Stats};
use clap::Args;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `careful segment-report`.
#[derive(Args, Debug)]
pub struct SegmentReportArgs {
    /// A session folder (with `session.toml`) or a folder of `subject_*` session folders.
    pub session: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `careful segment-report`.
pub fn run(args: &SegmentReportArgs) -> anyhow::Result<()> {
    let began = Instant::now();
    let eval = evaluate_session(&args.session, &EvalParams::default())?;
    let wall = began.elapsed().as_secs_f64();
    if args.json {
        let v = serde_json::json!({
            "session": args.session.display().to_string(),
            "trials": eval.trials.len(),
            "mocap": eval.mocap,
            "flow": eval.flow,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{}: {} trials, evaluated in {wall:.1} s",
        args.session.display(),
        eval.trials.len()
    );
    print!("{}", table(&eval.mocap));
    if let Some(flow) = &eval.flow {
        print!("{}", table(flow));
    }
    Ok(())
}

/// The table of one source, milliseconds.
pub fn table(s: &SourceSummary) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "\n{}: {} trials, {} segmented offline, {} refused, {} online misses",
        s.source,
        s.trials,
        s.segmented,
        s.refused.len(),
        s.online_missed.len()
    );
    let _ = writeln!(
        out,
        "  {:<34} {:>5} {:>9} {:>9} {:>9}",
        "ms", "n", "median", "p90", "max"
    );
    let rows: [(&str, &Stats); 9] = [
        ("online start error |on-off|", &s.online_start_error),
        ("online re-dated start error", &s.online_redated_start_error),
        ("online end error |on-off|", &s.online_end_error),
        ("start announced after offline", &s.start_delay),
        ("end announced after offline", &s.end_delay),
        (
            "offline start vs truth |off-true|",
            &s.offline_start_vs_truth,
        ),
        ("offline end vs truth |off-true|", &s.offline_end_vs_truth),
        ("offline start bias (off-true)", &s.offline_start_bias),
        ("offline end bias (off-true)", &s.offline_end_bias),
    ];
    for (name, st) in rows {
        let ms = |x: f64| {
            if x.is_nan() {
                "-".to_string()
            } else {
                format!("{:.1}", 1000.0 * x)
            }
        };
        let _ = writeln!(
            out,
            "  {:<34} {:>5} {:>9} {:>9} {:>9}",
            name,
            st.n,
            ms(st.median),
            ms(st.p90),
            ms(st.max)
        );
    }
    for (what, list) in [("refused", &s.refused), ("online missed", &s.online_missed)] {
        for e in list {
            let _ = writeln!(
                out,
                "  {what}: subject {} trial {}: {}",
                e.subject, e.trial, e.reason
            );
        }
    }
    out
}

//! `careful plot`: draws recordings. `careful plot trial <file.csv> --out trial.svg` draws one
//! trial as the paper's Fig. 3 (format of the CSV in [`crate::plot`]);
//! `careful plot trial --session DIR --trial N [--subject K] --out x.svg` draws a trial of a
//! session folder (MoCap, and flow when it has a camera; [`crate::segment::evaluate::trial_series`]).

use crate::plot::{read_trial_csv, TrialPlot, TrialSeries};
use crate::segment::evaluate::{trial_series, EvalParams};
use crate::segment::OfflineParams;
use anyhow::Context as _;
use clap::{Args, Subcommand};
use std::path::PathBuf;

/// Arguments of `careful plot`.
#[derive(Args, Debug)]
pub struct PlotArgs {
    /// What to draw.
    #[command(subcommand)]
    pub what: PlotWhat,
}

/// The things `careful plot` draws.
#[derive(Subcommand, Debug)]
pub enum PlotWhat {
    /// One trial: MoCap and flow speed, phases shaded, transport bounds marked.
    Trial(TrialArgs),
}

/// Arguments of `careful plot trial`.
#[derive(Args, Debug)]
pub struct TrialArgs {
    /// CSV with header `t,mocap_speed,flow_speed` (seconds; empty cell = no sample).
    #[arg(required_unless_present = "session", conflicts_with = "session")]
    pub input: Option<PathBuf>,
    /// A session folder (or a folder of `subject_*` sessions) to take the trial from.
    #[arg(long, requires = "trial")]
    pub session: Option<PathBuf>,
    /// Trial number in the session.
    #[arg(long, requires = "session")]
    pub trial: Option<u32>,
    /// Subject number, when the session folder holds several.
    #[arg(long, requires = "session")]
    pub subject: Option<u32>,
    /// Output file, `.svg` or `.png`.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Title (default: the input file name).
    #[arg(long)]
    pub title: Option<String>,
}

/// Runs `careful plot`.
pub fn run(args: &PlotArgs) -> anyhow::Result<()> {
    match &args.what {
        PlotWhat::Trial(a) => {
            let (trial, title) = load_trial(a)?;
            let title = a.title.clone().unwrap_or(title);
            let plot = TrialPlot::new(&title, &trial, &OfflineParams::default());
            plot.save(&a.out)?;
            for (source, s) in [("mocap", &plot.mocap), ("flow", &plot.flow)] {
                match s.as_ref().map(|s| &s.segmentation) {
                    Some(Ok(seg)) => println!(
                        "{source}: transport {:.3} .. {:.3} s",
                        seg.transport.start, seg.transport.end
                    ),
                    Some(Err(why)) => println!("{source}: not segmented: {why}"),
                    None => {}
                }
            }
            println!("wrote {}", a.out.display());
            Ok(())
        }
    }
}

/// The trial's speeds and a default title, from the CSV or the session.
fn load_trial(a: &TrialArgs) -> anyhow::Result<(TrialSeries, String)> {
    if let (Some(dir), Some(n)) = (&a.session, a.trial) {
        let (series, info) = trial_series(dir, a.subject, n, &EvalParams::default())?;
        let who = info
            .subject
            .map_or(String::new(), |s| format!("subject {s} "));
        return Ok((series, format!("{who}trial {n} (marker {})", info.marker)));
    }
    let input = a
        .input
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("give a CSV file or --session and --trial"))?;
    let name = input.display().to_string();
    let text = std::fs::read_to_string(input).with_context(|| format!("reading {name}"))?;
    let trial = read_trial_csv(&text, &name)?;
    let title = input
        .file_name()
        .map_or(name.clone(), |f| f.to_string_lossy().into_owned());
    Ok((trial, title))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(input: PathBuf, out: PathBuf) -> PlotArgs {
        PlotArgs {
            what: PlotWhat::Trial(TrialArgs {
                input: Some(input),
                session: None,
                trial: None,
                subject: None,
                out,
                title: None,
            }),
        }
    }

    #[test]
    fn trial_csv_to_svg_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("trial.csv");
        let mut text = String::from("t,mocap_speed,flow_speed\n");
        for k in 0..300 {
            let t = k as f64 / 100.0;
            let bump = |t0: f64| {
                let tau: f64 = ((t - t0) / 0.6).clamp(0.0, 1.0);
                16.0 * tau * tau * (1.0 - tau) * (1.0 - tau)
            };
            text.push_str(&format!("{t},{},\n", bump(0.3) + bump(1.1) + bump(1.9)));
        }
        std::fs::write(&csv, text).unwrap();
        let out = dir.path().join("trial.svg");
        run(&args(csv.clone(), out.clone())).unwrap();
        assert!(std::fs::read_to_string(&out)
            .unwrap()
            .contains(">trial.csv</text>"));

        let missing = dir.path().join("nope.csv");
        let e = run(&args(missing, out.clone())).unwrap_err();
        assert!(format!("{e:#}").contains("nope.csv"), "{e:#}");
        std::fs::write(&csv, "t,mocap_speed,flow_speed\n0,x,\n").unwrap();
        let e = run(&args(csv, out)).unwrap_err();
        assert!(
            format!("{e:#}").contains("trial.csv:2: field mocap_speed"),
            "{e:#}"
        );
    }
}

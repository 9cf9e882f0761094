//! `careful plot`: draws recordings, with `plotters`, to SVG or PNG by the output's extension.
//!
//! - `careful plot trial <file.csv> --out trial.svg` draws one trial as the paper's Fig. 3
//!   (format of the CSV in [`crate::plot::trial`]); `careful plot trial --session DIR --trial N
//!   [--subject K] --out x.svg` draws a trial of a session folder, run through the pipeline
//!   (MoCap, and flow when it has a camera; [`crate::eval::trial_series`]).
//! - `careful plot answers RECORDING [--session DIR] [--trial N | --trials SEL] --out x.svg`
//!   draws what the service answered ([`crate::plot::answers`]): P(careful) and P(heavy) over
//!   time per source from a recording of `/careful/prediction:o`, with the session's true
//!   transport beside the online one.
//!
//! What is printed and what is drawn come from the same plot.

use crate::eval::{subject_folders, trial_series, EvalParams};
use crate::experiment::parse_selection;
use crate::pipeline::offline::OfflineSegmentation;
use crate::plot::answers::{self, AnswersPlot};
use crate::plot::{read_trial_csv, SourcePlot, SpeedSeries, TrialPlot};
use crate::segment::offline::{filter_and_segment, OfflineParams};
use crate::session::format::SessionFile;
use anyhow::{bail, Context as _};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};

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
    /// The service's answers during one trial or several (a grid, one row a trial), from a
    /// recording of its prediction port: P(careful) and P(heavy) over time per source (MoCap,
    /// flow, fused), partials as a line, early (triangle) and final (circle) answers, the true
    /// transport (from --session) shaded between solid lines, the online one dashed.
    Answers(AnswersArgs),
}

/// Arguments of `careful plot answers`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example, with the service running and a session replayed into it:\n  \
    careful record --ports /careful/prediction:o --out rec --duration 60 &\n  \
    careful replay subject_01\n  \
    careful plot answers rec --session subject_01 --trial 17 --out t17.svg\n\n\
    The font of the text is DejaVu Sans (Debian's fonts-dejavu-core, which scripts/setup.sh \
    installs) or the .ttf file CAREFUL_PLOT_FONT names."
)]
pub struct AnswersArgs {
    /// The recording: a session folder made by `careful record` (or yarpdatadumper) holding the
    /// prediction port's stream, or that stream's dumper folder itself.
    pub recording: PathBuf,
    /// The session replayed into the service (a `session.toml` folder, or a folder of
    /// `subject_*` ones with --subject): trial numbers, labels and the true transport bounds.
    #[arg(long)]
    pub session: Option<PathBuf>,
    /// Subject number, when the session folder holds several.
    #[arg(long, requires = "session")]
    pub subject: Option<u32>,
    /// One trial, by its protocol number (the session's, or the service's `protocol_trial`);
    /// with neither, by the service's 0-based count of key presses.
    #[arg(long, conflicts_with = "trials")]
    pub trial: Option<u32>,
    /// Several trials as a grid, e.g. `17-20,25` (default: every trial of the recording).
    #[arg(long)]
    pub trials: Option<String>,
    /// The port whose stream to draw, when the recording holds several.
    #[arg(long, default_value = "/careful/prediction:o")]
    pub port: String,
    /// Output file, `.svg` or `.png`.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Size in pixels, WIDTHxHEIGHT (default: 1000 wide, 300 high per trial plus 84).
    #[arg(long, value_parser = parse_size, value_name = "WxH")]
    pub size: Option<(u32, u32)>,
    /// Title (default: names the recording).
    #[arg(long)]
    pub title: Option<String>,
}

/// `WIDTHxHEIGHT` in pixels.
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("{s:?}: expected WIDTHxHEIGHT, e.g. 1000x400"))?;
    let px = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|_| format!("{s:?}: {v:?} is not a number of pixels"))
    };
    Ok((px(w)?, px(h)?))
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
            let plot = load_trial(a)?;
            plot.save(&a.out)?;
            for (source, line) in plot.transport_lines() {
                println!("{source}: {line}");
            }
            println!("wrote {}", a.out.display());
            Ok(())
        }
        PlotWhat::Answers(a) => {
            let plot = load_answers(a)?;
            plot.save(&a.out)?;
            for line in plot.summary() {
                println!("{line}");
            }
            println!("wrote {}", a.out.display());
            Ok(())
        }
    }
}

/// The session folder for the truth: `dir` itself, or its subject `subject`.
fn session_file(dir: &Path, subject: Option<u32>) -> anyhow::Result<SessionFile> {
    let folders = subject_folders(dir)?;
    let pick = match (subject, folders.as_slice()) {
        (None, [one]) => one.clone(),
        (None, many) => bail!(
            "{}: {} subject folders: choose one with --subject",
            dir.display(),
            many.len()
        ),
        (Some(s), _) => {
            let mut found = None;
            for f in &folders {
                if SessionFile::read(f)?.subject == Some(s) {
                    found = Some(f.clone());
                    break;
                }
            }
            found.ok_or_else(|| anyhow::anyhow!("{}: no subject {s}", dir.display()))?
        }
    };
    Ok(SessionFile::read(&pick)?)
}

/// The answers to draw: the recording read, grouped by trial, matched to the session, selected.
fn load_answers(a: &AnswersArgs) -> anyhow::Result<AnswersPlot> {
    let folder = answers::prediction_folder(&a.recording, &a.port)?;
    let predictions = answers::read_predictions(&folder)?;
    if predictions.is_empty() {
        bail!(
            "{}: no Prediction recorded",
            folder.join("data.log").display()
        );
    }
    let session = match &a.session {
        Some(dir) => Some(session_file(dir, a.subject)?),
        None => None,
    };
    let all = answers::trials(predictions, session.as_ref());
    let wanted: Option<Vec<u32>> = match (&a.trial, &a.trials) {
        (Some(n), _) => Some(vec![*n]),
        (None, Some(sel)) => {
            Some(parse_selection(sel).map_err(|e| anyhow::anyhow!("--trials {sel:?}: {e}"))?)
        }
        (None, None) => None,
    };
    let number = |t: &answers::TrialAnswers| t.number.or(u32::try_from(t.press).ok());
    let chosen: Vec<answers::TrialAnswers> = match &wanted {
        None => all.clone(),
        Some(w) => all
            .iter()
            .filter(|t| number(t).is_some_and(|n| w.contains(&n)))
            .cloned()
            .collect(),
    };
    if chosen.is_empty() {
        let have: Vec<String> = all.iter().map(|t| t.name()).collect();
        let asked = a.trial.map(|n| n.to_string()).or(a.trials.clone());
        bail!(
            "{}: no trial {} in the recording (it has {})",
            a.recording.display(),
            asked.unwrap_or_default(),
            have.join(", ")
        );
    }
    let title = a.title.clone().unwrap_or_else(|| match chosen.as_slice() {
        [one] => format!(
            "{}: the service's answers ({})",
            one.name(),
            a.recording.display()
        ),
        many => format!(
            "{} trials: the service's answers ({})",
            many.len(),
            a.recording.display()
        ),
    });
    Ok(AnswersPlot::new(&title, chosen, a.size)?)
}

fn from_offline(s: OfflineSegmentation) -> Option<SourcePlot> {
    SourcePlot::new(s.t, s.speed, s.filtered, s.segmentation)
}

fn from_series(s: &SpeedSeries) -> Option<SourcePlot> {
    let (filtered, seg) = filter_and_segment(&s.t, &s.speed, &OfflineParams::default());
    SourcePlot::new(s.t.clone(), s.speed.clone(), filtered, seg)
}

/// The trial to draw, from the session (through the pipeline) or the CSV (segmented here).
fn load_trial(a: &TrialArgs) -> anyhow::Result<TrialPlot> {
    if let (Some(dir), Some(n)) = (&a.session, a.trial) {
        let view = trial_series(dir, a.subject, n, &EvalParams::default())?;
        let who = view
            .subject
            .map_or(String::new(), |s| format!("subject {s} "));
        let marker = view.marker.map_or("-".to_string(), |m| m.to_string());
        let title = a
            .title
            .clone()
            .unwrap_or(format!("{who}trial {n} (marker {marker})"));
        if let Some(Err(why)) = &view.flow {
            println!("flow: not drawn: {why}");
        }
        let flow = view.flow.and_then(|f| f.ok()).and_then(from_offline);
        return Ok(TrialPlot::new(
            &title,
            view.key_press,
            from_offline(view.mocap),
            flow,
        ));
    }
    let input = a
        .input
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("give a CSV file or --session and --trial"))?;
    let name = input.display().to_string();
    let text = std::fs::read_to_string(input).with_context(|| format!("reading {name}"))?;
    let trial = read_trial_csv(&text, &name)?;
    let title = a.title.clone().unwrap_or_else(|| {
        input
            .file_name()
            .map_or(name.clone(), |f| f.to_string_lossy().into_owned())
    });
    let origin = trial
        .mocap
        .t
        .iter()
        .chain(&trial.flow.t)
        .copied()
        .fold(f64::INFINITY, f64::min);
    let origin = if origin.is_finite() { origin } else { 0.0 };
    Ok(TrialPlot::new(
        &title,
        origin,
        from_series(&trial.mocap),
        from_series(&trial.flow),
    ))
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
        let svg = std::fs::read_to_string(&out).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        assert!(
            doc.descendants()
                .any(|n| n.has_tag_name("text") && n.text().map(str::trim) == Some("trial.csv")),
            "the title names the file"
        );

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

//! What the service answered during a trial, drawn from a recording of `/careful/prediction:o`
//! (`careful record --ports /careful/prediction:o`, or `yarpdatadumper`: a folder in the dumper
//! layout whose Bottles are `Prediction`s of `proto/careful.thrift`, decoded by
//! [`crate::service::wire`]) and, for the truth, the session that was replayed into the service.
//!
//! Per trial, two panels side by side in the style of the training report's early-answer plots
//! (`reports/early-*.png`): P(careful) and P(heavy) over time from the trial's key press (s),
//! with, per source (MoCap blue, flow orange, fused green):
//!
//! - the partial answers as a line (each at the time of the newest feature frame it used,
//!   `last_sample`);
//! - the early answer as a triangle and the final as a circle, in the source's colour;
//! - the online transport bounds (the final's `transport_start` and `transport_end`, or the
//!   start alone while no final came) as dashed vertical lines in the source's colour;
//! - a skipped source as a line of text with its reason.
//!
//! The true transport (the session's `trials.truth`, 5 % of the transport's peak speed on both
//! sides: what the online detector estimates) is shaded, between solid dark grey lines. Several
//! trials make a grid, one row per trial. What [`AnswersPlot::summary`] prints and what is
//! drawn come from the same [`TrialAnswers`].
//!
//! A trial of the recording is the service's `trial` (its count of key presses). Its protocol
//! number is the Prediction's `protocol_trial` when the service was told the first one, else
//! that of the session's trial whose true key press is the answers' (`key_press`, within
//! 50 ms: a replay keeps the original stamps), else, for a session without truth, the
//! session's row of that count.

use super::figure::{
    self, colour, font, Drawn, Figure, Rgb, BLACK, FLOW, FUSED, GREY, GRID, MOCAP,
};
use super::PlotError;
use crate::experiment::protocol::TrialTruth;
use crate::service::answers::{AnswerSource, Stage};
use crate::service::wire::Prediction;
use crate::session::dumper::{DumpFolder, Payload};
use crate::session::format::SessionFile;
use crate::session::replay::StreamSource;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::{DashedPathElement, Drawable, PointCollection};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The dumper folder of the predictions in `dir`: `dir` itself when it is one, else the stream
/// of the session folder `dir` whose sender was `port` (or its only stream).
pub fn prediction_folder(dir: &Path, port: &str) -> Result<PathBuf, PlotError> {
    let streams = StreamSource::discover(dir)
        .map_err(|e| PlotError::Recording(format!("recording {}: {e}", dir.display())))?;
    if let [one] = streams.as_slice() {
        return Ok(one.dir.clone());
    }
    if let Some(s) = streams.iter().find(|s| s.port == port) {
        return Ok(s.dir.clone());
    }
    let ports: Vec<&str> = streams.iter().map(|s| s.port.as_str()).collect();
    Err(PlotError::Recording(format!(
        "recording {}: no stream of {port} (it has {}); name the folder of the predictions \
         or its port with --port",
        dir.display(),
        ports.join(", ")
    )))
}

/// Every Prediction of a dumper folder, in file order. A line that is not a Prediction is an
/// error naming the file, the line and the field.
pub fn read_predictions(folder: &Path) -> Result<Vec<Prediction>, PlotError> {
    let dump = DumpFolder::read(folder).map_err(|e| PlotError::Recording(e.to_string()))?;
    let data = folder.join("data.log");
    let mut out = Vec::with_capacity(dump.entries.len());
    for e in &dump.entries {
        let Payload::Bottle(b) = &e.payload else {
            return Err(PlotError::Recording(format!(
                "{} line {}: an image, not a Prediction (record /careful/prediction:o)",
                data.display(),
                e.line
            )));
        };
        let p = Prediction::from_bottle(b).map_err(|err| {
            PlotError::Recording(format!("{} line {}: {err}", data.display(), e.line))
        })?;
        out.push(p);
    }
    Ok(out)
}

/// One trial's answers with what the session says about it.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialAnswers {
    /// The service's trial: its 0-based count of key presses.
    pub press: i32,
    /// The protocol's trial number, when known.
    pub number: Option<u32>,
    /// The trial's key press, s (envelope clock); the origin of every time shown.
    pub origin: f64,
    /// The answers, in the order they were recorded.
    pub answers: Vec<Prediction>,
    /// The session's truth for the trial (synthetic sessions).
    pub truth: Option<TrialTruth>,
    /// The true labels (careful, heavy), when the session knows them.
    pub labels: Option<(bool, bool)>,
}

/// The answers' sources in drawing order.
pub const SOURCES: [AnswerSource; 3] =
    [AnswerSource::Mocap, AnswerSource::Flow, AnswerSource::Fused];

/// A source's name as the wire and the service's status print it.
pub fn source_name(s: AnswerSource) -> &'static str {
    match s {
        AnswerSource::Mocap => "mocap",
        AnswerSource::Flow => "flow",
        AnswerSource::Fused => "fused",
    }
}

fn source_colour(s: AnswerSource) -> Rgb {
    match s {
        AnswerSource::Mocap => MOCAP,
        AnswerSource::Flow => FLOW,
        AnswerSource::Fused => FUSED,
    }
}

/// The two tasks, each a panel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Task {
    /// P(careful).
    Careful,
    /// P(heavy).
    Heavy,
}

impl Task {
    /// The probability of this task in an answer, `None` when the answer has none (-1).
    pub fn p(self, a: &Prediction) -> Option<f64> {
        let p = match self {
            Task::Careful => a.p_careful,
            Task::Heavy => a.p_heavy,
        };
        (0.0..=1.0).contains(&p).then_some(p)
    }

    fn label(self) -> &'static str {
        match self {
            Task::Careful => "P(careful)",
            Task::Heavy => "P(heavy)",
        }
    }
}

/// Groups the answers by trial (in press order) and finds each trial in the session.
pub fn trials(answers: Vec<Prediction>, session: Option<&SessionFile>) -> Vec<TrialAnswers> {
    let mut by_press: BTreeMap<i32, Vec<Prediction>> = BTreeMap::new();
    for a in answers {
        by_press.entry(a.trial).or_default().push(a);
    }
    by_press
        .into_iter()
        .map(|(press, answers)| {
            let key_press = answers.iter().map(|a| a.key_press).find(|&t| t >= 0.0);
            let protocol = answers
                .iter()
                .find_map(|a| u32::try_from(a.protocol_trial).ok());
            let entry = session.and_then(|s| {
                let by_number = protocol.and_then(|n| s.trials.iter().find(|t| t.trial == n));
                let by_time = || {
                    let k = key_press?;
                    s.trials
                        .iter()
                        .filter_map(|t| Some((t, (t.truth?.key_press - k).abs())))
                        .filter(|(_, d)| *d < 0.05)
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .map(|(t, _)| t)
                };
                let by_order = || {
                    let no_truth = s.trials.iter().all(|t| t.truth.is_none());
                    let k = usize::try_from(press).ok()?;
                    no_truth.then(|| s.trials.get(k)).flatten()
                };
                by_number.or_else(by_time).or_else(by_order)
            });
            let truth = entry.and_then(|e| e.truth);
            let first_sample = answers
                .iter()
                .map(|a| a.last_sample)
                .filter(|&t| t >= 0.0)
                .fold(f64::INFINITY, f64::min);
            let origin =
                key_press
                    .or(truth.map(|t| t.key_press))
                    .unwrap_or(if first_sample.is_finite() {
                        first_sample
                    } else {
                        0.0
                    });
            TrialAnswers {
                press,
                number: protocol.or(entry.map(|e| e.trial)),
                origin,
                answers,
                truth,
                labels: entry
                    .filter(|_| session.is_some_and(|s| s.labels_known))
                    .map(|e| (e.careful(), e.heavy())),
            }
        })
        .collect()
}

impl TrialAnswers {
    /// "trial 17", or "press 3" when the protocol number is not known.
    pub fn name(&self) -> String {
        match self.number {
            Some(n) => format!("trial {n}"),
            None => format!("press {}", self.press),
        }
    }

    /// The answers of one source and stage.
    fn of(&self, s: AnswerSource, stage: Stage) -> impl Iterator<Item = &Prediction> {
        self.answers
            .iter()
            .filter(move |a| a.source == s && a.stage == stage)
    }

    /// (time from the origin, p) of a source's answers of one stage that have a P for `task`.
    pub fn points(&self, s: AnswerSource, stage: Stage, task: Task) -> Vec<(f64, f64)> {
        self.of(s, stage)
            .filter(|a| a.last_sample >= 0.0)
            .filter_map(|a| Some((a.last_sample - self.origin, task.p(a)?)))
            .collect()
    }

    /// The true transport bounds from the origin (5 % of peak speed), when the session has them.
    pub fn true_transport(&self) -> Option<(f64, f64)> {
        self.truth.map(|t| {
            (
                t.transport_start_5pc - self.origin,
                t.transport_end_5pc - self.origin,
            )
        })
    }

    /// A source's online transport bounds from the origin: the final's, or the newest known
    /// start (end `None`) when there is no final.
    pub fn online_transport(&self, s: AnswerSource) -> Option<(f64, Option<f64>)> {
        if s == AnswerSource::Fused {
            return None;
        }
        let known = |t: f64| (t >= 0.0).then_some(t - self.origin);
        if let Some(f) = self.of(s, Stage::Final).last() {
            if let Some(start) = known(f.transport_start) {
                return Some((start, known(f.transport_end)));
            }
        }
        self.answers
            .iter()
            .rev()
            .filter(|a| a.source == s)
            .find_map(|a| known(a.transport_start))
            .map(|start| (start, None))
    }

    /// The sources that answered at all.
    pub fn sources(&self) -> Vec<AnswerSource> {
        SOURCES
            .into_iter()
            .filter(|&s| self.answers.iter().any(|a| a.source == s))
            .collect()
    }

    /// The time span to draw, from the origin: from a little before the first thing known (the
    /// transport's start, true or online, or the first answer) to a little after the last.
    fn span(&self) -> (f64, f64) {
        let mut times: Vec<f64> = self
            .answers
            .iter()
            .filter(|a| a.last_sample >= 0.0)
            .map(|a| a.last_sample - self.origin)
            .collect();
        if let Some((a, b)) = self.true_transport() {
            times.extend([a, b]);
        }
        for s in SOURCES {
            if let Some((a, b)) = self.online_transport(s) {
                times.extend(std::iter::once(a).chain(b));
            }
        }
        let first = times.iter().copied().fold(f64::INFINITY, f64::min);
        let last = times.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !(first.is_finite() && last.is_finite()) {
            return (0.0, 1.0);
        }
        // The reach before the transport is not drawn: nothing is answered then.
        let pad = 0.1 * (last - first).max(0.5);
        ((first - pad).max(0.0).min(last), last + pad)
    }

    /// What `careful plot answers` prints for the trial: a line for the truth, one per source.
    pub fn summary(&self) -> Vec<String> {
        let name = self.name();
        let mut out = Vec::new();
        let labels = self.labels.map(|(c, h)| {
            format!(
                "{}, {}",
                if c { "careful" } else { "not careful" },
                if h { "heavy" } else { "light" }
            )
        });
        match (labels, self.true_transport()) {
            (None, None) => {}
            (l, t) => out.push(format!(
                "{name} truth: {}{}",
                l.unwrap_or_else(|| "labels not known".into()),
                t.map_or(String::new(), |(a, b)| format!(
                    "; transport {a:.3} .. {b:.3} s"
                ))
            )),
        }
        for s in self.sources() {
            out.push(format!(
                "{name} {}: {}",
                source_name(s),
                self.source_summary(s)
            ));
        }
        out
    }

    fn source_summary(&self, s: AnswerSource) -> String {
        if let Some(k) = self.of(s, Stage::Skipped).next() {
            return format!("skipped ({})", k.reason);
        }
        let p = |x: f64| {
            if x >= 0.0 {
                format!("{x:.3}")
            } else {
                "-".into()
            }
        };
        let mut text = format!(
            "{} partial, {} early",
            self.of(s, Stage::Partial).count(),
            self.of(s, Stage::Early).count()
        );
        if let Some(e) = self.of(s, Stage::Early).next() {
            text += &format!(
                " (P(careful) {} at {:.3} s)",
                p(e.p_careful),
                e.last_sample - self.origin
            );
        }
        match self.of(s, Stage::Final).last() {
            Some(f) => {
                text += &format!(
                    ", final P(careful) {} P(heavy) {} at {:.3} s",
                    p(f.p_careful),
                    p(f.p_heavy),
                    f.last_sample - self.origin
                )
            }
            None => text += ", no final",
        }
        if let Some((a, b)) = self.online_transport(s) {
            text += &format!(
                "; online transport {a:.3} .. {} s",
                b.map_or("?".into(), |b| format!("{b:.3}"))
            );
        }
        text
    }
}

/// Answers of one or more trials, ready to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct AnswersPlot {
    /// Title line.
    pub title: String,
    /// The trials, one row each.
    pub trials: Vec<TrialAnswers>,
    /// Width and height, pixels.
    pub size: (u32, u32),
}

/// Height of the title and legend above the panels, pixels.
const HEADER: u32 = 84;
/// Default height of one trial's row, pixels.
const ROW: u32 = 300;
/// Smallest panel that still holds its axes, pixels.
const MIN_PANEL: (u32, u32) = (240, 150);
/// Largest side accepted, pixels (a PNG is drawn in memory: 10000 × 10000 is 300 MB of RGB).
const MAX_SIDE: u32 = 10_000;

/// The true transport's shading and bounds.
pub const TRUTH: Rgb = [64, 64, 64];
const TRUTH_FILL: Rgb = [236, 236, 236];

impl AnswersPlot {
    /// A plot of `trials`, `size` pixels (default: 1000 wide, 300 a trial plus the header).
    pub fn new(
        title: &str,
        trials: Vec<TrialAnswers>,
        size: Option<(u32, u32)>,
    ) -> Result<AnswersPlot, PlotError> {
        if trials.is_empty() {
            return Err(PlotError::NoTrial(format!("{title}: no trial to draw")));
        }
        let rows = u32::try_from(trials.len()).unwrap_or(u32::MAX);
        // By default 300 px a trial, less for a grid that would pass the largest side.
        let row = ROW.min(MAX_SIDE.saturating_sub(HEADER) / rows);
        let size = size.unwrap_or((1000, HEADER + row.max(MIN_PANEL.1) * rows));
        let (w, h) = size;
        let panel_h = h.saturating_sub(HEADER) / rows;
        if w > MAX_SIDE || h > MAX_SIDE || w / 2 < MIN_PANEL.0 || panel_h < MIN_PANEL.1 {
            return Err(PlotError::Size(format!(
                "{w}x{h} for {rows} trial(s): each panel needs at least {}x{} px (the header \
                 takes {HEADER} px of the height) and no side may exceed {MAX_SIDE}: give \
                 another --size, or fewer trials (--trials)",
                MIN_PANEL.0, MIN_PANEL.1
            )));
        }
        Ok(AnswersPlot {
            title: title.to_string(),
            trials,
            size,
        })
    }

    /// The lines `careful plot answers` prints, trial by trial.
    pub fn summary(&self) -> Vec<String> {
        self.trials.iter().flat_map(TrialAnswers::summary).collect()
    }

    /// Draws to `path`, SVG or PNG by its extension.
    pub fn save(&self, path: &Path) -> Result<(), PlotError> {
        figure::save(self, path)
    }

    /// The plot as an SVG document.
    pub fn to_svg(&self) -> Result<String, PlotError> {
        figure::to_svg(self)
    }

    /// The plot as a BGR OpenCV image.
    pub fn to_mat(&self) -> Result<opencv::core::Mat, PlotError> {
        figure::to_mat(self)
    }

    /// The title and the legend: the sources' colours, then what the marks and lines mean.
    fn draw_header<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), PlotError> {
        let (w, _) = self.size;
        root.draw(&Text::new(
            self.title.as_str(),
            (w as i32 / 2, 20),
            font(16.0, BLACK).pos(Pos::new(HPos::Center, VPos::Center)),
        ))
        .drawn()?;
        let mut x = 60;
        for s in SOURCES {
            if !self.trials.iter().any(|t| t.sources().contains(&s)) {
                continue;
            }
            let name = match s {
                AnswerSource::Mocap => "MoCap",
                AnswerSource::Flow => "flow",
                AnswerSource::Fused => "fused (mean of the finals)",
            };
            let style = colour(source_colour(s)).stroke_width(2);
            let sample = PathElement::new([(x, 48), (x + 24, 48)], style);
            x = legend_item(root, sample, (x + 30, 48), name)? + 28;
        }
        let grey = colour(GREY);
        let y = 68;
        let x = legend_text(root, (60, y), "line: partial answers")? + 28;
        let x = legend_item(
            root,
            TriangleMarker::new((x + 6, y), 6, grey.filled()),
            (x + 18, y),
            "early answer",
        )? + 28;
        let x = legend_item(
            root,
            Circle::new((x + 6, y), 5, grey.filled()),
            (x + 18, y),
            "final answer",
        )? + 28;
        let x = legend_item(
            root,
            PathElement::new([(x, y), (x + 16, y)], colour(TRUTH).stroke_width(2)),
            (x + 22, y),
            "true transport (session)",
        )? + 28;
        legend_item(
            root,
            DashedPathElement::new([(x, y), (x + 22, y)], 5, 3, grey.stroke_width(2)),
            (x + 28, y),
            "online transport (the source's final)",
        )?;
        Ok(())
    }
}

/// Draws a legend sample and its text (starting at `at`, centred on its y); returns where the
/// text ends.
fn legend_item<DB: DrawingBackend, E>(
    root: &DrawingArea<DB, Shift>,
    sample: E,
    at: (i32, i32),
    text: &str,
) -> Result<i32, PlotError>
where
    for<'b> &'b E: PointCollection<'b, (i32, i32)>,
    E: Drawable<DB>,
{
    root.draw(&sample).drawn()?;
    legend_text(root, at, text)
}

/// A legend's text at `at` (its left end, centred on its y); returns where it ends.
fn legend_text<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    text: &str,
) -> Result<i32, PlotError> {
    let style = font(12.0, BLACK).pos(Pos::new(HPos::Left, VPos::Center));
    let (width, _) = root.estimate_text_size(text, &style).drawn()?;
    root.draw(&Text::new(text, at, style)).drawn()?;
    Ok(at.0 + width as i32)
}

/// A panel: time from the key press (s) by probability.
type Panel<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The probability axis' top, a little over 1 so that marks at 1 show whole.
const PMAX: f64 = 1.04;

/// Draws one panel: one trial, one task.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    trial: &TrialAnswers,
    task: Task,
) -> Result<(), PlotError> {
    let (x0, x1) = trial.span();
    let truth = match (task, trial.labels) {
        (Task::Careful, Some((c, _))) => {
            format!(" (truth: {})", if c { "careful" } else { "not careful" })
        }
        (Task::Heavy, Some((_, h))) => format!(" (truth: {})", if h { "heavy" } else { "light" }),
        _ => String::new(),
    };
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("{} - {}{truth}", trial.name(), task.label()),
            font(13.0, BLACK),
        )
        .margin(8)
        .margin_right(16)
        .x_label_area_size(40)
        .y_label_area_size(48)
        .build_cartesian_2d(x0..x1, 0.0..PMAX)
        .drawn()?;
    if let Some((a, b)) = trial.true_transport() {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(a, 0.0), (b, PMAX)],
                colour(TRUTH_FILL).filled(),
            )))
            .drawn()?;
    }
    let decimals = figure::tick_decimals(x1 - x0, 8);
    let x_label = |v: &f64| format!("{v:.decimals$}");
    let label = |v: &f64| format!("{v:.1}");
    chart
        .configure_mesh()
        .x_labels(8)
        .y_labels(6)
        .bold_line_style(colour(GRID))
        .light_line_style(TRANSPARENT)
        .axis_style(colour(BLACK))
        .label_style(font(12.0, BLACK))
        .axis_desc_style(font(12.0, BLACK))
        .x_desc("s from the key press")
        .y_desc(task.label())
        .x_label_formatter(&x_label)
        .y_label_formatter(&label)
        .draw()
        .drawn()?;
    chart
        .draw_series(LineSeries::new([(x0, 0.5), (x1, 0.5)], colour(GREY)))
        .drawn()?;
    if let Some((a, b)) = trial.true_transport() {
        for t in [a, b] {
            chart
                .draw_series(LineSeries::new(
                    [(t, 0.0), (t, PMAX)],
                    colour(TRUTH).stroke_width(2),
                ))
                .drawn()?;
        }
    }
    for s in trial.sources() {
        draw_source(&mut chart, trial, s, task)?;
    }
    draw_skips(&mut chart, trial, (x0, x1))
}

/// One source's online bounds, partial line, early and final marks.
fn draw_source<DB: DrawingBackend>(
    chart: &mut Panel<'_, DB>,
    trial: &TrialAnswers,
    s: AnswerSource,
    task: Task,
) -> Result<(), PlotError> {
    let c = colour(source_colour(s));
    if let Some((a, b)) = trial.online_transport(s) {
        for t in std::iter::once(a).chain(b) {
            chart
                .draw_series(DashedLineSeries::new(
                    [(t, 0.0), (t, PMAX)],
                    6,
                    4,
                    c.stroke_width(2),
                ))
                .drawn()?;
        }
    }
    let clamp = |(t, p): (f64, f64)| (t, p.min(PMAX));
    let partial = trial.points(s, Stage::Partial, task);
    if !partial.is_empty() {
        chart
            .draw_series(LineSeries::new(
                partial.into_iter().map(clamp),
                c.stroke_width(2),
            ))
            .drawn()?;
    }
    chart
        .draw_series(
            trial
                .points(s, Stage::Early, task)
                .into_iter()
                .map(|p| TriangleMarker::new(clamp(p), 7, c.filled())),
        )
        .drawn()?;
    chart
        .draw_series(
            trial
                .points(s, Stage::Final, task)
                .into_iter()
                .map(|p| Circle::new(clamp(p), 5, c.filled())),
        )
        .drawn()?;
    Ok(())
}

/// A line of text per skipped source, with its reason, at the panel's top left.
fn draw_skips<DB: DrawingBackend>(
    chart: &mut Panel<'_, DB>,
    trial: &TrialAnswers,
    (x0, _): (f64, f64),
) -> Result<(), PlotError> {
    let mut k = 0;
    for s in trial.sources() {
        let Some(skip) = trial.of(s, Stage::Skipped).next() else {
            continue;
        };
        let text = format!("{} skipped: {}", source_name(s), skip.reason);
        let at = EmptyElement::at((x0, PMAX))
            + Text::new(
                text,
                (6, 6 + 15 * k),
                font(11.0, source_colour(s)).pos(Pos::new(HPos::Left, VPos::Top)),
            );
        chart.draw_series(std::iter::once(at)).drawn()?;
        k += 1;
    }
    Ok(())
}

impl Figure for AnswersPlot {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError> {
        let (_, h) = self.size;
        let rows = self.trials.len();
        let (header, body) = root.split_vertically(HEADER);
        self.draw_header(&header)?;
        // Rows of equal height; a remainder of the height stays blank at the bottom.
        let row_h = (h - HEADER) / rows as u32;
        let body = body.shrink((0, 0), (self.size.0, row_h * rows as u32));
        let panels = body.split_evenly((rows, 2));
        for (k, trial) in self.trials.iter().enumerate() {
            draw_panel(&panels[2 * k], trial, Task::Careful)?;
            draw_panel(&panels[2 * k + 1], trial, Task::Heavy)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::dumper::{DumpOptions, DumpWriter};
    use yarp_proto::bottle::{Bottle, Value};
    use yarp_proto::stamp::Stamp;

    fn answer(trial: i32, source: AnswerSource, stage: Stage, t: f64, p: f64) -> Prediction {
        Prediction {
            trial,
            protocol_trial: -1,
            source,
            stage,
            p_careful: p,
            p_heavy: 1.0 - p,
            careful: p >= 0.5,
            heavy: p < 0.5,
            confidence: p.max(1.0 - p),
            key_press: 100.0 + 10.0 * trial as f64,
            transport_start: 100.0 + 10.0 * trial as f64 + 1.0,
            transport_end: if stage == Stage::Final {
                100.0 + 10.0 * trial as f64 + 2.5
            } else {
                -1.0
            },
            last_sample: 100.0 + 10.0 * trial as f64 + t,
            frames: (t * 22.0) as i32,
            latency_ms: 1.0,
            inference_ms: 0.5,
            reason: String::new(),
            task: None,
        }
    }

    fn recording(dir: &Path, answers: &[Prediction]) {
        let mut w = DumpWriter::create_at(dir, DumpOptions::bottles()).unwrap();
        w.connection(99.0, "/careful/prediction:o", true).unwrap();
        for (k, a) in answers.iter().enumerate() {
            let stamp = Stamp::new(k as i32, a.last_sample.max(0.0));
            w.write_bottle(Some(stamp), a.last_sample + 0.01, &a.to_bottle())
                .unwrap();
        }
        w.finish().unwrap();
    }

    fn one_trial() -> Vec<Prediction> {
        let mut v: Vec<Prediction> = (1..=6)
            .map(|k| {
                answer(
                    0,
                    AnswerSource::Mocap,
                    Stage::Partial,
                    1.0 + 0.25 * k as f64,
                    0.6,
                )
            })
            .collect();
        v.push(answer(0, AnswerSource::Mocap, Stage::Early, 2.0, 0.9));
        v.push(answer(0, AnswerSource::Mocap, Stage::Final, 2.5, 0.8));
        let mut skip = answer(0, AnswerSource::Flow, Stage::Skipped, 0.0, -1.0);
        (skip.p_careful, skip.p_heavy, skip.last_sample) = (-1.0, -1.0, -1.0);
        skip.transport_start = -1.0;
        skip.reason = "no camera images".into();
        v.push(skip);
        v
    }

    #[test]
    fn a_recording_reads_back_and_groups_by_trial() {
        let dir = tempfile::tempdir().unwrap();
        let mut all = one_trial();
        all.push(answer(1, AnswerSource::Mocap, Stage::Final, 2.0, 0.3));
        recording(dir.path(), &all);
        let read = read_predictions(dir.path()).unwrap();
        assert_eq!(read, all);
        assert_eq!(prediction_folder(dir.path(), "/x").unwrap(), dir.path());
        let t = trials(read, None);
        assert_eq!(t.len(), 2);
        assert_eq!((t[0].name(), t[0].origin), ("press 0".to_string(), 100.0));
        assert_eq!(t[0].sources(), [AnswerSource::Mocap, AnswerSource::Flow]);
        assert_eq!(
            t[0].points(AnswerSource::Mocap, Stage::Partial, Task::Careful)
                .len(),
            6
        );
        assert_eq!(
            t[0].online_transport(AnswerSource::Mocap),
            Some((1.0, Some(2.5)))
        );
        assert_eq!(t[0].online_transport(AnswerSource::Flow), None);
        let lines = t[0].summary();
        assert_eq!(
            lines,
            [
                "press 0 mocap: 6 partial, 1 early (P(careful) 0.900 at 2.000 s), final \
                 P(careful) 0.800 P(heavy) 0.200 at 2.500 s; online transport 1.000 .. 2.500 s",
                "press 0 flow: skipped (no camera images)"
            ]
        );
    }

    #[test]
    fn bad_lines_name_the_file_line_and_field() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DumpWriter::create_at(dir.path(), DumpOptions::bottles()).unwrap();
        w.connection(99.0, "/careful/prediction:o", true).unwrap();
        let good = one_trial()[0].to_bottle();
        let mut bad = good.clone();
        bad.0[4] = Value::String("high".into());
        for b in [&good, &good, &bad] {
            w.write_bottle(None, 1.0, b).unwrap();
        }
        w.write_bottle(None, 1.0, &Bottle(vec![Value::Int32(1)]))
            .unwrap();
        w.finish().unwrap();
        let e = read_predictions(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("data.log line 3: Prediction field 4 `p_careful`: expected a float64"),
            "{e}"
        );
        // A line that is not a Bottle at all: the dumper reader names line and field.
        std::fs::write(dir.path().join("data.log"), "1 x 2 3\n").unwrap();
        let e = read_predictions(dir.path()).unwrap_err().to_string();
        assert!(e.contains("data.log line 1: field 2"), "{e}");
        let e = prediction_folder(&dir.path().join("nope"), "/p").unwrap_err();
        assert!(e.to_string().contains("nope"), "{e}");
    }

    #[test]
    fn sizes_too_small_or_too_large_are_refused() {
        let t = trials(one_trial(), None);
        let ok = AnswersPlot::new("x", t.clone(), None).unwrap();
        assert_eq!(ok.size, (1000, HEADER + ROW));
        for size in [(300, 400), (1000, 200), (12_000, 400)] {
            let e = AnswersPlot::new("x", t.clone(), Some(size)).unwrap_err();
            assert!(matches!(e, PlotError::Size(_)), "{size:?}: {e}");
        }
        assert!(matches!(
            AnswersPlot::new("x", Vec::new(), None),
            Err(PlotError::NoTrial(_))
        ));
        // A grid of 40 trials fits the largest side with shorter rows; 80 do not.
        let many = |n: i32| {
            let v: Vec<Prediction> = (0..n)
                .map(|k| answer(k, AnswerSource::Mocap, Stage::Final, 2.0, 0.5))
                .collect();
            AnswersPlot::new("x", trials(v, None), None)
        };
        let grid = many(40).unwrap();
        assert!(grid.size.1 <= MAX_SIDE && grid.size.1 >= HEADER + 40 * MIN_PANEL.1);
        assert!(matches!(many(80), Err(PlotError::Size(_))));
    }

    #[test]
    fn marks_are_one_per_early_and_final_answer_and_panel() {
        let plot = AnswersPlot::new("x", trials(one_trial(), None), None).unwrap();
        let svg = plot.to_svg().unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        let fill = figure::hex(MOCAP);
        let count = |tag: &str| {
            doc.descendants()
                .filter(|n| n.has_tag_name(tag) && n.attribute("fill") == Some(&fill))
                .count()
        };
        // One final and one early, each in both panels; the legend's marks are grey.
        assert_eq!(count("circle"), 2);
        assert_eq!(count("polygon"), 2);
        let texts: Vec<String> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text"))
            .map(|n| n.text().unwrap_or("").trim().to_string())
            .collect();
        assert!(
            texts.iter().any(|t| t == "flow skipped: no camera images"),
            "{texts:?}"
        );
        assert!(texts.iter().any(|t| t == "press 0 - P(heavy)"), "{texts:?}");
    }
}

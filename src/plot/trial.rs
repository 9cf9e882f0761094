//! A trial drawn as the paper's Fig. 3: hand speed from MoCap and from optical flow over time
//! (each normalised to its own peak), the reach, transport and depart phases shaded, the
//! transport bounds marked, to SVG or PNG ([`super::figure`]: plotters' SVG and bitmap backends).
//!
//! Input for now is a CSV file, [`read_trial_csv`]:
//!
//! ```text
//! # lines starting with '#' are comments; blank lines are skipped
//! t,mocap_speed,flow_speed
//! 0.00,0.0012,
//! 0.01,0.0013,
//! 0.0455,,0.02
//! ```
//!
//! - `t`: sample time in seconds (any origin; the plot counts from the first sample);
//! - `mocap_speed`: MoCap hand speed norm (any unit, e.g. m/s) at that time, or empty;
//! - `flow_speed`: optical-flow speed norm (px/frame) at that time, or empty.
//!
//! The two sources keep their own rates (100 Hz and 22 Hz): a row carries whichever sources
//! have a sample at that time. Within each source times must increase.
//!
//! The plot draws what it is given: each source's speed, its low-passed form and the
//! segmentation computed by the caller (the offline rule, [`crate::segment::offline`], run by
//! `careful plot` or by the pipeline for a session's trial); it never segments by itself. The
//! phases shaded are MoCap's when it segments, flow's otherwise; both sources' transport bounds
//! are drawn (MoCap's solid, flow's dashed). Every time shown (axis, legend,
//! [`TrialPlot::transport_lines`]) counts from the plot's origin (the trial's key press, or a
//! CSV's first sample), so what is printed and what is drawn are the same numbers.

use super::figure::{
    self, blend, colour, font, Drawn, Figure, Rgb, BLACK, FLOW, GREY, GRID, MOCAP,
};
use super::PlotError;
use crate::segment::{Segmentation, Unsegmentable};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// One source's samples: times (s) and speed norms.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SpeedSeries {
    /// Sample times, seconds.
    pub t: Vec<f64>,
    /// Speed norms.
    pub speed: Vec<f64>,
}

/// A trial as read from the CSV: the two sources.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrialSeries {
    /// MoCap speed samples.
    pub mocap: SpeedSeries,
    /// Flow speed samples.
    pub flow: SpeedSeries,
}

/// Parses the trial CSV (format in the module docs); `file` names it in errors.
pub fn read_trial_csv(text: &str, file: &str) -> Result<TrialSeries, PlotError> {
    let err = |line: u64, what: String| PlotError::Csv {
        file: file.to_string(),
        line: line as usize,
        what,
    };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes());
    let mut columns: Option<[usize; 3]> = None;
    let mut out = TrialSeries::default();
    for record in reader.records() {
        let record = record.map_err(|e| {
            err(
                e.position().map_or(0, |p| p.line()),
                format!("not CSV: {e}"),
            )
        })?;
        let line = record.position().map_or(0, |p| p.line());
        if record.iter().all(str::is_empty) {
            continue;
        }
        let Some(cols) = columns else {
            columns = Some(header_columns(&record).map_err(|what| err(line, what))?);
            continue;
        };
        if record.len() != 3 {
            return Err(err(line, format!("{} fields, 3 expected", record.len())));
        }
        let number = |i: usize, name: &str| -> Result<Option<f64>, PlotError> {
            let f = &record[i];
            if f.is_empty() {
                return Ok(None);
            }
            match f.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(Some(v)),
                _ => Err(err(
                    line,
                    format!("field {name}: {f:?} is not a finite number"),
                )),
            }
        };
        let Some(t) = number(cols[0], "t")? else {
            return Err(err(line, "field t is empty".into()));
        };
        for (value, series, name) in [
            (
                number(cols[1], "mocap_speed")?,
                &mut out.mocap,
                "mocap_speed",
            ),
            (number(cols[2], "flow_speed")?, &mut out.flow, "flow_speed"),
        ] {
            if let Some(v) = value {
                if series.t.last().is_some_and(|&last| t <= last) {
                    return Err(err(line, format!("t = {t} does not increase for {name}")));
                }
                series.t.push(t);
                series.speed.push(v);
            }
        }
    }
    if columns.is_none() {
        return Err(err(
            text.lines().count().max(1) as u64,
            "no header line".into(),
        ));
    }
    Ok(out)
}

/// The columns of `t`, `mocap_speed` and `flow_speed` in the header line, or what is wrong
/// with it.
fn header_columns(record: &csv::StringRecord) -> Result<[usize; 3], String> {
    let find = |name: &str| record.iter().position(|f| f == name);
    let (Some(t), Some(m), Some(f)) = (find("t"), find("mocap_speed"), find("flow_speed")) else {
        let got: Vec<&str> = record.iter().collect();
        return Err(format!(
            "header must name t, mocap_speed, flow_speed; got {:?}",
            got.join(",")
        ));
    };
    if record.len() != 3 {
        return Err(format!("header has {} columns, 3 expected", record.len()));
    }
    Ok([t, m, f])
}

/// One source ready to draw: filtered speed and its segmentation (or why it has none).
#[derive(Debug, Clone, PartialEq)]
pub struct SourcePlot {
    /// Sample times, seconds.
    pub t: Vec<f64>,
    /// The raw speed.
    pub raw: Vec<f64>,
    /// The speed through the offline low-pass (what the segmentation sees).
    pub filtered: Vec<f64>,
    /// The segmentation.
    pub segmentation: Result<Segmentation, Unsegmentable>,
}

impl SourcePlot {
    /// A source to draw from what the caller computed; `None` when it has no samples.
    pub fn new(
        t: Vec<f64>,
        raw: Vec<f64>,
        filtered: Vec<f64>,
        segmentation: Result<Segmentation, Unsegmentable>,
    ) -> Option<SourcePlot> {
        if t.is_empty() {
            return None;
        }
        Some(SourcePlot {
            t,
            raw,
            filtered,
            segmentation,
        })
    }

    fn peak(&self) -> f64 {
        let p = self.filtered.iter().copied().fold(0.0, f64::max);
        if p > 0.0 {
            p
        } else {
            1.0
        }
    }
}

/// A trial ready to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialPlot {
    /// Title line.
    pub title: String,
    /// The time every shown time counts from, seconds (same clock as the sources).
    pub origin: f64,
    /// MoCap source, if any samples.
    pub mocap: Option<SourcePlot>,
    /// Flow source, if any samples.
    pub flow: Option<SourcePlot>,
}

impl TrialPlot {
    /// A trial from its two sources (either may be absent), times counted from `origin`.
    pub fn new(
        title: &str,
        origin: f64,
        mocap: Option<SourcePlot>,
        flow: Option<SourcePlot>,
    ) -> TrialPlot {
        TrialPlot {
            title: title.to_string(),
            origin,
            mocap,
            flow,
        }
    }

    /// One line per source: its transport bounds from the origin, or why it has none (what the
    /// legend shows).
    pub fn transport_lines(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        for (src, name) in [(&self.mocap, "mocap"), (&self.flow, "flow")] {
            let Some(s) = src else { continue };
            out.push((
                name,
                match &s.segmentation {
                    Ok(seg) => format!(
                        "transport {:.3} .. {:.3} s",
                        seg.transport.start - self.origin,
                        seg.transport.end - self.origin
                    ),
                    Err(why) => format!("not segmented: {why}"),
                },
            ));
        }
        out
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

    /// The time span drawn, from the origin: (first, last) sample of either source.
    fn span(&self, sources: &[&SourcePlot]) -> (f64, f64) {
        let t0 = sources.iter().map(|s| s.t[0]).fold(self.origin, f64::min);
        let t1 = sources
            .iter()
            .map(|s| *s.t.last().unwrap_or(&t0))
            .fold(f64::NEG_INFINITY, f64::max);
        let x0 = t0 - self.origin;
        (x0, x0 + (t1 - t0).max(1e-3))
    }

    /// The shaded phases with their names, over the whole height.
    fn draw_phases<DB: DrawingBackend>(&self, chart: &mut Chart<'_, DB>) -> Result<(), PlotError> {
        let Some((seg, _)) = self.shading() else {
            return Ok(());
        };
        for (phase, fill, label) in [
            (seg.reach, REACH, "reach"),
            (seg.transport, TRANSPORT, "transport"),
            (seg.depart, DEPART, "depart"),
        ] {
            let (a, b) = (phase.start - self.origin, phase.end - self.origin);
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(a, 0.0), (b, YMAX)],
                    colour(fill).filled(),
                )))
                .drawn()?;
            let name = EmptyElement::at(((a + b) / 2.0, YMAX))
                + Text::new(
                    label,
                    (0, 8),
                    font(13.0, GREY).pos(Pos::new(HPos::Center, VPos::Top)),
                );
            chart.draw_series(std::iter::once(name)).drawn()?;
        }
        Ok(())
    }

    /// One source's raw and low-passed speed, its transport bounds and its 5 % level.
    fn draw_source<DB: DrawingBackend>(
        chart: &mut Chart<'_, DB>,
        s: &SourcePlot,
        origin: f64,
        (c, width, dashed): (Rgb, u32, bool),
    ) -> Result<(), PlotError> {
        let peak = s.peak();
        let pts = |v: &[f64]| -> Vec<(f64, f64)> {
            s.t.iter()
                .zip(v)
                .map(|(&t, &y)| (t - origin, (y / peak).clamp(0.0, YMAX)))
                .collect()
        };
        chart
            .draw_series(LineSeries::new(pts(&s.raw), colour(blend(c, 0.3))))
            .drawn()?;
        chart
            .draw_series(LineSeries::new(
                pts(&s.filtered),
                colour(c).stroke_width(width),
            ))
            .drawn()?;
        let Ok(seg) = &s.segmentation else {
            return Ok(());
        };
        let style = colour(c).stroke_width(2);
        for t in [seg.transport.start, seg.transport.end] {
            let line = [(t - origin, 0.0), (t - origin, YMAX)];
            if dashed {
                chart
                    .draw_series(DashedLineSeries::new(line, 6, 4, style))
                    .drawn()?;
            } else {
                chart.draw_series(LineSeries::new(line, style)).drawn()?;
            }
        }
        let level = (seg.transport_threshold / peak).clamp(0.0, YMAX);
        let (a, b) = (seg.peaks[0].t - origin, seg.peaks[2].t - origin);
        chart
            .draw_series(DashedLineSeries::new(
                [(a, level), (b, level)],
                6,
                4,
                colour(c).stroke_width(1),
            ))
            .drawn()?;
        Ok(())
    }

    /// The title and the legend lines above the plot.
    fn draw_header<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        legend: &[(String, Rgb, bool)],
    ) -> Result<(), PlotError> {
        let centre = Pos::new(HPos::Center, VPos::Center);
        root.draw(&Text::new(
            self.title.as_str(),
            (WIDTH as i32 / 2, 20),
            font(16.0, BLACK).pos(centre),
        ))
        .drawn()?;
        let x = LEFT as i32 + 10;
        for (k, (text, c, dashed)) in legend.iter().enumerate() {
            let y = 46 + 17 * k as i32;
            let line = [(x, y), (x + 26, y)];
            let style = colour(*c).stroke_width(2);
            if *dashed {
                root.draw(&DashedPathElement::new(line, 6, 4, style))
                    .drawn()?;
            } else {
                root.draw(&PathElement::new(line, style)).drawn()?;
            }
            root.draw(&Text::new(
                text.as_str(),
                (x + 34, y),
                font(12.0, BLACK).pos(Pos::new(HPos::Left, VPos::Center)),
            ))
            .drawn()?;
        }
        Ok(())
    }

    /// Legend lines: (text, colour, dashed).
    fn legend(&self) -> Vec<(String, Rgb, bool)> {
        let mut out = Vec::new();
        for (src, name, colour, dashed) in [
            (&self.mocap, "MoCap", MOCAP, false),
            (&self.flow, "flow", FLOW, true),
        ] {
            let Some(s) = src else { continue };
            let text = match &s.segmentation {
                Ok(seg) => format!(
                    "{name} speed (thick: low-passed, faint: raw); transport {:.3} - {:.3} s, where it \
                     crosses 5 % of its peak (dashed level)",
                    seg.transport.start - self.origin,
                    seg.transport.end - self.origin
                ),
                Err(why) => format!("{name} speed: not segmented ({why})"),
            };
            out.push((text, colour, dashed));
        }
        if let Some((_, from)) = self.shading() {
            out.push((
                format!("phases (reach, transport, depart) from {from}"),
                TRANSPORT,
                false,
            ));
        }
        out
    }

    /// The segmentation whose phases are shaded: MoCap's when it segments, else flow's.
    fn shading(&self) -> Option<(&Segmentation, &'static str)> {
        fn ok(s: &Option<SourcePlot>) -> Option<&Segmentation> {
            s.as_ref().and_then(|s| s.segmentation.as_ref().ok())
        }
        ok(&self.mocap)
            .map(|s| (s, "MoCap"))
            .or_else(|| ok(&self.flow).map(|s| (s, "flow")))
    }
}

/// The chart both sources are drawn on: time from the origin (s) by speed / peak.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

impl Figure for TrialPlot {
    fn size(&self) -> (u32, u32) {
        (WIDTH, HEIGHT)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError> {
        let sources: Vec<&SourcePlot> = self.mocap.iter().chain(self.flow.iter()).collect();
        if sources.is_empty() {
            return Err(PlotError::Empty(self.title.clone()));
        }
        let (x0, x1) = self.span(&sources);
        // One legend line per source plus one for the phases, between the title and the plot.
        let legend = self.legend();
        let top = 58 + 17 * legend.len() as u32;
        let mut chart = ChartBuilder::on(root)
            .margin_top(top)
            .margin_right(20)
            .x_label_area_size(BOTTOM)
            .y_label_area_size(LEFT)
            .build_cartesian_2d(x0..x1, 0.0..YMAX)
            .drawn()?;
        self.draw_phases(&mut chart)?;
        let decimals = figure::tick_decimals(x1 - x0, 10);
        let x_label = |v: &f64| format!("{v:.decimals$}");
        let y_label = |v: &f64| format!("{v:.2}");
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_labels(6)
            .x_labels(10)
            .bold_line_style(colour(GRID))
            .light_line_style(TRANSPARENT)
            .axis_style(colour(BLACK))
            .label_style(font(12.0, BLACK))
            .axis_desc_style(font(13.0, BLACK))
            .x_desc("time from trial start (s)")
            .y_desc("speed / peak")
            .x_label_formatter(&x_label)
            .y_label_formatter(&y_label)
            .draw()
            .drawn()?;
        // Curves (flow under MoCap), each with its bounds on top.
        for (src, style) in [
            (&self.flow, (FLOW, 3, true)),
            (&self.mocap, (MOCAP, 2, false)),
        ] {
            if let Some(s) = src {
                TrialPlot::draw_source(&mut chart, s, self.origin, style)?;
            }
        }
        self.draw_header(root, &legend)
    }
}

/// Page size (as before plotters: 1000 × 480).
const WIDTH: u32 = 1000;
const HEIGHT: u32 = 480;
/// The left label area (y axis) and the bottom one (x axis), pixels.
const LEFT: u32 = 70;
const BOTTOM: u32 = 60;
/// Top of the speed axis, in units of each source's peak.
const YMAX: f64 = 1.15;

/// Phase shading.
const REACH: Rgb = [221, 234, 247];
const TRANSPORT: Rgb = [253, 226, 196];
const DEPART: Rgb = [222, 242, 222];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::offline::{filter_and_segment, OfflineParams};

    fn source(s: &SpeedSeries) -> Option<SourcePlot> {
        let (filtered, seg) = filter_and_segment(&s.t, &s.speed, &OfflineParams::default());
        SourcePlot::new(s.t.clone(), s.speed.clone(), filtered, seg)
    }

    fn plot_of(title: &str, trial: &TrialSeries) -> TrialPlot {
        let origin = trial
            .mocap
            .t
            .iter()
            .chain(&trial.flow.t)
            .copied()
            .fold(f64::INFINITY, f64::min);
        TrialPlot::new(title, origin, source(&trial.mocap), source(&trial.flow))
    }

    fn bump(t: f64, t0: f64, d: f64, peak: f64) -> f64 {
        let tau = ((t - t0) / d).clamp(0.0, 1.0);
        peak * 16.0 * tau * tau * (1.0 - tau) * (1.0 - tau)
    }

    fn profile(t: f64, scale: f64) -> f64 {
        scale * (bump(t, 0.5, 1.0, 0.8) + bump(t, 1.9, 1.2, 0.7) + bump(t, 3.4, 1.0, 0.9))
    }

    /// A CSV with MoCap at 100 Hz and flow at 22 Hz rows interleaved by time.
    fn csv() -> String {
        let mut rows: Vec<(f64, String)> = (0..500)
            .map(|k| {
                let t = k as f64 / 100.0;
                (t, format!("{t},{},", profile(t, 1.0)))
            })
            .collect();
        rows.extend((0..110).map(|k| {
            let t = k as f64 / 22.0 + 0.001;
            (t, format!("{t},,{}", profile(t, 5.0)))
        }));
        rows.sort_by(|a, b| a.0.total_cmp(&b.0));
        let body: Vec<String> = rows.into_iter().map(|r| r.1).collect();
        format!(
            "# synthetic\nt,mocap_speed,flow_speed\n{}\n",
            body.join("\n")
        )
    }

    #[test]
    fn csv_reads_both_rates_and_names_bad_lines() {
        let trial = read_trial_csv(&csv(), "x.csv").unwrap();
        assert_eq!(trial.mocap.t.len(), 500);
        assert_eq!(trial.flow.t.len(), 110);
        let e = read_trial_csv("t,mocap_speed,flow_speed\n0,1,\n1,abc,\n", "f.csv").unwrap_err();
        assert_eq!(
            e.to_string(),
            "f.csv:3: field mocap_speed: \"abc\" is not a finite number"
        );
        let e = read_trial_csv("t,mocap_speed,flow_speed\n1,1,\n0.5,2,\n", "f.csv").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("f.csv:3: t = 0.5 does not increase"),
            "{e}"
        );
        let e = read_trial_csv("time,a,b\n", "f.csv").unwrap_err();
        assert!(e.to_string().starts_with("f.csv:1: header"), "{e}");
        let e = read_trial_csv("t,mocap_speed,flow_speed\n1,2\n", "f.csv").unwrap_err();
        assert_eq!(e.to_string(), "f.csv:2: 2 fields, 3 expected");
        let e = read_trial_csv("# only\n", "f.csv").unwrap_err();
        assert!(e.to_string().contains("no header"), "{e}");
        // Column order is free.
        let t = read_trial_csv("flow_speed,t,mocap_speed\n3,1,\n", "f.csv").unwrap();
        assert_eq!((t.flow.t, t.flow.speed), (vec![1.0], vec![3.0]));
    }

    /// The trimmed text of every `<text>` of an SVG document.
    fn texts(svg: &str) -> Vec<String> {
        let doc = roxmltree::Document::parse(svg).expect("well-formed SVG");
        doc.descendants()
            .filter(|n| n.has_tag_name("text"))
            .map(|n| n.text().unwrap_or("").trim().to_string())
            .collect()
    }

    /// The x of every vertical two-point polyline of stroke `c`.
    fn vertical_lines(svg: &str, c: Rgb) -> Vec<f64> {
        let doc = roxmltree::Document::parse(svg).unwrap();
        let want = figure::hex(c);
        doc.descendants()
            .filter(|n| n.has_tag_name("polyline") && n.attribute("stroke") == Some(&want))
            .filter_map(|n| {
                let pts: Vec<(f64, f64)> = n
                    .attribute("points")?
                    .split_whitespace()
                    .filter_map(|p| {
                        let (x, y) = p.split_once(',')?;
                        Some((x.parse().ok()?, y.parse().ok()?))
                    })
                    .collect();
                (pts.len() == 2 && pts[0].0 == pts[1].0 && pts[0].1 != pts[1].1).then_some(pts[0].0)
            })
            .collect()
    }

    #[test]
    fn svg_marks_the_transport_of_both_sources() {
        let trial = read_trial_csv(&csv(), "x.csv").unwrap();
        let plot = plot_of("trial 17", &trial);
        let m = plot.mocap.as_ref().unwrap().segmentation.as_ref().unwrap();
        let f = plot.flow.as_ref().unwrap().segmentation.as_ref().unwrap();
        // The transport bump starts at 1.9 s and lasts 1.2 s: 5 % points at 1.971 and 3.029.
        assert!((m.transport.start - 1.971).abs() < 0.02 && (m.transport.end - 3.029).abs() < 0.02);
        assert!((f.transport.start - 1.971).abs() < 0.05 && (f.transport.end - 3.029).abs() < 0.05);
        let svg = plot.to_svg().unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        let texts = texts(&svg);
        for label in [
            "reach",
            "transport",
            "depart",
            "trial 17",
            "phases (reach, transport, depart) from MoCap",
            "time from trial start (s)",
            "speed / peak",
        ] {
            assert!(texts.iter().any(|t| t == label), "{label} in {texts:?}");
        }
        assert!(
            texts
                .iter()
                .any(|t| t.starts_with("MoCap speed (thick: low-passed")
                    && t.contains(&format!(
                        "transport {:.3} - {:.3} s",
                        m.transport.start, m.transport.end
                    ))),
            "{texts:?}"
        );
        // MoCap's two bounds are solid vertical lines, in order, 1.06 s apart on a 4.99 s axis
        // about 910 px wide (the axis scale itself is checked in tests/it/plot.rs).
        let x = vertical_lines(&svg, MOCAP);
        assert_eq!(x.len(), 2, "{x:?}");
        let px_per_s = (x[1] - x[0]) / (m.transport.end - m.transport.start);
        assert!((170.0..195.0).contains(&px_per_s), "{px_per_s} px/s");
        // Flow's are dashed: many short vertical segments of its colour.
        assert!(vertical_lines(&svg, FLOW).len() > 20);
    }

    #[test]
    fn unsegmentable_source_is_drawn_with_its_reason() {
        let mut trial = read_trial_csv(&csv(), "x.csv").unwrap();
        trial
            .mocap
            .speed
            .iter_mut()
            .skip(300)
            .for_each(|s| *s = 0.0);
        let plot = plot_of("broken", &trial);
        let texts = texts(&plot.to_svg().unwrap());
        assert!(
            texts
                .iter()
                .any(|t| t.starts_with("MoCap speed: not segmented (2 significant speed peaks")),
            "{texts:?}"
        );
        assert!(texts.iter().any(|t| t.ends_with("from flow")));
        // No MoCap bounds drawn; flow's are.
        let svg = plot.to_svg().unwrap();
        assert!(vertical_lines(&svg, MOCAP).is_empty());
        let empty = TrialPlot::new("none", 0.0, None, None);
        assert!(matches!(empty.to_svg(), Err(PlotError::Empty(_))));
    }

    #[test]
    fn png_and_svg_files_are_written() {
        use opencv::prelude::*;
        let dir = tempfile::tempdir().unwrap();
        let trial = read_trial_csv(&csv(), "x.csv").unwrap();
        let plot = plot_of("trial", &trial);
        let png = dir.path().join("t.png");
        plot.save(&png).unwrap();
        let img = opencv::imgcodecs::imread(png.to_str().unwrap(), opencv::imgcodecs::IMREAD_COLOR)
            .unwrap();
        assert_eq!((img.cols(), img.rows()), (WIDTH as i32, HEIGHT as i32));
        let px = |x: i32, y: i32| {
            let p = *img.at_2d::<opencv::core::Vec3b>(y, x).unwrap();
            [p[2], p[1], p[0]]
        };
        // Columns just inside the transport and the reach: mostly their shading (grid lines,
        // curves and the phase names cross them).
        let x_of = |t: f64| (LEFT as f64 + t / 4.99 * (WIDTH - LEFT - 20) as f64).round() as i32;
        let seg = plot.mocap.as_ref().unwrap().segmentation.as_ref().unwrap();
        for (t, fill) in [
            (seg.transport.start + 0.1, TRANSPORT),
            (seg.reach.start + 0.1, REACH),
        ] {
            let x = x_of(t);
            let shaded = (150..(HEIGHT - BOTTOM) as i32)
                .filter(|&y| px(x, y) == fill)
                .count();
            assert!(shaded > 200, "{shaded} px of {fill:?} at x = {x}");
        }
        // Outside the phases (before the reach): white.
        assert_eq!(px(x_of(0.02), 300), figure::WHITE);
        plot.save(&dir.path().join("t.svg")).unwrap();
        assert!(matches!(
            plot.save(&dir.path().join("t.jpg")),
            Err(PlotError::OutputKind(_))
        ));
    }
}

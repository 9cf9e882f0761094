//! The image of `<prefix>/debug/image:o`: the camera image as the flow used it (brought to the
//! flow's size), annotated, for yarpview (as `/motionCUT/img:o` draws on its input):
//! - the moving pixels, those whose flow passed the threshold, tinted;
//! - the flow speed as a bar on the right, and its recent history as a strip chart at the bottom;
//! - the camera path's trial (and the protocol's number) and transport phase, at the top;
//! - the newest P(careful) and P(heavy) per source (MoCap, flow, fused) under it, marked `e`
//!   (yellow) once the source gave its early answer for that task and `F` (green) when final.
//!
//! Pure: [`DebugView`] is fed the camera path's events and flow speeds, [`Board`] the answers
//! as the answer thread publishes them; [`DebugView::render`] draws one image (OpenCV `imgproc`).
//! No clock, no I/O; the service renders only while a reader is connected.

use super::answers::{Answer, AnswerSource, Stage};
use super::scope::Phase;
use crate::pipeline::{Event, PathEvent};
use opencv::core::{Mat, Point, Rect, Scalar, Size, Vec2f, Vector, CV_8UC1, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use std::collections::VecDeque;
use yarp_proto::image::{Image, ImageError, PixelCode};

/// Flow speed at the top of the bar and the chart, px/frame (the flow's unit): a hand in
/// transport at 320×240 and 22 Hz moves a few px per frame; faster shows as a full bar.
pub const FULL_SCALE: f64 = 4.0;

/// Flow speeds the strip chart shows: 5 s at 22 Hz.
pub const HISTORY: usize = 110;

/// Colour of the moving pixels' tint (RGB), blended half and half with the image.
pub const TINT: [u8; 3] = [255, 0, 255];

/// Colour of the bar's filled part (RGB).
pub const BAR: [u8; 3] = [255, 210, 0];

/// One probability on the board: its newest value, and whether it was early or is final.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Cell {
    /// The newest probability (`None`: no answer yet, or no model for the task).
    pub p: Option<f64>,
    /// The source gave its early answer for this task in this trial.
    pub early: bool,
    /// `p` is the final answer's.
    pub last: bool,
}

/// The newest answers of the newest trial answered: per source (MoCap, flow, fused), per task
/// (careful, heavy). Made by the answer thread, read by the camera thread's [`DebugView`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Board {
    /// The run of `trial`.
    pub run: u64,
    /// The trial answered (0-based in its run), `None` before any answer.
    pub trial: Option<u32>,
    /// Per source, per task.
    pub cells: [[Cell; 2]; 3],
    /// Per source: the trial was skipped.
    pub skipped: [bool; 3],
}

impl Board {
    /// Takes an answer as it is published; returns whether the board changed. An answer of an
    /// older trial than the newest one answered is late and not shown.
    pub fn on_answer(&mut self, a: &Answer) -> bool {
        let before = *self;
        match self.trial {
            Some(t) if (a.run, a.trial) < (self.run, t) => return false,
            Some(t) if (a.run, a.trial) == (self.run, t) => {}
            _ => {
                *self = Board {
                    run: a.run,
                    trial: Some(a.trial),
                    ..Board::default()
                }
            }
        }
        let s = match a.source {
            AnswerSource::Mocap => 0,
            AnswerSource::Flow => 1,
            AnswerSource::Fused => 2,
        };
        if a.stage == Stage::Skipped {
            self.skipped[s] = true;
        }
        for (t, p) in a.p.iter().enumerate() {
            // An early answer is for one task: the other keeps its newest value.
            if p.is_none() || a.task.is_some_and(|task| task as usize != t) {
                continue;
            }
            let cell = &mut self.cells[s][t];
            cell.p = *p;
            cell.early |= a.stage == Stage::Early;
            cell.last = a.stage == Stage::Final;
        }
        *self != before
    }
}

/// Why an image could not be drawn (the service logs it once and goes on without it).
#[derive(Debug, thiserror::Error)]
pub enum DebugError {
    /// A pixel format the view cannot show.
    #[error("debug image: {0}")]
    Image(#[from] ImageError),
    /// An OpenCV call failed.
    #[error("debug image: OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Where the view draws on an image of `width` × `height` (everything else is the image, its
/// moving pixels tinted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// The trial line, across the top.
    pub header: Rect,
    /// The answers, under it on the left.
    pub answers: Rect,
    /// The flow speed bar's frame, on the right; it fills from the bottom.
    pub bar: Rect,
    /// The strip chart, across the bottom.
    pub chart: Rect,
}

impl Layout {
    /// The layout of an image of that size (made for 320×240; scales with the width).
    pub fn of(width: i32, height: i32) -> Layout {
        let k = |v: i32| (v * width / 320).max(1);
        let line = k(12);
        let bar_w = k(10);
        let chart_h = (height / 5).max(8);
        let header = Rect::new(0, 0, width, line + k(2));
        let answers = Rect::new(0, header.height, k(215).min(width), 3 * line + k(4));
        let bar_top = header.height + k(4);
        let bar = Rect::new(
            width - bar_w - k(4),
            bar_top,
            bar_w,
            (height - chart_h - k(4) - bar_top).max(4),
        );
        let chart = Rect::new(0, height - chart_h, width - bar_w - k(8), chart_h);
        Layout {
            header,
            answers,
            bar,
            chart,
        }
    }

    /// How many rows of the bar's inside are filled for `speed` (px/frame).
    pub fn bar_rows(&self, speed: f64) -> i32 {
        let inside = self.bar.height - 2;
        let share = if speed.is_finite() {
            (speed / FULL_SCALE).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (share * f64::from(inside)).round() as i32
    }
}

/// What the camera path saw, drawn onto its images (see the module docs).
pub struct DebugView {
    first_trial: Option<u32>,
    threshold: f32,
    run: u64,
    trial: Option<u32>,
    phase: Phase,
    speeds: VecDeque<f64>,
    /// Reused between images: the arriving image as RGB, the canvas at the flow's size, the
    /// moving mask, the tint colour and the blend.
    input: Mat,
    canvas: Mat,
    mask: Mat,
    tint: Mat,
    blend: Mat,
}

impl DebugView {
    /// A view for trials numbered from `first_trial` in the protocol (`None`: unknown), tinting
    /// pixels whose flow magnitude is above `threshold` px/frame (the flow's own threshold).
    pub fn new(first_trial: Option<u32>, threshold: f32) -> DebugView {
        DebugView {
            first_trial,
            threshold,
            run: 0,
            trial: None,
            phase: Phase::NoTrial,
            speeds: VecDeque::with_capacity(HISTORY + 1),
            input: Mat::default(),
            canvas: Mat::default(),
            mask: Mat::default(),
            tint: Mat::default(),
            blend: Mat::default(),
        }
    }

    /// Takes an event of the camera path: its trial and phase.
    pub fn on_event(&mut self, ev: &PathEvent) {
        if ev.run < self.run {
            return;
        }
        if ev.run > self.run {
            self.run = ev.run;
            self.trial = None;
            self.phase = Phase::NoTrial;
        }
        let (trial, phase) = match &ev.event {
            Event::TrialStarted { trial, .. } => (*trial, Phase::Waiting),
            Event::TransportStarted { trial, .. } => (*trial, Phase::Transport),
            Event::TransportEnded { trial, .. } => (*trial, Phase::After),
            Event::Frame { trial, .. } if self.trial == Some(*trial) => (*trial, self.phase),
            Event::Frame { trial, .. } => (*trial, Phase::Transport),
            // The trial is over; the phase stays until the next press starts another.
            Event::TrialEnded { trial, .. } => (*trial, Phase::After),
        };
        self.trial = Some(trial);
        self.phase = phase;
    }

    /// Takes the flow speed of an image (px/frame), for the bar and the chart.
    pub fn on_flow(&mut self, speed: f64) {
        self.speeds.push_back(speed);
        while self.speeds.len() > HISTORY {
            self.speeds.pop_front();
        }
    }

    /// The text of the trial line.
    pub fn header_text(&self) -> String {
        let phase = match self.phase {
            Phase::NoTrial => "no trial yet",
            Phase::Waiting => "waiting for the transport",
            Phase::Transport => "TRANSPORT",
            Phase::After => "transport over",
        };
        match self.trial {
            Some(t) => match self.first_trial {
                Some(f) => format!("trial {t} (protocol {}): {phase}", f + t),
                None => format!("trial {t}: {phase}"),
            },
            None => phase.to_string(),
        }
    }

    /// The image `image` with `field` (the flow field of it and the image before, CV_32FC2 at
    /// the flow's size) and the answers of `board` drawn on: an RGB image of the field's size
    /// (the image's own when the field is empty).
    pub fn render(
        &mut self,
        image: &Image,
        field: &Mat,
        board: &Board,
    ) -> Result<Image, DebugError> {
        let (w, h) = (image.width as i32, image.height as i32);
        let (fw, fh) = if field.empty() {
            (w, h)
        } else {
            (field.cols(), field.rows())
        };
        let zero = Scalar::all(0.0);
        if (self.input.cols(), self.input.rows()) != (w, h) {
            self.input = Mat::new_rows_cols_with_default(h, w, CV_8UC3, zero)?;
        }
        rgb_into(image, self.input.data_bytes_mut()?)?;
        if (fw, fh) == (w, h) {
            self.input.copy_to(&mut self.canvas)?;
        } else {
            // As the flow's grey image was made: INTER_AREA, no aliasing on the way down.
            imgproc::resize(
                &self.input,
                &mut self.canvas,
                Size::new(fw, fh),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )?;
        }
        if !field.empty() {
            self.tint_moving(field)?;
        }
        let layout = Layout::of(fw, fh);
        self.draw(&layout, board)?;
        let mut out = Image::new(PixelCode::RGB, fw as u32, fh as u32)?;
        let row = fw as usize * 3;
        for (y, src) in self.canvas.data_bytes()?.chunks_exact(row).enumerate() {
            out.row_mut(y).copy_from_slice(src);
        }
        Ok(out)
    }

    /// Blends [`TINT`] into the pixels whose flow magnitude is above the threshold.
    fn tint_moving(&mut self, field: &Mat) -> Result<(), DebugError> {
        let (fw, fh) = (field.cols(), field.rows());
        let zero = Scalar::all(0.0);
        if (self.mask.cols(), self.mask.rows()) != (fw, fh) {
            self.mask = Mat::new_rows_cols_with_default(fh, fw, CV_8UC1, zero)?;
            let [r, g, b] = TINT.map(f64::from);
            self.tint =
                Mat::new_rows_cols_with_default(fh, fw, CV_8UC3, Scalar::new(r, g, b, 0.0))?;
        }
        let t2 = self.threshold * self.threshold;
        let mask = self.mask.data_bytes_mut()?;
        for (m, f) in mask.iter_mut().zip(field.data_typed::<Vec2f>()?) {
            *m = if f[0] * f[0] + f[1] * f[1] > t2 {
                255
            } else {
                0
            };
        }
        opencv::core::add_weighted(&self.canvas, 0.5, &self.tint, 0.5, 0.0, &mut self.blend, -1)?;
        self.blend.copy_to_masked(&mut self.canvas, &self.mask)?;
        Ok(())
    }

    fn draw(&mut self, layout: &Layout, board: &Board) -> Result<(), DebugError> {
        let header = self.header_text();
        let c = &mut self.canvas;
        let k = f64::from(c.cols()) / 320.0;
        let font = imgproc::FONT_HERSHEY_SIMPLEX;
        let scale = 0.35 * k;
        let white = Scalar::new(255.0, 255.0, 255.0, 0.0);
        let yellow = Scalar::new(255.0, 230.0, 0.0, 0.0);
        let green = Scalar::new(80.0, 255.0, 80.0, 0.0);
        let grey = Scalar::new(150.0, 150.0, 150.0, 0.0);
        for r in [layout.header, layout.answers, layout.chart] {
            darken(c, r)?;
        }
        let text = |c: &mut Mat, s: &str, x: i32, y: i32, colour: Scalar| {
            imgproc::put_text(
                c,
                s,
                Point::new(x, y),
                font,
                scale,
                colour,
                1,
                imgproc::LINE_AA,
                false,
            )
        };
        let line = layout.header.height;
        let pad = (3.0 * k) as i32;
        text(c, &header, pad, line - pad, white)?;
        let speed = self.speeds.back().copied();
        let flow = speed.map_or("flow -".to_string(), |s| format!("flow {s:.2}"));
        let mut base = 0;
        let size = imgproc::get_text_size(&flow, font, scale, 1, &mut base)?;
        text(c, &flow, c.cols() - size.width - pad, line - pad, white)?;

        // The answers: a row per source, the trial they are for in the first.
        let row_h = (layout.answers.height - pad) / 3;
        let col = |i: i32| layout.answers.x + pad + (f64::from(i) * k) as i32;
        for (s, name) in ["MoCap", "flow", "fused"].into_iter().enumerate() {
            let y = layout.answers.y + row_h * (s as i32 + 1);
            text(c, name, col(0), y, grey)?;
            if board.skipped[s] && board.cells[s].iter().all(|cell| cell.p.is_none()) {
                text(c, "skipped", col(42), y, grey)?;
                continue;
            }
            for (t, task) in ["C", "H"].into_iter().enumerate() {
                let cell = board.cells[s][t];
                let x = col(42 + 60 * t as i32);
                let (value, colour) = match cell.p {
                    None => ("-".to_string(), grey),
                    Some(p) if cell.last => (format!("{p:.2} F"), green),
                    Some(p) if cell.early => (format!("{p:.2} e"), yellow),
                    Some(p) => (format!("{p:.2}"), white),
                };
                text(c, &format!("{task} {value}"), x, y, colour)?;
            }
        }
        if let (Some(t), true) = (board.trial, board.trial != self.trial) {
            // Answers of another trial than the one the camera is in (a final after the press).
            text(
                c,
                &format!("(trial {t})"),
                col(150),
                layout.answers.y + row_h,
                grey,
            )?;
        }

        draw_bar(c, layout, speed)?;
        draw_chart(c, layout.chart, &self.speeds)?;
        Ok(())
    }
}

/// The flow-speed bar: its frame, filled from the bottom.
fn draw_bar(c: &mut Mat, layout: &Layout, speed: Option<f64>) -> Result<(), DebugError> {
    let white = Scalar::new(255.0, 255.0, 255.0, 0.0);
    let bar = layout.bar;
    imgproc::rectangle(c, bar, white, 1, imgproc::LINE_8, 0)?;
    let rows = layout.bar_rows(speed.unwrap_or(0.0));
    if rows > 0 {
        let fill = Rect::new(
            bar.x + 1,
            bar.y + bar.height - 1 - rows,
            bar.width - 2,
            rows,
        );
        let [r, g, b] = BAR.map(f64::from);
        imgproc::rectangle(c, fill, Scalar::new(r, g, b, 0.0), -1, imgproc::LINE_8, 0)?;
    }

    Ok(())
}

/// The strip chart of recent flow speeds: the newest at the right edge, one step per image.
fn draw_chart(c: &mut Mat, chart: Rect, speeds: &VecDeque<f64>) -> Result<(), DebugError> {
    let n = speeds.len();
    if n >= 2 {
        let step = f64::from(chart.width - 2) / (HISTORY - 1) as f64;
        let x0 = f64::from(chart.x + chart.width - 1) - step * (n - 1) as f64;
        let bottom = f64::from(chart.y + chart.height - 2);
        let span = f64::from(chart.height - 4);
        let points: Vector<Point> = speeds
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let share = if s.is_finite() {
                    (s / FULL_SCALE).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                Point::new(
                    (x0 + step * i as f64).round() as i32,
                    (bottom - share * span).round() as i32,
                )
            })
            .collect();
        let [r, g, b] = BAR.map(f64::from);
        imgproc::polylines(
            c,
            &points,
            false,
            Scalar::new(r, g, b, 0.0),
            1,
            imgproc::LINE_8,
            0,
        )?;
    }
    Ok(())
}

/// Darkens the pixels of `r` (text stays readable on any image; the image shows through).
fn darken(c: &mut Mat, r: Rect) -> Result<(), DebugError> {
    let mut roi = c.roi_mut(r)?;
    let src = roi.try_clone()?;
    src.convert_to(&mut roi, -1, 0.35, 0.0)?;
    Ok(())
}

/// Writes `image` as tightly packed 8-bit RGB into `out` (width × height × 3 bytes), top row
/// first; rgb, bgr, rgba, bgra and mono images.
fn rgb_into(image: &Image, out: &mut [u8]) -> Result<(), ImageError> {
    let (w, h) = (image.width as usize, image.height as usize);
    let order: [usize; 3] = match image.code {
        PixelCode::RGB | PixelCode::RGBA => [0, 1, 2],
        PixelCode::BGR | PixelCode::BGRA => [2, 1, 0],
        PixelCode::MONO => [0, 0, 0],
        other => return Err(ImageError::Unsupported(other)),
    };
    let depth = image.depth;
    if image.code.depth() != Some(depth) || out.len() != w * h * 3 {
        return Err(ImageError::Unsupported(image.code));
    }
    for (y, dst) in out.chunks_exact_mut(w * 3).take(h).enumerate() {
        let src = if image.bottom_up {
            image.row(h - 1 - y)
        } else {
            image.row(y)
        };
        if order == [0, 1, 2] && depth == 3 {
            dst.copy_from_slice(src);
            continue;
        }
        for (d, p) in dst.chunks_exact_mut(3).zip(src.chunks_exact(depth)) {
            d[0] = p[order[0]];
            d[1] = p[order[1]];
            d[2] = p[order[2]];
        }
    }
    Ok(())
}

/// What `careful serve --help` says of the port.
pub fn help_text() -> String {
    "NAME/debug/image:o (for yarpview; proto/debug-image.md): the camera image as the flow used \
     it (at the flow's size), the moving pixels tinted, the flow speed as a bar and a 5 s chart, \
     the trial and its phase, P(careful) and P(heavy) per source (e early, F final); RGB, the \
     input image's envelope; drawn only while a reader is connected."
        .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::answers::Task;

    fn answer(trial: u32, source: AnswerSource, stage: Stage, p: [Option<f64>; 2]) -> Answer {
        Answer::sample(trial, source, stage, p)
    }

    /// A grey gradient, so every pixel differs from its neighbours' colour and from the tint.
    fn gradient(w: u32, h: u32) -> Image {
        let mut img = Image::new(PixelCode::RGB, w, h).unwrap();
        for y in 0..h as usize {
            let row = img.row_mut(y);
            for x in 0..w as usize {
                let g = ((x + y) % 200) as u8 + 20;
                row[x * 3..x * 3 + 3].copy_from_slice(&[g, g, g]);
            }
        }
        img
    }

    /// A flow field of `w` × `h` moving by (2, 0) px inside `moving`, still elsewhere.
    fn field(w: i32, h: i32, moving: Rect) -> Mat {
        let mut f = Mat::new_rows_cols_with_default(h, w, opencv::core::CV_32FC2, Scalar::all(0.0))
            .unwrap();
        for y in moving.y..moving.y + moving.height {
            for x in moving.x..moving.x + moving.width {
                *f.at_2d_mut::<Vec2f>(y, x).unwrap() = Vec2f::from([2.0, 0.0]);
            }
        }
        f
    }

    fn px(img: &Image, x: i32, y: i32) -> [u8; 3] {
        let r = img.row(y as usize);
        let i = x as usize * 3;
        [r[i], r[i + 1], r[i + 2]]
    }

    #[test]
    fn the_board_keeps_the_newest_answers_of_the_newest_trial_with_their_marks() {
        let mut b = Board::default();
        assert!(b.on_answer(&answer(
            0,
            AnswerSource::Mocap,
            Stage::Partial,
            [Some(0.6), Some(0.2)]
        )));
        let mut early = answer(0, AnswerSource::Mocap, Stage::Early, [Some(0.9), Some(0.8)]);
        early.task = Some(Task::Careful);
        b.on_answer(&early);
        assert_eq!(
            b.cells[0],
            [
                Cell {
                    p: Some(0.9),
                    early: true,
                    last: false
                },
                // The early answer was for carefulness: P(heavy) stays.
                Cell {
                    p: Some(0.2),
                    early: false,
                    last: false
                }
            ]
        );
        b.on_answer(&answer(
            0,
            AnswerSource::Mocap,
            Stage::Final,
            [Some(0.7), Some(0.1)],
        ));
        assert!(b.cells[0].iter().all(|c| c.last));
        assert!(b.cells[0][0].early && !b.cells[0][1].early);
        b.on_answer(&answer(0, AnswerSource::Flow, Stage::Skipped, [None, None]));
        assert_eq!(b.skipped, [false, true, false]);
        // The next trial starts clean; a late answer of the one before is not shown.
        b.on_answer(&answer(
            1,
            AnswerSource::Fused,
            Stage::Partial,
            [Some(0.4), None],
        ));
        assert_eq!(b.trial, Some(1));
        assert!(!b.on_answer(&answer(
            0,
            AnswerSource::Flow,
            Stage::Final,
            [Some(0.3), Some(0.3)]
        )));
        assert_eq!(b.cells[0], [Cell::default(); 2]);
        assert_eq!(b.cells[2][0].p, Some(0.4));
        assert_eq!(b.skipped, [false; 3]);
    }

    #[test]
    fn moving_pixels_are_tinted_and_the_rest_of_the_image_is_untouched() {
        let img = gradient(320, 240);
        let moving = Rect::new(100, 100, 40, 30);
        let mut view = DebugView::new(None, 0.5);
        let out = view
            .render(&img, &field(320, 240, moving), &Board::default())
            .unwrap();
        assert_eq!(
            (out.width, out.height, out.code),
            (320, 240, PixelCode::RGB)
        );
        let l = Layout::of(320, 240);
        let drawn = |x: i32, y: i32| {
            [l.header, l.answers, l.bar, l.chart]
                .iter()
                .any(|r| r.contains(Point::new(x, y)))
        };
        for y in 0..240 {
            for x in 0..320 {
                let (a, b) = (px(&img, x, y), px(&out, x, y));
                if moving.contains(Point::new(x, y)) {
                    // Half the image, half the tint.
                    for c in 0..3 {
                        let want = (f64::from(a[c]) + f64::from(TINT[c])) / 2.0;
                        assert!(
                            (f64::from(b[c]) - want).abs() <= 1.0,
                            "{x},{y}: {a:?} {b:?}"
                        );
                    }
                } else if !drawn(x, y) {
                    assert_eq!(a, b, "{x},{y}");
                }
            }
        }
    }

    #[test]
    fn the_bar_fills_with_the_flow_speed_and_the_chart_draws_its_history() {
        let img = gradient(320, 240);
        let still = field(320, 240, Rect::new(0, 0, 0, 0));
        let mut view = DebugView::new(Some(17), 0.5);
        let l = Layout::of(320, 240);
        let filled = |out: &Image| {
            (l.bar.y + 1..l.bar.y + l.bar.height - 1)
                .filter(|&y| px(out, l.bar.x + l.bar.width / 2, y) == BAR)
                .count() as i32
        };
        let chart_lit = |out: &Image| {
            (l.chart.y..l.chart.y + l.chart.height)
                .flat_map(|y| (l.chart.x..l.chart.x + l.chart.width).map(move |x| (x, y)))
                .filter(|&(x, y)| px(out, x, y) == BAR)
                .count()
        };
        view.on_flow(0.0);
        let rest = view.render(&img, &still, &Board::default()).unwrap();
        assert_eq!(filled(&rest), 0);
        let mut seen = Vec::new();
        for s in [1.0, 2.0, 3.0, 9.0] {
            view.on_flow(s);
            let out = view.render(&img, &still, &Board::default()).unwrap();
            assert_eq!(filled(&out), l.bar_rows(s), "speed {s}");
            seen.push(filled(&out));
            assert!(chart_lit(&out) > 0);
        }
        // Faster fills more, up to the whole bar.
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
        assert_eq!(*seen.last().unwrap(), l.bar.height - 2);
    }

    #[test]
    fn the_trial_line_follows_the_camera_paths_events() {
        let mut view = DebugView::new(Some(17), 0.5);
        assert_eq!(view.header_text(), "no trial yet");
        let ev = |event| PathEvent {
            run: 1,
            arrival: 0.0,
            event,
        };
        view.on_event(&ev(Event::TrialStarted {
            trial: 2,
            key_press: 1.0,
        }));
        assert_eq!(
            view.header_text(),
            "trial 2 (protocol 19): waiting for the transport"
        );
        view.on_event(&ev(Event::TransportStarted {
            trial: 2,
            start: 1.5,
            at: 1.6,
        }));
        assert_eq!(view.header_text(), "trial 2 (protocol 19): TRANSPORT");
        // A new run starts over.
        view.on_event(&PathEvent {
            run: 2,
            arrival: 0.0,
            event: Event::TrialStarted {
                trial: 0,
                key_press: 0.0,
            },
        });
        assert_eq!(
            view.header_text(),
            "trial 0 (protocol 17): waiting for the transport"
        );
    }

    #[test]
    fn a_larger_image_is_brought_to_the_flows_size_and_bgr_and_mono_are_shown_as_rgb() {
        let mut view = DebugView::new(None, 0.5);
        let still = field(320, 240, Rect::new(0, 0, 0, 0));
        let big = gradient(640, 480);
        let out = view.render(&big, &still, &Board::default()).unwrap();
        assert_eq!((out.width, out.height), (320, 240));
        // A blue BGR image is blue in the RGB output, outside the drawn parts.
        let mut bgr = Image::new(PixelCode::BGR, 320, 240).unwrap();
        for y in 0..240 {
            for p in bgr.row_mut(y).chunks_exact_mut(3) {
                p.copy_from_slice(&[200, 10, 20]);
            }
        }
        let out = view.render(&bgr, &still, &Board::default()).unwrap();
        assert_eq!(px(&out, 160, 150), [20, 10, 200]);
        let mono = Image::from_packed(PixelCode::MONO, 320, 240, &[77; 320 * 240]).unwrap();
        let out = view.render(&mono, &still, &Board::default()).unwrap();
        assert_eq!(px(&out, 160, 150), [77, 77, 77]);
        let float = Image::new(PixelCode::MONO_FLOAT, 4, 4).unwrap();
        assert!(view.render(&float, &still, &Board::default()).is_err());
    }
}

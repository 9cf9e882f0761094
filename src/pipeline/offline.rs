//! The paper's whole-trial rule on what a path recorded of a trial ([`Recording`]): the offline
//! transport bounds, for evaluation, plots and the dataset builder's default.
//!
//! - **MoCap**: the hand marker (of 1–4) seen in most frames of the trial, occlusion gaps filled
//!   linearly (edges held), each coordinate through a zero-phase 2nd-order 10 Hz Butterworth
//!   low-pass, speed by backward difference at the nominal rate, then
//!   [`crate::segment::segment_offline`]'s filter and three-bout rule.
//! - **Flow**: the per-pair mean flow the live path computed (Farneback is not run twice), low-passed
//!   forward and backward at 4 Hz, its norm into the same rule with the flow's parameters.
//!
//! A trial whose recording does not cover it (the stream starts late, ends early, or has a hole)
//! is refused with the reason, never guessed.

use super::{FeatureFrame, Recording, Source};
use crate::dsp::{butter_lowpass, sosfiltfilt, DspError};
use crate::flow::FlowParams;
use crate::kinematics::velocities;
use crate::mocap::{fill_track_linear, EdgeGaps, MocapError};
use crate::segment::offline::{check_samples, filter_and_segment};
use crate::segment::{OfflineParams, Segmentation, Unsegmentable};

/// Everything the offline rule runs with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfflineRule {
    /// The rule for MoCap speed.
    pub mocap: OfflineParams,
    /// The rule for flow speed.
    pub flow: OfflineParams,
    /// Order of the zero-phase position low-pass.
    pub position_order: usize,
    /// Its cut-off, Hz (the method's 10 Hz).
    pub position_cutoff_hz: f64,
    /// Nominal MoCap rate, Hz (speed by difference at this rate).
    pub mocap_rate_hz: f64,
    /// The flow stage's parameters (for its low-pass).
    pub flow_stage: FlowParams,
    /// A stream whose first (last) sample is more than this after (before) the trial's start
    /// (end) does not cover the trial, seconds.
    pub cut_tolerance_s: f64,
}

impl Default for OfflineRule {
    fn default() -> Self {
        OfflineRule {
            mocap: OfflineParams::default(),
            // Gaps of the camera measured in frames of its nominal 22 Hz.
            flow: OfflineParams {
                nominal_step_s: 1.0 / crate::experiment::ports::CAMERA_RATE_HZ,
                ..OfflineParams::default()
            },
            position_order: 2,
            position_cutoff_hz: 10.0,
            mocap_rate_hz: crate::experiment::ports::MOCAP_RATE_HZ,
            flow_stage: FlowParams::default(),
            cut_tolerance_s: 0.1,
        }
    }
}

/// Why the offline rule did not segment a trial.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// The stream has no sample in the trial.
    #[error("no {0} samples between the key presses")]
    NoSamples(Source),
    /// The stream starts after the trial's start or ends before its end.
    #[error(
        "{stream} data cut: covers {first:.3} .. {last:.3} s of the trial's 0 .. {length:.3} s"
    )]
    Cut {
        /// Which stream.
        stream: Source,
        /// First sample, seconds after the key press.
        first: f64,
        /// Last sample, seconds after the key press.
        last: f64,
        /// Trial length, seconds.
        length: f64,
    },
    /// Samples missing inside the trial (a hole in the stream).
    #[error("{stream} samples: {why}")]
    Sampling {
        /// Which stream.
        stream: Source,
        /// What is wrong with the sample times.
        why: Unsegmentable,
    },
    /// None of the hand markers 1–4 is seen in the trial.
    #[error("no hand marker (1-4) seen in the trial")]
    NoHandMarker,
    /// Gap filling failed.
    #[error("gap filling: {0}")]
    Fill(#[from] MocapError),
    /// A filter could not be designed or run.
    #[error("filter: {0}")]
    Filter(#[from] DspError),
    /// The trial was longer than the path records.
    #[error("trial longer than the recording bound: {0} samples not recorded")]
    Truncated(usize),
    /// No key press ends the trial.
    #[error("no key press ends the trial")]
    NoEndKey,
    /// The session has fewer key presses than trials: none starts this one.
    #[error("no key press starts the trial")]
    NoKeyPress,
    /// The rule itself refused the trial.
    #[error("offline: {0}")]
    Rule(#[from] Unsegmentable),
}

/// The offline result for one source of one trial: what the rule saw and what it found.
#[derive(Debug, Clone, PartialEq)]
pub struct OfflineSegmentation {
    /// Times of the speed samples, seconds (session clock).
    pub t: Vec<f64>,
    /// The speed given to the rule (mm/s or px/frame).
    pub speed: Vec<f64>,
    /// That speed through the rule's zero-phase low-pass.
    pub filtered: Vec<f64>,
    /// The phases, or why the rule refused the trial.
    pub segmentation: Result<Segmentation, Unsegmentable>,
    /// The hand marker used (0-based), MoCap only.
    pub marker: Option<usize>,
}

fn check_cover(
    source: Source,
    t: &[f64],
    from: f64,
    to: f64,
    tolerance: f64,
    params: &OfflineParams,
) -> Result<(), Refusal> {
    let (Some(&first), Some(&last)) = (t.first(), t.last()) else {
        return Err(Refusal::NoSamples(source));
    };
    if first - from > tolerance || to - last > tolerance {
        return Err(Refusal::Cut {
            stream: source,
            first: first - from,
            last: last - from,
            length: to - from,
        });
    }
    check_samples(t, &vec![0.0; t.len()], params).map_err(|why| Refusal::Sampling {
        stream: source,
        why,
    })?;
    Ok(())
}

/// The hand marker (0-based, of 1–4) seen in most frames; ties to the lower number.
pub fn most_visible_marker(hand: &[[Option<[f64; 3]>; 4]]) -> Option<usize> {
    let mut best: Option<(usize, usize)> = None;
    for m in 0..4 {
        let seen = hand.iter().filter(|h| h[m].is_some()).count();
        if seen > 0 && best.is_none_or(|(_, b)| seen > b) {
            best = Some((m, seen));
        }
    }
    best.map(|(m, _)| m)
}

fn segment(
    t: Vec<f64>,
    speed: Vec<f64>,
    params: &OfflineParams,
    marker: Option<usize>,
) -> OfflineSegmentation {
    let (filtered, segmentation) = filter_and_segment(&t, &speed, params);
    OfflineSegmentation {
        t,
        speed,
        filtered,
        segmentation,
        marker,
    }
}

/// The MoCap trial `[key_press, next_key_press)` through the offline rule.
pub fn mocap_offline(
    rec: &Recording,
    key_press: f64,
    next_key_press: Option<f64>,
    rule: &OfflineRule,
) -> Result<OfflineSegmentation, Refusal> {
    let end = next_key_press.ok_or(Refusal::NoEndKey)?;
    if rec.truncated > 0 {
        return Err(Refusal::Truncated(rec.truncated));
    }
    check_cover(
        Source::Mocap,
        &rec.t,
        key_press,
        end,
        rule.cut_tolerance_s,
        &rule.mocap,
    )?;
    let marker = most_visible_marker(&rec.hand).ok_or(Refusal::NoHandMarker)?;
    let track: Vec<[f64; 3]> = rec
        .hand
        .iter()
        .map(|h| h[marker].unwrap_or([f64::NAN; 3]))
        .collect();
    let filled = fill_track_linear(&rec.t, &track, EdgeGaps::HoldNearest)?;
    let sos = butter_lowpass(
        rule.position_order,
        rule.position_cutoff_hz,
        rule.mocap_rate_hz,
    )?;
    let needed = sos.default_padlen() + 1;
    if filled.len() < needed {
        return Err(Unsegmentable::TooShort {
            samples: filled.len(),
            needed,
        }
        .into());
    }
    let mut cols = Vec::with_capacity(3);
    for d in 0..3 {
        let x: Vec<f64> = filled.iter().map(|p| p[d]).collect();
        cols.push(sosfiltfilt(&sos, &x)?);
    }
    let positions: Vec<[f64; 3]> = (0..filled.len())
        .map(|i| [cols[0][i], cols[1][i], cols[2][i]])
        .collect();
    let speed = velocities(&positions, 1.0 / rule.mocap_rate_hz)
        .iter()
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .collect();
    Ok(segment(
        rec.t[1..].to_vec(),
        speed,
        &rule.mocap,
        Some(marker),
    ))
}

/// The camera trial `[key_press, next_key_press)` through the offline rule.
pub fn flow_offline(
    rec: &Recording,
    key_press: f64,
    next_key_press: Option<f64>,
    rule: &OfflineRule,
) -> Result<OfflineSegmentation, Refusal> {
    let end = next_key_press.ok_or(Refusal::NoEndKey)?;
    if rec.truncated > 0 {
        return Err(Refusal::Truncated(rec.truncated));
    }
    check_cover(
        Source::Flow,
        &rec.t,
        key_press,
        end,
        rule.cut_tolerance_s,
        &rule.flow,
    )?;
    let f = &rule.flow_stage;
    let sos = butter_lowpass(f.lowpass_order, f.lowpass_cutoff_hz, f.frame_rate_hz)?;
    let needed = sos.default_padlen() + 1;
    if rec.raw_flow.len() < needed {
        return Err(Unsegmentable::TooShort {
            samples: rec.raw_flow.len(),
            needed,
        }
        .into());
    }
    let u: Vec<f64> = rec.raw_flow.iter().map(|f| f.0).collect();
    let v: Vec<f64> = rec.raw_flow.iter().map(|f| f.1).collect();
    let (u, v) = (sosfiltfilt(&sos, &u)?, sosfiltfilt(&sos, &v)?);
    let speed = u.iter().zip(&v).map(|(a, b)| a.hypot(*b)).collect();
    Ok(segment(rec.flow_t.clone(), speed, &rule.flow, None))
}

/// The recorded feature frames inside `[start, end]`, and how many grid points there have none
/// (`grid_points`: how many frames the interval should hold; 0 = count nothing missing).
pub fn frames_within(
    frames: &[FeatureFrame],
    start: f64,
    end: f64,
    grid_points: usize,
) -> (Vec<FeatureFrame>, usize) {
    let lo = frames.partition_point(|f| f.t < start);
    let hi = frames.partition_point(|f| f.t <= end);
    let inside = frames[lo..hi.max(lo)].to_vec();
    let missing = grid_points.saturating_sub(inside.len());
    (inside, missing)
}

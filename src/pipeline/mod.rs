//! The method's one path from samples to transports, sans-IO: the same code serves the live
//! service, the demo, replayed recordings, `careful segment-report` and the dataset builder.
//!
//! Input is what the aligner ([`crate::align`]) releases, in envelope-time order: key presses
//! and, per path, Optotrak frames ([`MocapPath`]) or camera images ([`CameraPath`]). Output is a
//! stream of typed [`Event`]s:
//!
//! ```text
//! key press ──► TrialStarted
//!               TransportStarted   the detector saw the hand leave the grasp pause
//!               Frame …            one 22 Hz feature frame of the transport so far (the backlog
//!                                  since the dated start first, then each new one)
//!               TransportEnded     bounds re-dated with the known peak, and the frames inside them
//! next press ──► TrialEnded        with the transport, or skipped with a reason
//! ```
//!
//! The two paths share the trial and transport logic ([`trial`], `transport`); they differ in
//! how samples become a speed and feature frames:
//!
//! - **MoCap** ([`mocap`]): the trial's hand marker (chosen causally at the key press), the
//!   online gap rule, a causal 2nd-order 10 Hz low-pass per coordinate, speed by difference at
//!   the nominal rate into the detector; positions interpolated onto a 22 Hz grid anchored at the
//!   key press give the models' velocity and features ([`grid`]).
//! - **Camera** ([`camera`]): Farneback flow, moving-pixel threshold, mean flow, causal 4 Hz
//!   low-pass; its norm into the detector, V = (u, v, Δt) into the features, one frame per image.
//!
//! Features always come from this causal chain, online and offline alike, so a model is trained
//! on exactly the numbers it sees live. What differs offline is only where the transport is cut:
//! [`offline`] applies the paper's whole-trial rule to what a path recorded of the trial
//! ([`Recording`]), where the live detector's bounds are the online alternative.

pub mod aligned;
pub mod camera;
pub mod camera_match;
pub mod grid;
pub mod hand;
pub mod mocap;
pub mod offline;
mod transport;
pub mod trial;

pub use aligned::{AlignParams, AlignedPath, PathEvent};
pub use camera::{CameraParams, CameraPath, Seen};
pub use mocap::{MocapParams, MocapPath};
pub use trial::{HandMarkerChoice, TrialTracker};

use crate::kinematics::Features;
use serde::Serialize;
use std::fmt;

/// The two sources a transport is seen by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The Optotrak hand marker.
    Mocap,
    /// The optical flow of the robot's camera.
    Flow,
}

impl Source {
    /// Both sources.
    pub const ALL: [Source; 2] = [Source::Mocap, Source::Flow];

    /// The name used in messages, files and model cards (`mocap`, `flow`).
    pub fn name(self) -> &'static str {
        match self {
            Source::Mocap => "mocap",
            Source::Flow => "flow",
        }
    }

    /// The input stream it comes from, as people name it (`MoCap`, `camera`).
    pub fn stream_name(self) -> &'static str {
        match self {
            Source::Mocap => "MoCap",
            Source::Flow => "camera",
        }
    }
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One 22 Hz frame of the four motion features.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureFrame {
    /// The frame's time, seconds (session clock).
    pub t: f64,
    /// Speed, curvature, radius of curvature, angular velocity.
    pub features: Features,
}

/// A transport as a path found it online.
#[derive(Debug, Clone, PartialEq)]
pub struct Transport {
    /// Start, re-dated with the transport peak known, seconds.
    pub start: f64,
    /// End, seconds.
    pub end: f64,
    /// The start as first announced, seconds.
    pub announced_start: f64,
    /// Time of the sample at which the start was announced.
    pub start_announced_at: f64,
    /// Time of the sample at which the end was announced.
    pub end_announced_at: f64,
    /// The transport's peak speed (the path's speed unit).
    pub peak: f64,
    /// The feature frames inside `[start, end]`, in time order.
    pub frames: Vec<FeatureFrame>,
    /// Grid points inside `[start, end]` without a frame (the hand marker lost for longer than
    /// the gap rule bridges); the models cannot take such a transport.
    pub missing_frames: usize,
}

/// Why a trial ended without a transport.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SkipReason {
    /// No sample of the path's stream arrived during the trial.
    #[error("no {0} samples during the trial")]
    NoSamples(Source),
    /// The service was told the stream went silent during the trial.
    #[error("the {0} stream was absent during the trial")]
    StreamAbsent(Source),
    /// The detector never saw a reach (the hand stayed at rest).
    #[error("no movement: the hand never left rest")]
    NoReach,
    /// A reach but no transport start.
    #[error("a reach but no transport")]
    NoTransportStart,
    /// The transport started but the trial ended before it did.
    #[error("the transport had not ended when the trial did")]
    TransportNotEnded,
    /// The input ended before the trial's closing key press.
    #[error("the input ended during the trial")]
    InputEnded,
    /// The stream was declared absent while the transport went on: the trial ends for this
    /// source at once.
    #[error("the {} stream went absent during the transport", .0.stream_name())]
    AbsentDuringTransport(Source),
    /// The run ended (a reset, or a new run began) before the trial was answered; the text says
    /// why.
    #[error("the run ended before the trial was answered: {0}")]
    RunEnded(String),
    /// The camera's images cannot be matched to the flow models' (another aspect ratio); the
    /// text says how ([`camera_match`]).
    #[error("camera not matched to the flow models: {0}")]
    CameraUnmatched(String),
}

/// How a trial ended.
#[derive(Debug, Clone, PartialEq)]
pub enum TrialOutcome {
    /// The transport was found.
    Transport(Transport),
    /// No transport, with the reason.
    Skipped(SkipReason),
}

/// What a path recorded of one trial, for the offline rule and for plots (only when asked:
/// [`MocapParams::record`], [`CameraParams::record`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    /// Sample times of the raw stream (frames or images), seconds.
    pub t: Vec<f64>,
    /// MoCap: the hand markers 1–4 per frame (`None` = not seen). Empty for the camera.
    pub hand: Vec<[Option<[f64; 3]>; 4]>,
    /// Camera: unfiltered mean flow (u, v) per frame pair, at `flow_t`. Empty for MoCap.
    pub raw_flow: Vec<(f64, f64)>,
    /// Camera: the times of `raw_flow` (the newer frame of each pair).
    pub flow_t: Vec<f64>,
    /// The speed the online detector saw, with its times (after the path's causal filters).
    pub online_speed: Vec<(f64, f64)>,
    /// Every feature frame of the trial (not only the transport's).
    pub frames: Vec<FeatureFrame>,
    /// Samples not recorded because the trial exceeded the recording's bound.
    pub truncated: usize,
    /// The hand marker the live path used (0-based), MoCap only.
    pub marker: Option<usize>,
}

/// What a path reports, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A key press started trial `trial` (0-based count of presses since the path began).
    TrialStarted {
        /// The trial's index.
        trial: u32,
        /// Time of the key press.
        key_press: f64,
    },
    /// The transport of the current trial began.
    TransportStarted {
        /// The trial's index.
        trial: u32,
        /// Where the detector dates the start, seconds.
        start: f64,
        /// Time of the sample at which it was announced.
        at: f64,
    },
    /// A feature frame of the ongoing transport.
    Frame {
        /// The trial's index.
        trial: u32,
        /// The frame.
        frame: FeatureFrame,
    },
    /// The transport of the current trial is over.
    TransportEnded {
        /// The trial's index.
        trial: u32,
        /// Its bounds and frames.
        transport: Transport,
    },
    /// The trial is over (the next key press, the end of the input, or its stream lost or its
    /// run ended: then at once, with the reason).
    TrialEnded {
        /// The trial's index.
        trial: u32,
        /// Time of the key press that started it.
        key_press: f64,
        /// Time of the press that ended it (`None`: the input ended, or the trial was ended
        /// early; the outcome says why).
        next_key_press: Option<f64>,
        /// The transport, or why there is none.
        outcome: TrialOutcome,
        /// What the path recorded, when recording.
        recording: Option<Box<Recording>>,
    },
}

/// Why a path could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// A filter could not be designed.
    #[error("filter: {0}")]
    Filter(#[from] crate::dsp::DspError),
    /// The detector refused its parameters.
    #[error("transport detector: {0}")]
    Detector(#[from] crate::segment::OnlineError),
    /// The flow stage refused its parameters.
    #[error("optical flow: {0}")]
    Flow(#[from] crate::flow::FlowError),
    /// Another parameter out of range.
    #[error("pipeline parameter {field}: {detail}")]
    Param {
        /// The field.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
}

/// Why a sample was refused (the path's state is unchanged; the next sample is welcome).
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// Its time does not follow the previous sample's.
    #[error("sample at {t} s does not follow the previous one at {previous} s")]
    TimeNotIncreasing {
        /// Its time.
        t: f64,
        /// The previous sample's.
        previous: f64,
    },
    /// Its time is not a number.
    #[error("sample time {0} is not finite")]
    BadTime(f64),
    /// The flow of an image could not be computed.
    #[error("optical flow: {0}")]
    Flow(#[from] crate::flow::FlowError),
}

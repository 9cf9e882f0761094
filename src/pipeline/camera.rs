//! The camera path, one image at a time: dense Farneback flow between consecutive frames, the
//! mean flow of the moving pixels, a causal 4 Hz low-pass ([`FlowStage`]); its norm into the
//! transport detector and V = (u, v, Δt) into the features, one frame per image.
//!
//! With [`CameraParams::camera`] (the flow cards' `input.camera`) images are first matched to
//! the camera the models were trained at ([`super::camera_match`]): resized, thinned to its
//! rate, or refused with the trials skipped.
//!
//! The flow stage runs across trials (a key press does not make the previous image useless);
//! the detector and the features start afresh at each press. The detector's bounds are
//! corrected for the flow low-pass's delay ([`OnlineParams::flow`]).

use super::camera_match::{match_size, Mismatch, RateMatch};
use super::transport::TrialTransport;
use super::trial::TrialTracker;
use super::{Event, FeatureFrame, InputError, SetupError, SkipReason, Source};
use crate::flow::{CameraFormat, FlowMethod, FlowParams, FlowSample, FlowStage};
use crate::kinematics::{flow_velocity, FeatureStream};
use crate::segment::OnlineParams;
use yarp_proto::image::Image;

/// Settings of the camera path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraParams {
    /// The flow stage.
    pub flow: FlowParams,
    /// The detector (flow speed in px/frame).
    pub detector: OnlineParams,
    /// Keep a [`super::Recording`] of every trial (for the offline rule and plots).
    pub record: bool,
    /// Most images recorded per trial (120 s at 22 Hz); past it they are counted, not kept.
    pub max_recorded_samples: usize,
    /// The camera the flow models were trained at (their cards' `input.camera`): images are
    /// brought to its size and rate; `None`: taken as they arrive.
    pub camera: Option<CameraFormat>,
}

impl Default for CameraParams {
    fn default() -> Self {
        CameraParams {
            flow: FlowParams::default(),
            detector: OnlineParams::flow(),
            record: false,
            max_recorded_samples: 2_640,
            camera: None,
        }
    }
}

impl CameraParams {
    /// The default camera path computing the flow `method` (`careful serve --flow`).
    pub fn with_flow(method: FlowMethod) -> CameraParams {
        let mut p = CameraParams::default();
        p.flow.method = method;
        p
    }
}

#[derive(Debug)]
struct CameraTrial {
    features: FeatureStream,
    common: TrialTransport,
}

/// The newest image the flow took, with its flow: what the service's debug image draws
/// ([`CameraPath::keep_seen`]).
#[derive(Debug, Clone)]
pub struct Seen {
    /// The image as it arrived (its pixels shared with the message, not copied).
    pub image: Image,
    /// Its time.
    pub t: f64,
    /// Its flow from the image before; the dense field is [`CameraPath::flow_field`].
    pub flow: FlowSample,
}

/// Follows the camera image by image (see the module docs).
pub struct CameraPath {
    params: CameraParams,
    stage: FlowStage,
    tracker: TrialTracker,
    trial: Option<CameraTrial>,
    rate: Option<RateMatch>,
    /// What could not be matched, each kind once, in the order noticed.
    mismatches: Vec<Mismatch>,
    /// The size of the last image, as it arrived.
    image_size: Option<(u32, u32)>,
    /// Whether to keep [`Seen`] (only while someone looks: it holds the image).
    keep_seen: bool,
    seen: Option<Seen>,
}

impl CameraPath {
    /// A path with the given settings.
    pub fn new(params: CameraParams) -> Result<CameraPath, SetupError> {
        crate::segment::OnlineDetector::new(params.detector)?;
        let mut flow = params.flow;
        if let Some(c) = params.camera {
            flow.size = Some((c.width, c.height));
        }
        Ok(CameraPath {
            stage: FlowStage::new(flow)?,
            params,
            tracker: TrialTracker::new(),
            trial: None,
            rate: params.camera.map(|c| RateMatch::new(c.rate_hz)),
            mismatches: Vec::new(),
            image_size: None,
            keep_seen: false,
            seen: None,
        })
    }

    /// Whether to keep the newest image the flow took ([`CameraPath::take_seen`]); off, nothing
    /// is kept (the image's pixels are not held past the call).
    pub fn keep_seen(&mut self, on: bool) {
        self.keep_seen = on;
        if !on {
            self.seen = None;
        }
    }

    /// The newest image the flow took since the last call, while [`CameraPath::keep_seen`] is on.
    pub fn take_seen(&mut self) -> Option<Seen> {
        self.seen.take()
    }

    /// The dense flow field of the newest image pair (CV_32FC2, px/frame, at the flow's size).
    pub fn flow_field(&self) -> &opencv::core::Mat {
        self.stage.field()
    }

    /// What about the camera could not be matched to the flow models', each kind once (the
    /// service warns once per entry).
    pub fn mismatches(&self) -> &[Mismatch] {
        &self.mismatches
    }

    /// The size of the last image as it arrived.
    pub fn image_size(&self) -> Option<(u32, u32)> {
        self.image_size
    }

    /// Images left out to bring a faster camera to the models' rate.
    pub fn thinned(&self) -> u64 {
        self.rate.as_ref().map_or(0, |r| r.thinned)
    }

    fn note(&mut self, m: Mismatch) {
        let same_kind = |a: &Mismatch| std::mem::discriminant(a) == std::mem::discriminant(&m);
        if !self.mismatches.iter().any(same_kind) {
            self.mismatches.push(m);
        }
    }

    /// Matches the image at `t` to the models' camera: whether the flow takes it. An image of
    /// another aspect ratio ends the current trial, skipped.
    fn matched(&mut self, t: f64, image: &Image, out: &mut Vec<Event>) -> bool {
        self.image_size = Some((image.width, image.height));
        let Some(card) = self.params.camera else {
            return true;
        };
        if let Err(m) = match_size((image.width, image.height), &card) {
            self.note(m);
            self.abandon(SkipReason::CameraUnmatched(m.to_string()), out);
            return false;
        }
        let Some(rate) = self.rate.as_mut() else {
            return true;
        };
        let take = rate.take(t);
        if let Some(m) = rate.slow() {
            self.note(m);
        }
        take
    }

    /// The settings in use.
    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    /// Whether the current trial's transport is under way.
    pub fn in_transport(&self) -> bool {
        self.trial.as_ref().is_some_and(|t| t.common.in_transport())
    }

    /// The current trial: (index, key press time).
    pub fn current_trial(&self) -> Option<(u32, f64)> {
        self.tracker.current()
    }

    /// A key press at `t`: ends the current trial, starts the next.
    pub fn key_press(&mut self, t: f64, out: &mut Vec<Event>) -> Result<(), SetupError> {
        self.end_trial(Some(t), out);
        let press = self.tracker.key_press(t);
        self.trial = Some(CameraTrial {
            features: FeatureStream::new(),
            common: TrialTransport::new(
                Source::Flow,
                press.started,
                t,
                self.params.detector,
                self.params.record,
            )?,
        });
        out.push(Event::TrialStarted {
            trial: press.started,
            key_press: t,
        });
        Ok(())
    }

    /// Forgets the previous image and its time, so images from an earlier time are taken again
    /// (a late key press applied at its stamp, [`super::aligned`]); the next image starts the flow.
    pub fn rewind(&mut self) {
        self.stage.reset();
        if let Some(r) = self.rate.as_mut() {
            r.reset();
        }
    }

    /// After [`CameraPath::rewind`], an image from before a late key press again: the flow
    /// stage takes it (previous image, low-pass state) and no trial sees it, so the first
    /// image after the press gets its flow and the filter is where it was the first time.
    pub fn prime(&mut self, t: f64, image: &Image) {
        if !self.matched(t, image, &mut Vec::new()) {
            return;
        }
        // An image the stage refused the first time is refused again; nothing else to do.
        let _ = self.stage.push(image, t);
    }

    /// The stream went silent during the current trial (told by the aligner). During a
    /// transport the trial ends at once, skipped ([`SkipReason::AbsentDuringTransport`]): what
    /// comes after a gap cannot answer it; before one, it ends as skipped only if no transport
    /// is found after the stream returns.
    pub fn mark_absent(&mut self, out: &mut Vec<Event>) {
        if self.in_transport() {
            self.abandon(SkipReason::AbsentDuringTransport(Source::Flow), out);
        } else if let Some(t) = self.trial.as_mut() {
            t.common.mark_absent();
        }
    }

    /// Ends the current trial now, for `reason`; the samples until the next key press belong
    /// to no trial.
    pub fn abandon(&mut self, reason: SkipReason, out: &mut Vec<Event>) {
        if let Some(trial) = self.trial.take() {
            out.push(trial.common.abandon(reason));
        }
    }

    /// Starts over as if just made, with the same settings.
    pub fn restart(&mut self) -> Result<(), SetupError> {
        let keep_seen = self.keep_seen;
        *self = Self::new(self.params)?;
        self.keep_seen = keep_seen;
        Ok(())
    }

    /// End of input: the current trial ends without a closing key press.
    pub fn finish(&mut self, out: &mut Vec<Event>) {
        self.end_trial(None, out);
        self.tracker.finish();
    }

    fn end_trial(&mut self, next_key_press: Option<f64>, out: &mut Vec<Event>) {
        if let Some(trial) = self.trial.take() {
            out.push(trial.common.finish(next_key_press));
        }
    }

    /// Takes the image taken at `t`; appends what it caused to `out`.
    pub fn image(&mut self, t: f64, image: &Image, out: &mut Vec<Event>) -> Result<(), InputError> {
        if !self.matched(t, image, out) {
            return Ok(());
        }
        let sample = self.stage.push(image, t).map_err(|e| match e {
            crate::flow::FlowError::BadTime { t, previous } if previous.is_finite() => {
                InputError::TimeNotIncreasing { t, previous }
            }
            crate::flow::FlowError::BadTime { t, .. } => InputError::BadTime(t),
            e => InputError::Flow(e),
        })?;
        if let (true, Some(flow)) = (self.keep_seen, sample) {
            self.seen = Some(Seen {
                image: image.clone(),
                t,
                flow,
            });
        }
        let Some(trial) = self.trial.as_mut() else {
            return Ok(());
        };
        trial.common.sample_seen();
        let max = self.params.max_recorded_samples;
        if let Some(r) = trial.common.recording.as_mut() {
            if r.t.len() < max {
                r.t.push(t);
                if let Some(s) = &sample {
                    r.flow_t.push(s.t);
                    r.raw_flow.push((s.raw.u, s.raw.v));
                }
            } else {
                r.truncated += 1;
            }
        }
        let Some(s) = sample else {
            return Ok(());
        };
        trial
            .common
            .speed(s.t, s.speed(), s.t, |_, _, _| 0, out)
            .map_err(|_| InputError::BadTime(s.t))?;
        let frame = FeatureFrame {
            t: s.t,
            features: trial.features.push(flow_velocity(s.u, s.v, s.dt)),
        };
        trial.common.frame(frame, out);
        Ok(())
    }
}

//! The camera path, one image at a time: dense Farneback flow between consecutive frames, the
//! mean flow of the moving pixels, a causal 4 Hz low-pass ([`FlowStage`]); its norm into the
//! transport detector and V = (u, v, Δt) into the features, one frame per image.
//!
//! The flow stage runs across trials (a key press does not make the previous image useless);
//! the detector and the features start afresh at each press. The detector's bounds are
//! corrected for the flow low-pass's delay ([`OnlineParams::flow`]).

use super::transport::TrialTransport;
use super::trial::TrialTracker;
use super::{Event, FeatureFrame, InputError, SetupError, SkipReason, Source};
use crate::flow::{FlowMethod, FlowParams, FlowStage};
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
}

impl Default for CameraParams {
    fn default() -> Self {
        CameraParams {
            flow: FlowParams::default(),
            detector: OnlineParams::flow(),
            record: false,
            max_recorded_samples: 2_640,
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

/// Follows the camera image by image (see the module docs).
pub struct CameraPath {
    params: CameraParams,
    stage: FlowStage,
    tracker: TrialTracker,
    trial: Option<CameraTrial>,
}

impl CameraPath {
    /// A path with the given settings.
    pub fn new(params: CameraParams) -> Result<CameraPath, SetupError> {
        crate::segment::OnlineDetector::new(params.detector)?;
        Ok(CameraPath {
            stage: FlowStage::new(params.flow)?,
            params,
            tracker: TrialTracker::new(),
            trial: None,
        })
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
    }

    /// After [`CameraPath::rewind`], an image from before a late key press again: the flow
    /// stage takes it (previous image, low-pass state) and no trial sees it, so the first
    /// image after the press gets its flow and the filter is where it was the first time.
    pub fn prime(&mut self, t: f64, image: &Image) {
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
        *self = Self::new(self.params)?;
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
        let sample = self.stage.push(image, t).map_err(|e| match e {
            crate::flow::FlowError::BadTime { t, previous } if previous.is_finite() => {
                InputError::TimeNotIncreasing { t, previous }
            }
            crate::flow::FlowError::BadTime { t, .. } => InputError::BadTime(t),
            e => InputError::Flow(e),
        })?;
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

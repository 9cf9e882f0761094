//! The MoCap path, one Optotrak frame at a time: the trial's hand marker, the causal gap rule, a
//! 10 Hz position low-pass, speed into the transport detector, and 22 Hz feature frames.
//!
//! - The hand markers are ranked at the key press by their visibility in the frames before it
//!   ([`HandMarkerChoice`]); the best is the trial's hand marker.
//! - Each of markers 1–4 goes through the online gap rule ([`crate::mocap::OnlineGapFiller`]:
//!   occlusions up to `max_gap_s` bridged with the offline linear fill's values, nothing invented
//!   past that) and a causal Butterworth low-pass per coordinate (2nd order, 10 Hz: the method's
//!   filter, run causally); the hand track follows the best-ranked marker that has a
//!   displacement, so one hidden marker does not break the trial ([`super::hand`]).
//! - Speed = |Δposition| / Δt with Δt a whole number of nominal frame intervals (the Optotrak is
//!   clocked in hardware; the envelope stamps carry the sender's jitter, not the acquisition's).
//! - The detector's `upstream_delay_s` is the position low-pass's DC group delay, so its bounds
//!   sit where the unfiltered speed crosses the level.
//! - Feature frames on the 22 Hz grid anchored at the key press ([`super::grid`]).

use super::grid::FrameGrid;
use super::hand::{HandSample, HandStep, HandTrack};
use super::transport::TrialTransport;
use super::trial::{HandMarkerChoice, TrialTracker};
use super::{Event, FeatureFrame, InputError, SetupError, SkipReason, Source};
use crate::dsp::{butter_lowpass, Sos};
use crate::experiment::markers::HAND_MARKERS;
use crate::experiment::ports::{CAMERA_RATE_HZ, MOCAP_RATE_HZ};
use crate::mocap::MarkerFrame;
use crate::segment::online::dc_group_delay_samples;
use crate::segment::OnlineParams;

/// Longest occlusion of a hand marker the MoCap path bridges by interpolation, seconds.
///
/// Longer than the gap rule's 0.1 s default: with four markers fused, a bridged gap delays
/// answers only while every hand marker is hidden at once (deep in a shelf slot), and then
/// bridging half a second keeps the transport whole where the offline method would fill the
/// gap anyway; past it nothing is invented.
pub const HAND_MAX_GAP_S: f64 = 0.5;

/// Settings of the MoCap path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MocapParams {
    /// Frame rate of the Optotrak stream, Hz.
    pub rate_hz: f64,
    /// Longest occlusion bridged by interpolation, seconds.
    pub max_gap_s: f64,
    /// Order of the position low-pass (the method: 2).
    pub position_order: usize,
    /// Its cut-off, Hz (the method: 10).
    pub position_cutoff_hz: f64,
    /// Frames before a key press whose visibility chooses the trial's hand marker.
    pub choice_window: usize,
    /// The detector (speed in mm/s); its `sample_rate_hz` and `upstream_delay_s` are set from
    /// the stream and the position filter.
    pub detector: OnlineParams,
    /// Rate of the feature frames, Hz (the models': the camera's 22 Hz).
    pub frame_rate_hz: f64,
    /// Keep a [`super::Recording`] of every trial (for the offline rule and plots).
    pub record: bool,
    /// Most frames recorded per trial (120 s at 100 Hz); past it samples are counted, not kept.
    pub max_recorded_samples: usize,
}

impl Default for MocapParams {
    fn default() -> Self {
        MocapParams {
            rate_hz: MOCAP_RATE_HZ,
            max_gap_s: HAND_MAX_GAP_S,
            position_order: 2,
            position_cutoff_hz: 10.0,
            choice_window: 200,
            detector: OnlineParams::mocap_mm(),
            frame_rate_hz: CAMERA_RATE_HZ,
            record: false,
            max_recorded_samples: 12_000,
        }
    }
}

/// The current trial's MoCap state.
#[derive(Debug)]
struct MocapTrial {
    hand: HandTrack,
    grid: FrameGrid,
    common: TrialTransport,
}

/// Follows one person's hand frame by frame (see the module docs).
#[derive(Debug)]
pub struct MocapPath {
    params: MocapParams,
    sos: Sos,
    choice: HandMarkerChoice,
    tracker: TrialTracker,
    last_t: Option<f64>,
    trial: Option<MocapTrial>,
    released: Vec<HandSample>,
    frames: Vec<FeatureFrame>,
}

impl MocapPath {
    /// A path with the given settings.
    pub fn new(mut params: MocapParams) -> Result<MocapPath, SetupError> {
        for (field, v) in [
            ("rate_hz", params.rate_hz),
            ("frame_rate_hz", params.frame_rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SetupError::Param {
                    field,
                    detail: format!("{v} is not a positive rate"),
                });
            }
        }
        let sos = butter_lowpass(
            params.position_order,
            params.position_cutoff_hz,
            params.rate_hz,
        )?;
        params.detector.sample_rate_hz = params.rate_hz;
        params.detector.upstream_delay_s = dc_group_delay_samples(&sos) / params.rate_hz;
        crate::segment::OnlineDetector::new(params.detector)?;
        Ok(MocapPath {
            choice: HandMarkerChoice::new(params.choice_window),
            params,
            sos,
            tracker: TrialTracker::new(),
            last_t: None,
            trial: None,
            released: Vec::new(),
            frames: Vec::new(),
        })
    }

    /// The settings in use (with the detector's rate and delay filled in).
    pub fn params(&self) -> &MocapParams {
        &self.params
    }

    /// The current trial's hand marker (0-based), if a trial is on.
    pub fn marker(&self) -> Option<usize> {
        self.trial.as_ref().map(|t| t.hand.primary())
    }

    /// Whether the current trial's transport is under way.
    pub fn in_transport(&self) -> bool {
        self.trial.as_ref().is_some_and(|t| t.common.in_transport())
    }

    /// The current trial: (index, key press time).
    pub fn current_trial(&self) -> Option<(u32, f64)> {
        self.tracker.current()
    }

    /// A key press at `t`: ends the current trial, starts the next with the hand marker seen
    /// most in the frames before it.
    pub fn key_press(&mut self, t: f64, out: &mut Vec<Event>) -> Result<(), SetupError> {
        self.end_trial(Some(t), out);
        let press = self.tracker.key_press(t);
        let rank = self.choice.rank();
        let marker = rank[0];
        let mut common = TrialTransport::new(
            Source::Mocap,
            press.started,
            t,
            self.params.detector,
            self.params.record,
        )?;
        if let Some(r) = common.recording.as_mut() {
            r.marker = Some(marker);
        }
        self.trial = Some(MocapTrial {
            hand: HandTrack::new(rank, self.params.max_gap_s, &self.sos, self.params.rate_hz),
            grid: FrameGrid::new(t, self.params.frame_rate_hz, self.params.max_gap_s),
            common,
        });
        out.push(Event::TrialStarted {
            trial: press.started,
            key_press: t,
        });
        Ok(())
    }

    /// Forgets the last frame's time, so frames from an earlier time are taken again (a late key
    /// press applied at its stamp, [`super::aligned`]).
    pub fn rewind(&mut self) {
        self.last_t = None;
    }

    /// The stream went silent during the current trial (told by the aligner). During a
    /// transport the trial ends at once, skipped ([`SkipReason::AbsentDuringTransport`]): what
    /// comes after a gap cannot answer it; before one, it ends as skipped only if no transport
    /// is found after the stream returns.
    pub fn mark_absent(&mut self, out: &mut Vec<Event>) {
        if self.in_transport() {
            self.abandon(SkipReason::AbsentDuringTransport(Source::Mocap), out);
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
        let Some(mut trial) = self.trial.take() else {
            return;
        };
        // Held occluded samples are missing: the marker did not come back in this trial.
        self.released.clear();
        trial.hand.flush(&mut self.released);
        Self::take_samples(&mut trial, &self.released, &mut self.frames, out);
        out.push(trial.common.finish(next_key_press));
    }

    /// Takes the frame acquired at `t`; appends what it caused to `out` (usually nothing).
    pub fn frame(
        &mut self,
        t: f64,
        frame: &MarkerFrame,
        out: &mut Vec<Event>,
    ) -> Result<(), InputError> {
        if !t.is_finite() {
            return Err(InputError::BadTime(t));
        }
        if let Some(previous) = self.last_t {
            if t <= previous {
                return Err(InputError::TimeNotIncreasing { t, previous });
            }
        }
        self.last_t = Some(t);
        let hand: [Option<[f64; 3]>; 4] = HAND_MARKERS.map(|m| frame.position(m));
        self.choice.observe(hand.map(|p| p.is_some()));
        let Some(trial) = self.trial.as_mut() else {
            return Ok(());
        };
        trial.common.sample_seen();
        if let Some(r) = trial.common.recording.as_mut() {
            if r.t.len() < self.params.max_recorded_samples {
                r.t.push(t);
                r.hand.push(hand);
            } else {
                r.truncated += 1;
            }
        }
        self.released.clear();
        trial.hand.push(t, hand, &mut self.released);
        Self::take_samples(trial, &self.released, &mut self.frames, out);
        Ok(())
    }

    /// Hand samples into the grid (features) and the detector (speed).
    fn take_samples(
        trial: &mut MocapTrial,
        samples: &[HandSample],
        frames: &mut Vec<FeatureFrame>,
        out: &mut Vec<Event>,
    ) {
        let announce_at = samples.last().map_or(f64::NAN, |s| s.t);
        for s in samples {
            match s.step {
                HandStep::Hole => trial.grid.gap(),
                HandStep::Moved {
                    position, speed, ..
                } => {
                    // Frames first: a transport ending at this sample must find the frames
                    // before it.
                    frames.clear();
                    trial.grid.push(s.t, position, frames);
                    for f in frames.drain(..) {
                        trial.common.frame(f, out);
                    }
                    let grid = &trial.grid;
                    // Released times increase and speeds are finite: the detector cannot refuse.
                    let _ = trial.common.speed(
                        s.t,
                        speed,
                        announce_at,
                        |a, b, n| grid.points_within(a, b).saturating_sub(n),
                        out,
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::markers::MARKERS;
    use crate::mocap::Marker;

    fn frame_at(x: f64) -> MarkerFrame {
        MarkerFrame {
            markers: [Marker {
                xyz: [x, 0.0, 0.0],
                visible: true,
            }; MARKERS],
        }
    }

    /// A pick-and-place along x: rest, reach, pause, transport, pause, return, rest, with
    /// minimum-jerk bells; returns (t, x).
    fn trial_profile() -> Vec<(f64, f64)> {
        let bell = |t: f64, t0: f64, d: f64, dist: f64| {
            let s = ((t - t0) / d).clamp(0.0, 1.0);
            dist * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5))
        };
        (0..700)
            .map(|i| {
                let t = i as f64 / 100.0;
                let x =
                    bell(t, 0.5, 1.0, 300.0) + bell(t, 2.0, 1.5, 400.0) - bell(t, 4.0, 1.0, 700.0);
                (t, x)
            })
            .collect()
    }

    #[test]
    fn a_clean_trial_gives_one_transport_with_its_frames() {
        let mut path = MocapPath::new(MocapParams::default()).unwrap();
        let mut ev = Vec::new();
        path.key_press(0.0, &mut ev).unwrap();
        for (t, x) in trial_profile() {
            path.frame(t + 0.001, &frame_at(x), &mut ev).unwrap();
        }
        path.key_press(7.5, &mut ev).unwrap();
        let ends: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                Event::TransportEnded { transport, .. } => Some(transport.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(ends.len(), 1, "{ev:?}");
        let tr = &ends[0];
        // The transport bell runs 2.0 .. 3.5 s; a minimum-jerk speed is at 5 % of its peak
        // 5.93 % of the duration inside (0.089 s).
        assert!((tr.start - 2.089).abs() < 0.02, "start {}", tr.start);
        assert!((tr.end - 3.411).abs() < 0.02, "end {}", tr.end);
        assert_eq!(tr.missing_frames, 0);
        // 22 Hz frames inside the bounds, speeds up to the bell's peak (1.875 · 400 / 1.5).
        let n = tr.frames.len();
        assert!((n as f64 - (tr.end - tr.start) * 22.0).abs() <= 1.0, "{n}");
        let peak = tr
            .frames
            .iter()
            .map(|f| f.features.speed)
            .fold(0.0, f64::max);
        assert!((peak - 500.0).abs() < 25.0, "peak {peak}");
        // Frame events: every transport frame was emitted before the end.
        let emitted: Vec<f64> = ev
            .iter()
            .filter_map(|e| match e {
                Event::Frame { frame, .. } => Some(frame.t),
                _ => None,
            })
            .collect();
        for f in &tr.frames {
            assert!(emitted.contains(&f.t));
        }
        let ended = ev.iter().find_map(|e| match e {
            Event::TrialEnded {
                trial: 0,
                outcome,
                next_key_press,
                ..
            } => Some((outcome.clone(), *next_key_press)),
            _ => None,
        });
        assert_eq!(
            ended,
            Some((super::super::TrialOutcome::Transport(tr.clone()), Some(7.5)))
        );
        assert!(matches!(
            ev.last(),
            Some(Event::TrialStarted { trial: 1, .. })
        ));
    }

    #[test]
    fn a_trial_without_movement_is_skipped_with_the_reason() {
        let mut path = MocapPath::new(MocapParams::default()).unwrap();
        let mut ev = Vec::new();
        path.key_press(0.0, &mut ev).unwrap();
        for i in 0..300 {
            path.frame(i as f64 / 100.0, &frame_at(5.0), &mut ev)
                .unwrap();
        }
        path.finish(&mut ev);
        assert!(matches!(
            ev.last(),
            Some(Event::TrialEnded {
                outcome: super::super::TrialOutcome::Skipped(super::super::SkipReason::InputEnded),
                ..
            })
        ));
        let mut ev = Vec::new();
        path.key_press(10.0, &mut ev).unwrap();
        path.key_press(11.0, &mut ev).unwrap();
        assert!(ev.iter().any(|e| matches!(
            e,
            Event::TrialEnded {
                outcome: super::super::TrialOutcome::Skipped(super::super::SkipReason::NoSamples(
                    Source::Mocap
                )),
                ..
            }
        )));
    }

    #[test]
    fn a_frame_out_of_time_order_is_refused_and_changes_nothing() {
        let mut path = MocapPath::new(MocapParams::default()).unwrap();
        let mut ev = Vec::new();
        path.frame(1.0, &frame_at(0.0), &mut ev).unwrap();
        assert!(matches!(
            path.frame(1.0, &frame_at(0.0), &mut ev),
            Err(InputError::TimeNotIncreasing { .. })
        ));
        assert!(matches!(
            path.frame(f64::NAN, &frame_at(0.0), &mut ev),
            Err(InputError::BadTime(_))
        ));
        path.frame(1.01, &frame_at(0.0), &mut ev).unwrap();
        assert!(ev.is_empty());
    }
}

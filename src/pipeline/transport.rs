//! The part of a trial both paths share: the online detector on the path's speed, the trial's
//! feature frames, and the events they make.
//!
//! Frames are kept for the whole trial (bounded), because the detector dates the transport's
//! start before it can announce it (the speed must first clearly rise) and re-dates it at the
//! end: at the announcement the frames since the dated start are emitted at once, and the
//! transport's final frames are those inside the re-dated bounds.

use super::{Event, FeatureFrame, Recording, SkipReason, Source, Transport, TrialOutcome};
use crate::segment::{OnlineDetector, OnlineError, OnlineEvent, OnlineParams};

/// Most feature frames kept for one trial (93 s at 22 Hz); older ones are dropped past it.
pub const MAX_TRIAL_FRAMES: usize = 2048;

/// How far the detector got in the current trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Reached {
    Rest,
    Reach,
    Transport,
    Ended,
}

/// One trial's detector, frames and events.
#[derive(Debug)]
pub(crate) struct TrialTransport {
    source: Source,
    trial: u32,
    key_press: f64,
    detector: OnlineDetector,
    frames: Vec<FeatureFrame>,
    /// Frames emitted as `Frame` events so far (index into `frames`).
    emitted: usize,
    start: Option<(f64, f64)>,
    transport: Option<Transport>,
    reached: Reached,
    samples: usize,
    absent: bool,
    /// What the path records of the trial, when recording.
    pub(crate) recording: Option<Recording>,
}

impl TrialTransport {
    pub(crate) fn new(
        source: Source,
        trial: u32,
        key_press: f64,
        detector: OnlineParams,
        record: bool,
    ) -> Result<TrialTransport, OnlineError> {
        Ok(TrialTransport {
            source,
            trial,
            key_press,
            detector: OnlineDetector::new(detector)?,
            frames: Vec::new(),
            emitted: 0,
            start: None,
            transport: None,
            reached: Reached::Rest,
            samples: 0,
            absent: false,
            recording: record.then(Recording::default),
        })
    }

    /// A raw sample of the stream arrived (counts the trial as covered).
    pub(crate) fn sample_seen(&mut self) {
        self.samples += 1;
    }

    pub(crate) fn mark_absent(&mut self) {
        if self.reached < Reached::Ended {
            self.absent = true;
        }
    }

    pub(crate) fn in_transport(&self) -> bool {
        self.reached == Reached::Transport
    }

    /// One speed sample for the detector.
    pub(crate) fn speed(
        &mut self,
        t: f64,
        speed: f64,
        announce_at: f64,
        missing_in: impl Fn(f64, f64, usize) -> usize,
        out: &mut Vec<Event>,
    ) -> Result<(), OnlineError> {
        if let Some(r) = self.recording.as_mut() {
            r.online_speed.push((t, speed));
        }
        let Some(d) = self.detector.push(t, speed)? else {
            return Ok(());
        };
        let at = d.at.max(announce_at);
        match d.event {
            OnlineEvent::Reach { .. } => self.reached = self.reached.max(Reached::Reach),
            OnlineEvent::TransportStart { t: start } => {
                self.reached = Reached::Transport;
                self.start = Some((start, at));
                out.push(Event::TransportStarted {
                    trial: self.trial,
                    start,
                    at,
                });
                // The backlog since the dated start.
                self.emitted = self.frames.partition_point(|f| f.t < start);
                self.emit_frames(out);
            }
            OnlineEvent::TransportEnd {
                t: end,
                start,
                peak,
            } => {
                self.emit_frames(out);
                let (announced_start, start_announced_at) = self.start.unwrap_or((start, at));
                let lo = self.frames.partition_point(|f| f.t < start);
                let hi = self.frames.partition_point(|f| f.t <= end);
                let frames = self.frames[lo..hi].to_vec();
                let missing_frames = missing_in(start, end, frames.len());
                let transport = Transport {
                    start,
                    end,
                    announced_start,
                    start_announced_at,
                    end_announced_at: at,
                    peak,
                    frames,
                    missing_frames,
                };
                self.reached = Reached::Ended;
                out.push(Event::TransportEnded {
                    trial: self.trial,
                    transport: transport.clone(),
                });
                self.transport = Some(transport);
            }
        }
        Ok(())
    }

    /// One feature frame of the trial.
    pub(crate) fn frame(&mut self, frame: FeatureFrame, out: &mut Vec<Event>) {
        if let Some(r) = self.recording.as_mut() {
            if r.frames.len() < 4 * MAX_TRIAL_FRAMES {
                r.frames.push(frame);
            }
        }
        if self.frames.len() == MAX_TRIAL_FRAMES {
            let drop = MAX_TRIAL_FRAMES / 2;
            self.frames.drain(..drop);
            self.emitted = self.emitted.saturating_sub(drop);
        }
        self.frames.push(frame);
        if self.reached == Reached::Transport {
            self.emit_frames(out);
        }
    }

    fn emit_frames(&mut self, out: &mut Vec<Event>) {
        for f in &self.frames[self.emitted.min(self.frames.len())..] {
            out.push(Event::Frame {
                trial: self.trial,
                frame: *f,
            });
        }
        self.emitted = self.frames.len();
    }

    /// Ends the trial now, before its closing key press, for `reason` (the transport, when it
    /// was found already, stays the outcome: its final is on its way).
    pub(crate) fn abandon(self, reason: SkipReason) -> Event {
        let outcome = match self.transport {
            Some(t) => TrialOutcome::Transport(t),
            None => TrialOutcome::Skipped(reason),
        };
        Event::TrialEnded {
            trial: self.trial,
            key_press: self.key_press,
            next_key_press: None,
            outcome,
            recording: self.recording.map(Box::new),
        }
    }

    /// Ends the trial.
    pub(crate) fn finish(self, next_key_press: Option<f64>) -> Event {
        let outcome = match (self.transport, self.reached) {
            (Some(t), _) => TrialOutcome::Transport(t),
            (None, _) if self.samples == 0 => {
                TrialOutcome::Skipped(SkipReason::NoSamples(self.source))
            }
            (None, _) if self.absent => {
                TrialOutcome::Skipped(SkipReason::StreamAbsent(self.source))
            }
            (None, _) if next_key_press.is_none() => TrialOutcome::Skipped(SkipReason::InputEnded),
            (None, Reached::Rest) => TrialOutcome::Skipped(SkipReason::NoReach),
            (None, Reached::Reach) => TrialOutcome::Skipped(SkipReason::NoTransportStart),
            (None, _) => TrialOutcome::Skipped(SkipReason::TransportNotEnded),
        };
        Event::TrialEnded {
            trial: self.trial,
            key_press: self.key_press,
            next_key_press,
            outcome,
            recording: self.recording.map(Box::new),
        }
    }
}

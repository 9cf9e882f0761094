//! The live MoCap path of the method, one Optotrak frame at a time: hand marker, causal gap rule,
//! 10 Hz position low-pass, speed, online transport detector.
//!
//! Offline, the hand marker is the most visible of markers 1–4 over the whole trial; live the
//! trial is not over yet, so the marker is chosen at the key press from the frames of the
//! seconds before it (the hand at rest, about to move), and kept for the trial: switching
//! markers mid-movement would put a jump into the speed.

use super::online::{dc_group_delay_samples, Detection, OnlineDetector, OnlineError, OnlineParams};
use crate::dsp::{butter_lowpass, CausalFilter, DspError, Sos};
use crate::kinematics::VelocityStream;
use crate::mocap::{GapSample, MarkerFrame, OnlineGapFiller, TimedSample};
use std::collections::VecDeque;

/// Hand markers the method may choose from (markers 1–4, index 0–3).
pub const HAND_MARKERS: usize = 4;

/// Settings of the live MoCap path.
#[derive(Clone, Debug)]
pub struct LiveMocapParams {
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
    /// The detector; its `upstream_delay_s` is set from the position filter.
    pub detector: OnlineParams,
}

impl Default for LiveMocapParams {
    fn default() -> Self {
        LiveMocapParams {
            rate_hz: 100.0,
            max_gap_s: crate::mocap::DEFAULT_MAX_GAP_S,
            position_order: 2,
            position_cutoff_hz: 10.0,
            choice_window: 200,
            detector: OnlineParams::mocap_mm(),
        }
    }
}

/// Why the live path could not be set up or refused a frame.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The position filter could not be designed.
    #[error("position filter: {0}")]
    Filter(#[from] DspError),
    /// The detector refused its parameters or a sample.
    #[error("detector: {0}")]
    Detector(#[from] OnlineError),
    /// A frame whose time does not follow the previous one.
    #[error("frame at {t} s does not follow the previous one")]
    TimeNotIncreasing {
        /// Its time.
        t: f64,
    },
}

/// One trial's live state.
struct Trial {
    marker: usize,
    gap: OnlineGapFiller,
    filters: Option<[CausalFilter; 3]>,
    velocity: VelocityStream,
    previous_t: Option<f64>,
    detector: OnlineDetector,
}

/// Follows one person's hand frame by frame and announces transport start and end.
pub struct LiveMocap {
    params: LiveMocapParams,
    sos: Sos,
    visible: VecDeque<[bool; HAND_MARKERS]>,
    last_t: Option<f64>,
    trial: Option<Trial>,
    decided: Vec<TimedSample>,
}

impl LiveMocap {
    /// A live path with the given settings.
    pub fn new(mut params: LiveMocapParams) -> Result<LiveMocap, LiveError> {
        let sos = butter_lowpass(
            params.position_order,
            params.position_cutoff_hz,
            params.rate_hz,
        )?;
        params.detector.sample_rate_hz = params.rate_hz;
        params.detector.upstream_delay_s = dc_group_delay_samples(&sos) / params.rate_hz;
        OnlineDetector::new(params.detector)?;
        Ok(LiveMocap {
            params,
            sos,
            visible: VecDeque::new(),
            last_t: None,
            trial: None,
            decided: Vec::new(),
        })
    }

    /// A key press: a new trial starts, with the hand marker most visible over the last
    /// `choice_window` frames (ties to the lower number, marker 3 when nothing was seen yet).
    pub fn key_press(&mut self) -> Result<usize, LiveError> {
        let mut counts = [0usize; HAND_MARKERS];
        for v in &self.visible {
            for (c, &seen) in counts.iter_mut().zip(v) {
                *c += usize::from(seen);
            }
        }
        let marker = if counts.iter().all(|&c| c == 0) {
            2
        } else {
            (0..HAND_MARKERS)
                .max_by_key(|&m| (counts[m], std::cmp::Reverse(m)))
                .unwrap_or(2)
        };
        self.trial = Some(Trial {
            marker,
            gap: OnlineGapFiller::new(self.params.max_gap_s),
            filters: None,
            velocity: VelocityStream::new(),
            previous_t: None,
            detector: OnlineDetector::new(self.params.detector)?,
        });
        Ok(marker)
    }

    /// The current trial's hand marker (0-based), if a trial is on.
    pub fn marker(&self) -> Option<usize> {
        self.trial.as_ref().map(|t| t.marker)
    }

    /// Whether the current trial's transport is under way.
    pub fn in_transport(&self) -> bool {
        self.trial
            .as_ref()
            .is_some_and(|t| t.detector.in_transport())
    }

    /// Takes one frame; returns what the detector announced because of it (usually nothing).
    pub fn push(&mut self, t: f64, frame: &MarkerFrame) -> Result<Vec<Detection>, LiveError> {
        if self
            .last_t
            .is_some_and(|p| t.partial_cmp(&p) != Some(std::cmp::Ordering::Greater))
        {
            return Err(LiveError::TimeNotIncreasing { t });
        }
        self.last_t = Some(t);
        let seen: [bool; HAND_MARKERS] =
            std::array::from_fn(|m| frame.markers[m].position().is_some());
        self.visible.push_back(seen);
        while self.visible.len() > self.params.choice_window {
            self.visible.pop_front();
        }
        let mut events = Vec::new();
        let Some(trial) = self.trial.as_mut() else {
            return Ok(events);
        };
        self.decided.clear();
        trial
            .gap
            .push(t, frame.markers[trial.marker].position(), &mut self.decided)
            .map_err(|_| LiveError::TimeNotIncreasing { t })?;
        for s in &self.decided {
            let p = match s.sample {
                GapSample::Seen(p) | GapSample::Filled(p) => p,
                GapSample::Missing => {
                    // Nothing invented: the speed chain restarts when the marker is back.
                    trial.velocity.reset();
                    trial.previous_t = None;
                    trial.filters = None;
                    continue;
                }
            };
            let filters = trial
                .filters
                .get_or_insert_with(|| p.map(|x| CausalFilter::with_steady_state(&self.sos, x)));
            let q: [f64; 3] = std::array::from_fn(|d| filters[d].step(p[d]));
            let dt = trial.previous_t.map_or(1.0, |t0| s.t - t0);
            trial.previous_t = Some(s.t);
            if let Some(v) = trial.velocity.push(q, dt) {
                let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                if let Some(d) = trial.detector.push(s.t, speed)? {
                    events.push(d);
                }
            }
        }
        Ok(events)
    }
}

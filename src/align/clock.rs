//! Clock offsets of the input streams from their envelopes and arrivals, sans-IO.
//!
//! Alignment by envelope assumes every sender's clock agrees with ours (labs rely on NTP). YARP
//! 3.5 on Windows stamps with `high_resolution_clock`, whose epoch is arbitrary (yarp#3041), so
//! an Optotrak PC's stamps can be hours off; a clock 200 ms off shifts every MoCap frame against
//! the key presses. A [`ClockWatch`] estimates, per stream, how far its envelopes are from the
//! arrival clock, says when that is more than a bound, and gives the time to align an item by
//! when the service corrects for it. Times are passed in: no clock is read here.
//!
//! # The estimate
//! Each item gives one sample, `arrival − envelope` = the offset of our clock from the sender's,
//! plus the message's one-way delay (≥ 0). As Lab Streaming Layer does with its probes, the
//! sample with the smallest delay is kept: the estimate is the **smallest sample in the window**
//! (the last [`ClockConfig::max_samples`] samples that arrived within
//! [`ClockConfig::window_s`] of the newest). It is above the true offset by exactly the
//! smallest delay in the window, which one-way samples cannot see (no round trip here): on
//! loopback or a LAN that is well under a millisecond, and what the aligner compares is the
//! streams' offsets against each other, where the common part of the delays cancels.
//!
//! The **uncertainty** reported is the spread of the near-minimal samples: the
//! `(⌈n/10⌉+1)`-th smallest sample minus the smallest (the fastest tenth of the window, at least
//! the two fastest samples), i.e. how closely the fastest deliveries agree. Chosen over half the
//! min-to-next-min gap because one lucky sample makes that gap large and says little; the
//! spread of a decile is steady under jitter and shrinks as the window fills with fast
//! deliveries. With one sample the uncertainty is unknown (infinite).
//!
//! # States
//! [`ClockState`] per stream, decided on the estimate once [`ClockConfig::min_samples`] are in:
//! - **synchronised**: |offset| ≤ [`ClockConfig::synchronised_s`] (50 ms by default);
//! - **offset**: up to [`ClockConfig::unsynchronised_s`] (2 s): correctable;
//! - **unsynchronised**: beyond (a clock seconds or hours off, the Windows epoch). This state
//!   stays until [`ClockWatch::reset`] (the service's `reset`): a clock that far off is not
//!   trusted to stay put.
//!
//! A state is left for a lower one only when |offset| is within 0.8 of that state's threshold
//! ([`HYSTERESIS`]), so an offset near a bound does not flap. Every change is returned once
//! ([`ClockChange`]), for the caller to warn once per change.
//!
//! # Correcting
//! [`ClockWatch::align_time`] gives the time to align an item by under `--align-clock auto`: a
//! synchronised stream's envelope as it is (a correction would only add the delay's bias), an
//! offset stream's envelope plus its estimate, and `None` for an unsynchronised one: time it by
//! its arrival. Before the state is decided the same rule runs on the estimate so far, so the
//! first items of a stream hours off are never aligned hours off. The correction follows the
//! estimate, which moves by at most the delays' jitter (below a MoCap frame's 10 ms on a LAN).
//!
//! # Memory
//! At most `max_samples` samples per stream (a ring), a few numbers besides: bounded by
//! configuration, not by the input rate.

use super::StreamId;
use std::collections::VecDeque;
use std::fmt;

/// A state is left for a lower one only below this fraction of its threshold.
pub const HYSTERESIS: f64 = 0.8;

/// The bounds of a [`ClockWatch`].
#[derive(Debug, Clone, PartialEq)]
pub struct ClockConfig {
    /// Most samples kept per stream (≥ 1).
    pub max_samples: usize,
    /// Samples that arrived more than this many seconds before the newest are dropped (> 0).
    pub window_s: f64,
    /// Most |offset| of a synchronised stream, seconds (≥ 0).
    pub synchronised_s: f64,
    /// Most |offset| that is corrected, seconds (> `synchronised_s`); beyond, unsynchronised.
    pub unsynchronised_s: f64,
    /// Samples needed before a state is decided (≥ 1).
    pub min_samples: usize,
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig {
            // 5 s of MoCap at 100 Hz; minutes of key presses, bounded by the time window.
            max_samples: 512,
            window_s: 60.0,
            synchronised_s: 0.05,
            unsynchronised_s: 2.0,
            // Three key presses, 30 ms of MoCap: one slow first message decides nothing.
            min_samples: 3,
        }
    }
}

/// Why a [`ClockConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockConfigError {
    /// `max_samples` or `min_samples` is zero.
    #[error("a clock window needs at least one sample")]
    NoSamples,
    /// The time window is not a positive number.
    #[error("clock window {0} s is not a positive number")]
    BadWindow(f64),
    /// The bounds are not 0 ≤ synchronised < unsynchronised.
    #[error("clock bounds {synchronised} s and {unsynchronised} s are not 0 ≤ synchronised < unsynchronised")]
    BadBounds {
        /// The synchronised bound given.
        synchronised: f64,
        /// The unsynchronised bound given.
        unsynchronised: f64,
    },
}

/// What a stream's clock is, against the arrival clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub enum ClockState {
    /// Too few samples yet.
    #[default]
    Unknown,
    /// Within the synchronised bound.
    Synchronised,
    /// Beyond the synchronised bound, within the unsynchronised one: correctable.
    Offset,
    /// Beyond the unsynchronised bound (seconds or hours off): until reset.
    Unsynchronised,
}

impl fmt::Display for ClockState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ClockState::Unknown => "not yet known",
            ClockState::Synchronised => "synchronised",
            ClockState::Offset => "offset",
            ClockState::Unsynchronised => "unsynchronised",
        })
    }
}

/// A stream's offset estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Seconds to add to its envelopes to put them on the arrival clock (arrival − envelope of
    /// the fastest sample).
    pub offset_s: f64,
    /// Spread of the near-minimal samples, seconds (infinite with one sample).
    pub uncertainty_s: f64,
    /// Samples in the window.
    pub samples: usize,
}

/// A stream's clock changed state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockChange {
    /// The stream.
    pub stream: StreamId,
    /// Its state before.
    pub from: ClockState,
    /// Its state now.
    pub to: ClockState,
    /// The estimate that decided it.
    pub estimate: Estimate,
}

/// One stream's samples and state.
#[derive(Debug, Clone)]
struct StreamClock {
    /// (arrival, arrival − envelope), in arrival order.
    samples: VecDeque<(f64, f64)>,
    state: ClockState,
    /// Newest arrival seen (the arrival clock is taken as non-decreasing).
    newest: f64,
}

impl StreamClock {
    fn new() -> StreamClock {
        StreamClock {
            samples: VecDeque::new(),
            state: ClockState::Unknown,
            newest: f64::NEG_INFINITY,
        }
    }

    fn estimate(&self) -> Option<Estimate> {
        let n = self.samples.len();
        if n == 0 {
            return None;
        }
        let mut offsets: Vec<f64> = self.samples.iter().map(|s| s.1).collect();
        let k = n.div_ceil(10).max(1).min(n - 1);
        let (_, kth, _) = offsets.select_nth_unstable_by(k, f64::total_cmp);
        let kth = *kth;
        let min = offsets[..k].iter().copied().fold(kth, f64::min);
        Some(Estimate {
            offset_s: min,
            uncertainty_s: if n < 2 { f64::INFINITY } else { kth - min },
            samples: n,
        })
    }
}

/// Clock offsets of several streams (see the module docs).
#[derive(Debug, Clone)]
pub struct ClockWatch {
    config: ClockConfig,
    streams: Vec<StreamClock>,
}

impl ClockWatch {
    /// A watch over `streams` streams (ids `0..streams`), or why the configuration is unusable.
    pub fn new(config: ClockConfig, streams: usize) -> Result<ClockWatch, ClockConfigError> {
        if config.max_samples == 0 || config.min_samples == 0 {
            return Err(ClockConfigError::NoSamples);
        }
        if config.window_s.is_nan() || config.window_s <= 0.0 {
            return Err(ClockConfigError::BadWindow(config.window_s));
        }
        let (s, u) = (config.synchronised_s, config.unsynchronised_s);
        if s.is_nan() || u.is_nan() || s < 0.0 || s >= u {
            return Err(ClockConfigError::BadBounds {
                synchronised: s,
                unsynchronised: u,
            });
        }
        Ok(ClockWatch {
            config,
            streams: vec![StreamClock::new(); streams],
        })
    }

    /// The bounds.
    pub fn config(&self) -> &ClockConfig {
        &self.config
    }

    /// One item of `stream`: its envelope time and its arrival (arrival clock, seconds). Returns
    /// the state change it caused, if any. Non-finite times are ignored.
    ///
    /// # Panics
    /// If `stream` is not one of the watch's streams (a programming error).
    pub fn observe(
        &mut self,
        stream: StreamId,
        envelope: f64,
        arrival: f64,
    ) -> Option<ClockChange> {
        let cfg = &self.config;
        let st = &mut self.streams[stream.0];
        let offset = arrival - envelope;
        if !offset.is_finite() {
            return None;
        }
        // A clock step back counts as the newest time seen, as in the aligner.
        st.newest = st.newest.max(arrival);
        let newest = st.newest;
        while st.samples.len() >= cfg.max_samples
            || st
                .samples
                .front()
                .is_some_and(|s| s.0 < newest - cfg.window_s)
        {
            st.samples.pop_front();
        }
        st.samples.push_back((newest, offset));
        let estimate = st.estimate()?;
        if estimate.samples < cfg.min_samples {
            return None;
        }
        let to = next_state(cfg, st.state, estimate.offset_s);
        if to == st.state {
            return None;
        }
        let from = std::mem::replace(&mut st.state, to);
        Some(ClockChange {
            stream,
            from,
            to,
            estimate,
        })
    }

    /// A stream's estimate (`None` before its first item).
    ///
    /// # Panics
    /// If `stream` is not one of the watch's streams.
    pub fn estimate(&self, stream: StreamId) -> Option<Estimate> {
        self.streams[stream.0].estimate()
    }

    /// A stream's state.
    ///
    /// # Panics
    /// If `stream` is not one of the watch's streams.
    pub fn state(&self, stream: StreamId) -> ClockState {
        self.streams[stream.0].state
    }

    /// Samples held for a stream (at most `max_samples`).
    ///
    /// # Panics
    /// If `stream` is not one of the watch's streams.
    pub fn held(&self, stream: StreamId) -> usize {
        self.streams[stream.0].samples.len()
    }

    /// The time to align an item of `stream` stamped `envelope` by, when the service corrects
    /// clocks: the envelope (synchronised), the envelope plus the offset estimate (offset), or
    /// `None`: by its arrival (unsynchronised). Before the state is decided, the same rule on
    /// the estimate so far. Call after [`ClockWatch::observe`] for the item.
    ///
    /// # Panics
    /// If `stream` is not one of the watch's streams.
    pub fn align_time(&self, stream: StreamId, envelope: f64) -> Option<f64> {
        let st = &self.streams[stream.0];
        let Some(e) = st.estimate() else {
            return Some(envelope);
        };
        let state = match st.state {
            ClockState::Unknown => next_state(&self.config, ClockState::Unknown, e.offset_s),
            s => s,
        };
        match state {
            ClockState::Unknown | ClockState::Synchronised => Some(envelope),
            ClockState::Offset => Some(envelope + e.offset_s),
            ClockState::Unsynchronised => None,
        }
    }

    /// Forgets one stream's samples and state (its clock was changed, or re-timed).
    ///
    /// # Panics
    /// If `stream` is not one of the watch's streams.
    pub fn reset_stream(&mut self, stream: StreamId) {
        self.streams[stream.0] = StreamClock::new();
    }

    /// Forgets every stream's samples and state (the service's `reset`, a new run).
    pub fn reset(&mut self) {
        for s in &mut self.streams {
            *s = StreamClock::new();
        }
    }
}

/// The state after `state` given an offset estimate: up at once, down only with the hysteresis
/// margin, never down from unsynchronised.
fn next_state(cfg: &ClockConfig, state: ClockState, offset: f64) -> ClockState {
    let a = offset.abs();
    let raw = if a > cfg.unsynchronised_s {
        ClockState::Unsynchronised
    } else if a > cfg.synchronised_s {
        ClockState::Offset
    } else {
        ClockState::Synchronised
    };
    match state {
        ClockState::Unknown => raw,
        ClockState::Unsynchronised => state,
        s if raw >= s => raw,
        ClockState::Offset if a > HYSTERESIS * cfg.synchronised_s => ClockState::Offset,
        _ => raw,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const S: StreamId = StreamId(0);

    fn watch() -> ClockWatch {
        ClockWatch::new(ClockConfig::default(), 2).unwrap()
    }

    #[test]
    fn the_smallest_delay_sample_is_the_estimate_and_the_fastest_tenth_its_uncertainty() {
        let mut w = watch();
        // Our clock 0.25 s behind the sender's: offset −0.25 plus delays 5, 1, 3, 2, 4 ms.
        for (i, d) in [0.005, 0.001, 0.003, 0.002, 0.004].iter().enumerate() {
            let t = 100.0 + i as f64 * 0.01;
            w.observe(S, t + 0.25, t + d);
        }
        let e = w.estimate(S).unwrap();
        assert!((e.offset_s - (-0.25 + 0.001)).abs() < 1e-9, "{e:?}");
        // Five samples: the fastest tenth is the two fastest, 1 and 2 ms.
        assert!((e.uncertainty_s - 0.001).abs() < 1e-9, "{e:?}");
        assert_eq!(e.samples, 5);
        assert_eq!(w.state(S), ClockState::Offset);
        assert_eq!(w.state(StreamId(1)), ClockState::Unknown);
    }

    #[test]
    fn one_sample_has_an_unknown_uncertainty_and_decides_no_state() {
        let mut w = watch();
        assert_eq!(w.observe(S, 10.0, 10.5), None);
        let e = w.estimate(S).unwrap();
        assert_eq!((e.offset_s, e.samples), (0.5, 1));
        assert!(e.uncertainty_s.is_infinite());
        assert_eq!(w.state(S), ClockState::Unknown);
    }

    #[test]
    fn each_state_change_is_reported_once() {
        let mut w = watch();
        let mut changes = Vec::new();
        let mut t = 0.0;
        let mut feed = |w: &mut ClockWatch, ahead: f64, n: usize, changes: &mut Vec<_>| {
            for _ in 0..n {
                t += 0.01;
                changes.extend(w.observe(S, t + ahead, t + 0.0005));
            }
        };
        feed(&mut w, 0.0, 100, &mut changes);
        // The sender's clock steps 0.3 s ahead: the estimate follows once the window has
        // slid past the old samples (count-bounded at 512).
        feed(&mut w, 0.3, 1000, &mut changes);
        let states: Vec<_> = changes.iter().map(|c| (c.from, c.to)).collect();
        assert_eq!(
            states,
            [
                (ClockState::Unknown, ClockState::Synchronised),
                (ClockState::Synchronised, ClockState::Offset)
            ]
        );
        assert!((w.estimate(S).unwrap().offset_s + 0.2995).abs() < 1e-6);
    }

    #[test]
    fn hours_off_is_unsynchronised_until_reset_and_aligned_by_arrival() {
        let mut w = watch();
        let mut changes = Vec::new();
        for i in 0..10 {
            let t = 1000.0 + i as f64 * 0.01;
            // The first item, before any state: already not aligned hours off.
            changes.extend(w.observe(S, t + 3.0 * 3600.0, t + 0.001));
            assert_eq!(w.align_time(S, t + 3.0 * 3600.0), None);
        }
        assert_eq!(changes.len(), 1);
        assert_eq!(changes[0].to, ClockState::Unsynchronised);
        // The clock is fixed: still unsynchronised (a clock that far off is not trusted)...
        for i in 0..1000 {
            let t = 2000.0 + i as f64 * 0.01;
            assert_eq!(w.observe(S, t, t + 0.001), None);
        }
        assert_eq!(w.state(S), ClockState::Unsynchronised);
        assert_eq!(w.align_time(S, 2000.0), None);
        // ... until told otherwise.
        w.reset();
        assert_eq!(w.state(S), ClockState::Unknown);
        assert_eq!(w.held(S), 0);
        w.observe(S, 3000.0, 3000.001);
        assert_eq!(w.align_time(S, 3000.0), Some(3000.0));
    }

    #[test]
    fn an_offset_stream_is_corrected_and_a_synchronised_one_left_alone() {
        let mut w = watch();
        for i in 0..5 {
            let t = i as f64 * 0.01;
            w.observe(S, t + 0.25, t + 0.002);
            w.observe(StreamId(1), t + 0.01, t + 0.012);
        }
        let corrected = w.align_time(S, 1.25).unwrap();
        assert!((corrected - (1.0 + 0.002)).abs() < 1e-9, "{corrected}");
        assert_eq!(w.align_time(StreamId(1), 7.0), Some(7.0));
    }

    #[test]
    fn an_offset_near_the_bound_does_not_flap() {
        let mut w = watch();
        let mut changes = 0;
        for i in 0..5000 {
            let t = i as f64 * 0.01;
            // 45 ms to 55 ms and back, slowly: across the 50 ms bound but within the margin.
            let ahead = 0.05 - 0.005 * (i as f64 / 300.0).cos();
            changes += usize::from(w.observe(S, t + ahead, t).is_some());
        }
        assert_eq!(changes, 2, "Unknown → Synchronised → Offset, then it stays");
        assert_eq!(w.state(S), ClockState::Offset);
    }

    #[test]
    fn non_finite_times_are_ignored_and_configurations_checked() {
        let mut w = watch();
        assert_eq!(w.observe(S, f64::NAN, 1.0), None);
        assert_eq!(w.observe(S, 1.0, f64::INFINITY), None);
        assert_eq!(w.held(S), 0);
        let bad = |c: ClockConfig| ClockWatch::new(c, 1).is_err();
        let d = ClockConfig::default;
        assert!(bad(ClockConfig {
            max_samples: 0,
            ..d()
        }));
        assert!(bad(ClockConfig {
            min_samples: 0,
            ..d()
        }));
        assert!(bad(ClockConfig {
            window_s: 0.0,
            ..d()
        }));
        assert!(bad(ClockConfig {
            synchronised_s: 3.0,
            ..d()
        }));
        assert!(bad(ClockConfig {
            synchronised_s: f64::NAN,
            ..d()
        }));
    }

    #[test]
    fn the_window_is_bounded_in_time_as_well_as_in_count() {
        let mut w = watch();
        // A key press every 20 s: the 60 s window keeps the last four arrivals at most.
        for i in 0..100 {
            let t = i as f64 * 20.0;
            w.observe(S, t, t + 0.001 * f64::from(i % 7));
            assert!(w.held(S) <= 4, "{}", w.held(S));
        }
    }

    proptest! {
        /// A constant offset with random positive delays: the estimate is the offset plus the
        /// smallest delay in the window, so within 1 ms of it whenever a delivery in the window
        /// took under 1 ms; memory stays at the count bound; windows slide.
        #[test]
        fn a_constant_offset_is_recovered(
            offset in -20_000.0f64..20_000.0,
            delays in prop::collection::vec(0.0f64..0.2, 1..600),
            fast_every in 1usize..100,
            start in 0.0f64..2e9,
        ) {
            let config = ClockConfig { max_samples: 128, ..ClockConfig::default() };
            let mut w = ClockWatch::new(config, 1).unwrap();
            let mut window: VecDeque<f64> = VecDeque::new();
            for (i, d) in delays.iter().enumerate() {
                // Every `fast_every`-th delivery is fast (< 1 ms), as on a LAN.
                let d = if i % fast_every == 0 { d / 200.0 } else { *d };
                let sent = start + i as f64 * 0.01;
                w.observe(S, sent - offset, sent + d);
                if window.len() == 128 { window.pop_front(); }
                window.push_back(d);
                prop_assert!(w.held(S) <= 128);
                let e = w.estimate(S).unwrap();
                let smallest = window.iter().copied().fold(f64::INFINITY, f64::min);
                // Exactly the offset plus the window's smallest delay (to rounding of `start`).
                prop_assert!((e.offset_s - (offset + smallest)).abs() < 1e-5, "{e:?}");
                prop_assert!(e.offset_s >= offset - 1e-5);
                prop_assert!(e.uncertainty_s >= 0.0);
                if window.len() >= fast_every {
                    prop_assert!((e.offset_s - offset).abs() < 1e-3 + 1e-5, "{e:?}");
                }
            }
        }
    }
}

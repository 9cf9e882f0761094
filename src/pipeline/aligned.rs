//! A path behind its own aligner: what the service, the demo and a replay feed with messages
//! as they arrive (envelope, arrival time), and what hands them to the path in envelope order.
//!
//! Each path waits only for the streams it uses: the MoCap path for key presses + MoCap, the
//! camera path for key presses + camera, so a MoCap answer never waits for the 22 Hz camera.
//!
//! Key presses come on their own, slower connection, a few a minute. Holding every sample for
//! the chance that a press stamped before it is still on its way would add that wait to every
//! answer; instead samples go to the path at once (the aligner's lateness bound defaults to 0),
//! and a press that arrives after samples stamped later than it is applied *retroactively*: the
//! path is rewound, the press starts its trial at its own stamp, and the samples since then,
//! kept for [`AlignParams::refeed_s`], are fed again. At a key press the hand is at rest (the
//! trial before is over), so the samples the previous trial saw twice change nothing there.
//! A press older than that window starts its trial with the oldest kept sample, counted in
//! [`AlignedPath::too_late_keys`]. When the aligner declares the sample stream absent, the path
//! is told: a trial whose transport was under way ends at once, skipped with that reason.
//!
//! # Runs
//! In the service every item first goes through the [`RunWatch`](crate::align::runs::RunWatch),
//! which says what it is ([`Verdict`]): an item of the run (its time re-timed when its stream's
//! clock changed), one held while the watch decides whether a new run began, or one behind the
//! run that is not used (counted). [`AlignedPath::sync`] takes the watch's [`RunState`]: when a
//! new run began the path starts over (the trial under way ends, skipped with the reason; the
//! aligner, the trial count and the path's state are new), and held items go where the watch
//! says. Events carry the run they belong to.

use super::{CameraPath, Event, InputError, MocapPath, SetupError, SkipReason};
use crate::align::runs::{RunState, Verdict};
use crate::align::{self, Aligner, AlignerConfig, Presence, StreamConfig, StreamCounts, StreamId};
use crate::mocap::MarkerFrame;
use std::collections::VecDeque;
use yarp_proto::image::Image;

/// A path that takes key presses and samples in time order (the MoCap and camera paths).
pub trait Path {
    /// One sample of the path's stream.
    type Sample;
    /// A key press at `t`.
    fn key_press(&mut self, t: f64, out: &mut Vec<Event>) -> Result<(), SetupError>;
    /// A sample taken at `t`.
    fn sample(&mut self, t: f64, s: &Self::Sample, out: &mut Vec<Event>) -> Result<(), InputError>;
    /// The stream went silent during the current trial (a transport under way ends at once).
    fn mark_absent(&mut self, out: &mut Vec<Event>);
    /// Ends the current trial now, skipped for `reason`.
    fn abandon(&mut self, reason: SkipReason, out: &mut Vec<Event>);
    /// Starts over as if just made.
    fn restart(&mut self) -> Result<(), SetupError>;
    /// End of input.
    fn finish(&mut self, out: &mut Vec<Event>);
    /// Forgets the last sample's time, so samples from an earlier time are taken again (a key
    /// press that came late is applied at its stamp).
    fn rewind(&mut self);
    /// After [`Path::rewind`], a sample from before the late key press, fed again to the
    /// path's own state (its filters, the camera's previous image) and to no trial, so the
    /// samples after the press are processed as they were the first time.
    fn prime(&mut self, _t: f64, _s: &Self::Sample) {}
}

impl Path for MocapPath {
    type Sample = MarkerFrame;
    fn key_press(&mut self, t: f64, out: &mut Vec<Event>) -> Result<(), SetupError> {
        MocapPath::key_press(self, t, out)
    }
    fn sample(&mut self, t: f64, s: &MarkerFrame, out: &mut Vec<Event>) -> Result<(), InputError> {
        self.frame(t, s, out)
    }
    fn mark_absent(&mut self, out: &mut Vec<Event>) {
        MocapPath::mark_absent(self, out)
    }
    fn abandon(&mut self, reason: SkipReason, out: &mut Vec<Event>) {
        MocapPath::abandon(self, reason, out)
    }
    fn restart(&mut self) -> Result<(), SetupError> {
        MocapPath::restart(self)
    }
    fn finish(&mut self, out: &mut Vec<Event>) {
        MocapPath::finish(self, out)
    }
    fn rewind(&mut self) {
        MocapPath::rewind(self)
    }
}

impl Path for CameraPath {
    type Sample = Image;
    fn key_press(&mut self, t: f64, out: &mut Vec<Event>) -> Result<(), SetupError> {
        CameraPath::key_press(self, t, out)
    }
    fn sample(&mut self, t: f64, s: &Image, out: &mut Vec<Event>) -> Result<(), InputError> {
        self.image(t, s, out)
    }
    fn mark_absent(&mut self, out: &mut Vec<Event>) {
        CameraPath::mark_absent(self, out)
    }
    fn abandon(&mut self, reason: SkipReason, out: &mut Vec<Event>) {
        CameraPath::abandon(self, reason, out)
    }
    fn restart(&mut self) -> Result<(), SetupError> {
        CameraPath::restart(self)
    }
    fn finish(&mut self, out: &mut Vec<Event>) {
        CameraPath::finish(self, out)
    }
    fn rewind(&mut self) {
        CameraPath::rewind(self)
    }
    fn prime(&mut self, t: f64, s: &Image) {
        CameraPath::prime(self, t, s)
    }
}

/// The bounds of a path's aligner, and of the run watch in front of the paths.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignParams {
    /// How long a sample waits for the other stream before it goes to the path, seconds (added to
    /// every answer's latency; 0: late key presses are applied retroactively instead).
    pub lateness_s: f64,
    /// How late a key press may come and still start its trial at its own stamp, seconds: the
    /// samples of this window are kept to be fed again.
    pub refeed_s: f64,
    /// A sample stream silent this long is absent, seconds.
    pub silence_timeout_s: f64,
    /// Most items held per stream.
    pub max_buffered: usize,
    /// An item this many seconds before its stream's newest went back in time (a new run, or
    /// its clock changed: [`crate::align::runs`]).
    pub jump_s: f64,
    /// How long the run watch waits before it decides what items that went back are, seconds.
    pub decide_s: f64,
    /// Most items a path holds while the run watch decides (past it the oldest sample goes,
    /// counted).
    pub max_held: usize,
}

impl Default for AlignParams {
    fn default() -> Self {
        AlignParams {
            lateness_s: 0.0,
            refeed_s: 1.0,
            silence_timeout_s: 1.0,
            max_buffered: 4096,
            jump_s: 1.0,
            decide_s: 0.5,
            max_held: 2048,
        }
    }
}

/// What the aligner holds for a path.
#[derive(Debug)]
enum Input<S> {
    Key,
    Sample(S),
}

/// An item held while the run watch decides.
#[derive(Debug)]
struct HeldItem<S> {
    input: Input<S>,
    envelope: f64,
    arrival: f64,
}

/// An event with the run it belongs to and the arrival time (local clock, seconds) of the
/// message that caused it: what the service's latency is measured from.
#[derive(Debug, Clone, PartialEq)]
pub struct PathEvent {
    /// The run of the trial it is about (from 1).
    pub run: u64,
    /// Arrival of the causing message.
    pub arrival: f64,
    /// The event.
    pub event: Event,
}

/// Most samples kept for feeding again (whatever `refeed_s` says).
pub const MAX_REFEED: usize = 4096;

/// Items a path did not use, by reason (the current run's).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Unused {
    /// Key presses behind the run on a second timeline (a second replay while one runs).
    pub keys_behind: u64,
    /// Key presses of a run before the current one (came as it ended).
    pub keys_earlier_run: u64,
    /// Key presses dropped while held (the hold was full of them).
    pub keys_dropped_held: u64,
    /// Samples behind the run on a second timeline.
    pub samples_behind: u64,
    /// Samples of a run before the current one.
    pub samples_earlier_run: u64,
    /// Samples dropped while held (the hold was full).
    pub samples_dropped_held: u64,
}

/// A path fed through its aligner (see the module docs).
pub struct AlignedPath<P: Path> {
    config: AlignerConfig,
    aligner: Aligner<Input<P::Sample>>,
    path: P,
    keys: StreamId,
    samples: StreamId,
    /// The keys' and the samples' streams in the run watch.
    watched: [StreamId; 2],
    run: u64,
    held: VecDeque<HeldItem<P::Sample>>,
    max_held: usize,
    released: Vec<align::Aligned<Input<P::Sample>>>,
    scratch: Vec<Event>,
    recent: VecDeque<(f64, P::Sample)>,
    refeed_s: f64,
    last_sample: Option<f64>,
    refused: u64,
    refed_keys: u64,
    too_late_keys: u64,
    keys_applied: u64,
    unused: Unused,
    was_absent: bool,
}

impl<P: Path> AlignedPath<P>
where
    P::Sample: Clone,
{
    /// `path` behind an aligner over the streams named `keys` and `samples` (for status and
    /// logs, e.g. the input ports' names), in run 1; in a run watch they are streams 0 and 1
    /// unless [`AlignedPath::watched_as`] says otherwise.
    pub fn new(
        path: P,
        keys: &str,
        samples: &str,
        params: AlignParams,
    ) -> Result<Self, SetupError> {
        let config = AlignerConfig {
            streams: vec![
                StreamConfig::sporadic(keys),
                StreamConfig::continuous(samples),
            ],
            lateness_s: params.lateness_s,
            silence_timeout_s: params.silence_timeout_s,
            max_buffered: params.max_buffered,
        };
        let aligner = Aligner::new(config.clone()).map_err(|e| SetupError::Param {
            field: "align",
            detail: e.to_string(),
        })?;
        if !(params.refeed_s.is_finite() && params.refeed_s >= 0.0) {
            return Err(SetupError::Param {
                field: "refeed_s",
                detail: format!("{} is not a duration", params.refeed_s),
            });
        }
        Ok(AlignedPath {
            config,
            aligner,
            path,
            keys: StreamId(0),
            samples: StreamId(1),
            watched: [StreamId(0), StreamId(1)],
            run: 1,
            held: VecDeque::new(),
            max_held: params.max_held.max(1),
            released: Vec::new(),
            scratch: Vec::new(),
            recent: VecDeque::new(),
            refeed_s: params.refeed_s,
            last_sample: None,
            refused: 0,
            refed_keys: 0,
            too_late_keys: 0,
            keys_applied: 0,
            unused: Unused::default(),
            was_absent: false,
        })
    }

    /// The same path, its key and sample streams being `keys` and `samples` in the run watch.
    pub fn watched_as(mut self, keys: StreamId, samples: StreamId) -> Self {
        self.watched = [keys, samples];
        self
    }

    /// The path.
    pub fn path(&self) -> &P {
        &self.path
    }

    /// The path itself, to change what it keeps (not what it has been fed).
    pub fn path_mut(&mut self) -> &mut P {
        &mut self.path
    }

    /// The run the path is in.
    pub fn run(&self) -> u64 {
        self.run
    }

    /// The key-press stream's counts (late, duplicates, …) in this run.
    pub fn key_counts(&self) -> &StreamCounts {
        self.aligner.counts(self.keys)
    }

    /// The sample stream's counts in this run.
    pub fn sample_counts(&self) -> &StreamCounts {
        self.aligner.counts(self.samples)
    }

    /// Whether the sample stream is present.
    pub fn presence(&self) -> Presence {
        self.aligner.presence(self.samples)
    }

    /// Samples the path refused (bad time, flow failure).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Key presses that came after samples stamped later and were applied at their stamp.
    pub fn refed_keys(&self) -> u64 {
        self.refed_keys
    }

    /// Key presses that started a trial, on time or late (the trials so far).
    pub fn keys_applied(&self) -> u64 {
        self.keys_applied
    }

    /// Key presses older than the kept samples: their trial starts with the oldest one kept.
    pub fn too_late_keys(&self) -> u64 {
        self.too_late_keys
    }

    /// Items not used, by reason, in this run.
    pub fn unused(&self) -> Unused {
        self.unused
    }

    /// Items held while the run watch decides.
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// When the caller should [`AlignedPath::poll`] next (arrival clock).
    pub fn next_deadline(&self) -> Option<f64> {
        self.aligner.next_deadline()
    }

    /// Takes the run watch's state: starts over when a new run began (the trial under way ends,
    /// skipped with the run's cause), and hands on the held items the watch has decided about.
    /// `now` is the arrival clock.
    pub fn sync(&mut self, state: &RunState, now: f64, out: &mut Vec<PathEvent>) {
        if state.run() > self.run {
            self.start_over(state, now, out);
        }
        if self.held.is_empty() {
            return;
        }
        let mut keep = VecDeque::new();
        for h in std::mem::take(&mut self.held) {
            let key = matches!(h.input, Input::Key);
            let stream = self.watched[usize::from(!key)];
            match state.resolve(stream, h.envelope) {
                Verdict::Hold { .. } => keep.push_back(h),
                Verdict::Behind { .. } => self.count_behind(key),
                Verdict::Run { time, .. } => self.push(h.input, time, h.arrival, out),
            }
        }
        self.held = keep;
    }

    /// A key press arrived: the run watch's verdict on it, its arrival.
    pub fn key_as(&mut self, verdict: Verdict, arrival: f64, out: &mut Vec<PathEvent>) {
        self.take(Input::Key, verdict, arrival, out);
    }

    /// A sample arrived: the run watch's verdict on it, its arrival.
    pub fn sample_as(
        &mut self,
        verdict: Verdict,
        arrival: f64,
        sample: P::Sample,
        out: &mut Vec<PathEvent>,
    ) {
        self.take(Input::Sample(sample), verdict, arrival, out);
    }

    /// A key press arrived (no run watch: in the current run, at its envelope).
    pub fn key(&mut self, envelope: Option<f64>, arrival: f64, out: &mut Vec<PathEvent>) {
        self.push(Input::Key, envelope, arrival, out);
    }

    /// A sample arrived (no run watch: in the current run, at its envelope).
    pub fn sample(
        &mut self,
        envelope: Option<f64>,
        arrival: f64,
        sample: P::Sample,
        out: &mut Vec<PathEvent>,
    ) {
        self.push(Input::Sample(sample), envelope, arrival, out);
    }

    /// Time passed (the caller's timer at [`AlignedPath::next_deadline`]).
    pub fn poll(&mut self, now: f64, out: &mut Vec<PathEvent>) {
        let mut released = std::mem::take(&mut self.released);
        self.aligner.poll(now, &mut released);
        self.feed(released, now, out);
    }

    /// End of input at `now` (the caller's arrival clock): everything held goes to the path,
    /// then the path ends its trial; what that ending emits is tagged as arriving at `now`.
    pub fn finish(&mut self, now: f64, out: &mut Vec<PathEvent>) {
        let mut released = std::mem::take(&mut self.released);
        self.aligner.flush(&mut released);
        self.feed(released, now, out);
        self.path.finish(&mut self.scratch);
        Self::tag(&mut self.scratch, self.run, now, out);
    }

    fn tag(events: &mut Vec<Event>, run: u64, arrival: f64, out: &mut Vec<PathEvent>) {
        out.extend(events.drain(..).map(|event| PathEvent {
            run,
            arrival,
            event,
        }));
    }

    fn take(
        &mut self,
        input: Input<P::Sample>,
        verdict: Verdict,
        arrival: f64,
        out: &mut Vec<PathEvent>,
    ) {
        let key = matches!(input, Input::Key);
        match verdict {
            Verdict::Run { run, .. } if run < self.run => {
                if key {
                    self.unused.keys_earlier_run += 1;
                } else {
                    self.unused.samples_earlier_run += 1;
                }
            }
            Verdict::Run { time, .. } => self.push(input, time, arrival, out),
            Verdict::Hold { envelope } => self.hold(input, envelope, arrival),
            Verdict::Behind { .. } => self.count_behind(key),
        }
    }

    fn count_behind(&mut self, key: bool) {
        if key {
            self.unused.keys_behind += 1;
        } else {
            self.unused.samples_behind += 1;
        }
    }

    fn hold(&mut self, input: Input<P::Sample>, envelope: f64, arrival: f64) {
        if self.held.len() >= self.max_held {
            // The oldest sample goes first: a key press is a whole trial.
            match self
                .held
                .iter()
                .position(|h| matches!(h.input, Input::Sample(_)))
            {
                Some(i) => {
                    self.held.remove(i);
                    self.unused.samples_dropped_held += 1;
                }
                None => {
                    self.held.pop_front();
                    self.unused.keys_dropped_held += 1;
                }
            }
        }
        self.held.push_back(HeldItem {
            input,
            envelope,
            arrival,
        });
    }

    /// An item of the current run into the aligner, and what that releases into the path.
    fn push(
        &mut self,
        input: Input<P::Sample>,
        time: Option<f64>,
        arrival: f64,
        out: &mut Vec<PathEvent>,
    ) {
        let stream = match input {
            Input::Key => self.keys,
            Input::Sample(_) => self.samples,
        };
        let mut released = std::mem::take(&mut self.released);
        self.aligner
            .push(stream, time, arrival, input, &mut released);
        self.aligner.poll(arrival, &mut released);
        self.feed(released, arrival, out);
    }

    /// A new run began: what the old one still holds goes to it, its trial under way ends
    /// skipped with the cause, and everything starts again.
    fn start_over(&mut self, state: &RunState, now: f64, out: &mut Vec<PathEvent>) {
        let mut released = std::mem::take(&mut self.released);
        self.aligner.flush(&mut released);
        self.feed(released, now, out);
        let reason = SkipReason::RunEnded(state.cause().to_string());
        self.path.abandon(reason, &mut self.scratch);
        Self::tag(&mut self.scratch, self.run, now, out);
        // The settings were checked when the path and the aligner were first made.
        let _ = self.path.restart();
        if let Ok(a) = Aligner::new(self.config.clone()) {
            self.aligner = a;
        }
        self.recent.clear();
        self.last_sample = None;
        self.refused = 0;
        self.refed_keys = 0;
        self.too_late_keys = 0;
        self.keys_applied = 0;
        self.unused = Unused::default();
        self.was_absent = false;
        self.run = state.run();
    }

    fn feed(
        &mut self,
        mut released: Vec<align::Aligned<Input<P::Sample>>>,
        now: f64,
        out: &mut Vec<PathEvent>,
    ) {
        for a in released.drain(..) {
            match a.item {
                Input::Key => {
                    self.keys_applied += 1;
                    if self.last_sample.is_some_and(|t| t >= a.time) {
                        self.key_behind(a.time);
                    } else {
                        // Parameters were checked when the path was built.
                        let _ = self.path.key_press(a.time, &mut self.scratch);
                    }
                    self.was_absent = false;
                }
                Input::Sample(s) => {
                    if self.path.sample(a.time, &s, &mut self.scratch).is_err() {
                        self.refused += 1;
                    } else {
                        self.last_sample = Some(a.time);
                        self.keep(a.time, s);
                    }
                }
            }
            Self::tag(&mut self.scratch, self.run, a.arrival, out);
        }
        self.released = released;
        let absent = matches!(self.presence(), Presence::Absent { .. });
        if absent && !self.was_absent {
            self.path.mark_absent(&mut self.scratch);
            Self::tag(&mut self.scratch, self.run, now, out);
        }
        self.was_absent = absent;
    }

    /// A key press stamped at or before samples already fed: rewind, start its trial at its
    /// stamp, feed the kept samples since then again.
    fn key_behind(&mut self, t: f64) {
        self.refed_keys += 1;
        if self.recent.front().is_none_or(|f| f.0 > t) {
            self.too_late_keys += 1;
        }
        self.path.rewind();
        for (ts, s) in self.recent.iter().filter(|(ts, _)| *ts < t) {
            self.path.prime(*ts, s);
        }
        let _ = self.path.key_press(t, &mut self.scratch);
        for (ts, s) in self.recent.iter().filter(|(ts, _)| *ts >= t) {
            if self.path.sample(*ts, s, &mut self.scratch).is_err() {
                self.refused += 1;
            }
        }
    }

    fn keep(&mut self, t: f64, s: P::Sample) {
        self.recent.push_back((t, s));
        while self.recent.len() > MAX_REFEED
            || self.recent.front().is_some_and(|f| f.0 < t - self.refeed_s)
        {
            self.recent.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::markers::MARKERS;
    use crate::mocap::Marker;
    use crate::pipeline::MocapParams;

    fn frame() -> MarkerFrame {
        MarkerFrame {
            markers: [Marker {
                xyz: [1.0, 2.0, 3.0],
                visible: true,
            }; MARKERS],
        }
    }

    /// The trial of a retroactive press ends with the samples since its stamp counted.
    fn path_frames_after_rewind_are_in_the_trial(
        a: &mut AlignedPath<MocapPath>,
        ev: &mut Vec<PathEvent>,
    ) {
        a.key(Some(10.5), 10.5, ev);
        let ended = ev.iter().find_map(|e| match &e.event {
            Event::TrialEnded {
                key_press,
                outcome,
                recording: None,
                ..
            } => Some((*key_press, outcome.clone())),
            _ => None,
        });
        // Four frames (10.02 .. 10.05) fed to trial 0, at rest: no reach, not "no samples".
        assert_eq!(
            ended,
            Some((
                10.02,
                super::super::TrialOutcome::Skipped(super::super::SkipReason::NoReach)
            ))
        );
    }

    #[test]
    fn a_key_press_on_a_slower_connection_still_starts_the_trial_before_its_frames() {
        let path = MocapPath::new(MocapParams::default()).unwrap();
        let mut a = AlignedPath::new(path, "/keys", "/mocap", AlignParams::default()).unwrap();
        let mut ev = Vec::new();
        // Frames stamped 10.00 .. 10.05 arrive at once; the press stamped 10.02 arrives 30 ms
        // after the frame stamped like it.
        for k in 0..6 {
            let t = 10.0 + k as f64 * 0.01;
            a.sample(Some(t), t + 0.001, frame(), &mut ev);
        }
        a.key(Some(10.02), 10.051, &mut ev);
        a.poll(10.2, &mut ev);
        let started = ev.iter().find_map(|e| match e.event {
            Event::TrialStarted { key_press, .. } => Some(key_press),
            _ => None,
        });
        assert_eq!(started, Some(10.02));
        // Applied at its stamp, and the three frames since then went to its trial again.
        assert_eq!((a.refed_keys(), a.too_late_keys()), (1, 0));
        // It counts as a trial started, though the aligner handed it on late.
        assert_eq!(a.keys_applied(), 1);
        assert_eq!(a.key_counts().released, 0);
        assert_eq!(a.path().current_trial(), Some((0, 10.02)));
        let mut ev = Vec::new();
        path_frames_after_rewind_are_in_the_trial(&mut a, &mut ev);
    }

    /// The online flow speed a camera path records for the trial a key press at 10.2 s starts,
    /// fed 22 Hz images of a patch moving right ever faster, the press arriving on time or
    /// after the images up to 10.65 s.
    fn camera_speeds(late: bool) -> Vec<(f64, f64)> {
        use crate::flow::texture::{render, Patch, Texture};
        use yarp_proto::image::PixelCode;
        let params = crate::pipeline::CameraParams {
            record: true,
            ..crate::pipeline::CameraParams::default()
        };
        let path = CameraPath::new(params).unwrap();
        let mut a = AlignedPath::new(path, "/keys", "/cam", AlignParams::default()).unwrap();
        let (background, patch) = (Texture::random(1), Texture::random(2));
        let mut ev = Vec::new();
        let key = 10.2;
        for k in 0..22 {
            let t = 9.8 + k as f64 / 22.0;
            if !late && t >= key && t - 1.0 / 22.0 < key {
                a.key(Some(key), key, &mut ev);
            }
            let p = Patch {
                texture: patch.clone(),
                x: 20.0 + 0.2 * (k * k) as f64,
                y: 40.0,
                width: 50.0,
                height: 40.0,
            };
            let img = render(160, 120, PixelCode::RGB, &background, (0.0, 0.0), Some(&p)).unwrap();
            a.sample(Some(t), t + 0.001, img, &mut ev);
        }
        if late {
            a.key(Some(key), 10.7, &mut ev);
            assert_eq!(a.refed_keys(), 1);
        }
        a.finish(11.0, &mut ev);
        ev.iter()
            .rev()
            .find_map(|e| match &e.event {
                Event::TrialEnded {
                    recording: Some(r), ..
                } => Some(r.online_speed.clone()),
                _ => None,
            })
            .expect("the trial's recording")
    }

    #[test]
    fn a_late_key_press_gives_the_camera_path_the_flow_it_would_have_had_on_time() {
        let (on_time, late) = (camera_speeds(false), camera_speeds(true));
        assert!(on_time.len() >= 8, "{on_time:?}");
        assert_eq!(
            on_time.iter().map(|s| s.0).collect::<Vec<_>>(),
            late.iter().map(|s| s.0).collect::<Vec<_>>(),
            "the same flow samples, from the first image after the press"
        );
        let scale = on_time.iter().fold(0.0f64, |m, s| m.max(s.1.abs()));
        assert!(scale > 0.5, "the patch moves: {on_time:?}");
        for ((t, a), (_, b)) in on_time.iter().zip(&late) {
            // The filter is primed with the second of images before the press, not their
            // whole history: equal to well within a part in a thousand.
            assert!((a - b).abs() <= 1e-3 * scale, "t {t}: {a} vs {b}");
        }
    }

    #[test]
    fn a_silent_stream_ends_the_trial_as_absent() {
        let path = MocapPath::new(MocapParams::default()).unwrap();
        let params = AlignParams {
            silence_timeout_s: 0.5,
            ..AlignParams::default()
        };
        let mut a = AlignedPath::new(path, "/keys", "/mocap", params).unwrap();
        let mut ev = Vec::new();
        a.key(Some(1.0), 1.0, &mut ev);
        for k in 0..10 {
            let t = 1.0 + k as f64 * 0.01;
            a.sample(Some(t), t, frame(), &mut ev);
        }
        a.poll(3.0, &mut ev);
        assert!(matches!(a.presence(), Presence::Absent { .. }));
        a.key(Some(4.0), 4.0, &mut ev);
        a.poll(4.1, &mut ev);
        let outcome = ev.iter().find_map(|e| match &e.event {
            Event::TrialEnded { outcome, .. } => Some(outcome.clone()),
            _ => None,
        });
        assert_eq!(
            outcome,
            Some(super::super::TrialOutcome::Skipped(
                super::super::SkipReason::StreamAbsent(super::super::Source::Mocap)
            ))
        );
    }

    /// A pick-and-place along x from `t0`: rest, reach, pause, transport (2.0–3.5 s), pause,
    /// return, rest; minimum-jerk bells, 100 Hz.
    fn pick_and_place(t0: f64) -> Vec<(f64, MarkerFrame)> {
        let bell = |t: f64, start: f64, d: f64, dist: f64| {
            let s = ((t - start) / d).clamp(0.0, 1.0);
            dist * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5))
        };
        (0..700)
            .map(|i| {
                let t = i as f64 / 100.0;
                let x =
                    bell(t, 0.5, 1.0, 300.0) + bell(t, 2.0, 1.5, 400.0) - bell(t, 4.0, 1.0, 700.0);
                let mut f = frame();
                for m in &mut f.markers {
                    m.xyz = [x, 0.0, 0.0];
                }
                (t0 + t, f)
            })
            .collect()
    }

    #[test]
    fn a_transport_cut_by_an_absent_stream_is_skipped_as_soon_as_the_stream_is_declared_absent() {
        let path = MocapPath::new(MocapParams::default()).unwrap();
        let mut a = AlignedPath::new(path, "/keys", "/mocap", AlignParams::default()).unwrap();
        let mut ev = Vec::new();
        a.key(Some(100.0), 100.0, &mut ev);
        // The source dies at 102.8 s, in the middle of the transport.
        for (t, f) in pick_and_place(100.0)
            .into_iter()
            .filter(|(t, _)| *t < 102.8)
        {
            a.sample(Some(t), t, f, &mut ev);
        }
        assert!(a.path().in_transport());
        let before = ev.len();
        // Still present 0.9 s later; absent at 1 s, and the trial ends then.
        a.poll(103.69, &mut ev);
        assert_eq!(ev.len(), before);
        a.poll(103.8, &mut ev);
        let ended: Vec<&PathEvent> = ev[before..]
            .iter()
            .filter(|e| matches!(e.event, Event::TrialEnded { .. }))
            .collect();
        assert_eq!(ended.len(), 1, "{:?}", &ev[before..]);
        let Event::TrialEnded {
            trial: 0,
            outcome: super::super::TrialOutcome::Skipped(reason),
            next_key_press: None,
            ..
        } = &ended[0].event
        else {
            panic!("{:?}", ended[0]);
        };
        assert_eq!(
            reason.to_string(),
            "the MoCap stream went absent during the transport"
        );
        assert_eq!(ended[0].arrival, 103.8);
        // The next key press ends nothing more and starts trial 1.
        let mut ev = Vec::new();
        a.key(Some(110.0), 110.0, &mut ev);
        assert_eq!(ev.len(), 1, "{ev:?}");
        assert!(
            matches!(ev[0].event, Event::TrialStarted { trial: 1, .. }),
            "{ev:?}"
        );
    }

    /// Drives a run watch over (keys, mocap) and the path as the service does.
    struct Driven {
        watch: crate::align::runs::RunWatch,
        path: AlignedPath<MocapPath>,
        ev: Vec<PathEvent>,
    }

    impl Driven {
        fn new() -> Driven {
            use crate::align::runs::{RunConfig, RunStream, RunWatch};
            let watch = RunWatch::new(RunConfig {
                streams: vec![
                    RunStream {
                        name: "/keys".into(),
                    },
                    RunStream {
                        name: "/mocap".into(),
                    },
                ],
                jump_s: 1.0,
                decide_s: 0.5,
            })
            .unwrap();
            let path = MocapPath::new(MocapParams::default()).unwrap();
            let path = AlignedPath::new(path, "/keys", "/mocap", AlignParams::default()).unwrap();
            Driven {
                watch,
                path,
                ev: Vec::new(),
            }
        }

        fn key(&mut self, envelope: f64, arrival: f64) {
            let mut events = Vec::new();
            let v = self
                .watch
                .observe(StreamId(0), Some(envelope), arrival, "/k", &mut events);
            let st = self.watch.state();
            self.path.sync(&st, arrival, &mut self.ev);
            self.path.key_as(v, arrival, &mut self.ev);
        }

        fn frame(&mut self, envelope: f64, arrival: f64, f: MarkerFrame) {
            let mut events = Vec::new();
            let v = self
                .watch
                .observe(StreamId(1), Some(envelope), arrival, "/m", &mut events);
            let st = self.watch.state();
            self.path.sync(&st, arrival, &mut self.ev);
            self.path.sample_as(v, arrival, f, &mut self.ev);
        }

        fn ended(&self) -> Vec<(u64, u32, super::super::TrialOutcome)> {
            self.ev
                .iter()
                .filter_map(|e| match &e.event {
                    Event::TrialEnded { trial, outcome, .. } => {
                        Some((e.run, *trial, outcome.clone()))
                    }
                    _ => None,
                })
                .collect()
        }
    }

    #[test]
    fn a_reset_ends_the_trial_under_way_and_the_next_press_is_trial_0_of_the_new_run() {
        let mut d = Driven::new();
        d.key(100.0, 1000.0);
        for (t, f) in pick_and_place(100.0).into_iter().take(300) {
            d.frame(t, t + 900.0, f);
        }
        let mut events = Vec::new();
        d.watch.reset(&mut events);
        let st = d.watch.state();
        d.path.sync(&st, 1003.5, &mut d.ev);
        let reason = super::super::SkipReason::RunEnded("the service was reset (rpc reset)".into());
        assert_eq!(
            d.ended(),
            [(1, 0, super::super::TrialOutcome::Skipped(reason))]
        );
        assert_eq!((d.path.run(), d.path.keys_applied()), (2, 0));
        // Stamps from before the reset are the new run's own: the same session again.
        d.ev.clear();
        d.key(100.0, 1004.0);
        assert!(
            matches!(
                d.ev[..],
                [PathEvent {
                    run: 2,
                    event: Event::TrialStarted { trial: 0, .. },
                    ..
                }]
            ),
            "{:?}",
            d.ev
        );
    }

    #[test]
    fn a_session_replayed_right_after_itself_is_held_then_runs_whole_in_a_new_run() {
        let mut d = Driven::new();
        let session = |d: &mut Driven, a0: f64| {
            d.key(100.0, a0);
            for (t, f) in pick_and_place(100.0) {
                d.frame(t, t - 100.0 + a0, f);
                if t == 100.0 {
                    // Again 0.1 s after the last frame: held until the run is quiet.
                    assert_eq!(d.path.held(), usize::from(a0 > 1000.0) * 2);
                }
            }
            d.key(107.0, a0 + 7.0);
        };
        session(&mut d, 1000.0);
        let first_run = d.ended();
        session(&mut d, 1007.1);
        assert_eq!(d.path.held(), 0);
        assert_eq!(d.path.unused(), Unused::default());
        let transports: Vec<u64> =
            d.ev.iter()
                .filter_map(|e| match e.event {
                    Event::TransportEnded { .. } => Some(e.run),
                    _ => None,
                })
                .collect();
        assert_eq!(transports, [1, 2], "{:?}", d.ended());
        // Run 1's trial 1 (the closing press) ended with the run; run 2's trial 0 was whole.
        let ended = d.ended();
        assert_eq!(ended.len(), first_run.len() + 2, "{ended:?}");
        assert!(matches!(
            &ended[first_run.len()],
            (
                1,
                1,
                super::super::TrialOutcome::Skipped(super::super::SkipReason::RunEnded(_))
            )
        ));
        assert!(matches!(
            &ended[first_run.len() + 1],
            (2, 0, super::super::TrialOutcome::Transport(_))
        ));
    }
}

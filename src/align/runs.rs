//! Runs: when the streams' envelope times go back, sans-IO.
//!
//! A *run* is a stretch of input on one timeline: a session replayed once, or a live session.
//! The aligner and the paths behind it assume time goes forward within a stream; a recording
//! replayed again keeps its original envelopes, so its items lie behind everything the first
//! replay delivered, and a source whose clock is stepped back (NTP, a restart with another
//! clock) does the same on its own. A [`RunWatch`] sees every item of every stream the service
//! reads (its envelope and its arrival, time passed in) before the aligners do, and says what each
//! one is ([`Verdict`]) and when a new run begins ([`RunEvent`]).
//!
//! # The rules
//! - An item is **behind** when its time is more than [`RunConfig::jump_s`] before the newest
//!   time its own stream delivered in this run. Smaller steps back (out-of-order delivery) are
//!   the aligner's business, as before: the watch says [`Verdict::Run`]. Once a stream has items
//!   behind, its items within the jump bound of the newest of them continue that timeline, so
//!   a stream that stepped back stays behind as it comes up to, and past, where it was.
//! - The run is **quiet** when no item of any stream arrived on its timeline for
//!   [`RunConfig::decide_s`] (arrival clock). Items behind a quiet run begin a **new run** at
//!   once ([`RunCause::WentBack`]): a recording replayed again after the previous replay ended.
//! - Items behind a run that is still live are **held** ([`Verdict::Hold`]) while the watch
//!   decides, at most [`RunConfig::decide_s`]:
//!   - the run goes quiet meanwhile (every stream that spoke went back): a new run, and the held
//!     items are its first;
//!   - the same stream delivers on the run's timeline again: two timelines on one stream (a
//!     second replay started while the first runs). Its items behind the run are then
//!     [`Verdict::Behind`], not used, until the run goes quiet (the first replay ended: the second
//!     begins a new run) or items behind stop coming on every stream for the wait;
//!   - the stream stays behind for the whole wait while other streams go on (none of them on a
//!     second timeline: then it is one too): **its clock changed alone**
//!     ([`RunEvent::ClockChanged`]). It starts a new run of its own: its times are
//!     re-timed onto the run's from then on, its first item placed at the run's time when it
//!     arrived. (Issue 19's clock work will estimate that offset from the arrivals instead.)
//! - After a new run begun by streams going back, a stream that had not spoken yet is checked
//!   with its first item: when that item continues the previous run's timeline and lies ahead of
//!   the new run by more than the jump bound, that stream did not go back; the streams that did
//!   changed their clock, and this one is re-timed onto the new run
//!   ([`RunEvent::DidNotGoBack`]). This is how a step back of the only continuous stream is told
//!   apart from a replay, once the next key press shows it: key presses are too sparse to wait
//!   for.
//! - A stream is judged against its own newest time, so a key press, a few a minute, shows a
//!   step back of its clock only when the step is longer than the time since the press before;
//!   a smaller one makes it a late press, as before (issue 19's clock work compares streams).
//! - [`RunWatch::reset`] begins a new run too ([`RunCause::Reset`]), with nothing remembered.
//! - Items without an envelope are timed by their arrival downstream; the watch passes them on.
//!
//! A new run resets every stream's re-timing: as after a reset, the service knows nothing of the
//! run before.
//!
//! # Driving it
//! Per item: [`RunWatch::observe`]; on a timer at [`RunWatch::next_deadline`]:
//! [`RunWatch::poll`]. Both append what they concluded to `events`, and [`RunWatch::state`]
//! says, for items held earlier, what they became ([`RunState::resolve`]). Memory is bounded:
//! a few numbers and one sender name per stream.

use super::StreamId;
use std::fmt;
use std::sync::Arc;

/// Longest sender name remembered per stream, bytes.
pub const MAX_SENDER: usize = 256;

/// One stream the watch sees.
#[derive(Debug, Clone, PartialEq)]
pub struct RunStream {
    /// Its name (the input port), for the log and status.
    pub name: String,
}

/// The bounds of a [`RunWatch`].
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// The streams, indexed by [`StreamId`].
    pub streams: Vec<RunStream>,
    /// An item more than this many seconds (envelope time) before its stream's newest is
    /// behind the run.
    pub jump_s: f64,
    /// How long the watch waits, arrival clock seconds, before it decides what items behind a
    /// live run are; and how long without items on its timeline a run is quiet.
    pub decide_s: f64,
}

/// Why a [`RunConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunConfigError {
    /// No streams.
    #[error("a run watch needs at least one stream")]
    NoStreams,
    /// The jump bound is not a positive number.
    #[error("jump bound {0} s is not a positive number")]
    BadJump(f64),
    /// The decision wait is not a positive number.
    #[error("decision wait {0} s is not a positive number")]
    BadDecide(f64),
}

/// What one item is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Use it in run `run`, at `time`: its envelope re-timed onto the run (`None`: it had no
    /// envelope, time it by its arrival).
    Run {
        /// The run it belongs to.
        run: u64,
        /// Its time on the run's timeline.
        time: Option<f64>,
    },
    /// Behind a live run while the watch decides: keep it and ask [`RunState::resolve`] later.
    Hold {
        /// Its envelope, as it came.
        envelope: f64,
    },
    /// Behind the run, on a second timeline of its stream while the run goes on: do not use it.
    Behind {
        /// How far behind its stream's newest time, seconds.
        by: f64,
    },
}

/// Why a run began.
#[derive(Debug, Clone, PartialEq)]
pub enum RunCause {
    /// The first run, at start.
    Start,
    /// Told to start over.
    Reset,
    /// These streams went back in time (name, seconds) while the others had nothing newer.
    WentBack(Vec<(String, f64)>),
}

impl fmt::Display for RunCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunCause::Start => f.write_str("the service started"),
            RunCause::Reset => f.write_str("the service was reset (rpc reset)"),
            RunCause::WentBack(streams) => {
                f.write_str("the input went back in time (")?;
                for (i, (name, by)) in streams.iter().enumerate() {
                    if i > 0 {
                        f.write_str(", ")?;
                    }
                    write!(f, "{name} by {by:.2} s")?;
                }
                f.write_str(")")
            }
        }
    }
}

/// What the watch concluded.
#[derive(Debug, Clone, PartialEq)]
pub enum RunEvent {
    /// Run `run` began.
    NewRun {
        /// Its number (the first run is 1).
        run: u64,
        /// Why.
        cause: RunCause,
    },
    /// A stream went back alone while the others went on: its clock changed. It is re-timed
    /// onto the run from now on.
    ClockChanged {
        /// The stream.
        stream: StreamId,
        /// How far back it went, seconds.
        by: f64,
        /// The sender of its last item.
        sender: String,
        /// Seconds now added to its envelopes.
        offset: f64,
        /// Times its clock changed in this service's life (1: the first).
        count: u64,
    },
    /// A stream delivers on two timelines at once: items behind the run while the run goes on.
    SecondTimeline {
        /// The stream.
        stream: StreamId,
        /// How far behind, seconds.
        by: f64,
        /// The sender of the item behind.
        sender: String,
    },
    /// After a new run begun by streams going back, this stream's first item continued the
    /// previous run's timeline: it did not go back, so the others changed their clock. It is
    /// re-timed onto the new run.
    DidNotGoBack {
        /// The stream.
        stream: StreamId,
        /// Seconds now added to its envelopes.
        offset: f64,
        /// The sender of its item.
        sender: String,
    },
}

/// What the watch knows of one stream now, for resolving held items.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fate {
    offset: f64,
    newest: Option<f64>,
    holding: bool,
    second_timeline: bool,
}

/// A snapshot of the watch for the consumers of its verdicts: the run, why it began, and what
/// held items became. Cheap to clone.
#[derive(Debug, Clone, PartialEq)]
pub struct RunState {
    run: u64,
    cause: Arc<RunCause>,
    jump_s: f64,
    fates: Arc<[Fate]>,
}

impl RunState {
    /// A state for consumers without a watch: run 1, nothing held, nothing re-timed.
    pub fn single(streams: usize) -> RunState {
        RunState {
            run: 1,
            cause: Arc::new(RunCause::Start),
            jump_s: f64::INFINITY,
            fates: vec![
                Fate {
                    offset: 0.0,
                    newest: None,
                    holding: false,
                    second_timeline: false,
                };
                streams
            ]
            .into(),
        }
    }

    /// The current run (from 1).
    pub fn run(&self) -> u64 {
        self.run
    }

    /// Why it began.
    pub fn cause(&self) -> &RunCause {
        &self.cause
    }

    /// What an item held earlier (its stream and envelope) is now.
    ///
    /// # Panics
    /// If `stream` is not one of the watch's streams.
    pub fn resolve(&self, stream: StreamId, envelope: f64) -> Verdict {
        let f = self.fates[stream.0];
        if f.holding {
            return Verdict::Hold { envelope };
        }
        let t = envelope + f.offset;
        match f.newest {
            Some(n) if f.second_timeline && t < n - self.jump_s => Verdict::Behind { by: n - t },
            _ => Verdict::Run {
                run: self.run,
                time: Some(t),
            },
        }
    }
}

/// Items behind the run, since the first of them.
#[derive(Debug, Clone, Copy)]
struct Behind {
    first_arrival: f64,
    first_envelope: f64,
    newest_envelope: f64,
    newest_arrival: f64,
    by: f64,
    /// The run's time when the first arrived: where a re-timed stream's first item goes.
    run_time_at_first: f64,
}

#[derive(Debug)]
struct Track {
    config: RunStream,
    offset: f64,
    newest: Option<f64>,
    last_on_run: Option<f64>,
    behind: Option<Behind>,
    second_timeline: bool,
    /// After a run begun by streams going back, while this stream has not spoken: its newest
    /// time in the run before (to tell whether it went back too).
    unconfirmed: Option<f64>,
    sender: String,
    clock_changes: u64,
}

impl Track {
    fn new(config: RunStream) -> Track {
        Track {
            config,
            offset: 0.0,
            newest: None,
            last_on_run: None,
            behind: None,
            second_timeline: false,
            unconfirmed: None,
            sender: String::new(),
            clock_changes: 0,
        }
    }

    fn fate(&self) -> Fate {
        Fate {
            offset: self.offset,
            newest: self.newest,
            holding: self.behind.is_some() && !self.second_timeline,
            second_timeline: self.second_timeline,
        }
    }

    /// Forgets the run (a new one begins); `went_back` says whether the new run was begun by
    /// streams going back, so that this one's first item is checked.
    fn start_over(&mut self, went_back: bool) {
        self.unconfirmed = match (went_back, self.behind) {
            (true, None) => self.newest,
            _ => None,
        };
        self.newest = self.behind.map(|b| b.newest_envelope);
        self.last_on_run = self.behind.map(|b| b.newest_arrival);
        self.behind = None;
        self.second_timeline = false;
        self.offset = 0.0;
    }
}

/// Per-stream numbers of a watch, for status.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunCounts {
    /// Seconds added to the stream's envelopes (its clock changed alone).
    pub offset: f64,
    /// Times its clock changed alone.
    pub clock_changes: u64,
    /// Whether it is behind the run now (held, or on a second timeline).
    pub behind: bool,
}

/// The run state machine (see the module docs).
#[derive(Debug)]
pub struct RunWatch {
    tracks: Vec<Track>,
    jump_s: f64,
    decide_s: f64,
    run: u64,
    cause: Arc<RunCause>,
    clock: f64,
    snapshot: Option<RunState>,
}

impl RunWatch {
    /// A watch over the configured streams, in run 1.
    pub fn new(config: RunConfig) -> Result<RunWatch, RunConfigError> {
        if config.streams.is_empty() {
            return Err(RunConfigError::NoStreams);
        }
        if config.jump_s.is_nan() || config.jump_s <= 0.0 {
            return Err(RunConfigError::BadJump(config.jump_s));
        }
        if !config.decide_s.is_finite() || config.decide_s <= 0.0 {
            return Err(RunConfigError::BadDecide(config.decide_s));
        }
        Ok(RunWatch {
            tracks: config.streams.into_iter().map(Track::new).collect(),
            jump_s: config.jump_s,
            decide_s: config.decide_s,
            run: 1,
            cause: Arc::new(RunCause::Start),
            clock: f64::NEG_INFINITY,
            snapshot: None,
        })
    }

    /// The current run (from 1).
    pub fn run(&self) -> u64 {
        self.run
    }

    /// Why the current run began.
    pub fn cause(&self) -> &RunCause {
        &self.cause
    }

    /// A stream's name.
    ///
    /// # Panics
    /// If `stream` is not one of the configured streams.
    pub fn name(&self, stream: StreamId) -> &str {
        &self.tracks[stream.0].config.name
    }

    /// A stream's numbers.
    ///
    /// # Panics
    /// If `stream` is not one of the configured streams.
    pub fn counts(&self, stream: StreamId) -> RunCounts {
        let t = &self.tracks[stream.0];
        RunCounts {
            offset: t.offset,
            clock_changes: t.clock_changes,
            behind: t.behind.is_some(),
        }
    }

    /// What held items are now, and the run (cheap: shared until something changes).
    pub fn state(&mut self) -> RunState {
        if let Some(s) = &self.snapshot {
            return s.clone();
        }
        let s = RunState {
            run: self.run,
            cause: self.cause.clone(),
            jump_s: self.jump_s,
            fates: self.tracks.iter().map(Track::fate).collect(),
        };
        self.snapshot = Some(s.clone());
        s
    }

    /// Starts over: a new run with nothing remembered of the one before.
    pub fn reset(&mut self, events: &mut Vec<RunEvent>) {
        for t in &mut self.tracks {
            t.behind = None;
            t.start_over(false);
        }
        self.begin(RunCause::Reset, events);
    }

    /// One item of `stream`: its envelope time if it had a valid one, its arrival (local
    /// clock, seconds) and its sender (for the log).
    ///
    /// # Panics
    /// If `stream` is not one of the configured streams.
    pub fn observe(
        &mut self,
        stream: StreamId,
        envelope: Option<f64>,
        arrival: f64,
        sender: &str,
        events: &mut Vec<RunEvent>,
    ) -> Verdict {
        let now = self.advance(arrival);
        self.decide(now, events);
        let Some(envelope) = envelope.filter(|e| e.is_finite()) else {
            // Timed by its arrival downstream; it still shows the run is live.
            self.tracks[stream.0].last_on_run = Some(now);
            return Verdict::Run {
                run: self.run,
                time: None,
            };
        };
        remember_sender(&mut self.tracks[stream.0].sender, sender);
        self.confirm(stream, envelope, now, events);
        let tr = &self.tracks[stream.0];
        let t = envelope + tr.offset;
        let behind_by = tr.newest.map_or(0.0, |n| n - t);
        // While it has items behind the run, an item within the jump bound of the newest of
        // them continues that timeline: a stream whose clock stepped back stays on its new
        // timeline as it comes up to, and past, where it was.
        let on_run = match tr.behind {
            Some(b) => {
                (t - (b.newest_envelope + tr.offset)).abs() > self.jump_s
                    && behind_by <= self.jump_s
            }
            None => behind_by <= self.jump_s,
        };
        if on_run {
            self.on_run(stream, t, now, events);
            return Verdict::Run {
                run: self.run,
                time: Some(t),
            };
        }
        self.snapshot = None;
        let run_time = self.run_time_at(now, None);
        let tr = &mut self.tracks[stream.0];
        match tr.behind.as_mut() {
            Some(b) => {
                b.newest_envelope = b.newest_envelope.max(envelope);
                b.newest_arrival = now;
            }
            None => {
                tr.behind = Some(Behind {
                    first_arrival: now,
                    first_envelope: envelope,
                    newest_envelope: envelope,
                    newest_arrival: now,
                    by: behind_by,
                    run_time_at_first: run_time.unwrap_or(t),
                });
            }
        }
        if tr.second_timeline {
            return Verdict::Behind { by: behind_by };
        }
        self.decide(now, events);
        self.state().resolve(stream, envelope)
    }

    /// Time passed (the caller's timer at [`RunWatch::next_deadline`]).
    pub fn poll(&mut self, now: f64, events: &mut Vec<RunEvent>) {
        let now = self.advance(now);
        self.decide(now, events);
    }

    /// When [`RunWatch::poll`] could decide something (arrival clock); `None`: nothing pending.
    pub fn next_deadline(&self) -> Option<f64> {
        let quiet = self.quiet_at();
        let last_behind = self
            .tracks
            .iter()
            .filter_map(|t| t.behind.map(|b| b.newest_arrival))
            .max_by(f64::total_cmp)
            .unwrap_or(self.clock);
        self.tracks
            .iter()
            .filter_map(|t| {
                let b = t.behind?;
                Some(if t.second_timeline {
                    // The second timeline stops on every stream, or the run goes quiet.
                    (last_behind + self.decide_s).min(quiet.unwrap_or(f64::INFINITY))
                } else {
                    (b.first_arrival + self.decide_s).min(quiet.unwrap_or(f64::INFINITY))
                })
            })
            .min_by(f64::total_cmp)
    }

    // --- internals ---------------------------------------------------------------------------

    fn advance(&mut self, t: f64) -> f64 {
        if t.is_finite() && t > self.clock {
            self.clock = t;
        }
        if self.clock == f64::NEG_INFINITY {
            self.clock = 0.0;
        }
        self.clock
    }

    /// An item on the run's timeline.
    fn on_run(&mut self, stream: StreamId, t: f64, now: f64, events: &mut Vec<RunEvent>) {
        let tr = &mut self.tracks[stream.0];
        tr.newest = Some(tr.newest.map_or(t, |n| n.max(t)));
        tr.last_on_run = Some(now);
        if let (Some(b), false) = (tr.behind, tr.second_timeline) {
            // It came back on the run's timeline while items of it were behind: two timelines.
            tr.second_timeline = true;
            self.snapshot = None;
            events.push(RunEvent::SecondTimeline {
                stream,
                by: b.by,
                sender: tr.sender.clone(),
            });
        }
    }

    /// The first item of a stream after a run begun by streams going back: did it go back?
    /// It did not when it continues the previous run's timeline and lies ahead of the new
    /// run's time by more than the jump bound; it is then placed at the new run's time.
    fn confirm(&mut self, stream: StreamId, envelope: f64, now: f64, events: &mut Vec<RunEvent>) {
        let Some(previous) = self.tracks[stream.0].unconfirmed.take() else {
            return;
        };
        let Some(target) = self.run_time_at(now, Some(stream)) else {
            return;
        };
        if envelope < previous - self.jump_s || envelope - target <= self.jump_s {
            return;
        }
        let tr = &mut self.tracks[stream.0];
        tr.offset = target - envelope;
        self.snapshot = None;
        events.push(RunEvent::DidNotGoBack {
            stream,
            offset: tr.offset,
            sender: tr.sender.clone(),
        });
    }

    /// The run's time at `now`: the newest time delivered, moved on by the arrival time since
    /// it came (taken from the stream heard from last). `except` leaves one stream out.
    fn run_time_at(&self, now: f64, except: Option<StreamId>) -> Option<f64> {
        self.tracks
            .iter()
            .enumerate()
            .filter(|(i, _)| except != Some(StreamId(*i)))
            .filter_map(|(_, t)| Some((t.last_on_run?, t.newest?)))
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(at, newest)| newest + (now - at).max(0.0))
    }

    /// When the run is quiet (no item on its timeline for `decide_s`).
    fn quiet_at(&self) -> Option<f64> {
        self.tracks
            .iter()
            .filter_map(|t| t.last_on_run)
            .max_by(f64::total_cmp)
            .map(|last| last + self.decide_s)
    }

    /// Decides what is due at `now`.
    fn decide(&mut self, now: f64, events: &mut Vec<RunEvent>) {
        if self.tracks.iter().all(|t| t.behind.is_none()) {
            return;
        }
        if self.quiet_at().is_none_or(|q| now >= q) {
            let went: Vec<(String, f64)> = self
                .tracks
                .iter()
                .filter_map(|t| t.behind.map(|b| (t.config.name.clone(), b.by)))
                .collect();
            for t in &mut self.tracks {
                t.start_over(true);
            }
            self.begin(RunCause::WentBack(went), events);
            return;
        }
        let second = self.tracks.iter().any(|t| t.second_timeline);
        let last_behind = self
            .tracks
            .iter()
            .filter_map(|t| t.behind.map(|b| b.newest_arrival))
            .max_by(f64::total_cmp)
            .unwrap_or(now);
        for i in 0..self.tracks.len() {
            let tr = &mut self.tracks[i];
            let Some(b) = tr.behind else { continue };
            if !tr.second_timeline && second && now >= b.first_arrival + self.decide_s {
                // Behind while another stream is on a second timeline: the same second source
                // (its key presses come seldom, so they cannot show their own second timeline).
                tr.second_timeline = true;
                self.snapshot = None;
                events.push(RunEvent::SecondTimeline {
                    stream: StreamId(i),
                    by: b.by,
                    sender: tr.sender.clone(),
                });
                continue;
            }
            if tr.second_timeline {
                if now >= last_behind + self.decide_s {
                    // The second timeline stopped on every stream; the run goes on.
                    tr.behind = None;
                    tr.second_timeline = false;
                    self.snapshot = None;
                }
                continue;
            }
            if now < b.first_arrival + self.decide_s {
                continue;
            }
            // Behind for the whole wait while the run went on: its clock changed.
            tr.offset = b.run_time_at_first - b.first_envelope;
            tr.newest = Some(b.newest_envelope + tr.offset);
            tr.last_on_run = Some(b.newest_arrival);
            tr.behind = None;
            tr.clock_changes += 1;
            self.snapshot = None;
            events.push(RunEvent::ClockChanged {
                stream: StreamId(i),
                by: b.by,
                sender: tr.sender.clone(),
                offset: tr.offset,
                count: tr.clock_changes,
            });
        }
    }

    fn begin(&mut self, cause: RunCause, events: &mut Vec<RunEvent>) {
        self.run += 1;
        self.cause = Arc::new(cause.clone());
        self.snapshot = None;
        events.push(RunEvent::NewRun {
            run: self.run,
            cause,
        });
    }
}

fn remember_sender(slot: &mut String, sender: &str) {
    if slot != sender {
        slot.clear();
        let mut end = sender.len().min(MAX_SENDER);
        while !sender.is_char_boundary(end) {
            end -= 1;
        }
        slot.push_str(&sender[..end]);
    }
}

#[cfg(test)]
mod tests;

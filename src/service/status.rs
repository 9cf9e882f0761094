//! What `status` reports: the current run's numbers (its streams, its key presses, its trials
//! and answers) and the runs so far. The service's tasks keep it; `service::rpc` turns it into
//! lines.

use crate::pipeline::AlignedPath;
use std::collections::{BTreeMap, VecDeque};

/// One input stream's numbers in the current run, for `status`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamStatus {
    /// The input port.
    pub port: String,
    /// Messages received.
    pub received: u64,
    /// Messages that did not decode (skipped).
    pub undecodable: u64,
    /// Dropped by the input port (keep-newest, when the path is behind).
    pub dropped: u64,
    /// Behind items already released, dropped (a frame its path had run past).
    pub late: u64,
    /// Duplicated stamps dropped.
    pub duplicates: u64,
    /// Behind the run on a second timeline (a second replay while one runs), or from the run
    /// before, or dropped while the run watch decided: not used.
    pub behind_run: u64,
    /// Times the stream was declared absent.
    pub absences: u64,
    /// Whether it is present now.
    pub present: bool,
    /// Seconds added to its envelopes: its clock changed alone, and it was re-timed.
    pub offset_s: f64,
    /// Times its clock changed alone (in the service's life).
    pub clock_changes: u64,
    /// Receive rate over the last seconds, Hz.
    pub rate_hz: f64,
    /// The camera: the size of its last image, as it arrived.
    pub image_size: Option<(u32, u32)>,
    /// The camera: images left out to bring it to the flow models' rate.
    pub thinned: u64,
    /// Arrival times of the last messages, for the rate.
    recent: VecDeque<f64>,
}

impl StreamStatus {
    /// A message arrived at `arrival` (local clock, seconds).
    pub fn arrived(&mut self, arrival: f64) {
        self.received += 1;
        self.recent.push_back(arrival);
        while self.recent.len() > 512 || self.recent.front().is_some_and(|&t| t < arrival - 5.0) {
            self.recent.pop_front();
        }
        self.rate_hz = match (self.recent.front(), self.recent.back()) {
            (Some(a), Some(b)) if b > a => (self.recent.len() - 1) as f64 / (b - a),
            _ => 0.0,
        };
    }
}

/// What the key presses of the current run did, for `status`: a press that starts no trial is
/// counted with its reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct KeyStatus {
    /// Presses that started a trial (on time or late).
    pub started: u64,
    /// Of those, applied late at their own stamp (they came after samples stamped later).
    pub applied_late: u64,
    /// Of those, so late that their trial starts at the oldest sample kept.
    pub too_late: u64,
    /// Not a trial: the same stamp as a press before (the same message twice).
    pub duplicate: u64,
    /// Not a trial: behind the run on a second timeline (a second replay while one runs).
    pub behind_run: u64,
    /// Not a trial: of the run before the current one (it came as that run ended).
    pub earlier_run: u64,
    /// Not a trial: dropped while held for the run watch's decision (the hold was full).
    pub dropped_held: u64,
}

impl KeyStatus {
    /// Presses that started no trial.
    pub fn not_started(&self) -> u64 {
        self.duplicate + self.behind_run + self.earlier_run + self.dropped_held
    }
}

/// The current run, for `status`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunStatus {
    /// Its number (the first run is 1).
    pub number: u64,
    /// When it began, seconds since the Unix epoch (local clock).
    pub began: f64,
    /// Why it began.
    pub cause: String,
    /// Runs begun because the input went back in time, in the service's life.
    pub went_back: u64,
    /// Runs begun by `reset`.
    pub resets: u64,
    /// Streams whose clock changed alone (re-timed), in the service's life.
    pub clock_changes: u64,
}

/// What `status` reports: the current run's numbers, and the runs so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Status {
    /// The current run.
    pub run: RunStatus,
    /// Key presses, MoCap, camera.
    pub streams: [StreamStatus; 3],
    /// What the key presses did.
    pub keys: KeyStatus,
    /// Trials started (key presses applied).
    pub trials: u32,
    /// Answers published.
    pub published: u64,
    /// Early answers published, per source (MoCap, flow, fused) and task (careful, heavy).
    pub early: [[u64; 2]; 3],
    /// Partial results dropped as stale.
    pub stale: u64,
    /// Inference requests coalesced away (older partials).
    pub coalesced: u64,
    /// The last answer of each stage and source, as text.
    pub last: BTreeMap<String, String>,
    /// Processing latencies of the last answers, ms.
    pub latencies_ms: VecDeque<f64>,
    /// Their inference share, ms.
    pub inference_ms: VecDeque<f64>,
    /// Loaded models.
    pub models: Vec<String>,
    /// The streams' clocks (key presses, MoCap, camera): offset, uncertainty, state.
    pub clocks: [ClockStatus; 3],
    /// Images drawn for `debug/image:o`, in the service's life (none while no reader is
    /// connected).
    pub debug_images: u64,
    /// What the rpc port's live page shows (the trials of every run so far, the current
    /// trial's traces).
    pub live: super::live::Live,
}

impl Status {
    /// Takes the counts of the path on stream `stream` (1 MoCap, 2 camera) and the trials it
    /// has started, when it is in the current run; `keys`: also its key presses' counts.
    pub fn note_path<P>(&mut self, stream: usize, path: &AlignedPath<P>, keys: bool)
    where
        P: crate::pipeline::aligned::Path,
        P::Sample: Clone,
    {
        if path.run() != self.run.number {
            return;
        }
        let (c, unused) = (path.sample_counts(), path.unused());
        let s = &mut self.streams[stream];
        s.duplicates = c.duplicates;
        s.absences = c.absences;
        s.late = c.late;
        s.behind_run =
            unused.samples_behind + unused.samples_earlier_run + unused.samples_dropped_held;
        s.present = matches!(path.presence(), crate::align::Presence::Present);
        self.trials = self.trials.max(path.keys_applied() as u32);
        if keys {
            self.keys = KeyStatus {
                started: path.keys_applied(),
                applied_late: path.refed_keys(),
                too_late: path.too_late_keys(),
                duplicate: path.key_counts().duplicates,
                behind_run: unused.keys_behind,
                earlier_run: unused.keys_earlier_run,
                dropped_held: unused.keys_dropped_held,
            };
            self.streams[0].late = path.refed_keys();
            self.streams[0].duplicates = path.key_counts().duplicates;
            self.streams[0].behind_run = unused.keys_behind + unused.keys_earlier_run;
        }
    }

    /// The status of a service started at `began` (Unix seconds) with these models and input
    /// ports (keys, MoCap, camera): run 1.
    pub fn at_start(models: Vec<String>, ports: [&str; 3], began: f64) -> Status {
        let mut st = Status {
            models,
            run: RunStatus {
                number: 1,
                began,
                cause: crate::align::runs::RunCause::Start.to_string(),
                ..RunStatus::default()
            },
            ..Status::default()
        };
        for (s, port) in st.streams.iter_mut().zip(ports) {
            s.port = port.to_string();
        }
        st
    }

    /// Run `run` began at `now` (Unix seconds) for `cause`: the run's counters start again.
    pub fn begin_run(&mut self, run: u64, cause: &crate::align::runs::RunCause, now: f64) {
        use crate::align::runs::RunCause;
        match cause {
            RunCause::Reset => self.run.resets += 1,
            RunCause::WentBack(_) => self.run.went_back += 1,
            RunCause::Start => {}
        }
        self.run.number = run;
        self.run.began = now;
        self.run.cause = cause.to_string();
        for s in &mut self.streams {
            *s = StreamStatus {
                port: std::mem::take(&mut s.port),
                clock_changes: s.clock_changes,
                ..StreamStatus::default()
            };
        }
        self.keys = KeyStatus::default();
        self.trials = 0;
        self.published = 0;
        self.early = [[0; 2]; 3];
        self.stale = 0;
        self.coalesced = 0;
        self.last.clear();
        self.latencies_ms.clear();
        self.inference_ms.clear();
    }

    /// Stream `stream`'s clock changed alone; it is re-timed by `offset` seconds.
    pub fn clock_changed(&mut self, stream: usize, offset: f64) {
        self.run.clock_changes += 1;
        if let Some(s) = self.streams.get_mut(stream) {
            s.clock_changes += 1;
            s.offset_s = offset;
        }
    }
}

/// How a stream's items are timed for alignment now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Timed {
    /// By their envelopes as they come.
    #[default]
    Envelope,
    /// By their envelopes plus the offset estimate.
    Corrected,
    /// By their arrival.
    Arrival,
}

/// One stream's clock, for `status`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClockStatus {
    /// Its state.
    pub state: crate::align::clock::ClockState,
    /// The estimate (`None` before its first message).
    pub estimate: Option<crate::align::clock::Estimate>,
    /// How its items are timed.
    pub timed: Timed,
    /// The sender of its newest message.
    pub sender: String,
    /// The sender's host as the name server has it (empty until asked).
    pub host: String,
}

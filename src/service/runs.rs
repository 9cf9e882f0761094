//! The run watch in the service: every key press, MoCap frame and camera image goes through one
//! [`RunWatch`] (shared by the keys task, the MoCap task and the camera thread) before its path,
//! which is told the verdict and the watch's state. This shell logs what the watch concludes,
//! keeps `status` in step, and wakes the paths when something changed (a reset, a new run, a
//! stream re-timed), so held items and the trial under way are dealt with at once. With its
//! [`Clocks`], each item placed in the run gives its stream's clock a sample, and under
//! `--align-clock auto` its time is corrected (or taken from its arrival) before the paths see it.

use super::clocks::Clocks;
use super::status::Status;
use crate::align::runs::{
    RunConfig, RunConfigError, RunEvent, RunState, RunStream, RunWatch, Verdict,
};
use crate::align::StreamId;
use crate::pipeline::AlignParams;
use std::sync::{Arc, Mutex};

/// The key presses' stream in the watch (and in [`Status::streams`]).
pub const KEYS: StreamId = StreamId(0);
/// The MoCap stream.
pub const MOCAP: StreamId = StreamId(1);
/// The camera stream.
pub const CAMERA: StreamId = StreamId(2);

/// The run watch shared by the service's input tasks.
pub struct Runs {
    watch: Mutex<RunWatch>,
    changed: tokio::sync::watch::Sender<u64>,
    status: Arc<Mutex<Status>>,
    decide_s: f64,
    clocks: Option<Clocks>,
}

impl Runs {
    /// A watch over the key, MoCap and camera input ports (in that order), with the bounds of
    /// `params`, keeping `status`.
    pub fn new(
        ports: [&str; 3],
        params: &AlignParams,
        status: Arc<Mutex<Status>>,
    ) -> Result<Runs, RunConfigError> {
        let watch = RunWatch::new(RunConfig {
            streams: ports
                .iter()
                .map(|name| RunStream {
                    name: name.to_string(),
                })
                .collect(),
            jump_s: params.jump_s,
            decide_s: params.decide_s,
        })?;
        Ok(Runs {
            watch: Mutex::new(watch),
            changed: tokio::sync::watch::channel(0).0,
            status,
            decide_s: params.decide_s,
            clocks: None,
        })
    }

    /// The same watch, estimating (and under `--align-clock auto` correcting) the streams'
    /// clocks with `clocks`.
    pub fn with_clocks(mut self, clocks: Clocks) -> Runs {
        self.clocks = Some(clocks);
        self
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, RunWatch> {
        self.watch.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// One item: its verdict, and the state its path syncs to first.
    pub fn observe(
        &self,
        stream: StreamId,
        envelope: Option<f64>,
        arrival: f64,
        sender: &str,
    ) -> (Verdict, RunState) {
        let mut events = Vec::new();
        let mut w = self.lock();
        let verdict = w.observe(stream, envelope, arrival, sender, &mut events);
        self.report(&w, events, arrival);
        let state = w.state();
        drop(w);
        let verdict = match &self.clocks {
            Some(c) => c.take(stream, verdict, arrival, sender),
            None => verdict,
        };
        (verdict, state)
    }

    /// Time passed: decides what is due; the state to sync to.
    pub fn poll(&self, now: f64) -> RunState {
        let mut events = Vec::new();
        let mut w = self.lock();
        w.poll(now, &mut events);
        self.report(&w, events, now);
        w.state()
    }

    /// The state to sync to.
    pub fn state(&self) -> RunState {
        self.lock().state()
    }

    /// When [`Runs::poll`] is due (arrival clock).
    pub fn next_deadline(&self) -> Option<f64> {
        self.lock().next_deadline()
    }

    /// The RPC `reset`: a new run, nothing remembered.
    pub fn reset(&self, now: f64) {
        let mut events = Vec::new();
        let mut w = self.lock();
        w.reset(&mut events);
        self.report(&w, events, now);
    }

    /// Changes whenever the watch concluded something: the paths sync then.
    pub fn subscribe(&self) -> tokio::sync::watch::Receiver<u64> {
        self.changed.subscribe()
    }

    fn report(&self, w: &RunWatch, events: Vec<RunEvent>, now: f64) {
        if events.is_empty() {
            return;
        }
        let mut st = self.status.lock().unwrap_or_else(|e| e.into_inner());
        // Clocks to learn again (after the status lock is released: they keep it too).
        let (mut all_clocks, mut clocks) = (false, Vec::new());
        for e in events {
            match e {
                RunEvent::NewRun { run, cause } => {
                    all_clocks = true;
                    tracing::info!(
                        "run {run} begins: {cause}; the service starts over as after a reset \
                         (trials count from 0 again; the trial under way, if any, is skipped \
                         with this reason)"
                    );
                    st.begin_run(run, &cause, now);
                }
                RunEvent::ClockChanged {
                    stream,
                    by,
                    sender,
                    offset,
                    count,
                } => {
                    let name = w.name(stream);
                    let line = format!(
                        "{name}: the clock of {sender} went back {by:.2} s on its own while the \
                         other streams went on; taken as a new run of that stream: its \
                         envelopes are re-timed by {offset:+.3} s from now on, placed where the \
                         run was when its first such message came ({count} such change(s) so \
                         far). Check that host's clock (NTP?)"
                    );
                    if count == 1 {
                        tracing::warn!("{line}");
                    } else {
                        tracing::info!("{line}");
                    }
                    st.clock_changed(stream.0, offset);
                    clocks.push(stream);
                }
                RunEvent::DidNotGoBack {
                    stream,
                    offset,
                    sender,
                } => {
                    let name = w.name(stream);
                    tracing::warn!(
                        "{name} ({sender}) did not go back in time with the other streams: \
                         those changed their clock, not the run; {name} is re-timed by \
                         {offset:+.3} s onto the new run"
                    );
                    st.clock_changed(stream.0, offset);
                    clocks.push(stream);
                }
                RunEvent::SecondTimeline { stream, by, sender } => {
                    let name = w.name(stream);
                    tracing::warn!(
                        "{name}: messages from {sender} {by:.2} s behind the run while the run \
                         goes on (a second source on this port, or a second replay started \
                         before the first ended?): they are not used (counted in `status` as \
                         behind the run) until the run has been quiet for {} s; then they \
                         begin a new run",
                        self.decide_s
                    );
                }
            }
        }
        drop(st);
        if let Some(c) = &self.clocks {
            if all_clocks {
                c.reset();
            } else {
                clocks.into_iter().for_each(|s| c.reset_stream(s));
            }
        }
        self.changed.send_modify(|v| *v = v.wrapping_add(1));
    }
}

//! The clock watch in the service ([`crate::align::clock`]): every item the run watch places in
//! the run gives its stream's clock a sample; under `--align-clock auto` the item's time is
//! corrected, or taken from its arrival, before the aligners see it. State changes are warned
//! about once each by a task that asks the name server which host the sender is on, and
//! `status` shows each stream's offset, uncertainty and state.

use super::status::Status;
pub use super::status::{ClockStatus, Timed};
use crate::align::clock::{ClockChange, ClockConfig, ClockConfigError, ClockState, ClockWatch};
use crate::align::runs::Verdict;
use crate::align::StreamId;
use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use yarp::nameclient::NameClient;

/// Whether the service corrects the streams' clocks (`--align-clock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AlignClock {
    /// Align by the envelopes as they come; offsets are estimated, shown and warned about.
    #[default]
    Off,
    /// Correct an offset stream by its estimate; align an unsynchronised one by arrival.
    Auto,
}

impl fmt::Display for AlignClock {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            AlignClock::Off => "off",
            AlignClock::Auto => "auto",
        })
    }
}

impl FromStr for AlignClock {
    type Err = String;
    fn from_str(s: &str) -> Result<AlignClock, String> {
        match s {
            "off" => Ok(AlignClock::Off),
            "auto" => Ok(AlignClock::Auto),
            _ => Err(format!("{s:?}: expected off or auto")),
        }
    }
}

/// How the service treats the streams' clocks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ClockParams {
    /// Correct them or not.
    pub mode: AlignClock,
    /// The estimator's window and bounds.
    pub config: ClockConfig,
}

/// A state change for the warning task.
struct Note {
    stream: usize,
    port: String,
    sender: String,
    change: ClockChange,
}

/// The clock watch shared by the service's input tasks.
pub struct Clocks {
    watch: Mutex<ClockWatch>,
    mode: AlignClock,
    ports: [String; 3],
    notes: mpsc::UnboundedSender<Note>,
    status: Arc<Mutex<Status>>,
}

/// Most sender hosts remembered by the warning task.
const MAX_HOSTS: usize = 64;

impl Clocks {
    /// A watch over the key, MoCap and camera input ports, keeping `status`; the warning task
    /// to spawn (it asks `names` for the senders' hosts).
    pub fn new(
        ports: [&str; 3],
        params: &ClockParams,
        status: Arc<Mutex<Status>>,
        names: NameClient,
    ) -> Result<(Clocks, impl std::future::Future<Output = ()> + Send), ClockConfigError> {
        let watch = ClockWatch::new(params.config.clone(), ports.len())?;
        let (notes, rx) = mpsc::unbounded_channel();
        let task = warn_changes(rx, names, status.clone(), params.clone());
        Ok((
            Clocks {
                watch: Mutex::new(watch),
                mode: params.mode,
                ports: ports.map(str::to_string),
                notes,
                status,
            },
            task,
        ))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ClockWatch> {
        self.watch.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// One item of `stream` with the run watch's verdict: its clock sample is taken, and the
    /// verdict comes back with the time to align it by.
    pub fn take(&self, stream: StreamId, verdict: Verdict, arrival: f64, sender: &str) -> Verdict {
        let Verdict::Run {
            run,
            time: Some(time),
        } = verdict
        else {
            return verdict;
        };
        let (change, aligned, state, estimate) = {
            let mut w = self.lock();
            let change = w.observe(stream, time, arrival);
            let aligned = match self.mode {
                AlignClock::Off => Some(time),
                AlignClock::Auto => w.align_time(stream, time),
            };
            (change, aligned, w.state(stream), w.estimate(stream))
        };
        let timed = match aligned {
            None => Timed::Arrival,
            Some(t) if t != time => Timed::Corrected,
            Some(_) => Timed::Envelope,
        };
        {
            let mut st = self.status.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(c) = st.clocks.get_mut(stream.0) {
                c.state = state;
                c.estimate = estimate;
                c.timed = timed;
                if c.sender != sender {
                    c.sender = sender.to_string();
                    c.host.clear();
                }
            }
        }
        if let Some(change) = change {
            let _ = self.notes.send(Note {
                stream: stream.0,
                port: self.ports[stream.0].clone(),
                sender: sender.to_string(),
                change,
            });
        }
        Verdict::Run { run, time: aligned }
    }

    /// A new run (the input went back in time, or `reset`): every clock is learnt again.
    pub fn reset(&self) {
        self.lock().reset();
        let mut st = self.status.lock().unwrap_or_else(|e| e.into_inner());
        st.clocks = Default::default();
    }

    /// One stream was re-timed by the run watch: its clock is learnt again.
    pub fn reset_stream(&self, stream: StreamId) {
        self.lock().reset_stream(stream);
        let mut st = self.status.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(c) = st.clocks.get_mut(stream.0) {
            *c = ClockStatus::default();
        }
    }
}

/// The warning task: one line per state change, naming the stream, the sender and its host (as
/// the name server has it), and what to do.
async fn warn_changes(
    mut notes: mpsc::UnboundedReceiver<Note>,
    names: NameClient,
    status: Arc<Mutex<Status>>,
    params: ClockParams,
) {
    let mut hosts: HashMap<String, String> = HashMap::new();
    while let Some(n) = notes.recv().await {
        let host = match hosts.get(&n.sender) {
            Some(h) => h.clone(),
            None => {
                let asked = tokio::time::timeout(Duration::from_secs(2), names.query(&n.sender));
                let host = match asked.await {
                    Ok(Ok(Some(r))) => r.host,
                    _ => "an unknown host (not registered)".to_string(),
                };
                if hosts.len() >= MAX_HOSTS {
                    hosts.clear();
                }
                hosts.insert(n.sender.clone(), host.clone());
                host
            }
        };
        {
            let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(c) = st.clocks.get_mut(n.stream) {
                if c.sender == n.sender {
                    c.host = host.clone();
                }
            }
        }
        let line = change_line(&n.port, &n.sender, &host, &n.change, &params);
        match n.change.to {
            ClockState::Offset | ClockState::Unsynchronised => tracing::warn!("{line}"),
            _ => tracing::info!("{line}"),
        }
    }
}

/// What a state change means, and what to do about it.
fn change_line(port: &str, sender: &str, host: &str, c: &ClockChange, p: &ClockParams) -> String {
    let (offset, u) = (c.estimate.offset_s, c.estimate.uncertainty_s);
    let bound_ms = p.config.synchronised_s * 1e3;
    let unsync_s = p.config.unsynchronised_s;
    let head = format!(
        "{port}: the clock of {sender} on {host} is {} from this host's",
        offset_text(offset, u)
    );
    let auto = p.mode == AlignClock::Auto;
    match c.to {
        ClockState::Offset if auto => format!(
            "{head}, more than the {bound_ms:.0} ms bound: its envelopes are corrected by the \
             estimate (--align-clock auto, up to ±{unsync_s} s); synchronise that host's \
             clock (NTP) to need no correction"
        ),
        ClockState::Offset => format!(
            "{head}, more than the {bound_ms:.0} ms bound: its messages are aligned that far \
             off against the other streams; synchronise that host's clock (NTP), or run with \
             --align-clock auto to correct it"
        ),
        ClockState::Unsynchronised if auto => format!(
            "{head}, more than {unsync_s} s: unsynchronised (YARP 3.5 on Windows stamps with an \
             arbitrary epoch, yarp#3041; a replay keeps its recording's envelopes): its \
             messages are aligned by their arrival until `reset` or a restart; synchronise \
             that host's clock (NTP) for exact alignment"
        ),
        ClockState::Unsynchronised => format!(
            "{head}, more than {unsync_s} s: unsynchronised (YARP 3.5 on Windows stamps with an \
             arbitrary epoch, yarp#3041; a replay keeps its recording's envelopes, which is \
             fine when every stream is replayed): its messages are aligned by their envelopes \
             as they are; synchronise that host's clock (NTP), or run with --align-clock auto \
             to align them by arrival"
        ),
        ClockState::Synchronised if c.from == ClockState::Unknown => {
            format!("{head}: synchronised (within {bound_ms:.0} ms)")
        }
        ClockState::Synchronised => format!(
            "{head}: within the {bound_ms:.0} ms bound again, its envelopes are used as they are"
        ),
        ClockState::Unknown => format!("{head}: not known any more"),
    }
}

/// `+0.250 s ± 0.3 ms`.
fn offset_text(offset: f64, uncertainty: f64) -> String {
    if uncertainty.is_finite() {
        format!("{offset:+.4} s ± {:.1} ms", uncertainty * 1e3)
    } else {
        format!("{offset:+.4} s (one sample)")
    }
}

/// `status`'s lines about the streams' clocks, one per stream that sent something.
pub fn status_lines(st: &Status, names: [&str; 3]) -> Vec<String> {
    let mut lines = Vec::new();
    for (i, c) in st.clocks.iter().enumerate() {
        let Some(e) = c.estimate else { continue };
        let port = &st.streams[i].port;
        let host = if c.host.is_empty() {
            "?"
        } else {
            c.host.as_str()
        };
        let timed = match c.timed {
            Timed::Envelope => "aligned by envelope",
            Timed::Corrected => "envelopes corrected by the offset",
            Timed::Arrival => "aligned by arrival",
        };
        lines.push(format!(
            "clock {} {port}: {}; {} from this host's clock over {} messages, from {} on \
             {host}; {timed}",
            names[i],
            c.state,
            offset_text(e.offset_s, e.uncertainty_s),
            e.samples,
            c.sender,
        ));
    }
    lines
}

//! `careful record`: the project's `yarpdatadumper`. One input port per source (strict FIFO,
//! bounded), connected from each source over the admin `[add]` dialogue `yarp connect` uses; every
//! stream written in the dumper layout (`info.log` with connect/disconnect lines, `data.log`,
//! frames as `.ppm`/`.pgm`) by the session writer, plus `session.toml`.
//!
//! Nothing is lost under load: the ports' tasks hand messages to one writer thread through a
//! bounded channel; when the writer falls behind, the channel fills, the readers wait, the input
//! ports' FIFOs fill and the senders are held back over tcp (back-pressure rather than dropping).
//! Each time that happens it is counted and reported with the number of queued messages.
//!
//! A crash loses at most about [`RecordOptions::flush_interval`] (0.5 s) of data: a stream's
//! folder and `info.log` are written (atomically, fsync'd) as soon as its source connects, every
//! connection event rewrites `info.log` whole, `data.log` gets whole lines only and is flushed
//! at least every `flush_interval` (a timer wakes the writer when the data stops), and a message
//! that follows at least [`SPARSE_GAP`] of silence on its stream is flushed at once, so each key
//! press (seconds apart, every one a trial boundary) is on disk as soon as it is written while
//! 100 Hz MoCap is batched. `session.toml` is rewritten when a folder appears. What a `kill -9`
//! leaves is a session the readers open, an incomplete last line dropped with a warning.

use super::dumper::{dump_dir, DumpError, DumpOptions, DumpType, DumpWriter};
use super::format::{SessionFile, Source, StreamEntry, StreamKind, FORMAT_VERSION};
use super::fsutil::{self, Durability};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};
use tokio::sync::{mpsc, watch};
use yarp::input::InputPort;
use yarp::message::Delivery;
use yarp::nameclient::NameClient;
use yarp::port::{InputPolicy, PortOptions};
use yarp::remote::PortError;

use yarp_proto::carrier::Carrier;
use yarp_proto::image::Image;

/// Why recording could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A source name is invalid or given twice.
    #[error("source {0}")]
    Source(String),
    /// An input port could not be opened.
    #[error("port {port}: {source}")]
    Port {
        /// The port name.
        port: String,
        /// What failed.
        source: PortError,
    },
    /// Writing a stream failed.
    #[error(transparent)]
    Dump(#[from] DumpError),
    /// The output folder could not be prepared.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// `session.toml` could not be written.
    #[error(transparent)]
    Session(#[from] crate::session::format::SessionError),
    /// The writer thread died.
    #[error("the writer thread panicked")]
    Writer,
}

/// Settings of a recording.
#[derive(Clone, Debug)]
pub struct RecordOptions {
    /// The session folder to write (created if missing).
    pub out: PathBuf,
    /// The ports to record.
    pub sources: Vec<String>,
    /// Our input ports are named `prefix + source` (`/careful/record` + `/cam` = `/careful/record/cam`).
    pub prefix: String,
    /// Carrier asked for each connection.
    pub carrier: Carrier,
    /// Messages each input port holds before its senders wait.
    pub input_bound: usize,
    /// Messages queued towards the writer thread before the ports wait.
    pub writer_queue: usize,
    /// What to store; `None`: decided by the first message of each stream (image or Bottle).
    pub kind: Option<DumpType>,
    /// `--txTime`: always write the envelope time.
    pub tx_time: bool,
    /// `--rxTime`: always write the reception time.
    pub rx_time: bool,
    /// Port settings (the input policy is replaced by a bounded FIFO).
    pub port_options: PortOptions,
    /// Longest time a written message waits in memory before it is handed to the file system
    /// (what a crash of the recorder can lose).
    pub flush_interval: Duration,
}

/// A message that follows at least this much silence on its stream is flushed at once: sparse
/// streams (key presses) reach the disk message by message, dense ones are batched.
pub const SPARSE_GAP: Duration = Duration::from_millis(100);

impl RecordOptions {
    /// Defaults for recording `sources` into `out`: tcp, FIFO of 256, writer queue 1024, both
    /// stamps, type from the data, flushed at least every 0.5 s.
    pub fn new(out: impl Into<PathBuf>, sources: Vec<String>) -> RecordOptions {
        RecordOptions {
            out: out.into(),
            sources,
            prefix: "/careful/record".into(),
            carrier: Carrier::Tcp,
            input_bound: 256,
            writer_queue: 1024,
            kind: None,
            tx_time: true,
            rx_time: true,
            port_options: PortOptions::default(),
            flush_interval: Duration::from_millis(500),
        }
    }
}

/// Live counters of a recording (shared with the port tasks and the writer).
#[derive(Debug, Default)]
pub struct RecordCounters {
    /// Messages received, per stream.
    pub received: Vec<AtomicU64>,
    /// Messages written to disk, per stream.
    pub written: Vec<AtomicU64>,
    /// Times a port found the writer queue full and had to wait (back-pressure engaged).
    pub behind: AtomicU64,
    /// Most messages seen queued towards the writer.
    pub max_queued: AtomicUsize,
    last_warning: Mutex<Option<Instant>>,
}

impl RecordCounters {
    fn new(streams: usize) -> RecordCounters {
        RecordCounters {
            received: (0..streams).map(|_| AtomicU64::new(0)).collect(),
            written: (0..streams).map(|_| AtomicU64::new(0)).collect(),
            ..RecordCounters::default()
        }
    }

    /// Messages written so far over all streams.
    pub fn total_written(&self) -> u64 {
        self.written.iter().map(|w| w.load(Ordering::Relaxed)).sum()
    }

    /// Messages received so far over all streams.
    pub fn total_received(&self) -> u64 {
        self.received
            .iter()
            .map(|w| w.load(Ordering::Relaxed))
            .sum()
    }
}

/// What was recorded for one source.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamReport {
    /// The source port.
    pub source: String,
    /// The dumper folder written.
    pub dir: PathBuf,
    /// What it stores.
    pub kind: DumpType,
    /// Messages written.
    pub written: u64,
    /// Messages whose body could not be decoded as the folder's type (logged, not written).
    pub undecodable: u64,
    /// Messages not written because the folder failed (disk full, …); logged.
    pub lost: u64,
}

/// What a recording did.
#[derive(Clone, Debug)]
pub struct RecordReport {
    /// The session folder.
    pub out: PathBuf,
    /// Per source, in the order given.
    pub streams: Vec<StreamReport>,
    /// Times the writer was behind and the ports waited.
    pub behind: u64,
    /// Most messages queued towards the writer.
    pub max_queued: usize,
    /// Messages the input ports dropped (0 with the FIFO policy; counted in case).
    pub dropped: u64,
    /// The first write error, if any stream failed.
    pub error: Option<String>,
}

/// One item for the writer thread.
enum Record {
    Data {
        stream: usize,
        delivery: Delivery,
    },
    Connection {
        stream: usize,
        time: f64,
        source: String,
        connected: bool,
    },
    /// Wakes the writer so that it flushes on time when no data comes.
    Tick,
}

/// A running recording.
pub struct Recorder {
    out: PathBuf,
    counters: Arc<RecordCounters>,
    stop: watch::Sender<bool>,
    pumps: Vec<tokio::task::JoinHandle<u64>>,
    writer: std::thread::JoinHandle<Vec<StreamReport>>,
    port_names: Vec<String>,
    started: f64,
}

fn now_secs() -> f64 {
    secs(SystemTime::now())
}

fn secs(t: SystemTime) -> f64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Refuses a source list that is empty, names a port twice or holds a name YARP would refuse.
fn check_sources(sources: &[String]) -> Result<(), RecordError> {
    let mut seen = BTreeSet::new();
    for s in sources {
        yarp::remote::validate_name(s).map_err(|e| RecordError::Source(e.to_string()))?;
        if !seen.insert(s.clone()) {
            return Err(RecordError::Source(format!("{s} is given twice")));
        }
    }
    if sources.is_empty() {
        return Err(RecordError::Source("none given".into()));
    }
    Ok(())
}

/// Sends the writer a tick every quarter of the flush interval (10 to 100 ms), so it flushes
/// on time while no message comes.
fn spawn_ticker(tx: &mpsc::Sender<Record>, flush_interval: Duration) {
    // The ticker holds the channel only weakly: when the pumps are gone, the writer ends.
    let ticker = tx.downgrade();
    let every = (flush_interval / 4).clamp(Duration::from_millis(10), Duration::from_millis(100));
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(every);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tick.tick().await;
            let Some(tx) = ticker.upgrade() else { break };
            // A full queue means the writer is busy and checks the time anyway.
            let _ = tx.try_send(Record::Tick);
        }
    });
}

impl Recorder {
    /// Opens the input ports, starts the writer and asks every source to connect (sources not
    /// up yet are retried every half second until they connect).
    pub async fn start(names: &NameClient, opts: RecordOptions) -> Result<Recorder, RecordError> {
        check_sources(&opts.sources)?;
        std::fs::create_dir_all(&opts.out).map_err(|source| RecordError::Io {
            path: opts.out.clone(),
            source,
        })?;
        let mut port_opts = opts.port_options.clone();
        port_opts.input_policy = InputPolicy::Fifo {
            bound: opts.input_bound.max(1),
        };
        let mut ports = Vec::new();
        for s in &opts.sources {
            let name = format!("{}{s}", opts.prefix);
            let p = InputPort::open(&name, names, port_opts.clone())
                .await
                .map_err(|source| RecordError::Port {
                    port: name.clone(),
                    source,
                })?;
            ports.push(p);
        }
        let started = now_secs();
        let port_names = ports.iter().map(|p| p.name().to_string()).collect();
        let counters = Arc::new(RecordCounters::new(opts.sources.len()));
        let (tx, rx) = mpsc::channel(opts.writer_queue.max(1));
        let (stop, stop_rx) = watch::channel(false);
        let writer = {
            let wopts = opts.clone();
            let counters = counters.clone();
            std::thread::Builder::new()
                .name("careful-record-writer".into())
                .spawn(move || write_loop(rx, &wopts, &counters, started))
                .map_err(|source| RecordError::Io {
                    path: opts.out.clone(),
                    source,
                })?
        };
        spawn_ticker(&tx, opts.flush_interval);
        let mut pumps = Vec::new();
        for (stream, port) in ports.into_iter().enumerate() {
            let pump = Pump {
                stream,
                source: opts.sources[stream].clone(),
                carrier: opts.carrier,
                names: names.clone(),
                tx: tx.clone(),
                counters: counters.clone(),
                capacity: opts.writer_queue.max(1),
                close_timeout: opts.port_options.close_timeout,
            };
            // Connect before returning, so a caller that starts sending right after start()
            // loses nothing; failures are retried by the pump.
            let connected = pump.try_connect(&port, true).await;
            pumps.push(tokio::spawn(pump.run(port, stop_rx.clone(), connected)));
        }
        Ok(Recorder {
            out: opts.out,
            counters,
            stop,
            pumps,
            writer,
            port_names,
            started,
        })
    }

    /// The live counters.
    pub fn counters(&self) -> &RecordCounters {
        &self.counters
    }

    /// Our input ports' names, in source order.
    pub fn port_names(&self) -> &[String] {
        &self.port_names
    }

    /// Waits until `n` messages in total are written, up to `timeout`; returns whether they are.
    pub async fn wait_written(&self, n: u64, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        while self.counters.total_written() < n {
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        true
    }

    /// Stops: asks every source to disconnect, takes what is still queued, writes the
    /// disconnections, flushes every folder and writes `session.toml`.
    pub async fn stop(self) -> Result<RecordReport, RecordError> {
        let _ = self.stop.send(true);
        let mut dropped = 0;
        for p in self.pumps {
            dropped += p.await.unwrap_or(0);
        }
        let streams = tokio::task::spawn_blocking(move || self.writer.join())
            .await
            .map_err(|_| RecordError::Writer)?
            .map_err(|_| RecordError::Writer)?;
        let error = streams
            .iter()
            .find(|s| s.lost > 0)
            .map(|s| format!("{}: {} messages could not be written", s.source, s.lost));
        write_session_toml(&self.out, self.started, &streams)?;
        Ok(RecordReport {
            out: self.out,
            streams,
            behind: self.counters.behind.load(Ordering::Relaxed),
            max_queued: self.counters.max_queued.load(Ordering::Relaxed),
            dropped,
            error,
        })
    }
}

/// The task that moves one input port's messages to the writer and tracks its connections.
struct Pump {
    stream: usize,
    source: String,
    carrier: Carrier,
    names: NameClient,
    tx: mpsc::Sender<Record>,
    counters: Arc<RecordCounters>,
    capacity: usize,
    close_timeout: Duration,
}

impl Pump {
    /// Asks the source to connect to `port`; the first failure is logged at info, retries at
    /// debug level.
    async fn try_connect(&self, port: &InputPort, first: bool) -> bool {
        match port.connect_from(&self.source, self.carrier).await {
            Ok(()) => true,
            Err(e) if first => {
                tracing::info!(port = %port.name(), "cannot connect from {} yet: {e}; retrying every 0.5 s", self.source);
                false
            }
            Err(e) => {
                tracing::debug!(port = %port.name(), "still cannot connect from {}: {e}", self.source);
                false
            }
        }
    }

    async fn send(&self, rec: Record) {
        match self.tx.try_send(rec) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(rec)) => {
                self.counters.behind.fetch_add(1, Ordering::Relaxed);
                self.warn_behind();
                // Wait: the port's FIFO fills and the sender is held back, nothing is dropped.
                let _ = self.tx.send(rec).await;
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
        let queued = self.capacity - self.tx.capacity();
        self.counters
            .max_queued
            .fetch_max(queued, Ordering::Relaxed);
    }

    fn warn_behind(&self) {
        let mut last = self.counters.last_warning.lock().expect("warning lock");
        if last.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            *last = Some(Instant::now());
            tracing::warn!(
                "recorder: the disk writer is behind: {} messages queued for it ({} waits so far); \
                 holding back the senders instead of dropping, so nothing is lost (a faster disk \
                 or a larger --writer-queue avoids the wait)",
                self.capacity,
                self.counters.behind.load(Ordering::Relaxed)
            );
        }
    }

    async fn connection(&self, source: &str, connected: bool) {
        self.send(Record::Connection {
            stream: self.stream,
            time: now_secs(),
            source: source.to_string(),
            connected,
        })
        .await;
    }

    async fn data(&self, known: &mut BTreeSet<String>, d: Delivery) {
        if known.insert(d.source.clone()) {
            self.connection(&d.source, true).await;
        }
        self.counters.received[self.stream].fetch_add(1, Ordering::Relaxed);
        self.send(Record::Data {
            stream: self.stream,
            delivery: d,
        })
        .await;
    }

    async fn sync_sources(&self, port: &InputPort, known: &mut BTreeSet<String>) {
        let now: BTreeSet<String> = port.sources().into_iter().collect();
        for s in now.difference(known).cloned().collect::<Vec<_>>() {
            self.connection(&s, true).await;
            known.insert(s);
        }
        for s in known.difference(&now).cloned().collect::<Vec<_>>() {
            // Messages from it may still wait in the FIFO: take them before the disconnection.
            while let Some(d) = port.try_read() {
                self.data(known, d).await;
            }
            self.connection(&s, false).await;
            known.remove(&s);
        }
    }

    async fn run(self, port: InputPort, mut stop: watch::Receiver<bool>, connected: bool) -> u64 {
        let mut known = BTreeSet::new();
        let mut connected = connected;
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut last_try = Instant::now();
        loop {
            tokio::select! {
                biased;
                _ = stop.changed() => break,
                d = port.read() => match d {
                    Some(d) => self.data(&mut known, d).await,
                    None => break,
                },
                _ = tick.tick() => {
                    self.sync_sources(&port, &mut known).await;
                    if !connected && last_try.elapsed() >= Duration::from_millis(500) {
                        last_try = Instant::now();
                        connected = self.try_connect(&port, false).await;
                    }
                }
            }
        }
        // Graceful stop: ask the sources to disconnect (their queued messages still come in),
        // read until they are gone, then take what is left.
        for s in &known {
            let r = tokio::time::timeout(
                self.close_timeout,
                yarp::remote::disconnect(&self.names, s, port.name()),
            )
            .await;
            if !matches!(r, Ok(Ok(()))) {
                tracing::debug!(port = %port.name(), "could not ask {s} to disconnect");
            }
        }
        let deadline = Instant::now() + self.close_timeout;
        while !port.sources().is_empty() && Instant::now() < deadline {
            if let Some(d) = port.read_timeout(Duration::from_millis(20)).await {
                self.data(&mut known, d).await;
            }
        }
        while let Some(d) = port.try_read() {
            self.data(&mut known, d).await;
        }
        for s in std::mem::take(&mut known) {
            self.connection(&s, false).await;
        }
        let dropped = port.dropped();
        if dropped > 0 {
            tracing::warn!(
                port = %port.name(),
                "input port dropped {dropped} messages that came faster than the recorder took them; \
                 they are not in the recording (a larger --input-queue absorbs longer bursts)"
            );
        }
        if let Err(e) = port.close().await {
            tracing::debug!("closing the input port: {e}");
        }
        dropped
    }
}

/// One stream's folder on the writer thread, created when its source connects (`info.log` on
/// disk from then on). With the type decided by the data, the folder starts as a Bottle folder
/// and is retyped by the first message.
struct StreamWriter {
    source: String,
    writer: Option<DumpWriter>,
    /// Whether the folder's type is settled (given by the options, or seen in a message).
    typed: bool,
    /// Arrival of the stream's previous message (for [`SPARSE_GAP`]).
    last_arrival: Option<SystemTime>,
    /// The folder was created or retyped since `session.toml` was last written.
    layout_changed: bool,
    report: StreamReport,
    failed: bool,
}

impl StreamWriter {
    fn open(&mut self, kind: DumpType, opts: &RecordOptions) -> Result<(), DumpError> {
        let dopts = DumpOptions {
            kind,
            tx_time: opts.tx_time,
            rx_time: opts.rx_time,
            overwrite: false,
        };
        let dir = dump_dir(&opts.out, &self.source, false);
        let w = DumpWriter::create_durable(&dir, dopts, Durability::PowerLoss)?;
        self.report.dir = w.dir().to_path_buf();
        self.report.kind = kind;
        self.writer = Some(w);
        self.layout_changed = true;
        Ok(())
    }

    fn fail(&mut self, e: DumpError) {
        if !self.failed {
            tracing::error!(
                "recorder: {}: {e}; further messages of this stream are lost (counted); \
                 free disk space or fix the folder's permissions and record again",
                self.source
            );
        }
        self.failed = true;
    }

    /// Settles the folder's type at the first message: creates the folder, or retypes the
    /// one made at the connection.
    fn settle_type(&mut self, d: &Delivery, opts: &RecordOptions) -> Result<(), DumpError> {
        // The type of the folder follows the first message: a valid image header or a Bottle.
        let kind = opts.kind.unwrap_or(if Image::decode(&d.body).is_ok() {
            DumpType::Image
        } else {
            DumpType::Bottle
        });
        match &mut self.writer {
            None => self.open(kind, opts)?,
            Some(w) if w.kind() != kind => {
                w.retype(kind)?;
                self.report.kind = kind;
                self.layout_changed = true;
            }
            Some(_) => {}
        }
        self.typed = true;
        Ok(())
    }

    fn data(
        &mut self,
        d: &Delivery,
        opts: &RecordOptions,
        counters: &RecordCounters,
        stream: usize,
    ) {
        if self.failed {
            self.report.lost += 1;
            return;
        }
        if !self.typed || self.writer.is_none() {
            if let Err(e) = self.settle_type(d, opts) {
                self.fail(e);
                self.report.lost += 1;
                return;
            }
        }
        let image = self.report.kind.is_image();
        let w = self.writer.as_mut().expect("opened above");
        let rx = secs(d.arrival);
        let result = if image {
            match d.image() {
                Ok(img) => w.write_image(d.stamp, rx, &img),
                Err(e) => {
                    self.undecodable(format!("not an image: {e}"));
                    return;
                }
            }
        } else {
            match d.bottle() {
                Ok(b) => w.write_bottle(d.stamp, rx, &b),
                Err(e) => {
                    self.undecodable(format!("not a Bottle: {e}"));
                    return;
                }
            }
        };
        match result {
            Ok(()) => {
                self.report.written += 1;
                counters.written[stream].fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                self.fail(e);
                self.report.lost += 1;
                return;
            }
        }
        let sparse = self.last_arrival.is_none_or(|prev| {
            d.arrival
                .duration_since(prev)
                .is_ok_and(|gap| gap >= SPARSE_GAP)
        });
        self.last_arrival = Some(d.arrival);
        if sparse {
            self.flush();
        }
    }

    /// Hands buffered lines to the file system.
    fn flush(&mut self) {
        if let Some(w) = &mut self.writer {
            if w.has_unflushed() {
                if let Err(e) = w.flush() {
                    self.fail(e);
                }
            }
        }
    }

    fn undecodable(&mut self, why: String) {
        if self.report.undecodable == 0 {
            tracing::warn!(
                "recorder: {}: message {why}; skipped (counted); record this port with the \
                 matching --type, or in its own session",
                self.source
            );
        }
        self.report.undecodable += 1;
    }

    fn connection(&mut self, time: f64, source: String, connected: bool, opts: &RecordOptions) {
        if self.failed {
            return;
        }
        if self.writer.is_none() {
            // The folder and info.log exist from the connection on; a folder whose type comes
            // from the data starts as Bottles (retyped by the first message if need be).
            if let Err(e) = self.open(opts.kind.unwrap_or(DumpType::Bottle), opts) {
                self.fail(e);
                return;
            }
        }
        let w = self.writer.as_mut().expect("opened above");
        if let Err(e) = w.connection(time, &source, connected) {
            self.fail(e);
        }
    }

    fn finish(mut self, opts: &RecordOptions) -> StreamReport {
        if self.writer.is_none() && !self.failed {
            // Never connected: still leave the folder.
            let kind = opts.kind.unwrap_or(DumpType::Bottle);
            if let Err(e) = self.open(kind, opts) {
                self.fail(e);
            }
        }
        if let Some(w) = self.writer.take() {
            if let Err(e) = w.finish() {
                self.fail(e);
            }
        }
        self.report
    }
}

fn write_loop(
    mut rx: mpsc::Receiver<Record>,
    opts: &RecordOptions,
    counters: &RecordCounters,
    started: f64,
) -> Vec<StreamReport> {
    let mut streams: Vec<StreamWriter> = opts
        .sources
        .iter()
        .map(|s| StreamWriter {
            source: s.clone(),
            writer: None,
            typed: opts.kind.is_some(),
            last_arrival: None,
            layout_changed: false,
            report: StreamReport {
                source: s.clone(),
                dir: dump_dir(&opts.out, s, false),
                kind: opts.kind.unwrap_or(DumpType::Bottle),
                written: 0,
                undecodable: 0,
                lost: 0,
            },
            failed: false,
        })
        .collect();
    let mut last_flush = Instant::now();
    while let Some(rec) = rx.blocking_recv() {
        match rec {
            Record::Data { stream, delivery } => {
                streams[stream].data(&delivery, opts, counters, stream)
            }
            Record::Connection {
                stream,
                time,
                source,
                connected,
            } => streams[stream].connection(time, source, connected, opts),
            Record::Tick => {}
        }
        if streams.iter().any(|s| s.layout_changed) {
            // A crash from here on leaves a session.toml naming the folders made so far.
            let opened: Vec<StreamReport> = streams
                .iter_mut()
                .filter(|s| s.writer.is_some())
                .map(|s| {
                    s.layout_changed = false;
                    s.report.clone()
                })
                .collect();
            if let Err(e) = write_session_toml(&opts.out, started, &opened) {
                tracing::warn!(
                    "recorder: {e}; the data keeps being recorded and session.toml is written \
                     again when the recording stops (check the disk if that fails too)"
                );
            }
        }
        if last_flush.elapsed() >= opts.flush_interval {
            for s in &mut streams {
                s.flush();
            }
            last_flush = Instant::now();
        }
    }
    streams.into_iter().map(|s| s.finish(opts)).collect()
}

/// Writes `session.toml`: a recorded session, labels unknown, one stream per source.
fn write_session_toml(
    out: &Path,
    started: f64,
    streams: &[StreamReport],
) -> Result<(), RecordError> {
    let entries = streams
        .iter()
        .map(|s| StreamEntry {
            port: s.source.clone(),
            folder: s
                .dir
                .strip_prefix(out)
                .unwrap_or(&s.dir)
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/"),
            kind: if s.kind.is_image() {
                StreamKind::Camera
            } else {
                StreamKind::Other
            },
            layout: None,
            rate_hz: None,
        })
        .collect();
    let file = SessionFile {
        format: FORMAT_VERSION,
        subject: None,
        labels_known: false,
        source: Source::Record { started },
        streams: entries,
        trials: Vec::new(),
    };
    let path = out.join(super::format::FILE_NAME);
    fsutil::write_atomic(&path, file.to_toml().as_bytes(), Durability::PowerLoss).map_err(
        |source| {
            RecordError::Session(crate::session::format::SessionError::Io {
                path: path.clone(),
                source,
            })
        },
    )
}

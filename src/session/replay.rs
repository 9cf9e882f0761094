//! `careful replay`: plays a session (dumper folders, one per stream) onto YARP output ports with
//! the original envelopes and the original relative timing.
//!
//! The scheduling is sans-IO: [`StreamSource::discover`] finds the streams, [`DataLogReader`]
//! reads one `data.log` lazily, [`Schedule`] merges all streams into one time-ordered sequence of
//! (due offset, stream, entry) without loading whole logs, and [`Pacer`] turns a due offset into
//! an absolute send instant (start + offset, so errors never accumulate). [`play`] runs that on
//! tokio over any [`MessageSink`]; [`PortSink`] is the sink made of real [`OutputPort`]s.
//!
//! Measured on the shared 2-core machine under load (`cargo bench --bench replay`, 100 Hz
//! Bottles + 30 Hz 320×240 frames): lateness against the schedule p50 ≈ 0 ms, p99 ≈ 3 ms at 1×
//! with the final yield-spin (p50 ≈ 1.4 ms sleeping only); as fast as possible ≈ 8 000 Bottles/s
//! and ≈ 5 000 frames/s into a draining reader.

use super::dumper::{
    parse_data_line, BottleParse, DumpError, DumpFolder, DumpType, Entry, InfoLog, Payload,
    StampMode,
};
use super::format::SessionFile;
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::fs::{self, File};
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use yarp::nameclient::NameClient;
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp::remote::PortError;
use yarp_proto::stamp::Stamp;

/// Longest `data.log` line accepted (a Bottle line of a 320×240 float image is ~2 MB).
pub const MAX_LINE_BYTES: u64 = 64 << 20;

/// Why a replay could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A dumper folder or file is unreadable or malformed.
    #[error(transparent)]
    Dump(#[from] DumpError),
    /// The path holds no dumper folder (no `info.log` + `data.log`).
    #[error("{}: no dumper folder (info.log + data.log) found", .0.display())]
    NoStreams(PathBuf),
    /// A port-name remapping is malformed or produces an invalid or duplicate name.
    #[error("port names: {0}")]
    Names(String),
    /// An output port could not be opened.
    #[error("port {port}: {source}")]
    Port {
        /// The port name.
        port: String,
        /// What failed.
        source: PortError,
    },
    /// The session's `session.toml` is malformed.
    #[error(transparent)]
    Session(#[from] crate::session::format::SessionError),
    /// A speed factor that is not a positive finite number.
    #[error("speed {0} is not a positive finite factor")]
    BadSpeed(f64),
}

// ---------------------------------------------------------------------------------------------
// Streams

/// One recorded stream: a dumper folder and the port it is replayed as.
#[derive(Clone, Debug)]
pub struct StreamSource {
    /// The dumper folder.
    pub dir: PathBuf,
    /// The folder relative to the session (`"."` for a single-folder session), `/`-separated.
    pub folder: String,
    /// The original port name: the first connected sender in `info.log`, else the stream's
    /// port in `session.toml`, else `/<folder>`.
    pub port: String,
    /// The folder's `info.log`.
    pub info: InfoLog,
}

impl StreamSource {
    /// Reads one dumper folder's `info.log` (`folder` names it relative to the session).
    pub fn open(dir: &Path, folder: &str) -> Result<StreamSource, ReplayError> {
        let info_path = dir.join("info.log");
        let text = fs::read_to_string(&info_path).map_err(|source| DumpError::Io {
            path: info_path.clone(),
            source,
        })?;
        let info = super::dumper::parse_info(&text, &info_path)?;
        let port = match info.source_port() {
            Some(p) => p.to_string(),
            None if folder == "." => {
                let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("replay");
                format!("/{name}")
            }
            None => format!("/{folder}"),
        };
        Ok(StreamSource {
            dir: dir.to_path_buf(),
            folder: folder.to_string(),
            port,
            info,
        })
    }

    /// The streams of a session folder (every sub-folder, at any depth, holding `info.log` and
    /// `data.log`, in path order), or the single stream when `path` itself is a dumper folder.
    pub fn discover(path: &Path) -> Result<Vec<StreamSource>, ReplayError> {
        if is_dump_folder(path) {
            return Ok(vec![StreamSource::open(path, ".")?]);
        }
        let mut found = Vec::new();
        walk(path, path, &mut found, 0)?;
        if found.is_empty() {
            return Err(ReplayError::NoStreams(path.to_path_buf()));
        }
        found.sort_by(|a, b| a.folder.cmp(&b.folder));
        // Folders whose info.log names no sender take their port from session.toml, if any.
        if path.join(super::format::FILE_NAME).is_file() {
            let file = SessionFile::read(path)?;
            for s in &mut found {
                if s.info.source_port().is_none() {
                    if let Some(e) = file.streams.iter().find(|e| e.folder == s.folder) {
                        s.port = e.port.clone();
                    }
                }
            }
        }
        Ok(found)
    }

    /// A lazy reader of this stream's `data.log`.
    pub fn reader(&self) -> Result<DataLogReader, ReplayError> {
        Ok(DataLogReader::open(
            &self.dir.join("data.log"),
            self.info.kind,
            self.info.stamp_mode,
        )?)
    }
}

fn is_dump_folder(dir: &Path) -> bool {
    dir.join("info.log").is_file() && dir.join("data.log").is_file()
}

/// Nesting deeper than this is not a session layout (and guards against link loops).
const MAX_DEPTH: usize = 16;

fn walk(
    root: &Path,
    dir: &Path,
    out: &mut Vec<StreamSource>,
    depth: usize,
) -> Result<(), ReplayError> {
    if depth > MAX_DEPTH {
        return Ok(());
    }
    let read = fs::read_dir(dir).map_err(|source| DumpError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut subdirs: Vec<PathBuf> = read
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    subdirs.sort();
    for sub in subdirs {
        if is_dump_folder(&sub) {
            let rel = sub
                .strip_prefix(root)
                .unwrap_or(&sub)
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/");
            out.push(StreamSource::open(&sub, &rel)?);
        }
        // A dumper folder may hold nested ones (ports `/a` and `/a/b`).
        walk(root, &sub, out, depth + 1)?;
    }
    Ok(())
}

/// Reads a `data.log` one line at a time, so a long recording is never held in memory.
pub struct DataLogReader {
    path: PathBuf,
    reader: BufReader<File>,
    kind: DumpType,
    mode: StampMode,
    line: usize,
    buf: Vec<u8>,
    failed: bool,
    torn_tail: Option<usize>,
    parse: BottleParse,
}

impl DataLogReader {
    /// Opens `path` for a folder of the given type and stamp mode.
    pub fn open(path: &Path, kind: DumpType, mode: StampMode) -> Result<DataLogReader, DumpError> {
        let file = File::open(path).map_err(|source| DumpError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(DataLogReader {
            path: path.to_path_buf(),
            reader: BufReader::with_capacity(64 << 10, file),
            kind,
            mode,
            line: 0,
            buf: Vec::new(),
            failed: false,
            torn_tail: None,
            parse: BottleParse::default(),
        })
    }

    /// Parses Bottle payloads as `parse` says (the default takes the fast path for numbers).
    pub fn with_parse(mut self, parse: BottleParse) -> DataLogReader {
        self.parse = parse;
        self
    }

    /// The line number of an incomplete last line that was dropped, once the reader got there.
    pub fn torn_tail(&self) -> Option<usize> {
        self.torn_tail
    }

    fn syntax(&self, detail: String) -> DumpError {
        DumpError::Syntax {
            path: self.path.clone(),
            line: self.line,
            detail,
        }
    }

    fn next_entry(&mut self) -> Option<Result<Entry, DumpError>> {
        loop {
            self.buf.clear();
            self.line += 1;
            let n = match (&mut self.reader)
                .take(MAX_LINE_BYTES + 1)
                .read_until(b'\n', &mut self.buf)
            {
                Ok(n) => n,
                Err(source) => {
                    return Some(Err(DumpError::Io {
                        path: self.path.clone(),
                        source,
                    }))
                }
            };
            if n == 0 {
                return None;
            }
            if self.buf.len() as u64 > MAX_LINE_BYTES {
                return Some(Err(
                    self.syntax(format!("line longer than {MAX_LINE_BYTES} bytes"))
                ));
            }
            if self.buf.last() != Some(&b'\n') {
                // The end of the file without a newline: a line the writer never finished (a
                // crash); dropped, as the whole-folder reader does.
                if !self.buf.iter().all(u8::is_ascii_whitespace) {
                    super::dumper::warn_torn_tail(&self.path, self.line, self.buf.len());
                    self.torn_tail = Some(self.line);
                }
                return None;
            }
            let Ok(text) = std::str::from_utf8(&self.buf) else {
                return Some(Err(self.syntax("line is not UTF-8 text".into())));
            };
            if text.trim().is_empty() {
                continue;
            }
            // The folder's own line parser (the line is whole: it ends in '\n').
            let raw = text.strip_suffix('\n').unwrap_or(text);
            let raw = raw.strip_suffix('\r').unwrap_or(raw);
            return Some(parse_data_line(
                raw, self.line, self.kind, self.mode, &self.path, self.parse,
            ));
        }
    }
}

impl Iterator for DataLogReader {
    type Item = Result<Entry, DumpError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let r = self.next_entry();
        if matches!(r, Some(Err(_))) {
            self.failed = true;
        }
        r
    }
}

/// The time an entry is scheduled by: the envelope (tx) time when valid, else the reception time.
pub fn schedule_time(entry: &Entry, mode: StampMode) -> f64 {
    if entry.seq >= 0 {
        entry.time
    } else {
        entry.rx_time(mode).unwrap_or(entry.time)
    }
}

// ---------------------------------------------------------------------------------------------
// Port names

/// How stream port names become replay port names: `--map OLD=NEW` rules (OLD is a port name or
/// a folder), then `--prefix P` prepended to every name.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PortMap {
    /// (old, new) pairs; the first rule whose old name equals the stream's port or folder wins.
    pub rules: Vec<(String, String)>,
    /// Prepended to every resulting name (`/replay` + `/cam` = `/replay/cam`).
    pub prefix: Option<String>,
}

impl PortMap {
    /// Parses `--map` values of the form `OLD=NEW`.
    pub fn parse(maps: &[String], prefix: Option<String>) -> Result<PortMap, ReplayError> {
        let mut rules = Vec::new();
        for m in maps {
            let (old, new) = m
                .split_once('=')
                .ok_or_else(|| ReplayError::Names(format!("--map {m:?}: expected OLD=NEW")))?;
            if old.is_empty() || new.is_empty() {
                return Err(ReplayError::Names(format!(
                    "--map {m:?}: OLD and NEW must not be empty"
                )));
            }
            rules.push((old.to_string(), new.to_string()));
        }
        if let Some(p) = &prefix {
            if !p.starts_with('/') || p.ends_with('/') {
                return Err(ReplayError::Names(format!(
                    "--prefix {p:?}: must start with '/' and not end with '/'"
                )));
            }
        }
        Ok(PortMap { rules, prefix })
    }

    /// The replay port name for a stream.
    pub fn name_for(&self, stream: &StreamSource) -> String {
        let base = self
            .rules
            .iter()
            .find(|(old, _)| {
                *old == stream.port
                    || *old == stream.folder
                    || old.trim_matches('/') == stream.folder
            })
            .map(|(_, new)| new.clone())
            .unwrap_or_else(|| stream.port.clone());
        match &self.prefix {
            Some(p) => format!("{p}{base}"),
            None => base,
        }
    }

    /// The replay port names of all streams, checked: valid YARP names, no two alike, and every
    /// rule used.
    pub fn names_for(&self, streams: &[StreamSource]) -> Result<Vec<String>, ReplayError> {
        let names: Vec<String> = streams.iter().map(|s| self.name_for(s)).collect();
        for (i, n) in names.iter().enumerate() {
            yarp::remote::validate_name(n)
                .map_err(|e| ReplayError::Names(format!("stream {}: {e}", streams[i].folder)))?;
            if let Some(j) = names[..i].iter().position(|m| m == n) {
                return Err(ReplayError::Names(format!(
                    "streams {} and {} would both be replayed on {n}; use --map FOLDER=NAME",
                    streams[j].folder, streams[i].folder
                )));
            }
        }
        for (old, _) in &self.rules {
            let used = streams
                .iter()
                .any(|s| *old == s.port || *old == s.folder || old.trim_matches('/') == s.folder);
            if !used {
                return Err(ReplayError::Names(format!(
                    "--map {old}=…: no stream has that port or folder"
                )));
            }
        }
        Ok(names)
    }
}

// ---------------------------------------------------------------------------------------------
// Schedule

/// One message of the merged schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct Scheduled {
    /// When to send it, from the replay's start, at the schedule's speed.
    pub due: Duration,
    /// Seconds after the session's first message, at the original pace.
    pub offset: f64,
    /// Index of the stream (into the list the schedule was built from).
    pub stream: usize,
    /// The envelope to send (the original tx Stamp; `None` when the message had none).
    pub envelope: Option<Stamp>,
    /// The `data.log` line.
    pub entry: Entry,
}

struct Head {
    time: f64,
    stream: usize,
    entry: Entry,
}

impl PartialEq for Head {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Head {}
impl PartialOrd for Head {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Head {
    /// Reversed, so the max-heap pops the earliest; ties go to the lower stream index.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .time
            .total_cmp(&self.time)
            .then_with(|| other.stream.cmp(&self.stream))
    }
}

/// All streams merged into one time-ordered sequence (a k-way merge holding one pending entry
/// per stream). Yields an error, then ends, when a `data.log` line is malformed.
pub struct Schedule {
    readers: Vec<DataLogReader>,
    modes: Vec<StampMode>,
    heap: BinaryHeap<Head>,
    t0: f64,
    speed: f64,
    pending_error: Option<DumpError>,
    done: bool,
}

impl Schedule {
    /// The schedule of `streams` at `speed` (2.0 = twice as fast).
    pub fn new(streams: &[StreamSource], speed: f64) -> Result<Schedule, ReplayError> {
        let readers = streams
            .iter()
            .map(StreamSource::reader)
            .collect::<Result<Vec<_>, _>>()?;
        let modes = streams.iter().map(|s| s.info.stamp_mode).collect();
        Schedule::from_readers(readers, modes, speed)
    }

    /// The schedule of already opened readers (`modes[i]` is reader i's stamp mode).
    pub fn from_readers(
        readers: Vec<DataLogReader>,
        modes: Vec<StampMode>,
        speed: f64,
    ) -> Result<Schedule, ReplayError> {
        if !(speed.is_finite() && speed > 0.0) {
            return Err(ReplayError::BadSpeed(speed));
        }
        let mut s = Schedule {
            readers,
            modes,
            heap: BinaryHeap::new(),
            t0: 0.0,
            speed,
            pending_error: None,
            done: false,
        };
        for i in 0..s.readers.len() {
            s.refill(i)?;
        }
        s.t0 = s.heap.peek().map(|h| h.time).unwrap_or(0.0);
        Ok(s)
    }

    /// Session time of the first message (seconds, the recording's clock).
    pub fn start_time(&self) -> f64 {
        self.t0
    }

    /// The speed factor.
    pub fn speed(&self) -> f64 {
        self.speed
    }

    fn refill(&mut self, stream: usize) -> Result<(), DumpError> {
        match self.readers[stream].next() {
            None => Ok(()),
            Some(Err(e)) => Err(e),
            Some(Ok(entry)) => {
                let time = schedule_time(&entry, self.modes[stream]);
                self.heap.push(Head {
                    time,
                    stream,
                    entry,
                });
                Ok(())
            }
        }
    }

    /// The due offset of a session time at this schedule's speed (earlier than the start: 0).
    pub fn due_of(&self, time: f64) -> Duration {
        let offset = (time - self.t0).max(0.0);
        Duration::try_from_secs_f64(offset / self.speed).unwrap_or(Duration::MAX)
    }
}

impl Iterator for Schedule {
    type Item = Result<Scheduled, DumpError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        if let Some(e) = self.pending_error.take() {
            self.done = true;
            return Some(Err(e));
        }
        let Some(head) = self.heap.pop() else {
            self.done = true;
            return None;
        };
        if let Err(e) = self.refill(head.stream) {
            // Send what is due first; the error ends the schedule right after.
            self.pending_error = Some(e);
        }
        let mode = self.modes[head.stream];
        Some(Ok(Scheduled {
            due: self.due_of(head.time),
            offset: head.time - self.t0,
            stream: head.stream,
            envelope: head.entry.envelope(mode),
            entry: head.entry,
        }))
    }
}

// ---------------------------------------------------------------------------------------------
// Pacing

/// Turns due offsets into absolute send instants against one start instant. Every target is
/// `start + due`, computed afresh, so lateness of one message never shifts the next.
#[derive(Clone, Copy, Debug)]
pub struct Pacer {
    start: Instant,
}

impl Pacer {
    /// A pacer whose offset 0 is `start`.
    pub fn new(start: Instant) -> Pacer {
        Pacer { start }
    }

    /// The start instant.
    pub fn start(&self) -> Instant {
        self.start
    }

    /// The instant a message due at `due` must be sent.
    pub fn target(&self, due: Duration) -> Instant {
        self.start.checked_add(due).unwrap_or(self.start)
    }

    /// How long to sleep at `now` before sending a message due at `due` (zero if already late).
    pub fn wait(&self, due: Duration, now: Instant) -> Duration {
        self.target(due).saturating_duration_since(now)
    }

    /// How late a message due at `due` is when sent at `sent` (zero if early or on time).
    pub fn lateness(&self, due: Duration, sent: Instant) -> Duration {
        sent.saturating_duration_since(self.target(due))
    }
}

/// How the replay is paced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// Original timing scaled by a speed factor (1.0 = real time).
    Clock {
        /// Speed factor.
        speed: f64,
    },
    /// As fast as the readers take the messages (back-pressure instead of the clock).
    Readers,
}

/// Settings of one replay run.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// How the replay is paced.
    pub pace: Pace,
    /// Messages prepared (loaded, encoded) ahead of their send time; bounds the memory used by
    /// images waiting to be sent (32 frames of 320×240 RGB ≈ 7 MB). At 10× a lookahead of 8
    /// let the image loading show in the p99 lateness (3 ms against 0.14 ms with 64).
    pub lookahead: usize,
    /// The last stretch before a send instant is spent yielding instead of sleeping, because the
    /// timer is only millisecond-accurate (zero: sleep only).
    pub spin: Duration,
    /// Keep every message's lateness in the report (for benchmarks).
    pub keep_lateness: bool,
    /// Progress display (hidden by default).
    pub progress: indicatif::ProgressBar,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            pace: Pace::Clock { speed: 1.0 },
            lookahead: 32,
            spin: Duration::from_micros(1500),
            keep_lateness: false,
            progress: indicatif::ProgressBar::hidden(),
        }
    }
}

/// What a replay did.
#[derive(Clone, Debug, Default)]
pub struct ReplayReport {
    /// Messages sent, per stream.
    pub sent: Vec<u64>,
    /// Largest lateness against the schedule.
    pub max_late: Duration,
    /// Sum of lateness (for the mean).
    pub total_late: Duration,
    /// Each message's lateness, in send order, when asked for.
    pub lateness: Vec<Duration>,
    /// Wall time from start to the last send.
    pub elapsed: Duration,
}

impl ReplayReport {
    /// Messages sent over all streams.
    pub fn total(&self) -> u64 {
        self.sent.iter().sum()
    }
}

// ---------------------------------------------------------------------------------------------
// Sending

/// A message ready to send: its stream, envelope, wire body and schedule.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// When it is due.
    pub due: Duration,
    /// Stream index.
    pub stream: usize,
    /// Envelope to attach (an invalid Stamp for messages recorded without one).
    pub envelope: Option<Stamp>,
    /// The body.
    pub payload: yarp::message::Payload,
}

/// Where replayed messages go: one output per stream.
pub trait MessageSink: Sync {
    /// Sends one message on stream `stream`'s output.
    fn send(&self, stream: usize, payload: yarp::message::Payload, envelope: Option<Stamp>);

    /// Resolves when stream `stream`'s readers can take another message without any being
    /// dropped (for [`Pace::Readers`]).
    fn ready(&self, stream: usize) -> impl std::future::Future<Output = ()> + Send;
}

/// Builds the wire message of a scheduled entry: Bottles encoded, images loaded from their file
/// in the pixel code they were received with (`bgr` frames are stored as RGB PPM files), and
/// the envelope made explicit.
pub fn prepare(item: Scheduled, folders: &[DumpFolder]) -> Result<Prepared, DumpError> {
    let payload = match &item.entry.payload {
        Payload::Bottle(b) => yarp::message::Payload::from(b),
        Payload::Image { .. } => {
            yarp::message::Payload::from(folders[item.stream].load_image_as_received(&item.entry)?)
        }
    };
    Ok(Prepared {
        due: item.due,
        stream: item.stream,
        // A message recorded without a valid envelope goes out with an explicit invalid Stamp:
        // a YARP reader keeps the previous message's envelope when one carries none, so a real
        // yarpdatadumper would otherwise store the stale count and time.
        envelope: Some(item.envelope.unwrap_or(Stamp::INVALID)),
        payload,
    })
}

/// The streams as dumper folders without their index (the entries come from the schedule).
fn folder_shells(streams: &[StreamSource]) -> Vec<DumpFolder> {
    streams
        .iter()
        .map(|s| DumpFolder {
            dir: s.dir.clone(),
            info: s.info.clone(),
            entries: Vec::new(),
            torn_tail: None,
        })
        .collect()
}

/// Plays `schedule` into `sink`. Files are read and images loaded on a blocking thread at most
/// `opts.lookahead` messages ahead of the sender; the sender waits on the clock (or on the
/// readers) and sends.
pub async fn play<S: MessageSink>(
    schedule: Schedule,
    streams: &[StreamSource],
    sink: &S,
    opts: &ReplayOptions,
) -> Result<ReplayReport, ReplayError> {
    let (tx, mut rx) =
        tokio::sync::mpsc::channel::<Result<Prepared, DumpError>>(opts.lookahead.max(1));
    let folders = folder_shells(streams);
    let producer = tokio::task::spawn_blocking(move || {
        for item in schedule {
            let prepared = item.and_then(|i| prepare(i, &folders));
            let stop = prepared.is_err();
            if tx.blocking_send(prepared).is_err() || stop {
                return;
            }
        }
    });
    let mut report = ReplayReport {
        sent: vec![0; streams.len()],
        ..ReplayReport::default()
    };
    let pacer = Pacer::new(Instant::now());
    let mut result = Ok(());
    while let Some(next) = rx.recv().await {
        let msg = match next {
            Ok(m) => m,
            Err(e) => {
                result = Err(ReplayError::Dump(e));
                break;
            }
        };
        match opts.pace {
            Pace::Clock { .. } => sleep_until(&pacer, msg.due, opts.spin).await,
            Pace::Readers => sink.ready(msg.stream).await,
        }
        let sent = Instant::now();
        sink.send(msg.stream, msg.payload, msg.envelope);
        if let Pace::Clock { .. } = opts.pace {
            let late = pacer.lateness(msg.due, sent);
            report.max_late = report.max_late.max(late);
            report.total_late += late;
            if opts.keep_lateness {
                report.lateness.push(late);
            }
        }
        report.sent[msg.stream] += 1;
        opts.progress.inc(1);
    }
    report.elapsed = pacer.start().elapsed();
    drop(rx);
    let _ = producer.await;
    result.map(|()| report)
}

/// Sleeps until `pacer.target(due)`: the timer for all but the last `spin`, then yields.
async fn sleep_until(pacer: &Pacer, due: Duration, spin: Duration) {
    let target = pacer.target(due);
    let coarse = target.checked_sub(spin).unwrap_or(target);
    if Instant::now() < coarse {
        tokio::time::sleep_until(tokio::time::Instant::from_std(coarse)).await;
    }
    while Instant::now() < target {
        tokio::task::yield_now().await;
    }
}

/// The replay's output ports, one per stream.
pub struct PortSink {
    ports: Vec<OutputPort>,
    high_water: usize,
}

impl PortSink {
    /// Opens one output port per name; `opts.reader_queue` bounds each reader's queue, and
    /// [`Pace::Readers`] keeps every queue below half of it so nothing is dropped.
    pub async fn open(
        names: &[String],
        client: &NameClient,
        opts: PortOptions,
    ) -> Result<PortSink, ReplayError> {
        let high_water = (opts.reader_queue / 2).max(1);
        let mut ports = Vec::with_capacity(names.len());
        for n in names {
            let p = OutputPort::open(n, client, opts.clone())
                .await
                .map_err(|source| ReplayError::Port {
                    port: n.clone(),
                    source,
                })?;
            ports.push(p);
        }
        Ok(PortSink { ports, high_water })
    }

    /// The ports, in stream order.
    pub fn ports(&self) -> &[OutputPort] {
        &self.ports
    }

    /// Waits until every port has at least one reader, up to `timeout`; returns whether they do.
    pub async fn wait_for_readers(&self, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            if self.ports.iter().all(|p| !p.outputs().is_empty()) {
                return true;
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// Messages dropped for slow readers, per port (summed over its readers).
    pub fn dropped(&self) -> Vec<u64> {
        self.ports
            .iter()
            .map(|p| p.outputs().iter().map(|o| o.dropped).sum())
            .collect()
    }

    /// Waits until every queued message is sent (up to `timeout` per port), then closes the
    /// ports (readers get `q`).
    pub async fn close(self, timeout: Duration) -> Result<(), PortError> {
        for p in &self.ports {
            if !p.flush(timeout).await {
                tracing::warn!(
                    port = %p.name(),
                    "readers did not take every message before close: the last ones may be \
                     missing on their side (a slow or stalled reader; `--as-fast-as-possible` \
                     waits for readers)"
                );
            }
        }
        for p in self.ports {
            p.close().await?;
        }
        Ok(())
    }
}

impl MessageSink for PortSink {
    fn send(&self, stream: usize, payload: yarp::message::Payload, envelope: Option<Stamp>) {
        self.ports[stream].write(payload, envelope);
    }

    fn ready(&self, stream: usize) -> impl std::future::Future<Output = ()> + Send {
        let port = &self.ports[stream];
        let high_water = self.high_water;
        async move {
            let mut spins = 0u32;
            while port.outputs().iter().any(|o| o.queued >= high_water) {
                // Yield first (readers on loopback catch up within microseconds), then back off
                // to the timer so a stalled reader does not burn a core.
                if spins < 64 {
                    spins += 1;
                    tokio::task::yield_now().await;
                } else {
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
            }
        }
    }
}

/// Number of messages in the streams (counts `data.log` lines; for the progress bar).
pub fn count_messages(streams: &[StreamSource]) -> u64 {
    streams
        .iter()
        .filter_map(|s| File::open(s.dir.join("data.log")).ok())
        .map(|f| {
            BufReader::new(f)
                .split(b'\n')
                .filter_map(Result::ok)
                .filter(|l| !l.iter().all(u8::is_ascii_whitespace))
                .count() as u64
        })
        .sum()
}

//! A recorder killed with SIGKILL mid-session loses at most about a second.
//!
//! A short synthetic session (MoCap at 100 Hz and key presses) is replayed over real loopback
//! ports (embedded name server) at 4× into `careful record` running as its own process, which is
//! killed with SIGKILL a few key presses in. The test logs every message the replay sent and
//! when; on disk it then checks: both `info.log` files exist, are complete and name the sender;
//! `session.toml` names both folders; each `data.log` holds exactly a prefix of what was sent
//! (same envelopes, same order, every line whole), with every key press sent more than 1 s
//! before the kill and every MoCap frame sent more than 2 s before it (0.5 s flush interval,
//! the rest slack for a loaded 2-core machine), both plus the longest transit seen in the
//! recording (its rx stamps against the send times: on a starved machine messages reach the
//! recorder late, which is not the recorder losing them); and the folder opens as a session,
//! also after a torn last line is appended (dropped with its line number). The bounds are on
//! which messages are on disk, not on how long anything took.

use careful::session::dumper::{parse_info, DumpFolder, DumpType, Entry, StampMode};
use careful::session::format::SessionFile;
use careful::session::replay::{
    play, MessageSink, Pace, PortMap, PortSink, ReplayOptions, Schedule, StreamSource,
};
use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime};
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::port::PortOptions;
use yarp_proto::stamp::Stamp;

use crate::common;
use common::attack::Victim;

const WAIT: Duration = Duration::from_secs(30);
/// Replay speed: six trials of ~5.5 s in about 8 s.
const SPEED: f64 = 4.0;
/// Key presses the replay must have sent before the kill is scheduled.
const PRESSES_BEFORE_KILL: usize = 3;
/// How long after that press the recorder is killed.
const KILL_AFTER: Duration = Duration::from_millis(2500);
/// Key presses sent longer ago than this before the kill must be on disk (flushed per press).
const KEYS_BOUND: Duration = Duration::from_secs(1);
/// MoCap frames sent longer ago than this must be on disk (0.5 s flush + slack).
const MOCAP_BOUND: Duration = Duration::from_secs(2);

/// A sink that forwards to the real ports and logs what it sent, and when.
struct LoggedSink<'a> {
    inner: &'a PortSink,
    sent: Mutex<Vec<Sent>>,
}

/// One message the replay handed to its port: stream, envelope, when (both clocks).
type Sent = (usize, Stamp, Instant, SystemTime);

impl MessageSink for LoggedSink<'_> {
    fn send(&self, stream: usize, payload: yarp::message::Payload, envelope: Option<Stamp>) {
        self.inner.send(stream, payload, envelope);
        let stamp = envelope.unwrap_or(Stamp::INVALID);
        self.sent
            .lock()
            .unwrap()
            .push((stream, stamp, Instant::now(), SystemTime::now()));
    }

    fn ready(&self, stream: usize) -> impl std::future::Future<Output = ()> + Send {
        self.inner.ready(stream)
    }
}

fn recorded_stamp(e: &Entry) -> Stamp {
    e.envelope(StampMode::TxRx).unwrap_or(Stamp::INVALID)
}

fn same_stamp(a: Stamp, b: Stamp) -> bool {
    // data.log stores times as %.6f.
    a.count == b.count && (a.time - b.time).abs() < 1e-6
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_mid_session_loses_at_most_about_a_second() {
    use careful::synth::{subject_dir, synthesize, SynthConfig};
    let src = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let mut cfg = SynthConfig::standard(5);
    cfg.subjects = 1;
    cfg.protocol = cfg.protocol.select(&[1, 2, 3, 4, 5, 6]);
    synthesize(&cfg, src.path()).unwrap();
    let session = subject_dir(src.path(), 1);
    let streams = StreamSource::discover(&session).unwrap();
    let ports = PortMap::default().names_for(&streams).unwrap();
    let keys = streams
        .iter()
        .position(|s| s.folder == "keys")
        .expect("a keys stream");
    let mocap = streams
        .iter()
        .position(|s| s.folder == "mocap")
        .expect("a mocap stream");
    assert_eq!(streams.len(), 2, "MoCap and keys only");

    let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
    let server = format!("127.0.0.1:{}", ns.local_addr().port());
    let client = NameClient::new("127.0.0.1", ns.local_addr().port());
    // Queues long enough that the replay never drops for a recorder that is slow to read (on a
    // starved machine): what was sent is then exactly what the recorder was offered.
    let port_opts = PortOptions {
        reader_queue: 1 << 20,
        ..PortOptions::default()
    };
    let sink = PortSink::open(&ports, &client, port_opts).await.unwrap();
    let out_arg = out.path().to_str().unwrap().to_string();
    let mut args = vec!["record", "--out", &out_arg, "--server", &server, "--ports"];
    args.extend(ports.iter().map(String::as_str));
    let mut recorder = Victim::spawn(&args);
    assert!(
        sink.wait_for_readers(WAIT).await,
        "the recorder connected to the replay; its stderr: {:?}",
        recorder.stderr.lock().unwrap()
    );

    let logged = LoggedSink {
        inner: &sink,
        sent: Mutex::new(Vec::new()),
    };
    let schedule = Schedule::new(&streams, SPEED).unwrap();
    let opts = ReplayOptions {
        pace: Pace::Clock { speed: SPEED },
        ..ReplayOptions::default()
    };
    let presses_sent = |l: &LoggedSink| {
        l.sent
            .lock()
            .unwrap()
            .iter()
            .filter(|(s, ..)| *s == keys)
            .count()
    };
    let killer = async {
        let deadline = Instant::now() + WAIT;
        while presses_sent(&logged) < PRESSES_BEFORE_KILL {
            assert!(Instant::now() < deadline, "the replay sent the key presses");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        tokio::time::sleep(KILL_AFTER).await;
        let killed_at = Instant::now();
        let status = std::process::Command::new("kill")
            .args(["-KILL", &recorder.pid().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        killed_at
    };
    let killed_at = tokio::select! {
        r = play(schedule, &streams, &logged, &opts) => {
            panic!("the replay ended before the kill: {:?}", r.map(|r| r.total()))
        }
        t = killer => t,
    };
    let deadline = Instant::now() + WAIT;
    let status = loop {
        if let Some(s) = recorder.exit() {
            break s;
        }
        assert!(Instant::now() < deadline, "the recorder died");
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    assert_eq!(status.signal(), Some(9), "killed, not stopped: {status:?}");
    let sent = logged.sent.into_inner().unwrap();
    assert_eq!(
        sink.dropped().iter().sum::<u64>(),
        0,
        "the replay dropped nothing"
    );
    sink.close(Duration::from_secs(2)).await.ok();
    ns.shutdown().await;

    // What is on disk.
    let recorded = StreamSource::discover(out.path()).expect("the cut recording opens");
    assert_eq!(recorded.len(), 2, "two folders");
    let toml = SessionFile::read(out.path()).expect("session.toml written before the kill");
    toml.check_folders(out.path()).unwrap();
    assert_eq!(toml.streams.len(), 2, "{toml:?}");
    for (i, port) in ports.iter().enumerate() {
        let r = recorded
            .iter()
            .find(|r| r.port == *port)
            .unwrap_or_else(|| panic!("a folder whose info.log names {port}"));
        // info.log: complete, as on disk (the connection line is there although the recorder
        // never got to close).
        let info_path = r.dir.join("info.log");
        let info = parse_info(&std::fs::read_to_string(&info_path).unwrap(), &info_path).unwrap();
        assert_eq!(info.kind, DumpType::Bottle);
        assert_eq!(info.stamp_mode, StampMode::TxRx);
        let events: Vec<(&str, bool)> = info
            .events
            .iter()
            .map(|e| (e.port.as_str(), e.connected))
            .collect();
        assert_eq!(
            events,
            vec![(port.as_str(), true)],
            "{port}: info.log events"
        );
        assert!(
            toml.streams.iter().any(|e| e.port == *port),
            "{port} in session.toml"
        );

        // data.log: exactly a prefix of what was sent on this stream.
        let folder = DumpFolder::read(&r.dir).expect("data.log reads (a torn tail is dropped)");
        let sent_here: Vec<(Stamp, Instant, SystemTime)> = sent
            .iter()
            .filter(|(s, ..)| *s == i)
            .map(|(_, st, at, wall)| (*st, *at, *wall))
            .collect();
        assert!(
            folder.entries.len() <= sent_here.len(),
            "{port}: more recorded than sent"
        );
        for (k, (e, (st, ..))) in folder.entries.iter().zip(&sent_here).enumerate() {
            assert!(
                same_stamp(recorded_stamp(e), *st),
                "{port}: message {k} recorded as {:?}, sent as {st:?}",
                recorded_stamp(e)
            );
        }
        // The longest time a recorded message took from the replay to the recorder (its rx
        // stamp against the send time, one machine, one clock).
        let transit = folder
            .entries
            .iter()
            .zip(&sent_here)
            .filter_map(|(e, (_, _, wall))| {
                let rx = e.rx_time(StampMode::TxRx)?;
                let sent = wall
                    .duration_since(SystemTime::UNIX_EPOCH)
                    .ok()?
                    .as_secs_f64();
                Some(Duration::from_secs_f64((rx - sent).max(0.0)))
            })
            .max()
            .unwrap_or_default();
        let bound = transit + if i == keys { KEYS_BOUND } else { MOCAP_BOUND };
        let must = sent_here
            .iter()
            .filter(|(_, at, _)| killed_at.duration_since(*at) > bound)
            .count();
        let lost_span = sent_here
            .get(folder.entries.len())
            .map(|(_, at, _)| killed_at.saturating_duration_since(*at));
        println!(
            "{port}: sent {} before the kill, {} on disk ({} required), lost the last {:?} \
             (longest transit {transit:?}){}",
            sent_here.len(),
            folder.entries.len(),
            must,
            lost_span.unwrap_or_default(),
            folder
                .torn_tail
                .map(|l| format!(", torn line {l} dropped"))
                .unwrap_or_default()
        );
        assert!(
            folder.entries.len() >= must,
            "{port}: {} messages on disk, but {must} were sent more than {bound:?} before the kill",
            folder.entries.len()
        );
        if i == keys {
            assert!(
                must >= PRESSES_BEFORE_KILL,
                "the test exercised key presses"
            );
        } else {
            assert!(must > 100, "the test exercised MoCap frames");
        }
    }

    // The cut session opens and replays, also with a torn last line (as a kill inside a write
    // leaves it): the line is dropped and named.
    let m = recorded.iter().find(|r| r.port == ports[mocap]).unwrap();
    let data = m.dir.join("data.log");
    let before = DumpFolder::read(&m.dir).unwrap().entries.len();
    let text = std::fs::read_to_string(&data).unwrap();
    let whole = text.len() - text.rsplit_once('\n').map_or(text.len(), |(_, t)| t.len());
    let complete_lines = text[..whole].lines().count();
    std::fs::write(&data, format!("{}123 1600000000.5 16", &text[..whole])).unwrap();
    let torn = DumpFolder::read(&m.dir).unwrap();
    assert_eq!(torn.entries.len(), before);
    assert_eq!(torn.torn_tail, Some(complete_lines + 1));
    assert_replays(out.path(), &recorded);
}

/// The replay's own reader takes every stream of the cut session to its end without an error.
fn assert_replays(dir: &Path, recorded: &[StreamSource]) {
    let streams = StreamSource::discover(dir).unwrap();
    let items: Vec<_> = Schedule::new(&streams, 1.0)
        .unwrap()
        .collect::<Result<_, _>>()
        .expect("the cut session replays");
    let lines: usize = recorded
        .iter()
        .map(|r| DumpFolder::read(&r.dir).unwrap().entries.len())
        .sum();
    assert_eq!(items.len(), lines);
}

//! The recorded-stream replay harness: sessions written with the dumper writer are replayed over
//! real loopback ports (embedded name server) into our recorder and into plain input ports, and
//! the results compared with the originals (envelopes, payloads, order). The schedule is checked
//! as computed values, never against the wall clock; timing is printed, not asserted.

use careful::session::dumper::{
    dump_dir, DumpFolder, DumpOptions, DumpWriter, Entry, Payload, StampMode,
};
use careful::session::format::{SessionFile, Source, StreamKind};
use careful::session::record::{RecordOptions, Recorder};
use careful::session::replay::{
    play, schedule_time, DataLogReader, Pace, Pacer, PortMap, PortSink, ReplayError, ReplayOptions,
    Schedule, StreamSource,
};
use std::path::Path;
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp::port::{InputPolicy, PortOptions};
use yarp::rpc::RpcClient;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

use std::os::unix::process::CommandExt;

use crate::common;
use common::real_yarp;

// A bound on waits that end as soon as the work is done: generous, since a debug build recording
// images on a loaded 2-core machine took over 20 s for one trial.
const WAIT: Duration = Duration::from_secs(120);
const T0: f64 = 1_600_000_000.25;

async fn names() -> (NameServerHandle, NameClient) {
    let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
    let client = NameClient::new("127.0.0.1", ns.local_addr().port());
    (ns, client)
}

fn image(code: PixelCode, k: u8) -> Image {
    let (w, h) = (32u32, 24u32);
    let depth = code.depth().unwrap();
    let packed: Vec<u8> = (0..w * h * depth as u32)
        .map(|i| (i as u8).wrapping_mul(7).wrapping_add(k * 31))
        .collect();
    Image::from_packed(code, w, h, &packed).unwrap()
}

/// A two-stream session: `/test/mocap` (Bottles at 100 Hz, one without envelope) and
/// `/test/cam` (RGB frames at 20 Hz, one of them BGR), both with tx+rx stamps.
fn write_session(dir: &Path, mocap_n: usize) -> (usize, usize) {
    let mut mocap = DumpWriter::create_at(&dir.join("mocap"), DumpOptions::bottles()).unwrap();
    mocap.connection(T0 - 1.0, "/test/mocap", true).unwrap();
    for i in 0..mocap_n {
        let t = T0 + i as f64 * 0.01;
        let b: Bottle = vec![
            Value::Int32(i as i32),
            Value::Float64(0.1 * i as f64 - 3.0),
            Value::String(format!("m{i}")),
        ]
        .into_iter()
        .collect();
        let env = (i != 7).then(|| Stamp::new(100 + i as i32, t));
        mocap.write_bottle(env, t + 0.0004, &b).unwrap();
    }
    mocap.connection(T0 + 10.0, "/test/mocap", false).unwrap();
    mocap.finish().unwrap();
    let mut cam = DumpWriter::create_at(&dir.join("cam"), DumpOptions::images()).unwrap();
    cam.connection(T0 - 1.0, "/test/cam", true).unwrap();
    let frames = 5;
    for k in 0..frames {
        let t = T0 + 0.003 + k as f64 * 0.05;
        let code = if k == 2 {
            PixelCode::BGR
        } else {
            PixelCode::RGB
        };
        cam.write_image(
            Some(Stamp::new(k as i32, t)),
            t + 0.002,
            &image(code, k as u8),
        )
        .unwrap();
    }
    cam.finish().unwrap();
    (mocap_n, frames)
}

/// Every entry of every stream, ordered as the schedule must be: by schedule time, ties by
/// stream index (computed here from whole-folder reads, independently of the lazy merge).
fn expected_order(streams: &[StreamSource]) -> Vec<(usize, Entry)> {
    let mut all = Vec::new();
    for (i, s) in streams.iter().enumerate() {
        let f = DumpFolder::read(&s.dir).unwrap();
        for e in f.entries {
            all.push((i, e));
        }
    }
    all.sort_by(|a, b| {
        let ta = schedule_time(&a.1, streams[a.0].info.stamp_mode);
        let tb = schedule_time(&b.1, streams[b.0].info.stamp_mode);
        ta.total_cmp(&tb).then(a.0.cmp(&b.0))
    });
    all
}

#[test]
fn discovers_streams_and_their_ports() {
    let tmp = tempfile::tempdir().unwrap();
    write_session(tmp.path(), 10);
    let streams = StreamSource::discover(tmp.path()).unwrap();
    let found: Vec<(&str, &str)> = streams
        .iter()
        .map(|s| (s.folder.as_str(), s.port.as_str()))
        .collect();
    assert_eq!(found, vec![("cam", "/test/cam"), ("mocap", "/test/mocap")]);
    // A single dumper folder is a one-stream session.
    let one = StreamSource::discover(&tmp.path().join("mocap")).unwrap();
    assert_eq!(one.len(), 1);
    assert_eq!(one[0].port, "/test/mocap");
    // Nested dumper folders (ports /a and /a/b) are both found.
    let nested = tempfile::tempdir().unwrap();
    for (sub, port) in [("a", "/a"), ("a/b", "/a/b")] {
        let mut w =
            DumpWriter::create_at(&nested.path().join(sub), DumpOptions::bottles()).unwrap();
        w.connection(1.0, port, true).unwrap();
        w.finish().unwrap();
    }
    let n = StreamSource::discover(nested.path()).unwrap();
    let ports: Vec<&str> = n.iter().map(|s| s.port.as_str()).collect();
    assert_eq!(ports, vec!["/a", "/a/b"]);
    // No dumper folder at all is an error naming the path.
    let empty = tempfile::tempdir().unwrap();
    let err = StreamSource::discover(empty.path()).unwrap_err();
    assert!(matches!(err, ReplayError::NoStreams(_)), "{err}");
}

#[test]
fn schedule_merges_streams_in_time_order_and_speed_scales_it() {
    let tmp = tempfile::tempdir().unwrap();
    let (m, f) = write_session(tmp.path(), 30);
    let streams = StreamSource::discover(tmp.path()).unwrap();
    let at1: Vec<_> = Schedule::new(&streams, 1.0)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let at4: Vec<_> = Schedule::new(&streams, 4.0)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(at1.len(), m + f);
    let expected = expected_order(&streams);
    let got: Vec<(usize, &Entry)> = at1.iter().map(|s| (s.stream, &s.entry)).collect();
    let want: Vec<(usize, &Entry)> = expected.iter().map(|(i, e)| (*i, e)).collect();
    assert_eq!(got, want, "merged order");
    let start = schedule_time(&expected[0].1, StampMode::TxRx);
    for (a, b) in at1.iter().zip(&at4) {
        assert_eq!((a.stream, &a.entry), (b.stream, &b.entry));
        let t = schedule_time(&a.entry, StampMode::TxRx);
        assert!((a.offset - (t - start)).abs() < 1e-9);
        assert!((a.due.as_secs_f64() - a.offset).abs() < 1e-6);
        assert!(
            (b.due.as_secs_f64() - a.due.as_secs_f64() / 4.0).abs() < 1e-6,
            "{:?} at 4x vs {:?} at 1x",
            b.due,
            a.due
        );
    }
    for w in at1.windows(2) {
        assert!(w[0].due <= w[1].due);
    }
    // Envelopes come from the tx stamp; the message stored without one has none.
    let no_env: Vec<_> = at1.iter().filter(|s| s.envelope.is_none()).collect();
    assert_eq!(no_env.len(), 1);
    assert_eq!(no_env[0].entry.seq, -1);
    let seventh = at1
        .iter()
        .find(|s| s.entry.payload == Payload::Bottle(Bottle::parse_text("8 -2.2 \"m8\"")))
        .unwrap();
    assert_eq!(seventh.envelope, Some(Stamp::new(108, T0 + 0.08)));
    assert!(matches!(
        Schedule::new(&streams, 0.0),
        Err(ReplayError::BadSpeed(_))
    ));
    assert!(matches!(
        Schedule::new(&streams, f64::NAN),
        Err(ReplayError::BadSpeed(_))
    ));
}

#[test]
fn pacer_targets_come_from_the_absolute_schedule() {
    let start = Instant::now();
    let p = Pacer::new(start);
    let due = [0u64, 10, 20, 30].map(Duration::from_millis);
    // Message 1 goes out 15 ms late; message 2's target does not move.
    let sent1 = start + Duration::from_millis(25);
    assert_eq!(p.lateness(due[1], sent1), Duration::from_millis(15));
    assert_eq!(p.wait(due[2], sent1), Duration::ZERO);
    assert_eq!(p.target(due[3]), start + Duration::from_millis(30));
    assert_eq!(
        p.wait(due[3], sent1 + Duration::from_millis(1)),
        Duration::from_millis(4)
    );
    assert_eq!(p.lateness(due[0], start), Duration::ZERO);
}

#[test]
fn a_malformed_data_line_errors_with_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bad");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("info.log"),
        "Type: Bottle;\nStamp: tx;\n[1.000000] /bad [connected]\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("data.log"),
        "0 1.000000 1 2\n1 1.010000 3 4\n\nx 1.020000 5 6\n3 1.030000 7\n",
    )
    .unwrap();
    let streams = StreamSource::discover(tmp.path()).unwrap();
    let items: Vec<_> = Schedule::new(&streams, 1.0).unwrap().collect();
    assert_eq!(items.len(), 3, "two messages, then the error, then the end");
    assert!(items[0].is_ok() && items[1].is_ok());
    let msg = items[2].as_ref().unwrap_err().to_string();
    assert!(msg.contains("data.log"), "{msg}");
    assert!(msg.contains("line 4"), "{msg}");
    assert!(msg.contains("field 1"), "{msg}");
    // The lazy reader numbers lines as the file does, blank lines included.
    let r =
        DataLogReader::open(&dir.join("data.log"), streams[0].info.kind, StampMode::Tx).unwrap();
    let lines: Vec<_> = r.map(|e| e.map(|e| e.line)).collect();
    assert_eq!(
        lines[..2]
            .iter()
            .map(|l| *l.as_ref().unwrap())
            .collect::<Vec<_>>(),
        [1, 2]
    );
    assert!(lines[2].is_err());
    assert_eq!(lines.len(), 3);
    // A missing time column in tx mode names the field.
    std::fs::write(dir.join("data.log"), "0 1.000000 1\n5\n").unwrap();
    let items: Vec<_> = Schedule::new(&streams, 1.0).unwrap().collect();
    let msg = items.last().unwrap().as_ref().unwrap_err().to_string();
    assert!(msg.contains("line 2") && msg.contains("field 2"), "{msg}");
}

#[test]
fn a_torn_last_line_is_dropped_by_the_lazy_reader_and_the_schedule() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("cut");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("info.log"),
        "Type: Bottle;\nStamp: tx;\n[1.000000] /cut [connected]\n",
    )
    .unwrap();
    // A recorder killed while writing line 3 ("2 1.020000 5 6").
    std::fs::write(
        dir.join("data.log"),
        "0 1.000000 1 2\n1 1.010000 3 4\n2 1.02",
    )
    .unwrap();
    let streams = StreamSource::discover(tmp.path()).unwrap();
    let items: Vec<_> = Schedule::new(&streams, 1.0)
        .unwrap()
        .collect::<Result<_, _>>()
        .expect("a torn tail is not an error");
    assert_eq!(items.len(), 2);
    let mut r =
        DataLogReader::open(&dir.join("data.log"), streams[0].info.kind, StampMode::Tx).unwrap();
    let lines: Vec<usize> = r.by_ref().map(|e| e.unwrap().line).collect();
    assert_eq!(lines, [1, 2]);
    assert_eq!(r.torn_tail(), Some(3));
    assert_eq!(DumpFolder::read(&dir).unwrap().torn_tail, Some(3));
    // The same line complete is read; complete files report no tail.
    std::fs::write(
        dir.join("data.log"),
        "0 1.000000 1 2\n1 1.010000 3 4\n2 1.02\n",
    )
    .unwrap();
    let mut r =
        DataLogReader::open(&dir.join("data.log"), streams[0].info.kind, StampMode::Tx).unwrap();
    assert_eq!(r.by_ref().count(), 3);
    assert_eq!(r.torn_tail(), None);
}

#[test]
fn port_names_are_remapped_and_checked() {
    let tmp = tempfile::tempdir().unwrap();
    write_session(tmp.path(), 3);
    let streams = StreamSource::discover(tmp.path()).unwrap();
    let default = PortMap::default().names_for(&streams).unwrap();
    assert_eq!(default, vec!["/test/cam", "/test/mocap"]);
    let map = PortMap::parse(&["/test/cam=/robot/eye".into()], Some("/replay".into())).unwrap();
    assert_eq!(
        map.names_for(&streams).unwrap(),
        vec!["/replay/robot/eye", "/replay/test/mocap"]
    );
    // A folder name works as the old name too.
    let map = PortMap::parse(&["mocap=/m".into()], None).unwrap();
    assert_eq!(map.names_for(&streams).unwrap(), vec!["/test/cam", "/m"]);
    // Two streams on one port, a rule no stream uses, bad names and bad syntax are refused.
    let dup = PortMap::parse(&["/test/cam=/test/mocap".into()], None).unwrap();
    let e = dup.names_for(&streams).unwrap_err().to_string();
    assert!(e.contains("both") && e.contains("/test/mocap"), "{e}");
    let unused = PortMap::parse(&["/nope=/x".into()], None).unwrap();
    assert!(unused
        .names_for(&streams)
        .unwrap_err()
        .to_string()
        .contains("/nope"));
    let bad = PortMap::parse(&["/test/cam=no slash".into()], None).unwrap();
    assert!(bad.names_for(&streams).is_err());
    assert!(PortMap::parse(&["/a".into()], None).is_err());
    assert!(PortMap::parse(&[], Some("relative".into())).is_err());
}

/// Replays `session` (names from `map`) into our recorder and returns the recorded folder.
async fn replay_into_recorder(
    session: &Path,
    out: &Path,
    map: &PortMap,
    pace: Pace,
    recorder_queues: (usize, usize),
) -> (Vec<StreamSource>, Vec<String>, Duration) {
    let (ns, client) = names().await;
    let streams = StreamSource::discover(session).unwrap();
    let ports = map.names_for(&streams).unwrap();
    let sink = PortSink::open(&ports, &client, PortOptions::default())
        .await
        .unwrap();
    for p in &ports {
        assert!(ns.lookup(p).is_some(), "{p} registered");
    }
    let mut ropts = RecordOptions::new(out, ports.clone());
    ropts.input_bound = recorder_queues.0;
    ropts.writer_queue = recorder_queues.1;
    let recorder = Recorder::start(&client, ropts).await.unwrap();
    assert!(sink.wait_for_readers(WAIT).await, "recorder connected");
    let speed = match pace {
        Pace::Clock { speed } => speed,
        Pace::Readers => 1.0,
    };
    let schedule = Schedule::new(&streams, speed).unwrap();
    let opts = ReplayOptions {
        pace,
        keep_lateness: true,
        ..ReplayOptions::default()
    };
    let report = tokio::time::timeout(WAIT, play(schedule, &streams, &sink, &opts))
        .await
        .expect("bounded replay")
        .unwrap();
    let total = report.total();
    assert_eq!(
        sink.dropped().iter().sum::<u64>(),
        0,
        "replay dropped nothing"
    );
    sink.close(WAIT).await.unwrap();
    assert!(
        recorder.wait_written(total, WAIT).await,
        "all {total} written"
    );
    let rec = recorder.stop().await.unwrap();
    assert_eq!(rec.dropped, 0);
    assert!(rec.error.is_none(), "{:?}", rec.error);
    let mut sorted = report.lateness.clone();
    sorted.sort();
    println!(
        "replay of {total} messages in {:?}: lateness p50 {:?} max {:?}; writer behind {} times (max {} queued)",
        report.elapsed,
        sorted.get(sorted.len() / 2).copied().unwrap_or_default(),
        report.max_late,
        rec.behind,
        rec.max_queued
    );
    ns.shutdown().await;
    (streams, ports, report.elapsed)
}

fn same_image_files(a: &DumpFolder, ea: &Entry, b: &DumpFolder, eb: &Entry) {
    let (Payload::Image { file: fa, code: ca }, Payload::Image { file: fb, code: cb }) =
        (&ea.payload, &eb.payload)
    else {
        panic!("not images: {ea:?} {eb:?}");
    };
    assert_eq!(ca, cb, "pixel code tag");
    let ba = std::fs::read(a.dir.join(fa)).unwrap();
    let bb = std::fs::read(b.dir.join(fb)).unwrap();
    assert!(ba == bb, "frame {fa} vs {fb} differ");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replayed_session_records_back_equal() {
    let src = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    write_session(src.path(), 40);
    let map = PortMap::parse(&[], Some("/replay".into())).unwrap();
    let speed = 5.0;
    let (streams, ports, _) = replay_into_recorder(
        src.path(),
        out.path(),
        &map,
        Pace::Clock { speed },
        (256, 1024),
    )
    .await;
    assert_recorded_equal(&streams, &ports, out.path(), Some(speed));
}

/// Checks the recording in `out` against the original streams: type, connection lines, every
/// envelope and payload in order (frames byte for byte); with `speed`, prints how far arrival
/// times are from the scaled schedule (loose sanity bound only).
fn assert_recorded_equal(
    streams: &[StreamSource],
    ports: &[String],
    out: &Path,
    speed: Option<f64>,
) {
    let file = SessionFile::read(out).unwrap();
    file.check_folders(out).unwrap();
    assert!(matches!(file.source, Source::Record { .. }));
    assert_eq!(file.streams.len(), ports.len());
    for (s, port) in streams.iter().zip(ports) {
        let original = DumpFolder::read(&s.dir).unwrap();
        // yarpdatadumper's folder for the port: `:` and friends become `_`.
        let dir = dump_dir(out, port, true);
        let recorded = DumpFolder::read(&dir).unwrap();
        let entry = file.streams.iter().find(|e| e.port == *port).unwrap();
        assert_eq!(out.join(&entry.folder), dir);
        let want_kind = if original.info.kind.is_image() {
            StreamKind::Camera
        } else {
            StreamKind::Other
        };
        assert_eq!(entry.kind, want_kind);
        assert_eq!(recorded.info.kind, original.info.kind, "{port}: type");
        assert_eq!(recorded.info.stamp_mode, StampMode::TxRx);
        // info.log: the sender (the replay port) connected, then disconnected.
        let ev: Vec<(&str, bool)> = recorded
            .info
            .events
            .iter()
            .map(|e| (e.port.as_str(), e.connected))
            .collect();
        assert_eq!(ev, vec![(port.as_str(), true), (port.as_str(), false)]);
        assert_eq!(recorded.entries.len(), original.entries.len(), "{port}");
        let mut worst = 0.0f64;
        let rx0 = recorded.entries[0].extra_time.unwrap();
        let t0 = schedule_time(&original.entries[0], StampMode::TxRx);
        for (a, b) in original.entries.iter().zip(&recorded.entries) {
            assert_eq!(a.seq, b.seq, "{port} line {}: envelope count", a.line);
            assert_eq!(a.time, b.time, "{port} line {}: envelope time", a.line);
            match &a.payload {
                Payload::Bottle(_) => assert_eq!(a.payload, b.payload, "line {}", a.line),
                Payload::Image { .. } => same_image_files(&original, a, &recorded, b),
            }
            if let Some(speed) = speed {
                let want = (schedule_time(a, StampMode::TxRx) - t0) / speed;
                let got = b.extra_time.unwrap() - rx0;
                worst = worst.max((got - want).abs());
            }
        }
        if speed.is_some() {
            println!("{port}: worst relative arrival error {:.3} ms", worst * 1e3);
            // Loose sanity only: the recording spans about the replayed schedule, not seconds more.
            assert!(worst < 5.0, "{port}: arrivals off by {worst} s");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn as_fast_as_possible_under_load_loses_nothing() {
    // Tiny recorder queues: the writer is behind all the time, back-pressure must hold the
    // replay instead of anything being dropped.
    let src = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let n = 1500;
    write_session(src.path(), n);
    let (streams, ports, _) = replay_into_recorder(
        src.path(),
        out.path(),
        &PortMap::default(),
        Pace::Readers,
        (2, 2),
    )
    .await;
    assert_recorded_equal(&streams, &ports, out.path(), None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_into_a_plain_input_port_keeps_envelopes_and_order() {
    let src = tempfile::tempdir().unwrap();
    let n = 200;
    write_session(src.path(), n);
    let (ns, client) = names().await;
    let streams: Vec<StreamSource> = StreamSource::discover(src.path())
        .unwrap()
        .into_iter()
        .filter(|s| s.port == "/test/mocap")
        .collect();
    let map = PortMap::parse(&["/test/mocap=/m:o".into()], None).unwrap();
    let ports = map.names_for(&streams).unwrap();
    let sink = PortSink::open(
        &ports,
        &client,
        PortOptions {
            reader_queue: 4,
            ..PortOptions::default()
        },
    )
    .await
    .unwrap();
    let input = InputPort::open(
        "/reader:i",
        &client,
        PortOptions {
            input_policy: InputPolicy::Fifo { bound: 8 },
            ..PortOptions::default()
        },
    )
    .await
    .unwrap();
    sink.ports()[0]
        .connect("/reader:i", Carrier::Tcp)
        .await
        .unwrap();
    assert!(sink.wait_for_readers(WAIT).await);
    let opts = ReplayOptions {
        pace: Pace::Readers,
        ..ReplayOptions::default()
    };
    let schedule = Schedule::new(&streams, 1.0).unwrap();
    let original = DumpFolder::read(&streams[0].dir).unwrap();
    let reader = async {
        let mut got = Vec::new();
        while got.len() < n {
            match input.read_timeout(WAIT).await {
                Some(d) => got.push(d),
                None => break,
            }
        }
        got
    };
    let (report, got) = tokio::join!(
        async {
            tokio::time::timeout(WAIT, play(schedule, &streams, &sink, &opts))
                .await
                .expect("bounded")
        },
        reader
    );
    assert_eq!(report.unwrap().total(), n as u64);
    assert_eq!(got.len(), n, "every message arrived");
    for (e, d) in original.entries.iter().zip(&got) {
        assert_eq!(d.source, "/m:o");
        assert_eq!(
            d.stamp.filter(Stamp::is_valid),
            e.envelope(StampMode::TxRx),
            "line {}",
            e.line
        );
        if e.seq < 0 {
            // Explicitly invalid, so no reader keeps the previous message's envelope.
            let raw = d.envelope.as_deref().expect("an envelope");
            assert_eq!(
                Stamp::parse(raw).map(|s| s.count),
                Some(-1),
                "line {}: {raw:?}",
                e.line
            );
        }
        assert_eq!(Payload::Bottle(d.bottle().unwrap()), e.payload);
    }
    assert_eq!(input.dropped(), 0);
    sink.close(WAIT).await.unwrap();
    input.close().await.unwrap();
    ns.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recorder_started_before_its_sources_connects_when_they_appear() {
    let src = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    write_session(src.path(), 20);
    let (ns, client) = names().await;
    let streams = StreamSource::discover(src.path()).unwrap();
    let ports = PortMap::default().names_for(&streams).unwrap();
    let recorder = Recorder::start(&client, RecordOptions::new(out.path(), ports.clone()))
        .await
        .unwrap();
    // Room for the whole session per reader: with YARP's default 16 a loaded machine could make
    // the output drop for a slow reader (it flaked once), which is not what this test is about.
    let roomy = PortOptions {
        reader_queue: 256,
        ..PortOptions::default()
    };
    let sink = PortSink::open(&ports, &client, roomy).await.unwrap();
    assert!(
        sink.wait_for_readers(WAIT).await,
        "recorder retried and connected"
    );
    let opts = ReplayOptions {
        pace: Pace::Clock { speed: 20.0 },
        ..ReplayOptions::default()
    };
    let schedule = Schedule::new(&streams, 20.0).unwrap();
    let report = tokio::time::timeout(WAIT, play(schedule, &streams, &sink, &opts))
        .await
        .expect("bounded")
        .unwrap();
    assert!(
        sink.dropped().iter().all(|&d| d == 0),
        "dropped {:?}",
        sink.dropped()
    );
    sink.close(WAIT).await.unwrap();
    assert!(recorder.wait_written(report.total(), WAIT).await);
    let rec = recorder.stop().await.unwrap();
    assert_eq!(rec.streams.iter().map(|s| s.written).sum::<u64>(), 25);
    assert_recorded_equal(&streams, &ports, out.path(), None);
    ns.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_synthetic_session_replays_and_records_back_equal() {
    use careful::synth::{subject_dir, synthesize, SynthConfig};
    let src = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let mut cfg = SynthConfig::standard(3);
    cfg.subjects = 1;
    cfg.protocol = cfg.protocol.select(&[1]);
    cfg.camera = Some(careful::session::dumper::DumpType::Image);
    synthesize(&cfg, src.path()).unwrap();
    let session = subject_dir(src.path(), 1);
    let (streams, ports, _) = replay_into_recorder(
        &session,
        out.path(),
        &PortMap::default(),
        Pace::Readers,
        (64, 256),
    )
    .await;
    let synth = SessionFile::read(&session).unwrap();
    for (s, port) in streams.iter().zip(&ports) {
        // The replay publishes on the ports the synthetic session says it came from.
        let e = synth.streams.iter().find(|e| e.folder == s.folder).unwrap();
        assert_eq!(*port, e.port);
    }
    assert_recorded_equal(&streams, &ports, out.path(), None);
}

/// Which columns of a `data.log` line hold the reception time (they differ between runs).
fn rx_columns(mode: StampMode, seq: i32) -> &'static [usize] {
    match (mode, seq < 0) {
        (StampMode::TxRx, _) => &[2],
        (StampMode::Tx, true) => &[2],
        (StampMode::Rx, true) => &[1],
        _ => &[],
    }
}

/// Golden: folders written by the real `yarpdatadumper` (tests/data/datadumper, see its README)
/// are replayed into our recorder with the same stamp flags; the recording must match the real
/// one byte for byte except the reception times: `info.log` header and senders, every `data.log`
/// line's count, envelope time and payload text, every frame file.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_yarpdatadumper_folders_replay_and_record_back_identically() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/datadumper");
    let (ns, client) = names().await;
    for name in ["bottles", "images", "mono", "bgr", "noenv", "noenv_tx"] {
        let real = data.join(name);
        let streams = StreamSource::discover(&real).unwrap();
        assert_eq!(streams.len(), 1);
        let mode = streams[0].info.stamp_mode;
        let ports = PortMap::default().names_for(&streams).unwrap();
        let sink = PortSink::open(&ports, &client, PortOptions::default())
            .await
            .unwrap();
        let out = tempfile::tempdir().unwrap();
        let mut ropts = RecordOptions::new(out.path(), ports.clone());
        (ropts.tx_time, ropts.rx_time) = match mode {
            StampMode::TxRx => (true, true),
            StampMode::Tx => (true, false),
            StampMode::Rx => (false, false),
        };
        ropts.prefix = format!("/golden/{name}");
        let recorder = Recorder::start(&client, ropts).await.unwrap();
        assert!(sink.wait_for_readers(WAIT).await);
        let opts = ReplayOptions {
            pace: Pace::Readers,
            ..ReplayOptions::default()
        };
        let schedule = Schedule::new(&streams, 1.0).unwrap();
        let report = tokio::time::timeout(WAIT, play(schedule, &streams, &sink, &opts))
            .await
            .expect("bounded")
            .unwrap();
        sink.close(WAIT).await.unwrap();
        assert!(recorder.wait_written(report.total(), WAIT).await);
        recorder.stop().await.unwrap();

        let dir = dump_dir(out.path(), &ports[0], true);
        let real_info = std::fs::read_to_string(real.join("info.log")).unwrap();
        let ours_info = std::fs::read_to_string(dir.join("info.log")).unwrap();
        let header = |s: &str| s.lines().take(2).collect::<Vec<_>>().join("\n");
        assert_eq!(
            header(&ours_info),
            header(&real_info),
            "{name}: info.log header"
        );
        let senders = |s: &str| {
            s.lines()
                .skip(2)
                .map(|l| l.split_once("] ").unwrap().1.to_string())
                .collect::<Vec<_>>()
        };
        assert_eq!(senders(&ours_info), senders(&real_info), "{name}: senders");
        let real_data = std::fs::read_to_string(real.join("data.log")).unwrap();
        let ours_data = std::fs::read_to_string(dir.join("data.log")).unwrap();
        let mask = |s: &str| -> Vec<String> {
            s.lines()
                .map(|l| {
                    let seq: i32 = l.split(' ').next().unwrap().parse().unwrap();
                    let skip = rx_columns(mode, seq);
                    l.split(' ')
                        .enumerate()
                        .map(|(i, f)| if skip.contains(&i) { "<rx>" } else { f })
                        .collect::<Vec<_>>()
                        .join(" ")
                })
                .collect()
        };
        assert_eq!(mask(&ours_data), mask(&real_data), "{name}: data.log");
        for e in std::fs::read_dir(&real).unwrap() {
            let f = e.unwrap().file_name();
            let f = f.to_str().unwrap();
            if f.ends_with(".ppm") || f.ends_with(".pgm") {
                let a = std::fs::read(real.join(f)).unwrap();
                let b = std::fs::read(dir.join(f)).unwrap();
                assert!(a == b, "{name}/{f}: frame differs");
            }
        }
    }
    ns.shutdown().await;
}

/// A child started in its own process group, killed with that group (by its id) when the test
/// ends, however it ends: YARP's launchers are Python wrappers around the real binary.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let group = format!("-{}", self.0.id());
        let _ = std::process::Command::new("kill")
            .args(["-KILL", "--", &group])
            .stderr(std::process::Stdio::null())
            .status();
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Masks the reception-time columns of a `data.log` (they differ between recordings).
fn masked_data(path: &Path, mode: StampMode) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let seq: i32 = l.split(' ').next().unwrap().parse().unwrap();
            let skip = rx_columns(mode, seq);
            l.split(' ')
                .enumerate()
                .map(|(i, f)| if skip.contains(&i) { "<rx>" } else { f })
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect()
}

/// Interop: the real `yarpdatadumper` records our replay (real `yarpserver`, real `yarp connect`)
/// and stores exactly the session we replayed, reception times aside. Skipped without real YARP.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_yarpdatadumper_records_our_replay_as_the_original() {
    let Some(bin) =
        real_yarp::require_yarp("real_yarpdatadumper_records_our_replay_as_the_original")
    else {
        return;
    };
    let port = real_yarp::free_port_block();
    let mut world = real_yarp::YarpWorld::new(bin, port);
    world.start_real_server();
    let client = NameClient::new("127.0.0.1", port);
    let src = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    write_session(src.path(), 40);
    let streams = StreamSource::discover(src.path()).unwrap();
    let ports = PortMap::default().names_for(&streams).unwrap();
    let sink = PortSink::open(&ports, &client, PortOptions::default())
        .await
        .unwrap();
    let mut dumpers = Vec::new();
    for (s, p) in streams.iter().zip(&ports) {
        let name = format!("/dump/{}", s.folder);
        // yarpdatadumper makes every --dir relative to its working directory.
        let dir = out.path().join(&s.folder);
        let kind = if s.info.kind.is_image() {
            "image"
        } else {
            "bottle"
        };
        let child = world
            .command("yarpdatadumper")
            .current_dir(out.path())
            .process_group(0)
            .args([
                "--name", &name, "--dir", &s.folder, "--type", kind, "--txTime", "--rxTime",
            ])
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("spawn yarpdatadumper");
        dumpers.push((KillOnDrop(child), name.clone(), dir));
        let deadline = Instant::now() + WAIT;
        while client.query(&name).await.unwrap().is_none() {
            assert!(Instant::now() < deadline, "{name} did not register");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let connect = world.yarp(&["connect", p, &name]);
        println!("yarp connect {p} {name}: {}", connect.trim());
    }
    assert!(
        sink.wait_for_readers(WAIT).await,
        "yarpdatadumper connected"
    );
    let opts = ReplayOptions {
        pace: Pace::Clock { speed: 2.0 },
        ..ReplayOptions::default()
    };
    let schedule = Schedule::new(&streams, 2.0).unwrap();
    tokio::time::timeout(WAIT, play(schedule, &streams, &sink, &opts))
        .await
        .expect("bounded")
        .unwrap();
    assert!(sink
        .ports()
        .iter()
        .all(|p| p.outputs().iter().all(|o| o.dropped == 0)));
    sink.close(WAIT).await.unwrap();
    // yarpdatadumper flushes its logs when it quits: `quit` on its rpc port. (Its launcher is
    // a Python wrapper, so a signal to our child would not reach the dumper itself.)
    for (_, name, _) in &dumpers {
        let mut rpc = RpcClient::connect(&client, &format!("{name}/rpc"), "/test/quit", WAIT)
            .await
            .unwrap();
        let reply = rpc.call(&Bottle::parse_text("quit")).await;
        println!("{name}/rpc quit: {reply:?}");
    }
    for (c, name, _) in &mut dumpers {
        let deadline = Instant::now() + WAIT;
        while c.0.try_wait().unwrap().is_none() {
            assert!(Instant::now() < deadline, "{name} did not quit");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    for ((s, p), (_, _, dir)) in streams.iter().zip(&ports).zip(&dumpers) {
        let info = std::fs::read_to_string(dir.join("info.log")).unwrap();
        assert!(info.contains(&format!("] {p} [connected]")), "{info}");
        let ours = masked_data(&s.dir.join("data.log"), StampMode::TxRx);
        let theirs = masked_data(&dir.join("data.log"), StampMode::TxRx);
        assert_eq!(theirs, ours, "{p}: yarpdatadumper's data.log");
        let original = DumpFolder::read(&s.dir).unwrap();
        let recorded = DumpFolder::read(dir).unwrap();
        for (a, b) in original.entries.iter().zip(&recorded.entries) {
            if let Payload::Image { .. } = a.payload {
                same_image_files(&original, a, &recorded, b);
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recorder_counts_messages_that_do_not_fit_the_stream_type() {
    // The first message makes the folder an image folder; a Bottle after it is not written but
    // counted and reported, never dropped silently.
    let (ns, client) = names().await;
    let out = tempfile::tempdir().unwrap();
    let sender = yarp::output::OutputPort::open("/mixed:o", &client, PortOptions::default())
        .await
        .unwrap();
    let recorder = Recorder::start(
        &client,
        RecordOptions::new(out.path(), vec!["/mixed:o".into()]),
    )
    .await
    .unwrap();
    let deadline = Instant::now() + WAIT;
    while sender.outputs().is_empty() {
        assert!(Instant::now() < deadline, "recorder connected");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    sender.write(image(PixelCode::RGB, 1), Some(Stamp::new(0, T0)));
    assert!(sender.flush(WAIT).await);
    sender.write(
        Bottle::parse_text("not an image"),
        Some(Stamp::new(1, T0 + 1.0)),
    );
    sender.write(image(PixelCode::RGB, 2), Some(Stamp::new(2, T0 + 2.0)));
    assert!(sender.flush(WAIT).await);
    assert!(recorder.wait_written(2, WAIT).await);
    sender.close().await.unwrap();
    let rec = recorder.stop().await.unwrap();
    let s = &rec.streams[0];
    assert_eq!((s.written, s.undecodable, s.lost), (2, 1, 0));
    assert_eq!(s.kind, careful::session::dumper::DumpType::Image);
    let folder = DumpFolder::read(&s.dir).unwrap();
    let seqs: Vec<i32> = folder.entries.iter().map(|e| e.seq).collect();
    assert_eq!(seqs, vec![0, 2]);
    ns.shutdown().await;
}

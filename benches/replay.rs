//! Replay and record speed over real loopback ports (embedded name server):
//! - replay timing error: p50/p99/max of each message's actual send instant against its schedule
//!   (start + offset / speed) at 1× (with and without the final yield-spin) and 10× (with the
//!   default lookahead of 32 prepared messages and with 8);
//! - as fast as possible: messages/s when pacing follows the readers' back-pressure;
//! - record throughput: messages/s written to disk by `Recorder` for 100 Hz-style Bottles
//!   (60 floats) and for 320×240 RGB frames, fed by an as-fast-as-possible replay.
//!
//! Run with `cargo bench --bench replay`; prints a table. `REPLAY_BENCH_SECONDS` sets the length
//! of the 1× session (default 5).

use careful::session::dumper::{DumpOptions, DumpWriter};
use careful::session::record::{RecordOptions, Recorder};
use careful::session::replay::{
    play, Pace, PortMap, PortSink, ReplayOptions, ReplayReport, Schedule, StreamSource,
};
use std::path::Path;
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

const T0: f64 = 1_700_000_000.0;

fn mocap_bottle(i: usize) -> Bottle {
    let t = i as f64 * 0.01;
    (0..60)
        .map(|k| Value::Float64(100.0 * (t + k as f64 * 0.1).sin()))
        .collect()
}

fn frame(k: usize) -> Image {
    let (w, h) = (320u32, 240u32);
    let px: Vec<u8> = (0..(w * h * 3) as usize)
        .map(|i| (i / 3 + k * 13) as u8)
        .collect();
    Image::from_packed(PixelCode::RGB, w, h, &px).unwrap()
}

/// A session with `bottles` messages at 100 Hz on `/bench/mocap` and `frames` at 30 Hz on
/// `/bench/cam` (either may be 0 for a one-stream session).
fn write_session(dir: &Path, bottles: usize, frames: usize) {
    if bottles > 0 {
        let mut w = DumpWriter::create_at(&dir.join("mocap"), DumpOptions::bottles()).unwrap();
        w.connection(T0, "/bench/mocap", true).unwrap();
        for i in 0..bottles {
            let t = T0 + i as f64 * 0.01;
            w.write_bottle(Some(Stamp::new(i as i32, t)), t, &mocap_bottle(i))
                .unwrap();
        }
        w.finish().unwrap();
    }
    if frames > 0 {
        let mut w = DumpWriter::create_at(&dir.join("cam"), DumpOptions::images()).unwrap();
        w.connection(T0, "/bench/cam", true).unwrap();
        for k in 0..frames {
            let t = T0 + 0.001 + k as f64 / 30.0;
            w.write_image(Some(Stamp::new(k as i32, t)), t, &frame(k))
                .unwrap();
        }
        w.finish().unwrap();
    }
}

fn pct(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// Replays `session` into one draining reader per stream; returns the report.
async fn replay_into_readers(
    client: &NameClient,
    session: &Path,
    pace: Pace,
    spin: Duration,
    lookahead: usize,
    tag: &str,
) -> ReplayReport {
    let streams = StreamSource::discover(session).unwrap();
    let map = PortMap::parse(&[], Some(format!("/{tag}"))).unwrap();
    let names = map.names_for(&streams).unwrap();
    let sink = PortSink::open(&names, client, PortOptions::default())
        .await
        .unwrap();
    let mut readers = Vec::new();
    for (i, n) in names.iter().enumerate() {
        let r = InputPort::open(
            &format!("/{tag}/reader{i}"),
            client,
            PortOptions {
                input_policy: InputPolicy::Fifo { bound: 64 },
                ..PortOptions::default()
            },
        )
        .await
        .unwrap();
        sink.ports()[i]
            .connect(r.name(), Carrier::Tcp)
            .await
            .unwrap();
        let _ = n;
        readers.push(tokio::spawn(async move {
            let mut n = 0u64;
            while r.read_timeout(Duration::from_secs(2)).await.is_some() {
                n += 1;
            }
            let _ = r.close().await;
            n
        }));
    }
    assert!(sink.wait_for_readers(Duration::from_secs(10)).await);
    let speed = match pace {
        Pace::Clock { speed } => speed,
        Pace::Readers => 1.0,
    };
    let opts = ReplayOptions {
        pace,
        spin,
        lookahead,
        keep_lateness: true,
        ..ReplayOptions::default()
    };
    let schedule = Schedule::new(&streams, speed).unwrap();
    let report = play(schedule, &streams, &sink, &opts).await.unwrap();
    let dropped: u64 = sink.dropped().iter().sum();
    sink.close(Duration::from_secs(10)).await.unwrap();
    let mut received = 0;
    for r in readers {
        received += r.await.unwrap();
    }
    if dropped > 0 || received != report.total() {
        println!(
            "  ({tag}: {dropped} dropped, {received}/{} received)",
            report.total()
        );
    }
    report
}

/// Replays `session` as fast as possible into a `Recorder`; returns (messages, seconds).
async fn record_throughput(client: &NameClient, session: &Path, out: &Path) -> (u64, f64) {
    let streams = StreamSource::discover(session).unwrap();
    let map = PortMap::parse(&[], Some("/rec".into())).unwrap();
    let names = map.names_for(&streams).unwrap();
    let sink = PortSink::open(&names, client, PortOptions::default())
        .await
        .unwrap();
    let recorder = Recorder::start(client, RecordOptions::new(out, names.clone()))
        .await
        .unwrap();
    assert!(sink.wait_for_readers(Duration::from_secs(10)).await);
    let start = Instant::now();
    let opts = ReplayOptions {
        pace: Pace::Readers,
        ..ReplayOptions::default()
    };
    let report = play(
        Schedule::new(&streams, 1.0).unwrap(),
        &streams,
        &sink,
        &opts,
    )
    .await
    .unwrap();
    assert!(
        recorder
            .wait_written(report.total(), Duration::from_secs(120))
            .await
    );
    let secs = start.elapsed().as_secs_f64();
    sink.close(Duration::from_secs(10)).await.unwrap();
    let rec = recorder.stop().await.unwrap();
    let written: u64 = rec.streams.iter().map(|s| s.written).sum();
    if rec.behind > 0 {
        println!(
            "  (recorder: writer behind {} times, up to {} queued; senders held back)",
            rec.behind, rec.max_queued
        );
    }
    (written, secs)
}

/// Replay at the clock's pace into readers: message lateness for each speed, spin and lookahead.
async fn paced_table(client: &NameClient, session: &Path) {
    println!(
        "| replay                     | messages | wall s | lateness p50 | p99      | max      |"
    );
    println!(
        "|----------------------------|---------:|-------:|-------------:|---------:|---------:|"
    );
    let runs = [
        ("1x, sleep + 1.5 ms spin", 1.0, 1500, 32),
        ("1x, sleep only", 1.0, 0, 32),
        ("10x, spin, lookahead 8", 10.0, 1500, 8),
        ("10x, spin, lookahead 32", 10.0, 1500, 32),
    ];
    for (k, (label, speed, spin_us, lookahead)) in runs.into_iter().enumerate() {
        let pace = Pace::Clock { speed };
        let spin = Duration::from_micros(spin_us);
        let r = replay_into_readers(client, session, pace, spin, lookahead, &format!("t{k}")).await;
        let mut l = r.lateness.clone();
        l.sort();
        println!(
            "| {label:<26} | {:>8} | {:>6.2} | {:>9.3} ms | {:>5.3} ms | {:>5.3} ms |",
            r.total(),
            r.elapsed.as_secs_f64(),
            pct(&l, 0.5).as_secs_f64() * 1e3,
            pct(&l, 0.99).as_secs_f64() * 1e3,
            r.max_late.as_secs_f64() * 1e3
        );
    }
}

/// Replay as fast as the readers take it: messages per second of Bottles and of frames.
async fn fast_table(client: &NameClient, bottles: &Path, frames: &Path) {
    println!("| as fast as possible        | messages | wall s | messages/s |");
    println!("|----------------------------|---------:|-------:|-----------:|");
    for (k, (label, dir)) in [
        ("Bottles (60 floats)", bottles),
        ("320x240 RGB frames", frames),
    ]
    .into_iter()
    .enumerate()
    {
        let r = replay_into_readers(
            client,
            dir,
            Pace::Readers,
            Duration::ZERO,
            8,
            &format!("f{k}"),
        )
        .await;
        let s = r.elapsed.as_secs_f64();
        println!(
            "| {label:<26} | {:>8} | {s:>6.2} | {:>10.0} |",
            r.total(),
            r.total() as f64 / s
        );
    }
}

/// Record a fast replay to disk (messages/s, MB/s), then the disk side alone.
async fn record_table(client: &NameClient, bottles: &Path, frames: &Path) {
    println!("| record (replay AFAP -> disk) | messages | wall s | messages/s | MB/s   |");
    println!("|------------------------------|---------:|-------:|-----------:|-------:|");
    for (label, dir, bytes_per) in [
        ("Bottles (60 floats)", bottles, 60.0 * 22.0),
        ("320x240 RGB frames", frames, 230_415.0),
    ] {
        let out = tempfile::tempdir().unwrap();
        let (n, s) = record_throughput(client, dir, out.path()).await;
        println!(
            "| {label:<28} | {n:>8} | {s:>6.2} | {:>10.0} | {:>6.1} |",
            n as f64 / s,
            n as f64 * bytes_per / s / 1e6
        );
    }
    // The disk side alone (no ports): what the writer thread can do.
    for (label, n) in [
        ("DumpWriter only, Bottles", 20_000usize),
        ("DumpWriter only, frames", 300),
    ] {
        dump_writer_row(label, n);
    }
}

/// One row of the disk side: `n` Bottles or frames (as `label` ends) through a `DumpWriter`.
fn dump_writer_row(label: &str, n: usize) {
    let out = tempfile::tempdir().unwrap();
    let image = label.ends_with("frames");
    let msgs: Vec<Bottle> = (0..100).map(mocap_bottle).collect();
    let img = frame(0);
    let start = Instant::now();
    let opts = if image {
        DumpOptions::images()
    } else {
        DumpOptions::bottles()
    };
    let mut w = DumpWriter::create_at(&out.path().join("d"), opts).unwrap();
    for i in 0..n {
        let st = Some(Stamp::new(i as i32, T0 + i as f64));
        if image {
            w.write_image(st, T0, &img).unwrap();
        } else {
            w.write_bottle(st, T0, &msgs[i % msgs.len()]).unwrap();
        }
    }
    w.finish().unwrap();
    let s = start.elapsed().as_secs_f64();
    let bytes_per = if image { 230_415.0 } else { 60.0 * 22.0 };
    println!(
        "| {label:<28} | {n:>8} | {s:>6.2} | {:>10.0} | {:>6.1} |",
        n as f64 / s,
        n as f64 * bytes_per / s / 1e6
    );
}

fn main() {
    let secs: f64 = std::env::var("REPLAY_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5.0);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
        let client = NameClient::new("127.0.0.1", ns.local_addr().port());
        let timed = tempfile::tempdir().unwrap();
        let bottles = (secs * 100.0) as usize;
        let frames = (secs * 30.0) as usize;
        write_session(timed.path(), bottles, frames);
        println!(
            "session: {bottles} Bottles (60 floats) at 100 Hz + {frames} 320x240 RGB frames at 30 Hz ({secs} s)"
        );
        println!();
        paced_table(&client, timed.path()).await;
        println!();
        let fast_b = tempfile::tempdir().unwrap();
        write_session(fast_b.path(), 20_000, 0);
        let fast_i = tempfile::tempdir().unwrap();
        write_session(fast_i.path(), 0, 300);
        fast_table(&client, fast_b.path(), fast_i.path()).await;
        println!();
        record_table(&client, fast_b.path(), fast_i.path()).await;
        ns.shutdown().await;
    });
}

//! How many MoCap frames per second `Recorder` writes to disk, fed over real loopback ports
//! (embedded name server) by an as-fast-as-possible replay of a session of 60-float MoCap
//! Bottles at 100 Hz plus a key-press stream (one press every 5 s of session time). Run before
//! and after a change to the recorder's flushing to see what it costs.
//!
//! Run with `cargo bench --bench record`; `RECORD_BENCH_FRAMES` sets the MoCap frames per run
//! (default 20 000), `RECORD_BENCH_RUNS` the runs (default 5). Prints every run and the median.

use careful::session::dumper::{DumpOptions, DumpWriter};
use careful::session::record::{RecordOptions, Recorder};
use careful::session::replay::{
    play, Pace, PortMap, PortSink, ReplayOptions, Schedule, StreamSource,
};
use std::path::Path;
use std::time::{Duration, Instant};
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::port::PortOptions;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::stamp::Stamp;

const T0: f64 = 1_700_000_000.0;

fn mocap_bottle(i: usize) -> Bottle {
    let t = i as f64 * 0.01;
    (0..60)
        .map(|k| Value::Float64(100.0 * (t + k as f64 * 0.1).sin()))
        .collect()
}

/// `frames` MoCap Bottles at 100 Hz on `/bench/mocap`, a key press every 5 s on `/bench/keys`.
fn write_session(dir: &Path, frames: usize) -> usize {
    let mut w = DumpWriter::create_at(&dir.join("mocap"), DumpOptions::bottles()).unwrap();
    w.connection(T0, "/bench/mocap", true).unwrap();
    for i in 0..frames {
        let t = T0 + i as f64 * 0.01;
        w.write_bottle(Some(Stamp::new(i as i32, t)), t, &mocap_bottle(i))
            .unwrap();
    }
    w.finish().unwrap();
    let mut w = DumpWriter::create_at(&dir.join("keys"), DumpOptions::bottles()).unwrap();
    w.connection(T0, "/bench/keys", true).unwrap();
    let presses = frames / 500;
    for k in 0..presses {
        let t = T0 + 0.005 + k as f64 * 5.0;
        let b: Bottle = vec![Value::String("key".into()), Value::Int32(k as i32)]
            .into_iter()
            .collect();
        w.write_bottle(Some(Stamp::new(k as i32, t)), t, &b)
            .unwrap();
    }
    w.finish().unwrap();
    presses
}

/// One as-fast-as-possible replay of `session` into a `Recorder`: (messages written, seconds
/// from the first send until the last message is written).
async fn record_once(client: &NameClient, session: &Path, out: &Path, tag: &str) -> (u64, f64) {
    let streams = StreamSource::discover(session).unwrap();
    let map = PortMap::parse(&[], Some(format!("/{tag}"))).unwrap();
    let names = map.names_for(&streams).unwrap();
    let sink = PortSink::open(&names, client, PortOptions::default())
        .await
        .unwrap();
    let mut ropts = RecordOptions::new(out, names.clone());
    ropts.prefix = format!("/rec{tag}");
    let recorder = Recorder::start(client, ropts).await.unwrap();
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
    (written, secs)
}

fn main() {
    let env = |k: &str, d: usize| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let frames = env("RECORD_BENCH_FRAMES", 20_000);
    let runs = env("RECORD_BENCH_RUNS", 5).max(1);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
        let client = NameClient::new("127.0.0.1", ns.local_addr().port());
        let session = tempfile::tempdir().unwrap();
        let presses = write_session(session.path(), frames);
        println!(
            "session: {frames} MoCap Bottles (60 floats) + {presses} key presses, replayed as fast as possible into Recorder"
        );
        println!("| run | messages | wall s | messages/s |");
        println!("|----:|---------:|-------:|-----------:|");
        let mut rates = Vec::new();
        for k in 0..runs {
            let out = tempfile::tempdir().unwrap();
            let (n, s) = record_once(&client, session.path(), out.path(), &format!("r{k}")).await;
            let rate = n as f64 / s;
            rates.push(rate);
            println!("| {k:>3} | {n:>8} | {s:>6.2} | {rate:>10.0} |");
        }
        rates.sort_by(f64::total_cmp);
        println!("median: {:.0} messages/s", rates[rates.len() / 2]);
        println!();
        println!("DumpWriter alone, {frames} MoCap lines (what the writer thread can take):");
        println!("| flush                           | wall s | lines/s |");
        println!("|---------------------------------|-------:|--------:|");
        let bottles: Vec<Bottle> = (0..100).map(mocap_bottle).collect();
        for (label, every) in [
            ("when the buffer fills only", usize::MAX),
            ("every 100 lines (1 s at 100 Hz)", 100),
            ("every line", 1),
        ] {
            let out = tempfile::tempdir().unwrap();
            let start = Instant::now();
            let mut w = DumpWriter::create_at(&out.path().join("m"), DumpOptions::bottles()).unwrap();
            for i in 0..frames {
                let t = T0 + i as f64 * 0.01;
                w.write_bottle(Some(Stamp::new(i as i32, t)), t, &bottles[i % 100])
                    .unwrap();
                if (i + 1) % every == 0 {
                    w.flush().unwrap();
                }
            }
            w.finish().unwrap();
            let s = start.elapsed().as_secs_f64();
            println!("| {label:<31} | {s:>6.2} | {:>7.0} |", frames as f64 / s);
        }
        ns.shutdown().await;
    });
}

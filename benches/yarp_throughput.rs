//! Loopback throughput and latency of our YARP ports, with raw TCP as the floor.
//!
//! Cases: a 60-float64 Bottle and a 320×240 rgb Image, over tcp and fast_tcp, through
//! `OutputPort` → `InputPort` with the embedded name server. Throughput is one-way messages per
//! second (the writer's reader queue holds every message, so nothing is dropped); latency is a
//! port-to-port ping-pong (A:o → B:i, B echoes on B:o → A:i), p50 and p99. The floor is a raw
//! loopback TCP socket pair moving the same number of bytes per message.
//!
//! Run: `cargo bench --bench yarp_throughput` (set `BENCH_QUICK=1` for a short run).

use careful::yarp::bottle::{Bottle, Value};
use careful::yarp::carrier::Carrier;
use careful::yarp::image::{Image, PixelCode};
use careful::yarp::net::nameclient::NameClient;
use careful::yarp::net::nameserver::NameServer;
use careful::yarp::net::{InputPolicy, InputPort, OutputPort, Payload, PortOptions};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

struct Case {
    label: &'static str,
    payload: Payload,
    messages: usize,
    pings: usize,
}

struct Row {
    label: String,
    per_sec: f64,
    p50: Duration,
    p99: Duration,
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn opts(reader_queue: usize) -> PortOptions {
    PortOptions {
        reader_queue,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    }
}

async fn ports_case(names: &NameClient, case: &Case, carrier: Carrier, tag: &str) -> Row {
    // Throughput.
    // The reader queue holds every message (they share one payload buffer), so the writer
    // never waits and nothing is dropped: the time is the pipeline's.
    let w = OutputPort::open(&format!("/bench/{tag}/w"), names, opts(case.messages + 1))
        .await
        .unwrap();
    let r = InputPort::open(&format!("/bench/{tag}/r"), names, opts(256))
        .await
        .unwrap();
    w.connect(r.name(), carrier).await.unwrap();
    let start = Instant::now();
    let reader = async {
        for _ in 0..case.messages {
            r.read().await.expect("delivery");
        }
    };
    let writer = async {
        for _ in 0..case.messages {
            w.write(case.payload.clone(), None);
        }
    };
    tokio::join!(reader, writer);
    let per_sec = case.messages as f64 / start.elapsed().as_secs_f64();
    assert_eq!(w.outputs()[0].dropped, 0);
    w.close().await.unwrap();
    r.close().await.unwrap();

    // Ping-pong latency.
    let a_out = OutputPort::open(&format!("/bench/{tag}/a:o"), names, opts(4))
        .await
        .unwrap();
    let a_in = InputPort::open(&format!("/bench/{tag}/a:i"), names, opts(4))
        .await
        .unwrap();
    let b_out = OutputPort::open(&format!("/bench/{tag}/b:o"), names, opts(4))
        .await
        .unwrap();
    let b_in = InputPort::open(&format!("/bench/{tag}/b:i"), names, opts(4))
        .await
        .unwrap();
    a_out.connect(b_in.name(), carrier).await.unwrap();
    b_out.connect(a_in.name(), carrier).await.unwrap();
    let pings = case.pings;
    let echo = async {
        for _ in 0..pings {
            let d = b_in.read().await.expect("ping");
            b_out.write(Payload::from_bytes(d.body), None);
        }
    };
    let mut rtts = Vec::with_capacity(pings);
    let ping = async {
        for _ in 0..pings {
            let t = Instant::now();
            a_out.write(case.payload.clone(), None);
            a_in.read().await.expect("pong");
            rtts.push(t.elapsed());
        }
    };
    tokio::join!(echo, ping);
    rtts.sort();
    for p in [a_out, b_out] {
        p.close().await.unwrap();
    }
    for p in [a_in, b_in] {
        p.close().await.unwrap();
    }
    Row {
        label: format!("{} {}", case.label, carrier),
        per_sec,
        p50: percentile(&rtts, 0.5),
        p99: percentile(&rtts, 0.99),
    }
}

/// Raw loopback TCP moving `size` bytes per message: one-way stream, then ping-pong.
async fn raw_case(label: &str, size: usize, messages: usize, pings: usize) -> Row {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let server = tokio::spawn(async move {
        let (mut s, _) = listener.accept().await.unwrap();
        s.set_nodelay(true).unwrap();
        let mut buf = vec![0u8; size];
        for _ in 0..messages {
            s.read_exact(&mut buf).await.unwrap();
        }
        s.write_all(b"k").await.unwrap();
        for _ in 0..pings {
            s.read_exact(&mut buf).await.unwrap();
            s.write_all(&buf).await.unwrap();
        }
    });
    let mut c = TcpStream::connect(addr).await.unwrap();
    c.set_nodelay(true).unwrap();
    let msg = vec![7u8; size];
    let start = Instant::now();
    for _ in 0..messages {
        c.write_all(&msg).await.unwrap();
    }
    let mut k = [0u8; 1];
    c.read_exact(&mut k).await.unwrap();
    let per_sec = messages as f64 / start.elapsed().as_secs_f64();
    let mut buf = vec![0u8; size];
    let mut rtts = Vec::with_capacity(pings);
    for _ in 0..pings {
        let t = Instant::now();
        c.write_all(&msg).await.unwrap();
        c.read_exact(&mut buf).await.unwrap();
        rtts.push(t.elapsed());
    }
    server.await.unwrap();
    rtts.sort();
    Row {
        label: format!("{label} raw tcp"),
        per_sec,
        p50: percentile(&rtts, 0.5),
        p99: percentile(&rtts, 0.99),
    }
}

fn us(d: Duration) -> String {
    format!("{:.1}", d.as_secs_f64() * 1e6)
}

fn main() {
    let quick = std::env::var_os("BENCH_QUICK").is_some();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
        let names = NameClient::new("127.0.0.1", ns.local_addr().port());
        let floats = Bottle((0..60).map(|i| Value::Float64(i as f64 * 0.25)).collect());
        let packed: Vec<u8> = (0..320 * 240 * 3).map(|i| (i % 253) as u8).collect();
        let img = Image::from_packed(PixelCode::RGB, 320, 240, &packed).unwrap();
        let scale = if quick { 10 } else { 1 };
        let cases = [
            Case {
                label: "bottle 60×f64",
                payload: Payload::from(&floats),
                messages: 20_000 / scale,
                pings: 2_000 / scale,
            },
            Case {
                label: "image 320×240 rgb",
                payload: Payload::from(&img),
                messages: 1_000 / scale,
                pings: 300 / scale,
            },
        ];
        println!(
            "{:<28} {:>12} {:>8} {:>10} {:>10} {:>8}",
            "case", "msg/s", "vs raw", "rtt p50 µs", "rtt p99 µs", "vs raw"
        );
        for (k, case) in cases.iter().enumerate() {
            // The same bytes a tcp message of this payload puts on the wire, for the floor.
            let wire = case.payload.len() + 8 + 18 + 4 * 4;
            let raw = raw_case(case.label, wire, case.messages, case.pings).await;
            let mut rows = Vec::new();
            for (j, carrier) in [Carrier::Tcp, Carrier::FastTcp].into_iter().enumerate() {
                rows.push(ports_case(&names, case, carrier, &format!("c{k}{j}")).await);
            }
            println!(
                "{:<28} {:>12.0} {:>8} {:>10} {:>10} {:>8}",
                raw.label,
                raw.per_sec,
                "1.00",
                us(raw.p50),
                us(raw.p99),
                "1.00"
            );
            for r in rows {
                println!(
                    "{:<28} {:>12.0} {:>8.2} {:>10} {:>10} {:>8.2}",
                    r.label,
                    r.per_sec,
                    r.per_sec / raw.per_sec,
                    us(r.p50),
                    us(r.p99),
                    r.p50.as_secs_f64() / raw.p50.as_secs_f64()
                );
            }
        }
        ns.shutdown().await;
    });
}

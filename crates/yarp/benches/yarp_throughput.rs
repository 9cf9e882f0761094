//! Loopback throughput and latency of our YARP ports, with raw TCP as the floor.
//!
//! Cases: a 60-float64 Bottle and a 320×240 rgb Image, over tcp and fast_tcp, through
//! `OutputPort` → `InputPort` with the embedded name server. Throughput is one-way messages per
//! second (the writer's reader queue holds every message, so nothing is dropped); latency is a
//! port-to-port ping-pong (A:o → B:i, B echoes on B:o → A:i), p50 and p99. The floor is a raw
//! loopback TCP socket pair moving the same number of bytes per message.
//!
//! RPC round trips (`RpcClient::call` → an echoing `RpcServer`, one connection) are measured for
//! us and, when real YARP 3.5 is installed (`CAREFUL_YARP_BIN`), for YARP itself in the same run:
//! `scripts/bench_yarp.py` drives YARP's `BufferedPort` (one-way, strict writes) and `Port`
//! write-with-reply against an isolated `yarpserver` on loopback, and the table shows our rate
//! as a multiple of YARP's.
//!
//! The Bottle round trips are timed again from a spawned task (the port's own tasks then wake
//! within the runtime) and on a current-thread runtime (no cross-thread wake-ups at all).
//!
//! udp (320×240 rgb images, one way): YARP's own C++ (`tests/peers/udp_peer.cpp`, linked against
//! the pip build: `BufferedPort<ImageOf<PixelRgb>>`, strict writes, a strict reader that checks
//! every pixel) writer to reader, then ours to ours, at full speed and at YARP's measured rate,
//! and each of ours against YARP's other end. Rates are images per second at the reader (first
//! arrival to last); losses are images written and never delivered (udp drops, no retries).
//! `BENCH_UDP=0` skips it.
//!
//! Run: `cargo bench --bench yarp_throughput` (set `BENCH_QUICK=1` for a short run).

use std::process::{Command, Stdio};
use yarp::input::InputPort;
use yarp::message::Payload;
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::output::OutputPort;
use yarp::port::{InputPolicy, PortOptions};
use yarp::rpc::{RpcClient, RpcServer};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

#[path = "../tests/it/common/cpp_peer.rs"]
mod cpp_peer;
#[path = "../tests/it/common/real_yarp.rs"]
mod real_yarp;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

#[derive(Clone)]
struct Case {
    label: &'static str,
    payload: Payload,
    messages: usize,
    pings: usize,
    /// Whether the reader decodes each delivery as an `Image` (as YARP's `BufferedPortImageRgb`
    /// hands the reader a decoded image).
    image: bool,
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
            let d = r.read().await.expect("delivery");
            if case.image {
                let img = d.image().expect("image");
                assert_eq!(img.width, 320);
            }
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

/// Our RPC round trip: `RpcClient::call` to an `RpcServer` that echoes, over one connection.
async fn rpc_case(
    names: &NameClient,
    request: &Bottle,
    carrier: Carrier,
    pings: usize,
    tag: &str,
) -> (Duration, Duration) {
    let server = RpcServer::open_inline(
        &format!("/bench/{tag}/rpc"),
        names,
        PortOptions::default(),
        |req| req,
    )
    .await
    .unwrap();
    let mut client = RpcClient::connect_at(
        server.addr(),
        server.name(),
        &format!("/bench/{tag}/c"),
        carrier,
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    let mut rtts = Vec::with_capacity(pings);
    for _ in 0..pings {
        let t = Instant::now();
        client.call(request).await.unwrap();
        rtts.push(t.elapsed());
    }
    client.close().await.unwrap();
    server.close().await.unwrap();
    rtts.sort();
    (percentile(&rtts, 0.5), percentile(&rtts, 0.99))
}

/// Real YARP 3.5 run through `scripts/bench_yarp.py`: an isolated world from the interop tests'
/// harness (its own conf dir, a real `yarpserver` on loopback, process groups stopped on drop).
struct RealYarp {
    world: real_yarp::YarpWorld,
}

impl RealYarp {
    fn start() -> Result<RealYarp, String> {
        let bin = real_yarp::yarp_bin()?;
        let mut world = real_yarp::YarpWorld::new(bin, real_yarp::free_port_block());
        world.start_real_server();
        Ok(RealYarp { world })
    }

    fn script(&self, args: &[&str]) -> Command {
        let mut c = self.world.command("python");
        // Quiet, so the script's stdout is only its "ready" and JSON lines.
        c.env("YARP_QUIET", "1")
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../scripts/bench_yarp.py"
            ))
            .args(args)
            .stderr(Stdio::null());
        c
    }

    /// Runs a server role (reader/echo) and a client role (writer/rpc); returns the JSON line
    /// printed by `json_from` (0 = server, 1 = client).
    fn pair(
        &self,
        server: &[&str],
        client: &[&str],
        json_from: usize,
    ) -> Option<serde_json::Value> {
        let mut srv = self.script(server).stdout(Stdio::piped()).spawn().ok()?;
        let mut out = std::io::BufReader::new(srv.stdout.take()?);
        let mut line = String::new();
        use std::io::BufRead;
        out.read_line(&mut line).ok()?; // "ready"
        let cli = self.script(client).stdout(Stdio::piped()).output().ok()?;
        let text = if json_from == 1 {
            String::from_utf8_lossy(&cli.stdout).into_owned()
        } else {
            let mut all = String::new();
            let _ = out.read_line(&mut all);
            all
        };
        real_yarp::kill_group(&mut srv);
        text.lines().find_map(|l| serde_json::from_str(l).ok())
    }

    /// One-way messages per second and RPC round-trip p50/p99 (µs) for a kind and carrier.
    fn measure(
        &self,
        kind: &str,
        carrier: &str,
        messages: usize,
        pings: usize,
        tag: &str,
    ) -> Option<(f64, f64, f64)> {
        let (r, w, e, c) = (
            format!("/yb/{tag}/r"),
            format!("/yb/{tag}/w"),
            format!("/yb/{tag}/e"),
            format!("/yb/{tag}/c"),
        );
        let n = messages.to_string();
        let tput = self.pair(
            &["reader", "--name", &r, "--n", &n, "--kind", kind],
            &[
                "writer",
                "--name",
                &w,
                "--to",
                &r,
                "--carrier",
                carrier,
                "--n",
                &n,
                "--kind",
                kind,
            ],
            0,
        )?;
        let p = pings.to_string();
        let lat = self.pair(
            &["echo", "--name", &e],
            &[
                "rpc",
                "--name",
                &c,
                "--to",
                &e,
                "--carrier",
                carrier,
                "--n",
                &p,
                "--kind",
                kind,
            ],
            1,
        )?;
        Some((
            tput["per_s"].as_f64()?,
            lat["p50_us"].as_f64()?,
            lat["p99_us"].as_f64()?,
        ))
    }
}

fn us(d: Duration) -> String {
    format!("{:.1}", d.as_secs_f64() * 1e6)
}

/// The bytes a tcp message of `payload` puts on the wire (index, command, body), for the floor.
fn wire_len(payload: &Payload) -> usize {
    payload.len() + 8 + 18 + 4 * 4
}

/// The title and header of a round-trip table, and its raw-TCP row.
fn print_rtt_table(title: &str, raw: &Row) {
    println!("\n{title}");
    println!(
        "{:<30} {:>11} {:>11} {:>8}",
        "case", "rtt p50 µs", "rtt p99 µs", "vs raw"
    );
    println!(
        "{:<30} {:>11} {:>11} {:>8}",
        "raw tcp",
        us(raw.p50),
        us(raw.p99),
        "1.00"
    );
}

/// One row of a round-trip table: p50 and p99, and p50 against the raw row's.
fn print_rtt_row(label: &str, p50: Duration, p99: Duration, raw: &Row) {
    println!(
        "{:<30} {:>11} {:>11} {:>8.2}",
        label,
        us(p50),
        us(p99),
        p50.as_secs_f64() / raw.p50.as_secs_f64()
    );
}

/// One udp measurement: images delivered of those written, and the reader's rate.
#[derive(Clone, Copy, Debug)]
struct UdpRun {
    received: u64,
    written: u64,
    per_sec: f64,
}

impl UdpRun {
    fn loss(&self) -> f64 {
        1.0 - self.received as f64 / self.written as f64
    }

    fn from_cpp(r: cpp_peer::Received) -> UdpRun {
        UdpRun {
            received: r.received - r.bad,
            written: r.expected,
            per_sec: (r.received.max(2) - 1) as f64 / r.seconds.max(1e-9),
        }
    }
}

/// The image the C++ peer draws for count `k` (r = x + k, g = y, b = x·y + k, mod 256; it
/// repeats every 8 counts: pass `k % 8`).
fn pattern(k: u32) -> Image {
    let mut packed = Vec::with_capacity(320 * 240 * 3);
    for y in 0..240u32 {
        for x in 0..320u32 {
            packed.extend_from_slice(&[(x + k) as u8, y as u8, (x * y + k) as u8]);
        }
    }
    Image::from_packed(PixelCode::RGB, 320, 240, &packed).unwrap()
}

/// Our writer: `n` pattern images as fast as it can, or at `rate` per second.
async fn udp_write(w: &OutputPort, frames: &[Payload], n: usize, rate: Option<f64>) {
    let mut tick = rate.map(|r| tokio::time::interval(Duration::from_secs_f64(1.0 / r)));
    for k in 0..n {
        if let Some(t) = tick.as_mut() {
            t.tick().await;
        }
        w.write(
            frames[k % frames.len()].clone(),
            Some(Stamp::new(k as i32, 1.7e9 + k as f64)),
        );
        // The reader queue holds every image: a full-speed writer waits only for the socket.
        if k % 64 == 63 {
            w.flush(Duration::from_secs(30)).await;
        }
    }
    w.flush(Duration::from_secs(30)).await;
}

/// Our reader: images until `n` or none for 3 s after the first (60 s before), each compared
/// with the pattern of its envelope's count.
async fn udp_read(r: &InputPort, frames: &[Vec<u8>], n: usize) -> UdpRun {
    let (mut got, mut first, mut last) = (0u64, None, Instant::now());
    while got < n as u64 {
        let wait = if first.is_some() { 3 } else { 60 };
        let Some(d) = r.read_timeout(Duration::from_secs(wait)).await else {
            break;
        };
        last = Instant::now();
        first.get_or_insert(last);
        let k = d.stamp.map_or(0, |s| s.count) as usize;
        if d.body == frames[k % frames.len()] {
            got += 1;
        }
    }
    let secs = first.map_or(0.0, |f| (last - f).as_secs_f64());
    UdpRun {
        received: got,
        written: n as u64,
        per_sec: (got.max(2) - 1) as f64 / secs.max(1e-9),
    }
}

/// Bottle round trips on a current-thread runtime, ours and raw TCP side by side.
fn current_thread_section(quick: bool) {
    // The same Bottle round trips on a current-thread runtime: no cross-thread wake-ups, which
    // on this 2-core VM cost tens of µs per hop and move the multi-thread floor from run to
    // run (raw TCP itself measured 18–79 µs there). Ours and raw side by side, same runtime.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
        let names = NameClient::new("127.0.0.1", ns.local_addr().port());
        let floats = Bottle((0..60).map(|i| Value::Float64(i as f64 * 0.25)).collect());
        let scale = if quick { 10 } else { 1 };
        let case = Case {
            label: "bottle 60×f64",
            payload: Payload::from(&floats),
            messages: 2_000 / scale,
            pings: 2_000 / scale,
            image: false,
        };
        let wire = wire_len(&case.payload);
        let raw = raw_case(case.label, wire, case.messages, case.pings).await;
        print_rtt_table(
            "round trips on a current-thread runtime (Bottle 60×f64):",
            &raw,
        );
        for (j, carrier) in [Carrier::Tcp, Carrier::FastTcp].into_iter().enumerate() {
            let tag = format!("st{j}");
            let ports = ports_case(&names, &case, carrier, &tag).await;
            let (p50, p99) = rpc_case(&names, &floats, carrier, case.pings, &tag).await;
            for (label, a, b) in [
                ("ports ping-pong", ports.p50, ports.p99),
                ("rpc inline", p50, p99),
            ] {
                print_rtt_row(&format!("{carrier} {label}"), a, b, &raw);
            }
        }
        ns.shutdown().await;
    });
}

/// Our writer's udp pacing: the default, or `BENCH_UDP_BURST=BYTES` (and `BENCH_UDP_PAUSE_US`).
fn pacing_from_env() -> yarp::udp::UdpPacing {
    let mut pacing = yarp::udp::UdpPacing::default();
    if let Some(b) = std::env::var("BENCH_UDP_BURST")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        pacing.burst = b;
    }
    if let Some(us) = std::env::var("BENCH_UDP_PAUSE_US")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        pacing.pause = Duration::from_micros(us);
    }
    println!(
        "our writer's pacing: bursts of {} bytes, {} µs apart",
        pacing.burst,
        pacing.pause.as_micros()
    );
    pacing
}

/// The udp section on a two-worker runtime.
fn udp_on_two_threads(quick: bool) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    udp_section(&rt, quick);
}

/// The udp section: YARP C++ both ends, ours both ends, and the mixed pairs.
fn udp_section(rt: &tokio::runtime::Runtime, quick: bool) {
    let n = if quick { 300 } else { 2000 };
    println!("\nudp, 320×240 rgb images one way ({n} written per run; loss = never delivered):");
    let yarp = match RealYarp::start() {
        Ok(y) => y,
        Err(why) => return println!("udp section skipped: real YARP 3.5 not available: {why}"),
    };
    let peer = match cpp_peer::udp_peer(&yarp.world.bin) {
        Ok(p) => p,
        Err(why) => return println!("udp section skipped: the C++ peer did not build: {why}"),
    };
    let frames: Vec<Payload> = (0..8).map(|k| Payload::from(&pattern(k))).collect();
    let pacing = pacing_from_env();
    let bench = UdpBench {
        rt,
        names: NameClient::new("127.0.0.1", yarp.world.port),
        world: &yarp.world,
        peer,
        bodies: frames.iter().map(|f| f.blocks().concat()).collect(),
        frames,
        opts: PortOptions {
            reader_queue: n + 1,
            input_policy: InputPolicy::Fifo { bound: n + 1 },
            udp_pacing: pacing,
            ..PortOptions::default()
        },
        n,
    };
    let yarp_tcp = bench.cpp_reader("yt", &mut |to| bench.cpp_write("yt", to, "tcp"));
    let yarp_udp = bench.cpp_reader("yu", &mut |to| bench.cpp_write("yu", to, "udp"));
    let Some(yarp_udp) = yarp_udp else {
        return println!("udp section skipped: the C++ peer gave no result");
    };
    let at_yarp = Some(yarp_udp.per_sec);
    let ours_max = bench.ours_to_ours("om", None);
    let ours_at_yarp = bench.ours_to_ours("oy", at_yarp);
    let to_cpp_max = bench.cpp_reader("cm", &mut |to| bench.ours_write("cm", to, None));
    let to_cpp_at_yarp = bench.cpp_reader("cy", &mut |to| bench.ours_write("cy", to, at_yarp));
    let from_cpp = bench.cpp_to_ours("fc");
    println!(
        "{:<44} {:>10} {:>9} {:>8}",
        "writer → reader", "images/s", "vs YARP", "lost"
    );
    let row = |label: &str, run: Option<UdpRun>| match run {
        Some(u) => println!(
            "{:<44} {:>10.0} {:>8.2}× {:>7.1}%",
            label,
            u.per_sec,
            u.per_sec / yarp_udp.per_sec,
            100.0 * u.loss()
        ),
        None => println!("{label:<44} {:>10}", "failed"),
    };
    row("YARP C++ → YARP C++, tcp (reference)", yarp_tcp);
    row("YARP C++ → YARP C++, udp (the baseline)", Some(yarp_udp));
    row("ours → ours, udp, full speed", Some(ours_max));
    row(
        &format!("ours → ours, udp, at YARP's {:.0}/s", yarp_udp.per_sec),
        Some(ours_at_yarp),
    );
    row("ours → YARP C++, udp, full speed", to_cpp_max);
    row(
        &format!("ours → YARP C++, udp, at YARP's {:.0}/s", yarp_udp.per_sec),
        to_cpp_at_yarp,
    );
    row("YARP C++ → ours, udp", Some(from_cpp));
}

/// What every udp run shares: the real YARP world and its C++ peer, our ports' options, and the
/// `n` pattern images written per run (as payloads and as the bytes a reader should get).
struct UdpBench<'a> {
    rt: &'a tokio::runtime::Runtime,
    names: NameClient,
    world: &'a real_yarp::YarpWorld,
    peer: std::path::PathBuf,
    frames: Vec<Payload>,
    bodies: Vec<Vec<u8>>,
    opts: PortOptions,
    n: usize,
}

impl UdpBench<'_> {
    /// The C++ peer with `args`, quiet.
    fn cpp(&self, args: &[&str]) -> Command {
        let mut c = self.world.command(self.peer.to_str().unwrap());
        c.args(args).env("YARP_QUIET", "1").stderr(Stdio::null());
        c
    }

    /// A C++ reader ("ready", then its summary line) while `write` runs.
    fn cpp_reader(&self, tag: &str, write: &mut dyn FnMut(&str)) -> Option<UdpRun> {
        let name = format!("/ub/{tag}/yr");
        let count = self.n.to_string();
        let mut child = self
            .cpp(&["recv", "--name", &name, "--n", &count])
            .stdout(Stdio::piped())
            .spawn()
            .ok()?;
        let mut out = std::io::BufReader::new(child.stdout.take()?);
        let mut line = String::new();
        use std::io::BufRead;
        out.read_line(&mut line).ok()?;
        write(&name);
        line.clear();
        out.read_line(&mut line).ok()?;
        real_yarp::kill_group(&mut child);
        cpp_peer::Received::parse(&line).map(UdpRun::from_cpp)
    }

    /// A C++ writer of `n` images to `to` over `carrier`, until it is done.
    fn cpp_write(&self, tag: &str, to: &str, carrier: &str) {
        let name = format!("/ub/{tag}/yw");
        let count = self.n.to_string();
        let args = [
            "send",
            "--name",
            &name,
            "--to",
            to,
            "--carrier",
            carrier,
            "--n",
            &count,
        ];
        let _ = self.cpp(&args).stdout(Stdio::null()).status();
    }

    /// Our writer of `n` images to `to` over udp (at `rate` per second, or full speed).
    fn ours_write(&self, tag: &str, to: &str, rate: Option<f64>) {
        self.rt.block_on(async {
            let w = OutputPort::open(&format!("/ub/{tag}/w"), &self.names, self.opts.clone())
                .await
                .unwrap();
            w.connect(to, Carrier::Udp).await.unwrap();
            udp_write(&w, &self.frames, self.n, rate).await;
            tokio::time::sleep(Duration::from_millis(300)).await;
            w.close().await.unwrap();
        })
    }

    /// Our writer to our reader over udp (at `rate` per second, or full speed).
    fn ours_to_ours(&self, tag: &str, rate: Option<f64>) -> UdpRun {
        let (names, opts, n) = (&self.names, &self.opts, self.n);
        self.rt.block_on(async {
            let r = InputPort::open(&format!("/ub/{tag}/r"), names, opts.clone())
                .await
                .unwrap();
            let w = OutputPort::open(&format!("/ub/{tag}/w"), names, opts.clone())
                .await
                .unwrap();
            w.connect(r.name(), Carrier::Udp).await.unwrap();
            let (run, ()) = tokio::join!(
                udp_read(&r, &self.bodies, n),
                udp_write(&w, &self.frames, n, rate)
            );
            w.close().await.unwrap();
            r.close().await.unwrap();
            run
        })
    }

    /// The C++ writer to our reader over udp (ours reads on the runtime while the peer runs).
    fn cpp_to_ours(&self, tag: &str) -> UdpRun {
        let reader = format!("/ub/{tag}/r");
        let r = self
            .rt
            .block_on(InputPort::open(&reader, &self.names, self.opts.clone()))
            .unwrap();
        let reading = self.rt.spawn({
            let (bodies, n) = (self.bodies.clone(), self.n);
            async move {
                let run = udp_read(&r, &bodies, n).await;
                (run, r)
            }
        });
        self.cpp_write(tag, &reader, "udp");
        let (run, r) = self.rt.block_on(reading).unwrap();
        self.rt.block_on(r.close()).unwrap();
        run
    }
}

/// The 60-float64 Bottle of the first case (and its RPC request).
fn sixty_floats() -> Bottle {
    Bottle((0..60).map(|i| Value::Float64(i as f64 * 0.25)).collect())
}

/// The two cases, a 60-float64 Bottle and a 320×240 rgb Image (a tenth of the messages when
/// `quick`).
fn cases(quick: bool) -> [Case; 2] {
    let packed: Vec<u8> = (0..320 * 240 * 3).map(|i| (i % 253) as u8).collect();
    let img = Image::from_packed(PixelCode::RGB, 320, 240, &packed).unwrap();
    let scale = if quick { 10 } else { 1 };
    [
        Case {
            label: "bottle 60×f64",
            payload: Payload::from(&sixty_floats()),
            messages: 20_000 / scale,
            pings: 2_000 / scale,
            image: false,
        },
        Case {
            label: "image 320×240 rgb",
            payload: Payload::from(&img),
            messages: 1_000 / scale,
            pings: 300 / scale,
            image: true,
        },
    ]
}

/// The main table: per case, the raw TCP floor, then per carrier our ports, our RPC and (when
/// installed) real YARP 3.5.
async fn tcp_table(names: &NameClient, cases: &[Case], yarp: Option<&RealYarp>) {
    println!(
        "{:<30} {:>10} {:>8} {:>8} {:>11} {:>11} {:>8}",
        "case", "msg/s", "vs raw", "vs YARP", "rtt p50 µs", "rtt p99 µs", "vs raw"
    );
    // An image-sized RPC request, as the YARP script sends it (its bindings cannot build blobs).
    let blob = Bottle::new().with("a".repeat(320 * 240 * 3));
    for (k, case) in cases.iter().enumerate() {
        // The same bytes a tcp message of this payload puts on the wire, for the floor.
        let wire = wire_len(&case.payload);
        let raw = raw_case(case.label, wire, case.messages, case.pings).await;
        println!(
            "{:<30} {:>10.0} {:>8} {:>8} {:>11} {:>11} {:>8}",
            raw.label,
            raw.per_sec,
            "1.00",
            "",
            us(raw.p50),
            us(raw.p99),
            "1.00"
        );
        let rpc_request = if k == 0 { sixty_floats() } else { blob.clone() };
        let kind = if k == 0 { "bottle" } else { "image" };
        for (j, carrier) in [Carrier::Tcp, Carrier::FastTcp].into_iter().enumerate() {
            let tag = format!("c{k}{j}");
            let real =
                yarp.and_then(|y| y.measure(kind, carrier.name(), case.messages, case.pings, &tag));
            let ours = ports_case(names, case, carrier, &tag).await;
            let rpc = rpc_case(names, &rpc_request, carrier, case.pings, &tag).await;
            print_carrier_rows(case, carrier, &raw, &ours, rpc, real);
        }
    }
}

/// The rows of one case over one carrier, against the raw floor: our ports, our RPC round trip
/// (p50, p99) and real YARP's (msg/s, p50 and p99 in µs) when measured.
fn print_carrier_rows(
    case: &Case,
    carrier: Carrier,
    raw: &Row,
    ours: &Row,
    (rpc50, rpc99): (Duration, Duration),
    real: Option<(f64, f64, f64)>,
) {
    let vs_yarp = real
        .map(|(per_s, _, _)| format!("{:.1}×", ours.per_sec / per_s))
        .unwrap_or_default();
    println!(
        "{:<30} {:>10.0} {:>8.2} {:>8} {:>11} {:>11} {:>8.2}",
        format!("{} ports", ours.label),
        ours.per_sec,
        ours.per_sec / raw.per_sec,
        vs_yarp,
        us(ours.p50),
        us(ours.p99),
        ours.p50.as_secs_f64() / raw.p50.as_secs_f64()
    );
    println!(
        "{:<30} {:>10} {:>8} {:>8} {:>11} {:>11} {:>8.2}",
        format!("{} {carrier} rpc inline", case.label),
        "",
        "",
        "",
        us(rpc50),
        us(rpc99),
        rpc50.as_secs_f64() / raw.p50.as_secs_f64()
    );
    if let Some((per_s, p50, p99)) = real {
        println!(
            "{:<30} {:>10.0} {:>8.2} {:>8} {:>11.1} {:>11.1} {:>8.2}",
            format!("{} {carrier} YARP 3.5", case.label),
            per_s,
            per_s / raw.per_sec,
            "1.0×",
            p50,
            p99,
            p50 * 1e-6 / raw.p50.as_secs_f64()
        );
    }
}

/// The same Bottle round trips run from a spawned task instead of `block_on`'s thread: the
/// port's own tasks (the writer of each output, the reader of each connection) are then woken
/// from a worker, into its LIFO slot, rather than from a thread outside the runtime, which costs
/// a cross-thread unpark (futex) per hop.
async fn spawned_task_section(names: &NameClient, case: &Case) {
    let case = case.clone();
    let wire = wire_len(&case.payload);
    let (label, messages, pings) = (case.label, case.messages, case.pings);
    let raw = tokio::spawn(async move { raw_case(label, wire, messages, pings).await })
        .await
        .unwrap();
    print_rtt_table(
        "round trips from a spawned task, multi-thread runtime (Bottle 60×f64):",
        &raw,
    );
    for (j, carrier) in [Carrier::Tcp, Carrier::FastTcp].into_iter().enumerate() {
        let (names, case) = (names.clone(), case.clone());
        let row =
            tokio::spawn(
                async move { ports_case(&names, &case, carrier, &format!("sp{j}")).await },
            )
            .await
            .unwrap();
        print_rtt_row(
            &format!("{carrier} ports ping-pong"),
            row.p50,
            row.p99,
            &raw,
        );
    }
}

fn main() {
    let quick = std::env::var_os("BENCH_QUICK").is_some();
    if std::env::var("BENCH_UDP").as_deref() == Ok("only") {
        return udp_on_two_threads(quick);
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
        let names = NameClient::new("127.0.0.1", ns.local_addr().port());
        let cases = cases(quick);
        let yarp = match RealYarp::start() {
            Ok(y) => Some(y),
            Err(why) => {
                println!("real YARP 3.5 baseline skipped: {why}");
                None
            }
        };
        tcp_table(&names, &cases, yarp.as_ref()).await;
        spawned_task_section(&names, &cases[0]).await;
        ns.shutdown().await;
    });

    current_thread_section(quick);
    if std::env::var("BENCH_UDP").as_deref() != Ok("0") {
        udp_on_two_threads(quick);
    }
}

//! `/careful/debug/image:o` end to end over loopback: a synthetic session with the camera
//! replayed through real ports into the service (in-process, the shipped models through ONNX
//! Runtime). The camera images as the replay sent them are read on a second connection of the
//! replay's camera port, the debug images on the service's port and the flow speeds on
//! `scope:o`, and the three compared image by image:
//! - with no reader on `debug/image:o`, nothing is drawn (the service's count stays 0);
//! - with one, every image the flow took comes back at the flow's size with the input's
//!   envelope; outside the drawn panels a pixel is the input's, or the input half-tinted where
//!   the flow moved, and moving images have tinted pixels; the bar's filled height is the
//!   flow speed that `scope:o` gives for that image.
//!
//! With real YARP installed (`CAREFUL_YARP_BIN`), YARP's Python `BufferedPortImageRgb` reads
//! the port over tcp and over udp, and gets the images our own reader does.

use crate::common::real_yarp;

use careful::experiment::ports::{self, ServicePort, DEFAULT_PREFIX};
use careful::experiment::protocol::Protocol;
use careful::infer::Models;
use careful::service::debug_view::{Layout, TINT};
use careful::service::engine::ModelEngine;
use careful::service::serve::{ServeConfig, Service};
use careful::service::wire;
use careful::session::dumper::DumpType;
use careful::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use careful::synth::{self, SynthConfig};
use opencv::core::Point;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;
use yarp::input::InputPort;
use yarp::message::Delivery;
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::bottle::Value;
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn fifo() -> PortOptions {
    PortOptions {
        reader_queue: 4096,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    }
}

/// A synthetic session of subject 1 (the given protocol trials) with the camera.
fn session(dir: &Path, trials: &[u32]) -> PathBuf {
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(trials),
        camera: Some(DumpType::Image),
        ..SynthConfig::standard(11)
    };
    synth::synthesize(&cfg, dir).expect("synthesise");
    synth::subject_dir(dir, 1)
}

/// The embedded name server and the service.
struct World {
    server: Option<NameServerHandle>,
    names: NameClient,
    service: Service,
}

impl World {
    async fn start(port: u16) -> World {
        let server = NameServer::bind(("127.0.0.1", port)).await.unwrap();
        let addr = server.local_addr();
        let names = NameClient::new(addr.ip().to_string(), addr.port());
        let config = ServeConfig::default();
        let models = Models::load_for(&models_dir(), config.camera.flow.method)
            .expect("the shipped models load");
        let service = Service::start(
            config,
            names.clone(),
            Box::new(ModelEngine::new(models)),
            wire::encoder(),
            None,
        )
        .await
        .expect("the service starts");
        World {
            server: Some(server),
            names,
            service,
        }
    }

    /// Writers for the camera and the key presses of `subject`, connected to the service.
    async fn sources(&self, subject: &Path) -> (Vec<StreamSource>, PortSink) {
        let keep = [ports::CAMERA_PORT, ports::KEYS_PORT];
        let streams: Vec<StreamSource> = StreamSource::discover(subject)
            .unwrap()
            .into_iter()
            .filter(|s| s.info.source_port().is_some_and(|p| keep.contains(&p)))
            .collect();
        let names: Vec<String> = streams
            .iter()
            .map(|s| s.info.source_port().unwrap().to_string())
            .collect();
        let sink = PortSink::open(&names, &self.names, fifo()).await.unwrap();
        for (port, name) in sink.ports().iter().zip(&names) {
            let to = if name == ports::CAMERA_PORT {
                ServicePort::Camera
            } else {
                ServicePort::Keys
            };
            yarp::remote::connect(
                &self.names,
                port.name(),
                &to.name(DEFAULT_PREFIX),
                Some(Carrier::Tcp),
            )
            .await
            .unwrap();
        }
        assert!(sink.wait_for_readers(Duration::from_secs(5)).await);
        (streams, sink)
    }

    /// A reader of `from`, over `carrier`.
    async fn reader(&self, name: &str, from: &str, carrier: Carrier) -> InputPort {
        let port = InputPort::open(name, &self.names, fifo()).await.unwrap();
        yarp::remote::connect(&self.names, from, port.name(), Some(carrier))
            .await
            .unwrap();
        port
    }

    fn debug_images(&self) -> u64 {
        self.service.status.lock().unwrap().debug_images
    }

    fn camera_images(&self) -> u64 {
        self.service.status.lock().unwrap().streams[2].received
    }

    async fn stop(mut self) {
        self.service.stop();
        self.service.wait().await;
        if let Some(s) = self.server.take() {
            s.shutdown().await;
        }
    }
}

async fn replay(streams: &[StreamSource], sink: &PortSink) {
    let schedule = Schedule::new(streams, 1.0).unwrap();
    let opts = ReplayOptions {
        pace: Pace::Clock { speed: 1.0 },
        ..ReplayOptions::default()
    };
    play(schedule, streams, sink, &opts).await.expect("replay");
}

/// Everything `port` delivers until `quiet` passes without a message after the first (a bug
/// fails after 120 s).
async fn read_all(port: &InputPort, quiet: Duration) -> Vec<Delivery> {
    let mut out = Vec::new();
    let mut wait = Duration::from_secs(120);
    while let Some(d) = port.read_timeout(wait).await {
        wait = quiet;
        out.push(d);
    }
    out
}

fn px(img: &Image, x: i32, y: i32) -> [u8; 3] {
    let r = img.row(y as usize);
    let i = x as usize * 3;
    [r[i], r[i + 1], r[i + 2]]
}

/// What one debug image shows against its input: tinted pixels, pixels that are neither the
/// input's nor its tint (must be none), and the bar's filled rows.
struct Compared {
    tinted: usize,
    wrong: Vec<(i32, i32, [u8; 3], [u8; 3])>,
    bar_rows: i32,
}

fn compare(input: &Image, shown: &Image) -> Compared {
    let l = Layout::of(shown.width as i32, shown.height as i32);
    let drawn = |x: i32, y: i32| {
        [l.header, l.answers, l.bar, l.chart]
            .iter()
            .any(|r| r.contains(Point::new(x, y)))
    };
    let (mut tinted, mut wrong) = (0, Vec::new());
    for y in 0..shown.height as i32 {
        for x in 0..shown.width as i32 {
            if drawn(x, y) {
                continue;
            }
            let (a, b) = (px(input, x, y), px(shown, x, y));
            if a == b {
                continue;
            }
            let half = (0..3).all(|c| {
                (f64::from(b[c]) - (f64::from(a[c]) + f64::from(TINT[c])) / 2.0).abs() <= 1.0
            });
            if half {
                tinted += 1;
            } else {
                wrong.push((x, y, a, b));
            }
        }
    }
    let bar_x = l.bar.x + l.bar.width / 2;
    let bar_rows = (l.bar.y + 1..l.bar.y + l.bar.height - 1)
        .filter(|&y| px(shown, bar_x, y) == careful::service::debug_view::BAR)
        .count() as i32;
    Compared {
        tinted,
        wrong,
        bar_rows,
    }
}

#[test]
fn the_debug_image_is_the_input_annotated_with_its_envelope_and_only_while_read() {
    let dir = tempfile::tempdir().unwrap();
    let subject = session(dir.path(), &[17, 18]);
    runtime().block_on(async {
        let w = World::start(0).await;
        let (streams, sink) = w.sources(&subject).await;

        // No reader: the images are taken, nothing is drawn.
        replay(&streams, &sink).await;
        tokio::time::sleep(Duration::from_secs(2)).await;
        let first_run = w.camera_images();
        assert!(first_run > 100, "{first_run} camera images");
        assert_eq!(w.debug_images(), 0, "drawn with no reader connected");

        // A reader: the same session again (a new run), its images read three ways.
        let debug_name = ServicePort::DebugImage.name(DEFAULT_PREFIX);
        let debug = w.reader("/test/debug:i", &debug_name, Carrier::Tcp).await;
        let camera_port = sink
            .ports()
            .iter()
            .find(|p| p.name() == ports::CAMERA_PORT)
            .unwrap();
        let inputs = w
            .reader("/test/camera:i", camera_port.name(), Carrier::Tcp)
            .await;
        let scope = w
            .reader(
                "/test/scope:i",
                &ServicePort::Scope.name(DEFAULT_PREFIX),
                Carrier::Tcp,
            )
            .await;
        let quiet = Duration::from_secs(6);
        let ((), shown, sent, rows) = tokio::join!(
            replay(&streams, &sink),
            read_all(&debug, quiet),
            read_all(&inputs, quiet),
            read_all(&scope, quiet)
        );
        let by_envelope: BTreeMap<String, Image> = sent
            .iter()
            .map(|d| {
                (
                    d.envelope.clone().expect("a stamped image"),
                    d.image().unwrap(),
                )
            })
            .collect();
        // Flow speed per camera-led scope row (no MoCap here: the flow frames make the rows).
        let speeds: Vec<(f64, f64)> = rows
            .iter()
            .map(|d| {
                let b = d.bottle().unwrap();
                let v = |i: usize| match b.get(i) {
                    Some(Value::Float64(x)) => *x,
                    other => panic!("{other:?}"),
                };
                (v(0), v(5))
            })
            .collect();
        assert!(!speeds.is_empty(), "no scope rows");

        assert!(shown.len() > 100, "{} debug images", shown.len());
        assert!(
            shown.len() <= sent.len(),
            "more debug images than camera images"
        );
        // The debug port keeps 4 images per reader (a viewer wants the newest): a reader
        // starved on a loaded machine loses some, so what came is at most the count and most
        // of it.
        let drawn = w.debug_images();
        assert!(
            shown.len() as u64 <= drawn && shown.len() as u64 * 4 >= drawn * 3,
            "{} debug images came of {drawn} drawn",
            shown.len()
        );
        let time = |d: &Delivery| d.stamp.expect("a Stamp").time;
        let key = |t: f64| (t * 1e6).round() as i64;
        let sent_times: std::collections::BTreeSet<i64> =
            sent.iter().map(|d| key(time(d))).collect();
        let shown_times: std::collections::BTreeSet<i64> =
            shown.iter().map(|d| key(time(d))).collect();
        let (mut moving, mut checked_bars) = (0, 0);
        let mut heights = std::collections::BTreeSet::new();
        for d in &shown {
            let img = d.image().expect("a YARP image");
            assert_eq!(
                (img.width, img.height, img.code),
                (320, 240, PixelCode::RGB)
            );
            let envelope = d
                .envelope
                .clone()
                .expect("a debug image without an envelope");
            let input = by_envelope
                .get(&envelope)
                .unwrap_or_else(|| panic!("{envelope} is no input image's envelope"));
            let c = compare(input, &img);
            assert!(
                c.wrong.is_empty(),
                "{envelope}: {} pixels neither the input's nor tinted, e.g. {:?}",
                c.wrong.len(),
                &c.wrong[..c.wrong.len().min(5)]
            );
            heights.insert(c.bar_rows);
            let t = time(d);
            if let Some(&(_, speed)) = speeds.iter().find(|(rt, _)| *rt == t) {
                // The row's speed is |(u, v, Δt)|, the bar's |(u, v)|: known when the image
                // before this one was drawn too (then the flow took both, Δt is their gap).
                let before = sent_times.range(..key(t)).next_back().copied();
                if let Some(dt) = before
                    .filter(|b| shown_times.contains(b))
                    .map(|b| t - b as f64 * 1e-6)
                {
                    let flow = (speed * speed - dt * dt).max(0.0).sqrt();
                    let l = Layout::of(320, 240);
                    assert!(
                        (c.bar_rows - l.bar_rows(flow)).abs() <= 1,
                        "{envelope}: bar {} rows, flow speed {flow} (row {speed}, dt {dt}) \
                         gives {}",
                        c.bar_rows,
                        l.bar_rows(flow)
                    );
                    checked_bars += 1;
                    // Judged by the flow, not the row: after dropped images the row's Δt
                    // alone can pass 0.5.
                    if flow > 0.5 {
                        assert!(
                            c.tinted > 0,
                            "{envelope}: moving at {flow} (row {speed}, dt {dt}), nothing tinted"
                        );
                        moving += 1;
                    }
                }
            }
        }
        assert!(checked_bars >= 10, "{checked_bars} bars checked");
        assert!(moving >= 5, "{moving} moving images");
        assert!(heights.len() >= 10, "the bar hardly moves: {heights:?}");
        eprintln!(
            "{} debug images of {} camera images; {checked_bars} bars checked against scope:o, \
             {moving} moving images tinted; bar heights {:?}..{:?}",
            shown.len(),
            sent.len(),
            heights.first(),
            heights.last()
        );
        sink.close(Duration::from_secs(5)).await.unwrap();
        for p in [debug, inputs, scope] {
            p.close().await.unwrap();
        }
        w.stop().await;
    });
}

/// YARP's own Python bindings read the debug image: a `BufferedPortImageRgb` connected over
/// tcp and one over udp during a replay each print images (count, time, size, the sum of their
/// pixel bytes: `crates/yarp/tests/peers/yarp_image_peer.py`) that are images our own reader
/// got, with the same envelope.
#[test]
fn yarps_python_image_reader_reads_the_debug_image_over_tcp_and_udp() {
    let test = "yarps_python_image_reader_reads_the_debug_image_over_tcp_and_udp";
    let Some(bin) = real_yarp::require_yarp(test) else {
        return;
    };
    let imports = std::process::Command::new(bin.join("python"))
        .args(["-c", "import yarp"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !imports {
        println!("SKIPPED {test}: YARP's Python bindings not available");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let subject = session(dir.path(), &[17]);
    let port = real_yarp::free_port_block();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/crates/yarp/tests/peers/yarp_image_peer.py"
    );
    const N: usize = 4;
    runtime().block_on(async {
        let w = World::start(port).await;
        let yw = real_yarp::YarpWorld::new(bin, port);
        let debug_name = ServicePort::DebugImage.name(DEFAULT_PREFIX);
        let mut readers = Vec::new();
        for carrier in [Carrier::Tcp, Carrier::Udp] {
            let name = format!("/test/py/{}:i", carrier.name());
            let mut child = yw
                .command("python")
                .args([script, "read", "--name", &name, "--n", &N.to_string()])
                // As a lab streaming images over udp sets it (YARP sizes its buffer from it).
                .env("YARP_DGRAM_RECV_BUFFER_SIZE", "4194304")
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::null())
                .spawn()
                .expect("spawn the Python image reader");
            let lines = real_yarp::Lines::of(&mut child);
            lines
                .until(Duration::from_secs(30), |l| l == "ready")
                .expect("the Python reader opened its port");
            yarp::remote::connect(&w.names, &debug_name, &name, Some(carrier))
                .await
                .unwrap();
            readers.push((carrier, child, lines));
        }
        let ours = w.reader("/test/debug:i", &debug_name, Carrier::Tcp).await;
        let (streams, sink) = w.sources(&subject).await;
        let ((), shown) = tokio::join!(
            replay(&streams, &sink),
            read_all(&ours, Duration::from_secs(6))
        );
        assert!(shown.len() > 20, "{} debug images", shown.len());
        let ours_printed: Vec<String> = shown
            .iter()
            .map(|d| {
                let img = d.image().unwrap();
                let s = d.stamp.expect("a Stamp");
                let mut sum = 0u64;
                for y in 0..img.height as usize {
                    sum += img.row(y).iter().map(|&b| u64::from(b)).sum::<u64>();
                }
                format!(
                    "{} {:.6} rgb {} {} {}",
                    s.count,
                    s.time,
                    img.width,
                    img.height,
                    sum % (1 << 32)
                )
            })
            .collect();
        // An image's count says which it is: one our reader lost (the debug port keeps 4 per
        // reader) cannot be compared; any other must be the same bytes.
        let count_of = |l: &str| l.split_whitespace().next().map(str::to_string);
        let ours_counts: std::collections::BTreeSet<String> =
            ours_printed.iter().filter_map(|l| count_of(l)).collect();
        for (carrier, mut child, lines) in readers {
            let mut compared = 0;
            for k in 0..N {
                let line = lines
                    // YARP's own log lines ("[INFO] …") go to stdout too.
                    .until(Duration::from_secs(60), |l| {
                        !l.is_empty() && !l.starts_with('[')
                    })
                    .unwrap_or_else(|| panic!("{carrier:?}: the Python reader printed {k} of {N}"));
                if count_of(&line).is_some_and(|c| !ours_counts.contains(&c)) {
                    continue;
                }
                assert!(
                    ours_printed.contains(&line),
                    "{carrier:?}: {line} is no image our reader got (e.g. {})",
                    ours_printed[0]
                );
                compared += 1;
                if k == 0 {
                    eprintln!("Python over {carrier:?}: {line}");
                }
            }
            assert!(
                compared > 0,
                "{carrier:?}: none of the Python reader's images compared"
            );
            real_yarp::kill_group(&mut child);
        }
        sink.close(Duration::from_secs(5)).await.unwrap();
        ours.close().await.unwrap();
        drop(yw);
        w.stop().await;
    });
}

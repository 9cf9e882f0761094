//! `careful demo`: the product on its embedded defaults, no robot and no outside server needed.
//!
//! 1. It finds a YARP name server (the conf file's, if one answers) or starts the embedded one on
//!    loopback, opens a writer and a reader port, connects them with the same admin dialogue
//!    `yarp connect` uses, and sends Bottles with envelopes and 320×240 images across, printing
//!    what crossed and how fast.
//! 2. It starts the service (`careful serve`'s [`Service`], in-process, with the shipped models),
//!    synthesises a short experiment (one subject, a few trials of the real protocol), replays it
//!    through real ports onto `/careful/mocap:i`, `/careful/keys:i` (and, with `--camera`,
//!    `/careful/camera:i`) with its original envelopes, and prints, per trial, the truth and the
//!    answers read back from `/careful/prediction:o` as they arrive: partials as they firm up, each
//!    early answer (its task, and how long after the transport's start it came) and, at that
//!    source's final, how long before the transport's end it came; the finals with their latency;
//!    then a summary (early answers per source and task, their precision and timing), the
//!    service's `status` over its rpc port, and `quit`. It fails when a trial ends without a final or skipped answer.

use crate::experiment::ports::ServicePort;
use crate::experiment::protocol::Protocol;
use crate::flow::FlowMethod;
use crate::infer::Models;
use crate::pipeline::CameraParams;
use crate::segment::compare::quantile;
use crate::service::answers::{AnswerSource, Stage, Task};
use crate::service::cpus::{self, CameraCpus, CpuPlan};
use crate::service::engine::ModelEngine;
use crate::service::rpc::hook as rpc_hook;
use crate::service::serve::{Engine, ServeConfig, Service};
use crate::service::wire::{self, Prediction};
use crate::session::dumper::DumpType;
use crate::session::format::SessionFile;
use crate::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use crate::synth::{self, SynthConfig};
use anyhow::{bail, Context};
use clap::Args;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp::output::OutputPort;
use yarp::port::{InputPolicy, PortOptions};
use yarp::rpc::RpcClient;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

/// Options of `careful demo`.
#[derive(Args, Debug, Clone)]
pub struct DemoArgs {
    /// Bottles (60 float64, like one MoCap frame of 15 markers) to send.
    #[arg(long, default_value_t = 5000)]
    pub bottles: usize,
    /// 320×240 rgb images to send.
    #[arg(long, default_value_t = 200)]
    pub images: usize,
    /// Carrier between the demo's writer and reader (tcp, fast_tcp, text, text_ack, udp).
    #[arg(long, default_value = "tcp")]
    pub carrier: String,
    /// Always start the embedded name server, even if the YARP conf file names a live one.
    #[arg(long)]
    pub embedded: bool,
    /// Trials of the protocol to synthesise and segment live (e.g. `17-22`; none: skip).
    #[arg(long, default_value = "17-22")]
    pub trials: String,
    /// Replay speed of the synthetic session (1 = real time).
    #[arg(long, default_value_t = 4.0)]
    pub speed: f64,
    /// Folder of ONNX models with their cards (default: models/ here, else the installed or
    /// the source tree's: see `careful serve --help`).
    #[arg(long, default_value = "models", value_name = "DIR")]
    pub models: PathBuf,
    /// Also synthesise and replay the camera, for flow and fused answers (the optical flow costs
    /// ~14 ms a frame: keep --speed at 2 or less on a small machine).
    #[arg(long)]
    pub camera: bool,
    /// The optical flow of the camera path: `farneback` (the paper's) or `dis` (~1 ms a frame
    /// instead of ~12; its own flow models, see `careful serve --help`).
    #[arg(long, default_value = "farneback", value_parser = FlowMethod::parse, value_name = "farneback|dis")]
    pub flow: FlowMethod,
}

/// Runs the demo.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let carrier = match Carrier::from_name(&args.carrier) {
        Some(c) if c.is_supported() => c,
        _ => bail!(
            "carrier {:?} is not supported (use tcp, fast_tcp, text, text_ack or udp)",
            args.carrier
        ),
    };
    // With the camera, as `careful serve --camera-cpus auto`: Farneback's flow on CPUs of its
    // own, the rest (this runtime included, so before it starts) on the others.
    let cpus = if args.camera {
        let plan = cpus::plan(
            &cpus::for_flow(&CameraCpus::Auto, args.flow),
            &cpus::available()?,
        )?;
        if let Some(p) = &plan {
            cpus::pin_current_thread(&p.rest)?;
        }
        plan
    } else {
        None
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(demo(args, carrier, cpus))
}

/// A name server to use: a live one from the conf file, else our embedded one.
pub(crate) async fn name_server(
    embedded_only: bool,
) -> anyhow::Result<(NameClient, Option<NameServerHandle>)> {
    if !embedded_only {
        if let Ok(client) = NameClient::locate() {
            let client = client.with_timeouts(Duration::from_millis(500), Duration::from_secs(2));
            if let Ok(Some(_)) = client.query("/root").await {
                println!("name server: {} ({})", client.addr(), client.origin());
                return Ok((client, None));
            }
        }
    }
    let server = NameServer::bind("127.0.0.1:0")
        .await
        .context("starting the embedded name server on 127.0.0.1")?;
    let addr = server.local_addr();
    println!("name server: embedded, at {addr} (no live YARP name server found, or --embedded)");
    Ok((
        NameClient::new(addr.ip().to_string(), addr.port()),
        Some(server),
    ))
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Latency p50 and p99 in microseconds from one-way delays in seconds.
fn percentiles_us(mut d: Vec<f64>) -> (f64, f64) {
    d.sort_by(f64::total_cmp);
    (quantile(&d, 0.5) * 1e6, quantile(&d, 0.99) * 1e6)
}

async fn demo(args: &DemoArgs, carrier: Carrier, cpus: Option<CpuPlan>) -> anyhow::Result<()> {
    let (names, server) = name_server(args.embedded).await?;
    let queue = args.bottles.max(args.images).max(16);
    let opts = PortOptions {
        reader_queue: queue,
        input_policy: InputPolicy::Fifo { bound: queue },
        ..PortOptions::default()
    };
    let out = OutputPort::open("/careful/demo/out:o", &names, opts.clone()).await?;
    let inp = InputPort::open("/careful/demo/in:i", &names, opts).await?;
    yarp::remote::connect(&names, out.name(), inp.name(), Some(carrier))
        .await
        .context("connecting the demo ports")?;
    let deadline = Instant::now() + Duration::from_secs(5);
    while out.outputs().is_empty() {
        if Instant::now() > deadline {
            bail!("the writer never connected to the reader");
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    println!(
        "ports: {} ({}) -> {} ({}) over {carrier}",
        out.name(),
        out.addr(),
        inp.name(),
        inp.addr()
    );

    // Bottles: one MoCap-like frame each, 15 markers × (x y z visible).
    let frame = |k: usize| -> Bottle {
        (0..60)
            .map(|i| {
                let v = if i % 4 == 3 {
                    0.0
                } else {
                    100.0 * (i / 4) as f64 + 0.25 * k as f64
                };
                Value::Float64(v)
            })
            .collect()
    };
    let start = Instant::now();
    let mut delays = Vec::with_capacity(args.bottles);
    let mut first: Option<(Stamp, Bottle)> = None;
    let sender = async {
        for k in 0..args.bottles {
            out.write(frame(k), Some(Stamp::new(k as i32, now())));
            if k % 64 == 63 {
                tokio::task::yield_now().await;
            }
        }
    };
    let receiver = async {
        for _ in 0..args.bottles {
            let Some(d) = inp.read_timeout(Duration::from_secs(10)).await else {
                bail!("a Bottle did not arrive within 10 s");
            };
            let arrived = now();
            let stamp = d.stamp.context("a Bottle arrived without its envelope")?;
            delays.push(arrived - stamp.time);
            if first.is_none() {
                first = Some((stamp, d.bottle()?));
            }
        }
        Ok(())
    };
    let ((), received) = tokio::join!(sender, receiver);
    received?;
    let secs = start.elapsed().as_secs_f64();
    if let Some((stamp, b)) = &first {
        let text = b.to_text();
        let shown: String = text.chars().take(72).collect();
        println!(
            "first Bottle: envelope {stamp}, {} values: {shown} …",
            b.len()
        );
    }
    let (p50, p99) = percentiles_us(delays);
    println!(
        "Bottles, as fast as they go: {} crossed in {:.3} s = {:.0} msg/s \
         (one-way delay with the queue full: p50 {:.0} µs, p99 {:.0} µs)",
        args.bottles,
        secs,
        args.bottles as f64 / secs,
        p50,
        p99
    );

    // Paced like the Optotrak (here 1 kHz, ten times its rate): what one sample waits.
    let paced = args.bottles.min(500);
    let mut delays = Vec::with_capacity(paced);
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    for k in 0..paced {
        tick.tick().await;
        out.write(frame(k), Some(Stamp::new(k as i32, now())));
        let d = inp
            .read_timeout(Duration::from_secs(10))
            .await
            .context("a paced Bottle did not arrive within 10 s")?;
        delays.push(now() - d.stamp.map(|s| s.time).unwrap_or(0.0));
    }
    let (p50, p99) = percentiles_us(delays);
    println!("Bottles, paced at 1 kHz: {paced} crossed; one-way latency p50 {p50:.0} µs, p99 {p99:.0} µs");

    // Images: 320×240 rgb, a moving gradient so each frame differs.
    let mut img = Image::new(PixelCode::RGB, 320, 240)?;
    let start = Instant::now();
    let mut delays = Vec::with_capacity(args.images);
    let mut checked = 0usize;
    let sender = async {
        for k in 0..args.images {
            for y in 0..240usize {
                for (x, px) in img.row_mut(y).chunks_exact_mut(3).enumerate() {
                    px.copy_from_slice(&[(x + k) as u8, y as u8, k as u8]);
                }
            }
            out.write(&img, Some(Stamp::new(k as i32, now())));
            tokio::task::yield_now().await;
        }
    };
    let receiver = async {
        for k in 0..args.images {
            let Some(d) = inp.read_timeout(Duration::from_secs(10)).await else {
                bail!("image {k} did not arrive within 10 s");
            };
            let arrived = now();
            let got = d.image()?;
            if (got.width, got.height, got.code) != (320, 240, PixelCode::RGB) {
                bail!("image {k} arrived as {got:?}");
            }
            if got.row(17)[3 * 5..3 * 5 + 3] != [(5 + k) as u8, 17, k as u8] {
                bail!("image {k} pixels changed on the way");
            }
            checked += 1;
            delays.push(arrived - d.stamp.map(|s| s.time).unwrap_or(arrived));
        }
        Ok(())
    };
    let ((), received) = tokio::join!(sender, receiver);
    received?;
    let secs = start.elapsed().as_secs_f64();
    let (p50, p99) = percentiles_us(delays);
    let bytes = (args.images * img.encoded_len()) as f64;
    println!(
        "images: {checked} of 320×240 rgb ({} bytes each) crossed in {secs:.3} s = {:.0} frames/s, {:.0} MB/s; \
         one-way latency p50 {p50:.0} µs, p99 {p99:.0} µs",
        img.encoded_len(),
        args.images as f64 / secs,
        bytes / secs / 1e6,
    );
    let dropped: u64 = out.outputs().iter().map(|o| o.dropped).sum::<u64>() + inp.dropped();
    println!("dropped: {dropped}");

    out.close().await?;
    inp.close().await?;

    if !args.trials.trim().is_empty() && args.trials != "none" {
        live_session(args, &names, cpus).await?;
    }
    if let Some(s) = server {
        s.shutdown().await;
    }
    Ok(())
}

/// A removable scratch folder for the synthetic session.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// "careful" / "not careful" / "heavy" / "light": what an early answer says for its task.
fn early_verdict(p: &Prediction) -> &'static str {
    match p.task {
        Some(Task::Heavy) if p.p_heavy >= 0.5 => "heavy",
        Some(Task::Heavy) => "light",
        _ if p.p_careful >= 0.5 => "careful",
        _ => "not careful",
    }
}

/// Seconds from an early answer to its source's transport end (as the final says it), and the
/// fraction of the transport it came at.
fn early_timing(early: &Prediction, final_: &Prediction) -> (f64, f64) {
    let length = final_.transport_end - final_.transport_start;
    let at = early.last_sample - final_.transport_start;
    (
        final_.transport_end - early.last_sample,
        if length > 0.0 { at / length } else { f64::NAN },
    )
}

/// Per source and task with early answers: how many, how many right, and when on average.
fn early_summary(trials: &BTreeMap<i32, TrialAnswers>, truth: &SessionFile) -> Vec<String> {
    let mut lines = Vec::new();
    for source in [AnswerSource::Mocap, AnswerSource::Flow, AnswerSource::Fused] {
        for task in Task::ALL {
            let (mut n, mut right, mut after, mut before, mut fraction) = (0, 0, 0.0, 0.0, 0.0);
            let mut timed = 0;
            for (k, t) in trials {
                let Some(e) = t
                    .early
                    .iter()
                    .find(|e| e.source == source && e.task == Some(task))
                else {
                    continue;
                };
                let Some(tr) = truth.trials.get(*k as usize).map(|e| e.to_trial()) else {
                    continue;
                };
                n += 1;
                let said = if task == Task::Heavy {
                    e.p_heavy
                } else {
                    e.p_careful
                } >= 0.5;
                right += usize::from(
                    said == if task == Task::Heavy {
                        tr.heavy()
                    } else {
                        tr.careful()
                    },
                );
                after += e.last_sample - e.transport_start;
                // The fused final has the sources' widest bounds; the source's own final else.
                if let Some(f) = t.finals.iter().find(|f| f.source == source) {
                    let (b, of) = early_timing(e, f);
                    before += b;
                    fraction += of;
                    timed += 1;
                }
            }
            if n == 0 {
                continue;
            }
            lines.push(format!(
                "early {} {task}: {n} of {} trials, {right}/{n} right, on average {:.0} ms after the transport's start{}",
                source_name(source),
                trials.len(),
                after / n as f64 * 1e3,
                if timed > 0 {
                    format!(
                        ", {:.0} ms before its end ({:.0} % into it)",
                        before / timed as f64 * 1e3,
                        fraction / timed as f64 * 100.0
                    )
                } else {
                    String::new()
                }
            ));
        }
    }
    lines
}

/// What the service said about one trial.
#[derive(Default)]
struct TrialAnswers {
    partials: usize,
    /// At most one per source and task.
    early: Vec<Prediction>,
    finals: Vec<Prediction>,
    skipped: Vec<Prediction>,
}

fn source_name(s: AnswerSource) -> &'static str {
    match s {
        AnswerSource::Mocap => "mocap",
        AnswerSource::Flow => "flow",
        AnswerSource::Fused => "fused",
    }
}

fn p_text(p: f64) -> String {
    if p >= 0.0 {
        format!("{p:.2}")
    } else {
        " — ".into()
    }
}

/// `✓` or `✗` for an answer against the truth (nothing without a model).
fn verdict(p: f64, truth: bool) -> &'static str {
    match (p >= 0.0, (p >= 0.5) == truth) {
        (false, _) => "",
        (true, true) => "✓",
        (true, false) => "✗",
    }
}

/// Part 2: synthesise, replay through ports into the service, show its answers live.
async fn live_session(
    args: &DemoArgs,
    names: &NameClient,
    cpus: Option<CpuPlan>,
) -> anyhow::Result<()> {
    let numbers = crate::experiment::parse_selection(&args.trials)
        .map_err(|e| anyhow::anyhow!("--trials {:?}: {e}", args.trials))?;
    if !(args.speed.is_finite() && args.speed > 0.0) {
        bail!("--speed {}: expected a positive number", args.speed);
    }
    let models = crate::install::models_dir(&args.models);
    let loaded = Models::load_for(&models, args.flow).with_context(|| {
        format!(
            "loading the models in {} (the repository ships them in models/; --models DIR names another folder)",
            models.display()
        )
    })?;
    let scratch =
        Scratch(std::env::temp_dir().join(format!("careful-demo-{}", std::process::id())));
    let _ = std::fs::remove_dir_all(&scratch.0);
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(&numbers),
        camera: args.camera.then_some(DumpType::Image),
        ..SynthConfig::standard(7)
    };
    let t0 = Instant::now();
    synth::synthesize(&cfg, &scratch.0).context("synthesising the demo session")?;
    let subject = synth::subject_dir(&scratch.0, 1);
    let truth = SessionFile::read(&subject)?;

    let engine = ModelEngine::new(loaded);
    let model_lines = engine.describe();
    let service = Service::start(
        ServeConfig {
            cpus,
            camera: CameraParams::with_flow(args.flow),
            ..ServeConfig::default()
        },
        names.clone(),
        Box::new(engine),
        wire::encoder(),
        Some(rpc_hook()),
    )
    .await
    .context("starting the service")?;
    let prefix = crate::experiment::ports::DEFAULT_PREFIX;
    println!(
        "\nservice: {} with {} models from {}",
        service.port_names().join(" "),
        model_lines.len(),
        models.display()
    );
    for l in &model_lines {
        println!("  {l}");
    }
    let streams = StreamSource::discover(&subject)?;
    let port_names: Vec<String> = streams
        .iter()
        .map(|s| s.info.source_port().unwrap_or("/demo/stream").to_string())
        .collect();
    println!(
        "session: {} trials of subject 1 synthesised in {:.2} s ({}); replaying at {}× through {}",
        truth.trials.len(),
        t0.elapsed().as_secs_f64(),
        if args.camera {
            "MoCap, camera and key presses"
        } else {
            "MoCap and key presses; --camera adds the camera"
        },
        args.speed,
        port_names.join(" ")
    );
    let schedule = Schedule::new(&streams, args.speed)?;
    let opts = PortOptions {
        reader_queue: 4096,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    };
    let watch = InputPort::open("/careful/demo/watch:i", names, opts.clone()).await?;
    yarp::remote::connect(
        names,
        &ServicePort::Prediction.name(prefix),
        watch.name(),
        Some(Carrier::Tcp),
    )
    .await
    .context("connecting the watcher to the service's prediction:o")?;
    let sink = PortSink::open(&port_names, names, opts).await?;
    for (port, name) in sink.ports().iter().zip(&port_names) {
        let to = match name.as_str() {
            crate::experiment::ports::KEYS_PORT => ServicePort::Keys,
            crate::experiment::ports::MOCAP_PORT => ServicePort::Mocap,
            crate::experiment::ports::CAMERA_PORT => ServicePort::Camera,
            _ => continue,
        };
        yarp::remote::connect(names, port.name(), &to.name(prefix), Some(Carrier::Tcp)).await?;
    }
    sink.wait_for_readers(Duration::from_secs(5)).await;
    println!("the truth, then the service's answers as they arrive (✓ right, ✗ wrong):");

    let ropts = ReplayOptions {
        pace: Pace::Clock { speed: args.speed },
        ..ReplayOptions::default()
    };
    let (done_tx, mut done_rx) = tokio::sync::watch::channel(false);
    let player = async {
        let r = play(schedule, &streams, &sink, &ropts).await;
        let _ = done_tx.send(true);
        r
    };
    let sources_in_use = 1 + usize::from(args.camera);
    let consumer = async {
        let mut trials: BTreeMap<i32, TrialAnswers> = BTreeMap::new();
        let mut latencies = Vec::new();
        let mut bad = 0usize;
        let mut replay_done = false;
        loop {
            // After the replay, wait for the last trial's answers (a stream's end is declared
            // after a silence), not forever.
            let limit = if replay_done {
                Duration::from_secs(4)
            } else {
                Duration::from_secs(3600)
            };
            let d = tokio::select! {
                d = watch.read_timeout(limit) => d,
                _ = done_rx.changed(), if !replay_done => { replay_done = true; continue }
            };
            let Some(d) = d else { break };
            let p = match d
                .bottle()
                .map_err(anyhow::Error::from)
                .and_then(|b| Prediction::from_bottle(&b).map_err(anyhow::Error::from))
            {
                Ok(p) => p,
                Err(e) => {
                    if bad == 0 {
                        tracing::warn!(
                            "an answer on prediction:o does not decode: {e}; skipped and counted \
                             (\"undecodable answers\" below); is another program writing there?"
                        );
                    }
                    bad += 1;
                    continue;
                }
            };
            latencies.push(p.latency_ms);
            let entry = usize::try_from(p.trial)
                .ok()
                .and_then(|k| truth.trials.get(k));
            let (careful, heavy) = entry.map_or((false, false), |e| {
                let t = e.to_trial();
                (t.careful(), t.heavy())
            });
            let ta = trials.entry(p.trial).or_insert_with(|| {
                match entry {
                    Some(e) => println!(
                        "trial {:>2}  truth: {}, {}  (glass starts on the {:?}, shelf {:?} {})",
                        e.trial,
                        if careful { "careful" } else { "not careful" },
                        if heavy { "heavy" } else { "light" },
                        e.start,
                        e.shelf_level,
                        e.position_label,
                    ),
                    None => println!("trial #{} (not in the session)", p.trial),
                }
                TrialAnswers::default()
            });
            let who = source_name(p.source);
            let ps = format!(
                "P(careful) {} {:1}  P(heavy) {} {:1}",
                p_text(p.p_careful),
                verdict(p.p_careful, careful),
                p_text(p.p_heavy),
                verdict(p.p_heavy, heavy)
            );
            match p.stage {
                Stage::Partial => {
                    ta.partials += 1;
                    if p.frames % 8 == 0 {
                        println!("   partial  {who:<5} {:>3} frames  {ps}", p.frames);
                    }
                }
                Stage::Early => {
                    let (task, right) = match p.task {
                        Some(Task::Heavy) => ("heavy", (p.p_heavy >= 0.5) == heavy),
                        _ => ("careful", (p.p_careful >= 0.5) == careful),
                    };
                    println!(
                        "   EARLY    {who:<5} {:>3} frames  {task}: {} (confidence {:.2}, {}), {:.0} ms after the transport's start",
                        p.frames,
                        early_verdict(&p),
                        p.confidence,
                        if right { "right" } else { "WRONG" },
                        (p.last_sample - p.transport_start) * 1e3
                    );
                    ta.early.push(p);
                }
                Stage::Final => {
                    println!(
                        "   final    {who:<5} {:>3} frames  {ps}  latency {:.1} ms (models {:.1} ms)",
                        p.frames, p.latency_ms, p.inference_ms
                    );
                    for e in ta.early.iter().filter(|e| e.source == p.source) {
                        let (before, of) = early_timing(e, &p);
                        // The detector may declare the end a frame before the early answer's
                        // newest sample: say "after" rather than a negative "before".
                        println!(
                            "            the early {} answer came {:.0} ms {} the transport ended ({:.0} % into it)",
                            e.task.map_or("", Task::name),
                            before.abs() * 1e3,
                            if before < 0.0 { "after" } else { "before" },
                            of * 100.0
                        );
                    }
                    ta.finals.push(p);
                }
                Stage::Skipped => {
                    println!("   skipped  {who:<5} {}", p.reason);
                    ta.skipped.push(p);
                }
            }
            if replay_done
                && trials.len() == truth.trials.len()
                && trials
                    .values()
                    .all(|t| t.finals.len() + t.skipped.len() >= sources_in_use)
            {
                break;
            }
        }
        Ok::<_, anyhow::Error>((trials, latencies, bad))
    };
    let (played, consumed) = tokio::join!(player, consumer);
    let report = played?;
    let (trials, mut latencies, bad) = consumed?;

    // The service's own view, over its rpc port as `yarp rpc /careful/rpc` would ask.
    let mut client = RpcClient::connect(
        names,
        &ServicePort::Rpc.name(prefix),
        "/careful/demo/rpc",
        Duration::from_secs(5),
    )
    .await
    .context("connecting to the service's rpc port")?;
    let status = client.call(&Bottle::parse_text("status")).await?;
    let bye = client.call(&Bottle::parse_text("quit")).await?;
    let _ = client.close().await;
    service.wait().await;
    let dropped: u64 = sink.dropped().iter().sum::<u64>() + watch.dropped();
    sink.close(Duration::from_secs(5)).await?;
    watch.close().await?;

    // Summary: accuracy of the finals per source and task, early answers, latency, bounds.
    println!("\nsummary over {} trials:", truth.trials.len());
    let mut missing = Vec::new();
    let mut bound_errors = Vec::new();
    for (k, e) in truth.trials.iter().enumerate() {
        let got = trials.get(&(k as i32));
        let n = got.map_or(0, |t| {
            t.finals
                .iter()
                .filter(|f| f.source != AnswerSource::Fused)
                .count()
                + t.skipped.len()
        });
        if n < sources_in_use {
            missing.push(e.trial);
        }
        if let (Some(tr), Some(t)) = (e.truth, got) {
            for f in t.finals.iter().filter(|f| f.source == AnswerSource::Mocap) {
                bound_errors.push(
                    (f.transport_start - tr.transport_start_5pc)
                        .abs()
                        .max((f.transport_end - tr.transport_end_5pc).abs()),
                );
            }
        }
    }
    for source in [AnswerSource::Mocap, AnswerSource::Flow, AnswerSource::Fused] {
        let finals: Vec<(&Prediction, bool, bool)> = trials
            .iter()
            .flat_map(|(k, t)| {
                let tr = truth.trials.get(*k as usize).map(|e| e.to_trial());
                t.finals
                    .iter()
                    .filter(move |f| f.source == source)
                    .filter_map(move |f| tr.as_ref().map(|tr| (f, tr.careful(), tr.heavy())))
            })
            .collect();
        if finals.is_empty() {
            continue;
        }
        let right = |get: fn(&Prediction) -> f64, truth: fn(&(&Prediction, bool, bool)) -> bool| {
            let known: Vec<_> = finals.iter().filter(|f| get(f.0) >= 0.0).collect();
            let ok = known
                .iter()
                .filter(|f| (get(f.0) >= 0.5) == truth(f))
                .count();
            if known.is_empty() {
                "no model".to_string()
            } else {
                format!("{ok}/{} right", known.len())
            }
        };
        println!(
            "  {:<5} finals {:>2}: careful {}, heavy {}",
            source_name(source),
            finals.len(),
            right(|p| p.p_careful, |f| f.1),
            right(|p| p.p_heavy, |f| f.2),
        );
    }
    let partials: usize = trials.values().map(|t| t.partials).sum();
    let early_count: usize = trials.values().map(|t| t.early.len()).sum();
    println!(
        "  answers: {} partial, {} early{}, {} final, {} skipped",
        partials,
        early_count,
        if early_count == 0 {
            // An early answer needs its card's thresholds; a weight model near chance has none.
            " (no partial passed its model card's early threshold)"
        } else {
            ""
        },
        trials.values().map(|t| t.finals.len()).sum::<usize>(),
        trials.values().map(|t| t.skipped.len()).sum::<usize>(),
    );
    for line in early_summary(&trials, &truth) {
        println!("  {line}");
    }
    latencies.sort_by(f64::total_cmp);
    println!(
        "  latency (input arrival to answer sent): p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms",
        quantile(&latencies, 0.5),
        quantile(&latencies, 0.95),
        latencies.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "  live segmentation (MoCap finals against the synthetic truth): worst bound error {}",
        bound_errors
            .iter()
            .copied()
            .reduce(f64::max)
            .map_or("—".into(), |e| format!("{:.0} ms", e * 1e3)),
    );
    println!(
        "  replay: {} messages in {:.2} s, lateness max {:.1} ms; dropped {dropped}; undecodable answers {bad}",
        report.total(),
        report.elapsed.as_secs_f64(),
        report.max_late.as_secs_f64() * 1e3
    );
    println!("the service's `status`, over its rpc port:");
    for line in status.iter() {
        match line {
            Value::String(s) => println!("  {s}"),
            Value::Vocab(_) => {}
            other => println!("  {other}"),
        }
    }
    println!("`quit` over rpc: {}", bye.to_text());
    if !missing.is_empty() {
        bail!(
            "the service gave no final or skipped answer for trial(s) {missing:?}: a trial must end with one per source"
        );
    }
    if bad > 0 {
        bail!("{bad} answers on prediction:o did not decode");
    }
    Ok(())
}

//! `careful serve` under load, over real loopback ports (embedded name server, the models in
//! `models/` or `CAREFUL_MODELS_DIR` through ONNX Runtime):
//! - processing latency: from the arrival of the message that let the pipeline decide to the
//!   answer handed to `prediction:o` (the `latency_ms` each Prediction carries), p50/p99, and the
//!   share of it spent in the models (`inference_ms`);
//! - decision delay on the synthetic truth: true transport end → final answer, true transport
//!   start → early answer (p50/p90), on the envelope clock (the answer's envelope is the newest
//!   input it used, plus its processing latency);
//! - CPU per live session (MoCap at 100 Hz, camera at 22 Hz, real time): process CPU seconds per
//!   wall second while one service runs one session, and so how many sessions one core keeps up
//!   with;
//! - memory over a long replay: the process's RSS while one service takes an hour of MoCap
//!   session (synthetic subjects' 64 experimental trials, one subject after the other) at high
//!   speed: flat or not.
//!
//! Run with `cargo bench --bench serve`. `SERVE_BENCH_HOUR_S` sets the session time of the memory
//! run (default 3600 s), `SERVE_BENCH_SPEED` its replay speed (default 16); `SERVE_BENCH_PARTS`
//! picks parts (comma-separated of `live`, `two`, `memory`; default all) and `SERVE_BENCH_CAMERA=0`
//! leaves the camera out of the live part. The live part runs twice in one process, first with every
//! thread on every CPU (`--camera-cpus off`), then with the camera path on CPUs of its own (`auto`,
//! `careful serve`'s default); `SERVE_BENCH_CAMERA_CPUS=off` or `=auto` runs only that one. Each
//! of these runs once per flow the models folder has flow models for (`--flow farneback`, then
//! `dis`); `SERVE_BENCH_FLOW=dis` (or a comma list) picks.

use careful::experiment::ports::{self, ServicePort};
use careful::experiment::protocol::Protocol;
use careful::flow::FlowMethod;
use careful::infer::Models;
use careful::pipeline::CameraParams;
use careful::service::answers::{AnswerSource, Stage};
use careful::service::cpus::{self, CameraCpus, CpuPlan};
use careful::service::engine::ModelEngine;
use careful::service::serve::{ServeConfig, Service};
use careful::service::wire::{self, Prediction};
use careful::session::dumper::DumpType;
use careful::session::format::SessionFile;
use careful::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use careful::synth::{self, SynthConfig};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::carrier::Carrier;

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

fn fifo() -> PortOptions {
    PortOptions {
        reader_queue: 8192,
        input_policy: InputPolicy::Fifo { bound: 8192 },
        ..PortOptions::default()
    }
}

/// The `q` quantile of `v` (sorted in place), as the rest of the project computes it.
fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    careful::segment::compare::quantile(v, q)
}

/// Process CPU seconds (user + system) from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|s| s.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 of the file (utime, stime), counted after the command name.
    (ticks(11) + ticks(12)) / 100.0
}

fn rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn session(dir: &Path, trials: &[u32], camera: bool) -> (PathBuf, SessionFile) {
    let (mut subjects, mut truth) = sessions(dir, 1, trials, camera);
    (subjects.remove(0), truth.remove(0))
}

/// `n` synthetic subjects (each starts an hour after the one before, on the envelope clock).
fn sessions(dir: &Path, n: u32, trials: &[u32], camera: bool) -> (Vec<PathBuf>, Vec<SessionFile>) {
    let cfg = SynthConfig {
        subjects: n,
        protocol: Protocol::standard().select(trials),
        camera: camera.then_some(DumpType::Image),
        ..SynthConfig::standard(5)
    };
    synth::synthesize(&cfg, dir).expect("synthesise");
    let subjects: Vec<PathBuf> = (1..=n).map(|k| synth::subject_dir(dir, k)).collect();
    let truth = subjects
        .iter()
        .map(|s| SessionFile::read(s).expect("read"))
        .collect();
    (subjects, truth)
}

/// Processing latency and model time of some answers, ms.
struct Latencies {
    n: usize,
    p50: f64,
    p99: f64,
    max: f64,
    inf_p50: f64,
    inf_p99: f64,
    /// The models' share of the summed latency.
    share: f64,
}

impl Latencies {
    fn of(answers: &[&Prediction]) -> Latencies {
        let mut lat: Vec<f64> = answers.iter().map(|p| p.latency_ms).collect();
        let mut inf: Vec<f64> = answers.iter().map(|p| p.inference_ms).collect();
        let share = inf.iter().sum::<f64>() / lat.iter().sum::<f64>().max(1e-9);
        Latencies {
            n: lat.len(),
            p50: quantile(&mut lat, 0.5),
            p99: quantile(&mut lat, 0.99),
            max: quantile(&mut lat, 1.0),
            inf_p50: quantile(&mut inf, 0.5),
            inf_p99: quantile(&mut inf, 0.99),
            share,
        }
    }
}

struct Run {
    /// Camera images the service's camera port dropped (it keeps the newest when behind).
    camera_dropped: u64,
    answers: Vec<(Prediction, f64)>,
    wall_s: f64,
    cpu_s: f64,
    rss: Vec<(f64, f64)>,
}

/// One service (prefix `name`) taking the sessions `subjects`, one after the other, at `speed`
/// (their envelopes must increase from one to the next, as synthetic subjects' do).
async fn run(names: &NameClient, name: &str, subjects: &[PathBuf], speed: f64) -> Run {
    run_on(names, name, subjects, speed, None, FlowMethod::default()).await
}

/// Every thread of this process (the runtime's workers, the replay's, the main thread) on `cpus`,
/// as `careful serve` puts its runtime on the CPUs the camera path leaves; the service's camera
/// and answer threads are started afterwards and pinned by the service itself.
fn pin_every_thread(cpus: &[usize]) {
    for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        if let Some(tid) = task.file_name().to_str().and_then(|t| t.parse().ok()) {
            // A thread may have ended since the listing.
            let _ = cpus::pin_thread(tid, cpus);
        }
    }
}
/// [`run`] with the service's camera and answer threads on the CPUs of `cpus`, its camera path
/// computing `flow` (and the flow models trained on it).
async fn run_on(
    names: &NameClient,
    name: &str,
    subjects: &[PathBuf],
    speed: f64,
    cpus: Option<CpuPlan>,
    flow: FlowMethod,
) -> Run {
    let (service, watch) = start_watched(names, name, cpus, flow).await;
    let sink = open_sources(names, name, &subjects[0]).await;
    let t0 = Instant::now();
    let c0 = cpu_seconds();
    let (done_tx, done_rx) = tokio::sync::watch::channel(false);
    let player = async {
        for subject in subjects {
            let streams = StreamSource::discover(subject).unwrap();
            let schedule = Schedule::new(&streams, speed).unwrap();
            let opts = ReplayOptions {
                pace: Pace::Clock { speed },
                ..ReplayOptions::default()
            };
            play(schedule, &streams, &sink, &opts).await.unwrap();
        }
        let _ = done_tx.send(true);
    };
    let ((), (answers, rss)) = tokio::join!(player, read_answers(&watch, done_rx, t0));
    let wall_s = t0.elapsed().as_secs_f64();
    let cpu_s = cpu_seconds() - c0;
    let camera_dropped = service.status.lock().map_or(0, |st| st.streams[2].dropped);
    service.stop();
    service.wait().await;
    sink.close(Duration::from_secs(5)).await.unwrap();
    watch.close().await.unwrap();
    Run {
        camera_dropped,
        answers,
        wall_s,
        cpu_s,
        rss,
    }
}

/// A service under prefix `name` and a port of ours reading what it publishes on `prediction:o`.
async fn start_watched(
    names: &NameClient,
    name: &str,
    cpus: Option<CpuPlan>,
    flow: FlowMethod,
) -> (Service, InputPort) {
    let models =
        Models::load_for(&models_dir(), flow).expect("models (models/ or CAREFUL_MODELS_DIR)");
    let service = Service::start(
        ServeConfig {
            prefix: name.to_string(),
            cpus,
            camera: CameraParams::with_flow(flow),
            ..ServeConfig::default()
        },
        names.clone(),
        Box::new(ModelEngine::new(models)),
        wire::encoder(),
        None,
    )
    .await
    .expect("service");
    let watch = InputPort::open(&format!("{name}/bench/watch:i"), names, fifo())
        .await
        .unwrap();
    yarp::remote::connect(
        names,
        &ServicePort::Prediction.name(name),
        watch.name(),
        Some(Carrier::Tcp),
    )
    .await
    .unwrap();
    (service, watch)
}

/// The replay's writers, one per stream of `subject`, each connected to the service's input for
/// that source (MoCap, camera, keys) and read.
async fn open_sources(names: &NameClient, name: &str, subject: &Path) -> PortSink {
    let streams = StreamSource::discover(subject).unwrap();
    let sources: Vec<String> = streams
        .iter()
        .map(|s| format!("{name}/bench{}", s.info.source_port().unwrap()))
        .collect();
    let sink = PortSink::open(&sources, names, fifo()).await.unwrap();
    for (port, s) in sink.ports().iter().zip(&streams) {
        let to = match s.info.source_port().unwrap() {
            ports::MOCAP_PORT => ServicePort::Mocap,
            ports::CAMERA_PORT => ServicePort::Camera,
            _ => ServicePort::Keys,
        };
        yarp::remote::connect(names, port.name(), &to.name(name), Some(Carrier::Tcp))
            .await
            .unwrap();
    }
    sink.wait_for_readers(Duration::from_secs(5)).await;
    sink
}

/// Every answer `watch` reads (with its envelope time) until 3 s of silence after `done`, and the
/// process's RSS every 10 s of it (MiB, seconds since `t0`).
async fn read_answers(
    watch: &InputPort,
    mut done_rx: tokio::sync::watch::Receiver<bool>,
    t0: Instant,
) -> (Vec<(Prediction, f64)>, Vec<(f64, f64)>) {
    let mut answers = Vec::new();
    let mut rss = vec![(0.0, rss_mib())];
    let mut next_sample = 10.0;
    let mut done = false;
    loop {
        let limit = if done { 3.0 } else { 1.0 };
        tokio::select! {
            d = watch.read_timeout(Duration::from_secs_f64(limit)) => match d {
                Some(d) => {
                    let stamp = d.stamp.map_or(f64::NAN, |s| s.time);
                    if let Ok(p) = d.bottle().map_err(|_| ()).and_then(|b| Prediction::from_bottle(&b).map_err(|_| ())) {
                        answers.push((p, stamp));
                    }
                }
                None if done => break,
                None => {}
            },
            _ = done_rx.changed(), if !done => done = true,
        }
        let t = t0.elapsed().as_secs_f64();
        if t >= next_sample {
            rss.push((t, rss_mib()));
            next_sample += 10.0;
        }
    }
    rss.push((t0.elapsed().as_secs_f64(), rss_mib()));
    (answers, rss)
}

/// Each flow the models folder has flow models for (`SERVE_BENCH_FLOW` picks), Farneback first.
fn flows_to_run() -> Vec<FlowMethod> {
    match std::env::var("SERVE_BENCH_FLOW") {
        Ok(v) => v
            .split(',')
            .map(|m| FlowMethod::parse(m.trim()).unwrap())
            .collect(),
        Err(_) => FlowMethod::ALL
            .into_iter()
            .filter(|m| Models::load_for(&models_dir(), *m).is_ok())
            .collect(),
    }
}

/// Part 1: latency, decision delays and CPU of one live session (MoCap and camera, real time),
/// per flow and per CPU placement.
async fn live_part(names: &NameClient, subject: &Path, truth: &SessionFile, flows: &[FlowMethod]) {
    // The camera path on CPUs of its own (careful serve's default, --camera-cpus auto) and,
    // before it in the same process, everything on every CPU (--camera-cpus off).
    let all_cpus = cpus::available().unwrap();
    let plan = cpus::plan(&CameraCpus::Auto, &all_cpus).unwrap();
    let modes: Vec<Option<CpuPlan>> = match std::env::var("SERVE_BENCH_CAMERA_CPUS").as_deref() {
        Ok("off") => vec![None],
        Ok("auto") => vec![plan.clone()],
        _ if plan.is_some() => vec![None, plan.clone()],
        _ => vec![None],
    };
    let runs: Vec<(FlowMethod, Option<CpuPlan>)> = flows
        .iter()
        .flat_map(|f| modes.iter().map(move |m| (*f, m.clone())))
        .collect();
    let subjects = [subject.to_path_buf()];
    for (k, (flow, mode)) in runs.into_iter().enumerate() {
        pin_every_thread(mode.as_ref().map_or(&all_cpus, |p| &p.rest));
        match &mode {
            None => println!("== --flow {flow} --camera-cpus off: every thread on CPU {}", cpus::list_text(&all_cpus)),
            Some(p) => println!(
                "== --flow {flow}, the camera path pinned (--camera-cpus auto with farneback): the camera path on CPU {}, every other thread on CPU {}",
                cpus::list_text(&p.camera),
                cpus::list_text(&p.rest)
            ),
        }
        let r = run_on(names, &format!("/bench1{k}"), &subjects, 1.0, mode, flow).await;
        print_latencies(&r);
        print_decision_delays(&r, truth);
        print_live_cpu(&r);
    }
    pin_every_thread(&all_cpus);
}

/// Processing latency and inference time per answer source, in all and per stage.
fn print_latencies(r: &Run) {
    for source in [AnswerSource::Mocap, AnswerSource::Flow, AnswerSource::Fused] {
        let of: Vec<&Prediction> = r
            .answers
            .iter()
            .map(|a| &a.0)
            .filter(|p| p.source == source)
            .collect();
        let all = Latencies::of(&of);
        println!(
            "{source:?}: processing latency over {} answers: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; inference p50 {:.2} ms, p99 {:.2} ms ({:.0} % of the latency)",
            all.n, all.p50, all.p99, all.max, all.inf_p50, all.inf_p99, all.share * 100.0
        );
        for stage in [Stage::Partial, Stage::Early, Stage::Final, Stage::Skipped] {
            let at: Vec<&Prediction> = of.iter().copied().filter(|p| p.stage == stage).collect();
            if at.is_empty() {
                continue;
            }
            let l = Latencies::of(&at);
            println!(
                "  {stage:?}: {} answers, latency p50 {:.2} ms, p99 {:.2} ms; inference p50 {:.2} ms, p99 {:.2} ms",
                l.n, l.p50, l.p99, l.inf_p50, l.inf_p99,
            );
        }
    }
}

/// Decision delays on the synthetic truth, per single-source answerer: true end to final, true
/// start to early, and how long before the true end the early answer came.
fn print_decision_delays(r: &Run, truth: &SessionFile) {
    for source in ["mocap", "flow"] {
        let mut end_delay = Vec::new();
        let mut early_delay = Vec::new();
        let mut early_lead = Vec::new();
        for (p, stamp) in &r.answers {
            let who = format!("{:?}", p.source).to_lowercase();
            let Some(t) = usize::try_from(p.trial)
                .ok()
                .and_then(|k| truth.trials.get(k))
                .and_then(|e| e.truth)
            else {
                continue;
            };
            if who != source {
                continue;
            }
            // The answer's envelope is the newest input it used; it left that much later.
            let at = stamp + p.latency_ms / 1e3;
            match p.stage {
                Stage::Final => end_delay.push((at - t.transport_end_5pc) * 1e3),
                Stage::Early => {
                    early_delay.push((at - t.transport_start_5pc) * 1e3);
                    early_lead.push((t.transport_end_5pc - at) * 1e3);
                }
                _ => {}
            }
        }
        println!(
            "{source}: decision delay true end -> final p50 {:.0} ms, p90 {:.0} ms ({} finals); true start -> early p50 {:.0} ms, p90 {:.0} ms, {:.0} ms before the true end (p50) ({} early)",
            quantile(&mut end_delay, 0.5),
            quantile(&mut end_delay, 0.9),
            end_delay.len(),
            quantile(&mut early_delay, 0.5),
            quantile(&mut early_delay, 0.9),
            quantile(&mut early_lead, 0.5),
            early_delay.len(),
        );
    }
}

/// Process CPU per wall second of one live session, and so how many sessions one core keeps up with.
fn print_live_cpu(r: &Run) {
    let cores = r.cpu_s / r.wall_s;
    println!(
        "CPU per live session (MoCap 100 Hz + camera 22 Hz, real time, the replay's writers included): {:.2} core ({:.1} s CPU over {:.1} s), camera images dropped {}: one core keeps up with about {:.1} sessions",
        cores,
        r.cpu_s,
        r.wall_s,
        r.camera_dropped,
        1.0 / cores.max(1e-9)
    );
}

/// Part 1b: two live sessions at once, under different names, in one process, unpinned
/// (`--camera-cpus off`), for each flow.
async fn two_part(names: &NameClient, subject: &Path, truth: &SessionFile, flows: &[FlowMethod]) {
    let twice = [subject.to_path_buf()];
    for (k, flow) in flows.iter().copied().enumerate() {
        let (name_a, name_b) = (format!("/bench{k}A"), format!("/bench{k}B"));
        let (a, b) = tokio::join!(
            run_on(names, &name_a, &twice, 1.0, None, flow),
            run_on(names, &name_b, &twice, 1.0, None, flow)
        );
        let finals = |r: &Run| {
            r.answers
                .iter()
                .filter(|x| x.0.stage == Stage::Final)
                .count()
        };
        println!(
            "--flow {flow}: two live sessions at once, unpinned: {:.2} cores in all ({:.1} s CPU over {:.1} s); finals {} and {} of {} trials each; camera images dropped {} and {}",
            a.cpu_s.max(b.cpu_s) / a.wall_s.max(b.wall_s),
            a.cpu_s.max(b.cpu_s),
            a.wall_s.max(b.wall_s),
            finals(&a),
            finals(&b),
            truth.trials.len(),
            a.camera_dropped,
            b.camera_dropped
        );
    }
}

/// Part 2: the RSS over an hour (`SERVE_BENCH_HOUR_S`) of MoCap session replayed at
/// `SERVE_BENCH_SPEED`, as synthetic subjects one after the other.
async fn memory_part(names: &NameClient, dir: &Path) {
    let hour: f64 = std::env::var("SERVE_BENCH_HOUR_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3600.0);
    let speed: f64 = std::env::var("SERVE_BENCH_SPEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(16.0);
    let all: Vec<u32> = (17..=80).collect();
    let one = {
        let (_, t) = session(&dir.join("probe"), &all, false);
        let first = t
            .trials
            .first()
            .and_then(|e| e.truth)
            .map_or(0.0, |x| x.key_press);
        let last = t
            .trials
            .last()
            .and_then(|e| e.truth)
            .map_or(0.0, |x| x.next_key_press);
        (last - first).max(1.0)
    };
    let n = (hour / one).ceil().max(1.0) as u32;
    let (long, _) = sessions(&dir.join("long"), n, &all, false);
    let r = run(names, "/bench2", &long, speed).await;
    let length = one;
    let repeats = n as usize;
    let finals = r
        .answers
        .iter()
        .filter(|a| a.0.stage == Stage::Final)
        .count();
    let rss: Vec<String> = r
        .rss
        .iter()
        .map(|(t, m)| format!("{t:.0}s:{m:.0}"))
        .collect();
    println!(
        "memory over {:.0} s of MoCap session ({repeats} × {:.0} s at {speed}×, {:.0} s wall, {} answers, {finals} finals): RSS MiB {}",
        repeats as f64 * length,
        length,
        r.wall_s,
        r.answers.len(),
        rss.join(" ")
    );
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let server = NameServer::bind("127.0.0.1:0").await.unwrap();
        let addr = server.local_addr();
        let names = NameClient::new(addr.ip().to_string(), addr.port());
        let dir = tempfile::tempdir().unwrap();

        let parts = std::env::var("SERVE_BENCH_PARTS").unwrap_or_else(|_| "live,two,memory".into());
        let part = |p: &str| parts.split(',').any(|x| x.trim() == p);
        let camera = std::env::var("SERVE_BENCH_CAMERA").map_or(true, |v| v != "0");

        // The live session of parts 1 and 1b: 12 trials, MoCap and camera.
        let trials: Vec<u32> = (17..=28).collect();
        let (subject, truth) = session(&dir.path().join("live"), &trials, camera);
        let flows = flows_to_run();
        if part("live") {
            live_part(&names, &subject, &truth, &flows).await;
        }
        if part("two") {
            two_part(&names, &subject, &truth, &flows).await;
        }
        if part("memory") {
            memory_part(&names, dir.path()).await;
        }
        server.shutdown().await;
    });
}

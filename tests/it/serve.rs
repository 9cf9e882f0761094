//! `careful serve` end to end over loopback: a synthetic session replayed through real ports into
//! the service (in-process, the shipped models through ONNX Runtime), its answers read back from
//! `/careful/prediction:o` and decoded as a YARP reader would. Every trial must end with exactly one
//! final (or an explicit skip with its reason) per source in use; MoCap-only, camera-only and both;
//! a stream lost and reconnected, the name server restarted, and floods of bad messages.

use crate::common::real_yarp;

use careful::experiment::ports::{self, ServicePort, DEFAULT_PREFIX};
use careful::experiment::protocol::Protocol;
use careful::flow::FlowMethod;
use careful::infer::Models;
use careful::pipeline::CameraParams;
use careful::service::answers::{AnswerSource, Stage};
use careful::service::engine::ModelEngine;
use careful::service::serve::{ServeConfig, Service};
use careful::service::wire::{self, Prediction};
use careful::session::dumper::DumpType;
use careful::session::format::SessionFile;
use careful::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use careful::synth::{self, SynthConfig};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::sync::watch;
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp::output::OutputPort;
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;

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

/// A synthetic session of subject 1 (the given protocol trials), with or without the camera.
fn session(dir: &Path, trials: &[u32], camera: bool) -> (PathBuf, SessionFile) {
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(trials),
        camera: camera.then_some(DumpType::Image),
        ..SynthConfig::standard(11)
    };
    synth::synthesize(&cfg, dir).expect("synthesise");
    let subject = synth::subject_dir(dir, 1);
    let truth = SessionFile::read(&subject).expect("read the session");
    (subject, truth)
}

/// The embedded name server, the service and a watcher on its prediction port.
struct World {
    server: Option<NameServerHandle>,
    names: NameClient,
    service: Service,
    watch: InputPort,
}

impl World {
    async fn start(config: ServeConfig) -> World {
        World::start_at(config, 0).await
    }

    /// As [`World::start`], the name server on loopback port `port` (0: any).
    async fn start_at(config: ServeConfig, port: u16) -> World {
        let server = NameServer::bind(("127.0.0.1", port)).await.unwrap();
        let addr = server.local_addr();
        let names = NameClient::new(addr.ip().to_string(), addr.port());
        let models = Models::load_for(&models_dir(), config.camera.flow.method)
            .expect("the shipped models load");
        let service = Service::start(
            config,
            names.clone(),
            Box::new(ModelEngine::new(models)),
            wire::encoder(),
            Some(careful::service::rpc::hook()),
        )
        .await
        .expect("the service starts");
        let watch = InputPort::open("/test/watch:i", &names, fifo())
            .await
            .unwrap();
        yarp::remote::connect(
            &names,
            &ServicePort::Prediction.name(DEFAULT_PREFIX),
            watch.name(),
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();
        World {
            server: Some(server),
            names,
            service,
            watch,
        }
    }

    /// Opens a writer per stream of `subject` whose port is in `keep` and connects it to the
    /// service's input for that stream.
    async fn sources(&self, subject: &Path, keep: &[&str]) -> (Vec<StreamSource>, PortSink) {
        self.sources_as(subject, keep, "").await
    }

    /// As [`World::sources`], the writers' names under `prefix` (a second replayer).
    async fn sources_as(
        &self,
        subject: &Path,
        keep: &[&str],
        prefix: &str,
    ) -> (Vec<StreamSource>, PortSink) {
        let streams: Vec<StreamSource> = StreamSource::discover(subject)
            .unwrap()
            .into_iter()
            .filter(|s| s.info.source_port().is_some_and(|p| keep.contains(&p)))
            .collect();
        let sources: Vec<String> = streams
            .iter()
            .map(|s| s.info.source_port().unwrap().to_string())
            .collect();
        let names: Vec<String> = sources.iter().map(|s| format!("{prefix}{s}")).collect();
        let sink = PortSink::open(&names, &self.names, fifo()).await.unwrap();
        for (port, name) in sink.ports().iter().zip(&sources) {
            yarp::remote::connect(
                &self.names,
                port.name(),
                &service_port(name).name(DEFAULT_PREFIX),
                Some(Carrier::Tcp),
            )
            .await
            .unwrap();
        }
        assert!(sink.wait_for_readers(Duration::from_secs(5)).await);
        (streams, sink)
    }

    /// Reads answers until the replay is over (`done`) and then `quiet` passes without one.
    async fn answers(&self, mut done: watch::Receiver<bool>, quiet: Duration) -> Vec<Prediction> {
        let mut out = Vec::new();
        loop {
            let d = if *done.borrow() {
                match self.watch.read_timeout(quiet).await {
                    Some(d) => d,
                    None => break,
                }
            } else {
                tokio::select! {
                    d = self.watch.read() => match d { Some(d) => d, None => break },
                    _ = done.changed() => continue,
                }
            };
            let b = d.bottle().expect("a Bottle");
            assert!(d.stamp.is_some(), "an answer without an envelope");
            out.push(Prediction::from_bottle(&b).expect("a Prediction"));
        }
        out
    }

    /// Replays `streams` at `speed` while reading the answers.
    async fn run(&self, streams: &[StreamSource], sink: &PortSink, speed: f64) -> Vec<Prediction> {
        let (tx, rx) = watch::channel(false);
        let player = async {
            replay(streams, sink, speed).await;
            let _ = tx.send(true);
        };
        let ((), answers) = tokio::join!(player, self.answers(rx, Duration::from_secs(4)));
        answers
    }

    /// A reader connected to the service's `scope:o`.
    async fn scope_reader(&self) -> InputPort {
        let scope = InputPort::open("/test/scope:i", &self.names, fifo())
            .await
            .unwrap();
        yarp::remote::connect(
            &self.names,
            &ServicePort::Scope.name(DEFAULT_PREFIX),
            scope.name(),
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();
        scope
    }

    async fn stop(mut self) {
        self.service.stop();
        self.service.wait().await;
        self.watch.close().await.unwrap();
        if let Some(s) = self.server.take() {
            s.shutdown().await;
        }
    }
}

fn service_port(source: &str) -> ServicePort {
    match source {
        ports::MOCAP_PORT => ServicePort::Mocap,
        ports::CAMERA_PORT => ServicePort::Camera,
        ports::KEYS_PORT => ServicePort::Keys,
        other => panic!("no service port for {other}"),
    }
}

async fn replay(streams: &[StreamSource], sink: &PortSink, speed: f64) {
    let schedule = Schedule::new(streams, speed).unwrap();
    let opts = ReplayOptions {
        pace: Pace::Clock { speed },
        ..ReplayOptions::default()
    };
    play(schedule, streams, sink, &opts).await.expect("replay");
}

/// Per trial and source: (finals, skips, partials, earlies).
type Tally = BTreeMap<(i32, AnswerSource), [Vec<Prediction>; 4]>;

fn tally(answers: &[Prediction]) -> Tally {
    let mut t = Tally::new();
    for p in answers {
        let slot = match p.stage {
            Stage::Final => 0,
            Stage::Skipped => 1,
            Stage::Partial => 2,
            Stage::Early => 3,
        };
        t.entry((p.trial, p.source)).or_default()[slot].push(p.clone());
    }
    t
}

/// Every trial has exactly one final or one skip (with a reason) for each source in `sources`,
/// and nothing from the others; returns how many finals got the careful label right, of how many.
fn check_trials(
    truth: &SessionFile,
    answers: &[Prediction],
    sources: &[AnswerSource],
) -> (usize, usize) {
    let t = tally(answers);
    let summary: Vec<String> = t
        .iter()
        .map(|((k, s), v)| {
            format!(
                "trial {k} {s:?}: {} final {} skipped ({}) {} partial {} early",
                v[0].len(),
                v[1].len(),
                v[1].iter()
                    .map(|p| p.reason.as_str())
                    .collect::<Vec<_>>()
                    .join("; "),
                v[2].len(),
                v[3].len()
            )
        })
        .collect();
    eprintln!("answers:\n  {}", summary.join("\n  "));
    let (mut right, mut finals) = (0, 0);
    for (k, entry) in truth.trials.iter().enumerate() {
        for &s in sources {
            let [fin, skip, partial, _] = t
                .get(&(k as i32, s))
                .unwrap_or_else(|| panic!("trial {k} ({}): no answer from {s:?}", entry.trial));
            assert_eq!(
                fin.len() + skip.len(),
                1,
                "trial {k} {s:?}: finals {fin:?} skips {skip:?}"
            );
            for sk in skip {
                assert!(!sk.reason.is_empty(), "a skip without its reason: {sk:?}");
            }
            if let Some(f) = fin.first() {
                assert!((0.0..=1.0).contains(&f.p_careful), "{f:?}");
                assert!(f.transport_end > f.transport_start, "{f:?}");
                if s != AnswerSource::Fused {
                    assert!(
                        !partial.is_empty(),
                        "trial {k} {s:?}: a final without partials"
                    );
                    // Partials firm up frame by frame, in order (the last ones may count a
                    // frame or two past the end, before the detector could know it was the end).
                    let frames: Vec<i32> = partial.iter().map(|p| p.frames).collect();
                    assert!(frames.windows(2).all(|w| w[0] < w[1]), "{frames:?}");
                }
                finals += 1;
                right += usize::from((f.p_careful >= 0.5) == entry.careful());
            }
        }
    }
    let used: Vec<AnswerSource> = t.keys().map(|k| k.1).collect();
    let both = sources.contains(&AnswerSource::Mocap) && sources.contains(&AnswerSource::Flow);
    for s in used {
        assert!(
            sources.contains(&s) || (both && s == AnswerSource::Fused),
            "answers from {s:?}, which has no input"
        );
    }
    (right, finals)
}

#[test]
fn mocap_only_at_ten_times_its_rate_every_trial_gets_its_final_or_a_skip() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18, 19, 20, 21, 22], false);
    let frames = careful::session::dumper::DumpFolder::read(&subject.join("mocap"))
        .unwrap()
        .entries
        .len() as u64;
    runtime().block_on(async {
        let w = World::start(ServeConfig::default()).await;
        let (streams, sink) = w
            .sources(&subject, &[ports::MOCAP_PORT, ports::KEYS_PORT])
            .await;
        // 10×: the Optotrak's 100 Hz stream arrives at 1 kHz.
        let answers = w.run(&streams, &sink, 10.0).await;
        let (right, finals) = check_trials(&truth, &answers, &[AnswerSource::Mocap]);
        assert!(finals >= 5, "{finals} finals of 6 trials");
        // Carefulness is the easy task (the paper: 88–95 %): a model whose labels were swapped
        // or whose input was garbled would be right about half the time or less.
        assert!(
            right * 4 >= finals * 3,
            "careful right in {right} of {finals}"
        );
        let st = w.service.status.lock().unwrap().clone();
        assert_eq!(st.streams[1].undecodable, 0);
        assert!(st.trials >= 6, "{st:?}");
        // Nothing the design keeps is lost: every MoCap frame reached the path (back-pressure,
        // a bounded queue), none dropped on either side.
        assert_eq!(st.streams[1].received, frames, "{st:?}");
        assert_eq!(st.streams[1].dropped, 0);
        assert!(
            sink.dropped().iter().all(|&d| d == 0),
            "{:?}",
            sink.dropped()
        );
        sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;
    });
}

#[test]
fn camera_only_and_both_sources_answer_with_fusion() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18, 19], true);
    runtime().block_on(async {
        // Camera only: flow answers, no MoCap ones.
        let w = World::start(ServeConfig::default()).await;
        let scope = w.scope_reader().await;
        let (streams, sink) = w
            .sources(&subject, &[ports::CAMERA_PORT, ports::KEYS_PORT])
            .await;
        let (answers, rows) = tokio::join!(
            w.run(&streams, &sink, 1.0),
            scope_rows(&scope, Duration::from_secs(8))
        );
        let (_, finals) = check_trials(&truth, &answers, &[AnswerSource::Flow]);
        // No MoCap: the flow frames make the rows.
        assert!(!rows.is_empty());
        assert!(rows.iter().all(|r| r[4] == -1.0 && r[5] >= 0.0), "{rows:?}");
        check_scope_answers(&rows, &answers);
        scope.close().await.unwrap();
        assert!(finals >= 1, "no flow final: {answers:?}");
        sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;

        // Both, the camera path computing DIS flow (and the DIS flow models answering): a
        // final per source and a fused one when both have theirs.
        let dis = ServeConfig {
            camera: CameraParams::with_flow(FlowMethod::Dis),
            ..ServeConfig::default()
        };
        let w = World::start(dis).await;
        let scope = w.scope_reader().await;
        assert!(
            w.service
                .status
                .lock()
                .unwrap()
                .models
                .iter()
                .any(|m| m.contains("flow-dis")),
            "the DIS flow models are loaded"
        );
        let (streams, sink) = w
            .sources(
                &subject,
                &[ports::MOCAP_PORT, ports::CAMERA_PORT, ports::KEYS_PORT],
            )
            .await;
        let (answers, rows) = tokio::join!(
            w.run(&streams, &sink, 1.0),
            scope_rows(&scope, Duration::from_secs(8))
        );
        let t = tally(&answers);
        // MoCap leads from its first transport on (before it, the flow frames make the rows);
        // the flow speed and the flow and fused answers show in its rows.
        let first = rows
            .iter()
            .position(|r| r[4] > 0.0)
            .expect("MoCap-led rows");
        assert!(rows[first..].iter().all(|r| r[4] > 0.0), "{rows:?}");
        assert!(rows[..first].iter().all(|r| r[4] == -1.0 && r[5] >= 0.0));
        assert!(rows.iter().any(|r| r[5] >= 0.0), "no flow speed in any row");
        assert!(
            rows.iter().any(|r| r[8] >= 0.0),
            "no flow answer in any row"
        );
        check_scope_answers(&rows, &answers);
        scope.close().await.unwrap();
        check_trials(&truth, &answers, &[AnswerSource::Mocap, AnswerSource::Flow]);
        for k in 0..truth.trials.len() as i32 {
            let has = |s| t.get(&(k, s)).is_some_and(|v| v[0].len() == 1);
            if has(AnswerSource::Mocap) && has(AnswerSource::Flow) {
                let fused = &t[&(k, AnswerSource::Fused)][0];
                assert_eq!(fused.len(), 1, "trial {k}: {fused:?}");
                let (m, f) = (
                    &t[&(k, AnswerSource::Mocap)][0][0],
                    &t[&(k, AnswerSource::Flow)][0][0],
                );
                assert!(
                    (fused[0].p_careful - (m.p_careful + f.p_careful) / 2.0).abs() < 1e-9,
                    "fused is the mean: {fused:?} {m:?} {f:?}"
                );
            }
        }
        sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;
    });
}

#[test]
fn a_stream_lost_and_reconnected_mid_session_still_ends_every_trial() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18, 19, 20, 21], false);
    runtime().block_on(async {
        let w = World::start(ServeConfig::default()).await;
        let (streams, sink) = w
            .sources(&subject, &[ports::MOCAP_PORT, ports::KEYS_PORT])
            .await;
        let mocap_writer = sink
            .ports()
            .iter()
            .find(|p| p.name() == ports::MOCAP_PORT)
            .unwrap()
            .name()
            .to_string();
        let ours = ServicePort::Mocap.name(DEFAULT_PREFIX);
        let cut = async {
            // A trial lasts ~5.5 s, at 4× ~1.4 s: lose MoCap for 1 s in the second trial, so
            // the last trials run whole after the reconnection.
            tokio::time::sleep(Duration::from_millis(1500)).await;
            yarp::remote::disconnect(&w.names, &mocap_writer, &ours)
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(1000)).await;
            yarp::remote::connect(&w.names, &mocap_writer, &ours, Some(Carrier::Tcp))
                .await
                .unwrap();
        };
        let (answers, ()) = tokio::join!(w.run(&streams, &sink, 4.0), cut);
        let (_, finals) = check_trials(&truth, &answers, &[AnswerSource::Mocap]);
        // The trials after the gap are whole again.
        let last = truth.trials.len() as i32 - 1;
        assert!(
            answers
                .iter()
                .any(|p| p.trial == last && p.stage == Stage::Final),
            "the last trial has no final after the reconnection ({finals} finals)"
        );
        sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;
    });
}

#[test]
fn the_service_registers_again_when_the_name_server_restarts() {
    runtime().block_on(async {
        let config = ServeConfig {
            check_registration: Duration::from_millis(200),
            ..ServeConfig::default()
        };
        let mut w = World::start(config).await;
        let addr = w.server.as_ref().unwrap().local_addr();
        w.server.take().unwrap().shutdown().await;
        let server = NameServer::bind(addr)
            .await
            .expect("rebind the name server port");
        w.server = Some(server);
        let mut registered = Vec::new();
        for _ in 0..50 {
            tokio::time::sleep(Duration::from_millis(100)).await;
            registered.clear();
            for p in ServicePort::ALL {
                if let Ok(Some(_)) = w.names.query(&p.name(DEFAULT_PREFIX)).await {
                    registered.push(p);
                }
            }
            if registered.len() == ServicePort::ALL.len() {
                break;
            }
        }
        assert_eq!(
            registered.len(),
            ServicePort::ALL.len(),
            "registered again: {registered:?}"
        );
        w.stop().await;
    });
}

#[test]
fn floods_of_bad_messages_are_counted_and_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18], false);
    runtime().block_on(async {
        let w = World::start(ServeConfig::default()).await;
        // A hostile writer on each input: Bottles that are no MoCap frame, no image.
        let bad = OutputPort::open("/test/bad:o", &w.names, fifo())
            .await
            .unwrap();
        for p in [ServicePort::Mocap, ServicePort::Camera] {
            yarp::remote::connect(
                &w.names,
                bad.name(),
                &p.name(DEFAULT_PREFIX),
                Some(Carrier::Tcp),
            )
            .await
            .unwrap();
        }
        for k in 0..2000 {
            let b: Bottle = [Value::String(format!("junk {k}")), Value::Int32(k)]
                .into_iter()
                .collect();
            bad.write(b, None);
            if k % 100 == 0 {
                tokio::task::yield_now().await;
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        bad.close().await.unwrap();
        // The service still answers a real session afterwards.
        let (streams, sink) = w
            .sources(&subject, &[ports::MOCAP_PORT, ports::KEYS_PORT])
            .await;
        let answers = w.run(&streams, &sink, 8.0).await;
        check_trials(&truth, &answers, &[AnswerSource::Mocap]);
        let st = w.service.status.lock().unwrap().clone();
        assert_eq!(st.streams[1].undecodable, 2000, "{st:?}");
        assert!(st.streams[2].undecodable > 0, "{st:?}");
        sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;
    });
}

#[test]
fn a_service_dropped_without_stopping_ends_its_threads_and_its_runtime_shuts_down() {
    // As when a test assertion or the service's owner panics: the service is dropped with its
    // runtime, never stopped. Its runtime used to wait forever on the answer thread, which
    // waited for input that the camera thread's open channel promised.
    // The threads are counted by name in this process: alone in one, no other test's service
    // adds to them.
    let test = "a_service_dropped_without_stopping_ends_its_threads_and_its_runtime_shuts_down";
    if !crate::common::alone::in_own_process(module_path!(), test) {
        return;
    }
    let threads = || thread_cpus("careful-answers").len() + thread_cpus("careful-camera").len();
    let rt = runtime();
    rt.block_on(async {
        let w = World::start(ServeConfig::default()).await;
        // A thread names itself once it runs, a moment after the spawn returned.
        for _ in 0..500 {
            if threads() == 2 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert_eq!(threads(), 2, "the service's two threads run");
        drop(w);
    });
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        drop(rt);
        let _ = tx.send(());
    });
    assert!(
        rx.recv_timeout(Duration::from_secs(60)).is_ok(),
        "the runtime did not shut down within 60 s of the service's drop"
    );
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while threads() > 0 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(threads(), 0, "the answer and camera threads ended");
}

/// The CPUs each thread of this process named `name` may run on (`Cpus_allowed_list`).
fn thread_cpus(name: &str) -> Vec<String> {
    let mut out = Vec::new();
    for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() != name {
            continue;
        }
        let status = std::fs::read_to_string(task.path().join("status")).unwrap_or_default();
        if let Some(l) = status.lines().find(|l| l.starts_with("Cpus_allowed_list:")) {
            out.push(l["Cpus_allowed_list:".len()..].trim().to_string());
        }
    }
    out
}

#[test]
fn the_camera_path_and_the_answers_run_on_the_cpus_of_the_plan() {
    use careful::service::cpus::{self, CameraCpus};
    let available = cpus::available().unwrap();
    let Some(plan) = cpus::plan(&CameraCpus::Auto, &available).unwrap() else {
        eprintln!("one CPU only ({available:?}): nothing to pin, nothing to check");
        return;
    };
    runtime().block_on(async {
        let w = World::start(ServeConfig {
            cpus: Some(plan.clone()),
            ..ServeConfig::default()
        })
        .await;
        // The threads pin themselves as they start.
        let want_camera = cpus::list_text(&plan.camera);
        let want_rest = cpus::list_text(&plan.rest);
        let mut seen = (Vec::new(), Vec::new());
        for _ in 0..100 {
            seen = (
                thread_cpus("careful-camera"),
                thread_cpus("careful-answers"),
            );
            if seen.0.contains(&want_camera) && seen.1.contains(&want_rest) {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        assert!(
            seen.0.contains(&want_camera),
            "camera threads on {:?}, want {want_camera}",
            seen.0
        );
        assert!(
            seen.1.contains(&want_rest),
            "answer threads on {:?}, want {want_rest}",
            seen.1
        );
        w.stop().await;
    });
}

/// The key presses of a session's keys folder (their envelope times).
fn key_presses(subject: &Path) -> Vec<f64> {
    careful::session::dumper::DumpFolder::read(&subject.join("keys"))
        .unwrap()
        .entries
        .iter()
        .map(|e| e.time)
        .collect()
}

/// Sends one request to the service's rpc port, as `yarp rpc` does.
async fn rpc_call(names: &NameClient, text: &str) -> Bottle {
    let mut c = yarp::rpc::RpcClient::connect(
        names,
        &ServicePort::Rpc.name(DEFAULT_PREFIX),
        "/test/rpc",
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    let reply = c.call(&Bottle::parse_text(text)).await.unwrap();
    c.close().await.unwrap();
    reply
}

const RUN_ENDED: &str = "the run ended before the trial was answered: ";

/// Splits a run's answers into those of the trial the run before left open (its closing key
/// press started it; it ends with that run) and the run's own.
fn this_run(answers: Vec<Prediction>, open_trial: i32) -> (Vec<Prediction>, Vec<Prediction>) {
    answers.into_iter().partition(|p| p.trial == open_trial)
}

#[test]
fn the_same_session_replayed_three_times_is_answered_each_time_and_reset_starts_over() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18, 19, 20, 21, 22], false);
    let n = truth.trials.len() as i32;
    runtime().block_on(async {
        let w = World::start(ServeConfig::default()).await;
        let (streams, sink) = w
            .sources(&subject, &[ports::MOCAP_PORT, ports::KEYS_PORT])
            .await;
        let mut finals = Vec::new();
        let mut per_run: Vec<BTreeMap<i32, (f64, f64, f64)>> = Vec::new();
        for run in 1..=3u64 {
            if run == 3 {
                let ok = rpc_call(&w.names, "reset").await;
                assert_eq!(ok.to_text(), "[ok]");
            }
            // The same envelopes every time: the second replay goes back in time.
            let answers = w.run(&streams, &sink, 10.0).await;
            let (before, this) = this_run(answers, n);
            // The trial the closing press of the run before started ends with that run.
            if run == 1 {
                assert!(before.is_empty(), "{before:?}");
            } else {
                assert_eq!(before.len(), 1, "{before:?}");
                let why = if run == 2 {
                    "the input went back in time (/careful/mocap:i by "
                } else {
                    "the service was reset (rpc reset)"
                };
                assert_eq!(before[0].stage, Stage::Skipped);
                assert!(
                    before[0].reason.starts_with(&format!("{RUN_ENDED}{why}")),
                    "{:?}",
                    before[0].reason
                );
            }
            // Every trial answered once in this run: one final or one skip, as the first time.
            let (right, f) = check_trials(&truth, &this, &[AnswerSource::Mocap]);
            assert!(
                right * 4 >= f * 3,
                "run {run}: careful right in {right} of {f}"
            );
            finals.push(f);
            per_run.push(
                this.iter()
                    .filter(|p| p.stage == Stage::Final)
                    .map(|p| (p.trial, (p.p_careful, p.p_heavy, p.transport_start)))
                    .collect(),
            );
            let st = w.service.status.lock().unwrap().clone();
            let lines = careful::service::rpc::status_lines(&st, 0.0);
            eprintln!("status after run {run}:\n  {}", lines.join("\n  "));
            assert_eq!(st.run.number, run, "{lines:?}");
            assert_eq!(
                (st.run.went_back, st.run.resets),
                [(0, 0), (1, 0), (1, 1)][run as usize - 1]
            );
            // The closing press starts a trial too: n + 1 presses, none refused.
            assert_eq!(st.keys.started, n as u64 + 1, "{lines:?}");
            assert_eq!(st.keys.not_started(), 0, "{lines:?}");
            assert_eq!(st.trials, n as u32 + 1);
            assert_eq!(st.published as usize, before.len() + this.len());
            assert!(lines[0].starts_with(&format!("run {run}")), "{lines:?}");
        }
        eprintln!("MoCap finals per run: {finals:?}");
        assert!(finals.iter().all(|&f| f + 1 >= n as usize), "{finals:?}");
        // Started over as if new: the same frames give the same finals, run after run.
        for (k, first) in &per_run[0] {
            for (r, later) in per_run.iter().enumerate().skip(1) {
                if let Some(again) = later.get(k) {
                    assert_eq!(
                        first,
                        again,
                        "trial {k}: run 1 {first:?}, run {} {again:?}",
                        r + 1
                    );
                }
            }
        }
        sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;
    });
}

#[test]
fn a_replay_started_while_one_runs_is_behind_the_run_until_that_one_ends() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18, 19, 20, 21, 22], false);
    let n = truth.trials.len() as i32;
    let presses = key_presses(&subject);
    runtime().block_on(async {
        let w = World::start(ServeConfig::default()).await;
        let keep = [ports::MOCAP_PORT, ports::KEYS_PORT];
        let (first, first_sink) = w.sources(&subject, &keep).await;
        let (second, second_sink) = w.sources_as(&subject, &keep, "/second").await;
        let (tx, rx) = watch::channel(false);
        // The session lasts ~34 s: 3.4 s at 10×. The second replay starts 1.5 s after the
        // first, so the two overlap for ~1.9 s and the second runs alone for its last 1.5 s.
        let during = std::sync::Arc::new(std::sync::Mutex::new(None));
        let players = async {
            let a = replay(&first, &first_sink, 10.0);
            let b = async {
                tokio::time::sleep(Duration::from_millis(1500)).await;
                replay(&second, &second_sink, 10.0).await;
            };
            let look = async {
                tokio::time::sleep(Duration::from_millis(3000)).await;
                *during.lock().unwrap() = Some(w.service.status.lock().unwrap().clone());
            };
            tokio::join!(a, b, look);
            let _ = tx.send(true);
        };
        let ((), answers) = tokio::join!(players, w.answers(rx, Duration::from_secs(4)));
        // While both ran: the first replay's run went on; the second's messages were behind
        // it, not used, and counted.
        let during = during.lock().unwrap().clone().unwrap();
        let lines = careful::service::rpc::status_lines(&during, 0.0);
        eprintln!("status while both ran:\n  {}", lines.join("\n  "));
        assert_eq!(during.run.number, 1, "{lines:?}");
        assert!(during.streams[1].behind_run > 0, "{lines:?}");
        assert!(during.keys.behind_run >= 1, "{lines:?}");
        // The first replay is answered whole, as if alone; then its open trial ends with its
        // run, and the rest of the second replay is run 2.
        let cut = answers
            .iter()
            .position(|p| p.trial == n && p.reason.starts_with(RUN_ENDED))
            .unwrap_or_else(|| panic!("no end of run 1 in {answers:?}"));
        assert!(
            answers[cut].reason.contains("the input went back in time"),
            "{:?}",
            answers[cut]
        );
        let (run1, run2) = (&answers[..cut], &answers[cut + 1..]);
        check_trials(&truth, run1, &[AnswerSource::Mocap]);
        let t = tally(run2);
        eprintln!("run 2: {:?}", t.keys().collect::<Vec<_>>());
        let mut answered = Vec::new();
        for ((k, s), v) in &t {
            assert_eq!(*s, AnswerSource::Mocap);
            assert!(v[0].len() + v[1].len() <= 1, "run 2 trial {k}: {v:?}");
            if let Some(p) = v[0].iter().chain(&v[1]).next() {
                // Its trials are the second replay's, counted from 0, at their own stamps.
                assert!(presses.contains(&p.key_press), "{p:?} {presses:?}");
                answered.push((*k, p.key_press));
            }
        }
        assert!(
            answered.iter().any(|(k, _)| *k == 0),
            "run 2 answered no trial: {answered:?}"
        );
        assert!(answered.windows(2).all(|w| w[0].1 < w[1].1), "{answered:?}");
        let st = w.service.status.lock().unwrap().clone();
        assert_eq!((st.run.number, st.run.went_back), (2, 1));
        first_sink.close(Duration::from_secs(5)).await.unwrap();
        second_sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;
    });
}

/// Plays `subject`'s MoCap frames and key presses onto `sink` (ports in the order MoCap, keys)
/// at `speed`, with their envelopes, but MoCap frames stamped from `step_at` on `step` seconds
/// earlier than recorded: the MoCap host's clock stepped back mid-session.
async fn replay_with_mocap_step(
    subject: &Path,
    sink: &PortSink,
    speed: f64,
    step_at: f64,
    step: f64,
) {
    use careful::session::dumper::{DumpFolder, Payload};
    use yarp_proto::stamp::Stamp;
    let mut items: Vec<(f64, usize, i32, Bottle)> = Vec::new();
    for (k, folder) in ["mocap", "keys"].iter().enumerate() {
        for e in DumpFolder::read(&subject.join(folder)).unwrap().entries {
            let Payload::Bottle(b) = e.payload else {
                panic!("{folder}: not a Bottle")
            };
            items.push((e.time, k, e.seq, b));
        }
    }
    items.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let t0 = items[0].0;
    let start = tokio::time::Instant::now();
    for (t, k, seq, b) in items {
        tokio::time::sleep_until(start + Duration::from_secs_f64((t - t0) / speed)).await;
        let stamped = if k == 0 && t >= step_at { t - step } else { t };
        sink.ports()[k].write(b, Some(Stamp::new(seq, stamped)));
    }
}

#[test]
fn the_mocap_clock_stepping_back_2_s_mid_session_is_a_new_run_and_the_key_presses_follow_it() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18, 19, 20], false);
    let presses = key_presses(&subject);
    // 0.3 s after the second trial's key press, at rest: from there the Optotrak PC's clock is
    // 2 s behind. The next press comes ~5 s of session (2.5 s at 2×) later, after the run
    // watch's 0.5 s wait.
    let step_at = presses[1] + 0.3;
    runtime().block_on(async {
        let w = World::start(ServeConfig::default()).await;
        let names = vec![ports::MOCAP_PORT.to_string(), ports::KEYS_PORT.to_string()];
        let sink = PortSink::open(&names, &w.names, fifo()).await.unwrap();
        for (port, name) in sink.ports().iter().zip(&names) {
            yarp::remote::connect(
                &w.names,
                port.name(),
                &service_port(name).name(DEFAULT_PREFIX),
                Some(Carrier::Tcp),
            )
            .await
            .unwrap();
        }
        assert!(sink.wait_for_readers(Duration::from_secs(5)).await);
        let (tx, rx) = watch::channel(false);
        let player = async {
            replay_with_mocap_step(&subject, &sink, 2.0, step_at, 2.0).await;
            let _ = tx.send(true);
        };
        let ((), answers) = tokio::join!(player, w.answers(rx, Duration::from_secs(4)));
        let st = w.service.status.lock().unwrap().clone();
        let lines = careful::service::rpc::status_lines(&st, 0.0);
        eprintln!("status:\n  {}", lines.join("\n  "));
        // A step back of the only continuous stream looks like a replay started again: a new
        // run, and the trial under way ends with the reason.
        assert_eq!((st.run.number, st.run.went_back), (2, 1), "{lines:?}");
        assert!(
            st.run
                .cause
                .starts_with("the input went back in time (/careful/mocap:i by 1.9")
                || st
                    .run
                    .cause
                    .starts_with("the input went back in time (/careful/mocap:i by 2.0"),
            "{lines:?}"
        );
        let cut = answers
            .iter()
            .position(|p| p.trial == 1 && p.reason.starts_with(RUN_ENDED))
            .unwrap_or_else(|| panic!("trial 1 did not end with the run: {answers:?}"));
        let (run1, run2) = (&answers[..cut], &answers[cut + 1..]);
        let t1 = tally(run1);
        assert_eq!(t1[&(0, AnswerSource::Mocap)][0].len(), 1, "trial 0's final");
        assert!(t1.keys().all(|k| k.0 == 0), "{:?}", t1.keys());
        // The next press did not go back with MoCap: it is re-timed by −2 s onto MoCap's new
        // clock (status says so), so the trials after it are cut where they happened.
        assert_eq!(st.streams[0].clock_changes, 1, "{lines:?}");
        assert!(
            (st.streams[0].offset_s + 2.0).abs() < 0.1,
            "keys re-timed by {} s",
            st.streams[0].offset_s
        );
        assert_eq!(st.run.clock_changes, 1);
        let t2 = tally(run2);
        let later = truth.trials.len() - 2;
        let mut finals = 0;
        for k in 0..later as i32 {
            let v = t2
                .get(&(k, AnswerSource::Mocap))
                .unwrap_or_else(|| panic!("run 2 trial {k}: no answer: {:?}", t2.keys()));
            assert_eq!(v[0].len() + v[1].len(), 1, "run 2 trial {k}: {v:?}");
            if let Some(f) = v[0].first() {
                finals += 1;
                // The press re-timed onto MoCap's clock: the reach (0.5–1.5 s in synthetic
                // trials) lies between it and the transport, as in any trial.
                let reach = f.transport_start - f.key_press;
                assert!(
                    (0.3..4.0).contains(&reach),
                    "press to transport {reach} s: {f:?}"
                );
                // At the recorded press, moved by the step.
                let recorded = presses[2 + k as usize];
                assert!(
                    (f.key_press - (recorded - 2.0)).abs() < 0.05,
                    "press at {} for the recorded {recorded}",
                    f.key_press
                );
            }
        }
        assert!(finals >= 1, "no final after the step: {t2:?}");
        sink.close(Duration::from_secs(5)).await.unwrap();
        w.stop().await;
    });
}

#[test]
fn a_replay_killed_during_a_transport_gets_that_trial_skipped_within_2_s() {
    let dir = tempfile::tempdir().unwrap();
    let (subject, _truth) = session(dir.path(), &[17, 18, 19, 20], false);
    runtime().block_on(async {
        let w = World::start(ServeConfig::default()).await;
        // `careful replay` as a user runs it, finding the test's name server by its conf file.
        let home = tempfile::tempdir().unwrap();
        let addr = w.server.as_ref().unwrap().local_addr();
        std::fs::write(
            home.path().join("yarp.conf"),
            format!("{} {} yarp\n", addr.ip(), addr.port()),
        )
        .unwrap();
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_careful"))
            .arg("replay")
            .arg(&subject)
            .args(["--speed", "2", "--connect"])
            .arg(format!(
                "{}={}",
                ports::MOCAP_PORT,
                ServicePort::Mocap.name(DEFAULT_PREFIX)
            ))
            .arg("--connect")
            .arg(format!(
                "{}={}",
                ports::KEYS_PORT,
                ServicePort::Keys.name(DEFAULT_PREFIX)
            ))
            .env("YARP_CONFIG_HOME", home.path())
            .env_remove("YARP_NAMESPACE")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("start careful replay");
        // Killed (SIGKILL) at the second trial's first partial answer: its transport is under
        // way, announced a moment after it began.
        let read = |what: &'static str| {
            let watch = &w.watch;
            async move {
                let d = watch
                    .read_timeout(Duration::from_secs(60))
                    .await
                    .unwrap_or_else(|| panic!("no answer while waiting for {what}"));
                Prediction::from_bottle(&d.bottle().unwrap()).unwrap()
            }
        };
        loop {
            let p = read("trial 1's first partial").await;
            if p.trial == 1 && p.stage == Stage::Partial {
                break;
            }
        }
        child.kill().unwrap();
        let killed = std::time::Instant::now();
        let _ = child.wait();
        let mut after = Vec::new();
        let skipped = loop {
            let p = read("trial 1's skipped answer").await;
            after.push(p.clone());
            if p.trial == 1 && matches!(p.stage, Stage::Skipped | Stage::Final) {
                break p;
            }
        };
        let waited = killed.elapsed();
        eprintln!(
            "trial 1 skipped {:.3} s after the kill: {:?}",
            waited.as_secs_f64(),
            skipped.reason
        );
        assert_eq!(skipped.stage, Stage::Skipped, "{after:?}");
        assert_eq!(skipped.source, AnswerSource::Mocap);
        assert_eq!(
            skipped.reason,
            "the MoCap stream went absent during the transport"
        );
        // The bound is 2 s (1 s of silence declares the stream absent); the margin is
        // for a loaded machine, not for the rule.
        assert!(
            waited < Duration::from_secs(4),
            "the skipped answer came {waited:?} after the kill; the bound is 2 s"
        );
        w.stop().await;
    });
}

/// Reads `/careful/scope:o` rows from `port` until `quiet` passes without one after the first
/// (which may take a while: rows come with the first transport; a bug fails after 120 s).
async fn scope_rows(port: &InputPort, quiet: Duration) -> Vec<Vec<f64>> {
    let mut rows = Vec::new();
    let mut wait = Duration::from_secs(120);
    while let Some(d) = port.read_timeout(wait).await {
        wait = quiet;
        let b = d.bottle().expect("a Bottle");
        let row: Vec<f64> = b
            .iter()
            .map(|v| match v {
                Value::Float64(x) => *x,
                other => panic!("a scope value that is not a float64: {other:?}"),
            })
            .collect();
        let stamp = d.stamp.expect("a scope row without an envelope");
        assert_eq!(stamp.time, row[0], "the envelope is the frame's time");
        rows.push(row);
    }
    rows
}

#[test]
fn scope_rows_follow_the_feature_frames_and_carry_the_published_answers() {
    use careful::service::scope::FIELDS;
    let dir = tempfile::tempdir().unwrap();
    let (subject, truth) = session(dir.path(), &[17, 18, 19], false);
    runtime().block_on(async {
        let w = World::start(ServeConfig {
            first_trial: Some(17),
            ..ServeConfig::default()
        })
        .await;
        let scope = InputPort::open("/test/scope:i", &w.names, fifo())
            .await
            .unwrap();
        yarp::remote::connect(
            &w.names,
            &ServicePort::Scope.name(DEFAULT_PREFIX),
            scope.name(),
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();
        let (streams, sink) = w
            .sources(&subject, &[ports::MOCAP_PORT, ports::KEYS_PORT])
            .await;
        let (answers, rows) = tokio::join!(
            w.run(&streams, &sink, 4.0),
            scope_rows(&scope, Duration::from_secs(8))
        );
        check_trials(&truth, &answers, &[AnswerSource::Mocap]);
        assert!(!rows.is_empty());
        assert!(rows.iter().all(|r| r.len() == FIELDS.len()));
        let by_trial = |k: f64| -> Vec<&Vec<f64>> { rows.iter().filter(|r| r[1] == k).collect() };
        for (k, _) in truth.trials.iter().enumerate() {
            let trial_rows = by_trial(k as f64);
            let mine: Vec<&Prediction> = answers
                .iter()
                .filter(|p| p.trial == k as i32 && p.source == AnswerSource::Mocap)
                .collect();
            let partials: Vec<&&Prediction> =
                mine.iter().filter(|p| p.stage == Stage::Partial).collect();
            // One row per feature frame: on the 22 Hz grid, in order, at least as many as the
            // newest partial used, and every partial's newest frame is a row's.
            let times: Vec<f64> = trial_rows.iter().map(|r| r[0]).collect();
            assert!(
                times
                    .windows(2)
                    .all(|w| ((w[1] - w[0]) * 22.0 - 1.0).abs() < 1e-4),
                "trial {k}: {times:?}"
            );
            let most = partials.iter().map(|p| p.frames).max().unwrap_or(0);
            assert!(
                trial_rows.len() >= most as usize,
                "trial {k}: {} rows, {most} frames",
                trial_rows.len()
            );
            for p in &partials {
                assert!(
                    times.iter().any(|&t| (t - p.last_sample).abs() < 1e-9),
                    "trial {k}: no row at {}",
                    p.last_sample
                );
            }
            for r in &trial_rows {
                assert_eq!(r[2], 17.0 + k as f64, "protocol trial");
                // Rows come while the transport goes on (or just after its end, the detector's
                // delay), and the hand moves.
                assert!(r[3] == 2.0 || r[3] == 3.0, "phase {}", r[3]);
                assert!(r[4] > 0.0, "hand speed {}", r[4]);
                // No camera: no flow speed, no flow or fused answers.
                assert_eq!(r[5], -1.0);
                assert!(r[8..].iter().all(|&p| p == -1.0), "{r:?}");
            }
            // The probabilities are the published Predictions', in their order (each task
            // apart: an early answer is for one task).
            for (field, of) in [
                (6, (|p: &Prediction| p.p_careful) as fn(&Prediction) -> f64),
                (7, |p: &Prediction| p.p_heavy),
            ] {
                let mut at: Option<usize> = None;
                for r in &trial_rows {
                    if r[field] == -1.0 {
                        assert_eq!(at, None, "trial {k}: answers forgotten: {r:?}");
                        continue;
                    }
                    let from = at.unwrap_or(0);
                    let found = mine[from..]
                        .iter()
                        .position(|p| of(p) == r[field])
                        .unwrap_or_else(|| panic!("trial {k}: {r:?} is no published answer's"));
                    at = Some(from + found);
                }
            }
            // The last partial's answer shows in a row unless it came after the last frame.
            assert!(
                trial_rows.iter().any(|r| r[6] != -1.0),
                "trial {k}: no answer in any row"
            );
            // The phase goes 2 then 3, never back.
            let phases: Vec<f64> = trial_rows.iter().map(|r| r[3]).collect();
            assert!(phases.windows(2).all(|w| w[0] <= w[1]), "{phases:?}");
        }
        // No rows for trials that did not happen.
        assert!(rows.iter().all(|r| (r[1] as usize) < truth.trials.len()));
        sink.close(Duration::from_secs(5)).await.unwrap();
        scope.close().await.unwrap();
        w.stop().await;
    });
}

/// Real YARP's `yarp read` on `/careful/scope:o` prints each row as its floats, the same values
/// our reader decodes (YARP prints a float64 with enough digits to read it back exactly).
#[test]
fn yarp_read_prints_the_scope_rows_as_floats() {
    let Some(bin) = real_yarp::require_yarp("yarp_read_prints_the_scope_rows_as_floats") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (subject, _) = session(dir.path(), &[17], false);
    let port = real_yarp::free_port_block();
    runtime().block_on(async {
        let w = World::start_at(ServeConfig::default(), port).await;
        let mut yw = real_yarp::YarpWorld::new(bin, port);
        let reader = yw.spawn("yarp", &["read", "/test/yarp-scope"]);
        let lines = real_yarp::Lines::of(yw.child(reader));
        // It registers, then listens: connect once it answers.
        let addr = loop {
            if let Ok(Some(r)) = w.names.query("/test/yarp-scope").await {
                break yarp::remote::registration_addr(&r);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        real_yarp::wait_for_port(addr.port(), Duration::from_secs(20));
        yarp::remote::connect(
            &w.names,
            &ServicePort::Scope.name(DEFAULT_PREFIX),
            "/test/yarp-scope",
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();
        let ours = InputPort::open("/test/scope:i", &w.names, fifo())
            .await
            .unwrap();
        yarp::remote::connect(
            &w.names,
            &ServicePort::Scope.name(DEFAULT_PREFIX),
            ours.name(),
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();
        let (streams, sink) = w
            .sources(&subject, &[ports::MOCAP_PORT, ports::KEYS_PORT])
            .await;
        let (_, rows) = tokio::join!(
            w.run(&streams, &sink, 4.0),
            scope_rows(&ours, Duration::from_secs(8))
        );
        assert!(rows.len() >= 10, "{} rows", rows.len());
        let printed: Vec<Vec<f64>> = (0..rows.len())
            .map(|i| {
                let line = lines
                    // Its own log lines ("[INFO] …") go to stdout too.
                    .until(Duration::from_secs(20), |l| {
                        !l.is_empty() && !l.starts_with('[')
                    })
                    .unwrap_or_else(|| panic!("yarp read printed {i} of {} rows", rows.len()));
                line.split_whitespace()
                    .map(|t| {
                        t.parse::<f64>()
                            .unwrap_or_else(|e| panic!("{t} in {line}: {e}"))
                    })
                    .collect()
            })
            .collect();
        assert_eq!(printed, rows);
        eprintln!(
            "yarp read printed {} rows, e.g. {:?}",
            printed.len(),
            printed[0]
        );
        sink.close(Duration::from_secs(5)).await.unwrap();
        ours.close().await.unwrap();
        drop(yw);
        w.stop().await;
    });
}

/// Every probability in a scope row is -1 or one that a Prediction of the row's trial and that
/// source published.
fn check_scope_answers(rows: &[Vec<f64>], answers: &[Prediction]) {
    let sources = [AnswerSource::Mocap, AnswerSource::Flow, AnswerSource::Fused];
    for r in rows {
        for (s, source) in sources.into_iter().enumerate() {
            for t in 0..2 {
                let v = r[6 + 2 * s + t];
                if v == -1.0 {
                    continue;
                }
                assert!(
                    answers.iter().any(|p| p.trial == r[1] as i32
                        && p.source == source
                        && [p.p_careful, p.p_heavy][t] == v),
                    "{source:?} task {t}: {v} in {r:?} is no published answer's"
                );
            }
        }
    }
}

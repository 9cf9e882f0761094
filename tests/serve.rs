//! `careful serve` end to end over loopback: a synthetic session replayed through real ports into
//! the service (in-process, the shipped models through ONNX Runtime), its answers read back from
//! `/careful/prediction:o` and decoded as a YARP reader would. Every trial must end with exactly one
//! final (or an explicit skip with its reason) per source in use; MoCap-only, camera-only and both;
//! a stream lost and reconnected, the name server restarted, and floods of bad messages.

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
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp::rpc;
use yarp::{InputPolicy, InputPort, OutputPort, PortOptions};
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
        let server = NameServer::bind("127.0.0.1:0").await.unwrap();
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
        rpc::connect(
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
            rpc::connect(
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
                right += usize::from((f.p_careful >= 0.5) == entry.to_trial().careful());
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
        let (streams, sink) = w
            .sources(&subject, &[ports::CAMERA_PORT, ports::KEYS_PORT])
            .await;
        let answers = w.run(&streams, &sink, 1.0).await;
        let (_, finals) = check_trials(&truth, &answers, &[AnswerSource::Flow]);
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
        let answers = w.run(&streams, &sink, 1.0).await;
        let t = tally(&answers);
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
            rpc::disconnect(&w.names, &mocap_writer, &ours)
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(1000)).await;
            rpc::connect(&w.names, &mocap_writer, &ours, Some(Carrier::Tcp))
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
            rpc::connect(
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

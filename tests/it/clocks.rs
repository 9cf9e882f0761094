//! Clocks that disagree (issue 19 item 5), end to end over loopback: a synthetic session's MoCap
//! frames and key presses played as a live source would send them, stamped on this host's clock
//! at their recorded pace, into the service (in-process, the shipped models through ONNX
//! Runtime), the answers read back from its prediction port. The MoCap host's clock then runs
//! 250 ms ahead (correctable: warned once, corrected under `--align-clock auto`, the answers as
//! without the offset) or 3 h ahead (the Windows epoch: unsynchronised, aligned by arrival,
//! answers still come). Every assertion is on counts, states and answers, none on elapsed time.

use careful::align::clock::ClockState;
use careful::experiment::protocol::Protocol;
use careful::infer::Models;
use careful::service::answers::{AnswerSource, Stage};
use careful::service::clocks::{AlignClock, ClockStatus, Timed};
use careful::service::engine::ModelEngine;
use careful::service::rpc::Control;
use careful::service::serve::{ServeConfig, Service, Status};
use careful::service::wire::{self, Prediction};
use careful::session::dumper::{DumpFolder, Payload};
use careful::session::format::SessionFile;
use careful::session::replay::PortSink;
use careful::synth::{self, SynthConfig};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, SystemTime};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;
use yarp_proto::stamp::Stamp;

/// The trials played: three of subject 1's (a trial lasts ~5.5 s at the recorded pace).
const TRIALS: [u32; 3] = [17, 18, 19];

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

fn fifo() -> PortOptions {
    PortOptions {
        reader_queue: 4096,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    }
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// The log of every service in this process (each test uses its own port prefix).
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        std::io::stderr().write_all(buf)?;
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn log() -> &'static Captured {
    static LOG: OnceLock<Captured> = OnceLock::new();
    LOG.get_or_init(|| {
        let captured = Captured::default();
        let writer = captured.clone();
        tracing_subscriber::fmt()
            .with_writer(move || writer.clone())
            .with_ansi(false)
            .with_env_filter("info")
            .init();
        captured
    })
}

/// Log lines that contain every one of `needles`.
fn log_lines(needles: &[&str]) -> Vec<String> {
    let text = String::from_utf8_lossy(&log().0.lock().unwrap()).to_string();
    text.lines()
        .filter(|l| needles.iter().all(|n| l.contains(n)))
        .map(str::to_string)
        .collect()
}

/// The session's MoCap frames and key presses as (recorded time, stream: 0 MoCap 1 keys, seq,
/// message), in time order.
fn items(subject: &Path) -> Vec<(f64, usize, i32, Bottle)> {
    let mut items = Vec::new();
    for (k, folder) in ["mocap", "keys"].iter().enumerate() {
        for e in DumpFolder::read(&subject.join(folder)).unwrap().entries {
            let Payload::Bottle(b) = e.payload else {
                panic!("{folder}: not a Bottle")
            };
            items.push((e.time, k, e.seq, b));
        }
    }
    items.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    items
}

/// What one run gave: the MoCap finals in trial order (their times from the session's first
/// envelope), the skips, and the status at the end.
struct Outcome {
    finals: Vec<Prediction>,
    skipped: usize,
    status: Status,
    /// The MoCap clock's status after a `reset` at the end.
    after_reset: ClockStatus,
}

/// Plays the session as live sources would, the MoCap host's clock `mocap_ahead` seconds ahead
/// of this one's, into a service under `prefix` with `--align-clock mode`.
fn play(subject: &Path, prefix: &str, mode: AlignClock, mocap_ahead: f64) -> Outcome {
    let played = items(subject);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let server = NameServer::bind("127.0.0.1:0").await.unwrap();
        let addr = server.local_addr();
        let names = NameClient::new(addr.ip().to_string(), addr.port());
        let mut config = ServeConfig {
            prefix: prefix.to_string(),
            ..ServeConfig::default()
        };
        config.clock.mode = mode;
        let models = Models::load_for(&models_dir(), config.camera.flow.method).unwrap();
        let service = Service::start(
            config,
            names.clone(),
            Box::new(ModelEngine::new(models)),
            wire::encoder(),
            None,
        )
        .await
        .expect("the service starts");
        let watch = InputPort::open(&format!("{prefix}-test/watch:i"), &names, fifo())
            .await
            .unwrap();
        let predictions = format!("{prefix}/prediction:o");
        yarp::remote::connect(&names, &predictions, watch.name(), Some(Carrier::Tcp))
            .await
            .unwrap();
        let sources = [format!("{prefix}-src/mocap"), format!("{prefix}-src/keys")];
        let sink = PortSink::open(&sources, &names, fifo()).await.unwrap();
        for (port, to) in sink.ports().iter().zip(["mocap:i", "keys:i"]) {
            yarp::remote::connect(&names, port.name(), &format!("{prefix}/{to}"), None)
                .await
                .unwrap();
        }
        assert!(sink.wait_for_readers(Duration::from_secs(5)).await);

        let (done_tx, mut done) = tokio::sync::watch::channel(false);
        // The envelope of the session's first item: answers' times are compared from it.
        let base = now();
        let player = async {
            // Stamped on this host's clock at the recorded pace; MoCap's host ahead.
            let (t0, start) = (played[0].0, tokio::time::Instant::now());
            for (t, k, seq, b) in &played {
                tokio::time::sleep_until(start + Duration::from_secs_f64(t - t0)).await;
                let ahead = if *k == 0 { mocap_ahead } else { 0.0 };
                sink.ports()[*k].write(b.clone(), Some(Stamp::new(*seq, base + (t - t0) + ahead)));
            }
            let _ = done_tx.send(true);
        };
        let reader = async {
            let mut out = Vec::new();
            loop {
                let d = if *done.borrow() {
                    match watch.read_timeout(Duration::from_secs(4)).await {
                        Some(d) => d,
                        None => break,
                    }
                } else {
                    tokio::select! {
                        d = watch.read() => match d { Some(d) => d, None => break },
                        _ = done.changed() => continue,
                    }
                };
                out.push(Prediction::from_bottle(&d.bottle().unwrap()).unwrap());
            }
            out
        };
        let ((), answers) = tokio::join!(player, reader);
        let status = service.status.lock().unwrap().clone();
        let lines = careful::service::rpc::status_lines(&status, now());
        eprintln!("{prefix} status:\n  {}", lines.join("\n  "));
        // `reset` (as the rpc call sends it): every clock is learnt again. The wait is bounded
        // in count; what is asserted is the state, not how soon.
        service.control().send(Control::Reset).unwrap();
        let mut after_reset = None;
        for _ in 0..200 {
            let st = service.status.lock().unwrap().clone();
            if st.run.resets == 1 {
                after_reset = Some(st.clocks[1].clone());
                break;
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
        sink.close(Duration::from_secs(5)).await.unwrap();
        service.stop();
        service.wait().await;
        watch.close().await.unwrap();
        server.shutdown().await;

        let mocap: Vec<&Prediction> = answers
            .iter()
            .filter(|p| p.source == AnswerSource::Mocap)
            .collect();
        // Every trial ends once: a final or a skip with its reason.
        for k in 0..TRIALS.len() as i32 {
            let ends = mocap
                .iter()
                .filter(|p| p.trial == k && matches!(p.stage, Stage::Final | Stage::Skipped))
                .count();
            assert_eq!(ends, 1, "{prefix}: trial {k}: {mocap:?}");
        }
        let mut finals: Vec<Prediction> = mocap
            .iter()
            .filter(|p| p.stage == Stage::Final)
            .map(|p| {
                let mut p = (*p).clone();
                for t in [
                    &mut p.key_press,
                    &mut p.transport_start,
                    &mut p.transport_end,
                ] {
                    *t -= base;
                }
                p
            })
            .collect();
        finals.sort_by_key(|p| p.trial);
        let skipped = mocap.iter().filter(|p| p.stage == Stage::Skipped).count();
        Outcome {
            finals,
            skipped,
            status,
            after_reset: after_reset.expect("the reset reached the run watch"),
        }
    })
}

fn session(dir: &Path) -> PathBuf {
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(&TRIALS),
        camera: None,
        ..SynthConfig::standard(11)
    };
    synth::synthesize(&cfg, dir).expect("synthesise");
    let subject = synth::subject_dir(dir, 1);
    SessionFile::read(&subject).expect("read the session");
    subject
}

/// The answers of `run` are those of `base` within `tolerance_s` on every time and 0.1 on the
/// probabilities, trial by trial.
fn same_answers(base: &Outcome, run: &Outcome, tolerance_s: f64) {
    assert_eq!(
        base.finals.iter().map(|p| p.trial).collect::<Vec<_>>(),
        run.finals.iter().map(|p| p.trial).collect::<Vec<_>>(),
        "the same trials answered"
    );
    for (b, r) in base.finals.iter().zip(&run.finals) {
        let dt = |x: f64, y: f64| (x - y).abs();
        let worst = [
            dt(b.key_press, r.key_press),
            dt(b.transport_start, r.transport_start),
            dt(b.transport_end, r.transport_end),
        ]
        .into_iter()
        .fold(0.0, f64::max);
        eprintln!(
            "trial {}: times within {:.1} ms, p_careful {:.3} vs {:.3}",
            b.trial,
            worst * 1e3,
            b.p_careful,
            r.p_careful
        );
        assert!(worst <= tolerance_s, "trial {}: {b:?} vs {r:?}", b.trial);
        assert!((b.p_careful - r.p_careful).abs() <= 0.1, "{b:?} vs {r:?}");
        assert_eq!(b.careful, r.careful, "{b:?} vs {r:?}");
    }
}

#[test]
fn a_mocap_clock_250_ms_ahead_is_warned_once_and_corrected_under_auto() {
    log();
    let dir = tempfile::tempdir().unwrap();
    let subject = session(dir.path());
    let base = play(&subject, "/clk0", AlignClock::Auto, 0.0);
    assert_eq!(base.status.clocks[1].state, ClockState::Synchronised);
    assert!(base.finals.len() >= 2, "{} finals", base.finals.len());

    let ahead = play(&subject, "/clk250", AlignClock::Auto, 0.25);
    let c = &ahead.status.clocks[1];
    assert_eq!(
        (c.state, c.timed),
        (ClockState::Offset, Timed::Corrected),
        "{c:?}"
    );
    // Our clock behind the sender's by 250 ms, plus the smallest loopback delay.
    let e = c.estimate.unwrap();
    assert!((e.offset_s + 0.25).abs() < 0.005, "{e:?}");
    assert!(e.uncertainty_s < 0.005, "{e:?}");
    // The key presses, on this host's clock, are left alone.
    assert_eq!(ahead.status.clocks[0].state, ClockState::Synchronised);
    assert_eq!(ahead.status.clocks[0].timed, Timed::Envelope);
    // Warned once, naming the stream, the sender and its host, and what to do.
    let warned = log_lines(&[
        "WARN",
        "/clk250/mocap:i: the clock of /clk250-src/mocap on 127.0.0.1",
    ]);
    assert_eq!(warned.len(), 1, "{warned:?}");
    assert!(warned[0].contains("--align-clock auto"), "{warned:?}");
    // Corrected, the trials are cut and answered as without the offset (the correction is off
    // by the difference of the two runs' smallest loopback delays, under a millisecond; a
    // 10 ms MoCap frame either way is allowed for a detector decision on the other frame).
    same_answers(&base, &ahead, 0.025);
    assert_eq!(ahead.skipped, base.skipped);

    // By default (`off`) the same source is warned about but not corrected: its frames are
    // placed 250 ms late against the key presses, and the transports it reports are 250 ms off
    // those of the run without the offset (what the comparison above would have caught).
    let off = play(&subject, "/clk250off", AlignClock::Off, 0.25);
    let c = &off.status.clocks[1];
    assert_eq!(
        (c.state, c.timed),
        (ClockState::Offset, Timed::Envelope),
        "{c:?}"
    );
    let warned = log_lines(&["WARN", "/clk250off/mocap:i: the clock of"]);
    assert_eq!(warned.len(), 1, "{warned:?}");
    assert!(
        warned[0].contains("run with --align-clock auto"),
        "{warned:?}"
    );
    let mut compared = 0;
    for o in &off.finals {
        let Some(b) = base.finals.iter().find(|b| b.trial == o.trial) else {
            continue;
        };
        let shift = o.transport_start - b.transport_start;
        eprintln!(
            "trial {}: uncorrected, the transport starts {shift:+.3} s off",
            o.trial
        );
        assert!((shift - 0.25).abs() < 0.025, "{o:?} vs {b:?}");
        compared += 1;
    }
    assert!(compared >= 1, "no trial answered in both runs");
}

#[test]
fn a_mocap_clock_3_h_ahead_is_unsynchronised_and_aligned_by_arrival() {
    log();
    let dir = tempfile::tempdir().unwrap();
    let subject = session(dir.path());
    let run = play(&subject, "/clk3h", AlignClock::Auto, 3.0 * 3600.0);
    let c = &run.status.clocks[1];
    assert_eq!(
        (c.state, c.timed),
        (ClockState::Unsynchronised, Timed::Arrival),
        "{c:?}"
    );
    assert!(
        (c.estimate.unwrap().offset_s + 3.0 * 3600.0).abs() < 0.01,
        "{c:?}"
    );
    let lines = careful::service::rpc::status_lines(&run.status, now());
    assert!(
        lines.iter().any(|l| l.contains("/clk3h/mocap:i")
            && l.contains("unsynchronised")
            && l.contains("aligned by arrival")),
        "{lines:?}"
    );
    let warned = log_lines(&[
        "WARN",
        "/clk3h/mocap:i: the clock of /clk3h-src/mocap on 127.0.0.1",
    ]);
    assert_eq!(warned.len(), 1, "{warned:?}");
    assert!(warned[0].contains("unsynchronised") && warned[0].contains("by their arrival"));
    // Until told otherwise: after `reset` the clock is learnt again, nothing remembered.
    assert_eq!(run.after_reset, ClockStatus::default());
    // Aligned by arrival, the trials are still answered (the key presses are on this host's
    // clock, so arrival is the right time base for the frames, to a loopback delay).
    assert!(run.finals.len() >= 2, "{} finals", run.finals.len());
    for p in &run.finals {
        let reach = p.transport_start - p.key_press;
        assert!(
            (0.3..4.0).contains(&reach),
            "press to transport {reach} s: {p:?}"
        );
    }
}

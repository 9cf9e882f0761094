//! `careful plot` as a user runs it (the binary), checked on what it drew, read back from the
//! SVG (texts, lines and marks by colour, times against the axis' own tick labels) and the PNG
//! (decoded by OpenCV), never against a file the plot code wrote before.
//!
//! - `plot trial` on `tests/data/plot/synthetic_trial.csv` (written by
//!   `scripts/make_segment_vectors.py`: minimum-jerk bumps whose transport starts 2.0 s after
//!   the first sample and lasts 1.3 s, so its 5 % bounds are known in closed form);
//! - `plot answers` on a real recording: a synthetic session (MoCap, camera, key presses)
//!   replayed through loopback ports into the service (in-process, the shipped models through
//!   ONNX Runtime, DIS flow), its `/careful/prediction:o` recorded by the recorder of
//!   `careful record`; the recording is decoded here too and the plot must show exactly it.

use careful::experiment::ports::{self, ServicePort, DEFAULT_PREFIX};
use careful::experiment::protocol::Protocol;
use careful::flow::FlowMethod;
use careful::infer::Models;
use careful::pipeline::CameraParams;
use careful::service::answers::{AnswerSource, Stage};
use careful::service::engine::ModelEngine;
use careful::service::serve::{ServeConfig, Service};
use careful::service::wire::{self, Prediction};
use careful::session::dumper::{DumpFolder, DumpType, Payload};
use careful::session::format::SessionFile;
use careful::session::record::{RecordOptions, Recorder};
use careful::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use careful::synth::{self, SynthConfig};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;

use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::carrier::Carrier;

use crate::common;
use common::svg::{self, Drawing};

/// The plots' colours, as the module docs of `careful::plot` name them.
const MOCAP: [u8; 3] = [31, 90, 180];
const FLOW: [u8; 3] = [214, 95, 20];
const FUSED: [u8; 3] = [44, 140, 60];
const TRUTH: [u8; 3] = [64, 64, 64];

fn careful(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(args)
        .output()
        .expect("run careful");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "careful {args:?} failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// `a .. b s` numbers after `key` in a printed line.
fn bounds_after(line: &str, key: &str) -> (f64, f64) {
    let rest = &line[line.find(key).unwrap_or_else(|| panic!("{key} in {line}")) + key.len()..];
    let mut it = rest.split_whitespace();
    let a: f64 = it.next().unwrap().parse().unwrap();
    assert_eq!(it.next(), Some(".."));
    let b: f64 = it.next().unwrap().parse().unwrap();
    (a, b)
}

fn close(got: &[f64], want: &[f64], tol: f64) -> bool {
    got.len() == want.len() && got.iter().zip(want).all(|(g, w)| (g - w).abs() <= tol)
}

#[test]
fn plot_trial_draws_the_known_transport_on_its_time_axis() {
    let dir = tempfile::tempdir().unwrap();
    let csv = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/plot/synthetic_trial.csv");
    let out = dir.path().join("trial.svg");
    let printed = careful(&[
        "plot",
        "trial",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    // 16 τ² (1 − τ)² = 0.05 at τ = 0.0594: the bounds 0.0773 s inside the bump's 2.0 .. 3.3 s.
    let tau = (1.0 - (1.0 - 4.0 * (0.05f64 / 16.0).sqrt()).sqrt()) / 2.0;
    let truth = [2.0 + 1.3 * tau, 3.3 - 1.3 * tau];
    let line = |src: &str| {
        printed
            .lines()
            .find(|l| l.starts_with(&format!("{src}: transport ")))
            .unwrap_or_else(|| panic!("{src} line in {printed}"))
    };
    let mocap = bounds_after(line("mocap"), "transport ");
    let flow = bounds_after(line("flow"), "transport ");
    assert!(
        close(&[mocap.0, mocap.1], &truth, 0.02),
        "{mocap:?} vs {truth:?}"
    );
    assert!(
        close(&[flow.0, flow.1], &truth, 0.06),
        "{flow:?} vs {truth:?}"
    );
    assert!(
        printed.contains(&format!("wrote {}", out.display())),
        "{printed}"
    );

    let d = svg::parse(&std::fs::read_to_string(&out).unwrap());
    assert_eq!((d.width, d.height), (1000.0, 480.0));
    let all = (0.0, d.width);
    let x = d.x_axis(all);
    // The axis counts from the first sample: 0 is left of the 2 s tick by two seconds' worth.
    let m = d.verticals(&svg::hex(MOCAP), all);
    assert!(
        close(&m, &[x.px(truth[0]), x.px(truth[1])], 0.02 * x.scale + 1.5),
        "MoCap bounds at {m:?}, the truth at {:?}",
        truth.map(|t| x.px(t))
    );
    // Flow's dashed bounds, and its level line's dashes (horizontal, not counted here).
    let f = d.verticals(&svg::hex(FLOW), all);
    assert!(
        close(&f, &[x.px(flow.0), x.px(flow.1)], 1.5),
        "flow bounds at {f:?}, printed {flow:?}"
    );
    let texts = d.texts();
    for want in ["reach", "transport", "depart", "synthetic_trial.csv"] {
        assert!(texts.contains(&want), "{want} in {texts:?}");
    }
}

#[test]
fn without_a_font_the_error_says_how_to_install_one() {
    let dir = tempfile::tempdir().unwrap();
    let csv = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/plot/synthetic_trial.csv");
    let not_a_font = dir.path().join("font.ttf");
    std::fs::write(&not_a_font, "not a font").unwrap();
    for (font, want) in [
        (
            dir.path().join("missing.ttf"),
            "install Debian's fonts-dejavu-core",
        ),
        (not_a_font, "is not a TrueType or OpenType font"),
    ] {
        let out = dir.path().join("t.svg");
        let run = Command::new(env!("CARGO_BIN_EXE_careful"))
            .args(["plot", "trial", csv.to_str().unwrap(), "--out"])
            .arg(&out)
            .env("CAREFUL_PLOT_FONT", &font)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && err.contains(want), "{err}");
        assert!(
            err.contains(font.to_str().unwrap()),
            "names the file: {err}"
        );
        assert!(!out.exists());
    }
}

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

/// Replays `subject` into the service and records its prediction port into `rec`.
async fn record_answers(subject: &Path, rec: &Path) {
    let server = NameServer::bind("127.0.0.1:0").await.unwrap();
    let addr = server.local_addr();
    let names = NameClient::new(addr.ip().to_string(), addr.port());
    let models = Models::load_for(&models_dir(), FlowMethod::Dis).expect("the shipped models");
    let service = Service::start(
        ServeConfig {
            camera: CameraParams::with_flow(FlowMethod::Dis),
            ..ServeConfig::default()
        },
        names.clone(),
        Box::new(ModelEngine::new(models)),
        wire::encoder(),
        Some(careful::service::rpc::hook()),
    )
    .await
    .expect("the service starts");
    let prediction = ServicePort::Prediction.name(DEFAULT_PREFIX);
    let mut ropts = RecordOptions::new(rec, vec![prediction.clone()]);
    ropts.input_bound = 4096;
    let recorder = Recorder::start(&names, ropts).await.unwrap();
    let streams = StreamSource::discover(subject).unwrap();
    let sources: Vec<String> = streams.iter().map(|s| s.port.clone()).collect();
    let sink = PortSink::open(&sources, &names, fifo()).await.unwrap();
    for (port, name) in sink.ports().iter().zip(&sources) {
        let to = match name.as_str() {
            ports::MOCAP_PORT => ServicePort::Mocap,
            ports::CAMERA_PORT => ServicePort::Camera,
            ports::KEYS_PORT => ServicePort::Keys,
            other => panic!("no service port for {other}"),
        };
        yarp::remote::connect(
            &names,
            port.name(),
            &to.name(DEFAULT_PREFIX),
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();
    }
    assert!(sink.wait_for_readers(Duration::from_secs(10)).await);
    let speed = 2.0;
    let opts = ReplayOptions {
        pace: Pace::Clock { speed },
        ..ReplayOptions::default()
    };
    play(
        Schedule::new(&streams, speed).unwrap(),
        &streams,
        &sink,
        &opts,
    )
    .await
    .expect("replay");
    // The last trial's answers come once the stream's end is seen: wait for 4 s without a new
    // one (at most a minute).
    let deadline = Instant::now() + Duration::from_secs(60);
    let (mut seen, mut since) = (recorder.counters().total_written(), Instant::now());
    while since.elapsed() < Duration::from_secs(4) && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let now = recorder.counters().total_written();
        if now != seen {
            (seen, since) = (now, Instant::now());
        }
    }
    let report = recorder.stop().await.unwrap();
    assert!(report.error.is_none(), "{:?}", report.error);
    sink.close(Duration::from_secs(5)).await.unwrap();
    service.stop();
    service.wait().await;
    server.shutdown().await;
}

/// The recording decoded here, independently of the plot: every Prediction in file order.
fn recorded(rec: &Path) -> Vec<Prediction> {
    let streams = StreamSource::discover(rec).unwrap();
    assert_eq!(streams.len(), 1, "one stream recorded");
    assert_eq!(
        streams[0].port,
        ServicePort::Prediction.name(DEFAULT_PREFIX)
    );
    DumpFolder::read(&streams[0].dir)
        .unwrap()
        .entries
        .iter()
        .map(|e| match &e.payload {
            Payload::Bottle(b) => Prediction::from_bottle(b).unwrap(),
            Payload::Image { .. } => panic!("an image on the prediction port"),
        })
        .collect()
}

/// What one panel must show of one source: its final and early marks, its partials' points.
fn check_source(
    d: &Drawing,
    panel: (f64, f64),
    answers: &[&Prediction],
    source: (AnswerSource, [u8; 3]),
    p: fn(&Prediction) -> f64,
    origin: f64,
) -> usize {
    let (x, y) = (d.x_axis(panel), d.y_axis(panel));
    let colour = svg::hex(source.1);
    let of = |stage: Stage| -> Vec<(f64, f64)> {
        answers
            .iter()
            .filter(|a| a.source == source.0 && a.stage == stage)
            .filter(|a| (0.0..=1.0).contains(&p(a)) && a.last_sample >= 0.0)
            .map(|a| (x.px(a.last_sample - origin), y.px(p(a))))
            .collect()
    };
    let inside = |px: f64| px >= panel.0 && px < panel.1;
    let circles: Vec<(f64, f64)> = d
        .circles
        .iter()
        .filter(|(c, at)| *c == colour && inside(at.0))
        .map(|(_, at)| *at)
        .collect();
    let finals = of(Stage::Final);
    assert_eq!(circles.len(), finals.len(), "{:?} finals", source.0);
    for (want, got) in finals.iter().zip(&circles) {
        assert!(
            (want.0 - got.0).abs() <= 2.0 && (want.1 - got.1).abs() <= 2.0,
            "{:?} final drawn at {got:?}, recorded at {want:?}",
            source.0
        );
    }
    let triangles = d
        .polygons
        .iter()
        .filter(|(c, pts)| *c == colour && inside(pts[0].0))
        .count();
    assert_eq!(triangles, of(Stage::Early).len(), "{:?} early", source.0);
    let partials = of(Stage::Partial);
    let lines: Vec<&Vec<(f64, f64)>> = d
        .polylines
        .iter()
        .filter(|(c, pts)| *c == colour && pts.len() > 2 && inside(pts[0].0))
        .map(|(_, pts)| pts)
        .collect();
    if partials.len() > 2 {
        assert_eq!(lines.len(), 1, "{:?}: one line of partials", source.0);
        assert_eq!(lines[0].len(), partials.len());
        for (want, got) in partials.iter().zip(lines[0]) {
            assert!((want.0 - got.0).abs() <= 2.0 && (want.1 - got.1).abs() <= 2.0);
        }
    }
    finals.len() + triangles
}

#[test]
fn plot_answers_shows_exactly_what_the_service_published() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(&[17, 18]),
        camera: Some(DumpType::Image),
        ..SynthConfig::standard(11)
    };
    synth::synthesize(&cfg, dir.path()).unwrap();
    let subject = synth::subject_dir(dir.path(), 1);
    let session = SessionFile::read(&subject).unwrap();
    let rec = dir.path().join("rec");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(record_answers(&subject, &rec));
    let answers = recorded(&rec);
    // The trial to look at: the first with a MoCap final (the service's count of presses k is
    // the session's k-th trial: one press each).
    let (k, entry) = session
        .trials
        .iter()
        .enumerate()
        .find(|(k, _)| {
            answers.iter().any(|a| {
                a.trial == *k as i32 && a.source == AnswerSource::Mocap && a.stage == Stage::Final
            })
        })
        .expect("a MoCap final in some trial");
    let truth = entry.truth.expect("a synthetic session has its truth");
    let mine: Vec<&Prediction> = answers.iter().filter(|a| a.trial == k as i32).collect();
    let origin = mine
        .iter()
        .map(|a| a.key_press)
        .find(|&t| t >= 0.0)
        .unwrap();
    assert!(
        (origin - truth.key_press).abs() < 0.05,
        "the replay keeps the stamps"
    );

    let out = dir.path().join("answers.svg");
    let n = entry.trial.to_string();
    let printed = careful(&[
        "plot",
        "answers",
        rec.to_str().unwrap(),
        "--session",
        subject.to_str().unwrap(),
        "--trial",
        &n,
        "--out",
        out.to_str().unwrap(),
    ]);
    let want = (
        truth.transport_start_5pc - origin,
        truth.transport_end_5pc - origin,
    );
    check_printed(&printed, &format!("trial {n}"), &mine, want);
    let marks = check_svg(&out, &mine, origin, want);
    eprintln!(
        "trial {n}: {} answers recorded, {marks} marks checked, true transport {want:?} s",
        mine.len()
    );

    // Every trial as a grid, to PNG at the asked size.
    let png = dir.path().join("grid.png");
    let printed = careful(&[
        "plot",
        "answers",
        rec.to_str().unwrap(),
        "--session",
        subject.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
        "--size",
        "900x760",
    ]);
    for t in &session.trials {
        assert!(
            printed.contains(&format!("trial {} ", t.trial)),
            "{printed}"
        );
    }
    check_png(&png, (900, 760));

    check_bad_line(&rec);
}

/// What `plot answers` printed for trial `name`: the session's true transport, each source's
/// final as recorded.
fn check_printed(printed: &str, name: &str, mine: &[&Prediction], want: (f64, f64)) {
    let truth_line = printed
        .lines()
        .find(|l| l.starts_with(&format!("{name} truth: ")))
        .unwrap_or_else(|| panic!("a truth line in {printed}"));
    let got = bounds_after(truth_line, "transport ");
    assert!(
        close(&[got.0, got.1], &[want.0, want.1], 0.0006),
        "{got:?} vs {want:?}"
    );
    for (s, word) in [
        (AnswerSource::Mocap, "mocap"),
        (AnswerSource::Flow, "flow"),
        (AnswerSource::Fused, "fused"),
    ] {
        let Some(f) = mine
            .iter()
            .rev()
            .find(|a| a.source == s && a.stage == Stage::Final)
        else {
            continue;
        };
        let line = printed
            .lines()
            .find(|l| l.starts_with(&format!("{name} {word}: ")))
            .unwrap_or_else(|| panic!("a {word} line in {printed}"));
        let p = |x: f64| {
            if x >= 0.0 {
                format!("{x:.3}")
            } else {
                "-".into()
            }
        };
        assert!(
            line.contains(&format!(
                "final P(careful) {} P(heavy) {}",
                p(f.p_careful),
                p(f.p_heavy)
            )),
            "{line} vs {f:?}"
        );
    }
}

/// The SVG of one trial: per panel (P(careful) left, P(heavy) right) the true bounds at the
/// session's times, each source's marks and partials, MoCap's online bounds at its final's;
/// one mark per early and final answer and task. Returns the marks counted.
fn check_svg(out: &Path, mine: &[&Prediction], origin: f64, want: (f64, f64)) -> usize {
    let d = svg::parse(&std::fs::read_to_string(out).unwrap());
    let half = d.width / 2.0;
    let mut marks = 0;
    for (panel, p) in [
        (
            (0.0, half),
            (|a: &Prediction| a.p_careful) as fn(&Prediction) -> f64,
        ),
        ((half, d.width), |a: &Prediction| a.p_heavy),
    ] {
        let x = d.x_axis(panel);
        let t = d.verticals(&svg::hex(TRUTH), panel);
        assert!(
            close(&t, &[x.px(want.0), x.px(want.1)], 1.5),
            "true bounds drawn at {t:?}, the session's at {:?}",
            [x.px(want.0), x.px(want.1)]
        );
        for (s, c) in [
            (AnswerSource::Mocap, MOCAP),
            (AnswerSource::Flow, FLOW),
            (AnswerSource::Fused, FUSED),
        ] {
            marks += check_source(&d, panel, mine, (s, c), p, origin);
        }
        // MoCap's online bounds: its final's, dashed, in its colour.
        let f = mine
            .iter()
            .find(|a| a.source == AnswerSource::Mocap && a.stage == Stage::Final)
            .unwrap();
        let online = d.verticals(&svg::hex(MOCAP), panel);
        let want_online = [f.transport_start - origin, f.transport_end - origin].map(|t| x.px(t));
        assert!(
            close(&online, &want_online, 1.5),
            "{online:?} vs {want_online:?}"
        );
    }
    let expected = mine
        .iter()
        .filter(|a| matches!(a.stage, Stage::Early | Stage::Final))
        .map(|a| usize::from(a.p_careful >= 0.0) + usize::from(a.p_heavy >= 0.0))
        .sum::<usize>();
    assert_eq!(
        marks, expected,
        "one mark per early and final answer and task"
    );
    marks
}

/// A recorded line made bad: the error names the file, the line and the field.
fn check_bad_line(rec: &Path) {
    let folder = &StreamSource::discover(rec).unwrap()[0].dir;
    let data = folder.join("data.log");
    let text = std::fs::read_to_string(&data).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let bad = lines.len() / 2;
    // Field 5 of the Bottle (p_careful) after the line's sequence number and two stamps.
    let mut fields: Vec<String> = lines[bad].split(' ').map(str::to_string).collect();
    fields[3 + 4] = "\"high\"".into();
    lines[bad] = fields.join(" ");
    std::fs::write(&data, lines.join("\n") + "\n").unwrap();
    let svg = rec.join("never.svg");
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["plot", "answers", rec.to_str().unwrap(), "--out"])
        .arg(&svg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "data.log line {}: Prediction field 4 `p_careful`",
            bad + 1
        )),
        "{err}"
    );
    assert!(!svg.exists(), "nothing drawn from a bad recording");
}

/// The PNG decodes at `size`, is not blank, and shows the sources' and the truth's colours.
fn check_png(png: &Path, size: (i32, i32)) {
    use opencv::prelude::*;
    let img =
        opencv::imgcodecs::imread(png.to_str().unwrap(), opencv::imgcodecs::IMREAD_COLOR).unwrap();
    assert_eq!((img.cols(), img.rows()), size);
    let bytes = img.data_bytes().unwrap();
    let count = |c: [u8; 3]| {
        bytes
            .chunks_exact(3)
            .filter(|p| [p[2], p[1], p[0]] == c)
            .count()
    };
    let pixels = (size.0 * size.1) as usize;
    let white = count([255, 255, 255]);
    assert!(
        white < pixels * 97 / 100,
        "{white} of {pixels} pixels white"
    );
    assert!(white > pixels / 2, "mostly page: {white} of {pixels}");
    assert!(count(MOCAP) > 200, "MoCap's lines and marks");
    assert!(count(TRUTH) > 100, "the true bounds");
}

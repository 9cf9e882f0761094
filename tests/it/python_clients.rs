//! The Python examples (`examples/python/`) with YARP's own bindings (the pip `yarp-middleware`
//! build of `scripts/setup.sh --yarp`) against the `careful serve` binary during a replay: the
//! embedded name server on loopback, a synthetic session (MoCap, camera, key presses) replayed
//! through real ports, and what the scripts printed checked against the Predictions read on our
//! own port at the same time, answer by answer.
//!
//! - `read_predictions.py` (the repository's thrift file) prints every answer: the same count,
//!   order, trials, sources and stages by their thrift names, probabilities and times to the
//!   printed precision, envelopes; Ctrl-C ends it with status 0 and unregisters its port.
//! - `read_predictions.py --stage final --count 2` with a thrift file whose `p_careful` is renamed
//!   prints the first two finals under the new name, then exits by itself.
//! - `read_predictions.py` with a thrift file that has one field more fails with status 1, naming
//!   the file, the field and the counts.
//! - `ask_status.py status models help` prints what our own rpc client reads from `/careful/rpc`;
//!   a port that is not there, and a real `yarp rpcserver` that never replies, fail clearly.
//! - `examples/python/tests/` (the thrift parser, the decoding and its errors) pass.
//!
//! Skipped, with a line saying so, when real YARP (and its Python bindings) is not installed.

use crate::common;

use careful::experiment::ports::{self, ServicePort, DEFAULT_PREFIX};
use careful::experiment::protocol::Protocol;
use careful::service::answers::{AnswerSource, Stage};
use careful::service::wire::{self, Prediction};
use careful::session::dumper::DumpType;
use careful::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use careful::synth::{self, SynthConfig};
use common::real_yarp::{free_port_block, kill_group, require_yarp, wait_for_port, YarpWorld};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp::port::{InputPolicy, PortOptions};
use yarp::rpc::RpcClient;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;
use yarp_proto::stamp::Stamp;

/// Generous bound for anything the test waits on, so that a bug fails instead of hanging.
const BOUND: Duration = Duration::from_secs(60);

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo("models"))
}

fn fifo() -> PortOptions {
    PortOptions {
        reader_queue: 4096,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    }
}

/// The YARP venv's python, if it imports `yarp`; else prints SKIPPED with the reason.
fn yarp_python(test: &str) -> Option<(PathBuf, PathBuf)> {
    let bin = require_yarp(test)?;
    let python = bin.join("python");
    let ok = Command::new(&python)
        .args(["-c", "import yarp"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        eprintln!("SKIPPED {test}: {} cannot import yarp", python.display());
        println!("SKIPPED {test}: YARP's Python bindings not available");
        return None;
    }
    Some((bin, python))
}

/// A child process in its own group whose stdout and stderr lines are collected on threads;
/// killed (with its group) on drop.
struct Proc {
    child: Child,
    out: Arc<Mutex<Vec<String>>>,
    err: Arc<Mutex<Vec<String>>>,
}

fn collect(from: impl std::io::Read + Send + 'static) -> Arc<Mutex<Vec<String>>> {
    let lines = Arc::new(Mutex::new(Vec::new()));
    let to = lines.clone();
    std::thread::spawn(move || {
        for l in BufReader::new(from).lines() {
            let Ok(l) = l else { break };
            to.lock().unwrap().push(l);
        }
    });
    lines
}

impl Proc {
    fn spawn(mut cmd: Command) -> Proc {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}"));
        let out = collect(child.stdout.take().unwrap());
        let err = collect(child.stderr.take().unwrap());
        Proc { child, out, err }
    }

    fn out(&self) -> Vec<String> {
        self.out.lock().unwrap().clone()
    }

    fn err(&self) -> String {
        self.err.lock().unwrap().join("\n")
    }

    /// Waits (bounded) until `pred` holds of the stdout lines so far.
    fn wait_out(&self, what: &str, pred: impl Fn(&[String]) -> bool) {
        let deadline = Instant::now() + BOUND;
        while !pred(&self.out()) {
            assert!(
                Instant::now() < deadline,
                "{what}: not within {BOUND:?}; stdout {:?}\nstderr {}",
                self.out(),
                self.err()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits (bounded) until a stderr line contains `text`.
    fn wait_err(&mut self, text: &str) {
        let deadline = Instant::now() + BOUND;
        while !self.err().contains(text) {
            if let Some(s) = self.child.try_wait().unwrap() {
                panic!("exited ({s}) before printing {text:?}:\n{}", self.err());
            }
            assert!(
                Instant::now() < deadline,
                "no {text:?} on stderr:\n{}",
                self.err()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits (bounded) for the exit; the lines are complete once the pipes are drained.
    fn exit(&mut self) -> ExitStatus {
        let deadline = Instant::now() + BOUND;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                Instant::now() < deadline,
                "still running after {BOUND:?}:\n{}",
                self.err()
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        // The collector threads end at EOF, a moment after the exit.
        std::thread::sleep(Duration::from_millis(200));
        status
    }

    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            kill_group(&mut self.child);
        }
    }
}

/// A command running one of the examples with the YARP venv's python in `world`.
fn script(world: &YarpWorld, name: &str, args: &[&str]) -> Command {
    let mut c = world.command("python");
    c.arg(repo("examples/python").join(name)).args(args);
    c
}

/// `careful serve` (the binary, DIS flow) on the world's name server, once its ports answer.
fn start_service(world: &YarpWorld, ns: &NameServerHandle) -> Proc {
    let mut c = Command::new(env!("CARGO_BIN_EXE_careful"));
    c.args(["serve", "--flow", "dis", "--first-trial", "17", "--models"])
        .arg(models_dir())
        .env("YARP_CONFIG_HOME", world.conf_dir())
        .env_remove("YARP_NAMESPACE")
        .env("RUST_LOG", "warn");
    std::os::unix::process::CommandExt::process_group(&mut c, 0);
    let mut service = Proc::spawn(c);
    let deadline = Instant::now() + BOUND;
    for p in ServicePort::ALL {
        let name = p.name(DEFAULT_PREFIX);
        let reg = loop {
            if let Some(r) = ns.lookup(&name) {
                break r;
            }
            if let Some(s) = service.child.try_wait().unwrap() {
                panic!("careful serve exited ({s}):\n{}", service.err());
            }
            assert!(
                Instant::now() < deadline,
                "careful serve never registered {name}:\n{}",
                service.err()
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        wait_for_port(reg.port, BOUND);
    }
    service
}

/// A synthetic session of subject 1, protocol trials 17–19, with the camera.
fn session(dir: &Path) -> PathBuf {
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(&[17, 18, 19]),
        camera: Some(DumpType::Image),
        ..SynthConfig::standard(11)
    };
    synth::synthesize(&cfg, dir).expect("synthesise");
    synth::subject_dir(dir, 1)
}

/// Replays `subject` into the service's inputs at twice its speed while reading the answers on
/// `watch`, until the replay is over and 4 s pass without one.
async fn replay_and_read(
    names: &NameClient,
    subject: &Path,
    watch: &InputPort,
) -> Vec<(Prediction, Option<Stamp>)> {
    let streams = StreamSource::discover(subject).unwrap();
    let sources: Vec<String> = streams
        .iter()
        .map(|s| s.info.source_port().expect("a source port").to_string())
        .collect();
    let sink = PortSink::open(&sources, names, fifo()).await.unwrap();
    for (port, source) in sink.ports().iter().zip(&sources) {
        let to = match source.as_str() {
            ports::MOCAP_PORT => ServicePort::Mocap,
            ports::CAMERA_PORT => ServicePort::Camera,
            ports::KEYS_PORT => ServicePort::Keys,
            other => panic!("no service port for {other}"),
        };
        yarp::remote::connect(
            names,
            port.name(),
            &to.name(DEFAULT_PREFIX),
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();
    }
    assert!(sink.wait_for_readers(Duration::from_secs(10)).await);
    let (tx, mut done) = tokio::sync::watch::channel(false);
    let player = async {
        let speed = 2.0;
        let opts = ReplayOptions {
            pace: Pace::Clock { speed },
            ..ReplayOptions::default()
        };
        let schedule = Schedule::new(&streams, speed).unwrap();
        play(schedule, &streams, &sink, &opts)
            .await
            .expect("replay");
        let _ = tx.send(true);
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
            let b = d.bottle().expect("a Bottle");
            out.push((Prediction::from_bottle(&b).expect("a Prediction"), d.stamp));
        }
        out
    };
    let ((), answers) = tokio::join!(player, reader);
    sink.close(Duration::from_secs(5)).await.unwrap();
    answers
}

/// One line of `read_predictions.py`: the envelope (count, time as printed) and the fields as
/// printed, in order.
#[derive(Debug)]
struct Printed {
    envelope: Option<(i32, String)>,
    fields: Vec<(String, String)>,
}

fn parse_printed(line: &str) -> Printed {
    let (env, rest) = line
        .split_once(" | ")
        .unwrap_or_else(|| panic!("no ` | ` after the envelope: {line}"));
    let envelope = (env != "envelope none").then(|| {
        let rest = env.strip_prefix("envelope count=").expect(line);
        let (count, time) = rest.split_once(" time=").expect(line);
        (count.parse().expect(line), time.to_string())
    });
    let mut fields = Vec::new();
    let mut s = rest.trim_start();
    while !s.is_empty() {
        let (key, after) = s.split_once('=').unwrap_or_else(|| panic!("{line}"));
        let end = if let Some(q) = after.strip_prefix('"') {
            // A JSON string: up to the first quote that no backslash escapes.
            let mut escaped = false;
            let close = q
                .char_indices()
                .find(|&(_, c)| {
                    let end = c == '"' && !escaped;
                    escaped = c == '\\' && !escaped;
                    end
                })
                .unwrap_or_else(|| panic!("unterminated string in {line}"))
                .0;
            close + 2
        } else {
            after.find(' ').unwrap_or(after.len())
        };
        fields.push((key.to_string(), after[..end].to_string()));
        s = after[end..].trim_start();
    }
    Printed { envelope, fields }
}

/// Whether `printed` (a decimal with some digits after the point) is `want` rounded to them.
fn near(printed: &str, want: f64) -> bool {
    let Ok(got) = printed.parse::<f64>() else {
        return false;
    };
    let decimals = printed.split_once('.').map_or(0, |(_, f)| f.len()) as i32;
    let tolerance = 0.5 * 10f64.powi(-decimals) + want.abs() * 4.0 * f64::EPSILON;
    (got - want).abs() <= tolerance
}

/// The thrift names of the enums (proto/careful.thrift), the test's oracle.
fn source_name(s: AnswerSource) -> &'static str {
    match s {
        AnswerSource::Mocap => "MOCAP",
        AnswerSource::Flow => "FLOW",
        AnswerSource::Fused => "FUSED",
    }
}

fn stage_name(s: Stage) -> &'static str {
    match s {
        Stage::Partial => "PARTIAL",
        Stage::Early => "EARLY",
        Stage::Final => "FINAL",
        Stage::Skipped => "SKIPPED",
    }
}

/// Whether the printed text of wire field `field` is that field of `p`; `None` for a field this
/// test does not know yet (its name and place are still checked against `wire::FIELDS`).
fn field_matches(field: &str, text: &str, p: &Prediction) -> Option<bool> {
    Some(match field {
        "trial" => text == p.trial.to_string(),
        "protocol_trial" => text == p.protocol_trial.to_string(),
        "source" => text == source_name(p.source),
        "stage" => text == stage_name(p.stage),
        "p_careful" => near(text, p.p_careful),
        "p_heavy" => near(text, p.p_heavy),
        "careful" => text == p.careful.to_string(),
        "heavy" => text == p.heavy.to_string(),
        "confidence" => near(text, p.confidence),
        "key_press" => near(text, p.key_press),
        "transport_start" => near(text, p.transport_start),
        "transport_end" => near(text, p.transport_end),
        "last_sample" => near(text, p.last_sample),
        "frames" => text == p.frames.to_string(),
        "latency_ms" => near(text, p.latency_ms),
        "inference_ms" => near(text, p.inference_ms),
        "reason" => serde_json::from_str::<String>(text).is_ok_and(|r| r == p.reason),
        _ => return None,
    })
}

/// Checks one printed line against the answer and envelope our port read; `names` are the
/// field names the script must print, in wire order.
fn check_line(line: &str, p: &Prediction, stamp: Option<Stamp>, names: &[&str]) {
    let printed = parse_printed(line);
    let keys: Vec<&str> = printed.fields.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys, names, "field names and order: {line}");
    for ((_, text), field) in printed.fields.iter().zip(wire::FIELDS) {
        if let Some(ok) = field_matches(field, text, p) {
            assert!(ok, "{field}={text} but our port read {p:?}\n  {line}");
        }
    }
    let stamp = stamp.expect("every answer has an envelope");
    let (count, time) = printed
        .envelope
        .unwrap_or_else(|| panic!("no envelope printed: {line}"));
    assert_eq!(count, stamp.count, "{line}");
    assert!(
        near(&time, stamp.time),
        "envelope {time} vs {stamp:?}: {line}"
    );
}

/// The repository's thrift file with `edit` applied to the body of `struct Prediction`.
fn thrift_variant(dir: &Path, file: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let text = std::fs::read_to_string(repo("proto/careful.thrift")).unwrap();
    let start = text.find("struct Prediction {").expect("struct Prediction") + 19;
    let end = start + text[start..].find("\n}").expect("the struct's end");
    let out = format!(
        "{}{}{}",
        &text[..start],
        edit(&text[start..end]),
        &text[end..]
    );
    let path = dir.join(file);
    std::fs::write(&path, out).unwrap();
    path
}

/// The lines of an rpc reply as `yarp rpc` shows them: the strings after `[many]`, a nested
/// list's items one each.
fn reply_lines(reply: &Bottle) -> Vec<String> {
    let text = |v: &Value| match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    };
    reply
        .iter()
        .skip(1)
        .flat_map(|v| match v {
            Value::List(b) => b.iter().map(text).collect(),
            other => vec![text(other)],
        })
        .collect()
}

/// `ask_status.py status models help`: each reply as our own rpc client reads it.
fn check_ask_status(
    world: &YarpWorld,
    rt: &tokio::runtime::Runtime,
    names: &NameClient,
    published: usize,
) {
    let mut ask = Proc::spawn(script(
        world,
        "ask_status.py",
        &["--name", "/test/py/rpc", "status", "models", "help"],
    ));
    let status = ask.exit();
    assert!(status.success(), "ask_status.py: {status}\n{}", ask.err());
    let out = ask.out();
    let mut sections: Vec<(String, Vec<String>)> = Vec::new();
    for l in out {
        match l.strip_prefix("> ") {
            Some(word) => sections.push((word.to_string(), Vec::new())),
            None => sections
                .last_mut()
                .unwrap_or_else(|| panic!("a line before the first `> COMMAND`: {l}"))
                .1
                .push(l),
        }
    }
    eprintln!("ask_status.py:\n{}", ask.out().join("\n"));
    let words: Vec<&str> = sections.iter().map(|(w, _)| w.as_str()).collect();
    assert_eq!(words, ["status", "models", "help"]);
    let ours: Vec<Vec<String>> = rt.block_on(async {
        let mut client = RpcClient::connect(
            names,
            &ServicePort::Rpc.name(DEFAULT_PREFIX),
            "/test/rpc",
            BOUND,
        )
        .await
        .unwrap();
        let mut replies = Vec::new();
        for w in ["status", "models", "help"] {
            let reply = client.call(&Bottle::parse_text(w)).await.unwrap();
            assert_eq!(
                reply.iter().next(),
                Some(&Value::Vocab(yarp_proto::bottle::Vocab::new("many")))
            );
            replies.push(reply_lines(&reply));
        }
        client.close().await.unwrap();
        replies
    });
    // The counters line ("trials …, answers published …") is still once the replay is over
    // (the run's age, rates and presence move with the clock).
    let counters = |lines: &[String]| -> String {
        lines
            .iter()
            .find(|l| l.starts_with("trials "))
            .cloned()
            .unwrap_or_else(|| panic!("no \"trials …\" line in {lines:?}"))
    };
    let first = &counters(&sections[0].1);
    assert_eq!(first, &counters(&ours[0]));
    assert!(
        first.contains(&format!("answers published {published},")),
        "{first}: we read {published} answers"
    );
    assert_eq!(sections[0].1.len(), ours[0].len(), "{:?}", sections[0].1);
    assert_eq!(sections[1].1, ours[1], "models");
    assert_eq!(sections[2].1, ours[2], "help");
    assert!(ours[1].len() >= 4 && ours[2].contains(&"status".to_string()));
}

/// The three `read_predictions.py` of the test, started and connected before the replay.
struct Readers {
    /// Every answer, the repository's thrift file, until Ctrl-C.
    all: Proc,
    /// `--stage final --count 2`, a thrift file with `p_careful` renamed.
    finals: Proc,
    /// A thrift file with a field more than the wire has.
    mismatch: Proc,
    grown: PathBuf,
}

fn start_readers(world: &YarpWorld, dir: &Path) -> Readers {
    let renamed = thrift_variant(dir, "renamed.thrift", |body| {
        assert!(body.contains("double p_careful;"), "{body}");
        body.replace("double p_careful;", "double p_careful_renamed;")
    });
    let grown = thrift_variant(dir, "grown.thrift", |body| {
        format!("{body}\n    99: i32 extra_field_for_the_test;")
    });
    let read = |args: &[&str]| Proc::spawn(script(world, "read_predictions.py", args));
    let mut r = Readers {
        all: read(&["--name", "/test/py/all:i"]),
        finals: read(&[
            "--name",
            "/test/py/finals:i",
            "--stage",
            "final",
            "--count",
            "2",
            "--thrift",
            renamed.to_str().unwrap(),
        ]),
        mismatch: read(&[
            "--name",
            "/test/py/grown:i",
            "--thrift",
            grown.to_str().unwrap(),
        ]),
        grown,
    };
    for p in [&mut r.all, &mut r.finals, &mut r.mismatch] {
        p.wait_err("read_predictions: reading /careful/prediction:o on /test/py/");
    }
    r
}

/// Every answer, in order, then Ctrl-C: status 0, and the port is gone from the name server.
fn check_every_answer(
    all: &mut Proc,
    ns: &NameServerHandle,
    answers: &[(Prediction, Option<Stamp>)],
) {
    all.wait_out("read_predictions.py printing every answer", |l| {
        l.len() >= answers.len()
    });
    all.signal("-INT");
    let status = all.exit();
    assert!(status.success(), "after Ctrl-C: {status}\n{}", all.err());
    assert!(
        ns.lookup("/test/py/all:i").is_none(),
        "its port is still registered"
    );
    let printed = all.out();
    assert_eq!(printed.len(), answers.len(), "{printed:?}");
    for (line, (p, stamp)) in printed.iter().zip(answers) {
        check_line(line, p, *stamp, &wire::FIELDS);
    }
    let is_final = |l: &&String| l.contains(" stage=FINAL ");
    let ours = answers
        .iter()
        .filter(|(p, _)| p.stage == Stage::Final)
        .count();
    assert_eq!(printed.iter().filter(is_final).count(), ours);
    // What it printed, for the record (nextest shows it with --no-capture).
    for l in [printed.first(), printed.iter().find(is_final)] {
        eprintln!("read_predictions.py: {}", l.unwrap());
    }
}

/// `--stage final --count 2`, the names from a thrift file where p_careful has another: the
/// first two finals, under the new name; then it exits by itself.
fn check_stage_and_count(finals: &mut Proc, ours_final: &[&(Prediction, Option<Stamp>)]) {
    let status = finals.exit();
    assert!(status.success(), "{status}\n{}", finals.err());
    let renamed: Vec<&str> = wire::FIELDS
        .iter()
        .map(|&f| {
            if f == "p_careful" {
                "p_careful_renamed"
            } else {
                f
            }
        })
        .collect();
    let printed = finals.out();
    assert_eq!(printed.len(), 2, "{printed:?}");
    for (line, (p, stamp)) in printed.iter().zip(ours_final) {
        check_line(line, p, *stamp, &renamed);
    }
}

/// One field more in the file than on the wire: a clear failure at the first answer.
fn check_mismatch(mismatch: &mut Proc, grown: &Path) {
    let status = mismatch.exit();
    assert_eq!(status.code(), Some(1), "{}", mismatch.err());
    assert!(mismatch.out().is_empty(), "{:?}", mismatch.out());
    let err = mismatch.err();
    let n = wire::FIELDS.len();
    for want in [
        grown.display().to_string(),
        format!("the Bottle has {n} values"),
        format!("{} fields", n + 1),
        "extra_field_for_the_test (i32)".to_string(),
    ] {
        assert!(err.contains(&want), "{want:?} not in:\n{err}");
    }
}

/// `ask_status.py` says what went wrong, with status 1: a port that is not there, and a real
/// `yarp rpcserver` that never replies (nobody types on its stdin) within `--timeout`.
fn check_ask_status_failures(world: &mut YarpWorld, ns: &NameServerHandle) {
    world.spawn("yarp", &["rpcserver", "/test/silent"]);
    let deadline = Instant::now() + BOUND;
    let reg = loop {
        if let Some(r) = ns.lookup("/test/silent") {
            break r;
        }
        assert!(Instant::now() < deadline, "yarp rpcserver never registered");
        std::thread::sleep(Duration::from_millis(50));
    };
    wait_for_port(reg.port, BOUND);
    for (remote, want) in [
        (
            "/test/nothing",
            "cannot connect /test/py/ask to /test/nothing: is careful serve running?",
        ),
        (
            "/test/silent",
            "no reply to `status` from /test/silent within 1 s",
        ),
    ] {
        let mut ask = Proc::spawn(script(
            world,
            "ask_status.py",
            &[
                "--name",
                "/test/py/ask",
                "--remote",
                remote,
                "--timeout",
                "1",
            ],
        ));
        let status = ask.exit();
        assert_eq!(status.code(), Some(1), "{remote}: {}", ask.err());
        assert!(ask.err().contains(want), "{remote}: {}", ask.err());
        assert!(ask.out().is_empty(), "{remote}: {:?}", ask.out());
    }
}

#[test]
fn python_examples_print_what_the_service_published() {
    let Some((bin, _python)) = yarp_python("python_examples_print_what_the_service_published")
    else {
        return;
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let port = free_port_block();
    let ns = rt
        .block_on(NameServer::bind(("127.0.0.1", port)))
        .expect("bind the name server");
    let names = NameClient::new("127.0.0.1", port);
    let mut world = YarpWorld::new(bin, port);
    let dir = tempfile::tempdir().unwrap();
    let subject = session(dir.path());
    let service = start_service(&world, &ns);
    let watch = rt.block_on(async {
        let watch = InputPort::open("/test/watch:i", &names, fifo())
            .await
            .unwrap();
        let from = ServicePort::Prediction.name(DEFAULT_PREFIX);
        yarp::remote::connect(&names, &from, watch.name(), Some(Carrier::Tcp))
            .await
            .unwrap();
        watch
    });
    let mut readers = start_readers(&world, dir.path());

    let answers = rt.block_on(replay_and_read(&names, &subject, &watch));
    let ours_final: Vec<&(Prediction, Option<Stamp>)> = answers
        .iter()
        .filter(|(p, _)| p.stage == Stage::Final)
        .collect();
    assert!(
        ours_final.len() >= 2,
        "{} finals: {answers:?}",
        ours_final.len()
    );
    let sources: std::collections::BTreeSet<&str> =
        answers.iter().map(|(p, _)| source_name(p.source)).collect();
    eprintln!(
        "{} answers, {} finals, sources {sources:?}",
        answers.len(),
        ours_final.len()
    );
    check_every_answer(&mut readers.all, &ns, &answers);
    check_stage_and_count(&mut readers.finals, &ours_final);
    check_mismatch(&mut readers.mismatch, &readers.grown);
    check_ask_status(&world, &rt, &names, answers.len());
    check_ask_status_failures(&mut world, &ns);

    drop((readers, service));
    rt.block_on(async {
        watch.close().await.unwrap();
        ns.shutdown().await;
    });
}

/// The examples' own unit tests (`examples/python/tests/`: the thrift parser, the Bottle
/// decoding and its errors, the options) with the YARP venv's python.
#[test]
fn the_examples_unit_tests_pass() {
    let Some((_, python)) = yarp_python("the_examples_unit_tests_pass") else {
        return;
    };
    let home = tempfile::tempdir().unwrap();
    let out = Command::new(python)
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(repo("examples/python/tests"))
        .env("YARP_CONFIG_HOME", home.path())
        .env_remove("YARP_NAMESPACE")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // Ran, and not zero tests (a discovery that finds nothing also succeeds).
    assert!(err.contains("\nOK"), "{err}");
    assert!(!err.contains("Ran 0 tests"), "{err}");
}

//! `proto/careful.thrift` against the C++ that real YARP 3.5's `yarpidl_thrift` generates from it:
//! the generated `Prediction::read` decodes every field of what `wire::encoder` publishes on our
//! `OutputPort` (binary tcp and the text carrier), the generated `CarefulService` client calls our
//! RPC port (`rpc::hook`), and the real `yarp rpc` and `yarp read` tools talk to the same ports.
//! Our own name server runs in-process; the C++ peer is `tests/cpp/thrift_peer.cpp`, built once
//! per change of its inputs under the target directory.
//!
//! Skipped, with a line saying so, when real YARP is not installed (`CAREFUL_YARP_BIN`).

use crate::common;

use careful::pipeline::SkipReason;
use careful::service::answers::{Answer, AnswerSource, SkipCause, Stage, Task};
use careful::service::rpc;
use careful::service::rpc::Control;
use careful::service::serve::Status;
use careful::service::wire::{self, Prediction};
use common::real_yarp::{
    close_stdin, free_port_block, require_yarp, send_line, wait_for_port, Lines, YarpWorld,
};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerConfig, NameServerHandle};
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;
use yarp_proto::stamp::Stamp;

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// The pip package's `yarp/include` and `yarp/lib` next to the binaries in `bin`.
fn yarp_dev(bin: &Path) -> Result<(PathBuf, PathBuf), String> {
    let lib = bin
        .parent()
        .ok_or("CAREFUL_YARP_BIN has no parent")?
        .join("lib");
    for py in std::fs::read_dir(&lib).map_err(|e| format!("{}: {e}", lib.display()))? {
        let yarp = py
            .map_err(|e| e.to_string())?
            .path()
            .join("site-packages/yarp");
        if yarp.join("include/yarp/os/Port.h").is_file() {
            return Ok((yarp.join("include"), yarp.join("lib")));
        }
    }
    Err(format!(
        "no site-packages/yarp/include/yarp/os/Port.h under {}",
        lib.display()
    ))
}

/// FNV-1a: names the build directory after its inputs, so a change rebuilds and a rerun does not.
fn fnv(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for p in parts {
        for &b in *p {
            h = (h ^ b as u64).wrapping_mul(0x100000001b3);
        }
        h = (h ^ 0xff).wrapping_mul(0x100000001b3);
    }
    h
}

fn run(cmd: &mut Command, what: &str) -> Result<(), String> {
    let out = cmd.output().map_err(|e| format!("{what}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{what} failed ({}):\n{}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}

/// Generates the C++ with the real `yarpidl_thrift` and compiles `thrift_peer` (once per run, and
/// only when the thrift file, the peer's source or the YARP install changed).
fn build_peer(bin: &Path) -> Result<PathBuf, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let thrift = root.join("proto/careful.thrift");
    let source = root.join("tests/cpp/thrift_peer.cpp");
    let (inc, lib) = yarp_dev(bin)?;
    let read = |p: &Path| std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()));
    let key = fnv(&[
        &read(&thrift)?,
        &read(&source)?,
        bin.as_os_str().as_encoded_bytes(),
    ]);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("thrift_cpp-{key:016x}"));
    let exe = dir.join("thrift_peer");
    if exe.is_file() {
        return Ok(exe);
    }
    let gen = dir.join("gen");
    std::fs::create_dir_all(&gen).map_err(|e| e.to_string())?;
    run(
        Command::new(bin.join("yarpidl_thrift"))
            .args(["--gen", "yarp", "--I"])
            .arg(root.join("proto"))
            .arg("--out")
            .arg(&gen)
            .arg(&thrift),
        "yarpidl_thrift",
    )?;
    let mut cpp: Vec<PathBuf> = std::fs::read_dir(gen.join("careful"))
        .map_err(|e| format!("generated code: {e}"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "cpp"))
        .collect();
    cpp.sort();
    let tmp = dir.join(format!("thrift_peer.{}", std::process::id()));
    let a = |name: &str| lib.join(name);
    run(
        Command::new("g++")
            .args(["-std=c++17", "-O1", "-w"])
            .arg(&source)
            .args(&cpp)
            .arg("-I")
            .arg(&gen)
            .arg("-I")
            .arg(&inc)
            .arg("-o")
            .arg(&tmp)
            .arg("-Wl,--start-group")
            .arg(a("libYARP_os.a"))
            .arg(a("libYARP_init.a"))
            .arg(a("libYARP_sig.a"))
            .arg(a("libYARP_priv_hmac.a"))
            .arg("-Wl,--end-group")
            .args(["-lACE", "-lpthread", "-ldl"]),
        "g++ thrift_peer",
    )?;
    std::fs::rename(&tmp, &exe).map_err(|e| e.to_string())?;
    // Builds for older inputs are not used again.
    if let Ok(entries) = std::fs::read_dir(env!("CARGO_TARGET_TMPDIR")) {
        for e in entries.flatten() {
            let old = e.path();
            let stale = old
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("thrift_cpp-"));
            if stale && old != dir {
                let _ = std::fs::remove_dir_all(old);
            }
        }
    }
    Ok(exe)
}

/// The peer, built once for the whole test binary.
fn peer(bin: &Path) -> PathBuf {
    static PEER: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PEER.get_or_init(|| build_peer(bin))
        .clone()
        .unwrap_or_else(|e| panic!("building the C++ peer: {e}"))
}

/// Real YARP binaries and the peer, our name server on loopback, a YARP config pointing at it.
struct World {
    w: YarpWorld,
    peer: PathBuf,
    names: NameClient,
    _ns: NameServerHandle,
    rt: tokio::runtime::Runtime,
}

fn world(test: &str) -> Option<World> {
    let bin = require_yarp(test)?;
    let peer = peer(&bin);
    let rt = runtime();
    // Our server on any port, but handing out numbers below the ephemeral range: a C++ port
    // whose number another test's outgoing connection holds fails to open (CI saw it).
    let config = NameServerConfig {
        allocation_base: Some(free_port_block()),
        ..NameServerConfig::default()
    };
    let ns = rt
        .block_on(NameServer::bind_with("127.0.0.1:0", config))
        .unwrap();
    let port = ns.local_addr().port();
    Some(World {
        w: YarpWorld::new(bin, port),
        peer,
        names: NameClient::new("127.0.0.1", port),
        _ns: ns,
        rt,
    })
}

impl World {
    /// Starts the peer (killed with the world); its stdout lines.
    fn peer(&mut self, args: &[&str]) -> (usize, Lines) {
        let exe = self.peer.to_str().unwrap().to_string();
        // An absolute path: `bin.join` keeps it as it is.
        let i = self.w.spawn(&exe, args);
        let lines = Lines::of(self.w.child(i));
        (i, lines)
    }

    fn wait_registered(&self, name: &str) {
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if let Ok(Some(r)) = self.rt.block_on(self.names.query(name)) {
                wait_for_port(r.port, Duration::from_secs(10));
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("{name} never registered");
    }
}

/// YARP's own log lines (`[INFO] |yarp.os.Port| …`) share stdout with what the tools print.
fn is_log(line: &str) -> bool {
    ["[INFO]", "[DEBUG]", "[WARNING]", "[ERROR]", "[TRACE]"]
        .iter()
        .any(|p| line.starts_with(p))
}

/// The next line that is not a YARP log line.
fn next(lines: &Lines, within: Duration) -> Option<String> {
    lines.until(within, |l| !is_log(l))
}

fn answers() -> Vec<(Answer, Option<u32>, f64)> {
    let partial = Answer {
        run: 1,
        trial: 3,
        source: AnswerSource::Mocap,
        stage: Stage::Partial,
        task: None,
        p: [Some(0.93), Some(0.12)],
        key_press: 1700000012.5,
        transport_start: 1700000013.125,
        transport_end: f64::NAN,
        last_sample: 1700000013.5,
        frames: 9,
        arrival: 0.0,
        inference_ms: 1.5,
        skip: None,
    };
    let early = Answer {
        stage: Stage::Early,
        task: Some(Task::Careful),
        p: [Some(0.1), None],
        ..partial.clone()
    };
    let early_heavy = Answer {
        stage: Stage::Early,
        task: Some(Task::Heavy),
        p: [Some(0.6), Some(0.04)],
        ..partial.clone()
    };
    let fused = Answer {
        run: 1,
        trial: 0,
        source: AnswerSource::Fused,
        stage: Stage::Final,
        task: None,
        p: [Some(0.25), Some(0.75)],
        key_press: 100.0,
        transport_start: 101.0,
        transport_end: 102.5,
        last_sample: 102.5,
        frames: 31,
        arrival: 0.0,
        inference_ms: 7.75,
        skip: None,
    };
    let skipped = Answer {
        run: 1,
        trial: 7,
        source: AnswerSource::Flow,
        stage: Stage::Skipped,
        task: None,
        p: [None, None],
        key_press: 12.0,
        transport_start: f64::NAN,
        transport_end: f64::NAN,
        last_sample: f64::NAN,
        frames: 0,
        arrival: 0.0,
        inference_ms: 0.0,
        skip: Some(SkipCause::Pipeline(SkipReason::NoReach)),
    };
    vec![
        (partial, Some(19), 4.25),
        (early, Some(19), 0.1 + 0.2),
        (early_heavy, Some(19), 2.0),
        (fused, None, 12.0),
        (skipped, Some(23), 0.5),
    ]
}

/// Parses a `prediction …` line of the peer into the Prediction and the envelope it printed.
fn parse(line: &str) -> (Prediction, i32, f64) {
    let (head, reason) = line.split_once(" reason:").expect("reason");
    let f: Vec<&str> = head.split_whitespace().collect();
    assert_eq!(f[0], "prediction", "{line}");
    assert_eq!(f.len(), 22, "{line}");
    let i = |k: usize| f[k].parse::<i32>().unwrap();
    let d = |k: usize| f[k].parse::<f64>().unwrap();
    // The enums and bools as the generated code holds them, turned back into a Bottle's values.
    let b = Bottle::parse_text(&format!(
        "{} {} {} {} {} {} {} {} {} {} {} {} {} {} {} {} {:?} {}",
        i(1),
        i(2),
        i(3),
        i(4),
        f[5],
        f[6],
        if i(7) == 1 { "[ok]" } else { "[fail]" },
        if i(8) == 1 { "[ok]" } else { "[fail]" },
        f[9],
        f[10],
        f[11],
        f[12],
        f[13],
        i(14),
        f[15],
        f[16],
        reason,
        i(18)
    ));
    let mut p = Prediction::from_bottle(&b).unwrap_or_else(|e| panic!("{e}: {line}"));
    // Float fields straight from the %.17g text, not through our text parser.
    for (k, x) in [
        (5, &mut p.p_careful),
        (6, &mut p.p_heavy),
        (9, &mut p.confidence),
        (10, &mut p.key_press),
        (11, &mut p.transport_start),
        (12, &mut p.transport_end),
        (13, &mut p.last_sample),
        (15, &mut p.latency_ms),
        (16, &mut p.inference_ms),
    ] {
        *x = d(k);
    }
    p.reason = reason.to_string();
    assert_eq!(f[17], "task", "{line}");
    assert_eq!(f[19], "envelope", "{line}");
    (p, i(20), d(21))
}

#[test]
fn generated_reader_decodes_every_field_of_our_predictions() {
    let Some(mut world) = world("generated_reader_decodes_every_field_of_our_predictions") else {
        return;
    };
    let out = world
        .rt
        .block_on(OutputPort::open(
            "/itest/careful/prediction:o",
            &world.names,
            PortOptions::default(),
        ))
        .unwrap();
    let encode = wire::encoder();
    let sent = answers();
    for (k, carrier) in [Carrier::Tcp, Carrier::Text].into_iter().enumerate() {
        let name = format!("/itest/cpp/pred{k}:i");
        let (_, lines) = world.peer(&["read", &name, &sent.len().to_string()]);
        lines
            .until(Duration::from_secs(30), |l| l == "ready")
            .expect("peer ready");
        world.wait_registered(&name);
        world.rt.block_on(out.connect(&name, carrier)).unwrap();
        for (n, (a, trial, latency)) in sent.iter().enumerate() {
            let stamp = Stamp::new(n as i32 + 1, 1700000014.0 + n as f64 / 8.0);
            out.write(encode(a, *trial, *latency), Some(stamp));
        }
        assert!(world.rt.block_on(out.flush(Duration::from_secs(10))));
        for (n, (a, trial, latency)) in sent.iter().enumerate() {
            let line = lines
                .until(Duration::from_secs(20), |l| {
                    l.starts_with("prediction") || l == "undecodable"
                })
                .unwrap_or_else(|| panic!("{carrier}: no line for prediction {n}"));
            assert_ne!(
                line, "undecodable",
                "{carrier}: the generated reader refused prediction {n}"
            );
            let (got, count, time) = parse(&line);
            let want = Prediction::from_answer(a, *trial, *latency);
            assert_eq!(got, want, "{carrier}: prediction {n}: {line}");
            assert_eq!(
                (count, time),
                (n as i32 + 1, 1700000014.0 + n as f64 / 8.0),
                "{carrier}: envelope of {n}"
            );
        }
        // The peer closes its port after its last message, which ends the connection.
    }
    world.rt.block_on(out.close()).unwrap();
}

fn status() -> Status {
    let mut st = Status {
        trials: 4,
        published: 17,
        models: vec![
            "careful-mocap-lstm careful mocap lstm loso 0.81".to_string(),
            "heavy-mocap-svm heavy mocap svm loso 0.55".to_string(),
        ],
        ..Status::default()
    };
    st.streams[1].port = "/itest/careful/mocap:i".to_string();
    st.streams[1].received = 1200;
    st.streams[1].present = true;
    st.last.insert(
        "mocap final".into(),
        "trial 3 p_careful 0.930 p_heavy 0.120".into(),
    );
    st
}

#[test]
fn generated_client_calls_our_rpc_port() {
    let Some(mut world) = world("generated_client_calls_our_rpc_port") else {
        return;
    };
    let st = Arc::new(Mutex::new(status()));
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let server = world
        .rt
        .block_on(rpc::hook()(
            "/itest/careful/rpc".to_string(),
            world.names.clone(),
            st.clone(),
            tx,
        ))
        .unwrap();
    let (i, lines) = world.peer(&["call", "/itest/careful/rpc"]);
    let mut got = Vec::new();
    while let Some(l) = next(&lines, Duration::from_secs(30)) {
        got.push(l);
        if got.last().is_some_and(|l| l.starts_with("quit")) {
            break;
        }
    }
    let _ = world.w.child(i).wait();
    let status_lines = rpc::status_lines(&st.lock().unwrap(), 0.0);
    let mut want = vec![format!("get_status {}", status_lines.len())];
    want.extend(status_lines.iter().map(|l| format!("  {l}")));
    want.push("get_models 2".to_string());
    want.extend(st.lock().unwrap().models.iter().map(|m| format!("  {m}")));
    want.push("reset 1".to_string());
    want.push("quit 1".to_string());
    // `Lines` trims line ends; the peer indents with two spaces, kept.
    let want: Vec<String> = want.into_iter().map(|l| l.trim_end().to_string()).collect();
    assert_eq!(got, want);
    assert_eq!(rx.try_recv().ok(), Some(Control::Reset));
    assert_eq!(rx.try_recv().ok(), Some(Control::Quit));
    world.rt.block_on(server.close()).unwrap();
}

#[test]
fn yarp_rpc_gets_help_and_status_as_lines() {
    let Some(mut world) = world("yarp_rpc_gets_help_and_status_as_lines") else {
        return;
    };
    let st = Arc::new(Mutex::new(status()));
    let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
    let server = world
        .rt
        .block_on(rpc::hook()(
            "/itest/careful/rpc".to_string(),
            world.names.clone(),
            st.clone(),
            tx,
        ))
        .unwrap();
    let c = world.w.spawn("yarp", &["rpc", "/itest/careful/rpc"]);
    let lines = Lines::of(world.w.child(c));
    send_line(world.w.child(c), "help");
    send_line(world.w.child(c), "status");
    send_line(world.w.child(c), "jump");
    close_stdin(world.w.child(c)); // yarp rpc flushes its piped stdout only when it exits
    let mut got = Vec::new();
    while let Some(l) = next(&lines, Duration::from_secs(20)) {
        got.push(l);
    }
    let mut want = vec![
        "Responses:".to_string(),
        "  *** Available commands:".to_string(),
    ];
    want.extend(
        [
            "get_status",
            "get_models",
            "reset",
            "quit",
            "status",
            "models",
            "help",
        ]
        .map(|c| format!("  {c}")),
    );
    want.push("Responses:".to_string());
    want.extend(
        rpc::status_lines(&st.lock().unwrap(), 0.0)
            .iter()
            .map(|l| format!("  {l}").trim_end().to_string()),
    );
    want.push(
        "Response: [fail] \"unknown command \\\"jump\\\"; the commands are: get_status, get_models, \
         reset, quit, status, models, help (type `help NAME` for one)\""
            .to_string(),
    );
    assert_eq!(got, want);
    world.rt.block_on(server.close()).unwrap();
}

#[test]
fn yarp_read_prints_a_prediction_as_its_text_form() {
    let Some(mut world) = world("yarp_read_prints_a_prediction_as_its_text_form") else {
        return;
    };
    let out = world
        .rt
        .block_on(OutputPort::open(
            "/itest/careful/prediction:o",
            &world.names,
            PortOptions::default(),
        ))
        .unwrap();
    let r = world.w.spawn("yarp", &["read", "/itest/yr"]);
    let lines = Lines::of(world.w.child(r));
    world.wait_registered("/itest/yr");
    world
        .rt
        .block_on(out.connect("/itest/yr", Carrier::Tcp))
        .unwrap();
    let encode = wire::encoder();
    for (a, trial, latency) in answers() {
        let b = encode(&a, trial, latency);
        out.write(b.clone(), Some(Stamp::new(1, 5.0)));
        let line = next(&lines, Duration::from_secs(20)).expect("yarp read printed nothing");
        // What YARP prints is the text form, and it reads back as the same Prediction.
        assert_eq!(line, b.to_text());
        eprintln!("yarp read: {line}");
        assert_eq!(
            Prediction::from_bottle(&Bottle::parse_text(&line)).unwrap(),
            Prediction::from_answer(&a, trial, latency)
        );
    }
    world.rt.block_on(out.close()).unwrap();
}

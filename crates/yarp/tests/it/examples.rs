//! The examples (`crates/yarp/examples/`) against real YARP 3.5: our writer to a real
//! `yarp read`, a real `yarp write` to our reader, a real `yarp rpc` client to our RPC server,
//! with the real `yarpserver` as name server. The examples' own code runs here (each file is
//! included as a module; its `main` only adds argument parsing and `yarp.conf` discovery).
//!
//! Skipped, with a line saying so, when real YARP is not installed (`CAREFUL_YARP_BIN`).

use crate::common;

#[path = "../../examples/reader.rs"]
#[allow(dead_code)]
mod reader;
#[path = "../../examples/rpc_server.rs"]
#[allow(dead_code)]
mod rpc_server;
#[path = "../../examples/writer.rs"]
#[allow(dead_code)]
mod writer;

use common::real_yarp::{close_stdin, runtime, send_line, wait_registered, world, Lines};
use std::time::{Duration, Instant};
use yarp_proto::admin::{AdminRequest, Direction};

#[test]
fn the_writer_example_reaches_yarp_read() {
    let Some((mut w, names)) = world("the_writer_example_reaches_yarp_read") else {
        return;
    };
    let rt = runtime();
    let r = w.spawn("yarp", &["read", "/ex/yr", "envelope"]);
    let lines = Lines::of(w.child(r));
    wait_registered(&rt, &names, "/ex/yr");
    rt.block_on(writer::write(
        &names,
        "/ex/writer",
        Some("/ex/yr"),
        3,
        Duration::from_millis(20),
    ))
    .unwrap();
    for k in 0..3u32 {
        // yarp read prints the envelope (count, time) on a line of its own, then the Bottle.
        let env = lines
            .until(Duration::from_secs(10), |l| {
                l.starts_with(&format!("{k} ")) && !l.contains("hello")
            })
            .unwrap_or_else(|| panic!("no envelope line for message {k}"));
        let time: f64 = env.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!(
            time > 1.6e9,
            "envelope time {time} is not the writer's clock: {env}"
        );
        let body = lines.until(Duration::from_secs(10), |l| l.contains("hello"));
        // YARP prints floats with at least one decimal.
        let want = ["0.0", "0.5", "1.0"][k as usize];
        assert_eq!(
            body.as_deref(),
            Some(format!("{k} \"hello from yarp-rs\" {want}").as_str())
        );
    }
    // The writer closed its port: it unregistered.
    assert_eq!(rt.block_on(names.query("/ex/writer")).unwrap(), None);
}

#[test]
fn yarp_write_reaches_the_reader_example() {
    let Some((mut w, names)) = world("yarp_write_reaches_the_reader_example") else {
        return;
    };
    let rt = runtime();
    let got = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = got.clone();
    let names2 = names.clone();
    let reading = rt.spawn(async move {
        reader::read(&names2, "/ex/reader", Some(2), move |d, b| {
            sink.lock().unwrap().push((d.source.clone(), b.to_text()));
        })
        .await
    });
    wait_registered(&rt, &names, "/ex/reader");
    let yw = w.spawn("yarp", &["write", "/ex/yw", "/ex/reader"]);
    // yarp write connects at start; wait until the name server has it, then a moment for the
    // connection itself, which our reader sees as its source.
    wait_registered(&rt, &names, "/ex/yw");
    let deadline = Instant::now() + Duration::from_secs(10);
    let connected = || {
        rt.block_on(yarp::remote::admin_call(
            &names,
            "/ex/reader",
            &AdminRequest::List {
                direction: Direction::In,
                target: None,
            }
            .to_bottle(),
            Duration::from_secs(5),
        ))
        .map(|b| b.to_text().contains("/ex/yw"))
        .unwrap_or(false)
    };
    while !connected() {
        assert!(
            Instant::now() < deadline,
            "yarp write never connected to /ex/reader"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    send_line(w.child(yw), "1 2.5 hello (3 4)");
    send_line(w.child(yw), "[ok] \"two words\"");
    let n = rt
        .block_on(async { tokio::time::timeout(Duration::from_secs(10), reading).await })
        .expect("the reader example took its two messages within 10 s")
        .unwrap()
        .unwrap();
    assert_eq!(n, 2);
    let got = got.lock().unwrap().clone();
    assert_eq!(
        got,
        [
            ("/ex/yw".to_string(), "1 2.5 hello (3 4)".to_string()),
            ("/ex/yw".to_string(), "[ok] \"two words\"".to_string()),
        ]
    );
}

#[test]
fn yarp_rpc_calls_the_rpc_server_example() {
    let Some((mut w, names)) = world("yarp_rpc_calls_the_rpc_server_example") else {
        return;
    };
    let rt = runtime();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let names2 = names.clone();
    let serving = rt.spawn(async move {
        rpc_server::serve(&names2, "/ex/calc", async {
            let _ = stopped.await;
        })
        .await
    });
    wait_registered(&rt, &names, "/ex/calc");
    let c = w.spawn("yarp", &["rpc", "/ex/calc"]);
    let out = Lines::of(w.child(c));
    send_line(w.child(c), "add 1 2 3.5");
    send_line(w.child(c), "echo hi (1 2)");
    send_line(w.child(c), "divide 1 0");
    close_stdin(w.child(c)); // yarp rpc flushes its piped stdout only when it exits
    let responses: Vec<String> = (0..3)
        .map(|_| {
            out.until(Duration::from_secs(10), |l| l.starts_with("Response:"))
                .expect("yarp rpc printed a response")
        })
        .collect();
    assert_eq!(
        responses,
        [
            "Response: 6.5",
            "Response: hi (1 2)",
            "Response: [fail] \"unknown command (try help)\""
        ]
    );
    stop.send(()).unwrap();
    rt.block_on(serving).unwrap().unwrap();
    assert_eq!(rt.block_on(names.query("/ex/calc")).unwrap(), None);
}

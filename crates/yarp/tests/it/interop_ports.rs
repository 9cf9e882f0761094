//! Interop with real YARP 3.5, port side (`docs/yarp-protocol.md` §11, scenarios 3–10): real
//! `yarp write`, `yarp read`, `yarp rpc`, `yarp rpcserver`, `yarp exists`, `yarp ping` and a real
//! image writer (the YARP Python bindings) against our ports, over every carrier we speak, with
//! the real `yarpserver` as name server.
//!
//! Skipped, with a line saying so, when real YARP is not installed (`CAREFUL_YARP_BIN`).

use crate::common;

use common::image_peer::{fifo, peer, peer_rgb};

use common::real_yarp::{close_stdin, runtime, send_line, wait_registered, world, Lines};
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp::rpc::{RpcClient, RpcServer};
use yarp_proto::bottle::{Bottle, Value, Vocab};
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

const CARRIERS: [(&str, Carrier); 4] = [
    ("tcp", Carrier::Tcp),
    ("fast_tcp", Carrier::FastTcp),
    ("text", Carrier::Text),
    ("text_ack", Carrier::TextAck),
];

#[test]
fn yarp_write_reaches_our_reader_over_every_carrier() {
    let Some((mut w, names)) = world("yarp_write_reaches_our_reader_over_every_carrier") else {
        return;
    };
    let rt = runtime();
    let reader = rt
        .block_on(InputPort::open("/itest/ours/r", &names, fifo()))
        .unwrap();
    let writer = w.spawn("yarp", &["write", "/itest/yw"]);
    wait_registered(&rt, &names, "/itest/yw");
    let expected = Bottle::new()
        .with(1)
        .with(2.5)
        .with("hello")
        .with(Bottle::new().with(3).with(4))
        .with(Vocab::new("ok"))
        .with(Value::Blob(vec![1, 2]));
    for (name, carrier) in CARRIERS {
        let out = w.yarp(&["connect", "/itest/yw", "/itest/ours/r", name]);
        assert!(
            out.contains("Added connection"),
            "{name}: yarp connect printed: {out}"
        );
        // The connection is made by the writer after the admin reply; give it a moment.
        let deadline = Instant::now() + Duration::from_secs(10);
        while reader.sources().is_empty() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        send_line(w.child(writer), "1 2.5 hello (3 4) [ok] {1 2}");
        let got = rt
            .block_on(reader.read_timeout(Duration::from_secs(10)))
            .unwrap_or_else(|| panic!("{name}: nothing arrived"));
        assert_eq!(got.bottle().unwrap(), expected, "{name}");
        assert_eq!(got.source, "/itest/yw", "{name}");
        assert_eq!(got.carrier, carrier, "{name}");
        let out = w.yarp(&["disconnect", "/itest/yw", "/itest/ours/r"]);
        assert!(
            out.contains("Removed connection"),
            "{name}: yarp disconnect printed: {out}"
        );
        let deadline = Instant::now() + Duration::from_secs(10);
        while !reader.sources().is_empty() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(
            reader.sources().is_empty(),
            "{name}: input still listed after disconnect"
        );
    }
    rt.block_on(reader.close()).unwrap();
}

#[test]
fn our_writer_reaches_yarp_read_with_envelopes_over_every_carrier() {
    let Some((mut w, names)) =
        world("our_writer_reaches_yarp_read_with_envelopes_over_every_carrier")
    else {
        return;
    };
    let rt = runtime();
    let writer = rt
        .block_on(OutputPort::open(
            "/itest/ours/w",
            &names,
            PortOptions::default(),
        ))
        .unwrap();
    let reader = w.spawn("yarp", &["read", "/itest/yr", "envelope"]);
    let lines = Lines::of(w.child(reader));
    wait_registered(&rt, &names, "/itest/yr");
    for (i, (name, _)) in CARRIERS.iter().enumerate() {
        let out = w.yarp(&["connect", "/itest/ours/w", "/itest/yr", name]);
        assert!(
            out.contains("Added connection"),
            "{name}: yarp connect printed: {out}"
        );
        let deadline = Instant::now() + Duration::from_secs(10);
        while writer.outputs().is_empty() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let stamp = Stamp::new(7 + i as i32, 1600000000.1234567);
        let msg = Bottle::new().with(i as i32 + 10).with(0.5).with("from_us");
        writer.write(&msg, Some(stamp));
        let env = lines.until(Duration::from_secs(10), |l| {
            !l.contains("from_us") && l.starts_with(&format!("{}", 7 + i))
        });
        let body = lines.until(Duration::from_secs(10), |l| l.contains("from_us"));
        assert_eq!(
            body.as_deref(),
            Some(format!("{} 0.5 from_us", i + 10).as_str()),
            "{name}"
        );
        // yarp read prints the envelope as a Bottle: count, then the time with 21 digits,
        // so the full float64 we sent must come back (`docs/yarp-protocol.md` §5, §10).
        let env = env.unwrap_or_else(|| panic!("{name}: no envelope line"));
        let parts: Vec<&str> = env.split_whitespace().collect();
        assert_eq!(parts[0], (7 + i).to_string(), "{name}: {env}");
        let t: f64 = parts[1].parse().unwrap();
        assert_eq!(
            t, 1600000000.1234567,
            "{name}: envelope time lost precision: {env}"
        );
        let out = w.yarp(&["disconnect", "/itest/ours/w", "/itest/yr"]);
        assert!(out.contains("Removed connection"), "{name}: {out}");
    }
    rt.block_on(writer.close()).unwrap();
}

#[test]
fn images_from_a_real_yarp_writer() {
    let Some((mut w, names)) = world("images_from_a_real_yarp_writer") else {
        return;
    };
    let rt = runtime();
    let reader = rt
        .block_on(InputPort::open("/itest/ours/img", &names, fifo()))
        .unwrap();
    peer(
        &mut w,
        &[
            "write",
            "--name",
            "/itest/yimg",
            "--to",
            "/itest/ours/img",
            "--n",
            "3",
        ],
    );
    for k in 0..3u32 {
        let d = rt
            .block_on(reader.read_timeout(Duration::from_secs(30)))
            .expect("image from the real writer");
        let img = d.image().unwrap();
        assert_eq!(
            (img.code, img.width, img.height),
            (PixelCode::RGB, 320, 240)
        );
        assert_eq!(img.data.len(), 230_400);
        let stamp = d.stamp.expect("real BufferedPort envelope");
        assert_eq!(stamp.count, k as i32);
        assert!(
            (stamp.time - (1600000000.0 + 0.045 * k as f64)).abs() < 1e-4,
            "{stamp:?}"
        );
        let rgb = img.to_rgb8().unwrap();
        for (x, y) in [(0, 0), (319, 0), (17, 101), (319, 239)] {
            let i = (y as usize * 320 + x as usize) * 3;
            assert_eq!(
                rgb[i..i + 3],
                peer_rgb(x, y, k),
                "image {k} pixel ({x},{y})"
            );
        }
    }
    rt.block_on(reader.close()).unwrap();

    let reader = rt
        .block_on(InputPort::open("/itest/ours/mono", &names, fifo()))
        .unwrap();
    peer(
        &mut w,
        &[
            "write",
            "--name",
            "/itest/ymono",
            "--to",
            "/itest/ours/mono",
            "--n",
            "1",
            "--mono",
            "--width",
            "6",
            "--height",
            "2",
        ],
    );
    let d = rt
        .block_on(reader.read_timeout(Duration::from_secs(30)))
        .expect("mono image");
    let img = d.image().unwrap();
    assert_eq!((img.code, img.width, img.height), (PixelCode::MONO, 6, 2));
    assert_eq!(img.stride(), 8, "YARP pads mono rows to its quantum of 8");
    assert_eq!(img.row(1), &[1, 2, 3, 4, 5, 6]);
}

#[test]
fn our_images_reach_a_real_yarp_reader() {
    let Some((mut w, names)) = world("our_images_reach_a_real_yarp_reader") else {
        return;
    };
    let rt = runtime();
    let writer = rt
        .block_on(OutputPort::open(
            "/itest/ours/imgw",
            &names,
            PortOptions::default(),
        ))
        .unwrap();
    let r = peer(&mut w, &["read", "--name", "/itest/yimgr", "--n", "2"]);
    let lines = Lines::of(w.child(r));
    lines
        .until(Duration::from_secs(30), |l| l == "ready")
        .expect("peer ready");
    rt.block_on(yarp::remote::connect(
        &names,
        "/itest/ours/imgw",
        "/itest/yimgr",
        Some(Carrier::Tcp),
    ))
    .unwrap();
    let mut expected_sums = Vec::new();
    for k in 0..2u32 {
        let mut packed = Vec::with_capacity(320 * 240 * 3);
        for y in 0..240 {
            for x in 0..320 {
                packed.extend_from_slice(&peer_rgb(x, y, k));
            }
        }
        expected_sums.push(packed.iter().map(|&b| b as u64).sum::<u64>() % (1 << 32));
        let img = Image::from_packed(PixelCode::RGB, 320, 240, &packed).unwrap();
        writer.write(
            &img,
            Some(Stamp::new(40 + k as i32, 1600000002.25 + k as f64)),
        );
        assert!(rt.block_on(writer.flush(Duration::from_secs(10))));
    }
    for (k, expected_sum) in expected_sums.iter().enumerate() {
        let line = lines
            .until(Duration::from_secs(20), |l| l.contains(" rgb "))
            .expect("peer line");
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(f[0], (40 + k).to_string(), "{line}");
        assert_eq!(f[1], format!("{:.6}", 1600000002.25 + k as f64), "{line}");
        assert_eq!((f[3], f[4]), ("320", "240"));
        assert_eq!(
            f[5],
            expected_sum.to_string(),
            "pixel checksum of image {k}"
        );
    }
    rt.block_on(writer.close()).unwrap();
}

#[test]
fn rpc_both_ways_and_admin() {
    let Some((mut w, names)) = world("rpc_both_ways_and_admin") else {
        return;
    };
    let rt = runtime();
    let server = rt
        .block_on(RpcServer::open(
            "/itest/ours/rpc",
            &names,
            PortOptions::default(),
            |req| Bottle::new().with(Vocab::new("ack")).with(Value::List(req)),
        ))
        .unwrap();
    // Real `yarp rpc` client against our server.
    let c = w.spawn("yarp", &["rpc", "/itest/ours/rpc"]);
    let out = Lines::of(w.child(c));
    send_line(w.child(c), "status 3");
    close_stdin(w.child(c)); // yarp rpc flushes its piped stdout only when it exits
    let got = out.until(Duration::from_secs(10), |l| l.contains("ack"));
    assert_eq!(got.as_deref(), Some("Response: [ack] (status 3)"));

    // (`yarp rpc … admin` is no admin test: YARP 3.5 sends it as plain data from "admin".)

    // `yarp exists` (admin `[ver]` over text_ack) and `yarp ping` (`*`) probe our port.
    let exists = w
        .command("yarp")
        .args(["exists", "/itest/ours/rpc"])
        .status()
        .unwrap();
    assert!(exists.success(), "yarp exists said our port does not exist");
    let ping = w.yarp(&["ping", "/itest/ours/rpc"]);
    assert!(
        ping.contains("/itest/ours/rpc"),
        "yarp ping printed: {ping}"
    );

    // Our client against the real echo server.
    w.spawn("yarp", &["rpcserver", "--echo", "/itest/yecho"]);
    wait_registered(&rt, &names, "/itest/yecho");
    let mut client = rt
        .block_on(RpcClient::connect(
            &names,
            "/itest/yecho",
            "/itest/ours/c",
            Duration::from_secs(10),
        ))
        .unwrap();
    let req = Bottle::new().with("hello").with(42).with(1.5);
    let reply = rt.block_on(client.call(&req)).unwrap();
    assert_eq!(reply, req);
    rt.block_on(client.close()).unwrap();
    rt.block_on(server.close()).unwrap();
}

//! Interop with real YARP 3.5 over the udp carrier, both directions: real `yarp write` and a
//! real image writer (the YARP Python bindings' `BufferedPortImageRgb`) into our input port,
//! our output port into real `yarp read` and a real image reader; connected and disconnected by
//! the real `yarp connect`/`yarp disconnect`, with the real `yarpserver` as name server. Real
//! YARP's own `[list]` answers check our route descriptions.
//!
//! Skipped, with a line saying so, when real YARP is not installed (`CAREFUL_YARP_BIN`).

use crate::common;

use common::image_peer::{eventually, fifo, peer, peer_rgb, WAIT};

use common::real_yarp::{runtime, send_line, wait_registered, world, Lines};
use std::time::Duration;
use yarp::input::InputPort;
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp::remote::admin_call;
use yarp_proto::bottle::{Bottle, Value, Vocab};
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

#[test]
fn yarp_write_reaches_our_reader_over_udp() {
    let Some((mut w, names)) = world("yarp_write_reaches_our_reader_over_udp") else {
        return;
    };
    let rt = runtime();
    let reader = rt
        .block_on(InputPort::open("/iudp/ours/r", &names, fifo()))
        .unwrap();
    let writer = w.spawn("yarp", &["write", "/iudp/yw"]);
    wait_registered(&rt, &names, "/iudp/yw");
    let out = w.yarp(&["connect", "/iudp/yw", "/iudp/ours/r", "udp"]);
    assert!(
        out.contains("Added connection"),
        "yarp connect printed: {out}"
    );
    assert!(eventually(|| !reader.sources().is_empty()), "no udp input");
    // Real YARP describes its own end of the route: the carrier and the flag we print too.
    let route = rt
        .block_on(admin_call(
            &names,
            "/iudp/yw",
            &Bottle::parse_text("[list] [out] \"/iudp/ours/r\""),
            WAIT,
        ))
        .unwrap();
    assert_eq!(
        route.to_text(),
        "(from \"/iudp/yw\") (to \"/iudp/ours/r\") (carrier udp) (connectionless 1)"
    );
    let ours = rt
        .block_on(admin_call(
            &names,
            "/iudp/ours/r",
            &Bottle::parse_text("[list] [in] \"/iudp/yw\""),
            WAIT,
        ))
        .unwrap();
    assert_eq!(
        ours, route,
        "our [list] [in] describes the route as YARP's [list] [out] does"
    );
    let expected = Bottle::new()
        .with(1)
        .with(2.5)
        .with("hello")
        .with(Bottle::new().with(3).with(4))
        .with(Vocab::new("ok"))
        .with(Value::Blob(vec![1, 2]));
    for i in 0..3 {
        send_line(w.child(writer), "1 2.5 hello (3 4) [ok] {1 2}");
        let got = rt
            .block_on(reader.read_timeout(WAIT))
            .unwrap_or_else(|| panic!("message {i}: nothing arrived over udp"));
        assert_eq!(got.bottle().unwrap(), expected);
        assert_eq!(
            (got.source.as_str(), got.carrier),
            ("/iudp/yw", Carrier::Udp)
        );
    }
    // Disconnecting a connectionless route: YARP's writer tells us out of band (`~/iudp/yw`).
    let out = w.yarp(&["disconnect", "/iudp/yw", "/iudp/ours/r"]);
    assert!(
        out.contains("Removed connection"),
        "yarp disconnect printed: {out}"
    );
    assert!(
        eventually(|| reader.sources().is_empty()),
        "udp input still listed after yarp disconnect"
    );
    let stats = reader.udp_stats();
    assert_eq!((stats.messages, stats.dropped), (3, 0), "{stats:?}");
    rt.block_on(reader.close()).unwrap();
}

#[test]
fn images_from_a_real_yarp_writer_over_udp() {
    let Some((mut w, names)) = world("images_from_a_real_yarp_writer_over_udp") else {
        return;
    };
    let rt = runtime();
    let reader = rt
        .block_on(InputPort::open("/iudp/ours/img", &names, fifo()))
        .unwrap();
    let n = 5u32;
    let count = n.to_string();
    peer(
        &mut w,
        &[
            "write",
            "--name",
            "/iudp/yimg",
            "--to",
            "/iudp/ours/img",
            "--carrier",
            "udp",
            "--n",
            &count,
        ],
    );
    for k in 0..n {
        let d = rt
            .block_on(reader.read_timeout(Duration::from_secs(30)))
            .unwrap_or_else(|| panic!("image {k} over udp: {:?}", reader.udp_stats()));
        assert_eq!(d.carrier, Carrier::Udp);
        let img = d.image().unwrap();
        assert_eq!(
            (img.code, img.width, img.height),
            (PixelCode::RGB, 320, 240)
        );
        let stamp = d.stamp.expect("real BufferedPort envelope");
        assert_eq!(stamp.count, k as i32);
        let rgb = img.to_rgb8().unwrap();
        for (x, y) in [(0, 0), (319, 0), (17, 101), (200, 150), (319, 239)] {
            let i = (y as usize * 320 + x as usize) * 3;
            assert_eq!(
                rgb[i..i + 3],
                peer_rgb(x, y, k),
                "image {k} pixel ({x},{y})"
            );
        }
    }
    let stats = reader.udp_stats();
    // 230,400 pixel bytes and the headers: four datagrams per image.
    assert_eq!(
        (stats.messages, stats.dropped),
        (u64::from(n), 0),
        "{stats:?}"
    );
    assert_eq!(stats.datagrams, 4 * u64::from(n), "{stats:?}");
    rt.block_on(reader.close()).unwrap();
}

#[test]
fn our_writer_reaches_yarp_read_over_udp() {
    let Some((mut w, names)) = world("our_writer_reaches_yarp_read_over_udp") else {
        return;
    };
    let rt = runtime();
    let writer = rt
        .block_on(OutputPort::open(
            "/iudp/ours/w",
            &names,
            PortOptions::default(),
        ))
        .unwrap();
    let reader = w.spawn("yarp", &["read", "/iudp/yr", "envelope"]);
    let lines = Lines::of(w.child(reader));
    wait_registered(&rt, &names, "/iudp/yr");
    let out = w.yarp(&["connect", "/iudp/ours/w", "/iudp/yr", "udp"]);
    assert!(
        out.contains("Added connection"),
        "yarp connect printed: {out}"
    );
    assert!(eventually(|| !writer.outputs().is_empty()));
    // The real reader's view of the route, against ours.
    let theirs = rt
        .block_on(admin_call(
            &names,
            "/iudp/yr",
            &Bottle::parse_text("[list] [in] \"/iudp/ours/w\""),
            WAIT,
        ))
        .unwrap();
    assert_eq!(
        theirs.to_text(),
        "(from \"/iudp/ours/w\") (to \"/iudp/yr\") (carrier udp) (connectionless 1)"
    );
    let ours = rt
        .block_on(admin_call(
            &names,
            "/iudp/ours/w",
            &Bottle::parse_text("[list] [out] \"/iudp/yr\""),
            WAIT,
        ))
        .unwrap();
    assert_eq!(ours, theirs);
    for i in 0..3 {
        let stamp = Stamp::new(7 + i, 1600000000.1234567);
        writer.write(
            Bottle::new().with(i + 10).with(0.5).with("from_us"),
            Some(stamp),
        );
        let env = lines.until(WAIT, |l| {
            !l.contains("from_us") && l.starts_with(&(7 + i).to_string())
        });
        let body = lines.until(WAIT, |l| l.contains("from_us"));
        assert_eq!(
            body.as_deref(),
            Some(format!("{} 0.5 from_us", i + 10).as_str())
        );
        let env = env.unwrap_or_else(|| panic!("message {i}: no envelope line"));
        let t: f64 = env.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert_eq!(t, 1600000000.1234567, "{env}");
    }
    // `yarp disconnect` asks us ([del]); we tell the real reader out of band, and it forgets
    // the input (its own `[list] [in] NAME` says so; the bare list names our admin call too).
    let out = w.yarp(&["disconnect", "/iudp/ours/w", "/iudp/yr"]);
    assert!(
        out.contains("Removed connection"),
        "yarp disconnect printed: {out}"
    );
    assert!(
        eventually(|| {
            rt.block_on(admin_call(
                &names,
                "/iudp/yr",
                &Bottle::parse_text("[list] [in] \"/iudp/ours/w\""),
                WAIT,
            ))
            .map(|b| b.is_empty())
            .unwrap_or(false)
        }),
        "the real reader still lists our udp input"
    );
    rt.block_on(writer.close()).unwrap();
}

#[test]
fn our_images_reach_a_real_yarp_reader_over_udp() {
    let Some((w, names)) = world("our_images_reach_a_real_yarp_reader_over_udp") else {
        return;
    };
    let rt = runtime();
    let writer = rt
        .block_on(OutputPort::open(
            "/iudp/ours/imgw",
            &names,
            PortOptions::default(),
        ))
        .unwrap();
    // The real reader with a receive buffer YARP sizes from its own variable, as a lab that
    // streams images over udp sets it (the kernel caps it at net.core.rmem_max).
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/peers/yarp_image_peer.py"
    );
    let mut reader = w
        .command("python")
        .args([script, "read", "--name", "/iudp/yimgr", "--n", "100"])
        .env("YARP_DGRAM_RECV_BUFFER_SIZE", "4194304")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn the real image reader");
    let lines = Lines::of(&mut reader);
    lines
        .until(Duration::from_secs(30), |l| l == "ready")
        .expect("peer ready");
    rt.block_on(yarp::remote::connect(
        &names,
        "/iudp/ours/imgw",
        "/iudp/yimgr",
        Some(Carrier::Udp),
    ))
    .unwrap();
    for k in 0..3u32 {
        let mut packed = Vec::with_capacity(320 * 240 * 3);
        for y in 0..240 {
            for x in 0..320 {
                packed.extend_from_slice(&peer_rgb(x, y, k));
            }
        }
        let sum = packed.iter().map(|&b| b as u64).sum::<u64>() % (1 << 32);
        let img = Image::from_packed(PixelCode::RGB, 320, 240, &packed).unwrap();
        let count = 40 + k as i32;
        // udp may lose an image on a loaded machine (the reader is a Python loop over every
        // pixel): send it again, a bounded number of times, until the reader prints it. What
        // is checked is that what arrives is YARP's image, byte for byte.
        let mut line = None;
        for _ in 0..10 {
            writer.write(&img, Some(Stamp::new(count, 1600000002.25 + k as f64)));
            line = lines.until(Duration::from_secs(5), |l| {
                l.starts_with(&format!("{count} "))
            });
            if line.is_some() {
                break;
            }
        }
        let line = line.unwrap_or_else(|| panic!("image {k}: the real reader printed nothing"));
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(f[1], format!("{:.6}", 1600000002.25 + k as f64), "{line}");
        assert_eq!((f[2], f[3], f[4]), ("rgb", "320", "240"), "{line}");
        assert_eq!(f[5], sum.to_string(), "pixel checksum of image {k}");
    }
    rt.block_on(writer.close()).unwrap();
    common::real_yarp::kill_group(&mut reader);
}

#[test]
fn a_yarp_cpp_writer_streams_images_to_our_reader_over_udp() {
    let Some((w, names)) = world("a_yarp_cpp_writer_streams_images_to_our_reader_over_udp") else {
        return;
    };
    let peer = common::cpp_peer::udp_peer(&w.bin).unwrap_or_else(|e| panic!("{e}"));
    let rt = runtime();
    let reader = rt
        .block_on(InputPort::open("/iudp/ours/cpp", &names, fifo()))
        .unwrap();
    // YARP's C++ BufferedPort<ImageOf<PixelRgb>> at full speed (writeStrict).
    let status = w
        .command(peer.to_str().unwrap())
        .args([
            "send",
            "--name",
            "/iudp/cppw",
            "--to",
            "/iudp/ours/cpp",
            "--carrier",
            "udp",
            "--n",
            "40",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let mut delivered = 0;
    while let Some(d) = rt.block_on(reader.read_timeout(Duration::from_secs(3))) {
        let k = d.stamp.expect("envelope").count as u32;
        let img = d.image().unwrap();
        assert_eq!(
            (img.code, img.width, img.height),
            (PixelCode::RGB, 320, 240)
        );
        // udp_peer.cpp's pattern: that of the Python peer for k mod 8.
        let rgb = img.to_rgb8().unwrap();
        for (i, px) in rgb.chunks(3).enumerate() {
            let (x, y) = (i as u32 % 320, i as u32 / 320);
            assert_eq!(px, peer_rgb(x, y, k % 8), "image {k} pixel ({x},{y})");
        }
        delivered += 1;
    }
    let stats = reader.udp_stats();
    assert!(delivered > 0, "nothing arrived: {stats:?}");
    // Whatever was lost was lost whole: no corrupt or malformed message came through.
    assert_eq!(stats.messages, delivered, "{stats:?}");
    assert_eq!((stats.crc_errors, stats.malformed), (0, 0), "{stats:?}");
    assert!(stats.messages + stats.dropped <= 40, "{stats:?}");
    println!("{delivered} of 40 images from YARP's C++ writer arrived: {stats:?}");
    rt.block_on(reader.close()).unwrap();
}

#[test]
fn our_images_reach_a_yarp_cpp_reader_over_udp() {
    let Some((w, names)) = world("our_images_reach_a_yarp_cpp_reader_over_udp") else {
        return;
    };
    let peer = common::cpp_peer::udp_peer(&w.bin).unwrap_or_else(|e| panic!("{e}"));
    let rt = runtime();
    let writer = rt
        .block_on(OutputPort::open(
            "/iudp/ours/cppw",
            &names,
            PortOptions::default(),
        ))
        .unwrap();
    // YARP's C++ strict BufferedPort<ImageOf<PixelRgb>> reader, with the kernel's default
    // receive buffer (YARP sizes it only when told to), checking every pixel of every image.
    let n = 20u32;
    let mut reader = w
        .command(peer.to_str().unwrap())
        .args(["recv", "--name", "/iudp/cppr", "--n", &n.to_string()])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn the C++ reader");
    let lines = Lines::of(&mut reader);
    lines
        .until(Duration::from_secs(30), |l| l == "ready")
        .expect("C++ reader ready");
    wait_registered(&rt, &names, "/iudp/cppr");
    rt.block_on(yarp::remote::connect(
        &names,
        "/iudp/ours/cppw",
        "/iudp/cppr",
        Some(Carrier::Udp),
    ))
    .unwrap();
    assert!(eventually(|| !writer.outputs().is_empty()), "no udp output");
    for k in 0..n {
        let mut packed = Vec::with_capacity(320 * 240 * 3);
        for y in 0..240 {
            for x in 0..320 {
                packed.extend_from_slice(&peer_rgb(x, y, k % 8));
            }
        }
        let img = Image::from_packed(PixelCode::RGB, 320, 240, &packed).unwrap();
        writer.write(&img, Some(Stamp::new(k as i32, 1600000003.5 + k as f64)));
    }
    assert!(
        rt.block_on(writer.flush(Duration::from_secs(30))),
        "not all sent"
    );
    let line = lines
        .until(Duration::from_secs(70), |l| l.starts_with("received "))
        .expect("the C++ reader's summary");
    let got = common::cpp_peer::Received::parse(&line).unwrap_or_else(|| panic!("{line}"));
    // udp may lose images; what arrives must be YARP's image of its envelope's count.
    assert!(got.received > 0, "nothing arrived: {line}");
    assert_eq!(got.bad, 0, "images that differ from what we sent: {line}");
    assert!(got.first >= 0 && got.last < n as i64, "{line}");
    println!("{} of {n} images reached YARP's C++ reader", got.received);
    rt.block_on(writer.close()).unwrap();
    common::real_yarp::kill_group(&mut reader);
}

//! Interop with real YARP 3.5 over the mcast carrier, real writers into our input ports: real
//! `yarp write` and a real image writer (the YARP Python bindings), connected and disconnected
//! by the real `yarp connect`/`yarp disconnect`, with the real `yarpserver` handing out the
//! group. Each test runs in a private network namespace whose loopback carries multicast
//! (`common::netns`), so no datagram leaves it.
//!
//! Skipped, with a line saying so, when real YARP is not installed (`CAREFUL_YARP_BIN`) or no
//! namespace can be made (not root).

use crate::common;

use common::image_peer::{eventually, fifo, peer, WAIT};

use common::netns::in_private_net;
use common::real_yarp::{runtime, send_line, wait_registered, world, YarpWorld};
use std::time::Duration;
use yarp::input::InputPort;
use yarp::remote::admin_call;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;
use yarp_proto::image::PixelCode;
use yarp_proto::mcast::{BayerMethod, BayerOrder, Debayer};

#[test]
fn yarp_write_reaches_our_reader_over_mcast() {
    let test = "yarp_write_reaches_our_reader_over_mcast";
    if !in_private_net(module_path!(), test) {
        return;
    }
    let Some((mut w, names)) = world(test) else {
        return;
    };
    let rt = runtime();
    let reader = rt
        .block_on(InputPort::open("/imc/ours/r", &names, fifo()))
        .unwrap();
    let writer = w.spawn("yarp", &["write", "/imc/yw"]);
    wait_registered(&rt, &names, "/imc/yw");
    let out = w.yarp(&["connect", "/imc/yw", "/imc/ours/r", "mcast"]);
    assert!(
        out.contains("Added connection"),
        "yarp connect printed: {out}"
    );
    assert!(
        eventually(|| !reader.sources().is_empty()),
        "no mcast input"
    );
    let route = rt
        .block_on(admin_call(
            &names,
            "/imc/yw",
            &Bottle::parse_text("[list] [out] \"/imc/ours/r\""),
            WAIT,
        ))
        .unwrap();
    let ours = rt
        .block_on(admin_call(
            &names,
            "/imc/ours/r",
            &Bottle::parse_text("[list] [in] \"/imc/yw\""),
            WAIT,
        ))
        .unwrap();
    assert!(
        route.to_text().contains("(carrier mcast)"),
        "YARP's route: {route:?}"
    );
    assert_eq!(
        ours, route,
        "our [list] [in] describes the route as YARP's [list] [out] does"
    );
    for i in 0..3 {
        send_line(w.child(writer), &format!("{i} mcast (a b)"));
        let got = rt
            .block_on(reader.read_timeout(WAIT))
            .unwrap_or_else(|| panic!("message {i}: nothing arrived over mcast"));
        assert_eq!(
            got.bottle().unwrap(),
            Bottle::parse_text(&format!("{i} mcast (a b)"))
        );
        assert_eq!(
            (got.source.as_str(), got.carrier, got.debayer),
            ("/imc/yw", Carrier::Mcast, None)
        );
    }
    let out = w.yarp(&["disconnect", "/imc/yw", "/imc/ours/r"]);
    assert!(
        out.contains("Removed connection"),
        "yarp disconnect printed: {out}"
    );
    assert!(
        eventually(|| reader.sources().is_empty()),
        "mcast input still listed after yarp disconnect"
    );
    // Out of the group: what the writer sends now reaches nobody.
    send_line(w.child(writer), "after");
    assert!(rt
        .block_on(reader.read_timeout(Duration::from_millis(500)))
        .is_none());
    let stats = reader.udp_stats();
    assert_eq!((stats.messages, stats.dropped), (3, 0), "{stats:?}");
    rt.block_on(reader.close()).unwrap();
}

#[test]
fn images_and_bayer_qualifiers_from_a_real_yarp_writer_over_mcast() {
    let test = "images_and_bayer_qualifiers_from_a_real_yarp_writer_over_mcast";
    if !in_private_net(module_path!(), test) {
        return;
    }
    let Some((mut w, names)) = world(test) else {
        return;
    };
    let rt = runtime();
    let reader = rt
        .block_on(InputPort::open("/imc/ours/img", &names, fifo()))
        .unwrap();
    let n = 4u32;
    let count = n.to_string();
    // As icub-main's templates connect a Bayer camera: the reader is asked to demosaic.
    peer(
        &mut w,
        &[
            "write",
            "--name",
            "/imc/yimg",
            "--to",
            "/imc/ours/img",
            "--carrier",
            "mcast+recv.bayer+method.nearest",
            "--mono",
            "--n",
            &count,
        ],
    );
    for k in 0..n {
        let d = rt
            .block_on(reader.read_timeout(Duration::from_secs(30)))
            .unwrap_or_else(|| panic!("image {k} over mcast: {:?}", reader.udp_stats()));
        assert_eq!(d.carrier, Carrier::Mcast);
        assert_eq!(
            d.debayer,
            Some(Debayer {
                method: BayerMethod::Nearest,
                order: BayerOrder::Grbg,
                half: false
            })
        );
        let img = d.image().unwrap();
        assert_eq!(
            (img.code, img.width, img.height),
            (PixelCode::MONO, 320, 240)
        );
        assert_eq!(d.stamp.expect("envelope").count, k as i32);
        for (x, y) in [(0u32, 0u32), (319, 0), (17, 101), (319, 239)] {
            assert_eq!(
                img.row(y as usize)[x as usize],
                ((x + y + k) % 256) as u8,
                "image {k} pixel ({x},{y})"
            );
        }
    }
    assert_eq!(reader.udp_stats().dropped, 0);
    rt.block_on(reader.close()).unwrap();
}

#[test]
fn our_name_server_hands_a_real_yarp_writer_its_group() {
    let test = "our_name_server_hands_a_real_yarp_writer_its_group";
    if !in_private_net(module_path!(), test) {
        return;
    }
    let Some(bin) = common::real_yarp::require_yarp(test) else {
        return;
    };
    let rt = runtime();
    let (server, mut w, names) = common::real_yarp::our_server_world(&rt, bin);
    let reader = rt
        .block_on(InputPort::open("/imc/ours/n", &names, fifo()))
        .unwrap();
    let writer = w.spawn("yarp", &["write", "/imc/yw2"]);
    wait_registered(&rt, &names, "/imc/yw2");
    let out = w.yarp(&["connect", "/imc/yw2", "/imc/ours/n", "mcast"]);
    assert!(
        out.contains("Added connection"),
        "yarp connect printed: {out}"
    );
    send_line(w.child(writer), "over our group");
    let got = rt
        .block_on(reader.read_timeout(WAIT))
        .expect("nothing arrived over mcast");
    assert_eq!(got.bottle().unwrap(), Bottle::parse_text("over our group"));
    assert_eq!(got.carrier, Carrier::Mcast);
    // The writer asked our server for a group (YARP's McastCarrier registers `...` as mcast);
    // its registration names one from the 224.1.x.y block NameDb hands out.
    let groups: Vec<_> = server
        .names()
        .into_iter()
        .filter_map(|n| server.lookup(&n))
        .filter(|r| r.carrier == "mcast" && r.host.starts_with("224.1."))
        .collect();
    assert_eq!(groups.len(), 1, "{:?}", server.names());
    rt.block_on(reader.close()).unwrap();
    rt.block_on(server.shutdown());
}

#[test]
fn real_yarp_detect_finds_our_name_server_and_we_find_yarpserver() {
    let test = "real_yarp_detect_finds_our_name_server_and_we_find_yarpserver";
    if !in_private_net(module_path!(), test) {
        return;
    }
    let Some(bin) = common::real_yarp::require_yarp(test) else {
        return;
    };
    let rt = runtime();
    // Ours, away from 10000, and no conf file: `yarp detect` has to ask the group.
    let (server, w, _) = common::real_yarp::our_server_world(&rt, bin.clone());
    let port = server.local_addr().port();
    std::fs::remove_file(w.conf_dir().join("yarp.conf")).unwrap();
    let out = w.yarp(&["detect"]);
    assert!(
        out.contains(&format!("/root is available at ip 127.0.0.1 port {port}")),
        "yarp detect printed: {out}"
    );
    rt.block_on(server.shutdown());
    // Theirs: a real yarpserver, found by our query.
    let port = common::real_yarp::free_port_block();
    let mut theirs = YarpWorld::new(bin, port);
    theirs.start_real_server();
    let found = rt
        .block_on(yarp::discovery::detect(
            "/root",
            std::net::Ipv4Addr::UNSPECIFIED,
            Duration::from_secs(5),
        ))
        .unwrap()
        .expect("yarpserver answered");
    assert_eq!((found.host.as_str(), found.port), ("127.0.0.1", port));
    // A namespace nobody serves: no answer, within the wait.
    let none = rt
        .block_on(yarp::discovery::detect(
            "/nobody",
            std::net::Ipv4Addr::UNSPECIFIED,
            Duration::from_millis(500),
        ))
        .unwrap();
    assert_eq!(none, None);
}

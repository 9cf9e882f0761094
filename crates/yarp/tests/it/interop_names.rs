//! Interop with real YARP 3.5, name-client side: our name client against the real `yarpserver`
//! (`docs/yarp-protocol.md` §11, scenario 1; real tools against our server are in
//! `tests/it/nameserver.rs`).
//!
//! Skipped, with a line saying so, when real YARP is not installed (`CAREFUL_YARP_BIN`).

use crate::common;

use common::real_yarp::{free_port_block, require_yarp, YarpWorld};
use yarp::nameclient::NameClient;

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn our_name_client_works_against_real_yarpserver() {
    let Some(bin) = require_yarp("our_name_client_works_against_real_yarpserver") else {
        return;
    };
    let rt = runtime();
    let port = free_port_block();
    let mut world = YarpWorld::new(bin, port);
    world.start_real_server();
    let client = NameClient::new("127.0.0.1", port);

    let root = rt
        .block_on(client.query("/root"))
        .unwrap()
        .expect("/root is registered");
    assert_eq!(root.port, port);

    let reg = rt.block_on(client.register("/itest/ours")).unwrap();
    assert_eq!(reg.name, "/itest/ours");
    assert!(
        reg.port >= port + 2,
        "real yarpserver allocates from P+2: {reg:?}"
    );
    let q = world.yarp(&["name", "query", "/itest/ours"]);
    assert!(
        q.contains(&format!("port {}", reg.port)),
        "yarp name query printed: {q}"
    );

    let explicit = rt
        .block_on(client.register_at("/itest/fixed", "127.0.0.1", port + 15))
        .unwrap();
    assert_eq!(explicit.port, port + 15);

    let listed = rt.block_on(client.list()).unwrap();
    assert!(listed.iter().any(|r| r.name == "/itest/ours"));
    assert!(listed.iter().any(|r| r.name == "/itest/fixed"));

    rt.block_on(client.unregister("/itest/ours")).unwrap();
    assert_eq!(rt.block_on(client.query("/itest/ours")).unwrap(), None);
    let after = world.yarp(&["name", "list"]);
    assert!(!after.contains("/itest/ours"), "{after}");
}

/// Our port opened on the real `yarpserver` tells it what YARP's ports tell it (§1.5): `yarp
/// name get` shows our carriers, addresses and pid; the real server's `/net=` choice picks from
/// the `ips` we sent, as ours does (`tests/it/addresses.rs`); and YARP's full register form with
/// the host `YARP_IP` chooses is taken as is.
#[test]
fn our_ports_registration_is_what_real_yarpserver_expects() {
    let Some(bin) = require_yarp("our_ports_registration_is_what_real_yarpserver_expects") else {
        return;
    };
    let rt = runtime();
    let port = free_port_block();
    let mut world = YarpWorld::new(bin, port);
    world.start_real_server();
    let client = NameClient::new("127.0.0.1", port);
    let out = rt
        .block_on(yarp::output::OutputPort::open(
            "/itest/props",
            &client,
            yarp::port::PortOptions::default(),
        ))
        .unwrap();
    let get = |key: &str| world.yarp(&["name", "get", "/itest/props", key]);
    let pid = get("process");
    assert!(
        pid.contains(&format!("= {}", std::process::id())),
        "yarp name get process printed: {pid}"
    );
    let accepts = get("accepts");
    for c in ["tcp", "fast_tcp", "text", "text_ack", "udp"] {
        assert!(
            accepts.split_whitespace().any(|w| w == c),
            "{c} missing: {accepts}"
        );
    }
    let ips = get("ips");
    assert!(
        ips.contains("127.0.0.1"),
        "yarp name get ips printed: {ips}"
    );
    let chosen = rt
        .block_on(client.query("/net=127.0.0./itest/props"))
        .unwrap()
        .expect("registered");
    assert_eq!(
        (chosen.name.as_str(), chosen.host.as_str()),
        ("/itest/props", "127.0.0.1")
    );
    rt.block_on(out.close()).unwrap();

    let with_prefix = NameClient::new("127.0.0.1", port).with_own_address(
        yarp_proto::address::AddressWanted::new(None, Some("127.".into())),
    );
    let reg = rt
        .block_on(with_prefix.register("/itest/prefixed"))
        .unwrap();
    assert_eq!(reg.host, "127.0.0.1");
    assert!(reg.port >= port + 2, "allocated by the server: {reg:?}");
}

/// Real YARP against our name server when a live port on another host holds the name
/// (yarp#2520): `yarp read` cannot register it, says so and exits, and the holder keeps it;
/// once the holder is gone, the same `yarp read` opens. On loopback our port registers from
/// 127.0.0.2 (another "host"), real YARP comes from 127.0.0.1.
#[test]
fn real_yarp_is_refused_a_name_a_live_port_elsewhere_holds() {
    let Some(bin) = require_yarp("real_yarp_is_refused_a_name_a_live_port_elsewhere_holds") else {
        return;
    };
    let rt = runtime();
    let (server, mut world, names) = common::real_yarp::our_server_world(&rt, bin);
    let elsewhere = names.with_local_ip(Some("127.0.0.2".parse().unwrap()));
    let holder = rt
        .block_on(yarp::output::OutputPort::open(
            "/itest/held",
            &elsewhere,
            yarp::port::PortOptions::default(),
        ))
        .unwrap();
    let held = server.lookup("/itest/held").unwrap();
    assert_eq!(held.host, "127.0.0.2");
    let out = world.yarp_output(&["read", "/itest/held"]);
    assert_eq!(
        server.lookup("/itest/held"),
        Some(held),
        "yarp read said: {out}"
    );
    // YARP 3.5 gives up on the port and exits (with status 0): "Port /itest/held failed to
    // activate (invalid address)", as for any registration that returns no address.
    assert!(
        out.stderr.contains("failed to activate"),
        "yarp read said: {out}"
    );
    rt.block_on(holder.close()).unwrap();
    let r = world.spawn("yarp", &["read", "/itest/held"]);
    common::real_yarp::wait_registered(
        &rt,
        &NameClient::new("127.0.0.1", server.local_addr().port()),
        "/itest/held",
    );
    assert_eq!(server.lookup("/itest/held").unwrap().host, "127.0.0.1");
    // Stopped while the server still runs, YARP closes its port and unregisters (the entry
    // point exits first; the real binary goes on until it has, and would hang on a server that
    // is gone).
    common::real_yarp::kill_group(world.child(r));
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while server.lookup("/itest/held").is_some() && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    rt.block_on(server.shutdown());
}

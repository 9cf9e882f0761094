//! Interop with real YARP 3.5, name-server side: real `yarp` tools against our embedded name
//! server, and our name client against the real `yarpserver` (protocol notes §11, scenarios 1–2).
//!
//! Skipped, with a line saying so, when real YARP is not installed (`CAREFUL_YARP_BIN`).

mod common;

use careful::yarp::net::nameclient::NameClient;
use careful::yarp::net::nameserver::NameServer;
use common::real_yarp::{free_port_block, require_yarp, send_line, Lines, YarpWorld};
use std::time::Duration;

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn real_yarp_tools_work_against_our_name_server() {
    let Some(bin) = require_yarp("real_yarp_tools_work_against_our_name_server") else {
        return;
    };
    let rt = runtime();
    let port = free_port_block();
    let server = rt.block_on(NameServer::bind(("127.0.0.1", port))).unwrap();
    let mut world = YarpWorld::new(bin, port);

    let list = world.yarp(&["name", "list"]);
    assert!(list.contains("registration name /root ip 127.0.0.1"), "yarp name list printed:\n{list}");

    // A real writer and a real reader, registered with our server, connected by the real tool.
    let reader = world.spawn("yarp", &["read", "/itest/r"]);
    let reader_out = Lines::of(world.child(reader));
    let writer = world.spawn("yarp", &["write", "/itest/w"]);
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while (server.lookup("/itest/r").is_none() || server.lookup("/itest/w").is_none())
        && std::time::Instant::now() < deadline
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let r = server.lookup("/itest/r").expect("yarp read registered with our server");
    assert_eq!(r.host, "127.0.0.1");
    assert!(r.port > port, "ports are allocated above the server's");

    let q = world.yarp(&["name", "query", "/itest/r"]);
    assert!(q.contains(&format!("port {}", r.port)), "yarp name query printed: {q}");

    let out = world.yarp(&["connect", "/itest/w", "/itest/r"]);
    assert!(out.contains("Added connection"), "yarp connect printed: {out}");
    std::thread::sleep(Duration::from_millis(300));
    send_line(world.child(writer), "1 2.5 hello (3 4) [ok]");
    let got = reader_out.until(Duration::from_secs(10), |l| l.contains("hello"));
    assert_eq!(got.as_deref(), Some("1 2.5 hello (3 4) [ok]"));

    let names = world.yarp(&["name", "list"]);
    assert!(names.contains("/itest/w") && names.contains("/itest/r"), "{names}");
    drop(world);
    rt.block_on(server.shutdown());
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

    let root = rt.block_on(client.query("/root")).unwrap().expect("/root is registered");
    assert_eq!(root.port, port);

    let reg = rt.block_on(client.register("/itest/ours")).unwrap();
    assert_eq!(reg.name, "/itest/ours");
    assert!(reg.port >= port + 2, "real yarpserver allocates from P+2: {reg:?}");
    let q = world.yarp(&["name", "query", "/itest/ours"]);
    assert!(q.contains(&format!("port {}", reg.port)), "yarp name query printed: {q}");

    let explicit = rt.block_on(client.register_at("/itest/fixed", "127.0.0.1", port + 15)).unwrap();
    assert_eq!(explicit.port, port + 15);

    let listed = rt.block_on(client.list()).unwrap();
    assert!(listed.iter().any(|r| r.name == "/itest/ours"));
    assert!(listed.iter().any(|r| r.name == "/itest/fixed"));

    rt.block_on(client.unregister("/itest/ours")).unwrap();
    assert_eq!(rt.block_on(client.query("/itest/ours")).unwrap(), None);
    let after = world.yarp(&["name", "list"]);
    assert!(!after.contains("/itest/ours"), "{after}");
}

//! `careful yarp detect [--write]` against a real YARP 3.5 `yarpserver`, found by multicast as
//! `yarp detect` finds it, in a private network namespace whose loopback carries multicast
//! (`crates/yarp/tests/it/common/netns.rs`). Skipped, saying why, without real YARP or root.

use crate::common::netns;
use crate::common::real_yarp;

use std::process::Command;

#[test]
fn careful_yarp_detect_finds_yarpserver_and_writes_the_conf() {
    let test = "careful_yarp_detect_finds_yarpserver_and_writes_the_conf";
    if !netns::in_private_net(module_path!(), test) {
        return;
    }
    let Some(bin) = real_yarp::require_yarp(test) else {
        return;
    };
    let port = real_yarp::free_port_block();
    let mut w = real_yarp::YarpWorld::new(bin, port);
    w.start_real_server();
    let conf = w.conf_dir().join("yarp.conf");
    std::fs::remove_file(&conf).unwrap();
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_careful"))
            .args(["yarp", "detect"])
            .args(args)
            .env("YARP_CONFIG_HOME", w.conf_dir())
            .env_remove("YARP_NAMESPACE")
            .output()
            .unwrap()
    };
    let out = run(&["--write"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains(&format!("/root is available at ip 127.0.0.1 port {port}")),
        "{text}"
    );
    assert_eq!(
        std::fs::read_to_string(&conf)
            .unwrap()
            .split_whitespace()
            .collect::<Vec<_>>(),
        ["127.0.0.1", &port.to_string(), "yarp"]
    );
    // Another namespace: nobody answers, and it says what to do.
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["yarp", "detect", "--timeout", "0.5"])
        .env("YARP_CONFIG_HOME", w.conf_dir())
        .env("YARP_NAMESPACE", "/nobody")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no name server for /nobody answered"), "{err}");
}

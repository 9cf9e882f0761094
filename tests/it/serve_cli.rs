//! `careful serve` as a user runs it: the binary, a `.ini` file with the command line overriding
//! it, the name server `yarp.conf` names, `status` over its rpc port, and SIGTERM closing the ports
//! and unregistering them.

use careful::experiment::ports::ServicePort;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::rpc::RpcClient;
use yarp_proto::bottle::{Bottle, Value};

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

async fn registered(names: &NameClient, prefix: &str) -> usize {
    let mut n = 0;
    for p in ServicePort::ALL {
        if let Ok(Some(_)) = names.query(&p.name(prefix)).await {
            n += 1;
        }
    }
    n
}

#[test]
fn serve_reads_its_ini_answers_status_and_closes_on_sigterm() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let home = tempfile::tempdir().unwrap();
    let server = rt.block_on(NameServer::bind("127.0.0.1:0")).unwrap();
    let port = server.local_addr().port();
    std::fs::write(
        home.path().join("yarp.conf"),
        format!("127.0.0.1 {port} yarp\n"),
    )
    .unwrap();
    let ini = home.path().join("careful.ini");
    std::fs::write(
        &ini,
        format!(
            "# lab set-up\nname /lab\nmodels \"{}\"\n[align]\nsilence_s 2 // seconds\n",
            models_dir().display()
        ),
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["serve", "--from", ini.to_str().unwrap(), "--name", "/cli"])
        .env("YARP_CONFIG_HOME", home.path())
        .env_remove("YARP_NAMESPACE")
        .env("RUST_LOG", "info")
        .stderr(Stdio::piped())
        .spawn()
        .expect("start careful serve");
    let names = NameClient::new("127.0.0.1", port);
    let up = rt.block_on(async {
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            if registered(&names, "/cli").await == ServicePort::ALL.len() {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        false
    });
    if !up {
        let _ = child.kill();
        let mut err = String::new();
        let _ = child.stderr.take().unwrap().read_to_string(&mut err);
        panic!("careful serve never registered its ports:\n{err}");
    }
    rt.block_on(async {
        // The command line's --name won over the file's.
        assert_eq!(registered(&names, "/lab").await, 0);
        let mut client =
            RpcClient::connect(&names, "/cli/rpc", "/test/rpc", Duration::from_secs(5))
                .await
                .unwrap();
        let status = client.call(&Bottle::parse_text("status")).await.unwrap();
        let lines: Vec<String> = status
            .iter()
            .filter_map(|v| match v {
                Value::String(s) => Some(s.clone()),
                _ => None,
            })
            .collect();
        assert!(
            lines.iter().any(|l| l.starts_with("models loaded: ")),
            "{lines:?}"
        );
        assert!(
            lines.iter().any(|l| l.contains("/cli/mocap:i")),
            "{lines:?}"
        );
        client.close().await.unwrap();
    });
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "careful serve did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "exit {status:?}:\n{err}");
    assert!(err.contains("SIGTERM"), "{err}");
    rt.block_on(async {
        assert_eq!(
            registered(&names, "/cli").await,
            0,
            "ports still registered after SIGTERM:\n{err}"
        );
        server.shutdown().await;
    });
}

#[test]
fn serve_without_models_says_where_it_looked_and_how_to_get_them() {
    let home = tempfile::tempdir().unwrap();
    let empty = home.path().join("no-models");
    std::fs::create_dir(&empty).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["serve", "--models", empty.to_str().unwrap()])
        .env("YARP_CONFIG_HOME", home.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-models"), "{err}");
    assert!(err.contains("careful serve:"), "{err}");
}

/// Waits for a child to exit, up to `secs`; kills it (and fails) past that.
fn wait_exit(child: &mut std::process::Child, secs: u64, what: &str) -> std::process::ExitStatus {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            panic!("{what} did not exit within {secs} s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_second_serve_under_the_same_name_is_refused_and_the_first_still_answers() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let home = tempfile::tempdir().unwrap();
    let server = rt.block_on(NameServer::bind("127.0.0.1:0")).unwrap();
    let port = server.local_addr().port();
    std::fs::write(
        home.path().join("yarp.conf"),
        format!("127.0.0.1 {port} yarp\n"),
    )
    .unwrap();
    let models = models_dir();
    let serve = |extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_careful"));
        c.args([
            "serve",
            "--name",
            "/dup",
            "--camera-cpus",
            "off",
            "--models",
        ])
        .arg(&models)
        .args(extra)
        .env("YARP_CONFIG_HOME", home.path())
        .env_remove("YARP_NAMESPACE")
        .env("RUST_LOG", "info")
        .stderr(Stdio::piped());
        c
    };
    let mut first = serve(&["--check-registration-s", "0.2"]).spawn().unwrap();
    // The first's log, read as it comes: the test waits for what it must say before going on.
    let first_log = Arc::new(Mutex::new(String::new()));
    let first_reader = {
        let log = Arc::clone(&first_log);
        let mut stderr = first.stderr.take().unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = stderr.read(&mut buf) {
                if n == 0 {
                    break;
                }
                log.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        })
    };
    let first_said = |what: &str| first_log.lock().unwrap().contains(what);
    let names = NameClient::new("127.0.0.1", port);
    let rpc_addr = |names: NameClient| async move {
        names.query("/dup/rpc").await.ok().flatten().map(|r| r.port)
    };
    let up = rt.block_on(async {
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            if registered(&names, "/dup").await == ServicePort::ALL.len() {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        false
    });
    assert!(up, "the first careful serve never registered its ports");
    let first_rpc = rt.block_on(rpc_addr(names.clone())).unwrap();

    // The second: refused, saying who holds the name and what to do.
    let mut second = serve(&[]).spawn().unwrap();
    let status = wait_exit(&mut second, 60, "the second careful serve");
    let mut err = String::new();
    second
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(!status.success(), "the second one started:\n{err}");
    for want in [
        "is held by a running port at 127.0.0.1:",
        "--name",
        "--take-over",
    ] {
        assert!(err.contains(want), "{want:?} not in:\n{err}");
    }
    let status_of_first = |names: NameClient| async move {
        let mut c = RpcClient::connect(&names, "/dup/rpc", "/test/rpc", Duration::from_secs(5))
            .await
            .unwrap();
        let reply = c.call(&Bottle::parse_text("status")).await.unwrap();
        c.close().await.unwrap();
        reply.to_text()
    };
    rt.block_on(async {
        // The names still lead to the first, and it answers.
        assert_eq!(rpc_addr(names.clone()).await, Some(first_rpc));
        let st = status_of_first(names.clone()).await;
        assert!(st.contains("run 1"), "{st}");
    });

    // --take-over registers over it; when that one stops, the first registers its names again.
    let mut third = serve(&["--take-over"]).spawn().unwrap();
    rt.block_on(async {
        let deadline = Instant::now() + Duration::from_secs(60);
        while rpc_addr(names.clone()).await == Some(first_rpc) {
            assert!(Instant::now() < deadline, "--take-over never registered");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    // The first notices (its check runs every 0.2 s) before the third goes away again.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !(first_said("is now registered at") && first_said("by another port")) {
        assert!(
            Instant::now() < deadline,
            "the first did not say its names were taken:\n{}",
            first_log.lock().unwrap()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Command::new("kill")
        .args(["-TERM", &third.id().to_string()])
        .status()
        .unwrap();
    let third_status = wait_exit(&mut third, 30, "the --take-over one");
    let mut third_err = String::new();
    let _ = third.stderr.take().unwrap().read_to_string(&mut third_err);
    assert!(third_status.success(), "{third_status}:\n{third_err}");
    assert!(
        third_err.contains("--take-over: registering"),
        "{third_err}"
    );
    rt.block_on(async {
        let deadline = Instant::now() + Duration::from_secs(30);
        while rpc_addr(names.clone()).await != Some(first_rpc) {
            assert!(
                Instant::now() < deadline,
                "the first never registered again"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert!(status_of_first(names.clone()).await.contains("run 1"));
    });
    Command::new("kill")
        .args(["-TERM", &first.id().to_string()])
        .status()
        .unwrap();
    let ok = wait_exit(&mut first, 30, "the first careful serve");
    first_reader.join().unwrap();
    assert!(ok.success(), "{}", first_log.lock().unwrap());
    rt.block_on(server.shutdown());
}

#[test]
fn a_log_level_that_is_not_one_is_refused_saying_what_to_give() {
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args([
            "--log",
            "careful=loud",
            "segment-report",
            "/nonexistent-session",
        ])
        .output()
        .expect("run careful");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--log \"careful=loud\""), "{err}");
    assert!(err.contains("error, warn, info, debug or trace"), "{err}");
}

/// `--ip` names the address the ports register at (a host with several interfaces, yarp#143);
/// one that is not this host's is refused before anything opens, naming the interfaces.
#[test]
fn serve_registers_its_ports_at_the_address_ip_names_and_refuses_a_foreign_one() {
    let home = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["serve", "--ip", "192.0.2.254", "--models"])
        .arg(models_dir())
        .env("YARP_CONFIG_HOME", home.path())
        .env_remove("YARP_NAMESPACE")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--ip 192.0.2.254") && err.contains("127.0.0.1"),
        "names the flag and this host's addresses: {err}"
    );

    // A server on loopback fills `...` with 127.0.0.1: what the ports register at is --ip's.
    let Some(ip) = yarp::addr::interfaces()
        .unwrap()
        .into_iter()
        .find(|i| i.ip.is_ipv4() && !i.ip.is_loopback())
        .map(|i| i.ip.to_string())
    else {
        println!("SKIPPED the --ip registration: this host has no IPv4 address but loopback");
        return;
    };
    let rt = tokio::runtime::Runtime::new().unwrap();
    let server = rt.block_on(NameServer::bind("127.0.0.1:0")).unwrap();
    let port = server.local_addr().port();
    std::fs::write(
        home.path().join("yarp.conf"),
        format!("127.0.0.1 {port} yarp\n"),
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["serve", "--name", "/ipt", "--ip", &ip, "--models"])
        .arg(models_dir())
        .env("YARP_CONFIG_HOME", home.path())
        .env_remove("YARP_NAMESPACE")
        .env_remove("YARP_IP")
        .stderr(Stdio::null())
        .spawn()
        .expect("start careful serve");
    let names = NameClient::new("127.0.0.1", port);
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut hosts = Vec::new();
    while Instant::now() < deadline && hosts.len() < ServicePort::ALL.len() {
        hosts.clear();
        for p in ServicePort::ALL {
            if let Ok(Some(r)) = rt.block_on(names.query(&p.name("/ipt"))) {
                hosts.push(r.host);
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(hosts.len(), ServicePort::ALL.len(), "registered: {hosts:?}");
    assert!(hosts.iter().all(|h| *h == ip), "{hosts:?}, wanted {ip}");
}

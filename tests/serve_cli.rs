//! `careful serve` as a user runs it: the binary, a `.ini` file with the command line overriding
//! it, the name server `yarp.conf` names, `status` over its rpc port, and SIGTERM closing the ports
//! and unregistering them.

use careful::experiment::ports::ServicePort;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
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

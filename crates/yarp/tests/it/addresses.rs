//! Addresses as labs need them (issue 19 item 4), on real loopback TCP: Linux routes all of
//! 127.0.0.0/8 to `lo`, so clients bound to 127.0.0.2 and 127.0.0.3 act as two other hosts.
//!
//! - a name held by a live port on another host is refused to a newcomer (yarp#2520), with an
//!   error on our client that names the holder; a dead holder, or the same host, is replaced;
//! - a port's registration as YARP's client makes it (§1.5): the full `register` form with the
//!   host `YARP_IP` chooses, then `set offers`, `accepts`, `ips`, `process`, each on its own
//!   connection, which the name server answers and `query /net=PREFIX/NAME` uses;
//! - the name server bound to all interfaces registers itself at an address chosen as a port's.

use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpListener;
use yarp::input::InputPort;
use yarp::nameclient::{NameClient, NameClientError};
use yarp::nameserver::{NameServer, NameServerConfig, NameServerHandle};
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp::remote::PortError;
use yarp_proto::address::AddressWanted;

fn ip(s: &str) -> IpAddr {
    s.parse().unwrap()
}

async fn server(config: NameServerConfig) -> NameServerHandle {
    NameServer::bind_with("127.0.0.1:0", config).await.unwrap()
}

/// A client of `ns` whose connections come from `from` (another "host" on loopback).
fn client_from(ns: &NameServerHandle, from: &str) -> NameClient {
    NameClient::new("127.0.0.1", ns.local_addr().port()).with_local_ip(Some(ip(from)))
}

/// A port number on `host` where nothing listens (bound, then closed).
async fn dead_port(host: &str) -> u16 {
    let l = TcpListener::bind((host, 0)).await.unwrap();
    l.local_addr().unwrap().port()
}

/// Everything logged on this thread while the guard lives (a `#[tokio::test]` runs the server's
/// tasks on the test's own thread).
fn capture_log() -> (Arc<Mutex<Vec<u8>>>, tracing::subscriber::DefaultGuard) {
    #[derive(Clone)]
    struct Sink(Arc<Mutex<Vec<u8>>>);
    impl std::io::Write for Sink {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let buf: Arc<Mutex<Vec<u8>>> = Arc::default();
    let sink = Sink(buf.clone());
    let subscriber = tracing_subscriber::fmt()
        .with_ansi(false)
        .with_writer(move || sink.clone())
        .finish();
    (buf, tracing::subscriber::set_default(subscriber))
}

#[tokio::test]
async fn a_live_port_on_another_host_keeps_its_name() {
    let (log, _guard) = capture_log();
    let ns = server(NameServerConfig::default()).await;
    let host_a = client_from(&ns, "127.0.0.2");
    let holder = OutputPort::open("/lab/cam:o", &host_a, PortOptions::default())
        .await
        .unwrap();
    let held = ns.lookup("/lab/cam:o").unwrap();
    assert_eq!(
        held.host, "127.0.0.2",
        "registered at the address the server saw"
    );
    assert_eq!(holder.addr(), SocketAddr::new(ip("127.0.0.2"), held.port));

    // Host B asks for the same name: refused, with the holder's address in the error.
    let host_b = client_from(&ns, "127.0.0.3");
    let err = host_b.register("/lab/cam:o").await.unwrap_err();
    let NameClientError::Refused { name, reason, .. } = &err else {
        panic!("expected a refusal, got {err:?}");
    };
    assert_eq!(name, "/lab/cam:o");
    let at = format!("127.0.0.2:{}", held.port);
    assert!(reason.contains(&at), "{reason}");
    assert!(
        err.to_string().contains("refused to register /lab/cam:o"),
        "{err}"
    );
    // The server's log names the request's host and the holder's address.
    let logged = String::from_utf8(log.lock().unwrap().clone()).unwrap();
    let line = logged
        .lines()
        .find(|l| l.contains("refused `register /lab/cam:o`"))
        .unwrap_or_else(|| panic!("no refusal in the log:\n{logged}"));
    assert!(
        line.contains("from 127.0.0.3") && line.contains(&at),
        "{line}"
    );
    // A port opened there fails the same way, and the holder keeps its registration.
    let port_err = InputPort::open("/lab/cam:o", &host_b, PortOptions::default())
        .await
        .err()
        .expect("the second port is refused");
    assert!(
        matches!(port_err, PortError::Names(NameClientError::Refused { .. })),
        "{port_err}"
    );
    assert_eq!(ns.lookup("/lab/cam:o"), Some(held.clone()));
    // The explicit form from elsewhere is refused too.
    let err = host_b
        .register_at("/lab/cam:o", "127.0.0.3", 10999)
        .await
        .unwrap_err();
    assert!(matches!(err, NameClientError::Refused { .. }), "{err}");

    // Host A itself may register the name again (a restarted module, as YARP allows).
    let again = host_a.register("/lab/cam:o").await.unwrap();
    assert_eq!(again.host, "127.0.0.2");

    // Once the holder is gone, host B takes the name.
    holder.close().await.unwrap();
    let _ = host_a
        .register_at("/lab/cam:o", "127.0.0.2", held.port)
        .await;
    let taken = host_b.register("/lab/cam:o").await.unwrap();
    assert_eq!(taken.host, "127.0.0.3");
    ns.shutdown().await;
}

#[tokio::test]
async fn a_dead_holder_elsewhere_is_replaced_as_yarp_does() {
    let ns = server(NameServerConfig::default()).await;
    let host_a = client_from(&ns, "127.0.0.2");
    let gone = dead_port("127.0.0.2").await;
    host_a
        .register_at("/lab/crashed", "127.0.0.2", gone)
        .await
        .unwrap();
    let host_b = client_from(&ns, "127.0.0.3");
    let r = host_b.register("/lab/crashed").await.unwrap();
    assert_eq!(r.host, "127.0.0.3");
    assert_eq!(ns.lookup("/lab/crashed").unwrap().host, "127.0.0.3");
    ns.shutdown().await;
}

#[tokio::test]
async fn without_the_probe_a_live_holder_is_replaced_as_yarpserver_does() {
    let ns = server(NameServerConfig {
        holder_probe: None,
        ..NameServerConfig::default()
    })
    .await;
    let host_a = client_from(&ns, "127.0.0.2");
    let holder = OutputPort::open("/lab/x", &host_a, PortOptions::default())
        .await
        .unwrap();
    let r = client_from(&ns, "127.0.0.3")
        .register("/lab/x")
        .await
        .unwrap();
    assert_eq!(r.host, "127.0.0.3");
    drop(holder);
    ns.shutdown().await;
}

/// A port opened with `YARP_IP=127.`: the full register form names the chosen address, and the
/// four `set`s follow, each on its own connection (a recording mock name server shows the exact
/// requests); then the same against our name server, which answers them.
#[tokio::test]
async fn a_port_registers_as_yarps_client_does() {
    let log: Arc<Mutex<Vec<String>>> = Arc::default();
    let mock = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let mock_port = mock.local_addr().unwrap().port();
    let port_number = dead_port("127.0.0.1").await;
    let seen = log.clone();
    let server = tokio::spawn(async move {
        loop {
            let (s, _) = mock.accept().await.unwrap();
            let mut s = BufReader::new(s);
            let mut line = String::new();
            s.read_line(&mut line).await.unwrap();
            let line = line.trim_end().to_string();
            let words: Vec<&str> = line.split_whitespace().collect();
            let reply = match words.get(1).copied() {
                Some("register") => format!(
                    "registration name {} ip 127.0.0.1 port {port_number} type tcp\r\n*** end of message\r\n",
                    words[2]
                ),
                Some("announce") => "[ok]\r\n".to_string(),
                _ => "*** end of message\r\n".to_string(),
            };
            seen.lock().unwrap().push(line);
            s.get_mut().write_all(reply.as_bytes()).await.unwrap();
        }
    });
    let names = NameClient::new("127.0.0.1", mock_port)
        .with_own_address(AddressWanted::new(None, Some("127.".into())));
    let port = InputPort::open("/mock/in", &names, PortOptions::default())
        .await
        .unwrap();
    assert_eq!(port.addr(), SocketAddr::new(ip("127.0.0.1"), port_number));
    let got = log.lock().unwrap().clone();
    assert_eq!(got[0], "NAME_SERVER register /mock/in ... 127.0.0.1 ...");
    let carriers = "tcp fast_tcp text text_ack udp http";
    let pid = std::process::id();
    for want in [
        format!("NAME_SERVER set /mock/in offers {carriers}"),
        format!("NAME_SERVER set /mock/in accepts {carriers}"),
        format!("NAME_SERVER set /mock/in process {pid}"),
    ] {
        assert!(got.contains(&want), "{want:?} not in {got:?}");
    }
    let ips = got
        .iter()
        .find(|l| l.starts_with("NAME_SERVER set /mock/in ips "))
        .unwrap_or_else(|| panic!("no `set ips` in {got:?}"));
    assert!(ips.split(' ').any(|w| w == "127.0.0.1"), "{ips}");
    assert_eq!(got.last().unwrap(), "NAME_SERVER announce /mock/in");
    assert_eq!(
        got.len(),
        6,
        "register, 4 sets, announce, one connection each: {got:?}"
    );
    drop(port);
    server.abort();

    // Our name server stores what the port told it, and `/net=` queries choose from `ips`.
    let ns = server_with_default().await;
    let names = NameClient::new("127.0.0.1", ns.local_addr().port());
    let port = OutputPort::open("/props/out", &names, PortOptions::default())
        .await
        .unwrap();
    let get = |key: &'static str| {
        let names = names.clone();
        async move { names.get("/props/out", key).await.unwrap().unwrap() }
    };
    assert_eq!(get("process").await, [pid.to_string()]);
    assert_eq!(
        get("accepts").await,
        ["fast_tcp", "http", "tcp", "text", "text_ack", "udp"]
    );
    let ips = get("ips").await;
    assert!(ips.contains(&"127.0.0.1".to_string()), "{ips:?}");
    let local = yarp::addr::local_ips().unwrap();
    assert_eq!(ips.len(), local.len(), "{ips:?} vs {local:?}");
    let chosen = names
        .query("/net=127.0.0./props/out")
        .await
        .unwrap()
        .unwrap();
    assert_eq!(
        (chosen.name.as_str(), chosen.host.as_str()),
        ("/props/out", "127.0.0.1")
    );
    // A network the port has no address on: its registered host.
    let other = names
        .query("/net=203.0.113./props/out")
        .await
        .unwrap()
        .unwrap();
    assert_eq!(other.host, "127.0.0.1");
    port.close().await.unwrap();
    ns.shutdown().await;
}

async fn server_with_default() -> NameServerHandle {
    server(NameServerConfig::default()).await
}

#[tokio::test]
async fn a_yarp_ip_that_matches_nothing_is_a_clear_error() {
    let ns = server_with_default().await;
    let names = NameClient::new("127.0.0.1", ns.local_addr().port())
        .with_own_address(AddressWanted::new(None, Some("203.0.113.".into())));
    let err = names.register("/nowhere").await.unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, NameClientError::OwnAddress(_)), "{err:?}");
    assert!(text.contains("YARP_IP=203.0.113."), "{text}");
    assert!(
        text.contains("127.0.0.1"),
        "the interfaces seen are listed: {text}"
    );
    assert!(ns.lookup("/nowhere").is_none(), "nothing was sent");
    let port_err = OutputPort::open("/nowhere", &names, PortOptions::default())
        .await
        .err()
        .expect("the port cannot open");
    assert!(
        port_err.to_string().contains("YARP_IP=203.0.113."),
        "{port_err}"
    );
    ns.shutdown().await;
}

/// Without multicast discovery: these servers listen on every interface, and need not answer
/// `yarp detect` on the machine's real networks.
fn quiet(config: NameServerConfig) -> NameServerConfig {
    NameServerConfig {
        discovery: false,
        ..config
    }
}

/// Bound to every interface and told no address, the server registers itself at the one a
/// port would choose (never a docker bridge); a prefix picks another; one that matches
/// nothing stops it binding.
#[tokio::test]
async fn a_server_on_every_interface_registers_an_address_of_its_own() {
    let want = yarp::addr::own_address(&AddressWanted::default()).unwrap();
    let ns = NameServer::bind_with("0.0.0.0:0", quiet(NameServerConfig::default()))
        .await
        .unwrap();
    let own = ns.lookup("/root").unwrap();
    assert_eq!(own.host, want.ip.to_string());
    assert_eq!(own.port, ns.local_addr().port());
    ns.shutdown().await;

    let ns = NameServer::bind_with(
        "0.0.0.0:0",
        quiet(NameServerConfig {
            ip_prefix: Some("127.".into()),
            ..NameServerConfig::default()
        }),
    )
    .await
    .unwrap();
    assert_eq!(ns.lookup("/root").unwrap().host, "127.0.0.1");
    ns.shutdown().await;

    let err = NameServer::bind_with(
        "0.0.0.0:0",
        quiet(NameServerConfig {
            ip_prefix: Some("203.0.113.".into()),
            ..NameServerConfig::default()
        }),
    )
    .await
    .err()
    .expect("no address matches");
    assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput);
    assert!(err.to_string().contains("YARP_IP=203.0.113."), "{err}");
}

/// The probe is bounded: a holder address that swallows the connect (a host that is off) costs
/// at most the probe time, then counts as dead.
#[tokio::test]
async fn a_register_over_a_holder_that_never_answers_the_connect_goes_through() {
    let ns = server(NameServerConfig {
        holder_probe: Some(Duration::from_millis(100)),
        ..NameServerConfig::default()
    })
    .await;
    // 192.0.2.0/24 (TEST-NET-1) is never routed: the connect fails or hangs until the bound.
    client_from(&ns, "127.0.0.2")
        .register_at("/lab/far", "192.0.2.1", 10002)
        .await
        .unwrap();
    let r = client_from(&ns, "127.0.0.3")
        .register("/lab/far")
        .await
        .unwrap();
    assert_eq!(r.host, "127.0.0.3");
    ns.shutdown().await;
}

/// `YARP_IP` in the environment reaches the client that `yarp.conf` leads to, and from it the
/// full register form (here `127.`, the one prefix every host has).
#[tokio::test]
async fn yarp_ip_in_the_environment_shapes_the_registration() {
    let ns = server_with_default().await;
    let dir = tempfile::tempdir().unwrap();
    let mut env = yarp_proto::conf::ConfEnv::with_config_home(dir.path());
    let addr = yarp_proto::conf::ServerAddress {
        host: "127.0.0.1".into(),
        port: ns.local_addr().port(),
        mode: "yarp".into(),
    };
    yarp::conf::write_conf(&env.conf_path("/root"), &addr).unwrap();
    assert!(NameClient::from_conf(&env)
        .unwrap()
        .own_address()
        .is_empty());
    env.yarp_ip = Some("127.".into());
    let names = NameClient::from_conf(&env).unwrap();
    assert_eq!(names.own_address().prefix.as_deref(), Some("127."));
    // From 127.0.0.2, the server would fill in 127.0.0.2; the full form names 127.0.0.1.
    let names = names.with_local_ip(Some(ip("127.0.0.2")));
    assert_eq!(names.register("/env/p").await.unwrap().host, "127.0.0.1");
    let plain = client_from(&ns, "127.0.0.2");
    assert_eq!(plain.register("/env/q").await.unwrap().host, "127.0.0.2");
    ns.shutdown().await;
}

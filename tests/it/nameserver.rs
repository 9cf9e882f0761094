//! The embedded name server and the name client over real loopback TCP: a byte-exact replay of
//! the name-server traffic recorded from a real `yarpserver` (proto/vectors/nameserver/), our
//! client against our server over all transports, conf discovery, and bad peers.

use crate::common::real_yarp;

use crate::common::attack;

use proptest::prelude::*;
use std::path::PathBuf;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use yarp::nameclient::{NameClient, NameClientError, Transport};
use yarp::nameserver::{NameServer, NameServerConfig, NameServerHandle};
use yarp_proto::bottle::Bottle;
use yarp_proto::conf::{self, ConfEnv, ServerAddress};
use yarp_proto::names::{LineReader, NameSerFilter, Registration};

/// Generous bound for anything a test waits on, so that a bug fails instead of hanging.
const BOUND: Duration = Duration::from_secs(20);

fn vectors_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("proto/vectors/nameserver")
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

async fn start(config: NameServerConfig) -> NameServerHandle {
    NameServer::bind_with("127.0.0.1:0", config)
        .await
        .expect("bind loopback")
}

fn client(h: &NameServerHandle) -> NameClient {
    NameClient::new("127.0.0.1", h.local_addr().port())
}

/// Sends `request`, closes our sending side, and returns everything the server wrote.
async fn exchange(h: &NameServerHandle, request: &[u8]) -> Vec<u8> {
    let mut s = TcpStream::connect(h.local_addr()).await.expect("connect");
    s.write_all(request).await.expect("write");
    s.shutdown().await.expect("shutdown write");
    let mut out = Vec::new();
    tokio::time::timeout(BOUND, s.read_to_end(&mut out))
        .await
        .expect("server closes")
        .expect("read");
    out
}

/// The name-server connections of the five recorded scenarios, replayed in recording order
/// against one server, must get byte-identical replies.
///
/// Normalisation (see proto/vectors/nameserver/README.md): the server's number range is based
/// at 10000 as in the recording (our socket is ephemeral), and one port is registered before the
/// replay because the recorded server had already handed out 10002 before the first transcript.
#[tokio::test]
async fn replays_recorded_yarpserver_dialogue_byte_for_byte() {
    let h = start(NameServerConfig {
        allocation_base: Some(10000),
        ..Default::default()
    })
    .await;
    let placeholder = client(&h).register("/unrecorded/first-port").await.unwrap();
    assert_eq!(placeholder.port, 10002);
    let mut checked = 0;
    for scenario in [
        "bottles-tcp",
        "bottles-fast_tcp",
        "bottles-text",
        "image",
        "rpc",
    ] {
        let path = vectors_dir().join(format!("{scenario}.json"));
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let rows: Vec<serde_json::Value> = serde_json::from_str(&text).unwrap();
        assert!(!rows.is_empty(), "{scenario}: no vectors");
        for row in rows {
            let request = hex(row["request_hex"].as_str().unwrap());
            let expected = hex(row["reply_hex"].as_str().unwrap());
            let got = exchange(&h, &request).await;
            assert_eq!(
                String::from_utf8_lossy(&got),
                String::from_utf8_lossy(&expected),
                "{scenario} connection {} request {:?}",
                row["connection"],
                String::from_utf8_lossy(&request)
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 19 * 3 + 34 + 17);
    // Everything the scenarios registered they also unregistered.
    assert_eq!(
        h.names(),
        vec!["/root", "/unrecorded/first-port", "fallback"]
    );
    h.shutdown().await;
}

/// Sends `request` and reads until `done` holds for what arrived or the server closes.
async fn converse(h: &NameServerHandle, request: &[u8], done: impl Fn(&[u8]) -> bool) -> Vec<u8> {
    let mut s = TcpStream::connect(h.local_addr()).await.expect("connect");
    s.write_all(request).await.expect("write");
    let mut out = Vec::new();
    let mut buf = [0u8; 65536];
    while !done(&out) {
        let n = tokio::time::timeout(BOUND, s.read(&mut buf))
            .await
            .expect("reply in time")
            .expect("read");
        if n == 0 {
            break;
        }
        out.extend_from_slice(&buf[..n]);
    }
    out
}

/// 78 requests (every request word, each `register` form, `bot` mode, unknown words, framing
/// edge cases of `name_ser`, the `*` description `yarp ping` asks for, the `[ver]` admin
/// message `yarp exists` sends) sent to a real yarpserver by
/// scripts/record_nameserver_differential.py over raw lines, `CONNACK` and `tcp`; our server
/// must answer each byte for byte. Normalisation: our server registers itself
/// and allocates from the recorded port 21500 (its socket is ephemeral), and on `tcp` the first
/// 8 reply bytes (the header reply holding the listening socket's port) are compared as a YARP
/// number only.
#[tokio::test]
async fn answers_like_a_real_yarpserver_to_every_request_word() {
    let text = std::fs::read_to_string(vectors_dir().join("yarpserver-differential.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let port = doc["server_port"].as_u64().unwrap() as u16;
    let config = NameServerConfig {
        allocation_base: Some(port),
        registered_port: Some(port),
        ..Default::default()
    };
    let h = start(config).await;
    let rows = doc["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 78);
    for row in rows {
        let transport = row["transport"].as_str().unwrap();
        let request = hex(row["request_hex"].as_str().unwrap());
        let expected = hex(row["reply_hex"].as_str().unwrap());
        let mut got = match transport {
            "raw" => exchange(&h, &request).await,
            "text_ack" => converse(&h, &request, |o| o.ends_with(b"<ACK>\r\n")).await,
            "tcp" => {
                converse(&h, &request, |o| {
                    o.len() > 16 && o.ends_with(b"YA\0\0\0\0RP")
                })
                .await
            }
            other => panic!("unknown transport {other}"),
        };
        if transport == "tcp" {
            assert_eq!(&got[..2], b"YA");
            assert_eq!(&got[6..8], b"RP");
            got[..8].copy_from_slice(&expected[..8]);
        }
        assert_eq!(
            String::from_utf8_lossy(&got),
            String::from_utf8_lossy(&expected),
            "{transport} {:?}",
            row["request"]
        );
    }
    h.shutdown().await;
}

#[tokio::test]
async fn client_and_server_agree_over_every_transport() {
    let h = start(NameServerConfig::default()).await;
    let base = h.local_addr().port() as i64;
    for (i, t) in [
        Transport::Raw,
        Transport::NameSer,
        Transport::TextAck,
        Transport::Tcp,
    ]
    .into_iter()
    .enumerate()
    {
        let c = client(&h).with_transport(t);
        let name = format!("/t{i}/port");
        let r = c
            .register(&name)
            .await
            .unwrap_or_else(|e| panic!("{t:?}: {e}"));
        assert_eq!(r.host, "127.0.0.1", "{t:?}");
        assert_eq!(r.carrier, "tcp");
        assert_eq!(
            r.port as i64,
            base + 2 + i as i64,
            "{t:?}: numbers come from the counter in order"
        );
        assert_eq!(c.query(&name).await.unwrap(), Some(r.clone()), "{t:?}");
        assert_eq!(c.query("/nobody").await.unwrap(), None, "{t:?}");
        let listed = c.list().await.unwrap();
        assert!(listed.contains(&r), "{t:?}: {listed:?}");
        assert_eq!(listed[0].name, "/root");
        assert_eq!(listed[0].port, h.local_addr().port());
        assert_eq!(
            c.set(&name, "offers", &["tcp", "text", "fast_tcp"])
                .await
                .unwrap(),
            Some(vec!["fast_tcp".into(), "tcp".into(), "text".into()]),
            "{t:?}"
        );
        assert_eq!(c.get(&name, "offers").await.unwrap().unwrap().len(), 3);
        assert_eq!(c.get("/nobody", "offers").await.unwrap(), None);
        c.announce(&name)
            .await
            .unwrap_or_else(|e| panic!("{t:?}: {e}"));
        let at = c
            .register_at(&format!("{name}/fixed"), "10.1.2.3", 31000)
            .await
            .unwrap();
        assert_eq!((at.host.as_str(), at.port), ("10.1.2.3", 31000));
        c.unregister(&format!("{name}/fixed")).await.unwrap();
        c.unregister(&name).await.unwrap();
        assert_eq!(c.query(&name).await.unwrap(), None, "{t:?}");
    }
    assert_eq!(h.names(), vec!["/root", "fallback"]);
    h.shutdown().await;
}

#[tokio::test]
async fn bottle_mode_over_text_ack_is_what_yarp_clean_reads() {
    let h = start(NameServerConfig::default()).await;
    client(&h).register("/w").await.unwrap();
    let got = exchange(&h, b"CONNACK admin\r\nd\r\nbot list\r\nd\r\ngc\r\nq\r\n").await;
    let text = String::from_utf8(got).unwrap();
    let lines: Vec<&str> = text.split("\r\n").collect();
    assert_eq!(lines[0], "Welcome admin");
    let reply = Bottle::parse_text(lines[1]);
    assert_eq!(reply.get(0).and_then(|v| v.as_str()), Some("ports"));
    // `yarp clean` reads each entry as (name …) (ip …) (port_number …) (carrier …).
    let w = reply
        .get(2)
        .and_then(|v| v.as_list())
        .expect("second port (byte order: /root, /w, fallback)");
    assert_eq!(
        w.get(1)
            .and_then(|v| v.as_list())
            .and_then(|b| b.get(1))
            .and_then(|v| v.as_str()),
        Some("/w")
    );
    assert_eq!(
        &lines[2..],
        [
            "<ACK>",
            "garbage collection done.",
            "*** end of message",
            "<ACK>",
            "<ACK>",
            ""
        ]
    );
    h.shutdown().await;
}

#[tokio::test]
async fn connect_carrier_gets_welcome_but_no_replies() {
    let h = start(NameServerConfig::default()).await;
    let got = exchange(&h, b"CONNECT /me\r\nd\r\nregister /quiet\r\n").await;
    assert_eq!(got, b"Welcome /me\r\n");
    // The request was still carried out.
    assert!(h.lookup("/quiet").is_some());
    h.shutdown().await;
}

#[tokio::test]
async fn conf_discovery_leads_the_client_to_the_server() {
    let h = start(NameServerConfig::default()).await;
    let dir = tempfile::tempdir().unwrap();
    let env = ConfEnv::with_config_home(dir.path());
    let addr = ServerAddress {
        host: "127.0.0.1".into(),
        port: h.local_addr().port(),
        mode: "yarp".into(),
    };
    yarp::conf::write_conf(&env.conf_path(&yarp::conf::namespace(&env)), &addr).unwrap();
    let c = NameClient::from_conf(&env).unwrap();
    assert_eq!(c.conf_path(), Some(dir.path().join("yarp.conf")));
    let root = c
        .query("/root")
        .await
        .unwrap()
        .expect("server registers itself");
    assert_eq!(root.port, h.local_addr().port());
    h.shutdown().await;

    // Nothing listens there any more: the error says where the address came from and what to do.
    let err = c.query("/root").await.unwrap_err();
    assert!(matches!(err, NameClientError::NoServer { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("no YARP name server at 127.0.0.1:{}", addr.port)),
        "{msg}"
    );
    assert!(
        msg.contains(&dir.path().join("yarp.conf").display().to_string()),
        "{msg}"
    );
    assert!(msg.contains("careful yarp server"), "{msg}");

    let missing =
        NameClient::from_conf(&ConfEnv::with_config_home(dir.path().join("none"))).unwrap_err();
    assert!(missing.to_string().contains("yarp.conf"), "{missing}");
}

/// Reads until the server closes the connection (EOF or reset); returns what arrived.
async fn read_until_closed(s: &mut TcpStream) -> Vec<u8> {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match tokio::time::timeout(BOUND, s.read(&mut buf))
            .await
            .expect("server closes the connection")
        {
            Ok(0) | Err(_) => return out,
            Ok(n) => out.extend_from_slice(&buf[..n]),
        }
    }
}

#[tokio::test]
async fn bad_peers_lose_only_their_own_connection() {
    let h = start(NameServerConfig {
        max_line: 1024,
        max_message: 4096,
        ..Default::default()
    })
    .await;
    let c = client(&h);
    // Unknown carrier: an explanation, then closed.
    let mut s = TcpStream::connect(h.local_addr()).await.unwrap();
    s.write_all(b"GARBAGE!more").await.unwrap();
    let got = read_until_closed(&mut s).await;
    assert!(
        got.starts_with(b"* Error. Protocol not found."),
        "{:?}",
        String::from_utf8_lossy(&got)
    );

    // A line over the limit: closed, nothing answered.
    let mut s = TcpStream::connect(h.local_addr()).await.unwrap();
    s.write_all(b"NAME_SERVER ").await.unwrap();
    let _ = s.write_all(&vec![b'x'; 2048]).await;
    assert!(read_until_closed(&mut s).await.is_empty());

    // A tcp index announcing more than the message limit: closed after the header reply.
    let mut s = TcpStream::connect(h.local_addr()).await.unwrap();
    let mut m = vec![
        b'Y', b'A', 0xE4, 0x1E, 0, 0, b'R', b'P', 2, 0, 0, 0, b'x', 0,
    ];
    m.extend([
        b'Y', b'A', 10, 0, 0, 0, b'R', b'P', 1, 1, 255, 255, 255, 255, 255, 255, 255, 255,
    ]);
    m.extend(1_000_000i32.to_le_bytes());
    m.extend(0i32.to_le_bytes());
    s.write_all(&m).await.unwrap();
    assert_eq!(
        read_until_closed(&mut s).await.len(),
        8,
        "only the 8-byte header reply"
    );

    // A tcp message whose body is not a Bottle, and one without the '~' port command.
    for payload in [
        vec![0, 0, 0, 0, b'~', b'd', 0, 1, 0xff, 0xff, 0xff, 0x7f],
        vec![9u8; 12],
    ] {
        let mut s = TcpStream::connect(h.local_addr()).await.unwrap();
        let mut m = vec![
            b'Y', b'A', 0xE4, 0x1E, 0, 0, b'R', b'P', 2, 0, 0, 0, b'x', 0,
        ];
        m.extend([
            b'Y', b'A', 10, 0, 0, 0, b'R', b'P', 1, 1, 255, 255, 255, 255, 255, 255, 255, 255,
        ]);
        m.extend((payload.len() as i32).to_le_bytes());
        m.extend(0i32.to_le_bytes());
        m.extend(&payload);
        s.write_all(&m).await.unwrap();
        assert_eq!(read_until_closed(&mut s).await.len(), 8);
    }

    // Probes: nothing, or fewer than 8 bytes, then close.
    drop(TcpStream::connect(h.local_addr()).await.unwrap());
    assert!(exchange(&h, b"ping\n").await.is_empty());

    // The server is still fine.
    assert_eq!(c.register("/still/here").await.unwrap().name, "/still/here");
    h.shutdown().await;
}

/// Random bytes after every carrier header the server knows (and after none): each connection
/// ends by itself, and the server keeps serving. Seeded, so a failure is reproducible.
#[tokio::test]
async fn random_bytes_after_any_header_never_take_the_server_down() {
    use rand::{Rng, SeedableRng};
    let h = start(NameServerConfig {
        max_line: 512,
        max_message: 8192,
        ..Default::default()
    })
    .await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x6e616d65);
    let headers: [&[u8]; 6] = [
        b"NAME_SER",
        b"CONNACK ",
        b"CONNECT ",
        b"YA\xe4\x1e\0\0RP",
        b"YA\x64\x1e\0\0RP",
        b"",
    ];
    for i in 0..60 {
        let mut data = headers[i % headers.len()].to_vec();
        let n = rng.gen_range(0..3000);
        data.extend((0..n).map(|_| rng.gen::<u8>()));
        let mut s = TcpStream::connect(h.local_addr()).await.unwrap();
        let _ = s.write_all(&data).await;
        let _ = s.shutdown().await;
        read_until_closed(&mut s).await;
    }
    let r = client(&h).register("/after/noise").await.unwrap();
    assert_eq!(r.name, "/after/noise");
    h.shutdown().await;
}

#[tokio::test]
async fn a_flood_of_connections_is_capped() {
    let h = start(NameServerConfig {
        max_connections: 4,
        ..Default::default()
    })
    .await;
    let mut idle = Vec::new();
    for _ in 0..4 {
        idle.push(TcpStream::connect(h.local_addr()).await.unwrap());
    }
    // The fifth is accepted by the kernel, then closed by the server without a word.
    let mut extra = TcpStream::connect(h.local_addr()).await.unwrap();
    assert!(read_until_closed(&mut extra).await.is_empty());
    // The held connections still work.
    let mut first = idle.remove(0);
    first.write_all(b"NAME_SERVER query /root\n").await.unwrap();
    first.shutdown().await.unwrap();
    let got = read_until_closed(&mut first).await;
    assert!(
        got.starts_with(b"registration name /root ip 127.0.0.1 port "),
        "{:?}",
        String::from_utf8_lossy(&got)
    );
    drop(idle);
    // Once they are gone, new clients are served again (the slots free asynchronously).
    let c = client(&h);
    let mut served = false;
    for _ in 0..200 {
        if let Ok(Some(_)) = c.query("/root").await {
            served = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(served, "slots never came back");
    h.shutdown().await;
}

#[tokio::test]
async fn shutdown_closes_open_connections_and_the_socket() {
    let h = start(NameServerConfig::default()).await;
    let addr = h.local_addr();
    // A connection that has been served and stays open (name_ser connections may carry more
    // requests), and one that never sent anything.
    let mut served = TcpStream::connect(addr).await.unwrap();
    served
        .write_all(b"NAME_SERVER query /root\n")
        .await
        .unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while !got.ends_with(b"*** end of message\r\n") {
        let n = tokio::time::timeout(BOUND, served.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0, "closed before the reply ended");
        got.extend_from_slice(&buf[..n]);
    }
    let mut silent = TcpStream::connect(addr).await.unwrap();
    tokio::time::timeout(BOUND, h.shutdown())
        .await
        .expect("shutdown finishes");
    assert!(read_until_closed(&mut served).await.is_empty());
    assert!(read_until_closed(&mut silent).await.is_empty());
    assert!(
        TcpStream::connect(addr).await.is_err(),
        "listener is closed"
    );
}

#[test]
fn registration_lines_from_the_recording_parse() {
    let text = std::fs::read_to_string(vectors_dir().join("bottles-tcp.json")).unwrap();
    let rows: Vec<serde_json::Value> = serde_json::from_str(&text).unwrap();
    let reply = rows[0]["reply_text"].as_str().unwrap();
    let r = Registration::parse_line(reply.lines().next().unwrap()).unwrap();
    assert_eq!(
        (r.name.as_str(), r.host.as_str(), r.port, r.carrier.as_str()),
        ("/cap/tcp/w", "127.0.0.1", 10003, "tcp")
    );
}

proptest! {
    #[test]
    fn name_ser_framing_and_parsing_never_panic(data in proptest::collection::vec(any::<u8>(), 0..2048), cut in 0usize..2048) {
        let mut f = NameSerFilter::new();
        let mut kept = Vec::new();
        let cut = cut.min(data.len());
        f.filter(&data[..cut], &mut kept);
        f.filter(&data[cut..], &mut kept);
        let mut lines = LineReader::new(256, 1024);
        if lines.push(&kept).is_ok() {
            while let Ok(Some(text)) = lines.pop_text_bottle() {
                let cmd = Bottle::parse_text(&text);
                let mut db = yarp_proto::name_db::NameDb::new("/root", "127.0.0.1", 10000);
                let reply = db.apply(&cmd, Some("127.0.0.1")).unwrap();
                let _ = reply.render(true);
                let _ = reply.render(false);
            }
        }
    }

    #[test]
    fn registration_parser_never_panics(line in ".{0,200}") {
        let _ = Registration::parse_line(&line);
    }
}

/// Real YARP 3.5 tools against our server (`docs/yarp-protocol.md` §11, scenario 2):
/// `yarp name list`, `yarp read`/`yarp write` registering, `yarp connect` finding both, data
/// flowing, `yarp exists` and `yarp clean` removing a dead registration. Skipped (with a SKIPPED
/// line) without YARP.
#[test]
fn real_yarp_tools_work_against_our_server() {
    let Some(bin) = real_yarp::require_yarp("real_yarp_tools_work_against_our_server") else {
        return;
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let port = real_yarp::free_port_block();
    let h = rt
        .block_on(NameServer::bind_with(
            ("127.0.0.1", port),
            NameServerConfig::default(),
        ))
        .expect("bind");
    let world = real_yarp::YarpWorld::new(bin, port);

    let list = world.yarp(&["name", "list"]);
    assert!(
        list.contains(&format!(
            "registration name /root ip 127.0.0.1 port {port} type tcp"
        )),
        "{list}"
    );
    assert!(list.trim_end().ends_with("*** end of message"), "{list}");

    let mut reader = GroupChild::spawn(world.command("yarp").args(["read", "/careful-test/r"]));
    let lines = real_yarp::Lines::of(&mut reader.0);
    let mut writer = GroupChild::spawn(world.command("yarp").args(["write", "/careful-test/w"]));
    let mut writer_stdin = writer.0.stdin.take().expect("piped stdin");
    // Both register with us (bounded wait: they start asynchronously).
    let registered = (0..400).any(|_| {
        let both = h.lookup("/careful-test/r").is_some() && h.lookup("/careful-test/w").is_some();
        if !both {
            std::thread::sleep(Duration::from_millis(25));
        }
        both
    });
    assert!(
        registered,
        "yarp read/write never registered: {:?}",
        h.names()
    );
    let r = h.lookup("/careful-test/r").unwrap();
    assert!((port + 2..port + 20).contains(&r.port), "{r:?}");
    assert!(h.names().iter().all(|n| n != "/careful-test/stale"));
    // A YARP port registers before it listens: wait until both accept connections.
    real_yarp::wait_for_port(r.port, BOUND);
    real_yarp::wait_for_port(h.lookup("/careful-test/w").unwrap().port, BOUND);

    world.yarp(&["connect", "/careful-test/w", "/careful-test/r"]);
    {
        use std::io::Write;
        writeln!(writer_stdin, "1 2.5 hello (3 4)").unwrap();
        writer_stdin.flush().unwrap();
    }
    let got = lines.until(BOUND, |l| l.contains("hello"));
    assert_eq!(got.as_deref(), Some("1 2.5 hello (3 4)"));

    // `yarp exists` connects to the port and checks its `[ver]` admin answer.
    for (name, expected) in [
        ("/root", true),
        ("/careful-test/r", true),
        ("/careful-test/none", false),
    ] {
        let status = status_within(world.command("yarp").args(["exists", name]), BOUND);
        assert_eq!(status.success(), expected, "yarp exists {name}");
    }

    // `yarp clean` removes a registration nobody answers at, and keeps the live ones.
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let dead_port = dead.local_addr().unwrap().port();
    drop(dead);
    let out = world.yarp(&[
        "name",
        "register",
        "/careful-test/stale",
        "tcp",
        "127.0.0.1",
        &dead_port.to_string(),
    ]);
    assert!(out.contains("/careful-test/stale"), "{out}");
    world.yarp(&["clean"]);
    assert!(h.lookup("/careful-test/stale").is_none(), "{:?}", h.names());
    assert!(h.lookup("/careful-test/r").is_some());
    drop((reader, writer, world));
    rt.block_on(h.shutdown());
}

/// Runs a command to its end, killing it if it takes longer than `limit`.
fn status_within(cmd: &mut std::process::Command, limit: Duration) -> std::process::ExitStatus {
    use std::process::Stdio;
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let deadline = std::time::Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{cmd:?} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A child in its own process group, terminated as a group when dropped (also on a failed
/// assertion): the pip package's `yarp` entry point runs the real binary as a child, which
/// killing the entry point alone would leave running.
struct GroupChild(std::process::Child);

impl GroupChild {
    fn spawn(cmd: &mut std::process::Command) -> GroupChild {
        use std::os::unix::process::CommandExt;
        use std::process::Stdio;
        let child = cmd
            .process_group(0)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn");
        GroupChild(child)
    }
}

impl Drop for GroupChild {
    fn drop(&mut self) {
        let group = format!("-{}", self.0.id());
        let _ = std::process::Command::new("kill")
            .args(["-TERM", "--", &group])
            .status();
        let _ = self.0.wait();
    }
}

/// `careful yarp server` told nothing (no flag, no conf file) takes this host's own address, as
/// `yarpserver` 3.5 does (checked: `192.0.2.2 10457 yarp` on this machine's eth0), and listens
/// on every interface; a `YARP_IP` that matches no address stops it, saying what to do. Only the
/// announce line is read: no traffic goes to the address.
#[test]
fn cli_server_without_ip_or_conf_takes_this_hosts_address() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let exe = env!("CARGO_BIN_EXE_careful");
    let dir = tempfile::tempdir().unwrap();
    let reachable: Vec<String> = yarp::addr::interfaces()
        .unwrap()
        .into_iter()
        .filter(|i| i.ip.is_ipv4() && !i.ip.is_loopback())
        .map(|i| i.ip.to_string())
        .collect();
    let mut child = Command::new(exe)
        .args(["yarp", "server", "--socket", "0"])
        .env("YARP_CONFIG_HOME", dir.path())
        .env_remove("YARP_NAMESPACE")
        .env_remove("YARP_IP")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn careful yarp server");
    let stderr = child.stderr.take().unwrap();
    let line = BufReader::new(stderr)
        .lines()
        .map_while(Result::ok)
        .find(|l| l.starts_with("name server"));
    let _ = child.kill();
    let _ = child.wait();
    let line = line.expect("the server says where it is");
    let host = line
        .split("tcp://")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .and_then(|r| r.rsplit_once(':'))
        .map(|(h, _)| h.to_string())
        .unwrap_or_default();
    if reachable.is_empty() {
        assert_eq!(host, "127.0.0.1", "{line}");
    } else {
        assert!(
            reachable.contains(&host),
            "{line} (this host: {reachable:?})"
        );
        assert!(line.contains("listening on 0.0.0.0:"), "{line}");
    }

    let out = Command::new(exe)
        .args(["yarp", "server", "--socket", "0"])
        .env("YARP_CONFIG_HOME", dir.path())
        .env_remove("YARP_NAMESPACE")
        .env("YARP_IP", "10.99.99")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("YARP_IP=10.99.99") && err.contains("--ip"),
        "{err}"
    );
}

/// `careful yarp server --write-conf` and `careful yarp name …` as a person would run them,
/// finding each other through the conf file in an isolated `YARP_CONFIG_HOME`.
#[test]
fn cli_server_and_name_commands_find_each_other() {
    use std::process::{Command, Stdio};
    let exe = env!("CARGO_BIN_EXE_careful");
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(exe)
            .args(args)
            .env("YARP_CONFIG_HOME", dir.path())
            .env_remove("YARP_NAMESPACE")
            .stdin(Stdio::null())
            .output()
            .expect("run careful");
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (ok, _, err) = run(&["yarp", "name", "list"]);
    assert!(!ok);
    assert!(
        err.contains("yarp.conf") && err.contains("careful yarp server"),
        "{err}"
    );

    let server = GroupChild::spawn(
        Command::new(exe)
            .args(["yarp", "server", "--socket", "0", "--write-conf"])
            .env("YARP_CONFIG_HOME", dir.path())
            .env_remove("YARP_NAMESPACE")
            // The prefix picks loopback, so the test's traffic stays there (the default, this
            // host's own address, is `cli_server_without_ip_or_conf_takes_this_hosts_address`).
            .env("YARP_IP", "127"),
    );
    let conf_file = dir.path().join("yarp.conf");
    let mut text = String::new();
    for _ in 0..400 {
        text = std::fs::read_to_string(&conf_file).unwrap_or_default();
        if text.ends_with('\n') {
            break;
        }
        std::thread::sleep(Duration::from_millis(25));
    }
    let addr = conf::parse_conf(&text, &conf_file).expect("server wrote its conf file");
    assert_eq!(addr.host, "127.0.0.1");

    let (ok, out, err) = run(&["yarp", "name", "register", "/cli/x"]);
    assert!(ok, "{err}");
    let r = Registration::parse_line(out.trim()).unwrap();
    assert_eq!((r.name.as_str(), r.port), ("/cli/x", addr.port + 2));
    let (ok, out, _) = run(&["yarp", "name", "query", "/cli/x"]);
    assert!(ok);
    assert_eq!(Registration::parse_line(out.trim()).unwrap(), r);
    let (_, out, _) = run(&["yarp", "name", "list"]);
    let listed: Vec<String> = out
        .lines()
        .filter_map(|l| Registration::parse_line(l).ok())
        .map(|r| r.name)
        .collect();
    assert_eq!(listed, ["/cli/x", "/root", "fallback"]);
    assert_eq!(out.lines().last(), Some("*** end of message"));
    assert!(run(&["yarp", "name", "unregister", "/cli/x"]).0);
    let (ok, _, err) = run(&["yarp", "name", "query", "/cli/x"]);
    assert!(!ok && err.contains("not registered"), "{err}");
    drop(server);
}

/// `careful yarp server` without `--socket` listens where the conf file says (as
/// `yarpserver --read` does), and with a `--socket` that differs it says so and the flag wins.
/// Real processes on loopback; the port is below the ephemeral range so no client connection
/// holds it.
#[test]
fn cli_server_takes_the_conf_files_port_and_says_when_the_flag_differs() {
    use std::process::{Command, Stdio};
    let exe = env!("CARGO_BIN_EXE_careful");
    let base = real_yarp::free_port_block();
    let home = tempfile::tempdir().unwrap();
    let conf_file = home.path().join("yarp.conf");
    std::fs::write(&conf_file, format!("127.0.0.1 {base} yarp\n")).unwrap();
    let home_path = home.path().to_path_buf();
    let list = |server: Option<String>| {
        let mut args = vec!["yarp".to_string(), "name".into(), "list".into()];
        if let Some(s) = server {
            args.extend(["--server".into(), s]);
        }
        let out = Command::new(exe)
            .args(&args)
            .env("YARP_CONFIG_HOME", &home_path)
            .env_remove("YARP_NAMESPACE")
            .stdin(Stdio::null())
            .output()
            .expect("run careful");
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };

    let server = attack::Victim::spawn_in(home, &["yarp", "server"]);
    let line = server
        .wait_stderr("name server", BOUND)
        .expect("the server says where it listens");
    assert!(
        line.contains(&format!("tcp://127.0.0.1:{base}/")),
        "listens where yarp.conf says: {line}"
    );
    let stderr = server.stderr.lock().unwrap().join("\n");
    assert!(
        stderr.contains(&format!("port {base} from {}", conf_file.display())),
        "{stderr}"
    );
    assert!(!stderr.contains("differs"), "{stderr}");
    // A client that finds the server through the conf file reaches it.
    let (ok, out) = list(None);
    assert!(ok && out.contains("/root"), "{out}");
    drop(server);

    // The file still says `base`; the flag asks for base+1.
    let home = tempfile::tempdir().unwrap();
    let conf_file = home.path().join("yarp.conf");
    std::fs::write(&conf_file, format!("127.0.0.1 {base} yarp\n")).unwrap();
    let other = (base + 1).to_string();
    let server = attack::Victim::spawn_in(home, &["yarp", "server", "--socket", &other]);
    let line = server
        .wait_stderr("name server", BOUND)
        .expect("the server says where it listens");
    assert!(
        line.contains(&format!("tcp://127.0.0.1:{other}/")),
        "{line}"
    );
    let differs = server
        .wait_stderr("differs", BOUND)
        .expect("a line about the flag and the file disagreeing");
    assert!(
        differs.contains(&format!("--socket {other}"))
            && differs.contains(&format!("port {base}"))
            && differs.contains("the flag wins")
            && differs.contains("--write-conf"),
        "{differs}"
    );
    let (ok, out) = list(Some(format!("127.0.0.1:{other}")));
    assert!(ok && out.contains("/root"), "{out}");
    assert_eq!(
        std::fs::read_to_string(&conf_file).unwrap(),
        format!("127.0.0.1 {base} yarp\n"),
        "without --write-conf the file is left alone"
    );
}

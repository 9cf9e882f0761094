//! A browser on our ports over real loopback TCP, its requests written by hand: `GET /` on an
//! input, an output and an rpc port answers the index (name, address, connections linked to the
//! peers' pages; `?format=json`); an output port with an image encoder streams MJPEG parts of
//! what it writes, the browser counting as a reader and a slow one getting the newest image; the
//! owner's handler answers its own paths; malformed requests get 400/431 and their connection
//! is closed while the port keeps serving. Every wait is bounded; nothing here measures time.

use crate::common;

use common::wire::loopback_names;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use yarp::http::{Request, Response};
use yarp::input::InputPort;
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp::rpc::RpcServer;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;

const WAIT: Duration = Duration::from_secs(10);

/// Sends `request` to the port at `addr` and reads until it closes: (status, head, body).
async fn fetch(addr: std::net::SocketAddr, request: &[u8]) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(request).await.unwrap();
    let mut all = Vec::new();
    tokio::time::timeout(WAIT, s.read_to_end(&mut all))
        .await
        .expect("the port closes the connection after its answer")
        .unwrap();
    let at = all
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no end of head in {:?}", String::from_utf8_lossy(&all)));
    let head = String::from_utf8(all[..at].to_vec()).unwrap();
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status in {head:?}"));
    let body = all[at + 4..].to_vec();
    if let Some(len) = head
        .lines()
        .find_map(|l| l.strip_prefix("Content-Length: "))
    {
        assert_eq!(len.parse::<usize>().unwrap(), body.len(), "{head}");
    }
    (status, head, body)
}

async fn get(addr: std::net::SocketAddr, target: &str) -> (u16, String, String) {
    let req = format!("GET {target} HTTP/1.1\r\nHost: {addr}\r\nAccept: */*\r\n\r\n");
    let (status, head, body) = fetch(addr, req.as_bytes()).await;
    (status, head, String::from_utf8(body).unwrap())
}

/// Polls `cond` every 10 ms, at most [`WAIT`].
async fn until(what: &str, cond: impl Fn() -> bool) {
    let deadline = tokio::time::Instant::now() + WAIT;
    while !cond() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "{what}: not within {WAIT:?}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn get_slash_on_an_input_an_output_and_an_rpc_port_answers_its_index() {
    let (_ns, names) = loopback_names().await;
    let out = OutputPort::open("/web/out:o", &names, PortOptions::default())
        .await
        .unwrap();
    let inp = InputPort::open("/web/in:i", &names, PortOptions::default())
        .await
        .unwrap();
    let rpc = RpcServer::open("/web/rpc", &names, PortOptions::default(), |b| b)
        .await
        .unwrap();
    out.connect("/web/in:i", Carrier::Tcp).await.unwrap();

    let (status, head, page) = get(out.addr(), "/").await;
    assert_eq!(status, 200, "{head}");
    assert!(head.contains("Content-Type: text/html"), "{head}");
    assert!(page.contains("<h1>yarp port /web/out:o</h1>"), "{page}");
    assert!(
        page.contains(&format!("This is /web/out:o at tcp://{}/", out.addr())),
        "{page}"
    );
    // The reader is linked to its own index, where the name server says it listens.
    let link = format!(
        "There is an output connection from /web/out:o to <a href=\"http://127.0.0.1:{}/\">/web/in:i</a> using tcp",
        inp.addr().port()
    );
    assert!(page.contains(&link), "{page}");

    // The input side, once its record names the writer.
    let deadline = tokio::time::Instant::now() + WAIT;
    let page = loop {
        let (_, _, page) = get(inp.addr(), "/").await;
        if page.contains("input connection") || tokio::time::Instant::now() > deadline {
            break page;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(page.contains("<h1>yarp port /web/in:i</h1>"), "{page}");
    let link = format!(
        "There is an input connection from <a href=\"http://127.0.0.1:{}/\">/web/out:o</a> to /web/in:i using tcp",
        out.addr().port()
    );
    assert!(page.contains(&link), "{page}");

    let (status, _, page) = get(rpc.addr(), "/").await;
    assert_eq!(status, 200);
    assert!(page.contains("<h1>yarp port /web/rpc</h1>"), "{page}");
    assert!(page.contains("There are no connections"), "{page}");

    // The same as JSON.
    let (status, head, json) = get(out.addr(), "/?format=json").await;
    assert_eq!(status, 200);
    assert!(head.contains("Content-Type: application/json"), "{head}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["name"], "/web/out:o");
    assert_eq!(v["kind"], "output");
    assert_eq!(v["address"], format!("tcp://{}/", out.addr()));
    assert_eq!(v["connections"][0]["port"], "/web/in:i");
    assert_eq!(v["connections"][0]["direction"], "output");
    assert_eq!(v["connections"][0]["carrier"], "tcp");

    // The YARP connection still works after the browsers came and went.
    out.write(Bottle::new().with(7), None);
    let got = inp.read_timeout(WAIT).await.expect("a message");
    assert_eq!(got.bottle().unwrap(), Bottle::new().with(7));
    out.close().await.unwrap();
    inp.close().await.unwrap();
    rpc.close().await.unwrap();
}

/// Reads one MJPEG part from `s` (after the stream's head): its JPEG bytes.
async fn read_part(s: &mut TcpStream, buf: &mut Vec<u8>) -> Vec<u8> {
    loop {
        if let Some(at) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = String::from_utf8(buf[..at].to_vec()).unwrap();
            let mut lines = head.lines();
            assert_eq!(lines.next(), Some("Content-Type: image/jpeg"), "{head}");
            let len: usize = lines
                .next()
                .and_then(|l| l.strip_prefix("Content-Length: "))
                .unwrap_or_else(|| panic!("{head}"))
                .parse()
                .unwrap();
            let end = at + 4 + len;
            let tail = b"\r\n--boundarydonotcross\r\n";
            if buf.len() >= end + tail.len() {
                let jpeg = buf[at + 4..end].to_vec();
                assert_eq!(&buf[end..end + tail.len()], tail);
                buf.drain(..end + tail.len());
                return jpeg;
            }
        }
        let mut chunk = [0u8; 4096];
        let n = tokio::time::timeout(WAIT, s.read(&mut chunk))
            .await
            .expect("a part within the bound")
            .unwrap();
        assert!(n > 0, "the stream ended");
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The trivial encoder: "JPEG" and the payload's bytes; a payload holding 13 makes nothing.
fn encode(payload: &[u8]) -> Option<Vec<u8>> {
    let skip = Bottle::new().with(13).to_bytes();
    (payload != skip.as_slice()).then(|| [b"JPEG".as_slice(), payload].concat())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_output_port_streams_what_it_writes_as_mjpeg_and_a_slow_browser_gets_the_newest() {
    let (_ns, names) = loopback_names().await;
    let out = OutputPort::open("/web/images:o", &names, PortOptions::default())
        .await
        .unwrap();
    // No encoder yet: no stream.
    let (status, _, _) = get(out.addr(), "/?action=stream").await;
    assert_eq!(status, 404);
    out.set_http_image_encoder(Arc::new(encode));
    let (_, _, page) = get(out.addr(), "/").await;
    assert!(page.contains("href=\"/?action=stream\""), "{page}");
    assert!(!out.has_readers());

    let mut s = TcpStream::connect(out.addr()).await.unwrap();
    s.write_all(b"GET /?action=stream HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut buf = Vec::new();
    let head_end = loop {
        if let Some(at) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break at;
        }
        let mut chunk = [0u8; 1024];
        let n = tokio::time::timeout(WAIT, s.read(&mut chunk))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0);
        buf.extend_from_slice(&chunk[..n]);
    };
    let head = String::from_utf8(buf[..head_end].to_vec()).unwrap();
    assert!(head.starts_with("HTTP/1.0 200 OK\r\n"), "{head}");
    assert!(
        head.contains("\r\nContent-Type: multipart/x-mixed-replace;boundary=boundarydonotcross"),
        "{head}"
    );
    buf.drain(..head_end + 4);
    // The first boundary comes with the head.
    let first = b"--boundarydonotcross\r\n";
    while buf.len() < first.len() {
        let mut chunk = [0u8; 64];
        let n = tokio::time::timeout(WAIT, s.read(&mut chunk))
            .await
            .unwrap()
            .unwrap();
        assert!(n > 0);
        buf.extend_from_slice(&chunk[..n]);
    }
    assert_eq!(&buf[..first.len()], first);
    buf.drain(..first.len());

    // The browser is a reader.
    until("the browser counts as a reader", || out.has_readers()).await;
    assert_eq!(out.http_readers(), 1);
    for k in [1, 13, 2] {
        out.write(Bottle::new().with(k), None);
        if k == 13 {
            continue; // the encoder makes nothing of it: no part
        }
        let jpeg = read_part(&mut s, &mut buf).await;
        assert_eq!(jpeg, encode(&Bottle::new().with(k).to_bytes()).unwrap());
    }

    // A browser that reads nothing never holds up the port; when it reads again, what it gets
    // ends with the newest image (the older ones went).
    let n = 2000;
    for k in 100..100 + n {
        out.write(Bottle::new().with(k).with("x".repeat(4000)), None);
    }
    let newest = encode(
        &Bottle::new()
            .with(100 + n - 1)
            .with("x".repeat(4000))
            .to_bytes(),
    )
    .unwrap();
    let mut parts = 0;
    loop {
        let jpeg = read_part(&mut s, &mut buf).await;
        parts += 1;
        if jpeg == newest {
            break;
        }
        assert!(parts < n, "never got the newest image");
    }
    eprintln!("a browser that read none while {n} images were written got {parts} of them");
    assert!(
        parts < n / 2,
        "{parts} of {n} images sent to a browser that read none"
    );

    // The browser goes: no reader any more.
    drop(s);
    until("the browser's going is noticed", || !out.has_readers()).await;
    assert_eq!(out.http_readers(), 0);
    out.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_owners_handler_answers_its_paths_and_leaves_the_rest_to_the_port() {
    let (_ns, names) = loopback_names().await;
    let rpc = RpcServer::open("/web/page", &names, PortOptions::default(), |b| b)
        .await
        .unwrap();
    rpc.set_http_handler(Arc::new(|r: &Request| {
        (r.path() == "/hello").then(|| {
            Response::json(format!(
                "{{\"who\":\"{}\"}}",
                r.query().get("name").unwrap_or("")
            ))
        })
    }));
    let (status, _, body) = get(rpc.addr(), "/hello?name=ann+b&format=json").await;
    assert_eq!((status, body.as_str()), (200, "{\"who\":\"ann b\"}"));
    let (status, _, page) = get(rpc.addr(), "/").await;
    assert_eq!(status, 200);
    assert!(page.contains("yarp port /web/page"));
    let (status, _, _) = get(rpc.addr(), "/elsewhere").await;
    assert_eq!(status, 404);
    // The rpc port is still an rpc port.
    let mut client = yarp::rpc::RpcClient::connect(&names, "/web/page", "/web/client", WAIT)
        .await
        .unwrap();
    let reply = client.call(&Bottle::new().with("echo")).await.unwrap();
    assert_eq!(reply, Bottle::new().with("echo"));
    rpc.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_requests_are_answered_400_and_closed_and_the_port_serves_on() {
    let (_ns, names) = loopback_names().await;
    let inp = InputPort::open("/web/victim:i", &names, PortOptions::default())
        .await
        .unwrap();
    for (req, want) in [
        (&b"GET / HTTP/9.9\r\n\r\n"[..], 400),
        (b"GET /\x01 HTTP/1.1\r\n\r\n", 400),
        (b"GET / HTTP/1.1\r\nno colon\r\n\r\n", 400),
        (b"GET / HTTP/1.1\r\nA: \xff\r\n\r\n", 400),
        (b"POST /form HTTP/1.1\r\nContent-Length: 3\r\n\r\nabc", 405),
        (b"GET /elsewhere HTTP/1.1\r\n\r\n", 404),
    ] {
        let (status, head, _) = fetch(inp.addr(), req).await;
        assert_eq!(status, want, "{:?}: {head}", String::from_utf8_lossy(req));
        assert!(head.contains("Connection: close"), "{head}");
    }
    // A head that never ends: refused once it passes 16 KiB, without waiting for more.
    let mut big = b"GET /".to_vec();
    big.extend(std::iter::repeat_n(b'a', 20_000));
    let (status, _, _) = fetch(inp.addr(), &big).await;
    assert_eq!(status, 431);
    // Many headers.
    let mut many = b"GET / HTTP/1.1\r\n".to_vec();
    for i in 0..100 {
        many.extend_from_slice(format!("X-{i}: y\r\n").as_bytes());
    }
    many.extend_from_slice(b"\r\n");
    let (status, _, _) = fetch(inp.addr(), &many).await;
    assert_eq!(status, 431);
    // Half a request, then the browser goes: nothing to answer, the port carries on.
    {
        let mut s = TcpStream::connect(inp.addr()).await.unwrap();
        s.write_all(b"GET / HTTP/1.1\r\nHo").await.unwrap();
    }
    let (status, _, page) = get(inp.addr(), "/").await;
    assert_eq!(status, 200);
    assert!(page.contains("yarp port /web/victim:i"));
    inp.close().await.unwrap();
}

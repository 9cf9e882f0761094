//! Ports over real loopback TCP: our writer to our reader on every carrier, a mock YARP peer
//! scripted from `docs/yarp-protocol.md` (raw sockets, bytes written by hand), admin, RPC, close,
//! and bad input (oversize lengths, truncation, unknown carriers, garbage, floods, slow readers).
//! Every wait is bounded; nothing here measures time.

use crate::common;

use common::wire::{fifo_reader, loopback_names};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use yarp::connection::Connection;
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServerHandle;
use yarp::output::OutputPort;
use yarp::port::{InputPolicy, PortOptions};
use yarp::remote::admin_call;
use yarp::rpc::RpcClient;
use yarp::rpc::RpcServer;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::{yarp_number, Carrier, Limits, TCP_ACK};
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

const WAIT: Duration = Duration::from_secs(10);

/// The embedded name server on loopback port 0, and a client for it.
async fn setup() -> (Names, NameClient) {
    let (ns, names) = loopback_names().await;
    (
        Names {
            server: ns,
            client: names.clone(),
        },
        names,
    )
}

/// The test's name server.
struct Names {
    server: NameServerHandle,
    client: NameClient,
}

impl Names {
    fn has(&self, name: &str) -> bool {
        self.server.lookup(name).is_some()
    }

    /// Registers a mock peer listening at `port`.
    async fn insert(&self, name: &str, port: u16) {
        self.client
            .register_at(name, "127.0.0.1", port)
            .await
            .unwrap();
    }
}

fn sample() -> Bottle {
    Bottle::parse_text("42 3.14159 \"hello\" [set] (1 2 3) {1 2 255}")
}

async fn read_exact(s: &mut TcpStream, n: usize) -> Vec<u8> {
    let mut v = vec![0; n];
    tokio::time::timeout(WAIT, s.read_exact(&mut v))
        .await
        .expect("bounded wait")
        .expect("read");
    v
}

/// Reads until the peer closes (bounded); returns everything read.
async fn read_to_close(s: &mut TcpStream) -> Vec<u8> {
    let mut v = Vec::new();
    let _ = tokio::time::timeout(WAIT, s.read_to_end(&mut v)).await;
    v
}

async fn read_line(s: &mut TcpStream) -> String {
    let mut out = Vec::new();
    loop {
        let b = read_exact(s, 1).await[0];
        if b == b'\n' {
            return String::from_utf8(out)
                .unwrap()
                .trim_end_matches('\r')
                .into();
        }
        out.push(b);
    }
}

/// A tcp message as a YARP writer sends it: index with blocks [command, body].
fn tcp_message(command: &[u8], body: &[u8]) -> Vec<u8> {
    let mut v = b"YA\x0a\x00\x00\x00RP".to_vec();
    v.extend_from_slice(&[2, 1]);
    v.extend_from_slice(&[0xFF; 8]);
    v.extend_from_slice(&(command.len() as i32).to_le_bytes());
    v.extend_from_slice(&(body.len() as i32).to_le_bytes());
    v.extend_from_slice(&0i32.to_le_bytes());
    v.extend_from_slice(command);
    v.extend_from_slice(body);
    v
}

/// Opens a raw connection to `port` as a YARP tcp writer named `name`, checking the header
/// reply is the port number as a YARP number.
async fn mock_tcp_writer(port: u16, name: &str) -> TcpStream {
    let mut s = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    let mut h = b"YA\xe4\x1e\x00\x00RP".to_vec();
    h.extend_from_slice(&((name.len() + 1) as i32).to_le_bytes());
    h.extend_from_slice(name.as_bytes());
    h.push(0);
    s.write_all(&h).await.unwrap();
    assert_eq!(read_exact(&mut s, 8).await, yarp_number(port as i32));
    s
}

const KEY_D: [u8; 8] = [0, 0, 0, 0, 0x7E, b'D', 0, 1];
const KEY_SMALL_D: [u8; 8] = [0, 0, 0, 0, 0x7E, b'd', 0, 1];

#[tokio::test]
async fn our_writer_to_our_reader_on_every_carrier() {
    let (ns, names) = setup().await;
    for carrier in Carrier::SUPPORTED {
        let w = OutputPort::open("/t/w", &names, PortOptions::default())
            .await
            .unwrap();
        let r = InputPort::open("/t/r", &names, PortOptions::default())
            .await
            .unwrap();
        // As `yarp connect /t/w /t/r CARRIER`: admin to the source.
        yarp::remote::connect(&names, "/t/w", "/t/r", Some(carrier))
            .await
            .unwrap();
        let stamp = Stamp::new(7, 1600000000.123456);
        w.write(sample(), Some(stamp));
        let d = r.read_timeout(WAIT).await.expect("delivery");
        assert_eq!(d.bottle().unwrap(), sample(), "{carrier}");
        assert_eq!(
            d.stamp,
            Some(stamp),
            "{carrier}: the float64 time survives exactly"
        );
        assert_eq!(d.source, "/t/w");
        assert_eq!(d.carrier, carrier);
        // A raw envelope is cut at its first control character, as YARP does.
        w.write_with_envelope(Bottle::new().with(1), Some("5 2.5\r\nD".into()));
        let d = r.read_timeout(WAIT).await.expect("raw envelope delivery");
        assert_eq!(d.envelope.as_deref(), Some("5 2.5"), "{carrier}");
        assert_eq!(d.stamp, Some(Stamp::new(5, 2.5)));
        w.write(Bottle::parse_text("0 1 2 3"), None);
        let d = r.read_timeout(WAIT).await.expect("second delivery");
        assert_eq!(d.bottle().unwrap(), Bottle::parse_text("0 1 2 3"));
        assert_eq!(d.envelope, None);
        assert_eq!(r.sources(), vec!["/t/w".to_string()]);
        w.close().await.unwrap();
        r.close().await.unwrap();
        assert!(!ns.has("/t/w") && !ns.has("/t/r"), "unregistered on close");
    }
}

#[tokio::test]
async fn images_over_tcp_fast_tcp_and_text() {
    let (_ns, names) = setup().await;
    let w = OutputPort::open("/i/w", &names, PortOptions::default())
        .await
        .unwrap();
    let r = fifo_reader("/i/r", &names, 4).await;
    let packed: Vec<u8> = (0..321 * 240 * 3).map(|i| (i % 251) as u8).collect();
    let img = Image::from_packed(PixelCode::RGB, 321, 240, &packed).unwrap();
    for carrier in [Carrier::Tcp, Carrier::FastTcp, Carrier::TextAck] {
        w.connect("/i/r", carrier).await.unwrap();
        w.write(&img, Some(Stamp::new(3, 1600000001.5)));
        let d = r.read_timeout(WAIT).await.expect("image");
        let got = d.image().unwrap();
        assert_eq!(got, img, "{carrier}");
        // The pixels are a slice of the delivered body, not a copy of it.
        assert!(got.data.is_shared(), "{carrier}");
        assert!(
            d.body.as_ptr_range().contains(&got.data.as_ptr()),
            "{carrier}"
        );
        assert_eq!(got.to_rgb8().unwrap(), packed);
        assert_eq!(d.stamp, Some(Stamp::new(3, 1600000001.5)));
        w.disconnect("/i/r").await.unwrap();
    }
    w.close().await.unwrap();
    r.close().await.unwrap();
}

/// Our two `Connection` ends over real loopback TCP: the acceptor's and the connector's
/// (announcing itself as `sender` with `carrier`), headers exchanged.
async fn connection_pair(carrier: Carrier, sender: &str) -> (Connection, Connection) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let accept = async {
        let (s, _) = listener.accept().await.unwrap();
        Connection::accept(s, addr.port(), Limits::default(), WAIT)
            .await
            .unwrap()
    };
    let connect = Connection::connect(addr, carrier, sender, Limits::default(), WAIT);
    let (acceptor, connector) = tokio::join!(accept, connect);
    (acceptor, connector.unwrap())
}

/// A camera stream's frames go from the socket to the reader's `Image` without a copy: after the
/// first frame (which the reader grows into as it arrives), the read buffer moves only the few
/// bytes of each message's index, never a pixel, and each image's pixels lie inside the body
/// the connection read them into. Both sides are our `Connection`, on real loopback TCP.
#[tokio::test]
async fn image_frames_are_read_without_copying_their_pixels() {
    use yarp::message::Payload;
    let packed: Vec<u8> = (0..320 * 240 * 3).map(|i| (i % 253) as u8).collect();
    let img = Image::from_packed(PixelCode::RGB, 320, 240, &packed).unwrap();
    let payload = Payload::from(&img);
    let blocks: Vec<&[u8]> = payload.blocks().iter().map(|b| b.as_ref()).collect();
    const FRAMES: usize = 20;
    for carrier in [Carrier::Tcp, Carrier::FastTcp] {
        let (mut reader, mut writer) = connection_pair(carrier, "/copy/w").await;
        let send = async {
            for _ in 0..FRAMES {
                writer
                    .write_message(&yarp_proto::command::PortCommand::data(), &blocks)
                    .await
                    .unwrap();
            }
        };
        let receive = async {
            let mut moved = Vec::with_capacity(FRAMES);
            let mut kept = Vec::new();
            for _ in 0..FRAMES {
                let m = reader.read_message().await.unwrap();
                moved.push(reader.bytes_moved());
                let got = Image::decode_shared(&m.body).unwrap();
                assert!(m.body.as_ptr_range().contains(&got.data.as_ptr()));
                assert_eq!(got, img, "{carrier}");
                kept.push(got); // frames stay alive while later ones arrive
                reader.write_ack().await.unwrap();
            }
            moved
        };
        let ((), moved) = tokio::join!(send, receive);
        for (i, pair) in moved.windows(2).enumerate() {
            let per_frame = pair[1] - pair[0];
            assert!(
                per_frame < 100,
                "{carrier}: frame {} moved {per_frame} bytes in the read buffer (all: {moved:?})",
                i + 2
            );
        }
        eprintln!("{carrier}: bytes moved by the read buffer after each frame: {moved:?}");
    }
}

/// A large reply (an image-sized string, as an RPC answer may carry) is read in a handful of
/// socket reads, not one per byte (it took 230 000 system calls and ~230 ms over fast_tcp when
/// the reply scanner could not say how much it lacked); so is a long line on a text carrier.
#[tokio::test]
async fn large_replies_and_text_lines_are_read_in_few_socket_reads() {
    use yarp_proto::command::PortCommand;
    let blob = Bottle::new()
        .with("a".repeat(320 * 240 * 3))
        .with(Bottle::new().with("b".repeat(100_000)).with(7));
    for carrier in [Carrier::Tcp, Carrier::FastTcp, Carrier::TextAck] {
        let (mut server, mut client) = connection_pair(carrier, "/few/c").await;
        let request = blob.to_bytes();
        let before = server.reads();
        let ask = async {
            client
                .write_message(&PortCommand::data_with(true, None), &[&request])
                .await
                .unwrap();
        };
        let (m, ()) = tokio::join!(server.read_message(), ask);
        let m = m.unwrap();
        let server_reads = server.reads() - before;
        assert_eq!(Bottle::decode(&m.body).unwrap(), blob, "{carrier}");
        let before = client.reads();
        let answer = async {
            server.write_reply_and_ack(&blob).await.unwrap();
        };
        let (reply, ()) = tokio::join!(client.read_reply(), answer);
        assert_eq!(reply.unwrap(), blob, "{carrier}");
        client.read_ack().await.unwrap();
        let client_reads = client.reads() - before;
        eprintln!("{carrier}: request {server_reads} reads, reply and ack {client_reads} reads");
        // Binary frames: loopback hands over 64 KiB or more per read (~6 for these 330 KB;
        // the readiness waits that found nothing count too). Text comes in 4 KiB reads, so an
        // idle text connection stays small: ~80 here. One a byte would be 330 000.
        let most = if carrier.is_text() {
            request.len() / 4096 + 64
        } else {
            64
        };
        for (what, reads) in [("request", server_reads), ("reply", client_reads)] {
            assert!(
                reads as usize <= most,
                "{carrier}: the {what} took {reads} socket reads"
            );
        }
    }
}

#[tokio::test]
async fn mock_yarp_writer_tcp_with_d_gets_empty_reply_and_ack() {
    let (_ns, names) = setup().await;
    let r = InputPort::open("/m/r", &names, PortOptions::default())
        .await
        .unwrap();
    let mut s = mock_tcp_writer(r.addr().port(), "/m/w").await;
    // ~D with the bytes of `1 2 3` from `docs/yarp-protocol.md` §3.2.
    let body = [1, 1, 0, 0, 3, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0];
    s.write_all(&tcp_message(&KEY_D, &body)).await.unwrap();
    assert_eq!(read_exact(&mut s, 8).await, TCP_ACK);
    let d = r.read_timeout(WAIT).await.unwrap();
    assert_eq!(d.bottle().unwrap(), Bottle::parse_text("1 2 3"));
    assert_eq!(d.source, "/m/w");
    // `d`: a reader without a reply still answers with the empty Bottle, then the ack.
    s.write_all(&tcp_message(&KEY_SMALL_D, &body))
        .await
        .unwrap();
    assert_eq!(read_exact(&mut s, 8).await, [0, 1, 0, 0, 0, 0, 0, 0]);
    assert_eq!(read_exact(&mut s, 8).await, TCP_ACK);
    // Envelope in the string form, as YARP writes it (15 digits).
    let mut cmd = vec![21, 0, 0, 0, 0x7E, 0, 0, 1];
    cmd.extend_from_slice(b"D 7 1600000000.12346\0");
    s.write_all(&tcp_message(&cmd, &body)).await.unwrap();
    assert_eq!(read_exact(&mut s, 8).await, TCP_ACK);
    let d = r.read_timeout(WAIT).await.unwrap();
    assert_eq!(d.envelope.as_deref(), Some("7 1600000000.12346"));
    assert_eq!(d.stamp, Some(Stamp::new(7, 1600000000.12346)));
    // q: acked, then the port closes the connection.
    let mut q = b"YA\x0a\x00\x00\x00RP\x01\x01".to_vec();
    q.extend_from_slice(&[0xFF; 8]);
    q.extend_from_slice(&10i32.to_le_bytes());
    q.extend_from_slice(&0i32.to_le_bytes());
    q.extend_from_slice(&[2, 0, 0, 0, 0x7E, 0, 0, 1, b'q', 0]);
    s.write_all(&q).await.unwrap();
    assert_eq!(read_exact(&mut s, 8).await, TCP_ACK);
    assert!(read_to_close(&mut s).await.is_empty());
    r.close().await.unwrap();
}

#[tokio::test]
async fn mock_yarp_writer_text_and_text_ack() {
    let (_ns, names) = setup().await;
    let r = fifo_reader("/mt/r", &names, 8).await;
    let port = r.addr().port();
    // text: Welcome is sent (a YARP text writer never reads it); a multi-line Bottle.
    let mut s = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    s.write_all(b"CONNECT /mt/w\r\n").await.unwrap();
    assert_eq!(read_line(&mut s).await, "Welcome /mt/w");
    s.write_all(b"D 7 1600000000.12346\r\n0.5 (1\r\n2) \"a b\"\r\n")
        .await
        .unwrap();
    let d = r.read_timeout(WAIT).await.unwrap();
    assert_eq!(d.bottle().unwrap(), Bottle::parse_text("0.5 (1 2) \"a b\""));
    assert_eq!(d.stamp, Some(Stamp::new(7, 1600000000.12346)));
    assert_eq!(d.carrier, Carrier::Text);
    // `*` describes the port in text.
    s.write_all(b"*\r\n").await.unwrap();
    let line = read_line(&mut s).await;
    assert!(
        line.starts_with("This is /mt/r at tcp://127.0.0.1:"),
        "{line}"
    );
    assert_eq!(read_line(&mut s).await, "There are no outgoing connections");
    assert_eq!(
        read_line(&mut s).await,
        "There is an input connection from /mt/w to /mt/r using text"
    );
    // Unknown commands get YARP's text answer.
    s.write_all(b"zz\r\n").await.unwrap();
    assert_eq!(read_line(&mut s).await, "Port command not understood.");
    drop(s);

    // text_ack: Welcome, then <ACK> after each message; `d` gets an empty reply line first.
    let mut s = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    s.write_all(b"CONNACK /mt/w2\r\n").await.unwrap();
    assert_eq!(read_line(&mut s).await, "Welcome /mt/w2");
    s.write_all(b"d\r\n1 2 3\r\n").await.unwrap();
    assert_eq!(read_line(&mut s).await, "");
    assert_eq!(read_line(&mut s).await, "<ACK>");
    let d = r.read_timeout(WAIT).await.unwrap();
    assert_eq!(d.bottle().unwrap(), Bottle::parse_text("1 2 3"));
    assert_eq!(d.source, "/mt/w2");
    s.write_all(b"q\r\n").await.unwrap();
    assert_eq!(read_line(&mut s).await, "<ACK>");
    assert!(read_to_close(&mut s).await.is_empty());
    r.close().await.unwrap();
}

#[tokio::test]
async fn our_writer_to_a_mock_yarp_reader() {
    let (ns, names) = setup().await;
    let w = OutputPort::open("/o/w", &names, PortOptions::default())
        .await
        .unwrap();
    let reader = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let rport = reader.local_addr().unwrap().port();
    ns.insert("/mock/r", rport).await;
    // yarp connect's admin dialogue, byte for byte as in the captures.
    let mut a = TcpStream::connect(w.addr()).await.unwrap();
    a.write_all(b"CONNACK admin\r\n").await.unwrap();
    assert_eq!(read_line(&mut a).await, "Welcome admin");
    a.write_all(b"a\r\n[list] [out] \"/mock/r\"\r\n")
        .await
        .unwrap();
    assert_eq!(read_line(&mut a).await, "");
    assert_eq!(read_line(&mut a).await, "<ACK>");
    drop(a);
    let accept = tokio::spawn(async move { reader.accept().await.unwrap().0 });
    let mut a = TcpStream::connect(w.addr()).await.unwrap();
    a.write_all(b"CONNACK admin\r\na\r\n[add] \"tcp://mock/r\"\r\n")
        .await
        .unwrap();
    // Our port connects to the reader before it answers; the mock answers the header.
    let mut m = tokio::time::timeout(WAIT, accept).await.unwrap().unwrap();
    let mut want = b"YA\xe4\x1e\x00\x00RP".to_vec();
    want.extend_from_slice(&[5, 0, 0, 0]);
    want.extend_from_slice(b"/o/w\0");
    assert_eq!(read_exact(&mut m, want.len()).await, want);
    m.write_all(&yarp_number(rport as i32)).await.unwrap();
    assert_eq!(read_line(&mut a).await, "Welcome admin");
    assert_eq!(
        read_line(&mut a).await,
        "0 \"Added connection from /o/w to tcp://mock/r\\r\\n\""
    );
    assert_eq!(read_line(&mut a).await, "<ACK>");
    drop(a);
    // A message: index, ~D, body, exactly as YARP; we ack it.
    w.write(Bottle::new().with("hello"), None);
    let want = tcp_message(&KEY_D, &Bottle::new().with("hello").to_bytes());
    assert_eq!(read_exact(&mut m, want.len()).await, want);
    m.write_all(&TCP_ACK).await.unwrap();
    // [list] [out] NAME now shows the route.
    let req = Bottle::parse_text("[list] [out] \"/mock/r\"");
    let route = admin_call(&names, "/o/w", &req, WAIT).await.unwrap();
    assert_eq!(
        route.to_text(),
        "(from \"/o/w\") (to \"/mock/r\") (carrier tcp)"
    );
    // Close: the reader gets q (string form), acks it, and the socket closes.
    let closing = tokio::spawn(w.close());
    let want = {
        let mut v = b"YA\x0a\x00\x00\x00RP\x01\x01".to_vec();
        v.extend_from_slice(&[0xFF; 8]);
        v.extend_from_slice(&10i32.to_le_bytes());
        v.extend_from_slice(&0i32.to_le_bytes());
        v.extend_from_slice(&[2, 0, 0, 0, 0x7E, 0, 0, 1, b'q', 0]);
        v
    };
    assert_eq!(read_exact(&mut m, want.len()).await, want);
    m.write_all(&TCP_ACK).await.unwrap();
    assert!(read_to_close(&mut m).await.is_empty());
    closing.await.unwrap().unwrap();
    assert!(!ns.has("/o/w"));
}

#[tokio::test]
async fn admin_commands() {
    let (_ns, names) = setup().await;
    let w = OutputPort::open("/a/w", &names, PortOptions::default())
        .await
        .unwrap();
    let r = InputPort::open("/a/r", &names, PortOptions::default())
        .await
        .unwrap();
    let call = |port: &'static str, text: &'static str| {
        let names = names.clone();
        async move {
            admin_call(&names, port, &Bottle::parse_text(text), WAIT)
                .await
                .unwrap()
        }
    };
    assert_eq!(call("/a/r", "[ver]").await.to_text(), "[ver] 1 2 3");
    let help = call("/a/w", "[help]").await;
    assert_eq!(
        help.get(0).and_then(Value::as_vocab).unwrap().as_string(),
        "many"
    );
    assert!(help.len() > 5);
    // Input-only ports refuse outputs, with YARP's words.
    assert_eq!(
        call("/a/r", "[add] \"/a/w\"").await.to_text(),
        "-1 \"Outputs not allowed\\r\\n\""
    );
    assert_eq!(
        call("/a/w", "[add] \"/nobody\"").await.to_text(),
        "-1 \"Do not know how to connect to /nobody\\r\\n\""
    );
    assert_eq!(
        call("/a/w", "[add] \"/a/r\" fast_tcp").await.get(0),
        Some(&Value::Int32(0))
    );
    assert_eq!(call("/a/w", "[list] [out]").await.to_text(), "\"/a/r\"");
    // Wait (bounded) for the input to be registered on the reader.
    let mut listed = Bottle::new();
    for _ in 0..500 {
        listed = call("/a/r", "[list] [in]").await;
        if !listed.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(listed.to_text(), "\"/a/w\"");
    assert_eq!(
        call("/a/r", "[list] [in] \"/a/w\"").await.to_text(),
        "(from \"/a/w\") (to \"/a/r\") (carrier fast_tcp)"
    );
    assert_eq!(call("/a/w", "[prop] [get]").await, Bottle::new());
    assert_eq!(
        call("/a/w", "[frob]").await.to_text(),
        "[fail] \"send [help] for list of valid commands\""
    );
    assert_eq!(
        call("/a/w", "[del] \"/a/r\"").await.to_text(),
        "0 \"Removed connection from /a/w to /a/r\\r\\n\""
    );
    assert_eq!(call("/a/w", "[list] [out]").await, Bottle::new());
    // Binary admin over tcp, as `yarp rpc /a/w admin`.
    let mut c = RpcClient::connect(&names, "/a/w", "/rpc-helper", WAIT)
        .await
        .unwrap();
    assert_eq!(
        c.admin(&Bottle::parse_text("[ver]"))
            .await
            .unwrap()
            .to_text(),
        "[ver] 1 2 3"
    );
    c.close().await.unwrap();
    w.close().await.unwrap();
    r.close().await.unwrap();
}

#[tokio::test]
async fn legacy_text_commands_add_and_remove_outputs() {
    let (_ns, names) = setup().await;
    let w = OutputPort::open("/l/w", &names, PortOptions::default())
        .await
        .unwrap();
    let r = InputPort::open("/l/r", &names, PortOptions::default())
        .await
        .unwrap();
    let mut s = TcpStream::connect(w.addr()).await.unwrap();
    s.write_all(b"CONNECT human\r\n/l/r\r\n").await.unwrap();
    assert_eq!(read_line(&mut s).await, "Welcome human");
    assert_eq!(
        read_line(&mut s).await,
        "Added connection from /l/w to /l/r"
    );
    w.write(Bottle::new().with(5), None);
    assert_eq!(
        r.read_timeout(WAIT).await.unwrap().bottle().unwrap(),
        Bottle::new().with(5)
    );
    s.write_all(b"!/l/r\r\n").await.unwrap();
    assert_eq!(
        read_line(&mut s).await,
        "Removed connection from /l/w to /l/r"
    );
    s.write_all(b"!/l/r\r\n").await.unwrap();
    assert_eq!(
        read_line(&mut s).await,
        "Could not find an outgoing connection to /l/r"
    );
    w.close().await.unwrap();
    r.close().await.unwrap();
}

#[tokio::test]
async fn rpc_server_and_client() {
    let (_ns, names) = setup().await;
    let srv = RpcServer::open("/s/rpc", &names, PortOptions::default(), |req: Bottle| {
        if req.get(0).and_then(Value::as_str) == Some("slow") {
            std::thread::sleep(Duration::from_secs(3));
        }
        Bottle::new().with("ack").with(Value::List(req))
    })
    .await
    .unwrap();
    let mut c = RpcClient::connect(&names, "/s/rpc", "/s/cli", WAIT)
        .await
        .unwrap();
    let reply = c.call(&Bottle::new().with("status")).await.unwrap();
    assert_eq!(reply.to_text(), "ack (status)");
    // Over text_ack too (reply line, then <ACK>).
    let mut t = RpcClient::connect_at(srv.addr(), "/s/rpc", "/s/cli2", Carrier::TextAck, WAIT)
        .await
        .unwrap();
    assert_eq!(
        t.call(&Bottle::parse_text("1 2")).await.unwrap().to_text(),
        "ack (1 2)"
    );
    // A call that outlives its timeout fails, and the spent connection says so.
    let mut slow = RpcClient::connect_at(
        srv.addr(),
        "/s/rpc",
        "/s/cli3",
        Carrier::Tcp,
        Duration::from_millis(200),
    )
    .await
    .unwrap();
    assert!(slow.call(&Bottle::new().with("slow")).await.is_err());
    assert!(slow.call(&Bottle::new().with("x")).await.is_err());
    // The server still serves the others.
    assert_eq!(
        c.call(&Bottle::new().with("again"))
            .await
            .unwrap()
            .to_text(),
        "ack (again)"
    );
    c.close().await.unwrap();
    t.close().await.unwrap();
    srv.close().await.unwrap();
}

#[tokio::test]
async fn bad_input_closes_one_connection_and_the_port_keeps_serving() {
    let (_ns, names) = setup().await;
    let r = InputPort::open(
        "/b/r",
        &names,
        PortOptions {
            limits: Limits {
                max_message: 1 << 20,
                ..Limits::default()
            },
            input_policy: InputPolicy::Fifo { bound: 16 },
            ..PortOptions::default()
        },
    )
    .await
    .unwrap();
    let port = r.addr().port();

    // Unknown carrier: YARP's error text, then close.
    let mut s = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    s.write_all(b"hello wo").await.unwrap();
    let text = String::from_utf8(read_to_close(&mut s).await).unwrap();
    assert!(
        text.starts_with("* Error. Protocol not found.\r\n"),
        "{text}"
    );

    // Recognised but unsupported carrier (mcast): closed without a header reply.
    let mut s = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    s.write_all(b"YA\x62\x1e\x00\x00RP\x03\x00\x00\x00/u\x00")
        .await
        .unwrap();
    assert!(read_to_close(&mut s).await.is_empty());

    // Oversize length field: 1 GiB announced; closed before any payload is sent.
    let mut s = mock_tcp_writer(port, "/b/big").await;
    let mut idx = b"YA\x0a\x00\x00\x00RP\x02\x01".to_vec();
    idx.extend_from_slice(&[0xFF; 8]);
    idx.extend_from_slice(&8i32.to_le_bytes());
    idx.extend_from_slice(&(1i32 << 30).to_le_bytes());
    idx.extend_from_slice(&0i32.to_le_bytes());
    s.write_all(&idx).await.unwrap();
    assert!(read_to_close(&mut s).await.is_empty());

    // Garbage after a valid header: not an index.
    let mut s = mock_tcp_writer(port, "/b/garbage").await;
    s.write_all(b"this is not a YARP index at all")
        .await
        .unwrap();
    assert!(read_to_close(&mut s).await.is_empty());

    // A port command without '~'.
    let mut s = mock_tcp_writer(port, "/b/cmd").await;
    s.write_all(&tcp_message(
        &[0, 0, 0, 0, 0x7F, b'D', 0, 1],
        &[0, 1, 0, 0, 0, 0, 0, 0],
    ))
    .await
    .unwrap();
    assert!(read_to_close(&mut s).await.is_empty());

    // A body that is not a Bottle is still delivered raw (an unknown Portable); a truncated
    // frame (peer vanishes mid-message) delivers nothing.
    let mut s = mock_tcp_writer(port, "/b/trunc").await;
    let full = tcp_message(&KEY_D, &Bottle::new().with(1).to_bytes());
    s.write_all(&full[..full.len() - 3]).await.unwrap();
    drop(s);

    // Text carrier line longer than the limit.
    let mut s = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    s.write_all(b"CONNECT /b/long\r\nD\r\n").await.unwrap();
    assert_eq!(read_line(&mut s).await, "Welcome /b/long");
    let long = vec![b'7'; (1 << 20) + 10];
    let _ = s.write_all(&long).await;
    assert!(read_to_close(&mut s).await.is_empty());

    // A probe (connect, close) is tolerated.
    drop(TcpStream::connect(("127.0.0.1", port)).await.unwrap());

    // After all that, a good writer still gets through, and nothing bad was delivered.
    let mut s = mock_tcp_writer(port, "/b/good").await;
    s.write_all(&tcp_message(&KEY_D, &Bottle::new().with("ok").to_bytes()))
        .await
        .unwrap();
    assert_eq!(read_exact(&mut s, 8).await, TCP_ACK);
    let d = r.read_timeout(WAIT).await.unwrap();
    assert_eq!(d.source, "/b/good");
    assert_eq!(d.bottle().unwrap(), Bottle::new().with("ok"));
    assert!(r.try_read().is_none());
    r.close().await.unwrap();
}

#[tokio::test]
async fn connection_flood_is_capped() {
    let (_ns, names) = setup().await;
    let r = InputPort::open(
        "/f/r",
        &names,
        PortOptions {
            max_connections: 4,
            ..PortOptions::default()
        },
    )
    .await
    .unwrap();
    let port = r.addr().port();
    // Four writers hold every slot.
    let mut held = Vec::new();
    for k in 0..4 {
        held.push(mock_tcp_writer(port, &format!("/f/w{k}")).await);
    }
    // The fifth is closed unread.
    let mut extra = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    assert!(read_to_close(&mut extra).await.is_empty());
    // The held ones still work.
    held[0]
        .write_all(&tcp_message(&KEY_D, &Bottle::new().with(1).to_bytes()))
        .await
        .unwrap();
    assert_eq!(read_exact(&mut held[0], 8).await, TCP_ACK);
    // Freeing slots lets new connections in (bounded retry while the port notices the closes).
    held.clear();
    let mut ok = false;
    for _ in 0..200 {
        let mut s = TcpStream::connect(("127.0.0.1", port)).await.unwrap();
        let mut h = b"YA\xe4\x1e\x00\x00RP".to_vec();
        h.extend_from_slice(&[6, 0, 0, 0]);
        h.extend_from_slice(b"/f/w9\0");
        s.write_all(&h).await.unwrap();
        let mut reply = [0u8; 8];
        if let Ok(Ok(8)) = tokio::time::timeout(WAIT, s.read(&mut reply)).await {
            ok = reply == yarp_number(port as i32);
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(ok, "a slot was freed");
    r.close().await.unwrap();
}

#[tokio::test]
async fn slow_reader_loses_oldest_and_never_holds_up_the_others() {
    let (ns, names) = setup().await;
    let w = OutputPort::open(
        "/q/w",
        &names,
        PortOptions {
            reader_queue: 2,
            ..PortOptions::default()
        },
    )
    .await
    .unwrap();
    let fast = fifo_reader("/q/fast", &names, 64).await;
    // The slow reader: accepts, answers the header, then never acks.
    let slow = TcpListener::bind("127.0.0.1:0").await.unwrap();
    ns.insert("/q/slow", slow.local_addr().unwrap().port())
        .await;
    let slow_port = slow.local_addr().unwrap().port();
    let slow_task = tokio::spawn(async move {
        let (mut s, _) = slow.accept().await.unwrap();
        let mut head = [0u8; 8 + 4 + 5];
        s.read_exact(&mut head).await.unwrap();
        s.write_all(&yarp_number(slow_port as i32)).await.unwrap();
        // Hold the socket open without reading or acking.
        tokio::time::sleep(Duration::from_secs(30)).await;
        drop(s);
    });
    w.connect("/q/slow", Carrier::Tcp).await.unwrap();
    w.connect("/q/fast", Carrier::Tcp).await.unwrap();
    for k in 0..50 {
        w.write(Bottle::new().with(k), None);
        let d = fast.read_timeout(WAIT).await.expect("fast reader keeps up");
        assert_eq!(d.bottle().unwrap(), Bottle::new().with(k));
    }
    let outs = w.outputs();
    let slow_info = outs.iter().find(|o| o.to == "/q/slow").unwrap();
    assert!(slow_info.queued <= 2, "bounded queue: {slow_info:?}");
    assert!(slow_info.dropped >= 47, "oldest dropped: {slow_info:?}");
    let fast_info = outs.iter().find(|o| o.to == "/q/fast").unwrap();
    assert_eq!(fast_info.dropped, 0);
    slow_task.abort();
    w.close().await.unwrap();
    fast.close().await.unwrap();
}

#[tokio::test]
async fn keep_newest_drops_unread_messages() {
    let (_ns, names) = setup().await;
    let w = OutputPort::open("/k/w", &names, PortOptions::default())
        .await
        .unwrap();
    let r = InputPort::open("/k/r", &names, PortOptions::default())
        .await
        .unwrap();
    w.connect("/k/r", Carrier::Tcp).await.unwrap();
    for k in 0..5 {
        w.write(Bottle::new().with(k), None);
    }
    assert!(w.flush(WAIT).await);
    // Bounded wait until the last one has arrived; then only it is left.
    let mut last = None;
    for _ in 0..500 {
        if let Some(d) = r.try_read() {
            last = Some(d.bottle().unwrap());
            if last == Some(Bottle::new().with(4)) {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert_eq!(last, Some(Bottle::new().with(4)));
    assert!(r.try_read().is_none());
    w.close().await.unwrap();
    r.close().await.unwrap();
}

#[tokio::test]
async fn duplicate_input_replaces_the_old_one() {
    let (_ns, names) = setup().await;
    let r = InputPort::open("/d/r", &names, PortOptions::default())
        .await
        .unwrap();
    let port = r.addr().port();
    let mut first = mock_tcp_writer(port, "/d/w").await;
    let _second = mock_tcp_writer(port, "/d/w").await;
    // The first connection is dropped by the port.
    assert!(read_to_close(&mut first).await.is_empty());
    assert_eq!(r.sources(), vec!["/d/w".to_string()]);
    r.close().await.unwrap();
}

#[tokio::test]
async fn input_close_asks_the_source_to_disconnect() {
    let (ns, names) = setup().await;
    let w = OutputPort::open("/c/w", &names, PortOptions::default())
        .await
        .unwrap();
    let r = InputPort::open("/c/r", &names, PortOptions::default())
        .await
        .unwrap();
    w.connect("/c/r", Carrier::Tcp).await.unwrap();
    w.write(Bottle::new().with(1), None);
    assert!(r.read_timeout(WAIT).await.is_some());
    r.close().await.unwrap();
    assert!(!ns.has("/c/r"));
    // The writer got [del] from the reader and dropped its output.
    assert!(w.outputs().is_empty());
    w.close().await.unwrap();
}

#[tokio::test]
async fn a_reader_that_vanishes_is_dropped_and_the_others_keep_receiving() {
    let (ns, names) = setup().await;
    let w = OutputPort::open("/v/w", &names, PortOptions::default())
        .await
        .unwrap();
    let good = fifo_reader("/v/good", &names, 16).await;
    // A mock text reader: reads the header, answers Welcome, reads one message, then vanishes.
    let gone = TcpListener::bind("127.0.0.1:0").await.unwrap();
    ns.insert("/v/gone", gone.local_addr().unwrap().port())
        .await;
    let mock = tokio::spawn(async move {
        let (mut s, _) = gone.accept().await.unwrap();
        assert_eq!(read_line(&mut s).await, "CONNECT /v/w");
        s.write_all(b"Welcome /v/w\r\n").await.unwrap();
        assert_eq!(read_line(&mut s).await, "D");
        assert_eq!(read_line(&mut s).await, "1 one");
        // Gone without a word.
    });
    w.connect("/v/gone", Carrier::Text).await.unwrap();
    w.connect("/v/good", Carrier::Tcp).await.unwrap();
    w.write(Bottle::parse_text("1 one"), None);
    tokio::time::timeout(WAIT, mock).await.unwrap().unwrap();
    let mut k = 2;
    let mut dropped = false;
    // Keep writing until the port notices (bounded); the good reader gets every message.
    assert_eq!(
        good.read_timeout(WAIT).await.unwrap().bottle().unwrap(),
        Bottle::parse_text("1 one")
    );
    while k < 400 {
        w.write(Bottle::new().with(k), None);
        assert_eq!(
            good.read_timeout(WAIT).await.unwrap().bottle().unwrap(),
            Bottle::new().with(k)
        );
        if w.outputs().iter().all(|o| o.to != "/v/gone") {
            dropped = true;
            break;
        }
        k += 1;
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(dropped, "the vanished reader was removed");
    w.close().await.unwrap();
    good.close().await.unwrap();
}

#[tokio::test]
async fn inline_rpc_handler_answers_and_survives_a_panic() {
    let (_ns, names) = setup().await;
    let srv = RpcServer::open_inline(
        "/s/inline",
        &names,
        PortOptions::default(),
        |req: Bottle| {
            if req.get(0).and_then(Value::as_str) == Some("boom") {
                panic!("handler bug");
            }
            Bottle::new().with("ok").with(Value::List(req))
        },
    )
    .await
    .unwrap();
    let mut c = RpcClient::connect(&names, "/s/inline", "/s/icli", WAIT)
        .await
        .unwrap();
    assert_eq!(
        c.call(&Bottle::new().with(1)).await.unwrap().to_text(),
        "ok (1)"
    );
    let err = c.call(&Bottle::new().with("boom")).await.unwrap();
    assert_eq!(err.to_text(), "error \"rpc handler panicked\"");
    assert_eq!(
        c.call(&Bottle::new().with(2)).await.unwrap().to_text(),
        "ok (2)"
    );
    c.close().await.unwrap();
    srv.close().await.unwrap();
}

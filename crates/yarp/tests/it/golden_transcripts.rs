//! Golden tests against real YARP 3.5.0 traffic (`proto/vectors/`, copied from the loopback
//! captures). For every port-to-port connection: the initiator's bytes go through our
//! acceptor-side decoders and the acceptor's bytes through our initiator-side decoders; the
//! decoded values must be what real YARP printed (`*.log`), and our encoders must produce the
//! same bytes as real YARP for the same messages. The `replay` tests then send the captured
//! initiator bytes over loopback to our own ports (writer, reader, RPC server) and require the
//! captured acceptor bytes back (admin dialogues byte for byte; data connections after the
//! header reply's port number, which is ours).
//!
//! Block split: YARP sends a Bottle message as two blocks (port command, body) and an image as
//! three (command, 60-byte header, pixels); our encoder uses the same split, so whole messages
//! (index included) are compared byte for byte rather than only the concatenated payloads.

use std::collections::HashMap;
use std::path::PathBuf;
use yarp_proto::admin::{self, AdminRequest, Direction, Route};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::{
    self, decode_connection_header, decode_header_reply, decode_index, decode_tcp_ack,
    decode_text_ack, decode_text_bottle, decode_text_message, encode_connection_header,
    encode_header_reply, encode_message, Carrier, ConnectionHeader, Limits, Progress, TCP_ACK,
    TEXT_ACK,
};
use yarp_proto::command::PortCommand;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

// ---------------------------------------------------------------------------------------------
// Transcript parser: `=== connection N: initiator port A -> acceptor port B`, then segments
// `>> hex… |ascii|` / `<< hex… |ascii|`, continuation lines indented with three spaces.

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Dir {
    /// Initiator to acceptor (`>>`).
    Out,
    /// Acceptor to initiator (`<<`).
    In,
}

#[derive(Debug)]
struct Connection {
    number: usize,
    acceptor_port: u16,
    segments: Vec<(Dir, Vec<u8>)>,
}

impl Connection {
    fn stream(&self, dir: Dir) -> Vec<u8> {
        self.segments
            .iter()
            .filter(|(d, _)| *d == dir)
            .flat_map(|(_, b)| b.iter().copied())
            .collect()
    }
}

fn parse_hex_part(line: &str, file: &str, lineno: usize) -> Vec<u8> {
    let hex = match line.find("  |") {
        Some(at) => &line[..at],
        None => line,
    };
    hex.split_whitespace()
        .map(|h| {
            u8::from_str_radix(h, 16)
                .unwrap_or_else(|_| panic!("{file}:{lineno}: bad hex byte {h:?}"))
        })
        .collect()
}

fn parse_transcript(text: &str, file: &str) -> Vec<Connection> {
    let mut conns: Vec<Connection> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let lineno = i + 1;
        if let Some(rest) = line.strip_prefix("=== connection ") {
            let (num, rest) = rest.split_once(':').expect("connection number");
            let acceptor = rest
                .rsplit("acceptor port ")
                .next()
                .and_then(|p| p.trim().parse().ok())
                .unwrap_or_else(|| panic!("{file}:{lineno}: no acceptor port"));
            conns.push(Connection {
                number: num.trim().parse().expect("connection number"),
                acceptor_port: acceptor,
                segments: Vec::new(),
            });
        } else if let Some(rest) = line.strip_prefix(">> ") {
            let c = conns.last_mut().expect("segment before connection");
            c.segments
                .push((Dir::Out, parse_hex_part(rest, file, lineno)));
        } else if let Some(rest) = line.strip_prefix("<< ") {
            let c = conns.last_mut().expect("segment before connection");
            c.segments
                .push((Dir::In, parse_hex_part(rest, file, lineno)));
        } else if let Some(rest) = line.strip_prefix("   ") {
            let c = conns.last_mut().expect("continuation before connection");
            let seg = c.segments.last_mut().expect("continuation before segment");
            seg.1.extend(parse_hex_part(rest, file, lineno));
        } else if !line.trim().is_empty() {
            panic!("{file}:{lineno}: unexpected line {line:?}");
        }
    }
    conns
}

fn vectors_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../proto/vectors")
}

fn load(name: &str) -> (Vec<Connection>, HashMap<String, String>) {
    let dir = vectors_dir();
    let txt = std::fs::read_to_string(dir.join(format!("{name}.txt"))).expect("transcript");
    let log = std::fs::read_to_string(dir.join(format!("{name}.log"))).expect("log");
    let decoded = log
        .lines()
        .filter(|l| !l.starts_with('['))
        .filter_map(|l| l.split_once(" -> "))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    (parse_transcript(&txt, name), decoded)
}

/// Port number → port name, from the name server's `registration name N ip I port P` replies.
fn port_names(conns: &[Connection]) -> HashMap<u16, String> {
    let mut map = HashMap::new();
    for c in conns.iter().filter(|c| c.acceptor_port == 10000) {
        let reply = String::from_utf8_lossy(&c.stream(Dir::In)).into_owned();
        for line in reply.lines() {
            let t: Vec<&str> = line.split_whitespace().collect();
            if t.len() == 9 && t[0] == "registration" {
                if let Ok(p) = t[6].parse() {
                    map.insert(p, t[2].to_string());
                }
            }
        }
    }
    map
}

// ---------------------------------------------------------------------------------------------
// Our decoders over one connection

/// One message as our acceptor decodes it.
#[derive(Debug)]
struct Received {
    command: PortCommand,
    /// The body in binary form (text bodies re-encoded, as our input ports do).
    body: Vec<u8>,
    /// The exact bytes of the message on the wire (index + payload, or the text lines).
    wire: Vec<u8>,
    /// The block lengths of the index (binary carriers).
    blocks: Vec<usize>,
}

/// Runs the initiator's bytes through our acceptor-side decoders.
fn decode_as_acceptor(bytes: &[u8]) -> (Carrier, String, usize, Vec<Received>) {
    let limits = Limits::default();
    let (header, mut at) = decode_connection_header(bytes)
        .expect("valid header")
        .done()
        .expect("complete header");
    let ConnectionHeader::Known { carrier, sender } = header else {
        panic!("unknown carrier {header:?}");
    };
    let header_len = at;
    let mut msgs = Vec::new();
    while at < bytes.len() {
        let rest = &bytes[at..];
        if carrier.is_text() {
            let (m, used) = decode_text_message(rest, limits)
                .expect("valid text message")
                .done()
                .expect("complete text message");
            let body = m
                .body
                .map(|t| Bottle::parse_text(&t).to_bytes())
                .unwrap_or_default();
            msgs.push(Received {
                command: m.command,
                body,
                wire: rest[..used].to_vec(),
                blocks: Vec::new(),
            });
            at += used;
        } else {
            let (index, head) = decode_index(rest, limits)
                .expect("valid index")
                .done()
                .expect("complete index");
            let (range, used) = carrier::decode_message(rest, limits)
                .expect("valid message")
                .done()
                .expect("complete message");
            assert_eq!(range.start, head);
            let payload = &rest[range];
            let (command, n) = PortCommand::decode_binary(payload).expect("port command");
            msgs.push(Received {
                command,
                body: payload[n..].to_vec(),
                wire: rest[..used].to_vec(),
                blocks: index.blocks.clone(),
            });
            at += used;
        }
    }
    (carrier, sender, header_len, msgs)
}

/// What our initiator-side decoders read back for each message.
#[derive(Debug, Default)]
struct Answer {
    /// The reply Bottle, for messages that asked for one (`d`, `a`).
    reply: Option<Bottle>,
    /// Exact reply bytes.
    reply_wire: Vec<u8>,
    /// Exact ack bytes.
    ack_wire: Vec<u8>,
}

/// Runs the acceptor's bytes through our initiator-side decoders, message by message.
fn decode_as_initiator(
    carrier: Carrier,
    bytes: &[u8],
    sent: &[Received],
) -> (Vec<u8>, Vec<Answer>) {
    let limits = Limits::default();
    // A plain text initiator never reads the Welcome line; we still consume it here to check it.
    let header_carrier = if carrier == Carrier::Text {
        Carrier::TextAck
    } else {
        carrier
    };
    let (_, mut at) = decode_header_reply(header_carrier, bytes)
        .expect("valid header reply")
        .done()
        .expect("complete header reply");
    let header_reply = bytes[..at].to_vec();
    let mut answers = Vec::new();
    for m in sent {
        let mut a = Answer::default();
        let wants_reply = matches!(
            m.command,
            PortCommand::Data { reply: true, .. } | PortCommand::Admin
        ) && carrier.supports_reply();
        if wants_reply {
            let rest = &bytes[at..];
            let (b, used) = if carrier.is_text() {
                let (t, used) = decode_text_bottle(rest, limits)
                    .expect("valid reply")
                    .done()
                    .expect("complete reply");
                (Bottle::parse_text(&t), used)
            } else {
                Bottle::decode_prefix(rest).expect("reply bottle")
            };
            a.reply = Some(b);
            a.reply_wire = rest[..used].to_vec();
            at += used;
        }
        if carrier.requires_ack() {
            let rest = &bytes[at..];
            let used = if carrier.is_text() {
                decode_text_ack(rest).expect("ack").done().expect("ack").1
            } else {
                decode_tcp_ack(rest, limits)
                    .expect("ack")
                    .done()
                    .expect("ack")
                    .1
            };
            a.ack_wire = rest[..used].to_vec();
            at += used;
        }
        answers.push(a);
    }
    assert_eq!(at, bytes.len(), "acceptor bytes left over");
    (header_reply, answers)
}

/// Our encoding of a message from decoded values: command + Bottle body.
fn our_bottle_message(carrier: Carrier, command: &PortCommand, body: &Bottle) -> Vec<u8> {
    if carrier.is_text() {
        format!("{}{}\r\n", command.to_text_line(), body.to_text()).into_bytes()
    } else {
        encode_message(&[&command.to_binary(), &body.to_bytes()])
    }
}

/// Checks one port-to-port data connection in both directions; returns what was received.
fn check_connection(c: &Connection, names: &HashMap<u16, String>) -> (Carrier, Vec<Received>) {
    let to_acceptor = c.stream(Dir::Out);
    let to_initiator = c.stream(Dir::In);
    let (carrier, sender, header_len, msgs) = decode_as_acceptor(&to_acceptor);
    let ctx = format!("connection {} ({carrier})", c.number);
    // Our initiator header equals YARP's.
    assert_eq!(
        encode_connection_header(carrier, &sender).unwrap(),
        to_acceptor[..header_len],
        "{ctx}: header"
    );
    let (header_reply, answers) = decode_as_initiator(carrier, &to_initiator, &msgs);
    // Our acceptor's header reply equals YARP's: the listening port number, or Welcome.
    assert_eq!(
        encode_header_reply(carrier, c.acceptor_port, &sender),
        header_reply,
        "{ctx}: header reply"
    );
    for (m, a) in msgs.iter().zip(&answers) {
        if carrier.requires_ack() {
            let ack: &[u8] = if carrier.is_text() {
                TEXT_ACK
            } else {
                &TCP_ACK
            };
            assert_eq!(a.ack_wire, ack, "{ctx}: ack");
        }
        if m.command == PortCommand::Admin {
            check_admin(&ctx, m, a, c, names);
        }
    }
    (carrier, msgs)
}

/// An admin exchange: our reply for the same request and port state equals YARP's reply.
fn check_admin(ctx: &str, m: &Received, a: &Answer, c: &Connection, names: &HashMap<u16, String>) {
    let request = AdminRequest::parse(&Bottle::decode(&m.body).expect("admin bottle"));
    let me = names.get(&c.acceptor_port).expect("acceptor registered");
    let yarp_reply = a.reply.as_ref().expect("admin reply");
    let ours = match &request {
        AdminRequest::List {
            direction: Direction::Out,
            target: Some(t),
        } => {
            // YARP answered either nothing (not yet connected) or the route.
            if yarp_reply.is_empty() {
                Bottle::new()
            } else {
                let carrier = yarp_reply
                    .get(2)
                    .and_then(Value::as_list)
                    .and_then(|l| l.get(1))
                    .and_then(Value::as_str)
                    .and_then(Carrier::from_name)
                    .expect("route carrier");
                Route {
                    from: me.clone(),
                    to: t.clone(),
                    carrier,
                }
                .describe()
            }
        }
        AdminRequest::Add { dest, carrier } => {
            assert!(carrier.is_none());
            admin::status_reply(true, &admin::added_text(me, dest))
        }
        AdminRequest::Del(dest) => admin::del_reply::<String, _>(
            Ok(admin::removed_output_text(me, dest)),
            Err(yarp::remote::RouteError::NoSuchInput(dest.clone())),
        ),
        other => panic!("{ctx}: unexpected admin request {other:?}"),
    };
    assert_eq!(&ours, yarp_reply, "{ctx}: admin reply value");
    assert_eq!(
        format!("{}\r\n", ours.to_text()).into_bytes(),
        a.reply_wire,
        "{ctx}: admin reply bytes"
    );
    // Our encoding of the request itself equals what `Network::connect` sent.
    assert_eq!(
        our_bottle_message(Carrier::TextAck, &PortCommand::Admin, &request.to_bottle()),
        m.wire,
        "{ctx}: admin request bytes"
    );
}

fn port_to_port(conns: &[Connection]) -> impl Iterator<Item = &Connection> {
    conns.iter().filter(|c| c.acceptor_port != 10000)
}

// ---------------------------------------------------------------------------------------------

fn check_bottles(name: &str, label: &str) {
    let (conns, log) = load(name);
    let names = port_names(&conns);
    let mut data_conns = 0;
    let mut admin_conns = 0;
    for c in port_to_port(&conns) {
        let (carrier, msgs) = check_connection(c, &names);
        if carrier == Carrier::TextAck {
            admin_conns += 1;
            continue;
        }
        data_conns += 1;
        assert_eq!(carrier.name(), label);
        assert_eq!(msgs.len(), 3, "three data messages");
        let bottles: Vec<Bottle> = msgs
            .iter()
            .map(|m| Bottle::decode(&m.body).expect("body"))
            .collect();
        // What YARP's reader printed.
        assert_eq!(bottles[0].to_text(), log[&format!("{label} plain")]);
        assert_eq!(msgs[0].command, PortCommand::data());
        let stamp = Stamp::parse(msgs[1].command.envelope().expect("envelope")).unwrap();
        assert_eq!(
            format!("{} {}", bottles[1].to_text(), stamp.to_yarp_envelope()),
            log[&format!("{label} env")]
        );
        // The third message, from the scenario description: the uniform int list, envelope kept.
        assert_eq!(bottles[2], Bottle::parse_text("0 1 2 3"));
        assert!(bottles[2].iter().all(|v| matches!(v, Value::Int32(_))));
        assert_eq!(msgs[2].command.envelope(), msgs[1].command.envelope());
        // Our encoder: same bytes as YARP for the same command and values. The envelope text is
        // what YARP's Stamp writes (15 digits); our own default writes 17 (Stamp::to_envelope).
        for (m, b) in msgs.iter().zip(&bottles) {
            let cmd = match m.command.envelope() {
                Some(e) => {
                    let s = Stamp::parse(e).unwrap();
                    PortCommand::data_with(false, Some(s.to_yarp_envelope()))
                }
                None => PortCommand::data(),
            };
            assert_eq!(
                our_bottle_message(carrier, &cmd, b),
                m.wire,
                "{name}: data bytes"
            );
            if !carrier.is_text() {
                assert_eq!(m.blocks, [cmd.binary_len(), b.encoded_len()]);
            }
        }
    }
    assert_eq!(data_conns, 1);
    assert_eq!(admin_conns, 4, "list, add, list, del");
}

#[test]
fn bottles_over_tcp() {
    check_bottles("bottles-tcp", "tcp");
}

#[test]
fn bottles_over_fast_tcp() {
    check_bottles("bottles-fast_tcp", "fast_tcp");
}

#[test]
fn bottles_over_text() {
    check_bottles("bottles-text", "text");
}

#[test]
fn images_over_tcp() {
    let (conns, log) = load("image");
    let names = port_names(&conns);
    let mut images = Vec::new();
    for c in port_to_port(&conns) {
        let (carrier, msgs) = check_connection(c, &names);
        if carrier == Carrier::Tcp {
            assert_eq!(msgs.len(), 1);
            images.push(msgs.into_iter().next().unwrap());
        }
    }
    assert_eq!(images.len(), 2);
    for (m, key) in images.iter().zip(["img", "mono"]) {
        let img = Image::decode(&m.body).expect("image body");
        // The log prints width, height, row size and (for rgb) the pixel code.
        let want: Vec<i64> = log[key]
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        assert_eq!(img.width as i64, want[0]);
        assert_eq!(img.height as i64, want[1]);
        assert_eq!(img.stride() as i64, want[2]);
        if let Some(code) = want.get(3) {
            assert_eq!(img.code.0 .0 as i64, *code);
        }
        // Our encoding: three blocks, like YARP.
        let cmd = match m.command.envelope() {
            Some(e) => {
                PortCommand::data_with(false, Some(Stamp::parse(e).unwrap().to_yarp_envelope()))
            }
            None => PortCommand::data(),
        };
        let header = img.header();
        let ours = encode_message(&[&cmd.to_binary(), &header, &img.data]);
        assert_eq!(ours, m.wire, "{key}: image message bytes");
    }
    let rgb = Image::decode(&images[0].body).unwrap();
    assert_eq!(rgb.code, PixelCode::RGB);
    assert_eq!(
        Stamp::parse(images[0].command.envelope().unwrap()),
        Some(Stamp::new(3, 1600000001.5))
    );
    // Pixel (x, y) = (10x, 20y, 7), from the scenario description.
    for y in 0..3usize {
        let row = rgb.row(y);
        for x in 0..5usize {
            assert_eq!(&row[3 * x..3 * x + 3], [10 * x as u8, 20 * y as u8, 7]);
        }
    }
    let mono = Image::decode(&images[1].body).unwrap();
    assert_eq!(mono.code, PixelCode::MONO);
    assert_eq!(images[1].command.envelope(), None);
}

#[test]
fn rpc_over_tcp() {
    let (conns, log) = load("rpc");
    let names = port_names(&conns);
    let mut found = false;
    for c in port_to_port(&conns) {
        let (carrier, msgs) = check_connection(c, &names);
        if carrier != Carrier::Tcp {
            continue;
        }
        found = true;
        assert_eq!(msgs.len(), 2, "request and q");
        assert_eq!(msgs[0].command, PortCommand::data_with(true, None));
        assert_eq!(msgs[1].command, PortCommand::Quit);
        let request = Bottle::decode(&msgs[0].body).unwrap();
        assert_eq!(request, Bottle::new().with("status"));
        // Our q and our request message equal YARP's.
        assert_eq!(
            encode_message(&[&PortCommand::Quit.to_binary()]),
            msgs[1].wire
        );
        assert_eq!(
            our_bottle_message(carrier, &msgs[0].command, &request),
            msgs[0].wire
        );
        // The reply, raw (no index, no command) then the ack.
        let (_, answers) = decode_as_initiator(carrier, &c.stream(Dir::In), &msgs);
        let reply = answers[0].reply.as_ref().unwrap();
        assert_eq!(reply.to_text(), log["rpc"]);
        assert_eq!(reply.to_bytes(), answers[0].reply_wire);
        assert_eq!(answers[1].ack_wire, TCP_ACK);
    }
    assert!(found);
}

#[test]
fn transcript_parser_sees_every_connection() {
    // A check on the parser itself: every connection's streams are non-empty where the
    // transcript shows segments, and the name-server replies give each scenario's ports.
    let (conns, _) = load("bottles-tcp");
    assert!(conns.len() > 20);
    let names = port_names(&conns);
    assert_eq!(names.get(&10003).map(String::as_str), Some("/cap/tcp/w"));
    assert_eq!(names.get(&10004).map(String::as_str), Some("/cap/tcp/r"));
    assert!(matches!(
        decode_connection_header(b"NAME_SERVER query /x\n").unwrap(),
        Progress::Done(
            ConnectionHeader::Known {
                carrier: Carrier::NameSer,
                ..
            },
            8
        )
    ));
}

// ---------------------------------------------------------------------------------------------
// Replays over real loopback sockets: the captured initiator bytes are sent to our ports, and
// our ports must answer with the captured acceptor bytes.

mod replay {
    use super::*;
    use crate::common::wire::{fifo_reader, loopback_names};
    use std::time::Duration;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::net::TcpStream;
    use yarp::output::OutputPort;
    use yarp::port::PortOptions;

    const WAIT: Duration = Duration::from_secs(10);

    /// Sends `request` to `addr` and reads exactly `expect_len` bytes back.
    async fn exchange(addr: std::net::SocketAddr, request: &[u8], expect_len: usize) -> Vec<u8> {
        let mut s = TcpStream::connect(addr).await.unwrap();
        s.write_all(request).await.unwrap();
        let mut got = vec![0u8; expect_len];
        tokio::time::timeout(WAIT, s.read_exact(&mut got))
            .await
            .expect("bounded wait")
            .expect("reply bytes");
        got
    }

    async fn replay_scenario(name: &str, label: &str) {
        let (conns, log) = load(name);
        let names_map = port_names(&conns);
        let (ns, names) = loopback_names().await;
        let w_name = format!("/cap/{label}/w");
        let r_name = format!("/cap/{label}/r");
        let w = OutputPort::open(&w_name, &names, PortOptions::default())
            .await
            .unwrap();
        let r = fifo_reader(&r_name, &names, 8).await;
        // The replayed writer goes to a second reader: on `r` it would replace (as a duplicate
        // source) the real connection that our writer opened on [add], and the later
        // `[list] [out]` would differ from the capture.
        let replay_r = fifo_reader(&format!("/replay/{label}/r"), &names, 8).await;
        for c in port_to_port(&conns) {
            let to_acceptor = c.stream(Dir::Out);
            let mut expected = c.stream(Dir::In);
            let acceptor = names_map[&c.acceptor_port].as_str();
            if acceptor == w_name {
                // An admin dialogue with the writer: byte-identical answers.
                let got = exchange(w.addr(), &to_acceptor, expected.len()).await;
                assert_eq!(
                    String::from_utf8_lossy(&got),
                    String::from_utf8_lossy(&expected),
                    "{name}: connection {} (admin)",
                    c.number
                );
            } else {
                assert_eq!(acceptor, r_name);
                // The data connection: our header reply carries our own port number.
                if label != "text" {
                    expected[..8].copy_from_slice(&yarp_number_of(replay_r.addr().port()));
                }
                let got = exchange(replay_r.addr(), &to_acceptor, expected.len()).await;
                assert_eq!(got, expected, "{name}: connection {} (data)", c.number);
                let mut texts = Vec::new();
                for _ in 0..3 {
                    let d = replay_r
                        .read_timeout(WAIT)
                        .await
                        .expect("replayed delivery");
                    assert_eq!(d.source, w_name);
                    texts.push((d.bottle().unwrap().to_text(), d.stamp));
                }
                assert_eq!(texts[0].0, log[&format!("{label} plain")]);
                let stamp = texts[1].1.expect("envelope");
                assert_eq!(
                    format!("{} {}", texts[1].0, stamp.to_yarp_envelope()),
                    log[&format!("{label} env")]
                );
            }
        }
        assert!(r.try_read().is_none(), "our writer sent nothing itself");
        w.close().await.unwrap();
        r.close().await.unwrap();
        replay_r.close().await.unwrap();
        ns.shutdown().await;
    }

    fn yarp_number_of(port: u16) -> [u8; 8] {
        carrier::yarp_number(i32::from(port))
    }

    #[tokio::test]
    async fn replay_tcp_into_our_ports() {
        replay_scenario("bottles-tcp", "tcp").await;
    }

    #[tokio::test]
    async fn replay_fast_tcp_into_our_ports() {
        replay_scenario("bottles-fast_tcp", "fast_tcp").await;
    }

    #[tokio::test]
    async fn replay_text_into_our_ports() {
        replay_scenario("bottles-text", "text").await;
    }

    #[tokio::test]
    async fn replay_rpc_into_our_server() {
        let (conns, _) = load("rpc");
        let names_map = port_names(&conns);
        let (ns, names) = loopback_names().await;
        // The server of the scenario: replies `ack <first word>`, as the capture's RpcServer.
        let srv = yarp::rpc::RpcServer::open(
            "/cap/rpc/srv",
            &names,
            PortOptions::default(),
            |req: Bottle| {
                let first = req.get(0).cloned().unwrap_or(Value::Int32(0));
                Bottle(vec![Value::String("ack".into()), first])
            },
        )
        .await
        .unwrap();
        let mut replayed = 0;
        for c in port_to_port(&conns) {
            if names_map[&c.acceptor_port] != "/cap/rpc/srv" {
                continue;
            }
            let mut expected = c.stream(Dir::In);
            expected[..8].copy_from_slice(&yarp_number_of(srv.addr().port()));
            let got = exchange(srv.addr(), &c.stream(Dir::Out), expected.len()).await;
            // Header reply, the raw reply Bottle, the ack, then the ack of `q`: as YARP.
            assert_eq!(got, expected, "rpc connection {}", c.number);
            replayed += 1;
        }
        assert_eq!(replayed, 1);
        srv.close().await.unwrap();
        ns.shutdown().await;
    }
}

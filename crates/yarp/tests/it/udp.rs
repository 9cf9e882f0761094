//! The udp carrier against mock YARP peers scripted from YARP 3.5's `UdpCarrier.cpp` and
//! `DgramTwoWayStream.cpp` (`docs/yarp-protocol.md` §2.11): raw sockets, bytes and CRCs made
//! here by hand (a bitwise CRC-32, not the crate's table), losses and corruption injected.
//! Every wait is bounded; nothing here measures time.

use crate::common;

use common::wire::{fifo_reader, loopback_names};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp::remote::admin_call;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;

const WAIT: Duration = Duration::from_secs(10);

/// YARP's largest datagram, header included (`UDP_MAX_DATAGRAM_SIZE` = 65507 − 8).
const YARP_DATAGRAM: usize = 65_499;

/// The binary port command `D` (data, no reply), as YARP writes it.
const KEY_D: [u8; 8] = [0, 0, 0, 0, 0x7E, b'D', 0, 1];

/// CRC-32 bit by bit (PNG's reference definition), as an oracle for the crate's table.
fn crc32_bitwise(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 == 1 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A message as YARP's writer puts it on any stream carrier: index, command, body.
fn message(command: &[u8], body: &[u8]) -> Vec<u8> {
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

/// The datagrams YARP's `DgramTwoWayStream` makes of one message: 65,491 bytes of it each,
/// after the CRC-32 of those bytes and the datagram's number, both little-endian.
fn yarp_datagrams(msg: &[u8]) -> Vec<Vec<u8>> {
    msg.chunks(YARP_DATAGRAM - 8)
        .enumerate()
        .map(|(i, chunk)| {
            let mut d = crc32_bitwise(chunk).to_le_bytes().to_vec();
            d.extend_from_slice(&(i as i32).to_le_bytes());
            d.extend_from_slice(chunk);
            d
        })
        .collect()
}

/// A Bottle holding one blob of `n` bytes (an image-sized body).
fn blob_bottle(n: usize, seed: u8) -> Bottle {
    let bytes: Vec<u8> = (0..n).map(|i| (i as u8).wrapping_mul(13) ^ seed).collect();
    Bottle::new().with(yarp_proto::bottle::Value::Blob(bytes))
}

async fn read_exact(s: &mut TcpStream, n: usize) -> Vec<u8> {
    let mut v = vec![0; n];
    tokio::time::timeout(WAIT, s.read_exact(&mut v))
        .await
        .expect("bounded wait")
        .expect("read");
    v
}

async fn read_to_close(s: &mut TcpStream) -> Vec<u8> {
    let mut v = Vec::new();
    let _ = tokio::time::timeout(WAIT, s.read_to_end(&mut v)).await;
    v
}

/// Waits (bounded) until `f` holds.
async fn eventually(what: &str, mut f: impl FnMut() -> bool) {
    for _ in 0..200 {
        if f() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    panic!("{what}: not within 5 s");
}

#[tokio::test]
async fn a_yarp_udp_writer_reaches_our_reader_and_losses_drop_whole_messages() {
    let (_ns, names) = loopback_names().await;
    let r = fifo_reader("/u/r", &names, 16).await;
    // The handshake on TCP: udp's magic (7777 + 0), the sender name, and our UDP port back.
    let mut tcp = TcpStream::connect(r.addr()).await.unwrap();
    let mut header = b"YA\x61\x1e\x00\x00RP".to_vec();
    header.extend_from_slice(&5i32.to_le_bytes());
    header.extend_from_slice(b"/u/w\0");
    tcp.write_all(&header).await.unwrap();
    let reply = read_exact(&mut tcp, 8).await;
    assert_eq!((&reply[..2], &reply[6..]), (&b"YA"[..], &b"RP"[..]));
    let udp_port = u16::try_from(i32::from_le_bytes(reply[2..6].try_into().unwrap())).unwrap();
    assert_ne!(udp_port, r.addr().port(), "a UDP port of its own");
    // The receiver then closes the TCP connection, as YARP's does.
    assert!(read_to_close(&mut tcp).await.is_empty());

    let udp = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    udp.connect(("127.0.0.1", udp_port)).await.unwrap();
    let small = Bottle::parse_text("1 2.5 hello");
    let big = blob_bottle(200_000, 1);
    let send = |msg: Vec<Vec<u8>>| {
        let udp = &udp;
        async move {
            for d in msg {
                udp.send(&d).await.unwrap();
            }
        }
    };
    send(yarp_datagrams(&message(&KEY_D, &small.to_bytes()))).await;
    let got = r.read_timeout(WAIT).await.expect("a small message");
    assert_eq!((got.bottle().unwrap(), got.carrier), (small, Carrier::Udp));
    assert_eq!(got.source, "/u/w");

    // Four datagrams; the third lost: that whole message is dropped, the next one comes.
    let mut lost = yarp_datagrams(&message(&KEY_D, &blob_bottle(200_000, 2).to_bytes()));
    assert_eq!(lost.len(), 4);
    lost.remove(2);
    send(lost).await;
    // One byte flipped in the second datagram: a CRC error drops that message too.
    let mut corrupt = yarp_datagrams(&message(&KEY_D, &blob_bottle(200_000, 3).to_bytes()));
    corrupt[1][1000] ^= 1;
    send(corrupt).await;
    // YARP's wake-up datagram (number −1, ten zeros) is no message and no loss.
    let mut wake = crc32_bitwise(&[0; 10]).to_le_bytes().to_vec();
    wake.extend_from_slice(&(-1i32).to_le_bytes());
    wake.extend_from_slice(&[0; 10]);
    send(vec![wake]).await;
    send(yarp_datagrams(&message(&KEY_D, &big.to_bytes()))).await;
    let got = r.read_timeout(WAIT).await.expect("the big message");
    assert_eq!(got.bottle().unwrap(), big);
    assert!(
        r.try_read().is_none(),
        "the damaged messages are not delivered"
    );
    let stats = r.udp_stats();
    assert_eq!(
        (stats.messages, stats.dropped, stats.gaps, stats.crc_errors),
        (2, 2, 1, 1),
        "{stats:?}"
    );

    // `[list] [in] /u/w` says connectionless, as YARP's describeRoute.
    let route = admin_call(
        &names,
        "/u/r",
        &Bottle::parse_text("[list] [in] \"/u/w\""),
        WAIT,
    )
    .await
    .unwrap();
    assert_eq!(
        route.to_text(),
        "(from \"/u/w\") (to \"/u/r\") (carrier udp) (connectionless 1)"
    );

    // YARP's writer closes out of band: `text` from `admin`, `~/u/w`, `q`.
    let mut admin = TcpStream::connect(r.addr()).await.unwrap();
    admin
        .write_all(b"CONNECT admin\r\n~/u/w\r\nq\r\n")
        .await
        .unwrap();
    eventually("the input is removed", || r.sources().is_empty()).await;
    r.close().await.unwrap();
}

#[tokio::test]
async fn our_udp_writer_sends_yarps_datagrams_and_closes_out_of_band() {
    let (ns, names) = loopback_names().await;
    let w = OutputPort::open("/o/w", &names, PortOptions::default())
        .await
        .unwrap();
    // A mock YARP reader: a TCP listener for the handshake, a UDP socket for the data.
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let udp = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    names
        .register_at("/o/r", "127.0.0.1", listener.local_addr().unwrap().port())
        .await
        .unwrap();
    let udp_port = udp.local_addr().unwrap().port();
    let handshake = tokio::spawn(async move {
        let (mut s, _) = listener.accept().await.unwrap();
        let magic = read_exact(&mut s, 8).await;
        let len = i32::from_le_bytes(read_exact(&mut s, 4).await.try_into().unwrap());
        let name = read_exact(&mut s, len as usize).await;
        let mut reply = b"YA".to_vec();
        reply.extend_from_slice(&i32::from(udp_port).to_le_bytes());
        reply.extend_from_slice(b"RP");
        s.write_all(&reply).await.unwrap();
        // The writer closes the TCP connection once it has the UDP port.
        let rest = read_to_close(&mut s).await;
        (magic, name, rest, listener)
    });
    yarp::remote::connect(&names, "/o/w", "/o/r", Some(Carrier::Udp))
        .await
        .unwrap();
    let (magic, name, rest, listener) = handshake.await.unwrap();
    assert_eq!(magic, b"YA\x61\x1e\x00\x00RP");
    assert_eq!(name, b"/o/w\0");
    assert!(rest.is_empty(), "nothing else on TCP: {rest:?}");

    let big = blob_bottle(150_000, 9);
    w.write(big.clone(), None);
    let mut datagrams = Vec::new();
    let mut buf = vec![0; 70_000];
    let want = message(&KEY_D, &big.to_bytes())
        .len()
        .div_ceil(YARP_DATAGRAM - 8);
    while datagrams.len() < want {
        let n = tokio::time::timeout(WAIT, udp.recv(&mut buf))
            .await
            .expect("bounded wait")
            .unwrap();
        datagrams.push(buf[..n].to_vec());
    }
    let mut joined = Vec::new();
    for (i, d) in datagrams.iter().enumerate() {
        assert!(d.len() <= YARP_DATAGRAM);
        if i + 1 < datagrams.len() {
            assert_eq!(d.len(), YARP_DATAGRAM, "all full but the last");
        }
        assert_eq!(d[..4], crc32_bitwise(&d[8..]).to_le_bytes());
        assert_eq!(d[4..8], (i as i32).to_le_bytes());
        joined.extend_from_slice(&d[8..]);
    }
    // The same bytes as a tcp message: index, command, body.
    assert_eq!(joined, message(&KEY_D, &big.to_bytes()));

    let route = admin_call(
        &names,
        "/o/w",
        &Bottle::parse_text("[list] [out] \"/o/r\""),
        WAIT,
    )
    .await
    .unwrap();
    assert_eq!(
        route.to_text(),
        "(from \"/o/w\") (to \"/o/r\") (carrier udp) (connectionless 1)"
    );

    // `yarp disconnect /o/w /o/r`: admin `[del]` to us; we tell the reader out of band.
    let told = tokio::spawn(async move {
        let (mut s, _) = listener.accept().await.unwrap();
        String::from_utf8(read_to_close(&mut s).await).unwrap()
    });
    let reply = admin_call(&names, "/o/w", &Bottle::parse_text("[del] \"/o/r\""), WAIT)
        .await
        .unwrap();
    assert_eq!(reply.get(0).and_then(|v| v.as_i64()), Some(0), "{reply}");
    assert_eq!(
        tokio::time::timeout(WAIT, told).await.unwrap().unwrap(),
        "CONNECT admin\r\n~/o/w\r\nq\r\n"
    );
    w.close().await.unwrap();
    assert!(ns.lookup("/o/w").is_none());
}

#[tokio::test]
async fn garbage_and_foreign_datagrams_are_counted_and_never_delivered() {
    let (_ns, names) = loopback_names().await;
    let r = fifo_reader("/g/r", &names, 16).await;
    let mut tcp = TcpStream::connect(r.addr()).await.unwrap();
    let mut header = b"YA\x61\x1e\x00\x00RP".to_vec();
    header.extend_from_slice(&5i32.to_le_bytes());
    header.extend_from_slice(b"/g/w\0");
    tcp.write_all(&header).await.unwrap();
    let reply = read_exact(&mut tcp, 8).await;
    let udp_port = u16::try_from(i32::from_le_bytes(reply[2..6].try_into().unwrap())).unwrap();
    let udp = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    udp.connect(("127.0.0.1", udp_port)).await.unwrap();
    // Well framed, but no port command inside; a runt; an index claiming 1 GiB.
    for d in yarp_datagrams(&message(b"\xff\xff\xff\xff", b"junk")) {
        udp.send(&d).await.unwrap();
    }
    udp.send(&[1, 2, 3]).await.unwrap();
    let mut huge = b"YA\x0a\x00\x00\x00RP\x01\x01".to_vec();
    huge.extend_from_slice(&[0xFF; 8]);
    huge.extend_from_slice(&(1i32 << 30).to_le_bytes());
    huge.extend_from_slice(&0i32.to_le_bytes());
    for d in yarp_datagrams(&huge) {
        udp.send(&d).await.unwrap();
    }
    // Another host (127.0.0.2 is not the writer's 127.0.0.1): a valid message, ignored.
    let stranger = UdpSocket::bind("127.0.0.2:0").await.unwrap();
    let bottle = Bottle::parse_text("from elsewhere");
    for d in yarp_datagrams(&message(&KEY_D, &bottle.to_bytes())) {
        stranger.send_to(&d, ("127.0.0.1", udp_port)).await.unwrap();
    }
    // Then the writer's own message comes through.
    let ok = Bottle::parse_text("still here");
    for d in yarp_datagrams(&message(&KEY_D, &ok.to_bytes())) {
        udp.send(&d).await.unwrap();
    }
    let got = r.read_timeout(WAIT).await.expect("the good message");
    assert_eq!(got.bottle().unwrap(), ok);
    assert!(r.try_read().is_none());
    let s = r.udp_stats();
    assert_eq!(
        (s.messages, s.dropped, s.malformed, s.foreign),
        (1, 3, 3, 1),
        "{s:?}"
    );
    r.close().await.unwrap();
}

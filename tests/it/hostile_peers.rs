//! The attacks of issue 10, as an attacker runs them: against `careful yarp server` and
//! `careful yarp read` processes on loopback, with real sockets. Each test asserts what a user
//! sees (the process lives, a new writer gets through, the name server answers, memory stays
//! bounded, the log stays short); time only enters as generous bounds that fail only when a
//! peer is really locked out or frozen.
//!
//! `CAREFUL_ATTACK_BIN=/path/to/old/careful` runs them against another build (every one of
//! them fails against the build before the hardening).

use crate::common;

use common::attack::{
    closed_within, dial, hold, name_list, name_server, nested, new_writer_gets_through,
    quote_flood, read_n, reader, tcp_writer,
};
use std::io::Write;
use std::time::{Duration, Instant};
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::{encode_connection_header, Carrier};

/// Bound for "it answers": far above any normal answer (milliseconds), far below a lockout.
const ANSWERS: Duration = Duration::from_secs(10);

#[test]
fn deep_nesting_kills_neither_the_name_server_nor_a_reader() {
    let (mut ns, ns_port) = name_server(&[]);
    let (mut r, r_port) = reader(ns_port, "/hostile/deep");

    // The 12 KB message on the name-server port and on the reader port.
    let mut s = dial(ns_port);
    s.write_all(format!("NAME_SERVER query {}\n", nested(6000)).as_bytes())
        .unwrap();
    let mut s2 = dial(r_port);
    s2.write_all(format!("CONNECT /x\r\nd\r\n{}\r\n", nested(6000)).as_bytes())
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    assert!(ns.alive(), "name server died: {:?}", ns.exit());
    assert!(r.alive(), "reader died: {:?}", r.exit());
    drop((s, s2));

    // At the limit the message is data: 63 lists deep inside the top level arrive whole.
    let mut s = dial(r_port);
    let deepest = yarp_proto::bottle::MAX_DEPTH - 1;
    s.write_all(format!("CONNECT /y\r\nd\r\n{}\r\n", nested(deepest)).as_bytes())
        .unwrap();
    assert!(
        r.wait_stdout(&nested(deepest), ANSWERS),
        "the message at the depth limit was delivered"
    );
    // Past it (64) it is refused, and the reader goes on serving others.
    let mut s = dial(r_port);
    s.write_all(format!("CONNECT /z\r\nd\r\n{}\r\n", nested(deepest + 1)).as_bytes())
        .unwrap();
    assert!(closed_within(&mut s, ANSWERS), "the connection was closed");
    let ok = Bottle::new().with("after-deep");
    assert!(new_writer_gets_through(r_port, "/hostile/w", &ok));
    assert!(r.wait_stdout("after-deep", ANSWERS));
    assert!(name_list(ns_port, ANSWERS).is_some());
    assert!(ns.alive() && r.alive());
}

#[test]
fn three_hundred_idle_connections_lock_out_neither_writers_nor_name_list() {
    let (mut ns, ns_port) = name_server(&[]);
    let (mut r, r_port) = reader(ns_port, "/hostile/idle");
    // 300 established, idle connections on each: valid headers, then silence.
    let on_reader = hold(r_port, 300, |k| {
        encode_connection_header(Carrier::Tcp, &format!("/idle/w{k}")).unwrap()
    });
    let on_server = hold(ns_port, 300, |k| {
        format!("CONNACK /idle/c{k}\r\n").into_bytes()
    });
    assert_eq!((on_reader.len(), on_server.len()), (300, 300));
    std::thread::sleep(Duration::from_millis(300));

    let started = Instant::now();
    let b = Bottle::new().with("through");
    assert!(
        new_writer_gets_through(r_port, "/hostile/new", &b),
        "a new writer is refused while 300 idle connections are held"
    );
    assert!(r.wait_stdout("through", ANSWERS));
    let listed = name_list(ns_port, ANSWERS).expect("name list answers");
    assert!(
        listed.iter().any(|l| l.contains("/hostile/idle")),
        "{listed:?}"
    );
    assert!(started.elapsed() < ANSWERS);
    assert!(ns.alive() && r.alive());
    drop((on_reader, on_server));
}

#[test]
fn a_stalled_or_trickled_handshake_is_cut() {
    let (_ns, ns_port) = name_server(&[]);
    // The name server's handshake is the magic and the sender line; 10 s by default.
    let mut stalled = dial(ns_port);
    stalled.write_all(b"CONNACK ").unwrap();
    let mut trickle = dial(ns_port);
    trickle.set_nonblocking(false).unwrap();
    let started = Instant::now();
    let mut cut = false;
    for b in b"CONNACK /slowly-but-never-done".iter().cycle().take(40) {
        if trickle.write_all(&[*b]).is_err() {
            cut = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    let waited = started.elapsed();
    // Twenty seconds of trickling: cut at the handshake deadline, well before the end.
    assert!(
        cut || closed_within(&mut trickle, Duration::from_millis(100)),
        "trickled handshake was never cut"
    );
    assert!(
        waited < Duration::from_secs(19),
        "cut only after {waited:?}"
    );
    assert!(
        closed_within(&mut stalled, Duration::from_millis(100)),
        "stalled handshake was cut too"
    );
}

#[test]
fn quadratic_text_messages_freeze_neither_reader_nor_name_server() {
    let (mut ns, ns_port) = name_server(&[]);
    let (mut r, r_port) = reader(ns_port, "/hostile/quad");
    let mut established = tcp_writer(r_port, "/hostile/steady").expect("writer");
    // Two 128 KB open-quote messages, one line at a time, on each of reader and name server.
    let flood = quote_flood(128 << 10, false);
    let mut attackers = Vec::new();
    for k in 0..2 {
        let mut s = dial(r_port);
        s.write_all(format!("CONNECT /quad{k}\r\n").as_bytes())
            .unwrap();
        let _ = s.write_all(&flood);
        attackers.push(s);
        let mut s = dial(ns_port);
        s.write_all(format!("CONNACK /quadns{k}\r\n").as_bytes())
            .unwrap();
        let _ = s.write_all(&flood);
        attackers.push(s);
    }
    let started = Instant::now();
    assert!(common::attack::send_tcp(
        &mut established,
        &Bottle::new().with("steady")
    ));
    assert!(
        r.wait_stdout("steady", ANSWERS),
        "the established writer was frozen out"
    );
    assert!(
        name_list(ns_port, ANSWERS).is_some(),
        "the name server froze"
    );
    assert!(started.elapsed() < ANSWERS);
    assert!(ns.alive() && r.alive());
    drop(attackers);
}

#[test]
fn a_10_mb_text_bottle_does_not_balloon_the_reader() {
    let (_ns, ns_port) = name_server(&[]);
    let (mut r, r_port) = reader(ns_port, "/hostile/mem");
    let before = r.status_kb("VmRSS");
    for (k, unit) in ["1 ", "() "].iter().enumerate() {
        let mut s = dial(r_port);
        s.write_all(format!("CONNECT /mem{k}\r\nd\r\n").as_bytes())
            .unwrap();
        let body = unit.repeat((10 << 20) / unit.len());
        let _ = s.write_all(body.as_bytes());
        let _ = s.write_all(b"\r\n");
        // Refused: the connection closes once the limit is passed.
        assert!(
            closed_within(&mut s, Duration::from_secs(30)),
            "{unit:?} flood was not refused"
        );
    }
    let peak = r.status_kb("VmHWM");
    eprintln!("reader RSS before {before} kB, peak {peak} kB");
    assert!(
        peak < before + 150 * 1024,
        "10 MB text Bottles took the reader from {before} kB to a peak of {peak} kB"
    );
    let ok = Bottle::new().with("still-here");
    assert!(new_writer_gets_through(r_port, "/hostile/after", &ok));
    assert!(r.wait_stdout("still-here", ANSWERS));
    assert!(r.alive());
}

#[test]
fn a_flood_of_bad_connections_logs_a_few_lines_with_counts() {
    let (_ns, ns_port) = name_server(&[]);
    let (r, r_port) = reader(ns_port, "/hostile/log");
    let warns_before = r.stderr.lock().unwrap().len();
    for _ in 0..1000 {
        let mut s = dial(r_port);
        let _ = s.write_all(b"hello wo");
        let _ = read_n(&mut s, 1);
    }
    std::thread::sleep(Duration::from_millis(300));
    let lines: Vec<String> = r.stderr.lock().unwrap()[warns_before..].to_vec();
    let warns: Vec<&String> = lines.iter().filter(|l| l.contains("WARN")).collect();
    assert!(
        warns.len() <= 5,
        "{} WARN lines for 1000 bad connections, e.g. {:?}",
        warns.len(),
        warns.first()
    );
    assert!(
        warns.iter().any(|l| l.contains("counted, not logged")),
        "the log says the rest are counted: {warns:?}"
    );
}

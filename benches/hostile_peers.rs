//! The attacks of issue 10 as numbers, against `careful yarp read` and `careful yarp server`
//! processes on loopback: memory per idle connection (so the connection cap can be chosen),
//! new writers and `name list` while 300 idle connections are held, CPU time for the
//! open-quote text messages, peak RSS for 10 MB text Bottles, survival of deep nesting, and the
//! WARN lines a 1000-connection flood leaves.
//!
//! `cargo bench --bench hostile_peers`; `CAREFUL_ATTACK_BIN=/path/to/careful` measures another
//! build (the numbers before the hardening were taken that way).

#[path = "../tests/it/common/attack.rs"]
mod attack;

use attack::*;
use std::io::Write;
use std::time::{Duration, Instant};
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::{encode_connection_header, Carrier};

fn settle() {
    std::thread::sleep(Duration::from_millis(500));
}

fn idle_memory() {
    let (ns, ns_port) = name_server(&[]);
    let (r, r_port) = reader(ns_port, "/bench/idle");
    for (who, victim, port, tcp) in [
        ("reader", &r, r_port, true),
        ("name server", &ns, ns_port, false),
    ] {
        settle();
        let before = victim.status_kb("VmRSS");
        let n = 1000;
        let held = hold(port, n, |k| {
            if tcp {
                encode_connection_header(Carrier::Tcp, &format!("/idle/w{k}")).unwrap()
            } else {
                format!("CONNACK /idle/c{k}\r\n").into_bytes()
            }
        });
        settle();
        // Count the ones still open (an old build refuses past its cap: those read EOF).
        let mut open = 0;
        for s in &held {
            s.set_read_timeout(Some(Duration::from_millis(1))).unwrap();
            let mut b = [0u8; 64];
            match std::io::Read::read(&mut &*s, &mut b) {
                Ok(0) => {}
                Err(e)
                    if e.kind() != std::io::ErrorKind::WouldBlock
                        && e.kind() != std::io::ErrorKind::TimedOut => {}
                _ => open += 1,
            }
        }
        let after = victim.status_kb("VmRSS");
        let per = (after.saturating_sub(before)) as f64 * 1024.0 / open.max(1) as f64;
        println!(
            "idle connections, {who}: {open} of {n} held open; RSS {before} -> {after} kB: {per:.0} bytes per connection"
        );
    }
}

fn lockout() {
    let (_ns, ns_port) = name_server(&[]);
    let (r, r_port) = reader(ns_port, "/bench/lock");
    let _a = hold(r_port, 300, |k| {
        encode_connection_header(Carrier::Tcp, &format!("/l/w{k}")).unwrap()
    });
    let _b = hold(ns_port, 300, |k| {
        format!("CONNACK /l/c{k}\r\n").into_bytes()
    });
    settle();
    let attempts = 10;
    let mut writers = 0;
    let mut answered = 0;
    let mut worst = Duration::ZERO;
    for k in 0..attempts {
        let t = Instant::now();
        if new_writer_gets_through(r_port, &format!("/l/new{k}"), &Bottle::new().with(k)) {
            writers += 1;
        }
        worst = worst.max(t.elapsed());
        let t = Instant::now();
        if name_list(ns_port, Duration::from_secs(1)).is_some() {
            answered += 1;
        }
        worst = worst.max(t.elapsed());
    }
    let delivered = (0..attempts)
        .filter(|k| r.wait_stdout(&k.to_string(), Duration::from_millis(200)))
        .count();
    println!(
        "300 idle connections held: new writers through {writers}/{attempts} (delivered {delivered}), name list answered {answered}/{attempts} within 1 s; slowest {worst:?}"
    );
}

fn quadratic_cpu() {
    let (ns, ns_port) = name_server(&[]);
    let (r, r_port) = reader(ns_port, "/bench/quad");
    for kb in [4usize, 32, 64] {
        for (who, victim, port, hello) in [
            ("reader", &r, r_port, "CONNECT /q\r\n"),
            ("name server", &ns, ns_port, "CONNACK /q\r\n"),
        ] {
            let cpu0 = victim.cpu_seconds();
            let t = Instant::now();
            let mut s = dial(port);
            s.write_all(hello.as_bytes()).unwrap();
            let _ = s.write_all(&quote_flood(kb << 10, true));
            let _ = s.write_all(b"q\r\n");
            // Done when the peer has read it all and closed (or 60 s).
            closed_within(&mut s, Duration::from_secs(60));
            std::thread::sleep(Duration::from_millis(100));
            println!(
                "open-quote text message of {kb} KB on the {who}: {:.2} s CPU, {:.2} s wall",
                victim.cpu_seconds() - cpu0,
                t.elapsed().as_secs_f64()
            );
        }
    }
}

fn memory_amplification() {
    let (_ns, ns_port) = name_server(&[]);
    let (r, r_port) = reader(ns_port, "/bench/mem");
    settle();
    let before = r.status_kb("VmRSS");
    for unit in ["1 ", "() "] {
        let mut s = dial(r_port);
        s.write_all(b"CONNECT /m\r\nd\r\n").unwrap();
        let _ = s.write_all(unit.repeat((10 << 20) / unit.len()).as_bytes());
        let _ = s.write_all(b"\r\n");
        let refused = closed_within(&mut s, Duration::from_secs(60));
        settle();
        println!(
            "10 MB text Bottle of {unit:?}: {}; reader RSS {before} kB before, peak {} kB, now {} kB",
            if refused { "refused" } else { "accepted" },
            r.status_kb("VmHWM"),
            r.status_kb("VmRSS")
        );
    }
}

fn deep_nesting() {
    let (mut ns, ns_port) = name_server(&[]);
    let (mut r, r_port) = reader(ns_port, "/bench/deep");
    let mut s = dial(ns_port);
    s.write_all(format!("NAME_SERVER query {}\n", nested(6000)).as_bytes())
        .unwrap();
    let mut s2 = dial(r_port);
    s2.write_all(format!("CONNECT /x\r\nd\r\n{}\r\n", nested(6000)).as_bytes())
        .unwrap();
    // An old build takes a while to re-scan its way down before its stack overflows.
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline && ns.alive() && r.alive() {
        std::thread::sleep(Duration::from_millis(100));
    }
    println!(
        "6000-deep text Bottle: name server {}, reader {}",
        if ns.alive() {
            "alive".to_string()
        } else {
            format!("died ({:?})", ns.exit())
        },
        if r.alive() {
            "alive".to_string()
        } else {
            format!("died ({:?})", r.exit())
        }
    );
}

fn log_flood() {
    let (_ns, ns_port) = name_server(&[]);
    let (r, r_port) = reader(ns_port, "/bench/log");
    let start = r.stderr.lock().unwrap().len();
    for _ in 0..1000 {
        let mut s = dial(r_port);
        let _ = s.write_all(b"hello wo");
        let _ = read_n(&mut s, 1);
    }
    settle();
    let warns = r.stderr.lock().unwrap()[start..]
        .iter()
        .filter(|l| l.contains("WARN"))
        .count();
    println!("1000 bad connections: {warns} WARN lines");
}

fn main() {
    println!("hostile_peers against {}", careful_bin().display());
    idle_memory();
    lockout();
    deep_nesting();
    memory_amplification();
    quadratic_cpu();
    log_flood();
}

//! An attacker's toolkit against the `careful` binary, on loopback with real sockets: start
//! `careful yarp server` and `careful yarp read` as their own processes (so a crash, a stall or
//! the memory they take is theirs, not the test's), hold connections, send hostile messages,
//! read their output, RSS and CPU time. Shared by `tests/it/hostile_peers.rs` and
//! `benches/hostile_peers.rs`.
//!
//! The binary is `$CAREFUL_ATTACK_BIN` when set (to measure an older build), else this build's.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::{encode_connection_header, encode_message, Carrier, TCP_ACK};
use yarp_proto::command::PortCommand;

/// The `careful` binary under attack.
pub fn careful_bin() -> PathBuf {
    std::env::var_os("CAREFUL_ATTACK_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_careful")))
}

/// A `careful` process with its stdout and stderr lines collected as they come.
pub struct Victim {
    child: Child,
    /// Lines printed on stdout so far.
    pub stdout: Arc<Mutex<Vec<String>>>,
    /// Lines printed on stderr so far.
    pub stderr: Arc<Mutex<Vec<String>>>,
    _home: tempfile::TempDir,
}

fn collect(r: impl Read + Send + 'static, into: Arc<Mutex<Vec<String>>>) {
    std::thread::spawn(move || {
        for line in BufReader::new(r).lines() {
            let Ok(line) = line else { break };
            into.lock().unwrap().push(line);
        }
    });
}

impl Victim {
    /// Starts `careful ARGS…` in an isolated YARP config home.
    pub fn spawn(args: &[&str]) -> Victim {
        Victim::spawn_in(tempfile::tempdir().unwrap(), args)
    }

    /// Starts `careful ARGS…` with `home` as its YARP config home (which it keeps until dropped).
    pub fn spawn_in(home: tempfile::TempDir, args: &[&str]) -> Victim {
        let mut child = Command::new(careful_bin())
            .args(args)
            .env("YARP_CONFIG_HOME", home.path())
            .env_remove("YARP_NAMESPACE")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn careful");
        let stdout = Arc::new(Mutex::new(Vec::new()));
        let stderr = Arc::new(Mutex::new(Vec::new()));
        collect(child.stdout.take().unwrap(), stdout.clone());
        collect(child.stderr.take().unwrap(), stderr.clone());
        Victim {
            child,
            stdout,
            stderr,
            _home: home,
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether the process is still running.
    pub fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// How it ended, if it did (a signal shows as `None` code).
    pub fn exit(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().unwrap()
    }

    /// Waits up to `limit` for a stderr line containing `needle`; returns it.
    pub fn wait_stderr(&self, needle: &str, limit: Duration) -> Option<String> {
        wait_line(&self.stderr, needle, limit)
    }

    /// Waits up to `limit` for a stdout line equal to `line`.
    pub fn wait_stdout(&self, line: &str, limit: Duration) -> bool {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if self.stdout.lock().unwrap().iter().any(|l| l == line) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    }

    /// A field of `/proc/PID/status` in kB (`VmRSS`, `VmHWM`).
    pub fn status_kb(&self, field: &str) -> u64 {
        let s = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).unwrap_or_default();
        s.lines()
            .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap_or(0)
    }

    /// User plus system CPU time used so far, in seconds.
    pub fn cpu_seconds(&self) -> f64 {
        let s = std::fs::read_to_string(format!("/proc/{}/stat", self.pid())).unwrap_or_default();
        // Fields after the parenthesised name: state is field 3, utime 14, stime 15.
        let rest = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        (ticks(11) + ticks(12)) / 100.0
    }
}

impl Drop for Victim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn wait_line(lines: &Mutex<Vec<String>>, needle: &str, limit: Duration) -> Option<String> {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if let Some(l) = lines.lock().unwrap().iter().find(|l| l.contains(needle)) {
            return Some(l.clone());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

/// The port number in the first `tcp://HOST:PORT/` of a line.
fn port_in(line: &str) -> u16 {
    let at = line.find("tcp://").expect("tcp:// in the line") + 6;
    let rest = &line[at..];
    let hostport = rest.split('/').next().unwrap();
    hostport.rsplit_once(':').unwrap().1.parse().unwrap()
}

/// `careful yarp server` on a free loopback port; returns it and its port. On loopback by
/// `--ip`: without it the server takes this host's own address, and the tests' traffic stays on
/// loopback.
pub fn name_server(extra: &[&str]) -> (Victim, u16) {
    let mut args = vec!["yarp", "server", "--socket", "0", "--ip", "127.0.0.1"];
    args.extend_from_slice(extra);
    let v = Victim::spawn(&args);
    let line = v
        .wait_stderr("name server", Duration::from_secs(20))
        .expect("the name server says where it listens");
    let port = port_in(&line);
    (v, port)
}

/// `careful yarp read NAME` against the name server at `ns`; returns it and its port.
pub fn reader(ns: u16, name: &str) -> (Victim, u16) {
    let server = format!("127.0.0.1:{ns}");
    let v = Victim::spawn(&["yarp", "read", name, "--server", &server]);
    let line = v
        .wait_stderr("listening at", Duration::from_secs(20))
        .expect("the reader says where it listens");
    let port = port_in(&line);
    (v, port)
}

/// A blocking loopback connection with a read timeout.
pub fn dial(port: u16) -> TcpStream {
    let s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.set_nodelay(true).unwrap();
    s
}

/// Reads exactly `n` bytes, or `None` if the peer closed or was silent for the timeout.
pub fn read_n(s: &mut TcpStream, n: usize) -> Option<Vec<u8>> {
    let mut v = vec![0u8; n];
    s.read_exact(&mut v).ok().map(|_| v)
}

/// Opens a tcp connection to a port announcing `sender`; `Some` when the header reply came.
pub fn tcp_writer(port: u16, sender: &str) -> Option<TcpStream> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.set_nodelay(true).unwrap();
    s.write_all(&encode_connection_header(Carrier::Tcp, sender).unwrap())
        .ok()?;
    read_n(&mut s, 8)?;
    Some(s)
}

/// Sends one `D` message with `bottle` on a tcp connection and waits for its ack.
pub fn send_tcp(s: &mut TcpStream, bottle: &Bottle) -> bool {
    let cmd = PortCommand::data().to_binary();
    let msg = encode_message(&[&cmd, &bottle.to_bytes()]);
    s.write_all(&msg).is_ok() && read_n(s, 8).as_deref() == Some(&TCP_ACK[..])
}

/// A new writer connects to `port`, sends `bottle`, and is acked: the whole path a fresh
/// `yarp write` takes.
pub fn new_writer_gets_through(port: u16, sender: &str, bottle: &Bottle) -> bool {
    match tcp_writer(port, sender) {
        Some(mut s) => send_tcp(&mut s, bottle),
        None => false,
    }
}

/// Asks the name server at `port` for `list` over the raw `NAME_SER` line protocol (what
/// `yarp name list` sends); the reply lines up to `*** end of message`, or `None`.
pub fn name_list(port: u16, limit: Duration) -> Option<Vec<String>> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(limit)).unwrap();
    s.write_all(b"NAME_SERVER list\n").ok()?;
    let mut lines = Vec::new();
    for line in BufReader::new(s).lines() {
        let line = line.ok()?;
        let end = line.starts_with("*** end of message");
        lines.push(line);
        if end {
            return Some(lines);
        }
    }
    None
}

/// Opens `n` connections to `port` that each send `header` and then stay idle.
pub fn hold(port: u16, n: usize, header: impl Fn(usize) -> Vec<u8>) -> Vec<TcpStream> {
    (0..n)
        .filter_map(|k| {
            let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
            s.write_all(&header(k)).ok()?;
            Some(s)
        })
        .collect()
}

/// The text-carrier message of the issue: `d`, an open quote, then `a` lines up to `bytes`;
/// closed (a complete message) when `close` is set.
pub fn quote_flood(bytes: usize, close: bool) -> Vec<u8> {
    let mut m = b"d\r\n\"".to_vec();
    while m.len() < bytes {
        m.extend_from_slice(b"a\n");
    }
    if close {
        m.extend_from_slice(b"\"\r\n");
    }
    m
}

/// `k` nested parentheses, as text.
pub fn nested(k: usize) -> String {
    format!("{}{}", "(".repeat(k), ")".repeat(k))
}

/// Whether the peer closes `s` (EOF or reset) within `limit`; bytes it sends first are skipped.
pub fn closed_within(s: &mut TcpStream, limit: Duration) -> bool {
    let deadline = Instant::now() + limit;
    let mut buf = [0u8; 4096];
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return false;
        }
        s.set_read_timeout(Some(left)).unwrap();
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return false
            }
            Err(_) => return true,
        }
    }
}

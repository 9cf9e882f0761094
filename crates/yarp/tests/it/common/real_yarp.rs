//! Real YARP 3.5 processes for interop tests: an isolated config dir, a `yarpserver` on loopback,
//! and the `yarp` companion, all stopped by PID when the guard drops.
//!
//! The binaries come from `$CAREFUL_YARP_BIN` (set by `scripts/setup.sh --yarp`). When it is not
//! set, [`RealYarp::available`] says why and the test reports itself skipped.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use yarp::nameclient::NameClient;

/// Where the real YARP binaries are, or why they are not there.
pub fn yarp_bin() -> Result<PathBuf, String> {
    let dir = std::env::var_os("CAREFUL_YARP_BIN")
        .ok_or("CAREFUL_YARP_BIN is not set (run scripts/setup.sh --yarp, or scripts/test.sh without CAREFUL_SKIP_YARP)")?;
    let dir = PathBuf::from(dir);
    if dir.join("yarpserver").is_file() && dir.join("yarp").is_file() {
        Ok(dir)
    } else {
        Err(format!(
            "no yarpserver/yarp in CAREFUL_YARP_BIN={}",
            dir.display()
        ))
    }
}

/// Returns the YARP bin dir, or prints a SKIPPED line naming the test and returns `None`.
pub fn require_yarp(test: &str) -> Option<PathBuf> {
    match yarp_bin() {
        Ok(d) => Some(d),
        Err(why) => {
            eprintln!("SKIPPED {test}: real YARP 3.5 not available: {why}");
            println!("SKIPPED {test}: real YARP 3.5 not available");
            None
        }
    }
}

/// A free TCP port on loopback whose next 40 numbers also look free (YARP allocates from P+2),
/// below Linux's ephemeral range (32768 and up): there, other tests' outgoing connections and
/// `bind(0)` listeners would take the numbers yarpserver hands out, and a real port would fail
/// with "address conflict". The block is spread by process id, as nextest runs tests in
/// parallel processes, and by call, as cargo runs a binary's tests on parallel threads: two
/// tests of one process that took the same block both started a yarpserver there, the second
/// could not bind, and the first test's end killed the server the other was using (seen as
/// "Connection refused" in `examples.rs`).
pub fn free_port_block() -> u16 {
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let seed = std::process::id() as u64 + call * 1009;
    for attempt in 0..400u64 {
        let p = 20000 + ((seed * 7919 + attempt * 263) % 12000) as u16;
        let all_free = (p..p + 40).all(|q| std::net::TcpListener::bind(("127.0.0.1", q)).is_ok());
        if all_free {
            return p;
        }
    }
    panic!("no free block of 40 loopback ports found between 20000 and 32040");
}

/// What a YARP tool run to completion gave.
#[derive(Debug)]
pub struct YarpOutput {
    /// Whether it exited with status 0.
    pub success: bool,
    /// Its standard output.
    pub stdout: String,
    /// Its standard error.
    pub stderr: String,
}

impl std::fmt::Display for YarpOutput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "(ok: {}) {}{}", self.success, self.stdout, self.stderr)
    }
}

/// An isolated YARP world: its own `YARP_CONFIG_HOME` pointing at a name server on loopback.
pub struct YarpWorld {
    /// The YARP binaries.
    pub bin: PathBuf,
    /// The config dir (holds `yarp.conf`).
    pub conf: tempfile::TempDir,
    /// The name server's port.
    pub port: u16,
    children: Vec<Child>,
}

impl YarpWorld {
    /// A world whose `yarp.conf` names `127.0.0.1:port`, with no server started yet.
    pub fn new(bin: PathBuf, port: u16) -> YarpWorld {
        let conf = tempfile::tempdir().expect("tempdir");
        std::fs::write(
            conf.path().join("yarp.conf"),
            format!("127.0.0.1 {port} yarp\n"),
        )
        .unwrap();
        YarpWorld {
            bin,
            conf,
            port,
            children: Vec::new(),
        }
    }

    /// Starts the real `yarpserver --read` on this world's port and waits until it answers.
    pub fn start_real_server(&mut self) {
        let child = self
            .command("yarpserver")
            .args(["--read", "--socket", &self.port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn yarpserver");
        self.children.push(child);
        wait_for_port(self.port, Duration::from_secs(20));
        // yarpserver listens before it has registered itself: wait until it answers for /root.
        let deadline = Instant::now() + Duration::from_secs(20);
        while !query_answers(self.port, "/root") {
            assert!(
                Instant::now() < deadline,
                "yarpserver on {} never registered /root",
                self.port
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// A command for one of the YARP binaries with this world's environment.
    pub fn command(&self, name: &str) -> Command {
        let mut c = Command::new(self.bin.join(name));
        c.env("YARP_CONFIG_HOME", self.conf.path())
            .env_remove("YARP_NAMESPACE")
            .env("YARP_COLORED_OUTPUT", "0")
            .env_remove("YARP_QUIET") // it silences `yarp connect`, whose output the tests read
            .stdin(Stdio::null())
            // The pip entry points run the real binary as a child: kill whole groups.
            .process_group(0);
        c
    }

    /// Runs `yarp ARGS…` to completion (with a timeout) and returns its stdout.
    pub fn yarp(&self, args: &[&str]) -> String {
        let mut child = self
            .command("yarp")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn yarp");
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(_status) = child.try_wait().unwrap() {
                break;
            }
            if Instant::now() > deadline {
                kill_group(&mut child);
                panic!("yarp {args:?} did not finish in 20 s");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut out = String::new();
        child
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut out)
            .unwrap();
        out
    }

    /// Runs `yarp ARGS…` to completion (with a timeout): whether it exited with success, and
    /// its stdout and stderr.
    pub fn yarp_output(&self, args: &[&str]) -> YarpOutput {
        let child = self
            .command("yarp")
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn yarp");
        let id = child.id();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(child.wait_with_output());
        });
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(out) => {
                let out = out.expect("yarp's output");
                YarpOutput {
                    success: out.status.success(),
                    stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
                    stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
                }
            }
            Err(_) => {
                let _ = Command::new("kill")
                    .args(["-TERM", "--", &format!("-{id}")])
                    .status();
                panic!("yarp {args:?} did not finish in 20 s");
            }
        }
    }

    /// Starts a long-running YARP process (e.g. `yarp read /r`) that is killed on drop; returns
    /// its index for [`YarpWorld::child`].
    pub fn spawn(&mut self, name: &str, args: &[&str]) -> usize {
        let child = self
            .command(name)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        self.children.push(child);
        self.children.len() - 1
    }

    /// A process started by [`YarpWorld::spawn`] (or the server, index 0 if started first).
    pub fn child(&mut self, index: usize) -> &mut Child {
        &mut self.children[index]
    }

    /// The config dir, for our own code's conf discovery.
    pub fn conf_dir(&self) -> &Path {
        self.conf.path()
    }
}

impl Drop for YarpWorld {
    fn drop(&mut self) {
        // Clients first, the name server (if ours started one, index 0) last.
        for c in self.children.iter_mut().rev() {
            kill_group(c);
        }
    }
}

/// Ends a child started in its own process group, and everything it started.
pub fn kill_group(child: &mut Child) {
    let group = format!("-{}", child.id());
    let _ = Command::new("kill").args(["-TERM", "--", &group]).status();
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = Command::new("kill").args(["-KILL", "--", &group]).status();
    let _ = child.wait();
}

/// Whether the name server on `port` has a registration for `name` (raw `NAME_SERVER query`).
pub fn query_answers(port: u16, name: &str) -> bool {
    let Ok(mut s) = TcpStream::connect(("127.0.0.1", port)) else {
        return false;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(2)));
    if s.write_all(format!("NAME_SERVER query {name}\n").as_bytes())
        .is_err()
    {
        return false;
    }
    let mut found = false;
    for line in BufReader::new(s).lines() {
        let Ok(line) = line else { break };
        found |= line.starts_with("registration name");
        if line.starts_with('*') || line.starts_with('[') {
            break;
        }
    }
    found
}

/// Waits until something accepts TCP connections on `127.0.0.1:port`.
pub fn wait_for_port(port: u16, within: Duration) {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        if TcpStream::connect(("127.0.0.1", port)).is_ok() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("nothing listening on 127.0.0.1:{port} after {within:?}");
}

/// Lines of a child's stdout, read on a thread so waiting for one can time out.
pub struct Lines(std::sync::mpsc::Receiver<String>);

impl Lines {
    /// Starts reading the child's stdout (which must be piped).
    pub fn of(child: &mut Child) -> Lines {
        let out = child.stdout.take().expect("child stdout piped");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Lines(rx)
    }

    /// The first line for which `pred` holds, within `within`; `None` on timeout or EOF.
    pub fn until(&self, within: Duration, pred: impl Fn(&str) -> bool) -> Option<String> {
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            match self.0.recv_timeout(left) {
                Ok(l) if pred(l.trim_end()) => return Some(l.trim_end().to_string()),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
    }
}

/// Writes one line to a child's stdin.
pub fn send_line(child: &mut Child, line: &str) {
    let stdin = child.stdin.as_mut().expect("child stdin piped");
    writeln!(stdin, "{line}").unwrap();
    stdin.flush().unwrap();
}

/// Closes a child's stdin, so a tool that reads until EOF (and only then flushes a piped
/// stdout, as `yarp rpc` does) finishes.
pub fn close_stdin(child: &mut Child) {
    drop(child.stdin.take());
}

/// The tokio runtime the interop tests drive our ports on.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A real yarpserver on loopback and a client of ours pointed at it.
pub fn world(test: &str) -> Option<(YarpWorld, NameClient)> {
    let bin = require_yarp(test)?;
    let port = free_port_block();
    let mut w = YarpWorld::new(bin, port);
    w.start_real_server();
    Some((w, NameClient::new("127.0.0.1", port)))
}

/// Waits until the name server knows `name` and its port accepts connections.
pub fn wait_registered(rt: &tokio::runtime::Runtime, names: &NameClient, name: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        if let Ok(Some(r)) = rt.block_on(names.query(name)) {
            wait_for_port(r.port, Duration::from_secs(10));
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("{name} never registered");
}

/// Our own name server on loopback (any port), a YARP world whose `yarp.conf` names it, and a
/// client of ours pointed at it.
pub fn our_server_world(
    rt: &tokio::runtime::Runtime,
    bin: PathBuf,
) -> (yarp::nameserver::NameServerHandle, YarpWorld, NameClient) {
    let server = rt
        .block_on(yarp::nameserver::NameServer::bind("127.0.0.1:0"))
        .unwrap();
    let port = server.local_addr().port();
    (
        server,
        YarpWorld::new(bin, port),
        NameClient::new("127.0.0.1", port),
    )
}

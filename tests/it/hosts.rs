//! A lab in network namespaces (issue 19 item 7): five hosts on one bridge, each a namespace with
//! its own address on 10.77.N.0/24 and a veth pair to a bridge that lives in a sixth namespace,
//! so nothing of the machine's own network is touched.
//!
//! - host 1: the name server (the real `yarpserver`, or ours: `careful yarp server`);
//! - host 2: `careful serve`;
//! - host 3: `careful replay` of a synthetic session's MoCap and key presses;
//! - host 4: the camera PC, a real YARP 3.5 `BufferedPortImageRgb` (`tests/hosts/camera.py`:
//!   `yarpdev` cannot load `fakeFrameGrabber` from the pip build at run time) playing the same
//!   session's images, connected to `/careful/camera:i` by `yarp connect … udp`;
//! - host 5: the real `yarp read` on `/careful/prediction:o` (and on the MoCap source, to time
//!   answers), and the real `yarp rpc /careful/rpc` asking `status`.
//!
//! Each scenario ends with every trial answered exactly once per source (a final or a skip with
//! its reason), and prints the counts `status` gives; faults (a source's link down for 5 s, the
//! name server killed and restarted, the camera killed and restarted under the same name, a
//! bandwidth limit on the camera's link) check that the counts say what was lost. Timings are
//! printed, never asserted (`--nocapture`; the loopback baseline is `--ignored`).
//!
//! Needs root and `ip` (CI runs as root) and real YARP (`CAREFUL_YARP_BIN`); without them each
//! test prints SKIPPED and why, and passes. About 30 s a scenario on 2 cores.

use crate::common::real_yarp;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The name server's port on its host.
const NAME_PORT: u16 = 10000;
/// The protocol trials of the session (three trials, about 19 s).
const TRIALS: &str = "17-19";
/// Source, stage and reason of each answer, as `yarp read` prints them (`proto/careful.thrift`).
const MOCAP: i64 = 0;
const FLOW: i64 = 1;
const FINAL: i64 = 2;
const SKIPPED: i64 = 3;
const PARTIAL: i64 = 0;

/// One test at a time in this binary (cargo test runs tests on threads; nextest's test group
/// `hosts` in .config/nextest.toml does the same across processes): the scenarios share 2 cores.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Runs `ip ARGS…`; the error says which command failed and why.
fn ip(args: &[&str]) -> Result<(), String> {
    run("ip", args)
}

fn run(program: &str, args: &[&str]) -> Result<(), String> {
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| format!("`{program}` cannot run: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`{program} {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Five hosts on a bridge. The namespaces (and with them every veth and the bridge) are deleted
/// on drop, the processes still in them killed first.
struct Netbed {
    tag: String,
    net: String,
}

impl Netbed {
    const HOSTS: usize = 5;

    /// Makes the bed `tag` (`cfl` and a digit) on 10.77.`subnet`.0/24, after removing what an
    /// aborted earlier run of the same tag left behind.
    fn make(tag: &str, subnet: u8) -> Result<Netbed, String> {
        let uid = Command::new("id")
            .arg("-u")
            .output()
            .map_err(|e| format!("`id -u` cannot run: {e}"))?;
        if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
            return Err("not root (network namespaces need CAP_SYS_ADMIN)".into());
        }
        run("ip", &["-V"]).map_err(|e| format!("no `ip` (iproute2): {e}"))?;
        let bed = Netbed {
            tag: tag.to_string(),
            net: format!("10.77.{subnet}"),
        };
        bed.remove_all();
        let sw = bed.switch();
        ip(&["netns", "add", &sw])?;
        let br = format!("{tag}br");
        ip(&["-n", &sw, "link", "add", &br, "type", "bridge"])?;
        ip(&["-n", &sw, "link", "set", &br, "up"])?;
        for h in 1..=Self::HOSTS {
            let ns = bed.ns(h);
            ip(&["netns", "add", &ns])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
            let (inside, port) = (bed.veth(h), bed.switch_port(h));
            ip(&[
                "link", "add", &inside, "netns", &ns, "type", "veth", "peer", "name", &port,
                "netns", &sw,
            ])?;
            ip(&[
                "-n",
                &ns,
                "addr",
                "add",
                &format!("{}/24", bed.addr(h)),
                "dev",
                &inside,
            ])?;
            ip(&["-n", &ns, "link", "set", &inside, "up"])?;
            ip(&["-n", &sw, "link", "set", &port, "master", &br, "up"])?;
        }
        Ok(bed)
    }

    fn switch(&self) -> String {
        format!("{}-sw", self.tag)
    }

    fn ns(&self, host: usize) -> String {
        format!("{}-h{host}", self.tag)
    }

    fn veth(&self, host: usize) -> String {
        format!("{}h{host}", self.tag)
    }

    fn switch_port(&self, host: usize) -> String {
        format!("{}s{host}", self.tag)
    }

    /// The host's address.
    fn addr(&self, host: usize) -> String {
        format!("{}.{host}", self.net)
    }

    /// A command run on `host`, in its own process group (pip's entry points run the real
    /// binary as a child: the group is what gets killed).
    fn command(&self, host: usize, program: &Path, conf: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(host)])
            .arg(program)
            .env("YARP_CONFIG_HOME", conf)
            .env_remove("YARP_NAMESPACE")
            .env_remove("YARP_QUIET")
            .env("YARP_COLORED_OUTPUT", "0")
            .stdin(Stdio::null())
            .process_group(0);
        c
    }

    /// The host's cable, at the switch: down as if pulled, or up again.
    fn cable(&self, host: usize, up: bool) -> Result<(), String> {
        let state = if up { "up" } else { "down" };
        ip(&[
            "-n",
            &self.switch(),
            "link",
            "set",
            &self.switch_port(host),
            state,
        ])
    }

    /// A token-bucket limit on what `host` sends.
    fn limit(&self, host: usize, rate: &str) -> Result<(), String> {
        run(
            "tc",
            &[
                "-n",
                &self.ns(host),
                "qdisc",
                "replace",
                "dev",
                &self.veth(host),
                "root",
                "tbf",
                "rate",
                rate,
                "burst",
                "64kb",
                "latency",
                "50ms",
            ],
        )
    }

    /// Deletes this tag's namespaces, killing what still runs in them.
    fn remove_all(&self) {
        let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
            return;
        };
        let prefix = format!("{}-", self.tag);
        for line in String::from_utf8_lossy(&out.stdout).lines() {
            let Some(ns) = line.split_whitespace().next() else {
                continue;
            };
            if !ns.starts_with(&prefix) {
                continue;
            }
            if let Ok(pids) = Command::new("ip").args(["netns", "pids", ns]).output() {
                for pid in String::from_utf8_lossy(&pids.stdout).split_whitespace() {
                    let _ = Command::new("kill").args(["-KILL", pid]).status();
                }
            }
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

impl Drop for Netbed {
    fn drop(&mut self) {
        self.remove_all();
    }
}

/// A process on a host, its stdout and stderr lines collected with their arrival instants;
/// killed (with its group) on drop.
struct Proc {
    what: String,
    child: Child,
    lines: Arc<Mutex<Vec<(Instant, String)>>>,
}

impl Proc {
    fn spawn(what: &str, mut cmd: Command) -> Proc {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {what}: {e}"));
        let lines = Arc::new(Mutex::new(Vec::new()));
        let out: Box<dyn std::io::Read + Send> = Box::new(child.stdout.take().unwrap());
        let err: Box<dyn std::io::Read + Send> = Box::new(child.stderr.take().unwrap());
        for r in [out, err] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(r).lines() {
                    let Ok(line) = line else { break };
                    lines.lock().unwrap().push((Instant::now(), line));
                }
            });
        }
        Proc {
            what: what.to_string(),
            child,
            lines,
        }
    }

    fn lines(&self) -> Vec<(Instant, String)> {
        self.lines.lock().unwrap().clone()
    }

    fn text(&self) -> String {
        let l = self.lines();
        l.iter()
            .map(|(_, s)| s.as_str())
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Waits until a line contains `text`.
    fn wait_line(&self, text: &str, within: Duration) -> Result<(), String> {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if self.lines().iter().any(|(_, l)| l.contains(text)) {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Err(format!(
            "{}: no line with {text:?} within {within:?}:\n{}",
            self.what,
            self.text()
        ))
    }

    /// Waits for the process to exit by itself.
    fn wait_exit(&mut self, within: Duration) -> Result<(), String> {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if self.child.try_wait().map_err(|e| e.to_string())?.is_some() {
                // Let the reader threads take the last lines.
                std::thread::sleep(Duration::from_millis(100));
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Err(format!("{} did not exit within {within:?}", self.what))
    }

    /// Ends the process at once (SIGKILL), as a crash or a power cut does.
    fn kill_hard(&mut self) {
        let group = format!("-{}", self.child.id());
        let _ = Command::new("kill")
            .args(["-KILL", "--", &group])
            .stderr(Stdio::null())
            .status();
        let _ = self.child.wait();
    }

    /// Ends the process as a shutdown does (SIGTERM, SIGKILL after 3 s), unless it ended.
    fn stop(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return;
        }
        let group = format!("-{}", self.child.id());
        let signal = |sig: &str| {
            let _ = Command::new("kill")
                .args([sig, "--", &group])
                .stderr(Stdio::null())
                .status();
        };
        signal("-TERM");
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        signal("-KILL");
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Which name server host 1 runs.
#[derive(Clone, Copy, Debug, PartialEq)]
enum NameServer {
    RealYarp,
    Ours,
}

/// What goes wrong during the run.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Fault {
    None,
    SourceCableOut,
    NameServerRestart,
    CameraRestart,
    CameraBandwidth,
}

/// Roles, indices into [`Scenario::hosts`].
const NAME: usize = 0;
const SERVE: usize = 1;
const REPLAY: usize = 2;
const CAMERA: usize = 3;
const READER: usize = 4;

struct Scenario {
    tag: &'static str,
    subnet: u8,
    server: NameServer,
    fault: Fault,
    /// The host of each role (all on one: the loopback baseline).
    hosts: [usize; 5],
    /// Whether host 4 plays the camera (without: MoCap and keys only).
    camera: bool,
    /// `careful serve` on the name server's host, reaching it through 127.0.0.1 (its own
    /// `yarp.conf`), as a laptop running both does.
    serve_via_loopback: bool,
}

impl Scenario {
    fn five_hosts(tag: &'static str, subnet: u8, server: NameServer, fault: Fault) -> Scenario {
        Scenario {
            tag,
            subnet,
            server,
            fault,
            hosts: [1, 2, 3, 4, 5],
            camera: true,
            serve_via_loopback: false,
        }
    }
}

/// One answer as `yarp read` prints it.
#[derive(Debug, Clone)]
struct Answer {
    at: Instant,
    trial: i64,
    source: i64,
    stage: i64,
    last_sample: f64,
    reason: String,
}

fn parse_answer(at: Instant, line: &str) -> Option<Answer> {
    let f: Vec<&str> = line.split_whitespace().collect();
    if f.len() < 17 || f[0].parse::<i64>().is_err() {
        return None;
    }
    let reason = match (line.find('"'), line.rfind('"')) {
        (Some(a), Some(b)) if b > a => line[a + 1..b].to_string(),
        _ => String::new(),
    };
    Some(Answer {
        at,
        trial: f[0].parse().ok()?,
        source: f[2].parse().ok()?,
        stage: f[3].parse().ok()?,
        last_sample: f[12].parse().ok()?,
        reason,
    })
}

/// What a scenario saw.
struct Outcome {
    answers: Vec<Answer>,
    status: Vec<String>,
    /// Milliseconds from a MoCap frame reaching host 5 to the answer that used it as its newest
    /// sample reaching host 5: partials, finals.
    latency_ms: (Vec<f64>, Vec<f64>),
    replay_report: String,
    udp_report: Option<String>,
    /// The service's warnings and errors, as logged.
    serve_warnings: Vec<String>,
    camera_sent: Vec<String>,
    mocap_frames: usize,
    trials: usize,
    camera: bool,
    /// The name server's answer for `/careful/prediction:o`, asked from host 5.
    registration: String,
}

impl Outcome {
    /// Finals and skips of `trial` from `source`.
    fn ends(&self, trial: i64, source: i64) -> Vec<&Answer> {
        self.answers
            .iter()
            .filter(|a| a.trial == trial && a.source == source)
            .filter(|a| a.stage == FINAL || a.stage == SKIPPED)
            .collect()
    }

    fn status_line(&self, start: &str) -> &str {
        self.status
            .iter()
            .find(|l| l.starts_with(start))
            .map(String::as_str)
            .unwrap_or_else(|| panic!("no status line {start:?}: {:#?}", self.status))
    }

    fn print(&self, name: &str) {
        println!("== {name}");
        for k in 0..self.trials as i64 {
            let sources: &[(i64, &str)] = if self.camera {
                &[(MOCAP, "MoCap"), (FLOW, "flow")]
            } else {
                &[(MOCAP, "MoCap")]
            };
            for &(s, label) in sources {
                let ends: Vec<String> = self
                    .ends(k, s)
                    .iter()
                    .map(|a| match a.stage {
                        FINAL => "final".to_string(),
                        _ => format!("skipped ({})", a.reason),
                    })
                    .collect();
                let partials = self
                    .answers
                    .iter()
                    .filter(|a| a.trial == k && a.source == s && a.stage == PARTIAL)
                    .count();
                println!(
                    "  trial {k} {label}: {} ({partials} partials)",
                    ends.join(", ")
                );
            }
        }
        for l in &self.status {
            if [
                "trials ",
                "key presses",
                "MoCap ",
                "camera ",
                "clock ",
                "latency ",
            ]
            .iter()
            .any(|p| l.starts_with(p))
            {
                println!("  status: {l}");
            }
        }
        println!("  {}", self.registration);
        println!("  replay: {}", self.replay_report);
        println!("  camera: {}", self.camera_sent.join("; "));
        if let Some(u) = &self.udp_report {
            println!("  udp: {u}");
        }
        for w in &self.serve_warnings {
            println!(
                "  serve: {}",
                w.get(w.find("WARN").or(w.find("ERROR")).unwrap_or(0)..)
                    .unwrap_or(w)
            );
        }
        let (p, f) = &self.latency_ms;
        println!(
            "  MoCap answer latency at host 5 after its newest frame, ms: partials median {} p95 {} (n {}), finals median {} (n {})",
            fmt_ms(quantile(p, 0.5)),
            fmt_ms(quantile(p, 0.95)),
            p.len(),
            fmt_ms(quantile(f, 0.5)),
            f.len()
        );
    }
}

fn quantile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    Some(s[((s.len() - 1) as f64 * q).round() as usize])
}

fn fmt_ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// The number just before `what` (`"1904 messages"`) or just after it (`"absences 2"`).
fn count_in(line: &str, what: &str) -> Option<u64> {
    let words: Vec<&str> = line
        .split(|c: char| c.is_whitespace() || c == ',' || c == ';' || c == ':')
        .filter(|w| !w.is_empty())
        .collect();
    let i = words.iter().position(|w| *w == what)?;
    words
        .get(i + 1)
        .and_then(|w| w.parse().ok())
        .or_else(|| i.checked_sub(1).and_then(|j| words[j].parse().ok()))
}

/// The test's tools and data.
struct Kit {
    yarp: PathBuf,
    python: PathBuf,
    careful: PathBuf,
    models: PathBuf,
}

impl Kit {
    fn find(test: &str) -> Option<Kit> {
        let yarp = real_yarp::require_yarp(test)?;
        let python = yarp.join("python");
        if !python.is_file() {
            println!("SKIPPED {test}: no python in {}", yarp.display());
            return None;
        }
        let models = std::env::var_os("CAREFUL_MODELS_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"));
        Some(Kit {
            yarp,
            python,
            careful: PathBuf::from(env!("CARGO_BIN_EXE_careful")),
            models,
        })
    }
}

/// The synthetic session, split as the lab has it: MoCap and keys (host 3) in `replay`, the
/// camera folder (host 4) beside it.
struct Session {
    _dir: tempfile::TempDir,
    replay: PathBuf,
    camera: PathBuf,
    /// The first message's reception time (the replay's time 0).
    t0: f64,
    /// MoCap frames: reception time by envelope time.
    mocap: Vec<(f64, f64)>,
    trials: usize,
}

fn data_rows(path: &Path) -> Vec<(f64, f64)> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            Some((f.get(1)?.parse().ok()?, f.get(2)?.parse().ok()?))
        })
        .collect()
}

fn session(kit: &Kit) -> Session {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(&kit.careful)
        .args([
            "synth",
            "--subjects",
            "1",
            "--camera",
            "--trials",
            TRIALS,
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "synth: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let subject = dir.path().join("subject_01");
    // The replay host plays mocap/ and keys/ (a session without a camera folder has no camera
    // stream); the camera PC plays camera/.
    let replay = dir.path().join("replay");
    std::fs::create_dir(&replay).unwrap();
    for f in ["mocap", "keys", "session.toml"] {
        std::fs::rename(subject.join(f), replay.join(f)).unwrap();
    }
    let mocap = data_rows(&replay.join("mocap/data.log"));
    let keys = data_rows(&replay.join("keys/data.log"));
    let t0 = mocap
        .iter()
        .chain(&keys)
        .map(|r| r.1)
        .fold(f64::INFINITY, f64::min);
    let toml = std::fs::read_to_string(replay.join("session.toml")).unwrap();
    let trials = toml.matches("[[trials]]").count();
    Session {
        camera: subject.join("camera"),
        _dir: dir,
        replay,
        t0,
        mocap,
        trials,
    }
}

fn now_epoch() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// Asks the name server from `host` (the real `yarp name query`) until `name` is registered.
fn wait_registered(
    bed: &Netbed,
    kit: &Kit,
    conf: &Path,
    host: usize,
    name: &str,
    within: Duration,
) -> Result<(), String> {
    let deadline = Instant::now() + within;
    let mut last = String::new();
    while Instant::now() < deadline {
        let mut p = Proc::spawn(
            "yarp name query",
            bed.command_args(host, &kit.yarp.join("yarp"), conf, &["name", "query", name]),
        );
        let _ = p.wait_exit(Duration::from_secs(10));
        last = p.text();
        if last.contains(&format!("registration name {name} ")) {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    Err(format!(
        "{name} not registered within {within:?}; last answer:\n{last}"
    ))
}

impl Netbed {
    fn command_args(&self, host: usize, program: &Path, conf: &Path, args: &[&str]) -> Command {
        let mut c = self.command(host, program, conf);
        c.args(args);
        c
    }
}

/// Starts the scenario's name server on its host and waits until it answers.
fn start_name_server(
    bed: &Netbed,
    kit: &Kit,
    conf: &Path,
    sc: &Scenario,
    ip: &str,
) -> Result<Proc, String> {
    let port = NAME_PORT.to_string();
    let cmd = match sc.server {
        NameServer::RealYarp => bed.command_args(
            sc.hosts[NAME],
            &kit.yarp.join("yarpserver"),
            conf,
            &["--read", "--socket", &port],
        ),
        NameServer::Ours => bed.command_args(
            sc.hosts[NAME],
            &kit.careful,
            conf,
            &["yarp", "server", "--socket", &port, "--ip", ip],
        ),
    };
    let p = Proc::spawn("name server", cmd);
    wait_registered(
        bed,
        kit,
        conf,
        sc.hosts[READER],
        "/root",
        Duration::from_secs(30),
    )?;
    Ok(p)
}

/// The camera PC's program, playing the session's images from `go_at`.
fn start_camera(
    bed: &Netbed,
    kit: &Kit,
    conf: &Path,
    sc: &Scenario,
    s: &Session,
    go_at: f64,
) -> Result<Proc, String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/hosts/camera.py");
    let mut cmd = bed.command(sc.hosts[CAMERA], &kit.python, conf);
    cmd.arg("-u")
        .arg(script)
        .args(["--name", "/cfl/cam/left", "--folder"])
        .arg(&s.camera)
        .args([
            "--t0",
            &format!("{:.6}", s.t0),
            "--go-at",
            &format!("{go_at:.6}"),
            "--seconds",
            "90",
        ]);
    let p = Proc::spawn("camera", cmd);
    p.wait_line("ready", Duration::from_secs(30))?;
    // As a lab connects an iCub camera: by udp, from anywhere (host 5 here).
    yarp_tool(
        bed,
        kit,
        conf,
        sc.hosts[READER],
        &["connect", "/cfl/cam/left", "/careful/camera:i", "udp"],
        "Success",
    )?;
    Ok(p)
}

/// Runs the real `yarp ARGS…` on `host` to its end; fails unless its output contains `expect`.
fn yarp_tool(
    bed: &Netbed,
    kit: &Kit,
    conf: &Path,
    host: usize,
    args: &[&str],
    expect: &str,
) -> Result<String, String> {
    let mut p = Proc::spawn(
        &format!("yarp {}", args.join(" ")),
        bed.command_args(host, &kit.yarp.join("yarp"), conf, args),
    );
    p.wait_exit(Duration::from_secs(20))?;
    let text = p.text();
    if text.contains(expect) {
        Ok(text)
    } else {
        Err(format!("yarp {}: no {expect:?} in\n{text}", args.join(" ")))
    }
}

/// `status` over `yarp rpc /careful/rpc` from host 5: the reply's lines.
fn status(bed: &Netbed, kit: &Kit, conf: &Path, host: usize) -> Result<Vec<String>, String> {
    let mut cmd = bed.command_args(host, &kit.yarp.join("yarp"), conf, &["rpc", "/careful/rpc"]);
    cmd.stdin(Stdio::piped());
    let mut p = Proc::spawn("yarp rpc", cmd);
    {
        let mut stdin = p.child.stdin.take().unwrap();
        stdin.write_all(b"status\n").map_err(|e| e.to_string())?;
        // Closing stdin ends `yarp rpc` once the reply is printed.
    }
    p.wait_exit(Duration::from_secs(20))?;
    let text = p.text();
    let lines: Vec<String> = text
        .lines()
        .skip_while(|l| !l.starts_with("Response"))
        .skip(1)
        .map(|l| l.trim().to_string())
        .filter(|l| !l.is_empty())
        .collect();
    if lines.is_empty() {
        return Err(format!("no status reply:\n{text}"));
    }
    Ok(lines)
}

/// Runs one scenario on a fresh bed; `Ok(None)` when the bed cannot be made (SKIPPED).
fn scenario(test: &str, sc: Scenario) -> Option<Outcome> {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let kit = Kit::find(test)?;
    let bed = match Netbed::make(sc.tag, sc.subnet) {
        Ok(b) => b,
        Err(why) => {
            println!("SKIPPED {test}: no network namespaces: {why}");
            return None;
        }
    };
    let s = session(&kit);
    let conf = tempfile::tempdir().unwrap();
    let loopback = sc.hosts.iter().all(|&h| h == sc.hosts[0]);
    let name_ip = if loopback {
        "127.0.0.1".to_string()
    } else {
        bed.addr(sc.hosts[NAME])
    };
    std::fs::write(
        conf.path().join("yarp.conf"),
        format!("{name_ip} {NAME_PORT} yarp\n"),
    )
    .unwrap();
    let conf = conf.path();
    let loopback_conf = tempfile::tempdir().unwrap();
    std::fs::write(
        loopback_conf.path().join("yarp.conf"),
        format!("127.0.0.1 {NAME_PORT} yarp\n"),
    )
    .unwrap();
    let serve_conf = match sc.serve_via_loopback {
        true => loopback_conf.path(),
        false => conf,
    };
    let started = Instant::now();
    let out = run_scenario(&bed, &kit, conf, serve_conf, &sc, &s, &name_ip)
        .unwrap_or_else(|e| panic!("{test}: {e}"));
    println!("{test}: {:.1} s", started.elapsed().as_secs_f64());
    out.print(test);
    Some(out)
}

fn run_scenario(
    bed: &Netbed,
    kit: &Kit,
    conf: &Path,
    serve_conf: &Path,
    sc: &Scenario,
    s: &Session,
    name_ip: &str,
) -> Result<Outcome, String> {
    let h = sc.hosts;
    let mut name_server = start_name_server(bed, kit, conf, sc, name_ip)?;
    let models = kit.models.to_string_lossy().into_owned();
    let serve_host = match sc.serve_via_loopback {
        true => h[NAME],
        false => h[SERVE],
    };
    let serve = Proc::spawn(
        "careful serve",
        bed.command_args(
            serve_host,
            &kit.careful,
            serve_conf,
            &["serve", "--models", &models, "--log", "info"],
        ),
    );
    if let Err(e) = wait_registered(
        bed,
        kit,
        conf,
        h[READER],
        "/careful/rpc",
        Duration::from_secs(90),
    ) {
        return Err(format!("{e}\nserve:\n{}", serve.text()));
    }
    let registration = yarp_tool(
        bed,
        kit,
        conf,
        h[READER],
        &["name", "query", "/careful/prediction:o"],
        "registration name",
    )?;
    let stdbuf = Path::new("/usr/bin/stdbuf");
    let yarp = kit.yarp.join("yarp");
    let yarp = yarp.to_string_lossy();
    // Line-buffered, so each line is timed when it is printed.
    let answers = Proc::spawn(
        "yarp read answers",
        bed.command_args(
            h[READER],
            stdbuf,
            conf,
            &[
                "-oL",
                &yarp,
                "read",
                "/cfl/answers",
                "/careful/prediction:o",
            ],
        ),
    );
    answers.wait_line(
        "Receiving input from /careful/prediction:o",
        Duration::from_secs(30),
    )?;
    let frames = Proc::spawn(
        "yarp read frames",
        bed.command_args(
            h[READER],
            stdbuf,
            conf,
            &["-oL", &yarp, "read", "/cfl/frames", "envelope"],
        ),
    );
    frames.wait_line("active at", Duration::from_secs(30))?;
    // The camera plays from a moment the replay is started at too.
    let go_at = now_epoch() + 5.0;
    let mut camera = match sc.camera {
        true => Some(start_camera(bed, kit, conf, sc, s, go_at)?),
        false => None,
    };
    let mut camera_sent = Vec::new();
    if sc.fault == Fault::CameraBandwidth {
        // 40 Mbit/s of 320x240 images at 22 Hz through 12 Mbit/s.
        bed.limit(h[CAMERA], "12mbit")?;
    }
    let wait = go_at - now_epoch();
    if wait > 0.0 {
        std::thread::sleep(Duration::from_secs_f64(wait));
    }
    let mut replay_cmd = bed.command(h[REPLAY], &kit.careful, conf);
    replay_cmd.arg("replay").arg(&s.replay).args([
        "--connect",
        "/optotrak/markers:o=/careful/mocap:i",
        "--connect",
        "/keyboard/keys:o=/careful/keys:i",
        "--connect",
        "/optotrak/markers:o=/cfl/frames",
    ]);
    let mut replay = Proc::spawn("careful replay", replay_cmd);
    if sc.fault != Fault::None && sc.fault != Fault::CameraBandwidth {
        // Mid-trial: at trial 1's first MoCap partial, its transport under way.
        let deadline = Instant::now() + Duration::from_secs(40);
        loop {
            let seen = answers
                .lines()
                .iter()
                .filter_map(|(at, l)| parse_answer(*at, l))
                .any(|a| a.trial == 1 && a.source == MOCAP && a.stage == PARTIAL);
            if seen {
                break;
            }
            if Instant::now() > deadline {
                return Err(format!("no partial of trial 1:\n{}", answers.text()));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        match sc.fault {
            Fault::SourceCableOut => {
                bed.cable(h[REPLAY], false)?;
                std::thread::sleep(Duration::from_secs(5));
                bed.cable(h[REPLAY], true)?;
            }
            Fault::NameServerRestart => {
                name_server.kill_hard();
                std::thread::sleep(Duration::from_secs(1));
                name_server = start_name_server(bed, kit, conf, sc, name_ip)?;
                // The service finds its names gone and registers them again.
                wait_registered(
                    bed,
                    kit,
                    conf,
                    h[READER],
                    "/careful/rpc",
                    Duration::from_secs(20),
                )?;
            }
            Fault::CameraRestart => {
                let mut old = camera.take().unwrap();
                old.kill_hard();
                camera_sent.push(
                    "killed (SIGKILL) at trial 1's first partial, restarted 2 s later".into(),
                );
                std::thread::sleep(Duration::from_secs(2));
                camera = Some(start_camera(bed, kit, conf, sc, s, go_at)?);
            }
            Fault::None | Fault::CameraBandwidth => {}
        }
    }
    replay.wait_exit(Duration::from_secs(90))?;
    let replay_report = replay
        .lines()
        .iter()
        .filter(|(_, l)| l.starts_with("careful replay:"))
        .map(|(_, l)| l.clone())
        .collect::<Vec<_>>()
        .join("; ");
    if let Some(c) = camera.as_mut() {
        c.wait_exit(Duration::from_secs(30))?;
        camera_sent.extend(
            c.lines()
                .iter()
                .filter(|(_, l)| l.starts_with("sent"))
                .map(|(_, l)| l.clone()),
        );
    }
    // Every trial's end per source, or 20 s.
    let deadline = Instant::now() + Duration::from_secs(20);
    let parsed = |p: &Proc| -> Vec<Answer> {
        p.lines()
            .iter()
            .filter_map(|(at, l)| parse_answer(*at, l))
            .collect()
    };
    while Instant::now() < deadline {
        let a = parsed(&answers);
        let sources: &[i64] = if sc.camera { &[MOCAP, FLOW] } else { &[MOCAP] };
        let done = (0..s.trials as i64).all(|k| {
            sources.iter().all(|&src| {
                a.iter().any(|x| {
                    x.trial == k && x.source == src && (x.stage == FINAL || x.stage == SKIPPED)
                })
            })
        });
        if done {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // Time for a duplicate to show.
    std::thread::sleep(Duration::from_millis(500));
    let status = status(bed, kit, conf, h[READER])?;
    let answers_seen = parsed(&answers);
    // Each MoCap frame's arrival at host 5, by its envelope time (`yarp read … envelope` prints
    // "count time" on the line before the frame).
    let mut frame_at: BTreeMap<i64, Instant> = BTreeMap::new();
    for (at, l) in frames.lines() {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() == 2 && f[0].parse::<u64>().is_ok() {
            if let Ok(t) = f[1].parse::<f64>() {
                frame_at.insert((t * 1e4).round() as i64, at);
            }
        }
    }
    let latency = |stage: i64| -> Vec<f64> {
        answers_seen
            .iter()
            .filter(|a| a.source == MOCAP && a.stage == stage)
            .filter_map(|a| {
                // The answer's newest sample is a 22 Hz grid time: the MoCap frame that made
                // it computable is the first at or after it.
                let key = (a.last_sample * 1e4).round() as i64;
                let (_, sent) = frame_at.range(key..).next()?;
                Some(a.at.checked_duration_since(*sent)?.as_secs_f64() * 1e3)
            })
            .collect()
    };
    let udp_report = serve
        .lines()
        .iter()
        .rev()
        .find(|(_, l)| l.contains("udp input from"))
        .map(|(_, l)| l.clone());
    let serve_warnings: Vec<String> = serve
        .lines()
        .into_iter()
        .map(|(_, l)| l)
        .filter(|l| l.contains("WARN") || l.contains("ERROR"))
        .collect();
    drop(name_server);
    Ok(Outcome {
        latency_ms: (latency(PARTIAL), latency(FINAL)),
        answers: answers_seen,
        status,
        replay_report,
        udp_report,
        serve_warnings,
        camera_sent,
        mocap_frames: s.mocap.len(),
        trials: s.trials,
        camera: sc.camera,
        registration: registration
            .lines()
            .find(|l| l.starts_with("registration name"))
            .unwrap_or_default()
            .to_string(),
    })
}

/// Every trial has exactly one final or one skip with its reason from MoCap and from the flow.
fn check_every_trial_answered_once(o: &Outcome) {
    assert!(o.trials >= 3, "{} trials", o.trials);
    for k in 0..o.trials as i64 {
        let sources: &[i64] = if o.camera { &[MOCAP, FLOW] } else { &[MOCAP] };
        for &s in sources {
            let ends = o.ends(k, s);
            assert_eq!(ends.len(), 1, "trial {k} source {s}: {ends:?}");
            if ends[0].stage == SKIPPED {
                assert!(!ends[0].reason.is_empty(), "{:?}", ends[0]);
            }
        }
    }
}

fn mocap_count(o: &Outcome, what: &str) -> u64 {
    let l = o.status_line("MoCap ");
    count_in(l, what).unwrap_or_else(|| panic!("no {what:?} in {l:?}"))
}

fn camera_count(o: &Outcome, what: &str) -> u64 {
    let l = o.status_line("camera ");
    count_in(l, what).unwrap_or_else(|| panic!("no {what:?} in {l:?}"))
}

/// Nothing lost: every MoCap frame of the session arrived, none dropped.
fn check_no_mocap_lost(o: &Outcome) {
    assert_eq!(
        mocap_count(o, "messages"),
        o.mocap_frames as u64,
        "{:#?}",
        o.status
    );
    assert_eq!(mocap_count(o, "dropped"), 0, "{:#?}", o.status);
    for k in 0..o.trials as i64 {
        assert_eq!(
            o.ends(k, MOCAP)[0].stage,
            FINAL,
            "trial {k}: {:?}",
            o.ends(k, MOCAP)
        );
    }
}

#[test]
fn five_hosts_with_the_real_yarpserver() {
    let test = "five_hosts_with_the_real_yarpserver";
    let Some(o) = scenario(
        test,
        Scenario::five_hosts("cfl1", 1, NameServer::RealYarp, Fault::None),
    ) else {
        return;
    };
    check_every_trial_answered_once(&o);
    check_no_mocap_lost(&o);
    assert!(camera_count(&o, "messages") > 0);
}

#[test]
fn five_hosts_with_our_name_server() {
    let test = "five_hosts_with_our_name_server";
    let Some(o) = scenario(
        test,
        Scenario::five_hosts("cfl2", 2, NameServer::Ours, Fault::None),
    ) else {
        return;
    };
    check_every_trial_answered_once(&o);
    check_no_mocap_lost(&o);
    assert!(camera_count(&o, "messages") > 0);
}

/// The baseline for the latency across hosts: every role on one host, over loopback. Run with
/// `cargo test --test it hosts:: -- --ignored --nocapture` beside the five-host scenarios.
#[test]
#[ignore]
fn one_host_over_loopback() {
    let test = "one_host_over_loopback";
    let Some(o) = scenario(
        test,
        Scenario {
            tag: "cfl0",
            subnet: 10,
            server: NameServer::RealYarp,
            fault: Fault::None,
            hosts: [2; 5],
            camera: true,
            serve_via_loopback: false,
        },
    ) else {
        return;
    };
    check_every_trial_answered_once(&o);
    check_no_mocap_lost(&o);
}

#[test]
fn the_replay_hosts_cable_out_for_5_s_mid_trial() {
    let test = "the_replay_hosts_cable_out_for_5_s_mid_trial";
    let Some(o) = scenario(
        test,
        Scenario::five_hosts("cfl3", 3, NameServer::RealYarp, Fault::SourceCableOut),
    ) else {
        return;
    };
    check_every_trial_answered_once(&o);
    // The outage is an absence of MoCap besides the one before the start, the trial it cut is
    // skipped with that reason, and the frames that did not arrive are missing from the count.
    assert!(mocap_count(&o, "absences") >= 2, "{:#?}", o.status);
    assert!(
        mocap_count(&o, "messages") < o.mocap_frames as u64,
        "{:#?}",
        o.status
    );
    let cut = o.ends(1, MOCAP);
    assert_eq!(cut[0].stage, SKIPPED, "{cut:?}");
    assert!(cut[0].reason.contains("absent"), "{cut:?}");
}

#[test]
fn the_name_server_killed_and_restarted_mid_trial() {
    let test = "the_name_server_killed_and_restarted_mid_trial";
    let Some(o) = scenario(
        test,
        Scenario::five_hosts("cfl4", 4, NameServer::RealYarp, Fault::NameServerRestart),
    ) else {
        return;
    };
    check_every_trial_answered_once(&o);
    // Connections are between the ports: nothing of the streams is lost with the name server.
    check_no_mocap_lost(&o);
}

#[test]
fn the_camera_killed_and_restarted_under_the_same_name() {
    let test = "the_camera_killed_and_restarted_under_the_same_name";
    let Some(o) = scenario(
        test,
        Scenario::five_hosts("cfl5", 5, NameServer::RealYarp, Fault::CameraRestart),
    ) else {
        return;
    };
    check_every_trial_answered_once(&o);
    check_no_mocap_lost(&o);
    // The camera away for 2 s and its restart (3 s or more) is an absence on the 1 s silence
    // timeout, besides the one before the start (the sources start 5 s after the service). The
    // one after the end races the status request, so it is not counted on (CI once saw 2, the
    // camera still present when the status was asked).
    assert!(camera_count(&o, "absences") >= 2, "{:#?}", o.status);
    // The camera restarted under the same name is read again: the flow answers the trial
    // after the restart from its images.
    let after = o
        .answers
        .iter()
        .filter(|a| a.trial == 2 && a.source == FLOW && a.stage == PARTIAL)
        .count();
    assert!(after > 0, "no flow partial in trial 2: {:#?}", o.status);
}

#[test]
fn the_camera_link_limited_to_12_mbit() {
    let test = "the_camera_link_limited_to_12_mbit";
    let Some(o) = scenario(
        test,
        Scenario::five_hosts("cfl6", 6, NameServer::RealYarp, Fault::CameraBandwidth),
    ) else {
        return;
    };
    check_every_trial_answered_once(&o);
    check_no_mocap_lost(&o);
    // Images that did not fit the link are lost whole, and counted.
    let udp = o.udp_report.as_deref().unwrap_or_else(|| {
        panic!(
            "no udp drop reported; camera {:?}; {:#?}",
            o.camera_sent, o.status
        )
    });
    assert!(udp.contains("dropped"), "{udp}");
}

/// The latency of MoCap answers across hosts against the same on one host over loopback, without
/// the camera (whose flow shares the 2 cores): printed, not asserted. Run with
/// `cargo test --test it hosts::mocap_latency -- --ignored --nocapture`.
#[test]
#[ignore]
fn mocap_latency_across_hosts_and_over_loopback() {
    let test = "mocap_latency_across_hosts_and_over_loopback";
    let mut medians = Vec::new();
    for (tag, subnet, hosts) in [("cfl7", 7, [1, 2, 3, 4, 5]), ("cfl8", 8, [2; 5])] {
        let sc = Scenario {
            tag,
            subnet,
            server: NameServer::RealYarp,
            fault: Fault::None,
            hosts,
            camera: false,
            serve_via_loopback: false,
        };
        let Some(o) = scenario(test, sc) else {
            return;
        };
        check_every_trial_answered_once(&o);
        check_no_mocap_lost(&o);
        medians.push(quantile(&o.latency_ms.0, 0.5));
    }
    println!(
        "{test}: MoCap partials, median ms after their newest frame: five hosts {}, loopback {}",
        fmt_ms(medians[0]),
        fmt_ms(medians[1])
    );
}

/// The service on the name server's host, reaching our name server through 127.0.0.1 (yarp#142:
/// YARP's registers such clients as 127.0.0.1, which no other host can reach): its ports are
/// registered at the server's own address, and the other hosts use them.
#[test]
fn the_service_beside_our_name_server_through_loopback_is_reachable() {
    let test = "the_service_beside_our_name_server_through_loopback_is_reachable";
    let Some(o) = scenario(
        test,
        Scenario {
            camera: false,
            serve_via_loopback: true,
            ..Scenario::five_hosts("cfl9", 9, NameServer::Ours, Fault::None)
        },
    ) else {
        return;
    };
    assert!(
        o.registration.contains(" ip 10.77.9.1 "),
        "{}",
        o.registration
    );
    check_every_trial_answered_once(&o);
    check_no_mocap_lost(&o);
}

//! The rpc port's live page (`GET /` on `/careful/rpc`) in a real browser: Debian's Chromium,
//! headless, loads it during a replay into the service (in-process, the shipped models, the
//! embedded name server on loopback) and again after it. What the page rendered is checked
//! against what `/careful/prediction:o` published, read on our own port at the same time: every
//! final P(careful) and P(heavy) in the DOM is the published one to the printed 3 decimals, every
//! trial and source is there once the replay is over, and the traces are the last trial's. A
//! screenshot is a PNG of the window's size with the page drawn on it (text, the table, the blue
//! MoCap trace), not a blank one.
//!
//! Skipped, with a line saying so and how to install it, when Chromium is not there
//! (`CAREFUL_CHROMIUM`, else `chromium` on the PATH).

use careful::experiment::ports::{self, ServicePort, DEFAULT_PREFIX};
use careful::experiment::protocol::Protocol;
use careful::infer::Models;
use careful::service::answers::{AnswerSource, Stage};
use careful::service::engine::ModelEngine;
use careful::service::serve::{ServeConfig, Service};
use careful::service::wire::{self, Prediction};
use careful::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use careful::synth::{self, SynthConfig};
use opencv::core::{Mat, Vec3b, Vector};
use opencv::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::carrier::Carrier;

/// Longest a Chromium run may take before the test fails.
const BROWSER_BOUND: Duration = Duration::from_secs(90);

/// The screenshot's window.
const WINDOW: (u32, u32) = (1100, 900);

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// Chromium, or `None` after printing SKIPPED and how to install it.
fn chromium(test: &str) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("CAREFUL_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("chromium"))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        let why = "Chromium not found: `apt-get install chromium` (scripts/setup.sh does), or set \
                   CAREFUL_CHROMIUM to a Chromium or Chrome binary";
        eprintln!("SKIPPED {test}: {why}");
        println!("SKIPPED {test}: {why}");
    }
    found
}

/// A plain HTTP/1.0 GET's whole answer (the server closes after one request).
fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

/// The response head of a GET whose body does not end (a stream).
fn http_head(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\n\r\n").unwrap();
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") && head.len() < 4096 {
        if s.read(&mut byte).unwrap() == 0 {
            break;
        }
        head.push(byte[0]);
    }
    String::from_utf8_lossy(&head).into_owned()
}

/// Runs headless Chromium on `url` with `args`; its stdout. Killed and failed past the bound.
fn browse(bin: &Path, profile: &Path, url: &str, args: &[&str]) -> String {
    let mut child = Command::new(bin)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-dev-shm-usage",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(url)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("start {}: {e}", bin.display()));
    let deadline = Instant::now() + BROWSER_BOUND;
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("chromium {args:?} {url} still running after {BROWSER_BOUND:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "chromium {args:?} {url}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The DOM after the page's script ran (its polls: a virtual-time budget of 3 s).
fn dump_dom(bin: &Path, profile: &Path, url: &str) -> String {
    browse(
        bin,
        profile,
        url,
        &["--virtual-time-budget=3000", "--dump-dom"],
    )
}

/// The attribute `name` of the element starting at `tag` (`<td data-x="…"…>`).
fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let at = tag.find(&format!(" {name}=\""))? + name.len() + 3;
    let end = tag[at..].find('"')?;
    Some(&tag[at..at + end])
}

/// The answer cells of the trials table: (trial, source, stage, task) → text.
fn cells(dom: &str) -> BTreeMap<(String, String, String, String), String> {
    let mut out = BTreeMap::new();
    for piece in dom.split("<td").skip(1) {
        let Some(close) = piece.find('>') else {
            continue;
        };
        let tag = &piece[..close];
        let (Some(trial), Some(source), Some(stage)) = (
            attr(tag, "data-trial"),
            attr(tag, "data-source"),
            attr(tag, "data-stage"),
        ) else {
            continue;
        };
        let task = attr(tag, "data-task").unwrap_or("").to_string();
        let text = piece[close + 1..].split("</td>").next().unwrap_or("");
        out.insert(
            (trial.into(), source.into(), stage.into(), task),
            text.to_string(),
        );
    }
    out
}

/// The text of the element with `id`.
fn text_of<'a>(dom: &'a str, id: &str) -> Option<&'a str> {
    let at = dom.find(&format!("id=\"{id}\""))?;
    let start = at + dom[at..].find('>')? + 1;
    let end = start + dom[start..].find('<')?;
    Some(&dom[start..end])
}

fn source_name(s: AnswerSource) -> &'static str {
    match s {
        AnswerSource::Mocap => "mocap",
        AnswerSource::Flow => "flow",
        AnswerSource::Fused => "fused",
    }
}

/// Whether the page's text is `want` to 3 decimals ("" when the port said -1: no model).
fn shows(text: &str, want: f64) -> bool {
    if want < 0.0 {
        return text.is_empty();
    }
    text.parse::<f64>()
        .is_ok_and(|got| (got - want).abs() <= 0.0005 + 1e-12)
}

/// Checks every final the DOM shows against the finals published; returns how many it showed.
fn check_finals(dom: &str, finals: &BTreeMap<(i32, AnswerSource), Prediction>) -> usize {
    let mut shown = 0;
    for ((trial, source, stage, task), text) in cells(dom) {
        if stage != "final" || text == "…" {
            continue;
        }
        let key = finals
            .keys()
            .find(|(t, s)| t.to_string() == trial && source_name(*s) == source)
            .unwrap_or_else(|| {
                panic!("the page shows a final of trial {trial} {source} that was never published")
            });
        let p = &finals[key];
        let want = if task == "careful" {
            p.p_careful
        } else {
            p.p_heavy
        };
        assert!(
            shows(&text, want),
            "trial {trial} {source} final {task}: the page shows {text:?}, the port published {want}"
        );
        shown += 1;
    }
    shown
}

fn fifo() -> PortOptions {
    PortOptions {
        reader_queue: 4096,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    }
}

#[test]
fn the_live_page_in_headless_chromium_shows_what_the_prediction_port_published() {
    let test = "the_live_page_in_headless_chromium_shows_what_the_prediction_port_published";
    let Some(bin) = chromium(test) else { return };
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(&[17, 18, 19]),
        camera: None,
        ..SynthConfig::standard(11)
    };
    synth::synthesize(&cfg, dir.path()).expect("synthesise");
    let subject = synth::subject_dir(dir.path(), 1);
    let profile = dir.path().join("chromium-profile");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let server = NameServer::bind(("127.0.0.1", 0)).await.unwrap();
        let names = NameClient::new("127.0.0.1", server.local_addr().port());
        let config = ServeConfig {
            first_trial: Some(17),
            ..ServeConfig::default()
        };
        let models = Models::load_for(&models_dir(), config.camera.flow.method)
            .expect("the shipped models load");
        let service = Service::start(
            config,
            names.clone(),
            Box::new(ModelEngine::new(models)),
            wire::encoder(),
            Some(careful::service::rpc::hook()),
        )
        .await
        .expect("the service starts");
        let rpc = names
            .query(&ServicePort::Rpc.name(DEFAULT_PREFIX))
            .await
            .unwrap()
            .expect("the rpc port is registered");
        // Without the camera's endless MJPEG, which would hold the browser's virtual time.
        let url = format!("http://127.0.0.1:{}/?camera=off", rpc.port);
        let watch = InputPort::open("/test/watch:i", &names, fifo())
            .await
            .unwrap();
        yarp::remote::connect(
            &names,
            &ServicePort::Prediction.name(DEFAULT_PREFIX),
            watch.name(),
            Some(Carrier::Tcp),
        )
        .await
        .unwrap();

        // The replay, at twice its speed, into the service's inputs.
        let streams = StreamSource::discover(&subject).unwrap();
        let sources: Vec<String> = streams
            .iter()
            .map(|s| s.info.source_port().unwrap().to_string())
            .collect();
        let sink = PortSink::open(&sources, &names, fifo()).await.unwrap();
        for (port, source) in sink.ports().iter().zip(&sources) {
            let to = match source.as_str() {
                ports::MOCAP_PORT => ServicePort::Mocap,
                ports::KEYS_PORT => ServicePort::Keys,
                other => panic!("no service port for {other}"),
            };
            yarp::remote::connect(
                &names,
                port.name(),
                &to.name(DEFAULT_PREFIX),
                Some(Carrier::Tcp),
            )
            .await
            .unwrap();
        }
        assert!(sink.wait_for_readers(Duration::from_secs(10)).await);
        let (tx, mut done) = tokio::sync::watch::channel(false);
        let player = async {
            let speed = 2.0;
            let opts = ReplayOptions {
                pace: Pace::Clock { speed },
                ..ReplayOptions::default()
            };
            play(
                Schedule::new(&streams, speed).unwrap(),
                &streams,
                &sink,
                &opts,
            )
            .await
            .expect("replay");
            let _ = tx.send(true);
        };
        // The answers; once the first final is in, the browser loads the page mid-replay.
        let reader = async {
            let mut out = Vec::new();
            let mut during = None;
            loop {
                let d = if *done.borrow() {
                    match watch.read_timeout(Duration::from_secs(4)).await {
                        Some(d) => d,
                        None => break,
                    }
                } else {
                    tokio::select! {
                        d = watch.read() => match d { Some(d) => d, None => break },
                        _ = done.changed() => continue,
                    }
                };
                let p = Prediction::from_bottle(&d.bottle().unwrap()).expect("a Prediction");
                if p.stage == Stage::Final && during.is_none() {
                    let (bin, profile, url) = (bin.clone(), profile.clone(), url.clone());
                    during = Some(tokio::task::spawn_blocking(move || {
                        dump_dom(&bin, &profile, &url)
                    }));
                }
                out.push(p);
            }
            (out, during)
        };
        let ((), (answers, during)) = tokio::join!(player, reader);
        let during = during
            .expect("a final answer during the replay")
            .await
            .unwrap();
        let finals: BTreeMap<(i32, AnswerSource), Prediction> = answers
            .iter()
            .filter(|p| p.stage == Stage::Final)
            .map(|p| ((p.protocol_trial, p.source), p.clone()))
            .collect();
        assert!(!finals.is_empty(), "no final answers: {answers:?}");

        // Mid-replay: the script ran, and what it shows of the finals is what was published.
        assert!(during.contains("<h1>careful: live</h1>"), "{during}");
        let polls: u32 = attr(&during[during.find("<body").unwrap()..], "data-polls")
            .unwrap()
            .parse()
            .unwrap();
        assert!(polls >= 1, "the page never got its data: {during}");
        let shown_during = check_finals(&during, &finals);

        // After the replay: every trial and source, each final to 3 decimals.
        let after = rt_dump(&bin, &profile, &url).await;
        let shown_after = check_finals(&after, &finals);
        let skipped = answers.iter().filter(|p| p.stage == Stage::Skipped).count();
        assert_eq!(
            shown_after,
            2 * finals.len(),
            "every final's P(careful) and P(heavy) on the page\n{after}"
        );
        let c = cells(&after);
        for p in answers.iter().filter(|p| p.stage == Stage::Skipped) {
            assert!(
                c.keys()
                    .any(|(t, s, stage, _)| *t == p.protocol_trial.to_string()
                        && s == source_name(p.source)
                        && stage == "skipped"),
                "the skip of trial {} {:?} is not on the page",
                p.protocol_trial,
                p.source
            );
        }
        // Early answers: each shown is a published early P(careful).
        for ((trial, source, stage, task), text) in &c {
            if stage == "early" && task == "careful" && !text.is_empty() {
                assert!(
                    answers.iter().any(|p| p.stage == Stage::Early
                        && p.protocol_trial.to_string() == *trial
                        && source_name(p.source) == source
                        && shows(text, p.p_careful)),
                    "early {trial} {source} {text}"
                );
            }
        }
        // The traces are the last trial's, and it has feature frames.
        let last = answers.iter().map(|p| p.protocol_trial).max().unwrap();
        assert_eq!(
            text_of(&after, "trace-trial"),
            Some(last.to_string().as_str())
        );
        let points: usize = text_of(&after, "trace-points").unwrap().parse().unwrap();
        let last_frames = answers
            .iter()
            .filter(|p| {
                p.protocol_trial == last
                    && p.stage == Stage::Final
                    && p.source == AnswerSource::Mocap
            })
            .map(|p| p.frames as usize)
            .next();
        if let Some(frames) = last_frames {
            // One row per MoCap feature frame of the trial; the final used them all.
            assert!(
                points >= frames,
                "{points} trace points, the final used {frames} frames"
            );
        }
        assert!(points > 0);
        assert!(
            after.contains("no camera"),
            "the page was asked to leave the camera out"
        );
        // The camera the page would show: the state names debug/image:o's MJPEG, which
        // answers as YARP's mjpeg carrier does.
        let state = http_get(&format!("127.0.0.1:{}", rpc.port), "/state?format=json");
        let camera = state
            .split("\"camera\":\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .expect("the state names the camera stream")
            .to_string();
        let debug = names
            .query(&ServicePort::DebugImage.name(DEFAULT_PREFIX))
            .await
            .unwrap()
            .expect("debug/image:o is registered");
        assert!(
            camera.ends_with(&format!(":{}/?action=stream", debug.port)),
            "{camera}"
        );
        let head = http_head(&format!("127.0.0.1:{}", debug.port), "/?action=stream");
        assert!(
            head.contains("multipart/x-mixed-replace") && head.contains("boundarydonotcross"),
            "{head}"
        );

        // A screenshot: a PNG of the window's size, not blank.
        let png = dir.path().join("live.png");
        let (bin2, profile2, url2, png2) = (bin.clone(), profile.clone(), url.clone(), png.clone());
        tokio::task::spawn_blocking(move || {
            browse(
                &bin2,
                &profile2,
                &url2,
                &[
                    "--virtual-time-budget=3000",
                    &format!("--window-size={},{}", WINDOW.0, WINDOW.1),
                    &format!("--screenshot={}", png2.display()),
                ],
            )
        })
        .await
        .unwrap();
        let bytes = std::fs::read(&png).expect("the screenshot");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(&bytes[12..16], b"IHDR");
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), WINDOW);
        let img = opencv::imgcodecs::imdecode(
            &Vector::<u8>::from_slice(&bytes),
            opencv::imgcodecs::IMREAD_COLOR,
        )
        .unwrap();
        let (dark, blue, distinct) = pixels(&img);
        eprintln!(
            "screenshot {w}x{h}: {dark} dark (text, lines, the camera box), {blue} MoCap-blue \
             (trace), {distinct} distinct colours; {shown_during} final values shown mid-replay, \
             {shown_after} after, {skipped} skips, {points} trace points; kept at {}",
            png.display()
        );
        if let Some(keep) = std::env::var_os("CAREFUL_KEEP_SCREENSHOT") {
            std::fs::copy(&png, keep).unwrap();
        }
        assert!(dark > 2000, "{dark} dark pixels: a blank page?");
        assert!(blue > 100, "{blue} pixels of the MoCap trace's blue");
        assert!(distinct > 20, "{distinct} colours: a blank page?");

        service.stop();
        service.wait().await;
        watch.close().await.unwrap();
        sink.close(Duration::from_secs(5)).await.unwrap();
        server.shutdown().await;
    });
}

async fn rt_dump(bin: &Path, profile: &Path, url: &str) -> String {
    let (bin, profile, url) = (bin.to_path_buf(), profile.to_path_buf(), url.to_string());
    tokio::task::spawn_blocking(move || dump_dom(&bin, &profile, &url))
        .await
        .unwrap()
}

/// Dark pixels, pixels of the MoCap trace's blue (#1f77b4), and distinct colours (up to 256 counted).
fn pixels(img: &Mat) -> (usize, usize, usize) {
    let mut dark = 0;
    let mut blue = 0;
    let mut colours = std::collections::HashSet::new();
    for y in 0..img.rows() {
        for x in 0..img.cols() {
            let p = img.at_2d::<Vec3b>(y, x).unwrap();
            let (b, g, r) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
            if b + g + r < 200 {
                dark += 1;
            }
            if (b - 180).abs() < 30 && (g - 119).abs() < 30 && (r - 31).abs() < 30 {
                blue += 1;
            }
            if colours.len() < 256 {
                colours.insert((b >> 3, g >> 3, r >> 3));
            }
        }
    }
    (dark, blue, colours.len())
}

//! `careful eval online`: online accuracy as the ICSR 2021 study measured it (issue 16 item 5).
//!
//! It synthesises subjects the models never saw (a fresh `careful synth` seed; the shipped
//! models were trained on seed 1), starts the service (`careful serve`'s [`Service`], with its
//! online segmentation and real ports on loopback, on the conf file's name server if one answers, else an embedded one), replays each
//! subject's session through real ports onto its input ports with the original envelopes, reads
//! every answer back from `/careful/prediction:o`, and scores them against the session's truth
//! ([`crate::eval::online`]). It writes a Markdown report (`reports/online.md` by default) with
//! a plot of the answers over time for a few trials and their true bounds (`careful plot
//! answers`' figure). Subjects are replayed one after the other, with an rpc `reset` between
//! them, so each subject's key presses count from the first trial again.

use crate::eval::online::{EarlyScores, OnlineScores, SourceScores, Tally, CONFIDENCES};
use crate::experiment::ports::{self, ServicePort};
use crate::experiment::protocol::Protocol;
use crate::flow::FlowMethod;
use crate::infer::Models;
use crate::pipeline::CameraParams;
use crate::plot::answers::{self as plot_answers, AnswersPlot};
use crate::service::answers::{AnswerSource, Stage, Task};
use crate::service::engine::{Engine, ModelEngine};
use crate::service::rpc::hook as rpc_hook;
use crate::service::serve::{ServeConfig, Service};
use crate::service::wire::{self, Prediction};
use crate::session::dumper::DumpType;
use crate::session::format::SessionFile;
use crate::session::replay::{play, Pace, PortSink, ReplayOptions, Schedule, StreamSource};
use crate::synth::{self, SynthConfig};
use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::port::{InputPolicy, PortOptions};
use yarp::remote;
use yarp::rpc::RpcClient;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;

/// `careful eval …`.
#[derive(Subcommand, Debug)]
pub enum EvalCommand {
    /// Replays unseen synthetic subjects through the running service and scores its answers.
    Online(OnlineArgs),
}

/// Options of `careful eval online`.
#[derive(Args, Debug, Clone)]
pub struct OnlineArgs {
    /// Subjects to synthesise and replay.
    #[arg(long, default_value_t = 3)]
    pub subjects: u32,
    /// Seed of the synthetic experiment (the shipped models were trained on seed 1: use another).
    #[arg(long, default_value_t = 16)]
    pub seed: u64,
    /// Trials of the protocol, a contiguous range (default: the experimental trials).
    #[arg(long, default_value = "17-80")]
    pub trials: String,
    /// Replay speed (1 = real time).
    #[arg(long, default_value_t = 4.0)]
    pub speed: f64,
    /// Folder of ONNX models with their cards.
    #[arg(long, default_value = "models", value_name = "DIR")]
    pub models: PathBuf,
    /// Also synthesise and replay the camera, for flow and fused answers.
    #[arg(long)]
    pub camera: bool,
    /// The camera path's optical flow (`farneback` or `dis`).
    #[arg(long, default_value = "dis", value_parser = FlowMethod::parse, value_name = "farneback|dis")]
    pub flow: FlowMethod,
    /// The report to write (Markdown); the plot is written beside it.
    #[arg(long, default_value = "reports/online.md")]
    pub out: PathBuf,
    /// Trials of the first subject drawn in the plot.
    #[arg(long, default_value_t = 4)]
    pub plot_trials: usize,
    /// Keep the synthetic sessions in this folder (default: a temporary folder, removed).
    #[arg(long, value_name = "DIR")]
    pub keep: Option<PathBuf>,
    /// Always start the embedded name server, even if the YARP conf file names a live one.
    #[arg(long)]
    pub embedded: bool,
    /// Also connect the service's prediction:o to this port before the replay (repeatable), to
    /// watch the answers with `yarp read` or a program of one's own.
    #[arg(long, value_name = "PORT")]
    pub tap: Vec<String>,
    /// A line about the models for the report's heading (e.g. "format-2 models of i16-ml").
    #[arg(long, default_value = "")]
    pub label: String,
}

/// Runs `careful eval …`.
pub fn run(cmd: EvalCommand) -> anyhow::Result<()> {
    match cmd {
        EvalCommand::Online(args) => online(&args),
    }
}

/// What one run gave: the scores and, for the plot, the first subject's answers and session.
struct Outcome {
    scores: OnlineScores,
    first: Option<(Vec<Prediction>, SessionFile)>,
    model_lines: Vec<String>,
    answers: usize,
    undecodable: usize,
    elapsed: Duration,
    embedded: bool,
    /// The service's own counts of published, stale and coalesced partials, per subject.
    service_lines: Vec<String>,
}

fn online(args: &OnlineArgs) -> anyhow::Result<()> {
    let numbers = crate::experiment::parse_selection(&args.trials)
        .map_err(|e| anyhow::anyhow!("--trials {:?}: {e}", args.trials))?;
    let contiguous = numbers.windows(2).all(|w| w[1] == w[0] + 1);
    if numbers.is_empty() || !contiguous {
        bail!(
            "--trials {:?}: give a contiguous range (the service numbers trials from the first)",
            args.trials
        );
    }
    if !(args.speed.is_finite() && args.speed > 0.0) {
        bail!("--speed {}: expected a positive number", args.speed);
    }
    if args.subjects == 0 {
        bail!("--subjects 0: nothing to replay");
    }
    let scratch = match &args.keep {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("careful-eval-{}", std::process::id())),
    };
    let _ = std::fs::remove_dir_all(&scratch);
    let t0 = Instant::now();
    let cfg = SynthConfig {
        subjects: args.subjects,
        protocol: Protocol::standard().select(&numbers),
        camera: args.camera.then_some(DumpType::ImageJpg),
        ..SynthConfig::standard(args.seed)
    };
    synth::synthesize(&cfg, &scratch).context("synthesising the unseen subjects")?;
    eprintln!(
        "careful eval online: {} subjects (seed {}) synthesised in {:.1} s",
        args.subjects,
        args.seed,
        t0.elapsed().as_secs_f64()
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let outcome = rt.block_on(replay_all(args, &scratch, numbers[0]));
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&scratch);
    }
    let outcome = outcome?;
    write_report(args, &outcome)
}

/// Starts the service and replays each subject through it.
async fn replay_all(args: &OnlineArgs, dir: &Path, first_trial: u32) -> anyhow::Result<Outcome> {
    let (names, server) = crate::cli::demo::name_server(args.embedded).await?;
    let models = crate::install::models_dir(&args.models);
    let loaded = Models::load_for(&models, args.flow)
        .with_context(|| format!("loading the models in {}", models.display()))?;
    let engine = ModelEngine::new(loaded);
    let model_lines = engine.describe();
    let service = Service::start(
        ServeConfig {
            first_trial: Some(first_trial),
            camera: CameraParams::with_flow(args.flow),
            ..ServeConfig::default()
        },
        names.clone(),
        Box::new(engine),
        wire::encoder(),
        Some(rpc_hook()),
    )
    .await
    .context("starting the service")?;
    let prefix = ports::DEFAULT_PREFIX;
    let watch = open_watch(&names, &args.tap).await?;
    let mut client = RpcClient::connect(
        &names,
        &ServicePort::Rpc.name(prefix),
        "/careful/eval/rpc",
        Duration::from_secs(5),
    )
    .await
    .context("connecting to the service's rpc port")?;
    let t0 = Instant::now();
    let mut out = Outcome {
        scores: OnlineScores::default(),
        first: None,
        model_lines,
        answers: 0,
        undecodable: 0,
        elapsed: Duration::ZERO,
        embedded: server.is_some(),
        service_lines: Vec::new(),
    };
    for subject in 1..=args.subjects {
        let session_dir = synth::subject_dir(dir, subject);
        let session = SessionFile::read(&session_dir)?;
        let (answers, bad) = replay_one(args, &names, &watch, &session_dir, &session).await?;
        eprintln!(
            "careful eval online: subject {subject}: {} answers to {} trials",
            answers.len(),
            session.trials.len()
        );
        out.answers += answers.len();
        out.undecodable += bad;
        out.scores
            .add(&answers, &crate::eval::online::truths(&session));
        if out.first.is_none() {
            out.first = Some((answers, session));
        }
        // Partials are dropped or coalesced when inference falls behind the replay: say how many.
        let status = client.call(&Bottle::parse_text("status")).await?;
        out.service_lines
            .extend(status.iter().filter_map(|v| match v {
                Value::String(s) if s.contains("stale partials dropped") => {
                    Some(format!("subject {subject}: {s}"))
                }
                _ => None,
            }));
        client.call(&Bottle::parse_text("reset")).await?;
    }
    out.elapsed = t0.elapsed();
    let _ = client.call(&Bottle::parse_text("quit")).await;
    let _ = client.close().await;
    service.wait().await;
    watch.close().await?;
    if let Some(server) = server {
        server.shutdown().await;
    }
    Ok(out)
}

/// The watcher on the service's `prediction:o`, with the `--tap` readers connected to it too.
async fn open_watch(names: &NameClient, taps: &[String]) -> anyhow::Result<InputPort> {
    let opts = PortOptions {
        reader_queue: 1 << 16,
        input_policy: InputPolicy::Fifo { bound: 1 << 16 },
        ..PortOptions::default()
    };
    let prefix = ports::DEFAULT_PREFIX;
    let watch = InputPort::open("/careful/eval/watch:i", names, opts).await?;
    remote::connect(
        names,
        &ServicePort::Prediction.name(prefix),
        watch.name(),
        Some(Carrier::Tcp),
    )
    .await
    .context("connecting the watcher to the service's prediction:o")?;
    for tap in taps {
        remote::connect(
            names,
            &ServicePort::Prediction.name(prefix),
            tap,
            Some(Carrier::Tcp),
        )
        .await
        .with_context(|| format!("--tap {tap}: connecting the service's prediction:o to it"))?;
    }
    Ok(watch)
}

/// Replays one session and reads the answers until every trial has a final or skipped answer
/// per source in use (or the service is silent for 5 s after the replay).
async fn replay_one(
    args: &OnlineArgs,
    names: &NameClient,
    watch: &InputPort,
    dir: &Path,
    session: &SessionFile,
) -> anyhow::Result<(Vec<Prediction>, usize)> {
    let streams = StreamSource::discover(dir)?;
    let port_names: Vec<String> = streams
        .iter()
        .map(|s| s.info.source_port().unwrap_or("/eval/stream").to_string())
        .collect();
    let schedule = Schedule::new(&streams, args.speed)?;
    let sink = open_sink(names, &port_names).await?;
    let ropts = ReplayOptions {
        pace: Pace::Clock { speed: args.speed },
        ..ReplayOptions::default()
    };
    let (done_tx, mut done_rx) = tokio::sync::watch::channel(false);
    let player = async {
        let r = play(schedule, &streams, &sink, &ropts).await;
        let _ = done_tx.send(true);
        r
    };
    let sources = 1 + usize::from(args.camera);
    let trials = session.trials.len();
    let reader = async {
        let (mut answers, mut bad, mut done) = (Vec::new(), 0usize, false);
        let mut ended = std::collections::BTreeMap::<i32, usize>::new();
        loop {
            let limit = Duration::from_secs(if done { 5 } else { 3600 });
            let d = tokio::select! {
                d = watch.read_timeout(limit) => d,
                _ = done_rx.changed(), if !done => { done = true; continue }
            };
            let Some(d) = d else { break };
            match d
                .bottle()
                .ok()
                .and_then(|b| Prediction::from_bottle(&b).ok())
            {
                Some(p) => {
                    let own = p.source != AnswerSource::Fused;
                    if own && matches!(p.stage, Stage::Final | Stage::Skipped) {
                        *ended.entry(p.trial).or_default() += 1;
                    }
                    answers.push(p);
                }
                None => bad += 1,
            }
            if done && ended.len() >= trials && ended.values().all(|&n| n >= sources) {
                // The fused final follows the second source's final at once.
                while let Some(d) = watch.read_timeout(Duration::from_millis(300)).await {
                    if let Some(p) = d
                        .bottle()
                        .ok()
                        .and_then(|b| Prediction::from_bottle(&b).ok())
                    {
                        answers.push(p);
                    }
                }
                break;
            }
        }
        (answers, bad)
    };
    let (played, (answers, bad)) = tokio::join!(player, reader);
    played?;
    sink.close(Duration::from_secs(5)).await?;
    Ok((answers, bad))
}

/// The replay's ports, connected to the service's inputs (the ports they stand for).
async fn open_sink(names: &NameClient, port_names: &[String]) -> anyhow::Result<PortSink> {
    let opts = PortOptions {
        reader_queue: 4096,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    };
    let sink = PortSink::open(port_names, names, opts).await?;
    let prefix = ports::DEFAULT_PREFIX;
    for (port, name) in sink.ports().iter().zip(port_names) {
        let to = match name.as_str() {
            ports::KEYS_PORT => ServicePort::Keys,
            ports::MOCAP_PORT => ServicePort::Mocap,
            ports::CAMERA_PORT => ServicePort::Camera,
            _ => continue,
        };
        remote::connect(names, port.name(), &to.name(prefix), Some(Carrier::Tcp)).await?;
    }
    sink.wait_for_readers(Duration::from_secs(5)).await;
    Ok(sink)
}

fn pct(x: Option<f64>) -> String {
    x.map_or_else(|| "–".to_string(), |v| format!("{:.1} %", 100.0 * v))
}

fn tally(t: &Tally) -> String {
    match t.accuracy() {
        Some(a) => format!("{:.1} % ({}/{})", 100.0 * a, t.right, t.n),
        None => "–".to_string(),
    }
}

fn wrong(t: &Tally) -> String {
    match t.wrong() {
        Some(w) => format!("{:.1} % of {}", 100.0 * w, t.n),
        None => "– (none)".to_string(),
    }
}

fn secs(x: Option<f64>) -> String {
    x.map_or_else(|| "–".to_string(), |v| format!("{v:.2} s"))
}

fn source_label(s: AnswerSource) -> &'static str {
    match s {
        AnswerSource::Mocap => "MoCap",
        AnswerSource::Flow => "flow",
        AnswerSource::Fused => "fused",
    }
}

/// The report's tables, one row per source and task.
fn tables(scores: &OnlineScores) -> String {
    let mut md = String::new();
    let rows = || {
        scores.sources.iter().flat_map(|(s, sc)| {
            Task::ALL
                .into_iter()
                .enumerate()
                .map(move |(t, task)| (*s, task, t, sc))
        })
    };
    md.push_str("| source | task | final accuracy | all partials right | partials ≥ 0.9 wrong | partials ≥ 0.95 wrong | trials with a partial ≥ 0.9 wrong |\n|---|---|---|---|---|---|---|\n");
    for (s, task, t, sc) in rows() {
        let _ = writeln!(
            md,
            "| {} | {task} | {} | {} | {} | {} | {} |",
            source_label(s),
            tally(&sc.finals[t]),
            tally(&sc.partials[t]),
            wrong(&sc.confident[0][t]),
            wrong(&sc.confident[1][t]),
            sc.confidently_wrong_trials[t]
                .wrong()
                .map_or("–".into(), |w| format!("{:.1} %", 100.0 * w)),
        );
    }
    md.push_str("\nEarly answers (the service's `early` stage, at most one per trial, task and source), timed against the true transport:\n\n");
    md.push_str("| source | task | answered early | precision | mean fraction of the transport | s after its start | s before its end |\n|---|---|---|---|---|---|---|\n");
    for (s, task, t, sc) in rows() {
        let e: &EarlyScores = &sc.early[t];
        let _ = writeln!(
            md,
            "| {} | {task} | {} ({} of {}) | {} | {} | {} | {} |",
            source_label(s),
            pct(e.share()),
            e.answers.n,
            e.trials,
            tally(&e.answers),
            pct(e.mean_fraction()),
            secs(e.mean_after_start()),
            secs(e.mean_before_end()),
        );
    }
    let repeats: usize = scores.sources.values().map(|s| s.early_repeats).sum();
    let _ = writeln!(
        md,
        "\nEarly answers beyond the first of a trial, task and source: {repeats}."
    );
    md.push_str("\nAccuracy of the partials by fifth of the true transport (each partial where its newest frame falls; partials after the true end are not counted):\n\n");
    md.push_str("| source | task | 0–20 % | 20–40 % | 40–60 % | 60–80 % | 80–100 % |\n|---|---|---|---|---|---|---|\n");
    for (s, task, t, sc) in rows() {
        let fifths: Vec<String> = sc.fifths[t].iter().map(tally).collect();
        let _ = writeln!(
            md,
            "| {} | {task} | {} |",
            source_label(s),
            fifths.join(" | ")
        );
    }
    md
}

/// The models' own LOSO numbers (their cards), one line each.
fn loso_lines(model_lines: &[String]) -> String {
    model_lines.iter().map(|l| format!("- {l}\n")).collect()
}

/// The plot of the first subject's first trials, beside the report; its file name.
fn plot(args: &OnlineArgs, outcome: &Outcome) -> anyhow::Result<Option<String>> {
    let Some((answers, session)) = &outcome.first else {
        return Ok(None);
    };
    let trials: Vec<_> = plot_answers::trials(answers.clone(), Some(session))
        .into_iter()
        .take(args.plot_trials)
        .collect();
    if trials.is_empty() {
        return Ok(None);
    }
    let stem = args
        .out
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("online");
    let name = format!("{stem}-answers.svg");
    let path = args.out.with_file_name(&name);
    let title = format!(
        "unseen subject 1 (seed {}): the service's answers over time and the true transport",
        args.seed
    );
    AnswersPlot::new(&title, trials, None)?.save(&path)?;
    Ok(Some(name))
}

/// The report's opening paragraph: what was replayed, how, and what came back.
fn what_was_run(args: &OnlineArgs, outcome: &Outcome) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "{} synthetic subjects never trained on (`careful synth --seed {}`; the shipped models were trained on seed 1), protocol trials {}, replayed at {}× through the real service (online segmentation, real ports on loopback, {}) {}; every answer read back from `/careful/prediction:o` and scored against the session's truth (labels, and the true transport at 5 % of its peak speed). {} trials scored{}, {} answers, {} undecodable, replay and answers in {:.0} s.{}\n",
        args.subjects,
        args.seed,
        args.trials,
        args.speed,
        if outcome.embedded {
            "embedded name server"
        } else {
            "the conf file's name server"
        },
        if args.camera {
            format!("with the camera ({} flow)", args.flow)
        } else {
            "MoCap only (no camera: `--camera` adds flow and fused answers)".to_string()
        },
        outcome.scores.trials,
        if outcome.scores.unmatched.is_empty() {
            String::new()
        } else {
            let numbers: Vec<String> = outcome
                .scores
                .unmatched
                .iter()
                .map(i32::to_string)
                .collect();
            format!(
                " (not scored: answers to protocol trials not in the session, {}: the trial a \
                 subject's last key press opens, answered `skipped` at the `reset` before the \
                 next subject)",
                numbers.join(", ")
            )
        },
        outcome.answers,
        outcome.undecodable,
        outcome.elapsed.as_secs_f64(),
        if args.label.is_empty() {
            String::new()
        } else {
            format!(" Models: {}.", args.label)
        }
    );
    md
}

fn write_report(args: &OnlineArgs, outcome: &Outcome) -> anyhow::Result<()> {
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let plot = plot(args, outcome)?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Online accuracy on unseen subjects (`careful eval online`)\n"
    );
    md.push_str(&what_was_run(args, outcome));
    let _ = writeln!(
        md,
        "For comparison: the ICSR 2021 study (arXiv 2109.00460) reads carefulness online from the iCub camera at up to **81.3 %**; the models' own leave-one-subject-out numbers are on their cards (`reports/`, and below).\n"
    );
    md.push_str(&tables(&outcome.scores));
    if let Some(name) = plot {
        let _ = writeln!(md, "\n![P(careful) and P(heavy) over time for the first trials of subject 1, with the true transport]({name})\n");
    }
    let _ = writeln!(
        md,
        "\nConfidence is max(p, 1 − p) of the task's published (calibrated) P; the partials ≥ {} / ≥ {} columns give the share of those partials that were wrong and how many there were.\n",
        CONFIDENCES[0], CONFIDENCES[1]
    );
    if !outcome.service_lines.is_empty() {
        md.push_str("The service's `status` after each subject (partials it dropped as stale or coalesced when inference fell behind the replay; their number, so the partial and early counts, depends on the machine's load at this speed; the finals do not):\n\n");
        for l in &outcome.service_lines {
            let _ = writeln!(md, "- {l}");
        }
        md.push('\n');
    }
    md.push_str("## The models (their cards)\n\n");
    md.push_str(&loso_lines(&outcome.model_lines));
    let _ = writeln!(
        md,
        "\nRun: `careful eval online --subjects {} --seed {} --trials {} --speed {}{} --models {}`.",
        args.subjects,
        args.seed,
        args.trials,
        args.speed,
        if args.camera {
            format!(" --camera --flow {}", args.flow)
        } else {
            String::new()
        },
        args.models.display()
    );
    std::fs::write(&args.out, &md).with_context(|| format!("writing {}", args.out.display()))?;
    print!("{md}");
    summary_check(&outcome.scores)
}

/// Fails when a source's trials were not all answered (every trial ends with a final or a
/// skipped answer per source in use).
fn summary_check(scores: &OnlineScores) -> anyhow::Result<()> {
    let short: Vec<String> = scores
        .sources
        .iter()
        .filter(|(s, _)| **s != AnswerSource::Fused)
        .filter_map(|(s, sc): (&AnswerSource, &SourceScores)| {
            let n = sc.early[0].trials;
            (n < scores.trials).then(|| format!("{}: {n} of {}", source_label(*s), scores.trials))
        })
        .collect();
    if !short.is_empty() {
        bail!(
            "trials without a final or skipped answer ({}): every trial must end with one per source",
            short.join(", ")
        );
    }
    Ok(())
}

//! Part 2 of `careful demo`: synthesise a short experiment, replay it through real ports into
//! the service, show its answers as they arrive, then a summary and the service's `status`.

use super::DemoArgs;
use crate::experiment::ports::ServicePort;
use crate::experiment::protocol::Protocol;
use crate::infer::Models;
use crate::pipeline::CameraParams;
use crate::segment::compare::quantile;
use crate::service::answers::{AnswerSource, Stage, Task};
use crate::service::cpus::CpuPlan;
use crate::service::engine::{Engine, ModelEngine};
use crate::service::rpc::hook as rpc_hook;
use crate::service::serve::{ServeConfig, Service};
use crate::service::wire::{self, Prediction};
use crate::session::dumper::DumpType;
use crate::session::format::SessionFile;
use crate::session::replay::{
    play, Pace, PortSink, ReplayOptions, ReplayReport, Schedule, StreamSource,
};
use crate::synth::{self, SynthConfig};
use anyhow::{bail, Context};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::port::{InputPolicy, PortOptions};
use yarp::rpc::RpcClient;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;

/// A removable scratch folder for the synthetic session.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// "careful" / "not careful" / "heavy" / "light": what an early answer says for its task.
fn early_verdict(p: &Prediction) -> &'static str {
    match p.task {
        Some(Task::Heavy) if p.p_heavy >= 0.5 => "heavy",
        Some(Task::Heavy) => "light",
        _ if p.p_careful >= 0.5 => "careful",
        _ => "not careful",
    }
}

/// Seconds from an early answer to its source's transport end (as the final says it), and the
/// fraction of the transport it came at.
fn early_timing(early: &Prediction, final_: &Prediction) -> (f64, f64) {
    let length = final_.transport_end - final_.transport_start;
    let at = early.last_sample - final_.transport_start;
    (
        final_.transport_end - early.last_sample,
        if length > 0.0 { at / length } else { f64::NAN },
    )
}

/// Per source and task with early answers: how many, how many right, and when on average.
fn early_summary(trials: &BTreeMap<i32, TrialAnswers>, truth: &SessionFile) -> Vec<String> {
    let mut lines = Vec::new();
    for source in [AnswerSource::Mocap, AnswerSource::Flow, AnswerSource::Fused] {
        for task in Task::ALL {
            let (mut n, mut right, mut after, mut before, mut fraction) = (0, 0, 0.0, 0.0, 0.0);
            let mut timed = 0;
            for (k, t) in trials {
                let Some(e) = t
                    .early
                    .iter()
                    .find(|e| e.source == source && e.task == Some(task))
                else {
                    continue;
                };
                let Some(tr) = truth.trials.get(*k as usize) else {
                    continue;
                };
                n += 1;
                let said = if task == Task::Heavy {
                    e.p_heavy
                } else {
                    e.p_careful
                } >= 0.5;
                right += usize::from(
                    said == if task == Task::Heavy {
                        tr.heavy()
                    } else {
                        tr.careful()
                    },
                );
                after += e.last_sample - e.transport_start;
                // The fused final has the sources' widest bounds; the source's own final else.
                if let Some(f) = t.finals.iter().find(|f| f.source == source) {
                    let (b, of) = early_timing(e, f);
                    before += b;
                    fraction += of;
                    timed += 1;
                }
            }
            if n == 0 {
                continue;
            }
            lines.push(format!(
                "early {} {task}: {n} of {} trials, {right}/{n} right, on average {:.0} ms after the transport's start{}",
                source_name(source),
                trials.len(),
                after / n as f64 * 1e3,
                if timed > 0 {
                    format!(
                        ", {:.0} ms before its end ({:.0} % into it)",
                        before / timed as f64 * 1e3,
                        fraction / timed as f64 * 100.0
                    )
                } else {
                    String::new()
                }
            ));
        }
    }
    lines
}

/// What the service said about one trial.
#[derive(Default)]
struct TrialAnswers {
    partials: usize,
    /// At most one per source and task.
    early: Vec<Prediction>,
    finals: Vec<Prediction>,
    skipped: Vec<Prediction>,
}

fn source_name(s: AnswerSource) -> &'static str {
    match s {
        AnswerSource::Mocap => "mocap",
        AnswerSource::Flow => "flow",
        AnswerSource::Fused => "fused",
    }
}

fn p_text(p: f64) -> String {
    if p >= 0.0 {
        format!("{p:.2}")
    } else {
        " — ".into()
    }
}

/// `✓` or `✗` for an answer against the truth (nothing without a model).
fn verdict(p: f64, truth: bool) -> &'static str {
    match (p >= 0.0, (p >= 0.5) == truth) {
        (false, _) => "",
        (true, true) => "✓",
        (true, false) => "✗",
    }
}

/// Synthesises, replays through ports into the service, shows its answers live.
pub(super) async fn live_session(
    args: &DemoArgs,
    names: &NameClient,
    cpus: Option<CpuPlan>,
) -> anyhow::Result<()> {
    let numbers = crate::experiment::parse_selection(&args.trials)
        .map_err(|e| anyhow::anyhow!("--trials {:?}: {e}", args.trials))?;
    if !(args.speed.is_finite() && args.speed > 0.0) {
        bail!("--speed {}: expected a positive number", args.speed);
    }
    let (models, loaded) = load_models(args)?;
    let t0 = Instant::now();
    let (_scratch, subject) = synthesise(&numbers, args.camera)?;
    let truth = SessionFile::read(&subject)?;
    let service = start_service(args, names, cpus, loaded, &models).await?;
    let streams = StreamSource::discover(&subject)?;
    let port_names: Vec<String> = streams
        .iter()
        .map(|s| s.info.source_port().unwrap_or("/demo/stream").to_string())
        .collect();
    println!(
        "session: {} trials of subject 1 synthesised in {:.2} s ({}); replaying at {}× through {}",
        truth.trials.len(),
        t0.elapsed().as_secs_f64(),
        if args.camera {
            "MoCap, camera and key presses"
        } else {
            "MoCap and key presses; --camera adds the camera"
        },
        args.speed,
        port_names.join(" ")
    );
    let schedule = Schedule::new(&streams, args.speed)?;
    let (watch, sink) = connect_ports(names, &port_names).await?;
    println!("the truth, then the service's answers as they arrive (✓ right, ✗ wrong):");

    let ropts = ReplayOptions {
        pace: Pace::Clock { speed: args.speed },
        ..ReplayOptions::default()
    };
    let (done_tx, done_rx) = tokio::sync::watch::channel(false);
    let player = async {
        let r = play(schedule, &streams, &sink, &ropts).await;
        let _ = done_tx.send(true);
        r
    };
    let sources_in_use = 1 + usize::from(args.camera);
    let consumer = watch_answers(&watch, done_rx, &truth, sources_in_use);
    let (played, consumed) = tokio::join!(player, consumer);
    let report = played?;
    let answers = consumed?;

    // The service's own view, over its rpc port as `yarp rpc /careful/rpc` would ask.
    let mut client = RpcClient::connect(
        names,
        &ServicePort::Rpc.name(crate::experiment::ports::DEFAULT_PREFIX),
        "/careful/demo/rpc",
        Duration::from_secs(5),
    )
    .await
    .context("connecting to the service's rpc port")?;
    let status = client.call(&Bottle::parse_text("status")).await?;
    let bye = client.call(&Bottle::parse_text("quit")).await?;
    let _ = client.close().await;
    service.wait().await;
    let dropped: u64 = sink.dropped().iter().sum::<u64>() + watch.dropped();
    sink.close(Duration::from_secs(5)).await?;
    watch.close().await?;
    summarise(
        &answers,
        &truth,
        sources_in_use,
        &report,
        dropped,
        &status,
        &bye,
    )
}

/// The models folder (`--models`, else the installed or the source tree's) and its models.
fn load_models(args: &DemoArgs) -> anyhow::Result<(PathBuf, Models)> {
    let models = crate::install::models_dir(&args.models);
    let loaded = Models::load_for(&models, args.flow).with_context(|| {
        format!(
            "loading the models in {} (the repository ships them in models/; --models DIR names another folder)",
            models.display()
        )
    })?;
    Ok((models, loaded))
}

/// Synthesises one subject doing the protocol's trials `numbers` into a scratch folder (removed
/// when dropped); the folder and the subject's session in it.
fn synthesise(numbers: &[u32], camera: bool) -> anyhow::Result<(Scratch, PathBuf)> {
    let scratch =
        Scratch(std::env::temp_dir().join(format!("careful-demo-{}", std::process::id())));
    let _ = std::fs::remove_dir_all(&scratch.0);
    let cfg = SynthConfig {
        subjects: 1,
        protocol: Protocol::standard().select(numbers),
        camera: camera.then_some(DumpType::Image),
        ..SynthConfig::standard(7)
    };
    synth::synthesize(&cfg, &scratch.0).context("synthesising the demo session")?;
    let subject = synth::subject_dir(&scratch.0, 1);
    Ok((scratch, subject))
}

/// Starts the service in-process with the loaded models and prints its ports and models.
async fn start_service(
    args: &DemoArgs,
    names: &NameClient,
    cpus: Option<CpuPlan>,
    loaded: Models,
    models: &std::path::Path,
) -> anyhow::Result<Service> {
    let engine = ModelEngine::new(loaded);
    let model_lines = engine.describe();
    let service = Service::start(
        ServeConfig {
            cpus,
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
    println!(
        "\nservice: {} with {} models from {}",
        service.port_names().join(" "),
        model_lines.len(),
        models.display()
    );
    for l in &model_lines {
        println!("  {l}");
    }
    Ok(service)
}

/// The watcher on the service's `prediction:o`, and the replay's ports connected to the
/// service's inputs.
async fn connect_ports(
    names: &NameClient,
    port_names: &[String],
) -> anyhow::Result<(InputPort, PortSink)> {
    let prefix = crate::experiment::ports::DEFAULT_PREFIX;
    let opts = PortOptions {
        reader_queue: 4096,
        input_policy: InputPolicy::Fifo { bound: 4096 },
        ..PortOptions::default()
    };
    let watch = InputPort::open("/careful/demo/watch:i", names, opts.clone()).await?;
    yarp::remote::connect(
        names,
        &ServicePort::Prediction.name(prefix),
        watch.name(),
        Some(Carrier::Tcp),
    )
    .await
    .context("connecting the watcher to the service's prediction:o")?;
    let sink = PortSink::open(port_names, names, opts).await?;
    for (port, name) in sink.ports().iter().zip(port_names) {
        let to = match name.as_str() {
            crate::experiment::ports::KEYS_PORT => ServicePort::Keys,
            crate::experiment::ports::MOCAP_PORT => ServicePort::Mocap,
            crate::experiment::ports::CAMERA_PORT => ServicePort::Camera,
            _ => continue,
        };
        yarp::remote::connect(names, port.name(), &to.name(prefix), Some(Carrier::Tcp)).await?;
    }
    sink.wait_for_readers(Duration::from_secs(5)).await;
    Ok((watch, sink))
}

/// What the watcher read: the answers per trial, their latencies, and how many did not decode.
struct Answers {
    trials: BTreeMap<i32, TrialAnswers>,
    latencies: Vec<f64>,
    bad: usize,
}

/// Reads and prints the answers until every trial has its finals after the replay ended (or
/// the service falls silent).
async fn watch_answers(
    watch: &InputPort,
    mut done_rx: tokio::sync::watch::Receiver<bool>,
    truth: &SessionFile,
    sources_in_use: usize,
) -> anyhow::Result<Answers> {
    let mut trials: BTreeMap<i32, TrialAnswers> = BTreeMap::new();
    let mut latencies = Vec::new();
    let mut bad = 0usize;
    let mut replay_done = false;
    loop {
        // After the replay, wait for the last trial's answers (a stream's end is declared
        // after a silence), not forever.
        let limit = if replay_done {
            Duration::from_secs(4)
        } else {
            Duration::from_secs(3600)
        };
        let d = tokio::select! {
            d = watch.read_timeout(limit) => d,
            _ = done_rx.changed(), if !replay_done => { replay_done = true; continue }
        };
        let Some(d) = d else { break };
        let p = match d
            .bottle()
            .map_err(anyhow::Error::from)
            .and_then(|b| Prediction::from_bottle(&b).map_err(anyhow::Error::from))
        {
            Ok(p) => p,
            Err(e) => {
                if bad == 0 {
                    tracing::warn!(
                        "an answer on prediction:o does not decode: {e}; skipped and counted \
                         (\"undecodable answers\" below); is another program writing there?"
                    );
                }
                bad += 1;
                continue;
            }
        };
        latencies.push(p.latency_ms);
        let entry = usize::try_from(p.trial)
            .ok()
            .and_then(|k| truth.trials.get(k));
        let (careful, heavy) = entry.map_or((false, false), |t| (t.careful(), t.heavy()));
        let ta = trials.entry(p.trial).or_insert_with(|| {
            match entry {
                Some(e) => println!(
                    "trial {:>2}  truth: {}, {}  (glass starts on the {:?}, shelf {:?} {})",
                    e.trial,
                    if careful { "careful" } else { "not careful" },
                    if heavy { "heavy" } else { "light" },
                    e.start,
                    e.shelf_level,
                    e.position_label,
                ),
                None => println!("trial #{} (not in the session)", p.trial),
            }
            TrialAnswers::default()
        });
        show_answer(ta, p, careful, heavy);
        if replay_done
            && trials.len() == truth.trials.len()
            && trials
                .values()
                .all(|t| t.finals.len() + t.skipped.len() >= sources_in_use)
        {
            break;
        }
    }
    Ok(Answers {
        trials,
        latencies,
        bad,
    })
}

/// Prints one answer against the trial's truth and files it with the trial's answers.
fn show_answer(ta: &mut TrialAnswers, p: Prediction, careful: bool, heavy: bool) {
    let who = source_name(p.source);
    let ps = format!(
        "P(careful) {} {:1}  P(heavy) {} {:1}",
        p_text(p.p_careful),
        verdict(p.p_careful, careful),
        p_text(p.p_heavy),
        verdict(p.p_heavy, heavy)
    );
    match p.stage {
        Stage::Partial => {
            ta.partials += 1;
            if p.frames % 8 == 0 {
                println!("   partial  {who:<5} {:>3} frames  {ps}", p.frames);
            }
        }
        Stage::Early => {
            let (task, right) = match p.task {
                Some(Task::Heavy) => ("heavy", (p.p_heavy >= 0.5) == heavy),
                _ => ("careful", (p.p_careful >= 0.5) == careful),
            };
            println!(
                "   EARLY    {who:<5} {:>3} frames  {task}: {} (confidence {:.2}, {}), {:.0} ms after the transport's start",
                p.frames,
                early_verdict(&p),
                p.confidence,
                if right { "right" } else { "WRONG" },
                (p.last_sample - p.transport_start) * 1e3
            );
            ta.early.push(p);
        }
        Stage::Final => {
            println!(
                "   final    {who:<5} {:>3} frames  {ps}  latency {:.1} ms (models {:.1} ms)",
                p.frames, p.latency_ms, p.inference_ms
            );
            for e in ta.early.iter().filter(|e| e.source == p.source) {
                let (before, of) = early_timing(e, &p);
                // The detector may declare the end a frame before the early answer's
                // newest sample: say "after" rather than a negative "before".
                println!(
                    "            the early {} answer came {:.0} ms {} the transport ended ({:.0} % into it)",
                    e.task.map_or("", Task::name),
                    before.abs() * 1e3,
                    if before < 0.0 { "after" } else { "before" },
                    of * 100.0
                );
            }
            ta.finals.push(p);
        }
        Stage::Skipped => {
            println!("   skipped  {who:<5} {}", p.reason);
            ta.skipped.push(p);
        }
    }
}

/// Prints the summary (accuracy of the finals per source and task, early answers, latency,
/// bounds, the replay, the service's `status`); fails when a trial lacks its finals or an
/// answer did not decode.
fn summarise(
    answers: &Answers,
    truth: &SessionFile,
    sources_in_use: usize,
    report: &ReplayReport,
    dropped: u64,
    status: &Bottle,
    bye: &Bottle,
) -> anyhow::Result<()> {
    let Answers {
        trials,
        latencies,
        bad,
    } = answers;
    println!("\nsummary over {} trials:", truth.trials.len());
    let (missing, bound_errors) = missing_and_bound_errors(trials, truth, sources_in_use);
    for line in final_accuracy(trials, truth) {
        println!("  {line}");
    }
    let partials: usize = trials.values().map(|t| t.partials).sum();
    let early_count: usize = trials.values().map(|t| t.early.len()).sum();
    println!(
        "  answers: {} partial, {} early{}, {} final, {} skipped",
        partials,
        early_count,
        if early_count == 0 {
            // An early answer needs its card's thresholds; a weight model near chance has none.
            " (no partial passed its model card's early threshold)"
        } else {
            ""
        },
        trials.values().map(|t| t.finals.len()).sum::<usize>(),
        trials.values().map(|t| t.skipped.len()).sum::<usize>(),
    );
    for line in early_summary(trials, truth) {
        println!("  {line}");
    }
    let mut latencies = latencies.clone();
    latencies.sort_by(f64::total_cmp);
    println!(
        "  latency (input arrival to answer sent): p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms",
        quantile(&latencies, 0.5),
        quantile(&latencies, 0.95),
        latencies.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "  live segmentation (MoCap finals against the synthetic truth): worst bound error {}",
        bound_errors
            .iter()
            .copied()
            .reduce(f64::max)
            .map_or("—".into(), |e| format!("{:.0} ms", e * 1e3)),
    );
    println!(
        "  replay: {} messages in {:.2} s, lateness max {:.1} ms; dropped {dropped}; undecodable answers {bad}",
        report.total(),
        report.elapsed.as_secs_f64(),
        report.max_late.as_secs_f64() * 1e3
    );
    println!("the service's `status`, over its rpc port:");
    for line in status.iter() {
        match line {
            Value::String(s) => println!("  {s}"),
            Value::Vocab(_) => {}
            other => println!("  {other}"),
        }
    }
    println!("`quit` over rpc: {}", bye.to_text());
    if !missing.is_empty() {
        bail!(
            "the service gave no final or skipped answer for trial(s) {missing:?}: a trial must end with one per source"
        );
    }
    if *bad > 0 {
        bail!("{bad} answers on prediction:o did not decode");
    }
    Ok(())
}

/// The trials without a final (or skipped) answer per source in use, and the MoCap finals'
/// bound errors against the synthetic truth, s.
fn missing_and_bound_errors(
    trials: &BTreeMap<i32, TrialAnswers>,
    truth: &SessionFile,
    sources_in_use: usize,
) -> (Vec<u32>, Vec<f64>) {
    let mut missing = Vec::new();
    let mut bound_errors = Vec::new();
    for (k, e) in truth.trials.iter().enumerate() {
        let got = trials.get(&(k as i32));
        let n = got.map_or(0, |t| {
            t.finals
                .iter()
                .filter(|f| f.source != AnswerSource::Fused)
                .count()
                + t.skipped.len()
        });
        if n < sources_in_use {
            missing.push(e.trial);
        }
        if let (Some(tr), Some(t)) = (e.truth, got) {
            for f in t.finals.iter().filter(|f| f.source == AnswerSource::Mocap) {
                bound_errors.push(
                    (f.transport_start - tr.transport_start_5pc)
                        .abs()
                        .max((f.transport_end - tr.transport_end_5pc).abs()),
                );
            }
        }
    }
    (missing, bound_errors)
}

/// Per source with finals: how many, and how many right per task against the truth.
fn final_accuracy(trials: &BTreeMap<i32, TrialAnswers>, truth: &SessionFile) -> Vec<String> {
    let mut lines = Vec::new();
    for source in [AnswerSource::Mocap, AnswerSource::Flow, AnswerSource::Fused] {
        let finals: Vec<(&Prediction, bool, bool)> = trials
            .iter()
            .flat_map(|(k, t)| {
                let tr = truth.trials.get(*k as usize);
                t.finals
                    .iter()
                    .filter(move |f| f.source == source)
                    .filter_map(move |f| tr.map(|tr| (f, tr.careful(), tr.heavy())))
            })
            .collect();
        if finals.is_empty() {
            continue;
        }
        let right = |get: fn(&Prediction) -> f64, truth: fn(&(&Prediction, bool, bool)) -> bool| {
            let known: Vec<_> = finals.iter().filter(|f| get(f.0) >= 0.0).collect();
            let ok = known
                .iter()
                .filter(|f| (get(f.0) >= 0.5) == truth(f))
                .count();
            if known.is_empty() {
                "no model".to_string()
            } else {
                format!("{ok}/{} right", known.len())
            }
        };
        lines.push(format!(
            "{:<5} finals {:>2}: careful {}, heavy {}",
            source_name(source),
            finals.len(),
            right(|p| p.p_careful, |f| f.1),
            right(|p| p.p_heavy, |f| f.2),
        ));
    }
    lines
}

//! `careful replay SESSION`: plays a recorded session onto YARP ports with the original envelopes
//! and timing (`--speed`, `--as-fast-as-possible`), port names remappable (`--map`, `--prefix`).

use super::yarp_io::NameServerArg;
use crate::session::replay::{
    count_messages, play, Pace, PortMap, PortSink, ReplayError, ReplayOptions, ReplayReport,
    Schedule, StreamSource,
};
use anyhow::{bail, Context};
use clap::Args;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use yarp::port::PortOptions;
use yarp_proto::carrier::Carrier;

/// `careful replay` arguments.
#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A session folder (dumper sub-folders + session.toml) or a single dumper folder.
    pub session: PathBuf,
    /// Speed factor (2 = twice as fast as recorded).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Ignore the timing: send as fast as the readers take the messages.
    #[arg(long, conflicts_with = "speed")]
    pub as_fast_as_possible: bool,
    /// Replay a stream under another name: `OLD=NEW`, OLD a port name or a folder (repeatable).
    #[arg(long = "map", value_name = "OLD=NEW")]
    pub map: Vec<String>,
    /// Prepended to every port name (`--prefix /replay`: `/cam` is replayed as `/replay/cam`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Connect a replay port to a reader before starting: `PORT=READER` (PORT after --map and
    /// --prefix; repeatable).
    #[arg(long = "connect", value_name = "PORT=READER")]
    pub connect: Vec<String>,
    /// Before starting, wait up to this many seconds for every port to have a reader.
    #[arg(long, default_value_t = 0.0, value_name = "SECONDS")]
    pub wait: f64,
    /// The last milliseconds before each send are spent yielding instead of sleeping (the timer
    /// is only millisecond-accurate); 0 sleeps only and saves CPU at the cost of ~1 ms lateness.
    #[arg(long, default_value_t = 1.5, value_name = "MS")]
    pub spin_ms: f64,
    /// Messages queued per reader before the oldest is dropped (paced mode only; the
    /// as-fast-as-possible mode waits instead).
    #[arg(long, default_value_t = 64)]
    pub reader_queue: usize,
    /// Where the name server is.
    #[command(flatten)]
    pub names: NameServerArg,
}

/// Runs `careful replay`.
pub fn run(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(replay(args))
}

async fn replay(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    if !(args.wait.is_finite() && args.wait >= 0.0) {
        bail!("--wait {}: expected a number of seconds", args.wait);
    }
    if !(args.spin_ms.is_finite() && (0.0..=1000.0).contains(&args.spin_ms)) {
        bail!(
            "--spin-ms {}: expected 0 to 1000 milliseconds",
            args.spin_ms
        );
    }
    let streams = StreamSource::discover(&args.session)?;
    let map = PortMap::parse(&args.map, args.prefix.clone())?;
    let names = map.names_for(&streams)?;
    let pace = if args.as_fast_as_possible {
        Pace::Readers
    } else {
        Pace::Clock { speed: args.speed }
    };
    let schedule = Schedule::new(
        &streams,
        if args.as_fast_as_possible {
            1.0
        } else {
            args.speed
        },
    )?;
    let client = args.names.client()?;
    let opts = PortOptions {
        reader_queue: args.reader_queue.max(2),
        ..PortOptions::default()
    };
    let sink = PortSink::open(&names, &client, opts).await?;
    for (s, n) in streams.iter().zip(&names) {
        eprintln!("{} ({}) -> {n}", s.folder, s.info.kind.info_name());
    }
    connect_readers(&args.connect, &names, &sink).await?;
    if args.wait > 0.0
        && !sink
            .wait_for_readers(Duration::from_secs_f64(args.wait))
            .await
    {
        eprintln!(
            "careful replay: not every port has a reader after {}s; starting anyway (what is \
             sent before a reader connects is not seen by it; raise --wait or connect them first)",
            args.wait
        );
    }
    let progress = progress_bar(&streams)?;
    let ropts = ReplayOptions {
        pace,
        spin: Duration::from_secs_f64(args.spin_ms / 1e3),
        progress: progress.clone(),
        ..ReplayOptions::default()
    };
    let result = tokio::select! {
        r = play(schedule, &streams, &sink, &ropts) => Some(r),
        _ = tokio::signal::ctrl_c() => None,
    };
    progress.finish_and_clear();
    let dropped = sink.dropped();
    sink.close(Duration::from_secs(5)).await?;
    outcome(result, &names, &dropped)
}

/// Says what was dropped and how the replay went; the exit code.
fn outcome(
    result: Option<Result<ReplayReport, ReplayError>>,
    names: &[String],
    dropped: &[u64],
) -> anyhow::Result<ExitCode> {
    for (n, &d) in names.iter().zip(dropped) {
        if d > 0 {
            eprintln!(
                "careful replay: {n}: {d} messages dropped for slow readers (not seen by them); \
                 --as-fast-as-possible waits for readers, a larger --reader-queue absorbs bursts"
            );
        }
    }
    match result {
        None => {
            eprintln!("careful replay: interrupted");
            Ok(ExitCode::from(130))
        }
        Some(r) => {
            let report = r?;
            let n = report.total();
            let mean = if n > 0 {
                report.total_late.as_secs_f64() / n as f64
            } else {
                0.0
            };
            eprintln!(
                "careful replay: {n} messages in {:.3}s; lateness mean {:.3} ms, max {:.3} ms",
                report.elapsed.as_secs_f64(),
                mean * 1e3,
                report.max_late.as_secs_f64() * 1e3
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Connects each `--connect PORT=READER`: the replay port `PORT` to the reader `READER`.
async fn connect_readers(
    connect: &[String],
    names: &[String],
    sink: &PortSink,
) -> anyhow::Result<()> {
    for c in connect {
        let (out, reader) = c
            .split_once('=')
            .with_context(|| format!("--connect {c:?}: expected PORT=READER"))?;
        let i = names.iter().position(|n| n == out).with_context(|| {
            format!(
                "--connect {c:?}: no replay port {out} (ports: {})",
                names.join(" ")
            )
        })?;
        sink.ports()[i]
            .connect(reader, Carrier::Tcp)
            .await
            .with_context(|| format!("--connect {c:?}"))?;
    }
    Ok(())
}

/// A progress bar on a terminal (hidden otherwise).
fn progress_bar(streams: &[StreamSource]) -> anyhow::Result<indicatif::ProgressBar> {
    if !std::io::stdout().is_terminal() {
        return Ok(indicatif::ProgressBar::hidden());
    }
    // The total comes from counting data.log lines, which takes a while for big sessions:
    // done on the side while the replay starts.
    let pb = indicatif::ProgressBar::new(0);
    let (counted, bar) = (streams.to_vec(), pb.clone());
    std::thread::spawn(move || bar.set_length(count_messages(&counted)));
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} messages ({per_sec}, eta {eta})",
        )
        .context("progress template")?,
    );
    Ok(pb)
}

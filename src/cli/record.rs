//! `careful record --ports /a /b --out DIR`: records YARP ports into a session folder in
//! `yarpdatadumper`'s layout until Ctrl-C (or `--duration`), flushing everything on the way out;
//! killed instead, it loses at most the last `--flush-every` seconds (0.5).

use super::yarp_io::NameServerArg;
use crate::session::dumper::DumpType;
use crate::session::record::{RecordOptions, RecordReport, Recorder};
use anyhow::bail;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use yarp_proto::carrier::Carrier;

/// `careful record` arguments.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// The ports to record.
    #[arg(long, num_args = 1.., required = true, value_name = "PORT")]
    pub ports: Vec<String>,
    /// The session folder to write (one sub-folder per port).
    #[arg(long)]
    pub out: PathBuf,
    /// Our input ports are named PREFIX + PORT.
    #[arg(long, default_value = "/careful/record")]
    pub prefix: String,
    /// Carrier of the connections (tcp, fast_tcp, text, text_ack, udp).
    #[arg(long, default_value = "tcp")]
    pub carrier: String,
    /// What to store: auto (from the first message), bottle, image, image_png, image_jpg.
    #[arg(long = "type", default_value = "auto")]
    pub kind: String,
    /// Stamps to write: tx+rx (default), tx, or rx (yarpdatadumper's default).
    #[arg(long, default_value = "tx+rx")]
    pub stamps: String,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Messages each input port holds before its senders are held back.
    #[arg(long, default_value_t = 256)]
    pub input_queue: usize,
    /// Messages queued for the disk writer before the ports wait.
    #[arg(long, default_value_t = 1024)]
    pub writer_queue: usize,
    /// Longest time a received message stays in memory before it goes to the file system: what
    /// a crash (`kill -9`, power loss aside) can lose. Sparse streams (key presses) are flushed
    /// message by message regardless.
    #[arg(long, default_value_t = 0.5, value_name = "SECONDS")]
    pub flush_every: f64,
    /// Where the name server is.
    #[command(flatten)]
    pub names: NameServerArg,
}

/// Runs `careful record`.
pub fn run(args: RecordArgs) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(record(args))
}

fn parse_kind(s: &str) -> anyhow::Result<Option<DumpType>> {
    Ok(Some(match s {
        "auto" => return Ok(None),
        "bottle" => DumpType::Bottle,
        "image" => DumpType::Image,
        "image_png" => DumpType::ImagePng,
        "image_jpg" => DumpType::ImageJpg,
        other => bail!("--type {other:?}: expected auto, bottle, image, image_png or image_jpg"),
    }))
}

async fn record(args: RecordArgs) -> anyhow::Result<ExitCode> {
    let (tx_time, rx_time) = match args.stamps.as_str() {
        "tx+rx" => (true, true),
        "tx" => (true, false),
        "rx" => (false, false),
        other => bail!("--stamps {other:?}: expected tx+rx, tx or rx"),
    };
    let carrier = match Carrier::from_name(&args.carrier) {
        Some(c) if c.is_supported() => c,
        _ => bail!(
            "--carrier {:?}: expected tcp, fast_tcp, text, text_ack or udp",
            args.carrier
        ),
    };
    let duration = match args.duration {
        None => None,
        Some(d) if d.is_finite() && d > 0.0 => Some(Duration::from_secs_f64(d)),
        Some(d) => bail!("--duration {d}: expected a positive number of seconds"),
    };
    if !(args.flush_every.is_finite() && args.flush_every > 0.0 && args.flush_every <= 3600.0) {
        bail!(
            "--flush-every {}: expected a number of seconds above 0 (at most 3600)",
            args.flush_every
        );
    }
    let mut opts = RecordOptions::new(args.out.clone(), args.ports.clone());
    opts.flush_interval = Duration::from_secs_f64(args.flush_every);
    opts.prefix = args.prefix;
    opts.carrier = carrier;
    opts.kind = parse_kind(&args.kind)?;
    opts.tx_time = tx_time;
    opts.rx_time = rx_time;
    opts.input_bound = args.input_queue;
    opts.writer_queue = args.writer_queue;
    let client = args.names.client()?;
    let recorder = Recorder::start(&client, opts).await?;
    eprintln!(
        "careful record: recording {} into {} (Ctrl-C to stop)",
        args.ports.join(" "),
        args.out.display()
    );
    match duration {
        Some(d) => tokio::select! {
            _ = tokio::time::sleep(d) => {}
            _ = tokio::signal::ctrl_c() => {}
        },
        None => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
    let report = recorder.stop().await?;
    print_report(&report);
    if let Some(e) = report.error {
        eprintln!("careful record: {e}");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// What each stream wrote, and whether the writer fell behind.
fn print_report(report: &RecordReport) {
    for s in &report.streams {
        eprintln!(
            "{} -> {}: {} messages{}{}",
            s.source,
            s.dir.display(),
            s.written,
            if s.undecodable > 0 {
                format!(", {} undecodable", s.undecodable)
            } else {
                String::new()
            },
            if s.lost > 0 {
                format!(", {} LOST", s.lost)
            } else {
                String::new()
            },
        );
    }
    if report.behind > 0 {
        eprintln!(
            "careful record: the writer fell behind {} times (up to {} messages queued); senders \
             were held back, nothing was lost (a faster disk or a larger --writer-queue avoids it)",
            report.behind, report.max_queued
        );
    }
}

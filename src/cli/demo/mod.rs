//! `careful demo`: the product on its embedded defaults, no robot and no outside server needed.
//!
//! 1. The wire check ([`wire_check`]): it finds a YARP name server (the conf file's, if one
//!    answers) or starts the embedded one on loopback, opens a writer and a reader port,
//!    connects them with the same admin dialogue `yarp connect` uses, and sends Bottles with
//!    envelopes and 320×240 images across, printing what crossed and how fast.
//! 2. The live demo ([`live`]): it starts the service (`careful serve`'s
//!    [`Service`](crate::service::serve::Service), in-process, with the shipped models),
//!    synthesises a short experiment (one subject, a few trials of the real protocol), replays it
//!    through real ports onto `/careful/mocap:i`, `/careful/keys:i` (and, with `--camera`,
//!    `/careful/camera:i`) with its original envelopes, and prints, per trial, the truth and the
//!    answers read back from `/careful/prediction:o` as they arrive: partials as they firm up,
//!    each early answer (its task, and how long after the transport's start it came) and, at that
//!    source's final, how long before the transport's end it came; the finals with their
//!    latency; then a summary (early answers per source and task, their precision and timing),
//!    the service's `status` over its rpc port, and `quit`. It fails when a trial ends without a
//!    final or skipped answer.

mod live;
mod wire_check;

use crate::flow::FlowMethod;
use crate::segment::compare::quantile;
use crate::service::cpus::{self, CameraCpus, CpuPlan};
use anyhow::{bail, Context};
use clap::Args;
use std::path::PathBuf;
use std::time::{Duration, SystemTime};
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp_proto::carrier::Carrier;

/// Options of `careful demo`.
#[derive(Args, Debug, Clone)]
pub struct DemoArgs {
    /// Bottles (60 float64, like one MoCap frame of 15 markers) to send.
    #[arg(long, default_value_t = 5000)]
    pub bottles: usize,
    /// 320×240 rgb images to send.
    #[arg(long, default_value_t = 200)]
    pub images: usize,
    /// Carrier between the demo's writer and reader (tcp, fast_tcp, text, text_ack, udp).
    #[arg(long, default_value = "tcp")]
    pub carrier: String,
    /// Always start the embedded name server, even if the YARP conf file names a live one.
    #[arg(long)]
    pub embedded: bool,
    /// Trials of the protocol to synthesise and segment live (e.g. `17-22`; none: skip).
    #[arg(long, default_value = "17-22")]
    pub trials: String,
    /// Replay speed of the synthetic session (1 = real time).
    #[arg(long, default_value_t = 4.0)]
    pub speed: f64,
    /// Folder of ONNX models with their cards (default: models/ here, else the installed or
    /// the source tree's: see `careful serve --help`).
    #[arg(long, default_value = "models", value_name = "DIR")]
    pub models: PathBuf,
    /// Also synthesise and replay the camera, for flow and fused answers (Farneback's optical flow
    /// costs milliseconds a frame, docs/design.md "Method": keep --speed at 2 or less on a small
    /// machine).
    #[arg(long)]
    pub camera: bool,
    /// The optical flow of the camera path: `farneback` (the paper's) or `dis` (about ten times
    /// cheaper; its own flow models, see `careful serve --help`).
    #[arg(long, default_value = "farneback", value_parser = FlowMethod::parse, value_name = "farneback|dis")]
    pub flow: FlowMethod,
}

/// Runs the demo.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let carrier = match Carrier::from_name(&args.carrier) {
        Some(c) if c.is_supported() => c,
        _ => bail!(
            "carrier {:?} is not supported (use tcp, fast_tcp, text, text_ack or udp)",
            args.carrier
        ),
    };
    // With the camera, as `careful serve --camera-cpus auto`: Farneback's flow on CPUs of its
    // own, the rest (this runtime included, so before it starts) on the others.
    let cpus = if args.camera {
        let plan = cpus::plan(
            &cpus::for_flow(&CameraCpus::Auto, args.flow),
            &cpus::available()?,
        )?;
        if let Some(p) = &plan {
            cpus::pin_current_thread(&p.rest)?;
        }
        plan
    } else {
        None
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(demo(args, carrier, cpus))
}

/// A name server to use: a live one from the conf file, else our embedded one.
pub(crate) async fn name_server(
    embedded_only: bool,
) -> anyhow::Result<(NameClient, Option<NameServerHandle>)> {
    if !embedded_only {
        if let Ok(client) = NameClient::locate() {
            let client = client.with_timeouts(Duration::from_millis(500), Duration::from_secs(2));
            if let Ok(Some(_)) = client.query("/root").await {
                println!("name server: {} ({})", client.addr(), client.origin());
                return Ok((client, None));
            }
        }
    }
    let server = NameServer::bind("127.0.0.1:0")
        .await
        .context("starting the embedded name server on 127.0.0.1")?;
    let addr = server.local_addr();
    println!("name server: embedded, at {addr} (no live YARP name server found, or --embedded)");
    Ok((
        NameClient::new(addr.ip().to_string(), addr.port()),
        Some(server),
    ))
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Latency p50 and p99 in microseconds from one-way delays in seconds.
fn percentiles_us(mut d: Vec<f64>) -> (f64, f64) {
    d.sort_by(f64::total_cmp);
    (quantile(&d, 0.5) * 1e6, quantile(&d, 0.99) * 1e6)
}

async fn demo(args: &DemoArgs, carrier: Carrier, cpus: Option<CpuPlan>) -> anyhow::Result<()> {
    let (names, server) = name_server(args.embedded).await?;
    wire_check::check(args, &names, carrier).await?;
    if !args.trials.trim().is_empty() && args.trials != "none" {
        live::live_session(args, &names, cpus).await?;
    }
    if let Some(s) = server {
        s.shutdown().await;
    }
    Ok(())
}

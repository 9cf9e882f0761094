//! The service's tokio shell: ports in, answers out, while the person is still moving.
//!
//! ```text
//! keys:i ──► keys task ──┬──────────────► MoCap task (AlignedPath<MocapPath>) ──┐
//!                        └──► camera thread (AlignedPath<CameraPath>, Farneback) ─┤ PathEvents
//! mocap:i ─────────────────► MoCap task                                         ▼
//! camera:i ────────────────► camera thread      answer thread (service::answers + the models)
//!                              │    ▲ newest answers (watch)                   │
//!        debug/image:o ◄───────┘    └──────────────────────────────────────────┤
//!   (only while read)                                                          │
//! rpc ◄──► RPC handler (status, reset, models, quit, …) ── control ──► ────────┘──► prediction:o
//!
//!            every key press, frame and image is first judged by the one run watch
//!            (service::runs, align::runs); `reset` goes to it too
//! ```
//!
//! - Before any port is registered, the name server is asked who holds the service's names; a
//!   holder that still answers makes the service refuse to start, unless `take_over`
//!   ([`super::names`]).
//! - The run watch says for each item whether it belongs to the current run (re-timed when its
//!   stream's clock changed alone), is held while it decides, or is behind the run and not used.
//!   When a new run begins (the input went back in time, or `reset`) each path starts over at its
//!   next item or on the watch's signal: its trial under way is answered skipped, its trials count
//!   from 0, and the answer stage keeps the runs apart.
//! - The answer stage and the models share one thread: an answer's event crosses one thread
//!   boundary to get there and its Bottle one more to the port's writer, nothing else. Every
//!   waiting event is taken before the next model call, and only the newest partial request of a
//!   trial and source is run (older ones are superseded); finals are never dropped. A slow model
//!   delays answers; the paths keep taking frames, their events queue.
//! - The LSTM's partial answers feed only the frames since the previous one, from the state that
//!   call left (`infer::Model::predict_partial`), so a partial costs the same at any length.
//! - The camera path (≈ 14 ms of Farneback per 320×240 frame) runs on its own thread, so the
//!   MoCap path never waits for it. Its input port keeps the newest image when the thread is
//!   behind (counted: at ten times the nominal rate the flow cannot keep up on one core); MoCap
//!   frames and key presses are kept in order with back-pressure (every one of them counts).
//! - Each item placed in the run gives its stream's clock a sample ([`super::clocks`]): offsets
//!   are estimated, shown in `status` and warned about once per change; under
//!   `--align-clock auto` an offset stream is corrected and an unsynchronised one aligned by
//!   arrival.
//! - Messages that do not decode are counted and logged once per sender, and skipped.
//! - Every few seconds the name server is asked for the service's ports; when one is missing (the
//!   server restarted, or a service that took the names over stopped) they are registered again at
//!   their addresses; when another port holds one now, that is logged once.
//! - The answer thread also writes `scope:o` (for yarpscope): a row per feature frame, assembled
//!   by [`super::scope`] from the events and the answers in the order that thread sees them, and
//!   only while a reader is connected.
//! - The camera thread also writes `debug/image:o` (for yarpview): each image the flow took,
//!   brought to the flow's size and annotated by [`super::debug_view`] with the camera path's
//!   events and the newest answers, which the answer thread hands on in a `watch` (one way:
//!   answers → camera thread). Only while a reader is connected: otherwise no image is kept
//!   or drawn. It keeps the input image's envelope.
//! - Answers carry the envelope of the newest input they used (its stamp time; the count is the
//!   output's own), as YARP modules copy their input's envelope.

use super::answers::{coalesce, Answer, Answers, InferRequest, InferResult};
use super::clocks::{ClockParams, Clocks};
use super::cpus::{list_text, pin_current_thread, CpuPlan};
use super::engine::Engine;
use super::rpc::{Control, RpcHook};
use super::runs::{Runs, CAMERA, KEYS, MOCAP};
pub use super::status::{KeyStatus, RunStatus, Status, StreamStatus};
use super::wire::Encoder;
use crate::align::runs::{RunState, Verdict};
use crate::experiment::ports::ServicePort;
use crate::mocap::MarkerFrame;
use crate::pipeline::camera_match::Mismatch;
use crate::pipeline::{
    aligned::Path, AlignParams, AlignedPath, CameraParams, CameraPath, MocapParams, MocapPath,
    PathEvent, Source,
};
use std::collections::{HashSet, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};
use tokio::sync::mpsc;
use yarp::input::InputPort;
use yarp::message::Delivery;
use yarp::nameclient::NameClient;
use yarp::output::OutputPort;
use yarp::port::{InputPolicy, PortOptions};
use yarp::remote::PortError;
use yarp::warnings::{Verdict as WarnVerdict, WarnLimiter};
use yarp_proto::stamp::Stamp;

/// How the service runs.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Port prefix (`--name`), e.g. `/careful`.
    pub prefix: String,
    /// The aligners' bounds.
    pub align: AlignParams,
    /// The MoCap path.
    pub mocap: MocapParams,
    /// The camera path.
    pub camera: CameraParams,
    /// The protocol trial number of the first key press (`None`: unknown).
    pub first_trial: Option<u32>,
    /// MoCap frames held unread before their writer waits (back-pressure).
    pub mocap_queue: usize,
    /// How often the name server is asked whether the ports are still registered.
    pub check_registration: Duration,
    /// CPUs for the camera thread and for the answer thread (`None`: not pinned). The port tasks
    /// run where the caller's runtime runs: `careful serve` pins its runtime to `rest`.
    pub cpus: Option<CpuPlan>,
    /// Register the port names even when ports that still answer hold them (`--take-over`).
    pub take_over: bool,
    /// The streams' clocks: estimated always, corrected under `--align-clock auto`.
    pub clock: ClockParams,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            prefix: crate::experiment::ports::DEFAULT_PREFIX.to_string(),
            align: AlignParams::default(),
            mocap: MocapParams::default(),
            camera: CameraParams::default(),
            first_trial: None,
            mocap_queue: 4096,
            check_registration: Duration::from_secs(2),
            cpus: None,
            take_over: false,
            clock: ClockParams::default(),
        }
    }
}

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A port could not be opened or registered.
    #[error("port {name}: {source}")]
    Port {
        /// The port.
        name: String,
        /// What failed.
        source: PortError,
    },
    /// The pipeline refused its parameters.
    #[error(transparent)]
    Setup(#[from] crate::pipeline::SetupError),
    /// The run watch refused its bounds.
    #[error("--align-jump-s / --align-decide-s: {0}")]
    Runs(#[from] crate::align::runs::RunConfigError),
    /// The clock watch refused its bounds.
    #[error("--align-clock-bound-ms: {0}")]
    Clocks(#[from] crate::align::clock::ClockConfigError),
    /// A thread could not be started.
    #[error("starting the {0} thread: {1}")]
    Thread(&'static str, std::io::Error),
    /// A port name is held by a port that still answers (another service under this name).
    #[error(
        "{name} is held by a running port at {holder} ({held} of the service's {} names are; \
         another `careful serve --name {prefix}`?). Choose another name with --name (e.g. \
         --name {prefix}2), stop that service, or give --take-over to register over it",
        ServicePort::ALL.len()
    )]
    NameTaken {
        /// The first name held.
        name: String,
        /// Where its holder listens.
        holder: SocketAddr,
        /// How many of the names are held.
        held: usize,
        /// The prefix asked for.
        prefix: String,
    },
}

/// A running service.
pub struct Service {
    /// Shared numbers (what `status` reads).
    pub status: Arc<Mutex<Status>>,
    control: mpsc::UnboundedSender<Control>,
    done: Option<tokio::task::JoinHandle<()>>,
    /// Straight to the answer thread, for [`Service::stop`]: the runtime may be gone by then.
    quit: std::sync::mpsc::Sender<AnswerInput>,
    camera_stop: Arc<std::sync::atomic::AtomicBool>,
    names: Vec<String>,
}

/// A service dropped without [`Service::wait`] (its owner returned early or panicked) still
/// stops: the answer thread ends on a `Quit` sent to it directly and the camera thread on its
/// stop flag, so neither waits forever for input that will not come, and a runtime shutting
/// down around the service does not hang on them.
impl Drop for Service {
    fn drop(&mut self) {
        self.stop();
        self.camera_stop
            .store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn secs(t: SystemTime) -> f64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What the camera thread has said about `(recv bayer)` connections, so each thing once.
#[derive(Default)]
struct BayerTold {
    substituted: bool,
    refused: bool,
}

/// Demosaics a frame from a `(recv bayer)` connection (the mosaic is no image the flow can
/// read); says once when a method is done bilinear, and once when frames are refused.
fn debayer(
    img: &yarp_proto::image::Image,
    how: &yarp_proto::mcast::Debayer,
    port: &str,
    sender: &str,
    told: &mut BayerTold,
) -> Result<yarp_proto::image::Image, ()> {
    match crate::flow::bayer::demosaic(img, how) {
        Ok(m) => {
            if let Some(asked) = m.substituted.filter(|_| !told.substituted) {
                told.substituted = true;
                tracing::warn!(
                    "{port}: {sender} asks for (method {}); OpenCV has no such demosaicing, so \
                     its frames are demosaiced bilinear",
                    asked.name()
                );
            }
            Ok(m.image)
        }
        Err(e) => {
            if !told.refused {
                told.refused = true;
                tracing::warn!(
                    "{port}: frames from {sender} skipped (counted undecodable in `status`): {e}; \
                     connect without +recv.bayer if the camera already sends rgb"
                );
            }
            Err(())
        }
    }
}

/// Logs an undecodable message once per sender: the ports' [`WarnLimiter`], keyed by the
/// sender's port name, once each (bounded memory).
struct OncePerPeer(WarnLimiter<String>);

impl Default for OncePerPeer {
    fn default() -> Self {
        OncePerPeer(WarnLimiter::once_each(1024))
    }
}

impl OncePerPeer {
    fn warn(&mut self, port: &str, sender: &str, what: &str) {
        let verdict = self
            .0
            .check(sender.to_string(), "undecodable", Instant::now());
        if matches!(verdict, WarnVerdict::Log { .. }) {
            tracing::warn!(
                "{port}: a message from {sender} is not {what}; skipping such messages \
                 (counted in `status`); check that {sender} sends the format docs/design.md \
                 \"Ports and messages\" describes"
            );
        }
    }
}

impl Service {
    /// The names of the service's ports.
    pub fn port_names(&self) -> &[String] {
        &self.names
    }

    /// Asks the service to stop (as the RPC `quit` does), straight to the answer thread, so it
    /// works whether or not the runtime still runs.
    pub fn stop(&self) {
        let _ = self.quit.send(AnswerInput::Control(Control::Quit));
    }

    /// The sender of control commands (for the RPC handler and signal handlers).
    pub fn control(&self) -> mpsc::UnboundedSender<Control> {
        self.control.clone()
    }

    /// Waits until the service has stopped and closed its ports.
    pub async fn wait(mut self) {
        if let Some(done) = self.done.take() {
            let _ = done.await;
        }
    }

    /// Opens the ports and starts the tasks and threads; returns at once. Unless
    /// [`ServeConfig::take_over`], refuses first when a port name is held by a port that still
    /// answers ([`super::names`]).
    pub async fn start(
        config: ServeConfig,
        names: NameClient,
        engine: Box<dyn Engine>,
        encode: Encoder,
        rpc: Option<RpcHook>,
    ) -> Result<Service, ServeError> {
        let models = engine.describe();
        let Opened {
            ports,
            status,
            runs,
            clock_warnings,
            control: (control_tx, control_rx),
            rpc_port,
        } = Opened::open(&config, &names, models, rpc).await?;
        let Ports {
            keys: keys_in,
            mocap: mocap_in,
            camera: camera_in,
            out,
            scope,
            debug,
        } = ports;

        // Events of both paths and `quit`, in arrival order, to the answer thread; `reset` to
        // the run watch, which the paths follow.
        let (events_tx, events_rx) = std::sync::mpsc::channel::<AnswerInput>();
        let control_forward =
            tokio::spawn(forward_control(control_rx, events_tx.clone(), runs.clone()));

        let keys_in = Arc::new(keys_in);
        let (keys_task, [mkey_rx, ckey_rx]) = spawn_keys(&keys_in, &status, &runs);

        // The MoCap path.
        let mocap_in = Arc::new(mocap_in);
        let mocap = MocapInputs {
            port: mocap_in.clone(),
            keys: mkey_rx,
            runs: runs.clone(),
        };
        let mocap_task = spawn_mocap(&config, mocap, events_tx.clone(), status.clone())?;

        // The camera path, on a thread of its own.
        let camera_in = Arc::new(camera_in);
        let debug = Arc::new(debug);
        let (board_tx, board_rx) = tokio::sync::watch::channel(super::debug_view::Board::default());
        let camera_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        // The flow models' camera, unless the configuration names one.
        let mut config = config;
        config.camera.camera = config.camera.camera.or(engine.camera());
        let camera_thread = spawn_camera(
            &config,
            CameraInputs {
                port: camera_in.clone(),
                keys: ckey_rx,
                runs: runs.clone(),
            },
            DebugOut::new(debug.clone(), board_rx, &config),
            events_tx.clone(),
            status.clone(),
            camera_stop.clone(),
        )?;
        let quit = events_tx.clone();
        drop(events_tx);

        // Answers and the models, on a thread of their own: events in, predictions out.
        let out = Arc::new(out);
        let scope = Arc::new(scope);
        let answers_thread = spawn_answers(
            &config,
            engine,
            Publisher::new(
                [out.clone(), scope.clone()],
                status.clone(),
                encode,
                config.first_trial,
                board_tx,
            ),
            events_rx,
            status.clone(),
        )?;

        let (watchdog, names_list) = spawn_watchdog(
            &names,
            [&keys_in, &mocap_in, &camera_in],
            [&out, &scope, &debug],
            rpc_port.as_ref(),
            config.check_registration,
        );

        let done = tokio::spawn(
            Running {
                answers_thread,
                camera_thread,
                camera_stop: camera_stop.clone(),
                tasks: vec![
                    control_forward,
                    watchdog,
                    keys_task,
                    mocap_task,
                    clock_warnings,
                ],
                out,
                scope,
                debug,
                keys_in,
                mocap_in,
                camera_in,
                rpc_port,
            }
            .close_when_stopped(),
        );
        Ok(Service {
            status,
            control: control_tx,
            done: Some(done),
            quit,
            camera_stop,
            names: names_list,
        })
    }
}

/// What [`Service::start`] opens before anything runs: the ports, `status`, the run watch
/// (with the clocks, whose warnings `clock_warnings` logs), the control channel and the RPC
/// port.
struct Opened {
    ports: Ports,
    status: Arc<Mutex<Status>>,
    runs: Arc<Runs>,
    clock_warnings: tokio::task::JoinHandle<()>,
    control: (
        mpsc::UnboundedSender<Control>,
        mpsc::UnboundedReceiver<Control>,
    ),
    rpc_port: Option<yarp::rpc::RpcServer>,
}

impl Opened {
    /// Unless [`ServeConfig::take_over`], refuses when a port name is held by a port that still
    /// answers; then opens the ports, `status` (naming `models`), the clocks and the run watch,
    /// and the RPC port when there is a hook.
    async fn open(
        config: &ServeConfig,
        names: &NameClient,
        models: Vec<String>,
        rpc: Option<RpcHook>,
    ) -> Result<Opened, ServeError> {
        let prefix = &config.prefix;
        check_names(names, prefix, config.take_over).await?;
        let ports = open_ports(names, prefix, config.mocap_queue).await?;
        let inputs = [ports.keys.name(), ports.mocap.name(), ports.camera.name()];
        let mut at_start = Status::at_start(models, inputs, now());
        // The live page's camera: the debug image port's MJPEG (a browser on it is a reader,
        // so the debug image is drawn while the page is open).
        super::jpeg::install(&ports.debug);
        at_start.live.camera_url = Some(format!("http://{}/?action=stream", ports.debug.addr()));
        let status = Arc::new(Mutex::new(at_start));
        let (clocks, clock_warnings) =
            Clocks::new(inputs, &config.clock, status.clone(), names.clone())?;
        let clock_warnings = tokio::spawn(clock_warnings);
        let runs = Arc::new(Runs::new(inputs, &config.align, status.clone())?.with_clocks(clocks));
        let (control_tx, control_rx) = mpsc::unbounded_channel::<Control>();
        let rpc_port = match rpc {
            Some(hook) => {
                let name = ServicePort::Rpc.name(prefix);
                Some(open_rpc(hook, name, names, &status, &control_tx).await?)
            }
            None => None,
        };
        Ok(Opened {
            ports,
            status,
            runs,
            clock_warnings,
            control: (control_tx, control_rx),
            rpc_port,
        })
    }
}

/// The registration watchdog over every port of the service, checking `every` so long; returns
/// its task and the ports' names.
fn spawn_watchdog(
    names: &NameClient,
    inputs: [&InputPort; 3],
    outputs: [&OutputPort; 3],
    rpc_port: Option<&yarp::rpc::RpcServer>,
    every: Duration,
) -> (tokio::task::JoinHandle<()>, Vec<String>) {
    let addrs: Vec<(String, SocketAddr)> = inputs
        .iter()
        .map(|p| (p.name().to_string(), p.addr()))
        .chain(outputs.iter().map(|p| (p.name().to_string(), p.addr())))
        .chain(rpc_port.map(|r| (r.name().to_string(), r.addr())))
        .collect();
    let names_list: Vec<String> = addrs.iter().map(|(n, _)| n.clone()).collect();
    let watchdog = watch_registration(names.clone(), addrs, every);
    (tokio::spawn(watchdog), names_list)
}

/// The service's six data ports, opened and registered.
struct Ports {
    keys: InputPort,
    mocap: InputPort,
    camera: InputPort,
    out: OutputPort,
    scope: OutputPort,
    debug: OutputPort,
}

async fn open_ports(
    names: &NameClient,
    prefix: &str,
    mocap_queue: usize,
) -> Result<Ports, ServeError> {
    let pname = |p: ServicePort| p.name(prefix);
    let open_err = |name: String| move |source| ServeError::Port { name, source };
    let fifo = |bound| PortOptions {
        input_policy: InputPolicy::Fifo { bound },
        ..PortOptions::default()
    };
    let keys = InputPort::open(&pname(ServicePort::Keys), names, fifo(256))
        .await
        .map_err(open_err(pname(ServicePort::Keys)))?;
    let mocap = InputPort::open(&pname(ServicePort::Mocap), names, fifo(mocap_queue))
        .await
        .map_err(open_err(pname(ServicePort::Mocap)))?;
    let camera = InputPort::open(&pname(ServicePort::Camera), names, PortOptions::default())
        .await
        .map_err(open_err(pname(ServicePort::Camera)))?;
    let out = OutputPort::open(
        &pname(ServicePort::Prediction),
        names,
        PortOptions {
            reader_queue: 256,
            ..PortOptions::default()
        },
    )
    .await
    .map_err(open_err(pname(ServicePort::Prediction)))?;
    let scope = OutputPort::open(
        &pname(ServicePort::Scope),
        names,
        PortOptions {
            reader_queue: 256,
            ..PortOptions::default()
        },
    )
    .await
    .map_err(open_err(pname(ServicePort::Scope)))?;
    // Images are big and a viewer wants the newest: a short queue per reader.
    let debug = OutputPort::open(
        &pname(ServicePort::DebugImage),
        names,
        PortOptions {
            reader_queue: 4,
            ..PortOptions::default()
        },
    )
    .await
    .map_err(open_err(pname(ServicePort::DebugImage)))?;
    Ok(Ports {
        keys,
        mocap,
        camera,
        out,
        scope,
        debug,
    })
}

/// `quit` to the answer thread (its end stops the service); `reset` to the run watch, which
/// the paths follow.
async fn forward_control(
    mut control: mpsc::UnboundedReceiver<Control>,
    events: std::sync::mpsc::Sender<AnswerInput>,
    runs: Arc<Runs>,
) {
    while let Some(c) = control.recv().await {
        match c {
            Control::Reset => runs.reset(now()),
            Control::Quit => {
                let _ = events.send(AnswerInput::Control(c));
                return;
            }
        }
    }
    let _ = events.send(AnswerInput::Control(Control::Quit));
}

/// The camera path on a thread of its own.
fn spawn_camera(
    config: &ServeConfig,
    inputs: CameraInputs,
    debug: DebugOut,
    events: std::sync::mpsc::Sender<AnswerInput>,
    status: Arc<Mutex<Status>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, ServeError> {
    let camera_cpus = config.cpus.as_ref().map(|c| c.camera.clone());
    let path = AlignedPath::new(
        CameraPath::new(config.camera)?,
        &ServicePort::Keys.name(&config.prefix),
        &ServicePort::Camera.name(&config.prefix),
        AlignParams {
            // Images are big: hold a few seconds' worth at most.
            max_held: config.align.max_held.min(MAX_HELD_IMAGES),
            ..config.align
        },
    )?
    .watched_as(KEYS, CAMERA);
    std::thread::Builder::new()
        .name("careful-camera".into())
        .spawn(move || {
            pin(camera_cpus.as_deref(), "camera");
            camera_loop(path, inputs, debug, events, status, stop)
        })
        .map_err(|e| ServeError::Thread("camera", e))
}

/// The answer stage and the models on a thread of their own: events in, predictions out.
fn spawn_answers(
    config: &ServeConfig,
    engine: Box<dyn Engine>,
    publisher: Publisher,
    events: std::sync::mpsc::Receiver<AnswerInput>,
    status: Arc<Mutex<Status>>,
) -> Result<std::thread::JoinHandle<()>, ServeError> {
    let rest_cpus = config.cpus.as_ref().map(|c| c.rest.clone());
    std::thread::Builder::new()
        .name("careful-answers".into())
        .spawn(move || {
            pin(rest_cpus.as_deref(), "answers");
            answer_loop(engine, events, publisher, status)
        })
        .map_err(|e| ServeError::Thread("answers", e))
}

/// What runs while the service does, and what it closes when it stops.
struct Running {
    answers_thread: std::thread::JoinHandle<()>,
    camera_thread: std::thread::JoinHandle<()>,
    camera_stop: Arc<std::sync::atomic::AtomicBool>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    out: Arc<OutputPort>,
    scope: Arc<OutputPort>,
    debug: Arc<OutputPort>,
    keys_in: Arc<InputPort>,
    mocap_in: Arc<InputPort>,
    camera_in: Arc<InputPort>,
    rpc_port: Option<yarp::rpc::RpcServer>,
}

impl Running {
    /// Waits for the answer thread to end (on `quit`), then stops the rest and closes the
    /// ports: `q` to every peer, unregister.
    async fn close_when_stopped(self) {
        let answers = self.answers_thread;
        let _ = tokio::task::spawn_blocking(move || answers.join()).await;
        for t in &self.tasks {
            t.abort();
        }
        let close = |r: Result<(), PortError>, what: &str| {
            if let Err(e) = r {
                tracing::warn!(
                    "closing {what}: {e}; the service stops anyway (its peers may see the \
                     connection reset; nothing to do)"
                );
            }
        };
        if let Ok(p) = Arc::try_unwrap(self.out) {
            close(p.close().await, "prediction:o");
        }
        if let Ok(p) = Arc::try_unwrap(self.scope) {
            close(p.close().await, "scope:o");
        }
        if let Ok(p) = Arc::try_unwrap(self.keys_in) {
            close(p.close().await, "keys:i");
        }
        if let Ok(p) = Arc::try_unwrap(self.mocap_in) {
            close(p.close().await, "mocap:i");
        }
        // The camera thread notices within a second and ends.
        self.camera_stop
            .store(true, std::sync::atomic::Ordering::Relaxed);
        let camera = self.camera_thread;
        let _ = tokio::task::spawn_blocking(move || camera.join()).await;
        if let Ok(p) = Arc::try_unwrap(self.camera_in) {
            close(p.close().await, "camera:i");
        }
        if let Ok(p) = Arc::try_unwrap(self.debug) {
            close(p.close().await, "debug/image:o");
        }
        if let Some(r) = self.rpc_port {
            close(r.close().await, "rpc");
        }
    }
}

/// Most camera images a path holds while the run watch decides.
const MAX_HELD_IMAGES: usize = 64;

/// Refuses to start when one of the service's port names is held by a port that still
/// answers, unless `take_over` (then it says whose names it takes).
async fn check_names(names: &NameClient, prefix: &str, take_over: bool) -> Result<(), ServeError> {
    let ours: Vec<String> = ServicePort::ALL.iter().map(|p| p.name(prefix)).collect();
    let held = super::names::live_holders(names, &ours, super::names::HOLDER_TIMEOUT).await;
    let Some(first) = held.first() else {
        return Ok(());
    };
    if take_over {
        for h in &held {
            tracing::warn!(
                "--take-over: registering {} over the port that holds it at {} and still \
                 answers; that port goes on running, unreachable by name",
                h.name,
                h.addr
            );
            // Our name server refuses a register over a live port on another host (yarp#2520):
            // free the name first, as `yarp name unregister` would.
            let _ = names.unregister(&h.name).await;
        }
        return Ok(());
    }
    Err(ServeError::NameTaken {
        name: first.name.clone(),
        holder: first.addr,
        held: held.len(),
        prefix: prefix.to_string(),
    })
}

/// A key press for a path: the run watch's verdict and state, its envelope and arrival.
struct KeyIn {
    verdict: Verdict,
    state: RunState,
    envelope: Option<f64>,
    arrival: f64,
}

/// The keys task: key presses to both paths (MoCap, then camera), each with the run watch's
/// verdict; returns it and the paths' ends.
fn spawn_keys(
    keys_in: &Arc<InputPort>,
    status: &Arc<Mutex<Status>>,
    runs: &Arc<Runs>,
) -> (
    tokio::task::JoinHandle<()>,
    [mpsc::UnboundedReceiver<KeyIn>; 2],
) {
    let (mkey_tx, mkey_rx) = mpsc::unbounded_channel::<KeyIn>();
    let (ckey_tx, ckey_rx) = mpsc::unbounded_channel::<KeyIn>();
    let task = tokio::spawn(keys_loop(
        keys_in.clone(),
        [mkey_tx, ckey_tx],
        status.clone(),
        runs.clone(),
    ));
    (task, [mkey_rx, ckey_rx])
}

/// Reads the key presses, asks the run watch about each, and hands them to both paths.
async fn keys_loop(
    keys_in: Arc<InputPort>,
    paths: [mpsc::UnboundedSender<KeyIn>; 2],
    status: Arc<Mutex<Status>>,
    runs: Arc<Runs>,
) {
    while let Some(d) = keys_in.read().await {
        let arrival = secs(d.arrival);
        let envelope = d.stamp.map(|s| s.time);
        let (verdict, state) = runs.observe(KEYS, envelope, arrival, &d.source);
        status.lock().unwrap_or_else(|e| e.into_inner()).streams[0].arrived(arrival);
        for p in &paths {
            let _ = p.send(KeyIn {
                verdict,
                state: state.clone(),
                envelope,
                arrival,
            });
        }
    }
}

/// How long to wait for the earlier of two deadlines (arrival clock), at most 1 s.
fn wait_for(a: Option<f64>, b: Option<f64>) -> Duration {
    let due = match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    };
    due.map_or(Duration::from_secs(1), |d| {
        Duration::from_secs_f64((d - now()).clamp(0.0, 1.0))
    })
}

/// The MoCap path's task: MoCap frames from the port, key presses from the keys task, the run
/// watch's changes and timers; its events to the answer thread.
/// Opens the rpc port through the caller's hook.
async fn open_rpc(
    hook: RpcHook,
    name: String,
    names: &NameClient,
    status: &Arc<Mutex<Status>>,
    control: &mpsc::UnboundedSender<Control>,
) -> Result<yarp::rpc::RpcServer, ServeError> {
    let port = hook(name.clone(), names.clone(), status.clone(), control.clone());
    port.await
        .map_err(|source| ServeError::Port { name, source })
}

/// What both paths do with a key press: follow the run watch's state, then take the press as
/// it judged it; returns the envelope time its events carry.
fn key_in<P: Path>(path: &mut AlignedPath<P>, k: &KeyIn, out: &mut Vec<PathEvent>) -> f64
where
    P::Sample: Clone,
{
    path.sync(&k.state, k.arrival, out);
    path.key_as(k.verdict, k.arrival, out);
    k.envelope.unwrap_or(k.arrival)
}

/// What both paths do when nothing arrived in time: the run watch's and the path's timers.
fn tick<P: Path>(path: &mut AlignedPath<P>, runs: &Runs, out: &mut Vec<PathEvent>)
where
    P::Sample: Clone,
{
    let t = now();
    path.sync(&runs.poll(t), t, out);
    path.poll(t, out);
}

/// What both paths do at the end of their input: finish, and hand the last events on.
fn finish<P: Path>(
    path: &mut AlignedPath<P>,
    source: Source,
    out: &mut Vec<PathEvent>,
    events: &std::sync::mpsc::Sender<AnswerInput>,
) where
    P::Sample: Clone,
{
    path.finish(now(), out);
    for ev in out.drain(..) {
        let _ = events.send(AnswerInput::Event(source, ev, f64::NAN));
    }
}

/// Starts the MoCap path's task.
fn spawn_mocap(
    config: &ServeConfig,
    inputs: MocapInputs,
    events: std::sync::mpsc::Sender<AnswerInput>,
    status: Arc<Mutex<Status>>,
) -> Result<tokio::task::JoinHandle<()>, ServeError> {
    let path = AlignedPath::new(
        MocapPath::new(config.mocap)?,
        &ServicePort::Keys.name(&config.prefix),
        &ServicePort::Mocap.name(&config.prefix),
        config.align,
    )?
    .watched_as(KEYS, MOCAP);
    Ok(tokio::spawn(mocap_loop(path, inputs, events, status)))
}

async fn mocap_loop(
    mut path: AlignedPath<MocapPath>,
    inputs: MocapInputs,
    events: std::sync::mpsc::Sender<AnswerInput>,
    status: Arc<Mutex<Status>>,
) {
    let MocapInputs {
        port: mocap_in,
        mut keys,
        runs,
    } = inputs;
    let mut out = Vec::new();
    let mut warned = OncePerPeer::default();
    let (mut keys_open, mut changes_open) = (true, true);
    let mut changed = runs.subscribe();
    loop {
        let wait = wait_for(path.next_deadline(), runs.next_deadline());
        let mut envelope_time = f64::NAN;
        // A frame's arrival, and whether it did not decode.
        let mut frame: Option<(f64, bool)> = None;
        tokio::select! {
            k = keys.recv(), if keys_open => match k {
                Some(k) => envelope_time = key_in(&mut path, &k, &mut out),
                None => keys_open = false,
            },
            m = mocap_in.read() => {
                let Some(m) = m else { break };
                let arrival = secs(m.arrival);
                match decode_frame(&m) {
                    Ok(f) => {
                        let envelope = m.stamp.map(|s| s.time);
                        envelope_time = envelope.unwrap_or(arrival);
                        let (verdict, state) = runs.observe(MOCAP, envelope, arrival, &m.source);
                        path.sync(&state, arrival, &mut out);
                        path.sample_as(verdict, arrival, f, &mut out);
                        frame = Some((arrival, false));
                    }
                    Err(what) => {
                        warned.warn(mocap_in.name(), &m.source, what);
                        frame = Some((arrival, true));
                    }
                }
            }
            c = changed.changed(), if changes_open => match c {
                Ok(()) => path.sync(&runs.state(), now(), &mut out),
                Err(_) => changes_open = false,
            },
            _ = tokio::time::sleep(wait) => {
                tick(&mut path, &runs, &mut out);
            }
        }
        {
            let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((arrival, undecodable)) = frame {
                let s = &mut st.streams[1];
                s.arrived(arrival);
                s.undecodable += u64::from(undecodable);
            }
            st.note_path(1, &path, true);
        }
        for ev in out.drain(..) {
            let _ = events.send(AnswerInput::Event(Source::Mocap, ev, envelope_time));
        }
    }
    finish(&mut path, Source::Mocap, &mut out, &events);
}

fn decode_frame(d: &Delivery) -> Result<MarkerFrame, &'static str> {
    let b = d.bottle().map_err(|_| "a Bottle")?;
    MarkerFrame::from_bottle(&b).map_err(|_| "an Optotrak frame (15 markers × x y z [visible])")
}

/// Pins the calling thread to `cpus`, or says why it could not (the service runs on unpinned).
fn pin(cpus: Option<&[usize]>, thread: &str) {
    if let Some(cpus) = cpus {
        match pin_current_thread(cpus) {
            Ok(()) => tracing::debug!("{thread} thread on CPUs {}", list_text(cpus)),
            Err(e) => tracing::warn!("{thread} thread not pinned: {e}"),
        }
    }
}

/// A timer of the camera thread's own, so its waits never depend on the service's runtime still
/// being there (a timer of a runtime that is shutting down panics); the port and the channels
/// it waits on work from any thread.
fn own_timer() -> Option<tokio::runtime::Runtime> {
    match tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
    {
        Ok(rt) => Some(rt),
        Err(e) => {
            tracing::error!("the camera path cannot start its timer ({e}); no flow answers");
            None
        }
    }
}

/// What the MoCap task reads: its port, the key presses, the run watch.
struct MocapInputs {
    port: Arc<InputPort>,
    keys: mpsc::UnboundedReceiver<KeyIn>,
    runs: Arc<Runs>,
}

/// What the camera thread reads: its port, the key presses, the run watch.
struct CameraInputs {
    port: Arc<InputPort>,
    keys: mpsc::UnboundedReceiver<KeyIn>,
    runs: Arc<Runs>,
}

/// What the camera thread writes on `debug/image:o`: the port, the newest answers from the
/// answer thread, the view that draws them.
struct DebugOut {
    port: Arc<OutputPort>,
    board: tokio::sync::watch::Receiver<super::debug_view::Board>,
    view: super::debug_view::DebugView,
    count: u64,
    failed: bool,
}

impl DebugOut {
    fn new(
        port: Arc<OutputPort>,
        board: tokio::sync::watch::Receiver<super::debug_view::Board>,
        config: &ServeConfig,
    ) -> DebugOut {
        DebugOut {
            port,
            board,
            view: super::debug_view::DebugView::new(
                config.first_trial,
                config.camera.flow.magnitude_threshold,
            ),
            count: 0,
            failed: false,
        }
    }

    /// What the view learns from one step of the camera thread: its events and, when one was
    /// `shown`, the image it took with its envelope.
    fn after_step(
        &mut self,
        path: &mut CameraPath,
        events: &[PathEvent],
        shown: Option<(yarp_proto::image::Image, Option<String>)>,
    ) {
        for ev in events {
            self.view.on_event(ev);
        }
        if let Some((img, envelope)) = shown {
            self.image_taken(path, &img, envelope);
        }
    }

    /// Draws and writes the image the flow just took, if it is `delivered` (the image that
    /// arrived in this step: an older one released now would carry the wrong envelope).
    fn image_taken(
        &mut self,
        path: &mut CameraPath,
        delivered: &yarp_proto::image::Image,
        envelope: Option<String>,
    ) {
        let Some(seen) = path.take_seen() else { return };
        // The same pixels, not a copy: the path holds the message's bytes.
        if seen.image.data.as_ptr() != delivered.data.as_ptr() {
            return;
        }
        self.view.on_flow(seen.flow.speed());
        let board = *self.board.borrow();
        match self.view.render(&seen.image, path.flow_field(), &board) {
            Ok(img) => {
                self.port.write_with_envelope(&img, envelope);
                self.count += 1;
            }
            Err(e) => {
                if !self.failed {
                    tracing::warn!(
                        "{}: {e}; no debug image for such images (logged once)",
                        self.port.name()
                    );
                    self.failed = true;
                }
            }
        }
    }
}

/// What the camera thread waits for, one at a time.
enum CameraIn {
    Key(KeyIn),
    Image(Delivery),
    Changed,
    Tick,
    Closed,
}

/// What the camera thread has told about its input, so that each thing is told once: a sender's
/// undecodable messages, a Bayer connection's images, each kind of mismatch with the models'
/// camera (naming the newest sender).
#[derive(Default)]
struct CameraTold {
    undecodable: OncePerPeer,
    bayer: BayerTold,
    mismatches: Vec<Mismatch>,
    last_sender: Option<String>,
}

impl CameraTold {
    /// The image `d` carries (debayered if its connection asks), noting its sender and warning
    /// once per sender when it does not decode.
    fn decode(&mut self, port: &str, d: &Delivery) -> Result<yarp_proto::image::Image, ()> {
        let decoded = d.image().map_err(|_| ()).and_then(|img| match d.debayer {
            None => Ok(img),
            Some(how) => debayer(&img, &how, port, &d.source, &mut self.bayer),
        });
        if self.last_sender.as_deref() != Some(d.source.as_str()) {
            self.last_sender = Some(d.source.to_string());
        }
        // (A Bayer connection's refusal is told by `debayer`.)
        if decoded.is_err() && d.debayer.is_none() {
            self.undecodable.warn(port, &d.source, "an image");
        }
        decoded
    }

    /// Each kind of mismatch once in the service's life, naming the port and the sender.
    fn mismatches(&mut self, port: &str, found: &[Mismatch]) {
        let same_kind =
            |a: &Mismatch, b: &Mismatch| std::mem::discriminant(a) == std::mem::discriminant(b);
        for m in found {
            if !self.mismatches.iter().any(|w| same_kind(w, m)) {
                tracing::warn!(
                    "camera {port} (from {}): {m}",
                    self.last_sender.as_deref().unwrap_or("an unknown sender")
                );
                self.mismatches.push(*m);
            }
        }
    }
}

/// The camera path's thread: images from the port, key presses from the keys task, the run
/// watch's changes and timers; its events to the answer thread, its images with what it made
/// of them to `debug/image:o` while someone reads it.
fn camera_loop(
    mut path: AlignedPath<CameraPath>,
    inputs: CameraInputs,
    mut debug: DebugOut,
    events: std::sync::mpsc::Sender<AnswerInput>,
    status: Arc<Mutex<Status>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) {
    let CameraInputs {
        port: camera_in,
        mut keys,
        runs,
    } = inputs;
    if let Err(e) = crate::flow::run_opencv_on_one_thread() {
        tracing::warn!("OpenCV keeps its thread pool ({e}); the flow may compete with the answers");
    }
    let mut out = Vec::new();
    let mut told = CameraTold::default();
    let (mut keys_open, mut changes_open) = (true, true);
    let mut changed = runs.subscribe();
    let mut port_dropped = camera_in.dropped();
    let Some(rt) = own_timer() else { return };
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let wait = wait_for(path.next_deadline(), runs.next_deadline());
        let next = rt.block_on(next_camera_in(
            (&mut keys, keys_open),
            &camera_in,
            (&mut changed, changes_open),
            wait,
        ));
        let mut envelope_time = f64::NAN;
        // An image's arrival, and whether it did not decode.
        let mut image: Option<(f64, bool)> = None;
        // The image and its envelope, while `debug/image:o` has a reader.
        let mut shown: Option<(yarp_proto::image::Image, Option<String>)> = None;
        match next {
            CameraIn::Key(k) => envelope_time = key_in(&mut path, &k, &mut out),
            CameraIn::Image(d) => {
                let arrival = secs(d.arrival);
                let decoded = told.decode(camera_in.name(), &d);
                image = Some((arrival, decoded.is_err()));
                if let Ok(img) = decoded {
                    (envelope_time, shown) =
                        image_in(&mut path, &runs, &debug, &d, arrival, img, &mut out);
                }
            }
            CameraIn::Changed => path.sync(&runs.state(), now(), &mut out),
            CameraIn::Tick => {
                if keys.is_closed() {
                    keys_open = false;
                }
                if changed.has_changed().is_err() {
                    changes_open = false;
                }
                tick(&mut path, &runs, &mut out);
            }
            CameraIn::Closed => break,
        }
        debug.after_step(path.path_mut(), &out, shown);
        note_camera_status(
            &status,
            image,
            (&camera_in, &mut port_dropped),
            &path,
            debug.count,
        );
        told.mismatches(camera_in.name(), path.path().mismatches());
        for ev in out.drain(..) {
            if events
                .send(AnswerInput::Event(Source::Flow, ev, envelope_time))
                .is_err()
            {
                return;
            }
        }
    }
    finish(&mut path, Source::Flow, &mut out, &events);
}

/// The camera thread's next input: a key press (while the keys task runs), an image, a change
/// of the run watch (while it runs), or a tick after `wait`.
async fn next_camera_in(
    (keys, keys_open): (&mut mpsc::UnboundedReceiver<KeyIn>, bool),
    port: &InputPort,
    (changed, changes_open): (&mut tokio::sync::watch::Receiver<u64>, bool),
    wait: Duration,
) -> CameraIn {
    tokio::select! {
        k = keys.recv(), if keys_open => k.map_or(CameraIn::Tick, CameraIn::Key),
        i = port.read() => i.map_or(CameraIn::Closed, CameraIn::Image),
        c = changed.changed(), if changes_open => match c {
            Ok(()) => CameraIn::Changed,
            Err(_) => CameraIn::Tick,
        },
        _ = tokio::time::sleep(wait) => CameraIn::Tick,
    }
}

/// A decoded image into the camera path: the run watch's verdict on its envelope, then the
/// sample. Returns its envelope time (the arrival when it has none) and, while
/// `debug/image:o` has a reader, the image with its envelope to draw.
fn image_in(
    path: &mut AlignedPath<CameraPath>,
    runs: &Runs,
    debug: &DebugOut,
    d: &Delivery,
    arrival: f64,
    img: yarp_proto::image::Image,
    out: &mut Vec<PathEvent>,
) -> (f64, Option<(yarp_proto::image::Image, Option<String>)>) {
    let envelope = d.stamp.map(|s| s.time);
    let (verdict, state) = runs.observe(CAMERA, envelope, arrival, &d.source);
    path.sync(&state, arrival, out);
    let looking = debug.port.has_readers();
    path.path_mut().keep_seen(looking);
    // A clone shares the message's bytes.
    let shown = looking.then(|| (img.clone(), d.envelope.clone()));
    path.sample_as(verdict, arrival, img, out);
    (envelope.unwrap_or(arrival), shown)
}

/// The camera's line of `status` after a step: the image that arrived in it (whether it did not
/// decode, and the images the port dropped since the last one, its count then kept in
/// `port_dropped`), the path's state, the debug images written.
fn note_camera_status(
    status: &Mutex<Status>,
    image: Option<(f64, bool)>,
    (port, port_dropped): (&InputPort, &mut u64),
    path: &AlignedPath<CameraPath>,
    debug_images: u64,
) {
    let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((arrival, undecodable)) = image {
        let dropped = port.dropped();
        let s = &mut st.streams[2];
        s.arrived(arrival);
        s.undecodable += u64::from(undecodable);
        s.dropped += dropped.saturating_sub(*port_dropped);
        *port_dropped = dropped;
    }
    st.note_path(2, path, false);
    let camera = path.path();
    let s = &mut st.streams[2];
    s.image_size = camera.image_size();
    s.thinned = camera.thinned();
    st.debug_images = debug_images;
}

/// What the answer thread takes in, in arrival order.
enum AnswerInput {
    /// An event of a path, with the envelope time of the newest input it used.
    Event(Source, PathEvent, f64),
    /// A command from RPC, a signal or [`Service::stop`].
    Control(Control),
}

/// The answer stage and the models on one thread, so an answer costs no hop between threads
/// beyond the one that brings its event. Every input waiting is taken before the next model
/// call, and only the newest partial request of a trial and source is run (the older ones are
/// superseded and counted); finals all run, in order. A slow model delays answers; the paths
/// keep taking frames, as their events queue here.
fn answer_loop(
    mut engine: Box<dyn Engine>,
    inputs: std::sync::mpsc::Receiver<AnswerInput>,
    mut publisher: Publisher,
    status: Arc<Mutex<Status>>,
) {
    let mut answers = Answers::new(engine.plan());
    let mut fresh = Vec::new();
    let mut queue: VecDeque<InferRequest> = VecDeque::new();
    let mut published = Vec::new();
    loop {
        // Block only when no model call is waiting.
        let first = if queue.is_empty() {
            match inputs.recv() {
                Ok(i) => Some(i),
                Err(_) => return,
            }
        } else {
            None
        };
        for input in first
            .into_iter()
            .chain(std::iter::from_fn(|| inputs.try_recv().ok()))
        {
            match input {
                AnswerInput::Event(source, ev, envelope) => {
                    if envelope.is_finite() {
                        publisher.newest_input = envelope;
                    }
                    if matches!(
                        ev.event,
                        crate::pipeline::Event::Frame { .. }
                            | crate::pipeline::Event::TransportStarted { .. }
                    ) {
                        answers.source_seen(source, ev.run);
                    }
                    answers.on_event(source, &ev, &mut fresh, &mut published);
                    queue.extend(fresh.drain(..));
                    // The answers this event made first, so the row shows them.
                    publisher.publish(&mut published, answers.stale());
                    publisher.scope_row(source, &ev);
                }
                // A reset reaches the paths through the run watch; their events say the run.
                AnswerInput::Control(Control::Reset) => {}
                AnswerInput::Control(Control::Quit) => return,
            }
            publisher.publish(&mut published, answers.stale());
        }
        // Only the newest partial of a trial and source matters; finals all do.
        let superseded = coalesce(&mut queue);
        // Told, so the answer stage forgets them.
        let coalesced = superseded.len() as u64;
        for id in superseded {
            answers.on_result(InferResult::superseded(id), &mut published);
        }
        if coalesced > 0 {
            status.lock().unwrap_or_else(|e| e.into_inner()).coalesced += coalesced;
        }
        if let Some(r) = queue.pop_front() {
            let result = engine.infer(&r);
            answers.on_result(result, &mut published);
        }
        publisher.publish(&mut published, answers.stale());
    }
}

/// Puts answers on `prediction:o`, with the envelope of the newest input, and keeps the status;
/// puts the feature frames' rows on `scope:o`.
struct Publisher {
    out: Arc<OutputPort>,
    scope: Arc<OutputPort>,
    rows: super::scope::Scope,
    status: Arc<Mutex<Status>>,
    encode: Encoder,
    first_trial: Option<u32>,
    count: i32,
    scope_count: i32,
    newest_input: f64,
    /// The newest answers, for the camera thread's debug image.
    board: super::debug_view::Board,
    board_tx: tokio::sync::watch::Sender<super::debug_view::Board>,
}

impl Publisher {
    /// Writes answers on `prediction:o` and rows on `scope:o` (`ports`, in that order).
    fn new(
        ports: [Arc<OutputPort>; 2],
        status: Arc<Mutex<Status>>,
        encode: Encoder,
        first_trial: Option<u32>,
        board_tx: tokio::sync::watch::Sender<super::debug_view::Board>,
    ) -> Publisher {
        let [out, scope] = ports;
        Publisher {
            out,
            scope,
            rows: super::scope::Scope::new(first_trial),
            status,
            encode,
            first_trial,
            count: 0,
            scope_count: 0,
            newest_input: f64::NAN,
            board: super::debug_view::Board::default(),
            board_tx,
        }
    }

    /// The row of a feature frame on `scope:o`, its envelope the frame's time; nothing is made
    /// while no reader is connected (the state still follows the events).
    fn scope_row(&mut self, source: Source, ev: &crate::pipeline::PathEvent) {
        if let Some(row) = self.rows.on_event(source, ev) {
            self.status
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .live
                .on_row(ev.run, &row);
            if self.scope.has_readers() {
                self.scope_count = self.scope_count.wrapping_add(1);
                let stamp = Stamp::new(self.scope_count, row[0]);
                self.scope.write(super::scope::bottle(&row), Some(stamp));
            }
        }
    }

    fn publish(&mut self, published: &mut Vec<Answer>, stale: u64) {
        if published.is_empty() {
            return;
        }
        let mut st = self.status.lock().unwrap_or_else(|e| e.into_inner());
        for a in published.drain(..) {
            self.rows.on_answer(&a);
            if self.board.on_answer(&a) {
                self.board_tx.send_replace(self.board);
            }
            let trial_no = self.first_trial.map(|f| f + a.trial);
            st.live.on_answer(&a, trial_no);
            // Measured before encoding, so the answer can carry it.
            let latency = (now() - a.arrival) * 1e3;
            let bottle = (self.encode)(&a, trial_no, latency);
            self.count = self.count.wrapping_add(1);
            let stamp = Stamp::new(
                self.count,
                if self.newest_input.is_finite() {
                    self.newest_input
                } else {
                    a.last_sample
                },
            );
            self.out.write(bottle, Some(stamp));
            st.published += 1;
            if let (super::answers::Stage::Early, Some(task)) = (a.stage, a.task) {
                let s = match a.source {
                    super::answers::AnswerSource::Mocap => 0,
                    super::answers::AnswerSource::Flow => 1,
                    super::answers::AnswerSource::Fused => 2,
                };
                st.early[s][usize::from(task == super::answers::Task::Heavy)] += 1;
            }
            st.latencies_ms.push_back(latency);
            st.inference_ms.push_back(a.inference_ms);
            while st.latencies_ms.len() > 4096 {
                st.latencies_ms.pop_front();
                st.inference_ms.pop_front();
            }
            st.last.insert(
                match a.task {
                    Some(t) => format!("{:?} {:?} {t}", a.source, a.stage).to_lowercase(),
                    None => format!("{:?} {:?}", a.source, a.stage).to_lowercase(),
                },
                format!(
                    "run {} trial {} p_careful {} p_heavy {}{}",
                    a.run,
                    a.trial,
                    a.p[0].map_or("-".into(), |p| format!("{p:.3}")),
                    a.p[1].map_or("-".into(), |p| format!("{p:.3}")),
                    a.skip.as_ref().map_or(String::new(), |s| format!(" ({s})"))
                ),
            );
            if a.stage == super::answers::Stage::Final || a.stage == super::answers::Stage::Skipped
            {
                tracing::info!(
                    "run {} trial {}{}: {:?} {:?} p_careful {} p_heavy {}{}",
                    a.run,
                    a.trial,
                    trial_no.map_or(String::new(), |n| format!(" (protocol trial {n})")),
                    a.source,
                    a.stage,
                    a.p[0].map_or("-".into(), |p| format!("{p:.2}")),
                    a.p[1].map_or("-".into(), |p| format!("{p:.2}")),
                    a.skip.as_ref().map_or(String::new(), |s| format!(": {s}"))
                );
            } else {
                tracing::debug!("trial {} {:?} {:?} {:?}", a.trial, a.source, a.stage, a.p);
            }
        }
        st.stale = stale;
    }
}

async fn watch_registration(names: NameClient, ports: Vec<(String, SocketAddr)>, every: Duration) {
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut unreachable_logged = false;
    let mut taken: HashSet<String> = HashSet::new();
    loop {
        tick.tick().await;
        for (name, addr) in &ports {
            match names.query(name).await {
                Ok(Some(r)) => {
                    unreachable_logged = false;
                    let holder = yarp::remote::registration_addr(&r);
                    if holder.port() != addr.port() && taken.insert(name.clone()) {
                        tracing::warn!(
                            "{name} is now registered at {holder} by another port (a service \
                             started with --take-over?): this one, at {addr}, can no longer be \
                             reached by that name"
                        );
                    }
                }
                Ok(None) => {
                    match names
                        .register_at(name, &addr.ip().to_string(), addr.port())
                        .await
                    {
                        Ok(_) => tracing::info!(
                            "{name} was no longer registered (the name server restarted?): registered again at {addr}"
                        ),
                        Err(e) => tracing::warn!(
                            "{name}: registering again at {addr} failed: {e}; will retry (check \
                             that the name server at {} is running)",
                            names.addr()
                        ),
                    }
                }
                Err(e) => {
                    if !unreachable_logged {
                        tracing::warn!(
                            "the name server at {} does not answer ({e}); the ports keep working \
                             for connections already made, and will be registered again when it is back",
                            names.addr()
                        );
                        unreachable_logged = true;
                    }
                    break;
                }
            }
        }
    }
}

//! The service's tokio shell: ports in, answers out, while the person is still moving.
//!
//! ```text
//! keys:i ──► keys task ──┬──────────────► MoCap task (AlignedPath<MocapPath>) ──┐
//!                        └──► camera thread (AlignedPath<CameraPath>, Farneback) ─┤ PathEvents
//! mocap:i ─────────────────► MoCap task                                         ▼
//! camera:i ────────────────► camera thread      answer thread (service::answers + the models)
//!                                                                               │
//! rpc ◄──► RPC handler (status, reset, models, quit, …) ── control ──► ────────┘──► prediction:o
//! ```
//!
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
//! - Messages that do not decode are counted and logged once per sender, and skipped.
//! - Every few seconds the name server is asked for the service's ports; when one is missing (the
//!   server restarted) they are registered again at their addresses.
//! - Answers carry the envelope of the newest input they used (its stamp time; the count is the
//!   output's own), as YARP modules copy their input's envelope.

use super::answers::{Answer, Answers, InferRequest, InferResult, ModelPlan, Purpose};
use super::cpus::{list_text, pin_current_thread, CpuPlan};
use crate::experiment::ports::ServicePort;
use crate::mocap::MarkerFrame;
use crate::pipeline::{
    AlignParams, AlignedPath, CameraParams, CameraPath, MocapParams, MocapPath, PathEvent, Source,
};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};
use tokio::sync::mpsc;
use yarp::nameclient::NameClient;
use yarp::{Delivery, InputPolicy, InputPort, OutputPort, PortError, PortOptions};
use yarp_proto::bottle::Bottle;
use yarp_proto::stamp::Stamp;

/// What runs the models: the service's inference thread owns one.
pub trait Engine: Send + 'static {
    /// Which models there are (what the answer stage asks for).
    fn plan(&self) -> ModelPlan;
    /// Runs one request.
    fn infer(&mut self, request: &InferRequest) -> InferResult;
    /// One line per loaded model (name, task, source, kind, scores), for the `models` call.
    fn describe(&self) -> Vec<String>;
}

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
    /// A thread could not be started.
    #[error("starting the {0} thread: {1}")]
    Thread(&'static str, std::io::Error),
}

/// One input stream's numbers, for `status`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamStatus {
    /// The input port.
    pub port: String,
    /// Messages received.
    pub received: u64,
    /// Messages that did not decode (skipped).
    pub undecodable: u64,
    /// Dropped by the input port (keep-newest, when the path is behind).
    pub dropped: u64,
    /// Behind items already released (late key presses are applied retroactively).
    pub late: u64,
    /// Duplicated stamps dropped.
    pub duplicates: u64,
    /// Times the stream was declared absent.
    pub absences: u64,
    /// Whether it is present now.
    pub present: bool,
    /// Receive rate over the last seconds, Hz.
    pub rate_hz: f64,
    /// Arrival times of the last messages, for the rate.
    recent: VecDeque<f64>,
}

impl StreamStatus {
    fn arrived(&mut self, arrival: f64) {
        self.received += 1;
        self.recent.push_back(arrival);
        while self.recent.len() > 512 || self.recent.front().is_some_and(|&t| t < arrival - 5.0) {
            self.recent.pop_front();
        }
        self.rate_hz = match (self.recent.front(), self.recent.back()) {
            (Some(a), Some(b)) if b > a => (self.recent.len() - 1) as f64 / (b - a),
            _ => 0.0,
        };
    }
}

/// What `status` reports.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Status {
    /// Key presses, MoCap, camera.
    pub streams: [StreamStatus; 3],
    /// Trials started (key presses applied).
    pub trials: u32,
    /// Answers published.
    pub published: u64,
    /// Partial results dropped as stale.
    pub stale: u64,
    /// Inference requests coalesced away (older partials).
    pub coalesced: u64,
    /// The last answer of each stage and source, as text.
    pub last: BTreeMap<String, String>,
    /// Processing latencies of the last answers, ms.
    pub latencies_ms: VecDeque<f64>,
    /// Their inference share, ms.
    pub inference_ms: VecDeque<f64>,
    /// Loaded models.
    pub models: Vec<String>,
}

impl Status {
    /// Takes the counts of the path on stream `stream` (1 MoCap, 2 camera) and the trials it
    /// has started.
    fn note_path<P>(&mut self, stream: usize, path: &AlignedPath<P>)
    where
        P: crate::pipeline::aligned::Path,
        P::Sample: Clone,
    {
        let c = path.sample_counts();
        let s = &mut self.streams[stream];
        s.duplicates = c.duplicates;
        s.absences = c.absences;
        s.late = c.late + path.refed_keys();
        s.present = matches!(path.presence(), crate::align::Presence::Present);
        self.trials = self.trials.max(path.keys_applied() as u32);
    }
}

/// Commands that reach the service from its RPC port or the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// Forget the trials and start counting again.
    Reset,
    /// Close the ports and stop.
    Quit,
}

/// Turns an answer, its protocol trial number and its processing latency (ms) into the Bottle
/// published on `prediction:o` ([`super::wire::encoder`] makes the `Prediction` one).
pub type Encoder = Arc<dyn Fn(&Answer, Option<u32>, f64) -> Bottle + Send + Sync>;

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

/// Logs an undecodable message once per sender (bounded memory).
#[derive(Default)]
struct OncePerPeer(HashSet<String>);

impl OncePerPeer {
    fn warn(&mut self, port: &str, sender: &str, what: &str) {
        if self.0.len() < 1024 && self.0.insert(sender.to_string()) {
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

    /// Opens the ports and starts the tasks and threads; returns at once.
    pub async fn start(
        config: ServeConfig,
        names: NameClient,
        engine: Box<dyn Engine>,
        encode: Encoder,
        rpc: Option<RpcHook>,
    ) -> Result<Service, ServeError> {
        let prefix = config.prefix.clone();
        let pname = |p: ServicePort| p.name(&prefix);
        let open_err = |name: String| move |source| ServeError::Port { name, source };
        let fifo = |bound| PortOptions {
            input_policy: InputPolicy::Fifo { bound },
            ..PortOptions::default()
        };
        let keys_in = InputPort::open(&pname(ServicePort::Keys), &names, fifo(256))
            .await
            .map_err(open_err(pname(ServicePort::Keys)))?;
        let mocap_in =
            InputPort::open(&pname(ServicePort::Mocap), &names, fifo(config.mocap_queue))
                .await
                .map_err(open_err(pname(ServicePort::Mocap)))?;
        let camera_in =
            InputPort::open(&pname(ServicePort::Camera), &names, PortOptions::default())
                .await
                .map_err(open_err(pname(ServicePort::Camera)))?;
        let out = OutputPort::open(
            &pname(ServicePort::Prediction),
            &names,
            PortOptions {
                reader_queue: 256,
                ..PortOptions::default()
            },
        )
        .await
        .map_err(open_err(pname(ServicePort::Prediction)))?;

        let status = Arc::new(Mutex::new(Status {
            models: engine.describe(),
            ..Status::default()
        }));
        {
            let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
            st.streams[0].port = keys_in.name().to_string();
            st.streams[1].port = mocap_in.name().to_string();
            st.streams[2].port = camera_in.name().to_string();
        }
        let (control_tx, mut control_rx) = mpsc::unbounded_channel::<Control>();
        let rpc_port = match rpc {
            Some(hook) => Some(
                hook(
                    pname(ServicePort::Rpc),
                    names.clone(),
                    status.clone(),
                    control_tx.clone(),
                )
                .await
                .map_err(open_err(pname(ServicePort::Rpc)))?,
            ),
            None => None,
        };

        // Events of both paths and the control commands, in arrival order, to the answer thread.
        let (events_tx, events_rx) = std::sync::mpsc::channel::<AnswerInput>();
        let control_forward = {
            let events = events_tx.clone();
            tokio::spawn(async move {
                while let Some(c) = control_rx.recv().await {
                    let quit = c == Control::Quit;
                    if events.send(AnswerInput::Control(c)).is_err() || quit {
                        return;
                    }
                }
                let _ = events.send(AnswerInput::Control(Control::Quit));
            })
        };

        // Keys to both paths.
        let (mkey_tx, mut mkey_rx) = mpsc::unbounded_channel::<(Option<f64>, f64)>();
        let (ckey_tx, ckey_rx) = mpsc::unbounded_channel::<(Option<f64>, f64)>();
        let keys_in = Arc::new(keys_in);
        let keys_task = {
            let keys_in = keys_in.clone();
            let status = status.clone();
            tokio::spawn(async move {
                while let Some(d) = keys_in.read().await {
                    let arrival = secs(d.arrival);
                    status.lock().unwrap_or_else(|e| e.into_inner()).streams[0].arrived(arrival);
                    let k = (d.stamp.map(|s| s.time), arrival);
                    let _ = mkey_tx.send(k);
                    let _ = ckey_tx.send(k);
                }
            })
        };

        // The MoCap path.
        let mocap_in = Arc::new(mocap_in);
        let mocap_task = {
            let mocap_in = mocap_in.clone();
            let status = status.clone();
            let events = events_tx.clone();
            let mut path = AlignedPath::new(
                MocapPath::new(config.mocap)?,
                &pname(ServicePort::Keys),
                &pname(ServicePort::Mocap),
                config.align,
            )?;
            tokio::spawn(async move {
                let mut out = Vec::new();
                let mut warned = OncePerPeer::default();
                let mut undecodable = 0u64;
                let mut keys_open = true;
                loop {
                    let wait = path.next_deadline().map_or(Duration::from_secs(1), |d| {
                        Duration::from_secs_f64((d - now()).clamp(0.0, 1.0))
                    });
                    let mut envelope_time = f64::NAN;
                    tokio::select! {
                        k = mkey_rx.recv(), if keys_open => match k {
                            Some((env, arrival)) => {
                                envelope_time = env.unwrap_or(arrival);
                                path.key(env, arrival, &mut out);
                            }
                            None => keys_open = false,
                        },
                        m = mocap_in.read() => {
                            let Some(m) = m else { break };
                            let arrival = secs(m.arrival);
                            match decode_frame(&m) {
                                Ok(f) => {
                                    envelope_time = m.stamp.map_or(arrival, |s| s.time);
                                    path.sample(m.stamp.map(|s| s.time), arrival, f, &mut out);
                                }
                                Err(what) => {
                                    undecodable += 1;
                                    warned.warn(mocap_in.name(), &m.source, what);
                                }
                            }
                            let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
                            let s = &mut st.streams[1];
                            s.arrived(arrival);
                            s.undecodable = undecodable;
                        }
                        _ = tokio::time::sleep(wait) => path.poll(now(), &mut out),
                    }
                    if !out.is_empty() {
                        status
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .note_path(1, &path);
                        for ev in out.drain(..) {
                            let _ =
                                events.send(AnswerInput::Event(Source::Mocap, ev, envelope_time));
                        }
                    }
                }
                path.finish(&mut out);
                for ev in out.drain(..) {
                    let _ = events.send(AnswerInput::Event(Source::Mocap, ev, f64::NAN));
                }
            })
        };

        // The camera path, on a thread of its own.
        let camera_in = Arc::new(camera_in);
        let camera_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let camera_thread = {
            let stop = camera_stop.clone();
            let camera_in = camera_in.clone();
            let status = status.clone();
            let events = events_tx.clone();
            let camera_cpus = config.cpus.as_ref().map(|c| c.camera.clone());
            let path = AlignedPath::new(
                CameraPath::new(config.camera)?,
                &pname(ServicePort::Keys),
                &pname(ServicePort::Camera),
                config.align,
            )?;
            std::thread::Builder::new()
                .name("careful-camera".into())
                .spawn(move || {
                    pin(camera_cpus.as_deref(), "camera");
                    camera_loop(path, camera_in, ckey_rx, events, status, stop)
                })
                .map_err(|e| ServeError::Thread("camera", e))?
        };
        let quit = events_tx.clone();
        drop(events_tx);

        // Answers and the models, on a thread of their own: events in, predictions out.
        let out = Arc::new(out);
        let answers_thread = {
            let rest_cpus = config.cpus.as_ref().map(|c| c.rest.clone());
            let publisher = Publisher {
                out: out.clone(),
                status: status.clone(),
                encode,
                first_trial: config.first_trial,
                count: 0,
                newest_input: f64::NAN,
            };
            let status = status.clone();
            std::thread::Builder::new()
                .name("careful-answers".into())
                .spawn(move || {
                    pin(rest_cpus.as_deref(), "answers");
                    answer_loop(engine, events_rx, publisher, status)
                })
                .map_err(|e| ServeError::Thread("answers", e))?
        };

        let names_list: Vec<String> = [
            ServicePort::Keys,
            ServicePort::Mocap,
            ServicePort::Camera,
            ServicePort::Prediction,
        ]
        .into_iter()
        .map(pname)
        .chain(rpc_port.as_ref().map(|r| r.name().to_string()))
        .collect();
        let addrs: Vec<(String, SocketAddr)> = vec![
            (keys_in.name().to_string(), keys_in.addr()),
            (mocap_in.name().to_string(), mocap_in.addr()),
            (camera_in.name().to_string(), camera_in.addr()),
            (out.name().to_string(), out.addr()),
        ]
        .into_iter()
        .chain(rpc_port.as_ref().map(|r| (r.name().to_string(), r.addr())))
        .collect();
        let watchdog = tokio::spawn(watch_registration(
            names.clone(),
            addrs,
            config.check_registration,
        ));

        let service_camera_stop = camera_stop.clone();
        let done = tokio::spawn(async move {
            let _ = tokio::task::spawn_blocking(move || answers_thread.join()).await;
            control_forward.abort();
            watchdog.abort();
            keys_task.abort();
            mocap_task.abort();
            // Close: `q` to every peer, unregister.
            let close = |r: Result<(), PortError>, what: &str| {
                if let Err(e) = r {
                    tracing::warn!(
                        "closing {what}: {e}; the service stops anyway (its peers may see the \
                         connection reset; nothing to do)"
                    );
                }
            };
            if let Ok(p) = Arc::try_unwrap(out) {
                close(p.close().await, "prediction:o");
            }
            if let Ok(p) = Arc::try_unwrap(keys_in) {
                close(p.close().await, "keys:i");
            }
            if let Ok(p) = Arc::try_unwrap(mocap_in) {
                close(p.close().await, "mocap:i");
            }
            // The camera thread notices within a second and ends.
            camera_stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let _ = tokio::task::spawn_blocking(move || camera_thread.join()).await;
            if let Ok(p) = Arc::try_unwrap(camera_in) {
                close(p.close().await, "camera:i");
            }
            if let Some(r) = rpc_port {
                close(r.close().await, "rpc");
            }
        });
        Ok(Service {
            status,
            control: control_tx,
            done: Some(done),
            quit,
            camera_stop: service_camera_stop,
            names: names_list,
        })
    }
}

/// The RPC port: given its name, the name client, the shared status and the control sender, it
/// opens the port (the caller decides what the calls do: [`super::rpc`]).
pub type RpcHook = Box<
    dyn FnOnce(
            String,
            NameClient,
            Arc<Mutex<Status>>,
            mpsc::UnboundedSender<Control>,
        ) -> std::pin::Pin<
            Box<dyn std::future::Future<Output = Result<yarp::rpc::RpcServer, PortError>> + Send>,
        > + Send,
>;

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

fn camera_loop(
    mut path: AlignedPath<CameraPath>,
    camera_in: Arc<InputPort>,
    mut keys: mpsc::UnboundedReceiver<(Option<f64>, f64)>,
    events: std::sync::mpsc::Sender<AnswerInput>,
    status: Arc<Mutex<Status>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) {
    enum In {
        Key(Option<f64>, f64),
        Image(Delivery),
        Tick,
        Closed,
    }
    if let Err(e) = crate::flow::run_opencv_on_one_thread() {
        tracing::warn!("OpenCV keeps its thread pool ({e}); the flow may compete with the answers");
    }
    let mut out = Vec::new();
    let mut warned = OncePerPeer::default();
    let mut undecodable = 0u64;
    let mut keys_open = true;
    // The thread's own timer, so its waits never depend on the service's runtime still being
    // there (a timer of a runtime that is shutting down panics); the port and the channel it
    // waits on work from any thread.
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            tracing::error!("the camera path cannot start its timer ({e}); no flow answers");
            return;
        }
    };
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let wait = path.next_deadline().map_or(Duration::from_secs(1), |d| {
            Duration::from_secs_f64((d - now()).clamp(0.0, 1.0))
        });
        let next = rt.block_on(async {
            tokio::select! {
                k = keys.recv(), if keys_open => k.map_or(In::Tick, |(e, a)| In::Key(e, a)),
                i = camera_in.read() => i.map_or(In::Closed, In::Image),
                _ = tokio::time::sleep(wait) => In::Tick,
            }
        });
        let mut envelope_time = f64::NAN;
        match next {
            In::Key(e, a) => {
                envelope_time = e.unwrap_or(a);
                path.key(e, a, &mut out);
            }
            In::Image(d) => {
                let arrival = secs(d.arrival);
                match d.image() {
                    Ok(img) => {
                        envelope_time = d.stamp.map_or(arrival, |s| s.time);
                        path.sample(d.stamp.map(|s| s.time), arrival, img, &mut out);
                    }
                    Err(_) => {
                        undecodable += 1;
                        warned.warn(camera_in.name(), &d.source, "an image");
                    }
                }
                let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
                let s = &mut st.streams[2];
                s.arrived(arrival);
                s.undecodable = undecodable;
                s.dropped = camera_in.dropped();
            }
            In::Tick => {
                if keys.is_closed() {
                    keys_open = false;
                }
                path.poll(now(), &mut out);
            }
            In::Closed => break,
        }
        if !out.is_empty() {
            status
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .note_path(2, &path);
            for ev in out.drain(..) {
                if events
                    .send(AnswerInput::Event(Source::Flow, ev, envelope_time))
                    .is_err()
                {
                    return;
                }
            }
        }
    }
    path.finish(&mut out);
    for ev in out.drain(..) {
        let _ = events.send(AnswerInput::Event(Source::Flow, ev, f64::NAN));
    }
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
                        answers.source_seen(source);
                    }
                    answers.on_event(source, &ev, &mut fresh, &mut published);
                    queue.extend(fresh.drain(..));
                }
                AnswerInput::Control(Control::Reset) => {
                    answers.reset();
                    queue.clear();
                }
                AnswerInput::Control(Control::Quit) => return,
            }
            publisher.publish(&mut published, answers.stale());
        }
        // Only the newest partial of a trial and source matters; finals all do.
        let mut newest: BTreeMap<(u32, u8), u64> = BTreeMap::new();
        for r in &queue {
            if r.purpose == Purpose::Partial {
                newest.insert((r.trial, r.source as u8), r.id);
            }
        }
        let before = queue.len();
        let mut superseded = Vec::new();
        queue.retain(|r| {
            let keep = r.purpose == Purpose::Final
                || newest.get(&(r.trial, r.source as u8)) == Some(&r.id);
            if !keep {
                superseded.push(r.id);
            }
            keep
        });
        // Told, so the answer stage forgets them.
        for id in superseded {
            answers.on_result(InferResult::superseded(id), &mut published);
        }
        let coalesced = before - queue.len();
        if coalesced > 0 {
            status.lock().unwrap_or_else(|e| e.into_inner()).coalesced += coalesced as u64;
        }
        if let Some(r) = queue.pop_front() {
            let result = engine.infer(&r);
            answers.on_result(result, &mut published);
        }
        publisher.publish(&mut published, answers.stale());
    }
}

/// Puts answers on `prediction:o`, with the envelope of the newest input, and keeps the status.
struct Publisher {
    out: Arc<OutputPort>,
    status: Arc<Mutex<Status>>,
    encode: Encoder,
    first_trial: Option<u32>,
    count: i32,
    newest_input: f64,
}

impl Publisher {
    fn publish(&mut self, published: &mut Vec<Answer>, stale: u64) {
        if published.is_empty() {
            return;
        }
        let mut st = self.status.lock().unwrap_or_else(|e| e.into_inner());
        for a in published.drain(..) {
            let trial_no = self.first_trial.map(|f| f + a.trial);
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
            st.latencies_ms.push_back(latency);
            st.inference_ms.push_back(a.inference_ms);
            while st.latencies_ms.len() > 4096 {
                st.latencies_ms.pop_front();
                st.inference_ms.pop_front();
            }
            st.last.insert(
                format!("{:?} {:?}", a.source, a.stage).to_lowercase(),
                format!(
                    "trial {} p_careful {} p_heavy {}{}",
                    a.trial,
                    a.p[0].map_or("-".into(), |p| format!("{p:.3}")),
                    a.p[1].map_or("-".into(), |p| format!("{p:.3}")),
                    a.skip.as_ref().map_or(String::new(), |s| format!(" ({s})"))
                ),
            );
            if a.stage == super::answers::Stage::Final || a.stage == super::answers::Stage::Skipped
            {
                tracing::info!(
                    "trial {}{}: {:?} {:?} p_careful {} p_heavy {}{}",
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
    loop {
        tick.tick().await;
        for (name, addr) in &ports {
            match names.query(name).await {
                Ok(Some(_)) => unreachable_logged = false,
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

//! YARP ports on tokio: [`OutputPort`] (many readers, one task and a bounded queue per reader),
//! [`InputPort`] (many writers, BufferedPort semantics) and the port machinery they share with
//! [`super::rpc::RpcServer`]: registration with the name server, the listening socket, the
//! connection cap, admin (`[add]`, `[del]`, `[list]`, …), legacy text commands, and clean close.
//!
//! Every connection runs in its own task; a connection that breaks the protocol is closed with
//! one `tracing` line and the port keeps serving the others.

use super::connection::{Connection, ConnectionError, Incoming};
pub use super::nameclient::{NameClient, NameClientError};
pub use super::remote::{registration_addr, validate_name, PortError, RouteError};
use super::warnings::PeerWarnings;
use bytes::Bytes;
use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Notify, Semaphore};
use tokio::task::JoinHandle;
use yarp_proto::admin::{self, AdminRequest, Direction, Route};
use yarp_proto::bottle::{Bottle, DecodeError};
use yarp_proto::carrier::{Carrier, Limits};
use yarp_proto::command::PortCommand;
use yarp_proto::image::{Image, ImageError};
pub use yarp_proto::names::Registration;
use yarp_proto::stamp::Stamp;

/// How an input port keeps messages its reader has not taken yet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputPolicy {
    /// Keep only the newest unread message (YARP BufferedPort default): older ones are dropped
    /// and counted.
    KeepNewest,
    /// Keep every message in order, at most `bound` of them; when full, the writers wait (on tcp
    /// their acks are delayed), as YARP's strict mode.
    Fifo {
        /// Most messages held.
        bound: usize,
    },
}

/// Default most connections a port serves at once: an idle connection costs a few KiB (see
/// `benches/idle_connections.rs`), so thousands cost little, and idle writers (a key-press
/// source, an RPC client between calls) never lock the others out.
pub const DEFAULT_MAX_CONNECTIONS: usize = 4096;

/// Settings shared by every port kind.
#[derive(Clone, Debug)]
pub struct PortOptions {
    /// Largest message accepted, and other size limits.
    pub limits: Limits,
    /// Most connections served at once (inputs, admin and probes); more are refused.
    pub max_connections: usize,
    /// Time a new connection has to send its whole header (magic and sender name): a peer
    /// that stalls or trickles it is cut then. Established connections are never timed out.
    pub handshake_timeout: Duration,
    /// Time to connect to another port and read its header reply.
    pub connect_timeout: Duration,
    /// Output ports: messages queued per reader before the oldest is dropped.
    pub reader_queue: usize,
    /// Input ports: how unread messages are kept.
    pub input_policy: InputPolicy,
    /// Time close waits for queued messages and `q` acks per connection.
    pub close_timeout: Duration,
}

impl Default for PortOptions {
    fn default() -> Self {
        PortOptions {
            limits: Limits::default(),
            max_connections: DEFAULT_MAX_CONNECTIONS,
            handshake_timeout: Duration::from_secs(10),
            connect_timeout: Duration::from_secs(10),
            reader_queue: 16,
            input_policy: InputPolicy::KeepNewest,
            close_timeout: Duration::from_secs(2),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Messages

/// A message body as blocks of bytes, shared by every reader it goes to.
#[derive(Clone, Debug, Default)]
pub struct Payload {
    blocks: Vec<Bytes>,
}

impl Payload {
    /// A body from already-encoded binary bytes (one block).
    pub fn from_bytes(b: impl Into<Bytes>) -> Payload {
        Payload {
            blocks: vec![b.into()],
        }
    }

    /// The blocks, in order.
    pub fn blocks(&self) -> &[Bytes] {
        &self.blocks
    }

    /// Total length in bytes.
    pub fn len(&self) -> usize {
        self.blocks.iter().map(Bytes::len).sum()
    }

    /// Whether the body is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl From<&Bottle> for Payload {
    fn from(b: &Bottle) -> Payload {
        Payload::from_bytes(b.to_bytes())
    }
}

impl From<Bottle> for Payload {
    fn from(b: Bottle) -> Payload {
        Payload::from(&b)
    }
}

impl From<&Image> for Payload {
    /// Header and pixels as two blocks, as YARP sends them.
    fn from(img: &Image) -> Payload {
        Payload {
            blocks: vec![
                Bytes::copy_from_slice(&img.header()),
                // A received image's pixels go back out without a copy.
                img.data.to_bytes(),
            ],
        }
    }
}

impl From<Image> for Payload {
    fn from(img: Image) -> Payload {
        let header = Bytes::copy_from_slice(&img.header());
        Payload {
            blocks: vec![header, img.data.into_bytes()],
        }
    }
}

impl From<Bytes> for Payload {
    fn from(b: Bytes) -> Payload {
        Payload::from_bytes(b)
    }
}

impl From<Vec<u8>> for Payload {
    fn from(b: Vec<u8>) -> Payload {
        Payload::from_bytes(b)
    }
}

/// One message on its way out: port command and body.
#[derive(Debug)]
struct Outgoing {
    command: PortCommand,
    payload: Payload,
}

/// One message an input port received.
#[derive(Clone, Debug)]
pub struct Delivery {
    /// The body in binary form (text-carrier input is re-encoded as binary).
    pub body: Bytes,
    /// The raw envelope text, when the sender attached one.
    pub envelope: Option<String>,
    /// The envelope read as a Stamp (`None` when absent or not a valid Stamp).
    pub stamp: Option<Stamp>,
    /// The sender's port name.
    pub source: String,
    /// The carrier it came over.
    pub carrier: Carrier,
    /// When it arrived.
    pub arrival: SystemTime,
}

impl Delivery {
    /// The body as a Bottle.
    pub fn bottle(&self) -> Result<Bottle, DecodeError> {
        Bottle::decode(&self.body)
    }

    /// The body as an image whose pixels are a slice of the body (no copy).
    pub fn image(&self) -> Result<Image, ImageError> {
        Image::decode_shared(&self.body)
    }

    /// The time to use for this message: the Stamp's, else the arrival time (seconds since
    /// the Unix epoch).
    pub fn time(&self) -> f64 {
        self.stamp.map(|s| s.time).unwrap_or_else(|| {
            self.arrival
                .duration_since(SystemTime::UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0)
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Queues

/// A reader's bounded send queue: a full queue drops its oldest message.
#[derive(Debug)]
struct SendQueue {
    items: Mutex<VecDeque<Arc<Outgoing>>>,
    notify: Notify,
    cap: usize,
    dropped: AtomicU64,
    closing: AtomicBool,
    /// A message taken from the queue whose sending (and ack) is not finished.
    in_flight: AtomicBool,
}

impl SendQueue {
    fn new(cap: usize) -> SendQueue {
        SendQueue {
            items: Mutex::new(VecDeque::with_capacity(cap.min(64))),
            notify: Notify::new(),
            cap: cap.max(1),
            dropped: AtomicU64::new(0),
            closing: AtomicBool::new(false),
            in_flight: AtomicBool::new(false),
        }
    }

    /// Queues `m`; returns true when this push dropped the first message ever for this reader.
    fn push(&self, m: Arc<Outgoing>) -> bool {
        let mut first_drop = false;
        {
            let mut q = self.items.lock().expect("queue lock");
            if q.len() >= self.cap {
                q.pop_front();
                first_drop = self.dropped.fetch_add(1, Ordering::Relaxed) == 0;
            }
            q.push_back(m);
        }
        self.notify.notify_one();
        first_drop
    }

    /// Takes the next message, marking it in flight until [`Self::sent`].
    fn pop(&self) -> Option<Arc<Outgoing>> {
        let mut q = self.items.lock().expect("queue lock");
        let m = q.pop_front();
        if m.is_some() {
            self.in_flight.store(true, Ordering::SeqCst);
        }
        m
    }

    /// The message taken by the last `pop` is sent (and acked, on tcp) or failed.
    fn sent(&self) {
        self.in_flight.store(false, Ordering::SeqCst);
    }

    fn len(&self) -> usize {
        self.items.lock().expect("queue lock").len()
    }

    /// Messages not yet delivered: queued plus the one in flight.
    fn pending(&self) -> usize {
        self.len() + usize::from(self.in_flight.load(Ordering::SeqCst))
    }

    fn close(&self) {
        self.closing.store(true, Ordering::SeqCst);
        self.notify.notify_one();
    }
}

/// The input port's buffer of unread deliveries.
#[derive(Debug)]
pub(crate) struct Inbox {
    items: Mutex<VecDeque<Delivery>>,
    readable: Notify,
    space: Notify,
    policy: InputPolicy,
    dropped: AtomicU64,
    closed: AtomicBool,
}

impl Inbox {
    fn new(policy: InputPolicy) -> Inbox {
        Inbox {
            items: Mutex::new(VecDeque::new()),
            readable: Notify::new(),
            space: Notify::new(),
            policy,
            dropped: AtomicU64::new(0),
            closed: AtomicBool::new(false),
        }
    }

    async fn push(&self, d: Delivery) {
        match self.policy {
            InputPolicy::KeepNewest => {
                let mut q = self.items.lock().expect("inbox lock");
                if !q.is_empty() {
                    self.dropped.fetch_add(q.len() as u64, Ordering::Relaxed);
                    q.clear();
                }
                q.push_back(d);
            }
            InputPolicy::Fifo { bound } => loop {
                let waiter = self.space.notified();
                {
                    let mut q = self.items.lock().expect("inbox lock");
                    if q.len() < bound.max(1) || self.closed.load(Ordering::SeqCst) {
                        q.push_back(d);
                        break;
                    }
                }
                waiter.await;
            },
        }
        self.readable.notify_one();
    }

    fn try_pop(&self) -> Option<Delivery> {
        let d = self.items.lock().expect("inbox lock").pop_front();
        if d.is_some() {
            self.space.notify_one();
        }
        d
    }

    async fn pop(&self) -> Option<Delivery> {
        loop {
            let waiter = self.readable.notified();
            if let Some(d) = self.try_pop() {
                return Some(d);
            }
            if self.closed.load(Ordering::SeqCst) {
                return None;
            }
            waiter.await;
        }
    }

    fn close(&self) {
        self.closed.store(true, Ordering::SeqCst);
        self.readable.notify_waiters();
        self.readable.notify_one();
        self.space.notify_waiters();
    }
}

// ---------------------------------------------------------------------------------------------
// The shared port core

/// A handler for RPC requests: request Bottle in, reply Bottle out.
pub type RpcHandler = Arc<dyn Fn(Bottle) -> Bottle + Send + Sync>;

/// What a port does with data messages.
#[derive(Clone)]
pub(crate) enum Role {
    /// Output port: data sent to it is acked and ignored; `[add]` allowed.
    Output,
    /// Input port: data goes to the inbox.
    Input(Arc<Inbox>),
    /// RPC server: data goes to the handler, its result is the reply.
    Rpc(RpcHandler, HandlerThread),
}

/// Where an RPC handler runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum HandlerThread {
    /// On a blocking-pool thread: safe for handlers that block, one thread hop per call.
    Blocking,
    /// On the connection's task, as YARP calls a reader on the connection's thread: for quick
    /// handlers; about halves the round trip.
    Inline,
}

/// A connection from another port into this one.
#[derive(Debug)]
struct InputRecord {
    id: u64,
    from: String,
    carrier: Carrier,
    task: tokio::task::AbortHandle,
}

/// A connection from this port to a reader.
#[derive(Debug)]
struct OutputUnit {
    id: u64,
    to: String,
    carrier: Carrier,
    queue: Arc<SendQueue>,
    task: Option<JoinHandle<()>>,
}

/// Counters of one output connection.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OutputInfo {
    /// The reader's port name.
    pub to: String,
    /// The carrier used.
    pub carrier: Carrier,
    /// Messages dropped because the reader was slower than the writer.
    pub dropped: u64,
    /// Messages waiting to be sent.
    pub queued: usize,
}

#[derive(Debug, Default)]
struct State {
    inputs: Vec<InputRecord>,
    outputs: Vec<OutputUnit>,
}

pub(crate) struct Core {
    pub(crate) name: String,
    pub(crate) names: NameClient,
    opts: PortOptions,
    role: Role,
    pub(crate) addr: SocketAddr,
    state: Mutex<State>,
    next_id: AtomicU64,
    shutdown: watch::Sender<bool>,
    /// Rate-limited warnings about misbehaving peers.
    warnings: PeerWarnings,
}

/// The running machinery of a port: its core and its accept task.
pub(crate) struct PortHandle {
    pub(crate) core: Arc<Core>,
    accept: Option<JoinHandle<()>>,
    closed: bool,
}

impl PortHandle {
    /// Registers `name`, listens, announces, and starts accepting.
    pub(crate) async fn open(
        name: &str,
        names: &NameClient,
        opts: PortOptions,
        role: Role,
    ) -> Result<PortHandle, PortError> {
        validate_name(name)?;
        let reg = names.register(name).await?;
        let ip = reg
            .host
            .parse::<IpAddr>()
            .unwrap_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED));
        let listener = match TcpListener::bind(SocketAddr::new(ip, reg.port)).await {
            Ok(l) if reg.port != 0 => l,
            Ok(_) => {
                let l = TcpListener::bind(SocketAddr::new(ip, 0)).await?;
                names
                    .register_at(name, &reg.host, l.local_addr()?.port())
                    .await?;
                l
            }
            Err(e) => {
                // The number the server gave is taken (another program): take any free port
                // and tell the server the real one.
                tracing::debug!(
                    port = name,
                    "cannot bind {}:{}: {e}; using a free port",
                    ip,
                    reg.port
                );
                let l = TcpListener::bind(SocketAddr::new(ip, 0)).await?;
                let real = l.local_addr()?.port();
                names.register_at(name, &reg.host, real).await?;
                l
            }
        };
        let mut addr = listener.local_addr()?;
        if addr.ip().is_unspecified() {
            addr.set_ip(IpAddr::V4(Ipv4Addr::LOCALHOST));
        }
        if let Err(e) = names.announce(name).await {
            tracing::debug!(port = name, "announce failed: {e}");
        }
        let (shutdown, _) = watch::channel(false);
        let core = Arc::new(Core {
            name: name.to_string(),
            names: names.clone(),
            opts,
            role,
            addr,
            state: Mutex::new(State::default()),
            next_id: AtomicU64::new(1),
            shutdown,
            warnings: PeerWarnings::default(),
        });
        let accept = tokio::spawn(accept_loop(core.clone(), listener));
        tracing::debug!(port = name, "active at tcp://{addr}/");
        Ok(PortHandle {
            core,
            accept: Some(accept),
            closed: false,
        })
    }

    /// Closes the port: asks input sources to disconnect, sends `q` to outputs, stops
    /// listening and unregisters.
    pub(crate) async fn close(mut self) -> Result<(), PortError> {
        self.closed = true;
        let core = self.core.clone();
        let _ = core.shutdown.send(true);
        if let Some(a) = self.accept.take() {
            a.abort();
        }
        // Inputs from rooted ports: ask the source to remove its output to us, like YARP.
        let sources: Vec<String> = {
            let st = core.state.lock().expect("state lock");
            st.inputs
                .iter()
                .filter(|i| i.from.starts_with('/'))
                .map(|i| i.from.clone())
                .collect()
        };
        for src in sources {
            let req = AdminRequest::Del(core.name.clone()).to_bottle();
            let r = tokio::time::timeout(
                core.opts.close_timeout,
                super::remote::admin_call(&core.names, &src, &req, core.opts.close_timeout),
            )
            .await;
            if !matches!(r, Ok(Ok(_))) {
                tracing::debug!(port = %core.name, "could not ask {src} to disconnect");
            }
        }
        let inputs = std::mem::take(&mut core.state.lock().expect("state lock").inputs);
        for i in inputs {
            i.task.abort();
        }
        let outputs = std::mem::take(&mut core.state.lock().expect("state lock").outputs);
        for o in outputs {
            close_unit(o, core.opts.close_timeout).await;
        }
        if let Role::Input(inbox) = &core.role {
            inbox.close();
        }
        core.names.unregister(&core.name).await?;
        Ok(())
    }
}

impl Drop for PortHandle {
    fn drop(&mut self) {
        if self.closed {
            return;
        }
        // Dropped without close(): stop every task and unregister in the background.
        let _ = self.core.shutdown.send(true);
        if let Some(a) = self.accept.take() {
            a.abort();
        }
        let mut st = self.core.state.lock().expect("state lock");
        for i in st.inputs.drain(..) {
            i.task.abort();
        }
        for o in st.outputs.drain(..) {
            if let Some(t) = o.task {
                t.abort();
            }
        }
        drop(st);
        if let Role::Input(inbox) = &self.core.role {
            inbox.close();
        }
        if let Ok(rt) = tokio::runtime::Handle::try_current() {
            let names = self.core.names.clone();
            let name = self.core.name.clone();
            rt.spawn(async move {
                let _ = names.unregister(&name).await;
            });
        }
    }
}

async fn close_unit(mut o: OutputUnit, timeout: Duration) {
    o.queue.close();
    if let Some(t) = o.task.take() {
        let abort = t.abort_handle();
        if tokio::time::timeout(timeout, t).await.is_err() {
            abort.abort();
        }
    }
}

async fn accept_loop(core: Arc<Core>, listener: TcpListener) {
    let permits = Arc::new(Semaphore::new(core.opts.max_connections.max(1)));
    let mut shutdown = core.shutdown.subscribe();
    loop {
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(x) => x,
                Err(e) => {
                    tracing::warn!(
                        port = %core.name,
                        "accept failed: {e}; retrying in 50 ms, connections already open are \
                         served (out of file descriptors? raise `ulimit -n`)"
                    );
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = shutdown.changed() => return,
        };
        let Ok(permit) = permits.clone().try_acquire_owned() else {
            // Over the cap: refuse this one connection (close it unread).
            core.warnings.warn(
                &core.name,
                peer.ip(),
                "over the connection cap",
                &format!(
                    "refusing {peer}: {} connections already open (raise PortOptions::max_connections if they are legitimate)",
                    core.opts.max_connections
                ),
            );
            drop(stream);
            continue;
        };
        let core2 = core.clone();
        let id = core.next_id.fetch_add(1, Ordering::Relaxed);
        // The task waits for `go` so that its record (with the abort handle that duplicates and
        // [del] use) exists before it can register its sender.
        let (go_tx, go_rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            let _permit = permit;
            if go_rx.await.is_err() {
                return;
            }
            serve(core2.clone(), stream, peer, id).await;
            core2.forget_input(id);
        });
        core.state
            .lock()
            .expect("state lock")
            .inputs
            .push(InputRecord {
                id,
                from: String::new(),
                carrier: Carrier::Tcp,
                task: task.abort_handle(),
            });
        let _ = go_tx.send(());
    }
}

impl Core {
    /// Records the sender of connection `id`; an older input from the same rooted source is
    /// dropped, as YARP replaces duplicate inputs.
    fn register_input(&self, id: u64, from: &str, carrier: Carrier) {
        let mut st = self.state.lock().expect("state lock");
        if from.starts_with('/') {
            st.inputs.retain(|i| {
                let dup = i.id != id && i.from == from;
                if dup {
                    tracing::debug!(port = %self.name, "input from {from} replaces the older one");
                    i.task.abort();
                }
                !dup
            });
        }
        if let Some(i) = st.inputs.iter_mut().find(|i| i.id == id) {
            i.from = from.to_string();
            i.carrier = carrier;
        }
    }

    fn forget_input(&self, id: u64) {
        self.state
            .lock()
            .expect("state lock")
            .inputs
            .retain(|i| i.id != id);
    }

    fn forget_output(&self, id: u64) {
        self.state
            .lock()
            .expect("state lock")
            .outputs
            .retain(|o| o.id != id);
    }

    /// The input sources and output destinations, as `[list]` shows them.
    fn list(&self, direction: Direction, target: Option<&str>) -> Bottle {
        let st = self.state.lock().expect("state lock");
        let routes: Vec<Route> = match direction {
            Direction::In => st
                .inputs
                .iter()
                .filter(|i| i.from.starts_with('/'))
                .map(|i| Route {
                    from: i.from.clone(),
                    to: self.name.clone(),
                    carrier: i.carrier,
                })
                .collect(),
            Direction::Out => st
                .outputs
                .iter()
                .map(|o| Route {
                    from: self.name.clone(),
                    to: o.to.clone(),
                    carrier: o.carrier,
                })
                .collect(),
        };
        match target {
            None => routes
                .iter()
                .map(|r| match direction {
                    Direction::In => r.from.as_str().into(),
                    Direction::Out => r.to.as_str().into(),
                })
                .collect(),
            Some(t) => routes
                .iter()
                .find(|r| match direction {
                    Direction::In => r.from == t,
                    Direction::Out => r.to == t,
                })
                .map(Route::describe)
                .unwrap_or_default(),
        }
    }

    /// Connects a new output to `dest` (`[add]`): YARP's text for the success.
    pub(crate) async fn add_output(
        self: &Arc<Self>,
        dest: &str,
        carrier: Option<&str>,
    ) -> Result<String, RouteError> {
        if !matches!(self.role, Role::Output) {
            return Err(RouteError::OutputsNotAllowed);
        }
        let (prefix, name) = admin::split_destination(dest);
        let shown = match carrier {
            Some(c) => format!("{c}:/{dest}"),
            None => dest.to_string(),
        };
        let carrier_name = carrier.map(str::to_string).or(prefix);
        let carrier = match super::connection::carrier_or_tcp(carrier_name.as_deref()) {
            Some(c) => c,
            None => {
                return Err(RouteError::UnsupportedCarrier {
                    shown,
                    carrier: carrier_name.unwrap_or_default(),
                })
            }
        };
        let reg = match self.names.query(&name).await {
            Ok(Some(r)) => r,
            _ => return Err(RouteError::UnknownDestination { shown }),
        };
        // Re-connecting replaces the existing output, as YARP does.
        self.remove_output(&name).await.ok();
        let conn = match Connection::connect(
            registration_addr(&reg),
            carrier,
            &self.name,
            self.opts.limits,
            self.opts.connect_timeout,
        )
        .await
        {
            Ok(c) => c,
            Err(e) => {
                tracing::debug!(port = %self.name, "cannot connect to {name}: {e}");
                return Err(RouteError::CannotConnect { shown, source: e });
            }
        };
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let queue = Arc::new(SendQueue::new(self.opts.reader_queue));
        let task = tokio::spawn(run_output(
            Arc::downgrade(self),
            id,
            name.clone(),
            conn,
            queue.clone(),
        ));
        self.state
            .lock()
            .expect("state lock")
            .outputs
            .push(OutputUnit {
                id,
                to: name.clone(),
                carrier,
                queue,
                task: Some(task),
            });
        tracing::debug!(port = %self.name, "sending output to {name} using {carrier}");
        Ok(admin::added_text(&self.name, &shown))
    }

    /// Removes the output to `dest` (sends `q`): YARP's text for the success.
    pub(crate) async fn remove_output(&self, dest: &str) -> Result<String, RouteError> {
        let unit = {
            let mut st = self.state.lock().expect("state lock");
            let at = st.outputs.iter().position(|o| o.to == dest);
            at.map(|i| st.outputs.remove(i))
        };
        match unit {
            Some(u) => {
                close_unit(u, self.opts.close_timeout).await;
                Ok(admin::removed_output_text(&self.name, dest))
            }
            None => Err(RouteError::NoSuchOutput(dest.to_string())),
        }
    }

    /// Drops the input from `src`: YARP's text for the success.
    fn remove_input(&self, src: &str) -> Result<String, RouteError> {
        let mut st = self.state.lock().expect("state lock");
        let before = st.inputs.len();
        st.inputs.retain(|i| {
            let hit = i.from == src;
            if hit {
                i.task.abort();
            }
            !hit
        });
        if st.inputs.len() < before {
            Ok(admin::removed_input_text(src, &self.name))
        } else {
            Err(RouteError::NoSuchInput(src.to_string()))
        }
    }

    async fn admin(self: &Arc<Self>, request: &Bottle) -> Bottle {
        match AdminRequest::parse(request) {
            AdminRequest::Ver => admin::ver_reply(),
            AdminRequest::Help => admin::help_reply(),
            AdminRequest::Add { dest, carrier } => {
                match self.add_output(&dest, carrier.as_deref()).await {
                    Ok(t) => admin::status_reply(true, &t),
                    Err(e) => admin::status_reply(false, &e.to_string()),
                }
            }
            AdminRequest::Del(name) => {
                let out = self.remove_output(&name).await;
                let inp = self.remove_input(&name);
                admin::del_reply(out, inp)
            }
            AdminRequest::List { direction, target } => self.list(direction, target.as_deref()),
            AdminRequest::PropGet(_) => Bottle::new(),
            AdminRequest::Unknown(_) => admin::unknown_reply(),
        }
    }

    /// The `*` description, one CR LF line each.
    fn describe(&self) -> String {
        let mut s = format!("This is {} at tcp://{}/\r\n", self.name, self.addr);
        let st = self.state.lock().expect("state lock");
        if st.outputs.is_empty() {
            s.push_str("There are no outgoing connections\r\n");
        }
        for o in &st.outputs {
            s.push_str(&format!(
                "There is an output connection from {} to {} using {}\r\n",
                self.name, o.to, o.carrier
            ));
        }
        let inputs: Vec<&InputRecord> = st
            .inputs
            .iter()
            .filter(|i| i.from.starts_with('/'))
            .collect();
        if inputs.is_empty() {
            s.push_str("There are no incoming connections\r\n");
        }
        for i in inputs {
            s.push_str(&format!(
                "There is an input connection from {} to {} using {}\r\n",
                i.from, self.name, i.carrier
            ));
        }
        s
    }
}

const TEXT_HELP: &str = "This is a YARP port. Here are the commands you can use:\r\n\
d   send data (a Bottle on the next line), reply wanted\r\n\
D   send data, no reply\r\n\
a   send an administrative Bottle on the next line ([help] lists them)\r\n\
*   describe this port\r\n\
/port      add an output to /port\r\n\
!/port     remove the output to /port\r\n\
~/port     remove the input from /port\r\n\
q   close this connection\r\n";

/// Serves one accepted connection until it closes or misbehaves.
async fn serve(core: Arc<Core>, stream: TcpStream, peer: SocketAddr, id: u64) {
    let mut conn = match Connection::accept(
        stream,
        core.addr.port(),
        core.opts.limits,
        core.opts.handshake_timeout,
    )
    .await
    {
        Ok(c) => c,
        Err(ConnectionError::Closed) => return, // a probe (`yarp exists`, `yarp clean`)
        Err(e) => {
            core.warnings.warn(
                &core.name,
                peer.ip(),
                e.kind(),
                &format!(
                    "refusing connection from {peer}: {e}; the port keeps serving the others \
                     (check that {peer} speaks YARP: tcp, fast_tcp or text carrier)"
                ),
            );
            return;
        }
    };
    let source = conn.sender_port().to_string();
    let carrier = conn.carrier();
    core.register_input(id, &source, carrier);
    if source.starts_with('/') {
        tracing::debug!(port = %core.name, "receiving input from {source} using {carrier}");
    }
    loop {
        let msg = match conn.read_message().await {
            Ok(m) => m,
            Err(ConnectionError::Closed) => break,
            Err(e) => {
                core.warnings.warn(
                    &core.name,
                    peer.ip(),
                    e.kind(),
                    &format!(
                        "dropping connection from {source} ({peer}): {e}; messages already \
                         received are kept, {source} must connect again (check what it sends)"
                    ),
                );
                break;
            }
        };
        match handle(&core, &mut conn, &source, msg).await {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                core.warnings.warn(
                    &core.name,
                    peer.ip(),
                    e.kind(),
                    &format!(
                        "dropping connection from {source} ({peer}): {e}; messages already \
                         received are kept, {source} must connect again (check what it sends)"
                    ),
                );
                break;
            }
        }
    }
    if source.starts_with('/') {
        tracing::debug!(port = %core.name, "removing input from {source}");
    }
    conn.shutdown().await;
}

/// Handles one message; `Ok(false)` ends the connection.
async fn handle(
    core: &Arc<Core>,
    conn: &mut Connection,
    source: &str,
    msg: Incoming,
) -> Result<bool, ConnectionError> {
    let text = conn.carrier().is_text();
    match msg.command {
        PortCommand::Data { reply, envelope } => {
            let answer = match &core.role {
                Role::Input(inbox) => {
                    let stamp = envelope
                        .as_deref()
                        .and_then(Stamp::parse)
                        .filter(Stamp::is_valid);
                    inbox
                        .push(Delivery {
                            body: msg.body,
                            envelope,
                            stamp,
                            source: source.to_string(),
                            carrier: conn.carrier(),
                            arrival: SystemTime::now(),
                        })
                        .await;
                    Bottle::new()
                }
                Role::Rpc(handler, thread) => {
                    let request =
                        super::connection::decode_bottle(msg.body, core.opts.limits.bottle).await?;
                    let panicked = || Bottle::new().with("error").with("rpc handler panicked");
                    match thread {
                        HandlerThread::Inline => {
                            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                                handler(request)
                            }))
                            .unwrap_or_else(|_| panicked())
                        }
                        HandlerThread::Blocking => {
                            let h = handler.clone();
                            tokio::task::spawn_blocking(move || h(request))
                                .await
                                .unwrap_or_else(|_| panicked())
                        }
                    }
                }
                Role::Output => Bottle::new(),
            };
            // Always answer a `d` on a reply-capable carrier, so the sender never waits.
            if reply {
                conn.write_reply_and_ack(&answer).await?;
            } else {
                conn.write_ack().await?;
            }
        }
        PortCommand::Admin => {
            let request = super::connection::decode_bottle(msg.body, core.opts.limits.bottle).await;
            let reply = match request {
                Ok(b) => core.admin(&b).await,
                Err(_) => admin::unknown_reply(),
            };
            conn.write_reply_and_ack(&reply).await?;
        }
        PortCommand::Quit => {
            conn.write_ack().await?;
            return Ok(false);
        }
        PortCommand::Reverse => {
            if text {
                conn.write_text("Reverse connections are not supported by this port.\r\n")
                    .await?;
            }
            conn.write_ack().await?;
            return Ok(false);
        }
        PortCommand::AddOutput(dest) => {
            let r = core.add_output(&dest, None).await;
            if text {
                conn.write_text(&format!("{}\r\n", r.unwrap_or_else(|e| e.to_string())))
                    .await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::RemoveOutput(dest) => {
            let r = core.remove_output(&dest).await;
            if text {
                conn.write_text(&format!("{}\r\n", r.unwrap_or_else(|e| e.to_string())))
                    .await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::RemoveInput(src) => {
            let r = core.remove_input(&src);
            if text {
                conn.write_text(&format!("{}\r\n", r.unwrap_or_else(|e| e.to_string())))
                    .await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::Describe => {
            if text {
                conn.write_text(&core.describe()).await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::Help => {
            if text {
                conn.write_text(TEXT_HELP).await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::Unknown(_) => {
            if text {
                conn.write_text("Port command not understood.\r\n").await?;
            }
            conn.write_ack().await?;
        }
    }
    Ok(true)
}

/// One reader's task: sends queued messages in order, awaiting the ack of each on tcp; on close
/// drains the queue and sends `q`.
async fn run_output(
    core: std::sync::Weak<Core>,
    id: u64,
    to: String,
    mut conn: Connection,
    queue: Arc<SendQueue>,
) {
    let port = core.upgrade().map(|c| c.name.clone()).unwrap_or_default();
    let result: Result<(), ConnectionError> = async {
        loop {
            let waiter = queue.notify.notified();
            if let Some(m) = queue.pop() {
                let r = if conn.carrier().requires_ack() {
                    // One message, then its ack: YARP's only flow control.
                    let blocks: Vec<&[u8]> =
                        m.payload.blocks().iter().map(|b| b.as_ref()).collect();
                    async {
                        conn.write_message(&m.command, &blocks).await?;
                        conn.read_ack().await
                    }
                    .await
                } else {
                    // No acks: whatever else is queued goes out in the same write.
                    send_batch(&mut conn, &queue, m).await
                };
                queue.sent();
                r?;
                continue;
            }
            if queue.closing.load(Ordering::SeqCst) {
                return Ok(());
            }
            tokio::select! {
                _ = waiter => {}
                r = conn.readable() => r?,
            }
        }
    }
    .await;
    match result {
        Ok(()) => {
            if let Err(e) = conn.close().await {
                tracing::debug!(port = %port, "closing output to {to}: {e}");
            }
        }
        Err(ConnectionError::Closed) => {
            tracing::info!(port = %port, "reader {to} went away");
        }
        Err(ConnectionError::Io(e))
            if matches!(
                e.kind(),
                std::io::ErrorKind::ConnectionReset
                    | std::io::ErrorKind::BrokenPipe
                    | std::io::ErrorKind::ConnectionAborted
            ) =>
        {
            // A reader killed or closed without saying goodbye (a recorder stopped with
            // Ctrl-C): as normal an end as `Closed`, but worth a line, since what was still
            // queued for it is gone.
            tracing::warn!(
                port = %port,
                "reader {to} went away ({e}): output to it stopped, other readers are not \
                 affected; nothing to do unless it should still receive (then connect it again)"
            );
        }
        Err(e) => {
            tracing::warn!(
                port = %port,
                "dropping output to {to}: {e}; other readers are not affected; connect it again \
                 (`careful yarp connect`) once the reader is fixed"
            );
        }
    }
    let dropped = queue.dropped.load(Ordering::Relaxed);
    if dropped > 0 {
        tracing::info!(port = %port, "output to {to} dropped {dropped} messages for a slow reader");
    }
    if let Some(c) = core.upgrade() {
        c.forget_output(id);
    }
}

/// Most bytes coalesced into one write on carriers without acks.
const BATCH_BYTES: usize = 256 * 1024;

/// Bodies larger than this are written from their own buffers rather than copied into a batch.
const SMALL_BODY: usize = 16 * 1024;

/// Writes `first` and whatever else is queued, small messages coalesced into writes of up to
/// [`BATCH_BYTES`] (carriers without acks only; the receiver sees the same message sequence).
async fn send_batch(
    conn: &mut Connection,
    queue: &SendQueue,
    first: Arc<Outgoing>,
) -> Result<(), ConnectionError> {
    let mut buf = Vec::new();
    let mut next = Some(first);
    while let Some(m) = next.take() {
        let blocks: Vec<&[u8]> = m.payload.blocks().iter().map(|b| b.as_ref()).collect();
        if m.payload.len() > SMALL_BODY && !conn.carrier().is_text() {
            if !buf.is_empty() {
                conn.write_encoded(&buf).await?;
                buf.clear();
            }
            conn.write_message(&m.command, &blocks).await?;
        } else {
            conn.encode_message(&m.command, &blocks, &mut buf)?;
            if buf.len() >= BATCH_BYTES {
                conn.write_encoded(&buf).await?;
                buf.clear();
            }
        }
        next = queue.pop();
    }
    if !buf.is_empty() {
        conn.write_encoded(&buf).await?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Output port

/// A port that writes to any number of readers.
///
/// Each reader has its own task and a bounded queue ([`PortOptions::reader_queue`]): a slow
/// reader loses its oldest messages (counted, logged once) and never holds up the others or
/// grows memory. `write` never blocks.
pub struct OutputPort {
    handle: PortHandle,
    stamp: Mutex<Option<String>>,
}

impl OutputPort {
    /// Opens (registers, listens, announces) an output port called `name`.
    pub async fn open(
        name: &str,
        names: &NameClient,
        opts: PortOptions,
    ) -> Result<OutputPort, PortError> {
        Ok(OutputPort {
            handle: PortHandle::open(name, names, opts, Role::Output).await?,
            stamp: Mutex::new(None),
        })
    }

    /// The port's name.
    pub fn name(&self) -> &str {
        &self.handle.core.name
    }

    /// The address the port listens on.
    pub fn addr(&self) -> SocketAddr {
        self.handle.core.addr
    }

    /// Connects this port to the reader `dest` with `carrier` (what `yarp connect` asks).
    pub async fn connect(&self, dest: &str, carrier: Carrier) -> Result<(), PortError> {
        self.handle
            .core
            .add_output(dest, Some(carrier.name()))
            .await
            .map(|_| ())
            .map_err(PortError::Route)
    }

    /// Removes the output to `dest` (it receives `q`).
    pub async fn disconnect(&self, dest: &str) -> Result<(), PortError> {
        self.handle
            .core
            .remove_output(dest)
            .await
            .map(|_| ())
            .map_err(PortError::Route)
    }

    /// Sends a message to every reader, with `stamp` as its envelope (none if `None`).
    ///
    /// The envelope belongs to this one message (YARP's `setEnvelope` is sticky until replaced;
    /// pass the Stamp on every write to get the same wire traffic).
    pub fn write(&self, payload: impl Into<Payload>, stamp: Option<Stamp>) {
        self.write_with_envelope(payload, stamp.map(|s| s.to_envelope()));
    }

    /// Sends a message with a raw envelope text (any Portable's text form). As YARP does, the
    /// text is cut at its first control character, so it always fits on the command line.
    pub fn write_with_envelope(&self, payload: impl Into<Payload>, envelope: Option<String>) {
        let envelope = envelope.map(|mut e| {
            if let Some(at) = e.find(|c: char| (c as u32) < 32) {
                e.truncate(at);
            }
            e
        });
        let payload = payload.into();
        if payload.is_empty() {
            // YARP would read the next message's bytes as this one's body.
            tracing::warn!(
                port = %self.name(),
                "not sending an empty message (YARP would take the next message for its body): \
                 skipped, nothing else lost; write at least one value"
            );
            return;
        }
        *self.stamp.lock().expect("stamp lock") = envelope.clone();
        let m = Arc::new(Outgoing {
            command: PortCommand::data_with(false, envelope),
            payload,
        });
        let st = self.handle.core.state.lock().expect("state lock");
        for o in &st.outputs {
            if o.queue.push(m.clone()) {
                tracing::warn!(
                    port = %self.name(), reader = %o.to,
                    "reader is slower than the writer: dropping its oldest messages (logged once, \
                     counted in the output's `dropped`); to lose none, make the reader faster, \
                     give it a longer queue, or let the writer wait for it"
                );
            }
        }
    }

    /// The envelope text of the last message written.
    pub fn last_envelope(&self) -> Option<String> {
        self.stamp.lock().expect("stamp lock").clone()
    }

    /// The current readers and their counters.
    pub fn outputs(&self) -> Vec<OutputInfo> {
        let st = self.handle.core.state.lock().expect("state lock");
        st.outputs
            .iter()
            .map(|o| OutputInfo {
                to: o.to.clone(),
                carrier: o.carrier,
                dropped: o.queue.dropped.load(Ordering::Relaxed),
                queued: o.queue.len(),
            })
            .collect()
    }

    /// Waits until every reader has been sent everything queued (and, on tcp, acked it), up
    /// to `timeout`. Returns whether that happened.
    pub async fn flush(&self, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let pending: usize = {
                let st = self.handle.core.state.lock().expect("state lock");
                st.outputs.iter().map(|o| o.queue.pending()).sum()
            };
            if pending == 0 {
                return true;
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    /// Closes the port: remaining queued messages are sent, each reader gets `q`, the name is
    /// unregistered.
    pub async fn close(self) -> Result<(), PortError> {
        self.handle.close().await
    }
}

// ---------------------------------------------------------------------------------------------
// Input port

/// A port that receives from any number of writers, with BufferedPort semantics
/// ([`InputPolicy`]). Refuses `[add]` (`Outputs not allowed`), replies to `d` with an empty
/// Bottle, and replaces an input when the same source connects again.
pub struct InputPort {
    handle: PortHandle,
    inbox: Arc<Inbox>,
}

impl InputPort {
    /// Opens (registers, listens, announces) an input port called `name`.
    pub async fn open(
        name: &str,
        names: &NameClient,
        opts: PortOptions,
    ) -> Result<InputPort, PortError> {
        let inbox = Arc::new(Inbox::new(opts.input_policy));
        let handle = PortHandle::open(name, names, opts, Role::Input(inbox.clone())).await?;
        Ok(InputPort { handle, inbox })
    }

    /// The port's name.
    pub fn name(&self) -> &str {
        &self.handle.core.name
    }

    /// The address the port listens on.
    pub fn addr(&self) -> SocketAddr {
        self.handle.core.addr
    }

    /// The next message; `None` once the port is closed.
    pub async fn read(&self) -> Option<Delivery> {
        self.inbox.pop().await
    }

    /// The next message if one is waiting.
    pub fn try_read(&self) -> Option<Delivery> {
        self.inbox.try_pop()
    }

    /// The next message, waiting at most `timeout`.
    pub async fn read_timeout(&self, timeout: Duration) -> Option<Delivery> {
        tokio::time::timeout(timeout, self.read())
            .await
            .ok()
            .flatten()
    }

    /// Messages dropped because newer ones arrived before they were read (KeepNewest).
    pub fn dropped(&self) -> u64 {
        self.inbox.dropped.load(Ordering::Relaxed)
    }

    /// Names of the ports currently writing to this one.
    pub fn sources(&self) -> Vec<String> {
        self.handle
            .core
            .list(Direction::In, None)
            .iter()
            .filter_map(|v| v.as_str().map(str::to_string))
            .collect()
    }

    /// Asks the port `src` to connect to this one with `carrier` (`yarp read /me SRC`).
    pub async fn connect_from(&self, src: &str, carrier: Carrier) -> Result<(), PortError> {
        super::remote::connect(&self.handle.core.names, src, self.name(), Some(carrier)).await
    }

    /// Closes the port: sources are asked to disconnect, the name is unregistered, and
    /// pending `read`s return `None`.
    pub async fn close(self) -> Result<(), PortError> {
        self.handle.close().await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert!(validate_name("/a/b").is_ok());
        assert!(validate_name("a").is_err());
        assert!(validate_name("/a/").is_err());
        assert!(validate_name("/a b").is_err());
    }

    #[test]
    fn slow_reader_queue_drops_oldest() {
        let q = SendQueue::new(2);
        let m = |k: i32| {
            Arc::new(Outgoing {
                command: PortCommand::data(),
                payload: Payload::from(Bottle::new().with(k)),
            })
        };
        assert!(!q.push(m(1)));
        assert!(!q.push(m(2)));
        assert!(q.push(m(3)));
        assert!(!q.push(m(4)));
        assert_eq!(q.dropped.load(Ordering::Relaxed), 2);
        let first = q.pop().unwrap();
        assert_eq!(
            Bottle::decode(&first.payload.blocks()[0]).unwrap(),
            Bottle::new().with(3)
        );
    }
}

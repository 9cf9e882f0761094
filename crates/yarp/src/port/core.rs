//! The port itself (YARP's `PortCore`): registration, the listening socket and its connection
//! cap, the table of input and output connections, admin requests and the legacy text
//! commands, and clean close.

use super::http_unit::{HttpReader, HttpSettings};
use super::input_unit::{serve, InputRecord};
use super::output_unit::{close_unit, run_output, Link, OutputUnit};
use super::queue::{Inbox, SendQueue};
use super::PortOptions;
use crate::connection::Connection;
use crate::nameclient::NameClient;
use crate::remote::{registration_addr, validate_name, PortError, RouteError};
use crate::udp::UdpOutput;
use crate::warnings::PeerWarnings;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::{watch, Semaphore};
use tokio::task::JoinHandle;
use yarp_proto::admin::{self, AdminRequest, Direction, Route};
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;

/// The carriers a port says it offers and accepts (`set NAME offers …`): those it speaks, and
/// a browser's.
const OFFERED_CARRIERS: [&str; 6] = ["tcp", "fast_tcp", "text", "text_ack", "udp", "http"];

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

/// The connections of a port.
#[derive(Debug, Default)]
pub(crate) struct State {
    pub(crate) inputs: Vec<InputRecord>,
    pub(crate) outputs: Vec<OutputUnit>,
    /// Browsers reading an output port's images (`GET /?action=stream`).
    pub(crate) http_readers: Vec<HttpReader>,
}

pub(crate) struct Core {
    pub(crate) name: String,
    pub(crate) names: NameClient,
    pub(crate) opts: PortOptions,
    pub(crate) role: Role,
    pub(crate) addr: SocketAddr,
    pub(crate) state: Mutex<State>,
    pub(crate) next_id: AtomicU64,
    pub(crate) shutdown: watch::Sender<bool>,
    /// Rate-limited warnings about misbehaving peers.
    pub(crate) warnings: PeerWarnings,
    /// What the udp inputs received and lost.
    pub(crate) udp: crate::udp::UdpCounters,
    /// What the port's owner installed for browsers: its pages, an image encoder.
    pub(crate) http: Mutex<HttpSettings>,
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
        // What YARP's client tells the server after registering (§1.5): carriers, addresses
        // (for `/net=` queries), process; each on its own connection, failures only logged.
        names.send_port_properties(name, &OFFERED_CARRIERS).await;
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
            udp: Default::default(),
            http: Mutex::new(HttpSettings::default()),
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
                crate::remote::admin_call(&core.names, &src, &req, core.opts.close_timeout),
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
    /// Installs the owner's handler for browsers' requests.
    pub(crate) fn set_http_handler(&self, handler: crate::http::HttpHandler) {
        self.http.lock().expect("http lock").handler = Some(handler);
    }

    /// Records the sender of connection `id`; an older input from the same rooted source is
    /// dropped, as YARP replaces duplicate inputs.
    pub(crate) fn register_input(&self, id: u64, from: &str, carrier: Carrier) {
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

    pub(crate) fn forget_input(&self, id: u64) {
        self.state
            .lock()
            .expect("state lock")
            .inputs
            .retain(|i| i.id != id);
    }

    pub(crate) fn forget_output(&self, id: u64) {
        self.state
            .lock()
            .expect("state lock")
            .outputs
            .retain(|o| o.id != id);
    }

    /// The input sources and output destinations, as `[list]` shows them.
    pub(crate) fn list(&self, direction: Direction, target: Option<&str>) -> Bottle {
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
        let carrier = match crate::connection::carrier_or_tcp(carrier_name.as_deref()) {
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
        let link = if carrier == Carrier::Udp {
            match UdpOutput::open(conn, self.opts.udp_pacing).await {
                Ok(u) => Link::Datagrams(u),
                Err(e) => return Err(RouteError::CannotConnect { shown, source: e }),
            }
        } else {
            Link::Stream(Box::new(conn))
        };
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let queue = Arc::new(SendQueue::new(self.opts.reader_queue));
        let task = tokio::spawn(run_output(
            Arc::downgrade(self),
            id,
            name.clone(),
            link,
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
    pub(crate) fn remove_input(&self, src: &str) -> Result<String, RouteError> {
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

    pub(crate) async fn admin(self: &Arc<Self>, request: &Bottle) -> Bottle {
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
    pub(crate) fn describe(&self) -> String {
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

//! An embedded YARP name server (what `yarpserver` does, `docs/yarp-protocol.md` §1.2–1.4), on
//! tokio.
//!
//! One listening socket serves the three ways clients talk to a name server:
//! (A)/(B) the `NAME_SER` carrier (raw `NAME_SERVER …` lines and YARP's `name_ser` Bottles are
//! the same bytes on the server side), and (C) the ordinary port protocol: the `CONNACK`/`CONNECT`
//! text carriers and the `tcp`/`fast_tcp` binary carriers carrying a `d` data message. All
//! decisions live in the sans-IO [`NameDb`], the framing in the shared sans-IO codecs
//! ([`yarp_proto::carrier`], [`yarp_proto::command`], the text [`LineReader`]); this module
//! only moves bytes and bounds them.
//!
//! Every read is bounded (line length, message size, what the parsed request may cost), a
//! connection must finish its handshake (carrier magic, sender, and for `NAME_SER` the first
//! request) within [`NameServerConfig::handshake_timeout`], a peer that sends something
//! malformed loses only its own connection (with a rate-limited `tracing` warning), and the
//! number of concurrent connections is capped high ([`DEFAULT_MAX_CONNECTIONS`]): an idle
//! established connection is legitimate (a client between requests) and costs little
//! ([`DEFAULT_MAX_CONNECTIONS`] says how much).

use crate::connection::{parse_text_bottle, rejoin, PARSE_OFF_WORKER};
use crate::warnings::PeerWarnings;
use bytes::{Bytes, BytesMut};
use std::io;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, ToSocketAddrs};
use tokio::sync::{watch, Semaphore};
use tokio::task::JoinSet;
use tokio::time::Instant;
use tracing::{debug, info, warn};
use yarp_proto::address::AddressWanted;
use yarp_proto::bottle::{Bottle, BottleLimits, DecodeError, Vocab};
use yarp_proto::carrier::{
    decode_message, decode_sender_name, encode_header_reply, sender_port_name, Carrier, FrameError,
    Limits, Progress, TCP_ACK, TEXT_ACK,
};
use yarp_proto::command::{CommandError, PortCommand};
use yarp_proto::name_db::{HolderProbe, NameDb, NameDbError};
use yarp_proto::names::{
    Command, FramingError, LineReader, NameSerFilter, Registration, Reply, Request,
    DEFAULT_NAMESPACE,
};

/// Largest read-buffer growth per read call on the tcp carriers.
const READ_CHUNK: usize = 64 * 1024;

/// Bytes read at once from a text connection (into a buffer that exists only during the read,
/// so an idle connection holds none).
const TEXT_READ: usize = 8 * 1024;

/// Default most connections served at once: an idle one costs about 2.6 KB (1,000 held open on
/// `careful yarp server`: the repository's `benches/hostile_peers.rs`, "idle connections"), so
/// thousands cost little, and clients that keep a connection open between requests never lock
/// the others out.
pub const DEFAULT_MAX_CONNECTIONS: usize = 4096;

/// Settings of an embedded name server.
#[derive(Clone, Debug)]
pub struct NameServerConfig {
    /// The server's own port name (`/root` unless a namespace says otherwise).
    pub namespace: String,
    /// The IP put in the server's own registration; default: the bound IP, or for a socket
    /// bound to all interfaces the address [`crate::addr::own_address`] chooses (with
    /// [`NameServerConfig::ip_prefix`]): the first of an interface that is neither loopback
    /// nor a container's or bridge's (yarp#2457), else 127.0.0.1.
    pub registered_host: Option<String>,
    /// A `YARP_IP`-style prefix for the address the server chooses for itself (see
    /// [`NameServerConfig::registered_host`]); one that matches no address makes binding fail.
    pub ip_prefix: Option<String>,
    /// Before a `register` from one host replaces a name held by a port on another, the server
    /// makes one connect attempt to the holder's address, bounded by this; if the holder
    /// accepts, the registration is refused and the log names the holder (yarp#2520). A holder
    /// that does not answer, or one on the requester's own host, is replaced as YARP does.
    /// `None`: never probe, always replace (yarpserver's behaviour). Default 300 ms.
    pub holder_probe: Option<Duration>,
    /// Base P of the number range P+2…P+9999; default: the bound port.
    pub allocation_base: Option<u16>,
    /// The port number put in the server's own registration; default: the bound port (set it
    /// when clients reach the server through a forwarded port).
    pub registered_port: Option<u16>,
    /// Longest text line accepted, in bytes.
    pub max_line: usize,
    /// Largest message accepted (a tcp payload, a multi-line text Bottle), in bytes.
    pub max_message: usize,
    /// Most connections served at once; more are closed at accept.
    pub max_connections: usize,
    /// How long a new connection may take over its handshake: the 8-byte carrier header, the
    /// sender name or line, and for `NAME_SER` the first request (trickling it does not help).
    pub handshake_timeout: Duration,
    /// What one parsed request may cost (nesting, values, memory).
    pub bottle_limits: BottleLimits,
    /// How long a connection may stay silent between messages (`None`: forever, as YARP).
    pub idle_timeout: Option<Duration>,
    /// How long one reply may take to be written (a peer that never reads is dropped).
    pub write_timeout: Duration,
    /// Answer `yarp detect`'s multicast queries for the namespace ([`crate::discovery`]), as
    /// `yarpserver` does; where multicast cannot be joined the server serves without.
    pub discovery: bool,
}

impl Default for NameServerConfig {
    fn default() -> Self {
        NameServerConfig {
            namespace: DEFAULT_NAMESPACE.to_string(),
            registered_host: None,
            ip_prefix: None,
            holder_probe: Some(Duration::from_millis(300)),
            allocation_base: None,
            registered_port: None,
            max_line: 64 * 1024,
            max_message: 16 * 1024 * 1024,
            max_connections: DEFAULT_MAX_CONNECTIONS,
            handshake_timeout: Duration::from_secs(10),
            bottle_limits: BottleLimits::default(),
            idle_timeout: None,
            write_timeout: Duration::from_secs(30),
            discovery: true,
        }
    }
}

/// Entry point: binds an embedded name server.
pub struct NameServer;

impl NameServer {
    /// Binds a name server with default settings and starts serving.
    pub async fn bind(addr: impl ToSocketAddrs) -> io::Result<NameServerHandle> {
        NameServer::bind_with(addr, NameServerConfig::default()).await
    }

    /// Binds a name server with the given settings and starts serving.
    pub async fn bind_with(
        addr: impl ToSocketAddrs,
        config: NameServerConfig,
    ) -> io::Result<NameServerHandle> {
        let listener = TcpListener::bind(addr).await?;
        let local_addr = listener.local_addr()?;
        let host = match &config.registered_host {
            Some(h) => h.clone(),
            None if local_addr.ip().is_unspecified() => own_host(local_addr, &config)?,
            None => local_addr.ip().to_string(),
        };
        let base = config.allocation_base.unwrap_or(local_addr.port());
        let own_port = config.registered_port.unwrap_or(local_addr.port());
        let db = Arc::new(Mutex::new(NameDb::with_base(
            &config.namespace,
            &host,
            own_port,
            base,
        )));
        let (stop_tx, stop_rx) = watch::channel(false);
        let ctx = Arc::new(Context {
            db: db.clone(),
            config,
            local_port: local_addr.port(),
            own_host: host,
            own_port,
            warnings: PeerWarnings::default(),
            loopback_noted: AtomicBool::new(false),
        });
        if ctx.config.discovery {
            let iface = match local_addr.ip() {
                IpAddr::V4(ip) => ip,
                IpAddr::V6(_) => std::net::Ipv4Addr::UNSPECIFIED,
            };
            let (ns, own_db) = (ctx.config.namespace.clone(), db.clone());
            let own = move || {
                let db = lock(&own_db);
                db.lookup(db.namespace())
            };
            let stop = stop_rx.clone();
            tokio::spawn(async move {
                if let Err(e) = crate::discovery::answer(ns, iface, own, stop).await {
                    debug!("name server: not answering multicast discovery on {iface}: {e}");
                }
            });
        }
        let task = tokio::spawn(accept_loop(listener, ctx, stop_rx));
        Ok(NameServerHandle {
            local_addr,
            stop: stop_tx,
            task,
            db,
        })
    }
}

/// The address a server bound to all interfaces registers itself at: this host's, chosen as a
/// port's is ([`crate::addr::own_address`]: no loopback, no docker or other bridge unless the
/// prefix names it).
fn own_host(local_addr: SocketAddr, config: &NameServerConfig) -> io::Result<String> {
    let wanted = AddressWanted::new(None, config.ip_prefix.clone());
    let (own, warning) = crate::addr::own_address_or_loopback(&wanted)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
    match warning {
        Some(w) => warn!(
            "name server bound to {local_addr}: {w} (give --ip the address other hosts should use)"
        ),
        None => info!(
            "name server bound to {local_addr}: registering itself at {} ({}), which other hosts \
             can reach",
            own.ip, own.interface
        ),
    }
    Ok(own.ip.to_string())
}

/// A running embedded name server. Dropping the handle stops it (like [`NameServerHandle::shutdown`]
/// without waiting).
pub struct NameServerHandle {
    local_addr: SocketAddr,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
    db: Arc<Mutex<NameDb>>,
}

impl NameServerHandle {
    /// The address the server listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The current registration of `name` (what `query` would answer).
    pub fn lookup(&self, name: &str) -> Option<Registration> {
        lock(&self.db).lookup(name)
    }

    /// All registered names, in `list` order.
    pub fn names(&self) -> Vec<String> {
        lock(&self.db).names()
    }

    /// Stops accepting, closes every open connection and waits until all are gone.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
    }

    /// Waits until the server stops by itself (only a panic in its accept loop does that);
    /// use [`NameServerHandle::shutdown`] to stop it.
    pub async fn wait(self) {
        let _ = self.task.await;
    }
}

fn lock(db: &Mutex<NameDb>) -> std::sync::MutexGuard<'_, NameDb> {
    // A panic while holding the lock cannot leave the database half-updated in a way that
    // matters more than stopping service, so keep serving.
    db.lock().unwrap_or_else(|e| e.into_inner())
}

struct Context {
    db: Arc<Mutex<NameDb>>,
    config: NameServerConfig,
    local_port: u16,
    /// The server's own registered address, for the `*` description.
    own_host: String,
    own_port: u16,
    /// Rate-limited warnings about misbehaving peers.
    warnings: PeerWarnings,
    /// Whether the log has said that loopback clients are registered as [`Context::own_host`].
    loopback_noted: AtomicBool,
}

async fn accept_loop(listener: TcpListener, ctx: Arc<Context>, mut stop: watch::Receiver<bool>) {
    let permits = Arc::new(Semaphore::new(ctx.config.max_connections.max(1)));
    let mut conns = JoinSet::new();
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            Some(_) = conns.join_next(), if !conns.is_empty() => {}
            accepted = listener.accept() => {
                let (stream, peer) = match accepted {
                    Ok(x) => x,
                    Err(e) => {
                        // Out of file descriptors and the like: back off briefly, keep serving.
                        warn!(
                            "name server: accept failed: {e}; retrying in 50 ms, connections \
                             already open are served (out of file descriptors? raise `ulimit -n`)"
                        );
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                let Ok(permit) = permits.clone().try_acquire_owned() else {
                    ctx.warnings.warn(
                        "name server",
                        peer.ip(),
                        "over the connection cap",
                        &format!(
                            "{} connections open, refusing {peer} (raise --max-connections if they are legitimate)",
                            ctx.config.max_connections
                        ),
                    );
                    drop(stream);
                    continue;
                };
                let ctx = ctx.clone();
                // Shutdown aborts these tasks through the JoinSet; the permit goes with them.
                conns.spawn(async move {
                    match serve(stream, peer, &ctx).await {
                        Ok(()) => debug!(%peer, "name server: connection closed"),
                        // YARP's name_ser clients read one reply line and close with the rest
                        // unread, which resets the socket: a normal end, not a bad peer.
                        Err(e) if e.is_hang_up() => debug!(%peer, "name server: peer hung up: {e}"),
                        Err(e) => {
                            ctx.warnings.warn(
                                "name server",
                                peer.ip(),
                                e.kind(),
                                &format!(
                                    "dropping connection from {peer}: {e}; only that connection \
                                     is closed (a client that does not speak the name-server \
                                     protocol: check what runs at {peer})"
                                ),
                            );
                        }
                    }
                    drop(permit);
                });
            }
        }
    }
    drop(listener);
    conns.shutdown().await;
}

/// Why a connection was closed early.
#[derive(Debug, thiserror::Error)]
pub enum ConnectionError {
    /// The socket failed.
    #[error("i/o: {0}")]
    Io(#[from] io::Error),
    /// The peer was silent longer than allowed.
    #[error("no data for {0:?}")]
    Timeout(Duration),
    /// The peer did not finish its handshake in time.
    #[error("handshake not finished within {0:?}")]
    HandshakeTimeout(Duration),
    /// The first 8 bytes name no carrier this server speaks.
    #[error("unknown carrier header {0:02x?}")]
    UnknownCarrier([u8; 8]),
    /// A text line or text message over its limit.
    #[error("{0}")]
    Framing(#[from] FramingError),
    /// tcp framing that breaks the rules: a bad index, a message over the limit, an empty one.
    #[error("bad tcp framing: {0}")]
    TcpFraming(#[from] FrameError),
    /// A payload that does not start with a port command.
    #[error("bad port command: {0}")]
    BadPortCommand(#[from] CommandError),
    /// A message body that is not a binary Bottle.
    #[error("bad Bottle: {0}")]
    BadBottle(#[from] DecodeError),
    /// The database could not serve the request.
    #[error("{0}")]
    Db(#[from] NameDbError),
    /// The stream ended inside a message.
    #[error("connection ended inside a message")]
    Truncated,
}

impl ConnectionError {
    /// The kind of fault, for rate-limiting warnings per peer and kind.
    pub fn kind(&self) -> &'static str {
        match self {
            ConnectionError::Io(_) => "i/o",
            ConnectionError::Timeout(_) => "idle timeout",
            ConnectionError::HandshakeTimeout(_) => "handshake timeout",
            ConnectionError::UnknownCarrier(_) => "unknown carrier",
            ConnectionError::Framing(_) | ConnectionError::TcpFraming(_) => "bad framing",
            ConnectionError::BadPortCommand(_) => "bad port command",
            ConnectionError::BadBottle(_) => "bad Bottle",
            ConnectionError::Db(_) => "name database",
            ConnectionError::Truncated => "truncated message",
        }
    }

    /// Whether the peer simply went away (reset, broken pipe) rather than misbehaving.
    pub fn is_hang_up(&self) -> bool {
        matches!(self, ConnectionError::Io(e) if matches!(
            e.kind(),
            io::ErrorKind::ConnectionReset | io::ErrorKind::BrokenPipe | io::ErrorKind::ConnectionAborted
        ))
    }
}

type Result<T> = std::result::Result<T, ConnectionError>;

async fn within<T>(
    limit: Option<Duration>,
    f: impl std::future::Future<Output = io::Result<T>>,
) -> Result<T> {
    match limit {
        Some(d) => tokio::time::timeout(d, f)
            .await
            .map_err(|_| ConnectionError::Timeout(d))?
            .map_err(Into::into),
        None => f.await.map_err(Into::into),
    }
}

/// When a read must be done by: the handshake's deadline while it lasts, else the idle timeout.
#[derive(Clone, Copy, Debug)]
struct ReadLimit {
    /// The end of the handshake (`None` once it is over), and its length for the error.
    handshake: Option<(Instant, Duration)>,
    idle: Option<Duration>,
}

impl ReadLimit {
    async fn run<T>(&self, f: impl std::future::Future<Output = io::Result<T>>) -> Result<T> {
        match self.handshake {
            Some((deadline, length)) => tokio::time::timeout_at(deadline, f)
                .await
                .map_err(|_| ConnectionError::HandshakeTimeout(length))?
                .map_err(Into::into),
            None => within(self.idle, f).await,
        }
    }

    /// The handshake is over: from now on only the idle timeout applies.
    fn established(&mut self) {
        self.handshake = None;
    }
}

/// Waits until the socket is readable, then reads what is there into `out` through a
/// buffer that exists only for the read (an idle connection holds no read buffer).
async fn read_some(stream: &mut TcpStream, out: &mut Vec<u8>) -> io::Result<usize> {
    loop {
        stream.readable().await?;
        let mut chunk = [0u8; TEXT_READ];
        match stream.try_read(&mut chunk) {
            Ok(n) => {
                out.extend_from_slice(&chunk[..n]);
                return Ok(n);
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => continue,
            Err(e) => return Err(e),
        }
    }
}

/// Reads up to `buf.len()` bytes, stopping early only at EOF; returns how many arrived.
async fn read_upto<R: AsyncRead + Unpin>(r: &mut R, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        let n = r.read(&mut buf[got..]).await?;
        if n == 0 {
            break;
        }
        got += n;
    }
    Ok(got)
}

/// Writes all of `data` within the configured write timeout.
async fn send(stream: &mut TcpStream, data: &[u8], ctx: &Context) -> Result<()> {
    within(Some(ctx.config.write_timeout), stream.write_all(data)).await
}

fn peer_host(peer: SocketAddr) -> String {
    match peer.ip() {
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => v4.to_string(),
            None => v6.to_string(),
        },
        IpAddr::V4(v4) => v4.to_string(),
    }
}

/// The address to register for a client on this host that came through loopback: the server's
/// own, when that is one other hosts can reach (a `...` filled with 127.0.0.1 would send them to
/// themselves). `None`: keep the peer's address.
fn reachable_host(peer: IpAddr, own_host: &str) -> Option<&str> {
    let peer_is_loopback = match peer {
        IpAddr::V6(v6) => v6
            .to_ipv4_mapped()
            .map_or(v6.is_loopback(), |v4| v4.is_loopback()),
        IpAddr::V4(v4) => v4.is_loopback(),
    };
    let own: IpAddr = own_host.parse().ok()?;
    (peer_is_loopback && !own.is_loopback() && !own.is_unspecified()).then_some(own_host)
}

async fn serve(mut stream: TcpStream, peer: SocketAddr, ctx: &Context) -> Result<()> {
    let _ = stream.set_nodelay(true);
    let limit = ReadLimit {
        handshake: Some((
            Instant::now() + ctx.config.handshake_timeout,
            ctx.config.handshake_timeout,
        )),
        idle: ctx.config.idle_timeout,
    };
    let mut header = [0u8; 8];
    let n = limit.run(read_upto(&mut stream, &mut header)).await?;
    if n < 8 {
        // Probes (`yarp exists`, `yarp detect`'s `ping\n`) send nothing or a few bytes and leave.
        debug!(%peer, "name server: probe of {n} bytes");
        return Ok(());
    }
    let mut host = peer_host(peer);
    if let Some(reachable) = reachable_host(peer.ip(), &ctx.own_host) {
        if !ctx.loopback_noted.swap(true, Ordering::Relaxed) {
            info!(
                "name server: clients on this host that reach it through {host} are registered \
                 as {reachable}, its own address, which other hosts can reach (yarp#142)"
            );
        }
        host = reachable.to_string();
    }
    match Carrier::identify(&header) {
        Some(Carrier::NameSer) => serve_name_ser(stream, &host, ctx, limit).await,
        Some(Carrier::TextAck) => serve_text(stream, &host, ctx, true, limit).await,
        Some(Carrier::Text) => serve_text(stream, &host, ctx, false, limit).await,
        Some(c @ (Carrier::Tcp | Carrier::FastTcp)) => {
            serve_tcp(stream, &host, ctx, c, limit).await
        }
        _ => refuse(stream, header).await,
    }
}

async fn refuse(mut stream: TcpStream, header: [u8; 8]) -> Result<()> {
    let text = "* Error. Protocol not found.\r\n\
                * This is a YARP name server; it speaks NAME_SER, CONNACK, CONNECT and tcp.\r\n\
                * Try typing: CONNECT foo, then d, then list\r\n";
    let _ = stream.write_all(text.as_bytes()).await;
    Err(ConnectionError::UnknownCarrier(header))
}

async fn run_request(ctx: &Context, text: String, host: &str) -> Result<Reply> {
    debug!(request = text, "name server");
    let cmd = parse_text_bottle(text, ctx.config.bottle_limits).await?;
    answer(ctx, &cmd, host).await
}

/// Runs one request from a client at `host`. A `register` that would move a name to `host`
/// from a port on another host first probes that port (one connect attempt, bounded by
/// [`NameServerConfig::holder_probe`]); [`NameDb::execute_probed`] then decides.
async fn answer(ctx: &Context, cmd: &Bottle, host: &str) -> Result<Reply> {
    let command = Command::parse(cmd);
    let holder = match ctx.config.holder_probe {
        Some(_) => lock(&ctx.db).holder_to_probe(&command, Some(host)),
        None => None,
    };
    let Some(holder) = holder else {
        return Ok(lock(&ctx.db).execute(&command, Some(host))?);
    };
    let wait = ctx.config.holder_probe.unwrap_or_default();
    let alive = accepts_connections(&holder, wait).await;
    let probe = HolderProbe { holder, alive };
    let mut db = lock(&ctx.db);
    let reply = db.execute_probed(&command, Some(host), Some(&probe))?;
    let h = &probe.holder;
    if db.lookup(&h.name).as_ref() == Some(h) && matches!(command.request, Request::Register { .. })
    {
        warn!(
            "name server: refused `register {}` from {host}: the name is held by a live port at \
             {}:{} on another host (yarp#2520); the client is told so",
            h.name, h.host, h.port
        );
    } else if !probe.alive {
        info!(
            "name server: {} moves from {}:{} (nothing accepts connections there) to {host}",
            h.name, h.host, h.port
        );
    }
    Ok(reply)
}

/// Whether something accepts a TCP connection at `reg`'s address within `wait` (the connection
/// is closed at once; ports take it as a probe, as `yarp exists` makes).
async fn accepts_connections(reg: &Registration, wait: Duration) -> bool {
    let connect = TcpStream::connect((reg.host.as_str(), reg.port));
    matches!(tokio::time::timeout(wait, connect).await, Ok(Ok(_)))
}

/// Transports (A)/(B): filtered lines, one classic reply per line, until the client closes.
async fn serve_name_ser(
    mut stream: TcpStream,
    host: &str,
    ctx: &Context,
    mut limit: ReadLimit,
) -> Result<()> {
    let mut filter = NameSerFilter::new();
    let mut lines = LineReader::new(ctx.config.max_line, ctx.config.max_message);
    let mut buf = Vec::new();
    let mut kept = Vec::new();
    loop {
        while let Some(text) = lines.pop_text_bottle()? {
            // A first request ends the handshake of a name_ser connection.
            limit.established();
            let reply = run_request(ctx, text, host).await?;
            send(&mut stream, &reply.render(true), ctx).await?;
        }
        buf.clear();
        let n = limit.run(read_some(&mut stream, &mut buf)).await?;
        if n == 0 {
            if lines.pending() > 0 {
                debug!(
                    "name server: {} bytes without a line end at close, ignored",
                    lines.pending()
                );
            }
            return Ok(());
        }
        kept.clear();
        filter.filter(&buf[..n], &mut kept);
        lines.push(&kept)?;
    }
}

/// Buffered line input over a socket for the text carriers.
struct TextInput {
    lines: LineReader,
    limit: ReadLimit,
}

impl TextInput {
    async fn fill(&mut self, stream: &mut TcpStream) -> Result<bool> {
        let mut data = Vec::new();
        let n = self.limit.run(read_some(stream, &mut data)).await?;
        if n == 0 {
            return Ok(false);
        }
        self.lines.push(&data)?;
        Ok(true)
    }

    async fn line(&mut self, stream: &mut TcpStream) -> Result<Option<String>> {
        loop {
            if let Some(l) = self.lines.pop_line() {
                return Ok(Some(l));
            }
            if !self.fill(stream).await? {
                return Ok(None);
            }
        }
    }

    async fn bottle(&mut self, stream: &mut TcpStream) -> Result<String> {
        loop {
            if let Some(t) = self.lines.pop_text_bottle()? {
                return Ok(t);
            }
            if !self.fill(stream).await? {
                return Err(ConnectionError::Truncated);
            }
        }
    }
}

/// The port-admin answer (key `a`): `[ver]` as every YARP port answers it (what `yarp exists`
/// checks), and YARP's refusal for anything else; connections are not administered here.
fn admin_reply(cmd: &Bottle) -> Bottle {
    if cmd
        .get(0)
        .and_then(|v| v.as_vocab())
        .is_some_and(|v| v.is("ver"))
    {
        return Bottle::new()
            .with(Vocab::new("ver"))
            .with(1)
            .with(2)
            .with(3);
    }
    Bottle::new()
        .with(Vocab::new("fail"))
        .with("send [help] for list of valid commands")
}

/// Transport (C) over `CONNACK` (with replies and `<ACK>`) or `CONNECT` (neither).
async fn serve_text(
    mut stream: TcpStream,
    host: &str,
    ctx: &Context,
    ack: bool,
    limit: ReadLimit,
) -> Result<()> {
    let mut input = TextInput {
        lines: LineReader::new(ctx.config.max_line, ctx.config.max_message),
        limit,
    };
    let Some(sender) = input.line(&mut stream).await? else {
        return Ok(());
    };
    let sender = sender_port_name(&sender).to_string();
    let carrier = if ack { Carrier::TextAck } else { Carrier::Text };
    send(
        &mut stream,
        &encode_header_reply(carrier, ctx.local_port, &sender),
        ctx,
    )
    .await?;
    input.limit.established();
    while let Some(line) = input.line(&mut stream).await? {
        // Only an empty line fails to be a command; a human at a telnet prompt pressed RETURN.
        let Ok(command) = PortCommand::from_text_line(&line) else {
            continue;
        };
        let mut out = Vec::new();
        match command {
            PortCommand::Data { reply, .. } => {
                let text = input.bottle(&mut stream).await?;
                let answer = run_request(ctx, text, host).await?;
                if ack && reply {
                    out.extend(answer.render(true));
                }
            }
            PortCommand::Admin => {
                let text = input.bottle(&mut stream).await?;
                let cmd = parse_text_bottle(text, ctx.config.bottle_limits).await?;
                if ack {
                    out.extend(admin_reply(&cmd).to_text().as_bytes());
                    out.extend(b"\r\n");
                }
            }
            PortCommand::Quit => {
                if ack {
                    send(&mut stream, TEXT_ACK, ctx).await?;
                }
                return Ok(());
            }
            PortCommand::Describe => {
                // What any YARP port answers to `*` on a text connection (`yarp ping`).
                let ns = &ctx.config.namespace;
                out.extend(
                    format!(
                        "This is {ns} at tcp://{}:{}/\r\nThere are no outgoing connections\r\n\
                         There is an input connection from {sender} to {ns} using {carrier}\r\n",
                        ctx.own_host, ctx.own_port
                    )
                    .as_bytes(),
                );
            }
            _ => debug!(command = line, "name server: port command ignored"),
        }
        if ack {
            out.extend(TEXT_ACK);
        }
        if !out.is_empty() {
            send(&mut stream, &out, ctx).await?;
        }
    }
    Ok(())
}

/// Buffered binary input for the tcp carriers: bytes are read until a sans-IO decoder of
/// [`yarp_proto::carrier`] completes a frame (the decoders check every length field against
/// the limits before the bytes it announces are awaited).
struct FrameInput {
    buf: BytesMut,
    limit: ReadLimit,
}

impl FrameInput {
    /// Reads until `decode` completes a frame; returns its value and bytes, removed from the
    /// buffer. `None` when the peer closed before the frame's first byte.
    async fn frame<T>(
        &mut self,
        stream: &mut TcpStream,
        decode: impl Fn(&[u8]) -> std::result::Result<Progress<T>, FrameError>,
    ) -> Result<Option<(T, Bytes)>> {
        loop {
            match decode(&self.buf)? {
                Progress::Done(v, used) => return Ok(Some((v, self.buf.split_to(used).freeze()))),
                Progress::Need(n) => {
                    // Memory follows the bytes that really arrive, never a length field.
                    self.buf.reserve(n.clamp(1, READ_CHUNK));
                    let got = self.limit.run(stream.read_buf(&mut self.buf)).await?;
                    if got == 0 {
                        if self.buf.is_empty() {
                            return Ok(None);
                        }
                        return Err(ConnectionError::Truncated);
                    }
                }
            }
        }
    }
}

/// Transport (C) over `tcp` (acks) or `fast_tcp` (none): index-framed messages.
async fn serve_tcp(
    mut stream: TcpStream,
    host: &str,
    ctx: &Context,
    carrier: Carrier,
    limit: ReadLimit,
) -> Result<()> {
    let limits = Limits {
        max_message: ctx.config.max_message,
        bottle: ctx.config.bottle_limits,
    };
    let ack = carrier.requires_ack();
    let mut input = FrameInput {
        buf: BytesMut::new(),
        limit,
    };
    let Some((sender, _)) = input
        .frame(&mut stream, |b| Ok(decode_sender_name(b)))
        .await?
    else {
        return Err(ConnectionError::Truncated);
    };
    debug!(sender, "name server: tcp input");
    send(
        &mut stream,
        &encode_header_reply(carrier, ctx.local_port, &sender),
        ctx,
    )
    .await?;
    input.limit.established();
    loop {
        let Some((range, frame)) = input
            .frame(&mut stream, |b| decode_message(b, limits))
            .await?
        else {
            return Ok(());
        };
        let (command, n) = PortCommand::decode_binary(&frame[range.clone()])?;
        let body = frame.slice(range.start + n..range.end);
        let mut out = Vec::new();
        match command {
            PortCommand::Data { reply, .. } => {
                let cmd = decode_request(body, limits.bottle).await?;
                debug!(request = %cmd, "name server");
                let answer = answer(ctx, &cmd, host).await?;
                if reply {
                    out.extend(answer.render(false));
                }
            }
            PortCommand::Admin => {
                let cmd = decode_request(body, limits.bottle).await?;
                admin_reply(&cmd).encode(&mut out);
            }
            PortCommand::Quit => {
                if ack {
                    send(&mut stream, &TCP_ACK, ctx).await?;
                }
                return Ok(());
            }
            other => debug!(command = %other, "name server: port command ignored"),
        }
        if ack {
            out.extend(TCP_ACK);
        }
        if !out.is_empty() {
            send(&mut stream, &out, ctx).await?;
        }
    }
}

/// Decodes the Bottle at the start of a request body (bytes after it are ignored, as YARP
/// reads one Bottle and leaves the rest), within `limits` and off the worker when large.
async fn decode_request(body: Bytes, limits: BottleLimits) -> Result<Bottle> {
    if body.len() <= PARSE_OFF_WORKER {
        return Ok(Bottle::decode_prefix_with(&body, &limits)?.0);
    }
    let decoded =
        tokio::task::spawn_blocking(move || Bottle::decode_prefix_with(&body, &limits)).await;
    Ok(rejoin(decoded)?.0)
}

#[cfg(test)]
mod tests {
    use super::reachable_host;
    use std::net::IpAddr;

    fn ip(s: &str) -> IpAddr {
        s.parse().unwrap()
    }

    #[test]
    fn loopback_clients_are_registered_at_the_servers_reachable_address() {
        assert_eq!(
            reachable_host(ip("127.0.0.1"), "10.77.0.1"),
            Some("10.77.0.1")
        );
        assert_eq!(reachable_host(ip("::1"), "10.77.0.1"), Some("10.77.0.1"));
        assert_eq!(
            reachable_host(ip("::ffff:127.0.0.1"), "10.77.0.1"),
            Some("10.77.0.1")
        );
        // Other hosts keep their own address; a server on loopback has nothing better.
        assert_eq!(reachable_host(ip("10.77.0.5"), "10.77.0.1"), None);
        assert_eq!(reachable_host(ip("127.0.0.1"), "127.0.0.1"), None);
        assert_eq!(reachable_host(ip("127.0.0.1"), "0.0.0.0"), None);
        // A host name is not an address this server can vouch for.
        assert_eq!(reachable_host(ip("127.0.0.1"), "lab-server"), None);
    }
}

//! An embedded YARP name server (what `yarpserver` does, protocol notes §1.2–1.4), on tokio.
//!
//! One listening socket serves the three ways clients talk to a name server:
//! (A)/(B) the `NAME_SER` carrier (raw `NAME_SERVER …` lines and YARP's `name_ser` Bottles are
//! the same bytes on the server side), and (C) the ordinary port protocol: the `CONNACK`/`CONNECT`
//! text carriers and the `tcp`/`fast_tcp` binary carriers carrying a `d` data message. All
//! decisions live in the sans-IO [`NameDb`]; this module only moves bytes and bounds them.
//!
//! Every read is bounded (line length, message size), a peer that sends something malformed
//! loses only its own connection (with one `tracing` warning), and the number of concurrent
//! connections is capped.

use crate::yarp::bottle::{Bottle, DecodeError, Vocab};
use crate::yarp::names::{
    FramingError, LineReader, NameDb, NameDbError, NameSerFilter, Registration, Reply,
    DEFAULT_NAMESPACE, NAME_SER_MAGIC,
};
use std::io;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, ToSocketAddrs};
use tokio::sync::{watch, Semaphore};
use tokio::task::JoinSet;
use tracing::{debug, warn};

/// Settings of an embedded name server.
#[derive(Clone, Debug)]
pub struct NameServerConfig {
    /// The server's own port name (`/root` unless a namespace says otherwise).
    pub namespace: String,
    /// The IP put in the server's own registration; default: the bound IP (127.0.0.1 if the
    /// socket is bound to all interfaces).
    pub registered_host: Option<String>,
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
    /// How long a new connection may take to send its 8-byte carrier header.
    pub header_timeout: Duration,
    /// How long a connection may stay silent between messages (`None`: forever, as YARP).
    pub idle_timeout: Option<Duration>,
    /// How long one reply may take to be written (a peer that never reads is dropped).
    pub write_timeout: Duration,
}

impl Default for NameServerConfig {
    fn default() -> Self {
        NameServerConfig {
            namespace: DEFAULT_NAMESPACE.to_string(),
            registered_host: None,
            allocation_base: None,
            registered_port: None,
            max_line: 64 * 1024,
            max_message: 16 * 1024 * 1024,
            max_connections: 256,
            header_timeout: Duration::from_secs(10),
            idle_timeout: None,
            write_timeout: Duration::from_secs(30),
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
            None if local_addr.ip().is_unspecified() => {
                warn!("name server bound to {local_addr}; registering itself as 127.0.0.1 (use --ip to choose)");
                "127.0.0.1".to_string()
            }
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
        });
        let task = tokio::spawn(accept_loop(listener, ctx, stop_rx));
        Ok(NameServerHandle {
            local_addr,
            stop: stop_tx,
            task,
            db,
        })
    }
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
}

async fn accept_loop(listener: TcpListener, ctx: Arc<Context>, mut stop: watch::Receiver<bool>) {
    let permits = Arc::new(Semaphore::new(ctx.config.max_connections.max(1)));
    let refusing = AtomicBool::new(false);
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
                        warn!("name server: accept failed: {e}");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    }
                };
                let Ok(permit) = permits.clone().try_acquire_owned() else {
                    if !refusing.swap(true, Ordering::Relaxed) {
                        warn!(
                            "name server: {} connections open, refusing new ones (first refused: {peer})",
                            ctx.config.max_connections
                        );
                    }
                    drop(stream);
                    continue;
                };
                refusing.store(false, Ordering::Relaxed);
                let ctx = ctx.clone();
                // Shutdown aborts these tasks through the JoinSet; the permit goes with them.
                conns.spawn(async move {
                    match serve(stream, peer, &ctx).await {
                        Ok(()) => debug!(%peer, "name server: connection closed"),
                        // YARP's name_ser clients read one reply line and close with the rest
                        // unread, which resets the socket: a normal end, not a bad peer.
                        Err(e) if e.is_hang_up() => debug!(%peer, "name server: peer hung up: {e}"),
                        Err(e) => warn!(%peer, "name server: dropping connection: {e}"),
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
    /// The first 8 bytes name no carrier this server speaks.
    #[error("unknown carrier header {0:02x?}")]
    UnknownCarrier([u8; 8]),
    /// A text line or text message over its limit.
    #[error("{0}")]
    Framing(#[from] FramingError),
    /// A tcp message index that is not `YA 0A 00 00 00 RP` + lengths.
    #[error("bad message index: {0}")]
    BadIndex(String),
    /// A tcp message longer than allowed.
    #[error("message of {len} bytes exceeds the limit of {limit}")]
    TooLarge {
        /// Declared length.
        len: u64,
        /// Limit.
        limit: usize,
    },
    /// A payload that does not start with a port command.
    #[error("bad port command: {0}")]
    BadPortCommand(String),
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

/// Reads exactly `buf.len()` bytes; EOF is [`ConnectionError::Truncated`].
async fn read_full<R: AsyncRead + Unpin>(
    r: &mut R,
    buf: &mut [u8],
    idle: Option<Duration>,
) -> Result<()> {
    let n = within(idle, read_upto(r, buf)).await?;
    if n < buf.len() {
        return Err(ConnectionError::Truncated);
    }
    Ok(())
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

async fn serve(mut stream: TcpStream, peer: SocketAddr, ctx: &Context) -> Result<()> {
    let _ = stream.set_nodelay(true);
    let mut header = [0u8; 8];
    let n = within(
        Some(ctx.config.header_timeout),
        read_upto(&mut stream, &mut header),
    )
    .await?;
    if n < 8 {
        // Probes (`yarp exists`, `yarp detect`'s `ping\n`) send nothing or a few bytes and leave.
        debug!(%peer, "name server: probe of {n} bytes");
        return Ok(());
    }
    let host = peer_host(peer);
    match &header {
        h if h == NAME_SER_MAGIC => serve_name_ser(stream, &host, ctx).await,
        b"CONNACK " => serve_text(stream, &host, ctx, true).await,
        b"CONNECT " => serve_text(stream, &host, ctx, false).await,
        h if h[0] == b'Y' && h[1] == b'A' && h[6] == b'R' && h[7] == b'P' => {
            let spec = i32::from_le_bytes([h[2], h[3], h[4], h[5]]) - 7777;
            if spec.rem_euclid(16) == 3 {
                serve_tcp(stream, &host, ctx, spec & 128 != 0).await
            } else {
                refuse(stream, header).await
            }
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

fn run_request(ctx: &Context, text: &str, host: &str) -> Result<Reply> {
    debug!(request = text, "name server");
    let cmd = Bottle::parse_text(text);
    Ok(lock(&ctx.db).apply(&cmd, Some(host))?)
}

/// Transports (A)/(B): filtered lines, one classic reply per line, until the client closes.
async fn serve_name_ser(mut stream: TcpStream, host: &str, ctx: &Context) -> Result<()> {
    let mut filter = NameSerFilter::new();
    let mut lines = LineReader::new(ctx.config.max_line, ctx.config.max_message);
    let mut buf = vec![0u8; 8192];
    let mut kept = Vec::with_capacity(8192);
    loop {
        while let Some(text) = lines.pop_text_bottle()? {
            let reply = run_request(ctx, &text, host)?;
            send(&mut stream, &reply.render(true), ctx).await?;
        }
        let n = within(ctx.config.idle_timeout, stream.read(&mut buf)).await?;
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
    buf: Vec<u8>,
    idle: Option<Duration>,
}

impl TextInput {
    async fn fill(&mut self, stream: &mut TcpStream) -> Result<bool> {
        let n = within(self.idle, stream.read(&mut self.buf)).await?;
        if n == 0 {
            return Ok(false);
        }
        let data = self.buf[..n].to_vec();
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
async fn serve_text(mut stream: TcpStream, host: &str, ctx: &Context, ack: bool) -> Result<()> {
    let mut input = TextInput {
        lines: LineReader::new(ctx.config.max_line, ctx.config.max_message),
        buf: vec![0u8; 8192],
        idle: ctx.config.idle_timeout,
    };
    let Some(sender) = input.line(&mut stream).await? else {
        return Ok(());
    };
    let sender = sender.split_whitespace().next().unwrap_or("").to_string();
    send(&mut stream, format!("Welcome {sender}\r\n").as_bytes(), ctx).await?;
    while let Some(command) = input.line(&mut stream).await? {
        let Some(key) = command.chars().next() else {
            continue;
        };
        let mut out = Vec::new();
        match key {
            'd' | 'D' => {
                let text = input.bottle(&mut stream).await?;
                let reply = run_request(ctx, &text, host)?;
                if ack && key == 'd' {
                    out.extend(reply.render(true));
                }
            }
            'a' => {
                let cmd = Bottle::parse_text(&input.bottle(&mut stream).await?);
                if ack {
                    out.extend(admin_reply(&cmd).to_text().as_bytes());
                    out.extend(b"\r\n");
                }
            }
            'q' => {
                if ack {
                    send(&mut stream, b"<ACK>\r\n", ctx).await?;
                }
                return Ok(());
            }
            '*' => {
                // What any YARP port answers to `*` on a text connection (`yarp ping`).
                let carrier = if ack { "text_ack" } else { "text" };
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
            _ => debug!(command, "name server: port command ignored"),
        }
        if ack {
            out.extend(b"<ACK>\r\n");
        }
        if !out.is_empty() {
            send(&mut stream, &out, ctx).await?;
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Minimal tcp-carrier framing, private to the name server.
// TEMPORARY: the shared codecs (src/yarp/carrier.rs, src/yarp/command.rs) are being written
// concurrently; this block decodes only what a name server needs and will be replaced by them.
// ---------------------------------------------------------------------------------------------

/// The YARP number `YA <v> RP`.
fn yarp_number(v: i32) -> [u8; 8] {
    let b = v.to_le_bytes();
    [b'Y', b'A', b[0], b[1], b[2], b[3], b'R', b'P']
}

fn read_yarp_number(h: &[u8; 8]) -> Option<i32> {
    (h[0] == b'Y' && h[1] == b'A' && h[6] == b'R' && h[7] == b'P')
        .then(|| i32::from_le_bytes([h[2], h[3], h[4], h[5]]))
}

/// Splits a payload into its port-command key and the body after the command.
fn split_port_command(payload: &[u8]) -> Result<(u8, &[u8])> {
    if payload.len() < 8 {
        return Err(ConnectionError::BadPortCommand(format!(
            "{} bytes, need 8",
            payload.len()
        )));
    }
    if payload[4] != b'~' {
        return Err(ConnectionError::BadPortCommand(format!(
            "byte 4 is {:#04x}, not '~'",
            payload[4]
        )));
    }
    if payload[5] != 0 {
        return Ok((payload[5], &payload[8..]));
    }
    let rest = &payload[8..];
    let end = rest
        .iter()
        .position(|&b| b == 0)
        .ok_or_else(|| ConnectionError::BadPortCommand("string command without NUL".into()))?;
    let key = rest.first().copied().filter(|_| end > 0).unwrap_or(0);
    Ok((key, &rest[end + 1..]))
}

/// Transport (C) over `tcp` (acks) or `fast_tcp` (none): index-framed messages.
async fn serve_tcp(mut stream: TcpStream, host: &str, ctx: &Context, ack: bool) -> Result<()> {
    let idle = ctx.config.idle_timeout;
    let mut len = [0u8; 4];
    read_full(&mut stream, &mut len, idle).await?;
    // YARP clamps the sender-name length the same way.
    let name_len = i32::from_le_bytes(len).clamp(1, 1000) as usize;
    let mut name = vec![0u8; name_len];
    read_full(&mut stream, &mut name, idle).await?;
    let sender: String =
        String::from_utf8_lossy(name.split(|&b| b == 0).next().unwrap_or(&[])).into_owned();
    debug!(sender, "name server: tcp input");
    send(&mut stream, &yarp_number(i32::from(ctx.local_port)), ctx).await?;
    loop {
        let mut prefix = [0u8; 8];
        let n = within(idle, read_upto(&mut stream, &mut prefix)).await?;
        if n == 0 {
            return Ok(());
        }
        if n < 8 {
            return Err(ConnectionError::Truncated);
        }
        if read_yarp_number(&prefix) != Some(10) {
            return Err(ConnectionError::BadIndex(format!("prefix {prefix:02x?}")));
        }
        let mut secondary = [0u8; 10];
        read_full(&mut stream, &mut secondary, idle).await?;
        let count = usize::from(secondary[0]) + usize::from(secondary[1]);
        let mut lens = vec![0u8; count * 4];
        read_full(&mut stream, &mut lens, idle).await?;
        let mut total: u64 = 0;
        for c in lens.chunks_exact(4) {
            let l = i32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            if l < 0 {
                return Err(ConnectionError::BadIndex(format!(
                    "negative block length {l}"
                )));
            }
            total += l as u64;
        }
        if total > ctx.config.max_message as u64 {
            return Err(ConnectionError::TooLarge {
                len: total,
                limit: ctx.config.max_message,
            });
        }
        if total == 0 {
            return Err(ConnectionError::BadIndex("empty message".into()));
        }
        let mut payload = vec![0u8; total as usize];
        read_full(&mut stream, &mut payload, idle).await?;
        let (key, body) = split_port_command(&payload)?;
        let mut out = Vec::new();
        match key {
            b'd' | b'D' => {
                let (cmd, _) = Bottle::decode_prefix(body)?;
                debug!(request = %cmd, "name server");
                let reply = lock(&ctx.db).apply(&cmd, Some(host))?;
                if key == b'd' {
                    out.extend(reply.render(false));
                }
            }
            b'a' => {
                let (cmd, _) = Bottle::decode_prefix(body)?;
                admin_reply(&cmd).encode(&mut out);
            }
            b'q' => {
                if ack {
                    send(&mut stream, &yarp_number(0), ctx).await?;
                }
                return Ok(());
            }
            other => debug!(key = other, "name server: port command ignored"),
        }
        if ack {
            out.extend(yarp_number(0));
        }
        if !out.is_empty() {
            send(&mut stream, &out, ctx).await?;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn port_command_forms() {
        assert_eq!(
            split_port_command(&[0, 0, 0, 0, b'~', b'd', 0, 1, 9]).unwrap(),
            (b'd', &[9u8][..])
        );
        let s = [2, 0, 0, 0, b'~', 0, 0, 1, b'd', 0, 7];
        assert_eq!(split_port_command(&s).unwrap(), (b'd', &[7u8][..]));
        assert!(split_port_command(&[0, 0, 0, 0, b'x', b'd', 0, 1]).is_err());
        assert!(split_port_command(&[2, 0, 0, 0, b'~', 0, 0, 1, b'd']).is_err());
        assert!(split_port_command(&[1, 2, 3]).is_err());
    }

    proptest::proptest! {
        #[test]
        fn port_command_split_never_panics(payload in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..64)) {
            if let Ok((_, body)) = split_port_command(&payload) {
                proptest::prop_assert!(body.len() + 8 <= payload.len());
            }
        }
    }

    #[test]
    fn yarp_numbers() {
        assert_eq!(
            yarp_number(10002),
            [b'Y', b'A', 0x12, 0x27, 0, 0, b'R', b'P']
        );
        assert_eq!(read_yarp_number(&yarp_number(-5)), Some(-5));
        assert_eq!(read_yarp_number(b"NAME_SER"), None);
    }
}

//! A YARP name-server client on tokio: register, query, list, set, get, announce, unregister.
//!
//! It locates the server from the YARP conf file (or takes an explicit address), opens one TCP
//! connection per request as YARP does, and by default speaks transport (A) of
//! `docs/yarp-protocol.md` §1.3: a raw `NAME_SERVER …` line, reply lines up to
//! `*** end of message` or `[ok]`.
//! Transports (B) (`NAME_SER` carrier) and (C) (`CONNACK` text, or `tcp` binary with a `d`
//! message) can be chosen with [`NameClient::with_transport`]; the reply is read in full on all.

use crate::addr::OwnAddressError;
use std::io;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};
use yarp_proto::address::AddressWanted;
use yarp_proto::carrier::TCP_ACK;
use yarp_proto::conf::{ConfEnv, ConfError};
use yarp_proto::names::{
    is_final_reply_line, name_ser_request, property_values, register_refusal, tcp_reply_lines,
    tcp_request, Command, Registration, RegistrationError, ReplyLines, Request, END_OF_MESSAGE,
};

/// How long to wait for the TCP connection (YARP's name client uses 10 s).
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// Largest reply accepted.
pub const MAX_REPLY: usize = 16 * 1024 * 1024;

/// Which of the three equivalent name-server transports a client uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Transport {
    /// (A) raw `NAME_SERVER words…\n` (what `yarp name …`, `query`, `unregister` use).
    #[default]
    Raw,
    /// (B) the `NAME_SER` carrier: `NAME_SER`, `VER words…\r\n` (what a port's `register` uses).
    NameSer,
    /// (C) the `CONNACK` text carrier with a `d` message, reply then `<ACK>`.
    TextAck,
    /// (C) the `tcp` carrier: index-framed `d` message with a binary Bottle, reply then ack.
    Tcp,
}

/// Why a name-server request failed.
#[derive(Debug, thiserror::Error)]
pub enum NameClientError {
    /// Nothing answers at the server address.
    #[error("no YARP name server at {addr} ({origin}): {cause}; start one with `careful yarp server` or `yarpserver`")]
    NoServer {
        /// `HOST:PORT`.
        addr: String,
        /// Where the address came from (`from FILE` or `given`).
        origin: String,
        /// The connect error (shown in the message, so not chained as a source).
        cause: io::Error,
    },
    /// The conf file could not be used.
    #[error(
        "{0}; start a name server with `careful yarp server` (it writes the file) or `yarpserver`"
    )]
    Conf(ConfError),
    /// The conversation failed after connecting.
    #[error("name server at {addr}: {cause}")]
    Io {
        /// `HOST:PORT`.
        addr: String,
        /// The error.
        cause: io::Error,
    },
    /// The server did not answer in time.
    #[error("name server at {addr} did not answer within {after:?}")]
    Timeout {
        /// `HOST:PORT`.
        addr: String,
        /// The time waited.
        after: Duration,
    },
    /// The reply is not what the protocol says.
    #[error("name server at {addr}: unexpected reply: {reason}")]
    Protocol {
        /// `HOST:PORT`.
        addr: String,
        /// What was wrong.
        reason: String,
    },
    /// A registration line could not be read.
    #[error("name server at {addr}: {cause}")]
    Registration {
        /// `HOST:PORT`.
        addr: String,
        /// The parse error.
        cause: RegistrationError,
    },
    /// The name server refused the registration: a live port on another host holds the name.
    #[error("name server at {addr} refused to register {name}: {reason}")]
    Refused {
        /// `HOST:PORT`.
        addr: String,
        /// The name asked for.
        name: String,
        /// The server's reason (it names the holder's address).
        reason: String,
    },
    /// The address to register (`YARP_IP`, an explicit address) could not be chosen.
    #[error("{0}")]
    OwnAddress(#[from] OwnAddressError),
}

type Result<T> = std::result::Result<T, NameClientError>;

/// A handle on one name server (cheap to clone; connects per request).
#[derive(Clone, Debug)]
pub struct NameClient {
    host: String,
    port: u16,
    origin: String,
    namespace: String,
    transport: Transport,
    connect_timeout: Duration,
    reply_timeout: Duration,
    own_address: AddressWanted,
    local_ip: Option<IpAddr>,
}

impl NameClient {
    /// A client for the server at `host:port` (namespace `/root`).
    pub fn new(host: impl Into<String>, port: u16) -> NameClient {
        NameClient {
            host: host.into(),
            port,
            origin: "given".into(),
            namespace: yarp_proto::names::DEFAULT_NAMESPACE.into(),
            transport: Transport::Raw,
            connect_timeout: CONNECT_TIMEOUT,
            reply_timeout: CONNECT_TIMEOUT,
            own_address: AddressWanted::default(),
            local_ip: None,
        }
    }

    /// A client for the server named by the conf file that `env` leads to; its registrations
    /// honour `env`'s `YARP_IP` ([`NameClient::with_own_address`]).
    pub fn from_conf(env: &ConfEnv) -> Result<NameClient> {
        let found = crate::conf::locate(env).map_err(NameClientError::Conf)?;
        let mut c = NameClient::new(found.address.host, found.address.port);
        c.origin = format!("from {}", found.path.display());
        c.namespace = found.namespace;
        c.own_address = crate::conf::address_wanted(env);
        Ok(c)
    }

    /// A client for the server named by the process environment's conf file.
    pub fn locate() -> Result<NameClient> {
        NameClient::from_conf(&crate::conf::process_env())
    }

    /// Uses another transport.
    pub fn with_transport(mut self, t: Transport) -> NameClient {
        self.transport = t;
        self
    }

    /// Names this host in [`NameClient::register`] as `wanted` asks: an explicit address or a
    /// `YARP_IP`-style prefix, chosen from this host's interfaces ([`crate::addr::own_address`])
    /// and sent in the full form `register NAME ... HOST ...`, as YARP's client does when
    /// `YARP_IP` is set. Default (nothing asked): `register NAME`, and the server fills in the
    /// address the request came from.
    pub fn with_own_address(mut self, wanted: AddressWanted) -> NameClient {
        self.own_address = wanted;
        self
    }

    /// What [`NameClient::register`] asks for this host's address.
    pub fn own_address(&self) -> &AddressWanted {
        &self.own_address
    }

    /// Connects to the server from `ip` (a multi-homed host talking through one interface; a
    /// test on loopback acting as another host from 127.0.0.2). Default: the system chooses.
    pub fn with_local_ip(mut self, ip: Option<IpAddr>) -> NameClient {
        self.local_ip = ip;
        self
    }

    /// Changes the connect timeout and the time allowed for the reply.
    pub fn with_timeouts(mut self, connect: Duration, reply: Duration) -> NameClient {
        self.connect_timeout = connect;
        self.reply_timeout = reply;
        self
    }

    /// The server address, `HOST:PORT`.
    pub fn addr(&self) -> String {
        format!("{}:{}", self.host, self.port)
    }

    /// The namespace (the server's port name).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// Where the address came from (`from FILE` or `given`).
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Sends one request and returns the reply lines (without `*** end of message`).
    pub async fn request(&self, cmd: &Command) -> Result<Vec<String>> {
        let addr = self.addr();
        let mut stream = match tokio::time::timeout(self.connect_timeout, self.connect()).await {
            Ok(Ok(s)) => s,
            Ok(Err(cause)) => {
                return Err(NameClientError::NoServer {
                    addr,
                    origin: self.origin.clone(),
                    cause,
                })
            }
            Err(_) => {
                let cause = io::Error::new(
                    io::ErrorKind::TimedOut,
                    format!("connect timed out after {:?}", self.connect_timeout),
                );
                return Err(NameClientError::NoServer {
                    addr,
                    origin: self.origin.clone(),
                    cause,
                });
            }
        };
        let _ = stream.set_nodelay(true);
        let conversation = self.converse(&mut stream, cmd);
        match tokio::time::timeout(self.reply_timeout, conversation).await {
            Ok(r) => r,
            Err(_) => Err(NameClientError::Timeout {
                addr,
                after: self.reply_timeout,
            }),
        }
    }

    /// A TCP connection to the server, from [`NameClient::with_local_ip`]'s address if set.
    async fn connect(&self) -> io::Result<TcpStream> {
        let Some(local) = self.local_ip else {
            return TcpStream::connect((self.host.as_str(), self.port)).await;
        };
        let mut last = None;
        for server in tokio::net::lookup_host((self.host.as_str(), self.port)).await? {
            if server.is_ipv4() != local.is_ipv4() {
                continue;
            }
            let socket = if local.is_ipv4() {
                TcpSocket::new_v4()?
            } else {
                TcpSocket::new_v6()?
            };
            socket.bind(SocketAddr::new(local, 0))?;
            match socket.connect(server).await {
                Ok(s) => return Ok(s),
                Err(e) => last = Some(e),
            }
        }
        Err(last.unwrap_or_else(|| {
            io::Error::new(
                io::ErrorKind::AddrNotAvailable,
                format!("no address of {} in the family of {local}", self.host),
            )
        }))
    }

    async fn converse(&self, stream: &mut TcpStream, cmd: &Command) -> Result<Vec<String>> {
        let addr = self.addr();
        let io_err = |cause| NameClientError::Io {
            addr: addr.clone(),
            cause,
        };
        let words = cmd.to_words().join(" ");
        let mut reader = ReplyReader::default();
        match self.transport {
            Transport::Raw => {
                stream
                    .write_all(cmd.to_raw_line().as_bytes())
                    .await
                    .map_err(io_err)?;
                reader.classic_lines(stream).await.map_err(io_err)
            }
            Transport::NameSer => {
                stream
                    .write_all(&name_ser_request(&words))
                    .await
                    .map_err(io_err)?;
                reader.classic_lines(stream).await.map_err(io_err)
            }
            Transport::TextAck => {
                stream
                    .write_all(format!("CONNACK admin\r\nd\r\n{words}\r\n").as_bytes())
                    .await
                    .map_err(io_err)?;
                let welcome = reader.line(stream).await.map_err(io_err)?;
                if !welcome.as_deref().is_some_and(|w| w.starts_with("Welcome")) {
                    return Err(NameClientError::Protocol {
                        addr,
                        reason: format!("expected `Welcome …`, got {welcome:?}"),
                    });
                }
                let mut lines = Vec::new();
                loop {
                    match reader.line(stream).await.map_err(io_err)? {
                        Some(l) if l == "<ACK>" => break,
                        Some(l) if l == END_OF_MESSAGE => {}
                        Some(l) => lines.push(l),
                        None => {
                            return Err(NameClientError::Protocol {
                                addr,
                                reason: "closed before <ACK>".into(),
                            })
                        }
                    }
                }
                Ok(lines)
            }
            Transport::Tcp => self.converse_tcp(stream, &words).await,
        }
    }

    async fn converse_tcp(&self, stream: &mut TcpStream, words: &str) -> Result<Vec<String>> {
        let addr = self.addr();
        let io_err = |cause| NameClientError::Io {
            addr: addr.clone(),
            cause,
        };
        stream
            .write_all(&tcp_request(words))
            .await
            .map_err(io_err)?;
        let mut header = [0u8; 8];
        stream.read_exact(&mut header).await.map_err(io_err)?;
        // Reply (classic lines or a binary Bottle), then the 8-byte ack.
        let mut buf = Vec::new();
        let mut chunk = [0u8; 4096];
        loop {
            if buf.len() >= 8 && buf[buf.len() - 8..] == TCP_ACK {
                if let Some(lines) = tcp_reply_lines(&buf[..buf.len() - 8]) {
                    return Ok(lines);
                }
            }
            if buf.len() > MAX_REPLY {
                return Err(NameClientError::Protocol {
                    addr,
                    reason: format!("reply over {MAX_REPLY} bytes"),
                });
            }
            let n = stream.read(&mut chunk).await.map_err(io_err)?;
            if n == 0 {
                return Err(NameClientError::Protocol {
                    addr,
                    reason: "closed before the ack".into(),
                });
            }
            buf.extend_from_slice(&chunk[..n]);
        }
    }

    fn parse_registration(&self, line: &str) -> Result<Registration> {
        Registration::parse_line(line).map_err(|cause| NameClientError::Registration {
            addr: self.addr(),
            cause,
        })
    }

    fn expect_registration(
        &self,
        lines: &[String],
        name: &str,
        what: &str,
    ) -> Result<Registration> {
        if let Some(reason) = register_refusal(lines) {
            return Err(NameClientError::Refused {
                addr: self.addr(),
                name: name.to_string(),
                reason,
            });
        }
        match lines.iter().find(|l| l.starts_with("registration ")) {
            Some(l) => self.parse_registration(l),
            None => Err(NameClientError::Protocol {
                addr: self.addr(),
                reason: format!("no registration line in reply to {what}: {lines:?}"),
            }),
        }
    }

    /// Registers `name`; the server picks the port number, and the host too unless
    /// [`NameClient::with_own_address`] asks for one (then the full form
    /// `register NAME ... HOST ...`, as YARP's client sends it when `YARP_IP` is set).
    /// A server that refuses (ours, when a live port on another host holds the name) gives
    /// [`NameClientError::Refused`].
    pub async fn register(&self, name: &str) -> Result<Registration> {
        let host = if self.own_address.is_empty() {
            None
        } else {
            let own = crate::addr::own_address(&self.own_address)?;
            Some(own.ip.to_string())
        };
        let cmd = Command {
            bottle_mode: false,
            request: Request::Register {
                name: name.into(),
                carrier: None,
                host,
                port: None,
                wire_type: None,
            },
        };
        let lines = self.request(&cmd).await?;
        let words = cmd.to_words().join(" ");
        self.expect_registration(&lines, name, &words)
    }

    /// The four follow-ups of a port's registration, as YARP's client sends them (§1.5), each
    /// on its own connection, in this order: `set NAME offers CARRIERS…`, `set NAME accepts CARRIERS…`,
    /// `set NAME ips ALL-LOCAL-IPS…`, `set NAME process PID`. Informational (they let
    /// `query /net=PREFIX/NAME` choose among the port's addresses): a failure is only logged.
    pub async fn send_port_properties(&self, name: &str, carriers: &[&str]) {
        let ips = match crate::addr::local_ips() {
            Ok(ips) => ips,
            Err(e) => {
                tracing::debug!(
                    port = name,
                    "not sending `ips`: cannot list interfaces: {e}"
                );
                Vec::new()
            }
        };
        let ips: Vec<&str> = ips.iter().map(String::as_str).collect();
        let pid = std::process::id().to_string();
        let pid = [pid.as_str()];
        // One after the other, as YARP sends them: real yarpserver 3.5 was seen to refuse
        // connections (ECONNREFUSED) now and then when the four came at once.
        self.set_logged(name, "offers", carriers).await;
        self.set_logged(name, "accepts", carriers).await;
        self.set_logged(name, "ips", &ips).await;
        self.set_logged(name, "process", &pid).await;
    }

    /// `set NAME KEY VALUES…` whose failure is only logged; nothing is sent for no values.
    async fn set_logged(&self, name: &str, key: &str, values: &[&str]) {
        if values.is_empty() {
            return;
        }
        if let Err(e) = self.set(name, key, values).await {
            tracing::warn!(
                port = name,
                "`set {name} {key} …` failed: {e}; the port works without it (it only tells \
                 `yarp name get` and `/net=` queries about the port)"
            );
        }
    }

    /// Registers `name` at an explicit host and port (carrier `tcp`).
    pub async fn register_at(&self, name: &str, host: &str, port: u16) -> Result<Registration> {
        let cmd = Command {
            bottle_mode: false,
            request: Request::Register {
                name: name.into(),
                carrier: Some("tcp".into()),
                host: Some(host.into()),
                port: Some(i32::from(port)),
                wire_type: None,
            },
        };
        let lines = self.request(&cmd).await?;
        self.expect_registration(&lines, name, &format!("register {name} tcp {host} {port}"))
    }

    /// Removes the registration of `name` (no error if there was none).
    pub async fn unregister(&self, name: &str) -> Result<()> {
        self.request(&Command {
            bottle_mode: false,
            request: Request::Unregister { name: name.into() },
        })
        .await?;
        Ok(())
    }

    /// Where `name` is, or `None` if it is not registered.
    pub async fn query(&self, name: &str) -> Result<Option<Registration>> {
        let lines = self
            .request(&Command {
                bottle_mode: false,
                request: Request::Query { name: name.into() },
            })
            .await?;
        match lines.iter().find(|l| l.starts_with("registration ")) {
            Some(l) => self.parse_registration(l).map(Some),
            None => Ok(None),
        }
    }

    /// Every registration (the server's own and `fallback` included), in the server's order.
    /// Lines that are not a valid registration (e.g. a port number above 65535) are skipped.
    pub async fn list(&self) -> Result<Vec<Registration>> {
        let lines = self
            .request(&Command {
                bottle_mode: false,
                request: Request::List { prefix: None },
            })
            .await?;
        Ok(lines
            .iter()
            .filter(|l| l.starts_with("registration "))
            .filter_map(|l| match Registration::parse_line(l) {
                Ok(r) => Some(r),
                Err(e) => {
                    tracing::warn!(
                        "name server at {}: skipping list entry: {e}; the other entries are \
                         listed (is it a YARP 3.5 name server?)",
                        self.addr()
                    );
                    None
                }
            })
            .collect())
    }

    /// Sets property `key` of `name` to `values`; returns the values as stored (sorted), or
    /// `None` if the port is not registered.
    pub async fn set(&self, name: &str, key: &str, values: &[&str]) -> Result<Option<Vec<String>>> {
        let cmd = Command {
            bottle_mode: false,
            request: Request::Set {
                name: name.into(),
                key: key.into(),
                values: values.iter().map(|v| v.to_string()).collect(),
            },
        };
        let lines = self.request(&cmd).await?;
        Ok(property_values(&lines, name, key))
    }

    /// The values of property `key` of `name`, or `None` if the port is not registered.
    pub async fn get(&self, name: &str, key: &str) -> Result<Option<Vec<String>>> {
        let cmd = Command {
            bottle_mode: false,
            request: Request::Get {
                name: name.into(),
                key: key.into(),
            },
        };
        let lines = self.request(&cmd).await?;
        Ok(property_values(&lines, name, key))
    }

    /// Tells the server a port is up (reply `[ok]`).
    pub async fn announce(&self, name: &str) -> Result<()> {
        let lines = self
            .request(&Command {
                bottle_mode: false,
                request: Request::Announce {
                    name: name.into(),
                    active: None,
                },
            })
            .await?;
        if lines.iter().any(|l| l == "[ok]") {
            Ok(())
        } else {
            Err(NameClientError::Protocol {
                addr: self.addr(),
                reason: format!("announce answered {lines:?}"),
            })
        }
    }

    /// The conf file path this client's address came from, if any.
    pub fn conf_path(&self) -> Option<PathBuf> {
        self.origin.strip_prefix("from ").map(PathBuf::from)
    }
}

/// Reads CR LF / LF terminated reply lines from a socket, bounded in total size.
#[derive(Default)]
struct ReplyReader {
    lines: ReplyLines,
    total: usize,
}

impl ReplyReader {
    async fn line(&mut self, stream: &mut TcpStream) -> io::Result<Option<String>> {
        loop {
            if let Some(l) = self.lines.next_line() {
                return Ok(Some(l));
            }
            if self.total > MAX_REPLY {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("reply over {MAX_REPLY} bytes"),
                ));
            }
            let mut chunk = [0u8; 4096];
            let n = stream.read(&mut chunk).await?;
            if n == 0 {
                return Ok(self.lines.finish());
            }
            self.total += n;
            self.lines.push(&chunk[..n]);
        }
    }

    /// Lines up to (not including) the final `*…`/`[…` line; `[ok]`-style final lines are kept.
    async fn classic_lines(&mut self, stream: &mut TcpStream) -> io::Result<Vec<String>> {
        let mut lines = Vec::new();
        while let Some(l) = self.line(stream).await? {
            if is_final_reply_line(&l) {
                if l != END_OF_MESSAGE {
                    lines.push(l);
                }
                break;
            }
            lines.push(l);
        }
        Ok(lines)
    }
}

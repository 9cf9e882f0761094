//! One YARP connection over TCP (tcp, fast_tcp, text, text_ack), either side: the acceptor reads
//! the header and messages and writes replies and acks; the initiator writes the header and
//! messages and reads replies and acks. For udp it carries the handshake only (the datagrams
//! are [`crate::udp`]'s). Framing is the sans-IO [`yarp_proto::carrier`] code;
//! this file only moves bytes, buffered, with `TCP_NODELAY` on as YARP does.

use bytes::{Buf, BufMut, Bytes, BytesMut};
use std::io::IoSlice;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use yarp_proto::bottle::{Bottle, DecodeError};
use yarp_proto::bottle::{BottleExtent, BottleLimits};
use yarp_proto::carrier::{
    self, decode_connection_header, decode_header_reply, decode_message, decode_tcp_ack,
    decode_text_ack, decode_udp_port, encode_connection_header, encode_header_reply, encode_index,
    sender_port_name, Carrier, ConnectionHeader, FrameError, Limits, Progress, TextMessage,
    TextReader, PROTOCOL_NOT_FOUND, TCP_ACK, TEXT_ACK,
};
use yarp_proto::command::{CommandError, PortCommand};
use yarp_proto::mcast::{McastGroup, MCAST_HEADER_LEN};

/// Read buffer growth per read call while a frame's bytes arrive: at most what is missing, at
/// most as much again as has already arrived, at least this; buffers grow with data that
/// actually arrives.
const READ_CHUNK: usize = 64 * 1024;

/// Frames at least this long switch the next frame to being read straight into a buffer of
/// its own size (see [`Connection::fill`]).
const LARGE_FRAME: usize = 64 * 1024;

/// Socket send buffer of a fast_tcp writer (Linux doubles it). Without acks the writer runs
/// ahead of the reader until the kernel's autotuned buffer (up to 4 MiB) is full, so every
/// byte of a camera stream leaves the CPU caches between the writer's copy into the kernel and
/// the reader's copy out: on loopback 320×240 rgb images went 5.8k/s with autotuning against
/// 17–20k/s with this bound (tcp, acked per message: 15k/s). 1 MiB still covers a 1 Gb/s link
/// with 8 ms of round trip.
const FAST_TCP_SEND_BUFFER: u32 = 512 * 1024;

/// Body blocks at least this long are written from their own buffers (vectored), never copied
/// into the message's head.
const WRITE_AS_IS: usize = 16 * 1024;

/// Text Bottles longer than this are parsed on a blocking-pool thread, so one connection's
/// large message never holds up the other connections on the same async worker.
pub(crate) const PARSE_OFF_WORKER: usize = 64 * 1024;

/// Parses a text Bottle within `limits`, off the async worker when it is large.
pub(crate) async fn parse_text_bottle(
    text: String,
    limits: BottleLimits,
) -> std::result::Result<Bottle, DecodeError> {
    if text.len() <= PARSE_OFF_WORKER {
        return Bottle::from_text(&text, &limits);
    }
    rejoin(tokio::task::spawn_blocking(move || Bottle::from_text(&text, &limits)).await)
}

/// The result of a blocking-pool task; a panic there (a bug, never input) carries on in the
/// calling task, which tokio contains to that one connection.
pub(crate) fn rejoin<T>(joined: std::result::Result<T, tokio::task::JoinError>) -> T {
    joined.unwrap_or_else(|e| std::panic::resume_unwind(e.into_panic()))
}

/// Decodes a binary Bottle within `limits`, off the async worker when it is large.
pub(crate) async fn decode_bottle(
    bytes: Bytes,
    limits: BottleLimits,
) -> std::result::Result<Bottle, DecodeError> {
    if bytes.len() <= PARSE_OFF_WORKER {
        return Bottle::decode_with(&bytes, &limits);
    }
    rejoin(tokio::task::spawn_blocking(move || Bottle::decode_with(&bytes, &limits)).await)
}

/// Why a connection failed or was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConnectionError {
    /// The socket failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The peer closed the connection cleanly between messages (or before any byte).
    #[error("peer closed the connection")]
    Closed,
    /// The peer closed the connection in the middle of a frame.
    #[error("peer vanished mid-{0}")]
    Truncated(&'static str),
    /// The bytes broke the framing rules.
    #[error("bad framing: {0}")]
    Frame(#[from] FrameError),
    /// A port command that cannot be parsed.
    #[error("bad port command: {0}")]
    Command(#[from] CommandError),
    /// A body or reply that is not a Bottle.
    #[error("bad Bottle: {0}")]
    Bottle(#[from] DecodeError),
    /// The first 8 bytes name no carrier (the error text has been sent).
    #[error("unknown carrier magic {0:02x?}")]
    UnknownCarrier([u8; 8]),
    /// A carrier YARP knows but this crate does not speak.
    #[error("carrier {0} is not supported")]
    Unsupported(Carrier),
    /// The peer took too long.
    #[error("timed out during {0}")]
    Timeout(&'static str),
    /// An mcast header naming a group that cannot be joined.
    #[error("mcast header: {0}")]
    Mcast(#[from] yarp_proto::mcast::McastError),
}

impl ConnectionError {
    /// The kind of fault, for rate-limiting warnings per peer and kind.
    pub fn kind(&self) -> &'static str {
        match self {
            ConnectionError::Io(_) => "i/o",
            ConnectionError::Closed => "closed",
            ConnectionError::Truncated(_) => "truncated message",
            ConnectionError::Frame(_) => "bad framing",
            ConnectionError::Command(_) => "bad port command",
            ConnectionError::Bottle(_) => "bad Bottle",
            ConnectionError::UnknownCarrier(_) => "unknown carrier",
            ConnectionError::Unsupported(_) => "unsupported carrier",
            ConnectionError::Timeout(_) => "timeout",
            ConnectionError::Mcast(_) => "bad mcast header",
        }
    }

    /// Whether this is an orderly end (clean close) rather than a fault worth logging loudly.
    pub fn is_clean_close(&self) -> bool {
        matches!(self, ConnectionError::Closed)
    }
}

type Result<T> = std::result::Result<T, ConnectionError>;

/// One message as the acceptor reads it: the command and the body in binary form.
#[derive(Clone, Debug, PartialEq)]
pub struct Incoming {
    /// The port command.
    pub command: PortCommand,
    /// The body: binary bytes (text-carrier Bottles are parsed and re-encoded as binary).
    pub body: Bytes,
}

/// What an accepted connection turned out to be.
#[derive(Debug)]
pub enum Accepted {
    /// A YARP connection, its header answered.
    Yarp(Box<Connection>),
    /// A browser: the socket and the bytes received so far (the request's start, from `GET /`).
    Http {
        /// The socket.
        stream: TcpStream,
        /// What was read from it.
        head: BytesMut,
    },
}

/// A framed YARP connection on one TCP socket.
#[derive(Debug)]
pub struct Connection {
    stream: TcpStream,
    buf: BytesMut,
    carrier: Carrier,
    peer: String,
    limits: Limits,
    peer_addr: Option<SocketAddr>,
    /// The incremental reader of a text carrier's messages or replies.
    text: Option<TextReader>,
    /// Length of the last frame that completed: bytes this peer really sent.
    last_frame: usize,
    /// Bytes the read buffer copied while growing (reallocation or compaction).
    moved: u64,
    /// Reads from the socket (system calls, counting those that found nothing yet).
    reads: u64,
    /// udp, initiator side: the UDP port the acceptor's header reply named.
    udp_port: Option<u16>,
    /// mcast, acceptor side: the group the writer's datagrams go to.
    mcast_group: Option<McastGroup>,
}

impl Connection {
    /// Accepts a connection as a listening port at `listen_port`: reads the carrier magic and
    /// the sender name within `timeout`, answers with the header reply. Unknown magic gets
    /// YARP's "Protocol not found" text; known but unsupported carriers are refused. On udp
    /// the reply names a UDP port, so it is left to [`Self::answer_udp`].
    pub async fn accept(
        stream: TcpStream,
        listen_port: u16,
        limits: Limits,
        timeout: Duration,
    ) -> Result<Connection> {
        match Connection::accept_any(stream, listen_port, limits, timeout).await? {
            Accepted::Yarp(c) => Ok(*c),
            Accepted::Http { .. } => Err(ConnectionError::Unsupported(Carrier::Http)),
        }
    }

    /// As [`Self::accept`], except that a browser (`GET /…`, the http carrier) is handed back
    /// with the socket and the bytes read so far, for the port's HTTP server.
    pub async fn accept_any(
        stream: TcpStream,
        listen_port: u16,
        limits: Limits,
        timeout: Duration,
    ) -> Result<Accepted> {
        stream.set_nodelay(true)?;
        let peer_addr = stream.peer_addr().ok();
        let mut c = Connection {
            stream,
            buf: BytesMut::with_capacity(4096),
            carrier: Carrier::Tcp,
            peer: String::new(),
            limits,
            peer_addr,
            text: None,
            last_frame: 0,
            moved: 0,
            reads: 0,
            udp_port: None,
            mcast_group: None,
        };
        let (header, used) =
            tokio::time::timeout(timeout, c.fill("header", decode_connection_header))
                .await
                .map_err(|_| ConnectionError::Timeout("header"))??;
        if let ConnectionHeader::Known {
            carrier: Carrier::Http,
            ..
        } = header
        {
            // The request line starts with the magic: the HTTP server reads it all again.
            return Ok(Accepted::Http {
                stream: c.stream,
                head: c.buf,
            });
        }
        c.buf.advance(used);
        let c = match header {
            ConnectionHeader::Unknown(magic) => {
                let _ = c.stream.write_all(PROTOCOL_NOT_FOUND.as_bytes()).await;
                let _ = c.stream.shutdown().await;
                Err(ConnectionError::UnknownCarrier(magic))
            }
            ConnectionHeader::Known { carrier, .. } if !carrier.is_received() => {
                Err(ConnectionError::Unsupported(carrier))
            }
            ConnectionHeader::Known {
                carrier: Carrier::Mcast,
                sender,
            } => {
                c.mcast_group = Some(c.read_mcast_header().await?);
                c.carrier = Carrier::Mcast;
                c.peer = sender;
                Ok(c)
            }
            ConnectionHeader::Known {
                carrier: Carrier::Udp,
                sender,
            } => {
                c.carrier = Carrier::Udp;
                c.peer = sender;
                Ok(c)
            }
            ConnectionHeader::Known { carrier, sender } => {
                c.carrier = carrier;
                let reply = encode_header_reply(carrier, listen_port, &sender);
                c.peer = sender;
                c.stream.write_all(&reply).await?;
                Ok(c)
            }
        };
        c.map(|c| Accepted::Yarp(Box::new(c)))
    }

    /// mcast, acceptor side: the 6 bytes after the sender name. No header reply: the writer
    /// goes on to the group as soon as it has sent them.
    async fn read_mcast_header(&mut self) -> Result<McastGroup> {
        let (bytes, _) = self
            .fill("mcast header", |b| {
                Ok(match b.get(..MCAST_HEADER_LEN) {
                    Some(h) => Progress::Done(h.to_vec(), MCAST_HEADER_LEN),
                    None => Progress::Need(MCAST_HEADER_LEN - b.len()),
                })
            })
            .await?;
        self.buf.advance(MCAST_HEADER_LEN);
        match McastGroup::decode(&bytes)? {
            Progress::Done(group, _) => Ok(group),
            Progress::Need(_) => Err(ConnectionError::Truncated("mcast header")),
        }
    }

    /// Opens a connection to the port at `addr` with `carrier`, announcing ourselves as
    /// `sender`, and reads the header reply (none for text) within `timeout`.
    pub async fn connect(
        addr: SocketAddr,
        carrier: Carrier,
        sender: &str,
        limits: Limits,
        timeout: Duration,
    ) -> Result<Connection> {
        if !carrier.is_supported() {
            return Err(ConnectionError::Unsupported(carrier));
        }
        let socket = if addr.is_ipv4() {
            tokio::net::TcpSocket::new_v4()?
        } else {
            tokio::net::TcpSocket::new_v6()?
        };
        if carrier == Carrier::FastTcp {
            socket.set_send_buffer_size(FAST_TCP_SEND_BUFFER)?;
        }
        let stream = tokio::time::timeout(timeout, socket.connect(addr))
            .await
            .map_err(|_| ConnectionError::Timeout("connect"))??;
        stream.set_nodelay(true)?;
        let mut c = Connection {
            stream,
            buf: BytesMut::with_capacity(4096),
            carrier,
            peer: String::new(),
            limits,
            peer_addr: Some(addr),
            text: None,
            last_frame: 0,
            moved: 0,
            reads: 0,
            udp_port: None,
            mcast_group: None,
        };
        let header = encode_connection_header(carrier, sender).expect("supported carrier");
        c.stream.write_all(&header).await?;
        let reply = async {
            if carrier == Carrier::Udp {
                c.udp_port = Some(c.read_frame("udp port", decode_udp_port).await?);
                Ok(())
            } else {
                c.read_frame("header reply", |b| decode_header_reply(carrier, b))
                    .await
            }
        };
        tokio::time::timeout(timeout, reply)
            .await
            .map_err(|_| ConnectionError::Timeout("header reply"))??;
        Ok(c)
    }

    /// Acceptor side of udp: answers the header with the UDP port the datagrams are to go to,
    /// and closes the TCP connection, as YARP's receiver does.
    pub async fn answer_udp(mut self, udp_port: u16) -> Result<()> {
        let reply = encode_header_reply(Carrier::Udp, udp_port, &self.peer);
        self.stream.write_all(&reply).await?;
        let _ = self.stream.shutdown().await;
        Ok(())
    }

    /// udp, initiator side: the UDP port the acceptor named in its header reply.
    pub fn udp_port(&self) -> Option<u16> {
        self.udp_port
    }

    /// mcast, acceptor side: the group the writer sends to.
    pub fn mcast_group(&self) -> Option<McastGroup> {
        self.mcast_group
    }

    /// The local end of the socket.
    pub fn local_addr(&self) -> Result<SocketAddr> {
        Ok(self.stream.local_addr()?)
    }

    /// The carrier of this connection.
    pub fn carrier(&self) -> Carrier {
        self.carrier
    }

    /// The sender name the initiator announced (acceptor side), qualifiers included.
    pub fn sender(&self) -> &str {
        &self.peer
    }

    /// The sender's port name: the first word of the sender name.
    pub fn sender_port(&self) -> &str {
        sender_port_name(&self.peer)
    }

    /// The peer's socket address.
    pub fn peer_addr(&self) -> Option<SocketAddr> {
        self.peer_addr
    }

    /// Bytes of binary frames the read buffer has copied while growing, since the connection
    /// opened: what was already read is moved when the buffer is reallocated or compacted.
    pub fn bytes_moved(&self) -> u64 {
        self.moved
    }

    /// Reads from the socket since the connection opened: what a frame costs in system calls.
    pub fn reads(&self) -> u64 {
        self.reads
    }

    /// Reads bytes until `decode` completes a frame, leaving the frame in the buffer; returns
    /// the value and the frame length. EOF mid-frame is [`ConnectionError::Truncated`].
    ///
    /// Memory follows the bytes that really arrive, never a length field alone. Two regimes:
    /// - After a large frame (a camera stream), a frame no longer than the last one is read
    ///   straight into a buffer of its size, and no read goes past its end: every byte lands
    ///   where it stays, so the body is never copied by a reallocation (the pixels go from the
    ///   socket to the reader's `Image` without a copy). What it reserves is bounded by what
    ///   this peer really sent in its last frame.
    /// - Otherwise the buffer grows by what is missing, at most as much again as has already
    ///   arrived (at least [`READ_CHUNK`]): doubling with arrivals, so a frame costs
    ///   O(log size) reallocations, and a claimed 32 MiB with nothing sent allocates one chunk.
    ///   Reads take whatever is there (many small messages per read on fast_tcp), except in a
    ///   large frame, whose reads stop at its end.
    async fn fill<T>(
        &mut self,
        what: &'static str,
        mut decode: impl FnMut(&[u8]) -> std::result::Result<Progress<T>, FrameError>,
    ) -> Result<(T, usize)> {
        loop {
            match decode(&self.buf)? {
                Progress::Done(v, used) => {
                    self.last_frame = used;
                    return Ok((v, used));
                }
                Progress::Need(n) => {
                    // `Need(1)`: a scanner that cannot tell yet; a read limited to it would
                    // cost a system call per byte (see `Progress::Need`).
                    let exact = n > 1;
                    let have = self.buf.len();
                    let was = self.buf.as_ptr();
                    let to_end = exact
                        && self.last_frame >= LARGE_FRAME
                        && have.saturating_add(n) <= self.last_frame;
                    self.buf.reserve(if to_end {
                        n
                    } else if exact {
                        n.min(have.max(READ_CHUNK))
                    } else {
                        READ_CHUNK
                    });
                    if have > 0 && self.buf.as_ptr() != was {
                        self.moved += have as u64;
                    }
                    self.reads += 1;
                    // A large frame's reads stop at its end, so the next frame starts in a
                    // buffer of its own (no bytes of it to move when that buffer is sized).
                    let got = if to_end || (exact && have.saturating_add(n) >= LARGE_FRAME) {
                        let mut limited = (&mut self.buf).limit(n);
                        self.stream.read_buf(&mut limited).await?
                    } else {
                        self.stream.read_buf(&mut self.buf).await?
                    };
                    if got == 0 {
                        return Err(if self.buf.is_empty() {
                            ConnectionError::Closed
                        } else {
                            ConnectionError::Truncated(what)
                        });
                    }
                }
            }
        }
    }

    /// As [`Self::fill`], then drops the frame from the buffer.
    async fn read_frame<T>(
        &mut self,
        what: &'static str,
        decode: impl Fn(&[u8]) -> std::result::Result<Progress<T>, FrameError>,
    ) -> Result<T> {
        let (v, used) = self.fill(what, decode).await?;
        self.buf.advance(used);
        Ok(v)
    }

    // -----------------------------------------------------------------------------------------
    // Acceptor side

    /// Reads the next message. [`ConnectionError::Closed`] when the peer closed between
    /// messages.
    pub async fn read_message(&mut self) -> Result<Incoming> {
        let limits = self.limits;
        if self.carrier.is_text() {
            let m = self.read_text("text message", TextReader::messages).await?;
            let body = match m.body {
                Some(t) => Bytes::from(parse_text_bottle(t, limits.bottle).await?.to_bytes()),
                None => Bytes::new(),
            };
            return Ok(Incoming {
                command: m.command,
                body,
            });
        }
        let (range, used) = self.fill("message", |b| decode_message(b, limits)).await?;
        let mut frame = self.buf.split_to(used).freeze();
        let payload = frame.split_off(range.start);
        let (command, n) = PortCommand::decode_binary(&payload)?;
        Ok(Incoming {
            command,
            body: payload.slice(n..),
        })
    }

    /// Reads the next text message (or reply) with the connection's [`TextReader`], which
    /// keeps its place between reads so no byte is scanned twice.
    async fn read_text(
        &mut self,
        what: &'static str,
        make: fn(Limits) -> TextReader,
    ) -> Result<TextMessage> {
        let limits = self.limits;
        let reader = self.text.get_or_insert_with(|| make(limits));
        loop {
            if !self.buf.is_empty() {
                let (used, done) = reader.feed(&self.buf)?;
                self.buf.advance(used);
                if let Some(m) = done {
                    return Ok(m);
                }
            }
            // Text arrives in lines: a small read buffer, so an idle connection stays small.
            self.buf.reserve(4096);
            self.reads += 1;
            if self.stream.read_buf(&mut self.buf).await? == 0 {
                return Err(if reader.is_mid_message() {
                    ConnectionError::Truncated(what)
                } else {
                    ConnectionError::Closed
                });
            }
        }
    }

    /// Sends a reply to a `d` (or admin) message: raw binary Bottle bytes on tcp/fast_tcp (no
    /// index, no command), one text line on text_ack; nothing on carriers without replies.
    pub async fn write_reply(&mut self, reply: &Bottle) -> Result<()> {
        if !self.carrier.supports_reply() {
            return Ok(());
        }
        if self.carrier.is_text() {
            let line = format!("{}\r\n", reply.to_text());
            self.stream.write_all(line.as_bytes()).await?;
        } else {
            self.stream.write_all(&reply.to_bytes()).await?;
        }
        Ok(())
    }

    /// Sends a reply and then the ack in one write, so the requester wakes once (two writes
    /// would be two segments with `TCP_NODELAY`, and a round trip pays for both).
    pub async fn write_reply_and_ack(&mut self, reply: &Bottle) -> Result<()> {
        let mut out = Vec::new();
        if self.carrier.supports_reply() {
            if self.carrier.is_text() {
                out.extend_from_slice(reply.to_text().as_bytes());
                out.extend_from_slice(b"\r\n");
            } else {
                reply.encode(&mut out);
            }
        }
        match self.carrier {
            Carrier::Tcp => out.extend_from_slice(&TCP_ACK),
            Carrier::TextAck => out.extend_from_slice(TEXT_ACK),
            _ => {}
        }
        if !out.is_empty() {
            self.stream.write_all(&out).await?;
        }
        Ok(())
    }

    /// Writes raw text lines (the human answers to `*`, `/NAME`, … on text carriers).
    pub async fn write_text(&mut self, text: &str) -> Result<()> {
        self.stream.write_all(text.as_bytes()).await?;
        Ok(())
    }

    /// Acks a fully processed message, on the carriers that ack (tcp, text_ack).
    pub async fn write_ack(&mut self) -> Result<()> {
        match self.carrier {
            Carrier::Tcp => self.stream.write_all(&TCP_ACK).await?,
            Carrier::TextAck => self.stream.write_all(TEXT_ACK).await?,
            _ => {}
        }
        Ok(())
    }

    // -----------------------------------------------------------------------------------------
    // Initiator side

    /// Appends one message's wire bytes to `out`: index, command and body on binary carriers;
    /// the command line and the body's Bottle text on text carriers (YARP sends images as text
    /// the same way).
    pub fn encode_message(
        &self,
        command: &PortCommand,
        body: &[&[u8]],
        out: &mut Vec<u8>,
    ) -> Result<()> {
        if self.carrier.is_text() {
            out.extend_from_slice(command.to_text_line().as_bytes());
            if command.has_body() {
                let joined: Vec<u8> = body.concat();
                let b = Bottle::decode(&joined)?;
                out.extend_from_slice(b.to_text().as_bytes());
                out.extend_from_slice(b"\r\n");
            }
            return Ok(());
        }
        let cmd = command.to_binary();
        let mut lens = Vec::with_capacity(body.len() + 1);
        lens.push(cmd.len());
        lens.extend(body.iter().filter(|b| !b.is_empty()).map(|b| b.len()));
        encode_index(&lens, out);
        out.extend_from_slice(&cmd);
        for b in body {
            out.extend_from_slice(b);
        }
        Ok(())
    }

    /// Writes bytes made by [`Self::encode_message`] (one or several messages).
    pub async fn write_encoded(&mut self, bytes: &[u8]) -> Result<()> {
        self.stream.write_all(bytes).await?;
        Ok(())
    }

    /// Writes one message: the command, then the body blocks (binary). On text carriers the
    /// body is decoded as a Bottle and sent as its text.
    pub async fn write_message(&mut self, command: &PortCommand, body: &[&[u8]]) -> Result<()> {
        let total: usize = body.iter().map(|b| b.len()).sum();
        if self.carrier.is_text() || total <= 16 * 1024 {
            // Small messages go out in one write (one segment).
            let mut out = Vec::with_capacity(64 + total);
            self.encode_message(command, body, &mut out)?;
            return self.write_encoded(&out).await;
        }
        // Large bodies: the index, the command and the small blocks in one buffer, the large
        // blocks as they are, all in vectored writes (one syscall, no copy of the large ones).
        let cmd = command.to_binary();
        let mut lens = Vec::with_capacity(body.len() + 1);
        lens.push(cmd.len());
        lens.extend(body.iter().filter(|b| !b.is_empty()).map(|b| b.len()));
        let mut smalls: Vec<Vec<u8>> = Vec::new();
        let mut head = Vec::with_capacity(24 + 4 * lens.len() + cmd.len() + 64);
        encode_index(&lens, &mut head);
        head.extend_from_slice(&cmd);
        // Which parts are copied runs of small blocks (index into `smalls`) and which are
        // large blocks written from their own buffers.
        let mut order: Vec<std::result::Result<usize, &[u8]>> = Vec::new();
        for b in body.iter().filter(|b| !b.is_empty()) {
            if b.len() >= WRITE_AS_IS {
                if !head.is_empty() {
                    smalls.push(std::mem::take(&mut head));
                    order.push(Ok(smalls.len() - 1));
                }
                order.push(Err(b));
            } else {
                head.extend_from_slice(b);
            }
        }
        if !head.is_empty() {
            smalls.push(head);
            order.push(Ok(smalls.len() - 1));
        }
        let parts: Vec<&[u8]> = order
            .iter()
            .map(|p| match p {
                Ok(i) => smalls[*i].as_slice(),
                Err(b) => b,
            })
            .collect();
        self.write_all_vectored(&parts).await
    }

    /// Writes every byte of `parts`, in order, with vectored writes.
    async fn write_all_vectored(&mut self, parts: &[&[u8]]) -> Result<()> {
        let (mut part, mut at) = (0, 0);
        while part < parts.len() {
            let slices: Vec<IoSlice<'_>> = std::iter::once(&parts[part][at..])
                .chain(parts[part + 1..].iter().copied())
                .map(IoSlice::new)
                .collect();
            let mut n = self.stream.write_vectored(&slices).await?;
            if n == 0 {
                return Err(std::io::Error::from(std::io::ErrorKind::WriteZero).into());
            }
            while part < parts.len() && n >= parts[part].len() - at {
                n -= parts[part].len() - at;
                part += 1;
                at = 0;
            }
            at += n;
        }
        Ok(())
    }

    /// Reads the reply to a `d` or admin message: a self-delimiting binary Bottle (tcp,
    /// fast_tcp) or one text Bottle (text_ack).
    pub async fn read_reply(&mut self) -> Result<Bottle> {
        let limits = self.limits;
        if self.carrier.is_text() {
            let m = self.read_text("reply", TextReader::bottle).await?;
            return Ok(parse_text_bottle(m.body.unwrap_or_default(), limits.bottle).await?);
        }
        // A binary Bottle says its own length as it goes: find its extent as the bytes arrive
        // (each byte scanned once), then decode it once.
        let mut extent = BottleExtent::default();
        let ((), used) = self
            .fill("reply", |buf| {
                let end = extent.scan(buf).map_err(FrameError::Bottle)?;
                // Its length once complete, else what it already says it needs: refused
                // before it arrives.
                let len = end.unwrap_or_else(|| buf.len().saturating_add(extent.need()));
                if len > limits.max_message {
                    return Err(FrameError::TooLarge {
                        what: "reply",
                        len: len as u64,
                        max: limits.max_message,
                    });
                }
                Ok(match end {
                    Some(n) => Progress::Done((), n),
                    None => Progress::Need(extent.need()),
                })
            })
            .await?;
        let reply = self.buf.split_to(used).freeze();
        Ok(decode_bottle(reply, limits.bottle).await?)
    }

    /// Waits for the ack of the last message, on carriers that ack.
    pub async fn read_ack(&mut self) -> Result<()> {
        let limits = self.limits;
        match self.carrier {
            Carrier::Tcp => self.read_frame("ack", |b| decode_tcp_ack(b, limits)).await,
            Carrier::TextAck => self.read_frame("ack", decode_text_ack).await,
            _ => Ok(()),
        }
    }

    /// Sends `q` (close), waits for its ack where the carrier acks, and shuts the socket.
    pub async fn close(mut self) -> Result<()> {
        self.write_message(&PortCommand::Quit, &[]).await?;
        let r = self.read_ack().await;
        let _ = self.stream.shutdown().await;
        match r {
            Err(ConnectionError::Closed) => Ok(()),
            r => r,
        }
    }

    /// Shuts the socket without a `q`.
    pub async fn shutdown(mut self) {
        let _ = self.stream.shutdown().await;
    }

    /// Waits until the peer closes or sends something (output units use it to notice a reader
    /// that went away while idle). On carriers without acks nothing is expected, so whatever
    /// arrives (a text receiver's `Welcome` line) is discarded; on tcp unexpected bytes are
    /// kept for the next read, up to a small bound.
    pub async fn readable(&mut self) -> Result<()> {
        self.buf.reserve(256);
        let n = self.stream.read_buf(&mut self.buf).await?;
        if n == 0 {
            return Err(ConnectionError::Closed);
        }
        if !self.carrier.requires_ack() {
            self.buf.clear();
        } else if self.buf.len() > 4096 {
            return Err(FrameError::TooLarge {
                what: "unrequested data from a reader",
                len: self.buf.len() as u64,
                max: 4096,
            }
            .into());
        }
        Ok(())
    }
}

/// The carrier an address or admin destination asks for, defaulting to tcp; `None` when the
/// name is not a carrier this crate speaks.
pub(crate) fn carrier_or_tcp(name: Option<&str>) -> Option<Carrier> {
    match name {
        None | Some("") => Some(Carrier::Tcp),
        Some(n) => carrier::Carrier::from_name(n).filter(Carrier::is_supported),
    }
}

//! The udp carrier's sockets (`docs/yarp-protocol.md` §2.11). The handshake is tcp's, on a
//! [`Connection`]: the receiver opens a UDP socket and answers with its port, the sender closes
//! the TCP connection and sends every message as datagrams. mcast's receiving end is the same
//! socket joined to the group its writer named in the header ([`UdpInput::join`]). The framing and the strict
//! reassembly are [`yarp_proto::datagram`]; this file only moves datagrams, and counts.
//!
//! Datagrams are lost when the receiver's socket buffer overflows (a burst of large images):
//! each receiving socket asks for [`RECV_BUFFER`] bytes, which Linux caps at
//! `net.core.rmem_max` (often 208 KiB, less than one 320×240 image). Raise it with
//! `sysctl -w net.core.rmem_max=8388608`; a port that drops messages says so, with the size it
//! got, and counts the drops ([`UdpStats`]).

use crate::connection::{Connection, ConnectionError};
use bytes::Bytes;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use tokio::net::UdpSocket;
use yarp_proto::carrier::{encode_index, Limits};
use yarp_proto::command::PortCommand;
use yarp_proto::datagram::{encode_datagrams, DropReason, Pushed, Reassembler, MAX_DATAGRAM};
use yarp_proto::mcast::McastGroup;

/// Receive buffer each udp input asks for: 8 MiB, about 36 images of 320×240 rgb in flight.
pub const RECV_BUFFER: usize = 8 * 1024 * 1024;

/// Send buffer each udp output asks for: a few images, so a burst is not refused locally.
const SEND_BUFFER: usize = 1024 * 1024;

/// How a udp output spaces its datagrams. Nothing slows a udp writer down (no acks), so a
/// large message leaves in one burst; a reader whose socket buffer cannot hold it loses the
/// datagrams that do not fit. YARP's writer pauses 1 ms after every datagram more than 3/4 full,
/// whatever the reader; ours sends up to `burst` bytes back to back, and then waits until
/// `pause` has passed since the burst began, so the reader can drain its buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UdpPacing {
    /// Bytes sent back to back (datagram headers included); `usize::MAX` never pauses.
    pub burst: usize,
    /// Time a burst owns before the next one may start.
    pub pause: std::time::Duration,
}

impl Default for UdpPacing {
    /// Two full datagrams (128 KiB) per millisecond: a Linux receive buffer of the default
    /// size (208 KiB) holds them, and a 320×240 rgb image takes two bursts.
    fn default() -> Self {
        UdpPacing {
            burst: 2 * MAX_DATAGRAM,
            pause: std::time::Duration::from_millis(1),
        }
    }
}

/// What a port's udp inputs have received and lost, summed over its connections.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UdpStats {
    /// Datagrams received from the writers (wake-ups included).
    pub datagrams: u64,
    /// Whole messages delivered.
    pub messages: u64,
    /// Messages dropped, each counted once: CRC errors, gaps, bytes that are no message.
    pub dropped: u64,
    /// Of the drops: CRC errors.
    pub crc_errors: u64,
    /// Of the drops: lost datagrams (gaps in the numbering).
    pub gaps: u64,
    /// Of the drops: datagrams without a header, messages that disagree with their index.
    pub malformed: u64,
    /// Datagrams from hosts other than the writer's, ignored.
    pub foreign: u64,
}

/// The counters behind [`UdpStats`], shared by a port's udp inputs.
#[derive(Debug, Default)]
pub(crate) struct UdpCounters {
    datagrams: AtomicU64,
    messages: AtomicU64,
    dropped: AtomicU64,
    crc_errors: AtomicU64,
    gaps: AtomicU64,
    malformed: AtomicU64,
    foreign: AtomicU64,
}

impl UdpCounters {
    /// A snapshot.
    pub(crate) fn stats(&self) -> UdpStats {
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        UdpStats {
            datagrams: get(&self.datagrams),
            messages: get(&self.messages),
            dropped: get(&self.dropped),
            crc_errors: get(&self.crc_errors),
            gaps: get(&self.gaps),
            malformed: get(&self.malformed),
            foreign: get(&self.foreign),
        }
    }

    fn count(&self, pushed: &Pushed) {
        self.datagrams.fetch_add(1, Ordering::Relaxed);
        if pushed.message.is_some() {
            self.messages.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(reason) = &pushed.dropped {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            let which = match reason {
                DropReason::Crc => &self.crc_errors,
                DropReason::Gap { .. } => &self.gaps,
                DropReason::Runt(_) | DropReason::Malformed(_) => &self.malformed,
            };
            which.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// A UDP socket with the buffer sizes asked for (the kernel may give less).
fn socket(bind: SocketAddr, recv: usize, send: usize) -> std::io::Result<UdpSocket> {
    let domain = socket2::Domain::for_address(bind);
    let s = socket2::Socket::new(domain, socket2::Type::DGRAM, Some(socket2::Protocol::UDP))?;
    // Best effort: a smaller buffer only makes losses likelier, and they are reported.
    let _ = s.set_recv_buffer_size(recv);
    let _ = s.set_send_buffer_size(send);
    s.set_nonblocking(true)?;
    s.bind(&bind.into())?;
    UdpSocket::from_std(s.into())
}

/// One message a udp input received: its port command and body.
#[derive(Debug)]
pub(crate) struct UdpMessage {
    pub(crate) command: PortCommand,
    pub(crate) body: Bytes,
}

/// What one receive gave.
#[derive(Debug)]
pub(crate) enum Received {
    /// A whole message.
    Message(UdpMessage),
    /// A message was lost, for this reason.
    Dropped(DropReason),
}

/// The receiving end of one udp connection.
#[derive(Debug)]
pub(crate) struct UdpInput {
    socket: UdpSocket,
    writer: IpAddr,
    reassembler: Reassembler,
    buf: Vec<u8>,
    /// The receive buffer the kernel granted (Linux reports twice what it reserves).
    granted: usize,
}

impl UdpInput {
    /// Opens a UDP socket on `local` (the address the writer's TCP connection reached, any
    /// port) that takes datagrams from `writer`'s host.
    pub(crate) fn open(local: IpAddr, writer: IpAddr, limits: Limits) -> std::io::Result<UdpInput> {
        let socket = socket(SocketAddr::new(local, 0), RECV_BUFFER, 0)?;
        Ok(UdpInput::from_socket(socket, writer, limits))
    }

    /// Joins `group` on the interface at `iface` (the address the writer's TCP connection
    /// reached) and takes its datagrams from `writer`'s host. The socket shares the group's
    /// port with other readers on this host, as YARP's do; closing it leaves the group.
    pub(crate) fn join(
        group: McastGroup,
        iface: Ipv4Addr,
        writer: IpAddr,
        limits: Limits,
    ) -> std::io::Result<UdpInput> {
        let s = socket2::Socket::new(
            socket2::Domain::IPV4,
            socket2::Type::DGRAM,
            Some(socket2::Protocol::UDP),
        )?;
        s.set_reuse_address(true)?;
        let _ = s.set_recv_buffer_size(RECV_BUFFER);
        s.set_nonblocking(true)?;
        // Bound to the group itself, so datagrams of other groups on the same port stay out.
        s.bind(&SocketAddr::new(group.addr.into(), group.port).into())?;
        s.join_multicast_v4(&group.addr, &iface)?;
        let socket = UdpSocket::from_std(s.into())?;
        Ok(UdpInput::from_socket(socket, writer, limits))
    }

    fn from_socket(socket: UdpSocket, writer: IpAddr, limits: Limits) -> UdpInput {
        let granted = socket2::SockRef::from(&socket)
            .recv_buffer_size()
            .unwrap_or(0)
            / 2;
        UdpInput {
            socket,
            writer,
            reassembler: Reassembler::new(limits),
            buf: vec![0; 65_536],
            granted,
        }
    }

    /// The UDP port the writer is to send to.
    pub(crate) fn port(&self) -> std::io::Result<u16> {
        Ok(self.socket.local_addr()?.port())
    }

    /// The receive buffer the kernel granted, in bytes.
    pub(crate) fn granted(&self) -> usize {
        self.granted
    }

    /// Waits for the next message or the next loss, counting in `counters`. Datagrams from
    /// other hosts than the writer's are ignored (counted as foreign).
    pub(crate) async fn next(
        &mut self,
        counters: &UdpCounters,
    ) -> Result<Received, ConnectionError> {
        loop {
            let (n, from) = self.socket.recv_from(&mut self.buf).await?;
            if from.ip() != self.writer {
                counters.foreign.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            let pushed = self.reassembler.push(&self.buf[..n]);
            counters.count(&pushed);
            if let Some(m) = pushed.message {
                let payload = Bytes::from(m.bytes).slice(m.payload);
                match PortCommand::decode_binary(&payload) {
                    Ok((command, used)) => {
                        return Ok(Received::Message(UdpMessage {
                            command,
                            body: payload.slice(used..),
                        }))
                    }
                    Err(e) => {
                        // Whole, but no message: a drop, not a delivery.
                        counters.messages.fetch_sub(1, Ordering::Relaxed);
                        counters.malformed.fetch_add(1, Ordering::Relaxed);
                        counters.dropped.fetch_add(1, Ordering::Relaxed);
                        return Ok(Received::Dropped(DropReason::Malformed(e.into())));
                    }
                }
            }
            if let Some(reason) = pushed.dropped {
                return Ok(Received::Dropped(reason));
            }
        }
    }
}

/// The sending end of one udp connection.
#[derive(Debug)]
pub(crate) struct UdpOutput {
    socket: UdpSocket,
    scratch: Vec<u8>,
    pacing: UdpPacing,
    /// When the current burst began, and the bytes sent in it.
    burst_start: tokio::time::Instant,
    burst_bytes: usize,
}

impl UdpOutput {
    /// Finishes a udp handshake made on `conn` (whose header reply named the reader's UDP
    /// port): closes the TCP connection and opens a UDP socket on the same local address and,
    /// as YARP, the same port number when it is free, sending to the reader's host.
    pub(crate) async fn open(
        conn: Connection,
        pacing: UdpPacing,
    ) -> Result<UdpOutput, ConnectionError> {
        let local = conn.local_addr()?;
        let reader = conn
            .peer_addr()
            .ok_or(ConnectionError::Truncated("udp handshake"))?;
        let port = conn
            .udp_port()
            .ok_or(ConnectionError::Truncated("udp handshake"))?;
        conn.shutdown().await;
        let socket = match socket(local, 0, SEND_BUFFER) {
            Ok(s) => s,
            Err(_) => socket(SocketAddr::new(local.ip(), 0), 0, SEND_BUFFER)?,
        };
        socket.connect(SocketAddr::new(reader.ip(), port)).await?;
        Ok(UdpOutput {
            socket,
            scratch: Vec::new(),
            pacing,
            burst_start: tokio::time::Instant::now(),
            burst_bytes: 0,
        })
    }

    /// Sends one message (the same bytes as on tcp: index, command, body) as datagrams.
    pub(crate) async fn send(
        &mut self,
        command: &PortCommand,
        body: &[&[u8]],
    ) -> Result<(), ConnectionError> {
        let cmd = command.to_binary();
        let mut lens = Vec::with_capacity(body.len() + 1);
        lens.push(cmd.len());
        lens.extend(body.iter().filter(|b| !b.is_empty()).map(|b| b.len()));
        let mut head = Vec::with_capacity(24 + 4 * lens.len() + cmd.len());
        encode_index(&lens, &mut head);
        head.extend_from_slice(&cmd);
        let mut parts: Vec<&[u8]> = Vec::with_capacity(body.len() + 1);
        parts.push(&head);
        parts.extend(body.iter().copied());
        self.scratch.clear();
        let ranges = encode_datagrams(&parts, MAX_DATAGRAM, &mut self.scratch);
        for r in ranges {
            if self.burst_bytes.saturating_add(r.len()) > self.pacing.burst {
                tokio::time::sleep_until(self.burst_start + self.pacing.pause).await;
                self.burst_bytes = 0;
            }
            if self.burst_bytes == 0 {
                self.burst_start = tokio::time::Instant::now();
            }
            self.burst_bytes += r.len();
            self.socket.send(&self.scratch[r]).await?;
        }
        Ok(())
    }
}

/// The rate-limited line a udp input logs when it drops a message: what was lost, how often,
/// and how to make it rarer.
pub(crate) fn drop_warning(
    source: &str,
    reason: &DropReason,
    stats: UdpStats,
    granted: usize,
) -> String {
    format!(
        "udp input from {source}: dropped a message ({reason}); {} of {} messages dropped so \
         far ({} CRC errors, {} lost datagrams, {} malformed). Datagrams are lost when the \
         receive buffer overflows: this socket got {} KiB of the {} KiB it asked for; raise \
         the limit with `sysctl -w net.core.rmem_max={}`, or connect with tcp",
        stats.dropped,
        stats.dropped + stats.messages,
        stats.crc_errors,
        stats.gaps,
        stats.malformed,
        granted / 1024,
        RECV_BUFFER / 1024,
        RECV_BUFFER,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drop_says_what_was_lost_and_how_to_raise_the_buffer() {
        let stats = UdpStats {
            messages: 90,
            dropped: 10,
            crc_errors: 1,
            gaps: 9,
            ..UdpStats::default()
        };
        let reason = DropReason::Gap {
            expected: 2,
            got: 0,
        };
        let line = drop_warning("/icub/cam/left", &reason, stats, 212_992);
        for part in [
            "udp input from /icub/cam/left",
            "datagram 0 arrived where 2 was due",
            "10 of 100 messages dropped",
            "1 CRC errors, 9 lost datagrams",
            "this socket got 208 KiB of the 8192 KiB",
            "sysctl -w net.core.rmem_max=8388608",
        ] {
            assert!(line.contains(part), "{part:?} missing from: {line}");
        }
    }
}

//! The machinery every port shares ([`crate::output::OutputPort`], [`crate::input::InputPort`],
//! [`crate::rpc::RpcServer`]), split as YARP splits its `PortCore`:
//!
//! - `core`: the port itself (YARP's `PortCore`): registration with the name server, the
//!   listening socket and its connection cap, the table of connections, admin (`[add]`,
//!   `[del]`, `[list]`, …) and the legacy text commands, clean close;
//! - `input_unit`: one accepted connection (`PortCoreInputUnit`): its handshake, then each
//!   message to the port's role (inbox, RPC handler) and its reply or ack;
//! - `output_unit`: one connection to a reader (`PortCoreOutputUnit`): a task that sends the
//!   reader's queue in order;
//! - `http_unit`: a browser on the port (the http carrier): the index page, the owner's pages,
//!   an output port's images as MJPEG;
//! - `queue`: the bounded queues between them: a reader's send queue, an input port's inbox.
//!
//! Every connection runs in its own task; a connection that breaks the protocol is closed with
//! one `tracing` line and the port keeps serving the others.

pub(crate) mod core;
pub(crate) mod http_unit;
mod input_unit;
pub(crate) mod output_unit;
pub(crate) mod queue;

use std::time::Duration;
use yarp_proto::carrier::Limits;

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

/// Default most connections a port serves at once: an idle connection costs about 11 KB (1,000
/// held open on `careful yarp read` grew its RSS by 11.1 KB each: the repository's
/// `benches/hostile_peers.rs`, "idle connections"), so thousands cost little, and idle writers (a
/// key-press source, an RPC client between calls) never lock the others out.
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
    /// Output ports: how fast a udp output sends its datagrams.
    pub udp_pacing: crate::udp::UdpPacing,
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
            udp_pacing: crate::udp::UdpPacing::default(),
        }
    }
}

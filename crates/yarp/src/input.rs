//! [`InputPort`]: a port that receives from any number of writers.

use crate::message::Delivery;
use crate::nameclient::NameClient;
use crate::port::core::{PortHandle, Role};
use crate::port::queue::Inbox;
use crate::port::PortOptions;
use crate::remote::PortError;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use yarp_proto::admin::Direction;
use yarp_proto::carrier::Carrier;

/// A port that receives from any number of writers, with BufferedPort semantics
/// ([`crate::port::InputPolicy`]). Refuses `[add]` (`Outputs not allowed`), replies to `d` with an empty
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

    /// Answers browsers' requests with the owner's pages first ([`crate::http::HttpHandler`]);
    /// what it leaves is the port's index page ([`crate::http`]).
    pub fn set_http_handler(&self, handler: crate::http::HttpHandler) {
        self.handle.core.set_http_handler(handler);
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

    /// What this port's udp inputs received and lost (datagrams, messages, drops by reason),
    /// summed over its udp connections since it opened.
    pub fn udp_stats(&self) -> crate::udp::UdpStats {
        self.handle.core.udp.stats()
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
        crate::remote::connect(&self.handle.core.names, src, self.name(), Some(carrier)).await
    }

    /// Closes the port: sources are asked to disconnect, the name is unregistered, and
    /// pending `read`s return `None`.
    pub async fn close(self) -> Result<(), PortError> {
        self.handle.close().await
    }
}

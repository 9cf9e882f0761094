//! Talking to other ports by name, the way YARP's tools do: checking names, finding a port's
//! address at the name server, one-shot admin calls (`[list]`, `[add]`, `[del]`), and
//! `yarp connect`/`yarp disconnect`. Below both the ports and [`crate::rpc`], which use
//! it, so neither depends on the other for it.

use crate::connection::{Connection, ConnectionError};
use crate::nameclient::{NameClient, NameClientError};
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;
use yarp_proto::admin::{self, AdminRequest, Direction};
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::{Carrier, Limits};
use yarp_proto::command::PortCommand;
use yarp_proto::names::Registration;

/// Why a port operation failed.
#[derive(Debug, thiserror::Error)]
pub enum PortError {
    /// The port name is not a valid YARP name.
    #[error("bad port name {0:?}: must start with '/', not end with '/', have no spaces")]
    BadName(String),
    /// The name server failed.
    #[error(transparent)]
    Names(#[from] NameClientError),
    /// The name server does not know the port.
    #[error("port {0} is not registered")]
    Unknown(String),
    /// A socket failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// A connection failed.
    #[error(transparent)]
    Connection(#[from] ConnectionError),
    /// A request was refused by the other port (its answer).
    #[error("{0}")]
    Refused(String),
    /// This port could not add or remove a connection.
    #[error(transparent)]
    Route(#[from] RouteError),
    /// A reply did not arrive in time.
    #[error("timed out: {0}")]
    Timeout(String),
}

/// Why a port could not add or remove one of its connections (`[add]`, `[del]`, `/NAME`,
/// `!/NAME`, `~/NAME`, [`crate::output::OutputPort::connect`]). Its text is what YARP answers.
#[derive(Debug, thiserror::Error)]
pub enum RouteError {
    /// This kind of port has no outputs (input ports and RPC servers refuse `[add]`).
    #[error("Outputs not allowed")]
    OutputsNotAllowed,
    /// The carrier asked for is not one this crate speaks.
    #[error("Do not know how to connect to {shown}")]
    UnsupportedCarrier {
        /// The destination as it was asked for.
        shown: String,
        /// The carrier name.
        carrier: String,
    },
    /// The name server does not know the destination, or could not be asked.
    #[error("Do not know how to connect to {shown}")]
    UnknownDestination {
        /// The destination as it was asked for.
        shown: String,
    },
    /// The destination did not accept the connection.
    #[error("Cannot connect to {shown}")]
    CannotConnect {
        /// The destination as it was asked for.
        shown: String,
        /// What went wrong.
        #[source]
        source: ConnectionError,
    },
    /// There is no output to this port.
    #[error("Could not find an outgoing connection to {0}")]
    NoSuchOutput(String),
    /// There is no input from this port.
    #[error("Could not find an incoming connection from {0}")]
    NoSuchInput(String),
}

/// Checks a port name: rooted, no trailing `/`, no whitespace.
pub fn validate_name(name: &str) -> Result<(), PortError> {
    let ok = name.starts_with('/')
        && (name.len() == 1 || !name.ends_with('/'))
        && !name.chars().any(char::is_whitespace);
    if ok {
        Ok(())
    } else {
        Err(PortError::BadName(name.to_string()))
    }
}

/// The socket address a registration points to (`localhost` and names resolve to loopback).
pub fn registration_addr(r: &Registration) -> SocketAddr {
    let ip = r
        .host
        .parse::<IpAddr>()
        .unwrap_or(IpAddr::V4(Ipv4Addr::LOCALHOST));
    SocketAddr::new(ip, r.port)
}

/// Looks up a port's address at the name server.
pub async fn lookup(names: &NameClient, port: &str) -> Result<SocketAddr, PortError> {
    match names.query(port).await? {
        Some(r) => Ok(registration_addr(&r)),
        None => Err(PortError::Unknown(port.to_string())),
    }
}

/// Sends one admin Bottle to `port` as YARP tools do (`CONNACK admin`, `a`, the Bottle; read the
/// reply and `<ACK>`; close without `q`), within `timeout`.
pub async fn admin_call(
    names: &NameClient,
    port: &str,
    request: &Bottle,
    timeout: Duration,
) -> Result<Bottle, PortError> {
    let addr = lookup(names, port).await?;
    admin_call_at(addr, request, timeout).await
}

/// [`admin_call`] to a known address.
pub async fn admin_call_at(
    addr: SocketAddr,
    request: &Bottle,
    timeout: Duration,
) -> Result<Bottle, PortError> {
    let fut = async {
        let mut c =
            Connection::connect(addr, Carrier::TextAck, "admin", Limits::default(), timeout)
                .await?;
        c.write_message(&PortCommand::Admin, &[&request.to_bytes()])
            .await?;
        let reply = c.read_reply().await?;
        c.read_ack().await?;
        c.shutdown().await;
        Ok::<_, PortError>(reply)
    };
    tokio::time::timeout(timeout, fut)
        .await
        .map_err(|_| PortError::Timeout(format!("admin request to {addr}")))?
}

/// Connects `src` to `dst` as `yarp connect SRC DST [CARRIER]` does: asks `src` (over admin)
/// for its route to `dst`, then to `[add]` it. The carrier defaults to tcp.
pub async fn connect(
    names: &NameClient,
    src: &str,
    dst: &str,
    carrier: Option<Carrier>,
) -> Result<(), PortError> {
    validate_name(src)?;
    validate_name(dst)?;
    let t = Duration::from_secs(10);
    // Both must exist, as yarp connect checks.
    lookup(names, dst).await?;
    let list = AdminRequest::List {
        direction: Direction::Out,
        target: Some(dst.to_string()),
    };
    admin_call(names, src, &list.to_bottle(), t).await?;
    let carrier = carrier.unwrap_or(Carrier::Tcp);
    let add = AdminRequest::Add {
        dest: format!("{}:/{dst}", carrier.name()),
        carrier: None,
    };
    let reply = admin_call(names, src, &add.to_bottle(), t).await?;
    if admin::reply_is_ok(&reply) {
        Ok(())
    } else {
        Err(PortError::Refused(reply_text(&reply)))
    }
}

/// Disconnects `src` from `dst` as `yarp disconnect SRC DST` does (`[del] DST` to `src`).
pub async fn disconnect(names: &NameClient, src: &str, dst: &str) -> Result<(), PortError> {
    validate_name(src)?;
    validate_name(dst)?;
    let del = AdminRequest::Del(dst.to_string());
    let reply = admin_call(names, src, &del.to_bottle(), Duration::from_secs(10)).await?;
    if admin::reply_is_ok(&reply) {
        Ok(())
    } else {
        Err(PortError::Refused(reply_text(&reply)))
    }
}

fn reply_text(reply: &Bottle) -> String {
    reply
        .iter()
        .find_map(|v| v.as_str())
        .map(|s| s.trim_end().to_string())
        .unwrap_or_else(|| reply.to_text())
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
}

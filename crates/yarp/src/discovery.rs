//! Multicast discovery on tokio: a name server answering `yarp detect`, and [`detect`] finding
//! a server as `yarp detect` does. The datagrams are [`yarp_proto::discovery`]'s.
//!
//! Multicast needs an interface that carries it and a route for 224.0.0.0/4 (a LAN has both;
//! a bare loopback has neither): where joining fails, the server only says so at debug level
//! and serves on, and [`detect`] returns the error.

use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::sync::watch;
use yarp_proto::discovery::{
    decode_query, decode_reply, encode_query, encode_reply, DISCOVERY_GROUP,
};
use yarp_proto::names::Registration;

/// A socket on the discovery group, joined on `iface` (`0.0.0.0`: the interface the kernel's
/// route for the group picks), sending to the group from that interface. Shares the port with
/// the other members on this host (YARP's reuse the address too).
fn group_socket(iface: Ipv4Addr) -> io::Result<UdpSocket> {
    let (group, port) = DISCOVERY_GROUP;
    let s = socket2::Socket::new(
        socket2::Domain::IPV4,
        socket2::Type::DGRAM,
        Some(socket2::Protocol::UDP),
    )?;
    s.set_reuse_address(true)?;
    s.set_nonblocking(true)?;
    s.bind(&SocketAddr::V4(SocketAddrV4::new(group, port)).into())?;
    s.join_multicast_v4(&group, &iface)?;
    s.set_multicast_if_v4(&iface)?;
    s.set_multicast_loop_v4(true)?;
    UdpSocket::from_std(s.into())
}

fn group_addr() -> SocketAddr {
    SocketAddr::V4(SocketAddrV4::new(DISCOVERY_GROUP.0, DISCOVERY_GROUP.1))
}

/// Answers queries for `namespace` on the discovery group with `own()`'s line until `stop`.
/// Returns at once with the error when the group cannot be joined on `iface`.
pub(crate) async fn answer(
    namespace: String,
    iface: Ipv4Addr,
    own: impl Fn() -> Option<Registration>,
    mut stop: watch::Receiver<bool>,
) -> io::Result<()> {
    let socket = group_socket(iface)?;
    let mut buf = vec![0u8; 65_536];
    loop {
        let (n, from) = tokio::select! {
            _ = stop.changed() => return Ok(()),
            r = socket.recv_from(&mut buf) => r?,
        };
        if decode_query(&buf[..n]).as_deref() != Some(namespace.as_str()) {
            continue;
        }
        if let Some(reg) = own() {
            tracing::debug!(
                "name server: answering discovery from {from} with {}",
                reg.to_line()
            );
            socket.send_to(&encode_reply(&reg), group_addr()).await?;
        }
    }
}

/// Finds the name server of `namespace` by multicast, as `yarp detect` does: one query on
/// the discovery group from `iface` (`0.0.0.0` for the default route's), then the first
/// registration line any server answers within `wait`. `Ok(None)` when none answered.
pub async fn detect(
    namespace: &str,
    iface: Ipv4Addr,
    wait: Duration,
) -> io::Result<Option<Registration>> {
    let socket = group_socket(iface)?;
    socket
        .send_to(&encode_query(namespace), group_addr())
        .await?;
    let mut buf = vec![0u8; 65_536];
    let deadline = tokio::time::Instant::now() + wait;
    loop {
        let got = tokio::time::timeout_at(deadline, socket.recv_from(&mut buf)).await;
        let Ok(received) = got else {
            return Ok(None);
        };
        let (n, _) = received?;
        // Our own query comes back too (multicast loop), as do other clients' queries.
        if let Some(reg) = decode_reply(&buf[..n]).filter(|r| r.name == namespace) {
            return Ok(Some(reg));
        }
    }
}

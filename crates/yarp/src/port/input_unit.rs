//! One accepted connection (YARP's `PortCoreInputUnit`): the handshake, then every message to
//! the port's role (an input port's inbox, an RPC handler, an output port's acks), its reply or
//! ack, and the text commands a person types over `telnet`.

use super::core::{Core, HandlerThread, Role, RpcHandler};
use crate::connection::{Accepted, Connection, ConnectionError, Incoming};
use crate::message::Delivery;
use crate::remote::RouteError;
use crate::udp::{drop_warning, Received, UdpInput};
use bytes::Bytes;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::SystemTime;
use tokio::net::TcpStream;
use yarp_proto::admin;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;
use yarp_proto::command::PortCommand;
use yarp_proto::mcast::{Debayer, SenderSpec};
use yarp_proto::stamp::Stamp;

/// A connection from another port into this one.
#[derive(Debug)]
pub(crate) struct InputRecord {
    pub(crate) id: u64,
    pub(crate) from: String,
    pub(crate) carrier: Carrier,
    pub(crate) task: tokio::task::AbortHandle,
}

const TEXT_HELP: &str = "This is a YARP port. Here are the commands you can use:\r\n\
d   send data (a Bottle on the next line), reply wanted\r\n\
D   send data, no reply\r\n\
a   send an administrative Bottle on the next line ([help] lists them)\r\n\
*   describe this port\r\n\
/port      add an output to /port\r\n\
!/port     remove the output to /port\r\n\
~/port     remove the input from /port\r\n\
q   close this connection\r\n";

/// Serves one accepted connection until it closes or misbehaves.
pub(crate) async fn serve(core: Arc<Core>, stream: TcpStream, peer: SocketAddr, id: u64) {
    let mut conn = match Connection::accept_any(
        stream,
        core.addr.port(),
        core.opts.limits,
        core.opts.handshake_timeout,
    )
    .await
    {
        Ok(Accepted::Yarp(c)) => *c,
        Ok(Accepted::Http { stream, head }) => {
            return super::http_unit::serve_http(core, stream, head, peer, id).await;
        }
        Err(ConnectionError::Closed) => return, // a probe (`yarp exists`, `yarp clean`)
        Err(e) => {
            core.warnings.warn(
                &core.name,
                peer.ip(),
                e.kind(),
                &format!(
                    "refusing connection from {peer}: {e}; the port keeps serving the others \
                     (check that {peer} speaks YARP: tcp, fast_tcp, text, udp or mcast carrier, or http)"
                ),
            );
            return;
        }
    };
    let source = conn.sender_port().to_string();
    let carrier = conn.carrier();
    core.register_input(id, &source, carrier);
    match carrier {
        Carrier::Udp => return serve_udp(&core, conn, &source, peer).await,
        Carrier::Mcast => return serve_mcast(&core, conn, &source, peer).await,
        _ => {}
    }
    if source.starts_with('/') {
        tracing::debug!(port = %core.name, "receiving input from {source} using {carrier}");
    }
    loop {
        let msg = match conn.read_message().await {
            Ok(m) => m,
            Err(ConnectionError::Closed) => break,
            Err(e) => {
                core.warnings.warn(
                    &core.name,
                    peer.ip(),
                    e.kind(),
                    &format!(
                        "dropping connection from {source} ({peer}): {e}; messages already \
                         received are kept, {source} must connect again (check what it sends)"
                    ),
                );
                break;
            }
        };
        match handle(&core, &mut conn, &source, msg).await {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                core.warnings.warn(
                    &core.name,
                    peer.ip(),
                    e.kind(),
                    &format!(
                        "dropping connection from {source} ({peer}): {e}; messages already \
                         received are kept, {source} must connect again (check what it sends)"
                    ),
                );
                break;
            }
        }
    }
    if source.starts_with('/') {
        tracing::debug!(port = %core.name, "removing input from {source}");
    }
    conn.shutdown().await;
}

/// Serves a udp input: opens its UDP socket, answers the header with its port (which closes
/// the TCP connection), then delivers its datagrams ([`serve_datagrams`]).
async fn serve_udp(core: &Arc<Core>, conn: Connection, source: &str, peer: SocketAddr) {
    let refuse = |e: &dyn std::fmt::Display| refuse_datagrams(core, Carrier::Udp, source, peer, e);
    let local = match conn.local_addr() {
        Ok(a) => a.ip(),
        Err(e) => return refuse(&e),
    };
    let input = match UdpInput::open(local, peer.ip(), core.opts.limits) {
        Ok(i) => i,
        Err(e) => return refuse(&e),
    };
    let answered = match input.port() {
        Ok(port) => conn.answer_udp(port).await,
        Err(e) => Err(e.into()),
    };
    if let Err(e) = answered {
        return refuse(&e);
    }
    serve_datagrams(core, input, Carrier::Udp, None, source, peer).await;
}

/// Serves an mcast input: joins the group the writer named on the interface its TCP
/// connection reached (as YARP's `DgramTwoWayStream::join`), closes that connection, then
/// delivers the group's datagrams ([`serve_datagrams`]). A `(recv …)` modifier in the sender
/// name is read here: `(recv bayer)` travels with each message for the port's owner to apply;
/// any other is refused, naming it.
async fn serve_mcast(core: &Arc<Core>, conn: Connection, source: &str, peer: SocketAddr) {
    let refuse =
        |e: &dyn std::fmt::Display| refuse_datagrams(core, Carrier::Mcast, source, peer, e);
    let debayer = match SenderSpec::parse(conn.sender()).and_then(|s| s.recv()) {
        Ok(d) => d,
        Err(e) => return refuse(&e),
    };
    let (group, local) = match (conn.mcast_group(), conn.local_addr()) {
        (Some(g), Ok(SocketAddr::V4(local))) => (g, *local.ip()),
        (None, _) => return refuse(&"no mcast header"),
        (_, Ok(local)) => return refuse(&format!("mcast needs IPv4, reached at {local}")),
        (_, Err(e)) => return refuse(&e),
    };
    let input = match UdpInput::join(group, local, peer.ip(), core.opts.limits) {
        Ok(i) => i,
        Err(e) => return refuse(&format!("cannot join {group} on {local}: {e}")),
    };
    conn.shutdown().await;
    tracing::debug!(port = %core.name, "joined {group} on {local} for {source}");
    serve_datagrams(core, input, Carrier::Mcast, debayer, source, peer).await;
}

fn refuse_datagrams(
    core: &Core,
    carrier: Carrier,
    source: &str,
    peer: SocketAddr,
    e: &dyn std::fmt::Display,
) {
    core.warnings.warn(
        &core.name,
        peer.ip(),
        carrier.name(),
        &format!(
            "refusing {carrier} connection from {source} ({peer}): {e}; the port keeps serving \
             the others (connect with tcp if {carrier} cannot work here)"
        ),
    );
}

/// Delivers a connectionless input's messages until the input is removed (admin `[del]`, or
/// `~SOURCE` out of band, as YARP disconnects a connectionless input) or the writer sends `q`.
/// A lost message is counted and warned about (rate-limited) and the connection carries on.
async fn serve_datagrams(
    core: &Arc<Core>,
    mut input: UdpInput,
    carrier: Carrier,
    debayer: Option<Debayer>,
    source: &str,
    peer: SocketAddr,
) {
    tracing::debug!(port = %core.name, "receiving input from {source} using {carrier}");
    loop {
        match input.next(&core.udp).await {
            Ok(Received::Message(m)) => match m.command {
                PortCommand::Data { envelope, .. } => {
                    // No replies and no acks without a connection: the answer is dropped.
                    let sent = Sent {
                        carrier,
                        source,
                        debayer,
                    };
                    if let Err(e) = data_answer(core, sent, envelope, m.body).await {
                        tracing::debug!(port = %core.name, "{carrier} message from {source}: {e}");
                    }
                }
                PortCommand::Quit => break,
                other => {
                    tracing::debug!(port = %core.name, "{carrier} input from {source}: ignoring {other:?}")
                }
            },
            Ok(Received::Dropped(reason)) => {
                core.warnings.warn(
                    &core.name,
                    peer.ip(),
                    "udp message dropped",
                    &drop_warning(source, &reason, core.udp.stats(), input.granted()),
                );
            }
            Err(e) => {
                core.warnings.warn(
                    &core.name,
                    peer.ip(),
                    e.kind(),
                    &format!("dropping {carrier} input from {source} ({peer}): {e}"),
                );
                break;
            }
        }
    }
    tracing::debug!(port = %core.name, "removing {carrier} input from {source}");
}

/// Handles one message; `Ok(false)` ends the connection.
async fn handle(
    core: &Arc<Core>,
    conn: &mut Connection,
    source: &str,
    msg: Incoming,
) -> Result<bool, ConnectionError> {
    let (told, keep_open) = match msg.command {
        PortCommand::Data { reply, envelope } => {
            let sent = Sent {
                carrier: conn.carrier(),
                source,
                debayer: None,
            };
            let answer = data_answer(core, sent, envelope, msg.body).await?;
            // Always answer a `d` on a reply-capable carrier, so the sender never waits.
            if reply {
                conn.write_reply_and_ack(&answer).await?;
            } else {
                conn.write_ack().await?;
            }
            return Ok(true);
        }
        PortCommand::Admin => {
            let request = crate::connection::decode_bottle(msg.body, core.opts.limits.bottle).await;
            let reply = match request {
                Ok(b) => core.admin(&b).await,
                Err(_) => admin::unknown_reply(),
            };
            conn.write_reply_and_ack(&reply).await?;
            return Ok(true);
        }
        PortCommand::Quit => (None, false),
        PortCommand::Reverse => (
            Some("Reverse connections are not supported by this port.\r\n".to_string()),
            false,
        ),
        PortCommand::AddOutput(dest) => (Some(outcome(core.add_output(&dest, None).await)), true),
        PortCommand::RemoveOutput(dest) => (Some(outcome(core.remove_output(&dest).await)), true),
        PortCommand::RemoveInput(src) => (Some(outcome(core.remove_input(&src))), true),
        PortCommand::Describe => (Some(core.describe()), true),
        PortCommand::Help => (Some(TEXT_HELP.to_string()), true),
        PortCommand::Unknown(_) => (Some("Port command not understood.\r\n".to_string()), true),
    };
    // The legacy commands answer in words only on the text carriers (a person at `telnet`).
    if let Some(words) = told.filter(|_| conn.carrier().is_text()) {
        conn.write_text(&words).await?;
    }
    conn.write_ack().await?;
    Ok(keep_open)
}

/// A route change's text for the person who asked: YARP's success line or the error's.
fn outcome(r: Result<String, RouteError>) -> String {
    format!("{}\r\n", r.unwrap_or_else(|e| e.to_string()))
}

/// What a data message gets: an input port queues it (the reply is empty), an RPC server's
/// handler answers it, an output port ignores it.
/// Where a message came from: the carrier, the sender's port, and what its `(recv …)` asked.
#[derive(Clone, Copy)]
struct Sent<'a> {
    carrier: Carrier,
    source: &'a str,
    debayer: Option<Debayer>,
}

async fn data_answer(
    core: &Arc<Core>,
    sent: Sent<'_>,
    envelope: Option<String>,
    body: Bytes,
) -> Result<Bottle, ConnectionError> {
    match &core.role {
        Role::Input(inbox) => {
            let stamp = envelope
                .as_deref()
                .and_then(Stamp::parse)
                .filter(Stamp::is_valid);
            inbox
                .push(Delivery {
                    body,
                    envelope,
                    stamp,
                    source: sent.source.to_string(),
                    carrier: sent.carrier,
                    debayer: sent.debayer,
                    arrival: SystemTime::now(),
                })
                .await;
            Ok(Bottle::new())
        }
        Role::Rpc(handler, thread) => {
            let request = crate::connection::decode_bottle(body, core.opts.limits.bottle).await?;
            Ok(call_handler(handler, *thread, request).await)
        }
        Role::Output => Ok(Bottle::new()),
    }
}

/// Runs an RPC handler where it asked to run; a panic in it is the reply `error "rpc handler
/// panicked"`, and the port carries on.
async fn call_handler(handler: &RpcHandler, thread: HandlerThread, request: Bottle) -> Bottle {
    let panicked = || Bottle::new().with("error").with("rpc handler panicked");
    match thread {
        HandlerThread::Inline => {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| handler(request)))
                .unwrap_or_else(|_| panicked())
        }
        HandlerThread::Blocking => {
            let h = handler.clone();
            tokio::task::spawn_blocking(move || h(request))
                .await
                .unwrap_or_else(|_| panicked())
        }
    }
}

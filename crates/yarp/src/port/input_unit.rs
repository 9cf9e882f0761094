//! One accepted connection (YARP's `PortCoreInputUnit`): the handshake, then every message to
//! the port's role (an input port's inbox, an RPC handler, an output port's acks), its reply or
//! ack, and the text commands a person types over `telnet`.

use super::core::{Core, HandlerThread, Role, RpcHandler};
use crate::connection::{Connection, ConnectionError, Incoming};
use crate::message::Delivery;
use crate::remote::RouteError;
use bytes::Bytes;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::SystemTime;
use tokio::net::TcpStream;
use yarp_proto::admin;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;
use yarp_proto::command::PortCommand;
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
    let mut conn = match Connection::accept(
        stream,
        core.addr.port(),
        core.opts.limits,
        core.opts.handshake_timeout,
    )
    .await
    {
        Ok(c) => c,
        Err(ConnectionError::Closed) => return, // a probe (`yarp exists`, `yarp clean`)
        Err(e) => {
            core.warnings.warn(
                &core.name,
                peer.ip(),
                e.kind(),
                &format!(
                    "refusing connection from {peer}: {e}; the port keeps serving the others \
                     (check that {peer} speaks YARP: tcp, fast_tcp or text carrier)"
                ),
            );
            return;
        }
    };
    let source = conn.sender_port().to_string();
    let carrier = conn.carrier();
    core.register_input(id, &source, carrier);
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

/// Handles one message; `Ok(false)` ends the connection.
async fn handle(
    core: &Arc<Core>,
    conn: &mut Connection,
    source: &str,
    msg: Incoming,
) -> Result<bool, ConnectionError> {
    let (told, keep_open) = match msg.command {
        PortCommand::Data { reply, envelope } => {
            let answer = data_answer(core, conn.carrier(), source, envelope, msg.body).await?;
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
async fn data_answer(
    core: &Arc<Core>,
    carrier: Carrier,
    source: &str,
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
                    source: source.to_string(),
                    carrier,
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

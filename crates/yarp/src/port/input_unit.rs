//! One accepted connection (YARP's `PortCoreInputUnit`): the handshake, then every message to
//! the port's role (an input port's inbox, an RPC handler, an output port's acks), its reply or
//! ack, and the text commands a person types over `telnet`.

use super::core::{Core, HandlerThread, Role};
use crate::connection::{Connection, ConnectionError, Incoming};
use crate::message::Delivery;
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
    let text = conn.carrier().is_text();
    match msg.command {
        PortCommand::Data { reply, envelope } => {
            let answer = match &core.role {
                Role::Input(inbox) => {
                    let stamp = envelope
                        .as_deref()
                        .and_then(Stamp::parse)
                        .filter(Stamp::is_valid);
                    inbox
                        .push(Delivery {
                            body: msg.body,
                            envelope,
                            stamp,
                            source: source.to_string(),
                            carrier: conn.carrier(),
                            arrival: SystemTime::now(),
                        })
                        .await;
                    Bottle::new()
                }
                Role::Rpc(handler, thread) => {
                    let request =
                        crate::connection::decode_bottle(msg.body, core.opts.limits.bottle).await?;
                    let panicked = || Bottle::new().with("error").with("rpc handler panicked");
                    match thread {
                        HandlerThread::Inline => {
                            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                                handler(request)
                            }))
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
                Role::Output => Bottle::new(),
            };
            // Always answer a `d` on a reply-capable carrier, so the sender never waits.
            if reply {
                conn.write_reply_and_ack(&answer).await?;
            } else {
                conn.write_ack().await?;
            }
        }
        PortCommand::Admin => {
            let request = crate::connection::decode_bottle(msg.body, core.opts.limits.bottle).await;
            let reply = match request {
                Ok(b) => core.admin(&b).await,
                Err(_) => admin::unknown_reply(),
            };
            conn.write_reply_and_ack(&reply).await?;
        }
        PortCommand::Quit => {
            conn.write_ack().await?;
            return Ok(false);
        }
        PortCommand::Reverse => {
            if text {
                conn.write_text("Reverse connections are not supported by this port.\r\n")
                    .await?;
            }
            conn.write_ack().await?;
            return Ok(false);
        }
        PortCommand::AddOutput(dest) => {
            let r = core.add_output(&dest, None).await;
            if text {
                conn.write_text(&format!("{}\r\n", r.unwrap_or_else(|e| e.to_string())))
                    .await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::RemoveOutput(dest) => {
            let r = core.remove_output(&dest).await;
            if text {
                conn.write_text(&format!("{}\r\n", r.unwrap_or_else(|e| e.to_string())))
                    .await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::RemoveInput(src) => {
            let r = core.remove_input(&src);
            if text {
                conn.write_text(&format!("{}\r\n", r.unwrap_or_else(|e| e.to_string())))
                    .await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::Describe => {
            if text {
                conn.write_text(&core.describe()).await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::Help => {
            if text {
                conn.write_text(TEXT_HELP).await?;
            }
            conn.write_ack().await?;
        }
        PortCommand::Unknown(_) => {
            if text {
                conn.write_text("Port command not understood.\r\n").await?;
            }
            conn.write_ack().await?;
        }
    }
    Ok(true)
}

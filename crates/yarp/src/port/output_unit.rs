//! One connection to a reader (YARP's `PortCoreOutputUnit`): a task that sends the reader's
//! queue in order (one message and its ack at a time on tcp, batched writes on carriers without
//! acks), and on close drains it and sends `q`.

use super::core::Core;
use super::queue::SendQueue;
use crate::connection::{Connection, ConnectionError};
use crate::message::Outgoing;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::task::JoinHandle;
use yarp_proto::carrier::Carrier;

/// A connection from this port to a reader.
#[derive(Debug)]
pub(crate) struct OutputUnit {
    pub(crate) id: u64,
    pub(crate) to: String,
    pub(crate) carrier: Carrier,
    pub(crate) queue: Arc<SendQueue>,
    pub(crate) task: Option<JoinHandle<()>>,
}

pub(crate) async fn close_unit(mut o: OutputUnit, timeout: Duration) {
    o.queue.close();
    if let Some(t) = o.task.take() {
        let abort = t.abort_handle();
        if tokio::time::timeout(timeout, t).await.is_err() {
            abort.abort();
        }
    }
}

/// One reader's task: sends queued messages in order, awaiting the ack of each on tcp; on close
/// drains the queue and sends `q`.
pub(crate) async fn run_output(
    core: std::sync::Weak<Core>,
    id: u64,
    to: String,
    mut conn: Connection,
    queue: Arc<SendQueue>,
) {
    let port = core.upgrade().map(|c| c.name.clone()).unwrap_or_default();
    let result = send_queue(&mut conn, &queue).await;
    report_end(&port, &to, conn, result).await;
    let dropped = queue.dropped.load(Ordering::Relaxed);
    if dropped > 0 {
        tracing::info!(port = %port, "output to {to} dropped {dropped} messages for a slow reader");
    }
    if let Some(c) = core.upgrade() {
        c.forget_output(id);
    }
}

/// Sends the queue's messages as they come until it is closed and empty (`Ok`), or the
/// connection fails.
async fn send_queue(conn: &mut Connection, queue: &SendQueue) -> Result<(), ConnectionError> {
    loop {
        let waiter = queue.notify.notified();
        if let Some(m) = queue.pop() {
            let r = if conn.carrier().requires_ack() {
                // One message, then its ack: YARP's only flow control.
                let blocks: Vec<&[u8]> = m.payload.blocks().iter().map(|b| b.as_ref()).collect();
                async {
                    conn.write_message(&m.command, &blocks).await?;
                    conn.read_ack().await
                }
                .await
            } else {
                // No acks: whatever else is queued goes out in the same write.
                send_batch(conn, queue, m).await
            };
            queue.sent();
            r?;
            continue;
        }
        if queue.closing.load(Ordering::SeqCst) {
            return Ok(());
        }
        tokio::select! {
            _ = waiter => {}
            r = conn.readable() => r?,
        }
    }
}

/// Ends the connection after [`send_queue`]: `q` on a clean close, else one line saying what
/// happened to the reader.
async fn report_end(port: &str, to: &str, conn: Connection, result: Result<(), ConnectionError>) {
    match result {
        Ok(()) => {
            if let Err(e) = conn.close().await {
                tracing::debug!(port = %port, "closing output to {to}: {e}");
            }
        }
        Err(ConnectionError::Closed) => {
            tracing::info!(port = %port, "reader {to} went away");
        }
        Err(ConnectionError::Io(e))
            if matches!(
                e.kind(),
                std::io::ErrorKind::ConnectionReset
                    | std::io::ErrorKind::BrokenPipe
                    | std::io::ErrorKind::ConnectionAborted
            ) =>
        {
            // A reader killed or closed without saying goodbye (a recorder stopped with
            // Ctrl-C): as normal an end as `Closed`, but worth a line, since what was still
            // queued for it is gone.
            tracing::warn!(
                port = %port,
                "reader {to} went away ({e}): output to it stopped, other readers are not \
                 affected; nothing to do unless it should still receive (then connect it again)"
            );
        }
        Err(e) => {
            tracing::warn!(
                port = %port,
                "dropping output to {to}: {e}; other readers are not affected; connect it again \
                 (`yarp connect`) once the reader is fixed"
            );
        }
    }
}

/// Most bytes coalesced into one write on carriers without acks.
const BATCH_BYTES: usize = 256 * 1024;

/// Bodies larger than this are written from their own buffers rather than copied into a batch.
const SMALL_BODY: usize = 16 * 1024;

/// Writes `first` and whatever else is queued, small messages coalesced into writes of up to
/// [`BATCH_BYTES`] (carriers without acks only; the receiver sees the same message sequence).
async fn send_batch(
    conn: &mut Connection,
    queue: &SendQueue,
    first: Arc<Outgoing>,
) -> Result<(), ConnectionError> {
    let mut buf = Vec::new();
    let mut next = Some(first);
    while let Some(m) = next.take() {
        let blocks: Vec<&[u8]> = m.payload.blocks().iter().map(|b| b.as_ref()).collect();
        if m.payload.len() > SMALL_BODY && !conn.carrier().is_text() {
            if !buf.is_empty() {
                conn.write_encoded(&buf).await?;
                buf.clear();
            }
            conn.write_message(&m.command, &blocks).await?;
        } else {
            conn.encode_message(&m.command, &blocks, &mut buf)?;
            if buf.len() >= BATCH_BYTES {
                conn.write_encoded(&buf).await?;
                buf.clear();
            }
        }
        next = queue.pop();
    }
    if !buf.is_empty() {
        conn.write_encoded(&buf).await?;
    }
    Ok(())
}

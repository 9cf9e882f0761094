//! [`OutputPort`]: a port that writes to any number of readers.

use crate::message::{Outgoing, Payload};
use crate::nameclient::NameClient;
use crate::port::core::{PortHandle, Role};
use crate::port::PortOptions;
use crate::remote::PortError;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use yarp_proto::carrier::Carrier;
use yarp_proto::command::PortCommand;
use yarp_proto::stamp::Stamp;

/// Counters of one output connection.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OutputInfo {
    /// The reader's port name.
    pub to: String,
    /// The carrier used.
    pub carrier: Carrier,
    /// Messages dropped because the reader was slower than the writer.
    pub dropped: u64,
    /// Messages waiting to be sent.
    pub queued: usize,
}

/// A port that writes to any number of readers.
///
/// Each reader has its own task and a bounded queue ([`PortOptions::reader_queue`]): a slow
/// reader loses its oldest messages (counted, logged once) and never holds up the others or
/// grows memory. `write` never blocks.
pub struct OutputPort {
    handle: PortHandle,
    stamp: Mutex<Option<String>>,
}

impl OutputPort {
    /// Opens (registers, listens, announces) an output port called `name`.
    pub async fn open(
        name: &str,
        names: &NameClient,
        opts: PortOptions,
    ) -> Result<OutputPort, PortError> {
        Ok(OutputPort {
            handle: PortHandle::open(name, names, opts, Role::Output).await?,
            stamp: Mutex::new(None),
        })
    }

    /// The port's name.
    pub fn name(&self) -> &str {
        &self.handle.core.name
    }

    /// The address the port listens on.
    pub fn addr(&self) -> SocketAddr {
        self.handle.core.addr
    }

    /// Connects this port to the reader `dest` with `carrier` (what `yarp connect` asks).
    pub async fn connect(&self, dest: &str, carrier: Carrier) -> Result<(), PortError> {
        self.handle
            .core
            .add_output(dest, Some(carrier.name()))
            .await
            .map(|_| ())
            .map_err(PortError::Route)
    }

    /// Removes the output to `dest` (it receives `q`).
    pub async fn disconnect(&self, dest: &str) -> Result<(), PortError> {
        self.handle
            .core
            .remove_output(dest)
            .await
            .map(|_| ())
            .map_err(PortError::Route)
    }

    /// Sends a message to every reader, with `stamp` as its envelope (none if `None`).
    ///
    /// The envelope belongs to this one message (YARP's `setEnvelope` is sticky until replaced;
    /// pass the Stamp on every write to get the same wire traffic).
    pub fn write(&self, payload: impl Into<Payload>, stamp: Option<Stamp>) {
        self.write_with_envelope(payload, stamp.map(|s| s.to_envelope()));
    }

    /// Sends a message with a raw envelope text (any Portable's text form). As YARP does, the
    /// text is cut at its first control character, so it always fits on the command line.
    pub fn write_with_envelope(&self, payload: impl Into<Payload>, envelope: Option<String>) {
        let envelope = envelope.map(|mut e| {
            if let Some(at) = e.find(|c: char| (c as u32) < 32) {
                e.truncate(at);
            }
            e
        });
        let payload = payload.into();
        if payload.is_empty() {
            // YARP would read the next message's bytes as this one's body.
            tracing::warn!(
                port = %self.name(),
                "not sending an empty message (YARP would take the next message for its body): \
                 skipped, nothing else lost; write at least one value"
            );
            return;
        }
        *self.stamp.lock().expect("stamp lock") = envelope.clone();
        let m = Arc::new(Outgoing {
            command: PortCommand::data_with(false, envelope),
            payload,
        });
        let st = self.handle.core.state.lock().expect("state lock");
        // A browser gets the newest message only (its queue holds one): no warning.
        for h in &st.http_readers {
            h.queue.push(m.clone());
        }
        for o in &st.outputs {
            if o.queue.push(m.clone()) {
                tracing::warn!(
                    port = %self.name(), reader = %o.to,
                    "reader is slower than the writer: dropping its oldest messages (logged once, \
                     counted in the output's `dropped`); to lose none, make the reader faster, \
                     give it a longer queue, or let the writer wait for it"
                );
            }
        }
    }

    /// The envelope text of the last message written.
    pub fn last_envelope(&self) -> Option<String> {
        self.stamp.lock().expect("stamp lock").clone()
    }

    /// Whether any reader is connected, a browser reading the image stream included (one lock,
    /// no allocation: cheap enough to ask per write, so a writer can skip making a message
    /// nobody reads).
    pub fn has_readers(&self) -> bool {
        let st = self.handle.core.state.lock().expect("state lock");
        !st.outputs.is_empty() || !st.http_readers.is_empty()
    }

    /// Browsers reading the image stream (`GET /?action=stream`) now.
    pub fn http_readers(&self) -> usize {
        self.handle
            .core
            .state
            .lock()
            .expect("state lock")
            .http_readers
            .len()
    }

    /// Lets browsers see the images this port writes: `GET /?action=stream` on the port streams
    /// each message through `encoder` (payload bytes in, JPEG out) as MJPEG ([`crate::http`]).
    pub fn set_http_image_encoder(&self, encoder: crate::http::ImageEncoder) {
        self.handle.core.http.lock().expect("http lock").encoder = Some(encoder);
    }

    /// Answers browsers' requests with the owner's pages first ([`crate::http::HttpHandler`]).
    pub fn set_http_handler(&self, handler: crate::http::HttpHandler) {
        self.handle.core.set_http_handler(handler);
    }

    /// The current readers and their counters.
    pub fn outputs(&self) -> Vec<OutputInfo> {
        let st = self.handle.core.state.lock().expect("state lock");
        st.outputs
            .iter()
            .map(|o| OutputInfo {
                to: o.to.clone(),
                carrier: o.carrier,
                dropped: o.queue.dropped.load(Ordering::Relaxed),
                queued: o.queue.len(),
            })
            .collect()
    }

    /// Waits until every reader has been sent everything queued (and, on tcp, acked it), up
    /// to `timeout`. Returns whether that happened.
    pub async fn flush(&self, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let pending: usize = {
                let st = self.handle.core.state.lock().expect("state lock");
                st.outputs.iter().map(|o| o.queue.pending()).sum()
            };
            if pending == 0 {
                return true;
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    /// Closes the port: remaining queued messages are sent, each reader gets `q`, the name is
    /// unregistered.
    pub async fn close(self) -> Result<(), PortError> {
        self.handle.close().await
    }
}

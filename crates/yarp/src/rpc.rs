//! Request/reply over YARP: [`RpcServer`] (a port whose handler turns each request Bottle into
//! a reply) and [`RpcClient`] (`call` with a timeout, what `yarp rpc /target` does). The
//! one-shot admin dialogue YARP tools use (`admin_call`, `connect`, `disconnect`) is
//! [`crate::remote`].

use crate::connection::Connection;
use crate::nameclient::NameClient;
use crate::port::core::{HandlerThread, PortHandle, Role, RpcHandler};
use crate::port::PortOptions;
use crate::remote::{lookup, PortError};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::{Carrier, Limits};
use yarp_proto::command::PortCommand;

/// A port that answers requests: each `d` message's Bottle goes to the handler, whose result is
/// the reply (on every reply-capable carrier). Refuses `[add]`.
pub struct RpcServer {
    handle: PortHandle,
}

impl RpcServer {
    /// Opens (registers, listens, announces) an RPC server called `name`; `handler` runs on a
    /// blocking thread for each request, so it may take its time.
    pub async fn open(
        name: &str,
        names: &NameClient,
        opts: PortOptions,
        handler: impl Fn(Bottle) -> Bottle + Send + Sync + 'static,
    ) -> Result<RpcServer, PortError> {
        Self::open_on(
            name,
            names,
            opts,
            Arc::new(handler),
            HandlerThread::Blocking,
        )
        .await
    }

    /// As [`RpcServer::open`] for a quick handler that never blocks: it runs on the connection's
    /// task, without a thread hop per call (about half the round trip).
    pub async fn open_inline(
        name: &str,
        names: &NameClient,
        opts: PortOptions,
        handler: impl Fn(Bottle) -> Bottle + Send + Sync + 'static,
    ) -> Result<RpcServer, PortError> {
        Self::open_on(name, names, opts, Arc::new(handler), HandlerThread::Inline).await
    }

    async fn open_on(
        name: &str,
        names: &NameClient,
        opts: PortOptions,
        handler: RpcHandler,
        thread: HandlerThread,
    ) -> Result<RpcServer, PortError> {
        Ok(RpcServer {
            handle: PortHandle::open(name, names, opts, Role::Rpc(handler, thread)).await?,
        })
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

    /// Closes the port and unregisters it.
    pub async fn close(self) -> Result<(), PortError> {
        self.handle.close().await
    }
}

/// A client connection to one RPC port (like `yarp rpc /target`, an unregistered helper).
pub struct RpcClient {
    conn: Option<Connection>,
    timeout: Duration,
    target: String,
}

impl RpcClient {
    /// Connects to `target` over tcp announcing `sender` as our name; each call waits at most
    /// `timeout`.
    pub async fn connect(
        names: &NameClient,
        target: &str,
        sender: &str,
        timeout: Duration,
    ) -> Result<RpcClient, PortError> {
        let addr = lookup(names, target).await?;
        RpcClient::connect_at(addr, target, sender, Carrier::Tcp, timeout).await
    }

    /// Connects to a known address with a given carrier (tcp, fast_tcp or text_ack).
    pub async fn connect_at(
        addr: SocketAddr,
        target: &str,
        sender: &str,
        carrier: Carrier,
        timeout: Duration,
    ) -> Result<RpcClient, PortError> {
        if !carrier.supports_reply() {
            return Err(PortError::Refused(format!(
                "carrier {carrier} cannot carry replies"
            )));
        }
        let conn = Connection::connect(addr, carrier, sender, Limits::default(), timeout).await?;
        Ok(RpcClient {
            conn: Some(conn),
            timeout,
            target: target.to_string(),
        })
    }

    async fn exchange(
        &mut self,
        command: PortCommand,
        request: &Bottle,
    ) -> Result<Bottle, PortError> {
        let Some(conn) = self.conn.as_mut() else {
            return Err(PortError::Refused(format!(
                "connection to {} was lost",
                self.target
            )));
        };
        let fut = async {
            conn.write_message(&command, &[&request.to_bytes()]).await?;
            let reply = conn.read_reply().await?;
            conn.read_ack().await?;
            Ok::<_, PortError>(reply)
        };
        match tokio::time::timeout(self.timeout, fut).await {
            Ok(Ok(r)) => Ok(r),
            Ok(Err(e)) => {
                self.conn = None;
                Err(e)
            }
            Err(_) => {
                // A late reply would be read as the next one's: this connection is spent.
                self.conn = None;
                Err(PortError::Timeout(format!("reply from {}", self.target)))
            }
        }
    }

    /// Sends `request` with a reply wanted (`d`) and returns the reply.
    pub async fn call(&mut self, request: &Bottle) -> Result<Bottle, PortError> {
        self.exchange(PortCommand::data_with(true, None), request)
            .await
    }

    /// Sends an admin Bottle (`a`, as `yarp rpc /target admin`) and returns the reply.
    pub async fn admin(&mut self, request: &Bottle) -> Result<Bottle, PortError> {
        self.exchange(PortCommand::Admin, request).await
    }

    /// Sends `q` and closes.
    pub async fn close(mut self) -> Result<(), PortError> {
        if let Some(c) = self.conn.take() {
            tokio::time::timeout(self.timeout, c.close())
                .await
                .map_err(|_| PortError::Timeout("close".into()))??;
        }
        Ok(())
    }
}

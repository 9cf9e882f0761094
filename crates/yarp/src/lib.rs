//! The tokio layer of the YARP protocol: connections, ports, RPC, the name-server client and
//! the embedded name server, over the sans-IO codecs of `yarp_proto`.
#![forbid(unsafe_code)]
#![warn(missing_docs)]
//!
//! Typical use: `OutputPort::open("/me/out:o", &names, PortOptions::default())`, then
//! `port.write(&bottle, Some(stamp))`; `InputPort::open(…)` and `port.read().await`;
//! `RpcServer::open(name, &names, opts, |req| reply)`; `RpcClient::connect(…).call(&req)`.

pub mod connection;
pub mod nameclient;
pub mod nameserver;
pub mod port;
pub mod remote;
pub mod rpc;
pub mod warnings;

pub use port::{Delivery, InputPolicy, InputPort, OutputPort, Payload, PortError, PortOptions};
pub use remote::RouteError;
pub use rpc::{RpcClient, RpcServer};

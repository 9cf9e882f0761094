//! The tokio layer of the YARP protocol: connections, ports, RPC, the name-server client and
//! the embedded name server, over the sans-IO codecs of `yarp_proto`.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod conf;
pub mod connection;
pub mod input;
pub mod message;
pub mod nameclient;
pub mod nameserver;
pub mod output;
pub mod port;
pub mod remote;
pub mod rpc;
pub mod warnings;

//! The tokio layer of the YARP protocol: sockets and connections over the sans-IO codecs.

pub mod nameclient;
pub mod nameserver;

//! The tokio layer of the YARP protocol: connections, ports, RPC, and (in `admin`) the pure
//! admin dialogue every port answers.

pub mod admin;
pub mod connection;

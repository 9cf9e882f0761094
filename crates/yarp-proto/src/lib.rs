//! The YARP 3.5 wire protocol as sans-IO codecs, written from `docs/yarp-protocol.md` and
//! checked against real traffic: pure functions from bytes to values and back. The `yarp` crate
//! moves the bytes and owns the connections.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod admin;
pub mod bottle;
pub mod carrier;
pub mod command;
pub mod conf;
pub mod floattext;
pub mod image;
pub mod ini;
pub mod names;
pub mod stamp;
pub mod text;

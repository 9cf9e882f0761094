//! The yarp crate's integration tests, in one test binary (issue 18 item 6): one module per
//! area, linked once. Run one area with a name filter: `cargo test -p yarp --test it udp::`.
//!
//! The modules share one process under `cargo test`: tests that need a network namespace of
//! their own run themselves again in one (`common::netns`).

mod common;

mod addresses;
mod examples;
mod golden_transcripts;
mod http;
mod interop_mcast;
mod interop_names;
mod interop_ports;
mod interop_udp;
mod ports;
mod udp;

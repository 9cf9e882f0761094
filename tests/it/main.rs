//! The careful crate's integration tests, in one test binary (issue 18 item 6): one module per
//! area, linked once against the library, OpenCV, ONNX Runtime and tokio instead of once per
//! file. Run one area with a name filter: `cargo test --test it serve::` or
//! `cargo nextest run -E 'test(/^serve::/)'`.
//!
//! All the modules share one process under `cargo test` (each test its own under nextest), so a
//! test here must not depend on process-wide state that another module's test changes: those
//! that count the process's threads or need a namespace run themselves again in a fresh process
//! of this binary (`common::alone`, `common::netns`).

mod common;

mod align;
mod app;
mod camera_match;
mod camera_mcast;
mod clocks;
mod debug_image;
mod demo;
mod dsp_reference;
mod eval_online;
mod flow;
mod hostile_peers;
mod hosts;
mod http_page;
mod import;
mod infer_parity;
mod install;
mod kinematics;
mod layering;
mod nameserver;
mod plot;
mod python_clients;
mod record_crash;
mod replay_record;
mod segment;
mod segment_synth;
mod serve;
mod serve_cli;
mod sessions;
mod synth;
mod thrift_cpp;
mod yarp_detect;

//! `careful`: reads a person's transport movement from YARP streams (Optotrak markers, the iCub
//! camera, key presses) and tells a robot, while the movement goes on, whether the object needs
//! care and whether it is heavy.
//!
//! Data flows one way: [`yarp`] ports → [`align`] → [`pipeline`] → [`features`] → [`infer`] →
//! [`service`] → ports; every module imports only the layers below it (`docs/design.md` "Layers",
//! kept true by `tests/it/layering.rs`). The protocol is two crates of the workspace below this one
//! (`docs/yarp-protocol.md`): [`yarp_proto`], sans-IO codecs, and [`yarp`], the tokio ports on
//! top.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod align;
pub mod cli;
pub mod dataset;
pub mod dsp;
pub mod eval;
pub mod experiment;
pub mod features;
pub mod flow;
pub mod infer;
pub mod install;
pub mod kinematics;
pub mod mocap;
pub mod pipeline;
pub mod plot;
pub mod resample;
pub mod segment;
pub mod service;
pub mod session;
pub mod synth;

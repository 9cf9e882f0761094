//! `careful serve`: the online service. Sans-IO at its core — the pipeline's paths behind their
//! aligners ([`crate::pipeline::AlignedPath`]), the answer stage ([`answers`]), the wire forms
//! ([`wire`], [`rpc`]) — with a tokio shell that owns the ports, the inference worker and the RPC
//! port.

pub mod answers;
pub mod clocks;
pub mod cpus;
pub mod debug_view;
pub mod engine;
pub mod jpeg;
pub mod live;
pub mod names;
pub mod rpc;
pub mod runs;
pub mod scope;
pub mod serve;
pub mod status;
pub mod wire;

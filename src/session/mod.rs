//! Recordings: a session is a folder in `yarpdatadumper`'s layout (one sub-folder per port) plus
//! `session.toml` with the subject, the trial table, the labels where known and the streams.
//!
//! [`dumper`] reads and writes the per-port folders, [`format`] the `session.toml`, [`import`]
//! turns the published dataset into sessions; `synth` (a sibling module) makes synthetic ones.

pub mod dumper;
pub mod format;
pub mod import;
pub mod pnm;
pub mod record;
pub mod replay;

//! `session.toml`.

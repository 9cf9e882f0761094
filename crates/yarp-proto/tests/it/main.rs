//! The yarp-proto crate's integration tests, in one test binary (issue 18 item 6), one module
//! per area. Run one area with a name filter: `cargo test -p yarp-proto --test it text_oracle::`.

mod oracle;

mod fuzz_found;
mod fuzz_props;
mod text_oracle;
mod text_vectors;

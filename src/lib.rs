//! The `wysiwyd` command line (`cli`) and the gRPC client helpers that
//! `wysiwyd send`, the tests and the bench share (`client`).
//!
//! The work lives in the crates below: `wysiwyd-core` (the pipeline and the
//! models), `wysiwyd-server` (gRPC and HTTP over it), `wysiwyd-data`
//! (synth, gtgen, eval, samples). See ARCHITECTURE.md.
#![forbid(unsafe_code)]

pub mod cli;
pub mod client;

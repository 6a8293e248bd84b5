//! The wysiwyd serving core: everything a frame meets between the wire and
//! the answer, with no transport in it.
//!
//! Layers, bottom to top (a module may use those below it, never above):
//! `error`, `contract` (the tensors and per-instance items both sides of
//! the ONNX boundary agree on) -> `geometry` -> `masks` -> `frame` ->
//! `sources` (KITTI/COCO files into frames) and `pipeline` (one module per
//! stage, the geometric baselines) and `infer` (ONNX sessions, batchers) ->
//! `core` (the lifecycle: loads the models, runs a frame through the stages
//! on `cpu_pool`, the CPU stages' own threads).
#![forbid(unsafe_code)]

pub mod config;
pub mod contract;
pub mod core;
pub mod cpu_pool;
pub mod error;
pub mod frame;
pub mod geometry;
pub mod infer;
pub mod masks;
pub mod metrics;
pub mod pipeline;
pub mod sources;

pub use crate::core::{Core, RequestTiming};

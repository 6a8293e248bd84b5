//! Offline data tools, on top of `wysiwyd-core` and never used by the
//! serving crates: synthetic KITTI-like scenes with exact visible-part truth
//! (`synth`), dense truth for real frames from 3D boxes (`gtgen`), scoring
//! against either (`eval`), box-like masks for synthetic frames
//! (`derived_masks`), pictures of a frame and of the
//! figures (`plot`), and training samples cut with the service's own
//! preprocessing (`samples`).
#![forbid(unsafe_code)]

pub mod derived_masks;
pub mod eval;
pub mod gtgen;
pub mod plot;
pub mod samples;
pub mod synth;

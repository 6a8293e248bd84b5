//! Training samples for IFST and MDCNet (`wysiwyd export-samples`).
//!
//! Every instance of every frame goes through the service's own stage
//! functions on its noisy mask, so the trainer (`train/`) never reimplements
//! preprocessing: it reads the contract tensors written here, plus labels
//! (per IFST row: did this lidar point hit the instance) and targets (per
//! vertex: the exact visible depth, normalised against the item's `z_ref`,
//! and whether the pixel has truth at all). Format: [`writer`] and
//! `train/README.md`.

pub mod export;
pub mod frames;
pub mod item;
pub mod stats;
pub mod writer;

pub use export::{export, miou, ExportConfig, ExportReport, Source};
pub use frames::{SampleFrame, SynthFolder, TruthInstance};
pub use item::{frame_samples, InstanceSample, Keeper, TruthKeeper};

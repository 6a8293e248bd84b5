//! Model inference: ONNX Runtime sessions (contract-checked) behind dynamic batchers.
//!
//! `runtime` loads ONNX Runtime once; `session` checks a model file against
//! the contract and runs it; `batcher` groups instances from many frames into
//! padded batches; `ifst` and `mdcnet` pack the pipeline's per-instance items
//! into the contract's tensors (`pad`) and split the outputs back; `warmup`
//! runs every bucket shape once before the service reports ready; `start`
//! puts it together for `serve`; `late` gives each batch the latest start
//! that still meets its frame's deadline; `density` picks a frame's lattice
//! cap for the time it has; `ahead` counts the model work admitted frames
//! have not submitted yet, for admission.

pub mod admission;
pub mod admission_event;
pub mod ahead;
pub mod batcher;
pub mod density;
pub mod estimate;
#[cfg(feature = "fault-injection")]
pub mod fault;
pub mod ifst;
pub mod late;
pub mod mdcnet;
pub mod pad;
pub mod runtime;
pub mod session;
pub mod start;
pub mod warmup;

pub use batcher::{batch_cap, bucket_index, BatchModel, Batcher, Done, WorkerCounts};
pub use ifst::IfstModel;
pub use mdcnet::{MdcnetModel, MdcnetOutput};
pub use runtime::{environment, init_runtime};
pub use session::{ModelSession, Outputs, SessionSettings, TensorData};
pub use start::{start, ContractModel, ModelMeta, Started};
pub use warmup::{warm_up, warm_up_ifst, warm_up_mdcnet, WarmUpRun};

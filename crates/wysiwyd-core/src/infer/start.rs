//! Starting a model's batcher the way `serve` needs it: every worker's
//! session loaded with the contract checks and warmed on every bucket shape
//! before the batcher exists, so "ready" means the first request is fast.

use super::batcher::{BatchModel, Batcher};
use super::ifst::IfstModel;
use super::mdcnet::MdcnetModel;
use super::session::ModelSession;
use super::warmup::{warm_up_ifst, warm_up_mdcnet, WarmUpRun};
use crate::config::BatchConfig;
use crate::contract::{buckets_up_to, ModelKind, IFST_BUCKETS, MDC_BUCKETS};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A batcher model backed by one contract-checked ONNX session.
pub trait ContractModel: BatchModel + Sized {
    const KIND: ModelKind;
    const BUCKETS: &'static [usize];
    fn load(path: &Path, intra_threads: usize) -> Result<Self>;
    fn warm_up(&mut self, buckets: &[usize], max_batch_cost: usize) -> Result<Vec<WarmUpRun>>;
    fn session(&self) -> &ModelSession;
}

impl ContractModel for IfstModel {
    const KIND: ModelKind = ModelKind::Ifst;
    const BUCKETS: &'static [usize] = &IFST_BUCKETS;
    fn load(path: &Path, intra_threads: usize) -> Result<Self> {
        IfstModel::load(path, intra_threads)
    }
    fn warm_up(&mut self, buckets: &[usize], max_batch_cost: usize) -> Result<Vec<WarmUpRun>> {
        warm_up_ifst(self, buckets, max_batch_cost)
    }
    fn session(&self) -> &ModelSession {
        IfstModel::session(self)
    }
}

impl ContractModel for MdcnetModel {
    const KIND: ModelKind = ModelKind::Mdcnet;
    const BUCKETS: &'static [usize] = &MDC_BUCKETS;
    fn load(path: &Path, intra_threads: usize) -> Result<Self> {
        MdcnetModel::load(path, intra_threads)
    }
    fn warm_up(&mut self, buckets: &[usize], max_batch_cost: usize) -> Result<Vec<WarmUpRun>> {
        warm_up_mdcnet(self, buckets, max_batch_cost)
    }
    fn session(&self) -> &ModelSession {
        MdcnetModel::session(self)
    }
}

/// What was loaded, for `/v1/info` and the startup log.
#[derive(Clone, Debug)]
pub struct ModelMeta {
    pub kind: ModelKind,
    pub path: PathBuf,
    pub weights: String,
    pub hparams: serde_json::Value,
    /// The first worker's warm-up batches.
    pub warm_up: Vec<WarmUpRun>,
}

/// A running batcher and what it serves.
pub struct Started<M: BatchModel> {
    pub batcher: Batcher<M>,
    pub meta: ModelMeta,
}

/// Loads and warms `cfg.workers` sessions of `path` (on a blocking thread:
/// this takes seconds) and starts their batcher, with the buckets that items
/// of at most `cap` units use (`contract::Caps`). A worker rebuilt after a
/// panic is loaded and warmed the same way.
pub async fn start<M: ContractModel>(path: &Path, cfg: &BatchConfig, cap: usize) -> Result<Started<M>> {
    let path = path.to_path_buf();
    let cfg = cfg.clone();
    let buckets = buckets_up_to(M::BUCKETS, cap);
    let task = tokio::task::spawn_blocking(move || {
        let meta: Arc<Mutex<Option<ModelMeta>>> = Arc::default();
        let (slot, worker_path, threads, max_cost) =
            (meta.clone(), path.clone(), cfg.intra_threads, cfg.max_batch_cost);
        let batcher = Batcher::new(M::KIND.name(), &cfg, buckets, move |index| {
            let mut model = M::load(&worker_path, threads)?;
            let runs = model.warm_up(buckets, max_cost)?;
            let total: f64 = runs.iter().map(|r| r.elapsed.as_secs_f64()).sum();
            tracing::info!(model = M::KIND.name(), worker = index, warm_up_s = total, "model worker ready");
            let mut slot = slot.lock().unwrap_or_else(|p| p.into_inner());
            if slot.is_none() {
                let s = model.session();
                *slot = Some(ModelMeta {
                    kind: M::KIND,
                    path: s.path().to_path_buf(),
                    weights: s.weights().to_string(),
                    hparams: s.hparams().clone(),
                    warm_up: runs,
                });
            }
            Ok(model)
        })?;
        let meta = meta.lock().unwrap_or_else(|p| p.into_inner()).take();
        let meta = meta.ok_or_else(|| Error::internal(format!("{}: no worker was built", M::KIND.name())))?;
        batcher.seed(&meta.warm_up);
        Ok(Started { batcher, meta })
    });
    task.await.map_err(|e| Error::internal(format!("loading {} failed: {e}", M::KIND.name())))?
}

//! What `GET /v1/info` reports: the contract, both models with their
//! batching, the methods, the request limits and the density budget. Built
//! from the core's state on each call; the JSON field names are part of the
//! HTTP API.

use serde::Serialize;
use wysiwyd_core::contract::{Caps, ModelKind};
use wysiwyd_core::core::{ms, LoadedModel};
use wysiwyd_core::frame::Method;
use wysiwyd_core::infer::WorkerCounts;
use wysiwyd_core::{contract, Core};

#[derive(Clone, Debug, Serialize)]
pub struct Info {
    pub contract: String,
    pub models: Vec<ModelInfo>,
    pub methods: Vec<String>,
    pub default_method: String,
    pub limits: LimitsInfo,
    /// `--density-budget-ms`: each frame's MDCNet lattice at the largest
    /// size class (up to its `max_instance_size`) that fits this budget;
    /// `null` = always at `max_instance_size`.
    pub density_budget_ms: Option<u64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct LimitsInfo {
    pub max_points: usize,
    pub max_instances: usize,
    pub max_mask_pixels: usize,
    pub max_mask_box_pixels: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ModelInfo {
    pub name: String,
    pub path: String,
    /// `untrained` (random init) or `trained`, from the file's metadata.
    pub weights: String,
    pub hparams: serde_json::Value,
    pub max_batch_cost: usize,
    pub max_queue_delay_ms: f64,
    pub queue_capacity: usize,
    pub workers: usize,
    /// Workers that can compute now (the others are being rebuilt, stuck
    /// in a stalled batch, or gone).
    pub live_workers: usize,
    pub rebuilding_workers: usize,
    pub stuck_batches: usize,
    pub intra_threads: usize,
    /// The largest instance served: IFST points or MDCNet lattice vertices
    /// (`--ifst-max-points`, `--mdc-max-vertices`); larger ones are thinned.
    pub max_instance_size: usize,
    pub buckets: Vec<usize>,
}

impl ModelInfo {
    fn new(m: &LoadedModel, w: WorkerCounts, caps: Caps) -> Self {
        let cfg = &m.batching;
        ModelInfo {
            name: m.meta.kind.name().into(),
            path: m.meta.path.display().to_string(),
            weights: m.meta.weights.clone(),
            hparams: m.meta.hparams.clone(),
            max_batch_cost: cfg.max_batch_cost,
            max_queue_delay_ms: cfg.max_queue_delay.as_secs_f64() * 1000.0,
            queue_capacity: cfg.queue_capacity,
            workers: cfg.workers,
            live_workers: w.live,
            rebuilding_workers: w.rebuilding,
            stuck_batches: w.stuck,
            intra_threads: cfg.intra_threads,
            max_instance_size: match m.meta.kind {
                ModelKind::Ifst => caps.ifst_points,
                ModelKind::Mdcnet => caps.mdc_vertices,
            },
            buckets: m.buckets.to_vec(),
        }
    }
}

impl Info {
    pub fn of(core: &Core) -> Info {
        let l = core.limits();
        Info {
            contract: contract::CONTRACT.into(),
            models: core
                .models()
                .iter()
                .map(|m| ModelInfo::new(m, core.worker_counts(m.meta.kind), core.config().caps))
                .collect(),
            methods: Method::ALL.iter().map(|m| m.name().to_string()).collect(),
            default_method: Method::default().name().into(),
            limits: LimitsInfo {
                max_points: l.max_points,
                max_instances: l.max_instances,
                max_mask_pixels: l.max_mask_pixels,
                max_mask_box_pixels: l.max_mask_box_pixels,
            },
            density_budget_ms: core.config().density_budget.map(ms),
        }
    }
}

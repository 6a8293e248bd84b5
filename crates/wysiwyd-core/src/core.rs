//! The core's lifecycle: loads and warms both models behind their batchers,
//! reports readiness, drains, and runs a frame through the stages
//! (`pipeline::work`), timing each. Both transports and the offline tools
//! call [`Core::densify`].

use crate::config::{BatchConfig, CoreConfig, Limits};
use crate::contract::{self, ModelKind};
use crate::error::{Error, Result};
use crate::frame::{Frame, FrameResult, Method, StageTimings};
use crate::infer::{self, Batcher, Done, IfstModel, MdcnetModel, ModelMeta};
use crate::pipeline::work::FrameWork;
use futures::future::join_all;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// When the request arrived and how long decoding it took.
#[derive(Clone, Copy, Debug)]
pub struct RequestTiming {
    pub received: Instant,
    pub decode_us: u64,
}

impl RequestTiming {
    /// For callers that hand the core an already-built frame.
    pub fn now() -> Self {
        RequestTiming { received: Instant::now(), decode_us: 0 }
    }
}

/// A loaded model: what its file says, and how it is batched.
#[derive(Clone, Debug)]
pub struct LoadedModel {
    pub meta: ModelMeta,
    pub batching: BatchConfig,
    pub buckets: &'static [usize],
}

pub struct Core {
    config: CoreConfig,
    ready: AtomicBool,
    ifst: Batcher<IfstModel>,
    mdcnet: Batcher<MdcnetModel>,
    models: Vec<LoadedModel>,
}

/// Saturating microseconds.
pub fn us(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

/// One model stage of one frame, its wall time split into compute (the
/// longest batch run that carried one of the frame's instances) and queue
/// (the rest), so queue + compute is the stage's wall time for the frame.
fn stage_split<T>(wall: Duration, done: &[Done<T>]) -> (u64, u64) {
    let compute = done.iter().map(|d| d.compute).max().unwrap_or_default().min(wall);
    (us(wall - compute), us(compute))
}

impl Core {
    /// Loads and checks both models, warms every bucket shape, then reports ready.
    pub async fn start(config: CoreConfig) -> Result<Core> {
        infer::init_runtime(config.ort_lib.as_deref())?;
        let dir = &config.models_dir;
        let ifst = infer::start::<IfstModel>(&dir.join(ModelKind::Ifst.file_name()), &config.ifst).await?;
        let mdc = infer::start::<MdcnetModel>(&dir.join(ModelKind::Mdcnet.file_name()), &config.mdcnet).await?;
        let models = vec![
            LoadedModel { meta: ifst.meta, batching: config.ifst.clone(), buckets: &contract::IFST_BUCKETS },
            LoadedModel { meta: mdc.meta, batching: config.mdcnet.clone(), buckets: &contract::MDC_BUCKETS },
        ];
        for m in &models {
            let (name, path) = (m.meta.kind.name(), m.meta.path.display());
            tracing::info!(model = name, path = %path, weights = %m.meta.weights, "model loaded and warmed");
        }
        Ok(Core { config, ready: AtomicBool::new(true), ifst: ifst.batcher, mdcnet: mdc.batcher, models })
    }

    pub fn limits(&self) -> &Limits {
        &self.config.limits
    }

    pub fn config(&self) -> &CoreConfig {
        &self.config
    }

    /// The two models, IFST first.
    pub fn models(&self) -> &[LoadedModel] {
        &self.models
    }

    /// Ready = models loaded and warmed, not draining, and each model still
    /// has a worker (a worker whose rebuild failed is gone for good).
    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::SeqCst) && self.ifst.alive_workers() > 0 && self.mdcnet.alive_workers() > 0
    }

    /// Readiness goes false at the start of a graceful shutdown.
    pub fn set_draining(&self) {
        self.ready.store(false, Ordering::SeqCst);
    }

    /// Stops the batchers after their queued work is answered.
    pub async fn shutdown(&self) {
        self.set_draining();
        self.ifst.shutdown().await;
        self.mdcnet.shutdown().await;
    }

    /// `contract (ifst: weights, mdcnet: weights)`, for the response.
    pub fn served_by(&self) -> String {
        let models: Vec<String> =
            self.models.iter().map(|m| format!("{}:{}", m.meta.kind.name(), m.meta.weights)).collect();
        format!("{} ({})", contract::CONTRACT, models.join(", "))
    }

    /// The IFST batcher (the bench's model-only mode submits to it directly).
    pub fn ifst_batcher(&self) -> &Batcher<IfstModel> {
        &self.ifst
    }

    /// The MDCNet batcher.
    pub fn mdcnet_batcher(&self) -> &Batcher<MdcnetModel> {
        &self.mdcnet
    }

    /// Runs one decoded frame through the pipeline. Dropping the returned
    /// future (client gone) drops the frame's pending batcher entries, which
    /// the batchers then skip.
    pub async fn densify(&self, frame: Frame, timing: RequestTiming) -> Result<FrameResult> {
        let mut t = StageTimings { decode_us: timing.decode_us, ..StageTimings::default() };
        if frame.options.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(Error::deadline("the deadline passed before the frame was processed"));
        }
        let mut clock = Instant::now();
        let mut work = FrameWork::gather(&frame);
        t.frustum_us = lap(&mut clock);

        match frame.options.method {
            Method::Wysiwyd => self.learned(&frame, &mut work, &mut t, &mut clock).await?,
            geometric => {
                work.geometric(geometric);
                // The geometric methods' per-pixel completion is what they have
                // in place of mesh + MDCNet; it is timed as `mesh`.
                t.mesh_us = lap(&mut clock);
            }
        }

        work.fill();
        let (instances, merged) = work.finish(self.config.virtual_intensity);
        t.unproject_us = lap(&mut clock);
        t.close(timing.received);
        Ok(FrameResult { frame_id: frame.frame_id, instances, merged, timings: t })
    }

    /// IFST, then mesh, then MDCNet, with the fallbacks the contract needs.
    async fn learned(
        &self,
        frame: &Frame,
        work: &mut FrameWork<'_>,
        t: &mut StageTimings,
        clock: &mut Instant,
    ) -> Result<()> {
        let deadline = frame.options.deadline;
        let items = work.ifst_inputs();
        t.split_us = lap(clock);

        let started = Instant::now();
        let submits = items.iter().map(|(_, item)| self.ifst.submit(item.clone(), deadline));
        let ifst_done = join_all(submits).await.into_iter().collect::<Result<Vec<_>>>()?;
        (t.ifst_queue_us, t.ifst_compute_us) = stage_split(started.elapsed(), &ifst_done);
        *clock = Instant::now();

        let logits: Vec<&[f32]> = ifst_done.iter().map(|d| d.output.as_slice()).collect();
        let args = work.keep(&items, &logits, self.config.min_kept_points);
        let meshes = work.meshes(&args);
        t.mesh_us = lap(clock);

        let started = Instant::now();
        let submits = meshes.iter().map(|(_, item)| self.mdcnet.submit(item.clone(), deadline));
        let mdc_done = join_all(submits).await.into_iter().collect::<Result<Vec<_>>>()?;
        (t.mdcnet_queue_us, t.mdcnet_compute_us) = stage_split(started.elapsed(), &mdc_done);
        *clock = Instant::now();

        let depth2: Vec<&[f32]> = mdc_done.iter().map(|d| d.output.depth2.as_slice()).collect();
        work.depths(&meshes, &depth2);
        Ok(())
    }
}

/// Microseconds since the clock was last restarted, and restarts it.
fn lap(clock: &mut Instant) -> u64 {
    let now = Instant::now();
    let elapsed = now.duration_since(*clock);
    *clock = now;
    us(elapsed)
}

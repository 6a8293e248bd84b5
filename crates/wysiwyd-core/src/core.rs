//! The core's lifecycle: loads and warms both models behind their batchers,
//! reports readiness, drains, and runs a frame through the stages
//! (`pipeline::work`), timing each. Both transports and the offline tools
//! call [`Core::densify`].
//!
//! Under load a frame is answered on time or refused at once: before any
//! compute it is admitted on its predicted completion (`infer::admission`:
//! the CPU stages' measured time per instance plus both batchers'
//! predictions), then refused (RESOURCE_EXHAUSTED, `DEADLINE_UNREACHABLE`,
//! with a retry hint), degraded (some instances by `nearest`) or run; and
//! between stages, and per instance inside the CPU stages, the deadline is
//! checked so a late frame stops where it is.

use crate::config::{BatchConfig, CoreConfig, Limits, OverloadPolicy};
use crate::contract::{self, ModelKind};
use crate::cpu_pool::CpuPool;
use crate::error::{ErrorKind, Result};
use crate::frame::{Deadline, Frame, FrameLike, FrameResult, Method, StageTimings};
use crate::infer::admission::{self, Candidate, Decision, Forecast};
use crate::infer::admission_event::{AdmissionEvent, Outcome, Seen};
use crate::infer::ahead::{Ahead, Pending, Units};
use crate::infer::density;
use crate::infer::estimate::{Calibration, Recent, ServiceRate};
use crate::infer::late::{self, Sorted};
use crate::infer::{self, Batcher, Done, IfstModel, MdcnetModel, MdcnetOutput, ModelMeta};
use crate::metrics;
use crate::pipeline::budget;
use crate::pipeline::ifst_input::IfstItem;
use crate::pipeline::mesh::MeshItem;
use crate::pipeline::work::{FrameWork, Indexed, KeepRule};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// When the request arrived, how long it took to arrive whole, and how
/// long decoding it took.
#[derive(Clone, Copy, Debug)]
pub struct RequestTiming {
    pub received: Instant,
    pub receive_us: u64,
    pub decode_us: u64,
}

impl RequestTiming {
    /// For callers that hand the core an already-built frame.
    pub fn now() -> Self {
        RequestTiming { received: Instant::now(), receive_us: 0, decode_us: 0 }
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
    /// Where the CPU stages run (never on the caller's async threads).
    cpu_pool: CpuPool,
    /// CPU-stage time per instance of the frames served (units = instances).
    cpu: Mutex<ServiceRate>,
    /// Actual over predicted duration of admitted frames: corrects the
    /// forecasts for what they do not model (the two models and other
    /// processes sharing the cores, batches formed out of order).
    calibration: Mutex<Calibration>,
    /// From the start of their last MDCNet batch to their answer, of the
    /// frames served: how long before the deadline MDCNet must start.
    mdcnet_tail: Mutex<Recent>,
    /// The mesh stage's time per MDCNet padded unit of the frames served
    /// with a density budget (units = the lattices' buckets at their cap).
    lattice_cpu: Mutex<ServiceRate>,
    /// Model work admitted frames have not submitted yet (`infer::ahead`).
    ahead: Ahead,
    /// When the core started: the admission events' time base.
    started: Instant,
}

/// Quantile of the recent MDCNet tails that the start-by time reserves.
const TAIL_QUANTILE: f64 = 0.95;

/// The latest batch start among a group's `done` items, submitted at `submitted`.
fn latest_start<'a, T: 'a>(submitted: Instant, done: impl IntoIterator<Item = &'a Done<T>>) -> Option<Instant> {
    done.into_iter().filter_map(|d| submitted.checked_add(d.queue)).max()
}

/// Saturating microseconds.
pub fn us(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

/// Saturating whole milliseconds.
pub fn ms(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

/// One model stage of one frame, its wall time split into compute (the
/// longest batch run that carried one of the frame's instances) and queue
/// (the rest), so queue + compute is the stage's wall time for the frame.
fn stage_split<T>(wall: Duration, done: &[&Done<T>]) -> (u64, u64) {
    let compute = done.iter().map(|d| d.compute).max().unwrap_or_default().min(wall);
    (us(wall - compute), us(compute))
}

impl Core {
    /// Loads and checks both models, warms every bucket shape, then reports ready.
    pub async fn start(config: CoreConfig) -> Result<Core> {
        infer::init_runtime(config.ort_lib.as_deref())?;
        let dir = &config.models_dir;
        let caps = config.caps;
        let ifst =
            infer::start::<IfstModel>(&dir.join(ModelKind::Ifst.file_name()), &config.ifst, caps.ifst_points).await?;
        let mdc =
            infer::start::<MdcnetModel>(&dir.join(ModelKind::Mdcnet.file_name()), &config.mdcnet, caps.mdc_vertices)
                .await?;
        let models = vec![
            LoadedModel {
                meta: ifst.meta,
                batching: config.ifst.clone(),
                buckets: contract::buckets_up_to(&contract::IFST_BUCKETS, caps.ifst_points),
            },
            LoadedModel {
                meta: mdc.meta,
                batching: config.mdcnet.clone(),
                buckets: contract::buckets_up_to(&contract::MDC_BUCKETS, caps.mdc_vertices),
            },
        ];
        for m in &models {
            let (name, path) = (m.meta.kind.name(), m.meta.path.display());
            tracing::info!(model = name, path = %path, weights = %m.meta.weights, "model loaded and warmed");
        }
        let cpu_pool = CpuPool::new(config.cpu_threads)?;
        tracing::info!(threads = cpu_pool.threads(), "CPU stage pool started");
        Ok(Core {
            config,
            cpu_pool,
            ready: AtomicBool::new(true),
            ifst: ifst.batcher,
            mdcnet: mdc.batcher,
            models,
            cpu: Mutex::default(),
            calibration: Mutex::default(),
            mdcnet_tail: Mutex::new(Recent::new(TAIL_QUANTILE)),
            lattice_cpu: Mutex::default(),
            ahead: Ahead::default(),
            started: Instant::now(),
        })
    }

    pub fn limits(&self) -> &Limits {
        &self.config.limits
    }

    pub fn config(&self) -> &CoreConfig {
        &self.config
    }

    /// When IFST's answer on an instance is not meshed (`FrameWork::keep`).
    pub fn keep_rule(&self) -> KeepRule {
        KeepRule {
            min_kept: self.config.min_kept_points,
            min_confidence: self.config.min_confidence,
            claim_radius_m: self.config.claim_radius_m,
        }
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

    /// What `kind`'s workers are doing (live, rebuilding, stuck).
    pub fn worker_counts(&self, kind: ModelKind) -> infer::WorkerCounts {
        match kind {
            ModelKind::Ifst => self.ifst.worker_counts(),
            ModelKind::Mdcnet => self.mdcnet.worker_counts(),
        }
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
        let deadline = Deadline(frame.options.deadline);
        deadline.check("before the frame was processed").inspect_err(|_| metrics::record_refusal("DEADLINE_PASSED"))?;
        let (decision, forecast, seen) = self.admit(&frame);
        let learned = frame.options.method == Method::Wysiwyd;
        let mut event = if learned {
            AdmissionEvent::new(&frame.frame_id, frame.instances.len(), decision.name(), forecast, seen, self.started)
        } else {
            None
        };
        if let Decision::Refuse(err) = decision {
            metrics::record_refusal(err.reason());
            if let Some(e) = event.as_mut() {
                e.end(Outcome::Refused);
            }
            return Err(err);
        }
        let admitted = Instant::now();
        let mut pending = self.ahead.enter(seen.own);
        let result = self.run_stages(frame, timing, decision, &mut pending).await;
        drop(pending);
        if let Some(e) = event.as_mut() {
            e.end(match &result {
                Ok((_, late)) => Outcome::Served { late_instances: *late },
                Err(err) if err.kind == ErrorKind::DeadlineExceeded => Outcome::Stopped,
                Err(_) => Outcome::Failed,
            });
        }
        // Served frames, and frames stopped by their deadline, correct the
        // forecasts; refusals for other reasons say nothing about time. A
        // frame stopped, or one that kept its time only because a model
        // could not start in time for some of its instances (they were
        // served by `nearest`), counts as taking at least the time it had:
        // its own time says only what the cheaper answer took.
        let stopped = result.as_ref().is_err_and(|e| e.kind == ErrorKind::DeadlineExceeded);
        let cut_short = stopped || result.as_ref().is_ok_and(|(_, late)| *late > 0);
        if let (Some(predicted), true, true) = (forecast.raw_learned, learned, result.is_ok() || stopped) {
            let elapsed = admitted.elapsed();
            metrics::record_prediction(predicted, elapsed);
            let mut calibration = self.calibration.lock().unwrap_or_else(|p| p.into_inner());
            match forecast.remaining {
                Some(remaining) if cut_short => calibration.observe_stopped(predicted, elapsed, remaining),
                _ => calibration.observe(predicted, elapsed),
            }
        }
        result.map(|(frame, _)| frame)
    }

    /// The served frame, and how many of its instances a model could not
    /// start in time for.
    async fn run_stages(
        &self,
        frame: Frame,
        timing: RequestTiming,
        decision: Decision,
        pending: &mut Pending<'_>,
    ) -> Result<(FrameResult, usize)> {
        let mut t =
            StageTimings { receive_us: timing.receive_us, decode_us: timing.decode_us, ..StageTimings::default() };
        let deadline = Deadline(frame.options.deadline);
        let (frame_id, method, return_kept) = (frame.frame_id.clone(), frame.options.method, frame.options.return_kept);
        let caps = self.config.caps;
        let before_kept = return_kept.then(|| budget::ResponseEstimate::of(&frame, caps.mdc_vertices).bytes());
        let may_degrade = self.may_degrade(frame.options.allow_degrade);
        let mut mdcnet_started = None;
        let density_by = self.config.density_budget.and_then(|b| timing.received.checked_add(b));
        let frame = Arc::new(frame);
        let mut clock = Instant::now();
        // A frame whose deadline passed while it waited for a CPU thread
        // stops before its first stage.
        let work = self
            .cpu_pool
            .run(move || {
                deadline.check("while the frame waited for a CPU thread")?;
                #[cfg(feature = "fault-injection")]
                infer::fault::before_batch("frustum");
                Ok::<_, crate::error::Error>(FrameWork::gather(frame, caps))
            })
            .await?
            .inspect_err(|_| metrics::record_refusal("DEADLINE_PASSED"))?;
        t.frustum_us = lap(&mut clock);
        if let Some(before_kept) = before_kept {
            budget::check_kept(work.frustum_points(), before_kept, self.config.limits.max_response_bytes)?;
        }
        stage_done(deadline, "frustum")?;

        let (work, depths) = match method {
            Method::Wysiwyd => {
                let work =
                    if decision == Decision::Degrade { self.degrade(work, deadline, pending).await? } else { work };
                let plan = Plan { deadline, may_degrade, density_by };
                let (work, depths) = self.learned(work, plan, pending, &mut t, &mut clock, &mut mdcnet_started).await?;
                (work, Some(depths))
            }
            geometric => {
                let (work, done) = self.on_cpu(work, move |w| w.geometric(geometric, deadline)).await?;
                done.inspect_err(|_| metrics::record_refusal("DEADLINE_PASSED"))?;
                // The geometric methods' per-pixel completion is what they have
                // in place of mesh + MDCNet; it is timed as `mesh`.
                t.mesh_us = lap(&mut clock);
                (work, None)
            }
        };
        stage_done(deadline, "mesh")?;
        let late = depths.as_ref().map_or(0, |d| d.late_ifst + d.late.len());

        // MDCNet's depths become pixels in the same pool job as fill and
        // unproject: one hand-off to the pool and back instead of two.
        let (intensity, edge_trim_px) = (self.config.virtual_intensity, self.config.edge_trim_px);
        let (instances, merged) = self
            .cpu_pool
            .run(move || {
                let mut work = work;
                if let Some(depths) = depths {
                    depths.apply(&mut work);
                }
                work.fill(deadline).inspect_err(|_| metrics::record_refusal("DEADLINE_PASSED"))?;
                work.trim_edges(edge_trim_px);
                Ok::<_, crate::error::Error>(work.finish(intensity))
            })
            .await??;
        t.unproject_us = lap(&mut clock);
        if let Some(at) = mdcnet_started {
            let now = Instant::now();
            self.mdcnet_tail
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .observe(now, now.saturating_duration_since(at).as_secs_f64());
        }
        t.close(timing.received);
        self.observe_cpu(&t, instances.len());
        Ok((FrameResult { frame_id, instances, merged, timings: t }, late))
    }

    /// Runs one stage method on `work` in the CPU pool and hands both back.
    async fn on_cpu<R: Send + 'static>(
        &self,
        mut work: FrameWork,
        stage: impl FnOnce(&mut FrameWork) -> R + Send + 'static,
    ) -> Result<(FrameWork, R)> {
        self.cpu_pool
            .run(move || {
                let r = stage(&mut work);
                (work, r)
            })
            .await
    }

    /// Predicted CPU-stage time of `instances` instances (zero before any frame).
    fn cpu_time(&self, instances: usize) -> Duration {
        let rate = *self.cpu.lock().unwrap_or_else(|p| p.into_inner());
        rate.time_for(instances, 1).unwrap_or_default()
    }

    fn observe_cpu(&self, t: &StageTimings, instances: usize) {
        let cpu_us = t.frustum_us + t.split_us + t.mesh_us + t.unproject_us;
        let cpu = Duration::from_micros(cpu_us);
        self.cpu.lock().unwrap_or_else(|p| p.into_inner()).observe(1, instances.max(1), cpu);
    }

    fn calibrated(&self, d: Duration) -> Duration {
        self.calibration.lock().unwrap_or_else(|p| p.into_inner()).apply(d)
    }

    /// Both models' backlogs with `ahead` more units each: the work ahead
    /// of a frame in the whole pipeline, the frames in flight before their
    /// model stages included.
    fn backlog(&self, ahead: Units) -> Duration {
        self.ifst.predict(ahead.ifst).unwrap_or_default() + self.mdcnet.predict(ahead.mdcnet).unwrap_or_default()
    }

    /// Refuses, before its body is read, a call whose deadline is at most
    /// `deadline` and whose frame is expected to be `like` (the last frame
    /// its connection sent): the same decision as [`Self::densify`]'s
    /// admission would make on that frame, so a frame refused here would
    /// have been refused once read, after its transfer and decode. `None`
    /// lets the call in (to be decided exactly once read).
    ///
    /// Each refusal leaves an admission event (decision `refuse_unread`, frame
    /// id [`UNREAD_FRAME_ID`]) like a read frame's, so the admission report
    /// counts every refusal admission made, not only the read ones.
    pub fn refuse_unread(&self, like: &FrameLike, deadline: Instant) -> Option<crate::error::Error> {
        let (Decision::Refuse(mut err), forecast, seen) = self.judge(like, Some(deadline)) else { return None };
        AdmissionEvent::refused(UNREAD_FRAME_ID, like.instances, "refuse_unread", forecast, seen, self.started);
        err.message = format!(
            "{} (refused at its headers, before its body was read: predicted for a frame like this connection's \
             previous one, {} instances)",
            err.message, like.instances
        );
        Some(err)
    }

    /// Logs the admission event of a call the server's frame limits refused
    /// before the core judged it (decision `decision`, e.g.
    /// `refuse_too_many_frames`; frame id [`UNREAD_FRAME_ID`]): no forecast
    /// was made, so its times are logged as unknown (-1), and `frames_in_flight`
    /// is what the limit counted. So the admission report accounts for the
    /// limit's refusals too, not only admission's.
    pub fn note_limit_refusal(&self, decision: &'static str, frames_in_flight: usize) {
        let seen = Seen { frames_ahead: frames_in_flight, ..Seen::default() };
        AdmissionEvent::refused(UNREAD_FRAME_ID, 0, decision, Forecast::default(), seen, self.started);
    }

    /// What the frame gets, its forecast (before any compute), and what
    /// admission saw of the pipeline ahead, its own expected model units
    /// (for [`Ahead`]) included.
    fn admit(&self, frame: &Frame) -> (Decision, Forecast, Seen) {
        self.judge(&FrameLike::of(frame), frame.options.deadline)
    }

    /// [`Self::admit`] for a frame like `like` with this deadline, arriving now.
    fn judge(&self, like: &FrameLike, deadline: Option<Instant>) -> (Decision, Forecast, Seen) {
        let (forecast, seen) = self.forecast(like.instances, deadline);
        if like.method != Method::Wysiwyd {
            return (Decision::Learned, forecast, Seen { own: Units::default(), ..seen });
        }
        (admission::decide(&forecast, self.may_degrade(like.allow_degrade)), forecast, seen)
    }

    /// The forecast of a learned-path frame of `n` instances with this
    /// deadline, arriving now, and what it saw of the pipeline ahead.
    fn forecast(&self, n: usize, deadline: Option<Instant>) -> (Forecast, Seen) {
        // Each hand-off to the CPU pool waits behind the jobs already there.
        let wait = self.cpu_pool.wait_estimate();
        let cheap = self.cpu_time(n) + wait * CHEAP_HOPS;
        // The frame's own model work, at the average padded size per item.
        let frame_units = |per_item: Option<f64>| per_item.map(|u| (u * n as f64).ceil() as usize);
        let (ifst_units, mdc_units) = (frame_units(self.ifst.item_units()), frame_units(self.mdcnet.item_units()));
        let ahead = self.ahead.units();
        let frames_ahead = self.ahead.frames();
        let ifst = ifst_units.and_then(|u| self.ifst.predict(ahead.ifst.saturating_add(u)));
        let mdc = mdc_units.and_then(|u| self.mdcnet.predict(ahead.mdcnet.saturating_add(u)));
        let backlog = self.backlog(ahead);
        let raw_learned = ifst.zip(mdc).map(|(i, m)| cheap + wait * (LEARNED_HOPS - CHEAP_HOPS) + i + m);
        let own = Units { ifst: ifst_units.unwrap_or_default(), mdcnet: mdc_units.unwrap_or_default() };
        let forecast = Forecast {
            remaining: self.planning_remaining(Deadline(deadline), Instant::now()),
            learned: raw_learned.map(|d| self.calibrated(d)),
            raw_learned,
            cheap: self.calibrated(cheap),
            backlog: self.calibrated(backlog),
            idle: self.ifst.backlog_units() == 0 && self.mdcnet.backlog_units() == 0 && ahead == Units::default(),
        };
        (forecast, Seen { ahead, own, frames_ahead, ifst, mdcnet: mdc })
    }

    /// A frame's instances may be served by a cheaper method when the
    /// learned path cannot finish them by the deadline: it allows it
    /// (`options.allow_degrade`) or the server's policy does.
    fn may_degrade(&self, allow_degrade: bool) -> bool {
        allow_degrade || self.config.overload_policy == OverloadPolicy::Degrade
    }

    /// Serves by `nearest` the instances the time left cannot carry through
    /// both models, keeping the learned path for those with the most
    /// expected MAE gain per second of model time.
    async fn degrade(&self, work: FrameWork, deadline: Deadline, pending: &mut Pending<'_>) -> Result<FrameWork> {
        let sizes = work.sizes();
        let now = Instant::now();
        let backlog = self.backlog(pending.others());
        let budget = self
            .planning_remaining(deadline, now)
            .unwrap_or_default()
            .saturating_sub(self.cpu_time(sizes.len()) + self.cpu_pool.wait_estimate() * LEARNED_HOPS)
            .saturating_sub(self.calibrated(backlog));
        // Each instance's padded units in IFST and MDCNet (`None`: over the
        // largest bucket), for its cost and, if kept, for `pending`.
        let buckets: Vec<(Option<usize>, Option<usize>)> = sizes
            .iter()
            .map(|s| (self.ifst.bucket_for(s.ifst_points).ok(), self.mdcnet.bucket_for(s.mdc_vertices).ok()))
            .collect();
        let units = |b: Option<usize>| b.unwrap_or(usize::MAX / 4);
        let candidates: Vec<Candidate> = sizes
            .iter()
            .zip(&buckets)
            .map(|(s, &(ifst, mdc))| {
                let ifst = self.ifst.compute_time(units(ifst));
                let mdc = self.mdcnet.compute_time(units(mdc));
                Candidate {
                    gain: admission::expected_gain_of(s.depth_m, s.off_share, s.mdc_vertices),
                    cost: self.calibrated(ifst.unwrap_or_default() + mdc.unwrap_or_default()),
                }
            })
            .collect();
        let keep = admission::choose(&candidates, budget);
        let kept = keep.iter().filter(|k| **k).count();
        // Only the kept instances will reach the models: the frames behind
        // this one are forecast with that, not with its admission estimate.
        let kept_units =
            buckets.iter().zip(&keep).filter(|(_, keep)| **keep).fold(Units::default(), |u, (&(ifst, mdc), _)| Units {
                ifst: u.ifst + ifst.unwrap_or_default(),
                mdcnet: u.mdcnet + mdc.unwrap_or_default(),
            });
        pending.revise(kept_units);
        let reason = format!(
            "{DEGRADED_PREFIX}: the learned path could not finish by the deadline for every instance \
             ({kept} of {} kept it, ranked by expected gain per model time)",
            sizes.len()
        );
        let degraded: Vec<usize> = sizes.iter().zip(keep).filter(|(_, keep)| !keep).map(|(s, _)| s.instance).collect();
        metrics::record_degraded("DEADLINE", degraded.len());
        // The least lattice a frame can get: they lacked the time for more.
        let cap = density::least(self.config.caps.mdc_vertices, self.config.density_budget);
        let (work, ()) = self
            .on_cpu(work, move |w| {
                for instance in degraded {
                    w.degrade_on(instance, reason.clone(), cap);
                }
            })
            .await?;
        Ok(work)
    }

    /// IFST, then mesh, then MDCNet, with the fallbacks the contract needs;
    /// the CPU stages between the models run on the CPU pool. Each model's
    /// batches must start early enough for the rest of the frame to finish
    /// by the deadline (`infer::late`); with `may_degrade` an instance that
    /// misses that is served by `nearest` (over its IFST-kept points when
    /// only MDCNet was late) and the frame goes on. MDCNet's depths come
    /// back unapplied, for the frame's last pool job.
    async fn learned(
        &self,
        work: FrameWork,
        plan: Plan,
        pending: &mut Pending<'_>,
        t: &mut StageTimings,
        clock: &mut Instant,
        mdcnet_started: &mut Option<Instant>,
    ) -> Result<(FrameWork, MdcDepths)> {
        let Plan { deadline, may_degrade, density_by } = plan;
        let (work, items) = self.on_cpu(work, move |w| w.ifst_inputs(deadline)).await?;
        let items = items?;
        t.split_us = lap(clock);
        stage_done(deadline, "split")?;

        let started = Instant::now();
        let ifst_by = late::start_by(deadline.0, self.after_ifst(items.len(), may_degrade));
        pending.ifst_submitted();
        let outcomes = self.ifst.submit_group_each(items.iter().map(|(_, item)| item.clone()).collect(), ifst_by).await;
        let ifst_done = late::sort_out(outcomes, items.len(), may_degrade)?;
        (t.ifst_queue_us, t.ifst_compute_us) = stage_split(started.elapsed(), &ifst_done.outputs());
        *clock = Instant::now();
        let late_ifst = late_instances(&items, &ifst_done, "IFST", "LATE_IFST");
        let late_ifst_count = late_ifst.len();
        let served = ifst_done.served_of(&items);

        let rule = self.keep_rule();
        let lattice = density_by.map(|by| self.lattice_cap(&work, &served, pending.others().mdcnet, by, deadline));
        let (work, meshes) = self
            .on_cpu(work, move |w| {
                if let Some((cap, _)) = lattice {
                    w.set_lattice_cap(cap);
                }
                for (instance, reason) in late_ifst {
                    w.degrade(instance, reason);
                }
                let logits: Vec<&[f32]> = ifst_done.served.iter().map(|(_, d)| d.output.as_slice()).collect();
                let args = w.keep(&served, &logits, rule);
                w.meshes(&args, deadline)
            })
            .await?;
        let meshes = meshes?;
        t.mesh_us = lap(clock);
        if let Some((_, units)) = lattice {
            let mesh = Duration::from_micros(t.mesh_us);
            self.lattice_cpu.lock().unwrap_or_else(|p| p.into_inner()).observe(1, units, mesh);
        }

        let started = Instant::now();
        let mdc_by = late::start_by(deadline.0, self.after_mdcnet(meshes.len(), may_degrade));
        pending.mdcnet_submitted();
        let outcomes =
            self.mdcnet.submit_group_each(meshes.iter().map(|(_, item)| item.clone()).collect(), mdc_by).await;
        let mdc_done = late::sort_out(outcomes, meshes.len(), may_degrade)?;
        *mdcnet_started = latest_start(started, mdc_done.served.iter().map(|(_, d)| d));
        (t.mdcnet_queue_us, t.mdcnet_compute_us) = stage_split(started.elapsed(), &mdc_done.outputs());
        *clock = Instant::now();
        let late = late_instances(&meshes, &mdc_done, "MDCNet", "LATE_MDCNET");
        Ok((work, MdcDepths { meshes, done: mdc_done, late, late_ifst: late_ifst_count }))
    }

    /// The lattice cap for a frame whose instances `served` passed IFST, to
    /// finish by `by` (or its deadline, if sooner; `infer::density`) behind
    /// MDCNet's backlog and `ahead` units other frames will still submit,
    /// and MDCNet's padded units at that cap.
    fn lattice_cap(
        &self,
        work: &FrameWork,
        served: &[Indexed<IfstItem>],
        ahead: usize,
        by: Instant,
        deadline: Deadline,
    ) -> (usize, usize) {
        let instances = &work.frame().instances;
        let pixels: Vec<usize> =
            served.iter().filter_map(|(i, _)| instances.get(*i)).map(|inst| inst.mask.pixel_count()).collect();
        let server = self.config.caps.mdc_vertices;
        let bucket_of = |v: usize| self.mdcnet.bucket_for(v).unwrap_or(server);
        let target = deadline.0.map_or(by, |d| d.min(by));
        let available =
            target.saturating_duration_since(Instant::now()).saturating_sub(self.config.answer_margin + self.tail());
        let lattice_cpu = *self.lattice_cpu.lock().unwrap_or_else(|p| p.into_inner());
        let needed = |cap: usize| {
            let units = density::units_at(&pixels, cap, bucket_of);
            self.calibrated(self.mdcnet.predict(ahead.saturating_add(units)).unwrap_or_default())
                + lattice_cpu.time_for(units, 1).unwrap_or_default()
        };
        let cap = density::choose(&density::candidates(server), available, needed).unwrap_or(server);
        metrics::record_lattice_cap(cap);
        (cap, density::units_at(&pixels, cap, bucket_of))
    }

    /// What must still run once a frame's IFST batch starts: that batch,
    /// the mesh stage, an MDCNet batch and the tail. A batch is the longer
    /// of the frame's own items and, while other frames' items are there to
    /// share it, an average recent batch (`Batcher::batch_time_for`).
    fn after_ifst(&self, items: usize, may_degrade: bool) -> Duration {
        self.ifst.batch_time_for(items) + self.cpu_time(items) / 2 + self.after_mdcnet(items, may_degrade)
    }

    /// What must still run once a frame's MDCNet batch starts: that batch
    /// and the tail. A degradable frame reserves what recent frames took
    /// from there, if longer: missing that start costs it only `nearest`
    /// on a few instances, while running late costs the whole frame. A
    /// frame that would be stopped reserves only the estimate, so it is
    /// stopped only when it surely cannot finish. Both then keep the
    /// answer margin free (`CoreConfig::answer_margin`).
    fn after_mdcnet(&self, items: usize, may_degrade: bool) -> Duration {
        let estimate = self.mdcnet.batch_time_for(items) + self.tail();
        let reserve = if may_degrade { estimate.max(self.recent_tail()) } else { estimate };
        reserve + self.config.answer_margin
    }

    /// A high quantile of what recent frames took from their MDCNet batch
    /// start to their answer (zero until enough were served).
    fn recent_tail(&self) -> Duration {
        let tail = self.mdcnet_tail.lock().unwrap_or_else(|p| p.into_inner()).get(Instant::now());
        tail.and_then(|s| Duration::try_from_secs_f64(s).ok()).unwrap_or_default()
    }

    /// The last hand-off to the CPU pool (fill, unproject) and the answer.
    fn tail(&self) -> Duration {
        self.cpu_pool.wait_estimate() + TAIL
    }

    /// The time a frame's plans may use: what is left before its deadline,
    /// less the margin kept for the answer's way back.
    fn planning_remaining(&self, deadline: Deadline, now: Instant) -> Option<Duration> {
        deadline.remaining(now).map(|r| r.saturating_sub(self.config.answer_margin))
    }
}

/// How a frame's learned path is to run: its deadline, whether its
/// instances may be degraded, and when its density budget ends.
#[derive(Clone, Copy)]
struct Plan {
    deadline: Deadline,
    may_degrade: bool,
    density_by: Option<Instant>,
}

/// MDCNet's outputs for a frame's meshes, not yet turned into virtual
/// pixels, and the instances MDCNet could not start in time for.
struct MdcDepths {
    meshes: Vec<Indexed<MeshItem>>,
    done: Sorted<MdcnetOutput>,
    late: Vec<(usize, String)>,
    /// How many instances IFST could not start in time for.
    late_ifst: usize,
}

impl MdcDepths {
    fn apply(self, work: &mut FrameWork) {
        for (instance, reason) in self.late {
            work.degrade_kept(instance, reason);
        }
        let served = self.done.served_of(&self.meshes);
        let depth2: Vec<&[f32]> = self.done.served.iter().map(|(_, d)| d.output.depth2.as_slice()).collect();
        work.depths(&served, &depth2);
    }
}

/// The late items of a group as (instance, fallback reason), counted.
fn late_instances<T, O>(
    items: &[Indexed<T>],
    sorted: &Sorted<O>,
    model: &str,
    metric: &'static str,
) -> Vec<(usize, String)> {
    metrics::record_degraded(metric, sorted.late.len());
    let reason = format!(
        "{DEGRADED_PREFIX}: {model} could not start in time to finish by the deadline, so it was not run for this instance"
    );
    sorted.late.iter().filter_map(|k| items.get(*k)).map(|(instance, _)| (*instance, reason.clone())).collect()
}

/// Hand-offs to the CPU pool of a frame served by `nearest` only (frustum,
/// degrade, fill + unproject) and of one on the learned path (frustum,
/// split, keep + mesh, depths + fill + unproject).
const CHEAP_HOPS: u32 = 3;
const LEARNED_HOPS: u32 = 4;

/// Reserved after the last model batch for unproject, encode and the wire
/// (on a loaded two-core machine the answer's way back takes milliseconds).
const TAIL: Duration = Duration::from_millis(5);

/// The frame id of an admission event for a call refused before its body
/// (and so its `frame_id`) was read.
pub const UNREAD_FRAME_ID: &str = "(unread)";

/// How a degraded instance's `fallback_reason` starts (clients and the
/// bench count degraded instances by it).
pub const DEGRADED_PREFIX: &str = "degraded under load";

/// The deadline check at a stage boundary: `Err(DEADLINE_EXCEEDED)` naming
/// the stage just finished.
fn stage_done(deadline: Deadline, stage: &str) -> Result<()> {
    deadline.check(&format!("after the {stage} stage")).inspect_err(|_| metrics::record_refusal("DEADLINE_PASSED"))
}

/// Microseconds since the clock was last restarted, and restarts it.
fn lap(clock: &mut Instant) -> u64 {
    let now = Instant::now();
    let elapsed = now.duration_since(*clock);
    *clock = now;
    us(elapsed)
}

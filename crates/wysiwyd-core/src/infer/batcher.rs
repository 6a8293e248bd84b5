//! A dynamic batcher, one per model: instances from many frames are queued,
//! grouped by size bucket and run together, because one padded batch costs
//! far less than the same instances run one by one.
//!
//! # Policy
//!
//! - An item goes to the smallest bucket `>= cost`; a cost above the largest
//!   bucket is refused before queueing. Only items of one bucket share a batch
//!   (so padding never exceeds one bucket step; the models pad a batch to its
//!   largest item, not to the bucket). Units here (backlog, service rate,
//!   the batch cap) count each item as its bucket's size: an upper bound of
//!   the rows run, which the measured service rate absorbs.
//! - A bucket holds at most `cap = max(1, max_batch_cost / bucket)` items per
//!   batch: adding one more would push the padded cost past the budget.
//! - Batches are formed only when a worker is free. A bucket is *ready* when it
//!   holds `cap` items (full) or its oldest item has waited `max_queue_delay`.
//!   A free worker takes the ready bucket with the oldest head item. So a lone
//!   item on an idle service waits exactly `max_queue_delay` for company (the
//!   instances of one frame arrive within microseconds of each other and must
//!   not be split), and never longer while a worker is free; while every worker
//!   is busy, items accumulate into fuller batches instead of queueing as
//!   singletons behind each other.
//! - A frame's instances are submitted together ([`Batcher::submit_group`]).
//!   When a group finds the batcher otherwise idle (no batch computing,
//!   nothing queued but its own items), nothing can join it, so its buckets
//!   are ready at once instead of after `max_queue_delay`: at one frame in
//!   flight no stage waits for company that never comes. Such a lone group
//!   is also scheduled for its own finish: its bucket with the most padded
//!   units first, split so that each idle worker gets a like share of the
//!   group's padded units. Under load the rule above holds, and batches
//!   fill across frames.
//! - `queue_capacity` bounds the items waiting (not those computing); a submit
//!   beyond it is answered RESOURCE_EXHAUSTED at once.
//! - Deadlines are checked before compute, never after: an item's deadline is
//!   the latest moment its batch may start (the core gives the frame's
//!   deadline less what must still run after, `super::late`). An item whose
//!   deadline passes while it waits is answered DEADLINE_EXCEEDED at that
//!   moment (the scheduler wakes for it) and never computed; one already
//!   expired at submit is refused at once. Once its batch starts, an item
//!   finishes. [`Batcher::submit_group_each`] answers each item on its own.
//! - A caller that drops its `submit` future (client gone) closes its reply
//!   channel; the item is removed before compute.
//! - Admission by predicted completion: the batcher keeps a live
//!   [`ServiceRate`] (padded units per second of compute, seeded by the
//!   warm-up) and the padded units queued and computing, so
//!   [`Batcher::predict`] says when work submitted now would be done. The
//!   core refuses or degrades a frame that cannot finish by its deadline
//!   before any of it is computed.
//! - A model error fails only that batch. A panic in the model fails that
//!   batch (INTERNAL), drops the instance and builds a fresh one with
//!   `make_worker`; if that fails the worker is gone for good.
//! - A hang is caught by a per-batch watchdog: a batch still running after
//!   `batch_timeout` (or [`STALL_FACTOR`] x its predicted compute time, at
//!   least [`STALL_FLOOR`]) has its items answered UNAVAILABLE
//!   (`MODEL_STALLED`) at that moment, and the slot gets a fresh instance.
//!   The stuck OS thread cannot be killed (Rust has no safe way to stop a
//!   thread, and ONNX Runtime's run cannot be interrupted from here): it is
//!   left running and its result, if it ever comes, is dropped. At most
//!   `workers` such threads may pile up per model (each holds a model
//!   instance and maybe a core); past that a stalled slot gets no new
//!   instance and stays down until its stuck thread comes back, which then
//!   serves again.
//! - A slot being rebuilt, stalled or gone is not *live*: readiness needs
//!   a live worker in each model ([`Batcher::alive_workers`]). Items wait
//!   while a rebuild is under way; with no worker live or coming back
//!   every waiting and later item is answered UNAVAILABLE, so no caller
//!   hangs.
//! - Shutdown (explicit, or the last handle dropped) refuses new items and
//!   drains: every queued item is batched at once, in-flight batches finish.
//!
//! # Workers
//!
//! Each of `workers` slots owns one model instance (one ONNX session, whose
//! `run` takes `&mut self`), so at most `workers` batches run at once. A batch
//! runs on a tokio blocking-pool OS thread that borrows the slot's instance
//! for the duration and hands it back. This keeps a panicking model contained
//! in its `JoinHandle`, and lets the tests run on tokio's paused clock (time
//! does not jump ahead while a blocking task computes).

use super::estimate::ServiceRate;
use super::warmup::WarmUpRun;
use crate::config::{BatchConfig, STALL_FACTOR, STALL_FLOOR};
use crate::error::{Error, Result};
use crate::metrics;
use futures::stream::{FuturesUnordered, StreamExt};
use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

/// A model the batcher can drive: it pads a group of same-bucket items into
/// one batch and splits the result back per item.
pub trait BatchModel: Send + 'static {
    type Item: Send + 'static;
    type Output: Send + 'static;
    /// Size in padded units (points for IFST, V2 vertices for MDCNet); picks the bucket.
    fn cost(item: &Self::Item) -> usize;
    /// Runs one batch; every item's cost is `<= bucket`. Must return one
    /// output per item, in order.
    fn run(&mut self, items: &[Self::Item], bucket: usize) -> Result<Vec<Self::Output>>;
}

/// A finished item with where its time went.
#[derive(Debug)]
pub struct Done<T> {
    pub output: T,
    /// Submit to the start of its batch.
    pub queue: Duration,
    /// The batch's compute time (shared by every item in it).
    pub compute: Duration,
    /// Items in the batch.
    pub batch_size: usize,
}

/// The padding rule: the index of the smallest bucket that holds `cost`
/// (`None` above the largest). The bench groups items by the same rule.
pub fn bucket_index(buckets: &[usize], cost: usize) -> Option<usize> {
    buckets.iter().position(|&b| b >= cost)
}

/// Most items of `bucket` in one batch: more would push the padded cost
/// past `max_batch_cost` (at least one, so an item is never stranded).
pub fn batch_cap(max_batch_cost: usize, bucket: usize) -> usize {
    (max_batch_cost / bucket.max(1)).max(1)
}

type Reply<T> = oneshot::Sender<Result<Done<T>>>;
type Answer<T> = oneshot::Receiver<Result<Done<T>>>;
type MakeWorker<M> = Arc<dyn Fn(usize) -> Result<M> + Send + Sync>;

struct Pending<M: BatchModel> {
    item: M::Item,
    /// Index into the bucket list.
    bucket: usize,
    /// Padded units (the bucket's size), for the backlog.
    units: usize,
    enqueued: Instant,
    deadline: Option<Instant>,
    reply: Reply<M::Output>,
    /// The `submit_group` call it came with (0: submitted alone).
    group: u64,
}

enum Msg<M: BatchModel> {
    Items(Vec<Pending<M>>),
    Shutdown(oneshot::Sender<()>),
}

/// State shared by the handle and the scheduler task.
struct Shared {
    /// Items waiting (submitted, not yet in a batch or answered).
    depth: AtomicUsize,
    /// Their padded units.
    queued_units: AtomicUsize,
    /// Padded units of the batches computing.
    running_units: AtomicUsize,
    rate: Mutex<ServiceRate>,
    closed: AtomicBool,
    /// Slots with an instance (idle or computing).
    live_workers: AtomicUsize,
    /// Slots whose fresh instance is being built (after a panic or a stall).
    rebuilding: AtomicUsize,
    /// Batches past the watchdog whose thread has not come back.
    stuck: AtomicUsize,
    /// The last `submit_group` id handed out.
    groups: AtomicU64,
}

impl Shared {
    /// `items` waiting items holding `units` padded units left the queue.
    fn dequeue(&self, items: usize, units: usize) {
        self.depth.fetch_sub(items, Ordering::SeqCst);
        self.queued_units.fetch_sub(units, Ordering::SeqCst);
    }

    fn rate(&self) -> ServiceRate {
        *self.rate.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn observe(&self, items: usize, units: usize, compute: Duration) {
        self.rate.lock().unwrap_or_else(|p| p.into_inner()).observe(items, units, compute);
    }

    /// A worker is live or on its way back: waiting items will be served.
    fn can_serve(&self) -> bool {
        self.live_workers.load(Ordering::SeqCst) + self.rebuilding.load(Ordering::SeqCst) > 0
    }
}

/// What a batcher's workers are doing, for readiness and `/v1/info`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WorkerCounts {
    /// With an instance, idle or computing.
    pub live: usize,
    /// A fresh instance is being built.
    pub rebuilding: usize,
    /// Batches past the watchdog whose thread has not come back.
    pub stuck: usize,
}

/// Handle to one model's batcher. Cheap to share behind an `Arc`; dropping
/// the last handle drains the queue and stops the scheduler.
pub struct Batcher<M: BatchModel> {
    name: &'static str,
    buckets: Vec<usize>,
    capacity: usize,
    max_delay: Duration,
    tx: mpsc::UnboundedSender<Msg<M>>,
    shared: Arc<Shared>,
}

impl<M: BatchModel> Batcher<M> {
    /// Builds `cfg.workers` model instances with `make_worker(index)` (on the
    /// calling thread, so a model that fails to load fails here) and starts the
    /// scheduler task on the current tokio runtime. `buckets` must be
    /// non-empty, ascending and positive.
    pub fn new(
        name: &'static str,
        cfg: &BatchConfig,
        buckets: &[usize],
        make_worker: impl Fn(usize) -> Result<M> + Send + Sync + 'static,
    ) -> Result<Batcher<M>> {
        if buckets.is_empty() || buckets.first() == Some(&0) || buckets.windows(2).any(|w| w[0] >= w[1]) {
            return Err(Error::internal(format!("{name}: buckets {buckets:?} must be positive and ascending")));
        }
        if cfg.workers == 0 {
            return Err(Error::internal(format!("{name}: at least one worker is needed")));
        }
        let runtime = tokio::runtime::Handle::try_current()
            .map_err(|_| Error::internal(format!("{name}: the batcher must be started inside a tokio runtime")))?;
        let make: MakeWorker<M> = Arc::new(make_worker);
        let mut slots = Vec::with_capacity(cfg.workers);
        for index in 0..cfg.workers {
            slots.push(Slot::Idle(make(index)?));
        }
        let shared = Arc::new(Shared {
            depth: AtomicUsize::new(0),
            queued_units: AtomicUsize::new(0),
            running_units: AtomicUsize::new(0),
            rate: Mutex::new(ServiceRate::default()),
            closed: AtomicBool::new(false),
            live_workers: AtomicUsize::new(cfg.workers),
            rebuilding: AtomicUsize::new(0),
            stuck: AtomicUsize::new(0),
            groups: AtomicU64::new(0),
        });
        let (tx, rx) = mpsc::unbounded_channel();
        let scheduler = Scheduler {
            name,
            max_batch_cost: cfg.max_batch_cost,
            max_delay: cfg.max_queue_delay,
            batch_timeout: cfg.batch_timeout,
            max_stuck: cfg.workers,
            buckets: buckets.to_vec(),
            queues: buckets.iter().map(|_| VecDeque::new()).collect(),
            slots,
            running: FuturesUnordered::new(),
            stuck: FuturesUnordered::new(),
            make,
            shared: shared.clone(),
            draining: false,
            shutdown_waiters: Vec::new(),
        };
        runtime.spawn(scheduler.run(rx));
        Ok(Batcher {
            name,
            buckets: buckets.to_vec(),
            capacity: cfg.queue_capacity,
            max_delay: cfg.max_queue_delay,
            tx,
            shared,
        })
    }

    pub fn name(&self) -> &'static str {
        self.name
    }

    pub fn buckets(&self) -> &[usize] {
        &self.buckets
    }

    /// The bucket an item of this cost is padded to.
    pub fn bucket_for(&self, cost: usize) -> Result<usize> {
        let index = self.bucket_index(cost)?;
        self.buckets.get(index).copied().ok_or_else(|| Error::internal("bucket index out of range"))
    }

    fn bucket_index(&self, cost: usize) -> Result<usize> {
        bucket_index(&self.buckets, cost).ok_or_else(|| {
            Error::invalid(
                "",
                format!(
                    "{}: instance size {cost} exceeds the largest bucket ({})",
                    self.name,
                    self.buckets.last().copied().unwrap_or(0)
                ),
            )
        })
    }

    /// Items waiting for a batch right now.
    pub fn queue_depth(&self) -> usize {
        self.shared.depth.load(Ordering::SeqCst)
    }

    /// Seeds the service rate with warm-up batches (run on a worker before
    /// the batcher existed), so admission has a prediction from the first
    /// request on.
    pub fn seed(&self, runs: &[WarmUpRun]) {
        for r in runs {
            self.shared.observe(r.batch_size, r.bucket.saturating_mul(r.batch_size), r.elapsed);
        }
    }

    /// Padded units waiting and computing now.
    pub fn backlog_units(&self) -> usize {
        self.shared.queued_units.load(Ordering::SeqCst) + self.shared.running_units.load(Ordering::SeqCst)
    }

    /// Padded units of an average item, once a batch has run.
    pub fn item_units(&self) -> Option<f64> {
        self.shared.rate().item_units()
    }

    /// How long until `extra_units` more padded units submitted now would be
    /// computed: everything waiting and computing, then them, at the
    /// measured rate over the live workers, plus one batching delay. `None`
    /// before any batch has been measured.
    pub fn predict(&self, extra_units: usize) -> Option<Duration> {
        let units = self.backlog_units().saturating_add(extra_units);
        let compute = self.shared.rate().time_for(units, self.alive_workers())?;
        Some(compute.saturating_add(self.max_delay.min(Duration::from_secs(1))))
    }

    /// Compute time of an average recent batch on one worker (`None`
    /// before any batch was measured).
    pub fn batch_time(&self) -> Option<Duration> {
        self.shared.rate().batch_time()
    }

    /// How long the batch carrying `items` more items may take: their own
    /// compute over the live workers, or, while other items are queued or
    /// computing here (they may share its batch), an average recent batch
    /// if that is longer. Zero before any batch was measured. On an idle
    /// batcher the average is only history: counted there, the large
    /// batches of a burst made every later frame's latest start pass before
    /// it reached the model, so no batch ran to bring the average down, and
    /// a slowed host served nothing for as long as the load lasted (0 of
    /// 3,815 frames in 40 s at 2.5x saturation, every one stopped at IFST).
    pub fn batch_time_for(&self, items: usize) -> Duration {
        let units = self.item_units().map(|u| (u * items as f64).ceil() as usize);
        let own = units.and_then(|u| self.compute_time(u)).unwrap_or_default();
        if self.backlog_units() == 0 {
            return own;
        }
        own.max(self.batch_time().unwrap_or_default())
    }

    /// Compute time of `units` padded units alone (no backlog, no delay).
    pub fn compute_time(&self, units: usize) -> Option<Duration> {
        self.shared.rate().time_for(units, self.alive_workers())
    }

    /// Workers able to compute now (readiness requires > 0): not being
    /// rebuilt, not stalled, not gone.
    pub fn alive_workers(&self) -> usize {
        self.shared.live_workers.load(Ordering::SeqCst)
    }

    /// Live, rebuilding and stuck workers.
    pub fn worker_counts(&self) -> WorkerCounts {
        WorkerCounts {
            live: self.alive_workers(),
            rebuilding: self.shared.rebuilding.load(Ordering::SeqCst),
            stuck: self.shared.stuck.load(Ordering::SeqCst),
        }
    }

    /// Queues one item and waits for its output. `deadline` is the latest
    /// moment its batch may start. Dropping the returned future withdraws the
    /// item if its batch has not started.
    pub async fn submit(&self, item: M::Item, deadline: Option<std::time::Instant>) -> Result<Done<M::Output>> {
        let answer = self.enqueue(vec![item], deadline, 0)?.pop();
        match answer {
            Some(answer) => Self::wait(self.name, answer).await,
            None => Err(Error::internal(format!("{}: nothing was queued", self.name))),
        }
    }

    /// Queues a frame's items together and waits for all their outputs, in
    /// order. Either every item is queued or none is (a full queue or a
    /// passed deadline refuses the group). On an otherwise idle batcher the
    /// group does not wait for company (see the policy above).
    pub async fn submit_group(
        &self,
        items: Vec<M::Item>,
        deadline: Option<std::time::Instant>,
    ) -> Result<Vec<Done<M::Output>>> {
        self.submit_group_each(items, deadline).await?.into_iter().collect()
    }

    /// [`Self::submit_group`], with each item's outcome on its own: an item
    /// whose start-by time passes while it waits is answered
    /// DEADLINE_EXCEEDED alone and the others are still computed (the core
    /// then serves that instance by a cheaper method). `Err` only when the
    /// group could not be queued at all.
    pub async fn submit_group_each(
        &self,
        items: Vec<M::Item>,
        start_by: Option<std::time::Instant>,
    ) -> Result<Vec<Result<Done<M::Output>>>> {
        if items.is_empty() {
            return Ok(Vec::new());
        }
        let group = self.shared.groups.fetch_add(1, Ordering::SeqCst).wrapping_add(1).max(1);
        let answers = self.enqueue(items, start_by, group)?;
        Ok(futures::future::join_all(answers.into_iter().map(|a| Self::wait(self.name, a))).await)
    }

    async fn wait(name: &'static str, answer: Answer<M::Output>) -> Result<Done<M::Output>> {
        answer.await.unwrap_or_else(|_| Err(Error::internal(format!("{name}: the model worker stopped"))))
    }

    /// Checks and queues `items`, all or none; returns their reply channels.
    fn enqueue(
        &self,
        items: Vec<M::Item>,
        deadline: Option<std::time::Instant>,
        group: u64,
    ) -> Result<Vec<Answer<M::Output>>> {
        if self.shared.closed.load(Ordering::SeqCst) {
            return Err(
                Error::unavailable(format!("{}: the batcher is shutting down", self.name)).with_reason("DRAINING")
            );
        }
        if !self.shared.can_serve() {
            return Err(no_worker(self.name));
        }
        let buckets = items.iter().map(|item| self.bucket_index(M::cost(item))).collect::<Result<Vec<_>>>()?;
        let now = Instant::now();
        let deadline = deadline.map(Instant::from_std);
        if deadline.is_some_and(|d| d <= now) {
            // Counted like the instances dropped from the queue at their
            // latest start: without it, frames stopped here (most of the
            // stops when the CPU stages run long) showed in no reason.
            metrics::record_refusals("LATEST_START_PASSED", items.len());
            return Err(Error::deadline(format!("{}: the deadline passed before the instance was queued", self.name)));
        }
        let (capacity, n) = (self.capacity, items.len());
        if self
            .shared
            .depth
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |d| (d + n <= capacity).then_some(d + n))
            .is_err()
        {
            return Err(Error::exhausted(format!("{}: queue full ({capacity} instances waiting)", self.name))
                .with_reason("QUEUE_FULL")
                .with_retry_after(self.predict(0).unwrap_or(self.max_delay)));
        }
        let mut pending = Vec::with_capacity(n);
        let mut answers = Vec::with_capacity(n);
        let mut total_units = 0;
        for (item, bucket) in items.into_iter().zip(buckets) {
            let units = self.buckets.get(bucket).copied().unwrap_or(0);
            total_units += units;
            let (reply, answer) = oneshot::channel();
            pending.push(Pending { item, bucket, units, enqueued: now, deadline, reply, group });
            answers.push(answer);
        }
        self.shared.queued_units.fetch_add(total_units, Ordering::SeqCst);
        if self.tx.send(Msg::Items(pending)).is_err() {
            self.shared.dequeue(n, total_units);
            return Err(Error::unavailable(format!("{}: the batcher has stopped", self.name)));
        }
        Ok(answers)
    }

    /// Stops taking items, runs everything queued, and returns once every
    /// batch has finished.
    pub async fn shutdown(&self) {
        self.shared.closed.store(true, Ordering::SeqCst);
        let (done, finished) = oneshot::channel();
        if self.tx.send(Msg::Shutdown(done)).is_ok() {
            // Err only when the scheduler already exited: then nothing is left.
            let _ = finished.await;
        }
    }
}

enum Slot<M> {
    Idle(M),
    /// Computing a batch of this `submit_group` (0: items of several, or alone).
    Busy(u64),
    /// A fresh instance is being built.
    Rebuilding,
    /// Its batch stalled and too many threads are stuck already: no new
    /// instance; it comes back if its stuck thread does.
    Stalled,
    /// Building a replacement failed; the worker is gone.
    Dead,
}

impl<M> Slot<M> {
    fn live(&self) -> bool {
        matches!(self, Slot::Idle(_) | Slot::Busy(_))
    }
}

/// What a worker's blocking task hands back.
enum WorkerResult<M> {
    /// The instance, ready for the next batch.
    Ready(M),
    /// The instance panicked and was dropped; build another.
    Lost,
    /// Building a replacement failed; the worker is gone.
    Failed,
    /// The watchdog answered the batch's items; the thread is still running.
    Stalled(StuckThread<M>),
}

/// The answers of a running batch, taken once: by its thread when the
/// batch ends, or by the watchdog when it stalls (whoever comes first).
struct Claim<T> {
    replies: Vec<(Reply<T>, Duration)>,
    /// Padded units counted in `running_units` until the claim is taken.
    units: usize,
}

type SharedClaim<T> = Arc<Mutex<Option<Claim<T>>>>;

fn take_claim<T>(claim: &SharedClaim<T>) -> Option<Claim<T>> {
    claim.lock().unwrap_or_else(|p| p.into_inner()).take()
}

/// A stalled batch's thread: yields the instance back if it ever ends.
type StuckThread<M> = tokio::task::JoinHandle<WorkerResult<M>>;

type Running<M> = Pin<Box<dyn std::future::Future<Output = (usize, WorkerResult<M>)> + Send>>;
type Stuck<M> = Pin<Box<dyn std::future::Future<Output = (usize, Option<M>)> + Send>>;

/// UNAVAILABLE when no worker is live or coming back.
fn no_worker(name: &str) -> Error {
    Error::unavailable(format!("{name}: no model worker is left (it could not be rebuilt, or it is stuck)"))
}

struct Scheduler<M: BatchModel> {
    name: &'static str,
    max_batch_cost: usize,
    max_delay: Duration,
    batch_timeout: Option<Duration>,
    /// Most stalled threads left running before a stalled slot stays down.
    max_stuck: usize,
    buckets: Vec<usize>,
    queues: Vec<VecDeque<Pending<M>>>,
    slots: Vec<Slot<M>>,
    running: FuturesUnordered<Running<M>>,
    /// Stalled batches' threads, watched so a returning one counts out
    /// (and revives its slot if that got no new instance).
    stuck: FuturesUnordered<Stuck<M>>,
    make: MakeWorker<M>,
    shared: Arc<Shared>,
    draining: bool,
    shutdown_waiters: Vec<oneshot::Sender<()>>,
}

impl<M: BatchModel> Scheduler<M> {
    async fn run(mut self, mut rx: mpsc::UnboundedReceiver<Msg<M>>) {
        let mut rx_open = true;
        loop {
            let now = Instant::now();
            self.purge(now);
            if !self.shared.can_serve() {
                self.fail_all(no_worker);
            }
            self.dispatch_ready(now);
            metrics::set_queue_depth(self.name, self.shared.depth.load(Ordering::SeqCst));
            if self.draining && self.queues.iter().all(VecDeque::is_empty) && self.running.is_empty() {
                for waiter in self.shutdown_waiters.drain(..) {
                    let _ = waiter.send(());
                }
                if !rx_open {
                    return;
                }
            }
            let wake = self.next_wake(now);
            tokio::select! {
                msg = rx.recv(), if rx_open => match msg {
                    Some(Msg::Items(items)) => {
                        for p in items {
                            match self.queues.get_mut(p.bucket) {
                                Some(q) => q.push_back(p),
                                None => self.answer(p, Error::internal("bucket vanished")),
                            }
                        }
                    }
                    Some(Msg::Shutdown(waiter)) => {
                        self.draining = true;
                        self.shutdown_waiters.push(waiter);
                    }
                    None => {
                        rx_open = false;
                        self.draining = true;
                    }
                },
                Some((index, result)) = self.running.next(), if !self.running.is_empty() => {
                    self.worker_returned(index, result);
                }
                Some((index, model)) = self.stuck.next(), if !self.stuck.is_empty() => {
                    self.stuck_returned(index, model);
                }
                _ = tokio::time::sleep_until(wake) => {}
            }
        }
    }

    fn cap(&self, bucket: usize) -> usize {
        batch_cap(self.max_batch_cost, bucket)
    }

    fn answer(&self, p: Pending<M>, err: Error) {
        self.shared.dequeue(1, p.units);
        let _ = p.reply.send(Err(err));
    }

    /// Removes items whose caller left or whose deadline passed.
    fn purge(&mut self, now: Instant) {
        let name = self.name;
        let gone = |p: &Pending<M>| p.reply.is_closed() || p.deadline.is_some_and(|d| d <= now);
        let (mut removed, mut units) = (0, 0);
        for q in &mut self.queues {
            if !q.iter().any(gone) {
                continue;
            }
            for p in std::mem::take(q) {
                if !gone(&p) {
                    q.push_back(p);
                    continue;
                }
                removed += 1;
                units += p.units;
                if !p.reply.is_closed() {
                    metrics::record_refusal("LATEST_START_PASSED");
                    let _ = p.reply.send(Err(Error::deadline(format!(
                        "{name}: still queued at the latest start that meets the frame's deadline"
                    ))));
                }
            }
        }
        self.shared.dequeue(removed, units);
    }

    fn fail_all(&mut self, err: impl Fn(&'static str) -> Error) {
        let (mut removed, mut units) = (0, 0);
        for q in &mut self.queues {
            for p in q.drain(..) {
                removed += 1;
                units += p.units;
                let _ = p.reply.send(Err(err(self.name)));
            }
        }
        self.shared.dequeue(removed, units);
    }

    fn ready(&self, index: usize, now: Instant) -> Option<Instant> {
        let q = self.queues.get(index)?;
        let head = q.front()?;
        let bucket = self.buckets.get(index).copied().unwrap_or(1);
        let full = q.len() >= self.cap(bucket);
        let waited = head.enqueued.checked_add(self.max_delay).is_some_and(|t| t <= now);
        (self.draining || full || waited || self.alone(head.group)).then_some(head.enqueued)
    }

    /// True when `group`'s items are all the batcher holds and every batch
    /// computing is its own: nothing else can join them, so waiting only
    /// adds latency (and a second worker may take its next bucket at once).
    fn alone(&self, group: u64) -> bool {
        group != 0
            && self.slots.iter().all(|s| !matches!(s, Slot::Busy(g) if *g != group))
            && self.queues.iter().flatten().all(|p| p.group == group)
    }

    fn dispatch_ready(&mut self, now: Instant) {
        while let Some(worker) = self.slots.iter().position(|s| matches!(s, Slot::Idle(_))) {
            let oldest_ready = (0..self.queues.len())
                .filter_map(|i| self.ready(i, now).map(|t| (t, i)))
                .min_by_key(|&(t, _)| t)
                .map(|(_, i)| i);
            let Some(oldest) = oldest_ready else { return };
            let (index, take) = self.alone_plan(oldest).unwrap_or_else(|| {
                let bucket = self.buckets.get(oldest).copied().unwrap_or(1);
                (oldest, self.queues.get(oldest).map_or(0, VecDeque::len).min(self.cap(bucket)))
            });
            let bucket = self.buckets.get(index).copied().unwrap_or(1);
            let Some(q) = self.queues.get_mut(index) else { return };
            let take = take.min(q.len());
            let batch: Vec<Pending<M>> = q.drain(..take).collect();
            self.shared.dequeue(batch.len(), batch.iter().map(|p| p.units).sum());
            self.start_batch(worker, bucket, batch, now);
        }
    }

    /// When one group holds the batcher alone (`ready` found `oldest`'s head
    /// in it), nothing can join its batches, so their order and sizes decide
    /// only when the whole group is done: the bucket with the most padded
    /// units goes first (longest first), and it takes only this worker's
    /// share of the group's padded units when other workers are idle. At one
    /// frame in flight the reference frame's 11 MDCNet instances of the
    /// largest bucket run as 6 + 5 on the two workers instead of 11 on one.
    /// Returns the bucket and how many of its items to take; `None` when the
    /// group is not alone.
    fn alone_plan(&self, oldest: usize) -> Option<(usize, usize)> {
        let group = self.queues.get(oldest)?.front()?.group;
        if !self.alone(group) {
            return None;
        }
        let units = |i: usize, q: &VecDeque<Pending<M>>| q.len() * self.buckets.get(i).copied().unwrap_or(1);
        let (index, q) = self.queues.iter().enumerate().max_by_key(|&(i, q)| (units(i, q), i))?;
        let bucket = self.buckets.get(index).copied().unwrap_or(1).max(1);
        let total: usize = self.queues.iter().enumerate().map(|(i, q)| units(i, q)).sum();
        let idle = self.slots.iter().filter(|s| matches!(s, Slot::Idle(_))).count().max(1);
        let share = total.div_ceil(idle).div_ceil(bucket);
        Some((index, share.clamp(1, q.len().max(1)).min(self.cap(bucket))))
    }

    /// How long a batch of `units` padded units may run before it counts as stalled.
    fn stall_after(&self, units: usize) -> Duration {
        self.batch_timeout.unwrap_or_else(|| {
            let predicted = self.shared.rate().time_for(units, 1).unwrap_or_default();
            predicted.mul_f64(STALL_FACTOR).max(STALL_FLOOR)
        })
    }

    fn start_batch(&mut self, worker: usize, bucket: usize, batch: Vec<Pending<M>>, now: Instant) {
        let Some(slot) = self.slots.get_mut(worker) else { return };
        let group = batch.first().map_or(0, |p| p.group);
        let group = if batch.iter().all(|p| p.group == group) { group } else { 0 };
        let Slot::Idle(mut model) = std::mem::replace(slot, Slot::Busy(group)) else { return };
        metrics::record_batch(self.name, batch.len());
        let name = self.name;
        let units = bucket.saturating_mul(batch.len());
        self.shared.running_units.fetch_add(units, Ordering::SeqCst);
        let stall_after = self.stall_after(units);
        let mut items = Vec::with_capacity(batch.len());
        let mut replies = Vec::with_capacity(batch.len());
        for p in batch {
            let queue = now.saturating_duration_since(p.enqueued);
            metrics::record_queue_wait(name, queue);
            replies.push((p.reply, queue));
            items.push(p.item);
        }
        let claim: SharedClaim<M::Output> = Arc::new(Mutex::new(Some(Claim { replies, units })));
        let (shared, thread_claim) = (self.shared.clone(), claim.clone());
        let mut handle = tokio::task::spawn_blocking(move || {
            let started = std::time::Instant::now();
            let result = catch_unwind(AssertUnwindSafe(|| {
                #[cfg(feature = "fault-injection")]
                super::fault::before_batch(name);
                model.run(&items, bucket)
            }));
            let compute = started.elapsed();
            let batch_size = items.len();
            // Off by default; `RUST_LOG=wysiwyd_core::infer::batcher=debug`
            // shows how a frame's batches fall on the workers and how full they are.
            tracing::debug!(
                model = name,
                worker,
                bucket,
                items = batch_size,
                largest = items.iter().map(M::cost).max().unwrap_or(0),
                real_units = items.iter().map(M::cost).sum::<usize>(),
                compute_us = compute.as_micros() as u64,
                "batch"
            );
            let next = if result.is_ok() { WorkerResult::Ready(model) } else { WorkerResult::Lost };
            // Too late: the watchdog has answered these items already.
            let Some(Claim { replies, units }) = take_claim(&thread_claim) else { return next };
            shared.running_units.fetch_sub(units, Ordering::SeqCst);
            if matches!(result, Ok(Ok(_))) {
                shared.observe(batch_size, units, compute);
            }
            let fail = |replies: Vec<(Reply<M::Output>, Duration)>, err: Error| {
                for (reply, _) in replies {
                    let _ = reply.send(Err(err.clone()));
                }
            };
            match result {
                Ok(Ok(outputs)) if outputs.len() == batch_size => {
                    for ((reply, queue), output) in replies.into_iter().zip(outputs) {
                        let _ = reply.send(Ok(Done { output, queue, compute, batch_size }));
                    }
                }
                Ok(Ok(outputs)) => {
                    let n = outputs.len();
                    fail(
                        replies,
                        Error::internal(format!("{name}: the model gave {n} outputs for {batch_size} items")),
                    );
                }
                Ok(Err(err)) => fail(replies, err),
                Err(_) => fail(replies, Error::internal(format!("{name}: the model worker panicked"))),
            }
            next
        });
        let shared = self.shared.clone();
        self.running.push(Box::pin(async move {
            // A JoinError means the task died without answering; the replies
            // were dropped with it, so its callers already saw an error.
            let Ok(done) = tokio::time::timeout(stall_after, &mut handle).await else {
                let Some(Claim { replies, units }) = take_claim(&claim) else {
                    // It finished as the watchdog fired: its answers are out.
                    return (worker, handle.await.unwrap_or(WorkerResult::Lost));
                };
                shared.running_units.fetch_sub(units, Ordering::SeqCst);
                metrics::record_refusal("MODEL_STALLED");
                let err = Error::unavailable(format!(
                    "{name}: the model stalled (a batch ran past {stall_after:?}); its worker is being replaced, \
                     send the frame again"
                ))
                .with_reason("MODEL_STALLED");
                for (reply, _) in replies {
                    let _ = reply.send(Err(err.clone()));
                }
                return (worker, WorkerResult::Stalled(handle));
            };
            (worker, done.unwrap_or(WorkerResult::Lost))
        }));
    }

    /// Recounts the live and rebuilding slots after a change.
    fn recount(&self) {
        let live = self.slots.iter().filter(|s| s.live()).count();
        let rebuilding = self.slots.iter().filter(|s| matches!(s, Slot::Rebuilding)).count();
        self.shared.live_workers.store(live, Ordering::SeqCst);
        self.shared.rebuilding.store(rebuilding, Ordering::SeqCst);
    }

    /// Builds a fresh instance for `worker` on a blocking thread.
    fn rebuild(&mut self, worker: usize) {
        if let Some(slot) = self.slots.get_mut(worker) {
            *slot = Slot::Rebuilding;
        }
        let make = self.make.clone();
        let name = self.name;
        let handle = tokio::task::spawn_blocking(move || match catch_unwind(AssertUnwindSafe(|| make(worker))) {
            Ok(Ok(model)) => WorkerResult::Ready(model),
            Ok(Err(err)) => {
                tracing::error!(model = name, worker, error = %err, "cannot rebuild the model worker");
                WorkerResult::Failed
            }
            Err(_) => WorkerResult::Failed,
        });
        self.running.push(Box::pin(async move { (worker, handle.await.unwrap_or(WorkerResult::Failed)) }));
    }

    fn worker_returned(&mut self, worker: usize, result: WorkerResult<M>) {
        let Some(slot) = self.slots.get_mut(worker) else { return };
        match result {
            WorkerResult::Ready(model) => *slot = Slot::Idle(model),
            WorkerResult::Lost => {
                tracing::error!(model = self.name, worker, "model worker panicked; building a fresh instance");
                self.rebuild(worker);
            }
            WorkerResult::Stalled(thread) => {
                let stuck = self.shared.stuck.fetch_add(1, Ordering::SeqCst) + 1;
                self.stuck.push(Box::pin(async move {
                    match thread.await {
                        Ok(WorkerResult::Ready(model)) => (worker, Some(model)),
                        _ => (worker, None),
                    }
                }));
                if stuck <= self.max_stuck {
                    tracing::error!(model = self.name, worker, stuck, "model batch stalled; building a fresh instance");
                    self.rebuild(worker);
                } else {
                    tracing::error!(
                        model = self.name,
                        worker,
                        stuck,
                        "model batch stalled and too many threads are stuck already; the worker stays down"
                    );
                    *slot = Slot::Stalled;
                }
            }
            WorkerResult::Failed => *slot = Slot::Dead,
        }
        self.recount();
    }

    /// A stalled batch's thread ended after all: its instance serves again
    /// if its slot got none.
    fn stuck_returned(&mut self, worker: usize, model: Option<M>) {
        self.shared.stuck.fetch_sub(1, Ordering::SeqCst);
        if let (Some(slot), Some(model)) = (self.slots.get_mut(worker), model) {
            if matches!(slot, Slot::Stalled) {
                tracing::warn!(model = self.name, worker, "a stalled model batch ended; the worker serves again");
                *slot = Slot::Idle(model);
            }
        }
        self.recount();
    }

    /// When something must happen without a message: an item's deadline, or
    /// (with a worker free) the moment a bucket's oldest item has waited enough.
    fn next_wake(&self, now: Instant) -> Instant {
        let far = now.checked_add(Duration::from_secs(3600)).unwrap_or(now);
        let worker_free = self.slots.iter().any(|s| matches!(s, Slot::Idle(_)));
        let mut wake = far;
        for q in &self.queues {
            if worker_free {
                if let Some(head) = q.front() {
                    wake = wake.min(head.enqueued.checked_add(self.max_delay).unwrap_or(far));
                }
            }
            for d in q.iter().filter_map(|p| p.deadline) {
                wake = wake.min(d);
            }
        }
        wake
    }
}

#[cfg(test)]
#[path = "batcher_tests.rs"]
mod tests;

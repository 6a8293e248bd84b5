//! A dynamic batcher, one per model: instances from many frames are queued,
//! grouped by size bucket and run together, because one padded batch costs
//! far less than the same instances run one by one.
//!
//! # Policy
//!
//! - An item goes to the smallest bucket `>= cost`; a cost above the largest
//!   bucket is refused before queueing. Only items of one bucket share a batch
//!   (so padding never exceeds one bucket step).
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
//! - `queue_capacity` bounds the items waiting (not those computing); a submit
//!   beyond it is answered RESOURCE_EXHAUSTED at once.
//! - Deadlines are checked before compute, never after: an item whose deadline
//!   passes while it waits is answered DEADLINE_EXCEEDED at that moment (the
//!   scheduler wakes for it) and never computed; one already expired at submit
//!   is refused at once. Once its batch starts, an item finishes.
//! - A caller that drops its `submit` future (client gone) closes its reply
//!   channel; the item is removed before compute.
//! - A model error fails only that batch. A panic in the model fails that
//!   batch, drops the instance and builds a fresh one with `make_worker`; if
//!   that fails the worker is gone, and with no worker left every waiting and
//!   later item is answered UNAVAILABLE, so no caller hangs.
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

use crate::config::BatchConfig;
use crate::error::{Error, Result};
use crate::metrics;
use futures::stream::{FuturesUnordered, StreamExt};
use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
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

type Reply<T> = oneshot::Sender<Result<Done<T>>>;
type MakeWorker<M> = Arc<dyn Fn(usize) -> Result<M> + Send + Sync>;

struct Pending<M: BatchModel> {
    item: M::Item,
    /// Index into the bucket list.
    bucket: usize,
    enqueued: Instant,
    deadline: Option<Instant>,
    reply: Reply<M::Output>,
}

enum Msg<M: BatchModel> {
    Item(Pending<M>),
    Shutdown(oneshot::Sender<()>),
}

/// State shared by the handle and the scheduler task.
struct Shared {
    /// Items waiting (submitted, not yet in a batch or answered).
    depth: AtomicUsize,
    closed: AtomicBool,
    alive_workers: AtomicUsize,
}

/// Handle to one model's batcher. Cheap to share behind an `Arc`; dropping
/// the last handle drains the queue and stops the scheduler.
pub struct Batcher<M: BatchModel> {
    name: &'static str,
    buckets: Vec<usize>,
    capacity: usize,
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
            closed: AtomicBool::new(false),
            alive_workers: AtomicUsize::new(cfg.workers),
        });
        let (tx, rx) = mpsc::unbounded_channel();
        let scheduler = Scheduler {
            name,
            max_batch_cost: cfg.max_batch_cost,
            max_delay: cfg.max_queue_delay,
            buckets: buckets.to_vec(),
            queues: buckets.iter().map(|_| VecDeque::new()).collect(),
            slots,
            running: FuturesUnordered::new(),
            make,
            shared: shared.clone(),
            draining: false,
            shutdown_waiters: Vec::new(),
        };
        runtime.spawn(scheduler.run(rx));
        Ok(Batcher { name, buckets: buckets.to_vec(), capacity: cfg.queue_capacity, tx, shared })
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
        self.buckets.iter().position(|&b| b >= cost).ok_or_else(|| {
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

    /// Workers still able to compute (readiness should require > 0).
    pub fn alive_workers(&self) -> usize {
        self.shared.alive_workers.load(Ordering::SeqCst)
    }

    /// Queues one item and waits for its output. `deadline` is the latest
    /// moment its batch may start. Dropping the returned future withdraws the
    /// item if its batch has not started.
    pub async fn submit(&self, item: M::Item, deadline: Option<std::time::Instant>) -> Result<Done<M::Output>> {
        if self.shared.closed.load(Ordering::SeqCst) {
            return Err(
                Error::unavailable(format!("{}: the batcher is shutting down", self.name)).with_reason("DRAINING")
            );
        }
        if self.alive_workers() == 0 {
            return Err(Error::unavailable(format!("{}: no model worker is left", self.name)));
        }
        let bucket = self.bucket_index(M::cost(&item))?;
        let now = Instant::now();
        let deadline = deadline.map(Instant::from_std);
        if deadline.is_some_and(|d| d <= now) {
            return Err(Error::deadline(format!("{}: the deadline passed before the instance was queued", self.name)));
        }
        let capacity = self.capacity;
        if self
            .shared
            .depth
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |d| (d < capacity).then_some(d + 1))
            .is_err()
        {
            return Err(Error::exhausted(format!("{}: queue full ({capacity} instances waiting)", self.name))
                .with_reason("QUEUE_FULL"));
        }
        let (reply, answer) = oneshot::channel();
        let pending = Pending { item, bucket, enqueued: now, deadline, reply };
        if self.tx.send(Msg::Item(pending)).is_err() {
            self.shared.depth.fetch_sub(1, Ordering::SeqCst);
            return Err(Error::unavailable(format!("{}: the batcher has stopped", self.name)));
        }
        answer.await.unwrap_or_else(|_| Err(Error::internal(format!("{}: the model worker stopped", self.name))))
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
    Busy,
    Dead,
}

/// What a worker's blocking task hands back.
enum WorkerResult<M> {
    /// The instance, ready for the next batch.
    Ready(M),
    /// The instance panicked and was dropped; build another.
    Lost,
    /// Building a replacement failed; the worker is gone.
    Failed,
}

type Running<M> = Pin<Box<dyn std::future::Future<Output = (usize, WorkerResult<M>)> + Send>>;

struct Scheduler<M: BatchModel> {
    name: &'static str,
    max_batch_cost: usize,
    max_delay: Duration,
    buckets: Vec<usize>,
    queues: Vec<VecDeque<Pending<M>>>,
    slots: Vec<Slot<M>>,
    running: FuturesUnordered<Running<M>>,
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
            if self.shared.alive_workers.load(Ordering::SeqCst) == 0 {
                self.fail_all(|name| Error::unavailable(format!("{name}: no model worker is left")));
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
                    Some(Msg::Item(p)) => match self.queues.get_mut(p.bucket) {
                        Some(q) => q.push_back(p),
                        None => self.answer(p, Error::internal("bucket vanished")),
                    },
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
                _ = tokio::time::sleep_until(wake) => {}
            }
        }
    }

    fn cap(&self, bucket: usize) -> usize {
        (self.max_batch_cost / bucket.max(1)).max(1)
    }

    fn answer(&self, p: Pending<M>, err: Error) {
        self.shared.depth.fetch_sub(1, Ordering::SeqCst);
        let _ = p.reply.send(Err(err));
    }

    /// Removes items whose caller left or whose deadline passed.
    fn purge(&mut self, now: Instant) {
        let name = self.name;
        let gone = |p: &Pending<M>| p.reply.is_closed() || p.deadline.is_some_and(|d| d <= now);
        let mut removed = 0;
        for q in &mut self.queues {
            if !q.iter().any(gone) {
                continue;
            }
            for p in std::mem::take(q) {
                if p.reply.is_closed() {
                    removed += 1;
                } else if gone(&p) {
                    removed += 1;
                    let _ = p.reply.send(Err(Error::deadline(format!("{name}: the deadline passed while queued"))));
                } else {
                    q.push_back(p);
                }
            }
        }
        self.shared.depth.fetch_sub(removed, Ordering::SeqCst);
    }

    fn fail_all(&mut self, err: impl Fn(&'static str) -> Error) {
        let mut removed = 0;
        for q in &mut self.queues {
            for p in q.drain(..) {
                removed += 1;
                let _ = p.reply.send(Err(err(self.name)));
            }
        }
        self.shared.depth.fetch_sub(removed, Ordering::SeqCst);
    }

    fn ready(&self, index: usize, now: Instant) -> Option<Instant> {
        let q = self.queues.get(index)?;
        let head = q.front()?;
        let bucket = self.buckets.get(index).copied().unwrap_or(1);
        let full = q.len() >= self.cap(bucket);
        let waited = head.enqueued.checked_add(self.max_delay).is_some_and(|t| t <= now);
        (self.draining || full || waited).then_some(head.enqueued)
    }

    fn dispatch_ready(&mut self, now: Instant) {
        while let Some(worker) = self.slots.iter().position(|s| matches!(s, Slot::Idle(_))) {
            let oldest_ready = (0..self.queues.len())
                .filter_map(|i| self.ready(i, now).map(|t| (t, i)))
                .min_by_key(|&(t, _)| t)
                .map(|(_, i)| i);
            let Some(index) = oldest_ready else { return };
            let bucket = self.buckets.get(index).copied().unwrap_or(1);
            let cap = self.cap(bucket);
            let Some(q) = self.queues.get_mut(index) else { return };
            let take = q.len().min(cap);
            let batch: Vec<Pending<M>> = q.drain(..take).collect();
            self.shared.depth.fetch_sub(batch.len(), Ordering::SeqCst);
            self.start_batch(worker, bucket, batch, now);
        }
    }

    fn start_batch(&mut self, worker: usize, bucket: usize, batch: Vec<Pending<M>>, now: Instant) {
        let Some(slot) = self.slots.get_mut(worker) else { return };
        let Slot::Idle(mut model) = std::mem::replace(slot, Slot::Busy) else { return };
        metrics::record_batch(self.name, batch.len());
        let name = self.name;
        let mut items = Vec::with_capacity(batch.len());
        let mut replies = Vec::with_capacity(batch.len());
        for p in batch {
            replies.push((p.reply, now.saturating_duration_since(p.enqueued)));
            items.push(p.item);
        }
        let handle = tokio::task::spawn_blocking(move || {
            let started = std::time::Instant::now();
            let result = catch_unwind(AssertUnwindSafe(|| model.run(&items, bucket)));
            let compute = started.elapsed();
            let batch_size = items.len();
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
                    WorkerResult::Ready(model)
                }
                Ok(Ok(outputs)) => {
                    let n = outputs.len();
                    fail(
                        replies,
                        Error::internal(format!("{name}: the model gave {n} outputs for {batch_size} items")),
                    );
                    WorkerResult::Ready(model)
                }
                Ok(Err(err)) => {
                    fail(replies, err);
                    WorkerResult::Ready(model)
                }
                Err(_) => {
                    fail(replies, Error::internal(format!("{name}: the model worker panicked")));
                    WorkerResult::Lost
                }
            }
        });
        self.running.push(Box::pin(async move {
            // A JoinError means the task died without answering; the replies
            // were dropped with it, so its callers already saw an error.
            (worker, handle.await.unwrap_or(WorkerResult::Lost))
        }));
    }

    fn worker_returned(&mut self, worker: usize, result: WorkerResult<M>) {
        let Some(slot) = self.slots.get_mut(worker) else { return };
        match result {
            WorkerResult::Ready(model) => *slot = Slot::Idle(model),
            WorkerResult::Lost => {
                tracing::error!(model = self.name, worker, "model worker panicked; building a fresh instance");
                let make = self.make.clone();
                let name = self.name;
                let handle =
                    tokio::task::spawn_blocking(move || match catch_unwind(AssertUnwindSafe(|| make(worker))) {
                        Ok(Ok(model)) => WorkerResult::Ready(model),
                        Ok(Err(err)) => {
                            tracing::error!(model = name, worker, error = %err, "cannot rebuild the model worker");
                            WorkerResult::Failed
                        }
                        Err(_) => WorkerResult::Failed,
                    });
                self.running.push(Box::pin(async move { (worker, handle.await.unwrap_or(WorkerResult::Failed)) }));
            }
            WorkerResult::Failed => {
                *slot = Slot::Dead;
                let alive = self.slots.iter().filter(|s| !matches!(s, Slot::Dead)).count();
                self.shared.alive_workers.store(alive, Ordering::SeqCst);
            }
        }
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

//! Batcher policy tests on tokio's paused clock with a fake model that
//! records every batch it is given.

use super::*;
use crate::error::ErrorKind;
use std::sync::Mutex;

#[derive(Clone, Copy, Debug)]
struct Item {
    id: u32,
    cost: usize,
}

/// One recorded batch: the bucket and the item ids, in order.
type Log = Arc<Mutex<Vec<(usize, Vec<u32>)>>>;

struct Fake {
    log: Log,
    /// A batch containing this id fails with an error.
    poison: Option<u32>,
    /// A batch containing this id panics.
    bomb: Option<u32>,
}

impl BatchModel for Fake {
    type Item = Item;
    type Output = u32;
    fn cost(item: &Item) -> usize {
        item.cost
    }
    fn run(&mut self, items: &[Item], bucket: usize) -> Result<Vec<u32>> {
        let ids: Vec<u32> = items.iter().map(|i| i.id).collect();
        self.log.lock().unwrap().push((bucket, ids.clone()));
        if self.bomb.is_some_and(|b| ids.contains(&b)) {
            panic!("fake model exploded");
        }
        if self.poison.is_some_and(|p| ids.contains(&p)) {
            return Err(Error::internal("fake model failed"));
        }
        Ok(ids.iter().map(|id| id * 10).collect())
    }
}

fn cfg(max_batch_cost: usize, delay_ms: u64, capacity: usize) -> BatchConfig {
    BatchConfig {
        max_batch_cost,
        max_queue_delay: Duration::from_millis(delay_ms),
        queue_capacity: capacity,
        workers: 1,
        intra_threads: 1,
        batch_timeout: None,
    }
}

fn fake(cfg: &BatchConfig, buckets: &[usize]) -> (Arc<Batcher<Fake>>, Log) {
    let log: Log = Arc::default();
    let l = log.clone();
    let b = Batcher::new("fake", cfg, buckets, move |_| Ok(Fake { log: l.clone(), poison: None, bomb: None })).unwrap();
    (Arc::new(b), log)
}

fn item(id: u32, cost: usize) -> Item {
    Item { id, cost }
}

fn batches(log: &Log) -> Vec<(usize, Vec<u32>)> {
    log.lock().unwrap().clone()
}

#[tokio::test(start_paused = true)]
async fn lone_item_waits_max_delay_then_runs() {
    let (b, log) = fake(&cfg(8192, 2, 16), &[128]);
    let t0 = Instant::now();
    let task = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(7, 10), None).await }
    });
    tokio::time::sleep(Duration::from_micros(1900)).await;
    assert!(batches(&log).is_empty(), "ran before max_queue_delay");
    let done = task.await.unwrap().unwrap();
    assert_eq!(done.output, 70);
    assert_eq!(done.batch_size, 1);
    assert_eq!(done.queue, Duration::from_millis(2));
    assert!(t0.elapsed() >= Duration::from_millis(2) && t0.elapsed() < Duration::from_millis(3));
    assert_eq!(batches(&log), vec![(128, vec![7])]);
}

#[tokio::test(start_paused = true)]
async fn max_cost_splits_batches_and_a_full_batch_goes_at_once() {
    // cap = 256 / 128 = 2 items per batch.
    let (b, log) = fake(&cfg(256, 5, 16), &[128]);
    let dones = futures::future::join_all((0..5).map(|id| b.submit(item(id, 100), None))).await;
    let dones: Vec<_> = dones.into_iter().map(|d| d.unwrap()).collect();
    assert_eq!(batches(&log), vec![(128, vec![0, 1]), (128, vec![2, 3]), (128, vec![4])]);
    // Full batches did not wait for the delay; the leftover did.
    assert_eq!(dones[0].queue, Duration::ZERO);
    assert_eq!(dones[3].queue, Duration::ZERO);
    assert_eq!(dones[4].queue, Duration::from_millis(5));
    assert_eq!(dones.iter().map(|d| d.batch_size).collect::<Vec<_>>(), vec![2, 2, 2, 2, 1]);
}

#[tokio::test(start_paused = true)]
async fn buckets_do_not_share_a_batch() {
    let (b, log) = fake(&cfg(8192, 2, 16), &[64, 128, 256]);
    let costs = [50, 100, 60, 120, 64, 0];
    let dones =
        futures::future::join_all(costs.iter().enumerate().map(|(i, &c)| b.submit(item(i as u32, c), None))).await;
    assert!(dones.iter().all(|d| d.is_ok()));
    let mut got = batches(&log);
    got.sort();
    assert_eq!(got, vec![(64, vec![0, 2, 4, 5]), (128, vec![1, 3])]);
    let err = b.submit(item(9, 257), None).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::InvalidArgument);
    assert!(err.message.contains("257"), "{err}");
}

#[tokio::test(start_paused = true)]
async fn full_queue_is_refused_at_once() {
    let (b, log) = fake(&cfg(8192, 10, 2), &[128]);
    let waiting: Vec<_> = (0..2)
        .map(|id| {
            let b = b.clone();
            tokio::spawn(async move { b.submit(item(id, 10), None).await })
        })
        .collect();
    while b.queue_depth() < 2 {
        tokio::task::yield_now().await;
    }
    let t = Instant::now();
    let err = b.submit(item(99, 10), None).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::ResourceExhausted);
    assert_eq!(t.elapsed(), Duration::ZERO);
    for w in waiting {
        w.await.unwrap().unwrap();
    }
    assert_eq!(batches(&log), vec![(128, vec![0, 1])]);
    assert_eq!(b.queue_depth(), 0);
    // Room again once the queue drained.
    b.submit(item(3, 10), None).await.unwrap();
}

#[tokio::test(start_paused = true)]
async fn expired_deadlines_are_answered_without_compute() {
    let (b, log) = fake(&cfg(8192, 2, 16), &[128]);
    let now = Instant::now().into_std();
    // Already past at submit.
    let err = b.submit(item(1, 10), Some(now)).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::DeadlineExceeded);
    // Passes while waiting for company: answered at the deadline, not later.
    let t = Instant::now();
    let err = b.submit(item(2, 10), Some(now + Duration::from_millis(1))).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::DeadlineExceeded);
    assert_eq!(t.elapsed(), Duration::from_millis(1));
    // An item with time to spare in the same bucket still runs, alone.
    let ok = b.submit(item(3, 10), Some(Instant::now().into_std() + Duration::from_secs(1))).await.unwrap();
    assert_eq!(ok.output, 30);
    assert_eq!(batches(&log), vec![(128, vec![3])]);
    assert_eq!(b.queue_depth(), 0);
}

/// Blocks in `run` until the test opens the gate (once per batch).
struct Gated(Log, std::sync::mpsc::Receiver<()>);

impl BatchModel for Gated {
    type Item = Item;
    type Output = u32;
    fn cost(item: &Item) -> usize {
        item.cost
    }
    fn run(&mut self, items: &[Item], bucket: usize) -> Result<Vec<u32>> {
        self.0.lock().unwrap().push((bucket, items.iter().map(|i| i.id).collect()));
        let _ = self.1.recv();
        Ok(items.iter().map(|i| i.id).collect())
    }
}

/// A one-worker batcher over [`Gated`], and the gate.
fn gated(cfg: &BatchConfig, buckets: &[usize]) -> (Arc<Batcher<Gated>>, Log, std::sync::mpsc::Sender<()>) {
    let log: Log = Arc::default();
    let (gate, gate_rx) = std::sync::mpsc::channel();
    let slot = Mutex::new(Some(gate_rx));
    let l = log.clone();
    let b = Batcher::new("gated", cfg, buckets, move |_| {
        let rx = slot.lock().unwrap().take().ok_or_else(|| Error::internal("one worker only"))?;
        Ok(Gated(l.clone(), rx))
    })
    .unwrap();
    (Arc::new(b), log, gate)
}

#[tokio::test(start_paused = true)]
async fn deadline_passing_behind_a_busy_worker_is_not_computed() {
    let (b, log, gate) = gated(&cfg(128, 2, 16), &[128]);
    // cap 1: item 0 starts at once and holds the only worker.
    let first = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(0, 100), None).await }
    });
    while batches(&log).is_empty() {
        tokio::task::yield_now().await;
    }
    let second = tokio::spawn({
        let b = b.clone();
        let deadline = Instant::now().into_std() + Duration::from_micros(500);
        async move { b.submit(item(1, 100), Some(deadline)).await }
    });
    // The clock does not run by itself while a blocking task computes.
    tokio::time::advance(Duration::from_millis(1)).await;
    let second = second.await.unwrap();
    assert_eq!(second.unwrap_err().kind, ErrorKind::DeadlineExceeded);
    gate.send(()).unwrap();
    assert!(first.await.unwrap().is_ok());
    assert_eq!(batches(&log), vec![(128, vec![0])]);
}

#[tokio::test(start_paused = true)]
async fn dropped_caller_is_not_computed() {
    let (b, log) = fake(&cfg(8192, 2, 16), &[128]);
    // The caller gives up after 1 ms (its future is dropped), before the batch forms at 2 ms.
    let gone = tokio::time::timeout(Duration::from_millis(1), b.submit(item(1, 10), None)).await;
    assert!(gone.is_err());
    let stays = b.submit(item(2, 10), None).await.unwrap();
    assert_eq!(stays.batch_size, 1);
    assert_eq!(batches(&log), vec![(128, vec![2])]);
    assert_eq!(b.queue_depth(), 0);
}

#[tokio::test(start_paused = true)]
async fn instances_of_many_frames_share_batches() {
    let (b, log) = fake(&cfg(8192, 2, 1024), &[128, 256]);
    // 8 frames arrive within the queue delay, 3 instances each.
    let frames: Vec<_> = (0..8u32)
        .map(|f| {
            let b = b.clone();
            tokio::spawn(async move {
                tokio::time::sleep(Duration::from_micros(100 * u64::from(f))).await;
                let subs = (0..3).map(|k| b.submit(item(f * 10 + k, 100), None));
                futures::future::join_all(subs).await
            })
        })
        .collect();
    for f in frames {
        for done in f.await.unwrap() {
            assert_eq!(done.unwrap().batch_size, 24);
        }
    }
    let got = batches(&log);
    assert_eq!(got.len(), 1, "{got:?}");
    assert_eq!(got[0].1.len(), 24);
}

#[tokio::test(start_paused = true)]
async fn a_model_error_fails_only_its_batch() {
    let log: Log = Arc::default();
    let l = log.clone();
    let b = Batcher::new("fake", &cfg(8192, 2, 16), &[64, 128], move |_| {
        Ok(Fake { log: l.clone(), poison: Some(1), bomb: None })
    })
    .unwrap();
    let (bad, bad2, good) =
        tokio::join!(b.submit(item(1, 10), None), b.submit(item(2, 20), None), b.submit(item(3, 100), None));
    assert_eq!(bad.unwrap_err().message, "fake model failed");
    assert_eq!(bad2.unwrap_err().message, "fake model failed");
    assert_eq!(good.unwrap().output, 30);
    // The worker survives its error.
    assert_eq!(b.submit(item(4, 10), None).await.unwrap().output, 40);
}

#[tokio::test(start_paused = true)]
async fn a_panicking_worker_fails_its_batch_and_is_rebuilt() {
    let log: Log = Arc::default();
    let builds = Arc::new(AtomicUsize::new(0));
    let (l, n) = (log.clone(), builds.clone());
    let b = Batcher::new("fake", &cfg(8192, 2, 16), &[128], move |_| {
        n.fetch_add(1, Ordering::SeqCst);
        Ok(Fake { log: l.clone(), poison: None, bomb: Some(1) })
    })
    .unwrap();
    let err = b.submit(item(1, 10), None).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::Internal);
    assert_eq!(b.submit(item(2, 10), None).await.unwrap().output, 20);
    assert_eq!(builds.load(Ordering::SeqCst), 2);
    assert_eq!(b.alive_workers(), 1);
}

#[tokio::test(start_paused = true)]
async fn a_dead_worker_does_not_hang_callers() {
    let log: Log = Arc::default();
    let builds = Arc::new(AtomicUsize::new(0));
    let (l, n) = (log.clone(), builds.clone());
    let b = Arc::new(
        Batcher::new("fake", &cfg(8192, 2, 16), &[64, 128], move |_| {
            if n.fetch_add(1, Ordering::SeqCst) > 0 {
                return Err(Error::internal("cannot rebuild"));
            }
            Ok(Fake { log: l.clone(), poison: None, bomb: Some(1) })
        })
        .unwrap(),
    );
    // Item 1 blows the only worker up; item 2, waiting in another bucket
    // behind it, must be answered too.
    let (first, second) = tokio::join!(b.submit(item(1, 10), None), b.submit(item(2, 100), None));
    assert_eq!(first.unwrap_err().kind, ErrorKind::Internal);
    assert_eq!(second.unwrap_err().kind, ErrorKind::Unavailable);
    assert_eq!(b.alive_workers(), 0);
    assert_eq!(b.submit(item(3, 10), None).await.unwrap_err().kind, ErrorKind::Unavailable);
}

#[tokio::test(start_paused = true)]
async fn shutdown_drains_then_refuses() {
    let (b, log) = fake(&cfg(8192, 50, 16), &[128]);
    let waiting: Vec<_> = (0..3)
        .map(|id| {
            let b = b.clone();
            tokio::spawn(async move { b.submit(item(id, 10), None).await })
        })
        .collect();
    while b.queue_depth() < 3 {
        tokio::task::yield_now().await;
    }
    let t = Instant::now();
    b.shutdown().await;
    // Drained at once, without waiting out the 50 ms delay.
    assert!(t.elapsed() < Duration::from_millis(50));
    for w in waiting {
        assert_eq!(w.await.unwrap().unwrap().batch_size, 3);
    }
    assert_eq!(batches(&log), vec![(128, vec![0, 1, 2])]);
    assert_eq!(b.submit(item(5, 10), None).await.unwrap_err().kind, ErrorKind::Unavailable);
}

#[tokio::test]
async fn bad_configuration_is_an_error() {
    let mk = |_| Ok(Fake { log: Arc::default(), poison: None, bomb: None });
    assert!(Batcher::new("fake", &cfg(8192, 2, 16), &[], mk).is_err());
    assert!(Batcher::new("fake", &cfg(8192, 2, 16), &[128, 64], mk).is_err());
    let mut c = cfg(8192, 2, 16);
    c.workers = 0;
    assert!(Batcher::new("fake", &c, &[128], mk).is_err());
}

#[test]
fn starting_outside_a_runtime_is_an_error_not_a_panic() {
    let mk = |_| Ok(Fake { log: Arc::default(), poison: None, bomb: None });
    assert!(Batcher::new("fake", &cfg(8192, 2, 16), &[128], mk).is_err());
}

#[tokio::test(start_paused = true)]
async fn an_unbounded_delay_does_not_overflow() {
    let mut c = cfg(256, 0, 16);
    c.max_queue_delay = Duration::MAX;
    let (b, log) = fake(&c, &[128]);
    // A full batch (cap 2) still goes at once.
    let (x, y) = tokio::join!(b.submit(item(1, 100), None), b.submit(item(2, 100), None));
    assert_eq!((x.unwrap().queue, y.unwrap().queue), (Duration::ZERO, Duration::ZERO));
    // A lone item would wait forever; shutdown drains it.
    let waiting = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(3, 100), None).await }
    });
    while b.queue_depth() < 1 {
        tokio::task::yield_now().await;
    }
    b.shutdown().await;
    assert!(waiting.await.unwrap().is_ok());
    assert_eq!(batches(&log), vec![(128, vec![1, 2]), (128, vec![3])]);
}

fn close(a: Duration, b: Duration) -> bool {
    a.abs_diff(b) < Duration::from_micros(1)
}

#[tokio::test(start_paused = true)]
async fn predictions_count_the_backlog_at_the_measured_rate() {
    // cap 1: every item is its own batch; the first holds the only worker.
    let (b, log, gate) = gated(&cfg(128, 2, 16), &[64, 128]);
    assert_eq!(b.predict(128), None, "nothing measured yet");
    // Warm-up: 8 items of bucket 128 in 10 ms = 102,400 units/s, 128 units an item.
    b.seed(&[WarmUpRun { bucket: 128, batch_size: 8, elapsed: Duration::from_millis(10) }]);
    assert_eq!(b.item_units(), Some(128.0));
    let rate = 102_400.0;
    let delay = Duration::from_millis(2);
    assert!(close(b.predict(0).unwrap(), delay));
    assert!(close(b.predict(1024).unwrap(), Duration::from_millis(10) + delay));

    let tasks: Vec<_> = [(0, 100), (1, 100), (2, 50), (3, 120)]
        .into_iter()
        .map(|(id, cost)| {
            let b = b.clone();
            tokio::spawn(async move { b.submit(item(id, cost), None).await })
        })
        .collect();
    while batches(&log).is_empty() || b.queue_depth() < 3 {
        tokio::task::yield_now().await;
    }
    // Computing: 128 (item 0); waiting: 128 + 64 + 128, padded to their buckets.
    assert_eq!(b.backlog_units(), 448);
    let want = Duration::from_secs_f64((448.0 + 256.0) / rate) + delay;
    assert!(close(b.predict(256).unwrap(), want), "{:?} vs {want:?}", b.predict(256));
    // The clock moving does not change the work ahead: only batches finishing do.
    tokio::time::advance(Duration::from_millis(50)).await;
    assert_eq!(b.backlog_units(), 448);

    for _ in 0..4 {
        gate.send(()).unwrap();
    }
    for t in tasks {
        t.await.unwrap().unwrap();
    }
    assert_eq!(b.backlog_units(), 0);
    assert!(close(b.predict(0).unwrap(), delay));
    // Four real batches moved the averages (one item each: 128, 128, 64, 128 units).
    let per_item = b.item_units().unwrap();
    assert!(per_item < 128.0 && per_item > 64.0, "{per_item}");
}

#[tokio::test(start_paused = true)]
async fn an_average_batch_counts_only_while_other_work_is_there() {
    // cap 1: a lone item is a full batch and starts at once.
    let (b, log, gate) = gated(&cfg(128, 2, 16), &[128]);
    assert_eq!(b.batch_time_for(1), Duration::ZERO, "nothing measured yet");
    // A burst's batch: 16 items of 128 in 16 ms = 128,000 units/s.
    b.seed(&[WarmUpRun { bucket: 128, batch_size: 16, elapsed: Duration::from_millis(16) }]);
    // Idle: one item's own batch (128 units), not the 16 ms average.
    assert!(close(b.batch_time_for(1), Duration::from_millis(1)), "{:?}", b.batch_time_for(1));
    let busy = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(0, 100), None).await }
    });
    while batches(&log).is_empty() {
        tokio::task::yield_now().await;
    }
    // Another frame's item is computing: the next batch may be a full one.
    assert!(close(b.batch_time_for(1), Duration::from_millis(16)), "{:?}", b.batch_time_for(1));
    gate.send(()).unwrap();
    busy.await.unwrap().unwrap();
    assert_eq!(b.backlog_units(), 0);
    assert!(b.batch_time_for(1) < Duration::from_millis(16), "idle again: {:?}", b.batch_time_for(1));
}

#[tokio::test(start_paused = true)]
async fn withdrawn_and_expired_items_leave_the_backlog() {
    let (b, log, gate) = gated(&cfg(128, 2, 16), &[128]);
    b.seed(&[WarmUpRun { bucket: 128, batch_size: 1, elapsed: Duration::from_millis(1) }]);
    let first = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(0, 100), None).await }
    });
    while batches(&log).is_empty() {
        tokio::task::yield_now().await;
    }
    let expiring = tokio::spawn({
        let b = b.clone();
        let deadline = Instant::now().into_std() + Duration::from_millis(5);
        async move { b.submit(item(1, 100), Some(deadline)).await }
    });
    let withdrawn = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(2, 100), None).await }
    });
    while b.queue_depth() < 2 {
        tokio::task::yield_now().await;
    }
    assert_eq!(b.backlog_units(), 384);
    withdrawn.abort();
    tokio::time::advance(Duration::from_millis(10)).await;
    assert_eq!(expiring.await.unwrap().unwrap_err().kind, ErrorKind::DeadlineExceeded);
    while b.queue_depth() > 0 {
        tokio::task::yield_now().await;
    }
    // Only the batch computing is left.
    assert_eq!(b.backlog_units(), 128);
    gate.send(()).unwrap();
    first.await.unwrap().unwrap();
    assert_eq!(b.backlog_units(), 0);
}

#[tokio::test(start_paused = true)]
async fn a_full_queue_says_why_and_when_to_retry() {
    let (b, log, gate) = gated(&cfg(128, 2, 1), &[128]);
    b.seed(&[WarmUpRun { bucket: 128, batch_size: 1, elapsed: Duration::from_millis(4) }]);
    let running = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(0, 100), None).await }
    });
    while batches(&log).is_empty() {
        tokio::task::yield_now().await;
    }
    let waiting = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(1, 100), None).await }
    });
    while b.queue_depth() < 1 {
        tokio::task::yield_now().await;
    }
    let err = b.submit(item(2, 100), None).await.unwrap_err();
    assert_eq!((err.kind, err.reason()), (ErrorKind::ResourceExhausted, "QUEUE_FULL"));
    // Two items of 4 ms ahead, plus the batching delay.
    assert!(close(err.retry_after.unwrap(), Duration::from_millis(10)), "{:?}", err.retry_after);
    gate.send(()).unwrap();
    gate.send(()).unwrap();
    running.await.unwrap().unwrap();
    waiting.await.unwrap().unwrap();
}

#[tokio::test(start_paused = true)]
async fn a_group_on_an_idle_batcher_does_not_wait_for_company() {
    let (b, log) = fake(&cfg(8192, 2, 16), &[64, 128]);
    let t0 = Instant::now();
    let dones = b.submit_group(vec![item(1, 50), item(2, 100), item(3, 60)], None).await.unwrap();
    assert!(t0.elapsed() < Duration::from_millis(2), "waited {:?}", t0.elapsed());
    assert_eq!(dones.iter().map(|d| d.output).collect::<Vec<_>>(), vec![10, 20, 30]);
    // Still one batch per bucket, the group's items of a bucket together;
    // with one worker the bucket with the most padded units goes first
    // (a tie, 2 x 64 against 1 x 128: the larger bucket).
    assert_eq!(batches(&log), vec![(128, vec![2]), (64, vec![1, 3])]);
    assert_eq!(b.queue_depth(), 0);
}

fn two_workers(max_batch_cost: usize) -> BatchConfig {
    BatchConfig { workers: 2, ..cfg(max_batch_cost, 2, 64) }
}

#[tokio::test(start_paused = true)]
async fn a_lone_group_is_split_over_idle_workers() {
    let (b, log) = fake(&two_workers(1 << 20), &[256]);
    let t0 = Instant::now();
    let dones = b.submit_group((0..13).map(|id| item(id, 200)).collect(), None).await.unwrap();
    assert!(t0.elapsed() < Duration::from_millis(2), "waited {:?}", t0.elapsed());
    assert_eq!(dones.iter().map(|d| d.output).collect::<Vec<_>>(), (0..13).map(|id| id * 10).collect::<Vec<_>>());
    // Two batches, one per worker, the first 7 items and the last 6.
    assert_eq!(dones.iter().map(|d| d.batch_size).collect::<Vec<_>>(), [[7; 7].as_slice(), &[6; 6]].concat());
    let mut got = batches(&log);
    got.sort();
    assert_eq!(got, vec![(256, (0..7).collect()), (256, (7..13).collect())]);
}

/// A frame-like group: 8 items of bucket 128, 3 of 512, 2 of 1024.
fn uneven_group() -> Vec<Item> {
    let mut items: Vec<Item> = (0..8).map(|id| item(id, 100)).collect();
    items.extend((8..11).map(|id| item(id, 400)));
    items.extend((11..13).map(|id| item(id, 900)));
    items
}

#[tokio::test(start_paused = true)]
async fn a_lone_group_shares_its_padded_units_over_idle_workers() {
    // The reference frame's MDCNet group: 11 x 256 and 2 x 128 vertices.
    let (b, log) = fake(&two_workers(1 << 20), &[64, 128, 256]);
    let mut items: Vec<Item> = (0..11).map(|id| item(id, 200)).collect();
    items.extend([item(11, 100), item(12, 90)]);
    assert_eq!(b.submit_group(items, None).await.unwrap().len(), 13);
    let mut got = batches(&log);
    got.sort();
    // Half of the 3,072 units (6 x 256) on one worker, 5 x 256 on the
    // other, then the small bucket on whichever is free first.
    assert_eq!(got, vec![(128, vec![11, 12]), (256, (0..6).collect()), (256, (6..11).collect())]);
}

#[tokio::test(start_paused = true)]
async fn a_lone_group_runs_its_largest_bucket_first() {
    let (b, log) = fake(&cfg(1 << 20, 2, 64), &[128, 512, 1024]);
    assert_eq!(b.submit_group(uneven_group(), None).await.unwrap().len(), 13);
    // 2 x 1024, then 3 x 512, then 8 x 128 padded units.
    assert_eq!(batches(&log), vec![(1024, vec![11, 12]), (512, vec![8, 9, 10]), (128, (0..8).collect())]);
}

#[tokio::test(start_paused = true)]
async fn a_lone_group_is_not_split_when_its_buckets_balance() {
    // 2,048 + 1,536 + 1,024 units on two workers: each bucket is one batch.
    let (b, log) = fake(&two_workers(1 << 20), &[128, 512, 1024]);
    assert_eq!(b.submit_group(uneven_group(), None).await.unwrap().len(), 13);
    let mut got = batches(&log);
    got.sort();
    assert_eq!(got, vec![(128, (0..8).collect()), (512, vec![8, 9, 10]), (1024, vec![11, 12])]);
}

#[tokio::test(start_paused = true)]
async fn a_group_that_meets_other_work_is_not_split() {
    let (b, log) = fake(&two_workers(1 << 20), &[128]);
    let lone = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(9, 10), None).await }
    });
    while b.queue_depth() < 1 {
        tokio::task::yield_now().await;
    }
    let dones = b.submit_group((1..5).map(|id| item(id, 10)).collect(), None).await.unwrap();
    assert_eq!(lone.await.unwrap().unwrap().batch_size, 5);
    assert!(dones.iter().all(|d| d.batch_size == 5));
    assert_eq!(batches(&log), vec![(128, vec![9, 1, 2, 3, 4])]);
}

#[tokio::test(start_paused = true)]
async fn a_group_that_meets_other_work_waits_and_shares_batches() {
    let (b, log) = fake(&cfg(8192, 2, 16), &[128]);
    let lone = tokio::spawn({
        let b = b.clone();
        async move { b.submit(item(9, 10), None).await }
    });
    while b.queue_depth() < 1 {
        tokio::task::yield_now().await;
    }
    let t0 = Instant::now();
    let dones = b.submit_group(vec![item(1, 10), item(2, 20)], None).await.unwrap();
    assert_eq!(lone.await.unwrap().unwrap().batch_size, 3);
    assert!(t0.elapsed() >= Duration::from_millis(1), "the group did not wait: {:?}", t0.elapsed());
    assert_eq!(dones.iter().map(|d| d.batch_size).collect::<Vec<_>>(), vec![3, 3]);
    assert_eq!(batches(&log), vec![(128, vec![9, 1, 2])]);
}

#[tokio::test(start_paused = true)]
async fn a_group_is_queued_whole_or_refused_whole() {
    let (b, log) = fake(&cfg(8192, 2, 2), &[128]);
    let err = b.submit_group(vec![item(1, 10), item(2, 10), item(3, 10)], None).await.unwrap_err();
    assert_eq!((err.kind, err.reason()), (ErrorKind::ResourceExhausted, "QUEUE_FULL"));
    assert_eq!(b.queue_depth(), 0);
    assert!(batches(&log).is_empty());
    assert!(b.submit_group(Vec::new(), None).await.unwrap().is_empty());
    assert_eq!(b.submit_group(vec![item(4, 10), item(5, 10)], None).await.unwrap().len(), 2);
}

/// A gate threads can wait on until the test opens it (for good).
#[derive(Clone, Default)]
struct Gate(Arc<(Mutex<bool>, std::sync::Condvar)>);

impl Gate {
    fn wait(&self) {
        let (open, cv) = &*self.0;
        let mut o = open.lock().unwrap();
        while !*o {
            o = cv.wait(o).unwrap();
        }
    }
    fn open(&self) {
        let (open, cv) = &*self.0;
        *open.lock().unwrap() = true;
        cv.notify_all();
    }
}

/// A batch holding an id of `hangs` blocks until `gate` opens (a stuck
/// ONNX Runtime call, as the batcher sees it); others run at once.
struct Hanging {
    log: Log,
    hangs: Vec<u32>,
    gate: Gate,
}

impl BatchModel for Hanging {
    type Item = Item;
    type Output = u32;
    fn cost(item: &Item) -> usize {
        item.cost
    }
    fn run(&mut self, items: &[Item], bucket: usize) -> Result<Vec<u32>> {
        let ids: Vec<u32> = items.iter().map(|i| i.id).collect();
        self.log.lock().unwrap().push((bucket, ids.clone()));
        if ids.iter().any(|id| self.hangs.contains(id)) {
            self.gate.wait();
        }
        Ok(ids.iter().map(|id| id * 10).collect())
    }
}

fn with_timeout(ms: u64) -> BatchConfig {
    BatchConfig { batch_timeout: Some(Duration::from_millis(ms)), ..cfg(8192, 2, 16) }
}

/// One item as a group of one, so it is batched at once on an idle batcher:
/// these tests cannot let the paused clock run by itself, since a stuck
/// blocking thread keeps tokio from auto-advancing it.
async fn one<M: BatchModel<Item = Item>>(b: &Batcher<M>, id: u32) -> Result<M::Output> {
    b.submit_group(vec![item(id, 10)], None).await.map(|mut d| d.remove(0).output)
}

/// Yields until `cond` holds (blocking threads finishing, the scheduler seeing it).
async fn until(mut cond: impl FnMut() -> bool) {
    while !cond() {
        tokio::task::yield_now().await;
    }
}

#[tokio::test(start_paused = true)]
async fn a_hanging_batch_is_answered_unavailable_and_its_worker_replaced() {
    let (log, gate, builds) = (Log::default(), Gate::default(), Arc::new(AtomicUsize::new(0)));
    // The rebuild itself waits for `rebuild` to open, so the test sees the slot down.
    let rebuild = Gate::default();
    let (l, g, n, r) = (log.clone(), gate.clone(), builds.clone(), rebuild.clone());
    let b = Arc::new(
        Batcher::new("fake", &with_timeout(100), &[128], move |_| {
            if n.fetch_add(1, Ordering::SeqCst) > 0 {
                r.wait();
            }
            Ok(Hanging { log: l.clone(), hangs: vec![1], gate: g.clone() })
        })
        .unwrap(),
    );
    let stuck = tokio::spawn({
        let b = b.clone();
        async move { one(&b, 1).await }
    });
    until(|| !batches(&log).is_empty()).await;
    // Not before the watchdog's time...
    tokio::time::advance(Duration::from_millis(99)).await;
    assert!(!stuck.is_finished());
    // ... and at it: UNAVAILABLE, MODEL_STALLED, though the thread is still stuck.
    tokio::time::advance(Duration::from_millis(1)).await;
    let err = stuck.await.unwrap().unwrap_err();
    assert_eq!((err.kind, err.reason()), (ErrorKind::Unavailable, "MODEL_STALLED"), "{err}");
    until(|| b.worker_counts().rebuilding == 1).await;
    assert_eq!(b.worker_counts(), WorkerCounts { live: 0, rebuilding: 1, stuck: 1 });
    assert_eq!(b.alive_workers(), 0, "a slot being rebuilt is not live (readiness false)");
    // An item sent during the rebuild waits for the fresh instance.
    let waiting = tokio::spawn({
        let b = b.clone();
        async move { one(&b, 2).await }
    });
    until(|| b.queue_depth() == 1).await;
    rebuild.open();
    assert_eq!(waiting.await.unwrap().unwrap(), 20);
    assert_eq!(b.worker_counts(), WorkerCounts { live: 1, rebuilding: 0, stuck: 1 });
    // The stuck thread ends after all: counted out, its late result dropped.
    gate.open();
    until(|| b.worker_counts().stuck == 0).await;
    assert_eq!(builds.load(Ordering::SeqCst), 2);
    assert_eq!(one(&b, 3).await.unwrap(), 30);
}

#[tokio::test(start_paused = true)]
async fn stuck_threads_are_capped_and_a_returning_one_serves_again() {
    let (log, gate, builds) = (Log::default(), Gate::default(), Arc::new(AtomicUsize::new(0)));
    let (l, g, n) = (log.clone(), gate.clone(), builds.clone());
    // One worker: at most one stuck thread before the slot stays down.
    let b = Arc::new(
        Batcher::new("fake", &with_timeout(50), &[128], move |_| {
            n.fetch_add(1, Ordering::SeqCst);
            Ok(Hanging { log: l.clone(), hangs: vec![1, 2], gate: g.clone() })
        })
        .unwrap(),
    );
    for id in [1, 2] {
        let hung = tokio::spawn({
            let b = b.clone();
            async move { one(&b, id).await }
        });
        until(|| batches(&log).len() == id as usize).await;
        tokio::time::advance(Duration::from_millis(50)).await;
        assert_eq!(hung.await.unwrap().unwrap_err().reason(), "MODEL_STALLED");
        until(|| b.worker_counts().stuck == id as usize).await;
        until(|| b.worker_counts().rebuilding == 0).await;
    }
    // The first stall got a fresh instance, the second did not.
    assert_eq!(builds.load(Ordering::SeqCst), 2);
    assert_eq!(b.worker_counts(), WorkerCounts { live: 0, rebuilding: 0, stuck: 2 });
    let err = one(&b, 3).await.unwrap_err();
    assert_eq!(err.kind, ErrorKind::Unavailable, "no worker live or coming: refused at once, {err}");
    // The stuck threads come back: the down slot serves again with its old instance.
    gate.open();
    until(|| b.worker_counts().stuck == 0).await;
    assert_eq!(b.alive_workers(), 1);
    assert_eq!(one(&b, 4).await.unwrap(), 40);
    assert_eq!(builds.load(Ordering::SeqCst), 2);
}

#[tokio::test(start_paused = true)]
async fn the_automatic_watchdog_waits_a_multiple_of_the_predicted_time() {
    let (log, gate) = (Log::default(), Gate::default());
    let (l, g) = (log.clone(), gate.clone());
    let b = Arc::new(
        Batcher::new("fake", &cfg(8192, 2, 16), &[128], move |_| {
            Ok(Hanging { log: l.clone(), hangs: vec![1], gate: g.clone() })
        })
        .unwrap(),
    );
    // 1 ms per 128-unit item: 50 x 1 ms is below the floor, so the floor holds.
    b.seed(&[WarmUpRun { bucket: 128, batch_size: 1, elapsed: Duration::from_millis(1) }]);
    let hung = tokio::spawn({
        let b = b.clone();
        async move { one(&b, 1).await }
    });
    until(|| !batches(&log).is_empty()).await;
    tokio::time::advance(STALL_FLOOR - Duration::from_millis(1)).await;
    assert!(!hung.is_finished(), "stalled before the floor");
    tokio::time::advance(Duration::from_millis(1)).await;
    assert_eq!(hung.await.unwrap().unwrap_err().reason(), "MODEL_STALLED");
    gate.open();
}

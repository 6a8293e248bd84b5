//! Where the CPU stages run: a rayon pool of their own, awaited from async
//! code, so frustum, split, mesh, fill and unproject never occupy a tokio
//! worker (a 7 ms stage there delays every other connection's reads and
//! writes on that worker) and an instance loop can use every core.
//!
//! A stage is handed to the pool with what it works on moved in, and that
//! comes back with the result (`FrameWork` owns its frame for this), so
//! nothing borrowed crosses the thread boundary. A panic in a stage is
//! caught here (rayon's default would abort the process) and fails only
//! that frame.
//!
//! The pool also says how long a job handed to it now would wait for a
//! thread (jobs waiting x their average run time / threads), which
//! admission adds to a frame's forecast: under overload the CPU stages,
//! not only the models, are where frames queue.

use crate::error::{Error, Result};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Weight of the newest job in the average run time.
const ALPHA: f64 = 0.1;

/// The CPU stages' threads.
pub struct CpuPool {
    pool: rayon::ThreadPool,
    load: Arc<Load>,
}

/// Jobs handed to the pool and not yet started, and the average run time.
#[derive(Default)]
struct Load {
    waiting: AtomicUsize,
    /// Average job run time, nanoseconds (an f64's bits).
    mean_ns: AtomicU64,
}

impl Load {
    fn observe(&self, run: Duration) {
        let new = run.as_nanos() as f64;
        // Lost updates between two threads only cost one sample.
        let old = f64::from_bits(self.mean_ns.load(Ordering::Relaxed));
        let mean = if old > 0.0 { old + ALPHA * (new - old) } else { new };
        self.mean_ns.store(mean.to_bits(), Ordering::Relaxed);
    }
}

impl CpuPool {
    /// `threads` = 0: one per core.
    pub fn new(threads: usize) -> Result<CpuPool> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("wysiwyd-cpu-{i}"))
            .build()
            .map_err(|e| Error::internal(format!("starting the CPU stage threads: {e}")))?;
        Ok(CpuPool { pool, load: Arc::default() })
    }

    /// How long a job handed over now would wait for a thread.
    pub fn wait_estimate(&self) -> Duration {
        let waiting = self.load.waiting.load(Ordering::Relaxed) as f64;
        let mean_ns = f64::from_bits(self.load.mean_ns.load(Ordering::Relaxed));
        Duration::from_nanos((waiting * mean_ns / self.threads().max(1) as f64) as u64)
    }

    /// Threads in the pool.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// Runs `f` on the pool and waits for it without blocking the caller's
    /// thread. Dropping the future does not stop `f`: the stages check the
    /// frame's deadline per instance, which bounds the wasted work.
    pub async fn run<T: Send + 'static>(&self, f: impl FnOnce() -> T + Send + 'static) -> Result<T> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let load = self.load.clone();
        load.waiting.fetch_add(1, Ordering::Relaxed);
        self.pool.spawn(move || {
            load.waiting.fetch_sub(1, Ordering::Relaxed);
            let started = Instant::now();
            let result = catch_unwind(AssertUnwindSafe(f));
            load.observe(started.elapsed());
            let _ = tx.send(result);
        });
        match rx.await {
            Ok(Ok(value)) => Ok(value),
            Ok(Err(_)) => Err(Error::internal("a CPU stage panicked; this frame was dropped")),
            Err(_) => Err(Error::internal("the CPU stage threads stopped")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn runs_off_the_calling_thread_and_returns_the_value() {
        let pool = CpuPool::new(2).unwrap();
        assert_eq!(pool.threads(), 2);
        let caller = std::thread::current().id();
        let (value, name, id) = pool
            .run(|| (6 * 7, std::thread::current().name().map(str::to_owned), std::thread::current().id()))
            .await
            .unwrap();
        assert_eq!(value, 42);
        assert_ne!(id, caller);
        assert!(name.is_some_and(|n| n.starts_with("wysiwyd-cpu-")));
    }

    #[tokio::test]
    async fn jobs_waiting_for_a_thread_show_in_the_wait_estimate() {
        let pool = Arc::new(CpuPool::new(1).unwrap());
        assert_eq!(pool.wait_estimate(), Duration::ZERO);
        pool.run(|| std::thread::sleep(Duration::from_millis(20))).await.unwrap();
        assert_eq!(pool.wait_estimate(), Duration::ZERO, "nothing waits");
        // One job holds the only thread while three more wait behind it.
        let (started_tx, started_rx) = tokio::sync::oneshot::channel();
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let p = pool.clone();
        let blocker = tokio::spawn(async move {
            p.run(move || {
                let _ = started_tx.send(());
                release_rx.recv().ok()
            })
            .await
        });
        started_rx.await.unwrap();
        let waiting: Vec<_> = (0..3)
            .map(|_| {
                let p = pool.clone();
                tokio::spawn(async move { p.run(|| ()).await })
            })
            .collect();
        while pool.load.waiting.load(Ordering::Relaxed) < 3 {
            tokio::task::yield_now().await;
        }
        let estimate = pool.wait_estimate();
        // 3 jobs x the average run time (one 20 ms job so far) on 1 thread.
        assert!(estimate >= Duration::from_millis(60) && estimate < Duration::from_secs(3), "{estimate:?}");
        release_tx.send(()).unwrap();
        blocker.await.unwrap().unwrap();
        for w in waiting {
            w.await.unwrap().unwrap();
        }
        assert_eq!(pool.wait_estimate(), Duration::ZERO);
    }

    #[tokio::test]
    async fn a_panicking_stage_fails_its_frame_and_the_pool_goes_on() {
        let pool = CpuPool::new(1).unwrap();
        let err = pool.run(|| -> u32 { panic!("boom") }).await.unwrap_err();
        assert!(err.to_string().contains("panicked"), "{err}");
        assert_eq!(pool.run(|| 1u32).await.unwrap(), 1);
    }
}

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

use crate::error::{Error, Result};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// The CPU stages' threads.
pub struct CpuPool {
    pool: rayon::ThreadPool,
}

impl CpuPool {
    /// `threads` = 0: one per core.
    pub fn new(threads: usize) -> Result<CpuPool> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("wysiwyd-cpu-{i}"))
            .build()
            .map_err(|e| Error::internal(format!("starting the CPU stage threads: {e}")))?;
        Ok(CpuPool { pool })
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
        self.pool.spawn(move || {
            let _ = tx.send(catch_unwind(AssertUnwindSafe(f)));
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
    async fn a_panicking_stage_fails_its_frame_and_the_pool_goes_on() {
        let pool = CpuPool::new(1).unwrap();
        let err = pool.run(|| -> u32 { panic!("boom") }).await.unwrap_err();
        assert!(err.to_string().contains("panicked"), "{err}");
        assert_eq!(pool.run(|| 1u32).await.unwrap(), 1);
    }
}

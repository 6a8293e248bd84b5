//! Deterministic data parallelism for ray casting: items are cut into
//! blocks that worker threads take in turn, and the results are put back in
//! item order, so the output is the same for any thread count.

use std::sync::atomic::{AtomicUsize, Ordering};

const BLOCK: usize = 512;

/// Threads to use when asked for 0 ("all"): the cores, at most 8.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).min(8)
}

/// `(0..n).map(f).collect()`, on up to `threads` threads.
pub fn par_map<T: Send>(n: usize, threads: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    par_map_blocks(n, threads, BLOCK, f)
}

/// [`par_map`] with blocks of `block` items: 1 for few, costly items (whole frames).
pub fn par_map_blocks<T: Send>(n: usize, threads: usize, block: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let block = block.max(1);
    let threads = threads.clamp(1, n.div_ceil(block).max(1));
    if threads == 1 {
        return (0..n).map(f).collect();
    }
    let next = AtomicUsize::new(0);
    let mut blocks: Vec<(usize, Vec<T>)> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let b = next.fetch_add(1, Ordering::Relaxed);
                        let start = b * block;
                        if start >= n {
                            return mine;
                        }
                        mine.push((b, (start..(start + block).min(n)).map(&f).collect()));
                    }
                })
            })
            .collect();
        // A worker only fails by panicking inside `f`; pass that panic on unchanged.
        workers.into_iter().flat_map(|w| w.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
    });
    blocks.sort_by_key(|(b, _)| *b);
    blocks.into_iter().flat_map(|(_, v)| v).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_result_for_any_thread_count() {
        let f = |i: usize| (i * 2654435761) % 1000;
        let one = par_map(10_000, 1, f);
        for t in [2, 3, 8] {
            assert_eq!(par_map(10_000, t, f), one);
        }
        assert!(par_map(0, 4, f).is_empty());
        assert_eq!(par_map(3, 4, f), vec![f(0), f(1), f(2)]);
        assert_eq!(par_map_blocks(7, 2, 1, f), (0..7).map(f).collect::<Vec<_>>());
    }
}

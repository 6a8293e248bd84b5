//! Density by the time a frame has (`CoreConfig::density_budget`,
//! `--density-budget-ms`): a server started with a raised lattice cap
//! (`--mdc-max-vertices 1024`) serves each frame's MDCNet lattice at the
//! largest of MDCNet's size classes that its forecast still finishes within
//! the budget (from the frame's arrival, or its deadline if that is sooner),
//! and at the trained cap (`Caps::DEFAULT`) when even the next one up does
//! not fit. While the machine has time to spare frames get a raised density
//! (with 1024 and 58 ms on the 2-core VM, mostly 384-768 vertices); on a busy
//! one they keep the budget at the density the weights were trained at.
//! Only the learned path's lattices are chosen so; the geometric methods
//! are served at the server's cap, and instances degraded to `nearest` at
//! admission (shed for lack of time, before the choice) at the [`floor`].
//!
//! The choice is made once per frame, after IFST, when the time left and
//! MDCNet's backlog are known and before any lattice is built: the lattice
//! of a mask of `p` pixels at cap `c` has at most `min(p, c)` vertices, and
//! pads to that size's bucket, which is what MDCNet's batcher prices.

use crate::contract::{Caps, MDC_BUCKETS};
use std::time::Duration;

/// The lattice caps a frame may get, largest first: the server's cap, then
/// MDCNet's size classes below it down to the trained cap (or the server's
/// cap, when that is lower).
pub fn candidates(server_cap: usize) -> Vec<usize> {
    let floor = floor(server_cap);
    let mut caps = vec![server_cap];
    caps.extend(MDC_BUCKETS.iter().rev().copied().filter(|&b| b < server_cap && b >= floor));
    if caps.last() != Some(&floor) {
        caps.push(floor);
    }
    caps
}

/// The least a frame gets: the trained cap (or the server's, when lower).
/// Also the lattice of instances degraded to `nearest` at admission, which
/// were shed for lack of time before the choice is made.
pub fn floor(server_cap: usize) -> usize {
    Caps::DEFAULT.mdc_vertices.min(server_cap)
}

/// The least lattice cap a frame can get from a server with this cap and
/// density budget: the [`floor`] when a budget chooses, else the cap itself
/// (every frame's). Also the lattice of instances degraded to `nearest` at
/// admission.
pub fn least(server_cap: usize, budget: Option<Duration>) -> usize {
    if budget.is_some() {
        floor(server_cap)
    } else {
        server_cap
    }
}

/// MDCNet's padded units for masks of `pixels` pixels at lattice cap `cap`:
/// each lattice has at most `min(pixels, cap)` vertices and pads to
/// `bucket_of` that.
pub fn units_at(pixels: &[usize], cap: usize, bucket_of: impl Fn(usize) -> usize) -> usize {
    pixels.iter().map(|&p| bucket_of(p.min(cap).max(1))).sum()
}

/// The first of `caps` (largest first) whose `needed` time fits in
/// `available`; the last (the floor) when none does.
pub fn choose(caps: &[usize], available: Duration, needed: impl Fn(usize) -> Duration) -> Option<usize> {
    caps.iter().copied().find(|&c| needed(c) <= available).or_else(|| caps.last().copied())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_run_from_the_server_cap_down_to_the_trained_one() {
        assert_eq!(candidates(1024), vec![1024, 768, 512, 384, 256]);
        assert_eq!(candidates(600), vec![600, 512, 384, 256]);
        assert_eq!(candidates(256), vec![256]);
        // A server below the trained cap has nothing to choose.
        assert_eq!(candidates(128), vec![128]);
    }

    #[test]
    fn the_least_a_frame_gets_is_the_floor_only_when_a_budget_chooses() {
        let budget = Some(Duration::from_millis(58));
        assert_eq!((least(1024, budget), least(1024, None)), (256, 1024));
        assert_eq!((least(128, budget), least(128, None)), (128, 128));
    }

    #[test]
    fn units_are_the_buckets_of_the_capped_lattices() {
        let bucket = |v: usize| MDC_BUCKETS.iter().copied().find(|&b| b >= v).unwrap_or(v);
        // A 5,000-pixel car and a 90-pixel pedestrian.
        assert_eq!(units_at(&[5000, 90], 1024, bucket), 1024 + 128);
        assert_eq!(units_at(&[5000, 90], 256, bucket), 256 + 128);
        assert_eq!(units_at(&[], 256, bucket), 0);
    }

    #[test]
    fn the_largest_cap_that_fits_else_the_floor() {
        let caps = candidates(1024);
        // 10 us per unit of lattice cap.
        let needed = |c: usize| Duration::from_micros(10 * c as u64);
        assert_eq!(choose(&caps, Duration::from_millis(20), needed), Some(1024));
        assert_eq!(choose(&caps, Duration::from_millis(6), needed), Some(512));
        assert_eq!(choose(&caps, Duration::from_millis(1), needed), Some(256));
        assert_eq!(choose(&[], Duration::from_millis(1), needed), None);
    }
}

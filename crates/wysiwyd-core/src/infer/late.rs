//! Instances that cannot start a model in time.
//!
//! Admission predicts; the batcher knows. Each model batch is given the
//! latest start that still leaves the frame's own remaining work time to
//! finish by its deadline ([`start_by`]); an item still queued at that
//! moment is answered DEADLINE_EXCEEDED before any compute, instead of being
//! computed for an answer that would come too late. Without degradation that
//! stops the frame early (its remaining model work is never done, so a
//! wrong forecast wastes less). With degradation allowed the frame goes on
//! and only the late instances are served by a cheaper method
//! ([`sort_out`]): a forecast that was too optimistic costs quality on a
//! few instances, not the frame's deadline.

use super::Done;
use crate::error::{Error, ErrorKind, Result};
use std::time::{Duration, Instant};

/// The latest moment a batch may start when `after` is still to run once
/// it has started; `None` (no deadline) stays `None`.
pub fn start_by(deadline: Option<Instant>, after: Duration) -> Option<Instant> {
    deadline.map(|d| d.checked_sub(after).unwrap_or(d))
}

/// A group's outcomes: the served items (index in the group, output) and
/// the indices of the late ones, which a cheaper method is to serve.
pub struct Sorted<T> {
    pub served: Vec<(usize, Done<T>)>,
    pub late: Vec<usize>,
}

impl<T> Sorted<T> {
    pub fn outputs(&self) -> Vec<&Done<T>> {
        self.served.iter().map(|(_, d)| d).collect()
    }

    /// The entries of `group` (the items submitted, in order) that were served.
    pub fn served_of<I: Clone>(&self, group: &[I]) -> Vec<I> {
        self.served.iter().filter_map(|(k, _)| group.get(*k).cloned()).collect()
    }
}

/// Sorts out what `submit_group_each` answered for a group of `n` items.
/// A late item (DEADLINE_EXCEEDED from the batcher; the whole group when it
/// was already late at submit) is set aside when `may_degrade`, and fails
/// the frame otherwise; any other error fails the frame.
pub fn sort_out<T>(outcomes: Result<Vec<Result<Done<T>>>>, n: usize, may_degrade: bool) -> Result<Sorted<T>> {
    let late_ok = |e: &Error| may_degrade && e.kind == ErrorKind::DeadlineExceeded;
    let outcomes = match outcomes {
        Ok(o) => o,
        Err(e) if late_ok(&e) => return Ok(Sorted { served: Vec::new(), late: (0..n).collect() }),
        Err(e) => return Err(e),
    };
    let mut sorted = Sorted { served: Vec::with_capacity(outcomes.len()), late: Vec::new() };
    for (k, outcome) in outcomes.into_iter().enumerate() {
        match outcome {
            Ok(done) => sorted.served.push((k, done)),
            Err(e) if late_ok(&e) => sorted.late.push(k),
            Err(e) => return Err(e),
        }
    }
    Ok(sorted)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn done(v: u32) -> Result<Done<u32>> {
        Ok(Done { output: v, queue: Duration::ZERO, compute: Duration::from_millis(1), batch_size: 1 })
    }

    fn late() -> Result<Done<u32>> {
        Err(Error::deadline("ifst: late"))
    }

    #[test]
    fn start_by_leaves_the_remaining_work_before_the_deadline() {
        let now = Instant::now();
        let d = now + Duration::from_millis(100);
        assert_eq!(start_by(Some(d), Duration::from_millis(30)), Some(now + Duration::from_millis(70)));
        assert_eq!(start_by(None, Duration::from_millis(30)), None);
    }

    #[test]
    fn late_items_are_set_aside_only_when_degradation_is_allowed() {
        let s = sort_out(Ok(vec![done(1), late(), done(3)]), 3, true).unwrap();
        assert_eq!(s.served.iter().map(|(k, d)| (*k, d.output)).collect::<Vec<_>>(), [(0, 1), (2, 3)]);
        assert_eq!(s.late, [1]);
        assert_eq!(s.served_of(&["a", "b", "c"]), ["a", "c"]);
        let e = sort_out(Ok(vec![done(1), late()]), 2, false).err().unwrap();
        assert_eq!(e.kind, ErrorKind::DeadlineExceeded);
    }

    #[test]
    fn a_group_late_at_submit_is_all_late_and_other_errors_fail_the_frame() {
        let s = sort_out::<u32>(Err(Error::deadline("late at submit")), 4, true).unwrap();
        assert_eq!((s.served.len(), s.late), (0, vec![0, 1, 2, 3]));
        let e = sort_out(Ok(vec![done(1), Err(Error::internal("boom"))]), 2, true).err().unwrap();
        assert_eq!(e.kind, ErrorKind::Internal);
        let e = sort_out::<u32>(Err(Error::exhausted("full")), 2, true).err().unwrap();
        assert_eq!(e.kind, ErrorKind::ResourceExhausted);
    }
}

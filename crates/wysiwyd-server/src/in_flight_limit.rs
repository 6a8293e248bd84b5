//! The global frame limit that adapts to what the machine can answer on
//! time (`--in-flight-limit adaptive`, the default; `fixed` keeps
//! `--max-in-flight-frames` as the limit).
//!
//! Why: admission by predicted completion and the latest starts decide per
//! frame, but they only see a frame once it holds a slot. Past the
//! machine's capacity every frame held costs memory and CPU (its 2 MB
//! request decoded, its frustum and split, `nearest` for its late
//! instances) whether or not it can still be answered, so with many slots
//! degradation keeps admitting frames that then all run late together
//! (README "Under load": 256 slots at twice saturation, RSS +59 %, 1,956
//! DEADLINE_EXCEEDED in a minute; 12 slots on the same machine held). The
//! right number depends on the machine and the frames, so it is found
//! while serving, the way TCP finds a window:
//!
//! - **Signal.** A frame that had a deadline and missed it (it ended
//!   DEADLINE_EXCEEDED at any stage, or its answer was ready only after the
//!   deadline) is congestion. A frame answered in time, or one with no
//!   deadline, is not. Everything else (bad input, refused at admission as
//!   unreachable, a client gone) says nothing about load and changes
//!   nothing. Instances degraded to `nearest` are not congestion: that is
//!   the policy shedding model work as designed, and counting them would
//!   cap the frames at what the models alone can serve.
//! - **Cut.** On congestion the limit is multiplied by [`BACKOFF`], at most
//!   once per generation: only a frame that entered after the last cut can
//!   cut again (the frames already in flight then show the old limit's
//!   queue, not the new one's). A late frame that entered alone (fewer
//!   than [`MIN_COMPANY`] frames in flight) is its own deadline's problem,
//!   not load, and cuts nothing.
//! - **Growth.** Every frame answered in time while the limit was in use
//!   (at least half of it held when the frame entered) adds 1 while no cut
//!   has happened yet (slow start: doubling per round trip from
//!   [`INITIAL`]), 1/limit after (one frame more per round trip).
//! - **Bounds.** Never below `--min-in-flight-frames` nor above
//!   `--max-in-flight-frames`.

use std::sync::Mutex;
use std::time::Instant;

/// Multiplicative decrease on congestion (0.9: gentle enough that a single
/// unlucky generation costs a tenth, fast enough to come down from 256 to
/// 12 in ~30 round trips, 3 s here).
pub const BACKOFF: f64 = 0.9;

/// The limit the service starts at (below `--max-in-flight-frames`): slow
/// start grows it within a few round trips where the machine keeps up.
pub const INITIAL: usize = 16;

/// A late frame cuts only if at least this many frames were in flight when
/// it entered (itself included).
pub const MIN_COMPANY: usize = 2;

/// How a finished frame counts for the limit (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Answered, within its deadline or without one.
    OnTime,
    /// It had a deadline and missed it.
    Late,
    /// Says nothing about load.
    Neutral,
}

/// The adaptive limit; `fixed` = never moves from `max`.
#[derive(Debug)]
pub struct InFlightLimit {
    min: usize,
    max: usize,
    adaptive: bool,
    state: Mutex<State>,
}

#[derive(Debug)]
struct State {
    limit: f64,
    /// When the limit was last cut (None: slow start).
    last_cut: Option<Instant>,
}

impl InFlightLimit {
    /// A limit between `min` and `max` (`min` is raised to 1 and lowered to
    /// `max` if need be); `adaptive` false keeps it at `max`.
    pub fn new(min: usize, max: usize, adaptive: bool) -> Self {
        let max = max.max(1);
        let min = min.clamp(1, max);
        let start = if adaptive { INITIAL.clamp(min, max) } else { max };
        let limit =
            InFlightLimit { min, max, adaptive, state: Mutex::new(State { limit: start as f64, last_cut: None }) };
        wysiwyd_core::metrics::set_in_flight_limit(start);
        limit
    }

    pub fn is_adaptive(&self) -> bool {
        self.adaptive
    }

    /// The most frames in flight now.
    pub fn current(&self) -> usize {
        if !self.adaptive {
            return self.max;
        }
        // Whole frames only; the fraction is growth on its way.
        (self.lock().limit as usize).clamp(self.min, self.max)
    }

    /// Counts one finished frame: `entered` is when it took its slot,
    /// `held` the frames in flight then (itself included).
    pub fn finished(&self, entered: Instant, held: usize, outcome: Outcome) {
        if !self.adaptive {
            return;
        }
        let (min, max) = (self.min as f64, self.max as f64);
        let mut s = self.lock();
        let before = s.limit as usize;
        match outcome {
            Outcome::Neutral => {}
            Outcome::Late => {
                let new_generation = s.last_cut.is_none_or(|cut| entered > cut);
                if held >= MIN_COMPANY && new_generation {
                    s.limit = (s.limit * BACKOFF).max(min);
                    s.last_cut = Some(Instant::now());
                }
            }
            Outcome::OnTime => {
                // A limit far above what is used has not been tested: growing it proves nothing.
                if held as f64 * 2.0 >= s.limit {
                    let step = if s.last_cut.is_none() { 1.0 } else { 1.0 / s.limit };
                    s.limit = (s.limit + step).min(max);
                }
            }
        }
        let after = s.limit as usize;
        drop(s);
        if after != before {
            wysiwyd_core::metrics::set_in_flight_limit(after.clamp(self.min, self.max));
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        // A poisoned lock only means a frame panicked holding it; the number is still whole.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_time(l: &InFlightLimit, n: usize) {
        for _ in 0..n {
            l.finished(Instant::now(), l.current(), Outcome::OnTime);
        }
    }

    #[test]
    fn fixed_never_moves() {
        let l = InFlightLimit::new(4, 256, false);
        l.finished(Instant::now(), 200, Outcome::Late);
        on_time(&l, 10);
        assert_eq!(l.current(), 256);
    }

    #[test]
    fn slow_start_grows_by_one_per_frame_in_time_up_to_the_max() {
        let l = InFlightLimit::new(4, 40, true);
        assert_eq!(l.current(), INITIAL);
        on_time(&l, 5);
        assert_eq!(l.current(), INITIAL + 5);
        on_time(&l, 100);
        assert_eq!(l.current(), 40, "never past --max-in-flight-frames");
    }

    #[test]
    fn a_limit_that_is_not_used_does_not_grow() {
        let l = InFlightLimit::new(4, 256, true);
        for _ in 0..50 {
            l.finished(Instant::now(), 1, Outcome::OnTime);
        }
        assert_eq!(l.current(), INITIAL, "one frame at a time says nothing about sixteen");
    }

    #[test]
    fn late_frames_cut_once_per_generation_and_growth_is_then_additive() {
        let l = InFlightLimit::new(4, 256, true);
        on_time(&l, 20);
        assert_eq!(l.current(), 36);
        let old = Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(2));
        l.finished(old, 30, Outcome::Late);
        assert_eq!(l.current(), 32, "36 x 0.9 = 32.4");
        // The rest of the old generation (entered before the cut) is late too: no further cuts.
        for _ in 0..10 {
            l.finished(old, 30, Outcome::Late);
        }
        assert_eq!(l.current(), 32);
        // A frame that entered after the cut does cut again.
        l.finished(Instant::now(), 30, Outcome::Late);
        assert_eq!(l.current(), 29, "32.4 x 0.9 = 29.2");
        // After a cut, growth is one frame per limit's worth of frames in time.
        on_time(&l, 1);
        assert_eq!(l.current(), 29, "29.2 + 1/29.2");
        on_time(&l, 40);
        assert_eq!(l.current(), 30, "about one more per 30 frames in time");
    }

    #[test]
    fn a_late_frame_that_was_alone_and_neutral_outcomes_change_nothing() {
        let l = InFlightLimit::new(4, 256, true);
        l.finished(Instant::now(), 1, Outcome::Late);
        l.finished(Instant::now(), 16, Outcome::Neutral);
        assert_eq!(l.current(), INITIAL);
    }

    #[test]
    fn cuts_stop_at_the_min() {
        let l = InFlightLimit::new(4, 256, true);
        for _ in 0..100 {
            l.finished(Instant::now(), 16, Outcome::Late);
            std::thread::sleep(std::time::Duration::from_micros(50));
        }
        assert_eq!(l.current(), 4);
    }

    #[test]
    fn bounds_are_made_consistent() {
        assert_eq!(InFlightLimit::new(0, 0, true).current(), 1);
        assert_eq!(InFlightLimit::new(50, 8, true).current(), 8, "min above max: max wins");
        assert_eq!(InFlightLimit::new(2, 8, true).current(), 8, "starts at the max when it is below INITIAL");
    }
}

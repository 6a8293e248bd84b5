//! A batcher's live estimate of its own speed, for admission by predicted
//! completion: how many padded units (points, vertices) a worker gets
//! through per second of batch compute, and how many units an item pads to
//! on average, both as exponentially weighted moving averages over the
//! batches it ran (seeded by the warm-up batches, so the first request
//! already has a prediction).
//!
//! The rate is measured on the compute time the batches really took,
//! contention with the other model and the CPU stages included, so it is
//! the rate of the machine as loaded now, not of an idle one.

use std::time::Duration;

/// Weight of the newest batch in the averages: about the last ten batches count.
const ALPHA: f64 = 0.2;

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ServiceRate {
    /// Padded units per second of compute of one worker; 0 = nothing measured yet.
    units_per_s: f64,
    /// Padded units per item.
    item_units: f64,
}

fn ewma(old: f64, new: f64) -> f64 {
    if old > 0.0 {
        old + ALPHA * (new - old)
    } else {
        new
    }
}

impl ServiceRate {
    /// Adds one batch of `items` items, `units` padded units in all, that
    /// computed in `compute`.
    pub fn observe(&mut self, items: usize, units: usize, compute: Duration) {
        let secs = compute.as_secs_f64();
        if items == 0 || units == 0 || secs <= 0.0 {
            return;
        }
        self.units_per_s = ewma(self.units_per_s, units as f64 / secs);
        self.item_units = ewma(self.item_units, units as f64 / items as f64);
    }

    /// Padded units per item, when any batch has run.
    pub fn item_units(&self) -> Option<f64> {
        (self.item_units > 0.0).then_some(self.item_units)
    }

    /// Compute time of `units` padded units spread over `workers` workers,
    /// when any batch has run.
    pub fn time_for(&self, units: usize, workers: usize) -> Option<Duration> {
        if self.units_per_s <= 0.0 {
            return None;
        }
        let secs = units as f64 / (self.units_per_s * workers.max(1) as f64);
        Duration::try_from_secs_f64(secs).ok()
    }
}

/// Online correction of a forecast: the EWMA of actual over predicted
/// duration, clamped to [`Calibration::MIN`, `Calibration::MAX`]; 1 until
/// anything is observed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Calibration {
    ratio: f64,
}

impl Calibration {
    pub const MIN: f64 = 0.5;
    pub const MAX: f64 = 8.0;

    pub fn observe(&mut self, predicted: Duration, actual: Duration) {
        let p = predicted.as_secs_f64();
        if p > 0.0 {
            self.ratio = ewma(self.ratio, (actual.as_secs_f64() / p).clamp(Self::MIN, Self::MAX));
        }
    }

    pub fn factor(&self) -> f64 {
        if self.ratio > 0.0 {
            self.ratio
        } else {
            1.0
        }
    }

    pub fn apply(&self, d: Duration) -> Duration {
        d.mul_f64(self.factor())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_learns_the_ratio_and_is_clamped() {
        let mut c = Calibration::default();
        assert_eq!(c.apply(Duration::from_millis(40)), Duration::from_millis(40));
        c.observe(Duration::from_millis(50), Duration::from_millis(100));
        assert_eq!(c.factor(), 2.0);
        c.observe(Duration::from_millis(10), Duration::from_secs(10));
        assert_eq!(c.factor(), 2.0 + 0.2 * (Calibration::MAX - 2.0));
        c.observe(Duration::ZERO, Duration::from_secs(1));
        assert_eq!(c.factor(), 2.0 + 0.2 * (Calibration::MAX - 2.0));
    }

    #[test]
    fn nothing_measured_predicts_nothing() {
        let r = ServiceRate::default();
        assert_eq!(r.time_for(100, 1), None);
        assert_eq!(r.item_units(), None);
        let mut r = r;
        r.observe(0, 0, Duration::from_millis(5));
        r.observe(3, 384, Duration::ZERO);
        assert_eq!(r, ServiceRate::default());
    }

    #[test]
    fn the_first_batch_sets_the_rate_and_later_ones_move_it() {
        let mut r = ServiceRate::default();
        // 8 items of 128 units in 10 ms: 102,400 units/s.
        r.observe(8, 1024, Duration::from_millis(10));
        assert_eq!(r.item_units(), Some(128.0));
        assert_eq!(r.time_for(1024, 1), Some(Duration::from_millis(10)));
        assert_eq!(r.time_for(1024, 2), Some(Duration::from_millis(5)));
        // Twice as slow once: the rate moves a fifth of the way.
        r.observe(8, 1024, Duration::from_millis(20));
        let rate = 102_400.0 + 0.2 * (51_200.0 - 102_400.0);
        let want = Duration::from_secs_f64(1024.0 / rate);
        let got = r.time_for(1024, 1).unwrap();
        assert!(got.abs_diff(want) < Duration::from_nanos(10), "{got:?} vs {want:?}");
    }
}

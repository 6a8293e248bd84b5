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
    /// Padded units per item: the average over batches of each batch's
    /// units per item. That weighs a lone large item like a batch of eight
    /// small ones, so it overstates IFST's work: for the reference frame
    /// (3,802 padded rows) a frame's IFST units came out at 8,850 after the
    /// warm-up and at a median of 4,442 (p90 6,287) under load at 85/s;
    /// MDCNet's at 2,652 for 2,582. Measured, not yet changed: the ratio of
    /// the two averages (each item weighing the same) gives 3,390 and
    /// 2,850, but alone it made `refuse` collapse in 3 of 12 runs at 85-100/s
    /// and a 100 ms deadline (frames admitted, then stopped before IFST at
    /// its latest start, almost none served for the rest of the run)
    /// against none of 6 with this estimate (README "Under load", "Frame by
    /// frame"). The overstatement now stands in for work the forecast does
    /// not price (the CPU stages of the frames ahead), so the two have to
    /// change together.
    item_units: f64,
    /// Padded units per batch.
    batch_units: f64,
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
        self.batch_units = ewma(self.batch_units, units as f64);
    }

    /// Compute time of an average recent batch on one worker: how long the
    /// batch an item joins may take, with other frames' items in it.
    pub fn batch_time(&self) -> Option<Duration> {
        self.time_for(self.batch_units.ceil() as usize, 1)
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

/// A high quantile of the last [`Recent::WINDOW`] values of something
/// measured per frame, over those at most [`Recent::MAX_AGE`] old; `None`
/// with fewer than [`Recent::MIN_SAMPLES`] of them. Old values expire so an
/// estimate that stops the very thing it measures (a reserve so long that
/// no batch starts in time, so no new tail is measured) cannot stick.
#[derive(Clone, Debug, PartialEq)]
pub struct Recent {
    values: std::collections::VecDeque<(std::time::Instant, f64)>,
    quantile: f64,
}

impl Recent {
    pub const WINDOW: usize = 64;
    pub const MIN_SAMPLES: usize = 8;
    pub const MAX_AGE: Duration = Duration::from_secs(2);

    pub fn new(quantile: f64) -> Recent {
        Recent { values: std::collections::VecDeque::with_capacity(Self::WINDOW), quantile }
    }

    pub fn observe(&mut self, at: std::time::Instant, value: f64) {
        if self.values.len() == Self::WINDOW {
            self.values.pop_front();
        }
        self.values.push_back((at, value));
    }

    pub fn get(&self, now: std::time::Instant) -> Option<f64> {
        let mut fresh: Vec<f64> = self
            .values
            .iter()
            .filter(|(at, _)| now.saturating_duration_since(*at) <= Self::MAX_AGE)
            .map(|(_, v)| *v)
            .collect();
        if fresh.len() < Self::MIN_SAMPLES {
            return None;
        }
        fresh.sort_by(f64::total_cmp);
        let rank = (self.quantile * (fresh.len() - 1) as f64).round() as usize;
        fresh.get(rank).copied()
    }
}

/// Online correction of a forecast: actual over predicted duration of the
/// last admitted frames, each clamped to [`Calibration::MIN`,
/// `Calibration::MAX`]; a forecast is scaled by a high quantile of them
/// ([`Calibration::QUANTILE`]), not their mean. The forecast's error is
/// wide (what it does not model: later frames batched ahead in another
/// bucket, the two models and other processes sharing the cores; the
/// frames still before a model stage are modelled, `infer::ahead`), and a
/// frame admitted on the mean ratio misses its deadline about half the
/// time it is close to it, after the machine has done its work for nothing. 1 until enough frames were observed.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    recent: Recent,
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration { recent: Recent::new(Self::QUANTILE) }
    }
}

impl Calibration {
    pub const MIN: f64 = 0.5;
    pub const MAX: f64 = 8.0;
    pub const QUANTILE: f64 = 0.75;

    pub fn observe(&mut self, predicted: Duration, actual: Duration) {
        let p = predicted.as_secs_f64();
        if p > 0.0 {
            let ratio = (actual.as_secs_f64() / p).clamp(Self::MIN, Self::MAX);
            self.recent.observe(std::time::Instant::now(), ratio);
        }
    }

    /// A frame stopped by its deadline after `elapsed`, admitted with
    /// `remaining` left: it would have taken at least `remaining`, so that is
    /// what it counts as if longer. Counting only its time so far (often
    /// well short of the deadline, when a model's latest start passed) made
    /// the frames an optimistic forecast let in and then stopped look like
    /// good forecasts, and the calibration never caught up.
    pub fn observe_stopped(&mut self, predicted: Duration, elapsed: Duration, remaining: Duration) {
        self.observe(predicted, elapsed.max(remaining));
    }

    pub fn factor(&self) -> f64 {
        self.recent.get(std::time::Instant::now()).unwrap_or(1.0)
    }

    pub fn apply(&self, d: Duration) -> Duration {
        d.mul_f64(self.factor())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_scales_by_a_high_quantile_of_the_recent_ratios() {
        let ms = Duration::from_millis;
        let mut c = Calibration::default();
        assert_eq!(c.apply(ms(40)), ms(40));
        // Ratios 1.0, 1.1, ..., 1.9: too few until the eighth.
        for k in 0..10 {
            c.observe(ms(100), ms(100 + 10 * k));
            if k < 7 {
                assert_eq!(c.factor(), 1.0);
            }
        }
        // The 0.75 quantile of ten: rank round(6.75) = 7, i.e. 1.7.
        assert!((c.factor() - 1.7).abs() < 1e-9, "{}", c.factor());
        // Clamped, and zero predictions say nothing.
        c.observe(ms(1), Duration::from_secs(60));
        c.observe(Duration::ZERO, Duration::from_secs(1));
        assert_eq!(c.recent.values.len(), 11);
        assert_eq!(c.recent.values.back().map(|v| v.1), Some(Calibration::MAX));
        // Only the last WINDOW count.
        for _ in 0..Recent::WINDOW {
            c.observe(ms(100), ms(50));
        }
        assert_eq!(c.factor(), 0.5);
    }

    #[test]
    fn a_stopped_frame_counts_as_taking_at_least_its_deadline() {
        let ms = Duration::from_millis;
        let mut c = Calibration::default();
        // Admitted on an 80 ms forecast with 100 ms left, stopped after
        // 30 ms at a latest start: ratio 100 / 80, not 30 / 80.
        for _ in 0..8 {
            c.observe_stopped(ms(80), ms(30), ms(100));
        }
        assert!((c.factor() - 1.25).abs() < 1e-9, "{}", c.factor());
        // One that ran past its deadline before it was stopped counts as it ran.
        let mut c = Calibration::default();
        for _ in 0..8 {
            c.observe_stopped(ms(80), ms(160), ms(100));
        }
        assert!((c.factor() - 2.0).abs() < 1e-9, "{}", c.factor());
    }

    #[test]
    fn recent_values_expire() {
        let t0 = std::time::Instant::now();
        let mut r = Recent::new(0.5);
        for k in 0..8 {
            r.observe(t0, f64::from(k));
        }
        assert_eq!(r.get(t0), Some(4.0));
        assert_eq!(r.get(t0 + Recent::MAX_AGE), Some(4.0));
        assert_eq!(r.get(t0 + Recent::MAX_AGE + Duration::from_millis(1)), None);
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
        assert_eq!(r.batch_time(), Some(Duration::from_millis(10)));
        // Twice as slow once: the rate moves a fifth of the way.
        r.observe(8, 1024, Duration::from_millis(20));
        let rate = 102_400.0 + 0.2 * (51_200.0 - 102_400.0);
        let want = Duration::from_secs_f64(1024.0 / rate);
        let got = r.time_for(1024, 1).unwrap();
        assert!(got.abs_diff(want) < Duration::from_nanos(10), "{got:?} vs {want:?}");
    }
}

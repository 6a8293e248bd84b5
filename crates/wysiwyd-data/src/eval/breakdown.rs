//! Where a group's depth error comes from. Every instance goes in exactly one
//! bucket, first match wins:
//! 1. `fallback`: the requested method did not serve it (IFST kept fewer than
//!    `min_kept_points`, or the mask was too small for the mesh), so `nearest` did;
//! 2. `kept_background`: the kept points' precision against the truth labels
//!    (the instance each lidar point hit) is below [`KEPT_BACKGROUND_PRECISION`];
//! 3. `lost_foreground`: their recall is below [`LOST_FOREGROUND_RECALL`];
//! 4. `well_segmented`: the rest, whose error is the depth estimate's own.
//!
//! A bucket's *contribution* is its absolute error summed over the group's
//! virtual points with truth divided by the group's count of them, so the four
//! contributions add up to the group's MAE. The geometric methods keep every
//! frustum point, so for them the buckets sort the same instances by how much
//! background their frustum holds.
//!
//! Fallbacks, and the instances abstained on (`min_confidence`), are also
//! counted by how many points IFST kept and how many frustum points hit the
//! object at all, which says whether leaving the object unserved was
//! avoidable (the object had returns) or not (it had none, or one or two:
//! less than the mesh stage's three).

use super::metrics::{Confusion, ErrorStats};
use serde::Serialize;
use std::collections::BTreeMap;

/// Kept-point precision below this: IFST kept background.
pub const KEPT_BACKGROUND_PRECISION: f64 = 0.9;
/// Kept-point recall below this: IFST lost foreground.
pub const LOST_FOREGROUND_RECALL: f64 = 0.8;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Bucket {
    Fallback,
    KeptBackground,
    LostForeground,
    WellSegmented,
}

impl Bucket {
    pub const ALL: [Bucket; 4] =
        [Bucket::Fallback, Bucket::KeptBackground, Bucket::LostForeground, Bucket::WellSegmented];

    pub fn name(self) -> &'static str {
        match self {
            Bucket::Fallback => "fallback",
            Bucket::KeptBackground => "kept_background",
            Bucket::LostForeground => "lost_foreground",
            Bucket::WellSegmented => "well_segmented",
        }
    }

    /// The column spelling in the text table.
    pub fn short(self) -> &'static str {
        match self {
            Bucket::Fallback => "fallbk",
            Bucket::KeptBackground => "kept-bg",
            Bucket::LostForeground => "lost-fg",
            Bucket::WellSegmented => "well",
        }
    }

    /// The bucket of an instance; precision or recall that is undefined (no
    /// kept point, no foreground point) counts as below its threshold.
    pub fn of(fallback: bool, c: &Confusion) -> Bucket {
        if fallback {
            Bucket::Fallback
        } else if c.precision().is_none_or(|p| p < KEPT_BACKGROUND_PRECISION) {
            Bucket::KeptBackground
        } else if c.recall().is_none_or(|r| r < LOST_FOREGROUND_RECALL) {
            Bucket::LostForeground
        } else {
            Bucket::WellSegmented
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Bins of the fallback histograms (kept points, foreground points in the frustum).
pub const COUNT_BINS: [&str; 5] = ["0", "1", "2", "3-9", "10+"];

pub fn count_bin(n: u64) -> usize {
    match n {
        0..=2 => n as usize,
        3..=9 => 3,
        _ => 4,
    }
}

/// One bucket's instances and errors.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BucketTally {
    pub instances: u64,
    pub depth: ErrorStats,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Breakdown {
    /// Indexed like [`Bucket::ALL`].
    pub buckets: [BucketTally; 4],
    /// Fallback instances whose frustum held no lidar point at all.
    pub fallback_empty_frustum: u64,
    /// Fallback instances by IFST-kept points ([`COUNT_BINS`]).
    pub fallback_kept: [u64; 5],
    /// Fallback instances by frustum points that hit the object ([`COUNT_BINS`]).
    pub fallback_foreground: [u64; 5],
    /// Abstained instances by IFST-kept points ([`COUNT_BINS`]).
    pub abstained_kept: [u64; 5],
    /// Abstained instances by frustum points that hit the object ([`COUNT_BINS`]).
    pub abstained_foreground: [u64; 5],
}

impl Breakdown {
    /// One instance: its bucket, its errors, and for a fallback or an
    /// abstained instance its counts.
    pub fn instance(
        bucket: Bucket,
        abstained: bool,
        depth: &ErrorStats,
        frustum: u64,
        kept: u64,
        foreground: u64,
    ) -> Breakdown {
        let mut b = Breakdown::default();
        if let Some(t) = b.buckets.get_mut(bucket.index()) {
            *t = BucketTally { instances: 1, depth: *depth };
        }
        if bucket == Bucket::Fallback {
            b.fallback_empty_frustum = u64::from(frustum == 0);
            b.fallback_kept[count_bin(kept)] += 1;
            b.fallback_foreground[count_bin(foreground)] += 1;
        }
        if abstained {
            b.abstained_kept[count_bin(kept)] += 1;
            b.abstained_foreground[count_bin(foreground)] += 1;
        }
        b
    }

    pub fn merge(&mut self, o: &Breakdown) {
        for (a, b) in self.buckets.iter_mut().zip(&o.buckets) {
            a.instances += b.instances;
            a.depth.merge(&b.depth);
        }
        self.fallback_empty_frustum += o.fallback_empty_frustum;
        let hists = [
            (&mut self.fallback_kept, &o.fallback_kept),
            (&mut self.fallback_foreground, &o.fallback_foreground),
            (&mut self.abstained_kept, &o.abstained_kept),
            (&mut self.abstained_foreground, &o.abstained_foreground),
        ];
        for (mine, theirs) in hists {
            mine.iter_mut().zip(theirs).for_each(|(a, b)| *a += b);
        }
    }

    pub fn bucket(&self, b: Bucket) -> &BucketTally {
        &self.buckets[b.index()]
    }

    /// The report form; `points` is the group's count of virtual points with truth.
    pub fn metrics(&self) -> ErrorSplit {
        let points: u64 = self.buckets.iter().map(|b| b.depth.count).sum();
        let sum_abs: f64 = self.buckets.iter().map(|b| b.depth.sum_abs).sum();
        let buckets = Bucket::ALL
            .iter()
            .map(|&b| {
                let t = self.bucket(b);
                let m = BucketMetrics {
                    instances: t.instances,
                    points: t.depth.count,
                    mae_m: t.depth.mae(),
                    mae_contribution_m: (points > 0).then(|| t.depth.sum_abs / points as f64),
                    error_share: (sum_abs > 0.0).then(|| t.depth.sum_abs / sum_abs),
                    leak_rate: t.depth.leak_rate(),
                };
                (b.name().to_string(), m)
            })
            .collect();
        let hist = |h: &[u64; 5]| COUNT_BINS.iter().zip(h).map(|(k, v)| (k.to_string(), *v)).collect();
        ErrorSplit {
            buckets,
            fallback_empty_frustum: self.fallback_empty_frustum,
            fallback_kept_points: hist(&self.fallback_kept),
            fallback_foreground_points: hist(&self.fallback_foreground),
            abstained_kept_points: hist(&self.abstained_kept),
            abstained_foreground_points: hist(&self.abstained_foreground),
        }
    }
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BucketMetrics {
    pub instances: u64,
    /// Virtual points with truth.
    pub points: u64,
    /// The bucket's own MAE.
    pub mae_m: Option<f64>,
    /// Its part of the group's MAE (the buckets' parts add up to it).
    pub mae_contribution_m: Option<f64>,
    /// Its share of the group's absolute error.
    pub error_share: Option<f64>,
    pub leak_rate: Option<f64>,
}

/// The report form of a [`Breakdown`].
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ErrorSplit {
    /// By bucket name: fallback, kept_background, lost_foreground, well_segmented.
    pub buckets: BTreeMap<String, BucketMetrics>,
    pub fallback_empty_frustum: u64,
    /// Fallback instances by how many points IFST kept (bins 0, 1, 2, 3-9, 10+).
    pub fallback_kept_points: BTreeMap<String, u64>,
    /// Fallback instances by how many of their frustum points hit the object.
    pub fallback_foreground_points: BTreeMap<String, u64>,
    /// Instances abstained on (`min_confidence`) by how many points IFST kept.
    pub abstained_kept_points: BTreeMap<String, u64>,
    /// Instances abstained on by how many of their frustum points hit the
    /// object: the ones with 0-2 had too few returns for any lidar-based
    /// depth, the others were IFST's to find.
    pub abstained_foreground_points: BTreeMap<String, u64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn conf(tp: u64, fp: u64, fn_: u64) -> Confusion {
        Confusion { tp, fp, fn_, tn: 0 }
    }

    #[test]
    fn buckets_in_priority_order() {
        assert_eq!(Bucket::of(true, &conf(100, 0, 0)), Bucket::Fallback);
        // Precision 0.85 and recall 0.5: kept background wins.
        assert_eq!(Bucket::of(false, &conf(85, 15, 85)), Bucket::KeptBackground);
        assert_eq!(Bucket::of(false, &conf(90, 10, 0)), Bucket::WellSegmented);
        assert_eq!(Bucket::of(false, &conf(79, 0, 21)), Bucket::LostForeground);
        assert_eq!(Bucket::of(false, &conf(80, 0, 20)), Bucket::WellSegmented);
        // Nothing kept, or no foreground point: undefined counts as failing.
        assert_eq!(Bucket::of(false, &conf(0, 0, 5)), Bucket::KeptBackground);
        assert_eq!(Bucket::of(false, &conf(0, 4, 0)), Bucket::KeptBackground);
    }

    #[test]
    fn contributions_add_up_to_the_mae() {
        let errs = |v: &[f64]| {
            let mut e = ErrorStats::default();
            v.iter().for_each(|x| e.add(*x));
            e
        };
        let mut b = Breakdown::instance(Bucket::WellSegmented, false, &errs(&[0.1, -0.1, 0.2]), 50, 40, 45);
        b.merge(&Breakdown::instance(Bucket::KeptBackground, false, &errs(&[3.0]), 20, 10, 8));
        b.merge(&Breakdown::instance(Bucket::Fallback, false, &errs(&[1.0, 1.0]), 4, 2, 2));
        b.merge(&Breakdown::instance(Bucket::Fallback, false, &ErrorStats::default(), 0, 0, 0));
        // Abstained: no virtual points, counted by its evidence, not as a fallback.
        b.merge(&Breakdown::instance(Bucket::KeptBackground, true, &ErrorStats::default(), 6, 2, 1));
        b.merge(&Breakdown::instance(Bucket::LostForeground, true, &ErrorStats::default(), 30, 1, 12));
        let m = b.metrics();
        let total: f64 = m.buckets.values().filter_map(|x| x.mae_contribution_m).sum();
        // All errors: 0.1 0.1 0.2 3 1 1 -> 5.4 over 6 points.
        assert!((total - 0.9).abs() < 1e-12, "{total}");
        let fb = &m.buckets["fallback"];
        assert_eq!((fb.instances, fb.points), (2, 2));
        assert!((fb.error_share.unwrap() - 2.0 / 5.4).abs() < 1e-12);
        assert_eq!(m.buckets["lost_foreground"].mae_m, None);
        assert_eq!(m.fallback_empty_frustum, 1);
        assert_eq!(m.fallback_kept_points["2"], 1);
        assert_eq!(m.fallback_kept_points["0"], 1);
        assert_eq!(m.fallback_foreground_points["2"], 1);
        assert_eq!(m.abstained_kept_points["2"], 1);
        assert_eq!(m.abstained_kept_points["1"], 1);
        assert_eq!(m.abstained_foreground_points["1"], 1);
        assert_eq!(m.abstained_foreground_points["10+"], 1);
        assert_eq!(m.fallback_kept_points["1"], 0);
        assert_eq!(m.buckets["kept_background"].instances, 2);
        assert_eq!(count_bin(3), 3);
        assert_eq!(count_bin(10), 4);
    }
}

//! The metric arithmetic: a foreground/background confusion over frustum
//! points (paper eq. 12, C = 2) and depth-error accumulators. Both are plain
//! sums, so per-instance results add up to per-group and overall figures
//! without keeping per-point errors.

use serde::Serialize;

/// Errors larger than this (metres) count as leaks: a virtual point that far
/// off lies on something else (the background through a mask gap, a
/// neighbour), not on a slightly mis-estimated surface.
pub const LEAK_M: f64 = 1.0;

/// Foreground-vs-background confusion over frustum points; "positive" =
/// kept (predicted foreground), truth = the point hit the instance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Confusion {
    pub tp: u64,
    pub fp: u64,
    pub fn_: u64,
    pub tn: u64,
}

impl Confusion {
    pub fn add(&mut self, truth_fg: bool, kept: bool) {
        match (truth_fg, kept) {
            (true, true) => self.tp += 1,
            (false, true) => self.fp += 1,
            (true, false) => self.fn_ += 1,
            (false, false) => self.tn += 1,
        }
    }

    pub fn merge(&mut self, o: &Confusion) {
        self.tp += o.tp;
        self.fp += o.fp;
        self.fn_ += o.fn_;
        self.tn += o.tn;
    }

    pub fn total(&self) -> u64 {
        self.tp + self.fp + self.fn_ + self.tn
    }

    /// IoU of the foreground class; `None` when the class is absent from
    /// both truth and prediction (0/0).
    pub fn iou_foreground(&self) -> Option<f64> {
        ratio(self.tp, self.tp + self.fp + self.fn_)
    }

    /// IoU of the background class: its TP is our TN, its FP our FN, its FN our FP.
    pub fn iou_background(&self) -> Option<f64> {
        ratio(self.tn, self.tn + self.fn_ + self.fp)
    }

    /// Eq. 12 with C = 2, averaged over the classes that are defined (a
    /// group with no background points anywhere has only the foreground term).
    pub fn miou(&self) -> Option<f64> {
        let ious: Vec<f64> = [self.iou_foreground(), self.iou_background()].into_iter().flatten().collect();
        (!ious.is_empty()).then(|| ious.iter().sum::<f64>() / ious.len() as f64)
    }

    /// Share of kept points that are foreground.
    pub fn precision(&self) -> Option<f64> {
        ratio(self.tp, self.tp + self.fp)
    }

    /// Share of foreground points that were kept.
    pub fn recall(&self) -> Option<f64> {
        ratio(self.tp, self.tp + self.fn_)
    }
}

/// `num / den`, `None` for an empty denominator.
pub fn ratio(num: u64, den: u64) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// Running sums of depth errors (prediction minus truth, metres).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorStats {
    pub count: u64,
    pub sum_abs: f64,
    pub sum_sq: f64,
    /// Errors with `|e| > LEAK_M`.
    pub leaks: u64,
}

impl ErrorStats {
    pub fn add(&mut self, error: f64) {
        self.count += 1;
        self.sum_abs += error.abs();
        self.sum_sq += error * error;
        if error.abs() > LEAK_M {
            self.leaks += 1;
        }
    }

    pub fn merge(&mut self, o: &ErrorStats) {
        self.count += o.count;
        self.sum_abs += o.sum_abs;
        self.sum_sq += o.sum_sq;
        self.leaks += o.leaks;
    }

    pub fn mae(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum_abs / self.count as f64)
    }

    pub fn rmse(&self) -> Option<f64> {
        (self.count > 0).then(|| (self.sum_sq / self.count as f64).sqrt())
    }

    pub fn leak_rate(&self) -> Option<f64> {
        ratio(self.leaks, self.count)
    }

    /// The serialisable summary.
    pub fn summary(&self) -> ErrorSummary {
        ErrorSummary { points: self.count, mae_m: self.mae(), rmse_m: self.rmse(), leak_rate: self.leak_rate() }
    }
}

/// What a report shows of an [`ErrorStats`]; `null`s where nothing was measured.
#[derive(Clone, Copy, Debug, Serialize, PartialEq)]
pub struct ErrorSummary {
    pub points: u64,
    pub mae_m: Option<f64>,
    pub rmse_m: Option<f64>,
    /// Share of `points` with |error| > 1 m.
    pub leak_rate: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn miou_on_a_hand_made_confusion() {
        // TP 6, FP 2, FN 1, TN 3: fg IoU 6/9, bg IoU 3/6, mIoU (2/3 + 1/2) / 2 = 7/12.
        let c = Confusion { tp: 6, fp: 2, fn_: 1, tn: 3 };
        assert!(close(c.iou_foreground(), 6.0 / 9.0));
        assert!(close(c.iou_background(), 0.5));
        assert!(close(c.miou(), 7.0 / 12.0));
        assert!(close(c.precision(), 0.75));
        assert!(close(c.recall(), 6.0 / 7.0));
        assert_eq!(c.total(), 12);
    }

    #[test]
    fn confusion_counts_and_merges() {
        let mut a = Confusion::default();
        for (t, k) in [(true, true), (true, false), (false, true), (false, false), (true, true)] {
            a.add(t, k);
        }
        assert_eq!(a, Confusion { tp: 2, fp: 1, fn_: 1, tn: 1 });
        let mut b = Confusion { tp: 1, ..Confusion::default() };
        b.merge(&a);
        assert_eq!(b, Confusion { tp: 3, fp: 1, fn_: 1, tn: 1 });
    }

    #[test]
    fn keep_everything_scores_half_the_foreground_share() {
        // Keeping all 10 points, 8 of them foreground: fg IoU 0.8, bg IoU 0, mIoU 0.4.
        let c = Confusion { tp: 8, fp: 2, fn_: 0, tn: 0 };
        assert!(close(c.miou(), 0.4));
        assert!(close(c.recall(), 1.0));
        // All points foreground: background is undefined, mIoU is the fg IoU alone.
        let all_fg = Confusion { tp: 5, ..Confusion::default() };
        assert_eq!(all_fg.iou_background(), None);
        assert!(close(all_fg.miou(), 1.0));
        assert_eq!(Confusion::default().miou(), None);
        assert_eq!(Confusion::default().precision(), None);
    }

    #[test]
    fn mae_rmse_and_leaks() {
        let mut e = ErrorStats::default();
        for v in [0.5, -1.5, 2.0, 0.0] {
            e.add(v);
        }
        // |e|: 0.5 1.5 2 0 -> MAE 1.0; e^2: 0.25 2.25 4 0 -> RMSE sqrt(6.5 / 4).
        assert!(close(e.mae(), 1.0));
        assert!(close(e.rmse(), (6.5f64 / 4.0).sqrt()));
        assert!(close(e.leak_rate(), 0.5));
        let mut m = ErrorStats::default();
        m.merge(&e);
        m.merge(&e);
        assert_eq!(m.count, 8);
        assert!(close(m.mae(), 1.0));
        assert_eq!(ErrorStats::default().summary().mae_m, None);
        // Exactly 1 m is not a leak.
        let mut one = ErrorStats::default();
        one.add(-1.0);
        assert_eq!(one.leaks, 0);
    }
}

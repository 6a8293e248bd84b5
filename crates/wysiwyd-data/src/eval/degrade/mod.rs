//! `wysiwyd eval --degrade-curve`: which instances should keep the learned
//! path when a frame's model time is short (issue 11, item 2), measured.
//!
//! Every instance is run both ways, by the learned path (`wysiwyd`) and by
//! `nearest`, and scored against the dense truth (sum of absolute depth
//! errors and vertices with truth, [`Errors`]). Instances are independent in
//! the pipeline, so a degraded frame's error is exactly the learned errors of
//! the instances that kept the learned path plus the `nearest` errors of the
//! rest. With each instance's size as admission sees it
//! (`FrameWork::sizes`) and its model cost (per-bucket per-instance times,
//! [`cost`]), every selection rule ([`select`]) is replayed for a sweep of
//! per-frame budgets, and the frames' pooled MAE is the curve. A gain table
//! can be fitted on another split ([`fit`]) and compared as a rule.

pub mod collect;
pub mod cost;
pub mod fit;
pub mod select;

pub use cost::{BucketTime, CostTable};
pub use fit::{Column, GainTable};
pub use select::{curve, CurvePoint, Fitted, Rule};

/// Depth errors of one instance under one method: what pooling needs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Errors {
    /// Sum of |depth error| over the virtual points with truth, metres.
    pub sum_abs: f64,
    /// Virtual points with truth.
    pub count: u64,
}

impl Errors {
    pub fn add(&mut self, o: Errors) {
        self.sum_abs += o.sum_abs;
        self.count += o.count;
    }

    pub fn mae(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum_abs / self.count as f64)
    }
}

/// The columns of [`CurveInstance::csv_row`].
pub const INSTANCE_CSV_HEADER: &str = "frame,instance,class,depth_m,ifst_points,mdc_vertices,off_share,cost_ms,\
learned_sum_abs_m,learned_points,nearest_sum_abs_m,nearest_points";

/// One instance as the curve replays it.
#[derive(Clone, Debug, PartialEq)]
pub struct CurveInstance {
    pub frame: String,
    pub instance: u64,
    pub class: String,
    /// Median camera depth of the frustum (`InstanceSize::depth_m`).
    pub depth_m: f32,
    /// IFST input points (`InstanceSize::ifst_points`).
    pub ifst_points: usize,
    /// MDCNet vertices at most (`InstanceSize::mdc_vertices`).
    pub mdc_vertices: usize,
    /// Share of the frustum's points off its median depth (`InstanceSize::off_share`).
    pub off_share: f32,
    /// Model time of its learned path, ms ([`CostTable::ms`]).
    pub cost_ms: f64,
    pub learned: Errors,
    pub nearest: Errors,
}

impl CurveInstance {
    /// One CSV row (see [`INSTANCE_CSV_HEADER`]).
    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{:.3},{},{},{:.4},{:.4},{:.5},{},{:.5},{}",
            self.frame,
            self.instance,
            self.class,
            self.depth_m,
            self.ifst_points,
            self.mdc_vertices,
            self.off_share,
            self.cost_ms,
            self.learned.sum_abs,
            self.learned.count,
            self.nearest.sum_abs,
            self.nearest.count
        )
    }

    /// What the learned path saves over `nearest`, summed metres (the
    /// oracle's gain; the fitted tables estimate it).
    pub fn gain(&self) -> f64 {
        self.nearest.sum_abs - self.learned.sum_abs
    }
}

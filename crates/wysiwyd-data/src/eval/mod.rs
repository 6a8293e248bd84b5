//! `wysiwyd eval`: the quality report. Frames run through the service's own
//! pipeline (`Core::densify`, in process) and are scored against truth.
//!
//! On synthetic frames (exact visible-part depth per pixel, the instance
//! each lidar point hit):
//! - segmentation of the frustum points: mIoU as paper eq. 12 (C = 2,
//!   foreground = the point hit this instance), precision and recall of the
//!   kept points; the geometric methods have no segmentation step and are
//!   scored as keeping every frustum point;
//! - depth of every virtual point, projected back to its pixel and compared
//!   with the truth there: MAE, RMSE, leak rate (|error| > 1 m), the same on
//!   the boundary band (the mask minus its 3 px erosion), the virtual points
//!   with no truth at their pixel (the mask bleeding past the object) counted
//!   apart, and the share inside the label's 3D box (+0.2 m);
//! - everything overall and split by class, distance (label camera depth
//!   0-20, 20-40, 40+ m) and occlusion level, per method and per mask kind;
//! - each group's depth error split into fallbacks, IFST mistakes (kept
//!   background, lost foreground) and the depth error of well-segmented
//!   instances ([`breakdown`]), and the worst instances by MAE ([`worst`]);
//! - what each `min_confidence` level would give, abstained instances and
//!   the surface left unserved against the error removed ([`confidence`]).
//!
//! On frames without dense truth (KITTI with box-derived masks), the
//! leave-out test ([`leave_out`]).
//!
//! Sums, not per-point lists, are kept, so a group's figures are exact
//! pooled values (all points of the group), not means of per-instance means.

pub mod band;
pub mod breakdown;
pub mod confidence;
pub mod dataset;
pub mod degrade;
pub mod groups;
pub mod leave_out;
pub mod metrics;
pub mod report;
pub mod run;
pub mod score;
pub mod worst;

pub use dataset::{from_synth, load_kitti_frame, load_synth_frame, EvalFrame, EvalInstance, MaskChoice};
pub use report::Report;
pub use run::{dense_frame, leave_out_frame, Record, Run};

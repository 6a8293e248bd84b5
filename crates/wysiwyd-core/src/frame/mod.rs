//! The core's view of a request and its result, independent of transport.
//! gRPC and HTTP decode into [`Frame`] and encode from [`FrameResult`].

use crate::geometry::Calibration;
use crate::masks::Mask;
use std::time::Instant;

pub use crate::geometry::Point;
pub(crate) use confidence::sigmoid;
pub use confidence::Confidence;
pub use deadline::Deadline;
pub use like::FrameLike;
pub use method::Method;
pub use stages::{Stage, StageTimings};

mod confidence;
mod deadline;
mod like;
mod method;
mod stages;

#[derive(Clone, Debug)]
pub struct Instance {
    pub id: u64,
    pub class_name: String,
    pub score: f32,
    pub mask: Mask,
}

#[derive(Clone, Debug, Default)]
pub struct Options {
    pub method: Method,
    /// Absolute deadline; model work that has not started by then is rejected.
    pub deadline: Option<Instant>,
    pub return_merged: bool,
    pub return_kept: bool,
    /// 0: virtual points at the method's vertex lattice only (at most
    /// `MDC_MAX_VERTICES` per instance). k >= 1: every k-th mask pixel in x
    /// and y gets one, its depth filled in from the lattice
    /// (`pipeline::fill`; 1 = every mask pixel).
    pub pixel_stride: u32,
    /// The frame may be degraded under load (some instances served by
    /// `nearest`) rather than refused; see `config::OverloadPolicy`.
    pub allow_degrade: bool,
    /// Learned-path instances whose [`Confidence`] score is below this are
    /// answered with no virtual points (`abstained`); None = the server's
    /// `CoreConfig::min_confidence`, 0 = never abstain.
    pub min_confidence: Option<f32>,
    /// Virtual points within this many pixels of the instance mask's edge
    /// are not returned (`masks::erode`); None = the server's
    /// `CoreConfig::edge_trim_px`, 0 = keep them all.
    pub edge_trim_px: Option<u32>,
}

/// A decoded, validated frame.
#[derive(Clone, Debug)]
pub struct Frame {
    pub frame_id: String,
    pub points: Vec<Point>,
    pub calib: Calibration,
    pub image_width: u32,
    pub image_height: u32,
    pub instances: Vec<Instance>,
    pub options: Options,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct InstanceResult {
    pub id: u64,
    pub class_name: String,
    /// The method that produced `virtual_points` (after any fallback).
    pub method: Method,
    /// Why the requested method was not used, or why the result is empty.
    pub fallback_reason: Option<String>,
    /// Virtual points in the lidar frame (intensity = the configured value).
    pub virtual_points: Vec<Point>,
    /// IFST-kept real points (filled when the request asks for them).
    pub kept_points: Vec<Point>,
    pub kept_count: usize,
    pub frustum_count: usize,
    /// How far the lidar backs the learned answer; None where IFST did not
    /// run on the instance (geometric methods, empty frustums, late IFST).
    pub confidence: Option<Confidence>,
    /// Answered with no virtual points because `confidence` was below the
    /// request's minimum (`fallback_reason` says so).
    pub abstained: bool,
    /// Virtual points left out because they were within `edge_trim_px` of
    /// the mask's edge (`FrameWork::trim_edges`).
    pub edge_trimmed: usize,
    /// Kept points left to another instance's surface (`pipeline::claims`).
    pub released: usize,
}

#[derive(Clone, Debug, Default)]
pub struct FrameResult {
    pub frame_id: String,
    pub instances: Vec<InstanceResult>,
    /// Original points plus virtual points with a flag channel
    /// (x, y, z, intensity, 0 real / 1 virtual), when asked for.
    pub merged: Option<Vec<[f32; 5]>>,
    pub timings: StageTimings,
}

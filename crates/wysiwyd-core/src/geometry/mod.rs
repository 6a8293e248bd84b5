//! Geometry shared by every stage: points, calibration and projection, KITTI files.

mod calib;
pub mod kitti;

pub use calib::{Calibration, KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM, MIN_DEPTH_M};

/// One lidar point in the lidar frame: x, y, z, intensity.
pub type Point = [f32; 4];

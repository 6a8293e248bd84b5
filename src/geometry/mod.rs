//! Geometry shared by every stage: calibration and projection, KITTI files.

mod calib;
pub mod kitti;

pub use calib::{Calibration, KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM, MIN_DEPTH_M};

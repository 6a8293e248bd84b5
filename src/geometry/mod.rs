//! Geometry shared by every stage: calibration and projection, KITTI files.

mod calib;
pub mod kitti;

pub use calib::{Calibration, MIN_DEPTH_M};

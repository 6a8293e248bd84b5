//! Synthetic KITTI-like scenes with exact visible-part ground truth: the
//! data the models train on and the metrics are measured on.
//!
//! A frame is a street scene (sloped, bumpy ground; a road with lanes,
//! curbs and sidewalks; facades, poles, trees, signs, street furniture; cars,
//! vans, trucks, pedestrians and cyclists built from convex pieces) that is
//! ray-cast with parry3d twice: by a simulated HDL-64E (64 beams, +2.0 to
//! -24.9 degrees, 0.17 degree azimuth step, full 360 degree sweep, mounted
//! 1.73 m up, 2 cm range noise, dropouts, no return past 120 m) and by the
//! KITTI P2 camera (1242 x 375) through every pixel centre of every object's
//! projected box. A pixel belongs to an object's clean mask when its first
//! hit is that object, and its exact depth is that hit's camera-frame z.
//!
//! # Output layout (`write_dataset`, `write_reference`)
//!
//! ```text
//! out/
//!   synth.json                 generator version, split, seed, frame count, per-frame seeds
//!   velodyne/NNNNNN.bin        float32 x, y, z, intensity (lidar frame), full sweep, ring-major
//!   velodyne_instance/NNNNNN.bin  uint16 LE per point: instance id it hit, 0 = background
//!   calib/NNNNNN.txt           KITTI calib (P0..P3 = P2, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo)
//!   label_2/NNNNNN.txt         KITTI labels: type, truncated, occluded (0/1/2), alpha,
//!                              bbox (unoccluded silhouette, clipped), h w l, location, rotation_y
//!   masks/NNNNNN.json          COCO: images [{file_name NNNNNN.png}], annotations with
//!                              compressed-RLE `segmentation` (noisy, segmenter-like),
//!                              `clean_segmentation` (exact visible part), category_id,
//!                              score, id (= instance id), image_id (= frame index), bbox and
//!                              area (of the noisy mask); categories Car 1, Pedestrian 2,
//!                              Cyclist 3, Van 4, Truck 5
//!   depth_2/NNNNNN.png         uint16, metres * 256, 0 = no truth (the KITTI depth-completion
//!                              encoding): exact depth of every clean-mask pixel
//!   instance_2/NNNNNN.png      uint16 instance id of every clean-mask pixel, 0 = none
//!   image_2/NNNNNN.png         optional (`--images`): shaded RGB rendering
//! ```
//!
//! Instances are the objects with at least [`frame::MIN_VISIBLE_PIXELS`]
//! visible pixels, at least [`frame::MIN_VISIBLE_FRACTION`] of their
//! silhouette visible, and a camera depth up to [`frame::MAX_LABEL_DEPTH_M`],
//! numbered 1.. nearest first. The occlusion level comes from the visible
//! share of the object's unoccluded silhouette (cast against the object
//! alone): 0 from 90 %, 1 from 50 %, 2 below. Truncation is the share of the
//! projected 3D box outside the image.
//!
//! # Determinism
//!
//! Frame `i` of `(split, seed)` draws everything from ChaCha8 streams seeded
//! by [`seeds::frame_seed`]`(split, seed, i)`; nothing iterates a hash map
//! and frames are independent, so the same arguments give the same bytes
//! whatever the thread count. Splits hash distinct salts, so no train or val
//! frame can equal a test frame.

pub mod camera;
pub mod clutter;
pub mod frame;
pub mod layout;
pub mod lidar;
pub mod noise;
pub mod parts;
pub mod people;
pub mod reference;
pub mod scene;
pub mod seeds;
pub mod vehicles;
pub mod write;

pub use frame::{generate_frame, generate_frame_with, FrameOptions, SynthFrame, SynthInstance};
pub use reference::reference_frame;
pub use scene::ObjectClass;
pub use seeds::{frame_seed, Split};
pub use write::{write_dataset, write_reference, SynthConfig};
pub mod par;

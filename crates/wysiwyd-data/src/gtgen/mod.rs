//! `wysiwyd gtgen`: dense visible-part depth truth for real frames (paper
//! section III-B), from labelled 3D boxes, instance masks and the lidar.
//!
//! For every labelled object with a mask:
//! 1. its lidar points inside its 3D box, in the box frame ([`object`]);
//! 2. mirrored about the box's vertical symmetry plane (A);
//! 3. completed from the donor B that minimises eq. 1 over a pool of all
//!    the run's objects with more than 20 points (10 for pedestrians and
//!    cyclists), fitted onto A's box ([`donor`], which documents `H`, the
//!    mask term, and where it departs from the paper);
//! 4. the convex hull of `p_A + p_B`, grown by `alpha` (1.2 for masks under
//!    2000 pixels, else 1.05) about its centre ([`hull`]);
//! 5. every mask pixel's camera ray (P2, R0_rect, Tr_velo_to_cam) cast
//!    against it: the first hit's camera z is the pixel's depth.
//!
//! Objects with no lidar point in their box get no truth (counted). No
//! inter-object occlusion test is made: a mask holds only the object's
//! visible pixels, so the first hit on the object's own hull is the depth of
//! what that pixel shows. Where two masks overlap, the nearer depth is kept.
//!
//! The output is the layout `wysiwyd synth` writes ([`write`]): velodyne
//! (the input points), velodyne_instance (in box and in mask), calib,
//! label_2 (unchanged), masks (COCO, annotation id = label line + 1,
//! `segmentation` = the mask given, `clean_segmentation` = the pixels that
//! got a depth), depth_2 (metres x 256), instance_2, and gtgen.json.

pub mod donor;
pub mod generate;
pub mod hull;
pub mod object;
pub mod score;
pub mod source;
pub mod write;

pub use generate::{build_pool, frame_truth, AlphaMode, FrameTruth, GtgenConfig, ObjectTruth, Outcome};
pub use source::{GtInstance, MaskSource};

//! Frame sources on disk: COCO instance files and masks derived from KITTI's
//! labelled 3D boxes, turned into the core's [`crate::frame::Instance`]s.

pub mod coco;
pub mod from_boxes;

//! On synthetic frames, the masks that real frames get from their boxes.
//!
//! Real KITTI frames have no segmenter masks, so the real-frame figures run
//! on masks derived from the labelled boxes (`--masks-from-boxes`: the
//! dilated convex hull of the projected lidar points inside each box). Such
//! a hull spans whatever background is seen between the object's points
//! (the gap between a pedestrian's legs, the road under a car's body, the
//! ground returns inside the box's footprint), so it holds far more
//! background than a segmenter's mask does. A synthetic frame has the same
//! labelled boxes, so it can be given the same masks, from the same code
//! (`from_boxes::box_mask`): that separates what the derived masks cost
//! from what real data costs, and lets training see such masks.

use std::collections::BTreeMap;
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::kitti::Label;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;
use wysiwyd_core::sources::from_boxes::{box_mask, DEFAULT_DILATE_PX};

/// Per instance id of `boxes`, the mask `--masks-from-boxes` derives from
/// its labelled box. As on real frames, a box with fewer than
/// `from_boxes::MIN_BOX_POINTS` points, or none on the image, gets none.
pub fn derived_masks<'a>(
    points: &[Point],
    calib: &Calibration,
    image_w: u32,
    image_h: u32,
    boxes: impl IntoIterator<Item = (u32, &'a Label)>,
) -> anyhow::Result<BTreeMap<u32, Mask>> {
    let camera = calib.points_to_camera(points);
    let mut out = BTreeMap::new();
    for (id, label) in boxes {
        let mask = box_mask(calib, &camera, label, DEFAULT_DILATE_PX, image_w, image_h)
            .map_err(|e| anyhow::anyhow!("instance {id}: {e}"))?;
        if let Some(m) = mask {
            out.insert(id, m);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{generate_frame, Split, SynthFrame};

    fn derived(f: &SynthFrame) -> BTreeMap<u32, Mask> {
        let boxes = f.instances.iter().map(|i| (i.id, &i.label));
        derived_masks(&f.points, &f.calibration, f.image_w, f.image_h, boxes).unwrap()
    }

    #[test]
    fn every_object_point_in_its_box_and_on_the_image_is_inside_its_derived_mask() {
        let f = generate_frame(2, 0, Split::Val);
        let masks = derived(&f);
        assert!(masks.len() >= 5, "only {} derived masks", masks.len());
        let mut checked = 0;
        for (p, &id) in f.points.iter().zip(&f.point_instance).filter(|(_, &id)| id != 0) {
            let (Some(mask), Some(inst)) =
                (masks.get(&u32::from(id)), f.instances.iter().find(|i| i.id == u32::from(id)))
            else {
                continue;
            };
            let c = f.calibration.lidar_to_camera([p[0], p[1], p[2]]);
            let Some((u, v)) = f.calibration.camera_to_pixel(c) else { continue };
            let on_image = u >= 0.0 && v >= 0.0 && u < f64::from(f.image_w) && v < f64::from(f.image_h);
            if on_image && inst.label.contains_camera_point(c, 0.0) {
                assert!(mask.contains_uv(u, v), "instance {id}: point at ({u:.1}, {v:.1}) outside its mask");
                checked += 1;
            }
        }
        assert!(checked > 1000, "{checked}");
    }

    #[test]
    fn a_derived_mask_spans_more_background_than_the_segmenter_mask() {
        // The hull covers the gaps between an object's points: summed over a
        // frame, the derived masks hold more pixels off the visible part
        // than the segmenter-like masks do.
        let f = generate_frame(2, 0, Split::Val);
        let masks = derived(&f);
        let off =
            |m: &Mask, clean: &Mask| m.pixels().filter(|&(x, y)| !clean.contains(i64::from(x), i64::from(y))).count();
        let (mut derived_off, mut noisy_off) = (0, 0);
        for inst in f.instances.iter() {
            if let Some(m) = masks.get(&inst.id) {
                derived_off += off(m, &inst.clean);
                noisy_off += off(&inst.noisy, &inst.clean);
            }
        }
        assert!(derived_off > noisy_off, "derived {derived_off} vs noisy {noisy_off} pixels off the object");
    }

    #[test]
    fn a_box_with_too_few_points_gets_no_mask() {
        let f = generate_frame(2, 0, Split::Val);
        let mut far = f.instances.first().unwrap().label.clone();
        far.location = [0.0, 1.6, 500.0]; // 500 m ahead: no lidar point inside
        let masks = derived_masks(&f.points, &f.calibration, f.image_w, f.image_h, [(7, &far)]).unwrap();
        assert!(masks.is_empty());
    }
}

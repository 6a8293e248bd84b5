//! DERIVED instance masks for frames that have labelled 3D boxes but no
//! segmenter output (KITTI `label_2` without masks).
//!
//! These are **not** segmenter masks: each is the convex hull of the
//! projected lidar points inside a labelled 3D box, grown by a few pixels.
//! They follow the lidar's coverage (a hull of sparse points misses the
//! object's unscanned parts and spans any background seen between its
//! points), so they are for exercising the pipeline on real frames and for
//! the leave-out evaluation, not for judging IFST against real segmenter
//! noise.

use crate::error::{Error, Result};
use crate::frame::Instance;
use crate::geometry::kitti::{KittiFrame, Label};
use crate::geometry::Calibration;
use crate::masks::rasterize_polygons;
use crate::masks::Mask;

/// Growth of the hull, in pixels (a disk of this radius). Two pixels
/// roughly restore the silhouette lost between the hull and the true
/// outline at KITTI resolution without swallowing much background.
pub const DEFAULT_DILATE_PX: u32 = 2;

/// Boxes with fewer lidar points than this get no mask: a hull of a
/// handful of points is mostly noise, and the pipeline would have too
/// little lidar on the object to densify from anyway.
pub const MIN_BOX_POINTS: usize = 5;

/// The largest dilation accepted; beyond it the mask is mostly background.
pub const MAX_DILATE_PX: u32 = 64;

/// One derived mask per label that is not `DontCare`, has at least
/// [`MIN_BOX_POINTS`] lidar points inside its 3D box and at least one of
/// them on the image. Instance id = the label's index (line) in the file,
/// class = the label type, score 1.0.
pub fn masks_from_boxes(frame: &KittiFrame, dilate_px: u32) -> Result<Vec<Instance>> {
    if dilate_px > MAX_DILATE_PX {
        return Err(Error::invalid("dilate_px", format!("{dilate_px} px is above the {MAX_DILATE_PX} px limit")));
    }
    let calib = frame.calib.to_calibration()?;
    let camera = calib.points_to_camera(&frame.points);
    let mut out = Vec::new();
    for (idx, label) in frame.labels.iter().enumerate().filter(|(_, l)| !l.is_dont_care()) {
        let Some(mask) = box_mask(&calib, &camera, label, dilate_px, frame.image_width, frame.image_height)? else {
            continue;
        };
        out.push(Instance { id: idx as u64, class_name: label.kind.clone(), score: 1.0, mask });
    }
    Ok(out)
}

/// The derived mask of one labelled box: the hull of the projected
/// `camera` points (`Calibration::points_to_camera`) inside it, dilated by `dilate_px`; `None` when the box
/// holds fewer than [`MIN_BOX_POINTS`] points or none lands on the image.
pub fn box_mask(
    calib: &Calibration,
    camera: &[[f64; 3]],
    label: &Label,
    dilate_px: u32,
    image_w: u32,
    image_h: u32,
) -> Result<Option<Mask>> {
    let inside: Vec<[f64; 3]> = camera.iter().copied().filter(|c| label.contains_camera_point(*c, 0.0)).collect();
    if inside.len() < MIN_BOX_POINTS {
        return Ok(None);
    }
    let pixels: Vec<(f64, f64)> = inside.iter().filter_map(|c| calib.camera_to_pixel(*c)).collect();
    let mask = hull_mask(&pixels, dilate_px, image_w, image_h)?;
    Ok((!mask.is_empty()).then_some(mask))
}

/// Rasterised convex hull of `uv` plus the pixel of every point (so a
/// degenerate, collinear hull still marks its points), dilated by a disk of
/// radius `r`, clipped to the image.
pub fn hull_mask(uv: &[(f64, f64)], r: u32, image_w: u32, image_h: u32) -> Result<Mask> {
    let hull = convex_hull(uv);
    let base = if hull.len() >= 3 {
        let xy: Vec<f32> = hull.iter().flat_map(|&(u, v)| [u as f32, v as f32]).collect();
        rasterize_polygons(&[xy], image_w, image_h)?
    } else {
        Mask::empty()
    };
    let in_image = |&(u, v): &(f64, f64)| {
        let (x, y) = (u.floor(), v.floor());
        (x >= 0.0 && y >= 0.0 && x < f64::from(image_w) && y < f64::from(image_h)).then_some((x as u32, y as u32))
    };
    let point_px: Vec<(u32, u32)> = uv.iter().filter_map(in_image).collect();

    // Working box: everything set so far, grown by r, clipped to the image.
    let mut set: Vec<(u32, u32)> = base.pixels().chain(point_px.iter().copied()).collect();
    let Some(&(fx, fy)) = set.first() else { return Ok(Mask::empty()) };
    let (mut x0, mut y0, mut x1, mut y1) = (fx, fy, fx, fy);
    for &(x, y) in &set {
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let (x0, y0) = (x0.saturating_sub(r), y0.saturating_sub(r));
    let (x1, y1) = ((x1 + r + 1).min(image_w), (y1 + r + 1).min(image_h)); // exclusive
    let (w, h) = (x1 - x0, y1 - y0);
    let mut bits = vec![false; w as usize * h as usize];
    set.sort_unstable();
    set.dedup();
    let ri = i64::from(r);
    let offsets: Vec<(i64, i64)> = (-ri..=ri)
        .flat_map(|dy| (-ri..=ri).map(move |dx| (dx, dy)))
        .filter(|(dx, dy)| dx * dx + dy * dy <= ri * ri)
        .collect();
    for &(x, y) in &set {
        for &(dx, dy) in &offsets {
            let (cx, cy) = (i64::from(x) + dx - i64::from(x0), i64::from(y) + dy - i64::from(y0));
            if cx >= 0 && cy >= 0 && cx < i64::from(w) && cy < i64::from(h) {
                if let Some(b) = bits.get_mut(cy as usize * w as usize + cx as usize) {
                    *b = true;
                }
            }
        }
    }
    Ok(Mask::from_crop(x0, y0, w, h, bits)?.tightened())
}

/// Andrew's monotone chain; counter-clockwise in (u, v), no repeated or
/// collinear vertices. Fewer than 3 points back when the input is degenerate.
fn convex_hull(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut p: Vec<(f64, f64)> = points.iter().copied().filter(|(u, v)| u.is_finite() && v.is_finite()).collect();
    p.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0);
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * p.len());
    for pass in [false, true] {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> =
            if pass { Box::new(p.iter().rev()) } else { Box::new(p.iter()) };
        for &q in iter {
            while hull.len() >= start + 2 {
                let (Some(&a), Some(&b)) = (hull.get(hull.len() - 2), hull.last()) else { break };
                if cross(a, b, q) > 0.0 {
                    break;
                }
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop(); // the last point of each chain starts the other
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn hull_of_a_square_with_inner_points() {
        let pts = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (2.0, 2.0), (1.0, 3.0), (2.0, 0.0)];
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 4, "{h:?}");
        for c in [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)] {
            assert!(h.contains(&c));
        }
        assert_eq!(convex_hull(&[(1.0, 1.0), (2.0, 2.0), (3.0, 3.0)]).len(), 2);
        assert_eq!(convex_hull(&[(1.0, 1.0), (1.0, 1.0)]).len(), 1);
    }

    #[test]
    fn hull_mask_dilates_and_clips() {
        // Square hull [2, 6) x [2, 6): 16 pixels; a 1 px disk adds one ring without corners.
        let pts = [(2.0, 2.0), (6.0, 2.0), (6.0, 6.0), (2.0, 6.0)];
        let m0 = hull_mask(&pts, 0, 20, 20).unwrap();
        // The corner points' own pixels add (6, 2), (6, 6), (2, 6).
        assert_eq!(m0.pixel_count(), 16 + 3);
        let m1 = hull_mask(&[(2.0, 2.0), (5.9, 2.0), (5.9, 5.9), (2.0, 5.9)], 1, 20, 20).unwrap();
        assert_eq!(m1.pixel_count(), 16 + 4 * 4);
        // Collinear points still give a mask; clipping at the image edge.
        let line = hull_mask(&[(0.5, 0.5), (1.5, 0.5), (2.5, 0.5)], 1, 3, 3).unwrap();
        assert_eq!((line.x0, line.y0, line.width, line.height), (0, 0, 3, 2));
        assert!(hull_mask(&[(-5.0, -5.0), (-4.0, -5.0), (-4.0, -4.0)], 2, 10, 10).unwrap().is_empty());
    }

    #[test]
    fn kitti_000001_gets_masks_for_its_objects() {
        let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitti/training"));
        if !root.join("velodyne/000001.bin").exists() {
            eprintln!("skipping: KITTI frames not found at {}", root.display());
            return;
        }
        let frame = KittiFrame::load(root, "000001").unwrap();
        let inst = masks_from_boxes(&frame, DEFAULT_DILATE_PX).unwrap();
        let kinds: Vec<&str> = inst.iter().map(|i| i.class_name.as_str()).collect();
        assert_eq!(kinds, ["Truck", "Car", "Cyclist"]);
        assert_eq!(inst.iter().map(|i| i.id).collect::<Vec<_>>(), [0, 1, 2]);
        let calib = frame.calib.to_calibration().unwrap();
        for i in &inst {
            let label = &frame.labels[i.id as usize];
            let m = &i.mask;
            m.check_in_image(frame.image_width, frame.image_height).unwrap();
            let b = m.bbox().unwrap();
            // The derived box overlaps the labelled 2D box well.
            let [l, t, r, btm] = label.bbox;
            let ix = (r.min(b.x_max as f64) - l.max(b.x_min as f64)).max(0.0);
            let iy = (btm.min(b.y_max as f64) - t.max(b.y_min as f64)).max(0.0);
            let inter = ix * iy;
            let union = (r - l) * (btm - t) + (b.width() * b.height()) as f64 - inter;
            let iou = inter / union;
            let box_area = (r - l) * (btm - t);
            let grow = DEFAULT_DILATE_PX as f64 + 1.0;
            let in_label_box = m
                .pixels()
                .filter(|&(x, y)| {
                    let (x, y) = (x as f64 + 0.5, y as f64 + 0.5);
                    x >= l - grow && x <= r + grow && y >= t - grow && y <= btm + grow
                })
                .count() as f64
                / m.pixel_count() as f64;
            eprintln!(
                "{} id {}: {} px, box {:?}, label box area {box_area:.0}, iou {iou:.2}, in label box {in_label_box:.3}",
                i.class_name,
                i.id,
                m.pixel_count(),
                b
            );
            assert!(in_label_box > 0.95, "{}: {in_label_box}", i.class_name);
            assert!(m.pixel_count() >= 50 && (m.pixel_count() as f64) < 1.2 * box_area, "{}", i.class_name);
            // The box's own projected points fall in the mask.
            let px: Vec<(f64, f64)> = frame
                .points
                .iter()
                .map(|p| calib.lidar_to_camera([p[0], p[1], p[2]]))
                .filter(|c| label.contains_camera_point(*c, 0.0))
                .filter_map(|c| calib.camera_to_pixel(c))
                .collect();
            let hit = px.iter().filter(|(u, v)| m.contains_uv(*u, *v)).count();
            eprintln!("  {} of {} box points inside", hit, px.len());
            assert!(px.len() >= MIN_BOX_POINTS && hit * 10 >= px.len() * 9);
            // Well-scanned objects cover most of their labelled box; the far,
            // side-on Car (9 points at 58 m) only covers its scanned strip.
            if px.len() >= 15 {
                assert!(iou > 0.6, "{}: iou {iou}", i.class_name);
            }
        }
    }

    #[test]
    fn kitti_000008_near_and_truncated_cars() {
        let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitti/training"));
        if !root.join("velodyne/000008.bin").exists() {
            eprintln!("skipping: KITTI frames not found at {}", root.display());
            return;
        }
        let frame = KittiFrame::load(root, "000008").unwrap();
        let inst = masks_from_boxes(&frame, DEFAULT_DILATE_PX).unwrap();
        for i in &inst {
            let [l, t, r, b] = frame.labels[i.id as usize].bbox;
            let m = &i.mask;
            m.check_in_image(frame.image_width, frame.image_height).unwrap();
            let inside = m
                .pixels()
                .filter(|&(x, y)| {
                    let (x, y) = (x as f64 + 0.5, y as f64 + 0.5);
                    x >= l - 3.0 && x <= r + 3.0 && y >= t - 3.0 && y <= b + 3.0
                })
                .count() as f64
                / m.pixel_count() as f64;
            let fill = m.pixel_count() as f64 / ((r - l) * (b - t));
            eprintln!("{} id {}: {} px, in label box {inside:.3}, fill {fill:.2}", i.class_name, i.id, m.pixel_count());
            assert!(inside > 0.9 && fill > 0.5, "{} {}: {inside} {fill}", i.class_name, i.id);
        }
        assert!(inst.len() >= 4, "{}", inst.len());
    }

    #[test]
    fn refuses_silly_dilation() {
        let frame = KittiFrame {
            id: "x".into(),
            points: vec![],
            calib: crate::geometry::kitti::KittiCalib {
                p2: [700.0, 0.0, 600.0, 0.0, 0.0, 700.0, 180.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                r0_rect: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                tr_velo_to_cam: [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            },
            labels: vec![],
            image_width: 1242,
            image_height: 375,
        };
        assert_eq!(masks_from_boxes(&frame, 1000).unwrap_err().field, "dilate_px");
        assert!(masks_from_boxes(&frame, 2).unwrap().is_empty());
    }
}

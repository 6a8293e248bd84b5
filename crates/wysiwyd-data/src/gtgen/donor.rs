//! The donor pool and the choice of the best donor B for an object A
//! (paper eq. 1): `G(A, B) = H(A, B) + eps * (1 - IoU(mask_A, Gamma(p_A + p_B)))`.
//!
//! `H` follows BtcDet's heuristic ("Behind the Curtain", Xu et al. 2022):
//! a donor must cover A's points, have a box like A's, and itself be well
//! covered. What is implemented, all in A's box frame after B's shape is
//! fitted onto A's box (B's normalised coordinates scaled by A's extents;
//! the box frames already remove position and heading):
//!
//! - coverage of A: the mean distance (metres) from each of A's (mirrored)
//!   points to the nearest (mirrored) point of B; the mean rather than
//!   BtcDet's sum so that the other terms keep the same weight whatever
//!   A's point count;
//! - size: `SIZE_WEIGHT * (1 - IoU)` of the two boxes centred and aligned
//!   (BtcDet subtracts a box-IoU term);
//! - completeness of B: `COVERAGE_WEIGHT / |V(B)|`, `V(B)` the occupied
//!   cells of a 10 x 10 x 10 grid over B's normalised box (BtcDet's
//!   `beta / |V_ox(P_B)|`): among donors that fit equally, the fuller one.
//!
//! The mask term departs from the paper's text in one sign: the paper
//! writes `+ eps * IOU` inside a minimisation, which would prefer donors
//! whose projection overlaps the mask *badly*; we add `1 - IoU`. `eps` is
//! implemented literally: 1 when A has at most 10 points, else 0 (the paper
//! adds the term for sparse objects, whose own points say little about
//! their outline). The projection `Gamma(p_A + p_B)` is rasterised as the
//! convex hull of the projected points grown by 1 px (the box-mask code).
//!
//! Cost control: only the [`CANDIDATES`] pool objects of A's class with the
//! closest box size (L1 over l, h, w) are scored, and A and B are
//! subsampled to at most [`MAX_MATCH_POINTS`] points (a fixed stride, so
//! the choice is deterministic).

use super::object::BoxFrame;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;
use wysiwyd_core::pipeline::knn::KdTree;
use wysiwyd_core::sources::from_boxes::hull_mask;

pub const SIZE_WEIGHT: f64 = 0.5;
pub const COVERAGE_WEIGHT: f64 = 2.0;
/// Pool objects scored per target, the closest in box size.
pub const CANDIDATES: usize = 32;
pub const MAX_MATCH_POINTS: usize = 512;
/// `eps = 1` (the mask term counts) at or below this many points in A.
pub const EPS_MAX_POINTS: usize = 10;
const GRID: usize = 10;

/// Classes whose pool threshold is 10 points (the paper: "10 for pedestrians"); the rest use 20.
pub fn pool_min_points(class: &str) -> usize {
    match class {
        "Pedestrian" | "Cyclist" | "Person_sitting" => 10,
        _ => 20,
    }
}

/// Whether an object with `n` in-box points joins the donor pool (`n_i > 20`, or `> 10`).
pub fn joins_pool(class: &str, n: usize) -> bool {
    n > pool_min_points(class)
}

/// An object that can donate its shape.
#[derive(Clone, Debug)]
pub struct PoolObject {
    /// `(frame index, label line)`: identifies it, and keeps an object from donating to itself.
    pub key: (usize, usize),
    pub class: String,
    pub lhw: [f64; 3],
    /// Its in-box points and their mirror images, normalised box coordinates.
    pub points: Vec<[f64; 3]>,
    /// Occupied cells of the 10^3 grid over the normalised box.
    pub voxels: usize,
}

impl PoolObject {
    pub fn new(key: (usize, usize), class: &str, lhw: [f64; 3], points: Vec<[f64; 3]>) -> PoolObject {
        let voxels = occupied_cells(&points);
        PoolObject { key, class: class.to_string(), lhw, points, voxels }
    }
}

fn occupied_cells(points: &[[f64; 3]]) -> usize {
    let cell = |v: f64| (((v + 0.5) * GRID as f64).floor().max(0.0) as usize).min(GRID - 1);
    let mut seen = vec![false; GRID * GRID * GRID];
    for p in points {
        if let Some(s) = seen.get_mut((cell(p[0]) * GRID + cell(p[1])) * GRID + cell(p[2])) {
            *s = true;
        }
    }
    seen.iter().filter(|s| **s).count()
}

/// Every `len / max`-th item (all when there are few), deterministic.
fn subsample<T: Copy>(v: &[T], max: usize) -> Vec<T> {
    let stride = v.len().div_ceil(max.max(1)).max(1);
    v.iter().step_by(stride).copied().collect()
}

/// IoU of two boxes with the same centre and heading, from their extents.
pub fn aligned_box_iou(a: [f64; 3], b: [f64; 3]) -> f64 {
    let inter: f64 = (0..3).map(|k| a[k].min(b[k]).max(0.0)).product();
    let union = a.iter().product::<f64>() + b.iter().product::<f64>() - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Pixel IoU of two masks.
pub fn mask_iou(a: &Mask, b: &Mask) -> f64 {
    let inter = a.pixels().filter(|&(x, y)| b.contains(i64::from(x), i64::from(y))).count();
    let union = a.pixel_count() + b.pixel_count() - inter;
    if union > 0 {
        inter as f64 / union as f64
    } else {
        0.0
    }
}

/// What the image sees of a target: its mask and the camera, for the mask term.
pub struct View<'a> {
    pub mask: &'a Mask,
    pub calib: &'a Calibration,
    pub image_width: u32,
    pub image_height: u32,
}

/// The object to complete.
pub struct Target<'a> {
    pub key: (usize, usize),
    pub class: &'a str,
    pub frame: BoxFrame,
    /// A: in-box points and their mirror images, normalised.
    pub points: &'a [[f64; 3]],
    /// `n_A`, the in-box points before mirroring (decides `eps`).
    pub raw_points: usize,
}

/// The chosen donor and its score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Choice {
    /// Index into the pool.
    pub donor: usize,
    pub cost: f64,
    pub heuristic: f64,
    /// `IoU(mask, Gamma(p_A + p_B))` when the mask term counted (`eps = 1`).
    pub mask_iou: Option<f64>,
}

/// The projection of normalised points of `frame` as a hull mask (1 px growth).
pub fn projected_mask(points: &[[f64; 3]], frame: &BoxFrame, view: &View<'_>) -> Mask {
    let uv: Vec<(f64, f64)> =
        points.iter().filter_map(|n| view.calib.camera_to_pixel(frame.to_camera(frame.denormalise(*n)))).collect();
    hull_mask(&uv, 1, view.image_width, view.image_height).unwrap_or_else(|_| Mask::empty())
}

/// `H(A, B)` for A (already subsampled, A's metric box frame) and donor `b`.
pub fn heuristic(a_metric: &[[f32; 3]], a: &Target<'_>, b: &PoolObject) -> f64 {
    let b_metric: Vec<[f32; 3]> =
        subsample(&b.points, MAX_MATCH_POINTS * 4).iter().map(|n| a.frame.denormalise(*n).map(|v| v as f32)).collect();
    let tree = KdTree::new(&b_metric);
    let mut sum = 0.0;
    for q in a_metric {
        if let Some(p) = tree.nearest(q).and_then(|i| b_metric.get(i as usize)) {
            sum += (0..3).map(|k| f64::from(p[k] - q[k]).powi(2)).sum::<f64>().sqrt();
        }
    }
    let coverage = sum / a_metric.len().max(1) as f64;
    coverage + SIZE_WEIGHT * (1.0 - aligned_box_iou(a.frame.lhw, b.lhw)) + COVERAGE_WEIGHT / b.voxels.max(1) as f64
}

/// The pool objects of A's class (not A itself) with the closest box size, at most `CANDIDATES`.
fn candidates(pool: &[PoolObject], a: &Target<'_>) -> Vec<usize> {
    let mut c: Vec<(f64, usize)> = pool
        .iter()
        .enumerate()
        .filter(|(_, b)| b.class == a.class && b.key != a.key && !b.points.is_empty())
        .map(|(i, b)| ((0..3).map(|k| (b.lhw[k] - a.frame.lhw[k]).abs()).sum::<f64>(), i))
        .collect();
    // Stable on the index, so equal sizes keep pool order.
    c.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    c.into_iter().take(CANDIDATES).map(|(_, i)| i).collect()
}

/// The donor minimising `G(A, B)`; `None` when the pool has no other object of A's class.
pub fn best_donor(pool: &[PoolObject], a: &Target<'_>, view: &View<'_>) -> Option<Choice> {
    let a_metric: Vec<[f32; 3]> =
        subsample(a.points, MAX_MATCH_POINTS).iter().map(|n| a.frame.denormalise(*n).map(|v| v as f32)).collect();
    let eps = a.raw_points <= EPS_MAX_POINTS;
    let mut best: Option<Choice> = None;
    for i in candidates(pool, a) {
        let Some(b) = pool.get(i) else { continue };
        let h = heuristic(&a_metric, a, b);
        let mask_iou = eps.then(|| {
            let completed: Vec<[f64; 3]> = a.points.iter().chain(&b.points).copied().collect();
            mask_iou(view.mask, &projected_mask(&completed, &a.frame, view))
        });
        let cost = h + mask_iou.map_or(0.0, |iou| 1.0 - iou);
        if best.is_none_or(|c| cost < c.cost) {
            best = Some(Choice { donor: i, cost, heuristic: h, mask_iou });
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::super::object::mirrored;
    use super::*;

    /// Points on the surface of the normalised box: a regular grid on its faces.
    fn box_surface(step: f64) -> Vec<[f64; 3]> {
        let n = (1.0 / step).round() as i32;
        let mut out = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                let (a, b) = (-0.5 + f64::from(i) * step, -0.5 + f64::from(j) * step);
                for s in [-0.5, 0.5] {
                    out.extend([[s, a, b], [a, s, b], [a, b, s]]);
                }
            }
        }
        out
    }

    fn frame(lhw: [f64; 3]) -> BoxFrame {
        BoxFrame { centre: [0.0, 1.0, 15.0], sin_cos: (0.0, 1.0), lhw }
    }

    fn calib() -> Calibration {
        Calibration::kitti(
            &wysiwyd_core::geometry::KITTI_P2,
            &wysiwyd_core::geometry::KITTI_R0_RECT,
            &wysiwyd_core::geometry::KITTI_TR_VELO_TO_CAM,
        )
        .unwrap()
    }

    #[test]
    fn pool_thresholds_follow_the_paper() {
        assert!(!joins_pool("Car", 20) && joins_pool("Car", 21));
        assert!(!joins_pool("Pedestrian", 10) && joins_pool("Pedestrian", 11));
        assert!(joins_pool("Cyclist", 11) && !joins_pool("Van", 15));
    }

    #[test]
    fn box_iou_and_cells() {
        assert!((aligned_box_iou([4.0, 1.5, 1.8], [4.0, 1.5, 1.8]) - 1.0).abs() < 1e-12);
        // Half the length: inter = half of A, union = A -> 0.5.
        assert!((aligned_box_iou([4.0, 1.5, 1.8], [2.0, 1.5, 1.8]) - 0.5).abs() < 1e-12);
        assert_eq!(occupied_cells(&[[0.0, 0.0, 0.0], [0.01, 0.01, 0.01], [0.49, 0.49, 0.49]]), 2);
    }

    #[test]
    fn picks_the_donor_that_covers_the_object() {
        // A: the left half of a car's surface (the side the lidar saw), mirrored.
        let full = box_surface(0.05);
        let seen: Vec<[f64; 3]> = full.iter().copied().filter(|p| p[2] < -0.2).collect();
        let a_points = mirrored(&seen);
        let lhw = [4.0, 1.5, 1.8];
        // Donors: the whole surface of a same-size car (the obvious one), a
        // same-size car with only its roof, a much smaller complete car, and a pedestrian.
        let roof: Vec<[f64; 3]> = full.iter().copied().filter(|p| p[1] < -0.45).collect();
        let pool = vec![
            PoolObject::new((0, 0), "Car", lhw, roof),
            PoolObject::new((0, 1), "Car", [2.5, 1.2, 1.4], full.clone()),
            PoolObject::new((1, 0), "Car", lhw, full.clone()),
            PoolObject::new((1, 1), "Pedestrian", lhw, full.clone()),
            // A itself is in the pool and must not donate to itself.
            PoolObject::new((2, 0), "Car", lhw, a_points.clone()),
        ];
        let target = Target { key: (2, 0), class: "Car", frame: frame(lhw), points: &a_points, raw_points: seen.len() };
        let c = calib();
        let mask = Mask::empty();
        let view = View { mask: &mask, calib: &c, image_width: 1242, image_height: 375 };
        let choice = best_donor(&pool, &target, &view).unwrap();
        assert_eq!(choice.donor, 2, "{choice:?}");
        assert_eq!(choice.mask_iou, None, "eps is 0 above 10 points");
        // No same-class donor other than itself: no choice.
        assert!(best_donor(&pool[4..], &target, &view).is_none());
    }

    #[test]
    fn sparse_objects_pick_by_the_mask() {
        // A has 4 points (eps = 1); two same-size donors fit its points alike, but
        // only the full one projects onto the mask (the box's projection).
        let lhw = [4.0, 1.5, 1.8];
        let f = frame(lhw);
        let c = calib();
        let full = box_surface(0.1);
        let a_raw = [[0.5, 0.0, -0.5], [0.5, 0.2, -0.5], [0.5, -0.2, -0.5], [0.5, 0.1, -0.4]];
        let a_points = mirrored(&a_raw);
        let view0 = View { mask: &Mask::empty(), calib: &c, image_width: 1242, image_height: 375 };
        let mask = projected_mask(&full, &f, &view0);
        assert!(mask.pixel_count() > 1000);
        // The other donor has the front face and a filled core: it covers A's points as
        // well and occupies more cells (lower H), but its projection misses the outline.
        let mut cored: Vec<[f64; 3]> = full.iter().copied().filter(|p| p[0] > 0.45).collect();
        for i in 0..8 {
            for j in 0..8 {
                for k in 0..8 {
                    cored.push([-0.35 + 0.1 * f64::from(i), -0.35 + 0.1 * f64::from(j), -0.35 + 0.1 * f64::from(k)]);
                }
            }
        }
        let pool = vec![PoolObject::new((0, 0), "Car", lhw, cored), PoolObject::new((0, 1), "Car", lhw, full)];
        assert!(pool[0].voxels > pool[1].voxels);
        let target = Target { key: (9, 9), class: "Car", frame: f, points: &a_points, raw_points: a_raw.len() };
        let view = View { mask: &mask, calib: &c, image_width: 1242, image_height: 375 };
        let a_metric: Vec<[f32; 3]> = a_points.iter().map(|n| f.denormalise(*n).map(|v| v as f32)).collect();
        assert!(heuristic(&a_metric, &target, &pool[0]) < heuristic(&a_metric, &target, &pool[1]));
        let choice = best_donor(&pool, &target, &view).unwrap();
        assert_eq!(choice.donor, 1, "{choice:?}");
        let iou = choice.mask_iou.unwrap();
        assert!(iou > 0.9, "{choice:?}");
        assert!((choice.cost - choice.heuristic - (1.0 - iou)).abs() < 1e-12);
    }
}

//! The two passes over a KITTI folder: the donor pool from every frame's
//! labelled boxes, then each frame's objects completed, hulled and ray-cast.

use super::donor::{best_donor, joins_pool, PoolObject, Target, View};
use super::hull::{alpha_for, cast_mask, cast_mask_with_fallback, expanded_hull};
use super::object::{mirrored, on_object, points_in_box, BoxFrame};
use super::source::{GtInstance, MaskSource};
use crate::synth::par::par_map_blocks;
use anyhow::Context;
use std::path::Path;
use wysiwyd_core::geometry::kitti::{KittiFrame, Label};
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;

/// How truth is generated.
#[derive(Clone, Debug)]
pub struct GtgenConfig {
    /// Complete each object from its best donor (off: the mirrored points alone).
    pub donor: bool,
    /// Multiplies the growth `alpha - 1` of the hull (1 = the paper's, 0 = none).
    pub alpha_scale: f64,
    /// How the expanded hull is used.
    pub alpha_mode: AlphaMode,
    /// Worker threads over frames (0 = one per core); the output does not depend on it.
    pub jobs: usize,
}

/// Where the `alpha`-expanded hull gives a pixel its depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AlphaMode {
    /// Only for pixels whose ray misses the unexpanded hull; the others take
    /// the unexpanded hull's hit. The expanded hull contains the unexpanded
    /// one (a convex hull scaled about an interior point), so coverage is
    /// the paper's, without the expansion pulling every near surface
    /// towards the camera (measured on synthetic truth: MAE about halved).
    Fallback,
    /// Every pixel, as the paper writes it (eq. 5: the ray against alpha * M).
    Paper,
}

impl Default for GtgenConfig {
    fn default() -> Self {
        GtgenConfig { donor: true, alpha_scale: 1.0, alpha_mode: AlphaMode::Fallback, jobs: 0 }
    }
}

impl GtgenConfig {
    pub fn threads(&self) -> usize {
        match self.jobs {
            0 => crate::synth::par::default_threads(),
            n => n,
        }
    }
}

/// Why an object got no truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// At least one mask pixel got a depth.
    Truth,
    /// No lidar point in its 3D box: nothing to build a shape from.
    NoPoints,
    /// Its completed points span no volume (too few, or all on one plane).
    DegenerateHull,
    /// The hull was built but no mask pixel's ray hits it.
    NoHit,
}

/// One object's truth.
#[derive(Clone, Debug)]
pub struct ObjectTruth {
    pub instance: GtInstance,
    /// `n_i`: lidar points in its box.
    pub box_points: usize,
    /// The donor's `(frame index, label line)` and `G(A, B)`.
    pub donor: Option<((usize, usize), f64)>,
    pub alpha: f64,
    pub outcome: Outcome,
    /// `(x, y, camera depth)` of the mask pixels whose ray hit the hull.
    pub pixels: Vec<(u32, u32, f32)>,
}

/// One frame's truth: the frame as read, its objects in label order, and the masks that matched no label.
#[derive(Clone, Debug)]
pub struct FrameTruth {
    pub index: usize,
    pub frame: KittiFrame,
    pub calibration: Calibration,
    pub objects: Vec<ObjectTruth>,
    pub unmatched_masks: usize,
}

fn load(root: &Path, id: &str) -> anyhow::Result<(KittiFrame, Calibration)> {
    let kf = KittiFrame::load(root, id)?;
    let calib = kf.calib.to_calibration().map_err(|e| anyhow::anyhow!("frame {id} calibration: {e}"))?;
    Ok((kf, calib))
}

/// The donor pool: every labelled object of every frame with more than 20
/// in-box points (10 for pedestrians and cyclists), mirrored, in frame and label order.
pub fn build_pool(root: &Path, ids: &[String], cfg: &GtgenConfig) -> anyhow::Result<Vec<PoolObject>> {
    let per_frame = par_map_blocks(ids.len(), cfg.threads(), 1, |fi| -> anyhow::Result<Vec<PoolObject>> {
        let id = ids.get(fi).context("frame index")?;
        let (kf, calib) = load(root, id)?;
        let cam = calib.points_to_camera(&kf.points);
        Ok(kf
            .labels
            .iter()
            .enumerate()
            .filter(|(_, l)| !l.is_dont_care())
            .filter_map(|(li, l)| {
                let pts = points_in_box(&cam, l);
                joins_pool(&l.kind, pts.len())
                    .then(|| PoolObject::new((fi, li), &l.kind, BoxFrame::of(l).lhw, mirrored(&pts)))
            })
            .collect())
    });
    let mut pool = Vec::new();
    for p in per_frame {
        pool.extend(p?);
    }
    Ok(pool)
}

/// Truth for one frame (frame `index` of the run, `id`).
pub fn frame_truth(
    root: &Path,
    index: usize,
    id: &str,
    masks: &MaskSource,
    pool: &[PoolObject],
    cfg: &GtgenConfig,
) -> anyhow::Result<FrameTruth> {
    let (kf, calib) = load(root, id)?;
    let (instances, unmatched_masks) = masks.instances(&kf)?;
    let cam = calib.points_to_camera(&kf.points);
    let mut objects = Vec::with_capacity(instances.len());
    for inst in instances {
        let label = kf.labels.get(inst.label_index).with_context(|| format!("frame {id}: label vanished"))?;
        let view = Camera { calib: &calib, image_width: kf.image_width, image_height: kf.image_height };
        objects.push(object_truth(inst, label, &cam, index, &view, pool, cfg));
    }
    Ok(FrameTruth { index, frame: kf, calibration: calib, objects, unmatched_masks })
}

/// The camera an object is seen with.
pub struct Camera<'a> {
    pub calib: &'a Calibration,
    pub image_width: u32,
    pub image_height: u32,
}

/// Truth for one object: its in-box points (of `cam`, camera-frame points),
/// mirrored, completed from the best donor, hulled, expanded, ray-cast per
/// mask pixel. `frame_index` identifies the object in the pool (so the object does not donate to itself).
pub fn object_truth(
    inst: GtInstance,
    label: &Label,
    cam: &[[f64; 3]],
    frame_index: usize,
    camera: &Camera<'_>,
    pool: &[PoolObject],
    cfg: &GtgenConfig,
) -> ObjectTruth {
    let raw = points_in_box(cam, label);
    let frame = BoxFrame::of(label);
    let alpha = alpha_for(inst.mask.pixel_count(), cfg.alpha_scale);
    let mut truth = ObjectTruth {
        box_points: raw.len(),
        donor: None,
        alpha,
        outcome: Outcome::NoPoints,
        pixels: vec![],
        instance: inst,
    };
    if raw.is_empty() {
        return truth;
    }
    let a = mirrored(&raw);
    let view = View {
        mask: &truth.instance.mask,
        calib: camera.calib,
        image_width: camera.image_width,
        image_height: camera.image_height,
    };
    let target = Target {
        key: (frame_index, truth.instance.label_index),
        class: &label.kind,
        frame,
        points: &a,
        raw_points: raw.len(),
    };
    let donor = if cfg.donor { best_donor(pool, &target, &view) } else { None };
    let completed: Vec<[f64; 3]> = a
        .iter()
        .chain(donor.and_then(|c| pool.get(c.donor)).map_or(&[][..], |b| &b.points[..]))
        .map(|n| frame.denormalise(*n))
        .collect();
    truth.donor = donor.and_then(|c| pool.get(c.donor).map(|b| (b.key, c.cost)));
    let tight = (cfg.alpha_mode == AlphaMode::Fallback && alpha != 1.0)
        .then(|| expanded_hull(frame, &completed, 1.0))
        .flatten();
    match expanded_hull(frame, &completed, alpha) {
        None => truth.outcome = Outcome::DegenerateHull,
        Some(hull) => {
            truth.pixels = match &tight {
                Some(t) => cast_mask_with_fallback(t, &hull, camera.calib, &truth.instance.mask),
                None => cast_mask(&hull, camera.calib, &truth.instance.mask),
            };
            truth.outcome = if truth.pixels.is_empty() { Outcome::NoHit } else { Outcome::Truth };
        }
    }
    truth
}

impl FrameTruth {
    pub fn width(&self) -> u32 {
        self.frame.image_width
    }

    /// Dense depth and owner images (row-major, full image). Where two
    /// objects' masks overlap the nearer depth wins; owner ids are label line + 1.
    pub fn images(&self) -> (Vec<f32>, Vec<u16>) {
        let (w, h) = (self.frame.image_width as usize, self.frame.image_height as usize);
        let mut depth = vec![0.0f32; w * h];
        let mut owner = vec![0u16; w * h];
        for o in &self.objects {
            let id = u16::try_from(o.instance.label_index + 1).unwrap_or(u16::MAX);
            for &(x, y, z) in &o.pixels {
                let i = y as usize * w + x as usize;
                if let (Some(d), Some(ow)) = (depth.get_mut(i), owner.get_mut(i)) {
                    if *ow == 0 || z < *d {
                        *d = z;
                        *ow = id;
                    }
                }
            }
        }
        (depth, owner)
    }

    /// Per lidar point, the object it belongs to (label line + 1): on the
    /// object ([`on_object`]: in its 3D box, above the ground it stands on)
    /// and projecting into its mask; 0 = background. The first
    /// such object in label order wins (boxes rarely overlap).
    pub fn point_instances(&self) -> Vec<u16> {
        let with_truth: Vec<&ObjectTruth> = self.objects.iter().filter(|o| o.outcome == Outcome::Truth).collect();
        self.frame
            .points
            .iter()
            .map(|p| {
                let c = self.calibration.lidar_to_camera([p[0], p[1], p[2]]);
                let Some((u, v)) = self.calibration.camera_to_pixel(c) else { return 0 };
                with_truth
                    .iter()
                    .find(|o| {
                        o.instance.mask.contains_uv(u, v)
                            && self.frame.labels.get(o.instance.label_index).is_some_and(|l| on_object(l, c))
                    })
                    .map_or(0, |o| u16::try_from(o.instance.label_index + 1).unwrap_or(u16::MAX))
            })
            .collect()
    }

    /// The pixels of `o`'s mask that got a depth, as a mask (the written `clean_segmentation`).
    pub fn covered_mask(o: &ObjectTruth) -> Mask {
        let m = &o.instance.mask;
        let mut bits = vec![false; m.bits.len()];
        for &(x, y, _) in &o.pixels {
            if let Some(b) = bits.get_mut((y - m.y0) as usize * m.width as usize + (x - m.x0) as usize) {
                *b = true;
            }
        }
        Mask { x0: m.x0, y0: m.y0, width: m.width, height: m.height, bits }.tightened()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wysiwyd_core::geometry::{KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM};

    /// A 4 x 1.5 x 1.8 m box 15 m ahead, length across the image (ry = 0): its
    /// near face is the plane z = 15 - 0.9 = 14.1.
    fn cuboid() -> Label {
        Label::upright("Car", [0.5, 1.6, 15.0], [1.5, 1.8, 4.0], 0.0)
    }

    #[test]
    fn cuboid_scanned_on_its_near_side_gets_the_analytic_depth() {
        let calib = Calibration::kitti(&KITTI_P2, &KITTI_R0_RECT, &KITTI_TR_VELO_TO_CAM).unwrap();
        let label = cuboid();
        // What a lidar sees: points on the near face (z = 14.1) and the top (y = 0.1), on a 10 cm grid;
        // the far face comes from the mirror alone.
        let mut cam = Vec::new();
        for i in 0..=40 {
            let x = -1.5 + 0.1 * f64::from(i);
            for j in 0..=15 {
                cam.push([x, 0.1 + 0.1 * f64::from(j), 14.1]);
            }
            for k in 0..=18 {
                cam.push([x, 0.1, 14.1 + 0.1 * f64::from(k)]);
            }
        }
        // Keep the points strictly inside the box test (its faces are inclusive, but rounding).
        let cam: Vec<[f64; 3]> = cam
            .iter()
            .map(|p| [p[0].clamp(-1.4999, 2.4999), p[1].clamp(0.1001, 1.5999), p[2].clamp(14.1001, 15.8999)])
            .collect();
        // The mask: pixels whose centre sees the near face away from its edges.
        let (w, h) = (1242u32, 375u32);
        let corner = |x: f64, y: f64| calib.camera_to_pixel([x, y, 14.1]).unwrap();
        let (u0, v0) = corner(-1.3, 0.3);
        let (u1, v1) = corner(2.3, 1.4);
        let (x0, y0) = (u0.ceil() as u32, v0.ceil() as u32);
        let (x1, y1) = (u1.floor() as u32, v1.floor() as u32);
        let mask = Mask { x0, y0, width: x1 - x0, height: y1 - y0, bits: vec![true; ((x1 - x0) * (y1 - y0)) as usize] };
        assert!(mask.pixel_count() > 2000);
        let inst = GtInstance {
            label_index: 0,
            class_name: "Car".into(),
            score: 1.0,
            mask: mask.clone(),
            given: mask.clone(),
        };
        let camera = Camera { calib: &calib, image_width: w, image_height: h };
        let cfg = GtgenConfig { donor: false, alpha_scale: 0.0, alpha_mode: AlphaMode::Paper, jobs: 1 };
        let t = object_truth(inst.clone(), &label, &cam, 0, &camera, &[], &cfg);
        assert_eq!(t.outcome, Outcome::Truth);
        assert_eq!(t.pixels.len(), t.instance.mask.pixel_count(), "every pixel hits");
        for &(_, _, z) in &t.pixels {
            assert!((f64::from(z) - 14.1001).abs() < 2e-3, "{z}");
        }
        // The paper's expansion (1.05 for a large mask) pulls the near face 5 % of the
        // half-width (0.045 m) towards the camera.
        let cfg = GtgenConfig { alpha_scale: 1.0, ..cfg };
        let t = object_truth(inst.clone(), &label, &cam, 0, &camera, &[], &cfg);
        assert_eq!(t.alpha, 1.05);
        for &(_, _, z) in &t.pixels {
            assert!((f64::from(z) - (14.1001 - 0.05 * 0.8999)).abs() < 2e-3, "{z}");
        }
        // Fallback mode: the same pixels, each at the unexpanded hull's depth.
        let fallback = GtgenConfig { alpha_mode: AlphaMode::Fallback, ..cfg.clone() };
        let f = object_truth(inst.clone(), &label, &cam, 0, &camera, &[], &fallback);
        assert_eq!(f.pixels.len(), t.pixels.len());
        for &(_, _, z) in &f.pixels {
            assert!((f64::from(z) - 14.1001).abs() < 2e-3, "{z}");
        }
        // A mask wider than the object: the rim pixels only the expanded hull reaches still get a depth.
        let wide = Mask {
            x0: x0 - 12,
            width: x1 - x0 + 24,
            bits: vec![true; ((x1 - x0 + 24) * (y1 - y0)) as usize],
            ..mask.clone()
        };
        let wide_inst = GtInstance { mask: wide.clone(), given: wide, ..inst.clone() };
        let (p, f) = (
            object_truth(wide_inst.clone(), &label, &cam, 0, &camera, &[], &cfg),
            object_truth(wide_inst, &label, &cam, 0, &camera, &[], &fallback),
        );
        assert_eq!(
            p.pixels.iter().map(|q| (q.0, q.1)).collect::<Vec<_>>(),
            f.pixels.iter().map(|q| (q.0, q.1)).collect::<Vec<_>>()
        );
        let exact = f.pixels.iter().filter(|q| (f64::from(q.2) - 14.1001).abs() < 2e-3).count();
        assert!(exact >= t.pixels.len() && exact < f.pixels.len(), "{exact} of {}", f.pixels.len());
        // No points in the box: no truth.
        let t = object_truth(inst, &label, &[[50.0, 0.0, 50.0]], 0, &camera, &[], &cfg);
        assert_eq!((t.outcome, t.pixels.len()), (Outcome::NoPoints, 0));
    }
}

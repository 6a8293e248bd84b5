//! Scoring one densified instance against dense synthetic truth: the
//! segmentation of its frustum points and the depth of its virtual points.

use super::band::{boundary_band, BAND_PX};
use super::breakdown::{Breakdown, Bucket, ErrorSplit};
use super::dataset::DenseTruth;
use super::groups::Tally;
use super::metrics::{ratio, Confusion, ErrorStats, ErrorSummary};
use serde::Serialize;
use wysiwyd_core::frame::{InstanceResult, Method, Point};
use wysiwyd_core::geometry::kitti::Label;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;
use wysiwyd_core::pipeline::frustum::Frustum;

/// Virtual points within this many metres outside the label's 3D box still
/// count as inside it: labels are rounded to centimetres and a surface
/// point seen through a pixel centre can sit a few centimetres off the box.
pub const BOX_MARGIN_M: f64 = 0.2;

/// Everything measured on one instance (or, merged, on a group).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DenseTally {
    pub instances: u64,
    /// Instances whose result came from another method than the requested one.
    pub fallbacks: u64,
    /// Instances that got no virtual point at all.
    pub empty: u64,
    /// Of `empty`, those the service abstained on (confidence below the
    /// request's minimum).
    pub abstained: u64,
    pub confusion: Confusion,
    pub virtual_points: u64,
    /// Virtual points the service's edge trim left out (not scored).
    pub edge_trimmed: u64,
    /// Virtual points on a pixel of the instance's clean mask.
    pub depth: ErrorStats,
    /// Those of them also in the boundary band of the mask the method was given.
    pub band: ErrorStats,
    /// Virtual points whose pixel is not on the instance's clean mask (the
    /// noisy mask bleeding past the object): no truth to compare with.
    pub no_truth: u64,
    /// Of `no_truth`, those on another labelled object's clean mask.
    pub no_truth_on_other: u64,
    /// Virtual points inside the label's 3D box (grown by `BOX_MARGIN_M`).
    pub in_box: u64,
    /// Points IFST kept (the whole frustum for the geometric methods),
    /// counted also where the instance then fell back.
    pub kept: u64,
    /// Of the kept frustum points, those that hit another labelled object
    /// (an occluder or a neighbour with its own mask), not the background.
    pub kept_on_other: u64,
    /// The depth error split by what went wrong ([`super::breakdown`]).
    pub breakdown: Breakdown,
    /// The claim rule (`pipeline::claims`): instances that left kept points
    /// to a larger instance whose surface they lie on, those points, and of
    /// those instances the ones then abstained on.
    pub claims: Claims,
}

/// What the claim rule took from a group's instances.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Claims {
    /// Instances that gave up at least one kept point.
    pub instances: u64,
    /// Kept points they gave up.
    pub points: u64,
    /// Of those instances, the ones then abstained on (served: the rest).
    pub abstained: u64,
}

impl Claims {
    fn merge(&mut self, o: &Claims) {
        self.instances += o.instances;
        self.points += o.points;
        self.abstained += o.abstained;
    }
}

impl Tally for DenseTally {
    fn merge(&mut self, o: &Self) {
        self.instances += o.instances;
        self.fallbacks += o.fallbacks;
        self.empty += o.empty;
        self.abstained += o.abstained;
        self.confusion.merge(&o.confusion);
        self.virtual_points += o.virtual_points;
        self.edge_trimmed += o.edge_trimmed;
        self.depth.merge(&o.depth);
        self.band.merge(&o.band);
        self.no_truth += o.no_truth;
        self.no_truth_on_other += o.no_truth_on_other;
        self.in_box += o.in_box;
        self.kept += o.kept;
        self.kept_on_other += o.kept_on_other;
        self.breakdown.merge(&o.breakdown);
        self.claims.merge(&o.claims);
    }
}

/// Which frustum points the method kept. `kept` is the result's
/// `kept_points`: a subsequence of the frustum's points in frustum order
/// (the core copies them in that order), so one forward pass matches them.
/// `None` when some kept point is not found (the result does not belong to
/// this frustum).
pub fn kept_flags(points: &[Point], frustum: &Frustum, kept: &[Point]) -> Option<Vec<bool>> {
    let mut flags = vec![false; frustum.len()];
    let mut next = kept.iter().peekable();
    for (flag, &i) in flags.iter_mut().zip(&frustum.point_index) {
        let Some(want) = next.peek() else { break };
        let p = points.get(i as usize)?;
        if p.iter().zip(want.iter()).all(|(a, b)| a.to_bits() == b.to_bits()) {
            *flag = true;
            next.next();
        }
    }
    next.peek().is_none().then_some(flags)
}

/// How many of `points` (lidar frame) lie inside `label`'s box grown by `margin` metres.
pub fn in_box_count(points: &[Point], calib: &Calibration, label: &Label, margin: f64) -> u64 {
    points.iter().filter(|p| label.contains_camera_point(calib.lidar_to_camera([p[0], p[1], p[2]]), margin)).count()
        as u64
}

/// What one instance needs besides its result.
pub struct InstanceInput<'a> {
    pub id: u64,
    pub label: &'a Label,
    /// The mask the method was given.
    pub mask: &'a Mask,
    pub frustum: &'a Frustum,
}

/// The frame-level context of the scoring.
pub struct FrameInput<'a> {
    pub points: &'a [Point],
    pub calib: &'a Calibration,
    pub image_width: u32,
    pub image_height: u32,
    pub truth: &'a DenseTruth,
}

/// Scores one instance. Geometric methods have no segmentation step, so
/// their segmentation is "keep every frustum point".
pub fn score_instance(
    frame: &FrameInput<'_>,
    inst: &InstanceInput<'_>,
    result: &InstanceResult,
    requested: Method,
) -> anyhow::Result<DenseTally> {
    let mut t = DenseTally { instances: 1, ..DenseTally::default() };
    if result.method != requested {
        t.fallbacks = 1;
    }
    let keep = if requested == Method::Wysiwyd {
        kept_flags(frame.points, inst.frustum, &result.kept_points).ok_or_else(|| {
            anyhow::anyhow!("instance {}: the kept points are not a subsequence of its frustum", inst.id)
        })?
    } else {
        vec![true; inst.frustum.len()]
    };
    for (&i, k) in inst.frustum.point_index.iter().zip(&keep) {
        let hit = frame.truth.point_instance.get(i as usize).copied().unwrap_or(0);
        let on_instance = hit != 0 && u64::from(hit) == inst.id;
        t.confusion.add(on_instance, *k);
        t.kept_on_other += u64::from(*k && hit != 0 && !on_instance);
    }

    let band = boundary_band(inst.mask, BAND_PX, frame.image_width, frame.image_height);
    t.virtual_points = result.virtual_points.len() as u64;
    t.edge_trimmed = result.edge_trimmed as u64;
    t.empty = u64::from(result.virtual_points.is_empty());
    t.abstained = u64::from(result.abstained);
    if result.released > 0 {
        t.claims = Claims { instances: 1, points: result.released as u64, abstained: t.abstained };
    }
    t.in_box = in_box_count(&result.virtual_points, frame.calib, inst.label, BOX_MARGIN_M);
    for p in &result.virtual_points {
        let cam = frame.calib.lidar_to_camera([p[0], p[1], p[2]]);
        let pixel = frame.calib.camera_to_pixel(cam).and_then(|(u, v)| {
            let (x, y) = (u.floor(), v.floor());
            let inside = x >= 0.0 && y >= 0.0 && x < f64::from(frame.image_width) && y < f64::from(frame.image_height);
            inside.then_some((x as u32, y as u32))
        });
        let Some((x, y)) = pixel else {
            t.no_truth += 1;
            continue;
        };
        match frame.truth.depth_for(frame.image_width, x, y, inst.id) {
            Ok(d) => {
                let e = cam[2] - f64::from(d);
                t.depth.add(e);
                if band.contains(i64::from(x), i64::from(y)) {
                    t.band.add(e);
                }
            }
            Err(other) => {
                t.no_truth += 1;
                if other != 0 {
                    t.no_truth_on_other += 1;
                }
            }
        }
    }
    let c = t.confusion;
    // IFST's count, which a fallback's result still carries (its kept points are not returned).
    t.kept = if requested == Method::Wysiwyd { result.kept_count as u64 } else { c.total() };
    let bucket = Bucket::of(t.fallbacks > 0, &c);
    t.breakdown = Breakdown::instance(bucket, result.abstained, &t.depth, c.total(), t.kept, c.tp + c.fn_);
    Ok(t)
}

/// The report form of a [`DenseTally`].
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DenseMetrics {
    pub instances: u64,
    pub fallbacks: u64,
    pub empty_instances: u64,
    /// Of the empty ones, those abstained on for low confidence.
    pub abstained_instances: u64,
    pub segmentation: SegmentationMetrics,
    pub depth: DepthMetrics,
    /// The depth error split into fallbacks, IFST mistakes and the rest.
    pub error_split: ErrorSplit,
    pub claims: Claims,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SegmentationMetrics {
    pub frustum_points: u64,
    /// Frustum points that hit the instance (the truth's foreground).
    pub foreground_points: u64,
    pub kept_points: u64,
    /// Eq. 12, C = 2, over all frustum points of the group.
    pub miou: Option<f64>,
    pub iou_foreground: Option<f64>,
    pub iou_background: Option<f64>,
    pub precision: Option<f64>,
    pub recall: Option<f64>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DepthMetrics {
    pub virtual_points: u64,
    /// Left out by the edge trim before scoring (`options.edge_trim_px`).
    pub edge_trimmed_points: u64,
    /// Virtual points with truth at their pixel: MAE, RMSE, leak rate.
    pub with_truth: ErrorSummary,
    /// The same on the mask's boundary band (mask minus its 3 px erosion).
    pub boundary: ErrorSummary,
    pub no_truth_points: u64,
    /// `no_truth_points / virtual_points`.
    pub no_truth_share: Option<f64>,
    pub no_truth_on_other_object: u64,
    /// Share of virtual points inside the label's 3D box (+0.2 m).
    pub in_box_share: Option<f64>,
    pub box_margin_m: f64,
}

impl DenseTally {
    pub fn metrics(&self) -> DenseMetrics {
        let c = &self.confusion;
        DenseMetrics {
            instances: self.instances,
            fallbacks: self.fallbacks,
            empty_instances: self.empty,
            abstained_instances: self.abstained,
            segmentation: SegmentationMetrics {
                frustum_points: c.total(),
                foreground_points: c.tp + c.fn_,
                kept_points: c.tp + c.fp,
                miou: c.miou(),
                iou_foreground: c.iou_foreground(),
                iou_background: c.iou_background(),
                precision: c.precision(),
                recall: c.recall(),
            },
            depth: DepthMetrics {
                virtual_points: self.virtual_points,
                edge_trimmed_points: self.edge_trimmed,
                with_truth: self.depth.summary(),
                boundary: self.band.summary(),
                no_truth_points: self.no_truth,
                no_truth_share: ratio(self.no_truth, self.virtual_points),
                no_truth_on_other_object: self.no_truth_on_other,
                in_box_share: ratio(self.in_box, self.virtual_points),
                box_margin_m: BOX_MARGIN_M,
            },
            error_split: self.breakdown.metrics(),
            claims: self.claims,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Camera looking down lidar +x: cam = (-y, -z, x); f = 100, c = (50, 40), 100x80 image.
    fn calib() -> Calibration {
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
        let t = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        Calibration::generic(&k, &t).unwrap()
    }

    fn label(location: [f64; 3], hwl: [f64; 3]) -> Label {
        Label::upright("Car", location, hwl, 0.0)
    }

    /// A lidar point at camera-frame `c`.
    fn lidar(c: [f64; 3]) -> Point {
        [c[2] as f32, -c[0] as f32, -c[1] as f32, 0.0]
    }

    #[test]
    fn box_containment_counts_with_margin() {
        // Box: x in [-1, 1], y in [-1.5, 0] (bottom at y = 0, y down), z in [9, 11] (l along x = 2, w along z = 2).
        let l = label([0.0, 0.0, 10.0], [1.5, 2.0, 2.0]);
        let pts = [
            lidar([0.0, -0.5, 10.0]), // centre: inside
            lidar([0.9, -1.4, 9.1]),  // near a corner: inside
            lidar([1.1, -0.5, 10.0]), // 0.1 m right of the box: inside only with the margin
            lidar([0.0, 0.3, 10.0]),  // 0.3 m below the bottom: outside even with it
            lidar([0.0, -0.5, 12.0]), // behind: outside
        ];
        assert_eq!(in_box_count(&pts, &calib(), &l, 0.0), 2);
        assert_eq!(in_box_count(&pts, &calib(), &l, BOX_MARGIN_M), 3);
    }

    #[test]
    fn kept_points_map_back_to_the_frustum() {
        let points: Vec<Point> = (0..6).map(|i| [i as f32, 0.0, 0.0, 0.0]).collect();
        let f = Frustum { point_index: vec![1, 2, 4, 5], cam: vec![[0.0; 3]; 4], pixel: vec![[0.0; 2]; 4] };
        assert_eq!(kept_flags(&points, &f, &[points[2], points[5]]), Some(vec![false, true, false, true]));
        assert_eq!(kept_flags(&points, &f, &[]), Some(vec![false; 4]));
        // A point outside the frustum, or out of order, does not match.
        assert_eq!(kept_flags(&points, &f, &[points[3]]), None);
        assert_eq!(kept_flags(&points, &f, &[points[5], points[2]]), None);
    }

    #[test]
    fn scores_a_hand_made_instance() {
        let cal = calib();
        // A 4x4 mask at (10..14, 10..14); the clean part is its left 2 columns.
        let mask = Mask { x0: 10, y0: 10, width: 4, height: 4, bits: vec![true; 16] };
        let (w, h) = (100u32, 80u32);
        let mut depth = vec![0.0f32; (w * h) as usize];
        let mut instance_map = vec![0u16; (w * h) as usize];
        for y in 10..14 {
            for x in 10..12 {
                depth[(y * w + x) as usize] = 10.0;
                instance_map[(y * w + x) as usize] = 1;
            }
            // Column 12 belongs to instance 2, column 13 to nobody.
            depth[(y * w + 12) as usize] = 30.0;
            instance_map[(y * w + 12) as usize] = 2;
        }
        // Three frustum points: two hit instance 1, one is background.
        let truth = DenseTruth { depth, instance_map, point_instance: vec![1, 0, 1] };
        let points: Vec<Point> = vec![[10.0, 0.0, 0.0, 0.0], [30.0, 0.0, 0.0, 0.0], [10.5, 0.0, 0.0, 0.0]];
        let frustum = Frustum { point_index: vec![0, 1, 2], cam: vec![[0.0; 3]; 3], pixel: vec![[0.0; 2]; 3] };
        // Virtual points at pixel centres: (10.5, 10.5) at 10.5 m (err +0.5),
        // (11.5, 12.5) at 8 m (err -2, a leak), (12.5, 11.5) on instance 2, (13.5, 13.5) on nothing.
        let at = |u: f64, v: f64, z: f64| {
            let c = cal.pixel_to_camera(u, v, z);
            lidar(c)
        };
        let result = InstanceResult {
            id: 1,
            method: Method::Wysiwyd,
            virtual_points: vec![at(10.5, 10.5, 10.5), at(11.5, 12.5, 8.0), at(12.5, 11.5, 30.0), at(13.5, 13.5, 10.0)],
            kept_points: vec![points[0], points[1]],
            kept_count: 2,
            ..InstanceResult::default()
        };
        let l = label([0.0, 0.0, 10.0], [100.0, 100.0, 100.0]);
        let frame = FrameInput { points: &points, calib: &cal, image_width: w, image_height: h, truth: &truth };
        let inst = InstanceInput { id: 1, label: &l, mask: &mask, frustum: &frustum };
        let t = score_instance(&frame, &inst, &result, Method::Wysiwyd).unwrap();
        assert_eq!(t.confusion, Confusion { tp: 1, fp: 1, fn_: 1, tn: 0 });
        assert_eq!((t.virtual_points, t.no_truth, t.no_truth_on_other, t.fallbacks), (4, 2, 1, 0));
        assert_eq!(t.depth.count, 2);
        assert!((t.depth.mae().unwrap() - 1.25).abs() < 1e-4);
        assert_eq!(t.depth.leaks, 1);
        // A 4x4 mask is all boundary band.
        assert_eq!(t.band.count, 2);
        assert_eq!(t.in_box, 4);
        // Precision 0.5: IFST kept background, and the instance's errors sit in that bucket.
        assert_eq!(t.breakdown.bucket(Bucket::KeptBackground).instances, 1);
        assert_eq!(t.breakdown.bucket(Bucket::KeptBackground).depth, t.depth);
        assert_eq!(t.breakdown.bucket(Bucket::WellSegmented).instances, 0);
        assert_eq!(t.kept, 2, "the result's kept_count");
        assert_eq!(t.claims, Claims::default(), "nothing was released");
        // An instance that left 3 points to another, served, then one abstained on, merged.
        let gave = InstanceResult { released: 3, ..result.clone() };
        let mut claims = score_instance(&frame, &inst, &gave, Method::Wysiwyd).unwrap();
        let quit = InstanceResult { released: 4, abstained: true, virtual_points: Vec::new(), ..result.clone() };
        claims.merge(&score_instance(&frame, &inst, &quit, Method::Wysiwyd).unwrap());
        assert_eq!(claims.metrics().claims, Claims { instances: 2, points: 7, abstained: 1 });
        // The same result scored as a geometric method keeps every frustum point.
        let g = InstanceResult { method: Method::Nearest, ..result };
        let t = score_instance(&frame, &inst, &g, Method::Nearest).unwrap();
        assert_eq!(t.confusion, Confusion { tp: 2, fp: 1, fn_: 0, tn: 0 });
        assert_eq!(t.kept, 3, "a geometric method keeps the whole frustum");
        let m = t.metrics();
        assert_eq!(m.segmentation.frustum_points, 3);
        assert_eq!(m.depth.no_truth_share, Some(0.5));
    }
}

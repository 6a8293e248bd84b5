//! The leave-out test for frames without dense truth: hide a share of each
//! object's lidar points, densify from the rest, and score the predicted
//! depth at the hidden points' pixels against the hidden points' own depth.

use super::groups::Tally;
use super::metrics::{ratio, ErrorStats};
use crate::gtgen::object::on_object;
use crate::synth::seeds::mix64;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::kitti::Label;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;
use wysiwyd_core::pipeline::knn::KdTree;

/// A hidden point counts as covered when a virtual point of its instance
/// lies within this many pixels of it in the image plane.
pub const MATCH_PX: f32 = 1.5;

/// One hidden lidar point: where it projects and its camera depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HiddenPoint {
    pub u: f32,
    pub v: f32,
    pub z: f32,
}

/// A frame with some object points taken out.
#[derive(Clone, Debug)]
pub struct LeftOut {
    /// The points the pipeline gets.
    pub points: Vec<Point>,
    /// Per instance (in input order), the points hidden from it.
    pub hidden: Vec<Vec<HiddenPoint>>,
    /// Per instance, how many points were candidates (in the box and the mask).
    pub candidates: Vec<usize>,
}

/// Exactly `round(share * n)` distinct indices of `0..n`, drawn by `rng`.
pub fn choose_hidden(n: usize, share: f64, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let k = ((share.clamp(0.0, 1.0) * n as f64).round() as usize).min(n);
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(rng);
    idx.truncate(k);
    idx.sort_unstable();
    idx
}

/// The RNG of one instance of one frame: the same (seed, frame, instance)
/// always hides the same points, whatever else is in the run.
pub fn instance_rng(seed: u64, frame_id: &str, instance_id: u64) -> ChaCha8Rng {
    // FNV-1a of the frame id, then mixed with the seed and the instance.
    let h =
        frame_id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3));
    ChaCha8Rng::seed_from_u64(mix64(mix64(seed ^ h) ^ instance_id))
}

/// An object to hide points of: its id, mask and label.
pub struct Target<'a> {
    pub id: u64,
    pub mask: &'a Mask,
    pub label: &'a Label,
}

/// Hides `share` of each target's points: those inside its label's 3D box
/// (camera frame, no margin) whose pixel falls in its mask.
pub fn leave_out(
    points: &[Point],
    calib: &Calibration,
    targets: &[Target<'_>],
    share: f64,
    seed: u64,
    frame_id: &str,
) -> LeftOut {
    let cams = calib.points_to_camera(points);
    let mut drop = vec![false; points.len()];
    let mut hidden = Vec::with_capacity(targets.len());
    let mut candidates = Vec::with_capacity(targets.len());
    for t in targets {
        let cand: Vec<(usize, f64, f64, f64)> = cams
            .iter()
            .enumerate()
            .filter(|(_, c)| on_object(t.label, **c))
            .filter_map(|(i, c)| calib.camera_to_pixel(*c).map(|(u, v)| (i, u, v, c[2])))
            .filter(|(_, u, v, _)| t.mask.contains_uv(*u, *v))
            .collect();
        let mut rng = instance_rng(seed, frame_id, t.id);
        let chosen = choose_hidden(cand.len(), share, &mut rng);
        let mut mine = Vec::with_capacity(chosen.len());
        for k in chosen {
            if let Some(&(i, u, v, z)) = cand.get(k) {
                if let Some(d) = drop.get_mut(i) {
                    *d = true;
                }
                mine.push(HiddenPoint { u: u as f32, v: v as f32, z: z as f32 });
            }
        }
        candidates.push(cand.len());
        hidden.push(mine);
    }
    let kept = points.iter().zip(&drop).filter(|(_, d)| !**d).map(|(p, _)| *p).collect();
    LeftOut { points: kept, hidden, candidates }
}

/// Hidden points, covered ones, and the depth errors at the covered ones.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LeaveOutTally {
    pub instances: u64,
    /// Points that could be hidden (in the box and the mask).
    pub candidates: u64,
    pub hidden: u64,
    pub covered: u64,
    pub errors: ErrorStats,
}

impl Tally for LeaveOutTally {
    fn merge(&mut self, o: &Self) {
        self.instances += o.instances;
        self.candidates += o.candidates;
        self.hidden += o.hidden;
        self.covered += o.covered;
        self.errors.merge(&o.errors);
    }
}

/// Scores one instance: each hidden point takes the depth of the nearest
/// virtual point (lidar frame, projected) in the image plane, if within `MATCH_PX`.
pub fn score_hidden(hidden: &[HiddenPoint], virtual_points: &[Point], calib: &Calibration) -> LeaveOutTally {
    let projected: Vec<([f32; 2], f64)> = virtual_points
        .iter()
        .filter_map(|p| {
            let c = calib.lidar_to_camera([p[0], p[1], p[2]]);
            calib.camera_to_pixel(c).map(|(u, v)| ([u as f32, v as f32], c[2]))
        })
        .collect();
    let pixels: Vec<[f32; 2]> = projected.iter().map(|(px, _)| *px).collect();
    let tree = KdTree::new(&pixels);
    let mut t = LeaveOutTally { instances: 1, hidden: hidden.len() as u64, ..LeaveOutTally::default() };
    for h in hidden {
        let Some(row) = tree.nearest(&[h.u, h.v]) else { continue };
        let Some(([u, v], z)) = projected.get(row as usize) else { continue };
        if (u - h.u).hypot(v - h.v) <= MATCH_PX {
            t.covered += 1;
            t.errors.add(z - f64::from(h.z));
        }
    }
    t
}

/// The report form of a [`LeaveOutTally`].
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LeaveOutMetrics {
    pub instances: u64,
    /// The object points in box and mask before hiding.
    pub candidate_points: u64,
    pub hidden_points: u64,
    pub covered_points: u64,
    /// Share of hidden points with a virtual point within 1.5 px.
    pub coverage: Option<f64>,
    pub mae_m: Option<f64>,
    pub rmse_m: Option<f64>,
    /// Share of covered points with |error| > 1 m.
    pub leak_rate: Option<f64>,
}

impl LeaveOutTally {
    pub fn metrics(&self) -> LeaveOutMetrics {
        LeaveOutMetrics {
            instances: self.instances,
            candidate_points: self.candidates,
            hidden_points: self.hidden,
            covered_points: self.covered,
            coverage: ratio(self.covered, self.hidden),
            mae_m: self.errors.mae(),
            rmse_m: self.errors.rmse(),
            leak_rate: self.errors.leak_rate(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Camera looking down lidar +x: cam = (-y, -z, x); f = 100, c = (50, 40).
    fn calib() -> Calibration {
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
        let t = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        Calibration::generic(&k, &t).unwrap()
    }

    fn label() -> Label {
        // x in [-1, 1], y in [-2, 0], z in [9, 11].
        Label::upright("Car", [0.0, 0.0, 10.0], [2.0, 2.0, 2.0], 0.0)
    }

    fn lidar(c: [f64; 3]) -> Point {
        [c[2] as f32, -c[0] as f32, -c[1] as f32, 0.0]
    }

    #[test]
    fn hides_exactly_the_share() {
        let mut rng = instance_rng(7, "000001", 3);
        for (n, share, k) in [(10, 0.5, 5), (7, 0.5, 4), (3, 0.1, 0), (0, 0.5, 0), (9, 1.0, 9)] {
            let h = choose_hidden(n, share, &mut rng);
            assert_eq!(h.len(), k, "n {n} share {share}");
            assert!(h.windows(2).all(|w| w[0] < w[1]) && h.iter().all(|&i| i < n.max(1)));
        }
        // Same seed, frame and instance: same choice; another seed: (almost surely) not.
        let a = choose_hidden(100, 0.5, &mut instance_rng(1, "000000", 2));
        assert_eq!(a, choose_hidden(100, 0.5, &mut instance_rng(1, "000000", 2)));
        assert_ne!(a, choose_hidden(100, 0.5, &mut instance_rng(2, "000000", 2)));
    }

    #[test]
    fn leave_out_hides_only_box_and_mask_points() {
        let cal = calib();
        // 20 points inside the box at depth 10, spread over pixels 40..60 of row 35;
        // 5 more behind the box (z 20) on the same pixels, and 5 inside the box but off the mask.
        let mut points = Vec::new();
        for i in 0..20 {
            points.push(lidar(cal.pixel_to_camera(40.5 + i as f64, 35.5, 10.0)));
        }
        for i in 0..5 {
            points.push(lidar(cal.pixel_to_camera(40.5 + i as f64, 35.5, 20.0)));
        }
        for i in 0..5 {
            points.push(lidar(cal.pixel_to_camera(40.5 + i as f64, 30.5, 10.0)));
        }
        let mask = Mask { x0: 40, y0: 35, width: 20, height: 1, bits: vec![true; 20] };
        let l = label();
        let targets = [Target { id: 1, mask: &mask, label: &l }];
        let lo = leave_out(&points, &cal, &targets, 0.5, 9, "000000");
        assert_eq!(lo.candidates, [20]);
        assert_eq!(lo.hidden[0].len(), 10);
        assert_eq!(lo.points.len(), 30 - 10);
        assert!(lo.hidden[0].iter().all(|h| (h.z - 10.0).abs() < 1e-4 && (h.v - 35.5).abs() < 1e-3));
    }

    #[test]
    fn scores_hidden_points_by_nearest_virtual_pixel() {
        let cal = calib();
        let hidden = [
            HiddenPoint { u: 10.5, v: 10.5, z: 10.0 }, // virtual at 1 px, 10.5 m: err +0.5
            HiddenPoint { u: 20.5, v: 10.5, z: 10.0 }, // virtual at 1.4 px, 7 m: err -3
            HiddenPoint { u: 30.5, v: 10.5, z: 10.0 }, // nearest virtual 2 px away: missed
        ];
        let v = [
            lidar(cal.pixel_to_camera(11.5, 10.5, 10.5)),
            lidar(cal.pixel_to_camera(21.5, 11.5, 7.0)),
            lidar(cal.pixel_to_camera(32.5, 10.5, 10.0)),
        ];
        let t = score_hidden(&hidden, &v, &cal);
        assert_eq!((t.hidden, t.covered), (3, 2));
        let m = t.metrics();
        assert!((m.mae_m.unwrap() - 1.75).abs() < 1e-4);
        assert!((m.rmse_m.unwrap() - ((0.25 + 9.0) / 2.0f64).sqrt()).abs() < 1e-4);
        assert_eq!(m.leak_rate, Some(0.5));
        assert!((m.coverage.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(score_hidden(&hidden, &[], &cal).covered, 0);
    }
}

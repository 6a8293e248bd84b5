//! Kept points that lie on another instance's surface.
//!
//! IFST sees one frustum at a time. The error analysis (models/README.md)
//! found that the worst served instances are far, heavily occluded objects
//! whose frustum holds only a few returns of their own and a few from the
//! occluder, where the noisy mask bleeds over it; IFST keeps the occluder's
//! returns and the instance is densified metres in front of itself. On val
//! (seed 2, 60 frames), 37 of the 68 wrongly kept points of the served
//! instances with precision below 0.5 hit another labelled object, and those
//! instances carried 23 % of the absolute error of all served vertices.
//!
//! The frame knows what one frustum does not: the occluder is an instance
//! too, and its own IFST kept the same surface. So after IFST, a kept point
//! of instance A is released when an instance B that kept more points has
//! its nearest kept point within `radius` (3D, camera frame), and
//! - B kept that point at a probability at least as high as A's for its own:
//!   two neighbours that share an edge (a pedestrian beside a car whose noisy
//!   mask bleeds over it) both keep the shared points, the owner more
//!   surely. Without this test, on val, pedestrians and cyclists whose kept
//!   points were all their own lost up to two thirds of them (a cyclist at
//!   11.5 m kept 53 of 159; a pedestrian at 21 m kept 1 of 6 and abstained);
//! - and the point is near A's mask edge (within [`EDGE_PX`]) or as deep
//!   inside B's mask as inside A's: a mask bleeds over its neighbour at its
//!   edge, while a point in the middle of A's mask and at the edge of B's is
//!   A's own.
//!
//! The counts and probabilities are taken before any release, so the result
//! does not depend on the order of the instances, and two instances of the
//! same support keep what they share. What it cannot tell apart: a small
//! object in front of or beside a larger one whose noisy mask covers it
//! (both masks cover its points deep inside, and the larger instance kept
//! them as surely); the small one then loses them (models/README.md,
//! "Claims").

use super::frustum::Frustum;
use super::knn::KdTree;
use crate::masks::{erode, Mask};
use std::collections::HashMap;

/// How far inside a mask (pixels) a point is its mask's own: a point that
/// deep inside the releasing instance's mask is released only if it is
/// that deep inside the claimant's too. A mask bleeds over its neighbour by
/// a few pixels at its edge; a pedestrian's points in the middle of its own
/// mask stay its own even when a larger neighbour kept them too.
pub const EDGE_PX: u32 = 2;

/// What one instance lost to another's surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Claim {
    /// Kept points released.
    pub released: usize,
    /// The instance (index in the frame) that claimed most of them.
    pub by: usize,
}

/// One instance's IFST answer as the claim rule sees it, aligned with its
/// frustum.
pub struct Claimable<'a> {
    /// Camera-frame positions of the frustum's points.
    pub cam: &'a [[f32; 3]],
    /// Which of them IFST kept; the rule clears the released ones.
    pub kept: Vec<bool>,
    /// IFST's foreground probability per point (NaN where it was not
    /// scored: the point then counts with its instance's mean over the
    /// kept points it scored).
    pub prob: Vec<f32>,
    /// Image positions of the same points.
    pub pixel: &'a [[f32; 2]],
}

/// Releases each kept point whose nearest point kept by an instance with
/// more kept points lies within `radius` metres and was kept at a
/// probability at least as high as the point's own. Returns, per instance,
/// what it lost (`None`: nothing). A radius that is not positive and finite
/// releases nothing.
///
/// Only instances whose kept points' bounding boxes come within `radius`
/// of each other are compared, each claimant through a kd-tree of its kept
/// points: on the reference frame a grid scan of every neighbour within
/// the radius cost 8 ms, because a near car's cell holds hundreds of points.
pub fn release_claimed(
    inst: &mut [Claimable<'_>],
    radius: f32,
    interior: impl Fn(usize, [f32; 2]) -> bool,
) -> Vec<Option<Claim>> {
    let mut claims = vec![None; inst.len()];
    if !radius.is_finite() || radius <= 0.0 {
        return claims;
    }
    let prob: Vec<Vec<f32>> = inst.iter().map(kept_probabilities).collect();
    let kept_rows: Vec<Vec<usize>> =
        inst.iter().map(|c| c.kept.iter().enumerate().filter(|(_, k)| **k).map(|(i, _)| i).collect()).collect();
    let support = |k: usize| kept_rows[k].len();
    let boxes: Vec<Option<Bounds>> =
        inst.iter().zip(&kept_rows).map(|(c, rows)| Bounds::of(rows.iter().filter_map(|&i| c.cam.get(i)))).collect();
    let mut trees: Vec<Option<KdTree<3>>> = (0..inst.len()).map(|_| None).collect();
    let r2 = radius * radius;
    let mut released: Vec<Vec<(usize, usize)>> = vec![Vec::new(); inst.len()];
    for a in 0..inst.len() {
        let Some(own) = boxes[a] else { continue };
        let claimants: Vec<usize> = (0..inst.len())
            .filter(|&b| b != a && support(b) > support(a) && boxes[b].is_some_and(|x| x.near(&own, radius)))
            .collect();
        for &b in &claimants {
            if trees[b].is_none() {
                let pts: Vec<[f32; 3]> = kept_rows[b].iter().filter_map(|&i| inst[b].cam.get(i).copied()).collect();
                trees[b] = Some(KdTree::new(&pts));
            }
        }
        for &i in &kept_rows[a] {
            let (Some(p), pa) = (inst[a].cam.get(i), prob[a].get(i).copied().unwrap_or(0.0)) else { continue };
            let pixel = inst[a].pixel.get(i).copied().unwrap_or([f32::NAN; 2]);
            // Looked up once, and only for a point that some claimant's box holds.
            let inside_own = std::cell::OnceCell::new();
            let claimant = claimants.iter().copied().find(|&b| {
                if !boxes[b].is_some_and(|x| x.contains(p, radius))
                    || (*inside_own.get_or_init(|| interior(a, pixel)) && !interior(b, pixel))
                {
                    return false;
                }
                let nearest = trees[b].as_ref().and_then(|t| t.nearest(p)).and_then(|j| kept_rows[b].get(j as usize));
                nearest.is_some_and(|&j| {
                    let close = inst[b].cam.get(j).is_some_and(|q| dist2(p, q) <= r2);
                    close && prob[b].get(j).is_some_and(|&pb| pb >= pa)
                })
            });
            if let Some(b) = claimant {
                released[a].push((i, b));
            }
        }
    }
    for (a, rel) in released.into_iter().enumerate() {
        let mut by: HashMap<usize, usize> = HashMap::new();
        for (i, b) in &rel {
            if let Some(k) = inst[a].kept.get_mut(*i) {
                *k = false;
            }
            *by.entry(*b).or_default() += 1;
        }
        // The claimant named is the one that took most; ties go to the lower index.
        if let Some((&b, _)) = by.iter().max_by_key(|(b, n)| (**n, std::cmp::Reverse(**b))) {
            claims[a] = Some(Claim { released: rel.len(), by: b });
        }
    }
    claims
}

/// An axis-aligned box around some points.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    lo: [f32; 3],
    hi: [f32; 3],
}

impl Bounds {
    fn of<'a>(points: impl Iterator<Item = &'a [f32; 3]>) -> Option<Bounds> {
        points.fold(None, |b: Option<Bounds>, p| {
            Some(match b {
                None => Bounds { lo: *p, hi: *p },
                Some(b) => Bounds {
                    lo: std::array::from_fn(|k| b.lo[k].min(p[k])),
                    hi: std::array::from_fn(|k| b.hi[k].max(p[k])),
                },
            })
        })
    }

    /// Whether the two boxes come within `r` of each other.
    fn near(&self, o: &Bounds, r: f32) -> bool {
        (0..3).all(|k| self.lo[k] - r <= o.hi[k] && o.lo[k] - r <= self.hi[k])
    }

    /// Whether `p` lies within the box grown by `r`.
    fn contains(&self, p: &[f32; 3], r: f32) -> bool {
        (0..3).all(|k| self.lo[k] - r <= p[k] && p[k] <= self.hi[k] + r)
    }
}

/// [`release_claimed`] over a frame's instances as the pipeline holds them:
/// per instance its frustum, its mask, which frustum points IFST kept
/// (cleared where released) and IFST's per-point probabilities
/// (`ifst_input::point_probabilities`; empty for an instance IFST did not
/// score). All four are aligned by instance. A radius that is not positive
/// and finite releases nothing ([`release_claimed`]).
pub fn release_in_frame(
    frustums: &[&Frustum],
    masks: &[&Mask],
    keep: &mut [Vec<bool>],
    probs: Vec<Vec<f32>>,
    radius: f32,
    image: (u32, u32),
) -> Vec<Option<Claim>> {
    let interior = |k: usize, p: [f32; 2]| {
        masks.get(k).is_some_and(|m| erode::is_interior(m, p[0] as i64, p[1] as i64, EDGE_PX, image.0, image.1))
    };
    let mut inst: Vec<Claimable<'_>> = frustums
        .iter()
        .zip(keep.iter_mut())
        .zip(probs)
        .map(|((f, k), prob)| Claimable { cam: &f.cam, kept: std::mem::take(k), prob, pixel: &f.pixel })
        .collect();
    let claims = release_claimed(&mut inst, radius, interior);
    for (k, c) in keep.iter_mut().zip(inst) {
        *k = c.kept;
    }
    claims
}

/// `c.prob` with each unscored point at the mean over the scored kept ones
/// (0.5 when there are none).
fn kept_probabilities(c: &Claimable<'_>) -> Vec<f32> {
    let scored: Vec<f32> = c.kept.iter().zip(&c.prob).filter(|(k, p)| **k && p.is_finite()).map(|(_, p)| *p).collect();
    let mean = if scored.is_empty() { 0.5 } else { scored.iter().sum::<f32>() / scored.len() as f32 };
    (0..c.cam.len()).map(|i| c.prob.get(i).copied().filter(|p| p.is_finite()).unwrap_or(mean)).collect()
}

fn dist2(p: &[f32; 3], q: &[f32; 3]) -> f32 {
    p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A row of `n` points along x at depth `z`, 5 cm apart, from `x0`.
    fn row(x0: f32, z: f32, n: usize) -> Vec<[f32; 3]> {
        (0..n).map(|i| [x0 + 0.05 * i as f32, 0.0, z]).collect()
    }

    const PIXELS: [[f32; 2]; 64] = [[0.0; 2]; 64];

    fn kept_all<'a>(cam: &'a [[f32; 3]], prob: f32) -> Claimable<'a> {
        Claimable { cam, kept: vec![true; cam.len()], prob: vec![prob; cam.len()], pixel: &PIXELS[..cam.len()] }
    }

    /// Every point at its mask's edge (interior nowhere).
    fn at_edges(_: usize, _: [f32; 2]) -> bool {
        false
    }

    #[test]
    fn the_occluders_surface_is_released_from_the_far_instance() {
        // Occluder: 40 kept points at 20 m. Far instance: 3 points on the
        // occluder's edge (its mask bled over it) and 2 of its own at 50 m.
        let occluder = row(0.0, 20.0, 40);
        let mut far = row(2.02, 20.0, 3);
        far.extend(row(2.5, 50.0, 2));
        let mut inst = [kept_all(&occluder, 0.99), kept_all(&far, 0.8)];
        let claims = release_claimed(&mut inst, 0.2, at_edges);
        assert_eq!(inst[1].kept, [false, false, false, true, true]);
        assert!(inst[0].kept.iter().all(|k| *k), "the larger instance keeps all of its points");
        assert_eq!(claims, [None, Some(Claim { released: 3, by: 0 })]);
    }

    #[test]
    fn a_neighbour_surer_of_its_own_points_keeps_them() {
        // A car kept 40 points, 3 of them a pedestrian's (p 0.6); the
        // pedestrian kept those 3 at p 0.95: nothing moves. At p 0.5 they go.
        let car = row(0.0, 20.0, 40);
        let ped = row(1.85, 20.0, 3);
        let mut inst = [kept_all(&car, 0.6), kept_all(&ped, 0.95)];
        assert_eq!(release_claimed(&mut inst, 0.2, at_edges), [None, None]);
        assert!(inst[1].kept.iter().all(|k| *k));
        let mut inst = [kept_all(&car, 0.6), kept_all(&ped, 0.5)];
        assert_eq!(release_claimed(&mut inst, 0.2, at_edges)[1], Some(Claim { released: 3, by: 0 }));
    }

    #[test]
    fn a_point_inside_its_own_mask_goes_only_where_it_is_as_deep_inside() {
        let car = row(0.0, 20.0, 40);
        let ped = row(1.85, 20.0, 3);
        // Inside the pedestrian's mask (instance 1) and at the car's edge: kept.
        let mut inst = [kept_all(&car, 0.99), kept_all(&ped, 0.9)];
        assert_eq!(release_claimed(&mut inst, 0.2, |k, _| k == 1), [None, None]);
        // Inside both masks (the car's swallowed it): released.
        assert_eq!(release_claimed(&mut inst, 0.2, |_, _| true)[1].map(|c| c.released), Some(3));
        // At the pedestrian's edge: released whatever the car's mask says.
        let mut inst = [kept_all(&car, 0.99), kept_all(&ped, 0.9)];
        assert_eq!(release_claimed(&mut inst, 0.2, |k, _| k == 0)[1].map(|c| c.released), Some(3));
    }

    #[test]
    fn unscored_points_count_with_their_instances_mean() {
        let car = row(0.0, 20.0, 40);
        let ped = row(1.85, 20.0, 3);
        // The car's points are unscored (subsampled) and its scored kept ones average 0.9.
        let mut prob = vec![f32::NAN; 40];
        prob[0] = 0.9;
        let mut inst =
            [Claimable { cam: &car, kept: vec![true; 40], prob, pixel: &PIXELS[..40] }, kept_all(&ped, 0.95)];
        assert_eq!(release_claimed(&mut inst, 0.2, at_edges), [None, None]);
        inst[1].prob = vec![0.85; 3];
        assert_eq!(release_claimed(&mut inst, 0.2, at_edges)[1].map(|c| c.released), Some(3));
    }

    #[test]
    fn points_outside_the_radius_and_unkept_points_are_left_alone() {
        let a = row(0.0, 20.0, 10);
        let b = row(0.0, 20.5, 4); // 0.5 m behind
        let mut inst = [kept_all(&a, 0.9), kept_all(&b, 0.5)];
        assert_eq!(release_claimed(&mut inst, 0.3, at_edges), [None, None]);
        assert!(inst[1].kept.iter().all(|k| *k));
        // The same points, but the large instance did not keep its own: no claim.
        let unkept = Claimable { cam: &a, kept: vec![false; 10], prob: vec![0.9; 10], pixel: &PIXELS[..10] };
        let mut inst = [unkept, kept_all(&a[..4], 0.5)];
        assert_eq!(release_claimed(&mut inst, 0.3, at_edges), [None, None]);
    }

    #[test]
    fn equal_support_keeps_what_is_shared_and_order_does_not_matter() {
        let a = row(0.0, 10.0, 5);
        let b = row(0.1, 10.0, 5);
        let mut inst = [kept_all(&a, 0.9), kept_all(&b, 0.5)];
        assert_eq!(release_claimed(&mut inst, 0.2, at_edges), [None, None]);
        // Three instances: the smallest loses to whichever larger one is near;
        // swapping the two larger ones names the other claimant, same release.
        let big = row(0.0, 10.0, 20);
        let mid = row(3.0, 10.0, 8);
        let small = vec![[0.96, 0.0, 10.0], [3.01, 0.0, 10.0], [9.0, 0.0, 10.0]];
        let mut inst = [kept_all(&big, 0.9), kept_all(&mid, 0.9), kept_all(&small, 0.7)];
        let claims = release_claimed(&mut inst, 0.1, at_edges);
        assert_eq!(inst[2].kept, [false, false, true]);
        assert_eq!(claims[2].map(|c| c.released), Some(2));
        let mut swapped = [kept_all(&mid, 0.9), kept_all(&big, 0.9), kept_all(&small, 0.7)];
        let again = release_claimed(&mut swapped, 0.1, at_edges);
        assert_eq!(swapped[2].kept, inst[2].kept);
        assert_eq!(again[2].map(|c| c.released), Some(2));
    }

    #[test]
    fn no_radius_releases_nothing() {
        let a = row(0.0, 10.0, 5);
        for r in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            let mut inst = [kept_all(&a, 0.9), kept_all(&a[..2], 0.5)];
            assert_eq!(release_claimed(&mut inst, r, at_edges), [None, None]);
            assert!(inst[1].kept.iter().all(|k| *k));
        }
    }
}

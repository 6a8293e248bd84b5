//! One instance's training sample, cut with the service's own stage
//! functions in the order `pipeline::work` runs them (frustum -> split ->
//! `ifst_input::build` -> keep -> `mesh::build`), so the models learn on
//! exactly the features they are served. Only the labels and targets are
//! added here.

use super::frames::{SampleFrame, TruthInstance};
use wysiwyd_core::contract::Caps;
use wysiwyd_core::contract::{IFST_BINS, KDE_BANDWIDTH_M, MDC_DEPTH_SCALE_M};
use wysiwyd_core::masks::Mask;
use wysiwyd_core::pipeline::baselines::nearest;
use wysiwyd_core::pipeline::claims;
use wysiwyd_core::pipeline::frustum::{self, Frustum};
use wysiwyd_core::pipeline::grid::{grid_vertices, Grid};
use wysiwyd_core::pipeline::ifst_input::{self, IfstItem};
use wysiwyd_core::pipeline::mesh::{self, MeshItem};
use wysiwyd_core::pipeline::split;

/// The service's `CoreConfig::min_kept_points` default: below it the
/// instance takes the fallback method, so MDCNet never sees it.
pub const MIN_KEPT_POINTS: usize = 3;
/// Half-width in pixels of the boundary band (clean mask minus its
/// erosion by a `(2r+1)`-square) in which vertices count as boundary.
pub const BOUNDARY_BAND_PX: i64 = 2;

/// IFST inputs of one instance with the per-row truth.
#[derive(Clone, Debug)]
pub struct IfstSample {
    pub item: IfstItem,
    /// Per sampled row: 1 when the lidar point hit this instance.
    pub label: Vec<u8>,
    pub frustum_len: usize,
    /// Frustum points that hit this instance.
    pub frustum_fg: usize,
}

/// MDCNet inputs of one instance with per-vertex targets.
#[derive(Clone, Debug)]
pub struct MeshSample {
    pub item: MeshItem,
    /// Per stage, per vertex: `(z_true - z_ref) / MDC_DEPTH_SCALE_M` (not
    /// clipped), 0 where there is no truth.
    pub target: [Vec<f32>; 3],
    /// 1 where the vertex pixel is in the clean mask (has an exact depth).
    pub target_valid: [Vec<u8>; 3],
    /// Absolute pixel centre `(x + 0.5, y + 0.5)` of each vertex.
    pub pix: [Vec<[f32; 2]>; 3],
    /// 1 for a valid vertex within `BOUNDARY_BAND_PX` of a pixel outside the clean mask.
    pub boundary: [Vec<u8>; 3],
    /// Points the mesh was built from (IFST-kept or truth), of the whole frustum.
    pub kept: usize,
    /// `fx, fy, cx, cy` of the frame's projection, for unprojecting vertices.
    pub intrinsics: [f32; 4],
    /// Per `V2` vertex: the depth (m) the `nearest` method gives it (nearest
    /// frustum point in the image, no IFST), NaN if it gives none: the
    /// baseline the learned path is compared with, on the same vertices.
    pub nearest_z: Vec<f32>,
}

/// Everything cut from one instance.
#[derive(Clone, Debug)]
pub struct InstanceSample {
    pub frame: u32,
    pub instance: u32,
    pub class_id: u32,
    /// `None` for an empty frustum (the service falls back without IFST).
    pub ifst: Option<IfstSample>,
    /// `None` when the service would not run MDCNet (too few kept points, no vertices).
    pub mesh: Option<MeshSample>,
    /// With an IFST model: its kept points against the truth over the whole
    /// frustum, `(tp, fp, fn)`; `None` when the truth chose the points.
    pub ifst_confusion: Option<[usize; 3]>,
    /// Mask pixels of the noisy mask.
    pub mask_pixels: usize,
}

/// What a model keeper gives for one frustum: per point, whether it is
/// kept, and IFST's probability (`ifst_input::point_probabilities`).
pub type Kept = (Vec<bool>, Vec<f32>);

/// What keeps the points MDCNet is built from.
pub trait Keeper {
    /// Per frustum point, whether it is kept and IFST's probability; `None`
    /// to keep the truth.
    fn keep(&mut self, item: &IfstItem, frustum: &Frustum) -> anyhow::Result<Option<Kept>>;
}

/// Keeps the truth foreground points.
pub struct TruthKeeper;

impl Keeper for TruthKeeper {
    fn keep(&mut self, _: &IfstItem, _: &Frustum) -> anyhow::Result<Option<Kept>> {
        Ok(None)
    }
}

/// All instances of one frame, in instance order. With a model keeper the
/// kept points another instance claims are released as the service does
/// (`pipeline::claims` with `claim_radius_m`; 0 = off), among the frame's
/// noisy-mask instances and, separately, among its derived-mask copies.
/// Items are cut at `caps` (`Caps::DEFAULT` for the shipped weights).
pub fn frame_samples(
    frame: &SampleFrame,
    keeper: &mut dyn Keeper,
    claim_radius_m: f32,
    caps: Caps,
) -> anyhow::Result<Vec<InstanceSample>> {
    let masks: Vec<_> = frame.instances.iter().map(|i| &i.noisy).collect();
    let frustums = frustum::gather(&frame.points, &frame.calib, frame.image_w, frame.image_h, &masks);
    let mut cuts = frame
        .instances
        .iter()
        .zip(&frustums)
        .map(|(inst, f)| cut(frame, inst, f, keeper, caps.ifst_points))
        .collect::<anyhow::Result<Vec<Cut>>>()?;
    release_claims(frame, &frustums, &mut cuts, claim_radius_m);
    Ok(frame.instances.iter().zip(&frustums).zip(cuts).map(|((inst, f), c)| finish(frame, inst, f, c, caps)).collect())
}

/// One instance after IFST, before the mesh.
struct Cut {
    truth: Vec<bool>,
    /// `None` for an empty frustum.
    ifst: Option<(IfstItem, Vec<f32>)>,
    /// The model keeper's answer; `None` = the truth is kept.
    kept: Option<Kept>,
}

fn cut(
    frame: &SampleFrame,
    inst: &TruthInstance,
    f: &Frustum,
    keeper: &mut dyn Keeper,
    max_points: usize,
) -> anyhow::Result<Cut> {
    let truth: Vec<bool> = f
        .point_index
        .iter()
        .map(|&p| frame.point_instance.get(p as usize).is_some_and(|&id| u32::from(id) == inst.id))
        .collect();
    if f.is_empty() {
        return Ok(Cut { truth, ifst: None, kept: None });
    }
    // As `Core::learned`: split on the full frustum, then the IFST item.
    let s = split::split(&f.depths(), KDE_BANDWIDTH_M, IFST_BINS);
    let item = ifst_input::build(f, &s, &inst.noisy, max_points, (frame.image_w, frame.image_h));
    let kept = keeper.keep(&item, f)?;
    Ok(Cut { truth, ifst: Some((item, s.kde)), kept })
}

/// `claims::release_in_frame` over the instances a model keeper answered,
/// the first copy of each instance id and its derived-mask copies apart.
fn release_claims(frame: &SampleFrame, frustums: &[Frustum], cuts: &mut [Cut], radius: f32) {
    let mut seen = std::collections::HashSet::new();
    let copy: Vec<bool> = frame.instances.iter().map(|i| !seen.insert(i.id)).collect();
    for group in [false, true] {
        let members: Vec<usize> =
            (0..cuts.len()).filter(|&k| copy.get(k) == Some(&group) && cuts[k].kept.is_some()).collect();
        let fs: Vec<&Frustum> = members.iter().filter_map(|&k| frustums.get(k)).collect();
        let ms: Vec<&Mask> = members.iter().filter_map(|&k| frame.instances.get(k).map(|i| &i.noisy)).collect();
        let mut keep: Vec<Vec<bool>> = Vec::with_capacity(members.len());
        let mut probs: Vec<Vec<f32>> = Vec::with_capacity(members.len());
        for &k in &members {
            let (kk, p) = cuts[k].kept.as_mut().map(std::mem::take).unwrap_or_default();
            keep.push(kk);
            probs.push(p);
        }
        claims::release_in_frame(&fs, &ms, &mut keep, probs, radius, (frame.image_w, frame.image_h));
        for (&k, kk) in members.iter().zip(keep) {
            if let Some((slot, _)) = cuts[k].kept.as_mut() {
                *slot = kk;
            }
        }
    }
}

fn finish(frame: &SampleFrame, inst: &TruthInstance, f: &Frustum, c: Cut, caps: Caps) -> InstanceSample {
    let mut out = InstanceSample {
        frame: frame.index,
        instance: inst.id,
        class_id: inst.class_id,
        ifst: None,
        mesh: None,
        ifst_confusion: None,
        mask_pixels: inst.noisy.pixel_count(),
    };
    let Some((item, kde)) = c.ifst else { return out };
    let truth = c.truth;
    let label = item.sampled.iter().map(|&r| u8::from(truth.get(r as usize).copied().unwrap_or(false))).collect();
    let keep = match c.kept {
        Some((k, _)) => {
            out.ifst_confusion = Some(confusion(&k, &truth));
            k
        }
        None => truth.clone(),
    };
    out.ifst = Some(IfstSample { item, label, frustum_len: f.len(), frustum_fg: truth.iter().filter(|t| **t).count() });

    let kept: Vec<usize> = keep.iter().enumerate().filter(|(_, k)| **k).map(|(i, _)| i).collect();
    if kept.len() < MIN_KEPT_POINTS {
        return out;
    }
    let pixels: Vec<[f32; 2]> = kept.iter().filter_map(|&i| f.pixel.get(i).copied()).collect();
    let depths: Vec<f32> = kept.iter().filter_map(|&i| f.cam.get(i).map(|c| c[2])).collect();
    let kde: Vec<f32> = kept.iter().filter_map(|&i| kde.get(i).copied()).collect();
    let lattice = grid_vertices(&inst.noisy, caps.mdc_vertices);
    if let Some(m) = mesh::build(&inst.noisy, &lattice, &pixels, &depths, &kde) {
        let mut sample = mesh_targets(m, inst, kept.len(), intrinsics(frame));
        sample.nearest_z = nearest_baseline(&sample.item, &lattice, f);
        out.mesh = Some(sample);
    }
    out
}

/// `pipeline::baselines::nearest` on the same lattice and frustum, aligned
/// with `V2` (both walk the lattice in order).
fn nearest_baseline(item: &MeshItem, lattice: &Grid, f: &Frustum) -> Vec<f32> {
    let got = nearest::nearest(lattice, f);
    item.pixels
        .iter()
        .enumerate()
        .map(|(r, &(x, y))| match got.get(r) {
            Some(&(u, v, z)) if (u - (x as f32 + 0.5)).abs() < 1e-3 && (v - (y as f32 + 0.5)).abs() < 1e-3 => z,
            _ => f32::NAN,
        })
        .collect()
}

/// `(tp, fp, fn)` of `keep` against `truth`.
pub fn confusion(keep: &[bool], truth: &[bool]) -> [usize; 3] {
    let mut c = [0usize; 3];
    for (&k, &t) in keep.iter().zip(truth) {
        match (k, t) {
            (true, true) => c[0] += 1,
            (true, false) => c[1] += 1,
            (false, true) => c[2] += 1,
            _ => {}
        }
    }
    c
}

/// `fx, fy, cx, cy` of the projection matrix. Its translation column only
/// shifts unprojected points by a constant (KITTI P2: 6 cm in x), which the
/// loss's edge lengths and normals do not see.
fn intrinsics(frame: &SampleFrame) -> [f32; 4] {
    let p = frame.calib.projection();
    [p[(0, 0)] as f32, p[(1, 1)] as f32, p[(0, 2)] as f32, p[(1, 2)] as f32]
}

fn mesh_targets(item: MeshItem, inst: &TruthInstance, kept: usize, intrinsics: [f32; 4]) -> MeshSample {
    let per_stage = |k: usize| {
        let rows = item.stages.get(k).map(|s| s.v2_row.as_slice()).unwrap_or(&[]);
        let mut target = Vec::with_capacity(rows.len());
        let mut valid = Vec::with_capacity(rows.len());
        let mut pix = Vec::with_capacity(rows.len());
        let mut boundary = Vec::with_capacity(rows.len());
        for &r in rows {
            let (x, y) = item.pixels.get(r as usize).copied().unwrap_or((0, 0));
            pix.push([x as f32 + 0.5, y as f32 + 0.5]);
            match inst.depth_at(x, y) {
                Some(z) => {
                    target.push((z - item.z_ref) / MDC_DEPTH_SCALE_M);
                    valid.push(1);
                    boundary.push(u8::from(near_edge(inst, x, y)));
                }
                None => {
                    target.push(0.0);
                    valid.push(0);
                    boundary.push(0);
                }
            }
        }
        (target, valid, pix, boundary)
    };
    let [s0, s1, s2] = [per_stage(0), per_stage(1), per_stage(2)];
    MeshSample {
        target: [s0.0, s1.0, s2.0],
        target_valid: [s0.1, s1.1, s2.1],
        pix: [s0.2, s1.2, s2.2],
        boundary: [s0.3, s1.3, s2.3],
        kept,
        intrinsics,
        nearest_z: Vec::new(),
        item,
    }
}

/// Whether a pixel outside the clean mask lies within the band around `(x, y)`.
fn near_edge(inst: &TruthInstance, x: u32, y: u32) -> bool {
    let (x, y) = (i64::from(x), i64::from(y));
    let r = BOUNDARY_BAND_PX;
    (-r..=r).any(|dy| (-r..=r).any(|dx| !inst.clean.contains(x + dx, y + dy)))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use wysiwyd_core::geometry::Calibration;
    use wysiwyd_core::masks::Mask;

    /// Camera looking down lidar +x: cam = (-y, -z, x); f = 100, c = (50, 40).
    fn calib() -> Calibration {
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
        let t = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        Calibration::generic(&k, &t).unwrap()
    }

    fn rect(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        Mask { x0, y0, width: w, height: h, bits: vec![true; (w * h) as usize] }
    }

    /// A 12 x 12 noisy mask at (40, 30) (under any vertex cap: stride 1)
    /// whose clean part is its left 6 columns (a wall at 10 m); lidar: a
    /// 5 x 10 grid on the wall (id 1) and 5 background points at 30 m behind
    /// the right half (id 0).
    pub(crate) fn frame() -> SampleFrame {
        let mut points = Vec::new();
        let mut ids = Vec::new();
        for j in 0..10 {
            for i in 0..5 {
                // pixel (u, v) = (50 - 100 y / x, 40 - 100 z / x); at x = 10: u = 50 - 10 y.
                let (u, v) = (40.5 + i as f32, 30.5 + j as f32);
                points.push([10.0, (50.0 - u) / 10.0, (40.0 - v) / 10.0, 0.5]);
                ids.push(1);
            }
        }
        for j in 0..5 {
            let (u, v) = (49.5, 31.5 + 2.0 * j as f32);
            points.push([30.0, (50.0 - u) * 0.3, (40.0 - v) * 0.3, 0.5]);
            ids.push(0);
        }
        let clean = rect(40, 30, 6, 12);
        let depth = vec![10.0; 72];
        SampleFrame {
            index: 7,
            points,
            point_instance: ids,
            calib: calib(),
            image_w: 100,
            image_h: 80,
            instances: vec![TruthInstance {
                id: 1,
                class_id: 1,
                noisy: rect(40, 30, 12, 12),
                clean,
                depth,
                label: wysiwyd_core::geometry::kitti::Label::parse("Car 0 0 0 40 30 46 42 1.2 1.0 0.2 0 0 10 0")
                    .unwrap(),
            }],
        }
    }

    #[test]
    fn labels_targets_and_validity_by_hand() {
        let f = frame();
        let out = frame_samples(&f, &mut TruthKeeper, 0.3, Caps::DEFAULT).unwrap();
        assert_eq!(out.len(), 1);
        let s = &out[0];
        assert_eq!((s.frame, s.instance, s.class_id, s.mask_pixels), (7, 1, 1, 144));
        let ifst = s.ifst.as_ref().unwrap();
        assert_eq!((ifst.frustum_len, ifst.frustum_fg, ifst.item.n), (55, 50, 55));
        // Frame order: the 50 wall points first, then the 5 background ones.
        assert_eq!(ifst.label.iter().map(|&l| l as usize).sum::<usize>(), 50);
        assert!(ifst.label[..50].iter().all(|&l| l == 1) && ifst.label[50..].iter().all(|&l| l == 0));
        let m = s.mesh.as_ref().unwrap();
        assert_eq!(m.kept, 50);
        // Truth-kept points all lie at 10 m: z_ref = 10, every valid target 0.
        assert!((m.item.z_ref - 10.0).abs() < 1e-4);
        // Stride 1, V2 = every pixel, valid = the left half.
        assert_eq!((m.item.stride, m.item.v[2]), (1, 144));
        let valid2: usize = m.target_valid[2].iter().map(|&v| v as usize).sum();
        assert_eq!(valid2, 72);
        for ((&(x, _), &v), &t) in m.item.pixels.iter().zip(&m.target_valid[2]).zip(&m.target[2]) {
            assert_eq!(v == 1, x < 46, "x {x}");
            assert!(t.abs() < 1e-4);
        }
        assert_eq!(m.pix[2][0], [40.5, 30.5]);
        assert_eq!(m.intrinsics, [100.0, 100.0, 50.0, 40.0]);
        // The nearest baseline: the left half takes the wall (10 m); the
        // right columns nearest a background point take 30 m.
        assert_eq!(m.nearest_z.len(), 144);
        assert_eq!(m.nearest_z[0], 10.0);
        assert_eq!(m.nearest_z[11], 30.0);
        // Boundary: valid pixels within 2 px of the clean mask's edge: of the
        // 6 x 12 clean block, all but its 2 x 8 interior.
        let b2: usize = m.boundary[2].iter().map(|&v| v as usize).sum();
        assert_eq!(b2, 72 - 2 * 8);
        for k in 0..3 {
            assert_eq!(m.target[k].len(), m.item.v[k]);
            assert_eq!(m.pix[k].len(), m.item.v[k]);
        }
    }

    struct KeepAll;
    impl Keeper for KeepAll {
        fn keep(&mut self, _: &IfstItem, f: &Frustum) -> anyhow::Result<Option<Kept>> {
            Ok(Some((vec![true; f.len()], vec![0.9; f.len()])))
        }
    }

    #[test]
    fn a_model_keeper_sets_the_points_and_the_confusion() {
        let f = frame();
        let s = &frame_samples(&f, &mut KeepAll, 0.3, Caps::DEFAULT).unwrap()[0];
        assert_eq!(s.ifst_confusion, Some([50, 5, 0]));
        let m = s.mesh.as_ref().unwrap();
        assert_eq!(m.kept, 55);
        // The 5 background points at 30 m move the median only a little (odd
        // count 55: the 28th depth is still 10 m).
        assert!((m.item.z_ref - 10.0).abs() < 1e-4);
    }

    #[test]
    fn a_model_keeper_leaves_a_neighbours_surface_to_it() {
        // A second instance whose mask covers the wall's last column (u 44.5)
        // and the background points (u 49.5), all of which the wall's
        // instance kept as well, as surely: the claim rule leaves them to it.
        let mut f = frame();
        let mut second = f.instances[0].clone();
        (second.id, second.noisy) = (2, rect(44, 30, 8, 12));
        f.instances.push(second);
        let off = frame_samples(&f, &mut KeepAll, 0.0, Caps::DEFAULT).unwrap();
        assert_eq!(off[1].ifst_confusion, Some([0, 15, 0]));
        assert!(off[1].mesh.is_some());
        let on = frame_samples(&f, &mut KeepAll, 0.3, Caps::DEFAULT).unwrap();
        assert_eq!(on[1].ifst_confusion, Some([0, 0, 0]));
        assert!(on[1].mesh.is_none(), "nothing left to build a mesh from");
        assert_eq!(on[0].ifst_confusion, off[0].ifst_confusion, "the larger instance keeps its points");
    }

    #[test]
    fn empty_frustum_and_too_few_points() {
        let mut f = frame();
        f.points.truncate(2);
        f.point_instance.truncate(2);
        let s = &frame_samples(&f, &mut TruthKeeper, 0.3, Caps::DEFAULT).unwrap()[0];
        assert!(s.ifst.is_some() && s.mesh.is_none());
        f.points.clear();
        f.point_instance.clear();
        let s = &frame_samples(&f, &mut TruthKeeper, 0.3, Caps::DEFAULT).unwrap()[0];
        assert!(s.ifst.is_none() && s.mesh.is_none());
    }

    #[test]
    fn confusion_counts() {
        assert_eq!(confusion(&[true, true, false, false], &[true, false, true, false]), [1, 1, 1]);
    }
}

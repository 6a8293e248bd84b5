//! One synthetic frame: scene -> lidar sweep -> per-pixel ground truth ->
//! instances with clean and noisy masks, KITTI labels, dense depth.

use super::camera::{Camera, PixelHits};
use super::layout::{random_layout, Layout};
use super::lidar::{scan, LidarModel};
use super::noise::{iou, noisy_mask, Defect, NoiseModel};
use super::scene::{ObjectClass, Owner, Scene};
use super::seeds::{frame_seed, stream, Split, STREAM_LAYOUT, STREAM_LIDAR, STREAM_MASKS};
use parry3d::math::Point as P3;
use rand::Rng;
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::kitti::{KittiCalib, Label};
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::{Mask, PixelBox};

/// Objects with fewer visible pixels than this are not labelled: a
/// segmenter would not find them either.
pub const MIN_VISIBLE_PIXELS: usize = 25;
/// Objects showing less than this share of their unoccluded silhouette are
/// not labelled (a sliver of a car behind a truck is no instance to a segmenter).
pub const MIN_VISIBLE_FRACTION: f32 = 0.05;
/// Objects farther than this (camera depth of the box's bottom centre) are not labelled.
pub const MAX_LABEL_DEPTH_M: f64 = 80.0;

/// One labelled object of a frame.
#[derive(Clone, Debug)]
pub struct SynthInstance {
    /// 1-based, nearest first; the value in `instance_2` and the COCO annotation id.
    pub id: u32,
    pub class: ObjectClass,
    /// Pixels whose first hit is this object (its visible part).
    pub clean: Mask,
    /// The segmenter-like mask.
    pub noisy: Mask,
    pub defect: Defect,
    /// The 128-point contour the noisy mask was rasterised from.
    pub contour: Vec<[f32; 2]>,
    /// A segmenter-like confidence (higher when the noisy mask is better).
    pub score: f32,
    /// Camera-frame depth per pixel of `clean`'s crop, row-major; 0 off the mask.
    pub depth: Vec<f32>,
    /// Visible share of the object's unoccluded silhouette inside the image.
    pub visible_fraction: f32,
    /// KITTI occlusion level: 0 (>= 90 % visible), 1 (>= 50 %), 2 (less).
    pub occlusion: u8,
    /// KITTI truncation: the share of the projected 3D box outside the image.
    pub truncation: f32,
    /// Image box of the unoccluded silhouette: left, top, right, bottom (pixel edges).
    pub bbox: [f64; 4],
    pub label: Label,
    /// Index of the object in the generated scene (for debugging).
    pub scene_object: usize,
}

impl SynthInstance {
    /// Exact depth at image pixel `(x, y)` if it is in the clean mask.
    pub fn depth_at(&self, x: u32, y: u32) -> Option<f32> {
        if !self.clean.contains(i64::from(x), i64::from(y)) {
            return None;
        }
        let i = (y - self.clean.y0) as usize * self.clean.width as usize + (x - self.clean.x0) as usize;
        self.depth.get(i).copied()
    }
}

#[derive(Clone, Debug)]
pub struct SynthFrame {
    /// `NNNNNN`, the file stem.
    pub id: String,
    pub index: u32,
    pub split: Split,
    /// The frame's own seed (derived from split, dataset seed and index).
    pub seed: u64,
    /// Lidar frame, KITTI layout.
    pub points: Vec<Point>,
    /// Per point: the instance id it hit, 0 for background.
    pub point_instance: Vec<u16>,
    pub calib: KittiCalib,
    pub calibration: Calibration,
    pub labels: Vec<Label>,
    pub instances: Vec<SynthInstance>,
    pub image_w: u32,
    pub image_h: u32,
    /// Full-image exact depth of every clean-mask pixel, 0 elsewhere.
    pub depth: Vec<f32>,
    /// Full-image instance ids of the clean masks, 0 elsewhere.
    pub instance_map: Vec<u16>,
    /// Optional shaded RGB rendering (`image_w * image_h * 3`).
    pub image: Option<Vec<u8>>,
}

/// Frame options beyond the seed; none changes the frame's content.
#[derive(Clone, Debug, Default)]
pub struct FrameOptions {
    /// Render `image` (a full-image ray cast; costs about as much as the rest).
    pub image: bool,
    /// Threads for the ray casts, 0 = all cores (at most 8). The frame is
    /// the same for any count; `write_dataset` uses 1 per frame and runs
    /// frames in parallel instead.
    pub threads: usize,
}

/// Frame `index` of the dataset `(split, seed)`.
pub fn generate_frame(seed: u64, index: u32, split: Split) -> SynthFrame {
    generate_frame_with(seed, index, split, &FrameOptions::default())
}

pub fn generate_frame_with(seed: u64, index: u32, split: Split, opts: &FrameOptions) -> SynthFrame {
    let fs = frame_seed(split, seed, index);
    let layout = random_layout(&mut stream(fs, STREAM_LAYOUT));
    assemble(&layout, fs, index, split, opts)
}

/// Everything after the layout: shared by random frames and the reference frame.
pub fn assemble(layout: &Layout, fs: u64, index: u32, split: Split, opts: &FrameOptions) -> SynthFrame {
    let mut scene = layout.build();
    scene.set_threads(opts.threads);
    let calib = KittiCalib {
        p2: super::camera::KITTI_P2,
        r0_rect: super::camera::KITTI_R0_RECT,
        tr_velo_to_cam: super::camera::KITTI_TR_VELO_TO_CAM,
    };
    let camera = kitti_camera();
    let sweep = scan(&scene, &LidarModel::hdl64e(), &mut stream(fs, STREAM_LIDAR));
    let mut hits = PixelHits::new(camera.width, camera.height);
    let truth = ground_truth(&scene, &camera, &mut hits);
    let mut rng = stream(fs, STREAM_MASKS);
    let noise = NoiseModel::default();
    let (w, h) = (camera.width, camera.height);
    let mut instances = Vec::with_capacity(truth.len());
    for (k, t) in truth.into_iter().enumerate() {
        let (noisy, defect, contour) = noisy_mask(&t.clean, w, h, &noise, &mut rng);
        let q = iou(&noisy, &t.clean);
        let score = (0.35 + 0.6 * q + rng.random_range(-0.05..0.05)).clamp(0.05, 0.99);
        instances.push(SynthInstance {
            id: k as u32 + 1,
            noisy,
            defect,
            contour,
            score,
            class: t.class,
            clean: t.clean,
            depth: t.depth,
            visible_fraction: t.visible_fraction,
            occlusion: t.occlusion,
            truncation: t.truncation,
            bbox: t.label.bbox,
            label: t.label,
            scene_object: t.object,
        });
    }
    let mut depth = vec![0.0f32; w as usize * h as usize];
    let mut instance_map = vec![0u16; w as usize * h as usize];
    for inst in &instances {
        for (x, y) in inst.clean.pixels() {
            let i = y as usize * w as usize + x as usize;
            if let (Some(d), Some(m)) = (depth.get_mut(i), instance_map.get_mut(i)) {
                *d = inst.depth_at(x, y).unwrap_or(0.0);
                *m = inst.id as u16;
            }
        }
    }
    let mut object_to_id = vec![0u16; scene.objects.len()];
    for inst in &instances {
        if let Some(slot) = object_to_id.get_mut(inst.scene_object) {
            *slot = inst.id as u16;
        }
    }
    let point_instance = sweep
        .owners
        .iter()
        .map(|o| match o {
            Owner::Object(i) => object_to_id.get(*i as usize).copied().unwrap_or(0),
            _ => 0,
        })
        .collect();
    let image = opts.image.then(|| render(&scene, &camera, &mut hits, &instance_map));
    SynthFrame {
        id: format!("{index:06}"),
        index,
        split,
        seed: fs,
        points: sweep.points,
        point_instance,
        labels: instances.iter().map(|i| i.label.clone()).collect(),
        calibration: camera.calib.clone(),
        calib,
        instances,
        image_w: w,
        image_h: h,
        depth,
        instance_map,
        image,
    }
}

/// The camera of every frame. Its calibration is a set of compile-time
/// constants (checked by `camera::tests`); no input reaches this, so an
/// invalid constant is a bug worth stopping on. The generator runs offline
/// (`wysiwyd synth`), never on a request path.
fn kitti_camera() -> Camera {
    #[allow(clippy::expect_used)]
    Camera::kitti().expect("the built-in KITTI calibration constants are valid")
}

/// Per-object truth before the noisy masks.
struct Truth {
    class: ObjectClass,
    clean: Mask,
    depth: Vec<f32>,
    visible_fraction: f32,
    occlusion: u8,
    truncation: f32,
    label: Label,
    sort_depth: f64,
    object: usize,
}

fn ground_truth(scene: &Scene, camera: &Camera, hits: &mut PixelHits) -> Vec<Truth> {
    let mut boxes = Vec::new();
    for (i, obj) in scene.objects.iter().enumerate() {
        let bottom = camera.world_to_camera(&obj.bbox.bottom);
        if !obj.labelled || bottom[2] <= 0.5 || bottom[2] > MAX_LABEL_DEPTH_M {
            continue;
        }
        let Some(aabb) = scene.object_aabb(i) else { continue };
        let corners: Vec<P3<f32>> = aabb.vertices().to_vec();
        if let Some(b) = camera.project_box(&corners) {
            boxes.push((i, b));
        }
    }
    for (_, b) in &boxes {
        hits.cast_box(scene, camera, b);
    }
    let mut out = Vec::new();
    for (i, b) in boxes {
        let Some(obj) = scene.objects.get(i) else { continue };
        let Some(t) = object_truth(scene, camera, hits, i, &b) else { continue };
        let (clean, depth, visible, amodal, silhouette) = t;
        if visible < MIN_VISIBLE_PIXELS {
            continue;
        }
        let visible_fraction = visible as f32 / amodal.max(1) as f32;
        if visible_fraction < MIN_VISIBLE_FRACTION {
            continue;
        }
        let occlusion = if visible_fraction >= 0.9 {
            0
        } else if visible_fraction >= 0.5 {
            1
        } else {
            2
        };
        let truncation = truncation(camera, &obj.bbox.corners());
        let label = make_label(camera, obj, truncation, occlusion, silhouette);
        out.push(Truth {
            class: obj.class.clone(),
            clean,
            depth,
            visible_fraction,
            occlusion,
            truncation,
            sort_depth: label.location[2],
            label,
            object: i,
        });
    }
    out.sort_by(|a, b| a.sort_depth.total_cmp(&b.sort_depth).then(a.object.cmp(&b.object)));
    out
}

type ObjectPixels = (Mask, Vec<f32>, usize, usize, PixelBox);

/// Clean mask and depth (the pixels whose first hit is object `i`), the
/// visible and unoccluded pixel counts, and the unoccluded silhouette's box.
fn object_truth(scene: &Scene, camera: &Camera, hits: &PixelHits, i: usize, b: &PixelBox) -> Option<ObjectPixels> {
    let (w, h) = (b.width() as usize, b.height() as usize);
    // A pixel whose first hit lies beyond the object's farthest corner saw
    // past it, so only nearer hits (occluders) need the object-alone cast.
    let far = scene
        .object_aabb(i)
        .map_or(f32::MAX, |a| a.vertices().iter().map(|c| camera.world_to_camera(c)[2] as f32).fold(0.0, f32::max));
    let mut bits = vec![false; w * h];
    let mut depth = vec![0.0f32; w * h];
    let (mut visible, mut amodal) = (0usize, 0usize);
    let mut sil: Option<PixelBox> = None;
    for y in b.y_min..b.y_max {
        for x in b.x_min..b.x_max {
            let k = (y - b.y_min) as usize * w + (x - b.x_min) as usize;
            let mine = match hits.at(x, y) {
                Some((Owner::Object(o), d)) if o as usize == i => {
                    if let (Some(bit), Some(dd)) = (bits.get_mut(k), depth.get_mut(k)) {
                        *bit = true;
                        *dd = d;
                    }
                    visible += 1;
                    true
                }
                // Nothing hit, or a hit beyond the object: the ray missed it.
                None => false,
                Some((_, d)) if d > far => false,
                _ => scene
                    .cast_object(i, &camera.ray(x as f64 + 0.5, y as f64 + 0.5), super::camera::MAX_CAMERA_RANGE_M)
                    .is_some(),
            };
            if mine {
                amodal += 1;
                let s = sil.get_or_insert(PixelBox { x_min: x, y_min: y, x_max: x + 1, y_max: y + 1 });
                s.x_min = s.x_min.min(x);
                s.y_min = s.y_min.min(y);
                s.x_max = s.x_max.max(x + 1);
                s.y_max = s.y_max.max(y + 1);
            }
        }
    }
    let clean = Mask::from_crop(b.x_min, b.y_min, b.width(), b.height(), bits).ok()?;
    // Re-crop depth to the tightened mask.
    let tight = clean.clone().tightened();
    let mut tdepth = vec![0.0f32; tight.width as usize * tight.height as usize];
    for (x, y) in tight.pixels() {
        let src = (y - b.y_min) as usize * w + (x - b.x_min) as usize;
        let dst = (y - tight.y0) as usize * tight.width as usize + (x - tight.x0) as usize;
        if let (Some(d), Some(s)) = (tdepth.get_mut(dst), depth.get(src)) {
            *d = *s;
        }
    }
    Some((tight, tdepth, visible, amodal, sil?))
}

/// Share of the projected 3D box outside the image (KITTI's definition).
fn truncation(camera: &Camera, corners: &[P3<f32>; 8]) -> f32 {
    let mut pts = Vec::new();
    let mut behind = false;
    for c in corners {
        match camera.project(c) {
            Some(p) => pts.push(p),
            None => behind = true,
        }
    }
    if pts.is_empty() {
        return 1.0;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (u, v) in &pts {
        x0 = x0.min(*u);
        y0 = y0.min(*v);
        x1 = x1.max(*u);
        y1 = y1.max(*v);
    }
    let area = (x1 - x0).max(1e-6) * (y1 - y0).max(1e-6);
    let (w, h) = (camera.width as f64, camera.height as f64);
    let inside = (x1.min(w) - x0.max(0.0)).max(0.0) * (y1.min(h) - y0.max(0.0)).max(0.0);
    let t = (1.0 - inside / area).clamp(0.0, 1.0) as f32;
    if behind {
        t.max(0.5)
    } else {
        t
    }
}

fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    }
    if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

fn round_to(v: f64, digits: i32) -> f64 {
    let s = 10f64.powi(digits);
    (v * s).round() / s
}

fn make_label(camera: &Camera, obj: &super::scene::SceneObject, trunc: f32, occ: u8, sil: PixelBox) -> Label {
    let b = &obj.bbox;
    let loc = camera.world_to_camera(&b.bottom);
    // Heading through the calibration, so R0_rect and Tr's small rotations are honoured.
    let (s, c) = b.yaw.sin_cos();
    let ahead = camera.world_to_camera(&P3::new(b.bottom.x + c, b.bottom.y + s, b.bottom.z));
    let (hx, hz) = (ahead[0] - loc[0], ahead[2] - loc[2]);
    let rotation_y = wrap_angle((-hz).atan2(hx));
    let alpha = wrap_angle(rotation_y - loc[0].atan2(loc[2]));
    Label {
        kind: obj.class.name().to_string(),
        truncated: round_to(f64::from(trunc), 2),
        occluded: i32::from(occ),
        alpha: round_to(alpha, 2),
        bbox: [f64::from(sil.x_min), f64::from(sil.y_min), f64::from(sil.x_max), f64::from(sil.y_max)],
        dims_hwl: [round_to(f64::from(b.height), 2), round_to(f64::from(b.width), 2), round_to(f64::from(b.length), 2)],
        location: [round_to(loc[0], 2), round_to(loc[1], 2), round_to(loc[2], 2)],
        rotation_y: round_to(rotation_y, 2),
        score: None,
    }
}

/// A shaded rendering: grey by surface orientation and depth, instances tinted by class.
fn render(scene: &Scene, camera: &Camera, hits: &mut PixelHits, instance_map: &[u16]) -> Vec<u8> {
    let full = PixelBox { x_min: 0, y_min: 0, x_max: camera.width, y_max: camera.height };
    hits.cast_box(scene, camera, &full);
    let n = camera.width as usize * camera.height as usize;
    let mut rgb = vec![0u8; n * 3];
    for i in 0..n {
        let (owner, d, s) = (
            hits.owner.get(i).copied().flatten(),
            hits.depth.get(i).copied().unwrap_or(0.0),
            hits.shade.get(i).copied().unwrap_or(0.0),
        );
        let (y, x) = (i / camera.width as usize, i % camera.width as usize);
        let px = match owner {
            None => {
                let t = y as f32 / camera.height as f32;
                [(150.0 + 60.0 * t) as u8, (180.0 + 40.0 * t) as u8, 235]
            }
            Some(o) => {
                let fog = (d / 120.0).clamp(0.0, 1.0);
                let base = 40.0 + 170.0 * s;
                let v = base * (1.0 - fog) + 190.0 * fog;
                let tint = match (o, instance_map.get(i).copied().unwrap_or(0)) {
                    (_, 0) => [1.0, 1.0, 1.0],
                    (_, id) => {
                        [0.7 + 0.3 * ((id * 37 % 7) as f32 / 7.0), 0.75, 1.0 - 0.3 * ((id * 11 % 5) as f32 / 5.0)]
                    }
                };
                let _ = x;
                [(v * tint[0]).min(255.0) as u8, (v * tint[1]).min(255.0) as u8, (v * tint[2]).min(255.0) as u8]
            }
        };
        if let Some(dst) = rgb.get_mut(i * 3..i * 3 + 3) {
            dst.copy_from_slice(&px);
        }
    }
    rgb
}

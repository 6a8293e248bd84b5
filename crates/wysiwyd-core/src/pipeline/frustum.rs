//! Stage "frustum": project the frame's lidar once and gather, per mask, the
//! points whose pixel falls in it. Masks may overlap; a point in two masks
//! belongs to both frustums (each instance is densified on its own).

use crate::frame::Point;
use crate::geometry::{Calibration, MIN_DEPTH_M};
use crate::masks::Mask;
use rayon::prelude::*;

/// The lidar points of one mask, in frame order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frustum {
    /// Index into the frame's points.
    pub point_index: Vec<u32>,
    /// Camera-frame position, metres; `cam[i][2]` is the depth.
    pub cam: Vec<[f32; 3]>,
    /// Sub-pixel image position `(u, v)`; pixel `x` covers `[x, x + 1)`.
    pub pixel: Vec<[f32; 2]>,
}

impl Frustum {
    pub fn len(&self) -> usize {
        self.point_index.len()
    }
    pub fn is_empty(&self) -> bool {
        self.point_index.is_empty()
    }
    /// Camera-frame depths (z), aligned with the points.
    pub fn depths(&self) -> Vec<f32> {
        self.cam.iter().map(|c| c[2]).collect()
    }
    /// The points whose `keep` flag is set (`keep` aligned with the points).
    pub fn subset(&self, keep: &[bool]) -> Frustum {
        let mut out = Frustum::default();
        for (i, _) in keep.iter().enumerate().filter(|(_, k)| **k) {
            if let (Some(&index), Some(&cam), Some(&pixel)) =
                (self.point_index.get(i), self.cam.get(i), self.pixel.get(i))
            {
                out.push(index, cam, pixel);
            }
        }
        out
    }
    fn push(&mut self, index: u32, cam: [f32; 3], pixel: [f32; 2]) {
        self.point_index.push(index);
        self.cam.push(cam);
        self.pixel.push(pixel);
    }
}

/// Width in pixels of the column bands that index the masks.
const BAND: usize = 32;

/// The crop rectangle of a mask in image pixels, for a cheap reject before
/// the bit lookup (most projected points are outside most masks).
#[derive(Clone, Copy)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

/// Points per parallel job: big enough that a job's setup (an empty
/// frustum per mask) is noise, small enough to spread a 120 k-point frame.
const CHUNK: usize = 16 * 1024;

/// One frustum per mask, in mask order. Points behind the camera (or nearer
/// than `MIN_DEPTH_M`), outside the image, or non-finite are skipped.
/// Chunks of points are projected in parallel (current rayon pool) and
/// joined in point order, so the result is the serial one.
pub fn gather(points: &[Point], calib: &Calibration, image_w: u32, image_h: u32, masks: &[&Mask]) -> Vec<Frustum> {
    if masks.is_empty() {
        return Vec::new();
    }
    let index = MaskIndex::new(masks, image_w);
    let parts: Vec<Vec<Frustum>> = points
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, chunk)| gather_chunk(chunk, c * CHUNK, calib, image_w, image_h, &index))
        .collect();
    let mut out = vec![Frustum::default(); masks.len()];
    for (k, f) in out.iter_mut().enumerate() {
        let n: usize = parts.iter().filter_map(|p| p.get(k)).map(Frustum::len).sum();
        f.point_index.reserve_exact(n);
        f.cam.reserve_exact(n);
        f.pixel.reserve_exact(n);
        for part in parts.iter().filter_map(|p| p.get(k)) {
            f.point_index.extend_from_slice(&part.point_index);
            f.cam.extend_from_slice(&part.cam);
            f.pixel.extend_from_slice(&part.pixel);
        }
    }
    out
}

/// The masks, their crop rectangles, and which masks meet each column band.
struct MaskIndex<'m> {
    masks: &'m [&'m Mask],
    rects: Vec<Rect>,
    /// Masks whose crop meets each band of BAND image columns: a point tests
    /// only the few masks of its band, not all of them.
    bands: Vec<Vec<u32>>,
}

impl<'m> MaskIndex<'m> {
    fn new(masks: &'m [&'m Mask], image_w: u32) -> Self {
        let rects = masks
            .iter()
            .map(|m| Rect {
                x0: m.x0 as f64,
                y0: m.y0 as f64,
                x1: m.x0 as f64 + m.width as f64,
                y1: m.y0 as f64 + m.height as f64,
            })
            .collect();
        let n_bands = (image_w as usize).div_ceil(BAND);
        let mut bands: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
        for (k, m) in masks.iter().enumerate() {
            let first = m.x0 as usize / BAND;
            let last = ((m.x0 as usize + m.width as usize).saturating_sub(1) / BAND).min(n_bands.saturating_sub(1));
            for band in bands.iter_mut().take(last + 1).skip(first) {
                if m.width > 0 && m.height > 0 {
                    band.push(k as u32);
                }
            }
        }
        MaskIndex { masks, rects, bands }
    }
}

/// The frustums of `points` (frame indices from `base`), one per mask.
fn gather_chunk(
    points: &[Point],
    base: usize,
    calib: &Calibration,
    image_w: u32,
    image_h: u32,
    index: &MaskIndex<'_>,
) -> Vec<Frustum> {
    let mut out = vec![Frustum::default(); index.masks.len()];
    let (w, h) = (image_w as f64, image_h as f64);
    // The same maths as `Calibration::lidar_to_camera` and `camera_to_pixel`,
    // unrolled, with depth computed first: about half of a spinning lidar's
    // points are behind the camera and cost one dot product.
    let t = calib.lidar_to_cam();
    let pm = calib.projection();
    let row = |r: usize| [t[(r, 0)], t[(r, 1)], t[(r, 2)], t[(r, 3)]];
    let (tx, ty, tz) = (row(0), row(1), row(2));
    let prow = |r: usize| [pm[(r, 0)], pm[(r, 1)], pm[(r, 2)], pm[(r, 3)]];
    let (px, py, pz) = (prow(0), prow(1), prow(2));
    let dot = |m: &[f64; 4], x: f64, y: f64, z: f64| m[0] * x + m[1] * y + m[2] * z + m[3];
    for (i, p) in points.iter().enumerate() {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let cz = dot(&tz, x, y, z);
        // `is_nan` too: a NaN coordinate passes no comparison.
        if cz.is_nan() || cz < MIN_DEPTH_M {
            continue;
        }
        let cam = [dot(&tx, x, y, z), dot(&ty, x, y, z), cz];
        let hz = dot(&pz, cam[0], cam[1], cam[2]);
        if hz.is_nan() || hz <= 0.0 {
            continue;
        }
        let (u, v) = (dot(&px, cam[0], cam[1], cam[2]) / hz, dot(&py, cam[0], cam[1], cam[2]) / hz);
        if !(u >= 0.0 && u < w && v >= 0.0 && v < h) {
            continue;
        }
        let Some(band) = index.bands.get(u as usize / BAND) else { continue };
        let (x, y) = (u.floor() as i64, v.floor() as i64);
        let cam32 = [cam[0] as f32, cam[1] as f32, cam[2] as f32];
        for &k in band {
            let k = k as usize;
            let (Some(mask), Some(r), Some(f)) = (index.masks.get(k), index.rects.get(k), out.get_mut(k)) else {
                continue;
            };
            if u >= r.x0 && u < r.x1 && v >= r.y0 && v < r.y1 && mask.contains(x, y) {
                f.push((base + i) as u32, cam32, [u as f32, v as f32]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM};

    /// Camera looking down lidar +x: cam = (-y, -z, x); f = 100, c = (50, 40).
    fn calib() -> Calibration {
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
        let t = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        Calibration::generic(&k, &t).unwrap()
    }

    fn rect(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        Mask { x0, y0, width: w, height: h, bits: vec![true; (w * h) as usize] }
    }

    #[test]
    fn parallel_chunks_give_the_serial_result() {
        // Enough points for several chunks, spread over the image and
        // behind the camera; masks overlap and straddle band edges.
        let c = calib();
        let n = CHUNK * 3 + 123;
        let points: Vec<Point> = (0..n)
            .map(|i| {
                let f = i as f32;
                [(f * 0.37) % 30.0 - 5.0, (f * 0.11) % 8.0 - 4.0, (f * 0.07) % 3.0 - 1.5, 0.0]
            })
            .collect();
        let masks = [rect(10, 10, 40, 30), rect(30, 20, 50, 40), rect(0, 0, 100, 80)];
        let refs: Vec<&Mask> = masks.iter().collect();
        let got = gather(&points, &c, 100, 80, &refs);
        for (k, mask) in masks.iter().enumerate() {
            let mut want = Frustum::default();
            for (i, p) in points.iter().enumerate() {
                let cam = c.lidar_to_camera([p[0], p[1], p[2]]);
                if cam[2] < MIN_DEPTH_M {
                    continue;
                }
                let Some((u, v)) = c.camera_to_pixel(cam) else { continue };
                if (0.0..100.0).contains(&u)
                    && (0.0..80.0).contains(&v)
                    && mask.contains(u.floor() as i64, v.floor() as i64)
                {
                    want.push(i as u32, [cam[0] as f32, cam[1] as f32, cam[2] as f32], [u as f32, v as f32]);
                }
            }
            assert!(want.len() > 100, "mask {k} should see points from several chunks");
            assert_eq!(got[k].point_index, want.point_index, "mask {k}");
            assert_eq!(got[k].pixel, want.pixel, "mask {k}");
        }
    }

    #[test]
    fn gathers_points_per_mask_with_overlap() {
        let c = calib();
        // Lidar (10, -0.5, 0.2) -> cam (0.5, -0.2, 10) -> pixel (55, 38).
        let points = vec![
            [10.0, -0.5, 0.2, 1.0],
            [-10.0, 0.0, 0.0, 1.0],  // behind the camera
            [10.0, -10.0, 0.0, 1.0], // u = 150: outside a 100-wide image
            [20.0, 0.0, 0.0, 1.0],   // pixel (50, 40)
            [f32::NAN, 0.0, 0.0, 1.0],
        ];
        let a = rect(50, 35, 10, 10); // both points
        let b = rect(54, 37, 3, 3); // only the first
        let far = rect(0, 0, 5, 5); // none
        let f = gather(&points, &c, 100, 80, &[&a, &b, &far]);
        assert_eq!(f.len(), 3);
        assert_eq!(f[0].point_index, vec![0, 3]);
        assert_eq!(f[1].point_index, vec![0]);
        assert!(f[2].is_empty());
        let [u, v] = f[0].pixel[0];
        assert!((u - 55.0).abs() < 1e-4 && (v - 38.0).abs() < 1e-4, "{u} {v}");
        let [x, y, z] = f[0].cam[0];
        assert!((x - 0.5).abs() < 1e-6 && (y + 0.2).abs() < 1e-6 && (z - 10.0).abs() < 1e-6);
        assert_eq!(f[0].depths(), vec![10.0, 20.0]);
    }

    #[test]
    fn matches_the_calibration_projection_on_kitti() {
        let c = Calibration::kitti(&KITTI_P2, &KITTI_R0_RECT, &KITTI_TR_VELO_TO_CAM).unwrap();
        let points: Vec<Point> =
            (0..400).map(|i| [5.0 + (i % 20) as f32 * 2.0, (i / 20) as f32 - 10.0, -1.0, 0.0]).collect();
        let all = Mask { x0: 0, y0: 0, width: 1242, height: 375, bits: vec![true; 1242 * 375] };
        let f = &gather(&points, &c, 1242, 375, &[&all])[0];
        assert!(f.len() > 100);
        for ((&i, cam), px) in f.point_index.iter().zip(&f.cam).zip(&f.pixel) {
            let p = points[i as usize];
            let want = c.lidar_to_camera([p[0], p[1], p[2]]);
            let (u, v) = c.camera_to_pixel(want).unwrap();
            assert!((0..3).all(|k| (cam[k] as f64 - want[k]).abs() < 1e-5));
            assert!((px[0] as f64 - u).abs() < 1e-3 && (px[1] as f64 - v).abs() < 1e-3);
        }
    }

    #[test]
    fn respects_mask_bits_not_just_the_crop() {
        let c = calib();
        let points = vec![[10.0, -0.5, 0.25, 1.0]]; // pixel (55, 37.5), exactly
        let mut m = rect(55, 37, 2, 1);
        m.bits[0] = false;
        assert!(gather(&points, &c, 100, 80, &[&m])[0].is_empty());
        m.bits[0] = true;
        assert_eq!(gather(&points, &c, 100, 80, &[&m])[0].len(), 1);
        assert!(gather(&points, &c, 100, 80, &[]).is_empty());
    }
}

//! Segmenter-like masks from clean ones, after what E2EC gives: one closed
//! contour of 128 points per instance. The clean mask's outer contour is
//! traced along pixel edges, resampled to 128 points, jittered (more for
//! small masks) with a smooth low-frequency wobble, grown or shrunk as a
//! whole, and for a share of instances made to bleed onto the background (an
//! outward bulge) or to miss a part (a chord cuts an arc off); the polygon is
//! rasterised back with the project's polygon rule.

use rand::Rng;
use rand_distr::{Distribution, Normal};
use wysiwyd_core::masks::{rasterize_polygons, Mask};

/// Contour points per instance, as E2EC predicts.
pub const CONTOUR_POINTS: usize = 128;

/// Knobs of the noise model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseModel {
    /// Per-point jitter in pixels for a large mask (one of side >= 100 px)...
    pub jitter_px: f32,
    /// ...plus this much more as the mask shrinks to nothing.
    pub jitter_small_px: f32,
    /// Whole-contour offset sigma (dilate > 0, erode < 0), pixels plus a share of the mask size.
    pub offset_px: f32,
    pub offset_rel: f32,
    /// Low-frequency wobble amplitude relative to the mask size.
    pub wobble_rel: f32,
    /// Probability of a bleed onto the background, and of a missing part.
    pub p_bleed: f64,
    pub p_cut: f64,
}

impl Default for NoiseModel {
    fn default() -> Self {
        NoiseModel {
            jitter_px: 0.7,
            jitter_small_px: 1.3,
            offset_px: 0.6,
            offset_rel: 0.006,
            wobble_rel: 0.01,
            p_bleed: 0.075,
            p_cut: 0.075,
        }
    }
}

/// What was done to one mask (kept for statistics and tests).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Defect {
    None,
    Bleed,
    Cut,
}

/// A noisy version of `clean` in an `image_w` x `image_h` image, the
/// defect applied, and the 128-point contour it was rasterised from.
pub fn noisy_mask(
    clean: &Mask,
    image_w: u32,
    image_h: u32,
    model: &NoiseModel,
    rng: &mut impl Rng,
) -> (Mask, Defect, Vec<[f32; 2]>) {
    // Draw the decisions first so every mask uses the same number of draws up to here.
    let u: f64 = rng.random();
    let defect = if u < model.p_bleed {
        Defect::Bleed
    } else if u < model.p_bleed + model.p_cut {
        Defect::Cut
    } else {
        Defect::None
    };
    let Some(region) = main_region(clean) else { return (Mask::empty(), Defect::None, Vec::new()) };
    let contour = trace_outer(&region);
    let mut pts = resample(&contour, CONTOUR_POINTS);
    if pts.len() < 3 {
        return (clean.clone(), Defect::None, pts);
    }
    let size = (region.pixel_count() as f32).sqrt().max(1.0);
    let normals = normals(&pts);
    let jitter = model.jitter_px + model.jitter_small_px * (1.0 - (size / 100.0).min(1.0));
    let offset = Normal::new(0.0, model.offset_px + model.offset_rel * size).map_or(0.0, |n| n.sample(rng));
    // A smooth wobble: three random Fourier modes along the contour.
    let mut modes = [(0.0f32, 0.0f32); 3];
    for (k, m) in modes.iter_mut().enumerate() {
        *m = (
            rng.random_range(-1.0..1.0) * model.wobble_rel * size / (k as f32 + 1.0),
            rng.random_range(0.0..std::f32::consts::TAU),
        );
    }
    let white = Normal::new(0.0f32, jitter).ok();
    let n = pts.len();
    for (i, (p, nrm)) in pts.iter_mut().zip(&normals).enumerate() {
        let t = i as f32 / n as f32 * std::f32::consts::TAU;
        let wobble: f32 = modes.iter().enumerate().map(|(k, (a, ph))| a * ((k as f32 + 2.0) * t + ph).sin()).sum();
        let along = white.map_or(0.0, |w| w.sample(rng));
        let across = white.map_or(0.0, |w| w.sample(rng));
        let d = offset + wobble + across;
        p[0] += nrm[0] * d - nrm[1] * along * 0.5;
        p[1] += nrm[1] * d + nrm[0] * along * 0.5;
    }
    let centre = rng.random_range(0..n);
    let half = rng.random_range(n / 16..=n / 6).max(1);
    let amount: f32 = rng.random_range(0.12..0.35);
    match defect {
        Defect::Bleed => {
            for j in 0..=2 * half {
                let k = (centre + n - half + j) % n;
                let x = (j as f32 - half as f32) / half as f32;
                let w = (std::f32::consts::FRAC_PI_2 * x).cos().powi(2);
                if let (Some(p), Some(nrm)) = (pts.get_mut(k), normals.get(k)) {
                    p[0] += nrm[0] * amount * size * w;
                    p[1] += nrm[1] * amount * size * w;
                }
            }
        }
        Defect::Cut => {
            let a = pts.get((centre + n - half) % n).copied().unwrap_or_default();
            let b = pts.get((centre + half) % n).copied().unwrap_or_default();
            for j in 1..2 * half {
                let k = (centre + n - half + j) % n;
                let f = j as f32 / (2 * half) as f32;
                if let Some(p) = pts.get_mut(k) {
                    *p = [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
                }
            }
        }
        Defect::None => {}
    }
    let flat: Vec<f32> = pts.iter().flat_map(|p| [p[0], p[1]]).collect();
    match rasterize_polygons(&[flat], image_w, image_h) {
        Ok(m) if !m.is_empty() => (m, defect, pts),
        _ => (clean.clone(), Defect::None, pts),
    }
}

/// Intersection over union of two masks.
pub fn iou(a: &Mask, b: &Mask) -> f32 {
    let inter = a.pixels().filter(|(x, y)| b.contains(i64::from(*x), i64::from(*y))).count();
    let union = a.pixel_count() + b.pixel_count() - inter;
    if union == 0 {
        return 1.0;
    }
    inter as f32 / union as f32
}

/// A dense bitmap with a margin, for morphology and tracing.
#[derive(Clone, Debug)]
struct Grid {
    x0: i64,
    y0: i64,
    w: usize,
    h: usize,
    bits: Vec<bool>,
}

impl Grid {
    fn from_mask(m: &Mask, pad: usize) -> Grid {
        let (w, h) = (m.width as usize + 2 * pad, m.height as usize + 2 * pad);
        let mut bits = vec![false; w * h];
        for (x, y) in m.pixels() {
            let (gx, gy) = ((x - m.x0) as usize + pad, (y - m.y0) as usize + pad);
            if let Some(b) = bits.get_mut(gy * w + gx) {
                *b = true;
            }
        }
        Grid { x0: i64::from(m.x0) - pad as i64, y0: i64::from(m.y0) - pad as i64, w, h, bits }
    }

    fn get(&self, x: i64, y: i64) -> bool {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 {
            return false;
        }
        self.bits.get(y as usize * self.w + x as usize).copied().unwrap_or(false)
    }

    fn pixel_count(&self) -> usize {
        self.bits.iter().filter(|b| **b).count()
    }

    /// Square max (dilate) or min (erode) filter of radius `r`, separable.
    fn morph(&self, r: usize, dilate: bool) -> Grid {
        let pass = |src: &[bool], w: usize, h: usize, horizontal: bool| -> Vec<bool> {
            let mut out = vec![!dilate; w * h];
            let (outer, inner) = if horizontal { (h, w) } else { (w, h) };
            for o in 0..outer {
                let idx = |i: usize| if horizontal { o * w + i } else { i * w + o };
                // Count of set pixels in the window [i - r, i + r].
                let mut count = 0usize;
                let val = |i: usize| usize::from(src.get(idx(i)).copied().unwrap_or(false));
                for i in 0..r.min(inner) {
                    count += val(i);
                }
                for i in 0..inner {
                    if i + r < inner {
                        count += val(i + r);
                    }
                    if i > r {
                        count -= val(i - r - 1);
                    }
                    let lo = i.saturating_sub(r);
                    let hi = (i + r).min(inner - 1);
                    let full = hi - lo + 1 == 2 * r + 1;
                    let v = if dilate { count > 0 } else { full && count == 2 * r + 1 };
                    if let Some(slot) = out.get_mut(idx(i)) {
                        *slot = v;
                    }
                }
            }
            out
        };
        let a = pass(&self.bits, self.w, self.h, true);
        let b = pass(&a, self.w, self.h, false);
        Grid { bits: b, ..self.clone() }
    }

    /// The largest 4-connected component (ties: the first in row-major order).
    fn largest_component(&self) -> Grid {
        let mut label = vec![0u32; self.bits.len()];
        let (mut best, mut best_size, mut next) = (0u32, 0usize, 0u32);
        let mut stack = Vec::new();
        for start in 0..self.bits.len() {
            if !self.bits.get(start).copied().unwrap_or(false) || label.get(start).copied().unwrap_or(1) != 0 {
                continue;
            }
            next += 1;
            let mut size = 0usize;
            stack.push(start);
            if let Some(l) = label.get_mut(start) {
                *l = next;
            }
            while let Some(i) = stack.pop() {
                size += 1;
                let (x, y) = ((i % self.w) as i64, (i / self.w) as i64);
                for (nx, ny) in [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)] {
                    if self.get(nx, ny) {
                        let j = ny as usize * self.w + nx as usize;
                        if let Some(l) = label.get_mut(j) {
                            if *l == 0 {
                                *l = next;
                                stack.push(j);
                            }
                        }
                    }
                }
            }
            if size > best_size {
                (best, best_size) = (next, size);
            }
        }
        Grid { bits: label.iter().map(|l| *l == best && best != 0).collect(), ..self.clone() }
    }

    fn component_count_above(&self, share: f64) -> bool {
        let total = self.pixel_count();
        let largest = self.largest_component().pixel_count();
        (largest as f64) < share * total as f64
    }
}

/// The one region the contour goes around: the largest 4-connected
/// component, after closing gaps (a pole in front of a car splits it) when
/// that component holds less than 95 % of the pixels.
fn main_region(clean: &Mask) -> Option<Grid> {
    if clean.is_empty() {
        return None;
    }
    let size = (clean.pixel_count() as f32).sqrt();
    let r = (size * 0.04).ceil().max(2.0) as usize;
    let g = Grid::from_mask(clean, r + 1);
    let g = if g.component_count_above(0.95) { g.morph(r, true).morph(r, false) } else { g };
    let g = g.largest_component();
    (g.pixel_count() > 0).then_some(g)
}

/// The outer boundary of the region along pixel edges, as image-space
/// corner points, clockwise on screen (the region on the right).
fn trace_outer(g: &Grid) -> Vec<[f32; 2]> {
    let Some(start) = g.bits.iter().position(|b| *b) else { return Vec::new() };
    let (sx, sy) = ((start % g.w) as i64, (start / g.w) as i64);
    // Start at the top-left corner of the first pixel, heading east along its top edge.
    let (mut vx, mut vy, mut dx, mut dy) = (sx, sy, 1i64, 0i64);
    let quadrant =
        |vx: i64, vy: i64, qx: i64, qy: i64| g.get(vx + if qx < 0 { -1 } else { 0 }, vy + if qy < 0 { -1 } else { 0 });
    let mut out = Vec::new();
    let limit = 4 * (g.w + 1) * (g.h + 1);
    loop {
        out.push([(vx + g.x0) as f32, (vy + g.y0) as f32]);
        vx += dx;
        vy += dy;
        let (rx, ry) = (-dy, dx);
        let right = quadrant(vx, vy, dx + rx, dy + ry);
        let left = quadrant(vx, vy, dx - rx, dy - ry);
        (dx, dy) = if !right {
            (rx, ry)
        } else if left {
            (-rx, -ry)
        } else {
            (dx, dy)
        };
        if (vx, vy, dx, dy) == (sx, sy, 1, 0) || out.len() > limit {
            break;
        }
    }
    out
}

/// `n` points evenly spaced by arc length along the closed polyline.
fn resample(poly: &[[f32; 2]], n: usize) -> Vec<[f32; 2]> {
    let m = poly.len();
    if m < 2 {
        return poly.to_vec();
    }
    let seg = |i: usize| {
        let (a, b) = (poly.get(i).copied().unwrap_or_default(), poly.get((i + 1) % m).copied().unwrap_or_default());
        (a, b, ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt())
    };
    let total: f32 = (0..m).map(|i| seg(i).2).sum();
    let mut out = Vec::with_capacity(n);
    let (mut i, mut acc) = (0usize, 0.0f32);
    for k in 0..n {
        let target = total * k as f32 / n as f32;
        while i < m && acc + seg(i).2 < target {
            acc += seg(i).2;
            i += 1;
        }
        let (a, b, len) = seg(i.min(m - 1));
        let f = if len > 0.0 { ((target - acc) / len).clamp(0.0, 1.0) } else { 0.0 };
        out.push([a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]);
    }
    out
}

/// Outward unit normals of a clockwise-on-screen closed contour.
fn normals(pts: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let n = pts.len();
    (0..n)
        .map(|i| {
            let a = pts.get((i + n - 1) % n).copied().unwrap_or_default();
            let b = pts.get((i + 1) % n).copied().unwrap_or_default();
            let (tx, ty) = (b[0] - a[0], b[1] - a[1]);
            let len = (tx * tx + ty * ty).sqrt().max(1e-6);
            [ty / len, -tx / len]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rect(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        Mask::from_crop(x0, y0, w, h, vec![true; (w * h) as usize]).unwrap()
    }

    fn union(a: &Mask, b: &Mask) -> Mask {
        let x0 = a.x0.min(b.x0);
        let y0 = a.y0.min(b.y0);
        let x1 = (a.x0 + a.width).max(b.x0 + b.width);
        let y1 = (a.y0 + a.height).max(b.y0 + b.height);
        let (w, h) = (x1 - x0, y1 - y0);
        let bits = (0..h * w)
            .map(|i| {
                let (x, y) = (i64::from(x0 + i % w), i64::from(y0 + i / w));
                a.contains(x, y) || b.contains(x, y)
            })
            .collect();
        Mask::from_crop(x0, y0, w, h, bits).unwrap()
    }

    #[test]
    fn traced_contour_rasterises_back_exactly() {
        // An L shape with a notch: the pixel-edge contour reproduces it.
        let m = union(&rect(10, 20, 30, 8), &rect(10, 20, 6, 25));
        let g = main_region(&m).unwrap();
        let c = trace_outer(&g);
        assert_eq!(c.len(), 2 * (30 + 25)); // perimeter in pixel edges
        let flat: Vec<f32> = c.iter().flat_map(|p| [p[0], p[1]]).collect();
        let back = rasterize_polygons(&[flat], 100, 100).unwrap();
        assert_eq!(back, m.clone().tightened());
        // Clockwise on screen: positive shoelace area with y down.
        let area: f32 = (0..c.len())
            .map(|i| {
                let (a, b) = (c[i], c[(i + 1) % c.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum::<f32>()
            / 2.0;
        assert!((area - m.pixel_count() as f32).abs() < 1e-3, "{area}");
        let n = normals(&resample(&c, 128));
        // The first point is the top-left corner heading east; its neighbours' normal points up.
        assert!(n[1][1] < -0.9, "{:?}", n[1]);
    }

    #[test]
    fn resampling_is_even() {
        let c = trace_outer(&main_region(&rect(0, 0, 32, 32)).unwrap());
        let r = resample(&c, 128);
        assert_eq!(r.len(), 128);
        for w in r.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
            assert!((d - 1.0).abs() < 1e-3, "{d}");
        }
    }

    #[test]
    fn noisy_masks_stay_close_except_defects() {
        let clean = rect(100, 100, 120, 60);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let (mut ok, mut defects) = (0, 0);
        for _ in 0..200 {
            let (noisy, defect, contour) = noisy_mask(&clean, 1242, 375, &NoiseModel::default(), &mut rng);
            assert_eq!(contour.len(), CONTOUR_POINTS);
            let j = iou(&noisy, &clean);
            if defect == Defect::None {
                assert!(j > 0.8, "{j}");
                ok += 1;
            } else {
                assert!(j > 0.4, "{j} {defect:?}");
                defects += 1;
            }
        }
        assert!(defects > 10 && defects < 55, "{defects} of {}", ok + defects);
    }

    #[test]
    fn split_masks_become_one_region() {
        // Two halves of a car split by a 3-pixel pole.
        let m = union(&rect(0, 0, 40, 30), &rect(43, 0, 40, 30));
        let g = main_region(&m).unwrap();
        assert!(g.pixel_count() >= 83 * 30 - 10, "{}", g.pixel_count());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (noisy, _, _) =
            noisy_mask(&m, 200, 100, &NoiseModel { p_bleed: 0.0, p_cut: 0.0, ..Default::default() }, &mut rng);
        assert!(iou(&noisy, &m) > 0.75, "{}", iou(&noisy, &m));
        assert!(iou(&Mask::empty(), &Mask::empty()) == 1.0);
    }

    #[test]
    fn morphology_radius() {
        let g = Grid::from_mask(&rect(5, 5, 1, 1), 3);
        let d = g.morph(2, true);
        assert_eq!(d.pixel_count(), 25);
        assert_eq!(d.morph(2, false).pixel_count(), 1);
    }
}

//! IP-Basic-style morphological depth completion (Ku et al. 2018, "In
//! Defense of Classical Image Processing: Fast Depth Completion on the CPU"),
//! the `fill_in_fast` pipeline, on one mask:
//!
//! invert (`d -> 100 - d`), 5x5 diamond dilation, 5x5 full closing, fill
//! empty pixels from a 7x7 full dilation, 5x5 median blur, 5x5 Gaussian blur
//! of the valid pixels, re-invert.
//!
//! One deliberate change: the Gaussian is normalised over the valid pixels of
//! its window. IP-Basic blurs the whole image and keeps the result at valid
//! pixels, which on a full lidar image (filled almost everywhere) barely
//! matters; here everything outside the object is empty, and averaging those
//! zeros in (inverted depth 0 = 100 m) would push every edge pixel of the
//! filled region tens of metres back, an artefact of the crop, not of the method.
//!
//! Left out: the "extrapolate" branch (extend the top row of each column to
//! the image top, 31x31 fill), which the paper's fast default also skips and
//! which only makes sense on the whole image. The depth image holds only the
//! mask's own frustum points, on the mask box padded by `PAD`, which exceeds
//! the reach of all the filters: the result equals running the pipeline on
//! a full-size image holding those points. Medians and blurs are evaluated
//! only where the sampled pixels need them, so the cost stays bounded for
//! large masks.

use crate::masks::Mask;
use crate::pipeline::frustum::Frustum;
use crate::pipeline::grid::{tight_box, Grid};

/// Depths are inverted against this, so that max-filters prefer near points.
const MAX_DEPTH: f32 = 100.0;
/// Below this (inverted) a pixel is empty, as in IP-Basic.
const VALID: f32 = 0.1;
/// Total reach of the filters: 2 + 2 + 2 + 3 + 2 + 2.
const PAD: u32 = 13;

/// IP-Basic's `DIAMOND_KERNEL_5` (as offsets; the filter uses its decomposition).
#[cfg(test)]
const DIAMOND5: [(i64, i64); 13] =
    [(0, -2), (-1, -1), (0, -1), (1, -1), (-2, 0), (-1, 0), (0, 0), (1, 0), (2, 0), (-1, 1), (0, 1), (1, 1), (0, 2)];
/// OpenCV's 5-tap Gaussian for `sigma <= 0` (`getGaussianKernel(5, 0)`).
const GAUSS5: [f32; 5] = [0.0625, 0.25, 0.375, 0.25, 0.0625];

/// A float image, row-major.
#[derive(Clone, Debug, PartialEq)]
struct Image {
    w: usize,
    h: usize,
    data: Vec<f32>,
}

impl Image {
    fn zeros(w: usize, h: usize) -> Self {
        Image { w, h, data: vec![0.0; w * h] }
    }
    fn get(&self, x: i64, y: i64) -> Option<f32> {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 {
            return None;
        }
        self.data.get(y as usize * self.w + x as usize).copied()
    }
    /// Replicated border (OpenCV's median blur).
    fn get_clamped(&self, x: i64, y: i64) -> f32 {
        let x = x.clamp(0, self.w as i64 - 1);
        let y = y.clamp(0, self.h as i64 - 1);
        self.get(x, y).unwrap_or(0.0)
    }
    /// Reflect-101 border (OpenCV's default for blurs): -1 -> 1, w -> w - 2.
    fn get_reflected(&self, x: i64, y: i64) -> f32 {
        let reflect = |c: i64, n: i64| {
            if n <= 1 {
                return 0;
            }
            let period = 2 * (n - 1);
            let c = c.rem_euclid(period);
            if c < n {
                c
            } else {
                period - c
            }
        };
        self.get(reflect(x, self.w as i64), reflect(y, self.h as i64)).unwrap_or(0.0)
    }
}

/// Max (`dilate`) or min filter of radius `r` along rows (`horizontal`) or
/// columns; pixels outside the image do not take part (OpenCV's default
/// border for morphology).
fn pass(img: &Image, r: usize, horizontal: bool, dilate: bool) -> Image {
    let pick = |a: f32, b: f32| if dilate { a.max(b) } else { a.min(b) };
    let (w, h) = (img.w, img.h);
    let mut out = img.clone();
    if w == 0 || h == 0 {
        return out;
    }
    if horizontal {
        // Shifted copies of the row, combined elementwise (vectorises).
        for (src, dst) in img.data.chunks_exact(w).zip(out.data.chunks_exact_mut(w)) {
            for k in 1..=r.min(w - 1) {
                for (o, &v) in dst.iter_mut().zip(src.get(k..).unwrap_or(&[])) {
                    *o = pick(*o, v);
                }
                for (o, &v) in dst.iter_mut().skip(k).zip(src) {
                    *o = pick(*o, v);
                }
            }
        }
    } else {
        for y in 0..h {
            let (lo, hi) = (y.saturating_sub(r), (y + r + 1).min(h));
            let Some(dst) = out.data.get_mut(y * w..(y + 1) * w) else { continue };
            for yy in lo..hi {
                if let Some(src) = img.data.get(yy * w..(yy + 1) * w) {
                    for (o, &v) in dst.iter_mut().zip(src) {
                        *o = pick(*o, v);
                    }
                }
            }
        }
    }
    out
}

/// Max or min filter over a full `(2r+1)^2` square, as two separable passes.
fn square(img: &Image, r: usize, dilate: bool) -> Image {
    pass(&pass(img, r, true, dilate), r, false, dilate)
}

/// Dilation by `DIAMOND5`: the diamond is the union of a 5-long row, a
/// 5-long column and the 3x3 square, so it is the max of three cheap filters.
fn dilate_diamond5(img: &Image) -> Image {
    let (row, col, sq) = (pass(img, 2, true, true), pass(img, 2, false, true), square(img, 1, true));
    let mut out = row;
    for ((o, &c), &q) in out.data.iter_mut().zip(&col.data).zip(&sq.data) {
        *o = o.max(c).max(q);
    }
    out
}

fn close(img: &Image, r: usize) -> Image {
    square(&square(img, r, true), r, false)
}

/// Compare-exchanges `(i, j)` (afterwards `p[i] <= p[j]`), unrolled with
/// constant indices so they compile to plain min/max.
macro_rules! network {
    ($p:ident, $lo:ident, $hi:ident; $(($i:literal, $j:literal))*) => {
        $(
            let (a, b) = ($p[$i], $p[$j]);
            $p[$i] = $lo(a, b);
            $p[$j] = $hi(a, b);
        )*
    };
}

/// The median of 25 by Devillard's `opt_med25` network ("Fast median
/// search", 1998): 99 compare-exchanges, after which `p[12]` is the median.
/// Checked exhaustively below by the 0-1 principle.
fn median25<T: Copy>(p: &mut [T; 25], lo: impl Fn(T, T) -> T, hi: impl Fn(T, T) -> T) -> T {
    network!(p, lo, hi;
        (0, 1) (3, 4) (2, 4) (2, 3) (6, 7) (5, 7) (5, 6) (9, 10) (8, 10) (8, 9) (12, 13) (11, 13) (11, 12) (15, 16)
        (14, 16) (14, 15) (18, 19) (17, 19) (17, 18) (21, 22) (20, 22) (20, 21) (23, 24) (2, 5) (3, 6) (0, 6) (0, 3)
        (4, 7) (1, 7) (1, 4) (11, 14) (8, 14) (8, 11) (12, 15) (9, 15) (9, 12) (13, 16) (10, 16) (10, 13) (20, 23)
        (17, 23) (17, 20) (21, 24) (18, 24) (18, 21) (19, 22) (8, 17) (9, 18) (0, 18) (0, 9) (10, 19) (1, 19) (1, 10)
        (11, 20) (2, 20) (2, 11) (12, 21) (3, 21) (3, 12) (13, 22) (4, 22) (4, 13) (14, 23) (5, 23) (5, 14) (15, 24)
        (6, 24) (6, 15) (7, 16) (7, 19) (13, 21) (15, 23) (7, 13) (7, 15) (1, 9) (3, 11) (5, 17) (11, 17) (9, 17)
        (4, 10) (6, 12) (7, 14) (4, 6) (4, 7) (12, 14) (10, 14) (6, 7) (10, 12) (6, 10) (6, 17) (12, 17) (7, 17)
        (7, 10) (12, 18) (7, 12) (10, 18) (12, 20) (10, 20) (10, 12)
    );
    p[12]
}

/// 5x5 median at one pixel, replicated border. Two shortcuts skip the
/// selection: all values are >= 0, so with 13 or more zeros the median is 0;
/// and the max filters leave wide plateaus where the window is constant.
fn median5(img: &Image, x: i64, y: i64) -> f32 {
    let mut win = [0.0f32; 25];
    let (w, h) = (img.w as i64, img.h as i64);
    let inside = x >= 2 && y >= 2 && x + 2 < w && y + 2 < h;
    for (r, chunk) in win.chunks_exact_mut(5).enumerate() {
        let yy = (y + r as i64 - 2).clamp(0, h - 1);
        if inside {
            // Interior: the five values are contiguous in the row.
            let start = (yy * w + x - 2) as usize;
            if let Some(src) = img.data.get(start..start + 5) {
                chunk.copy_from_slice(src);
            }
        } else {
            for (c, slot) in chunk.iter_mut().enumerate() {
                *slot = img.get_clamped(x + c as i64 - 2, yy);
            }
        }
    }
    let nonzero = win.iter().filter(|&&v| v != 0.0).count();
    if nonzero <= 12 {
        return 0.0;
    }
    let first = win[0];
    if win.iter().all(|&v| v == first) {
        return first;
    }
    // No NaN reaches here (depths are finite), so plain comparisons suffice.
    median25(&mut win, |a, b| if b < a { b } else { a }, |a, b| if b > a { b } else { a })
}

/// 5x5 Gaussian at one pixel over the valid pixels of the window (see the
/// module note), reflect-101 border; 0 when none is valid.
fn gauss5(img: &Image, x: i64, y: i64) -> f32 {
    let (mut s, mut wsum) = (0.0, 0.0);
    for (dy, wy) in (-2..=2).zip(GAUSS5) {
        for (dx, wx) in (-2..=2).zip(GAUSS5) {
            let v = img.get_reflected(x + dx, y + dy);
            if v > VALID {
                s += wy * wx * v;
                wsum += wy * wx;
            }
        }
    }
    if wsum > 0.0 {
        s / wsum
    } else {
        0.0
    }
}

/// `(u, v, z)` at the mask's `V2` pixels (centres, camera depth in metres)
/// (`grid`, the mask's lattice) after IP-Basic completion of its frustum; pixels left empty are dropped.
pub fn ipbasic(mask: &Mask, grid: &Grid, frustum: &Frustum) -> Vec<(f32, f32, f32)> {
    let Some(b) = tight_box(mask) else { return Vec::new() };
    if frustum.is_empty() {
        return Vec::new();
    }
    let (ox, oy) = (b.x_min.saturating_sub(PAD), b.y_min.saturating_sub(PAD));
    let (w, h) = ((b.x_max + PAD - ox) as usize, (b.y_max + PAD - oy) as usize);

    // Sparse inverted depth; the nearest point wins a shared pixel.
    let mut img = Image::zeros(w, h);
    for (p, c) in frustum.pixel.iter().zip(&frustum.cam) {
        let (x, y) = (p[0].floor() as i64 - ox as i64, p[1].floor() as i64 - oy as i64);
        let z = c[2];
        if !(z > VALID && z < MAX_DEPTH) || x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
            continue;
        }
        if let Some(px) = img.data.get_mut(y as usize * w + x as usize) {
            *px = px.max(MAX_DEPTH - z);
        }
    }

    let img = dilate_diamond5(&img);
    let mut img = close(&img, 2);
    let fill = square(&img, 3, true);
    for (px, f) in img.data.iter_mut().zip(&fill.data) {
        if *px < VALID {
            *px = *f;
        }
    }

    // Median only where a sampled pixel's blur will read it.
    let local: Vec<(i64, i64)> = grid.pixels.iter().map(|&(x, y)| ((x - ox) as i64, (y - oy) as i64)).collect();
    let mut med = Image::zeros(w, h);
    let mut done = vec![false; w * h];
    for &(x, y) in &local {
        for dy in -2..=2 {
            for dx in -2..=2 {
                let (mx, my) = (x + dx, y + dy);
                if mx < 0 || my < 0 || mx >= w as i64 || my >= h as i64 {
                    continue;
                }
                let k = my as usize * w + mx as usize;
                if let (Some(d), Some(m)) = (done.get_mut(k), med.data.get_mut(k)) {
                    if !*d {
                        *d = true;
                        *m = median5(&img, mx, my);
                    }
                }
            }
        }
    }

    grid.pixels
        .iter()
        .zip(&local)
        .filter_map(|(&(x, y), &(lx, ly))| {
            let m = med.get(lx, ly)?;
            if m <= VALID {
                return None;
            }
            let inv = gauss5(&med, lx, ly);
            (inv > VALID).then_some((x as f32 + 0.5, y as f32 + 0.5, MAX_DEPTH - inv))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ipbasic(mask: &Mask, f: &Frustum) -> Vec<(f32, f32, f32)> {
        super::ipbasic(mask, &crate::pipeline::grid::lattice(mask), f)
    }

    fn image(w: usize, h: usize, data: Vec<f32>) -> Image {
        assert_eq!(data.len(), w * h);
        Image { w, h, data }
    }

    /// Reference grey dilation by an arbitrary kernel (outside pixels ignored).
    fn dilate(img: &Image, kernel: &[(i64, i64)]) -> Image {
        let mut out = Image::zeros(img.w, img.h);
        for y in 0..img.h as i64 {
            for x in 0..img.w as i64 {
                let m = kernel.iter().filter_map(|&(dx, dy)| img.get(x + dx, y + dy)).fold(f32::NEG_INFINITY, f32::max);
                out.data[y as usize * img.w + x as usize] = m;
            }
        }
        out
    }

    #[test]
    fn diamond_dilation_of_one_pixel() {
        let mut img = Image::zeros(7, 7);
        img.data[3 * 7 + 3] = 5.0;
        let d = dilate_diamond5(&img);
        for y in 0..7i64 {
            for x in 0..7i64 {
                let want = if (x - 3).abs() + (y - 3).abs() <= 2 { 5.0 } else { 0.0 };
                assert_eq!(d.get(x, y), Some(want), "({x}, {y})");
            }
        }
        // The decomposed filters agree with the plain definitions on noise.
        let noise: Vec<f32> = (0..11 * 6).map(|k| ((k * 37 + 11) % 17) as f32).collect();
        let img = image(11, 6, noise);
        assert_eq!(dilate_diamond5(&img), dilate(&img, &DIAMOND5));
        let sq: Vec<(i64, i64)> = (-3..=3).flat_map(|y| (-3..=3).map(move |x| (x, y))).collect();
        assert_eq!(square(&img, 3, true), dilate(&img, &sq));
    }

    #[test]
    fn closing_fills_a_one_pixel_hole_and_keeps_constants() {
        let mut img = image(7, 7, vec![3.0; 49]);
        img.data[24] = 0.0;
        assert_eq!(close(&img, 2), image(7, 7, vec![3.0; 49]));
        // Closing is extensive: it never lowers a pixel, so a lone bright one stays.
        let mut one = Image::zeros(9, 9);
        one.data[40] = 2.0;
        let c = close(&one, 2);
        assert_eq!(c.data[40], 2.0);
        assert!(c.data.iter().zip(&one.data).all(|(a, b)| a >= b));
        // The 7x7 full dilation reaches 3 pixels in x and y, not 4.
        let d = square(&one, 3, true);
        assert_eq!((d.get(1, 1), d.get(0, 4)), (Some(2.0), Some(0.0)));
    }

    #[test]
    fn median_network_is_exact() {
        // 0-1 principle: a comparator network selects the median of every
        // input iff it does of every 0/1 input. All 2^25 of them, 64 at a time
        // (bit b of word i = input i of case b; min = AND, max = OR).
        const LOW: [u64; 6] = [
            0xAAAA_AAAA_AAAA_AAAA,
            0xCCCC_CCCC_CCCC_CCCC,
            0xF0F0_F0F0_F0F0_F0F0,
            0xFF00_FF00_FF00_FF00,
            0xFFFF_0000_FFFF_0000,
            0xFFFF_FFFF_0000_0000,
        ];
        for block in 0u64..(1 << 19) {
            let mut p: [u64; 25] = std::array::from_fn(|i| {
                if i < 6 {
                    LOW[i]
                } else if block >> (i - 6) & 1 == 1 {
                    !0
                } else {
                    0
                }
            });
            let got = median25(&mut p, |a, b| a & b, |a, b| a | b);
            let high = block.count_ones();
            let want = (0..64u64).fold(0u64, |m, b| m | (u64::from(high + (b as u32).count_ones() >= 13) << b));
            assert_eq!(got, want, "block {block}");
        }
        // And on real numbers with ties.
        let mut x = 7u32;
        for _ in 0..2000 {
            let mut w: [f32; 25] = std::array::from_fn(|_| {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                ((x >> 16) % 9) as f32
            });
            let mut sorted = w;
            sorted.sort_by(f32::total_cmp);
            assert_eq!(median25(&mut w, f32::min, f32::max), sorted[12]);
        }
    }

    #[test]
    fn median_of_a_known_patch() {
        // 1..25 in a scrambled order: median 13.
        let vals: Vec<f32> = (0..25).map(|k| ((k * 7) % 25 + 1) as f32).collect();
        let img = image(5, 5, vals);
        assert_eq!(median5(&img, 2, 2), 13.0);
        // Replicated border: at the corner (0, 0) the window is rows/cols 0,0,0,1,2.
        let corner: Vec<f32> = {
            let idx = [0i64, 0, 0, 1, 2];
            let mut v: Vec<f32> = idx
                .iter()
                .flat_map(|&y| idx.iter().map(move |&x| (y, x)))
                .map(|(y, x)| img.data[(y * 5 + x) as usize])
                .collect();
            v.sort_by(f32::total_cmp);
            v
        };
        assert_eq!(median5(&img, 0, 0), corner[12]);
        // Mostly empty windows have median 0.
        let mut sparse = Image::zeros(5, 5);
        sparse.data[..12].fill(9.0);
        assert_eq!(median5(&sparse, 2, 2), 0.0);
    }

    #[test]
    fn gaussian_weights_and_reflection() {
        // Valid pixels 1.0 at (2, 2) and 3.0 at (3, 2); at (2, 2) the weights are
        // 0.375^2 and 0.25 * 0.375: (0.140625 + 3 * 0.09375) / 0.234375 = 1.8.
        let mut img = Image::zeros(5, 5);
        img.data[12] = 1.0;
        img.data[13] = 3.0;
        assert!((gauss5(&img, 2, 2) - 1.8).abs() < 1e-6);
        // At (0, 0) the reflected window (columns and rows 2 1 0 1 2) reaches
        // only (2, 2), twice over in each direction: the average is its value.
        assert!((gauss5(&img, 0, 0) - 1.0).abs() < 1e-6);
        assert_eq!(gauss5(&Image::zeros(5, 5), 2, 2), 0.0);
        let flat = image(4, 3, vec![2.0; 12]);
        assert!((gauss5(&flat, 0, 0) - 2.0).abs() < 1e-6);
        // Reflect-101: -1 -> 1, -2 -> 2, w -> w - 2.
        let ramp = image(4, 1, vec![0.0, 1.0, 2.0, 3.0]);
        assert_eq!((ramp.get_reflected(-1, 0), ramp.get_reflected(-2, 0), ramp.get_reflected(4, 0)), (1.0, 2.0, 2.0));
    }

    fn plane_frustum(step: usize, depth: impl Fn(f32, f32) -> f32) -> Frustum {
        let mut f = Frustum::default();
        for y in (0..20).step_by(step) {
            for x in (0..30).step_by(step) {
                let (u, v) = (100.0 + x as f32 + 0.5, 50.0 + y as f32 + 0.5);
                f.point_index.push(f.point_index.len() as u32);
                f.cam.push([0.0, 0.0, depth(u, v)]);
                f.pixel.push([u, v]);
            }
        }
        f
    }

    #[test]
    fn completes_a_sparse_plane() {
        let mask = Mask { x0: 100, y0: 50, width: 30, height: 20, bits: vec![true; 600] };
        let got = ipbasic(&mask, &plane_frustum(3, |_, _| 12.0));
        let grid = crate::pipeline::grid::lattice(&mask);
        assert_eq!(got.len(), grid.pixels.len(), "every grid pixel filled");
        assert!(got.iter().all(|&(_, _, z)| (z - 12.0).abs() < 1e-4));
        assert_eq!((got[0].0, got[0].1), (100.5, 50.5));
        // A gentle slope stays close to the truth away from the border.
        let slope = |u: f32, _v: f32| 10.0 + 0.05 * (u - 100.0);
        let got = ipbasic(&mask, &plane_frustum(2, slope));
        for &(u, v, z) in &got {
            if u > 104.0 && u < 126.0 && v > 54.0 && v < 66.0 {
                assert!((z - slope(u, v)).abs() < 0.15, "({u}, {v}): {z} vs {}", slope(u, v));
            }
        }
        assert!(ipbasic(&mask, &Frustum::default()).is_empty());
    }

    #[test]
    fn far_away_pixels_stay_empty() {
        // One point in a long mask: the fills reach a few pixels, not 60.
        let mask = Mask { x0: 0, y0: 0, width: 80, height: 1, bits: vec![true; 80] };
        let f = Frustum { point_index: vec![0], cam: vec![[0.0, 0.0, 8.0]], pixel: vec![[2.5, 0.5]] };
        let got = ipbasic(&mask, &f);
        assert!(!got.is_empty() && got.len() < 20, "{}", got.len());
        assert!(got.iter().all(|&(u, _, z)| u < 20.0 && (z - 8.0).abs() < 1e-4));
    }
}

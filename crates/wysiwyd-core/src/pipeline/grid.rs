//! The contract's finest vertex set `V2`: mask pixels on a square grid. MDCNet's
//! mesh and both baselines sample exactly these pixels, so every method
//! densifies the same places and their outputs compare point for point.

use crate::contract::Caps;
use crate::masks::{Mask, PixelBox};

/// Mask pixels on the stride-`stride` lattice anchored at the mask box's
/// top-left pixel, row-major (by row, then column).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grid {
    pub stride: u32,
    /// Image `(x, y)` of each vertex.
    pub pixels: Vec<(u32, u32)>,
}

/// The mask's tight box, as `Mask::bbox`, by scanning each row for its first
/// and last set bit (no per-pixel division; this runs several times per
/// instance on masks of up to 200k pixels).
pub fn tight_box(mask: &Mask) -> Option<PixelBox> {
    let w = mask.width as usize;
    if w == 0 {
        return None;
    }
    let mut b: Option<PixelBox> = None;
    for (r, row) in mask.bits.chunks_exact(w).enumerate() {
        let (Some(first), Some(last)) = (row.iter().position(|&x| x), row.iter().rposition(|&x| x)) else { continue };
        let (x_min, x_max, y) = (mask.x0 + first as u32, mask.x0 + last as u32 + 1, mask.y0 + r as u32);
        let bb = b.get_or_insert(PixelBox { x_min, y_min: y, x_max, y_max: y + 1 });
        bb.x_min = bb.x_min.min(x_min);
        bb.x_max = bb.x_max.max(x_max);
        bb.y_max = y + 1;
    }
    b
}

/// The lattice every method densifies at the service's default
/// `Caps::mdc_vertices` (a server with other caps uses `grid_vertices`).
pub fn lattice(mask: &Mask) -> Grid {
    grid_vertices(mask, Caps::DEFAULT.mdc_vertices)
}

/// The smallest stride `g >= 1` whose lattice holds at most `cap` mask pixels.
///
/// The count is not monotone in `g` for odd shapes, so strides are tried
/// from 1 up; the cost is bounded by the box area times `sum 1/g^2 < 1.65`.
pub fn grid_vertices(mask: &Mask, cap: usize) -> Grid {
    let Some(b) = tight_box(mask) else { return Grid { stride: 1, pixels: Vec::new() } };
    let (w, h) = (b.width(), b.height());
    let crop_w = mask.width as usize;
    let (bx, bw) = ((b.x_min - mask.x0) as usize, w as usize);
    // The box's part of crop row `y`.
    let row = |y: u32| {
        let start = (y - mask.y0) as usize * crop_w + bx;
        mask.bits.get(start..start + bw).unwrap_or(&[])
    };
    let count = |g: u32| -> usize {
        (b.y_min..b.y_max).step_by(g as usize).map(|y| row(y).iter().step_by(g as usize).filter(|&&x| x).count()).sum()
    };
    // Past max(w, h) only the anchor is on the lattice, so the loop ends there.
    let last = w.max(h).max(1);
    let stride = (1..=last).find(|&g| count(g) <= cap).unwrap_or(last + 1);
    let mut pixels = Vec::with_capacity(cap.min(mask.bits.len()));
    if cap > 0 {
        for y in (b.y_min..b.y_max).step_by(stride as usize) {
            for (k, _) in row(y).iter().enumerate().step_by(stride as usize).filter(|(_, &x)| x) {
                pixels.push((b.x_min + k as u32, y));
            }
        }
    }
    pixels.truncate(cap);
    Grid { stride, pixels }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        Mask { x0, y0, width: w, height: h, bits: vec![true; (w * h) as usize] }
    }

    #[test]
    fn small_mask_keeps_every_pixel() {
        let g = grid_vertices(&rect(5, 7, 3, 2), 1024);
        assert_eq!(g.stride, 1);
        assert_eq!(g.pixels, vec![(5, 7), (6, 7), (7, 7), (5, 8), (6, 8), (7, 8)]);
    }

    #[test]
    fn stride_is_the_smallest_that_fits() {
        // 10x10 = 100 pixels; cap 30: g=2 gives 25 (g=1 gives 100).
        let g = grid_vertices(&rect(0, 0, 10, 10), 30);
        assert_eq!(g.stride, 2);
        assert_eq!(g.pixels.len(), 25);
        assert_eq!(g.pixels[0], (0, 0));
        assert_eq!(g.pixels[1], (2, 0));
        assert_eq!(g.pixels[5], (0, 2));
        // cap 16: g=3 gives 4x4 = 16.
        let g = grid_vertices(&rect(0, 0, 10, 10), 16);
        assert_eq!((g.stride, g.pixels.len()), (3, 16));
    }

    #[test]
    fn anchored_at_the_tight_box_not_the_crop() {
        // Crop 6x3 whose set pixels start at column 1, row 1.
        let mut bits = vec![false; 18];
        for (x, y) in [(1, 1), (2, 1), (3, 1), (4, 1), (5, 1), (1, 2), (3, 2), (5, 2)] {
            bits[y * 6 + x] = true;
        }
        let m = Mask { x0: 10, y0: 0, width: 6, height: 3, bits };
        let g = grid_vertices(&m, 4);
        assert_eq!(g.stride, 2);
        assert_eq!(g.pixels, vec![(11, 1), (13, 1), (15, 1)]);
    }

    #[test]
    fn tight_box_matches_bbox() {
        let mut bits = vec![false; 7 * 5];
        for (x, y) in [(2, 1), (5, 1), (1, 3), (3, 3)] {
            bits[y * 7 + x] = true;
        }
        let m = Mask { x0: 100, y0: 20, width: 7, height: 5, bits };
        assert_eq!(tight_box(&m), m.bbox());
        assert_eq!(tight_box(&m), Some(PixelBox { x_min: 101, y_min: 21, x_max: 106, y_max: 24 }));
        let empty = Mask { x0: 0, y0: 0, width: 0, height: 0, bits: vec![] };
        assert_eq!(tight_box(&empty), None);
    }

    #[test]
    fn huge_mask_respects_the_cap_and_empty_mask_is_empty() {
        let g = grid_vertices(&rect(0, 0, 1000, 400), 1024);
        assert!(g.pixels.len() <= 1024 && g.pixels.len() > 700, "{}", g.pixels.len());
        assert_eq!(g.stride, 20);
        let empty = Mask { x0: 0, y0: 0, width: 3, height: 3, bits: vec![false; 9] };
        assert!(grid_vertices(&empty, 1024).pixels.is_empty());
        assert!(grid_vertices(&rect(0, 0, 4, 4), 0).pixels.is_empty());
    }
}

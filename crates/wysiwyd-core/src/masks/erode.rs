//! A mask's interior: the mask eroded by a (2r+1)x(2r+1) square, i.e. the
//! pixels at least r+1 pixels (Chebyshev) from any pixel outside it.
//!
//! A segmenter's mask is least sure at its edge: the band within a few
//! pixels of it holds mixed pixels, silhouettes and mask noise, and there a
//! virtual point is most often far off its object (`options.edge_trim_px`;
//! the eval scores this band on its own).

use super::Mask;

/// The pixels of `mask` with every pixel within `r` (Chebyshev distance)
/// also in `mask`. Pixels outside the `image_w` x `image_h` image count as
/// in the mask: the image border of a truncated object is not one of its
/// edges. Same crop as `mask`; `r` = 0 gives `mask` back.
pub fn interior(mask: &Mask, r: u32, image_w: u32, image_h: u32) -> Mask {
    if r == 0 {
        return mask.clone();
    }
    let (w, h) = (mask.width as usize, mask.height as usize);
    let r = r as usize;
    let (x0, y0) = (i64::from(mask.x0), i64::from(mask.y0));
    // Off the crop, a pixel is outside the mask, unless it is off the image.
    let off_image = |cx: i64, cy: i64| -> bool {
        let (ix, iy) = (cx + x0, cy + y0);
        ix < 0 || iy < 0 || ix >= i64::from(image_w) || iy >= i64::from(image_h)
    };
    // Separable erosion by a square: rows first (over the crop's rows and r
    // more above and below), then columns. The hot loops run on slices:
    // this is per mask pixel when every pixel gets a point.
    let span = 2 * r + 1;
    let rows = h + 2 * r;
    let mut row_pass = vec![false; w * rows];
    let mut line = vec![false; w + 2 * r];
    for (ry, out) in row_pass.chunks_exact_mut(w.max(1)).enumerate().take(rows) {
        let cy = ry as i64 - r as i64;
        let crop_row = usize::try_from(cy).ok().filter(|&y| y < h).and_then(|y| mask.bits.get(y * w..(y + 1) * w));
        for (k, slot) in line.iter_mut().enumerate() {
            let cx = k as i64 - r as i64;
            *slot = match crop_row {
                Some(bits) if cx >= 0 && (cx as usize) < w => bits.get(cx as usize).copied().unwrap_or(false),
                _ => off_image(cx, cy),
            };
        }
        for (slot, win) in out.iter_mut().zip(line.windows(span)) {
            *slot = win.iter().all(|&b| b);
        }
    }
    let mut bits = mask.bits.clone();
    for (cy, out) in bits.chunks_exact_mut(w.max(1)).enumerate().take(h) {
        for ry in cy..cy + span {
            if let Some(pass) = row_pass.get(ry * w..(ry + 1) * w) {
                for (o, &p) in out.iter_mut().zip(pass) {
                    *o &= p;
                }
            }
        }
    }
    Mask { x0: mask.x0, y0: mask.y0, width: mask.width, height: mask.height, bits }
}

/// Whether image pixel `(x, y)` is in [`interior`]`(mask, r, ..)`, by
/// looking at its own (2r+1)x(2r+1) square: cheaper than eroding the whole
/// mask when only a few pixels are asked about (a lattice of at most 256
/// vertices in a mask of tens of thousands of pixels).
pub fn is_interior(mask: &Mask, x: i64, y: i64, r: u32, image_w: u32, image_h: u32) -> bool {
    let r = i64::from(r);
    let (w, h) = (i64::from(image_w), i64::from(image_h));
    mask.contains(x, y)
        && (y - r..=y + r)
            .all(|py| (x - r..=x + r).all(|px| px < 0 || py < 0 || px >= w || py >= h || mask.contains(px, py)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: u32, y0: u32, side: u32) -> Mask {
        Mask { x0, y0, width: side, height: side, bits: vec![true; (side * side) as usize] }
    }

    #[test]
    fn a_square_loses_its_outer_rings() {
        let m = square(100, 100, 10);
        assert_eq!(interior(&m, 0, 1242, 375), m);
        let i = interior(&m, 3, 1242, 375);
        assert_eq!(i.pixel_count(), 16, "10x10 eroded by 3 leaves the inner 4x4");
        assert!(i.contains(103, 103) && i.contains(106, 106) && !i.contains(102, 105) && !i.contains(107, 105));
        assert_eq!(interior(&m, 5, 1242, 375).pixel_count(), 0);
    }

    #[test]
    fn the_image_border_is_not_an_edge() {
        // Touching the left and top image borders: only the right and bottom rings go.
        let i = interior(&square(0, 0, 10), 2, 1242, 375);
        assert_eq!(i.pixel_count(), 64, "8x8 left");
        assert!(i.contains(0, 0) && i.contains(7, 7) && !i.contains(8, 0));
    }

    #[test]
    fn the_pixel_test_agrees_with_the_whole_erosion() {
        let mut m = square(0, 5, 12);
        m.bits[3 * 12 + 7] = false;
        m.bits[11 * 12] = false;
        for r in 0..4 {
            let whole = interior(&m, r, 1242, 375);
            for y in 0..20 {
                for x in -2..16 {
                    assert_eq!(is_interior(&m, x, y, r, 1242, 375), whole.contains(x, y), "r {r} at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn a_hole_erodes_around_it() {
        let mut m = square(10, 10, 9);
        m.bits[4 * 9 + 4] = false; // (14, 14)
        let i = interior(&m, 1, 1242, 375);
        // The 7x7 inner block minus the 3x3 around the hole.
        assert_eq!(i.pixel_count(), 49 - 9);
        assert!(!i.contains(13, 13) && i.contains(12, 12));
    }
}

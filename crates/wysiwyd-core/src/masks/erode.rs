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
    let r = i64::from(r);
    // Whether crop-relative (cx, cy) is "inside" for erosion purposes.
    let inside = |cx: i64, cy: i64| -> bool {
        let (ix, iy) = (cx + i64::from(mask.x0), cy + i64::from(mask.y0));
        if ix < 0 || iy < 0 || ix >= i64::from(image_w) || iy >= i64::from(image_h) {
            return true;
        }
        mask.contains(ix, iy)
    };
    // Separable erosion by a square: rows first, then columns. The row pass
    // covers r pixels beyond the crop vertically, so the column pass can
    // read it for every crop pixel.
    let rows = h + 2 * r as usize;
    let mut row_pass = vec![false; w * rows];
    for ry in 0..rows {
        let cy = ry as i64 - r;
        for cx in 0..w as i64 {
            let ok = (cx - r..=cx + r).all(|x| inside(x, cy));
            if let Some(slot) = row_pass.get_mut(ry * w + cx as usize) {
                *slot = ok;
            }
        }
    }
    let bits = (0..h)
        .flat_map(|cy| (0..w).map(move |cx| (cx, cy)))
        .map(|(cx, cy)| {
            let set = mask.bits.get(cy * w + cx).copied().unwrap_or(false);
            set && (cy..=cy + 2 * r as usize).all(|ry| row_pass.get(ry * w + cx).copied().unwrap_or(false))
        })
        .collect();
    Mask { x0: mask.x0, y0: mask.y0, width: mask.width, height: mask.height, bits }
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
    fn a_hole_erodes_around_it() {
        let mut m = square(10, 10, 9);
        m.bits[4 * 9 + 4] = false; // (14, 14)
        let i = interior(&m, 1, 1242, 375);
        // The 7x7 inner block minus the 3x3 around the hole.
        assert_eq!(i.pixel_count(), 49 - 9);
        assert!(!i.contains(13, 13) && i.contains(12, 12));
    }
}

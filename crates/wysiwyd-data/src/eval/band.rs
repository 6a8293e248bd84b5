//! The boundary band of a mask: the mask minus its erosion. Depth errors
//! concentrate there (mixed pixels, silhouette edges, mask noise), so the
//! band is scored on its own.

use wysiwyd_core::masks::Mask;

/// Width of the band in pixels: the erosion is by a (2r+1)x(2r+1) square.
pub const BAND_PX: u32 = 3;

/// The pixels of `mask` within `r` pixels (Chebyshev distance) of a pixel
/// that is not in the mask. Pixels outside the `image_w` x `image_h` image
/// do not count as outside the mask: the image border of a truncated object
/// is not one of its edges. Same crop as `mask`.
pub fn boundary_band(mask: &Mask, r: u32, image_w: u32, image_h: u32) -> Mask {
    let (w, h) = (mask.width as usize, mask.height as usize);
    let r = r as i64;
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
            let eroded = (cy..=cy + 2 * r as usize).all(|ry| row_pass.get(ry * w + cx).copied().unwrap_or(false));
            set && !eroded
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
    fn band_of_a_square_is_its_outer_ring() {
        // 10x10 eroded by 3 leaves the inner 4x4: the band has 100 - 16 = 84 pixels.
        let m = square(20, 30, 10);
        let b = boundary_band(&m, 3, 100, 100);
        assert_eq!(b.pixel_count(), 84);
        assert!(b.contains(20, 30) && b.contains(22, 35) && !b.contains(23, 33) && !b.contains(26, 36));
        assert!(b.contains(27, 35) && !b.contains(30, 35));
        // A 6x6 square erodes away completely.
        assert_eq!(boundary_band(&square(5, 5, 6), 3, 100, 100).pixel_count(), 36);
        assert_eq!(boundary_band(&m, 0, 100, 100).pixel_count(), 0);
    }

    #[test]
    fn image_border_is_not_an_edge() {
        // The same square against the image's top-left corner: only the two
        // inner sides have a band; rows/cols 0..7 x 0..7 survive erosion.
        let b = boundary_band(&square(0, 0, 10), 3, 100, 100);
        assert_eq!(b.pixel_count(), 100 - 49);
        assert!(!b.contains(0, 0) && b.contains(7, 0) && b.contains(0, 9));
    }

    #[test]
    fn holes_grow_a_band_inside() {
        // 11x11 with its centre pixel off: band = outer ring (121 - 25) plus
        // the 7x7 around the hole minus the hole, less their overlap.
        let mut m = square(10, 10, 11);
        m.bits[5 * 11 + 5] = false;
        let b = boundary_band(&m, 3, 100, 100);
        // Inner 5x5 (cols 13..18) is within 3 of the hole at 15 everywhere,
        // so the whole mask is band.
        assert_eq!(b.pixel_count(), 120);
        assert!(boundary_band(&Mask::empty(), 3, 10, 10).is_empty());
    }
}

//! The boundary band of a mask: the mask minus its erosion. Depth errors
//! concentrate there (mixed pixels, silhouette edges, mask noise), so the
//! band is scored on its own.

use wysiwyd_core::masks::{erode, Mask};

/// Width of the band in pixels: the erosion is by a (2r+1)x(2r+1) square.
pub const BAND_PX: u32 = 3;

/// The pixels of `mask` within `r` pixels (Chebyshev distance) of a pixel
/// that is not in the mask. Pixels outside the `image_w` x `image_h` image
/// do not count as outside the mask: the image border of a truncated object
/// is not one of its edges. Same crop as `mask`.
pub fn boundary_band(mask: &Mask, r: u32, image_w: u32, image_h: u32) -> Mask {
    let interior = erode::interior(mask, r, image_w, image_h);
    let bits = mask.bits.iter().zip(&interior.bits).map(|(&set, &inner)| set && !inner).collect();
    Mask { bits, ..interior }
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

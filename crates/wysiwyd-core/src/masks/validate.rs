//! The rules every mask source obeys, kept in one place so RLE, bitmap,
//! COCO files and the transports reject the same masks with the same words:
//! a mask lies inside its image, an RLE covers exactly the image, and (where
//! the caller sets a limit) a mask's box is small enough to allocate.

use super::Mask;
use crate::error::{Error, Result};

/// An RLE's `size` is `[height, width]` and must equal the image's size:
/// a mask decoded against another image size would silently land on the
/// wrong pixels (RLE is column-major, so a wrong height shears it).
/// Returns `(height, width)`. Errors name the field `size`.
pub fn check_rle_size(size: &[u32], image_w: u32, image_h: u32) -> Result<(u32, u32)> {
    match size {
        [h, w] if *h == image_h && *w == image_w => Ok((*h, *w)),
        [h, w] => Err(Error::invalid(
            "size",
            format!("mask of the wrong size: size [{h}, {w}] but the image is [{image_h}, {image_w}] (height, width)"),
        )),
        _ => Err(Error::invalid("size", format!("expected [height, width], got {} values", size.len()))),
    }
}

/// A box `x, y, w, h` (image pixels) must lie within a `image_w` x `image_h`
/// image. The error has no field of its own: callers prefix it with the
/// mask's path (`instances[2].mask.bitmap`).
pub fn check_box_in_image(x: u32, y: u32, w: u32, h: u32, image_w: u32, image_h: u32) -> Result<()> {
    let right = u64::from(x) + u64::from(w);
    let bottom = u64::from(y) + u64::from(h);
    if right > u64::from(image_w) || bottom > u64::from(image_h) {
        return Err(Error::invalid(
            "",
            format!(
                "mask outside the image: box x={x} y={y} width={w} height={h} (to column {right}, row {bottom}) \
                 does not fit the {image_w}x{image_h} image"
            ),
        ));
    }
    Ok(())
}

/// A decoded crop costs one byte per pixel of its box, whatever the number
/// of set pixels, so decoders check the box against `max_pixels` before
/// allocating it. Field-less, like [`check_box_in_image`].
pub fn check_box_area(w: u64, h: u64, max_pixels: u64) -> Result<()> {
    let area = w.saturating_mul(h);
    if area > max_pixels {
        return Err(Error::invalid(
            "",
            format!(
                "mask box {w}x{h} ({area} pixels) is above the limit of {max_pixels} pixels \
                 (limits.max_mask_box_pixels); split the instance or crop the image"
            ),
        ));
    }
    Ok(())
}

impl Mask {
    /// The same rule for an already built mask (e.g. one a test or the
    /// synthetic generator made by hand).
    pub fn check_in_image(&self, image_w: u32, image_h: u32) -> Result<()> {
        if self.bits.len() != self.width as usize * self.height as usize {
            return Err(Error::invalid(
                "",
                format!("{}x{} crop holds {} values", self.width, self.height, self.bits.len()),
            ));
        }
        if self.is_empty() {
            return Ok(());
        }
        check_box_in_image(self.x0, self.y0, self.width, self.height, image_w, image_h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rle_size_must_match_the_image() {
        assert_eq!(check_rle_size(&[375, 1242], 1242, 375), Ok((375, 1242)));
        let e = check_rle_size(&[1242, 375], 1242, 375).unwrap_err();
        assert_eq!(e.field, "size");
        assert!(e.message.contains("mask of the wrong size") && e.message.contains("[1242, 375]"), "{}", e.message);
        assert!(check_rle_size(&[375], 1242, 375).is_err());
    }

    #[test]
    fn box_area_is_bounded() {
        assert!(check_box_area(1024, 2048, 1 << 21).is_ok());
        let e = check_box_area(1025, 2048, 1 << 21).unwrap_err();
        assert!(e.message.contains("1025x2048") && e.message.contains("max_mask_box_pixels"), "{e}");
        assert!(check_box_area(u64::MAX, u64::MAX, u64::MAX - 1).is_err());
    }

    #[test]
    fn boxes_must_fit() {
        assert!(check_box_in_image(0, 0, 1242, 375, 1242, 375).is_ok());
        assert!(check_box_in_image(1242, 375, 0, 0, 1242, 375).is_ok());
        let e = check_box_in_image(1200, 10, 50, 5, 1242, 375).unwrap_err();
        assert!(e.message.contains("mask outside the image") && e.message.contains("1242x375"), "{}", e.message);
        assert!(e.message.contains("x=1200") && e.message.contains("width=50"));
        // No overflow on huge boxes.
        assert!(check_box_in_image(u32::MAX, 0, u32::MAX, 1, 1242, 375).is_err());
    }

    #[test]
    fn built_masks_are_checked_too() {
        let m = Mask::from_crop(1240, 0, 3, 1, vec![true, false, true]).unwrap_or_else(|e| panic!("{e}"));
        assert!(m.check_in_image(1242, 375).is_err());
        assert!(m.check_in_image(1243, 375).is_ok());
        assert!(Mask::empty().check_in_image(10, 10).is_ok());
    }
}

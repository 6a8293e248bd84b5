//! A bitmap crop (box + one byte per pixel, non-zero = inside) to a mask.

use super::validate::check_box_in_image;
use super::Mask;
use crate::error::{Error, Result};

/// Decode a `w` x `h` crop at `(x, y)`; `data` is row-major, `w * h` bytes.
/// Errors: field `data` for a wrong length; a box that leaves the image is
/// "mask outside the image" (no field; callers prefix the mask's path).
/// The result is re-cropped to the tight box of its set pixels.
pub fn decode_bitmap(x: u32, y: u32, w: u32, h: u32, data: &[u8], image_w: u32, image_h: u32) -> Result<Mask> {
    check_box_in_image(x, y, w, h, image_w, image_h)?;
    let expected = w as usize * h as usize;
    if data.len() != expected {
        return Err(Error::invalid(
            "data",
            format!("a {w}x{h} crop needs {expected} bytes (one per pixel, row-major), got {}", data.len()),
        ));
    }
    Ok(Mask::from_crop(x, y, w, h, data.iter().map(|&b| b != 0).collect())?.tightened())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_and_tightens() {
        let data = [0, 0, 0, 0, 7, 1, 0, 0, 0, 255, 0, 0];
        let m = decode_bitmap(5, 3, 4, 3, &data, 20, 10).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((m.x0, m.y0, m.width, m.height), (5, 4, 2, 2));
        assert_eq!(m.pixels().collect::<Vec<_>>(), vec![(5, 4), (6, 4), (6, 5)]);
        let empty = decode_bitmap(0, 0, 2, 1, &[0, 0], 20, 10).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(empty, Mask::empty());
    }

    #[test]
    fn wrong_length_names_data() {
        let e = decode_bitmap(0, 0, 4, 3, &[1; 11], 20, 10).unwrap_err();
        assert_eq!(e.field, "data");
        assert!(e.message.contains("12 bytes") && e.message.contains("got 11"), "{}", e.message);
    }

    #[test]
    fn box_outside_the_image_is_refused() {
        let e = decode_bitmap(18, 0, 4, 3, &[1; 12], 20, 10).unwrap_err();
        assert!(e.message.contains("mask outside the image") && e.message.contains("20x10"), "{}", e.message);
        assert!(e.message.contains("x=18") && e.message.contains("width=4"));
        assert!(decode_bitmap(0, 8, 4, 3, &[1; 12], 20, 10).is_err());
        assert!(decode_bitmap(16, 7, 4, 3, &[1; 12], 20, 10).is_ok());
    }
}

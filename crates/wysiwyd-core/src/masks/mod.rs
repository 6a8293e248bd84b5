//! Instance masks: one bitmap type, cropped to its box, decoded from COCO RLE
//! (compressed and uncompressed), polygons, or bitmap crops.

pub mod bitmap;
pub mod erode;
pub mod polygon;
pub mod rle;
mod validate;

pub use bitmap::decode_bitmap;
pub use polygon::{rasterize_polygons, rasterize_polygons_within};
pub use rle::{
    decode_compressed, decode_counts, decode_rle, decode_rle_within, encode_compressed, encode_counts, RleCounts,
};
pub use validate::{check_box_area, check_box_in_image, check_rle_size};

use crate::error::{Error, Result};

/// A binary mask in image pixels, stored as a crop: `bits` is row-major,
/// `width * height`, and covers columns `x0..x0+width`, rows `y0..y0+height`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    pub bits: Vec<bool>,
}

/// Tight bounding box of a mask's set pixels, inclusive-exclusive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelBox {
    pub x_min: u32,
    pub y_min: u32,
    pub x_max: u32,
    pub y_max: u32,
}

impl PixelBox {
    pub fn width(&self) -> u32 {
        self.x_max - self.x_min
    }
    pub fn height(&self) -> u32 {
        self.y_max - self.y_min
    }
    pub fn center(&self) -> (f32, f32) {
        // Pixel centres: a one-pixel box at column 3 has its centre at 3.5.
        ((self.x_min + self.x_max) as f32 / 2.0, (self.y_min + self.y_max) as f32 / 2.0)
    }
}

impl Mask {
    /// A crop from its box and row-major bits; checks the length.
    pub fn from_crop(x0: u32, y0: u32, width: u32, height: u32, bits: Vec<bool>) -> Result<Mask> {
        let expected = width as usize * height as usize;
        if bits.len() != expected {
            return Err(Error::invalid(
                "data",
                format!("{width}x{height} crop needs {expected} values, got {}", bits.len()),
            ));
        }
        Ok(Mask { x0, y0, width, height, bits })
    }

    /// The empty mask. Every decoder returns this one representation (a 0x0
    /// crop at the origin) for "no pixels", so callers test emptiness with
    /// [`Mask::is_empty`] rather than by comparing boxes.
    pub fn empty() -> Mask {
        Mask { x0: 0, y0: 0, width: 0, height: 0, bits: Vec::new() }
    }

    /// Whether no pixel is set.
    pub fn is_empty(&self) -> bool {
        !self.bits.iter().any(|b| *b)
    }

    /// The same pixels, re-cropped to their tight box (the empty mask when
    /// none is set). Decoders return tight crops so that the crop box *is*
    /// the mask box downstream stages use for normalisation.
    pub fn tightened(self) -> Mask {
        let Some(b) = self.bbox() else { return Mask::empty() };
        if b.x_min == self.x0 && b.y_min == self.y0 && b.width() == self.width && b.height() == self.height {
            return self;
        }
        let (w, h) = (b.width() as usize, b.height() as usize);
        let mut bits = vec![false; w * h];
        for (x, y) in self.pixels() {
            if let Some(bit) = bits.get_mut((y - b.y_min) as usize * w + (x - b.x_min) as usize) {
                *bit = true;
            }
        }
        Mask { x0: b.x_min, y0: b.y_min, width: b.width(), height: b.height(), bits }
    }

    /// Whether image pixel `(x, y)` (integer column, row) is in the mask.
    pub fn contains(&self, x: i64, y: i64) -> bool {
        let (cx, cy) = (x - self.x0 as i64, y - self.y0 as i64);
        if cx < 0 || cy < 0 || cx >= self.width as i64 || cy >= self.height as i64 {
            return false;
        }
        self.bits[cy as usize * self.width as usize + cx as usize]
    }

    /// Whether the sub-pixel position `(u, v)` falls in a mask pixel
    /// (pixel `x` covers `[x, x+1)`).
    pub fn contains_uv(&self, u: f64, v: f64) -> bool {
        self.contains(u.floor() as i64, v.floor() as i64)
    }

    pub fn pixel_count(&self) -> usize {
        self.bits.iter().filter(|b| **b).count()
    }

    /// Set pixels as image `(x, y)`, row-major.
    pub fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        let w = self.width as usize;
        self.bits
            .iter()
            .enumerate()
            .filter(|(_, b)| **b)
            .map(move |(i, _)| (self.x0 + (i % w) as u32, self.y0 + (i / w) as u32))
    }

    /// The tight box of the set pixels; `None` for an empty mask.
    pub fn bbox(&self) -> Option<PixelBox> {
        let mut b: Option<PixelBox> = None;
        for (x, y) in self.pixels() {
            let bb = b.get_or_insert(PixelBox { x_min: x, y_min: y, x_max: x + 1, y_max: y + 1 });
            bb.x_min = bb.x_min.min(x);
            bb.y_min = bb.y_min.min(y);
            bb.x_max = bb.x_max.max(x + 1);
            bb.y_max = bb.y_max.max(y + 1);
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_lookup_and_box() {
        let m = Mask::from_crop(10, 20, 3, 2, vec![false, true, false, true, true, false])
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(m.contains(11, 20) && m.contains(10, 21) && !m.contains(10, 20) && !m.contains(50, 50));
        assert!(m.contains_uv(11.9, 20.2));
        assert_eq!(m.pixel_count(), 3);
        assert_eq!(m.bbox(), Some(PixelBox { x_min: 10, y_min: 20, x_max: 12, y_max: 22 }));
        assert!(Mask::from_crop(0, 0, 2, 2, vec![true]).is_err());
    }
}

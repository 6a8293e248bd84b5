//! COCO run-length encoding, bit for bit as pycocotools (`maskApi.c`) does it.
//!
//! The image is read column by column (Fortran order: down the first column,
//! then the second, ...), and `counts` alternates run lengths of 0s and 1s,
//! always starting with 0s (so a mask whose first pixel is set starts with a
//! 0-length run). The compressed form (`rleToString`) writes each count as
//! 5-bit little-endian groups in characters `'0' + (group | 0x20 if more
//! follow)`, sign-extending from bit 0x10 of the last group; from the fourth
//! count on (index > 2) it stores the difference to the count two places back
//! (the previous run of the same value), which is what makes long masks short.
//!
//! Decoded masks are cropped to their tight box; a mask with no pixel set is
//! [`Mask::empty`] (a 0x0 crop at the origin).

use super::validate::{check_box_area, check_rle_size};
use super::Mask;
use crate::error::{Error, Result};

/// Where an RLE's counts come from (proto `CocoRle`, COCO JSON `counts`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RleCounts<'a> {
    /// pycocotools' compressed string (the `counts` bytes, as ASCII).
    Compressed(&'a str),
    /// Plain run lengths, column-major, starting with 0s.
    Uncompressed(&'a [u32]),
}

/// Decode an RLE of `size = [height, width]` for an `image_w` x `image_h`
/// image: the size check and the decoding every mask source goes through.
/// Error fields: `size`, `counts`, `counts_compressed`.
pub fn decode_rle(size: &[u32], counts: RleCounts<'_>, image_w: u32, image_h: u32) -> Result<Mask> {
    decode_rle_within(size, counts, image_w, image_h, u64::MAX)
}

/// [`decode_rle`] for untrusted input: a mask whose tight box has more than
/// `max_box_pixels` pixels is refused before its crop is allocated.
pub fn decode_rle_within(
    size: &[u32],
    counts: RleCounts<'_>,
    image_w: u32,
    image_h: u32,
    max_box_pixels: u64,
) -> Result<Mask> {
    let (h, w) = check_rle_size(size, image_w, image_h)?;
    match counts {
        RleCounts::Compressed(s) => {
            let counts = parse_compressed(s)?;
            counts_to_mask(h, w, &counts, max_box_pixels).map_err(|mut e| {
                e.field = e.field.replacen("counts", "counts_compressed", 1);
                e
            })
        }
        RleCounts::Uncompressed(c) => counts_to_mask(h, w, c, max_box_pixels),
    }
}

/// Uncompressed counts to a tight mask. The runs must cover the
/// `height * width` pixels exactly (field `counts` otherwise).
///
/// Allocates the tight box of the set pixels, so callers bound the image
/// size before decoding.
pub fn decode_counts(height: u32, width: u32, counts: &[u32]) -> Result<Mask> {
    counts_to_mask(height, width, counts, u64::MAX)
}

fn counts_to_mask(height: u32, width: u32, counts: &[u32], max_box_pixels: u64) -> Result<Mask> {
    let total = u64::from(height) * u64::from(width);
    let sum: u64 = counts.iter().map(|&c| u64::from(c)).sum();
    if sum != total {
        return Err(Error::invalid(
            "counts",
            format!(
                "runs sum to {sum} pixels but a {height}x{width} (height x width) mask has {total} ({} runs)",
                counts.len()
            ),
        ));
    }
    if height == 0 {
        return Ok(Mask::empty());
    }
    let h = u64::from(height);
    let ones = || {
        let mut pos = 0u64;
        counts.iter().enumerate().filter_map(move |(i, &c)| {
            let start = pos;
            pos += u64::from(c);
            (i % 2 == 1 && c > 0).then_some((start, pos))
        })
    };

    // Pass 1: the tight box. A run that wraps into the next column touches
    // both the last and the first row.
    let mut bounds: Option<(u64, u64, u64, u64)> = None; // x_min, x_max, y_min, y_max (inclusive)
    for (start, end) in ones() {
        let (c0, r0) = (start / h, start % h);
        let (c1, r1) = ((end - 1) / h, (end - 1) % h);
        let (y_lo, y_hi) = if c0 == c1 { (r0, r1) } else { (0, h - 1) };
        let b = bounds.get_or_insert((c0, c1, y_lo, y_hi));
        *b = (b.0.min(c0), b.1.max(c1), b.2.min(y_lo), b.3.max(y_hi));
    }
    let Some((x_min, x_max, y_min, y_max)) = bounds else { return Ok(Mask::empty()) };
    let (cw, ch) = (x_max - x_min + 1, y_max - y_min + 1);
    check_box_area(cw, ch, max_box_pixels).map_err(|e| e.at("counts"))?;

    // Pass 2: fill, one column segment at a time.
    let mut bits = vec![false; (cw * ch) as usize];
    for (start, end) in ones() {
        let mut idx = start;
        while idx < end {
            let (col, row) = (idx / h, idx % h);
            let seg_end = end.min((col + 1) * h);
            for r in row..row + (seg_end - idx) {
                if let Some(b) = bits.get_mut(((r - y_min) * cw + (col - x_min)) as usize) {
                    *b = true;
                }
            }
            idx = seg_end;
        }
    }
    // The box came from u32 coordinates, so the narrowing casts are exact.
    Mask::from_crop(x_min as u32, y_min as u32, cw as u32, ch as u32, bits).map_err(|e| e.at("counts"))
}

/// pycocotools' compressed string to a tight mask. Malformed strings (a
/// character outside `'0'..='o'`, a string that ends inside a count, a count
/// that is negative or does not fit 32 bits, runs that do not cover the
/// image) are `counts_compressed` errors.
pub fn decode_compressed(height: u32, width: u32, s: &str) -> Result<Mask> {
    decode_rle_within(&[height, width], RleCounts::Compressed(s), width, height, u64::MAX)
}

/// Groups per count we accept: 7 cover any 32-bit count or delta with its
/// sign; pycocotools never writes more.
const MAX_GROUPS: u32 = 8;

fn parse_compressed(s: &str) -> Result<Vec<u32>> {
    let bad = |msg: String| Error::invalid("counts_compressed", msg);
    let bytes = s.as_bytes();
    let mut counts: Vec<u32> = Vec::with_capacity(bytes.len() / 2 + 1);
    let mut p = 0usize;
    while p < bytes.len() {
        let begin = p;
        let mut x: i64 = 0;
        let mut k: u32 = 0;
        loop {
            let Some(&b) = bytes.get(p) else {
                return Err(bad(format!(
                    "the string ends inside count {} (its last character at {} has the continuation bit 0x20)",
                    counts.len(),
                    p - 1
                )));
            };
            if !(b'0'..=b'o').contains(&b) {
                return Err(bad(format!(
                    "byte 0x{b:02x} at offset {p} is outside '0'..='o' (pycocotools' 6-bit alphabet)"
                )));
            }
            if k >= MAX_GROUPS {
                return Err(bad(format!(
                    "count {} starting at offset {begin} is longer than {MAX_GROUPS} characters",
                    counts.len()
                )));
            }
            let c = i64::from(b - b'0');
            x |= (c & 0x1f) << (5 * k);
            p += 1;
            k += 1;
            if c & 0x20 == 0 {
                if c & 0x10 != 0 {
                    x |= -1i64 << (5 * k);
                }
                break;
            }
        }
        let m = counts.len();
        if m > 2 {
            x += counts.get(m - 2).map_or(0, |&c| i64::from(c));
        }
        let c = u32::try_from(x)
            .map_err(|_| bad(format!("count {m} (characters {begin}..{p}) decodes to {x}, outside 0..=4294967295")))?;
        counts.push(c);
    }
    Ok(counts)
}

/// Column-major run lengths of `mask` on an `image_w` x `image_h` image,
/// starting with 0s, as pycocotools' `encode` gives them. Mask pixels
/// outside the image are dropped (validated masks have none). Images above
/// 2^32 pixels cannot be expressed in 32-bit runs; a run that long saturates.
pub fn encode_counts(mask: &Mask, image_w: u32, image_h: u32) -> Vec<u32> {
    let mut runs = Runs { counts: Vec::new(), current: false, len: 0 };
    let h = u64::from(image_h);
    let (mx0, mx1) = (mask.x0, mask.x0.saturating_add(mask.width));
    let y_top = mask.y0.min(image_h);
    let y_bottom = mask.y0.saturating_add(mask.height).min(image_h);
    for x in 0..image_w {
        if x < mx0 || x >= mx1 {
            runs.push(false, h);
            continue;
        }
        runs.push(false, u64::from(y_top));
        for y in y_top..y_bottom {
            runs.push(mask.contains(i64::from(x), i64::from(y)), 1);
        }
        runs.push(false, u64::from(image_h - y_bottom));
    }
    runs.finish()
}

/// The compressed string pycocotools' `encode` would give for this mask.
pub fn encode_compressed(mask: &Mask, image_w: u32, image_h: u32) -> String {
    counts_to_string(&encode_counts(mask, image_w, image_h))
}

/// `rleToString`: counts to pycocotools' compressed string.
pub fn counts_to_string(counts: &[u32]) -> String {
    let mut out = String::with_capacity(counts.len() * 2);
    for (i, &c) in counts.iter().enumerate() {
        let mut x = i64::from(c);
        if i > 2 {
            x -= counts.get(i - 2).map_or(0, |&c| i64::from(c));
        }
        loop {
            let mut group = (x & 0x1f) as u8;
            x >>= 5;
            let more = if group & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                group |= 0x20;
            }
            out.push(char::from(group + b'0'));
            if !more {
                break;
            }
        }
    }
    out
}

struct Runs {
    counts: Vec<u32>,
    current: bool,
    len: u64,
}

impl Runs {
    fn push(&mut self, value: bool, n: u64) {
        if n == 0 {
            return;
        }
        if value == self.current {
            self.len += n;
        } else {
            self.counts.push(u32::try_from(self.len).unwrap_or(u32::MAX));
            self.current = value;
            self.len = n;
        }
    }
    fn finish(mut self) -> Vec<u32> {
        self.counts.push(u32::try_from(self.len).unwrap_or(u32::MAX));
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok<T>(r: Result<T>) -> T {
        r.unwrap_or_else(|e| panic!("{e}"))
    }

    fn grid(rows: &[&str]) -> Vec<Vec<bool>> {
        rows.iter().map(|r| r.bytes().map(|b| b == b'1').collect()).collect()
    }

    fn assert_pixels(m: &Mask, expected: &[Vec<bool>]) {
        for (y, row) in expected.iter().enumerate() {
            for (x, &v) in row.iter().enumerate() {
                assert_eq!(m.contains(x as i64, y as i64), v, "pixel ({x}, {y})");
            }
        }
    }

    fn full_mask(pixels: &[Vec<bool>]) -> Mask {
        let (h, w) = (pixels.len() as u32, pixels.first().map_or(0, |r| r.len()) as u32);
        ok(Mask::from_crop(0, 0, w, h, pixels.concat()))
    }

    // Vectors below come from pycocotools 2.0.11:
    //   mask.encode(np.asfortranarray(m.astype(np.uint8)))['counts'], mask.area, mask.toBbox
    // with the uncompressed runs from m.flatten(order='F').

    #[test]
    fn small_mask_matches_pycocotools() {
        let px = grid(&["0110", "1100", "0101"]);
        let m = ok(decode_compressed(3, 4, "11133M"));
        assert_pixels(&m, &px);
        assert_eq!(m.pixel_count(), 6);
        assert_eq!((m.x0, m.y0, m.width, m.height), (0, 0, 4, 3));
        assert_eq!(ok(decode_counts(3, 4, &[1, 1, 1, 4, 4, 1])), m);
        assert_eq!(encode_counts(&m, 4, 3), vec![1, 1, 1, 4, 4, 1]);
        assert_eq!(encode_compressed(&m, 4, 3), "11133M");
    }

    #[test]
    fn odd_shape_with_hole_matches_pycocotools() {
        let px = grid(&["000000001", "011111110", "011000110", "011010110", "011000110", "011111110", "100000000"]);
        let s = "6114100L10O0O0001010O400OL5";
        let runs = [6, 1, 1, 5, 2, 5, 2, 1, 3, 1, 2, 1, 1, 1, 1, 1, 2, 1, 3, 1, 2, 5, 2, 5, 1, 1, 6];
        let m = ok(decode_compressed(7, 9, s));
        assert_pixels(&m, &px);
        assert_eq!(m.pixel_count(), 29);
        assert_eq!(ok(decode_counts(7, 9, &runs)), m);
        let full = full_mask(&px);
        assert_eq!(encode_counts(&full, 9, 7), runs.to_vec());
        assert_eq!(encode_compressed(&full, 9, 7), s);
    }

    /// Ellipse + a bar touching the bottom edge + the top-right pixel on a
    /// KITTI-sized image (numpy formula reproduced exactly).
    fn kitti_sized(x: u32, y: u32) -> bool {
        let (a, b) = ((x as f64 - 620.0) / 300.0, (y as f64 - 190.0) / 120.0);
        a * a + b * b <= 1.0 || ((10..40).contains(&x) && y >= 300) || (x == 1241 && y == 0)
    }

    const KITTI_SIZED: &str = r"bn3[2\9000000000000000000000000000000000000000000000000000000000j]V3fMWdiLb0C8I6J6K4L4L4L4L4M2M4M2N2M4M2N2N2N2M4M2N2N2N2N2O0O2N2N2N2N2N2O0O2N2N2O0O2N2N2O0O2N2O0O2N2O0O2N2O0O2O0O2N2O0O2O0O2O0O2N2O0O2O0O2O0O2O0O2O0O2O000O2O0O2O0O2O0O2O0O2O000O2O0O2O000O2O0O2O000O2O000O2O0O2O000O2O000O2O000O2O000O2O000O2O000O2O000O2O00000O2O000O2O00000O2O00000O2O00000O2O000O2O0000000O2O00000O2O00000O2O0000000O2O0000000O2O0000000O2O0000000O2O000000000O2O000000000O2O000000000O2O00000000000O2O00000000000O2O0000000000000O2O000000000000000O2O00000000000000000O2O000000000000000000000O2O00000000000000000000000000000O2O0000000000000000000000000000000000000000000000000000000000000000000000000O20N100000000000000000000000000000000000000000000000000000000000000000000000001N1000000000000000000000000000001N10000000000000000000001N1000000000000000001N10000000000000001N100000000000001N1000000000001N1000000000001N10000000001N10000000001N10000000001N100000001N100000001N100000001N100000001N1000001N1000001N100000001N10001N1000001N1000001N1000001N10001N1000001N10001N10001N10001N10001N10001N10001N10001N101N10001N10001N101N10001N101N10001N101N101N101N101N10001N101N101N101N101N101N2N101N101N101N2N101N101N2N101N2N101N2N101N2N2N101N2N2N101N2N2N2N2N2N101N2N2N2N2N3L3N2N2N2N3L3N2N3L3N3L4L4L4L4L5J6J7H=^O[Pe30noZL";

    #[test]
    fn kitti_sized_mask_matches_pycocotools() {
        assert_eq!(KITTI_SIZED.len(), 1284);
        let m = ok(decode_compressed(375, 1242, KITTI_SIZED));
        assert_eq!(m.pixel_count(), 115_296, "pycocotools area");
        // pycocotools bbox [x, y, w, h] = [10, 0, 1232, 375]
        assert_eq!((m.x0, m.y0, m.width, m.height), (10, 0, 1232, 375));
        for y in 0..375 {
            for x in 0..1242 {
                assert_eq!(m.contains(x as i64, y as i64), kitti_sized(x, y), "pixel ({x}, {y})");
            }
        }
        let counts = encode_counts(&m, 1242, 375);
        assert_eq!(counts.len(), 1265);
        assert_eq!(counts[..8], [4050, 75, 300, 75, 300, 75, 300, 75]);
        assert_eq!(encode_compressed(&m, 1242, 375), KITTI_SIZED);
        assert_eq!(ok(decode_counts(375, 1242, &counts)), m);
    }

    #[test]
    fn empty_full_and_corner_masks_match_pycocotools() {
        let e = ok(decode_compressed(375, 1242, "fjV>"));
        assert_eq!(e, Mask::empty());
        assert_eq!(encode_counts(&e, 1242, 375), vec![465_750]);
        assert_eq!(encode_compressed(&e, 1242, 375), "fjV>");

        let f = ok(decode_compressed(2, 2, "04"));
        assert_eq!((f.width, f.height, f.pixel_count()), (2, 2, 4));
        assert_eq!(encode_counts(&f, 2, 2), vec![0, 4]);

        let g = ok(decode_compressed(375, 1242, "ejV>1"));
        assert_eq!((g.x0, g.y0, g.width, g.height, g.pixel_count()), (1241, 374, 1, 1, 1));
        assert_eq!(encode_counts(&g, 1242, 375), vec![465_749, 1]);
        assert_eq!(encode_compressed(&g, 1242, 375), "ejV>1");
    }

    #[test]
    fn round_trips_on_crops_anywhere() {
        // A pseudo-random crop placed off the origin, runs wrapping columns.
        let mut state = 12345u32;
        let mut bits = Vec::new();
        for _ in 0..(37 * 23) {
            state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
            bits.push((state >> 16).is_multiple_of(3));
        }
        let m = ok(Mask::from_crop(100, 7, 37, 23, bits)).tightened();
        for (w, h) in [(200, 40), (137, 30), (1242, 375)] {
            let counts = encode_counts(&m, w, h);
            assert_eq!(counts.iter().map(|&c| c as u64).sum::<u64>(), w as u64 * h as u64);
            assert_eq!(ok(decode_counts(h, w, &counts)), m);
            assert_eq!(ok(decode_compressed(h, w, &encode_compressed(&m, w, h))), m);
        }
    }

    #[test]
    fn runs_must_cover_the_image() {
        let e = decode_counts(3, 4, &[1, 1, 1, 4, 4]).unwrap_err();
        assert_eq!(e.field, "counts");
        assert!(e.message.contains("11") && e.message.contains("12") && e.message.contains("3x4"), "{}", e.message);
        assert!(decode_counts(3, 4, &[1, 1, 1, 4, 4, 2]).is_err());
        assert_eq!(decode_compressed(3, 4, "11133").unwrap_err().field, "counts_compressed");
        assert_eq!(decode_compressed(3, 4, "").unwrap_err().field, "counts_compressed");
    }

    #[test]
    fn malformed_strings_are_rejected() {
        for (s, needle) in [
            ("11 33M", "outside '0'..='o'"),
            ("11133p", "outside '0'..='o'"),
            ("1113é", "outside '0'..='o'"),
            ("1113P", "ends inside count"), // 'P' = 0x20: continuation with nothing after
            ("PPPPPPPPP0", "longer than"),
            ("1O", "decodes to -1"),    // second count -1
            ("111A", "decodes to -14"), // delta -15 against counts[1] = 1
        ] {
            let e = decode_compressed(3, 4, s).unwrap_err();
            assert_eq!(e.field, "counts_compressed", "{s}");
            assert!(e.message.contains(needle), "{s}: {}", e.message);
        }
    }

    #[test]
    fn size_is_checked_before_decoding() {
        let e = decode_rle(&[4, 3], RleCounts::Compressed("11133M"), 4, 3).unwrap_err();
        assert_eq!(e.field, "size");
        let m = ok(decode_rle(&[3, 4], RleCounts::Uncompressed(&[1, 1, 1, 4, 4, 1]), 4, 3));
        assert_eq!(m.pixel_count(), 6);
    }
}

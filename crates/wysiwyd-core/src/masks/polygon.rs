//! COCO polygons (`x0, y0, x1, y1, ...` in image pixels) to a mask.
//!
//! A pixel `(x, y)` is inside when its centre `(x + 0.5, y + 0.5)` is inside
//! a polygon by the even-odd rule (exactly the `pnpoly` crossing test, so a
//! centre on a left edge is in, on a right edge out); the mask is the union
//! of the polygons, clipped to the image. This is the plain centre-sampling
//! rule, not pycocotools' `frPoly` (which rounds an up-sampled outline), so
//! boundary pixels can differ from pycocotools by one pixel; the rule is
//! chosen because it is exact, order independent and easy to state.
//!
//! Work is proportional to the edge/row crossings plus the mask box, found
//! per edge over only the rows it spans.

use super::validate::check_box_area;
use super::Mask;
use crate::error::{Error, Result};

/// Rasterise the union of `polys`. Errors (field paths relative to the
/// mask): `polygons` when the list is empty, `polygons[i].xy` for an odd
/// number of values or fewer than 3 points, `polygons[i].xy[j]` for a value
/// that is not finite.
pub fn rasterize_polygons(polys: &[Vec<f32>], image_w: u32, image_h: u32) -> Result<Mask> {
    rasterize_polygons_within(polys, image_w, image_h, u64::MAX)
}

/// [`rasterize_polygons`] for untrusted input: refuses (field `polygons`)
/// outlines whose box, clipped to the image, has more than `max_box_pixels`
/// pixels, before the crop is allocated.
pub fn rasterize_polygons_within(polys: &[Vec<f32>], image_w: u32, image_h: u32, max_box_pixels: u64) -> Result<Mask> {
    if polys.is_empty() {
        return Err(Error::invalid("polygons", "at least one polygon is needed"));
    }
    let mut box_f = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for (i, xy) in polys.iter().enumerate() {
        let field = || format!("polygons[{i}].xy");
        if xy.len() % 2 != 0 {
            return Err(Error::invalid(field(), format!("{} values: x, y pairs expected", xy.len())));
        }
        if xy.len() < 6 {
            return Err(Error::invalid(field(), format!("{} points: a polygon needs at least 3", xy.len() / 2)));
        }
        if let Some(j) = xy.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("{}[{j}]", field()), "value is not finite"));
        }
        for p in xy.chunks_exact(2) {
            if let [x, y] = *p {
                let (x, y) = (f64::from(x), f64::from(y));
                box_f = [box_f[0].min(x), box_f[1].min(y), box_f[2].max(x), box_f[3].max(y)];
            }
        }
    }
    // Pixel columns/rows whose centre can be inside, clipped to the image.
    let first = |lo: f64, n: u32| (lo - 0.5).ceil().clamp(0.0, f64::from(n)) as u32;
    let last = |hi: f64, n: u32| ((hi - 0.5).ceil().clamp(0.0, f64::from(n))) as u32; // exclusive
    let (x0, x1) = (first(box_f[0], image_w), last(box_f[2], image_w));
    let (y0, y1) = (first(box_f[1], image_h), last(box_f[3], image_h));
    if x0 >= x1 || y0 >= y1 {
        return Ok(Mask::empty());
    }
    let (w, h) = (x1 - x0, y1 - y0);
    check_box_area(u64::from(w), u64::from(h), max_box_pixels).map_err(|e| e.at("polygons"))?;
    let mut bits = vec![false; w as usize * h as usize];
    let mut crossings: Vec<Vec<f64>> = vec![Vec::new(); h as usize];
    for xy in polys {
        for row in crossings.iter_mut() {
            row.clear();
        }
        add_crossings(xy, y0, y1, &mut crossings);
        for (r, xs) in crossings.iter_mut().enumerate() {
            xs.sort_by(f64::total_cmp);
            let row_bits = bits.get_mut(r * w as usize..(r + 1) * w as usize).unwrap_or_default();
            for pair in xs.chunks_exact(2) {
                if let [a, b] = *pair {
                    // Centre x + 0.5 in [a, b)  <=>  x in [ceil(a - 0.5), ceil(b - 0.5)).
                    let lo = (a - 0.5).ceil().clamp(f64::from(x0), f64::from(x1)) as u32 - x0;
                    let hi = (b - 0.5).ceil().clamp(f64::from(x0), f64::from(x1)) as u32 - x0;
                    for bit in row_bits.iter_mut().take(hi as usize).skip(lo as usize) {
                        *bit = true;
                    }
                }
            }
        }
    }
    Ok(Mask::from_crop(x0, y0, w, h, bits)?.tightened())
}

/// For each edge, the x where it crosses the centre line `y + 0.5` of every
/// row `y` in `y0..y1` it spans (half-open in y, so a vertex on a centre
/// line counts once).
fn add_crossings(xy: &[f32], y0: u32, y1: u32, crossings: &mut [Vec<f64>]) {
    let n = xy.len() / 2;
    let pt = |k: usize| {
        let k = k % n;
        (f64::from(xy.get(2 * k).copied().unwrap_or(0.0)), f64::from(xy.get(2 * k + 1).copied().unwrap_or(0.0)))
    };
    for k in 0..n {
        let ((ax, ay), (bx, by)) = (pt(k), pt(k + 1));
        if ay == by {
            continue;
        }
        let (lo, hi) = (ay.min(by), ay.max(by));
        // Rows with lo <= y + 0.5 < hi.
        let r0 = (lo - 0.5).ceil().clamp(f64::from(y0), f64::from(y1)) as u32;
        let r1 = (hi - 0.5).ceil().clamp(f64::from(y0), f64::from(y1)) as u32;
        for y in r0..r1 {
            let yc = f64::from(y) + 0.5;
            let x = ax + (yc - ay) * (bx - ax) / (by - ay);
            if let Some(row) = crossings.get_mut((y - y0) as usize) {
                row.push(x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok<T>(r: Result<T>) -> T {
        r.unwrap_or_else(|e| panic!("{e}"))
    }

    /// The textbook point-in-polygon test, pixel by pixel.
    fn pnpoly(xy: &[f32], px: f64, py: f64) -> bool {
        let n = xy.len() / 2;
        let mut inside = false;
        let mut j = n - 1;
        for i in 0..n {
            let (xi, yi, xj, yj) = (xy[2 * i] as f64, xy[2 * i + 1] as f64, xy[2 * j] as f64, xy[2 * j + 1] as f64);
            if (yi > py) != (yj > py) && px < (xj - xi) * (py - yi) / (yj - yi) + xi {
                inside = !inside;
            }
            j = i;
        }
        inside
    }

    fn brute(polys: &[Vec<f32>], w: u32, h: u32, m: &Mask) {
        for y in 0..h {
            for x in 0..w {
                let want = polys.iter().any(|p| pnpoly(p, x as f64 + 0.5, y as f64 + 0.5));
                assert_eq!(m.contains(x as i64, y as i64), want, "pixel ({x}, {y})");
            }
        }
    }

    #[test]
    fn axis_aligned_square_covers_whole_pixels() {
        // [2, 6) x [1, 4): 4 x 3 pixels.
        let sq = vec![2.0, 1.0, 6.0, 1.0, 6.0, 4.0, 2.0, 4.0];
        let m = ok(rasterize_polygons(std::slice::from_ref(&sq), 10, 10));
        assert_eq!((m.x0, m.y0, m.width, m.height, m.pixel_count()), (2, 1, 4, 3, 12));
        brute(&[sq], 10, 10, &m);
    }

    #[test]
    fn triangle_hand_checked() {
        // Right triangle (0,0) (4,0) (0,4): centre (x+.5, y+.5) inside when x + y + 1 < 4.
        let tri = vec![0.0, 0.0, 4.0, 0.0, 0.0, 4.0];
        let m = ok(rasterize_polygons(std::slice::from_ref(&tri), 8, 8));
        let expected: Vec<(u32, u32)> =
            (0..4).flat_map(|y| (0..4).map(move |x| (x, y))).filter(|(x, y)| x + y < 3).collect();
        assert_eq!(m.pixels().collect::<Vec<_>>(), expected);
        assert_eq!(m.pixel_count(), 6);
        brute(&[tri], 8, 8, &m);
    }

    #[test]
    fn two_polygons_are_a_union_and_clipped() {
        let a = vec![1.0, 1.0, 4.0, 1.0, 4.0, 4.0, 1.0, 4.0]; // 3x3 = 9
        let b = vec![3.0, 3.0, 12.0, 3.0, 12.0, 6.0, 3.0, 6.0]; // overlaps a in pixel (3,3), clipped at x = 8
        let m = ok(rasterize_polygons(&[a.clone(), b.clone()], 8, 8));
        assert_eq!(m.pixel_count(), 9 + 5 * 3 - 1);
        assert_eq!((m.x0, m.y0, m.width, m.height), (1, 1, 7, 5));
        brute(&[a, b], 8, 8, &m);
    }

    #[test]
    fn self_intersecting_and_concave_follow_even_odd() {
        let bowtie = vec![0.0, 0.0, 10.0, 10.0, 10.0, 0.0, 0.0, 10.0];
        let concave = vec![1.3, 2.2, 9.7, 1.1, 5.2, 5.5, 9.1, 9.4, 0.6, 8.8];
        for p in [bowtie, concave] {
            let m = ok(rasterize_polygons(std::slice::from_ref(&p), 12, 12));
            brute(&[p], 12, 12, &m);
        }
    }

    #[test]
    fn outside_or_degenerate_gives_empty() {
        let far = vec![-10.0, -10.0, -5.0, -10.0, -5.0, -5.0];
        assert_eq!(ok(rasterize_polygons(&[far], 8, 8)), Mask::empty());
        let line = vec![1.0, 1.0, 5.0, 5.0, 3.0, 3.0];
        assert!(ok(rasterize_polygons(&[line], 8, 8)).is_empty());
        let huge = vec![-1e30, -1e30, 1e30, -1e30, 0.0, 1e30];
        assert_eq!(ok(rasterize_polygons(&[huge], 8, 8)).pixel_count(), 64);
    }

    #[test]
    fn bad_polygons_name_the_field() {
        let sq = vec![0.0, 0.0, 1.0, 0.0, 1.0, 1.0];
        assert_eq!(rasterize_polygons(&[], 8, 8).unwrap_err().field, "polygons");
        assert_eq!(
            rasterize_polygons(&[sq.clone(), vec![0.0, 0.0, 1.0, 1.0]], 8, 8).unwrap_err().field,
            "polygons[1].xy"
        );
        assert_eq!(rasterize_polygons(&[vec![0.0, 0.0, 1.0, 1.0, 2.0]], 8, 8).unwrap_err().field, "polygons[0].xy");
        let e = rasterize_polygons(&[sq, vec![0.0, 0.0, 1.0, f32::NAN, 2.0, 2.0]], 8, 8).unwrap_err();
        assert_eq!(e.field, "polygons[1].xy[3]");
        assert!(rasterize_polygons(&[vec![0.0, 0.0, 1.0, 0.0, f32::INFINITY, 2.0]], 8, 8).is_err());
    }
}

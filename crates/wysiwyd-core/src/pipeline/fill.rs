//! Optional last stage before unprojection: from the depths a method gave
//! its vertex lattice (`V2`, at most `MDC_MAX_VERTICES` pixels of the mask)
//! to a depth for every mask pixel on a finer lattice (`pixel_stride` 1 =
//! every pixel, the paper's n_i = m_i).
//!
//! Every method samples the same lattice (`pipeline::grid`), so the fill is
//! method-agnostic: a pixel takes the bilinear blend of the lattice corners
//! of its cell that have a depth, the weights renormalised over those
//! corners (a cell on the mask's edge has only some). A pixel whose cell has
//! none takes the nearest lattice depth within two cells; beyond that it
//! stays empty rather than inventing a depth far from any vertex.

use crate::masks::Mask;
use crate::pipeline::grid::tight_box;

/// How far (in lattice cells) a pixel with no corner of its own looks for
/// the nearest lattice depth.
const SEARCH_CELLS: i64 = 2;

/// `(u, v, z)` for every mask pixel on the stride-`pixel_stride` lattice
/// anchored at the mask box, from `samples` = `(u, v, z)` at pixel centres
/// on the stride-`vertex_stride` lattice anchored at the same corner.
/// Samples off that lattice are ignored. Row-major order.
pub fn fill(mask: &Mask, vertex_stride: u32, samples: &[(f32, f32, f32)], pixel_stride: u32) -> Vec<(f32, f32, f32)> {
    let Some(b) = tight_box(mask) else { return Vec::new() };
    let (g, step) = (i64::from(vertex_stride.max(1)), pixel_stride.max(1) as usize);
    let (bx, by) = (i64::from(b.x_min), i64::from(b.y_min));
    // Lattice of depths (NaN = no vertex there), one cell past the box so
    // corner lookups need no bounds special case.
    let (lw, lh) = ((i64::from(b.width()) - 1) / g + 2, (i64::from(b.height()) - 1) / g + 2);
    let mut lattice = vec![f32::NAN; (lw * lh) as usize];
    for &(u, v, z) in samples {
        let (x, y) = ((u - 0.5).round() as i64 - bx, (v - 0.5).round() as i64 - by);
        if x < 0 || y < 0 || x % g != 0 || y % g != 0 || !z.is_finite() {
            continue;
        }
        let (i, j) = (x / g, y / g);
        if i < lw && j < lh {
            lattice[(j * lw + i) as usize] = z;
        }
    }
    let at = |i: i64, j: i64| -> Option<f32> {
        if i < 0 || j < 0 || i >= lw || j >= lh {
            return None;
        }
        lattice.get((j * lw + i) as usize).copied().filter(|z| !z.is_nan())
    };

    let mut out = Vec::new();
    let crop_w = mask.width as usize;
    for y in (b.y_min..b.y_max).step_by(step) {
        let row_start = (y - mask.y0) as usize * crop_w;
        for x in (b.x_min..b.x_max).step_by(step) {
            if !mask.bits.get(row_start + (x - mask.x0) as usize).copied().unwrap_or(false) {
                continue;
            }
            let (dx, dy) = (i64::from(x) - bx, i64::from(y) - by);
            let (i, j) = (dx / g, dy / g);
            let (tx, ty) = ((dx % g) as f32 / g as f32, (dy % g) as f32 / g as f32);
            let corners = [
                (i, j, (1.0 - tx) * (1.0 - ty)),
                (i + 1, j, tx * (1.0 - ty)),
                (i, j + 1, (1.0 - tx) * ty),
                (i + 1, j + 1, tx * ty),
            ];
            let (mut sum, mut weight) = (0.0f32, 0.0f32);
            for (ci, cj, w) in corners {
                if let Some(z) = at(ci, cj).filter(|_| w > 0.0) {
                    sum += w * z;
                    weight += w;
                }
            }
            let z = if weight > 0.0 { Some(sum / weight) } else { nearest(&at, dx, dy, g) };
            if let Some(z) = z {
                out.push((x as f32 + 0.5, y as f32 + 0.5, z));
            }
        }
    }
    out
}

/// The depth of the lattice vertex nearest to box offset `(dx, dy)`, within
/// [`SEARCH_CELLS`] cells.
fn nearest(at: &impl Fn(i64, i64) -> Option<f32>, dx: i64, dy: i64, g: i64) -> Option<f32> {
    let (i, j) = (dx / g, dy / g);
    let mut best: Option<(i64, f32)> = None;
    for cj in j - SEARCH_CELLS..=j + 1 + SEARCH_CELLS {
        for ci in i - SEARCH_CELLS..=i + 1 + SEARCH_CELLS {
            let Some(z) = at(ci, cj) else { continue };
            let d2 = (ci * g - dx).pow(2) + (cj * g - dy).pow(2);
            if best.is_none_or(|(b, _)| d2 < b) {
                best = Some((d2, z));
            }
        }
    }
    best.map(|(_, z)| z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        Mask { x0, y0, width: w, height: h, bits: vec![true; (w * h) as usize] }
    }

    /// Samples of the plane z = 10 + 0.1 x + 0.2 y at the stride-`g` lattice.
    fn plane_samples(m: &Mask, g: u32) -> Vec<(f32, f32, f32)> {
        let mut s = Vec::new();
        for y in (m.y0..m.y0 + m.height).step_by(g as usize) {
            for x in (m.x0..m.x0 + m.width).step_by(g as usize) {
                if m.contains(i64::from(x), i64::from(y)) {
                    s.push((x as f32 + 0.5, y as f32 + 0.5, plane(x, y)));
                }
            }
        }
        s
    }

    fn plane(x: u32, y: u32) -> f32 {
        10.0 + 0.1 * x as f32 + 0.2 * y as f32
    }

    #[test]
    fn every_pixel_of_a_full_lattice_is_exact_on_a_plane() {
        // 9x9 box at stride 4: vertices at offsets 0, 4, 8, so every pixel has four corners.
        let m = rect(20, 30, 9, 9);
        let out = fill(&m, 4, &plane_samples(&m, 4), 1);
        assert_eq!(out.len(), 81);
        for (u, v, z) in out {
            let (x, y) = ((u - 0.5) as u32, (v - 0.5) as u32);
            assert!((z - plane(x, y)).abs() < 1e-4, "({x}, {y}): {z} vs {}", plane(x, y));
        }
    }

    #[test]
    fn vertices_keep_their_own_depth_and_strides_subsample() {
        let m = rect(0, 0, 10, 7);
        let samples = plane_samples(&m, 3);
        let out = fill(&m, 3, &samples, 1);
        for s in &samples {
            assert!(out.iter().any(|o| o == s), "{s:?}");
        }
        // Stride 2 over a 10x7 box: columns 0,2,..8 (5) x rows 0,2,4,6 (4).
        assert_eq!(fill(&m, 3, &samples, 2).len(), 20);
        // Vertex columns 0, 3, 6, 9 and rows 0, 3, 6 reach the box's edges: every pixel has a corner.
        assert_eq!(out.len(), 70);
    }

    #[test]
    fn missing_corners_are_renormalised_and_far_pixels_stay_empty() {
        // One vertex only (the anchor, z = 5): pixels within two cells take it; farther ones get nothing.
        let m = rect(0, 0, 13, 1);
        let out = fill(&m, 2, &[(0.5, 0.5, 5.0)], 1);
        assert!(out.iter().all(|o| o.2 == 5.0));
        // Cells 0 (x 0-1) by bilinear, 1-2 (x 2-5) by search within 2 cells of the pixel's cell.
        let xs: Vec<f32> = out.iter().map(|o| o.0 - 0.5).collect();
        assert_eq!(xs, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn only_mask_pixels_are_filled_and_off_lattice_samples_ignored() {
        // An L-shaped mask: the top-right 2x2 of a 4x4 box is empty.
        let mut m = rect(0, 0, 4, 4);
        for (x, y) in [(2, 0), (3, 0), (2, 1), (3, 1)] {
            m.bits[y * 4 + x] = false;
        }
        let mut samples = plane_samples(&m, 2);
        samples.push((1.5, 1.5, 1000.0)); // off the stride-2 lattice
        let out = fill(&m, 2, &samples, 1);
        assert_eq!(out.len(), 12);
        assert!(out.iter().all(|&(u, v, _)| m.contains_uv(f64::from(u), f64::from(v))));
        assert!(out.iter().all(|o| o.2 < 100.0));
        assert!(fill(&Mask::empty(), 2, &samples, 1).is_empty());
    }
}

//! IFST's per-instance inputs (docs/model-contract.md, "IFST"), and reading
//! its logits back onto the whole frustum. The batcher pads these rows into
//! `[B, P, ...]` tensors; `valid` is 1 for the first `n` rows.

use super::frustum::Frustum;
use super::knn::{repeat_to, KdTree};
use super::sampling::{median, stride_subsample};
use super::split::Split;
pub use crate::contract::items::IfstItem;
use crate::contract::{IFST_MAX_POINTS, IFST_NEIGHBOURS, IFST_THRESHOLD, IFST_XYZ_CLIP, IFST_XYZ_SCALE_M};
use crate::frame::sigmoid;
use crate::masks::Mask;
use crate::pipeline::grid::tight_box;
use rayon::prelude::*;

/// The IFST item of one frustum, subsampled to `max_points` (`Caps::ifst_points`).
/// `split` must be aligned with the frustum.
pub fn build(frustum: &Frustum, split: &Split, mask: &Mask, max_points: usize, image: (u32, u32)) -> IfstItem {
    let (image_w, image_h) = image;
    let sampled = stride_subsample(frustum.len(), max_points.min(IFST_MAX_POINTS));
    let cam: Vec<[f32; 3]> =
        sampled.iter().map(|&i| frustum.cam.get(i as usize).copied().unwrap_or([0.0; 3])).collect();
    let med: [f32; 3] = std::array::from_fn(|a| median(frustum.cam.iter().map(|c| c[a])));
    let xyz = cam
        .iter()
        .map(|c| std::array::from_fn(|a| ((c[a] - med[a]) / IFST_XYZ_SCALE_M).clamp(-IFST_XYZ_CLIP, IFST_XYZ_CLIP)))
        .collect();

    let bbox = tight_box(mask);
    let (cx, cy, bw, bh) = match bbox {
        Some(b) => {
            let (cx, cy) = b.center();
            (cx, cy, b.width() as f32, b.height() as f32)
        }
        None => (0.0, 0.0, 0.0, 0.0),
    };
    let uv = sampled
        .iter()
        .map(|&i| {
            let [u, v] = frustum.pixel.get(i as usize).copied().unwrap_or([cx, cy]);
            if bbox.is_some() {
                [(u - cx) / (bw / 2.0), (v - cy) / (bh / 2.0)]
            } else {
                [0.0, 0.0]
            }
        })
        .collect();
    let bin = sampled.iter().map(|&i| split.bin.get(i as usize).copied().unwrap_or(0) as i64).collect();

    // Rows are independent queries of one tree: in parallel (current rayon
    // pool), one scratch list per job, results in row order.
    let tree = KdTree::new(&cam);
    let nbr = cam
        .par_iter()
        .enumerate()
        .map_init(
            || Vec::with_capacity(IFST_NEIGHBOURS),
            |found, (row, c)| {
                tree.nearest_k::<IFST_NEIGHBOURS>(c, found);
                self_first(found, row as u32);
                repeat_to::<IFST_NEIGHBOURS>(found, row as i64)
            },
        )
        .collect();

    let ratio = |a: f32, b: u32| if b > 0 { a / b as f32 } else { 0.0 };
    let prior = [(1.0 + mask.pixel_count() as f32).ln() / 10.0, ratio(bw, image_w), ratio(bh, image_h), med[2] / 80.0];
    IfstItem { n: sampled.len(), xyz, uv, bin, nbr, prior, sampled }
}

/// Puts `row` at the front of an ascending list. Only exact duplicates with
/// a lower index can precede a point's own (zero-distance) entry, or push it
/// out of a full list.
fn self_first(found: &mut Vec<(f32, u32)>, row: u32) {
    match found.iter().position(|r| r.1 == row) {
        Some(pos) => {
            let me = found.remove(pos);
            found.insert(0, me);
        }
        None => {
            found.insert(0, (0.0, row));
            if found.len() > IFST_NEIGHBOURS {
                found.pop();
            }
        }
    }
}

/// Whether IFST keeps a point with this logit: `sigmoid(logit) > IFST_THRESHOLD`.
pub fn is_kept(logit: f32) -> bool {
    // sigmoid(x) > t  <=>  x > ln(t / (1 - t)); 0 for t = 0.5.
    logit > (IFST_THRESHOLD / (1.0 - IFST_THRESHOLD)).ln()
}

/// The logits of the scored rows whose frustum point is kept in `keep`
/// (from [`keep_mask`], less any point another instance claimed; the
/// padding rows excluded).
pub fn kept_logits<'a>(item: &'a IfstItem, keep: &'a [bool], logits: &'a [f32]) -> impl Iterator<Item = f32> + 'a {
    item.sampled.iter().zip(logits).filter(|(i, _)| keep.get(**i as usize).copied().unwrap_or(false)).map(|(_, x)| *x)
}

/// IFST's foreground probability per frustum point (NaN for the points the
/// subsample left out, and where a logit is missing).
pub fn point_probabilities(item: &IfstItem, frustum_len: usize, logits: &[f32]) -> Vec<f32> {
    let mut p = vec![f32::NAN; frustum_len];
    for (&i, &x) in item.sampled.iter().zip(logits) {
        if let Some(slot) = p.get_mut(i as usize) {
            *slot = sigmoid(x);
        }
    }
    p
}

/// Which frustum points IFST keeps: `sigmoid(logit) > IFST_THRESHOLD` for
/// the sampled rows (`logits` may be longer, padded); a point left out by
/// the subsample takes the label of its nearest sampled point in 3D. A
/// missing or NaN logit is not kept.
pub fn keep_mask(item: &IfstItem, frustum: &Frustum, logits: &[f32]) -> Vec<bool> {
    let row_kept: Vec<bool> = (0..item.sampled.len()).map(|r| logits.get(r).is_some_and(|&x| is_kept(x))).collect();
    let mut keep = vec![false; frustum.len()];
    let mut sampled = vec![false; frustum.len()];
    for (&i, &k) in item.sampled.iter().zip(&row_kept) {
        if let (Some(slot), Some(s)) = (keep.get_mut(i as usize), sampled.get_mut(i as usize)) {
            *slot = k;
            *s = true;
        }
    }
    if item.sampled.len() == frustum.len() {
        return keep;
    }
    let cam: Vec<[f32; 3]> =
        item.sampled.iter().map(|&i| frustum.cam.get(i as usize).copied().unwrap_or([0.0; 3])).collect();
    let tree = KdTree::new(&cam);
    for ((slot, &s), c) in keep.iter_mut().zip(&sampled).zip(&frustum.cam) {
        if !s {
            *slot = tree.nearest(c).and_then(|r| row_kept.get(r as usize).copied()).unwrap_or(false);
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::split::split;

    fn frustum(cam: Vec<[f32; 3]>, pixel: Vec<[f32; 2]>) -> Frustum {
        Frustum { point_index: (0..cam.len() as u32).collect(), cam, pixel }
    }

    fn rect(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        Mask { x0, y0, width: w, height: h, bits: vec![true; (w * h) as usize] }
    }

    #[test]
    fn normalisation_prior_and_neighbours_by_hand() {
        // Median per axis: x 1, y 0, z 10.
        let cam = vec![[0.0, 0.0, 10.0], [1.0, 0.0, 10.0], [3.0, 0.0, 40.0]];
        let pixel = vec![[10.0, 20.0], [14.0, 20.0], [12.0, 24.0]];
        let f = frustum(cam, pixel);
        let s = split(&f.depths(), 0.3, 8);
        // Box columns 10..14, rows 20..24: centre (12, 22), w = h = 4.
        let m = rect(10, 20, 4, 4);
        let item = build(&f, &s, &m, IFST_MAX_POINTS, (100, 50));
        assert_eq!(item.n, 3);
        assert_eq!(item.xyz, vec![[-0.125, 0.0, 0.0], [0.0, 0.0, 0.0], [0.25, 0.0, 2.0]]);
        assert_eq!(item.uv, vec![[-1.0, -1.0], [1.0, -1.0], [0.0, 1.0]]);
        let want = [(17.0f32).ln() / 10.0, 0.04, 0.08, 0.125];
        for (a, b) in item.prior.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{:?}", item.prior);
        }
        // Fewer than 16 points: self first, then ascending, then cycling.
        assert_eq!(&item.nbr[0][..6], &[0, 1, 2, 0, 1, 2]);
        assert_eq!(&item.nbr[2][..4], &[2, 1, 0, 2]);
        assert_eq!(item.bin, s.bin.iter().map(|&b| b as i64).collect::<Vec<_>>());
        assert_eq!(item.sampled, vec![0, 1, 2]);
    }

    #[test]
    fn duplicates_still_put_self_first() {
        let cam = vec![[1.0, 1.0, 5.0]; 20];
        let f = frustum(cam, vec![[0.5, 0.5]; 20]);
        let item = build(&f, &split(&f.depths(), 0.3, 8), &rect(0, 0, 1, 1), IFST_MAX_POINTS, (10, 10));
        for (row, nbr) in item.nbr.iter().enumerate() {
            assert_eq!(nbr[0], row as i64);
            let mut sorted = nbr.to_vec();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), 16);
        }
    }

    #[test]
    fn subsample_and_label_propagation() {
        // 5000 points along a line: x = i * 0.01; keep the rows with x < 25.
        let n = 5000;
        let cam: Vec<[f32; 3]> = (0..n).map(|i| [i as f32 * 0.01, 0.0, 10.0]).collect();
        let f = frustum(cam, vec![[1.0, 1.0]; n]);
        let s = split(&f.depths(), 0.3, 8);
        let cap = 1024;
        let item = build(&f, &s, &rect(0, 0, 4, 4), cap, (10, 10));
        assert_eq!(item.n, cap);
        assert_eq!(item.sampled.len(), cap);
        assert_eq!(item.nbr.len(), cap);
        // A cap above the contract's maximum is held to it.
        assert_eq!(build(&f, &s, &rect(0, 0, 4, 4), 1 << 20, (10, 10)).n, IFST_MAX_POINTS);
        let logits: Vec<f32> =
            item.sampled.iter().map(|&i| if (i as f32) * 0.01 < 25.0 { 3.0 } else { -3.0 }).chain([9.0; 10]).collect();
        let keep = keep_mask(&item, &f, &logits);
        assert_eq!(keep.len(), n);
        // Every point below x = 24.9 and none above 25.1 (the boundary is
        // between two sampled points).
        assert!(keep[..2490].iter().all(|&k| k));
        assert!(keep[2510..].iter().all(|&k| !k));
    }

    #[test]
    fn threshold_and_missing_logits() {
        let f = frustum(vec![[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [2.0, 0.0, 5.0]], vec![[0.0, 0.0]; 3]);
        let item = build(&f, &split(&f.depths(), 0.3, 8), &rect(0, 0, 1, 1), IFST_MAX_POINTS, (10, 10));
        assert_eq!(keep_mask(&item, &f, &[0.1, f32::NAN]), vec![true, false, false]);
        assert_eq!(keep_mask(&item, &f, &[0.0, -0.1, 5.0]), vec![false, false, true]);
    }

    #[test]
    fn empty_frustum() {
        let f = Frustum::default();
        let item = build(&f, &Split::default(), &rect(0, 0, 2, 2), IFST_MAX_POINTS, (10, 10));
        assert_eq!(item.n, 0);
        assert!(item.nbr.is_empty() && keep_mask(&item, &f, &[]).is_empty());
    }
}

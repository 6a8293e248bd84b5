//! Stage "mesh": MDCNet's per-instance inputs (docs/model-contract.md,
//! "MDCNet"): the kept lidar, the three nested vertex sets of the mask, their
//! lattice neighbours, nearest lidar and up-sampling parents.
//!
//! Vertices live on the lattice `(i, j) = ((x - x_min) / g, (y - y_min) / g)`
//! of `V2` (see `pipeline::grid`), every stage in row-major order; neighbours
//! and parents are found through a dense table of the lattice (or binary
//! search on the row-major keys for very sparse lattices): O(V) overall.

use super::knn::{repeat_to, KdTree};
use super::sampling::{median, stride_subsample};
pub use crate::contract::items::{MeshItem, MeshStage};
use crate::contract::{MDC_DEPTH_CLIP, MDC_DEPTH_SCALE_M, MDC_KNN, MDC_MAX_LIDAR, MDC_NBR, MDC_UP};
use crate::masks::Mask;
use crate::pipeline::grid::{tight_box, Grid};

/// Lattice offsets `(di, dj)` in row-major order.
const RING: [(i64, i64); 8] = [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)];
/// Stage 1: the 4 diagonal neighbours at `g`, then the 4 axial at `2g`.
const QUINCUNX: [(i64, i64); 8] = [(-1, -1), (1, -1), (-1, 1), (1, 1), (0, -2), (-2, 0), (2, 0), (0, 2)];
/// Parents of a `V1 \ V0` vertex in `V0` (both coordinates odd).
const DIAGONAL: [(i64, i64); 4] = [(-1, -1), (1, -1), (-1, 1), (1, 1)];
/// Parents of a `V2 \ V1` vertex in `V1` (`i + j` odd).
const AXIAL: [(i64, i64); 4] = [(0, -1), (-1, 0), (1, 0), (0, 1)];

/// `up` and `up_w` rows of one stage.
type UpRows = (Vec<[i64; MDC_UP]>, Vec<[f32; MDC_UP]>);

/// One stage's vertices on the lattice, with an index for neighbour lookup.
struct Lattice {
    ij: Vec<(i64, i64)>,
    index: LatticeIndex,
}

/// A dense table over the lattice's bounding rectangle when it is not much
/// larger than the vertex count (any blob-like mask), else the row-major
/// keys for binary search (a thin diagonal mask's box can be far larger
/// than its 1024 vertices).
enum LatticeIndex {
    Dense { ni: i64, nj: i64, rows: Vec<u32> },
    Sorted(Vec<u64>),
}

fn key(i: i64, j: i64) -> Option<u64> {
    (i >= 0 && j >= 0 && i <= u32::MAX as i64 && j <= u32::MAX as i64).then_some(((j as u64) << 32) | i as u64)
}

impl Lattice {
    /// `ij` must be in row-major order (as every stage is).
    fn new(ij: Vec<(i64, i64)>) -> Self {
        let ni = ij.iter().map(|p| p.0 + 1).max().unwrap_or(0);
        let nj = ij.iter().map(|p| p.1 + 1).max().unwrap_or(0);
        let cells = ni.saturating_mul(nj);
        let index = if cells <= (16 * ij.len() as i64).max(4096) {
            let mut rows = vec![u32::MAX; cells.max(0) as usize];
            for (r, &(i, j)) in ij.iter().enumerate() {
                if let Some(cell) = rows.get_mut((j * ni + i) as usize) {
                    *cell = r as u32;
                }
            }
            LatticeIndex::Dense { ni, nj, rows }
        } else {
            LatticeIndex::Sorted(ij.iter().map(|&(i, j)| key(i, j).unwrap_or(u64::MAX)).collect())
        };
        Lattice { ij, index }
    }
    fn find(&self, i: i64, j: i64) -> Option<usize> {
        match &self.index {
            LatticeIndex::Dense { ni, nj, rows } => {
                if i < 0 || j < 0 || i >= *ni || j >= *nj {
                    return None;
                }
                rows.get((j * ni + i) as usize).filter(|&&r| r != u32::MAX).map(|&r| r as usize)
            }
            LatticeIndex::Sorted(keys) => keys.binary_search(&key(i, j)?).ok(),
        }
    }
    fn neighbours(&self, offsets: &[(i64, i64); MDC_NBR], scale: i64) -> (Vec<[i64; MDC_NBR]>, Vec<[f32; MDC_NBR]>) {
        self.ij
            .iter()
            .enumerate()
            .map(|(me, &(i, j))| {
                let mut idx = [me as i64; MDC_NBR];
                let mut valid = [0.0; MDC_NBR];
                for ((slot, ok), &(di, dj)) in idx.iter_mut().zip(valid.iter_mut()).zip(offsets) {
                    if let Some(n) = self.find(i + scale * di, j + scale * dj) {
                        *slot = n as i64;
                        *ok = 1.0;
                    }
                }
                (idx, valid)
            })
            .unzip()
    }
}

/// Parents in `coarse` for every vertex of `fine`; `None` when `coarse` is empty.
///
/// A vertex with no lattice parent (possible on ragged masks; the contract's
/// "up to 4" does not say what then) takes its nearest coarse vertex on the
/// lattice, lowest row on ties, with weight 1.
fn parents(fine: &Lattice, coarse: &Lattice, offsets: &[(i64, i64); MDC_UP]) -> Option<UpRows> {
    if coarse.ij.is_empty() {
        return None;
    }
    let rows = fine
        .ij
        .iter()
        .map(|&(i, j)| {
            let mut found = [0usize; MDC_UP];
            let mut n = 0;
            match coarse.find(i, j) {
                Some(me) => (found[0], n) = (me, 1),
                None => {
                    for &(di, dj) in offsets {
                        if let (Some(p), Some(f)) = (coarse.find(i + di, j + dj), found.get_mut(n)) {
                            *f = p;
                            n += 1;
                        }
                    }
                }
            }
            if n == 0 {
                let d2 = |&(ci, cj): &(i64, i64)| (ci - i) * (ci - i) + (cj - j) * (cj - j);
                found[0] = coarse.ij.iter().enumerate().min_by_key(|(r, c)| (d2(c), *r)).map_or(0, |(r, _)| r);
                n = 1;
            }
            let w = 1.0 / n as f32;
            let mut idx = [found[0] as i64; MDC_UP];
            let mut wt = [0.0; MDC_UP];
            for ((slot, ws), &p) in idx.iter_mut().zip(wt.iter_mut()).zip(found.iter().take(n)) {
                *slot = p as i64;
                *ws = w;
            }
            (idx, wt)
        })
        .unzip();
    Some(rows)
}

/// The mesh of one instance over its lattice `grid` (`grid_vertices(mask,
/// MDC_MAX_VERTICES)`) from its IFST-kept points: pixel `(u, v)`,
/// camera depth (m) and KDE (as from `split`), aligned. `None` when there is
/// no kept point, the mask is empty, or its lattice leaves `V0` or `V1`
/// empty (a few-pixel or one-pixel-wide diagonal mask; the caller falls back).
pub fn build(
    mask: &Mask,
    grid: &Grid,
    kept_pixel: &[[f32; 2]],
    kept_depth: &[f32],
    kept_kde: &[f32],
) -> Option<MeshItem> {
    let n = kept_pixel.len().min(kept_depth.len()).min(kept_kde.len());
    if n == 0 {
        return None;
    }
    let bbox = tight_box(mask)?;
    if grid.pixels.is_empty() {
        return None;
    }
    let (cx, cy) = bbox.center();
    let s = bbox.width().max(bbox.height()) as f32 / 2.0;
    let norm = |u: f32, v: f32| [(u - cx) / s, (v - cy) / s];

    let z_ref = median(kept_depth.iter().take(n).copied());
    let lidar_rows = stride_subsample(n, MDC_MAX_LIDAR);
    let lidar_px: Vec<[f32; 2]> =
        lidar_rows.iter().map(|&r| kept_pixel.get(r as usize).copied().unwrap_or([cx, cy])).collect();
    let lidar_uv = lidar_px.iter().map(|p| norm(p[0], p[1])).collect();
    let lidar_depth = lidar_rows
        .iter()
        .map(|&r| {
            let z = kept_depth.get(r as usize).copied().unwrap_or(z_ref);
            ((z - z_ref) / MDC_DEPTH_SCALE_M).clamp(-MDC_DEPTH_CLIP, MDC_DEPTH_CLIP)
        })
        .collect();
    let kde: Vec<f32> = lidar_rows.iter().map(|&r| kept_kde.get(r as usize).copied().unwrap_or(0.0)).collect();
    let kde_max = kde.iter().copied().filter(|k| k.is_finite()).fold(0.0f32, f32::max);
    let lidar_kde =
        kde.iter().map(|&k| if kde_max > 0.0 && k.is_finite() { (k / kde_max).max(0.0) } else { 1.0 }).collect();

    // Lattice coordinates of V2, then the nested subsets, all row-major.
    let g = grid.stride.max(1);
    let ij2: Vec<(i64, i64)> =
        grid.pixels.iter().map(|&(x, y)| (((x - bbox.x_min) / g) as i64, ((y - bbox.y_min) / g) as i64)).collect();
    let rows1: Vec<u32> =
        (0..ij2.len() as u32).filter(|&r| ij2.get(r as usize).is_some_and(|(i, j)| (i + j) % 2 == 0)).collect();
    let rows0: Vec<u32> =
        rows1.iter().copied().filter(|&r| ij2.get(r as usize).is_some_and(|(i, j)| i % 2 == 0 && j % 2 == 0)).collect();
    let pick = |rows: &[u32]| rows.iter().filter_map(|&r| ij2.get(r as usize).copied()).collect::<Vec<_>>();
    let lat2 = Lattice::new(ij2.clone());
    let lat1 = Lattice::new(pick(&rows1));
    let lat0 = Lattice::new(pick(&rows0));
    let (up1, up1_w) = parents(&lat1, &lat0, &DIAGONAL)?;
    let (up2, up2_w) = parents(&lat2, &lat1, &AXIAL)?;

    // Nearest lidar for V2; V1 and V0 reuse those rows.
    let tree = KdTree::new(&lidar_px);
    let mut found = Vec::with_capacity(MDC_KNN);
    let centres: Vec<[f32; 2]> = grid.pixels.iter().map(|&(x, y)| [x as f32 + 0.5, y as f32 + 0.5]).collect();
    let knn2: Vec<[i64; MDC_KNN]> = centres
        .iter()
        .map(|c| {
            tree.nearest_k::<MDC_KNN>(c, &mut found);
            repeat_to::<MDC_KNN>(&found, 0)
        })
        .collect();
    let uv2: Vec<[f32; 2]> = centres.iter().map(|c| norm(c[0], c[1])).collect();

    let stage = |lat: &Lattice, rows: Vec<u32>, offsets: &[(i64, i64); MDC_NBR], scale: i64| {
        let (nbr, nbr_valid) = lat.neighbours(offsets, scale);
        let take = |v: &[[f32; 2]]| rows.iter().map(|&r| v.get(r as usize).copied().unwrap_or([0.0; 2])).collect();
        MeshStage {
            uv: take(&uv2),
            knn: rows.iter().map(|&r| knn2.get(r as usize).copied().unwrap_or([0; MDC_KNN])).collect(),
            nbr,
            nbr_valid,
            up: Vec::new(),
            up_w: Vec::new(),
            v2_row: rows,
        }
    };
    let s0 = stage(&lat0, rows0, &RING, 2);
    let mut s1 = stage(&lat1, rows1, &QUINCUNX, 1);
    (s1.up, s1.up_w) = (up1, up1_w);
    let mut s2 = stage(&lat2, (0..lat2.ij.len() as u32).collect(), &RING, 1);
    (s2.up, s2.up_w) = (up2, up2_w);

    Some(MeshItem {
        t: lidar_rows.len(),
        v: [s0.uv.len(), s1.uv.len(), s2.uv.len()],
        lidar_uv,
        lidar_depth,
        lidar_kde,
        stages: [s0, s1, s2],
        z_ref,
        stride: g,
        pixels: grid.pixels.clone(),
        lidar_rows,
    })
}

/// Virtual-point pixels and depths from MDCNet's `depth2` row (may be padded):
/// `(x + 0.5, y + 0.5, z_ref + MDC_DEPTH_SCALE_M * out)` per `V2` vertex.
pub fn depths(item: &MeshItem, depth2: &[f32]) -> Vec<(f32, f32, f32)> {
    item.pixels
        .iter()
        .zip(depth2)
        .map(|(&(x, y), &d)| (x as f32 + 0.5, y as f32 + 0.5, item.z_ref + MDC_DEPTH_SCALE_M * d))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contract::Caps;
    /// The lattice cap of [`build`] here.
    const CAP: usize = Caps::DEFAULT.mdc_vertices;

    /// `super::build` over the mask's own lattice.
    fn build(mask: &Mask, p: &[[f32; 2]], d: &[f32], k: &[f32]) -> Option<MeshItem> {
        super::build(mask, &crate::pipeline::grid::lattice(mask), p, d, k)
    }
    use std::collections::HashSet;

    fn rect(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
        Mask { x0, y0, width: w, height: h, bits: vec![true; (w * h) as usize] }
    }

    fn one_point() -> (Vec<[f32; 2]>, Vec<f32>, Vec<f32>) {
        (vec![[1.2, 1.7]], vec![10.0], vec![0.5])
    }

    #[test]
    fn three_by_three_by_hand() {
        let (p, d, k) = one_point();
        let m = build(&rect(0, 0, 3, 3), &p, &d, &k).unwrap();
        assert_eq!(m.v, [4, 5, 9]);
        assert_eq!(m.stride, 1);
        assert_eq!(m.stages[1].v2_row, vec![0, 2, 4, 6, 8]);
        assert_eq!(m.stages[0].v2_row, vec![0, 2, 6, 8]);
        // Stage 1 centre (1, 1): diagonals (0,0) (2,0) (0,2) (2,2) = rows 0 1 3 4; no axial at 2g.
        assert_eq!(m.stages[1].nbr[2], [0, 1, 3, 4, 2, 2, 2, 2]);
        assert_eq!(m.stages[1].nbr_valid[2], [1., 1., 1., 1., 0., 0., 0., 0.]);
        // Stage 1 corner (0, 0): diagonal (1,1) = row 2; axial (2,0) and (0,2) = rows 1, 3.
        assert_eq!(m.stages[1].nbr[0], [0, 0, 0, 2, 0, 0, 1, 3]);
        // Stage 0 (0, 0) at 2g: (2,0) (0,2) (2,2) = rows 1 2 3.
        assert_eq!(m.stages[0].nbr[0], [0, 0, 0, 0, 1, 0, 2, 3]);
        // Up: (1,1) averages the four V0 corners; (0,0) is itself.
        assert_eq!(m.stages[1].up[2], [0, 1, 2, 3]);
        assert_eq!(m.stages[1].up_w[2], [0.25; 4]);
        assert_eq!((m.stages[1].up[0], m.stages[1].up_w[0]), ([0; 4], [1.0, 0.0, 0.0, 0.0]));
        // V2 (1, 0): axial parents (0,0) (2,0) (1,1) in V1 = rows 0 1 2.
        assert_eq!(m.stages[2].up[1], [0, 1, 2, 0]);
        let third = 1.0 / 3.0;
        assert_eq!(m.stages[2].up_w[1], [third, third, third, 0.0]);
        // Normalisation: box centre (1.5, 1.5), s = 1.5.
        assert_eq!(m.stages[2].uv[0], [-2.0 / 3.0, -2.0 / 3.0]);
        let [u, v] = m.lidar_uv[0];
        assert!((u + 0.2).abs() < 1e-6 && (v - 0.2 / 1.5).abs() < 1e-6);
        assert_eq!((m.z_ref, m.lidar_depth[0], m.lidar_kde[0]), (10.0, 0.0, 1.0));
        assert_eq!(m.stages[2].knn[4], [0; MDC_KNN]);
        assert_eq!(depths(&m, &[0.5, -1.0]), vec![(0.5, 0.5, 11.0), (1.5, 0.5, 8.0)]);
    }

    #[test]
    fn nesting_counts_and_up_validity_on_a_big_rectangle() {
        let pts: Vec<[f32; 2]> =
            (0..900).map(|i| [100.0 + (i % 30) as f32 * 3.3, 50.0 + (i / 30) as f32 * 2.1]).collect();
        let d: Vec<f32> = (0..900).map(|i| 10.0 + (i % 7) as f32 * 0.1).collect();
        let k: Vec<f32> = (0..900).map(|i| 1.0 + (i % 5) as f32).collect();
        let m = build(&rect(100, 50, 100, 64), &pts, &d, &k).unwrap();
        assert_eq!(m.t, MDC_MAX_LIDAR);
        assert!(m.v[2] <= CAP);
        // On a full nx x ny lattice: V1 keeps the even (i + j), V0 the even i and j.
        let (nx, ny) = (100u32.div_ceil(m.stride) as usize, 64u32.div_ceil(m.stride) as usize);
        assert_eq!(m.v[2], nx * ny);
        assert_eq!(m.v[1], (nx * ny).div_ceil(2), "{:?}", m.v);
        assert_eq!(m.v[0], nx.div_ceil(2) * ny.div_ceil(2), "{:?}", m.v);
        let set = |k: usize| m.stages[k].v2_row.iter().copied().collect::<HashSet<_>>();
        assert!(set(0).is_subset(&set(1)) && set(1).is_subset(&set(2)));
        for k in 1..3 {
            for (up, w) in m.stages[k].up.iter().zip(&m.stages[k].up_w) {
                assert!(up.iter().all(|&p| p >= 0 && (p as usize) < m.v[k - 1]));
                assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            }
        }
        // A vertex already in the coarser stage maps to itself.
        for (row1, &v2) in m.stages[1].v2_row.iter().enumerate() {
            assert_eq!(m.stages[2].up[v2 as usize][0], row1 as i64);
            assert_eq!(m.stages[2].up_w[v2 as usize][0], 1.0);
        }
        assert!(m.lidar_kde.iter().all(|&k| k > 0.0 && k <= 1.0) && m.lidar_kde.contains(&1.0));
    }

    #[test]
    fn neighbours_are_symmetric_and_knn_ascending() {
        let pts: Vec<[f32; 2]> = (0..40).map(|i| [3.0 + (i * 7 % 20) as f32, 2.0 + (i * 3 % 11) as f32]).collect();
        let m = build(&rect(0, 0, 25, 14), &pts, &[5.0; 40], &[1.0; 40]).unwrap();
        for s in &m.stages {
            for (a, (nbr, ok)) in s.nbr.iter().zip(&s.nbr_valid).enumerate() {
                for (&b, &v) in nbr.iter().zip(ok) {
                    if v == 1.0 {
                        assert!(b as usize != a);
                        let back = s.nbr[b as usize]
                            .iter()
                            .zip(&s.nbr_valid[b as usize])
                            .any(|(&c, &w)| c == a as i64 && w == 1.0);
                        assert!(back, "{a} -> {b} not symmetric");
                    } else {
                        assert_eq!(b, a as i64);
                    }
                }
            }
            for (row, knn) in s.knn.iter().enumerate() {
                let (x, y) = m.pixels[s.v2_row[row] as usize];
                let d: Vec<f32> = knn
                    .iter()
                    .map(|&l| {
                        (pts[l as usize][0] - x as f32 - 0.5).powi(2) + (pts[l as usize][1] - y as f32 - 0.5).powi(2)
                    })
                    .collect();
                assert!(d.windows(2).all(|w| w[0] <= w[1]), "{d:?}");
            }
        }
        // Interior vertices of a full rectangle have all 8 neighbours at stage 2.
        let g = m.stride;
        let interior = m.pixels.iter().position(|&p| p == (2 * g, 2 * g)).unwrap();
        assert_eq!(m.stages[2].nbr_valid[interior], [1.0; 8]);
    }

    #[test]
    fn huge_mask_is_capped() {
        let (p, d, k) = one_point();
        let m = build(&rect(0, 0, 1200, 370), &p, &d, &k).unwrap();
        assert!(m.v[2] <= CAP && m.v[2] > CAP / 2, "{:?}", m.v);
        assert!(m.stride > 1);
        assert!(m.pixels.iter().all(|&(x, y)| x % m.stride == 0 && y % m.stride == 0));
    }

    #[test]
    fn degenerate_inputs() {
        let (p, d, k) = one_point();
        assert!(build(&rect(0, 0, 3, 3), &[], &[], &[]).is_none());
        let empty = Mask { x0: 0, y0: 0, width: 2, height: 2, bits: vec![false; 4] };
        assert!(build(&empty, &p, &d, &k).is_none());
        // Two pixels on an anti-diagonal: both have odd i + j, V1 is empty.
        let diag = Mask { x0: 0, y0: 0, width: 2, height: 2, bits: vec![false, true, true, false] };
        assert!(build(&diag, &p, &d, &k).is_none());
        // (3, 0) has no lattice parent in V1 = {(0, 0)}: nearest fallback, weight 1.
        let gap = Mask { x0: 0, y0: 0, width: 4, height: 1, bits: vec![true, false, false, true] };
        let m = build(&gap, &p, &d, &k).unwrap();
        assert_eq!(m.v, [1, 1, 2]);
        assert_eq!((m.stages[2].up[1], m.stages[2].up_w[1]), ([0; 4], [1.0, 0.0, 0.0, 0.0]));
    }
}

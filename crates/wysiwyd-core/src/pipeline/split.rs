//! Stage "split": the density-adaptive splitting of a frustum into sub-frustum
//! bins (paper, Algorithm 1).
//!
//! As written: a Gaussian KDE `f` over the depths, a score
//! `H * softmax(f^(-1/2))` per point, and, walking the points in depth
//! order, a bin that closes once the scores summed since it opened reach 1
//! (`k <- j` restarts the sum, so a point's surplus is not carried over).
//! Points left after `H` bins have closed stay in bin `H - 1`.
//!
//! Discrepancy kept on purpose: the text says the score is "proportional to
//! the density" so that bins are finer where points are dense, but
//! `f^(-1/2)` is largest where `f` is smallest, so the formula gives
//! *sparse* points the large scores and the narrow bins (an isolated point
//! usually closes a bin on its own, and its surplus is lost, so fewer than
//! `H` bins may be used). We implement the algorithm, not the sentence; the
//! models are trained on whatever this produces, so it stays self-consistent.
//!
//! Cost: the KDE over n points is O(n^2) if summed directly, and a frustum's
//! points crowd into a few metres of depth (a near car: thousands of points
//! within a few bandwidths), so a plain cut-off window stays quadratic. The
//! sum is instead taken per block of sorted depths one bandwidth wide:
//! blocks of one or two points directly, larger ones through a truncated
//! Taylor expansion of `exp(a b)` about the block centre (a 1-D fast Gauss
//! transform): O(n * blocks in the window * TERMS). Pairs beyond `CUTOFF`
//! bandwidths (`exp(-18)`, under 2e-8 of a coincident point each) are
//! skipped. Error against the direct sum is under 1e-5 relative (tested).

use rayon::prelude::*;
use std::f64::consts::PI;

/// Blocks further than this many bandwidths from a point do not contribute.
const CUTOFF: f64 = 6.0;
/// Taylor terms of the per-block expansion (truncation error below 1e-9 of
/// the block's mass for every target within `CUTOFF`).
const TERMS: usize = 14;
/// Blocks with at most this many points are summed directly: one `exp` per
/// point is cheaper than the `TERMS` multiply-adds only for very small blocks.
const DIRECT_MAX: usize = 2;
/// Slack on "the sum reached 1", so sums of equal scores like 3 x 1/3
/// close their bin despite rounding.
const CLOSE_EPS: f64 = 1e-9;

/// Bin and density per point, aligned with the input order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Split {
    /// Sub-frustum bin, `0..bins`, non-decreasing in depth.
    pub bin: Vec<u8>,
    /// Gaussian KDE of the depths at each point, per metre.
    pub kde: Vec<f32>,
}

/// Algorithm 1 over one frustum's depths (metres); `bandwidth` in metres
/// (the contract's `KDE_BANDWIDTH_M`), `bins` = H (`IFST_BINS`, at most 256).
pub fn split(depths: &[f32], bandwidth: f32, bins: usize) -> Split {
    let n = depths.len();
    if n == 0 {
        return Split::default();
    }
    let order = depth_order(depths);
    let sorted: Vec<f64> = order.iter().map(|&i| depths.get(i).copied().unwrap_or(0.0) as f64).collect();
    let dens = kde_sorted(&sorted, bandwidth as f64);

    // Scores, in sorted order: H * softmax(f^-1/2), shifted by the max for stability.
    let g: Vec<f64> = dens.iter().map(|&f| if f > 0.0 { f.powf(-0.5) } else { 0.0 }).collect();
    let gmax = g.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = g.iter().map(|&x| (x - gmax).exp()).collect();
    let total: f64 = e.iter().sum();
    let h_bins = bins as f64;

    let last_bin = bins.clamp(1, 256) - 1;
    let mut bin = vec![0u8; n];
    let mut kde = vec![0f32; n];
    let (mut current, mut acc) = (0usize, 0.0f64);
    for ((&i, &ei), &f) in order.iter().zip(&e).zip(&dens) {
        if let (Some(b), Some(k)) = (bin.get_mut(i), kde.get_mut(i)) {
            *b = current.min(last_bin) as u8;
            *k = f as f32;
        }
        acc += if total > 0.0 { h_bins * ei / total } else { 0.0 };
        if acc >= 1.0 - CLOSE_EPS {
            current += 1;
            acc = 0.0;
        }
    }
    Split { bin, kde }
}

/// Input indices sorted by depth, ties by index (so the result does not
/// depend on the sort algorithm).
fn depth_order(depths: &[f32]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..depths.len()).collect();
    order.sort_unstable_by(|&a, &b| {
        let (da, db) = (depths.get(a).copied().unwrap_or(0.0), depths.get(b).copied().unwrap_or(0.0));
        da.total_cmp(&db).then(a.cmp(&b))
    });
    order
}

/// Targets per parallel job of the KDE: a near car's frustum has thousands
/// of points, a far one a few dozen (which then run in one job).
const KDE_CHUNK: usize = 512;

/// `f(z_i) = 1/(n h) sum_j phi((z_i - z_j)/h)` for ascending `z`. Chunks of
/// targets run in parallel (current rayon pool); each target's sum is the
/// same arithmetic in the same order as a serial pass, so the result does
/// not depend on the chunking.
fn kde_sorted(z: &[f64], h: f64) -> Vec<f64> {
    let n = z.len();
    let h = if h.is_finite() && h > 0.0 { h } else { 1e-6 };
    let blocks = make_blocks(z, h);
    let kernel = Kernel { z, blocks: &blocks, h, norm: 1.0 / (n as f64 * h * (2.0 * PI).sqrt()) };
    let parts: Vec<Vec<f64>> = z.par_chunks(KDE_CHUNK).map(|targets| kernel.at(targets)).collect();
    parts.concat()
}

/// The blocked sum over every source, for ascending targets.
struct Kernel<'a> {
    z: &'a [f64],
    blocks: &'a [Block],
    h: f64,
    norm: f64,
}

impl Kernel<'_> {
    fn at(&self, targets: &[f64]) -> Vec<f64> {
        let (z, blocks, h) = (self.z, self.blocks, self.h);
        let inv_2h2 = 1.0 / (2.0 * h * h);
        // Targets ascend, so the window of blocks only moves forward; it
        // starts where a serial pass over the earlier targets would have it.
        let mut first = targets.first().map_or(0, |&z0| blocks.partition_point(|b| b.z_hi < z0 - CUTOFF * h));
        let mut end = first;
        targets
            .iter()
            .map(|&zi| {
                while blocks.get(first).is_some_and(|b| b.z_hi < zi - CUTOFF * h) {
                    first += 1;
                }
                end = end.max(first);
                while blocks.get(end).is_some_and(|b| b.z_lo <= zi + CUTOFF * h) {
                    end += 1;
                }
                let mut s = 0.0;
                for b in blocks.get(first..end).unwrap_or(&[]) {
                    s += match &b.moments {
                        None => z
                            .get(b.lo..b.hi)
                            .unwrap_or(&[])
                            .iter()
                            .map(|&zj| (-(zi - zj) * (zi - zj) * inv_2h2).exp())
                            .sum(),
                        Some(m) => {
                            let a = (zi - b.centre) / h;
                            // Horner over sum_k m_k a^k.
                            let poly = m.iter().rev().fold(0.0, |acc, &mk| acc * a + mk);
                            (-0.5 * a * a).exp() * poly
                        }
                    };
                }
                s * self.norm
            })
            .collect()
    }
}

struct Block {
    lo: usize,
    hi: usize,
    z_lo: f64,
    z_hi: f64,
    centre: f64,
    /// `m_k = sum_j exp(-b_j^2 / 2) b_j^k / k!`, `b_j = (z_j - centre) / h`;
    /// then `sum_j exp(-(a - b_j)^2 / 2) = exp(-a^2 / 2) sum_k m_k a^k`.
    moments: Option<[f64; TERMS]>,
}

/// Consecutive runs of sorted depths at most one bandwidth wide, so
/// `|b_j| <= 1/2` and the series converges fast for every target in range.
fn make_blocks(z: &[f64], h: f64) -> Vec<Block> {
    let mut blocks = Vec::new();
    let mut lo = 0;
    while let Some(&z_lo) = z.get(lo) {
        let mut hi = lo + 1;
        while z.get(hi).is_some_and(|&zj| zj - z_lo <= h) {
            hi += 1;
        }
        let members = z.get(lo..hi).unwrap_or(&[]);
        let z_hi = members.last().copied().unwrap_or(z_lo);
        let centre = 0.5 * (z_lo + z_hi);
        let moments = (members.len() > DIRECT_MAX).then(|| {
            let mut m = [0.0; TERMS];
            for &zj in members {
                let b = (zj - centre) / h;
                let mut term = (-0.5 * b * b).exp();
                for (k, mk) in m.iter_mut().enumerate() {
                    *mk += term;
                    term *= b / (k + 1) as f64;
                }
            }
            m
        });
        blocks.push(Block { lo, hi, z_lo, z_hi, centre, moments });
        lo = hi;
    }
    blocks
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const H: f32 = 0.3;
    const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

    fn brute_kde(z: &[f32], h: f64) -> Vec<f64> {
        let n = z.len() as f64;
        z.iter()
            .map(|&a| {
                let s: f64 = z.iter().map(|&b| (-((a - b) as f64).powi(2) / (2.0 * h * h)).exp()).sum();
                s * INV_SQRT_2PI / (n * h)
            })
            .collect()
    }

    #[test]
    fn chunked_kde_is_the_serial_kde_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut z: Vec<f64> = (0..KDE_CHUNK * 5 + 17).map(|_| 5.0 + rng.random::<f64>() * 4.0).collect();
        z.extend((0..300).map(|i| 30.0 + i as f64 * 0.5));
        z.sort_by(f64::total_cmp);
        let h = H as f64;
        let blocks = make_blocks(&z, h);
        let kernel = Kernel { z: &z, blocks: &blocks, h, norm: 1.0 / (z.len() as f64 * h * (2.0 * PI).sqrt()) };
        let serial = kernel.at(&z);
        assert_eq!(kde_sorted(&z, h), serial);
    }

    #[test]
    fn empty_and_single() {
        assert_eq!(split(&[], H, 8), Split::default());
        let s = split(&[12.0], H, 8);
        assert_eq!(s.bin, vec![0]);
        // 1 / (h sqrt(2 pi)) = 1.329808
        assert!((s.kde[0] - 1.329_808).abs() < 1e-5, "{}", s.kde[0]);
    }

    #[test]
    fn three_points_by_hand() {
        // Two coincident points and one 10 m away (negligible kernel between).
        // f(0) = 2 phi(0) / (3 h) = 0.886538, f(10) = phi(0) / (3 h) = 0.443269.
        // g = f^-1/2 = 1.062065, 1.501987; softmax scores x 8:
        // e^g = 2.892338, 4.490604; sum 10.275281 -> 2.251881, 2.251881, 3.496238.
        // Each score >= 1 closes its own bin: bins 0, 1, 2.
        let s = split(&[10.0, 0.0, 0.0], H, 8);
        assert!((s.kde[1] - 0.886_538).abs() < 1e-5 && (s.kde[2] - 0.886_538).abs() < 1e-5);
        assert!((s.kde[0] - 0.443_269).abs() < 1e-5);
        assert_eq!(s.bin, vec![2, 0, 1]);
    }

    #[test]
    fn four_points_sharing_bins() {
        // Four coincident points, H = 2: scores 0.5 each, bins close after
        // the 2nd and the 4th point -> 0, 0, 1, 1.
        assert_eq!(split(&[5.0; 4], H, 2).bin, vec![0, 0, 1, 1]);
        // Six coincident points, H = 2: scores 1/3 each (sums of thirds round
        // to just under 1) -> 0, 0, 0, 1, 1, 1.
        assert_eq!(split(&[5.0; 6], H, 2).bin, vec![0, 0, 0, 1, 1, 1]);
        // Five points, H = 8: scores 1.6 each, so every point closes its own
        // bin: 0..4, and bins 5..7 stay unused.
        assert_eq!(split(&[5.0; 5], H, 8).bin, vec![0, 1, 2, 3, 4]);
        // Ten points, H = 8: score 0.8 each: 0,0,1,1,2,2,3,3,4,4 (sum 1.6 closes).
        assert_eq!(split(&[5.0; 10], H, 8).bin, vec![0, 0, 1, 1, 2, 2, 3, 3, 4, 4]);
    }

    #[test]
    fn all_bins_used_on_a_dense_object_and_bins_monotonic() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let depths: Vec<f32> = (0..300).map(|_| rng.random_range(10.0..12.0)).collect();
        let s = split(&depths, H, 8);
        let mut idx: Vec<usize> = (0..depths.len()).collect();
        idx.sort_by(|&a, &b| depths[a].total_cmp(&depths[b]));
        let sorted_bins: Vec<u8> = idx.iter().map(|&i| s.bin[i]).collect();
        assert!(sorted_bins.windows(2).all(|w| w[0] <= w[1]));
        for b in 0..8u8 {
            assert!(s.bin.contains(&b), "bin {b} unused: {sorted_bins:?}");
        }
        // n = H coincident points: one point per bin.
        assert_eq!(split(&[7.0; 8], H, 8).bin, vec![0, 1, 2, 3, 4, 5, 6, 7]);
    }

    #[test]
    fn isolated_point_gets_a_large_score() {
        // The documented discrepancy. One point at 2 m, twenty at 10 m:
        // scores 4.179 for the outlier, 0.191 for each cluster point (by hand,
        // as in `three_points_by_hand`). The outlier closes bin 0 alone and
        // wastes 3.18 of its score; the cluster closes a bin every 6 points.
        let mut depths = vec![2.0f32];
        depths.extend([10.0f32; 20]);
        let s = split(&depths, H, 8);
        let mut want = vec![0u8];
        want.extend([1u8; 6].iter().chain(&[2; 6]).chain(&[3; 6]).chain(&[4; 2]));
        assert_eq!(s.bin, want);
    }

    #[test]
    fn fast_kde_matches_the_direct_sum() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // A dense car surface, a sparse background and some duplicates.
        let mut depths: Vec<f32> = (0..3000).map(|_| rng.random_range(8.0..11.0)).collect();
        depths.extend((0..200).map(|_| rng.random_range(11.0..60.0f32)));
        depths.extend([9.0; 40]);
        let s = split(&depths, H, 8);
        let want = brute_kde(&depths, H as f64);
        for (got, want) in s.kde.iter().zip(&want) {
            assert!(((*got as f64) - want).abs() <= 1e-5 * want, "{got} vs {want}");
        }
    }

    #[test]
    fn bins_clamped_to_h_minus_one() {
        // 3 bins, 3 points, scores 1 each: bins 0,1,2, none beyond.
        assert_eq!(split(&[1.0; 3], H, 3).bin, vec![0, 1, 2]);
        assert!(split(&[1.0, 2.0, 3.0, 4.0, 5.0], H, 1).bin.iter().all(|&b| b == 0));
    }
}

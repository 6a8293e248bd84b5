//! Exact k-nearest-neighbour queries for the per-instance point sets
//! (IFST: <= 2048 points in 3D; MDCNet: <= 512 lidar pixels in 2D; the
//! baselines: a frustum's pixels). A brute-force scan would be O(n^2) per
//! instance (4M distances for a full IFST item), a uniform grid degrades on
//! the surface-like, depth-stretched frustums, so this is a small static
//! kd-tree: median splits on the widest axis, leaves of up to 16 points,
//! pruning by the distance to each node's bounding box.
//!
//! Results are exact and deterministic: ascending squared distance, ties
//! broken by the lower original index, so Rust and any re-implementation
//! agree on the neighbour lists the models are fed.
//!
//! Cost (measured on the project's 2-core VM): a 16-NN query among 2048
//! frustum points takes about 1.5 us, ~90 distance evaluations and ~35
//! result updates; the updates' unpredictable branches dominate, which is
//! why they are a branch-free merge on packed `(distance, index)` keys.
//! Sharing the search between the points of a leaf was tried and was slower
//! (its candidate sets are several times larger than the answers).
//!
//! Also measured and not kept (2026-12-21, the reference frame's 13 IFST
//! items, 3,438 16-NN queries, one thread): this tree 2.4-2.8 ms; kiddo
//! 5.3's `ImmutableKdTree::nearest_n` (bucket 32) 5.3-6.9 ms with the same
//! lists; seeding each query with the previous query's answer (a tight
//! bound from the start) 2.8-3.7 ms, since the near-first descent already
//! finds that bound in its first leaf and the seeds cost 16 more inserts;
//! keys as `f64` so the insert vectorises on the x86-64 baseline (it did:
//! 8 `minpd` + 8 `maxpd`), no faster. A query visits 14 nodes, 4.6 leaves
//! and makes 29.5 inserts on average.
//!
//! Kept (2026-12-25): the first leaf's points, which all go in, are sorted
//! at once by a branch-free sorting network instead of inserted one by one. The
//! criterion stages bench on one rayon thread (`RAYON_NUM_THREADS=1 cargo
//! bench -p wysiwyd-bench --bench stages`, two alternations): split 13-20 %
//! and mesh 5-10 % faster with a bitonic network (80 compare-exchanges),
//! mesh another 4.4 % with Green's 60 (split the same); the lists are the
//! same (the eval is identical). Also sorting the second leaf while the
//! list is not yet full (a leaf holds 8-16 points) and merging it in with a
//! bitonic merge (48 compare-exchanges) was tried: split -0.8 / -8.2 %,
//! mesh -4.0 / +2.0 % in two alternations, not clearly worth the code.

const LEAF: usize = 16;

#[derive(Clone, Copy, Debug)]
struct Node<const D: usize> {
    start: u32,
    end: u32,
    /// Children, `None` for a leaf.
    children: Option<(u32, u32)>,
    /// Bounding box of the node's points: pruning by the distance to it,
    /// not just to the splitting plane, keeps the sparse background points
    /// of a frustum (whose neighbours are metres away) from visiting the
    /// whole dense object.
    lo: [f32; D],
    hi: [f32; D],
}

/// A kd-tree over `D`-dimensional points, indexed by their input position.
#[derive(Clone, Debug)]
pub struct KdTree<const D: usize> {
    /// Point coordinates in tree order (leaves are contiguous ranges), one
    /// array per axis so that a leaf's distances vectorise.
    axes: [Vec<f32>; D],
    /// Input index of each tree slot.
    ids: Vec<u32>,
    nodes: Vec<Node<D>>,
}

#[cfg(test)]
fn dist2<const D: usize>(a: &[f32; D], b: &[f32; D]) -> f32 {
    let mut s = 0.0;
    for k in 0..D {
        let d = a[k] - b[k];
        s += d * d;
    }
    s
}

/// Squared distance from `q` to a box (0 inside).
fn box_dist2<const D: usize>(q: &[f32; D], lo: &[f32; D], hi: &[f32; D]) -> f32 {
    let mut s = 0.0;
    for k in 0..D {
        let d = (lo[k] - q[k]).max(q[k] - hi[k]).max(0.0);
        s += d * d;
    }
    s
}

impl<const D: usize> KdTree<D> {
    pub fn new(points: &[[f32; D]]) -> Self {
        let mut ids: Vec<u32> = (0..points.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF + 1);
        if !points.is_empty() {
            build(points, &mut ids, 0, &mut nodes);
        }
        let axes = std::array::from_fn(|a| ids.iter().map(|&i| points.get(i as usize).map_or(0.0, |p| p[a])).collect());
        KdTree { axes, ids, nodes }
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// The `K` nearest points to `q` as `(squared distance, index)`,
    /// ascending; fewer when the tree holds fewer. `out` is cleared and reused.
    pub fn nearest_k<const K: usize>(&self, q: &[f32; D], out: &mut Vec<(f32, u32)>) {
        out.clear();
        if K == 0 || self.nodes.is_empty() {
            return;
        }
        let mut best = [EMPTY; K];
        self.search(0, q, &mut best);
        out.extend(best.iter().take_while(|&&k| k != EMPTY).map(|&k| (f32::from_bits((k >> 32) as u32), k as u32)));
    }

    /// Index of the nearest point, `None` for an empty tree.
    pub fn nearest(&self, q: &[f32; D]) -> Option<u32> {
        let mut best = [EMPTY; 1];
        if !self.nodes.is_empty() {
            self.search(0, q, &mut best);
        }
        (best[0] != EMPTY).then_some(best[0] as u32)
    }

    fn search<const K: usize>(&self, node: u32, q: &[f32; D], best: &mut [u64; K]) {
        let Some(n) = self.nodes.get(node as usize) else { return };
        let Some((left, right)) = n.children else {
            let (start, end) = (n.start as usize, n.end as usize);
            let ids = self.ids.get(start..end).unwrap_or(&[]);
            let mut d = [0.0f32; LEAF];
            for (a, axis) in self.axes.iter().enumerate() {
                for (dj, &c) in d.iter_mut().zip(axis.get(start..end).unwrap_or(&[])) {
                    let t = c - q[a];
                    *dj += t * t;
                }
            }
            if K >= SORTED_FILL_MIN && best.first() == Some(&EMPTY) {
                // The first leaf of a query: every one of its points goes in,
                // so sort them at once instead of inserting them one by one.
                let mut keys = [EMPTY; LEAF];
                for (k, (&dj, &id)) in keys.iter_mut().zip(d.iter().zip(ids)) {
                    *k = pack(dj, id);
                }
                sort_leaf(&mut keys);
                for (b, k) in best.iter_mut().zip(keys) {
                    *b = k;
                }
                return;
            }
            for (&dj, &id) in d.iter().zip(ids) {
                let cand = pack(dj, id);
                if best.last().is_some_and(|&worst| cand < worst) {
                    insert(best, cand);
                }
            }
            return;
        };
        let dist = |c: u32| self.nodes.get(c as usize).map_or(f32::INFINITY, |c| box_dist2(q, &c.lo, &c.hi));
        let (dl, dr) = (dist(left), dist(right));
        let ((near, dn), (far, df)) = if dl <= dr { ((left, dl), (right, dr)) } else { ((right, dr), (left, dl)) };
        // `<=` keeps equal-distance candidates, which the index tie-break may prefer.
        let bound = |best: &[u64; K]| {
            best.last()
                .map_or(f32::INFINITY, |&w| if w == EMPTY { f32::INFINITY } else { f32::from_bits((w >> 32) as u32) })
        };
        if dn <= bound(best) {
            self.search(near, q, best);
        }
        if df <= bound(best) {
            self.search(far, q, best);
        }
    }
}

/// An unfilled result slot; above every packed key.
const EMPTY: u64 = u64::MAX;

/// From this many neighbours on, a query's first leaf is sorted into the
/// results in one go ([`sort_leaf`]: 60 compare-exchanges for 16 keys)
/// rather than inserted key by key (up to 16 inserts of `K` steps each, about
/// 40 % of all inserts); below it the inserts are cheap enough.
const SORTED_FILL_MIN: usize = 4;

/// A 16-input sorting network of 60 compare-exchanges in 10 layers (Green's;
/// the test checks it on every 0/1 input, which proves it sorts any input).
/// One layer a line.
#[rustfmt::skip]
const NETWORK_16: [(usize, usize); 60] = [
    (0, 13), (1, 12), (2, 15), (3, 14), (4, 8), (5, 6), (7, 11), (9, 10),
    (0, 5), (1, 7), (2, 9), (3, 4), (6, 13), (8, 14), (10, 15), (11, 12),
    (0, 1), (2, 3), (4, 5), (6, 8), (7, 9), (10, 11), (12, 13), (14, 15),
    (0, 2), (1, 3), (4, 10), (5, 11), (6, 7), (8, 9), (12, 14), (13, 15),
    (1, 2), (3, 12), (4, 6), (5, 7), (8, 10), (9, 11), (13, 14),
    (1, 4), (2, 6), (5, 8), (7, 10), (9, 13), (11, 14),
    (2, 4), (3, 6), (9, 12), (11, 13),
    (3, 5), (6, 8), (7, 9), (10, 12),
    (3, 4), (5, 6), (7, 8), (9, 10), (11, 12),
    (6, 7), (8, 9),
];

const _: () = assert!(LEAF == 16, "NETWORK_16 sorts leaves of 16");

/// Sorts a leaf's keys ascending with [`NETWORK_16`]: which slots are
/// compared depends only on the network, so there is no data-dependent branch.
fn sort_leaf(a: &mut [u64; LEAF]) {
    for &(i, j) in &NETWORK_16 {
        if let (Some(&x), Some(&y)) = (a.get(i), a.get(j)) {
            if let Some(slot) = a.get_mut(i) {
                *slot = x.min(y);
            }
            if let Some(slot) = a.get_mut(j) {
                *slot = x.max(y);
            }
        }
    }
}

/// `(d2, id)` as one integer whose order is the result order: for `d2 >= 0`
/// the IEEE bits sort like the values (NaN after infinity).
fn pack(d2: f32, id: u32) -> u64 {
    ((d2.to_bits() as u64) << 32) | id as u64
}

/// Inserts `c` into the sorted `best`, dropping the last: `b[0] = min(a[0], c)`,
/// `b[j] = max(a[j-1], min(a[j], c))`. Branch-free, so the unpredictable
/// insert position costs no mispredictions (it was half the query time).
fn insert<const K: usize>(best: &mut [u64; K], c: u64) {
    let mut prev = EMPTY;
    for (j, slot) in best.iter_mut().enumerate() {
        let a = *slot;
        *slot = if j == 0 { a.min(c) } else { prev.max(a.min(c)) };
        prev = a;
    }
}

fn build<const D: usize>(points: &[[f32; D]], ids: &mut [u32], offset: usize, nodes: &mut Vec<Node<D>>) -> u32 {
    let me = nodes.len();
    let coord = |i: u32, a: usize| points.get(i as usize).map_or(0.0, |p| p[a]);
    let (mut lo, mut hi) = ([f32::INFINITY; D], [f32::NEG_INFINITY; D]);
    for &i in ids.iter() {
        if let Some(p) = points.get(i as usize) {
            for a in 0..D {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
    }
    let (start, end) = (offset as u32, (offset + ids.len()) as u32);
    nodes.push(Node { start, end, children: None, lo, hi });
    if ids.len() <= LEAF {
        return me as u32;
    }
    let axis = (0..D).fold(0, |best, a| if hi[a] - lo[a] > hi[best] - lo[best] { a } else { best });
    let mid = ids.len() / 2;
    ids.select_nth_unstable_by(mid, |&a, &b| coord(a, axis).total_cmp(&coord(b, axis)).then(a.cmp(&b)));
    let (left_ids, right_ids) = ids.split_at_mut(mid);
    let left = build(points, left_ids, offset, nodes);
    let right = build(points, right_ids, offset + mid, nodes);
    if let Some(n) = nodes.get_mut(me) {
        n.children = Some((left, right));
    }
    me as u32
}

/// `K` indices from an ascending neighbour list, cycling through it when it
/// holds fewer than `K` (the contract's "repeated when fewer exist"); all
/// `fallback` when it is empty.
pub fn repeat_to<const K: usize>(found: &[(f32, u32)], fallback: i64) -> [i64; K] {
    let mut out = [fallback; K];
    if !found.is_empty() {
        for (k, slot) in out.iter_mut().enumerate() {
            *slot = found.get(k % found.len()).map_or(fallback, |r| r.1 as i64);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn key_cmp(a: (f32, u32), b: (f32, u32)) -> std::cmp::Ordering {
        a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
    }

    fn brute<const D: usize>(pts: &[[f32; D]], q: &[f32; D], k: usize) -> Vec<(f32, u32)> {
        let mut all: Vec<(f32, u32)> = pts.iter().enumerate().map(|(i, p)| (dist2(p, q), i as u32)).collect();
        all.sort_by(|a, b| key_cmp(*a, *b));
        all.truncate(k);
        all
    }

    #[test]
    fn matches_brute_force_in_3d_and_2d() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // Points on a few planes with duplicates, like a frustum.
        let pts: Vec<[f32; 3]> = (0..700)
            .map(|i| {
                let z = [10.0, 10.5, 25.0][i % 3];
                [rng.random_range(-2.0..2.0f32), (rng.random_range(0..20) as f32) * 0.1, z]
            })
            .collect();
        let tree = KdTree::new(&pts);
        let mut out = Vec::new();
        for q in pts.iter().take(100) {
            tree.nearest_k::<16>(q, &mut out);
            assert_eq!(out, brute(&pts, q, 16));
        }
        let px: Vec<[f32; 2]> = (0..300).map(|i| [(i % 17) as f32, (i / 17) as f32]).collect();
        let tree = KdTree::new(&px);
        for q in [[3.5f32, 2.5], [0.0, 0.0], [100.0, -4.0]] {
            tree.nearest_k::<16>(&q, &mut out);
            assert_eq!(out, brute(&px, &q, 16));
        }
    }

    #[test]
    fn the_network_sorts() {
        // The 0-1 principle: a network that sorts every 0/1 input sorts every input.
        for bits in 0u32..1 << LEAF {
            let mut a: [u64; LEAF] = std::array::from_fn(|i| u64::from(bits >> i & 1));
            sort_leaf(&mut a);
            assert!(a.windows(2).all(|w| w[0] <= w[1]), "{bits:016b}");
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let mut a: [u64; LEAF] = std::array::from_fn(|_| rng.random_range(0..40u64));
            if rng.random_range(0..4) == 0 {
                a[rng.random_range(0..LEAF)] = EMPTY;
            }
            let mut want = a;
            want.sort_unstable();
            sort_leaf(&mut a);
            assert_eq!(a, want);
        }
    }

    #[test]
    fn few_neighbours_and_small_leaves_match_brute_force() {
        // K below and above the sorted fill's threshold, and sets smaller than a leaf.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let pts: Vec<[f32; 2]> =
            (0..90).map(|_| [rng.random_range(0..12) as f32, rng.random_range(0..12) as f32]).collect();
        let mut out = Vec::new();
        for n in [1, 5, 16, 17, 90] {
            let tree = KdTree::new(&pts[..n]);
            for q in pts.iter().take(30) {
                tree.nearest_k::<2>(q, &mut out);
                assert_eq!(out, brute(&pts[..n], q, 2), "n {n}");
                tree.nearest_k::<4>(q, &mut out);
                assert_eq!(out, brute(&pts[..n], q, 4), "n {n}");
                tree.nearest_k::<16>(q, &mut out);
                assert_eq!(out, brute(&pts[..n], q, 16), "n {n}");
            }
        }
    }

    #[test]
    fn small_and_empty_sets() {
        let tree = KdTree::<2>::new(&[]);
        assert!(tree.is_empty() && tree.nearest(&[0.0, 0.0]).is_none());
        let tree = KdTree::new(&[[0.0f32, 0.0], [3.0, 4.0]]);
        let mut out = Vec::new();
        tree.nearest_k::<16>(&[0.0, 0.0], &mut out);
        assert_eq!(out, vec![(0.0, 0), (25.0, 1)]);
        assert_eq!(repeat_to::<5>(&out, 9), [0, 1, 0, 1, 0]);
        assert_eq!(repeat_to::<3>(&[], 9), [9, 9, 9]);
    }

    #[test]
    fn ties_prefer_lower_index() {
        let pts = vec![[1.0f32, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]];
        let tree = KdTree::new(&pts);
        let mut out = Vec::new();
        tree.nearest_k::<2>(&[0.0, 0.0], &mut out);
        assert_eq!(out, vec![(1.0, 0), (1.0, 1)]);
        assert_eq!(tree.nearest(&[0.0, 0.1]), Some(2));
    }
}

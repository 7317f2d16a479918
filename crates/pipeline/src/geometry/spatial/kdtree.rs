//! A static 3D KD-tree for nearest-neighbour, k-nearest and radius queries.
//!
//! Built once over a point slice (median splits on the widest axis, leaves of up to
//! [`LEAF`] points, the points copied in tree order for cache locality); queries return
//! indices into the original slice. Build is parallel (rayon::join on large partitions)
//! and deterministic.

use crate::geometry::Vec3;

/// Most points in a leaf.
pub const LEAF: usize = 12;

#[derive(Clone, Copy, Debug)]
struct Node {
    /// Inner: split value; leaf: unused.
    split: f32,
    /// Inner: 0..3 split axis; leaf: 3.
    axis: u8,
    /// Leaf: range into `pts`; inner: children node indices.
    a: u32,
    b: u32,
}

/// The bounding box of a node's points.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    lo: Vec3,
    hi: Vec3,
}

impl Bounds {
    /// Squared distance from `q` to the box (0 inside).
    #[inline]
    fn d2(&self, q: Vec3) -> f32 {
        let d = (self.lo - q).max(q - self.hi).max(Vec3::ZERO);
        d.length_squared()
    }
}

/// The tree.
#[derive(Clone, Debug)]
pub struct KdTree {
    nodes: Vec<Node>,
    /// Each node's bounding box (of its points, tighter than its cell: a query beside a
    /// surface does not visit every leaf whose cell reaches out from the surface).
    boxes: Vec<Bounds>,
    pts: Vec<Vec3>,
    idx: Vec<u32>,
}

/// The bounding box of `pts`.
fn bounds(pts: &[(Vec3, u32)]) -> Bounds {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for p in pts {
        lo = lo.min(p.0);
        hi = hi.max(p.0);
    }
    Bounds { lo, hi }
}

/// Nodes of the subtree over `n` points (a leaf at most [`LEAF`] points, else a node and the
/// subtrees of its two halves): the layout is known before the tree is built, so every
/// subtree is written in place.
fn subtree_nodes(n: usize) -> usize {
    subtree_nodes_pair(n).0
}

/// (`subtree_nodes(n)`, `subtree_nodes(n + 1)`) in O(log n): the halves of n and n + 1 are
/// m = n / 2 and m + 1, so each pair follows from the pair of m.
fn subtree_nodes_pair(n: usize) -> (usize, usize) {
    fn direct(n: usize) -> usize {
        if n <= LEAF {
            1
        } else {
            1 + direct(n / 2) + direct(n - n / 2)
        }
    }
    if n <= 4 * LEAF {
        return (direct(n), direct(n + 1));
    }
    let (a, b) = subtree_nodes_pair(n / 2);
    if n % 2 == 0 {
        (1 + 2 * a, 1 + a + b)
    } else {
        (1 + a + b, 1 + 2 * b)
    }
}

/// Build the subtree over `pts` (each point with its original index) into `nodes` and
/// `boxes` (exactly [`subtree_nodes`]`(pts.len())` long; the subtree's root is `nodes[0]`,
/// at position `at` of the whole tree); `offset` is the position of `pts[0]` in the whole
/// tree's point array. Layout: [this, left subtree..., right subtree...], children by
/// absolute index.
fn build_rec(pts: &mut [(Vec3, u32)], offset: usize, at: usize, nodes: &mut [Node], boxes: &mut [Bounds]) {
    let n = pts.len();
    let b = bounds(pts);
    boxes[0] = b;
    if n <= LEAF {
        nodes[0] = Node { split: 0.0, axis: 3, a: offset as u32, b: (offset + n) as u32 };
        return;
    }
    let e = b.hi - b.lo;
    let axis = if e.x >= e.y && e.x >= e.z {
        0
    } else if e.y >= e.z {
        1
    } else {
        2
    };
    let mid = n / 2;
    // Ties on the split coordinate by original index, so the tree is deterministic.
    // One comparator per axis (indexing a Vec3 by a run-time axis branches on every compare).
    match axis {
        0 => pts.select_nth_unstable_by(mid, |a, b| a.0.x.total_cmp(&b.0.x).then(a.1.cmp(&b.1))),
        1 => pts.select_nth_unstable_by(mid, |a, b| a.0.y.total_cmp(&b.0.y).then(a.1.cmp(&b.1))),
        _ => pts.select_nth_unstable_by(mid, |a, b| a.0.z.total_cmp(&b.0.z).then(a.1.cmp(&b.1))),
    };
    let split = pts[mid].0[axis];
    let n_left = subtree_nodes(mid);
    nodes[0] = Node { split, axis: axis as u8, a: (at + 1) as u32, b: (at + 1 + n_left) as u32 };
    let (lp, rp) = pts.split_at_mut(mid);
    let (ln, rn) = nodes[1..].split_at_mut(n_left);
    let (lb, rb) = boxes[1..].split_at_mut(n_left);
    if n > 50_000 {
        rayon::join(|| build_rec(lp, offset, at + 1, ln, lb), || build_rec(rp, offset + mid, at + 1 + n_left, rn, rb));
    } else {
        build_rec(lp, offset, at + 1, ln, lb);
        build_rec(rp, offset + mid, at + 1 + n_left, rn, rb);
    }
}

impl KdTree {
    /// Build over `points` (indices in queries refer to this slice).
    pub fn build(points: &[Vec3]) -> KdTree {
        Self::build_pairs(points.iter().enumerate().map(|(i, &p)| (p, i as u32)).collect())
    }

    /// Build over the points `points[subset[k]]`: the tree [`KdTree::build`] makes of them
    /// gathered into a slice (indices in queries are positions `k` in `subset`), without
    /// gathering them.
    pub fn build_subset(points: &[Vec3], subset: &[u32]) -> KdTree {
        Self::build_pairs(subset.iter().enumerate().map(|(k, &i)| (points[i as usize], k as u32)).collect())
    }

    fn build_pairs(mut both: Vec<(Vec3, u32)>) -> KdTree {
        let empty = Bounds { lo: Vec3::splat(f32::INFINITY), hi: Vec3::splat(f32::NEG_INFINITY) };
        let (nodes, boxes) = if both.is_empty() {
            (vec![Node { split: 0.0, axis: 3, a: 0, b: 0 }], vec![empty])
        } else {
            let m = subtree_nodes(both.len());
            let mut nodes = vec![Node { split: 0.0, axis: 3, a: 0, b: 0 }; m];
            let mut boxes = vec![empty; m];
            build_rec(&mut both, 0, 0, &mut nodes, &mut boxes);
            (nodes, boxes)
        };
        let (pts, idx) = both.into_iter().unzip();
        KdTree { nodes, boxes, pts, idx }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.pts.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.pts.is_empty()
    }

    /// The `k` nearest points to `q` as (squared distance, index), nearest first.
    /// `out` is cleared and reused.
    pub fn knn(&self, q: Vec3, k: usize, out: &mut Vec<(f32, u32)>) {
        self.knn_within(q, k, f32::INFINITY, out)
    }

    /// The `k` nearest points to `q` within squared distance `max_d2`, nearest first. Much
    /// faster than [`KdTree::knn`] for queries far from every point.
    pub fn knn_within(&self, q: Vec3, k: usize, max_d2: f32, out: &mut Vec<(f32, u32)>) {
        self.knn_filtered(q, k, max_d2, |_| true, out)
    }

    /// [`KdTree::knn_within`] over only the points whose index passes `keep`: the same
    /// answer as a tree built over those points, without building one (a query near many
    /// rejected points visits more leaves).
    pub fn knn_filtered(&self, q: Vec3, k: usize, max_d2: f32, keep: impl Fn(u32) -> bool, out: &mut Vec<(f32, u32)>) {
        out.clear();
        if k == 0 || self.pts.is_empty() {
            return;
        }
        let mut worst = max_d2;
        // Lower bound of a node's distances: the distance to its points' bounding box.
        // Children are visited nearer side of the split first (the order, and with it how
        // ties go, does not depend on the cap).
        let mut stack: [(u32, f32); 64] = [(0, 0.0); 64];
        stack[0] = (0, self.boxes[0].d2(q));
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let (ni, d2min) = stack[sp];
            if d2min > worst {
                continue;
            }
            let nd = &self.nodes[ni as usize];
            if nd.axis == 3 {
                for i in nd.a as usize..nd.b as usize {
                    let d2 = (self.pts[i] - q).length_squared();
                    if ((out.len() < k && d2 <= max_d2) || d2 < worst) && keep(self.idx[i]) {
                        let pos = out.partition_point(|e| e.0 <= d2);
                        out.insert(pos, (d2, self.idx[i]));
                        if out.len() > k {
                            out.pop();
                        }
                        if out.len() == k {
                            worst = out[k - 1].0;
                        }
                    }
                }
                continue;
            }
            let diff = q[nd.axis as usize] - nd.split;
            let (near, far) = if diff < 0.0 { (nd.a, nd.b) } else { (nd.b, nd.a) };
            let fd = self.boxes[far as usize].d2(q);
            if fd <= worst && sp < 63 {
                stack[sp] = (far, fd);
                sp += 1;
            }
            let nd2 = self.boxes[near as usize].d2(q);
            if nd2 <= worst {
                stack[sp] = (near, nd2);
                sp += 1;
            }
        }
    }

    /// [`KdTree::knn_filtered`] with the cap widened in steps from `first_d2` up to `max_d2`
    /// (radius x4 per step): the same answer, much faster when most queries have their `k`
    /// neighbours close by and some are far from everything (a search starts pruning at
    /// the cap, so a tight first cap keeps it from wandering through distant leaves).
    pub fn knn_expanding(&self, q: Vec3, k: usize, first_d2: f32, max_d2: f32, keep: impl Fn(u32) -> bool + Copy, out: &mut Vec<(f32, u32)>) {
        let mut cap = first_d2.min(max_d2);
        loop {
            self.knn_filtered(q, k, cap, keep, out);
            if out.len() >= k || cap >= max_d2 {
                return;
            }
            cap = (cap * 16.0).min(max_d2);
        }
    }

    /// [`KdTree::knn_expanding`] for a sequence of nearby queries: the same answer, mostly in
    /// one tight search per query instead of several. `prev` carries the previous query and
    /// its k-th distance from one call to the next (start with `None`). By the triangle
    /// inequality the previous query's `k` neighbours all lie within `d_k(prev) + |q - prev|`
    /// of `q`, so a search capped there finds `k` points. The answer does not depend on the
    /// cap: a capped search that finds `k` points has found the `k` nearest (any nearer point
    /// is within the cap too; ties go the same way, the visiting order does not depend on the
    /// cap), and one that finds fewer widens as [`KdTree::knn_expanding`] does. Queries made
    /// in spatial order ([`spatial_order`], [`KdTree::order`]) keep the cap tight.
    #[allow(clippy::too_many_arguments)]
    pub fn knn_chained(
        &self,
        q: Vec3,
        k: usize,
        first_d2: f32,
        max_d2: f32,
        keep: impl Fn(u32) -> bool + Copy,
        prev: &mut Option<(Vec3, f32)>,
        out: &mut Vec<(f32, u32)>,
    ) {
        // A relative margin for rounding: a cap a little above the bound changes nothing.
        const MARGIN: f32 = 1.0 + 1e-4;
        let cap = match *prev {
            Some((p, dk)) => {
                let b = (dk + (q - p).length()) * MARGIN;
                (b * b).min(max_d2)
            }
            None => first_d2.min(max_d2),
        };
        self.knn_filtered(q, k, cap, keep, out);
        if out.len() < k && cap < max_d2 {
            self.knn_expanding(q, k, (cap * 16.0).min(max_d2), max_d2, keep, out);
        }
        *prev = (out.len() >= k && k > 0).then(|| (q, out[k - 1].0.sqrt()));
    }

    /// The original indices of the points in the tree's storage order: a spatial order
    /// (each leaf's points together, neighbouring leaves mostly close in memory).
    pub fn order(&self) -> &[u32] {
        &self.idx
    }

    /// The points at positions `r` of [`KdTree::order`].
    pub fn points_at(&self, r: std::ops::Range<usize>) -> &[Vec3] {
        &self.pts[r]
    }

    /// The tree's points in groups of nearby points: the subtrees of at most `max` points
    /// (the largest such; a smaller tree is one group), each as (its range of positions in
    /// [`KdTree::order`], its points' bounding box `lo`, `hi`).
    pub fn groups(&self, max: usize) -> Vec<(std::ops::Range<usize>, Vec3, Vec3)> {
        let mut out = Vec::new();
        if self.pts.is_empty() {
            return out;
        }
        // A node's range follows from its parent's: build_rec splits n points at n / 2.
        let mut stack = vec![(0u32, 0..self.pts.len())];
        while let Some((ni, r)) = stack.pop() {
            let nd = &self.nodes[ni as usize];
            if nd.axis == 3 || r.len() <= max {
                let b = self.boxes[ni as usize];
                out.push((r, b.lo, b.hi));
                continue;
            }
            let mid = r.start + r.len() / 2;
            stack.push((nd.b, mid..r.end));
            stack.push((nd.a, r.start..mid));
        }
        out
    }

    /// Whether every point in the box `lo`..`hi` widened by `r` on every side passes `pass`,
    /// given its position in [`KdTree::order`] (a per-point array permuted into that order is
    /// read sequentially); stops at the first that does not.
    pub fn all_near_box(&self, lo: Vec3, hi: Vec3, r: f32, pass: impl Fn(usize) -> bool) -> bool {
        let (lo, hi) = (lo - Vec3::splat(r), hi + Vec3::splat(r));
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let ni = stack[sp];
            let b = self.boxes[ni as usize];
            if b.lo.cmpgt(hi).any() || b.hi.cmplt(lo).any() {
                continue;
            }
            let nd = &self.nodes[ni as usize];
            if nd.axis == 3 {
                for i in nd.a as usize..nd.b as usize {
                    let p = self.pts[i];
                    if p.cmpge(lo).all() && p.cmple(hi).all() && !pass(i) {
                        return false;
                    }
                }
                continue;
            }
            // Depth is at most 64 (median splits halve the points).
            stack[sp] = nd.b;
            stack[sp + 1] = nd.a;
            sp += 2;
        }
        true
    }

    /// Indices of all points within `r` of `q` (unordered). `out` is cleared and reused.
    pub fn radius(&self, q: Vec3, r: f32, out: &mut Vec<u32>) {
        out.clear();
        if self.pts.is_empty() {
            return;
        }
        let r2 = r * r;
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let nd = &self.nodes[stack[sp] as usize];
            if nd.axis == 3 {
                for i in nd.a as usize..nd.b as usize {
                    if (self.pts[i] - q).length_squared() <= r2 {
                        out.push(self.idx[i]);
                    }
                }
                continue;
            }
            let diff = q[nd.axis as usize] - nd.split;
            if diff - r <= 0.0 && sp < 64 {
                stack[sp] = nd.a;
                sp += 1;
            }
            if diff + r >= 0.0 && sp < 64 {
                stack[sp] = nd.b;
                sp += 1;
            }
        }
    }

    /// The nearest point to `q`: (distance, index), or None when the tree is empty.
    pub fn nearest(&self, q: Vec3) -> Option<(f32, u32)> {
        let mut out = Vec::with_capacity(1);
        self.knn(q, 1, &mut out);
        out.first().map(|&(d2, i)| (d2.sqrt(), i))
    }
}

/// Sort `idx` (indices into `points`) along a Morton (Z-order) curve over their bounding
/// box, so that a batch of queries made in this order walks the tree's memory coherently.
pub fn spatial_order(points: &[Vec3], idx: &mut [u32]) {
    use rayon::prelude::*;
    if idx.len() < 2 {
        return;
    }
    let (lo, hi) =
        idx.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), &i| (lo.min(points[i as usize]), hi.max(points[i as usize])));
    let scale = ((1u32 << 21) - 1) as f32 / (hi - lo).max_element().max(1e-9);
    // Spread the low 21 bits of v to every third bit.
    fn spread(v: u64) -> u64 {
        let mut x = v & 0x1f_ffff;
        x = (x | x << 32) & 0x1f00000000ffff;
        x = (x | x << 16) & 0x1f0000ff0000ff;
        x = (x | x << 8) & 0x100f00f00f00f00f;
        x = (x | x << 4) & 0x10c30c30c30c30c3;
        (x | x << 2) & 0x1249249249249249
    }
    // Keys computed once, not in every comparison.
    let mut keyed: Vec<(u64, u32)> = idx
        .par_iter()
        .map(|&i| {
            let c = (points[i as usize] - lo) * scale;
            (spread(c.x as u64) | spread(c.y as u64) << 1 | spread(c.z as u64) << 2, i)
        })
        .collect();
    keyed.par_sort_unstable();
    for (d, (_, i)) in idx.iter_mut().zip(keyed) {
        *d = i;
    }
}

/// Median point spacing (nearest-neighbour distance) of `points`, estimated on a
/// deterministic subsample of at most `sample` points.
///
/// For surface-sampled clouds (scans) the spacing scales with 1/sqrt(density), so the
/// spacing of a subsample of m out of n points is multiplied by sqrt(m/n).
pub fn estimate_spacing(points: &[Vec3], sample: usize) -> f32 {
    let n = points.len();
    if n < 2 {
        return 0.0;
    }
    let m = n.min(sample.max(2));
    let stride = n as f64 / m as f64;
    let sub: Vec<Vec3> = (0..m).map(|i| points[((i as f64 * stride) as usize).min(n - 1)]).collect();
    let tree = KdTree::build(&sub);
    let queries = m.min(4000);
    let qstride = m as f64 / queries as f64;
    let mut out = Vec::new();
    let mut d: Vec<f32> = Vec::with_capacity(queries);
    for i in 0..queries {
        let q = sub[((i as f64 * qstride) as usize).min(m - 1)];
        tree.knn(q, 2, &mut out);
        if let Some(&(d2, _)) = out.get(1) {
            if d2 > 0.0 {
                d.push(d2.sqrt());
            }
        }
    }
    if d.is_empty() {
        return 0.0;
    }
    d.sort_by(f32::total_cmp);
    d[d.len() / 2] * ((m as f64 / n as f64).sqrt() as f32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Rng;

    #[test]
    fn the_node_count_known_before_the_build_is_the_count_the_build_makes() {
        fn direct(n: usize) -> usize {
            if n <= LEAF {
                1
            } else {
                1 + direct(n / 2) + direct(n - n / 2)
            }
        }
        for n in (0..3000).chain([65_535, 65_536, 100_001, 1_000_000]) {
            assert_eq!(subtree_nodes(n), direct(n), "n = {n}");
        }
        let mut rng = Rng::new(3);
        let pts: Vec<Vec3> = (0..777).map(|_| Vec3::new(rng.f64() as f32, rng.f64() as f32, rng.f64() as f32)).collect();
        let t = KdTree::build(&pts);
        assert_eq!(t.nodes.len(), subtree_nodes(777));
        // Every inner node's children are inside the tree, its left child right after it.
        for (i, nd) in t.nodes.iter().enumerate().filter(|(_, nd)| nd.axis < 3) {
            assert_eq!(nd.a as usize, i + 1);
            assert!((nd.b as usize) < t.nodes.len() && nd.b > nd.a);
        }
    }

    fn cloud(n: usize, seed: u64) -> Vec<Vec3> {
        let mut r = Rng::new(seed);
        (0..n).map(|_| Vec3::new(r.range(-10.0, 10.0) as f32, r.range(-5.0, 5.0) as f32, r.range(0.0, 2.0) as f32)).collect()
    }

    #[test]
    fn knn_and_radius_match_brute_force() {
        let pts = cloud(5000, 1);
        let tree = KdTree::build(&pts);
        let mut r = Rng::new(2);
        let mut out = Vec::new();
        let mut rad = Vec::new();
        for case in 0..300 {
            let q = Vec3::new(r.range(-11.0, 11.0) as f32, r.range(-6.0, 6.0) as f32, r.range(-1.0, 3.0) as f32);
            let k = 1 + case % 17;
            tree.knn(q, k, &mut out);
            let mut brute: Vec<(f32, u32)> = pts.iter().enumerate().map(|(i, p)| ((*p - q).length_squared(), i as u32)).collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0));
            assert_eq!(out.len(), k, "case {case}");
            for (a, b) in out.iter().zip(&brute) {
                assert!((a.0 - b.0).abs() < 1e-5, "case {case}: knn {a:?} vs brute {b:?}");
            }
            let radius = 0.3 + (case % 5) as f32 * 0.2;
            tree.radius(q, radius, &mut rad);
            let mut want: Vec<u32> = brute.iter().filter(|e| e.0 <= radius * radius).map(|e| e.1).collect();
            rad.sort_unstable();
            want.sort_unstable();
            assert_eq!(rad, want, "case {case}: radius {radius}");
        }
    }

    #[test]
    fn filtered_knn_equals_a_tree_over_the_kept_points() {
        let pts = cloud(4000, 3);
        let tree = KdTree::build(&pts);
        let kept: Vec<u32> = (0..pts.len() as u32).filter(|i| i % 7 == 0 || i % 5 == 1).collect();
        let sub = KdTree::build(&kept.iter().map(|&i| pts[i as usize]).collect::<Vec<_>>());
        let mut r = Rng::new(4);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for case in 0..200 {
            let q = Vec3::new(r.range(-11.0, 11.0) as f32, r.range(-6.0, 6.0) as f32, r.range(-1.0, 3.0) as f32);
            let (k, cap) = (1 + case % 13, if case % 3 == 0 { 0.5f32 } else { f32::INFINITY });
            tree.knn_filtered(q, k, cap, |i| i % 7 == 0 || i % 5 == 1, &mut a);
            sub.knn_within(q, k, cap, &mut b);
            let b: Vec<(f32, u32)> = b.iter().map(|&(d, j)| (d, kept[j as usize])).collect();
            assert_eq!(a, b, "case {case}");
            tree.knn_expanding(q, k, 0.001, cap, |i| i % 7 == 0 || i % 5 == 1, &mut a);
            assert_eq!(a, b, "case {case}, expanding");
        }
    }

    #[test]
    fn spacing_of_a_regular_grid() {
        let mut pts = Vec::new();
        for i in 0..300 {
            for j in 0..300 {
                pts.push(Vec3::new(i as f32 * 0.05, j as f32 * 0.05, 0.0));
            }
        }
        let s = estimate_spacing(&pts, 200_000);
        assert!((s - 0.05).abs() < 0.005, "full-sample spacing {s}");
        let s = estimate_spacing(&pts, 10_000);
        assert!((s - 0.05).abs() < 0.02, "subsampled spacing {s}");
    }

    #[test]
    fn chained_queries_equal_independent_ones_ties_and_empty_regions_included() {
        // A regular grid (many equal distances) with a hole, and random points; queries in
        // spatial order and in random order, some caps so tight that fewer than k are found.
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..40 {
                if !(20..35).contains(&i) {
                    pts.push(Vec3::new(i as f32 * 0.1, j as f32 * 0.1, 0.0));
                }
            }
        }
        pts.extend(cloud(2000, 5));
        let tree = KdTree::build(&pts);
        let mut r = Rng::new(6);
        let mut queries: Vec<Vec3> = (0..1500).map(|_| Vec3::new(r.range(-1.0, 7.0) as f32, r.range(-1.0, 5.0) as f32, r.range(-0.5, 0.5) as f32)).collect();
        queries.extend((0..300).map(|k| Vec3::new(0.05 * (k % 60) as f32, 0.1 * (k / 60) as f32, 0.0)));
        let mut ordered: Vec<u32> = (0..queries.len() as u32).collect();
        spatial_order(&queries, &mut ordered);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for order in [ordered, (0..queries.len() as u32).collect()] {
            for (k, max_d2, keep_every) in [(8, f32::INFINITY, 1u32), (5, 0.3, 1), (12, 4.0, 3)] {
                let keep = |i: u32| i % keep_every == 0;
                let mut prev = None;
                for &qi in &order {
                    let q = queries[qi as usize];
                    tree.knn_chained(q, k, max_d2 / 100.0, max_d2, keep, &mut prev, &mut a);
                    tree.knn_filtered(q, k, max_d2, keep, &mut b);
                    assert_eq!(a, b, "query {qi}, k {k}, cap {max_d2}");
                }
            }
        }
    }

    #[test]
    fn groups_cover_the_points_once_and_the_box_test_sees_every_near_point() {
        let pts = cloud(3000, 8);
        let tree = KdTree::build(&pts);
        let groups = tree.groups(24);
        let mut seen = vec![0u8; pts.len()];
        for (r, lo, hi) in &groups {
            assert!(r.len() <= 24 && !r.is_empty());
            for &i in &tree.order()[r.clone()] {
                seen[i as usize] += 1;
                let p = pts[i as usize];
                assert!(p.cmpge(*lo).all() && p.cmple(*hi).all(), "a group's box holds its points");
            }
        }
        assert!(seen.iter().all(|&s| s == 1), "every point in exactly one group");
        // The box test against brute force: is any point within the widened box odd-indexed?
        let mut r = Rng::new(9);
        for case in 0..200 {
            let c = Vec3::new(r.range(-10.0, 10.0) as f32, r.range(-5.0, 5.0) as f32, r.range(0.0, 2.0) as f32);
            let (lo, hi, w) = (c - Vec3::splat(0.2), c + Vec3::splat(0.3), 0.05 * (case % 7) as f32);
            let brute = pts.iter().enumerate().all(|(i, p)| i % 2 == 0 || !(p.cmpge(lo - Vec3::splat(w)).all() && p.cmple(hi + Vec3::splat(w)).all()));
            assert_eq!(tree.all_near_box(lo, hi, w, |pos| tree.order()[pos] % 2 == 0), brute, "case {case}");
        }
        assert_eq!(KdTree::build(&pts[..5]).groups(24).len(), 1);
    }

    #[test]
    fn empty_and_tiny_trees() {
        let t = KdTree::build(&[]);
        assert!(t.nearest(Vec3::ZERO).is_none());
        let t = KdTree::build(&[Vec3::ONE]);
        assert_eq!(t.nearest(Vec3::ZERO).unwrap().1, 0);
    }
}

//! Visible voxels by 3D DDA traversal (§3.2.1.2, Amanatides & Woo 1987).
//!
//! For a viewpoint u and an occupied voxel v, the path runs from v's centre toward u
//! (Eq. 1) and is walked voxel by voxel until it leaves the grid or reaches u; v is visible
//! when no other occupied voxel lies on it. Occupied voxels closer to v than
//! `skip` voxel lengths are ignored (see `ViewParams::visibility_skip_voxels` for why).
//!
//! Entry points: [`traverse`] (the DDA, in voxel units, for tests and reuse),
//! [`visible_voxels`] (parallel over occupied voxels, first hit stops a path).

use rayon::prelude::*;

use crate::geometry::spatial::voxel::VoxelGrid;
use crate::geometry::Vec3;

/// Walk the cells crossed by the segment `a -> b`, given in voxel units (cell `c` covers
/// `[c, c+1)` on each axis), clipped to the grid `[0, dims)`. `visit(cell, t)` is called
/// for every cell after the first, with `t` in [0, 1] the segment parameter where the
/// segment enters it; returning false stops the walk. Where the segment crosses an edge
/// or corner exactly, the tied axes advance together (no cell that only touches the
/// segment at a point is visited).
pub fn traverse(a: Vec3, b: Vec3, dims: [u32; 3], mut visit: impl FnMut([i64; 3], f32) -> bool) {
    let mut w = Walk::start(a, b, dims);
    loop {
        let t = w.t_max[0].min(w.t_max[1]).min(w.t_max[2]);
        if t >= w.t_end {
            return;
        }
        w.advance_to(t);
        // Accumulated t_max can fall a rounding error short of t_end at the far face.
        if (0..3).any(|i| w.cell[i] < 0 || w.cell[i] >= dims[i] as i64) {
            return;
        }
        if !visit(w.cell, t) {
            return;
        }
    }
}

/// The state of one Amanatides-Woo walk.
struct Walk {
    cell: [i64; 3],
    step: [i64; 3],
    t_max: [f32; 3],
    t_delta: [f32; 3],
    t_end: f32,
}

impl Walk {
    fn start(a: Vec3, b: Vec3, dims: [u32; 3]) -> Walk {
        let d = b - a;
        let mut w = Walk {
            cell: [a.x.floor() as i64, a.y.floor() as i64, a.z.floor() as i64],
            step: [0; 3],
            t_max: [f32::INFINITY; 3],
            t_delta: [f32::INFINITY; 3],
            t_end: 1.0,
        };
        // Leaving the grid box ends the walk; so does reaching b.
        for i in 0..3 {
            if d[i] > 0.0 {
                w.step[i] = 1;
                w.t_delta[i] = 1.0 / d[i];
                w.t_max[i] = ((w.cell[i] + 1) as f32 - a[i]) / d[i];
                w.t_end = w.t_end.min((dims[i] as f32 - a[i]) / d[i]);
            } else if d[i] < 0.0 {
                w.step[i] = -1;
                w.t_delta[i] = -1.0 / d[i];
                w.t_max[i] = (w.cell[i] as f32 - a[i]) / d[i];
                w.t_end = w.t_end.min(-a[i] / d[i]);
            }
        }
        w
    }

    /// The step at parameter `t` (the smallest t_max): the tied axes advance together.
    #[inline(always)]
    fn advance_to(&mut self, t: f32) {
        for i in 0..3 {
            if self.t_max[i] == t {
                self.cell[i] += self.step[i];
                self.t_max[i] += self.t_delta[i];
            }
        }
    }

    /// Every step strictly before parameter `t`, without visiting: each axis's t_max
    /// advances by the same repeated addition as in the walk, so the state afterwards is
    /// exactly the one the walk reaches (which cells lie in between does not matter here).
    #[inline(always)]
    fn skip_before(&mut self, t: f32) {
        for i in 0..3 {
            while self.t_max[i] < t {
                self.cell[i] += self.step[i];
                self.t_max[i] += self.t_delta[i];
            }
        }
    }

    /// The parameter of the step that takes axis `i` out of `[lo, hi]`, by the walk's own
    /// accumulation.
    #[inline(always)]
    fn exit_time(&self, i: usize, lo: i64, hi: i64) -> f32 {
        let k = match self.step[i] {
            1 => hi - self.cell[i],
            -1 => self.cell[i] - lo,
            _ => return f32::INFINITY,
        };
        let mut t = self.t_max[i];
        for _ in 0..k {
            t += self.t_delta[i];
        }
        t
    }
}

/// Side of the square column blocks of [`visible_voxels`]' empty-space skipping.
const BLOCK: i64 = 8;

/// Lowest and highest occupied layer of every BLOCK x BLOCK column block of a grid.
struct ColumnBlocks {
    nbx: i64,
    lo: Vec<i32>,
    hi: Vec<i32>,
}

impl ColumnBlocks {
    fn new(grid: &VoxelGrid) -> ColumnBlocks {
        let nbx = (grid.dims[0] as i64 + BLOCK - 1) / BLOCK;
        let nby = (grid.dims[1] as i64 + BLOCK - 1) / BLOCK;
        let mut lo = vec![i32::MAX; (nbx * nby) as usize];
        let mut hi = vec![-1i32; (nbx * nby) as usize];
        for &k in &grid.keys {
            let c = grid.coords(k);
            let b = (c[0] as i64 / BLOCK + nbx * (c[1] as i64 / BLOCK)) as usize;
            lo[b] = lo[b].min(c[2] as i32);
            hi[b] = hi[b].max(c[2] as i32);
        }
        ColumnBlocks { nbx, lo, hi }
    }
}

/// Whether the walk from `a` toward `u` (voxel units) meets no occupied voxel at or beyond
/// parameter `t_skip`. The DDA of [`traverse`], with one exact shortcut: in a column block
/// whose occupied layers all lie below the walk's layer while it climbs (or above it while it
/// descends, or that is empty), every remaining cell of the block is empty, so the walk
/// jumps to the step that leaves the block ([`Walk::skip_before`]: the same state the
/// step-by-step walk reaches, so the answer is the same). Rays toward cameras above a deck
/// spend most of their steps in such blocks.
fn clear_path(grid: &VoxelGrid, blocks: &ColumnBlocks, a: Vec3, u: Vec3, t_skip: f32) -> bool {
    let dims = grid.dims;
    let mut w = Walk::start(a, u, dims);
    loop {
        let t = w.t_max[0].min(w.t_max[1]).min(w.t_max[2]);
        if t >= w.t_end {
            return true;
        }
        w.advance_to(t);
        if (0..3).any(|i| w.cell[i] < 0 || w.cell[i] >= dims[i] as i64) {
            return true;
        }
        let (bx, by) = (w.cell[0] / BLOCK, w.cell[1] / BLOCK);
        let b = (bx + blocks.nbx * by) as usize;
        let z = w.cell[2] as i32;
        let (lo, hi) = (blocks.lo[b], blocks.hi[b]);
        if hi < 0 || (w.step[2] >= 0 && z > hi) || (w.step[2] <= 0 && z < lo) {
            let tx = w.exit_time(0, bx * BLOCK, bx * BLOCK + BLOCK - 1);
            let ty = w.exit_time(1, by * BLOCK, by * BLOCK + BLOCK - 1);
            let t_exit = tx.min(ty);
            if t_exit >= w.t_end {
                return true;
            }
            w.skip_before(t_exit);
            if (0..3).any(|i| w.cell[i] < 0 || w.cell[i] >= dims[i] as i64) {
                return true;
            }
            continue;
        }
        if t >= t_skip && grid.occupied_key(grid.key([w.cell[0] as u32, w.cell[1] as u32, w.cell[2] as u32])) {
            return false;
        }
    }
}

/// Visibility of every occupied voxel from `viewpoint` (local frame, usually outside the
/// grid): `out[v]` is true when voxel v is visible.
pub fn visible_voxels(grid: &VoxelGrid, viewpoint: Vec3, skip_voxels: f32) -> Vec<bool> {
    let u = (viewpoint - grid.origin) / grid.size;
    let blocks = ColumnBlocks::new(grid);
    (0..grid.len())
        .into_par_iter()
        .with_min_len(512)
        .map(|v| {
            let c = grid.coords(grid.keys[v]);
            let a = Vec3::new(c[0] as f32 + 0.5, c[1] as f32 + 0.5, c[2] as f32 + 0.5);
            let len = (u - a).length().max(1e-6);
            clear_path(grid, &blocks, a, u, skip_voxels / len)
        })
        .collect()
}

/// Indices of the points in the visible voxels, in voxel order (deterministic, not sorted).
pub fn visible_points(grid: &VoxelGrid, visible: &[bool]) -> Vec<u32> {
    visible.iter().enumerate().filter(|(_, &vis)| vis).flat_map(|(v, _)| grid.members(v).iter().copied()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Rng;
    use std::collections::BTreeSet;

    fn cells(a: Vec3, b: Vec3, dims: [u32; 3]) -> Vec<[i64; 3]> {
        let mut v = vec![[a.x.floor() as i64, a.y.floor() as i64, a.z.floor() as i64]];
        traverse(a, b, dims, |c, _| {
            v.push(c);
            true
        });
        v
    }

    /// Does the segment a-b (clipped to [0, t_end]) intersect the closed cell box?
    fn crosses(a: Vec3, b: Vec3, c: [i64; 3], eps: f32) -> bool {
        let d = b - a;
        let (mut t0, mut t1) = (0.0f32, 1.0f32);
        for i in 0..3 {
            let (lo, hi) = (c[i] as f32 - eps, c[i] as f32 + 1.0 + eps);
            if d[i].abs() < 1e-12 {
                if a[i] < lo || a[i] > hi {
                    return false;
                }
                continue;
            }
            let (mut ta, mut tb) = ((lo - a[i]) / d[i], (hi - a[i]) / d[i]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
        t0 <= t1
    }

    #[test]
    fn dda_visits_exactly_the_cells_a_segment_crosses() {
        let dims = [40u32, 30, 20];
        let mut r = Rng::new(11);
        for case in 0..1000 {
            let rnd = |r: &mut Rng| Vec3::new(r.range(0.0, 40.0) as f32, r.range(0.0, 30.0) as f32, r.range(0.0, 20.0) as f32);
            let a = rnd(&mut r);
            let mut b = rnd(&mut r);
            match case % 5 {
                0 => b = Vec3::new(b.x, a.y, a.z),                     // axis-parallel x
                1 => b = Vec3::new(a.x, a.y, b.z),                     // axis-parallel z
                2 => b = a + Vec3::splat(r.range(-15.0, 15.0) as f32), // diagonal (1,1,1)
                3 => b = a + Vec3::new(1.0, -1.0, 0.0) * r.range(-15.0, 15.0) as f32,
                _ => {}
            }
            let b = b.clamp(Vec3::splat(0.001), Vec3::new(39.999, 29.999, 19.999));
            let walked = cells(a, b, dims);
            let set: BTreeSet<[i64; 3]> = walked.iter().copied().collect();
            assert_eq!(set.len(), walked.len(), "case {case}: a cell visited twice");
            // Dense sampling finds no cell the walk missed.
            let n = ((b - a).length() * 400.0) as usize + 2;
            for k in 0..=n {
                let p = a + (b - a) * (k as f32 / n as f32);
                let c = [p.x.floor() as i64, p.y.floor() as i64, p.z.floor() as i64];
                // Samples exactly on a cell boundary belong to either side.
                let on_boundary = (0..3).any(|i| (p[i] - p[i].round()).abs() < 1e-4);
                assert!(set.contains(&c) || on_boundary, "case {case}: {a} -> {b} missed cell {c:?} at sample {k}");
            }
            // Every cell walked is crossed, and consecutive cells are neighbours.
            for w in walked.windows(2) {
                let dist: i64 = (0..3).map(|i| (w[0][i] - w[1][i]).abs()).max().unwrap();
                assert_eq!(dist, 1, "case {case}: jump from {:?} to {:?}", w[0], w[1]);
            }
            for c in &walked {
                assert!(crosses(a, b, *c, 1e-4), "case {case}: {a} -> {b} visits {c:?} it does not cross");
            }
            assert_eq!(*walked.last().unwrap(), [b.x.floor() as i64, b.y.floor() as i64, b.z.floor() as i64], "case {case}: ends in b's cell");
        }
    }

    #[test]
    fn dda_stops_at_the_grid_boundary() {
        let mut last = [0i64; 3];
        traverse(Vec3::new(0.5, 0.5, 0.5), Vec3::new(100.5, 0.5, 0.5), [10, 1, 1], |c, _| {
            assert!(c[0] < 10, "left the grid: {c:?}");
            last = c;
            true
        });
        assert_eq!(last, [9, 0, 0]);
    }

    /// A wall of points at x = 5, a pier behind it at x = 8 and a post in front at x = 2.
    fn wall_scene() -> (Vec<Vec3>, Vec<u8>) {
        let mut pts = Vec::new();
        let mut tag = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                pts.push(Vec3::new(5.0, -3.0 + i as f32 * 0.1, j as f32 * 0.1));
                tag.push(0);
            }
        }
        for j in 0..30 {
            pts.push(Vec3::new(8.0, 0.0, j as f32 * 0.1));
            tag.push(1); // pier, behind the wall
            pts.push(Vec3::new(2.0, 0.0, j as f32 * 0.1));
            tag.push(2); // post, in front
        }
        (pts, tag)
    }

    #[test]
    fn voxels_behind_a_wall_are_hidden_and_in_front_visible() {
        let (pts, tag) = wall_scene();
        let g = VoxelGrid::build(&pts, 0.2);
        let eye = Vec3::new(-20.0, 0.0, 1.5);
        let vis = visible_voxels(&g, eye, 2.0);
        let seen = visible_points(&g, &vis);
        let count = |t: u8| seen.iter().filter(|&&i| tag[i as usize] == t).count();
        assert_eq!(count(1), 0, "pier behind the wall must be hidden");
        assert!(count(2) >= 25, "post in front must be visible, saw {}", count(2));
        assert!(count(0) > 1000, "the wall face is visible, saw {}", count(0));
        // From the other side the pier is visible.
        let vis = visible_voxels(&g, Vec3::new(30.0, 0.0, 1.5), 2.0);
        let seen = visible_points(&g, &vis);
        assert!(seen.iter().filter(|&&i| tag[i as usize] == 1).count() >= 25);
        assert_eq!(seen.iter().filter(|&&i| tag[i as usize] == 2).count(), 0, "post hidden behind the wall");
    }
    #[test]
    fn block_skipping_gives_the_step_by_step_answer() {
        // Scenes with empty space, thin slabs, posts and scattered voxels, seen from
        // viewpoints above, below, level with and inside the grid.
        let mut rng = Rng::new(11);
        for scene in 0..6 {
            let mut pts = Vec::new();
            for _ in 0..3000 {
                pts.push(Vec3::new(rng.range(0.0, 60.0) as f32, rng.range(0.0, 20.0) as f32, 4.0 + rng.range(0.0, 0.6) as f32));
            }
            for _ in 0..(200 * scene) {
                let (x, y) = (rng.range(0.0, 60.0) as f32, rng.range(0.0, 20.0) as f32);
                pts.push(Vec3::new(x, y, rng.range(0.0, 9.0) as f32));
            }
            for post in 0..8 {
                for k in 0..40 {
                    pts.push(Vec3::new(5.0 + 7.0 * post as f32, 10.0, k as f32 * 0.1));
                }
            }
            let g = VoxelGrid::build(&pts, 0.3);
            let eyes = [
                Vec3::new(30.0, -60.0, 25.0),
                Vec3::new(-40.0, 10.0, -15.0),
                Vec3::new(90.0, 25.0, 4.3),
                Vec3::new(30.0, 10.0, 2.0),
                Vec3::new(30.0, 10.0, 60.0),
            ];
            for eye in eyes {
                let fast = visible_voxels(&g, eye, 2.0);
                let u = (eye - g.origin) / g.size;
                for (v, &seen) in fast.iter().enumerate() {
                    let c = g.coords(g.keys[v]);
                    let a = Vec3::new(c[0] as f32 + 0.5, c[1] as f32 + 0.5, c[2] as f32 + 0.5);
                    let t_skip = 2.0 / (u - a).length().max(1e-6);
                    let mut vis = true;
                    traverse(a, u, g.dims, |cell, t| {
                        if t >= t_skip && g.occupied([cell[0], cell[1], cell[2]]) {
                            vis = false;
                        }
                        vis
                    });
                    assert_eq!(seen, vis, "scene {scene}, eye {eye}, voxel {c:?}");
                }
            }
        }
    }
}

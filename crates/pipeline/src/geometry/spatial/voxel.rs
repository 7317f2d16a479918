//! Voxelisation (§3.2.1.1): occupancy bitset over a regular grid and the voxel -> points map.
//!
//! Entry points: [`VoxelGrid::build`], [`crate::views::auto_voxel_size`] (sizes it from the view parameters). Voxel `(ix, iy, iz)` covers
//! `origin + l * [ix, ix+1) x ...` in the cloud's local frame; its linear index is
//! `ix + nx * (iy + ny * iz)`. Occupied voxels are numbered 0..len() in increasing linear
//! index; `members(v)` are the points inside voxel `v`, in increasing point order.

use rayon::prelude::*;

use crate::geometry::{Aabb, Vec3};

/// Most grid cells allowed (the occupancy bitset is cells / 8 bytes: 64 MiB at this size).
pub const MAX_CELLS: u64 = 1 << 29;

/// The voxel grid of one cloud.
#[derive(Clone, Debug)]
pub struct VoxelGrid {
    /// Minimum corner, local frame.
    pub origin: Vec3,
    /// Edge length l, metres.
    pub size: f32,
    /// Cells per axis.
    pub dims: [u32; 3],
    occ: Vec<u64>,
    /// Linear index of every occupied voxel, ascending.
    pub keys: Vec<u64>,
    start: Vec<u32>,
    members: Vec<u32>,
    /// Point coordinates in `members` order: per-voxel work reads memory sequentially
    /// instead of gathering from a cloud in scan order.
    member_points: Vec<Vec3>,
    /// Occupied-voxel number of every point.
    pub point_voxel: Vec<u32>,
}

impl VoxelGrid {
    /// Voxelise `points` with edge length `size`.
    pub fn build(points: &[Vec3], size: f32) -> VoxelGrid {
        let b = Aabb::of_points(points);
        let origin = if b.is_empty() { Vec3::ZERO } else { b.min };
        let ext = b.size();
        let dims = [0, 1, 2].map(|a| ((ext[a] / size).floor() as u32 + 1).max(1));
        let (nx, ny) = (dims[0] as u64, dims[1] as u64);
        let cells = nx * ny * dims[2] as u64;
        let key_of = |p: Vec3| -> u64 {
            let c = ((p - origin) / size).floor();
            let ix = (c.x as u64).min(nx - 1);
            let iy = (c.y as u64).min(ny - 1);
            let iz = (c.z as u64).min(dims[2] as u64 - 1);
            ix + nx * (iy + ny * iz)
        };
        let mut pairs: Vec<(u64, u32)> = points.par_iter().enumerate().map(|(i, &p)| (key_of(p), i as u32)).collect();
        pairs.par_sort_unstable();
        let mut occ = vec![0u64; cells.div_ceil(64) as usize];
        let mut keys = Vec::new();
        let mut start = Vec::new();
        let mut members = Vec::with_capacity(pairs.len());
        let mut point_voxel = vec![0u32; points.len()];
        for (k, i) in pairs {
            if keys.last() != Some(&k) {
                keys.push(k);
                start.push(members.len() as u32);
                occ[(k >> 6) as usize] |= 1 << (k & 63);
            }
            point_voxel[i as usize] = (keys.len() - 1) as u32;
            members.push(i);
        }
        start.push(members.len() as u32);
        let member_points = members.par_iter().map(|&i| points[i as usize]).collect();
        VoxelGrid { origin, size, dims, occ, keys, start, members, member_points, point_voxel }
    }

    /// Number of occupied voxels.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// True when no voxel is occupied.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Integer coordinates of a linear index.
    pub fn coords(&self, key: u64) -> [u32; 3] {
        let (nx, ny) = (self.dims[0] as u64, self.dims[1] as u64);
        [(key % nx) as u32, ((key / nx) % ny) as u32, (key / (nx * ny)) as u32]
    }

    /// Linear index of integer coordinates (must be inside the grid).
    pub fn key(&self, c: [u32; 3]) -> u64 {
        c[0] as u64 + self.dims[0] as u64 * (c[1] as u64 + self.dims[1] as u64 * c[2] as u64)
    }

    /// Occupancy of a cell by linear index.
    #[inline(always)]
    pub fn occupied_key(&self, key: u64) -> bool {
        (self.occ[(key >> 6) as usize] >> (key & 63)) & 1 == 1
    }

    /// Occupancy of a cell; cells outside the grid are empty.
    pub fn occupied(&self, c: [i64; 3]) -> bool {
        if (0..3).any(|a| c[a] < 0 || c[a] >= self.dims[a] as i64) {
            return false;
        }
        self.occupied_key(self.key([c[0] as u32, c[1] as u32, c[2] as u32]))
    }

    /// Centre of occupied voxel `v`.
    pub fn center(&self, v: usize) -> Vec3 {
        let c = self.coords(self.keys[v]);
        self.origin + (Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32) + Vec3::splat(0.5)) * self.size
    }

    /// Points of occupied voxel `v`.
    pub fn members(&self, v: usize) -> &[u32] {
        &self.members[self.start[v] as usize..self.start[v + 1] as usize]
    }

    /// Every point index, grouped by voxel (voxel order), and their coordinates alike: a
    /// spatially coherent order of the whole cloud.
    pub fn ordered(&self) -> (&[Vec3], &[u32]) {
        (&self.member_points, &self.members)
    }

    /// Coordinates of the points of occupied voxel `v` (same order as `members`).
    pub fn member_points(&self, v: usize) -> &[Vec3] {
        &self.member_points[self.start[v] as usize..self.start[v + 1] as usize]
    }
}

/// A cloud reduced to one point per occupied voxel: [`voxel_down_sample`]'s result.
#[derive(Clone, Debug, PartialEq)]
pub struct Downsampled {
    /// Centroid of the points of each occupied voxel, in increasing (x, y, z) voxel order.
    pub points: Vec<Vec3>,
    /// Mean colour of those points, rounded, when the input has colours.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Points that fell in each voxel.
    pub counts: Vec<u32>,
}

/// Voxel downsampling (the operation Open3D calls `voxel_down_sample`): every occupied cube
/// of edge `size` becomes the centroid of its points, with their mean colour.
///
/// The grid starts at the cloud's minimum corner (Open3D starts half a voxel below it, so
/// the two differ by a shift of the cell boundaries and their counts differ by a little).
/// Sums run in f64, so a voxel of millions of points keeps its centroid to f32 precision.
/// `None` when `size` is not positive or the grid would have more than 2^21 cells along an
/// axis (a voxel far too small for the cloud).
pub fn voxel_down_sample(points: &[Vec3], colors: Option<&[[u8; 3]]>, size: f32) -> Option<Downsampled> {
    const AXIS: u64 = 1 << 21;
    if !(size > 0.0 && size.is_finite()) {
        return None;
    }
    if points.is_empty() {
        return Some(Downsampled { points: Vec::new(), colors: colors.map(|_| Vec::new()), counts: Vec::new() });
    }
    let b = Aabb::of_points(points);
    if (0..3).any(|a| (b.size()[a] / size) as u64 >= AXIS) {
        return None;
    }
    let inv = 1.0 / size;
    let mut pairs: Vec<(u64, u32)> = points
        .par_iter()
        .enumerate()
        .map(|(i, &p)| {
            let c = ((p - b.min) * inv).floor();
            let k = (c.z as u64).min(AXIS - 1) << 42 | (c.y as u64).min(AXIS - 1) << 21 | (c.x as u64).min(AXIS - 1);
            (k, i as u32)
        })
        .collect();
    pairs.par_sort_unstable_by_key(|&(k, _)| k);
    // Runs of one key, then one centroid per run in parallel.
    let mut starts: Vec<usize> = vec![0];
    starts.extend((1..pairs.len()).filter(|&j| pairs[j].0 != pairs[j - 1].0));
    starts.push(pairs.len());
    let runs: Vec<(Vec3, [u8; 3], u32)> = starts
        .par_windows(2)
        .map(|w| {
            let run = &pairs[w[0]..w[1]];
            let (mut s, mut c) = (glam::DVec3::ZERO, [0u64; 3]);
            for &(_, i) in run {
                s += points[i as usize].as_dvec3();
                if let Some(col) = colors {
                    for (a, v) in c.iter_mut().zip(col[i as usize]) {
                        *a += v as u64;
                    }
                }
            }
            let n = run.len() as u64;
            ((s / n as f64).as_vec3(), c.map(|v| ((v + n / 2) / n) as u8), n as u32)
        })
        .collect();
    Some(Downsampled {
        points: runs.iter().map(|r| r.0).collect(),
        colors: colors.map(|_| runs.iter().map(|r| r.1).collect()),
        counts: runs.iter().map(|r| r.2).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_map_to_their_voxels_and_back() {
        let pts = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.05, 0.05, 0.05), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.95, 0.5, 0.2), Vec3::new(0.0, 0.0, 0.0)];
        let g = VoxelGrid::build(&pts, 0.1);
        assert_eq!(g.dims, [11, 6, 3]);
        assert_eq!(g.len(), 3);
        assert_eq!(g.members(0), &[0, 1, 4]);
        for (i, p) in pts.iter().enumerate() {
            let v = g.point_voxel[i] as usize;
            assert!(g.members(v).contains(&(i as u32)));
            assert!((g.center(v) - *p).abs().max_element() <= 0.05 + 1e-6, "point {i} at {p} in voxel centred {}", g.center(v));
        }
        assert!(g.occupied([0, 0, 0]));
        assert!(!g.occupied([5, 5, 2]));
        assert!(!g.occupied([-1, 0, 0]));
    }

    #[test]
    fn downsampling_keeps_one_centroid_per_voxel() {
        let pts = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.2, 0.4, 0.0), Vec3::new(2.1, 0.0, 0.0), Vec3::new(0.4, 0.2, 0.6), Vec3::new(1.0, 0.0, 0.9)];
        let col = vec![[10, 0, 0], [20, 0, 0], [0, 255, 0], [31, 0, 0], [0, 0, 7]];
        let d = voxel_down_sample(&pts, Some(&col), 1.0).unwrap();
        // Voxels (0,0,0): points 0, 1, 3; (1,0,0): 4; (2,0,0): 2. Increasing x within one z-y row.
        assert_eq!(d.counts, vec![3, 1, 1]);
        assert!((d.points[0] - Vec3::new(0.2, 0.2, 0.2)).length() < 1e-6);
        assert_eq!(d.points[1], pts[4]);
        assert_eq!(d.points[2], pts[2]);
        assert_eq!(d.colors.unwrap(), vec![[20, 0, 0], [0, 0, 7], [0, 255, 0]]);
        assert_eq!(voxel_down_sample(&pts[..1], None, 0.5).unwrap().points, vec![pts[0]]);
        assert!(voxel_down_sample(&pts, None, 0.0).is_none());
        assert!(voxel_down_sample(&pts, None, 1e-7).is_none());
    }
}

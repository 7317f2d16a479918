//! Per-point geometric features for the builtin segmenter, computed once per cloud.
//!
//! Everything is derived at voxel level (a voxel's features are those of its points), from
//! voxel moments: for every occupied voxel the count, sum and sum of outer products of its
//! points. The covariance of a neighbourhood of (2r+1)^3 voxels is the sum of their moments,
//! so local PCA at two radii costs O(voxels), not a KD-tree query per point.
//!
//! Features (all dimensionless or normalised, so the classifier sees comparable scales):
//! - |normal . up| (verticality) and |normal . axis| (orientation relative to the bridge axis),
//!   from the smallest-eigenvalue eigenvector at radius 1;
//! - linearity, planarity, scattering ((l1-l2)/l1, (l2-l3)/l1, l3/l1) at radii 1 and 3 voxels;
//! - |principal direction . up| at radius 3 (vertical vs horizontal linear members);
//! - height above the local ground (lowest voxel within a 3x3 of 2 m cells), divided by the
//!   structure height;
//! - position in the bridge frame: along-axis and across coordinates divided by the
//!   structure box's half-length and half-width, height by the structure box height;
//! - column context ([`N_COLUMN`] more, used when `builtin.column_features` is on): in the
//!   voxel's vertical column of the bridge frame (cells of one voxel length across, layers
//!   of one voxel length), the share of the layers between the local ground and the voxel that
//!   are occupied, the share of the layers between the voxel and the column's top that are
//!   occupied, and the column's top above the voxel divided by the structure height. They
//!   say what local shape cannot: a wall face is occupied all the way down, a pier cap or a
//!   deck soffit has free space beneath, a road surface has nothing above, a cap is covered.
//!
//! Invariant: `of(v)` has [`N_FEATURES`] entries for occupied voxel v.

use rayon::prelude::*;

use crate::geometry::eigen::symmetric_eigen;
use crate::geometry::spatial::hash::FastMap;
use crate::geometry::spatial::voxel::VoxelGrid;
use crate::geometry::{Mat3, Vec3};
use crate::views::{BridgeFrame, Ground};

/// Number of local geometric features per voxel.
pub const N_GEOM: usize = 12;
/// Number of column-context features after them.
pub const N_COLUMN: usize = 3;
/// Features stored per voxel.
pub const N_FEATURES: usize = N_GEOM + N_COLUMN;

/// Features of every occupied voxel.
#[derive(Clone, Debug)]
pub struct VoxelFeatures {
    /// Row-major [voxels x N_FEATURES].
    pub data: Vec<f32>,
}

impl VoxelFeatures {
    /// Features of occupied voxel `v`.
    pub fn of(&self, v: usize) -> &[f32] {
        &self.data[v * N_FEATURES..(v + 1) * N_FEATURES]
    }
}

#[derive(Clone, Copy, Default)]
struct Moments {
    n: f64,
    s: [f64; 3],
    ss: [f64; 6], // xx, xy, xz, yy, yz, zz
}

impl Moments {
    fn add(&mut self, o: &Moments) {
        self.n += o.n;
        for k in 0..3 {
            self.s[k] += o.s[k];
        }
        for k in 0..6 {
            self.ss[k] += o.ss[k];
        }
    }

    /// Eigenvalues (descending) and eigenvectors (columns, same order) of the covariance.
    fn pca(&self) -> Option<([f32; 3], [Vec3; 3])> {
        if self.n < 3.0 {
            return None;
        }
        let m = [self.s[0] / self.n, self.s[1] / self.n, self.s[2] / self.n];
        let c = |a: usize, b: usize, k: usize| (self.ss[k] / self.n - m[a] * m[b]) as f32;
        let cov = Mat3::from_cols(
            Vec3::new(c(0, 0, 0), c(0, 1, 1), c(0, 2, 2)),
            Vec3::new(c(0, 1, 1), c(1, 1, 3), c(1, 2, 4)),
            Vec3::new(c(0, 2, 2), c(1, 2, 4), c(2, 2, 5)),
        );
        Some(symmetric_eigen(cov))
    }
}

/// Compute the features of every occupied voxel of `grid`; the column context only when
/// `columns` (`builtin.column_features`; zeros otherwise, which the segmenter then ignores).
pub fn voxel_features(grid: &VoxelGrid, frame: &BridgeFrame, columns: bool) -> VoxelFeatures {
    let nv = grid.len();
    let moments: Vec<Moments> = (0..nv)
        .into_par_iter()
        .map(|v| {
            let mut m = Moments::default();
            for p in grid.member_points(v) {
                let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
                m.n += 1.0;
                m.s = [m.s[0] + x, m.s[1] + y, m.s[2] + z];
                m.ss = [m.ss[0] + x * x, m.ss[1] + x * y, m.ss[2] + x * z, m.ss[3] + y * y, m.ss[4] + y * z, m.ss[5] + z * z];
            }
            m
        })
        .collect();
    // Sum over the (2r+1)^3 block: keys run x fastest, so each (y, z) row of the block is
    // one run of consecutive occupied keys, found with one binary search (the same voxels,
    // summed in the same order as visiting every cell: dz, dy, then dx ascending).
    let neighbourhood = |v: usize, r: i64| -> Moments {
        let c = grid.coords(grid.keys[v]);
        let (x0, x1) = ((c[0] as i64 - r).max(0) as u32, (c[0] as i64 + r).min(grid.dims[0] as i64 - 1) as u32);
        let mut m = Moments::default();
        for dz in -r..=r {
            let z = c[2] as i64 + dz;
            if z < 0 || z >= grid.dims[2] as i64 {
                continue;
            }
            for dy in -r..=r {
                let y = c[1] as i64 + dy;
                if y < 0 || y >= grid.dims[1] as i64 {
                    continue;
                }
                let (lo, hi) = (grid.key([x0, y as u32, z as u32]), grid.key([x1, y as u32, z as u32]));
                let mut u = grid.keys.partition_point(|&k| k < lo);
                while u < grid.keys.len() && grid.keys[u] <= hi {
                    m.add(&moments[u]);
                    u += 1;
                }
            }
        }
        m
    };
    let local = frame.voxel_coords(grid);
    let ground = Ground::new(&local);
    let half_len = ((frame.box_hi.x - frame.box_lo.x) * 0.5).max(1e-3);
    let half_wid = ((frame.box_hi.y - frame.box_lo.y) * 0.5).max(1e-3);
    let height = (frame.box_hi.z - frame.box_lo.z).max(1e-3);
    let mid = (frame.box_lo + frame.box_hi) * 0.5;
    // Vertical columns of the frame: (cell across the ground plane) -> sorted layers.
    let l = grid.size;
    let column_of = |q: Vec3| ((q.x / l).floor() as i64, (q.y / l).floor() as i64);
    let layer_of = |z: f32| (z / l).floor() as i64;
    let mut column_layers: FastMap<(i64, i64), Vec<i64>> = FastMap::default();
    if columns {
        for q in &local {
            column_layers.entry(column_of(*q)).or_default().push(layer_of(q.z));
        }
        for c in column_layers.values_mut() {
            c.sort_unstable();
            c.dedup();
        }
    }
    let data: Vec<f32> = (0..nv)
        .into_par_iter()
        .flat_map_iter(|v| {
            let q = local[v];
            let g = ground.at(q);
            let mut f = [0f32; N_FEATURES];
            let shape = |m: &Moments| -> ([f32; 3], Vec3, Vec3) {
                match m.pca() {
                    Some((l, e)) if l[0] > 1e-12 => ([(l[0] - l[1]) / l[0], (l[1] - l[2]) / l[0], l[2] / l[0]], e[2], e[0]),
                    _ => ([0.0, 0.0, 1.0], Vec3::ZERO, Vec3::ZERO),
                }
            };
            let (s1, n1, _) = shape(&neighbourhood(v, 1));
            let (s3, _, d3) = shape(&neighbourhood(v, 3));
            f[0] = n1.dot(frame.up).abs();
            f[1] = n1.dot(frame.axis).abs();
            f[2..5].copy_from_slice(&s1);
            f[5..8].copy_from_slice(&s3);
            f[8] = d3.dot(frame.up).abs();
            f[9] = (q.z - g) / height;
            f[10] = (q.x - mid.x) / half_len;
            f[11] = ((q.y - mid.y) / half_wid).abs();
            let Some(col) = column_layers.get(&column_of(q)) else { return f };
            let (me, ground_layer) = (layer_of(q.z), layer_of(g));
            let below = col.partition_point(|&z| z < me);
            let below_ground = col.partition_point(|&z| z < ground_layer);
            let top = *col.last().expect("the voxel's own layer");
            f[12] = (below - below_ground) as f32 / ((me - ground_layer).max(1)) as f32;
            f[13] = (col.len() - below - 1) as f32 / ((top - me).max(1)) as f32;
            f[14] = (top - me) as f32 * l / height;
            f
        })
        .collect();
    VoxelFeatures { data }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobi_eigen_decomposes_a_known_matrix() {
        // Rotation of diag(9, 4, 1).
        let r = Mat3::from_rotation_z(0.3) * Mat3::from_rotation_x(0.7);
        let m = r * Mat3::from_diagonal(Vec3::new(4.0, 9.0, 1.0)) * r.transpose();
        let (vals, vecs) = symmetric_eigen(m);
        for (got, want) in vals.iter().zip([9.0, 4.0, 1.0]) {
            assert!((got - want).abs() < 1e-4, "{vals:?}");
        }
        for (k, e) in vecs.iter().enumerate() {
            let back = m * *e;
            assert!((back - *e * vals[k]).length() < 1e-3, "eigenvector {k}");
        }
    }
}

//! The bridge's own frame (up, longitudinal axis, structure box) and its local ground.
//!
//! Up is +z of the scan unless `views.up` says otherwise; the longitudinal axis is the
//! principal direction of the occupied voxel centres projected on the plane normal to up;
//! the centre is the bounding-box centre; cameras look at the centre of the structure box.

use crate::geometry::spatial::hash::FastMap;
use crate::geometry::spatial::voxel::VoxelGrid;
use crate::geometry::{Aabb, Vec3};

/// The bridge's own frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BridgeFrame {
    /// Bounding-box centre of the cloud, local frame.
    pub center: Vec3,
    /// Unit up.
    pub up: Vec3,
    /// Unit longitudinal axis (normal to up).
    pub axis: Vec3,
    /// Unit transverse axis, `up x axis`.
    pub across: Vec3,
    /// Structure box, minimum corner in (axis, across, up) coordinates relative to `center`.
    pub box_lo: Vec3,
    /// Structure box, maximum corner.
    pub box_hi: Vec3,
    /// Lowest and highest `up` coordinate of the whole cloud (relative to `center`).
    pub height_range: (f32, f32),
}

/// Occupied voxel centres in (axis, across, up) coordinates relative to `center`.
fn frame_coords(grid: &VoxelGrid, center: Vec3, axis: Vec3, across: Vec3, up: Vec3) -> Vec<Vec3> {
    (0..grid.len())
        .map(|v| {
            let p = grid.center(v) - center;
            Vec3::new(p.dot(axis), p.dot(across), p.dot(up))
        })
        .collect()
}

/// The local ground of a cloud in frame coordinates: the lowest occupied voxel per
/// `GROUND_CELL` cell of the horizontal plane; the ground under a point is the minimum over
/// the 3x3 cells around it (so a pier standing in its own cell still finds the ground).
pub struct Ground {
    lo: (f32, f32),
    cells: FastMap<(i64, i64), f32>,
}

impl Ground {
    /// From voxel centres in frame coordinates.
    pub fn new(local: &[Vec3]) -> Ground {
        let lo = local.iter().fold((f32::INFINITY, f32::INFINITY), |a, q| (a.0.min(q.x), a.1.min(q.y)));
        let mut g = Ground { lo, cells: FastMap::default() };
        for q in local {
            let e = g.cells.entry(g.cell(*q)).or_insert(f32::INFINITY);
            *e = e.min(q.z);
        }
        g
    }

    fn cell(&self, q: Vec3) -> (i64, i64) {
        (((q.x - self.lo.0) / GROUND_CELL) as i64, ((q.y - self.lo.1) / GROUND_CELL) as i64)
    }

    /// Ground height under `q` (frame coordinates).
    pub fn at(&self, q: Vec3) -> f32 {
        let (cx, cy) = self.cell(q);
        let mut g = f32::INFINITY;
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(&z) = self.cells.get(&(cx + dx, cy + dy)) {
                    g = g.min(z);
                }
            }
        }
        g
    }
}

impl BridgeFrame {
    /// Occupied voxel centres of `grid` in this frame's coordinates.
    pub fn voxel_coords(&self, grid: &VoxelGrid) -> Vec<Vec3> {
        frame_coords(grid, self.center, self.axis, self.across, self.up)
    }
}

/// Ground cells for the structure box, metres.
const GROUND_CELL: f32 = 2.0;
/// Voxels at least this high above the local ground belong to the structure box.
const ABOVE_GROUND: f32 = 1.0;

impl BridgeFrame {
    /// Estimate from the occupied voxels of `grid` (centres, so dense near-scanner ground
    /// does not dominate) and the cloud's bounds.
    ///
    /// The structure box is what the cameras must keep in view ("the whole bridge"): the
    /// 0.5-99.5 percentile extents of the voxels standing at least 1 m above the local
    /// ground (lowest voxel within a 3x3 neighbourhood of 2 m cells), down to the ground
    /// beneath them. Scans carry wide margins of ground around a bridge; fitting the views
    /// to the whole cloud would make the bridge small in every image. When fewer than 1% of
    /// the voxels are elevated the whole cloud is the box.
    pub fn estimate(grid: &VoxelGrid, bounds: &Aabb, up: Vec3) -> BridgeFrame {
        Self::estimate_with_structure(grid, bounds, up).0
    }

    /// [`BridgeFrame::estimate`], also returning which occupied voxels stand at least 1 m
    /// above the local ground (the "structure" voxels).
    pub fn estimate_with_structure(grid: &VoxelGrid, bounds: &Aabb, up: Vec3) -> (BridgeFrame, Vec<bool>) {
        let up = up.normalize();
        let center = bounds.center();
        // A horizontal basis.
        let helper = if up.z.abs() < 0.9 { Vec3::Z } else { Vec3::X };
        let e1 = up.cross(helper).normalize();
        let e2 = up.cross(e1).normalize();
        let pts: Vec<(f64, f64)> = (0..grid.len())
            .map(|v| {
                let p = grid.center(v) - center;
                (p.dot(e1) as f64, p.dot(e2) as f64)
            })
            .collect();
        // Principal direction of the 2x2 covariance.
        let (_, theta) = crate::geometry::principal_axis_2d(&pts);
        let mut axis = (e1 * theta.cos() as f32 + e2 * theta.sin() as f32).normalize();
        // Deterministic sign: the axis points to positive x (or y) of the scan.
        if axis.x < -1e-6 || (axis.x.abs() <= 1e-6 && axis.y < 0.0) {
            axis = -axis;
        }
        let across = up.cross(axis).normalize();
        let local = frame_coords(grid, center, axis, across, up);
        let half_voxel = Vec3::splat(grid.size * 0.5);
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for q in &local {
            lo = lo.min(*q);
            hi = hi.max(*q);
        }
        let height_range = (lo.z - grid.size * 0.5, hi.z + grid.size * 0.5);
        let ground = Ground::new(&local);
        let mut flags = vec![false; local.len()];
        let mut elevated: Vec<(Vec3, f32)> = Vec::new();
        for (q, f) in local.iter().zip(flags.iter_mut()) {
            let g = ground.at(*q);
            if q.z - g >= ABOVE_GROUND {
                *f = true;
                elevated.push((*q, g));
            }
        }
        let (box_lo, box_hi) = if elevated.len() * 100 >= local.len().max(1) {
            let pct = |mut v: Vec<f32>, f: f64| {
                v.sort_by(f32::total_cmp);
                v[((v.len() - 1) as f64 * f).round() as usize]
            };
            let xs: Vec<f32> = elevated.iter().map(|e| e.0.x).collect();
            let ys: Vec<f32> = elevated.iter().map(|e| e.0.y).collect();
            let zs: Vec<f32> = elevated.iter().map(|e| e.0.z).collect();
            let gs: Vec<f32> = elevated.iter().map(|e| e.1).collect();
            (
                Vec3::new(pct(xs.clone(), 0.005), pct(ys.clone(), 0.005), pct(gs, 0.005)) - half_voxel,
                Vec3::new(pct(xs, 0.995), pct(ys, 0.995), pct(zs, 0.995)) + half_voxel,
            )
        } else {
            (lo - half_voxel, hi + half_voxel)
        };
        (BridgeFrame { center, up, axis, across, box_lo, box_hi, height_range }, flags)
    }

    /// The 8 corners of the structure box, local frame.
    pub fn corners(&self) -> [Vec3; 8] {
        let mut out = [Vec3::ZERO; 8];
        for (i, o) in out.iter_mut().enumerate() {
            let pick = |b: usize, k: usize| {
                if i & b != 0 {
                    self.box_hi[k]
                } else {
                    self.box_lo[k]
                }
            };
            *o = self.center + self.axis * pick(1, 0) + self.across * pick(2, 1) + self.up * pick(4, 2);
        }
        out
    }

    /// Centre of the structure box, local frame (what the cameras look at).
    pub fn target(&self) -> Vec3 {
        let m = (self.box_lo + self.box_hi) * 0.5;
        self.center + self.axis * m.x + self.across * m.y + self.up * m.z
    }
}

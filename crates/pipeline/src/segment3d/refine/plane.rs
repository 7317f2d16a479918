//! A plane and the horizontal footprint grid the plane passes and the road profile share
//! (kept apart from [`super::planes`] so that the road profile, which the plane model holds,
//! does not depend on the model).

use crate::geometry::spatial::hash::FastSet;

use crate::geometry::Vec3;

/// A plane n·p = d with |n| = 1.
#[derive(Clone, Debug)]
pub struct Plane {
    /// Unit normal.
    pub n: Vec3,
    /// Offset.
    pub d: f32,
    /// Inliers in the sample.
    pub support: usize,
    /// Mean height (along up) of the sample inliers.
    pub height: f32,
    /// Footprint cells (see [`Footprint::key`]) of the sample inliers.
    pub cells: FastSet<(i64, i64)>,
}

/// Cells of `footprint_cell` metres on the horizontal plane.
#[derive(Clone, Copy, Debug)]
pub struct Footprint {
    e1: Vec3,
    e2: Vec3,
    cell: f32,
}

impl Footprint {
    /// The footprint grid of `up` (unit) at `cell` metres.
    pub fn new(up: Vec3, cell: f32) -> Self {
        let (e1, e2) = crate::geometry::basis(up);
        Footprint { e1, e2, cell }
    }

    /// The cell of `q`.
    pub fn key(&self, q: Vec3) -> (i64, i64) {
        ((q.dot(self.e1) / self.cell).floor() as i64, (q.dot(self.e2) / self.cell).floor() as i64)
    }

    /// The centre of cell `key`, at height 0.
    pub fn centre(&self, key: (i64, i64)) -> Vec3 {
        self.e1 * ((key.0 as f32 + 0.5) * self.cell) + self.e2 * ((key.1 as f32 + 0.5) * self.cell)
    }
}

/// The cells within one cell (Chebyshev) of `cells`: `near_cells(cells, k)` is
/// `dilated(cells).contains(&k)`.
pub fn dilated(cells: &FastSet<(i64, i64)>) -> FastSet<(i64, i64)> {
    cells.iter().flat_map(|&(a, b)| (-1..=1).flat_map(move |da| (-1..=1).map(move |db| (a + da, b + db)))).collect()
}

/// Whether `key` or one of its 8 neighbours is in `cells`.
pub fn near_cells(cells: &FastSet<(i64, i64)>, key: (i64, i64)) -> bool {
    (-1..=1).any(|a| (-1..=1).any(|b| cells.contains(&(key.0 + a, key.1 + b))))
}

/// The height (along up) of the plane `pl` above the horizontal position of `q`.
pub fn height_at(pl: &Plane, q: Vec3, up: Vec3) -> f32 {
    let qh = q - q.dot(up) * up;
    (pl.d - pl.n.dot(qh)) / pl.n.dot(up)
}

//! Points pooled into cubic cells per class, for the component passes' connectivity.

use crate::geometry::spatial::hash::FastMap;
use crate::labels::Label;

use crate::geometry::spatial::cells::{connected_components, neighbours_26, within};
use crate::geometry::Vec3;

/// A cell: (class, x, y, z).
pub type Cell = (Label, i64, i64, i64);

/// Points of each class pooled into cubic cells.
pub struct CellIndex {
    /// (class, cell) -> points.
    pub members: FastMap<Cell, Vec<u32>>,
}

impl CellIndex {
    /// Every point's cell of `size` metres.
    pub fn new(points: &[Vec3], labels: &[Label], size: f32) -> CellIndex {
        Self::build(points, labels, size, |_| true)
    }

    /// The index of class `c`'s points only (enough for [`CellIndex::components`] of `c`).
    pub fn of_class(points: &[Vec3], labels: &[Label], size: f32, c: Label) -> CellIndex {
        Self::build(points, labels, size, |l| l == c)
    }

    /// The index of the points of `classes` only.
    pub fn of_classes(points: &[Vec3], labels: &[Label], size: f32, classes: &[Label]) -> CellIndex {
        Self::build(points, labels, size, |l| classes.contains(&l))
    }

    fn build(points: &[Vec3], labels: &[Label], size: f32, keep: impl Fn(Label) -> bool) -> CellIndex {
        let mut members: FastMap<Cell, Vec<u32>> = FastMap::default();
        for (i, (&q, &l)) in points.iter().zip(labels).enumerate() {
            if !keep(l) {
                continue;
            }
            let g = q / size;
            members.entry((l, g.x.floor() as i64, g.y.floor() as i64, g.z.floor() as i64)).or_default().push(i as u32);
        }
        CellIndex { members }
    }

    /// Connected components (26-neighbourhood) of class `c`'s cells, deterministic order.
    pub fn components(&self, c: Label) -> Vec<Vec<Cell>> {
        let keys: Vec<_> = self.members.keys().copied().filter(|k| k.0 == c).collect();
        connected_components(&keys, move |(c, x, y, z)| neighbours_26((x, y, z)).map(move |(a, b, d)| (c, a, b, d)))
    }

    /// The points of a component.
    pub fn points_of<'s>(&'s self, comp: &'s [Cell]) -> impl Iterator<Item = u32> + 's {
        comp.iter().flat_map(|cell| self.members[cell].iter().copied())
    }

    /// Whether a cell of one of `classes` is within `reach` cells of `cell` (Chebyshev).
    pub fn touches(&self, cell: Cell, classes: &[Label], reach: i64) -> bool {
        let (_, x, y, z) = cell;
        classes.iter().any(|&s| within((x, y, z), reach).any(|(a, b, d)| self.members.contains_key(&(s, a, b, d))))
    }
}

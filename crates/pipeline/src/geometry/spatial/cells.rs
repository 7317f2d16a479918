//! Connected components of a set of grid cells: the one flood fill that refinement's plane
//! pieces, its class components and the column rule's footprints share.

use crate::geometry::spatial::hash::FastSet;
use std::hash::Hash;

/// The connected components of `cells` (each cell once), where `neighbours(c)` lists the
/// cells adjacent to `c` (present or not). Deterministic: components start from the cells in
/// ascending order, and each lists its cells in discovery order (its first cell first, then
/// depth-first as found).
pub fn connected_components<K, I>(cells: &[K], neighbours: impl Fn(K) -> I) -> Vec<Vec<K>>
where
    K: Copy + Ord + Hash,
    I: IntoIterator<Item = K>,
{
    let present: FastSet<K> = cells.iter().copied().collect();
    let mut seeds: Vec<K> = present.iter().copied().collect();
    seeds.sort_unstable();
    let mut seen: FastSet<K> = FastSet::with_capacity_and_hasher(present.len(), Default::default());
    let mut out = Vec::new();
    for s in seeds {
        if !seen.insert(s) {
            continue;
        }
        let mut comp = vec![s];
        let mut stack = vec![s];
        while let Some(c) = stack.pop() {
            for k in neighbours(c) {
                if present.contains(&k) && seen.insert(k) {
                    comp.push(k);
                    stack.push(k);
                }
            }
        }
        out.push(comp);
    }
    out
}

/// The 26 neighbours of a 3D cell.
pub fn neighbours_26((x, y, z): (i64, i64, i64)) -> impl Iterator<Item = (i64, i64, i64)> {
    (-1..=1).flat_map(move |dx| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| (x + dx, y + dy, z + dz)))).filter(move |&k| k != (x, y, z))
}

/// The cells within `reach` of a 3D cell (Chebyshev distance), itself included.
pub fn within((x, y, z): (i64, i64, i64), reach: i64) -> impl Iterator<Item = (i64, i64, i64)> {
    (-reach..=reach).flat_map(move |dx| (-reach..=reach).flat_map(move |dy| (-reach..=reach).map(move |dz| (x + dx, y + dy, z + dz))))
}

/// The 8 neighbours of a 2D cell.
pub fn neighbours_8((x, y): (i64, i64)) -> impl Iterator<Item = (i64, i64)> {
    (-1..=1).flat_map(move |dx| (-1..=1).map(move |dy| (x + dx, y + dy))).filter(move |&k| k != (x, y))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_are_found_in_a_fixed_order() {
        let cells = [(5, 5), (0, 0), (1, 1), (7, 5), (2, 1), (6, 6)];
        let comps = connected_components(&cells, neighbours_8);
        assert_eq!(comps, vec![vec![(0, 0), (1, 1), (2, 1)], vec![(5, 5), (6, 6), (7, 5)]]);
        let cubes = [(0, 0, 0), (1, 1, 1), (3, 3, 3)];
        assert_eq!(connected_components(&cubes, neighbours_26).len(), 2);
        assert!(connected_components::<(i64, i64), _>(&[], neighbours_8).is_empty());
    }

    #[test]
    fn the_cells_within_a_reach_are_the_cube_about_a_cell_with_it() {
        let c = (4, -2, 7);
        assert_eq!(within(c, 0).collect::<Vec<_>>(), vec![c]);
        let one: Vec<_> = within(c, 1).collect();
        assert_eq!(one.len(), 27);
        assert!(one.contains(&c) && neighbours_26(c).all(|n| one.contains(&n)));
        let two: Vec<_> = within(c, 2).collect();
        assert_eq!(two.len(), 125);
        assert!(two.iter().all(|&(x, y, z)| (x - 4).abs() <= 2 && (y + 2).abs() <= 2 && (z - 7).abs() <= 2));
    }
}

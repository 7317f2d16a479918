//! A fast, deterministic hash for the small integer keys of the spatial code (grid cells,
//! indices, labels): rustc's FxHash multiply-rotate step.
//!
//! The std maps' SipHash is built to resist collision attacks on untrusted keys; here the
//! keys are cell coordinates computed from the scan, and SipHash was a third of the
//! inventory's time on a 5M-point scan. Its random seed also made every map's iteration order
//! (and with it the last bits of sums taken in that order, and which of two equal-sized
//! pieces came first) differ from run to run; with this hash a run is the same every time.

use std::hash::{BuildHasherDefault, Hasher};

/// The hasher ([`FastMap`], [`FastSet`]).
#[derive(Clone, Copy, Default)]
pub struct CellHasher(u64);

impl CellHasher {
    #[inline]
    fn add(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

impl Hasher for CellHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.add(b as u64);
        }
    }
    fn write_u8(&mut self, i: u8) {
        self.add(i as u64);
    }
    fn write_i32(&mut self, i: i32) {
        self.add(i as u32 as u64);
    }
    fn write_u32(&mut self, i: u32) {
        self.add(i as u64);
    }
    fn write_i64(&mut self, i: i64) {
        self.add(i as u64);
    }
    fn write_u64(&mut self, i: u64) {
        self.add(i);
    }
    fn write_usize(&mut self, i: usize) {
        self.add(i as u64);
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

/// A `HashMap` with [`CellHasher`] (make one with `FastMap::default()`).
pub type FastMap<K, V> = std::collections::HashMap<K, V, BuildHasherDefault<CellHasher>>;
/// A `HashSet` with [`CellHasher`].
pub type FastSet<K> = std::collections::HashSet<K, BuildHasherDefault<CellHasher>>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbouring_cells_hash_apart_and_the_same_key_the_same_way() {
        let h = |k: (i64, i64, i64)| {
            let mut s = CellHasher::default();
            std::hash::Hash::hash(&k, &mut s);
            s.finish()
        };
        assert_eq!(h((3, -4, 5)), h((3, -4, 5)));
        let mut seen = FastSet::default();
        for x in -20..20 {
            for y in -20..20 {
                for z in -3..3 {
                    assert!(seen.insert(h((x, y, z))), "collision at {x} {y} {z}");
                }
            }
        }
        // A map behaves as a map.
        let mut m: FastMap<(i32, i32), usize> = FastMap::default();
        *m.entry((1, 2)).or_default() += 2;
        *m.entry((1, 2)).or_default() += 3;
        assert_eq!(m[&(1, 2)], 5);
    }
}

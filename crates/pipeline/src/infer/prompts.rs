//! Imperfect prompts, as people paint them, made from a full mask: for measuring how the
//! pipeline degrades (eval/quality `--prompt`) and for tests.
//!
//! - [`sparse_clicks`]: a few small dots inside every connected region of every class (about
//!   `share` of the annotated pixels), the rest unannotated: a quick annotator who clicks.
//! - [`bleed`]: every boundary moved by up to `radius` pixels either way (each pixel takes the
//!   label of a random pixel within `radius`): an annotator with a wide brush who paints over
//!   the boundaries.

use crate::geometry::Rng;
use crate::infer::Mask;
use crate::labels::UNANNOTATED;

/// Radius of one click, pixels (a dot of 13 pixels).
pub const DOT_RADIUS: i64 = 2;

/// Sparse clicks from `full`: for each 4-connected region of one class, dots of radius
/// [`DOT_RADIUS`] at `max(1, share * region / 13)` pixels drawn inside it (deterministic per
/// `seed`); a dot keeps only its pixels inside the region.
pub fn sparse_clicks(full: &Mask, share: f64, seed: u64) -> Mask {
    let (w, h) = (full.width as i64, full.height as i64);
    let mut region = vec![u32::MAX; full.data.len()];
    let mut out = Mask::empty(full.width, full.height);
    let mut rng = Rng::derive(seed, 0xC11C);
    let mut stack = Vec::new();
    let mut members = Vec::new();
    let mut next = 0u32;
    for start in 0..full.data.len() {
        let c = full.data[start];
        if c == UNANNOTATED || region[start] != u32::MAX {
            continue;
        }
        // Flood fill one region.
        members.clear();
        region[start] = next;
        stack.push(start);
        while let Some(p) = stack.pop() {
            members.push(p);
            let (x, y) = ((p as i64) % w, (p as i64) / w);
            for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w || ny >= h {
                    continue;
                }
                let q = (ny * w + nx) as usize;
                if region[q] == u32::MAX && full.data[q] == c {
                    region[q] = next;
                    stack.push(q);
                }
            }
        }
        let dots = ((share * members.len() as f64 / 13.0).round() as usize).max(1);
        for _ in 0..dots {
            let p = members[(rng.f64() * members.len() as f64) as usize % members.len()];
            let (x, y) = ((p as i64) % w, (p as i64) / w);
            for dy in -DOT_RADIUS..=DOT_RADIUS {
                for dx in -DOT_RADIUS..=DOT_RADIUS {
                    let (nx, ny) = (x + dx, y + dy);
                    if dx * dx + dy * dy > DOT_RADIUS * DOT_RADIUS || nx < 0 || ny < 0 || nx >= w || ny >= h {
                        continue;
                    }
                    let q = (ny * w + nx) as usize;
                    if region[q] == next {
                        out.data[q] = c;
                    }
                }
            }
        }
        next += 1;
    }
    out
}

/// `full` with its boundaries bled by up to `radius` pixels: every annotated pixel takes the
/// label of the annotated pixel at a random offset within `radius` (deterministic per `seed`),
/// so near a boundary each side spills onto the other by up to `radius` and regions narrower
/// than the offset are partly overpainted; unannotated pixels stay unannotated.
pub fn bleed(full: &Mask, radius: u32, seed: u64) -> Mask {
    let (w, h, r) = (full.width as i64, full.height as i64, radius as i64);
    let mut out = full.clone();
    let mut rng = Rng::derive(seed, 0xB1EED);
    for y in 0..h {
        for x in 0..w {
            let p = (y * w + x) as usize;
            if full.data[p] == UNANNOTATED {
                continue;
            }
            let dx = (rng.f64() * (2 * r + 1) as f64) as i64 - r;
            let dy = (rng.f64() * (2 * r + 1) as f64) as i64 - r;
            let (nx, ny) = ((x + dx).clamp(0, w - 1), (y + dy).clamp(0, h - 1));
            let q = full.data[(ny * w + nx) as usize];
            if q != UNANNOTATED {
                out.data[p] = q;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::{DECK, PIER, PIER_CAP};

    /// 40 x 20: class 1 on the left half, class 3 on the right, a 2-pixel class-4 stripe at
    /// x = 10..12, and unannotated row 0.
    fn full() -> Mask {
        let mut m = Mask::empty(40, 20);
        for y in 1..20 {
            for x in 0..40 {
                m.data[y * 40 + x] = if (10..12).contains(&x) {
                    PIER_CAP
                } else if x < 20 {
                    DECK
                } else {
                    PIER
                };
            }
        }
        m
    }

    #[test]
    fn clicks_touch_every_region_sparsely_and_never_cross_a_boundary() {
        let f = full();
        let c = sparse_clicks(&f, 0.05, 1);
        let annotated: Vec<usize> = (0..c.data.len()).filter(|&p| c.data[p] != UNANNOTATED).collect();
        assert!(annotated.iter().all(|&p| c.data[p] == f.data[p]), "a click keeps the true class");
        // Regions: class 1 left of the stripe, class 1 right of it, the stripe, class 3.
        for (x0, x1, class) in [(0, 10, DECK), (12, 20, DECK), (10, 12, PIER_CAP), (20, 40, PIER)] {
            assert!(annotated.iter().any(|&p| (x0..x1).contains(&(p % 40)) && c.data[p] == class), "region {x0}..{x1} clicked");
        }
        let share = annotated.len() as f64 / f.data.iter().filter(|&&v| v != UNANNOTATED).count() as f64;
        assert!(share > 0.02 && share < 0.15, "share {share}");
        assert_eq!(sparse_clicks(&f, 0.05, 1), c, "deterministic");
    }

    #[test]
    fn bleeding_moves_boundaries_by_at_most_the_radius() {
        let f = full();
        let b = bleed(&f, 3, 1);
        let changed: Vec<usize> = (0..f.data.len()).filter(|&p| b.data[p] != f.data[p]).collect();
        assert!(!changed.is_empty(), "some boundary pixels change");
        for &p in &changed {
            let x = (p % 40) as i64;
            // Boundaries at x = 10, 12 and 20: every change lies within 3 px of one.
            assert!([10i64, 12, 20].iter().any(|&e| (x - e).abs() <= 3 || (x - (e - 1)).abs() <= 3), "pixel {p} (x {x}) changed");
        }
        assert_eq!(b.data[5 * 40 + 30], PIER, "far from a boundary nothing changes");
        assert_eq!(b.data[0], UNANNOTATED, "unannotated stays so");
        assert_eq!(bleed(&f, 3, 1), b, "deterministic");
    }
}

//! Convex polygons in the plane: hull, signed distance, width, bounds and area. The column
//! rule of the refinement uses them as the footprints of pier columns.

/// A convex polygon in a plane, counter-clockwise.
#[derive(Clone, Debug)]
pub struct Hull {
    pts: Vec<[f32; 2]>,
}

impl Hull {
    /// Convex hull of `pts` (Andrew's monotone chain); None for fewer than 3 non-collinear
    /// points.
    pub fn of(pts: &[[f32; 2]]) -> Option<Hull> {
        let mut p: Vec<[f32; 2]> = pts.to_vec();
        p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        p.dedup();
        if p.len() < 3 {
            return None;
        }
        let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
        let mut h: Vec<[f32; 2]> = Vec::with_capacity(2 * p.len());
        for pass in 0..2 {
            let start = h.len();
            let iter: Box<dyn Iterator<Item = &[f32; 2]>> = if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
            for &q in iter {
                while h.len() >= start + 2 && cross(h[h.len() - 2], h[h.len() - 1], q) <= 0.0 {
                    h.pop();
                }
                h.push(q);
            }
            h.pop();
        }
        (h.len() >= 3).then_some(Hull { pts: h })
    }

    /// Signed distance to the boundary's edge lines: negative inside. Outside it is at most
    /// the true distance (exact beside an edge, smaller near a vertex), so "within m" is the
    /// polygon grown by m with mitred corners.
    pub fn distance(&self, q: [f32; 2]) -> f32 {
        let n = self.pts.len();
        let mut worst = f32::NEG_INFINITY;
        for k in 0..n {
            let (a, b) = (self.pts[k], self.pts[(k + 1) % n]);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let len = (ex * ex + ey * ey).sqrt().max(1e-12);
            // Outward normal of a counter-clockwise edge: (ey, -ex).
            let d = ((q[0] - a[0]) * ey - (q[1] - a[1]) * ex) / len;
            worst = worst.max(d);
        }
        worst
    }

    /// Smallest width over all directions (the polygon's narrowest caliper).
    pub fn width(&self) -> f32 {
        let n = self.pts.len();
        (0..n)
            .map(|k| {
                let (a, b) = (self.pts[k], self.pts[(k + 1) % n]);
                let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                let len = (ex * ex + ey * ey).sqrt().max(1e-12);
                self.pts.iter().map(|q| ((a[0] - q[0]) * ey - (a[1] - q[1]) * ex).abs() / len).fold(0.0, f32::max)
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// Axis-aligned bounds (min, max).
    pub fn bounds(&self) -> ([f32; 2], [f32; 2]) {
        self.pts
            .iter()
            .fold(([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]), |(lo, hi), q| ([lo[0].min(q[0]), lo[1].min(q[1])], [hi[0].max(q[0]), hi[1].max(q[1])]))
    }

    /// Area (shoelace).
    pub fn area(&self) -> f32 {
        let n = self.pts.len();
        (0..n).map(|k| self.pts[k][0] * self.pts[(k + 1) % n][1] - self.pts[(k + 1) % n][0] * self.pts[k][1]).sum::<f32>() * 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_square_with_inner_points() {
        let mut pts = vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]];
        pts.extend([[1.0, 1.0], [0.5, 1.5], [1.0, 0.0]]);
        let h = Hull::of(&pts).unwrap();
        assert_eq!(h.pts.len(), 4);
        assert!((h.area() - 4.0).abs() < 1e-6);
        assert!((h.distance([1.0, 1.0]) + 1.0).abs() < 1e-6);
        assert!((h.distance([3.0, 1.0]) - 1.0).abs() < 1e-6);
        assert!(h.distance([2.0, 1.0]).abs() < 1e-6);
        assert!((h.width() - 2.0).abs() < 1e-6);
        assert!(Hull::of(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_none());
        let sliver = Hull::of(&[[0.0, 0.0], [3.0, 0.0], [3.0, 0.01], [0.0, 0.01]]).unwrap();
        assert!((sliver.width() - 0.01).abs() < 1e-5);
    }
}

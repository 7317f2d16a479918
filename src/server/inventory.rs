//! The component inventory of a labelled scan (GET /v1/jobs/{id}/summary): per class, point
//! count, axis-aligned and oriented bounding boxes in world coordinates, and main dimensions.
//!
//! The oriented box is upright (bridges are built with vertical members): its horizontal axes
//! come from PCA of the class's points in the horizontal plane, its vertical extent from the
//! height range. `length` is the larger horizontal extent, `width` the smaller, `height` the
//! vertical one.

use pipeline::cloud::PointCloud;
use pipeline::labels::Label;
use serde_json::{json, Value};

/// Inventory of `labels` over `cloud` (world coordinates, metres).
pub fn inventory(cloud: &PointCloud, labels: &[Label]) -> Value {
    let mut classes = Vec::new();
    for c in Label::all() {
        let idx: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == c).collect();
        if idx.is_empty() {
            continue;
        }
        // Local f32 coordinates, then world = origin + local in f64.
        let o = cloud.origin;
        let pts: Vec<[f64; 3]> = idx.iter().map(|&i| cloud.points[i]).map(|p| [p.x as f64, p.y as f64, p.z as f64]).collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in &pts {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let n = pts.len() as f64;
        let (mx, my) = (pts.iter().map(|p| p[0]).sum::<f64>() / n, pts.iter().map(|p| p[1]).sum::<f64>() / n);
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for p in &pts {
            let (dx, dy) = (p[0] - mx, p[1] - my);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let (ca, sa) = (angle.cos(), angle.sin());
        let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for p in &pts {
            let (dx, dy) = (p[0] - mx, p[1] - my);
            let (u, v) = (dx * ca + dy * sa, -dx * sa + dy * ca);
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        let (uc, vc) = ((u0 + u1) / 2.0, (v0 + v1) / 2.0);
        let center = [o.x + mx + uc * ca - vc * sa, o.y + my + uc * sa + vc * ca, o.z + (lo[2] + hi[2]) / 2.0];
        let (eu, ev, ez) = (u1 - u0, v1 - v0, hi[2] - lo[2]);
        let (length, width, axis) = if eu >= ev { (eu, ev, [ca, sa, 0.0]) } else { (ev, eu, [-sa, ca, 0.0]) };
        let w = |p: [f64; 3]| [o.x + p[0], o.y + p[1], o.z + p[2]];
        classes.push(json!({
            "id": c.id(),
            "name": c.to_string(),
            "points": idx.len(),
            "aabb": {"min": w(lo), "max": w(hi)},
            "obb": {"center": center, "axes": [axis, [-axis[1], axis[0], 0.0], [0.0, 0.0, 1.0]], "extents": [length, width, ez]},
            "dimensions": {"length": length, "width": width, "height": ez},
        }));
    }
    json!({"points": labels.len(), "units": "metres", "coordinates": "world (the scan's own)", "classes": classes})
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipeline::geometry::{DVec3, Vec3};

    #[test]
    fn a_rotated_slab_has_its_true_length_width_and_height() {
        // A 20 x 4 x 1 m slab rotated by 30 degrees about z, at a georeferenced offset.
        let a = 30f32.to_radians();
        let mut points = Vec::new();
        for i in 0..=40 {
            for j in 0..=8 {
                for k in 0..=2 {
                    let (x, y, z) = (i as f32 * 0.5 - 10.0, j as f32 * 0.5 - 2.0, k as f32 * 0.5);
                    points.push(Vec3::new(x * a.cos() - y * a.sin(), x * a.sin() + y * a.cos(), z));
                }
            }
        }
        let n = points.len();
        let cloud = PointCloud {
            origin: DVec3::new(500_000.0, 5_000_000.0, 10.0),
            points,
            color: None,
            intensity: None,
            attributes: Vec::new(),
            source: pipeline::cloud::SourceInfo::generated(pipeline::cloud::ScalarType::F32),
        };
        let inv = inventory(&cloud, &vec![pipeline::labels::DECK; n]);
        let d = &inv["classes"][0]["dimensions"];
        assert!((d["length"].as_f64().unwrap() - 20.0).abs() < 1e-3, "{d}");
        assert!((d["width"].as_f64().unwrap() - 4.0).abs() < 1e-3, "{d}");
        assert!((d["height"].as_f64().unwrap() - 1.0).abs() < 1e-3, "{d}");
        let c = &inv["classes"][0]["obb"]["center"];
        assert!((c[0].as_f64().unwrap() - 500_000.0).abs() < 1e-3 && (c[2].as_f64().unwrap() - 10.5).abs() < 1e-3, "{c}");
    }
}

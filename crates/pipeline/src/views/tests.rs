//! Tests of the view stage's frame, cameras, candidates and selection.

use super::*;
use crate::geometry::spatial::voxel::MAX_CELLS;
use crate::geometry::{Aabb, DVec3, Vec3};
use crate::views::rate::atan2_fast;

fn cands_with(rates: &[f64]) -> Vec<Candidate> {
    let cam = Camera { position: Vec3::ZERO, target: Vec3::X, up: Vec3::Z, fov_deg: 60.0, width: 100, height: 100 };
    rates
        .iter()
        .enumerate()
        .map(|(i, &r)| Candidate {
            index: i,
            ring: 0,
            k: i,
            azimuth_deg: 0.0,
            elevation_deg: 0.0,
            camera: cam,
            visible_voxels: 0,
            visible_points: 0,
            structure_voxels: i,
            rate: r,
            consensus: None,
            selected: false,
            reason: String::new(),
            tile: None,
            underside: false,
        })
        .collect()
}

#[test]
fn fast_atan2_is_accurate_everywhere() {
    let mut worst = 0f32;
    for i in 0..100_000 {
        let t = i as f32 / 100_000.0 * std::f32::consts::TAU;
        for r in [1e-3f32, 1.0, 1e4] {
            let (y, x) = (t.sin() * r, t.cos() * r);
            worst = worst.max((atan2_fast(y, x) - y.atan2(x)).abs());
        }
    }
    assert!(worst < 3e-4, "max error {worst}");
    assert_eq!(atan2_fast(0.0, 0.0), 0.0);
}

#[test]
fn consensus_edge_cases() {
    assert_eq!(consensus(0.5, 0.5, 0.5), Some(1.0));
    assert_eq!(consensus(0.4, 0.5, 0.5), None);
    assert_eq!(consensus(0.5, 0.5, 0.7), Some(0.0));
    assert!((consensus(0.3, 0.5, 0.6).unwrap() - 2.0).abs() < 1e-12);
}

#[test]
fn similar_rates_select_every_other() {
    let p = ViewParams { candidates: 8, ..Default::default() };
    let mut c = cands_with(&[0.5, 0.51, 0.5, 0.49, 0.5, 0.5, 0.52, 0.5]);
    let s = select(&mut c, &p);
    assert_eq!(s.rule, SelectionRule::Uniform);
    assert_eq!(s.order.len(), 4);
    assert!(s.order.iter().all(|&i| i % 2 == 0));
}

#[test]
fn consensus_rule_and_order_start_at_the_best_view() {
    let p = ViewParams { candidates: 8, first_view: FirstView::Rate, ..Default::default() };
    //            0    1    2    3    4    5    6    7
    let rates = [0.1, 0.5, 0.6, 0.7, 0.65, 0.3, 0.05, 0.1];
    let mut c = cands_with(&rates);
    let s = select(&mut c, &p);
    assert_eq!(s.rule, SelectionRule::Consensus);
    // 1: |.5-.1|/|.5-.6| = 4 in band; 2: .1/.1 = 1; 3: .1/.05 = 2; 4: .05/.35 = .14 out; 5: .35/.25 = 1.4.
    assert_eq!(s.order, vec![3, 5, 1, 2], "highest rate first, then around the ring");
    assert!(c[4].reason.contains("outside"));
    assert!(c[0].reason.contains("r_threshold"));
    // Starting at the view that sees the most structure instead (here: the highest index).
    let mut c = cands_with(&rates);
    let s = select(&mut c, &ViewParams { first_view: FirstView::Structure, ..p });
    assert_eq!(s.order, vec![5, 1, 2, 3]);
}

#[test]
fn too_few_views_fall_back_to_spread_high_rates() {
    let p = ViewParams { candidates: 12, first_view: FirstView::Rate, ..Default::default() };
    let rates = [0.9, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.8];
    let mut c = cands_with(&rates);
    let s = select(&mut c, &p);
    assert!(s.fallback);
    assert_eq!(s.order.len(), 3);
    assert_eq!(s.order[0], 0, "view 0 is the clearest");
    let ks: Vec<usize> = s.order.clone();
    for a in &ks {
        for b in &ks {
            if a != b {
                let d = (*a as i64 - *b as i64).rem_euclid(12);
                assert!(d.min(12 - d) >= 3, "views {ks:?} are not spread");
            }
        }
    }
}

#[test]
fn cameras_project_their_target_to_the_image_centre_and_see_the_box() {
    let frame = BridgeFrame {
        center: Vec3::new(10.0, 5.0, 3.0),
        up: Vec3::Z,
        axis: Vec3::X,
        across: Vec3::Y,
        box_lo: Vec3::new(-40.0, -6.0, -4.0),
        box_hi: Vec3::new(40.0, 6.0, 4.0),
        height_range: (-4.0, 4.0),
    };
    let p = ViewParams::default();
    let cs = candidates(&frame, &p);
    assert_eq!(cs.len(), 20);
    for c in &cs {
        let (u, v, _) = c.camera.project(frame.center).unwrap();
        assert!((u - 512.0).abs() < 0.01 && (v - 384.0).abs() < 0.01, "{u} {v}");
        for corner in frame.corners() {
            let (u, v, _) = c.camera.project(corner).expect("in front");
            assert!((0.0..1024.0).contains(&u) && (0.0..768.0).contains(&v), "candidate {} misses corner: {u} {v}", c.index);
        }
        // Up in the world is up in the image.
        let (_, v_top, _) = c.camera.project(frame.center + Vec3::Z).unwrap();
        assert!(v_top < 384.0);
    }
    // Side views are on the ellipse's minor axis, end views on its major axis.
    let d0 = (cs[0].camera.position - frame.center).truncate().length();
    let d5 = (cs[5].camera.position - frame.center).truncate().length();
    assert!(d5 > d0, "end view {d5} farther than side view {d0}");
}

#[test]
fn visibility_rate_counts_points_on_the_lowest_envelope() {
    let frame = BridgeFrame {
        center: Vec3::ZERO,
        up: Vec3::Z,
        axis: Vec3::X,
        across: Vec3::Y,
        box_lo: Vec3::splat(-20.0),
        box_hi: Vec3::splat(20.0),
        height_range: (0.0, 5.0),
    };
    let mut pts = Vec::new();
    for i in 0..100 {
        for j in 0..100 {
            pts.push(Vec3::new(-10.0 + i as f32 * 0.2, -10.0 + j as f32 * 0.2, 0.0));
            // ground
        }
    }
    let n_ground = pts.len();
    for i in 0..50 {
        for j in 0..50 {
            pts.push(Vec3::new(5.0, -5.0 + i as f32 * 0.2, 1.0 + j as f32 * 0.1));
            // a wall standing on it
        }
    }
    let eye = Vec3::new(-40.0, 0.0, 10.0);
    let r = visibility_rate(&pts[..n_ground], eye, &frame, 5.0, 1.0, 0.3);
    assert!((r - 1.0).abs() < 1e-9, "flat ground is all cues: {r}");
    let r = visibility_rate(&pts, eye, &frame, 5.0, 1.0, 0.3);
    let want = n_ground as f64 / pts.len() as f64;
    assert!((r - want).abs() < 0.02, "wall points are not cues: {r} vs {want}");
    assert_eq!(visibility_rate(&[], eye, &frame, 5.0, 1.0, 0.3), 0.0);
}

#[test]
fn world_to_camera_matches_local_projection() {
    let cam = Camera { position: Vec3::new(-30.0, 2.0, 10.0), target: Vec3::new(5.0, 0.0, 1.0), up: Vec3::Z, fov_deg: 60.0, width: 640, height: 480 };
    let origin = DVec3::new(551234.0, 5412345.0, 10.0);
    let m = cam.world_to_camera(origin);
    let p = Vec3::new(3.0, -1.0, 2.0);
    let w = origin + p.as_dvec3();
    let c: Vec<f64> = (0..3).map(|r| m[r][0] * w.x + m[r][1] * w.y + m[r][2] * w.z + m[r][3]).collect();
    let local = cam.to_camera(p);
    for a in 0..3 {
        assert!((c[a] - local[a] as f64).abs() < 1e-4, "{c:?} vs {local}");
    }
}

#[test]
fn auto_size_respects_spacing_and_cell_cap() {
    let b = Aabb { min: Vec3::ZERO, max: Vec3::new(100.0, 30.0, 10.0) };
    let p = ViewParams::default();
    let l = auto_voxel_size(&b, 0.1, &p);
    assert!((l - 0.3).abs() < 1e-6, "{l}");
    let l = auto_voxel_size(&b, 0.001, &p);
    assert!((l - b.size().length() / 700.0).abs() < 1e-4, "{l}");
    // A kilometre-long bridge: the divisions bound alone makes a voxel larger than a railing;
    // `voxel_max_m` limits it, but never below the spacing's voxel.
    let long = Aabb { min: Vec3::ZERO, max: Vec3::new(1000.0, 30.0, 150.0) };
    assert!(auto_voxel_size(&long, 0.05, &p) > 1.4);
    let capped = ViewParams { voxel_max_m: Some(0.8), ..p.clone() };
    assert!((auto_voxel_size(&long, 0.05, &capped) - 0.8).abs() < 1e-6);
    assert!((auto_voxel_size(&long, 0.5, &capped) - 1.5).abs() < 1e-6, "3 spacings of 0.5 m");
    assert_eq!(auto_voxel_size(&b, 0.001, &capped), auto_voxel_size(&b, 0.001, &p), "a short bridge is below the cap");
    let huge = Aabb { min: Vec3::ZERO, max: Vec3::splat(10_000.0) };
    let l = auto_voxel_size(&huge, 0.001, &ViewParams { voxel_size: Some(0.01), ..p });
    let d = (huge.size() / l).floor() + Vec3::ONE;
    assert!((d.x as f64) * (d.y as f64) * (d.z as f64) <= MAX_CELLS as f64);
}

#[test]
fn auto_selection_keeps_the_papers_views_while_a_whole_bridge_view_resolves_thin_members() {
    let p = ViewParams::default();
    assert_eq!(p.selection, SelectionMode::Auto);
    // 1024 px wide views: a 140 m beam resolves 0.14 m per pixel, a 300 m suspension bridge 0.29.
    assert_eq!(SelectionMode::Auto.resolve(140.0, &p), SelectionMode::Paper);
    assert_eq!(SelectionMode::Auto.resolve(300.0, &p), SelectionMode::Coverage);
    // Wider views resolve more: the same 300 m bridge in 2048 px is 0.15 m per pixel.
    let wide = ViewParams { width: 2048, ..ViewParams::default() };
    assert_eq!(SelectionMode::Auto.resolve(300.0, &wide), SelectionMode::Paper);
    // An explicit rule is kept whatever the length.
    assert_eq!(SelectionMode::Paper.resolve(900.0, &p), SelectionMode::Paper);
    assert_eq!(SelectionMode::Coverage.resolve(10.0, &p), SelectionMode::Coverage);
}

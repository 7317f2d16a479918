//! The `views` outputs: views.json, candidates.json, view_NNN.png, view_NNN_index.npy.
//!
//! Shared by `bridgeseg views`, `segment --dump` and the service, so every front end
//! describes views the same way. Everything written here is deterministic (no timings,
//! no dates), so the same cloud and parameters give byte-identical files.

use std::path::Path;

use anyhow::Result;
use pipeline::cloud::PointCloud;
use pipeline::params::Params;
use pipeline::run::Multiview;
use pipeline::views::{Camera, Candidate};
use serde_json::{json, Value};

use crate::files;
use crate::imageio::{encode_npy_i32, encode_png};

fn world(cloud: &PointCloud, p: glam::Vec3) -> [f64; 3] {
    (cloud.origin + p.as_dvec3()).to_array()
}

fn camera_json(cloud: &PointCloud, c: &Camera) -> Value {
    json!({
        "position": world(cloud, c.position),
        "look_at": world(cloud, c.target),
        "up": c.up.to_array(),
        "fov_deg": c.fov_deg,
        "width": c.width,
        "height": c.height,
        "K": c.intrinsics(),
        "world_to_camera": c.world_to_camera(cloud.origin),
    })
}

fn candidate_json(cloud: &PointCloud, c: &Candidate) -> Value {
    json!({
        "candidate": c.index,
        "ring": c.ring,
        "k": c.k,
        "azimuth_deg": c.azimuth_deg,
        "elevation_deg": c.elevation_deg,
        "camera": camera_json(cloud, &c.camera),
        "visible_voxels": c.visible_voxels,
        "visible_points": c.visible_points,
        "structure_voxels": c.structure_voxels,
        "visibility_rate": c.rate,
        "consensus": c.consensus,
        "selected": c.selected,
        "reason": c.reason,
        "tile": c.tile,
        "underside": c.underside,
    })
}

/// The JSON of `bridgeseg views` (also served by GET /v1/scans/{id}/views).
pub fn views_json(cloud: &PointCloud, mv: &Multiview, params: &Params) -> Value {
    let views: Vec<Value> = mv
        .selection
        .order
        .iter()
        .enumerate()
        .map(|(i, &ci)| {
            let c = &mv.candidates[ci];
            let mut v = json!({
                "index": i,
                "candidate": ci,
                "azimuth_deg": c.azimuth_deg,
                "elevation_deg": c.elevation_deg,
                "visibility_rate": c.rate,
                "consensus": c.consensus,
                "visible_points": mv.views[i].visible.len(),
                "underside": c.underside,
                "image": format!("view_{i:03}.png"),
                "index_map": format!("view_{i:03}_index.npy"),
            });
            let cam = camera_json(cloud, &c.camera);
            for (k, val) in cam.as_object().expect("object") {
                v[k] = val.clone();
            }
            v
        })
        .collect();
    let f = &mv.frame;
    json!({
        "points": cloud.len(),
        "origin": cloud.origin.to_array(),
        "spacing": mv.spacing,
        "voxel_size": mv.voxel_size,
        "occupied_voxels": mv.occupied_voxels,
        "frame": {
            "center": world(cloud, f.center),
            "up": f.up.to_array(),
            "axis": f.axis.to_array(),
            "across": f.across.to_array(),
            "structure_box": {"min": f.box_lo.to_array(), "max": f.box_hi.to_array()},
        },
        "selection": {"rule": mv.selection.rule, "rate_cv": mv.selection.rate_cv, "fallback": mv.selection.fallback, "candidates": mv.selection.order, "structure_length_m": mv.frame.box_hi.x - mv.frame.box_lo.x, "metres_per_pixel": (mv.frame.box_hi.x - mv.frame.box_lo.x) / params.views.width as f32},
        "coverage": pipeline::views::Coverage::of_views(cloud.len(), &mv.views),
        "params": params,
        "views": views,
    })
}

/// The JSON of candidates.json.
pub fn candidates_json(cloud: &PointCloud, mv: &Multiview) -> Value {
    Value::Array(mv.candidates.iter().map(|c| candidate_json(cloud, c)).collect())
}

/// Write every `views` output into `dir`.
pub fn write_views(dir: &Path, cloud: &PointCloud, mv: &Multiview, params: &Params) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    files::write_bytes(&dir.join("views.json"), serde_json::to_string_pretty(&views_json(cloud, mv, params))?.as_bytes())?;
    files::write_bytes(&dir.join("candidates.json"), serde_json::to_string_pretty(&candidates_json(cloud, mv))?.as_bytes())?;
    for (i, v) in mv.views.iter().enumerate() {
        files::write_bytes(&dir.join(format!("view_{i:03}.png")), &encode_png(v.width, v.height, 3, &v.rgb)?)?;
        files::write_bytes(&dir.join(format!("view_{i:03}_index.npy")), &encode_npy_i32(v.height, v.width, &v.index))?;
    }
    Ok(())
}

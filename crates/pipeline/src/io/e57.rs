//! ASTM E57, the exchange format of terrestrial laser scanners (FARO Scene, Leica Cyclone,
//! Trimble RealWorks), read with the pure-Rust `e57` crate.
//!
//! Every scan (`data3D` entry) of the file is read and placed by its pose, so the scans of a
//! registered project come out in one frame; their points are concatenated in file order and
//! the attribute `scan_index` (u16) says which scan each came from. Cartesian and spherical
//! coordinates are both read (spherical ones converted). Points whose coordinates are marked
//! invalid, or hold only a direction (no range), are dropped and counted in a warning.
//! Intensity is kept normalised to 0..1 by the scan's intensity limits (attribute
//! `intensity`, f32), colour as `red`/`green`/`blue` (u8) scaled by the colour limits; a scan
//! without colour in a file where others have it gets black, with a warning.
//!
//! E57 stores XML and binary sections checked by CRC: a corrupt page or a truncated file is
//! an [`IoError::E57`] naming what failed. The decoder indexes by values read from the file,
//! so a panic inside it is caught and reported the same way, never taking the process down.

use std::io::{Read, Seek};

use crate::cloud::{origin_for, AttrData, Attribute, Format, PointCloud, ScalarType, SourceInfo};
use crate::geometry::{DVec3, Vec3};
use crate::io::{IoError, ReadOptions, Result};

fn e57_err(what: &str, e: impl std::fmt::Display) -> IoError {
    IoError::E57(format!("{what}: {e}"))
}

/// Read every scan of an E57 file.
pub fn read<R: Read + Seek>(r: R, opts: &ReadOptions) -> Result<PointCloud> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read_unguarded(r, opts))) {
        Ok(res) => res,
        Err(_) => Err(IoError::E57("the E57 decoder failed on corrupt data".into())),
    }
}

fn read_unguarded<R: Read + Seek>(r: R, opts: &ReadOptions) -> Result<PointCloud> {
    let mut reader = e57::E57Reader::new(r).map_err(|e| e57_err("cannot open the file", e))?;
    let scans = reader.pointclouds();
    let declared: u64 = scans.iter().map(|s| s.records).sum();
    if declared > opts.max_points {
        return Err(IoError::TooManyPoints { declared, max: opts.max_points });
    }
    if scans.is_empty() || declared == 0 {
        return Err(IoError::Empty);
    }
    let any_color = scans.iter().any(|s| s.has_color());
    let any_intensity = scans.iter().any(|s| s.has_intensity());
    let mut world: Vec<DVec3> = Vec::new();
    let mut scan_index: Vec<u16> = Vec::new();
    let mut intensity: Vec<f32> = Vec::new();
    let mut rgb: [Vec<u8>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let (mut invalid, mut direction_only) = (0u64, 0u64);
    let mut warnings = Vec::new();
    for (k, scan) in scans.iter().enumerate() {
        let name = scan.name.clone().unwrap_or_else(|| format!("scan {k}"));
        if any_color && !scan.has_color() {
            warnings.push(format!("{name} has no colour: its points are black"));
        }
        let mut points = reader.pointcloud_simple(scan).map_err(|e| e57_err(&name, e))?;
        points.apply_pose(true);
        points.spherical_to_cartesian(true);
        points.normalize_intensity(true);
        points.normalize_color(true);
        for p in points {
            let p = p.map_err(|e| e57_err(&format!("{name}: reading points"), e))?;
            let (x, y, z) = match p.cartesian {
                e57::CartesianCoordinate::Valid { x, y, z } => (x, y, z),
                e57::CartesianCoordinate::Direction { .. } => {
                    direction_only += 1;
                    continue;
                }
                e57::CartesianCoordinate::Invalid => {
                    invalid += 1;
                    continue;
                }
            };
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                invalid += 1;
                continue;
            }
            if world.len() as u64 >= opts.max_points {
                return Err(IoError::TooManyPoints { declared: world.len() as u64 + 1, max: opts.max_points });
            }
            world.push(DVec3::new(x, y, z));
            scan_index.push(k.min(u16::MAX as usize) as u16);
            if any_intensity {
                intensity.push(p.intensity.unwrap_or(0.0));
            }
            if any_color {
                let c = p.color.map_or([0.0; 3], |c| [c.red, c.green, c.blue]);
                for (ch, v) in rgb.iter_mut().zip(c) {
                    ch.push((v.clamp(0.0, 1.0) * 255.0).round() as u8);
                }
            }
        }
    }
    if invalid > 0 {
        warnings.push(format!("{invalid} points with invalid coordinates were dropped"));
    }
    if direction_only > 0 {
        warnings.push(format!("{direction_only} points without a range (direction only) were dropped"));
    }
    if world.is_empty() {
        return Err(IoError::Empty);
    }
    let origin = origin_for(world[0]);
    let points: Vec<Vec3> = world.iter().map(|w| (*w - origin).as_vec3()).collect();
    let mut attributes = Vec::new();
    if any_color {
        for (name, ch) in ["red", "green", "blue"].iter().zip(rgb) {
            attributes.push(Attribute { name: name.to_string(), data: AttrData::U8(ch) });
        }
    }
    if any_intensity {
        attributes.push(Attribute { name: "intensity".into(), data: AttrData::F32(intensity) });
    }
    attributes.push(Attribute { name: "scan_index".into(), data: AttrData::U16(scan_index) });
    let mut source = SourceInfo {
        format: Format::E57,
        detail: format!("E57, {} scan{}", scans.len(), if scans.len() == 1 { "" } else { "s" }),
        warnings,
        ..SourceInfo::generated(ScalarType::F64)
    };
    if let Some(lib) = reader.library_version() {
        source.comments.push(lib.to_string());
    }
    let mut cloud = PointCloud { origin, points, color: None, intensity: None, attributes, source };
    cloud.derive_views();
    Ok(cloud)
}

//! The point-cloud model: local f32 coordinates around an f64 origin, optional colour and
//! intensity views, and every other input property kept verbatim.
//!
//! # Where precision is kept, and why
//! Real scans are georeferenced (UTM, British National Grid: x ~ 5e5, y ~ 5e6). An f32 has a
//! 24-bit mantissa, so at y = 5e6 its spacing is 0.5 m: world coordinates can never be f32.
//! Every cloud therefore keeps an f64 [`PointCloud::origin`] and stores each point as an f32
//! offset from it ([`PointCloud::points`]). The readers convert in f64
//! (`(world - origin) as f32`), so the only rounding is the f32 rounding of the *offset*:
//! at most half an f32 ulp of the extent, i.e. <= 0.25 mm for offsets under 4 km and
//! <= 0.5 mm under 8 km. Writers add the origin back in f64 and emit doubles (PLY) or
//! rescaled integers (LAS) when the world coordinates are large. The round trip of
//! (551234.567, 5412345.678, 78.9) is tested to stay within 1 mm.
//!
//! # Attributes
//! Every vertex property other than x/y/z is kept in [`PointCloud::attributes`] with its
//! original name and scalar type, in input order, so that outputs carry the user's data back
//! unchanged. [`PointCloud::color`] and [`PointCloud::intensity`] are *derived* views of
//! those attributes (normalised for rendering); writers emit the attributes, not the views.
//!
//! Invariant: every per-point vector has `len()` entries, in input order.

use crate::geometry::{Aabb, DVec3, Vec3};
use crate::labels::Label;

/// Scalar types of stored properties (the PLY and LAS numeric types).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScalarType {
    /// int8 / char
    I8,
    /// uint8 / uchar
    U8,
    /// int16 / short
    I16,
    /// uint16 / ushort
    U16,
    /// int32 / int
    I32,
    /// uint32 / uint
    U32,
    /// int64 (LAS extra bytes only)
    I64,
    /// uint64 (LAS extra bytes only)
    U64,
    /// float32 / float
    F32,
    /// float64 / double
    F64,
}

impl ScalarType {
    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            ScalarType::I8 | ScalarType::U8 => 1,
            ScalarType::I16 | ScalarType::U16 => 2,
            ScalarType::I32 | ScalarType::U32 | ScalarType::F32 => 4,
            ScalarType::I64 | ScalarType::U64 | ScalarType::F64 => 8,
        }
    }

    /// True for f32/f64.
    pub fn is_float(self) -> bool {
        matches!(self, ScalarType::F32 | ScalarType::F64)
    }

    /// The PLY type name (int64/uint64 have none in the PLY spec; "int64"/"uint64" is the
    /// common extension that plyfile and Open3D read).
    pub fn ply_name(self) -> &'static str {
        match self {
            ScalarType::I8 => "char",
            ScalarType::U8 => "uchar",
            ScalarType::I16 => "short",
            ScalarType::U16 => "ushort",
            ScalarType::I32 => "int",
            ScalarType::U32 => "uint",
            ScalarType::I64 => "int64",
            ScalarType::U64 => "uint64",
            ScalarType::F32 => "float",
            ScalarType::F64 => "double",
        }
    }

    /// Parse a PLY type name (both the classic and the sized spellings).
    pub fn from_ply_name(s: &str) -> Option<ScalarType> {
        Some(match s {
            "char" | "int8" => ScalarType::I8,
            "uchar" | "uint8" => ScalarType::U8,
            "short" | "int16" => ScalarType::I16,
            "ushort" | "uint16" => ScalarType::U16,
            "int" | "int32" => ScalarType::I32,
            "uint" | "uint32" => ScalarType::U32,
            "int64" | "long" => ScalarType::I64,
            "uint64" | "ulong" => ScalarType::U64,
            "float" | "float32" => ScalarType::F32,
            "double" | "float64" => ScalarType::F64,
            _ => return None,
        })
    }
}

/// A column of per-point values in their original type.
#[derive(Clone, Debug, PartialEq)]
#[allow(missing_docs)]
pub enum AttrData {
    I8(Vec<i8>),
    U8(Vec<u8>),
    I16(Vec<i16>),
    U16(Vec<u16>),
    I32(Vec<i32>),
    U32(Vec<u32>),
    I64(Vec<i64>),
    U64(Vec<u64>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

/// Apply `$body` to the inner vector of an [`AttrData`], whatever its type.
macro_rules! with_attr {
    ($data:expr, $v:ident => $body:expr) => {
        match $data {
            AttrData::I8($v) => $body,
            AttrData::U8($v) => $body,
            AttrData::I16($v) => $body,
            AttrData::U16($v) => $body,
            AttrData::I32($v) => $body,
            AttrData::U32($v) => $body,
            AttrData::I64($v) => $body,
            AttrData::U64($v) => $body,
            AttrData::F32($v) => $body,
            AttrData::F64($v) => $body,
        }
    };
}
pub(crate) use with_attr;

impl AttrData {
    /// An empty column of type `ty` with room for `cap` values.
    pub fn with_capacity(ty: ScalarType, cap: usize) -> Self {
        match ty {
            ScalarType::I8 => AttrData::I8(Vec::with_capacity(cap)),
            ScalarType::U8 => AttrData::U8(Vec::with_capacity(cap)),
            ScalarType::I16 => AttrData::I16(Vec::with_capacity(cap)),
            ScalarType::U16 => AttrData::U16(Vec::with_capacity(cap)),
            ScalarType::I32 => AttrData::I32(Vec::with_capacity(cap)),
            ScalarType::U32 => AttrData::U32(Vec::with_capacity(cap)),
            ScalarType::I64 => AttrData::I64(Vec::with_capacity(cap)),
            ScalarType::U64 => AttrData::U64(Vec::with_capacity(cap)),
            ScalarType::F32 => AttrData::F32(Vec::with_capacity(cap)),
            ScalarType::F64 => AttrData::F64(Vec::with_capacity(cap)),
        }
    }

    /// The scalar type of the column.
    pub fn scalar_type(&self) -> ScalarType {
        match self {
            AttrData::I8(_) => ScalarType::I8,
            AttrData::U8(_) => ScalarType::U8,
            AttrData::I16(_) => ScalarType::I16,
            AttrData::U16(_) => ScalarType::U16,
            AttrData::I32(_) => ScalarType::I32,
            AttrData::U32(_) => ScalarType::U32,
            AttrData::I64(_) => ScalarType::I64,
            AttrData::U64(_) => ScalarType::U64,
            AttrData::F32(_) => ScalarType::F32,
            AttrData::F64(_) => ScalarType::F64,
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        with_attr!(self, v => v.len())
    }

    /// True when the column is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Value `i` as f64 (exact for every type but 64-bit integers above 2^53).
    #[allow(clippy::unnecessary_cast)] // the macro arm for F64 casts f64 to f64
    pub fn get_f64(&self, i: usize) -> f64 {
        with_attr!(self, v => v[i] as f64)
    }

    /// Append a value given as f64, converting with `as` (saturating for integers).
    pub fn push_f64(&mut self, x: f64) {
        match self {
            AttrData::I8(v) => v.push(x as i8),
            AttrData::U8(v) => v.push(x as u8),
            AttrData::I16(v) => v.push(x as i16),
            AttrData::U16(v) => v.push(x as u16),
            AttrData::I32(v) => v.push(x as i32),
            AttrData::U32(v) => v.push(x as u32),
            AttrData::I64(v) => v.push(x as i64),
            AttrData::U64(v) => v.push(x as u64),
            AttrData::F32(v) => v.push(x as f32),
            AttrData::F64(v) => v.push(x),
        }
    }

    /// Write value `i` as little-endian bytes.
    pub fn write_le(&self, i: usize, out: &mut Vec<u8>) {
        with_attr!(self, v => out.extend_from_slice(&v[i].to_le_bytes()))
    }

    /// The values at `idx`, in that order (for subsetting a cloud).
    pub fn select(&self, idx: &[usize]) -> AttrData {
        match self {
            AttrData::I8(v) => AttrData::I8(idx.iter().map(|&i| v[i]).collect()),
            AttrData::U8(v) => AttrData::U8(idx.iter().map(|&i| v[i]).collect()),
            AttrData::I16(v) => AttrData::I16(idx.iter().map(|&i| v[i]).collect()),
            AttrData::U16(v) => AttrData::U16(idx.iter().map(|&i| v[i]).collect()),
            AttrData::I32(v) => AttrData::I32(idx.iter().map(|&i| v[i]).collect()),
            AttrData::U32(v) => AttrData::U32(idx.iter().map(|&i| v[i]).collect()),
            AttrData::I64(v) => AttrData::I64(idx.iter().map(|&i| v[i]).collect()),
            AttrData::U64(v) => AttrData::U64(idx.iter().map(|&i| v[i]).collect()),
            AttrData::F32(v) => AttrData::F32(idx.iter().map(|&i| v[i]).collect()),
            AttrData::F64(v) => AttrData::F64(idx.iter().map(|&i| v[i]).collect()),
        }
    }

    /// Smallest and largest value as f64 (None when empty).
    pub fn min_max(&self) -> Option<(f64, f64)> {
        if self.is_empty() {
            return None;
        }
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for i in 0..self.len() {
            let x = self.get_f64(i);
            lo = lo.min(x);
            hi = hi.max(x);
        }
        Some((lo, hi))
    }
}

/// One named per-point property.
#[derive(Clone, Debug, PartialEq)]
pub struct Attribute {
    /// The property's name as in the input file.
    pub name: String,
    /// The values.
    pub data: AttrData,
}

/// The file format a cloud was read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Stanford PLY (ascii or binary).
    Ply,
    /// ASPRS LAS.
    Las,
    /// LASzip-compressed LAS.
    Laz,
    /// Delimited text: XYZ, TXT, CSV.
    Xyz,
    /// Leica PTS text.
    Pts,
    /// ASTM E57 (read only).
    E57,
}

impl Format {
    /// Guess from a file name's extension.
    pub fn from_extension(name: &str) -> Option<Format> {
        let ext = name.rsplit('.').next()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "ply" => Format::Ply,
            "las" => Format::Las,
            "laz" => Format::Laz,
            "xyz" | "txt" | "csv" | "asc" => Format::Xyz,
            "pts" => Format::Pts,
            "e57" => Format::E57,
            _ => return None,
        })
    }

    /// Lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            Format::Ply => "ply",
            Format::Las => "las",
            Format::Laz => "laz",
            Format::Xyz => "xyz",
            Format::Pts => "pts",
            Format::E57 => "e57",
        }
    }
}

/// What the reader learnt about the source, for writers and reports.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceInfo {
    /// The format read.
    pub format: Format,
    /// Format detail ("binary_little_endian 1.0", "LAS 1.4 point format 7", ...).
    pub detail: String,
    /// Scalar type of x/y/z in the source (LAS: I32, scaled).
    pub coord_type: ScalarType,
    /// LAS scale and offset per axis, when read from LAS/LAZ.
    pub las_transform: Option<[(f64, f64); 3]>,
    /// Header comments (PLY comment / obj_info lines).
    pub comments: Vec<String>,
    /// Things the reader dropped or repaired, for the user to see.
    pub warnings: Vec<String>,
    /// LAS/LAZ: the input's VLRs and EVLRs, verbatim (the coordinate system above all),
    /// except the Extra Bytes description, which the writer makes from the attributes, and
    /// LASzip's and COPC's records, which describe the input's encoding.
    pub las_records: Vec<LasRecord>,
    /// LAS/LAZ: GPS time was standard (adjusted) GPS time, global encoding bit 0.
    pub las_standard_gps_time: Option<bool>,
}

/// One LAS variable-length record (VLR) or extended one (EVLR), kept from the input.
#[derive(Clone, Debug, PartialEq)]
pub struct LasRecord {
    /// User id ("LASF_Projection", "LASF_Spec", a vendor's).
    pub user_id: String,
    /// Record id.
    pub record_id: u16,
    /// Description.
    pub description: String,
    /// Payload.
    pub data: Vec<u8>,
    /// Stored after the points (EVLR) rather than after the header.
    pub extended: bool,
}

/// The coordinate reference system a LAS/LAZ input declared.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Crs {
    /// OGC WKT (the LASF_Projection 2112 record), when present.
    pub wkt: Option<String>,
    /// The EPSG code of the WKT's outermost AUTHORITY / ID, when it has one.
    pub epsg: Option<u32>,
    /// GeoTIFF keys (LASF_Projection 34735) are present.
    pub geotiff: bool,
}

impl SourceInfo {
    /// Info for a cloud built in memory (synthetic scans, tests).
    pub fn generated(coord_type: ScalarType) -> Self {
        SourceInfo {
            format: Format::Ply,
            detail: "generated".into(),
            coord_type,
            las_transform: None,
            comments: Vec::new(),
            warnings: Vec::new(),
            las_records: Vec::new(),
            las_standard_gps_time: None,
        }
    }

    /// The coordinate system the input declared (LAS/LAZ CRS records), if any.
    pub fn crs(&self) -> Option<Crs> {
        let projection = |id: u16| self.las_records.iter().find(|r| r.user_id.trim_end_matches('\0') == "LASF_Projection" && r.record_id == id);
        let wkt = projection(2112).map(|r| String::from_utf8_lossy(&r.data).trim_end_matches('\0').trim().to_string()).filter(|w| !w.is_empty());
        let geotiff = projection(34735).is_some();
        if wkt.is_none() && !geotiff {
            return None;
        }
        let epsg = wkt.as_deref().and_then(outer_epsg);
        Some(Crs { wkt, epsg, geotiff })
    }
}

/// The EPSG code of a WKT's root node: its own `AUTHORITY["EPSG","n"]` (WKT1) or
/// `ID["EPSG",n]` (WKT2), a direct child of the outermost node (an authority nested deeper
/// belongs to a unit, a datum or one part of a compound system, and is not the system's).
fn outer_epsg(wkt: &str) -> Option<u32> {
    let bytes = wkt.as_bytes();
    let (mut depth, mut quoted, mut word_start) = (0usize, false, 0usize);
    for (i, &c) in bytes.iter().enumerate() {
        match c {
            b'"' => quoted = !quoted,
            _ if quoted => {}
            b'[' | b'(' => {
                let word = wkt[word_start..i].trim().to_ascii_uppercase();
                depth += 1;
                if depth == 2 && (word == "AUTHORITY" || word == "ID") {
                    let body = &wkt[i + 1..];
                    let mut parts = body.split(',');
                    let name = parts.next()?.trim().trim_matches('"');
                    let code: String = parts.next()?.chars().take_while(|c| *c != ']' && *c != ')').filter(|c| c.is_ascii_digit()).collect();
                    if name.eq_ignore_ascii_case("EPSG") {
                        return code.parse().ok();
                    }
                }
                word_start = i + 1;
            }
            b']' | b')' => {
                depth = depth.saturating_sub(1);
                word_start = i + 1;
            }
            b',' => word_start = i + 1,
            _ => {}
        }
    }
    None
}

#[cfg(test)]
mod crs_tests {
    use super::outer_epsg;

    #[test]
    fn the_epsg_code_is_the_root_systems_own() {
        assert_eq!(
            outer_epsg(r#"PROJCS["x",GEOGCS["g",AUTHORITY["EPSG","4258"]],UNIT["metre",1,AUTHORITY["EPSG","9001"]],AUTHORITY["EPSG","25832"]]"#),
            Some(25832)
        );
        // No authority of its own: the unit's is not the system's.
        assert_eq!(outer_epsg(r#"PROJCS["x",GEOGCS["g",AUTHORITY["EPSG","6152"]],UNIT["foot",0.3048,AUTHORITY["EPSG","9002"]]]"#), None);
        // A compound system without its own code.
        assert_eq!(outer_epsg(r#"COMPD_CS["c",PROJCS["p",AUTHORITY["EPSG","2903"]],VERTCS["v",AUTHORITY["EPSG","5703"]]]"#), None);
        assert_eq!(outer_epsg(r#"PROJCRS["ETRS89 / UTM 32N",BASEGEOGCRS["ETRS89",ID["EPSG",4258]],ID["EPSG",25832]]"#), Some(25832));
        assert_eq!(outer_epsg("not wkt"), None);
    }
}

/// A point cloud (see the module docs for the precision contract).
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud {
    /// World position of the local frame's origin.
    pub origin: DVec3,
    /// Local coordinates, metres, relative to `origin`, in input order.
    pub points: Vec<Vec3>,
    /// RGB per point, 8 bit, derived from the colour attributes (u16 shifted, floats in 0..1
    /// scaled by 255).
    pub color: Option<Vec<[u8; 3]>>,
    /// Intensity per point as read (raw value, not normalised), from the attribute named
    /// intensity / scalar_intensity / reflectance.
    pub intensity: Option<Vec<f32>>,
    /// Every property other than x, y, z, verbatim.
    pub attributes: Vec<Attribute>,
    /// Provenance.
    pub source: SourceInfo,
}

/// Names that hold red, green and blue, in the spellings seen in the wild.
const COLOR_NAMES: [[&str; 3]; 3] = [["red", "green", "blue"], ["r", "g", "b"], ["diffuse_red", "diffuse_green", "diffuse_blue"]];

/// Names that hold intensity.
const INTENSITY_NAMES: [&str; 5] = ["intensity", "scalar_intensity", "scalar_Intensity", "reflectance", "i"];

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// World coordinates of point `i`, in f64.
    pub fn world(&self, i: usize) -> DVec3 {
        self.origin + self.points[i].as_dvec3()
    }

    /// Bounds in the local frame.
    pub fn bounds(&self) -> Aabb {
        Aabb::of_points(&self.points)
    }

    /// Bounds in world coordinates: (min, max).
    pub fn world_bounds(&self) -> (DVec3, DVec3) {
        let b = self.bounds();
        (self.origin + b.min.as_dvec3(), self.origin + b.max.as_dvec3())
    }

    /// The attribute called `name`, if any (exact match first, then case-insensitive).
    pub fn attribute(&self, name: &str) -> Option<&Attribute> {
        self.attributes.iter().find(|a| a.name == name).or_else(|| self.attributes.iter().find(|a| a.name.eq_ignore_ascii_case(name)))
    }

    /// Per-point labels from the attribute `field` (usually "label"), if it exists and holds
    /// integers in 0..=255.
    pub fn labels_from(&self, field: &str) -> Option<Vec<Label>> {
        let a = self.attribute(field)?;
        if let AttrData::U8(v) = &a.data {
            return Some(Label::from_ids(v));
        }
        let (lo, hi) = a.data.min_max()?;
        if lo < 0.0 || hi > 255.0 {
            return None;
        }
        let mut out = Vec::with_capacity(a.data.len());
        for i in 0..a.data.len() {
            let x = a.data.get_f64(i);
            if x.fract() != 0.0 {
                return None;
            }
            out.push(Label::from_id(x as u8));
        }
        Some(out)
    }

    /// Remove an attribute by exact name, returning it.
    pub fn take_attribute(&mut self, name: &str) -> Option<Attribute> {
        let i = self.attributes.iter().position(|a| a.name == name)?;
        Some(self.attributes.remove(i))
    }

    /// Set (replace or append) an attribute.
    pub fn set_attribute(&mut self, name: &str, data: AttrData) {
        assert_eq!(data.len(), self.len(), "attribute {name} has the wrong length");
        if let Some(a) = self.attributes.iter_mut().find(|a| a.name == name) {
            a.data = data;
        } else {
            self.attributes.push(Attribute { name: name.to_string(), data });
        }
    }

    /// Recompute [`PointCloud::color`] and [`PointCloud::intensity`] from the attributes.
    ///
    /// Colour channels in u8 are used as is, u16 are shifted right by 8; floats in 0..1 are
    /// scaled by 255; other columns are taken as 0..255, or as 16-bit values when any value
    /// exceeds 255.
    pub fn derive_views(&mut self) {
        self.color = None;
        for names in COLOR_NAMES {
            let chans: Vec<&Attribute> = names.iter().filter_map(|n| self.attributes.iter().find(|a| a.name.eq_ignore_ascii_case(n))).collect();
            if chans.len() == 3 {
                let n = self.points.len();
                let mut rgb = vec![[0u8; 3]; n];
                for (c, a) in chans.iter().enumerate() {
                    fill_channel(&a.data, c, &mut rgb);
                }
                self.color = Some(rgb);
                break;
            }
        }
        self.intensity = INTENSITY_NAMES
            .iter()
            .find_map(|n| self.attributes.iter().find(|a| a.name == *n).map(|a| (0..a.data.len()).map(|i| a.data.get_f64(i) as f32).collect()));
    }

    /// A new cloud with the points at `idx` (in that order), all attributes subset alike.
    pub fn select(&self, idx: &[usize]) -> PointCloud {
        PointCloud {
            origin: self.origin,
            points: idx.iter().map(|&i| self.points[i]).collect(),
            color: self.color.as_ref().map(|c| idx.iter().map(|&i| c[i]).collect()),
            intensity: self.intensity.as_ref().map(|c| idx.iter().map(|&i| c[i]).collect()),
            attributes: self.attributes.iter().map(|a| Attribute { name: a.name.clone(), data: a.data.select(idx) }).collect(),
            source: self.source.clone(),
        }
    }
}

fn fill_channel(data: &AttrData, c: usize, rgb: &mut [[u8; 3]]) {
    match data {
        AttrData::U8(v) => {
            for (o, &x) in rgb.iter_mut().zip(v) {
                o[c] = x;
            }
        }
        AttrData::U16(v) => {
            for (o, &x) in rgb.iter_mut().zip(v) {
                o[c] = (x >> 8) as u8;
            }
        }
        _ => {
            // Floats in 0..1 (PLY convention), else 0..255, else 16-bit values.
            let hi = data.min_max().map(|m| m.1).unwrap_or(0.0);
            let scale = if data.scalar_type().is_float() && hi <= 1.0 + 1e-6 {
                255.0
            } else if hi <= 255.0 {
                1.0
            } else {
                1.0 / 257.0
            };
            for (i, o) in rgb.iter_mut().enumerate() {
                o[c] = (data.get_f64(i) * scale).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// Choose the origin for a cloud whose first finite point is `p`: each component whose
/// magnitude is at least 4096 m is rounded to the metre; smaller ones stay 0 so that
/// clouds in a local frame keep their coordinates exactly (an f32 of a small coordinate
/// converts to f64 and back without change).
pub fn origin_for(p: DVec3) -> DVec3 {
    let pick = |x: f64| if x.abs() >= 4096.0 { x.round() } else { 0.0 };
    DVec3::new(pick(p.x), pick(p.y), pick(p.z))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> PointCloud {
        PointCloud {
            origin: DVec3::new(551234.0, 5412345.0, 0.0),
            points: vec![Vec3::new(0.567, 0.678, 78.9), Vec3::new(1.0, 2.0, 3.0)],
            color: None,
            intensity: None,
            attributes: vec![
                Attribute { name: "red".into(), data: AttrData::F32(vec![0.0, 1.0]) },
                Attribute { name: "green".into(), data: AttrData::F32(vec![0.5, 0.25]) },
                Attribute { name: "blue".into(), data: AttrData::F32(vec![1.0, 0.0]) },
                Attribute { name: "scalar_intensity".into(), data: AttrData::U16(vec![100, 65535]) },
            ],
            source: SourceInfo::generated(ScalarType::F64),
        }
    }

    #[test]
    fn float_colours_scale_from_unit_range() {
        let mut c = tiny();
        c.derive_views();
        assert_eq!(c.color.as_ref().unwrap()[0], [0, 128, 255]);
        assert_eq!(c.color.as_ref().unwrap()[1], [255, 64, 0]);
        assert_eq!(c.intensity.as_ref().unwrap(), &vec![100.0, 65535.0]);
    }

    #[test]
    fn world_coordinates_keep_millimetres() {
        let c = tiny();
        let w = c.world(0);
        assert!((w.x - 551234.567).abs() < 1e-4, "{w:?}");
        assert!((w.y - 5412345.678).abs() < 1e-4, "{w:?}");
    }

    #[test]
    fn labels_from_integer_attributes_only() {
        let mut c = tiny();
        c.set_attribute("label", AttrData::I32(vec![1, 8]));
        assert_eq!(c.labels_from("label"), Some(Label::from_ids(&[1, 8])));
        c.set_attribute("label", AttrData::F32(vec![1.5, 8.0]));
        assert_eq!(c.labels_from("label"), None);
        c.set_attribute("label", AttrData::I32(vec![-1, 8]));
        assert_eq!(c.labels_from("label"), None);
    }

    #[test]
    fn origin_rounds_only_large_components() {
        let o = origin_for(DVec3::new(551234.567, -12.5, 5412345.678));
        assert_eq!(o, DVec3::new(551235.0, 0.0, 5412346.0));
    }

    #[test]
    fn select_subsets_every_column() {
        let mut c = tiny();
        c.derive_views();
        let s = c.select(&[1]);
        assert_eq!(s.len(), 1);
        assert_eq!(s.attributes[3].data, AttrData::U16(vec![65535]));
        assert_eq!(s.color.unwrap()[0], [255, 64, 0]);
    }
}

//! ASPRS LAS 1.0-1.4 and LAZ, through the `las` crate (with its `laz` feature).
//!
//! Reading: scale and offset are applied in f64 by `las`; the result goes to local f32
//! around the cloud origin like every other format. Kept as attributes (names as laspy
//! spells them): intensity, return_number, number_of_returns, scan_direction_flag,
//! edge_of_flight_line, classification, classification_flags (bit 0 synthetic, 1 key point,
//! 2 withheld, 3 overlap), scan_angle (degrees), user_data, point_source_id, gps_time,
//! red/green/blue (u16), nir, scanner_channel (extended formats), and every field that
//! the Extra Bytes VLR describes, under its own name and type.
//!
//! Writing: LAS 1.4, point format 6 (7 with RGB, 8 with NIR), because only formats 6..=10
//! hold classification codes above 31. Classification comes from the labels through
//! [`LasClassMap`](crate::labels::LasClassMap). Attributes without a LAS field are written
//! as extra bytes with an Extra Bytes VLR, so PLY scalar fields survive a trip through LAS.
//! When the source was LAS, its scale and offset are reused so integer coordinates round-trip.

use std::io::{Read, Seek, Write};

use las::point::{Classification, ScanDirection};
use las::{Builder, Color, Point, PointDataBuilder, Transform, Vector, Vlr};

use crate::cloud::LasRecord;

use crate::cloud::{origin_for, AttrData, Attribute, Format, PointCloud, ScalarType, SourceInfo};
use crate::geometry::{DVec3, Vec3};
use crate::io::{IoError, ReadOptions, Result, WriteOptions};

/// Most points decoded per batch.
const BATCH: u64 = 1 << 16;
/// Target size of one decode batch in bytes.
const BATCH_BYTES: u64 = 4 << 20;

fn las_err(e: las::Error) -> IoError {
    match e {
        las::Error::Io(e) => IoError::Io(e),
        e => IoError::Las(e.to_string()),
    }
}

/// One scalar column described by the Extra Bytes VLR (arrays are split into `name_k`).
#[derive(Clone, Debug)]
struct ExtraField {
    name: String,
    ty: ScalarType,
    offset: usize,
}

/// LAS 1.4 R15 Table 24: data_type codes 1..=10.
fn eb_type(code: u8) -> Option<ScalarType> {
    Some(match code {
        1 => ScalarType::U8,
        2 => ScalarType::I8,
        3 => ScalarType::U16,
        4 => ScalarType::I16,
        5 => ScalarType::U32,
        6 => ScalarType::I32,
        7 => ScalarType::U64,
        8 => ScalarType::I64,
        9 => ScalarType::F32,
        10 => ScalarType::F64,
        _ => return None,
    })
}

fn eb_code(t: ScalarType) -> u8 {
    match t {
        ScalarType::U8 => 1,
        ScalarType::I8 => 2,
        ScalarType::U16 => 3,
        ScalarType::I16 => 4,
        ScalarType::U32 => 5,
        ScalarType::I32 => 6,
        ScalarType::U64 => 7,
        ScalarType::I64 => 8,
        ScalarType::F32 => 9,
        ScalarType::F64 => 10,
    }
}

/// Records the writer makes itself or that describe the input's encoding, not its data: the
/// Extra Bytes description (rewritten from the attributes), LASzip's (LAZ outputs get their
/// own) and COPC's (the output is not a COPC file).
fn written_by_us(v: &Vlr) -> bool {
    let user = v.user_id.trim_end_matches('\0');
    (user == "LASF_Spec" && v.record_id == 4) || user == "laszip encoded" || user.eq_ignore_ascii_case("copc")
}

/// ASPRS names of the standard classes 0..=18 (LAS 1.4 R15, Table 17), at most 15 bytes.
const ASPRS_CLASSES: [&str; 19] = [
    "never classed",
    "unclassified",
    "ground",
    "low vegetation",
    "medium veg.",
    "high vegetation",
    "building",
    "low point",
    "model key-point",
    "water",
    "rail",
    "road surface",
    "overlap",
    "wire guard",
    "wire conductor",
    "transm. tower",
    "wire connector",
    "bridge deck",
    "high noise",
];

/// The Classification Lookup VLR (LASF_Spec 0): 256 records of a class number and a 15-byte
/// name: bridgeseg's classes under their codes (`other` keeps the ASPRS name of its code),
/// the ASPRS names for the other standard codes, blank names elsewhere.
fn class_lookup(map: &crate::labels::LasClassMap) -> Vec<u8> {
    let mut out = Vec::with_capacity(256 * 16);
    for code in 0..=255u8 {
        let name = match map.label(code) {
            Some(l) if l != crate::labels::OTHER => crate::labels::CLASS_NAMES[l.index()],
            _ => ASPRS_CLASSES.get(code as usize).copied().unwrap_or(""),
        };
        let mut rec = [0u8; 16];
        rec[0] = code;
        let n = name.len().min(15);
        rec[1..1 + n].copy_from_slice(&name.as_bytes()[..n]);
        out.extend_from_slice(&rec);
    }
    out
}

/// Parse the Extra Bytes VLR (user "LASF_Spec", record 4; 192 bytes per field).
///
/// Types 1..=10 are scalars; the deprecated 11..=30 are 2- and 3-element arrays of them;
/// type 0 is `options` undocumented bytes. Each element becomes its own column.
fn extra_fields(vlrs: &[&Vlr], total: usize, warnings: &mut Vec<String>) -> Vec<ExtraField> {
    let Some(vlr) = vlrs.iter().find(|v| v.user_id.trim_end_matches('\0') == "LASF_Spec" && v.record_id == 4) else {
        if total > 0 {
            warnings.push(format!("{total} undescribed extra bytes per point were dropped"));
        }
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut offset = 0usize;
    for d in vlr.data.chunks_exact(192) {
        let code = d[2];
        let options = d[3];
        let raw_name = &d[4..36];
        let end = raw_name.iter().position(|&b| b == 0).unwrap_or(32);
        let mut name: String = String::from_utf8_lossy(&raw_name[..end]).trim().replace(' ', "_");
        if name.is_empty() {
            name = format!("extra_{offset}");
        }
        let (ty, count) = match code {
            0 => (ScalarType::U8, options as usize),
            1..=30 => (eb_type((code - 1) % 10 + 1).expect("1..=10"), (code as usize - 1) / 10 + 1),
            _ => {
                warnings.push(format!("extra-bytes field {name:?} has unknown type {code}; the remaining extra bytes were dropped"));
                break;
            }
        };
        if offset + ty.size() * count > total {
            warnings.push(format!("extra-bytes field {name:?} runs past the record and was dropped"));
            break;
        }
        for k in 0..count {
            let n = if count == 1 { name.clone() } else { format!("{name}_{k}") };
            out.push(ExtraField { name: n, ty, offset: offset + k * ty.size() });
        }
        offset += ty.size() * count;
    }
    out
}

/// Refuse extended VLRs that claim more bytes than the file holds, before `las` sizes a
/// buffer by their 64-bit length (found by fuzzing: a 0x4c00000000000000-byte allocation).
fn check_evlrs<R: Read + Seek>(r: &mut R, start: u64, len: u64) -> Result<()> {
    let mut head = [0u8; 247];
    let mut got = 0;
    while got < head.len() {
        match r.read(&mut head[got..])? {
            0 => break,
            n => got += n,
        }
    }
    let (major, minor) = (head[24], head[25]);
    // `las` reads the EVLR fields whenever the version is 1.4 or later, whatever the
    // declared header size, so check them under the same condition.
    if got < 247 || (major, minor) < (1, 4) {
        return Ok(()); // no EVLRs before LAS 1.4; `las` reports short headers itself
    }
    let first = u64::from_le_bytes(head[235..243].try_into().expect("8 bytes"));
    let count = u32::from_le_bytes(head[243..247].try_into().expect("4 bytes")) as u64;
    if count == 0 {
        return Ok(());
    }
    let bad = |what: String| IoError::Las(format!("corrupt file: {what}"));
    if count.saturating_mul(60) > len {
        return Err(bad(format!("{count} extended VLRs cannot fit in {len} bytes")));
    }
    let mut pos = first;
    for k in 0..count {
        if pos.saturating_add(60) > len {
            return Err(bad(format!("extended VLR {k} starts past the end of the file")));
        }
        r.seek(std::io::SeekFrom::Start(start + pos + 20))?;
        let mut b = [0u8; 8];
        r.read_exact(&mut b)?;
        let size = u64::from_le_bytes(b);
        pos = pos.saturating_add(60).saturating_add(size);
        if pos > len {
            return Err(bad(format!("extended VLR {k} declares {size} bytes, beyond the end of the file")));
        }
    }
    Ok(())
}

/// Refuse a LAZ chunk table that claims more chunks than its bytes can hold, before `laz`
/// reserves a vector by that count (found by fuzzing: a 48 GB allocation). Each entry takes
/// at least a bit of the arithmetic-coded table, so chunks <= 8 x table bytes.
fn check_laz_chunk_table<R: Read + Seek>(r: &mut R, start: u64, len: u64) -> Result<()> {
    let mut head = [0u8; 105];
    r.seek(std::io::SeekFrom::Start(start))?;
    if r.read_exact(&mut head).is_err() || head[104] & 0xC0 == 0 {
        return Ok(()); // not compressed (or too short: `las` reports that)
    }
    let data = u32::from_le_bytes(head[96..100].try_into().expect("4 bytes")) as u64;
    let read_i64 = |r: &mut R, at: u64| -> Option<i64> {
        r.seek(std::io::SeekFrom::Start(start + at)).ok()?;
        let mut b = [0u8; 8];
        r.read_exact(&mut b).ok()?;
        Some(i64::from_le_bytes(b))
    };
    let Some(mut table) = read_i64(r, data) else { return Ok(()) };
    if table <= data as i64 && len >= 8 {
        table = read_i64(r, len - 8).unwrap_or(-1);
    }
    if table <= data as i64 {
        return Ok(()); // no chunk table: `laz` reports or scans
    }
    let table = table as u64;
    let bad = |what: String| IoError::Las(format!("corrupt LAZ file: {what}"));
    if table.saturating_add(8) > len {
        return Err(bad(format!("the chunk table offset {table} is past the end of the file ({len} bytes)")));
    }
    r.seek(std::io::SeekFrom::Start(start + table + 4))?;
    let mut b = [0u8; 4];
    r.read_exact(&mut b)?;
    let chunks = u32::from_le_bytes(b) as u64;
    if chunks > (len - table - 8).saturating_mul(8) {
        return Err(bad(format!("the chunk table claims {chunks} chunks in {} bytes", len - table - 8)));
    }
    Ok(())
}

fn flags(p: &Point) -> u8 {
    p.is_synthetic as u8 | (p.is_key_point as u8) << 1 | (p.is_withheld as u8) << 2 | (p.is_overlap as u8) << 3
}

/// Read LAS or LAZ.
///
/// The `las`/`laz` decoders index tables by values read from the file and can panic on
/// corrupt data (found by fuzzing: an out-of-bounds index in laz's arithmetic decoder). Such a
/// panic is caught here and reported as [`IoError::Las`]: untrusted input must never take
/// the process down.
pub fn read<R: Read + Seek + Send + Sync + 'static>(r: R, opts: &ReadOptions) -> Result<PointCloud> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read_unguarded(r, opts))) {
        Ok(res) => res,
        Err(_) => Err(IoError::Las("the LAS/LAZ decoder failed on corrupt data".into())),
    }
}

fn read_unguarded<R: Read + Seek + Send + Sync + 'static>(mut r: R, opts: &ReadOptions) -> Result<PointCloud> {
    let start = r.stream_position()?;
    let stream_len = r.seek(std::io::SeekFrom::End(0))? - start;
    r.seek(std::io::SeekFrom::Start(start))?;
    check_evlrs(&mut r, start, stream_len)?;
    check_laz_chunk_table(&mut r, start, stream_len)?;
    r.seek(std::io::SeekFrom::Start(start))?;
    let mut reader = las::Reader::new(r).map_err(las_err)?;
    let header = reader.header().clone();
    let declared = header.number_of_points();
    if declared > opts.max_points {
        return Err(IoError::TooManyPoints { declared, max: opts.max_points });
    }
    if declared == 0 {
        return Err(IoError::Empty);
    }
    let fmt = *header.point_format();
    let record_len = fmt.len().max(1) as u64;
    if !fmt.is_compressed && declared.saturating_mul(record_len) > stream_len {
        // Uncompressed records have a fixed size: a short file is known before reading it.
        return Err(IoError::Truncated { format: "LAS", what: "points".into(), declared, actual: stream_len / record_len });
    }
    // Decode buffers stay near 4 MiB whatever the record length the header claims.
    let batch = (BATCH_BYTES / record_len).clamp(1, BATCH);
    let mut warnings = Vec::new();
    let vlrs: Vec<&Vlr> = header.all_vlrs().collect();
    let extras = extra_fields(&vlrs, fmt.extra_bytes as usize, &mut warnings);
    let version = header.version();
    let fmt_id = fmt.to_u8().unwrap_or(255);

    let u8col = || AttrData::U8(Vec::new());
    let u16col = || AttrData::U16(Vec::new());
    let mut cols: Vec<(&str, AttrData)> = vec![
        ("intensity", u16col()),
        ("return_number", u8col()),
        ("number_of_returns", u8col()),
        ("scan_direction_flag", u8col()),
        ("edge_of_flight_line", u8col()),
        ("classification", u8col()),
        ("classification_flags", u8col()),
        ("scan_angle", AttrData::F32(Vec::new())),
        ("user_data", u8col()),
        ("point_source_id", u16col()),
    ];
    if fmt.is_extended {
        cols.push(("scanner_channel", u8col()));
    }
    if fmt.has_gps_time {
        cols.push(("gps_time", AttrData::F64(Vec::new())));
    }
    if fmt.has_color {
        cols.extend([("red", u16col()), ("green", u16col()), ("blue", u16col())]);
    }
    if fmt.has_nir {
        cols.push(("nir", u16col()));
    }
    let mut extra_cols: Vec<(usize, AttrData)> = extras.iter().enumerate().map(|(i, f)| (i, AttrData::with_capacity(f.ty, 0))).collect();

    // Origin at the centre of the header bounds (halves the largest local offset compared
    // with the first point); the first point when the header bounds are not usable.
    let hb = header.bounds();
    let centre = (DVec3::new(hb.min.x, hb.min.y, hb.min.z) + DVec3::new(hb.max.x, hb.max.y, hb.max.z)) * 0.5;
    let mut origin: Option<DVec3> = (centre.is_finite() && hb.min.x <= hb.max.x).then(|| origin_for(centre));
    let mut points: Vec<Vec3> = Vec::new();
    let mut bad = 0u64;
    let mut first_bad = 0u64;
    let mut pd = PointDataBuilder::new().for_header(&header).build();
    let mut total = 0u64;
    while total < declared {
        let want = batch.min(declared - total);
        let n = match reader.fill_points(want, &mut pd) {
            Ok(n) => n,
            Err(las::Error::Io(e)) if e.kind() == std::io::ErrorKind::UnexpectedEof => 0,
            Err(e) => return Err(las_err(e)),
        };
        if n == 0 {
            return Err(IoError::Truncated { format: "LAS", what: "points".into(), declared, actual: total });
        }
        for p in pd.points() {
            let p = p.map_err(las_err)?;
            let w = DVec3::new(p.x, p.y, p.z);
            if !w.is_finite() {
                if bad == 0 {
                    first_bad = points.len() as u64;
                }
                bad += 1;
            }
            let o = *origin.get_or_insert_with(|| if w.is_finite() { origin_for(w) } else { DVec3::ZERO });
            points.push((w - o).as_vec3());
            let mut k = 0;
            let mut push = |v: f64| {
                cols[k].1.push_f64(v);
                k += 1;
            };
            push(p.intensity as f64);
            push(p.return_number as f64);
            push(p.number_of_returns as f64);
            push((p.scan_direction == ScanDirection::LeftToRight) as u8 as f64);
            push(p.is_edge_of_flight_line as u8 as f64);
            push(u8::from(p.classification) as f64);
            push(flags(&p) as f64);
            push(p.scan_angle as f64);
            push(p.user_data as f64);
            push(p.point_source_id as f64);
            if fmt.is_extended {
                push(p.scanner_channel as f64);
            }
            if fmt.has_gps_time {
                push(p.gps_time.unwrap_or(0.0));
            }
            if fmt.has_color {
                let c = p.color.unwrap_or_default();
                push(c.red as f64);
                push(c.green as f64);
                push(c.blue as f64);
            }
            if fmt.has_nir {
                push(p.nir.unwrap_or(0) as f64);
            }
            for (fi, col) in extra_cols.iter_mut() {
                let f = &extras[*fi];
                let b = p.extra_bytes.get(f.offset..f.offset + f.ty.size()).unwrap_or(&[0u8; 8][..f.ty.size()]);
                col.push_f64(le_value(b, f.ty));
            }
        }
        total += n;
    }
    if bad > 0 {
        return Err(IoError::NonFiniteCoordinates { count: bad, first: first_bad });
    }
    let mut attributes: Vec<Attribute> = cols.into_iter().map(|(name, data)| Attribute { name: name.to_string(), data }).collect();
    for (fi, data) in extra_cols {
        let mut name = extras[fi].name.clone();
        if attributes.iter().any(|a| a.name == name) {
            name = format!("extra_{name}");
        }
        attributes.push(Attribute { name, data });
    }
    let t = header.transforms();
    let format = if fmt.is_compressed { Format::Laz } else { Format::Las };
    let mut cloud = PointCloud {
        origin: origin.unwrap_or(DVec3::ZERO),
        points,
        color: None,
        intensity: None,
        attributes,
        source: SourceInfo {
            format,
            detail: format!("LAS {}.{} point format {}", version.major, version.minor, fmt_id),
            coord_type: ScalarType::I32,
            las_transform: Some([(t.x.scale, t.x.offset), (t.y.scale, t.y.offset), (t.z.scale, t.z.offset)]),
            comments: vec![header.system_identifier().trim_end_matches('\0').to_string(), header.generating_software().trim_end_matches('\0').to_string()]
                .into_iter()
                .filter(|s| !s.trim().is_empty())
                .collect(),
            warnings,
            las_records: header
                .vlrs()
                .iter()
                .map(|v| (v, false))
                .chain(header.evlrs().iter().map(|v| (v, true)))
                .filter(|(v, _)| !written_by_us(v))
                .map(|(v, extended)| LasRecord {
                    user_id: v.user_id.trim_end_matches('\0').to_string(),
                    record_id: v.record_id,
                    description: v.description.trim_end_matches('\0').to_string(),
                    data: v.data.clone(),
                    extended,
                })
                .collect(),
            las_standard_gps_time: Some(header.gps_time_type() == las::GpsTimeType::Standard),
        },
    };
    cloud.derive_views();
    Ok(cloud)
}

fn le_value(b: &[u8], t: ScalarType) -> f64 {
    let mut a = [0u8; 8];
    a[..b.len().min(8)].copy_from_slice(&b[..b.len().min(8)]);
    match t {
        ScalarType::U8 => a[0] as f64,
        ScalarType::I8 => a[0] as i8 as f64,
        ScalarType::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
        ScalarType::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
        ScalarType::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
        ScalarType::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
        ScalarType::U64 => u64::from_le_bytes(a) as f64,
        ScalarType::I64 => i64::from_le_bytes(a) as f64,
        ScalarType::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
        ScalarType::F64 => f64::from_le_bytes(a),
    }
}

/// Attribute names the writer maps to standard LAS fields (so they are not extra bytes).
const STANDARD: [&str; 17] = [
    "intensity",
    "return_number",
    "number_of_returns",
    "scan_direction_flag",
    "edge_of_flight_line",
    "classification",
    "classification_flags",
    "scan_angle",
    "user_data",
    "point_source_id",
    "scanner_channel",
    "gps_time",
    "red",
    "green",
    "blue",
    "nir",
    "label",
];

/// Write LAS 1.4 (or LAZ when `compress`).
pub fn write<W: Write + Seek + Send + Sync + 'static>(
    w: W,
    cloud: &PointCloud,
    labels: Option<&[crate::labels::Label]>,
    opts: &WriteOptions,
    compress: bool,
) -> Result<W> {
    let n = cloud.len();
    let fmtname = if compress { "laz" } else { "las" };
    if let Some(l) = labels {
        if l.len() != n {
            return Err(IoError::Unwritable { format: fmtname, reason: format!("{} labels for {} points", l.len(), n) });
        }
    }
    let owned_labels;
    let labels = match labels {
        Some(l) => Some(l),
        None => {
            owned_labels = cloud.labels_from("label");
            owned_labels.as_deref()
        }
    };
    let get = |name: &str| cloud.attributes.iter().find(|a| a.name == name);
    let has_nir = get("nir").is_some();
    let has_color = cloud.color.is_some();
    let fmt_id = if has_nir {
        8
    } else if has_color {
        7
    } else {
        6
    };
    let mut fmt = las::point::Format::new(fmt_id).map_err(las_err)?;
    // Formats 6..=10 always carry gps_time (0 when the source had none).

    // Extra bytes: every attribute without a LAS field.
    let extras: Vec<&Attribute> = cloud
        .attributes
        .iter()
        .filter(|a| !STANDARD.contains(&a.name.as_str()))
        .filter(|a| {
            !(has_color
                && ["r", "g", "b", "diffuse_red", "diffuse_green", "diffuse_blue"].contains(&a.name.to_ascii_lowercase().as_str())
                && get("red").is_none())
        })
        .collect();
    let mut eb_data = Vec::new();
    let mut eb_size = 0usize;
    for a in &extras {
        let mut d = [0u8; 192];
        d[2] = eb_code(a.data.scalar_type());
        let name = a.name.as_bytes();
        let len = name.len().min(31);
        d[4..4 + len].copy_from_slice(&name[..len]);
        let desc = b"kept by bridgeseg";
        d[160..160 + desc.len()].copy_from_slice(desc);
        eb_data.extend_from_slice(&d);
        eb_size += a.data.scalar_type().size();
    }
    if eb_size > u16::MAX as usize {
        return Err(IoError::Unwritable { format: fmtname, reason: "too many extra attributes for one LAS record".into() });
    }
    fmt.extra_bytes = eb_size as u16;
    fmt.is_compressed = compress;

    let mut b = Builder::from((1, 4));
    b.point_format = fmt;
    b.generating_software = format!("bridgeseg {}", env!("CARGO_PKG_VERSION"));
    b.system_identifier = "bridgeseg".into();
    let (lo, hi) = cloud.world_bounds();
    let mid = (lo + hi) * 0.5;
    let t = match cloud.source.las_transform {
        Some(t) => t,
        None => {
            // 0.1 mm resolution; offset near the data keeps the i32 range (+-214 km).
            let o = origin_for(mid);
            [(1e-4, o.x), (1e-4, o.y), (1e-4, o.z)]
        }
    };
    // Check the i32 range; fall back to coarser scales if the extent is huge.
    let mut tr = [Transform { scale: t[0].0, offset: t[0].1 }, Transform { scale: t[1].0, offset: t[1].1 }, Transform { scale: t[2].0, offset: t[2].1 }];
    for (axis, tr) in tr.iter_mut().enumerate() {
        let ext = (lo[axis] - tr.offset).abs().max((hi[axis] - tr.offset).abs());
        while ext / tr.scale > i32::MAX as f64 * 0.99 {
            tr.scale *= 10.0;
        }
    }
    b.transforms = Vector { x: tr[0], y: tr[1], z: tr[2] };
    if !eb_data.is_empty() {
        b.vlrs.push(Vlr { user_id: "LASF_Spec".into(), record_id: 4, description: "Extra Bytes".into(), data: eb_data });
    }
    // The input's records, verbatim (CRS above all); when labels are written, the
    // Classification Lookup is ours.
    let is_lookup = |r: &LasRecord| r.user_id == "LASF_Spec" && r.record_id == 0;
    for r in cloud.source.las_records.iter().filter(|r| labels.is_none() || !is_lookup(r)) {
        let v = Vlr { user_id: r.user_id.clone(), record_id: r.record_id, description: r.description.clone(), data: r.data.clone() };
        if r.extended || r.data.len() > u16::MAX as usize {
            b.evlrs.push(v);
        } else {
            b.vlrs.push(v);
        }
    }
    if labels.is_some() {
        b.vlrs.push(Vlr { user_id: "LASF_Spec".into(), record_id: 0, description: "Classification Lookup".into(), data: class_lookup(&opts.las_classes) });
    }
    if cloud.source.las_standard_gps_time == Some(false) {
        b.gps_time_type = las::GpsTimeType::Week;
    } else {
        b.gps_time_type = las::GpsTimeType::Standard;
    }
    let header = b.into_header().map_err(las_err)?;
    let mut writer = las::Writer::new(w, header).map_err(las_err)?;

    let num = |name: &str, i: usize| get(name).map(|a| a.data.get_f64(i));
    let intensity_scale = match get("intensity") {
        Some(a) if a.data.scalar_type().is_float() && a.data.min_max().is_some_and(|(_, hi)| hi <= 1.0) => 65535.0,
        _ => 1.0,
    };
    let u16_rgb = ["red", "green", "blue"].iter().all(|c| get(c).is_some_and(|a| a.data.scalar_type() == ScalarType::U16));
    let mut pd_points = Vec::with_capacity(BATCH as usize);
    for i in 0..n {
        let wp = cloud.world(i);
        let input_class = num("classification", i).map(|v| v.clamp(0.0, 255.0) as u8);
        let class_code = match labels {
            // `other` keeps what the surveyor had (ground, vegetation, noise, ...), unless that
            // code is one of bridgeseg's own components (a previous run's label).
            Some(l) if l[i] == crate::labels::OTHER => match input_class {
                Some(c) if opts.las_classes.label(c).is_none_or(|k| k == crate::labels::OTHER) => c,
                _ => opts.las_classes.code(crate::labels::OTHER),
            },
            Some(l) => opts.las_classes.code(l[i]),
            None => input_class.unwrap_or(1),
        };
        let fl = num("classification_flags", i).unwrap_or(0.0) as u8;
        let (classification, overlap) =
            if class_code == 12 { (Classification::Unclassified, true) } else { (Classification::new(class_code).map_err(las_err)?, fl & 8 != 0) };
        let color = if has_color {
            Some(if u16_rgb {
                Color { red: num("red", i).unwrap_or(0.0) as u16, green: num("green", i).unwrap_or(0.0) as u16, blue: num("blue", i).unwrap_or(0.0) as u16 }
            } else {
                let c = cloud.color.as_ref().expect("has colour")[i];
                Color { red: c[0] as u16 * 257, green: c[1] as u16 * 257, blue: c[2] as u16 * 257 }
            })
        } else {
            None
        };
        let mut extra_bytes = Vec::with_capacity(eb_size);
        for a in &extras {
            a.data.write_le(i, &mut extra_bytes);
        }
        let clamp_u8 = |v: Option<f64>, d: u8| v.map_or(d, |v| v.clamp(0.0, 255.0) as u8);
        let p = Point {
            x: wp.x,
            y: wp.y,
            z: wp.z,
            intensity: num("intensity", i).map_or(0, |v| (v * intensity_scale).round().clamp(0.0, 65535.0) as u16),
            return_number: clamp_u8(num("return_number", i), 1).clamp(0, 15),
            number_of_returns: clamp_u8(num("number_of_returns", i), 1).clamp(0, 15),
            scan_direction: if num("scan_direction_flag", i).unwrap_or(0.0) != 0.0 { ScanDirection::LeftToRight } else { ScanDirection::RightToLeft },
            is_edge_of_flight_line: num("edge_of_flight_line", i).unwrap_or(0.0) != 0.0,
            classification,
            is_synthetic: fl & 1 != 0,
            is_key_point: fl & 2 != 0,
            is_withheld: fl & 4 != 0,
            is_overlap: overlap,
            scanner_channel: clamp_u8(num("scanner_channel", i), 0).min(3),
            scan_angle: num("scan_angle", i).unwrap_or(0.0) as f32,
            user_data: clamp_u8(num("user_data", i), 0),
            point_source_id: num("point_source_id", i).map_or(0, |v| v.clamp(0.0, 65535.0) as u16),
            gps_time: Some(num("gps_time", i).unwrap_or(0.0)),
            color,
            waveform: None,
            nir: if has_nir { Some(num("nir", i).unwrap_or(0.0) as u16) } else { None },
            extra_bytes,
        };
        pd_points.push(p);
        if pd_points.len() as u64 == BATCH || i + 1 == n {
            let pd = PointDataBuilder::new().for_header(writer.header()).build_from_points(pd_points.drain(..)).map_err(las_err)?;
            writer.write_points(&pd).map_err(las_err)?;
        }
    }
    writer.into_inner().map_err(las_err)
}

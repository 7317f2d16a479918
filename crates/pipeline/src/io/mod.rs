//! Readers and writers: PLY, LAS/LAZ, delimited text (XYZ/TXT/CSV, PTS), and E57 (read only).
//!
//! Entry points: [`read`] (format sniffed from the first bytes, then the name's extension),
//! [`write()`] (format from the extension). Everything reads from `impl Read` and writes to
//! `impl Write` (LAS needs `Seek` to patch its header), so an HTTP upload can be parsed
//! without the pipeline ever touching a path.
//!
//! Untrusted input: files arrive over HTTP. Readers never allocate by what a header
//! *declares*, only by what the stream delivers, and refuse declared counts above
//! [`ReadOptions::max_points`] before reading the body. Every failure is its own
//! [`IoError`] variant with a message a user can act on.
//!
//! Decoder choice: binary PLY bodies go through a hand-written fixed-stride column decoder
//! (see [`ply`]); `bench/read_ply` measures it against a generic property-map reader.

pub mod e57;
pub mod las;
pub mod ply;
pub mod text;

use std::io::{BufRead, BufReader, Read, Seek, Write};

use crate::cloud::{Format, PointCloud};
use crate::labels::LasClassMap;

/// A reader or writer error.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The underlying stream failed.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// Neither the first bytes nor the name identify a supported format.
    #[error("unsupported point-cloud format{}: {detail}; supported: PLY, LAS, LAZ, E57, XYZ/TXT/CSV, PTS", name.as_ref().map(|n| format!(" for {n:?}")).unwrap_or_default())]
    UnsupportedFormat {
        /// The file name, when known.
        name: Option<String>,
        /// What was seen.
        detail: String,
    },
    /// The PLY header is malformed.
    #[error("PLY header line {line}: {message}")]
    PlyHeader {
        /// 1-based header line.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The file declares more points than the configured limit.
    #[error("the file declares {declared} points, more than the limit of {max} (raise max_points if this is intended)")]
    TooManyPoints {
        /// Declared count.
        declared: u64,
        /// The limit.
        max: u64,
    },
    /// The body ends before the declared number of records.
    #[error("{format} header declares {declared} {what} but the body holds {actual}")]
    Truncated {
        /// "PLY", "LAS", "PTS".
        format: &'static str,
        /// "vertices", "points", "faces" ...
        what: String,
        /// Declared count.
        declared: u64,
        /// Complete records found.
        actual: u64,
    },
    /// A number in a text body does not parse.
    #[error("malformed number {token:?} for {field} at line {line}")]
    MalformedNumber {
        /// 1-based line in the file.
        line: u64,
        /// The offending text (truncated to 40 characters).
        token: String,
        /// The property or column it was meant for.
        field: String,
    },
    /// A text row has the wrong number of columns.
    #[error("line {line} has {found} columns, expected {expected}")]
    ColumnCount {
        /// 1-based line.
        line: u64,
        /// Expected columns.
        expected: usize,
        /// Columns found.
        found: usize,
    },
    /// Some coordinates are NaN or infinite.
    #[error("{count} points have NaN or infinite coordinates (first at point index {first}); remove them before uploading")]
    NonFiniteCoordinates {
        /// How many points.
        count: u64,
        /// Index of the first.
        first: u64,
    },
    /// x, y or z is missing.
    #[error("no {axis} coordinate: the file's properties are [{available}]")]
    MissingCoordinate {
        /// "x", "y" or "z".
        axis: &'static str,
        /// What the file has.
        available: String,
    },
    /// The file holds no points.
    #[error("the file holds no points")]
    Empty,
    /// The points spread over more than [`ReadOptions::max_extent`] (or so far that their
    /// offsets from the origin overflow f32): almost always a stray point with a wrong
    /// coordinate, which would make every voxel of the rest collapse into one.
    #[error("the points span {extent:.3e} m along {axis}, more than the limit of {max} m (a stray point far from the rest? remove it, or raise max_extent)")]
    ExtentTooLarge {
        /// "x", "y" or "z".
        axis: &'static str,
        /// The span, metres (may be infinite).
        extent: f64,
        /// The limit, metres.
        max: f64,
    },
    /// The LAS/LAZ library reported an error.
    #[error("LAS/LAZ: {0}")]
    Las(String),
    /// The E57 file is corrupt or cannot be read.
    #[error("E57: {0}")]
    E57(String),
    /// The data cannot be written in the requested format.
    #[error("cannot write {format}: {reason}")]
    Unwritable {
        /// Target format.
        format: &'static str,
        /// Why.
        reason: String,
    },
}

/// Result alias of this module.
pub type Result<T> = std::result::Result<T, IoError>;

/// Limits and hints for readers.
#[derive(Clone, Debug)]
pub struct ReadOptions {
    /// Refuse files that declare (or deliver) more points than this.
    pub max_points: u64,
    /// Refuse clouds whose bounding box is longer than this along any axis, metres.
    pub max_extent: f64,
}

/// Default [`ReadOptions::max_extent`], metres. Local coordinates are f32 offsets from the
/// origin (see [`crate::cloud`]): up to 2^15 m their unit in the last place is 3.9 mm, so a
/// 20 km box keeps every point within 2 mm of its input position. 20 km also holds the
/// longest bridge scans made as one cloud; a larger span is a stray point.
pub const DEFAULT_MAX_EXTENT: f64 = 20_000.0;

impl Default for ReadOptions {
    fn default() -> Self {
        // 200M points is ~10 GB of working memory through the pipeline: beyond what a
        // 24 GiB machine should accept from one upload.
        ReadOptions { max_points: 200_000_000, max_extent: DEFAULT_MAX_EXTENT }
    }
}

/// Refuse a cloud whose local coordinates are not finite or whose extent exceeds
/// `max_extent`. Each reader already refuses NaN and infinite inputs; this catches finite
/// inputs whose offsets overflow f32 (x = 1e308) and stray points kilometres away, both of
/// which would otherwise reach the voxel grid.
fn check_extent(cloud: &PointCloud, max_extent: f64) -> Result<()> {
    // Finite inputs whose offset from the origin overflows f32 (x = ±1e308).
    if let Some(p) = cloud.points.iter().find(|p| !p.is_finite()) {
        let axis = if !p.x.is_finite() {
            "x"
        } else if !p.y.is_finite() {
            "y"
        } else {
            "z"
        };
        return Err(IoError::ExtentTooLarge { axis, extent: f64::INFINITY, max: max_extent });
    }
    let b = crate::geometry::Aabb::of_points(&cloud.points);
    if b.is_empty() {
        return Ok(());
    }
    let size = (b.max - b.min).as_dvec3();
    for (axis, extent) in [("x", size.x), ("y", size.y), ("z", size.z)] {
        if extent.is_nan() || extent > max_extent {
            return Err(IoError::ExtentTooLarge { axis, extent, max: max_extent });
        }
    }
    Ok(())
}

/// Options for writers.
#[derive(Clone, Debug, Default)]
pub struct WriteOptions {
    /// Label -> LAS classification table.
    pub las_classes: LasClassMap,
    /// Extra header comments (PLY).
    pub comments: Vec<String>,
}

/// Identify the format from the first bytes, then from `name`'s extension.
pub fn sniff(head: &[u8], name: Option<&str>) -> Result<Format> {
    let by_name = name.and_then(Format::from_extension);
    if head.starts_with(b"ply\n") || head.starts_with(b"ply\r\n") {
        return Ok(Format::Ply);
    }
    if head.starts_with(b"ASTM-E57") {
        return Ok(Format::E57);
    }
    if head.starts_with(b"LASF") {
        // LAZ sets bit 7 (or 6) of the point data format id at byte 104.
        let laz = head.get(104).is_some_and(|b| b & 0xC0 != 0);
        return Ok(if laz || by_name == Some(Format::Laz) { Format::Laz } else { Format::Las });
    }
    if head.is_empty() {
        return Err(IoError::Empty);
    }
    let looks_text =
        !head.contains(&0) && std::str::from_utf8(head).is_ok_or_truncated() && head.iter().all(|&b| b >= 0x20 || b == b'\n' || b == b'\r' || b == b'\t');
    if !looks_text {
        return Err(IoError::UnsupportedFormat { name: name.map(str::to_string), detail: "binary data that is neither PLY nor LAS".into() });
    }
    match by_name {
        Some(Format::Pts) => Ok(Format::Pts),
        Some(Format::Xyz) => Ok(Format::Xyz),
        Some(f @ (Format::Ply | Format::Las | Format::Laz | Format::E57)) => Err(IoError::UnsupportedFormat {
            name: name.map(str::to_string),
            detail: format!("named .{} but the content is text without a {} signature", f.name(), f.name().to_uppercase()),
        }),
        None => {
            // PTS: the first line is a single integer count.
            let first = head.split(|&b| b == b'\n').next().unwrap_or(b"");
            let first = std::str::from_utf8(first).unwrap_or("").trim();
            if !first.is_empty() && first.bytes().all(|b| b.is_ascii_digit()) {
                Ok(Format::Pts)
            } else {
                Ok(Format::Xyz)
            }
        }
    }
}

trait Utf8Prefix {
    fn is_ok_or_truncated(&self) -> bool;
}

impl Utf8Prefix for std::result::Result<&str, std::str::Utf8Error> {
    /// A prefix cut inside a multi-byte character is still text.
    fn is_ok_or_truncated(&self) -> bool {
        match self {
            Ok(_) => true,
            Err(e) => e.error_len().is_none(),
        }
    }
}

/// Read a cloud of any supported format from a stream.
///
/// LAS/LAZ need random access; from a plain stream their bytes are buffered in memory
/// (bounded by what the stream holds). Use [`read_file`] for files on disk.
pub fn read(r: impl Read, name: Option<&str>, opts: &ReadOptions) -> Result<PointCloud> {
    let cloud = read_unchecked(r, name, opts)?;
    check_extent(&cloud, opts.max_extent)?;
    Ok(cloud)
}

fn read_unchecked(r: impl Read, name: Option<&str>, opts: &ReadOptions) -> Result<PointCloud> {
    let mut br = BufReader::with_capacity(1 << 16, r);
    let head = fill_head(&mut br)?;
    match sniff(&head, name)? {
        Format::Ply => ply::read(br, opts),
        Format::Las | Format::Laz => {
            let mut bytes = Vec::new();
            br.read_to_end(&mut bytes)?;
            las::read(std::io::Cursor::new(bytes), opts)
        }
        Format::Xyz => text::read_xyz(br, opts),
        Format::Pts => text::read_pts(br, opts),
        Format::E57 => {
            let mut bytes = Vec::new();
            br.read_to_end(&mut bytes)?;
            e57::read(std::io::Cursor::new(bytes), opts)
        }
    }
}

/// Read a cloud from a file that supports seeking (LAS is read without buffering it whole).
pub fn read_file<R: Read + Seek + Send + Sync + 'static>(r: R, name: Option<&str>, opts: &ReadOptions) -> Result<PointCloud> {
    let mut br = BufReader::with_capacity(1 << 16, r);
    let head = fill_head(&mut br)?;
    match sniff(&head, name)? {
        Format::Las | Format::Laz => {
            br.rewind()?;
            let cloud = las::read(br, opts)?;
            check_extent(&cloud, opts.max_extent)?;
            Ok(cloud)
        }
        Format::E57 => {
            br.rewind()?;
            let cloud = e57::read(br, opts)?;
            check_extent(&cloud, opts.max_extent)?;
            Ok(cloud)
        }
        _ => read(br, name, opts),
    }
}

/// Peek up to 512 bytes without consuming them.
fn fill_head<R: Read>(br: &mut BufReader<R>) -> Result<Vec<u8>> {
    loop {
        let n = br.buffer().len();
        if n >= 512 {
            break;
        }
        // fill_buf only reads when the buffer is empty; use it once, it returns what the
        // first read delivered, which is enough for sniffing in practice.
        let got = br.fill_buf()?.len();
        if got == n {
            break;
        }
    }
    Ok(br.buffer()[..br.buffer().len().min(512)].to_vec())
}

/// Write `cloud` (with optional new `labels`) in `format`; returns the writer.
///
/// `labels`, when given, are written as the uchar property `label` (PLY) or as the LAS
/// classification through [`WriteOptions::las_classes`]; an input attribute of the same
/// name is replaced. (`las` needs an owned, seekable, `'static` writer: it patches its
/// header at the end, which is why the writer is handed back instead of borrowed.)
pub fn write<W: Write + Seek + Send + Sync + 'static>(
    w: W,
    format: Format,
    cloud: &PointCloud,
    labels: Option<&[crate::labels::Label]>,
    opts: &WriteOptions,
) -> Result<W> {
    match format {
        Format::Ply => ply::write(w, cloud, labels, opts),
        Format::Las => las::write(w, cloud, labels, opts, false),
        Format::Laz => las::write(w, cloud, labels, opts, true),
        Format::Xyz => text::write_xyz(w, cloud, labels),
        Format::Pts => Err(IoError::Unwritable { format: "pts", reason: "PTS output is not supported; write PLY, LAS, LAZ or XYZ".into() }),
        Format::E57 => Err(IoError::Unwritable { format: "e57", reason: "E57 output is not supported; write PLY, LAS, LAZ or XYZ".into() }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sniff_by_signature_then_extension() {
        assert_eq!(sniff(b"ply\nformat ascii 1.0\n", Some("a.xyz")).unwrap(), Format::Ply);
        assert_eq!(sniff(b"1 2 3\n", Some("a.xyz")).unwrap(), Format::Xyz);
        assert_eq!(sniff(b"1 2 3\n", Some("a.pts")).unwrap(), Format::Pts);
        assert_eq!(sniff(b"3\n1 2 3\n", None).unwrap(), Format::Pts);
        assert_eq!(sniff(b"x,y,z\n1,2,3\n", None).unwrap(), Format::Xyz);
        assert!(matches!(sniff(b"\x89PNG\r\n\x1a\n\0\0", Some("a.png")), Err(IoError::UnsupportedFormat { .. })));
        assert!(matches!(sniff(b"1 2 3\n", Some("a.las")), Err(IoError::UnsupportedFormat { .. })));
        assert!(matches!(sniff(b"", None), Err(IoError::Empty)));
    }
}

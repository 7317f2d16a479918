//! Stanford PLY: ascii, binary_little_endian and binary_big_endian.
//!
//! Reading: any numeric type for any property (x/y/z as float, double or integers), colour
//! as uchar, ushort or float, list properties and non-vertex elements (faces, edges, ...)
//! skipped, comments and obj_info kept. Only the `vertex` element is decoded; elements
//! after it are never read.
//!
//! Decoder choice (measured by `cargo bench -p bridgeseg-pipeline --bench read_ply`, see
//! docs/io.md): vertex records whose properties are all scalars have a fixed stride, so the
//! body is read in chunks of [`CHUNK`] records and decoded column by column with one
//! monomorphised loop per property. This is the hand-written fixed-stride decoder; the
//! generic property-map reader (ply-rs, one map of boxed values per vertex) is an order of
//! magnitude slower and several times larger in memory, so it is not used. Vertex elements
//! that carry a list property fall back to a record-by-record reader.
//!
//! Allocation is bounded by what the stream delivers: a header that declares 10^12 vertices
//! is refused against [`ReadOptions::max_points`]; one that declares fewer but is followed by
//! a short body fails with [`IoError::Truncated`] after reading what is there.

use std::io::{BufRead, Read, Write};

use crate::cloud::{origin_for, with_attr, AttrData, Attribute, Format, PointCloud, ScalarType, SourceInfo};
use crate::geometry::{DVec3, Vec3};
use crate::io::{IoError, ReadOptions, Result, WriteOptions};
use crate::labels::CLASS_NAMES;

/// Records decoded per chunk of a binary body.
pub const CHUNK: usize = 1 << 16;
/// Longest header line accepted.
const MAX_LINE: u64 = 8192;
/// Most header lines accepted.
const MAX_HEADER_LINES: usize = 100_000;
/// Longest list accepted in a record (a face with more corners is not a real file).
const MAX_LIST: u64 = 1 << 20;

/// Body encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// `format ascii 1.0`
    Ascii,
    /// `format binary_little_endian 1.0`
    BinaryLe,
    /// `format binary_big_endian 1.0`
    BinaryBe,
}

/// A property declaration.
#[derive(Clone, Debug, PartialEq)]
pub enum PropKind {
    /// `property TYPE NAME`
    Scalar(ScalarType),
    /// `property list COUNT_TYPE ITEM_TYPE NAME`
    List {
        /// Type of the length prefix.
        count: ScalarType,
        /// Type of the items.
        item: ScalarType,
    },
}

/// One `property` line.
#[derive(Clone, Debug, PartialEq)]
pub struct Property {
    /// Name.
    pub name: String,
    /// Type.
    pub kind: PropKind,
}

/// One `element` with its properties.
#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    /// Name ("vertex", "face", ...).
    pub name: String,
    /// Declared record count.
    pub count: u64,
    /// Properties in order.
    pub props: Vec<Property>,
}

/// A parsed header.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Body encoding.
    pub encoding: Encoding,
    /// Elements in order.
    pub elements: Vec<Element>,
    /// `comment` lines.
    pub comments: Vec<String>,
    /// `obj_info` lines.
    pub obj_info: Vec<String>,
    /// Number of header lines (for line numbers in ascii bodies).
    pub lines: u64,
}

/// Parse the header, leaving `r` at the first body byte.
pub fn read_header<R: BufRead>(r: &mut R) -> Result<Header> {
    let mut line = Vec::new();
    let mut n = 0usize;
    let next = |r: &mut R, line: &mut Vec<u8>, n: &mut usize| -> Result<Option<String>> {
        line.clear();
        let got = r.by_ref().take(MAX_LINE + 1).read_until(b'\n', line)?;
        *n += 1;
        if got == 0 {
            return Ok(None);
        }
        if got as u64 > MAX_LINE {
            return Err(IoError::PlyHeader { line: *n, message: format!("line longer than {MAX_LINE} bytes") });
        }
        let s = std::str::from_utf8(line).map_err(|_| IoError::PlyHeader { line: *n, message: "header is not text".into() })?;
        Ok(Some(s.trim_end_matches(['\n', '\r']).to_string()))
    };
    let bad = |line: usize, message: String| IoError::PlyHeader { line, message };

    match next(r, &mut line, &mut n)? {
        Some(s) if s.trim() == "ply" => {}
        _ => return Err(bad(1, "the file does not start with \"ply\"".into())),
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut comments = Vec::new();
    let mut obj_info = Vec::new();
    loop {
        let Some(s) = next(r, &mut line, &mut n)? else {
            return Err(bad(n, "end of file before end_header".into()));
        };
        if n > MAX_HEADER_LINES {
            return Err(bad(n, format!("more than {MAX_HEADER_LINES} header lines")));
        }
        let mut words = s.split_ascii_whitespace();
        match words.next() {
            None => continue,
            Some("end_header") => break,
            Some("comment") => comments.push(s.trim_start()["comment".len()..].trim().to_string()),
            Some("obj_info") => obj_info.push(s.trim_start()["obj_info".len()..].trim().to_string()),
            Some("format") => {
                let enc = match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLe,
                    Some("binary_big_endian") => Encoding::BinaryBe,
                    other => return Err(bad(n, format!("unknown format {:?}", other.unwrap_or("")))),
                };
                match words.next() {
                    Some("1.0") | Some("1") => {}
                    v => return Err(bad(n, format!("unsupported PLY version {:?}", v.unwrap_or("")))),
                }
                encoding = Some(enc);
            }
            Some("element") => {
                let (Some(name), Some(count)) = (words.next(), words.next()) else {
                    return Err(bad(n, "expected \"element NAME COUNT\"".into()));
                };
                let count: u64 = count.parse().map_err(|_| bad(n, format!("element count {count:?} is not a non-negative integer")))?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            Some("property") => {
                let Some(el) = elements.last_mut() else {
                    return Err(bad(n, "property before any element".into()));
                };
                let w: Vec<&str> = words.collect();
                let ty = |t: &str| ScalarType::from_ply_name(t).ok_or_else(|| bad(n, format!("unknown property type {t:?}")));
                let prop = match w.as_slice() {
                    ["list", c, i, name] => Property { name: name.to_string(), kind: PropKind::List { count: ty(c)?, item: ty(i)? } },
                    [t, name] => Property { name: name.to_string(), kind: PropKind::Scalar(ty(t)?) },
                    _ => return Err(bad(n, format!("malformed property line {s:?}"))),
                };
                if let PropKind::List { count, .. } = prop.kind {
                    if count.is_float() {
                        return Err(bad(n, "list count type must be an integer".into()));
                    }
                }
                if el.props.iter().any(|p| p.name == prop.name) {
                    return Err(bad(n, format!("property {:?} declared twice", prop.name)));
                }
                el.props.push(prop);
            }
            Some(other) => return Err(bad(n, format!("unknown header keyword {other:?}"))),
        }
    }
    let encoding = encoding.ok_or_else(|| bad(n, "no format line".into()))?;
    Ok(Header { encoding, elements, comments, obj_info, lines: n as u64 })
}

/// A fixed-size number decodable from bytes in either byte order.
trait Scalar: Copy {
    const SIZE: usize;
    fn le(b: &[u8]) -> Self;
    fn be(b: &[u8]) -> Self;
    fn f64(self) -> f64;
}

macro_rules! scalar {
    ($($t:ty),*) => {$(
        impl Scalar for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            #[inline(always)]
            fn le(b: &[u8]) -> Self { <$t>::from_le_bytes(b[..Self::SIZE].try_into().unwrap()) }
            #[inline(always)]
            fn be(b: &[u8]) -> Self { <$t>::from_be_bytes(b[..Self::SIZE].try_into().unwrap()) }
            #[inline(always)]
            fn f64(self) -> f64 { self as f64 }
        }
    )*};
}
scalar!(i8, u8, i16, u16, i32, u32, i64, u64, f32, f64);

/// Call `$f::<T>` with T the Rust type of a [`ScalarType`].
macro_rules! dispatch {
    ($ty:expr, $f:ident ( $($arg:expr),* )) => {
        match $ty {
            ScalarType::I8 => $f::<i8>($($arg),*),
            ScalarType::U8 => $f::<u8>($($arg),*),
            ScalarType::I16 => $f::<i16>($($arg),*),
            ScalarType::U16 => $f::<u16>($($arg),*),
            ScalarType::I32 => $f::<i32>($($arg),*),
            ScalarType::U32 => $f::<u32>($($arg),*),
            ScalarType::I64 => $f::<i64>($($arg),*),
            ScalarType::U64 => $f::<u64>($($arg),*),
            ScalarType::F32 => $f::<f32>($($arg),*),
            ScalarType::F64 => $f::<f64>($($arg),*),
        }
    };
}

/// Decode one column of `n` fixed-stride records into `out`.
#[inline]
fn column<T: Scalar>(buf: &[u8], stride: usize, off: usize, n: usize, be: bool, out: &mut Vec<T>) {
    out.reserve(n);
    let recs = buf[..n * stride].chunks_exact(stride);
    if be {
        out.extend(recs.map(|r| T::be(&r[off..])));
    } else {
        out.extend(recs.map(|r| T::le(&r[off..])));
    }
}

/// Decode one coordinate column of `n` records into `out[i][axis]` as f64.
#[inline]
fn coord_column<T: Scalar>(buf: &[u8], stride: usize, off: usize, be: bool, axis: usize, out: &mut [[f64; 3]]) {
    let recs = buf.chunks_exact(stride);
    if be {
        for (o, r) in out.iter_mut().zip(recs) {
            o[axis] = T::be(&r[off..]).f64();
        }
    } else {
        for (o, r) in out.iter_mut().zip(recs) {
            o[axis] = T::le(&r[off..]).f64();
        }
    }
}

/// Read one scalar of type `T` from a stream.
fn read_one<T: Scalar>(r: &mut impl Read, be: bool) -> std::io::Result<f64> {
    let mut b = [0u8; 8];
    r.read_exact(&mut b[..T::SIZE])?;
    Ok(if be { T::be(&b).f64() } else { T::le(&b).f64() })
}

/// Accumulates decoded vertices: local coordinates around an origin picked from the first
/// finite point, plus the attribute columns.
struct Sink {
    origin: Option<DVec3>,
    points: Vec<Vec3>,
    attrs: Vec<AttrData>,
    bad: u64,
    first_bad: u64,
}

impl Sink {
    fn new(types: &[ScalarType]) -> Self {
        Sink { origin: None, points: Vec::new(), attrs: types.iter().map(|&t| AttrData::with_capacity(t, 0)).collect(), bad: 0, first_bad: 0 }
    }

    /// Append a block of world coordinates.
    fn push_coords(&mut self, xyz: &[[f64; 3]]) {
        if self.origin.is_none() {
            if let Some(p) = xyz.iter().find(|p| p.iter().all(|c| c.is_finite())) {
                self.origin = Some(origin_for(DVec3::from_array(*p)));
            }
        }
        let o = self.origin.unwrap_or(DVec3::ZERO);
        let base = self.points.len() as u64;
        self.points.reserve(xyz.len());
        for (i, p) in xyz.iter().enumerate() {
            if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
                if self.bad == 0 {
                    self.first_bad = base + i as u64;
                }
                self.bad += 1;
            }
            self.points.push(Vec3::new((p[0] - o.x) as f32, (p[1] - o.y) as f32, (p[2] - o.z) as f32));
        }
    }

    fn finish(self, h: &Header, vertex: &Element, coord_idx: [usize; 3], encoding: &str, warnings: Vec<String>) -> Result<PointCloud> {
        if self.bad > 0 {
            return Err(IoError::NonFiniteCoordinates { count: self.bad, first: self.first_bad });
        }
        if self.points.is_empty() {
            return Err(IoError::Empty);
        }
        let mut names = vertex.props.iter().enumerate().filter(|(i, p)| !coord_idx.contains(i) && matches!(p.kind, PropKind::Scalar(_)));
        let attributes = self.attrs.into_iter().map(|data| Attribute { name: names.next().expect("one name per column").1.name.clone(), data }).collect();
        let coord_type = match vertex.props[coord_idx[0]].kind {
            PropKind::Scalar(t) => t,
            PropKind::List { .. } => unreachable!("coordinates are checked to be scalars"),
        };
        let mut comments = h.comments.clone();
        comments.extend(h.obj_info.iter().map(|s| format!("obj_info {s}")));
        let mut cloud = PointCloud {
            origin: self.origin.unwrap_or(DVec3::ZERO),
            points: self.points,
            color: None,
            intensity: None,
            attributes,
            source: SourceInfo { format: Format::Ply, detail: format!("{encoding} 1.0"), comments, warnings, ..SourceInfo::generated(coord_type) },
        };
        cloud.derive_views();
        Ok(cloud)
    }
}

/// Read a PLY cloud (header and body) from a buffered stream.
pub fn read<R: BufRead>(mut r: R, opts: &ReadOptions) -> Result<PointCloud> {
    let h = read_header(&mut r)?;
    let vi = h
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| IoError::PlyHeader { line: h.lines as usize, message: "no \"vertex\" element".into() })?;
    let vertex = &h.elements[vi];
    if vertex.count > opts.max_points {
        return Err(IoError::TooManyPoints { declared: vertex.count, max: opts.max_points });
    }
    let find =
        |axis: &'static str| -> Result<usize> {
            let i =
                vertex.props.iter().position(|p| p.name == axis).or_else(|| vertex.props.iter().position(|p| p.name.eq_ignore_ascii_case(axis))).ok_or_else(
                    || IoError::MissingCoordinate { axis, available: vertex.props.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ") },
                )?;
            match vertex.props[i].kind {
                PropKind::Scalar(_) => Ok(i),
                PropKind::List { .. } => Err(IoError::PlyHeader { line: h.lines as usize, message: format!("coordinate {axis} is a list property") }),
            }
        };
    let coord_idx = [find("x")?, find("y")?, find("z")?];
    let mut warnings = Vec::new();
    for p in &vertex.props {
        if matches!(p.kind, PropKind::List { .. }) {
            warnings.push(format!("vertex list property {:?} was dropped", p.name));
        }
    }
    let attr_types: Vec<ScalarType> = vertex
        .props
        .iter()
        .enumerate()
        .filter(|(i, _)| !coord_idx.contains(i))
        .filter_map(|(_, p)| match p.kind {
            PropKind::Scalar(t) => Some(t),
            PropKind::List { .. } => None,
        })
        .collect();
    let mut sink = Sink::new(&attr_types);
    match h.encoding {
        Encoding::Ascii => {
            let mut line_no = h.lines;
            let mut line = String::new();
            for el in &h.elements[..vi] {
                for k in 0..el.count {
                    if !next_data_line(&mut r, &mut line, &mut line_no)? {
                        return Err(IoError::Truncated { format: "PLY", what: plural(&el.name), declared: el.count, actual: k });
                    }
                }
            }
            read_ascii_vertices(&mut r, vertex, coord_idx, &mut sink, &mut line_no)?;
            sink.finish(&h, vertex, coord_idx, "ascii", warnings)
        }
        Encoding::BinaryLe | Encoding::BinaryBe => {
            let be = h.encoding == Encoding::BinaryBe;
            for el in &h.elements[..vi] {
                skip_binary_element(&mut r, el, be)?;
            }
            if vertex.props.iter().all(|p| matches!(p.kind, PropKind::Scalar(_))) {
                read_fixed_stride(&mut r, vertex, coord_idx, be, &mut sink)?;
            } else {
                read_binary_records(&mut r, vertex, coord_idx, be, &mut sink)?;
            }
            let enc = if be { "binary_big_endian" } else { "binary_little_endian" };
            sink.finish(&h, vertex, coord_idx, enc, warnings)
        }
    }
}

fn plural(element: &str) -> String {
    match element {
        "vertex" => "vertices".into(),
        "face" => "faces".into(),
        "edge" => "edges".into(),
        other => format!("{other} records"),
    }
}

/// Fill `buf` as far as the stream allows; returns the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

fn read_fixed_stride(r: &mut impl Read, vertex: &Element, coord_idx: [usize; 3], be: bool, sink: &mut Sink) -> Result<()> {
    let types: Vec<ScalarType> = vertex
        .props
        .iter()
        .map(|p| match p.kind {
            PropKind::Scalar(t) => t,
            PropKind::List { .. } => unreachable!("fixed-stride path has scalars only"),
        })
        .collect();
    let mut offsets = Vec::with_capacity(types.len());
    let mut stride = 0;
    for t in &types {
        offsets.push(stride);
        stride += t.size();
    }
    let total = vertex.count;
    let chunk = CHUNK.min(total as usize).max(1);
    let mut buf = vec![0u8; chunk * stride];
    let mut xyz = vec![[0f64; 3]; chunk];
    let mut done = 0u64;
    while done < total {
        let want = chunk.min((total - done) as usize);
        let got = read_full(r, &mut buf[..want * stride])?;
        let n = got / stride;
        let recs = &buf[..n * stride];
        for (axis, &ci) in coord_idx.iter().enumerate() {
            dispatch!(types[ci], coord_column(recs, stride, offsets[ci], be, axis, &mut xyz[..n]));
        }
        sink.push_coords(&xyz[..n]);
        let mut col = 0;
        for (pi, &off) in offsets.iter().enumerate() {
            if coord_idx.contains(&pi) {
                continue;
            }
            with_attr!(&mut sink.attrs[col], v => column(recs, stride, off, n, be, v));
            col += 1;
        }
        done += n as u64;
        if n < want {
            return Err(IoError::Truncated { format: "PLY", what: "vertices".into(), declared: total, actual: done });
        }
    }
    Ok(())
}

/// Record-by-record binary reader for vertex elements that hold list properties.
fn read_binary_records(r: &mut impl Read, vertex: &Element, coord_idx: [usize; 3], be: bool, sink: &mut Sink) -> Result<()> {
    let mut xyz = Vec::with_capacity(4096);
    let mut row = Vec::with_capacity(vertex.props.len());
    let eof = |done: u64| IoError::Truncated { format: "PLY", what: "vertices".into(), declared: vertex.count, actual: done };
    let mut done = 0u64;
    while done < vertex.count {
        row.clear();
        let mut p = [0f64; 3];
        for (pi, prop) in vertex.props.iter().enumerate() {
            match prop.kind {
                PropKind::Scalar(t) => {
                    let v = dispatch!(t, read_one(r, be)).map_err(|e| if e.kind() == std::io::ErrorKind::UnexpectedEof { eof(done) } else { e.into() })?;
                    if let Some(axis) = coord_idx.iter().position(|&c| c == pi) {
                        p[axis] = v;
                    } else {
                        row.push(v);
                    }
                }
                PropKind::List { count, item } => {
                    skip_list(r, count, item, be).map_err(|e| match e {
                        IoError::Io(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => eof(done),
                        e => e,
                    })?;
                }
            }
        }
        xyz.push(p);
        for (col, v) in sink.attrs.iter_mut().zip(&row) {
            col.push_f64(*v);
        }
        done += 1;
        if xyz.len() == 4096 {
            sink.push_coords(&xyz);
            xyz.clear();
        }
    }
    sink.push_coords(&xyz);
    Ok(())
}

fn skip_list(r: &mut impl Read, count: ScalarType, item: ScalarType, be: bool) -> Result<()> {
    let n = dispatch!(count, read_one(r, be))?;
    if !(0.0..=MAX_LIST as f64).contains(&n) {
        return Err(IoError::PlyHeader { line: 0, message: format!("list of {n} items in the body; the limit is {MAX_LIST}") });
    }
    let bytes = n as u64 * item.size() as u64;
    let copied = std::io::copy(&mut r.take(bytes), &mut std::io::sink())?;
    if copied < bytes {
        return Err(std::io::Error::from(std::io::ErrorKind::UnexpectedEof).into());
    }
    Ok(())
}

fn skip_binary_element(r: &mut impl Read, el: &Element, be: bool) -> Result<()> {
    let truncated = |actual| IoError::Truncated { format: "PLY", what: plural(&el.name), declared: el.count, actual };
    if el.props.iter().all(|p| matches!(p.kind, PropKind::Scalar(_))) {
        let stride: u64 = el.props.iter().map(|p| if let PropKind::Scalar(t) = p.kind { t.size() as u64 } else { 0 }).sum();
        let bytes = el.count.checked_mul(stride).ok_or_else(|| truncated(0))?;
        let copied = std::io::copy(&mut r.take(bytes), &mut std::io::sink())?;
        if copied < bytes {
            return Err(truncated(copied / stride.max(1)));
        }
        return Ok(());
    }
    for k in 0..el.count {
        for p in &el.props {
            let res = match p.kind {
                PropKind::Scalar(t) => dispatch!(t, read_one(r, be)).map(|_| ()).map_err(IoError::from),
                PropKind::List { count, item } => skip_list(r, count, item, be),
            };
            match res {
                Ok(()) => {}
                Err(IoError::Io(e)) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Err(truncated(k)),
                Err(e) => return Err(e),
            }
        }
    }
    Ok(())
}

/// Next non-blank line into `line`; false at end of stream.
fn next_data_line(r: &mut impl BufRead, line: &mut String, line_no: &mut u64) -> Result<bool> {
    loop {
        line.clear();
        let got = r.by_ref().take(1 << 20).read_line(line).map_err(|e| {
            if e.kind() == std::io::ErrorKind::InvalidData {
                IoError::MalformedNumber { line: *line_no + 1, token: "<not UTF-8>".into(), field: "body".into() }
            } else {
                e.into()
            }
        })?;
        if got == 0 {
            return Ok(false);
        }
        *line_no += 1;
        if !line.trim().is_empty() {
            return Ok(true);
        }
    }
}

/// Parse an ascii value for a property of type `t`.
pub(crate) fn parse_value(tok: &str, t: ScalarType) -> Option<f64> {
    if t.is_float() {
        return tok.parse::<f64>().ok();
    }
    let v = match tok.parse::<i64>() {
        Ok(v) => v as f64,
        Err(_) => {
            let f = tok.parse::<f64>().ok()?;
            if f.fract() != 0.0 || !f.is_finite() {
                return None;
            }
            f
        }
    };
    let (lo, hi) = match t {
        ScalarType::I8 => (i8::MIN as f64, i8::MAX as f64),
        ScalarType::U8 => (0.0, u8::MAX as f64),
        ScalarType::I16 => (i16::MIN as f64, i16::MAX as f64),
        ScalarType::U16 => (0.0, u16::MAX as f64),
        ScalarType::I32 => (i32::MIN as f64, i32::MAX as f64),
        ScalarType::U32 => (0.0, u32::MAX as f64),
        ScalarType::I64 => (i64::MIN as f64, i64::MAX as f64),
        ScalarType::U64 => (0.0, u64::MAX as f64),
        ScalarType::F32 | ScalarType::F64 => unreachable!(),
    };
    (lo..=hi).contains(&v).then_some(v)
}

fn read_ascii_vertices(r: &mut impl BufRead, vertex: &Element, coord_idx: [usize; 3], sink: &mut Sink, line_no: &mut u64) -> Result<()> {
    let mut line = String::new();
    let mut xyz = Vec::with_capacity(4096);
    let mut row: Vec<f64> = Vec::with_capacity(vertex.props.len());
    for k in 0..vertex.count {
        if !next_data_line(r, &mut line, line_no)? {
            return Err(IoError::Truncated { format: "PLY", what: "vertices".into(), declared: vertex.count, actual: k });
        }
        let mut toks = line.split_ascii_whitespace();
        let mut p = [0f64; 3];
        row.clear();
        let mut found = 0usize;
        for (pi, prop) in vertex.props.iter().enumerate() {
            let mut take = |field: &str, t: ScalarType| -> Result<f64> {
                let tok = toks.next().ok_or(IoError::ColumnCount { line: *line_no, expected: vertex.props.len(), found })?;
                found += 1;
                parse_value(tok, t).ok_or_else(|| IoError::MalformedNumber {
                    line: *line_no,
                    token: tok.chars().take(40).collect(),
                    field: format!("{field} ({})", t.ply_name()),
                })
            };
            match prop.kind {
                PropKind::Scalar(t) => {
                    let v = take(&prop.name, t)?;
                    if let Some(axis) = coord_idx.iter().position(|&c| c == pi) {
                        p[axis] = v;
                    } else {
                        row.push(v);
                    }
                }
                PropKind::List { count, item } => {
                    let n = take(&prop.name, count)?;
                    if n > MAX_LIST as f64 {
                        return Err(IoError::MalformedNumber { line: *line_no, token: n.to_string(), field: format!("{} (list length)", prop.name) });
                    }
                    for _ in 0..n as u64 {
                        take(&prop.name, item)?;
                    }
                }
            }
        }
        xyz.push(p);
        for (col, v) in sink.attrs.iter_mut().zip(&row) {
            col.push_f64(*v);
        }
        if xyz.len() == 4096 {
            sink.push_coords(&xyz);
            xyz.clear();
        }
    }
    sink.push_coords(&xyz);
    Ok(())
}

/// True when the world coordinates need doubles to keep millimetres in PLY output.
fn needs_double(cloud: &PointCloud) -> bool {
    if cloud.source.coord_type != ScalarType::F32 {
        return true;
    }
    let (lo, hi) = cloud.world_bounds();
    let m = lo.abs().max(hi.abs()).max_element();
    // f32 spacing is < 1 mm below 8192 m.
    m >= 8192.0
}

/// Write `cloud` as binary little-endian PLY: x, y, z (double when the input had doubles or
/// the world coordinates are large, else float), every attribute in its original type, and
/// `label` (uchar) when `labels` is given (replacing an input attribute of that name).
pub fn write<W: Write>(w: W, cloud: &PointCloud, labels: Option<&[crate::labels::Label]>, opts: &WriteOptions) -> Result<W> {
    let mut w = std::io::BufWriter::with_capacity(1 << 20, w);
    if let Some(l) = labels {
        if l.len() != cloud.len() {
            return Err(IoError::Unwritable { format: "ply", reason: format!("{} labels for {} points", l.len(), cloud.len()) });
        }
    }
    let double = needs_double(cloud);
    let attrs: Vec<&Attribute> = cloud.attributes.iter().filter(|a| labels.is_none() || a.name != "label").collect();
    let mut h = String::from("ply\nformat binary_little_endian 1.0\n");
    h.push_str(&format!("comment generated by bridgeseg {}\n", env!("CARGO_PKG_VERSION")));
    let has_labels = labels.is_some() || cloud.attribute("label").is_some();
    if has_labels {
        for (i, name) in CLASS_NAMES.iter().enumerate() {
            h.push_str(&format!("comment class {i} {name}\n"));
        }
    }
    for c in cloud.source.comments.iter().chain(&opts.comments) {
        if c.starts_with("class ") || c.starts_with("generated by bridgeseg") {
            continue;
        }
        let c = c.replace(['\n', '\r'], " ");
        if let Some(info) = c.strip_prefix("obj_info ") {
            h.push_str(&format!("obj_info {info}\n"));
        } else {
            h.push_str(&format!("comment {c}\n"));
        }
    }
    h.push_str(&format!("element vertex {}\n", cloud.len()));
    let ct = if double { "double" } else { "float" };
    for axis in ["x", "y", "z"] {
        h.push_str(&format!("property {ct} {axis}\n"));
    }
    for a in &attrs {
        h.push_str(&format!("property {} {}\n", a.data.scalar_type().ply_name(), sanitize(&a.name)));
    }
    if labels.is_some() {
        h.push_str("property uchar label\n");
    }
    h.push_str("end_header\n");
    w.write_all(h.as_bytes())?;

    let stride = if double { 24 } else { 12 } + attrs.iter().map(|a| a.data.scalar_type().size()).sum::<usize>() + labels.map_or(0, |_| 1);
    let n = cloud.len();
    let mut buf = vec![0u8; CHUNK.min(n.max(1)) * stride];
    let o = cloud.origin;
    let mut start = 0;
    while start < n {
        let m = CHUNK.min(n - start);
        let recs = &mut buf[..m * stride];
        for (rec, p) in recs.chunks_exact_mut(stride).zip(&cloud.points[start..start + m]) {
            let wp = o + p.as_dvec3();
            if double {
                rec[0..8].copy_from_slice(&wp.x.to_le_bytes());
                rec[8..16].copy_from_slice(&wp.y.to_le_bytes());
                rec[16..24].copy_from_slice(&wp.z.to_le_bytes());
            } else {
                rec[0..4].copy_from_slice(&(wp.x as f32).to_le_bytes());
                rec[4..8].copy_from_slice(&(wp.y as f32).to_le_bytes());
                rec[8..12].copy_from_slice(&(wp.z as f32).to_le_bytes());
            }
        }
        let mut off = if double { 24 } else { 12 };
        for a in &attrs {
            with_attr!(&a.data, v => put_column(recs, stride, off, &v[start..start + m]));
            off += a.data.scalar_type().size();
        }
        if let Some(l) = labels {
            put_column(recs, stride, off, &l[start..start + m]);
        }
        w.write_all(recs)?;
        start += m;
    }
    w.into_inner().map_err(|e| IoError::Io(e.into_error()))
}

/// Values that can be stored little-endian into a record.
trait LeBytes: Copy {
    fn put(self, out: &mut [u8]);
}
macro_rules! le_bytes {
    ($($t:ty),*) => {$(
        impl LeBytes for $t {
            #[inline(always)]
            fn put(self, out: &mut [u8]) { out[..std::mem::size_of::<$t>()].copy_from_slice(&self.to_le_bytes()); }
        }
    )*};
}
le_bytes!(i8, u8, i16, u16, i32, u32, i64, u64, f32, f64);
impl LeBytes for crate::labels::Label {
    #[inline(always)]
    fn put(self, out: &mut [u8]) {
        out[0] = self.id();
    }
}

fn put_column<T: LeBytes>(recs: &mut [u8], stride: usize, off: usize, vals: &[T]) {
    for (rec, &v) in recs.chunks_exact_mut(stride).zip(vals) {
        v.put(&mut rec[off..]);
    }
}

/// PLY names are single words.
fn sanitize(name: &str) -> String {
    let s: String = name.chars().map(|c| if c.is_whitespace() { '_' } else { c }).collect();
    if s.is_empty() {
        "unnamed".into()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::Label;
    use std::io::Cursor;

    fn read_bytes(b: &[u8]) -> Result<PointCloud> {
        read(Cursor::new(b), &ReadOptions::default())
    }

    fn binary(encoding: &str, props: &str, count: u64, body: &[u8]) -> Vec<u8> {
        let mut v = format!("ply\nformat {encoding} 1.0\nelement vertex {count}\n{props}end_header\n").into_bytes();
        v.extend_from_slice(body);
        v
    }

    #[test]
    fn ascii_with_faces_comments_and_float_colour() {
        let src = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nobj_info scanner X\r\nelement vertex 2\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nproperty float red\r\nproperty float green\r\nproperty float blue\r\nproperty list uchar int vertex_indices\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n1 2 3 1 0.5 0 2 7 8\r\n4 5 6 0 0 1 0\r\n3 0 1 1\r\n";
        let c = read_bytes(src.as_bytes()).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c.points[1], Vec3::new(4.0, 5.0, 6.0));
        assert_eq!(c.color.as_ref().unwrap()[0], [255, 128, 0]);
        assert_eq!(c.source.comments, vec!["made by hand".to_string(), "obj_info scanner X".to_string()]);
        assert_eq!(c.attributes.len(), 3, "list property dropped, colours kept");
        assert_eq!(c.source.warnings.len(), 1);
    }

    #[test]
    fn face_element_before_vertices_is_skipped_in_binary() {
        let mut body = Vec::new();
        // two faces: list uchar int
        for f in [[0i32, 1, 2], [2, 1, 0]] {
            body.push(3u8);
            for i in f {
                body.extend_from_slice(&i.to_le_bytes());
            }
        }
        for p in [[1.0f64, 2.0, 3.0], [-1.0, -2.0, -3.0]] {
            for c in p {
                body.extend_from_slice(&c.to_le_bytes());
            }
        }
        let mut src = b"ply\nformat binary_little_endian 1.0\nelement face 2\nproperty list uchar int vertex_indices\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\nend_header\n".to_vec();
        src.extend_from_slice(&body);
        let c = read_bytes(&src).unwrap();
        assert_eq!(c.points, vec![Vec3::new(1.0, 2.0, 3.0), Vec3::new(-1.0, -2.0, -3.0)]);
        assert_eq!(c.source.coord_type, ScalarType::F64);
    }

    #[test]
    fn big_endian_integers_and_every_type() {
        let props =
            "property int x\nproperty short y\nproperty uchar z\nproperty char a\nproperty ushort b\nproperty uint c\nproperty float d\nproperty double e\n";
        let mut body = Vec::new();
        body.extend_from_slice(&(-7i32).to_be_bytes());
        body.extend_from_slice(&300i16.to_be_bytes());
        body.push(9u8);
        body.push((-3i8) as u8);
        body.extend_from_slice(&65000u16.to_be_bytes());
        body.extend_from_slice(&4_000_000_000u32.to_be_bytes());
        body.extend_from_slice(&1.5f32.to_be_bytes());
        body.extend_from_slice(&(-2.25f64).to_be_bytes());
        let c = read_bytes(&binary("binary_big_endian", props, 1, &body)).unwrap();
        assert_eq!(c.points[0], Vec3::new(-7.0, 300.0, 9.0));
        let vals: Vec<f64> = c.attributes.iter().map(|a| a.data.get_f64(0)).collect();
        assert_eq!(vals, vec![-3.0, 65000.0, 4e9, 1.5, -2.25]);
        assert_eq!(c.attributes[2].data.scalar_type(), ScalarType::U32);
    }

    #[test]
    fn huge_declared_count_fails_fast() {
        let src = binary("binary_little_endian", "property float x\nproperty float y\nproperty float z\n", 1_000_000_000_000, b"abc");
        let e = read_bytes(&src).unwrap_err();
        assert!(matches!(e, IoError::TooManyPoints { declared: 1_000_000_000_000, .. }), "{e}");
    }

    #[test]
    fn truncated_body_reports_counts() {
        let mut body = Vec::new();
        for v in [1.0f32, 2.0, 3.0, 4.0, 5.0] {
            body.extend_from_slice(&v.to_le_bytes());
        }
        let src = binary("binary_little_endian", "property float x\nproperty float y\nproperty float z\n", 5_000_000, &body);
        let e = read_bytes(&src).unwrap_err();
        assert!(matches!(e, IoError::Truncated { declared: 5_000_000, actual: 1, .. }), "{e}");
        assert_eq!(e.to_string(), "PLY header declares 5000000 vertices but the body holds 1");
    }

    #[test]
    fn malformed_ascii_number_names_the_line() {
        let src = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 five 6\n";
        let e = read_bytes(src.as_bytes()).unwrap_err();
        match e {
            IoError::MalformedNumber { line, token, .. } => {
                assert_eq!(line, 9);
                assert_eq!(token, "five");
            }
            e => panic!("wrong error {e}"),
        }
    }

    #[test]
    fn nan_coordinates_are_counted() {
        let src = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 2 3\n4 5 6\n1 inf 2\n";
        let e = read_bytes(src.as_bytes()).unwrap_err();
        assert!(matches!(e, IoError::NonFiniteCoordinates { count: 2, first: 0 }), "{e}");
    }

    #[test]
    fn header_errors() {
        for (src, want) in [
            ("ply\nformat ascii 2.0\nend_header\n", "version"),
            ("ply\nformat ascii 1.0\nelement vertex -1\nend_header\n", "count"),
            ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n", "unknown property type"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z\nend_header\n1 2\n", "no x"),
            ("ply\nformat ascii 1.0\nelement face 1\nend_header\n", "vertex"),
            ("ply\nformat ascii 1.0\nelement vertex 1\n", "end_header"),
        ] {
            let e = read_bytes(src.as_bytes()).unwrap_err().to_string();
            assert!(e.contains(want), "{src:?} gave {e:?}, wanted {want:?}");
        }
    }

    #[test]
    fn write_then_read_keeps_everything() {
        let props = "property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty float scalar_curvature\nproperty int64 id\n";
        let mut body = Vec::new();
        for i in 0..1000u32 {
            for v in [i as f32 * 0.01, 2.5, -(i as f32)] {
                body.extend_from_slice(&v.to_le_bytes());
            }
            body.extend_from_slice(&[(i % 256) as u8, 7, 200]);
            body.extend_from_slice(&(i as f32 / 3.0).to_le_bytes());
            body.extend_from_slice(&(i as i64 * 1_000_000_007).to_le_bytes());
        }
        let c = read_bytes(&binary("binary_little_endian", props, 1000, &body)).unwrap();
        let labels: Vec<Label> = (0..1000).map(|i| Label::from_id((i % 9) as u8)).collect();
        let mut out = Vec::new();
        write(&mut out, &c, Some(&labels), &WriteOptions::default()).unwrap();
        let text = String::from_utf8_lossy(&out[..400]).to_string();
        assert!(text.contains("comment class 4 pier_cap"), "{text}");
        assert!(text.contains("property float x"), "small coordinates stay float: {text}");
        let back = read_bytes(&out).unwrap();
        assert_eq!(back.points, c.points, "float coordinates are exact");
        assert_eq!(&back.attributes[..5], &c.attributes[..]);
        assert_eq!(back.labels_from("label").unwrap(), labels);
    }
}

//! Delimited text: XYZ/TXT/CSV and Leica PTS.
//!
//! XYZ/TXT/CSV: one point per line, columns separated by spaces, tabs, commas or
//! semicolons (decided from the first line: a semicolon first, since it is never a decimal
//! mark, then a comma); with semicolons a decimal comma is read (`1,5;2,5;3,5`). Double quotes
//! group a field and are removed (`"x","y","z"`). An optional header line names the columns
//! (any line with a token that is not a number; CloudCompare's `//X,Y,Z` too); a column named
//! `Classification` or `class` (any case) becomes the `classification` attribute, which the
//! LAS writer uses as the point's class.
//! Without a header: 3 columns are x y z; 4 add intensity; 6 add red green blue when the
//! extra columns are integers in 0..=255 (else scalar_3..); 7 are x y z intensity r g b
//! under the same test. Lines starting with `#` are comments.
//!
//! PTS: the first line is the point count, then `x y z [intensity] [r g b]`.
//!
//! Every column other than x/y/z is kept as an f64 attribute, so text values survive a write
//! to PLY (as double) exactly; colours are derived from red/green/blue whatever their range
//! (0..1, 0..255 or 16-bit).

use std::io::{BufRead, Read, Write};

use crate::cloud::{origin_for, AttrData, Attribute, Format, PointCloud, ScalarType, SourceInfo};
use crate::geometry::{DVec3, Vec3};
use crate::io::{IoError, ReadOptions, Result};

/// Longest line accepted.
const MAX_LINE: u64 = 1 << 16;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Delim {
    Whitespace,
    Char(char),
}

impl Delim {
    /// A semicolon first (it is never a decimal mark, so `1,5;2,5;3,5` is semicolon-separated
    /// with decimal commas), then a comma, else whitespace.
    fn detect(line: &str) -> Delim {
        if line.contains(';') {
            Delim::Char(';')
        } else if line.contains(',') {
            Delim::Char(',')
        } else {
            Delim::Whitespace
        }
    }

    /// Split a line into trimmed fields. With a character delimiter, double quotes group a
    /// field (a delimiter inside quotes does not split it) and are removed around it, so a
    /// header `"x","y","z"` names x, y and z.
    fn split<'a>(self, line: &'a str, out: &mut Vec<&'a str>) {
        out.clear();
        match self {
            Delim::Whitespace => out.extend(line.split_ascii_whitespace()),
            Delim::Char(c) => {
                let mut start = 0;
                let mut quoted = false;
                for (i, ch) in line.char_indices() {
                    if ch == '"' {
                        quoted = !quoted;
                    } else if ch == c && !quoted {
                        out.push(unquote(&line[start..i]));
                        start = i + ch.len_utf8();
                    }
                }
                out.push(unquote(&line[start..]));
            }
        }
    }

    /// Parse a number field: with `;` as the delimiter a decimal comma is accepted.
    fn number(self, tok: &str) -> Option<f64> {
        match self {
            Delim::Char(';') if tok.contains(',') => tok.replace(',', ".").parse().ok(),
            _ => tok.parse().ok(),
        }
    }
}

/// A field trimmed, without the double quotes around it.
fn unquote(field: &str) -> &str {
    let t = field.trim();
    t.strip_prefix('"').and_then(|t| t.strip_suffix('"')).map_or(t, str::trim)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    X,
    Y,
    Z,
    /// Attribute column k.
    Attr(usize),
    Skip,
}

struct Lines<R> {
    r: R,
    buf: String,
    line: u64,
}

impl<R: BufRead> Lines<R> {
    /// Next line that is neither blank nor a `#` comment, trimmed.
    fn next(&mut self) -> Result<Option<&str>> {
        loop {
            self.buf.clear();
            let got = Read::take(&mut self.r, MAX_LINE).read_line(&mut self.buf).map_err(|e| {
                if e.kind() == std::io::ErrorKind::InvalidData {
                    IoError::MalformedNumber { line: self.line + 1, token: "<not UTF-8>".into(), field: "line".into() }
                } else {
                    e.into()
                }
            })?;
            if got == 0 {
                return Ok(None);
            }
            self.line += 1;
            let t = self.buf.trim();
            if !t.is_empty() && !t.starts_with('#') {
                return Ok(Some(self.buf.trim()));
            }
        }
    }
}

struct Table {
    roles: Vec<Role>,
    attrs: Vec<Attribute>,
    delim: Delim,
}

fn table_from_header(names: &[&str], delim: Delim) -> Result<Table> {
    let mut roles = Vec::new();
    let mut attrs = Vec::new();
    for raw in names {
        let n = raw.trim_start_matches("//").trim().to_ascii_lowercase();
        let role = match n.as_str() {
            "x" => Role::X,
            "y" => Role::Y,
            "z" => Role::Z,
            "" => Role::Skip,
            other => {
                let ty = ScalarType::F64;
                let name = match other {
                    // The class column of CloudCompare, LAStools and most exporters: the LAS
                    // classification (bridgeseg's `label` is kept under its own name).
                    "classification" | "class" => "classification".to_string(),
                    "r" => "red".to_string(),
                    "g" => "green".to_string(),
                    "b" => "blue".to_string(),
                    "i" => "intensity".to_string(),
                    _ => raw.trim_start_matches("//").trim().replace(char::is_whitespace, "_"),
                };
                attrs.push(Attribute { name, data: AttrData::with_capacity(ty, 0) });
                Role::Attr(attrs.len() - 1)
            }
        };
        roles.push(role);
    }
    for (axis, role) in [("x", Role::X), ("y", Role::Y), ("z", Role::Z)] {
        if !roles.contains(&role) {
            return Err(IoError::MissingCoordinate { axis, available: names.join(", ") });
        }
    }
    Ok(Table { roles, attrs, delim })
}

fn is_byte(tok: &str) -> bool {
    tok.parse::<u16>().is_ok_and(|v| v <= 255)
}

/// Column meaning for a headerless file, from the first row.
fn table_from_row(toks: &[&str], delim: Delim, pts: bool) -> Result<Table> {
    let n = toks.len();
    if n < 3 {
        return Err(IoError::ColumnCount { line: 0, expected: 3, found: n });
    }
    let mut names: Vec<String> = vec!["x".into(), "y".into(), "z".into()];
    let rgb_at = |k: usize| n >= k + 3 && toks[k..k + 3].iter().all(|t| is_byte(t));
    match n {
        4 => names.push("intensity".into()),
        6 if rgb_at(3) => names.extend(["red", "green", "blue"].map(String::from)),
        7 if rgb_at(4) => names.extend(["intensity", "red", "green", "blue"].map(String::from)),
        _ => {
            if pts && n != 3 {
                return Err(IoError::ColumnCount { line: 0, expected: 7, found: n });
            }
            names.extend((3..n).map(|k| format!("scalar_{k}")));
        }
    }
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    table_from_header(&refs, delim)
}

fn read_rows<R: BufRead>(
    lines: &mut Lines<R>,
    mut pending: Option<String>,
    mut table: Table,
    limit: u64,
    opts: &ReadOptions,
) -> Result<(DVec3, Vec<Vec3>, Vec<Attribute>, Delim)> {
    let fields: Vec<String> = table
        .roles
        .iter()
        .map(|role| match role {
            Role::X => "x".to_string(),
            Role::Y => "y".to_string(),
            Role::Z => "z".to_string(),
            Role::Attr(k) => table.attrs[*k].name.clone(),
            Role::Skip => String::new(),
        })
        .collect();
    let mut points = Vec::new();
    let mut origin: Option<DVec3> = None;
    let mut bad = 0u64;
    let mut first_bad = 0u64;
    let mut line = String::new();
    while (points.len() as u64) < limit {
        match pending.take() {
            Some(s) => line = s,
            None => match lines.next()? {
                Some(s) => {
                    line.clear();
                    line.push_str(s);
                }
                None => break,
            },
        }
        let line_no = lines.line;
        let mut toks = Vec::with_capacity(fields.len());
        table.delim.split(&line, &mut toks);
        if toks.len() != table.roles.len() {
            return Err(IoError::ColumnCount { line: line_no, expected: table.roles.len(), found: toks.len() });
        }
        if points.len() as u64 >= opts.max_points {
            return Err(IoError::TooManyPoints { declared: points.len() as u64 + 1, max: opts.max_points });
        }
        let mut p = [0f64; 3];
        for ((tok, role), field) in toks.iter().zip(&table.roles).zip(&fields) {
            let malformed = || IoError::MalformedNumber { line: line_no, token: tok.chars().take(40).collect(), field: field.clone() };
            let delim = table.delim;
            let num = || delim.number(tok).ok_or_else(malformed);
            match role {
                Role::Skip => {}
                Role::X => p[0] = num()?,
                Role::Y => p[1] = num()?,
                Role::Z => p[2] = num()?,
                Role::Attr(k) => match &mut table.attrs[*k].data {
                    AttrData::F64(v) => v.push(num()?),
                    _ => unreachable!("text attributes are f64"),
                },
            }
        }
        let finite = p.iter().all(|c| c.is_finite());
        if !finite {
            if bad == 0 {
                first_bad = points.len() as u64;
            }
            bad += 1;
        }
        if origin.is_none() && finite {
            origin = Some(origin_for(DVec3::from_array(p)));
        }
        let o = origin.unwrap_or(DVec3::ZERO);
        points.push(Vec3::new((p[0] - o.x) as f32, (p[1] - o.y) as f32, (p[2] - o.z) as f32));
    }
    if bad > 0 {
        return Err(IoError::NonFiniteCoordinates { count: bad, first: first_bad });
    }
    if points.is_empty() {
        return Err(IoError::Empty);
    }
    Ok((origin.unwrap_or(DVec3::ZERO), points, table.attrs, table.delim))
}

fn build(origin: DVec3, points: Vec<Vec3>, attributes: Vec<Attribute>, format: Format, detail: String) -> PointCloud {
    let mut c = PointCloud {
        origin,
        points,
        color: None,
        intensity: None,
        attributes,
        source: SourceInfo { format, detail, ..SourceInfo::generated(ScalarType::F64) },
    };
    c.derive_views();
    c
}

/// Read XYZ/TXT/CSV.
pub fn read_xyz<R: BufRead>(r: R, opts: &ReadOptions) -> Result<PointCloud> {
    let mut lines = Lines { r, buf: String::new(), line: 0 };
    let first = lines.next()?.ok_or(IoError::Empty)?.to_string();
    let delim = Delim::detect(&first);
    let mut toks = Vec::new();
    delim.split(&first, &mut toks);
    let header = first.starts_with("//") || toks.iter().any(|t| delim.number(t).is_none());
    let (table, pending) = if header { (table_from_header(&toks, delim)?, None) } else { (table_from_row(&toks, delim, false)?, Some(first.clone())) };
    let (origin, points, attrs, delim) = read_rows(&mut lines, pending, table, u64::MAX, opts)?;
    let d = match delim {
        Delim::Whitespace => "whitespace".to_string(),
        Delim::Char(c) => format!("{c:?}"),
    };
    Ok(build(origin, points, attrs, Format::Xyz, format!("text, {d}-separated{}", if header { ", with header" } else { "" })))
}

/// Read Leica PTS.
pub fn read_pts<R: BufRead>(r: R, opts: &ReadOptions) -> Result<PointCloud> {
    let mut lines = Lines { r, buf: String::new(), line: 0 };
    let first = lines.next()?.ok_or(IoError::Empty)?.to_string();
    let declared: u64 =
        first.parse().map_err(|_| IoError::MalformedNumber { line: lines.line, token: first.chars().take(40).collect(), field: "PTS point count".into() })?;
    if declared > opts.max_points {
        return Err(IoError::TooManyPoints { declared, max: opts.max_points });
    }
    if declared == 0 {
        return Err(IoError::Empty);
    }
    let row = lines.next()?.ok_or(IoError::Truncated { format: "PTS", what: "points".into(), declared, actual: 0 })?.to_string();
    let delim = Delim::detect(&row);
    let mut toks = Vec::new();
    delim.split(&row, &mut toks);
    let table = table_from_row(&toks, delim, true).map_err(|e| match e {
        IoError::ColumnCount { expected, found, .. } => IoError::ColumnCount { line: lines.line, expected, found },
        e => e,
    })?;
    let (origin, points, attrs, _) = read_rows(&mut lines, Some(row), table, declared, opts)?;
    if (points.len() as u64) < declared {
        return Err(IoError::Truncated { format: "PTS", what: "points".into(), declared, actual: points.len() as u64 });
    }
    let mut c = build(origin, points, attrs, Format::Pts, "PTS".into());
    if lines.next()?.is_some() {
        c.source.warnings.push(format!("lines after the {declared} declared points were ignored"));
    }
    Ok(c)
}

/// Write space-separated text with a header line: x y z, every attribute, then `label`.
pub fn write_xyz<W: Write>(w: W, cloud: &PointCloud, labels: Option<&[crate::labels::Label]>) -> Result<W> {
    let mut w = std::io::BufWriter::new(w);
    let attrs: Vec<&Attribute> = cloud.attributes.iter().filter(|a| labels.is_none() || a.name != "label").collect();
    let mut head = String::from("x y z");
    for a in &attrs {
        head.push(' ');
        head.push_str(&a.name.replace(char::is_whitespace, "_"));
    }
    if labels.is_some() {
        head.push_str(" label");
    }
    writeln!(w, "{head}")?;
    let mut line = String::new();
    for i in 0..cloud.len() {
        use std::fmt::Write as _;
        line.clear();
        let p = cloud.world(i);
        let _ = write!(line, "{:.6} {:.6} {:.6}", p.x, p.y, p.z);
        for a in &attrs {
            let _ = write!(line, " {}", a.data.get_f64(i));
        }
        if let Some(l) = labels {
            let _ = write!(line, " {}", l[i]);
        }
        line.push('\n');
        w.write_all(line.as_bytes())?;
    }
    w.into_inner().map_err(|e| IoError::Io(e.into_error()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn xyz(s: &str) -> Result<PointCloud> {
        read_xyz(Cursor::new(s.as_bytes()), &ReadOptions::default())
    }

    #[test]
    fn headerless_columns() {
        let c = xyz("1 2 3\n4 5 6\n").unwrap();
        assert_eq!(c.len(), 2);
        assert!(c.attributes.is_empty());
        let c = xyz("1\t2\t3\t0.5\n").unwrap();
        assert_eq!(c.intensity.unwrap(), vec![0.5]);
        let c = xyz("1 2 3 10 20 30\n").unwrap();
        assert_eq!(c.color.unwrap()[0], [10, 20, 30]);
        let c = xyz("1 2 3 0.1 0.2 0.9\n").unwrap();
        assert!(c.color.is_none());
        assert_eq!(c.attributes[0].name, "scalar_3");
        let c = xyz("1 2 3 -12 10 20 30\n").unwrap();
        assert_eq!(c.intensity.unwrap(), vec![-12.0]);
    }

    #[test]
    fn csv_with_header_and_georef() {
        let c = xyz("X,Y,Z,Intensity,label\n551234.567,5412345.678,78.9,7,3\n551235.5,5412346.0,79.0,8,1\n").unwrap();
        assert_eq!(c.len(), 2);
        let w = c.world(0);
        assert!((w.x - 551234.567).abs() < 1e-3 && (w.y - 5412345.678).abs() < 1e-3, "{w:?}");
        assert_eq!(c.labels_from("label").unwrap(), vec![crate::labels::PIER, crate::labels::DECK]);
        let c = xyz("//X Y Z R G B\n1 2 3 4 5 6\n").unwrap();
        assert_eq!(c.color.unwrap()[0], [4, 5, 6]);
    }

    #[test]
    fn malformed_rows_name_the_line() {
        let e = xyz("1 2 3\n# comment\n4 x 6\n").unwrap_err();
        assert!(matches!(e, IoError::MalformedNumber { line: 3, .. }), "{e}");
        let e = xyz("1 2 3\n4 5\n").unwrap_err();
        assert!(matches!(e, IoError::ColumnCount { line: 2, expected: 3, found: 2 }), "{e}");
        let e = xyz("a,b,c\n1,2,3\n").unwrap_err();
        assert!(matches!(e, IoError::MissingCoordinate { axis: "x", .. }), "{e}");
        let c = xyz("x y z red green blue\n1 2 3 25600 26624 65535\n").unwrap();
        assert_eq!(c.color.unwrap()[0], [100, 104, 255], "16-bit colours in text are scaled");
        let e = xyz("1 nan 3\n1 2 3\n").unwrap_err();
        assert!(matches!(e, IoError::NonFiniteCoordinates { count: 1, first: 0 }), "{e}");
    }

    #[test]
    fn pts_counts_and_truncation() {
        let c = read_pts(Cursor::new("2\n1 2 3 -100 10 20 30\n4 5 6 200 40 50 60\n"), &ReadOptions::default()).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c.color.unwrap()[1], [40, 50, 60]);
        assert_eq!(c.intensity.unwrap(), vec![-100.0, 200.0]);
        let e = read_pts(Cursor::new("3\n1 2 3\n"), &ReadOptions::default()).unwrap_err();
        assert!(matches!(e, IoError::Truncated { declared: 3, actual: 1, .. }), "{e}");
        let e = read_pts(Cursor::new("1000000000000\n1 2 3\n"), &ReadOptions::default()).unwrap_err();
        assert!(matches!(e, IoError::TooManyPoints { .. }), "{e}");
    }

    #[test]
    fn write_then_read_text() {
        let c = xyz("x y z intensity label\n551234.567 5412345.678 78.9 0.25 4\n").unwrap();
        let mut out = Vec::new();
        write_xyz(&mut out, &c, None).unwrap();
        let back = xyz(std::str::from_utf8(&out).unwrap()).unwrap();
        assert!((back.world(0) - c.world(0)).abs().max_element() < 1e-3);
        assert_eq!(back.attributes, c.attributes);
    }
}

//! PCD v0.7 (`DATA ascii` and `DATA binary`) into [`PointXyzRgb`].
//!
//! Hand-written: `pcd-rs` (the one maintained crate) reads a runtime schema only as a
//! `Vec` of `Vec`s per point, its typed reader fixes the schema at compile time (and panics
//! on a field-name mismatch), and it allocates what a compressed header claims. The format
//! is a dozen header lines and fixed-size records, so a reader that checks every count
//! against the body first is short.
//!
//! Colour is a packed `rgb`/`rgba` field (`0x00RRGGBB` in the bits of a `F 4` or `U 4`
//! value; in ascii PCL writes those bits as an unsigned integer, which we read as such, and
//! a decimal float's bits otherwise) or separate `r g b` fields.

use super::file::{CloudFileError, CloudFormat, channel_from_f64};
use super::point::PointXyzRgb;

const F: CloudFormat = CloudFormat::Pcd;

/// A value type of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Float,
    Signed,
    Unsigned,
}

#[derive(Debug, Clone, PartialEq)]
struct Field {
    name: String,
    size: usize,
    kind: Kind,
    count: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Data {
    Ascii,
    Binary,
}

#[derive(Debug, Clone, PartialEq)]
struct Header {
    fields: Vec<Field>,
    points: usize,
    data: Data,
    /// Bytes of the header, up to and including the `DATA` line.
    len: usize,
}

/// Where each value the pipeline needs sits in a record.
#[derive(Debug, Clone, Copy)]
enum Colour {
    /// One packed field (index into the value list).
    Packed(usize),
    /// Three fields.
    Channels([usize; 3]),
}

#[derive(Debug, Clone, Copy)]
struct Layout {
    xyz: [usize; 3],
    colour: Colour,
}

fn header_error(message: impl Into<String>) -> CloudFileError {
    CloudFileError::Header(F, message.into())
}

fn numbers(key: &str, words: &[&str]) -> Result<Vec<usize>, CloudFileError> {
    words
        .iter()
        .map(|w| w.parse().map_err(|_| header_error(format!("{key}: '{w}' is not a count"))))
        .collect()
}

/// Parses the header lines up to `DATA`.
fn parse_header(bytes: &[u8]) -> Result<Header, CloudFileError> {
    let (mut names, mut sizes, mut types, mut counts) = (None, None, None, None);
    let (mut width, mut height, mut points) = (None, None, None);
    let mut offset = 0;
    while offset < bytes.len() {
        let end = bytes[offset..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |i| offset + i + 1);
        let line =
            std::str::from_utf8(&bytes[offset..end]).map_err(|_| header_error("header is not text"))?;
        offset = end;
        let words: Vec<&str> = line.split_whitespace().collect();
        let Some((&key, rest)) = words.split_first() else { continue };
        match key {
            k if k.starts_with('#') => {}
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => names = Some(rest.iter().map(|s| s.to_string()).collect::<Vec<_>>()),
            "SIZE" => sizes = Some(numbers(key, rest)?),
            "COUNT" => counts = Some(numbers(key, rest)?),
            "TYPE" => types = Some(rest.iter().map(|s| s.to_string()).collect::<Vec<_>>()),
            "WIDTH" => width = numbers(key, rest)?.first().copied(),
            "HEIGHT" => height = numbers(key, rest)?.first().copied(),
            "POINTS" => points = numbers(key, rest)?.first().copied(),
            "DATA" => {
                let data = match rest.first().copied() {
                    Some("ascii") => Data::Ascii,
                    Some("binary") => Data::Binary,
                    Some("binary_compressed") => {
                        return Err(header_error(
                            "DATA binary_compressed is not supported: save as binary or ascii",
                        ));
                    }
                    other => {
                        return Err(header_error(format!("DATA must be ascii or binary, got {other:?}")));
                    }
                };
                let fields = fields(names, sizes, types, counts)?;
                let points = point_count(width, height, points)?;
                return Ok(Header { fields, points, data, len: offset });
            }
            other => return Err(header_error(format!("unknown header line '{other}'"))),
        }
    }
    Err(header_error("no DATA line"))
}

fn point_count(
    width: Option<usize>,
    height: Option<usize>,
    points: Option<usize>,
) -> Result<usize, CloudFileError> {
    let width = width.ok_or_else(|| header_error("no WIDTH"))?;
    let height = height.unwrap_or(1);
    let product = width.checked_mul(height).ok_or_else(|| header_error("WIDTH × HEIGHT overflows"))?;
    match points {
        Some(p) if p != product => Err(CloudFileError::CountMismatch(
            F,
            format!("POINTS {p} differs from WIDTH × HEIGHT = {width} × {height}"),
        )),
        _ => Ok(product),
    }
}

fn fields(
    names: Option<Vec<String>>,
    sizes: Option<Vec<usize>>,
    types: Option<Vec<String>>,
    counts: Option<Vec<usize>>,
) -> Result<Vec<Field>, CloudFileError> {
    let names = names.ok_or_else(|| header_error("no FIELDS"))?;
    let sizes = sizes.ok_or_else(|| header_error("no SIZE"))?;
    let types = types.ok_or_else(|| header_error("no TYPE"))?;
    let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
    if sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
        return Err(CloudFileError::CountMismatch(
            F,
            format!(
                "FIELDS has {} entries, SIZE {}, TYPE {}, COUNT {}",
                names.len(),
                sizes.len(),
                types.len(),
                counts.len()
            ),
        ));
    }
    names
        .into_iter()
        .zip(sizes)
        .zip(types)
        .zip(counts)
        .map(|(((name, size), t), count)| {
            let kind = match (t.as_str(), size) {
                ("F", 4 | 8) => Kind::Float,
                ("I", 1 | 2 | 4 | 8) => Kind::Signed,
                ("U", 1 | 2 | 4 | 8) => Kind::Unsigned,
                _ => {
                    return Err(header_error(format!(
                        "field '{name}': TYPE {t} with SIZE {size} is not a PCD type"
                    )));
                }
            };
            if count == 0 || count > 4096 {
                return Err(header_error(format!("field '{name}': COUNT {count} out of 1..=4096")));
            }
            Ok(Field { name, size, kind, count })
        })
        .collect()
}

/// Index of each needed field's first value in a record's value list.
fn layout(fields: &[Field]) -> Result<Layout, CloudFileError> {
    let mut first = Vec::with_capacity(fields.len());
    let mut n = 0;
    for f in fields {
        first.push(n);
        n += f.count;
    }
    let find = |name: &str| fields.iter().position(|f| f.name == name).map(|i| first[i]);
    let axis =
        |name: &str| find(name).ok_or_else(|| CloudFileError::MissingField(F, format!("field '{name}'")));
    let xyz = [axis("x")?, axis("y")?, axis("z")?];
    let packed = fields.iter().position(|f| (f.name == "rgb" || f.name == "rgba") && f.size == 4);
    let colour = match (packed, find("r"), find("g"), find("b")) {
        (Some(i), ..) => Colour::Packed(first[i]),
        (None, Some(r), Some(g), Some(b)) => Colour::Channels([r, g, b]),
        _ => {
            return Err(CloudFileError::MissingField(
                F,
                "colour ('rgb'/'rgba' packed in 4 bytes, or 'r g b')".into(),
            ));
        }
    };
    Ok(Layout { xyz, colour })
}

/// One value of a record: its number and, for a packed colour, its raw 32 bits.
#[derive(Debug, Clone, Copy, Default)]
struct Value {
    number: f64,
    bits: u32,
    is_float: bool,
}

fn point_from(values: &[Value], layout: &Layout) -> PointXyzRgb {
    let xyz = layout.xyz.map(|i| values[i].number as f32);
    let rgb = match layout.colour {
        Colour::Packed(i) => {
            let b = values[i].bits;
            [(b >> 16) as u8, (b >> 8) as u8, b as u8]
        }
        Colour::Channels(c) => c.map(|i| channel_from_f64(values[i].number, values[i].is_float)),
    };
    PointXyzRgb::new(xyz, rgb)
}

/// Reads a PCD file (module doc) with at most `max_points` points.
pub fn read_pcd(bytes: &[u8], max_points: usize) -> Result<Vec<PointXyzRgb>, CloudFileError> {
    let header = parse_header(bytes)?;
    let layout = layout(&header.fields)?;
    if header.points > max_points {
        return Err(CloudFileError::TooManyPoints {
            format: F,
            count: header.points as u64,
            max: max_points,
        });
    }
    let body = &bytes[header.len..];
    match header.data {
        Data::Binary => read_binary(body, &header, &layout),
        Data::Ascii => read_ascii(body, &header, &layout),
    }
}

fn read_binary(body: &[u8], header: &Header, layout: &Layout) -> Result<Vec<PointXyzRgb>, CloudFileError> {
    let record: usize = header.fields.iter().map(|f| f.size * f.count).sum();
    let need = header.points.saturating_mul(record);
    if body.len() < need {
        return Err(CloudFileError::Truncated(
            F,
            format!(
                "{} points of {record} bytes need {need} bytes, the body has {}",
                header.points,
                body.len()
            ),
        ));
    }
    if body.len() > need {
        return Err(CloudFileError::CountMismatch(
            F,
            format!("{} bytes follow the header's {} points", body.len() - need, header.points),
        ));
    }
    let mut values = vec![Value::default(); header.fields.iter().map(|f| f.count).sum()];
    let mut points = Vec::with_capacity(header.points);
    for chunk in body.chunks_exact(record.max(1)).take(header.points) {
        let (mut at, mut k) = (0, 0);
        for f in &header.fields {
            for _ in 0..f.count {
                values[k] = decode(&chunk[at..at + f.size], f);
                at += f.size;
                k += 1;
            }
        }
        let p = point_from(&values, layout);
        if p.is_finite() {
            points.push(p);
        }
    }
    Ok(points)
}

fn decode(b: &[u8], f: &Field) -> Value {
    let le = |n: usize| b[..n].iter().rev().fold(0u64, |acc, &x| (acc << 8) | u64::from(x));
    let raw = le(f.size);
    let number = match (f.kind, f.size) {
        (Kind::Float, 4) => f64::from(f32::from_bits(raw as u32)),
        (Kind::Float, _) => f64::from_bits(raw),
        (Kind::Unsigned, _) => raw as f64,
        (Kind::Signed, n) => {
            let shift = 64 - 8 * n as u32;
            (((raw << shift) as i64) >> shift) as f64
        }
    };
    Value { number, bits: raw as u32, is_float: f.kind == Kind::Float }
}

fn read_ascii(body: &[u8], header: &Header, layout: &Layout) -> Result<Vec<PointXyzRgb>, CloudFileError> {
    let text =
        std::str::from_utf8(body).map_err(|_| CloudFileError::Body(F, "ascii body is not text".into()))?;
    let per_record: usize = header.fields.iter().map(|f| f.count).sum();
    // Each value takes at least a digit and a separator: refuse a count the body cannot hold.
    if header.points > body.len() / (2 * per_record) + 1 {
        return Err(CloudFileError::Truncated(
            F,
            format!(
                "the header declares {} points, the {}-byte body cannot hold them",
                header.points,
                body.len()
            ),
        ));
    }
    let mut values = vec![Value::default(); per_record];
    let mut points = Vec::with_capacity(header.points);
    let mut records = 0;
    for (line_no, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace().peekable();
        if words.peek().is_none() {
            continue;
        }
        if records == header.points {
            return Err(CloudFileError::CountMismatch(
                F,
                format!("more than the header's {} points", header.points),
            ));
        }
        let mut k = 0;
        for f in &header.fields {
            for _ in 0..f.count {
                let Some(word) = words.next() else {
                    return Err(CloudFileError::Body(
                        F,
                        format!("data line {}: expected {per_record} values", line_no + 1),
                    ));
                };
                values[k] = parse_word(word, f).ok_or_else(|| {
                    CloudFileError::Body(
                        F,
                        format!("data line {}: '{word}' is not a {:?} value", line_no + 1, f.kind),
                    )
                })?;
                k += 1;
            }
        }
        if words.next().is_some() {
            return Err(CloudFileError::Body(
                F,
                format!("data line {}: more than {per_record} values", line_no + 1),
            ));
        }
        records += 1;
        let p = point_from(&values, layout);
        if p.is_finite() {
            points.push(p);
        }
    }
    if records < header.points {
        return Err(CloudFileError::Truncated(
            F,
            format!("{records} of the header's {} points", header.points),
        ));
    }
    Ok(points)
}

fn parse_word(word: &str, f: &Field) -> Option<Value> {
    let is_float = f.kind == Kind::Float;
    // PCL writes packed colour bits as an unsigned integer even in an `F` field.
    if let Ok(u) = word.parse::<u64>() {
        let bits = if is_float && u > u64::from(u32::MAX) { return None } else { u as u32 };
        let number = if is_float && f.size == 4 && (f.name == "rgb" || f.name == "rgba") {
            f64::from(f32::from_bits(bits))
        } else {
            u as f64
        };
        return Some(Value { number, bits, is_float });
    }
    let number: f64 = word.parse().ok()?;
    Some(Value { number, bits: (number as f32).to_bits(), is_float })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(fields: &str, size: &str, ty: &str, points: usize, data: &str) -> String {
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\n\
COUNT {}\nWIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n",
            vec!["1"; fields.split(' ').count()].join(" ")
        )
    }

    fn packed(r: u8, g: u8, b: u8) -> u32 {
        (u32::from(r) << 16) | (u32::from(g) << 8) | u32::from(b)
    }

    #[test]
    fn ascii_with_packed_and_separate_colour() {
        let bits = packed(200, 10, 5);
        let text = header("x y z rgb", "4 4 4 4", "F F F F", 2, "ascii")
            + &format!("0.1 0.2 0.3 {bits}\n1 2 3 {bits}\n");
        let p = read_pcd(text.as_bytes(), 10).expect("ascii");
        assert_eq!(p[0], PointXyzRgb::new([0.1, 0.2, 0.3], [200, 10, 5]));
        let text = header("x y z r g b", "4 4 4 1 1 1", "F F F U U U", 1, "ascii") + "0.5 nan 1 7 8 9\n";
        assert!(read_pcd(text.as_bytes(), 10).expect("ascii").is_empty(), "non-finite points are dropped");
        let text = header("x y z r g b", "4 4 4 1 1 1", "F F F U U U", 1, "ascii") + "0.5 0 1 7 8 9\n";
        assert_eq!(read_pcd(text.as_bytes(), 10).expect("ascii")[0].rgb, [7, 8, 9]);
    }

    #[test]
    fn binary_with_packed_float_colour() {
        let mut bytes = header("x y z rgb", "4 4 4 4", "F F F F", 2, "binary").into_bytes();
        for i in 0..2 {
            for v in [i as f32, -0.5f32, 2.0] {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            bytes.extend_from_slice(&packed(1, 2, 3 + i as u8).to_le_bytes());
        }
        let p = read_pcd(&bytes, 10).expect("binary");
        assert_eq!(p[1], PointXyzRgb::new([1.0, -0.5, 2.0], [1, 2, 4]));
        assert!(matches!(read_pcd(&bytes[..bytes.len() - 1], 10), Err(CloudFileError::Truncated(..))));
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(read_pcd(&longer, 10), Err(CloudFileError::CountMismatch(..))));
        assert!(matches!(read_pcd(&bytes, 1), Err(CloudFileError::TooManyPoints { .. })));
    }

    #[test]
    fn malformed_headers_are_refused_with_the_reason() {
        let huge = header("x y z rgb", "4 4 4 4", "F F F F", 1_000_000_000_000, "binary");
        assert!(matches!(read_pcd(huge.as_bytes(), usize::MAX), Err(CloudFileError::Truncated(..))));
        let huge_ascii = header("x y z rgb", "4 4 4 4", "F F F F", 1_000_000_000_000, "ascii") + "1 2 3 4\n";
        assert!(matches!(read_pcd(huge_ascii.as_bytes(), usize::MAX), Err(CloudFileError::Truncated(..))));
        let no_colour = header("x y z", "4 4 4", "F F F", 1, "ascii") + "1 2 3\n";
        assert!(matches!(read_pcd(no_colour.as_bytes(), 10), Err(CloudFileError::MissingField(..))));
        let no_y = header("x z rgb", "4 4 4", "F F F", 1, "ascii") + "1 2 3\n";
        assert!(matches!(read_pcd(no_y.as_bytes(), 10), Err(CloudFileError::MissingField(..))));
        let sizes = header("x y z rgb", "4 4 4", "F F F F", 1, "ascii") + "1 2 3 4\n";
        assert!(matches!(read_pcd(sizes.as_bytes(), 10), Err(CloudFileError::CountMismatch(..))));
        let points = header("x y z rgb", "4 4 4 4", "F F F F", 2, "ascii").replace("POINTS 2", "POINTS 3");
        assert!(matches!(read_pcd(points.as_bytes(), 10), Err(CloudFileError::CountMismatch(..))));
        let compressed = header("x y z rgb", "4 4 4 4", "F F F F", 1, "binary_compressed");
        assert!(matches!(read_pcd(compressed.as_bytes(), 10), Err(CloudFileError::Header(..))));
        let short = header("x y z rgb", "4 4 4 4", "F F F F", 2, "ascii") + "1 2 3 4\n";
        assert!(matches!(read_pcd(short.as_bytes(), 10), Err(CloudFileError::Truncated(..))));
        let long = header("x y z rgb", "4 4 4 4", "F F F F", 1, "ascii") + "1 2 3 4\n1 2 3 4\n";
        assert!(matches!(read_pcd(long.as_bytes(), 10), Err(CloudFileError::CountMismatch(..))));
        let word = header("x y z rgb", "4 4 4 4", "F F F F", 1, "ascii") + "1 2 three 4\n";
        assert!(matches!(read_pcd(word.as_bytes(), 10), Err(CloudFileError::Body(..))));
        assert!(matches!(read_pcd(b"FIELDS x\n", 10), Err(CloudFileError::Header(..))));
    }
}

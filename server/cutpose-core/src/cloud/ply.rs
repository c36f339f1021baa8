//! PLY (ascii, binary little/big endian) by `ply-rs-bw`, into [`PointXyzRgb`].
//!
//! The crate parses the header and the body; around it we check what it does not: the
//! `vertex` element and its `x y z` and colour properties (`red green blue`, `r g b` or
//! `diffuse_*`), the body's length against the header's count before anything is read (its
//! own preallocation is capped, but a claim of 10¹² vertices would still be read until the
//! body runs out), and data left over after the last vertex.

use std::io::Cursor;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType,
};

use super::file::{CloudFileError, CloudFormat, channel_from_f64};
use super::point::PointXyzRgb;

const F: CloudFormat = CloudFormat::Ply;

const COLOUR_NAMES: [[&str; 3]; 3] =
    [["red", "green", "blue"], ["r", "g", "b"], ["diffuse_red", "diffuse_green", "diffuse_blue"]];

/// One vertex as the crate fills it.
#[derive(Debug, Default, Clone, Copy)]
struct Vertex(PointXyzRgb);

fn scalar(p: &Property) -> Option<(f64, bool)> {
    Some(match *p {
        Property::Char(v) => (f64::from(v), false),
        Property::UChar(v) => (f64::from(v), false),
        Property::Short(v) => (f64::from(v), false),
        Property::UShort(v) => (f64::from(v), false),
        Property::Int(v) => (f64::from(v), false),
        Property::UInt(v) => (f64::from(v), false),
        Property::Float(v) => (f64::from(v), true),
        Property::Double(v) => (v, true),
        _ => return None,
    })
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let slot = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            "red" | "r" | "diffuse_red" => 3,
            "green" | "g" | "diffuse_green" => 4,
            "blue" | "b" | "diffuse_blue" => 5,
            _ => return PropertyAccessResult::Ignored,
        };
        let Some((v, is_float)) = scalar(&property) else { return PropertyAccessResult::UnsupportedType };
        if slot < 3 {
            self.0.xyz_m[slot] = v as f32;
        } else {
            self.0.rgb[slot - 3] = channel_from_f64(v, is_float);
        }
        PropertyAccessResult::Set
    }
}

/// Elements other than `vertex`, read past and dropped.
#[derive(Debug, Default)]
struct Skipped;

impl PropertyAccess for Skipped {
    fn new() -> Self {
        Self
    }
}

fn scalar_size(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Checks the vertex element has coordinates and colour as scalars.
fn check_vertex(vertex: &ElementDef) -> Result<(), CloudFileError> {
    let is_scalar =
        |name: &str| vertex.properties.get(name).map(|p| matches!(p.data_type, PropertyType::Scalar(_)));
    for axis in ["x", "y", "z"] {
        match is_scalar(axis) {
            None => return Err(CloudFileError::MissingField(F, format!("vertex property '{axis}'"))),
            Some(false) => {
                return Err(CloudFileError::Header(F, format!("vertex property '{axis}' is a list")));
            }
            Some(true) => {}
        }
    }
    if !COLOUR_NAMES.iter().any(|names| names.iter().all(|n| is_scalar(n) == Some(true))) {
        return Err(CloudFileError::MissingField(F, "vertex colour ('red green blue' or 'r g b')".into()));
    }
    Ok(())
}

/// Refuses a count the remaining body cannot hold, before reading it.
fn check_room(vertex: &ElementDef, encoding: Encoding, body_len: usize) -> Result<(), CloudFileError> {
    let count = vertex.count;
    match encoding {
        Encoding::Ascii => {
            // Each value takes at least a digit and a separator.
            let min_line = 2 * vertex.properties.len().max(1);
            if count > body_len / min_line + 1 {
                return Err(CloudFileError::Truncated(
                    F,
                    format!(
                        "the header declares {count} vertices, the {body_len}-byte body cannot hold them"
                    ),
                ));
            }
        }
        Encoding::BinaryLittleEndian | Encoding::BinaryBigEndian => {
            let mut stride = 0usize;
            for p in vertex.properties.values() {
                match &p.data_type {
                    PropertyType::Scalar(t) => stride += scalar_size(t),
                    PropertyType::List(..) => return Ok(()),
                }
            }
            let need = count.saturating_mul(stride);
            if need > body_len {
                return Err(CloudFileError::Truncated(
                    F,
                    format!("{count} vertices of {stride} bytes need {need} bytes, the body has {body_len}"),
                ));
            }
        }
    }
    Ok(())
}

/// Reads the vertices of a PLY file (module doc).
pub fn read_ply(bytes: &[u8], max_points: usize) -> Result<Vec<PointXyzRgb>, CloudFileError> {
    let mut reader = Reader::new(Cursor::new(bytes));
    let vertex_parser = Parser::<Vertex>::new();
    let header =
        vertex_parser.read_header(&mut reader).map_err(|e| CloudFileError::Header(F, e.to_string()))?;
    let vertex = header
        .elements
        .get("vertex")
        .ok_or_else(|| CloudFileError::MissingField(F, "element 'vertex'".into()))?;
    check_vertex(vertex)?;
    if vertex.count > max_points {
        return Err(CloudFileError::TooManyPoints { format: F, count: vertex.count as u64, max: max_points });
    }
    let skip_parser = Parser::<Skipped>::new();
    let mut points = Vec::new();
    let mut vertex_is_last = false;
    for (name, element) in &header.elements {
        let body_len = bytes.len() - reader.get_ref().position() as usize;
        if name != "vertex" {
            skip_parser
                .read_payload_for_element(&mut reader, element, &header)
                .map_err(|e| body_error(&e.to_string(), name))?;
            continue;
        }
        check_room(element, header.encoding, body_len)?;
        let vertices = vertex_parser
            .read_payload_for_element(&mut reader, element, &header)
            .map_err(|e| body_error(&e.to_string(), name))?;
        points = vertices.into_iter().map(|v| v.0).filter(PointXyzRgb::is_finite).collect();
        vertex_is_last = true;
    }
    if vertex_is_last {
        check_rest(&bytes[reader.get_ref().position() as usize..], header.encoding, vertex.count)?;
    }
    Ok(points)
}

fn body_error(message: &str, element: &str) -> CloudFileError {
    if message.contains("end of file") || message.contains("failed to fill whole buffer") {
        CloudFileError::Truncated(F, format!("element '{element}': {message}"))
    } else {
        CloudFileError::Body(F, format!("element '{element}': {message}"))
    }
}

/// Data after the last vertex means the header's count is wrong.
fn check_rest(rest: &[u8], encoding: Encoding, count: usize) -> Result<(), CloudFileError> {
    let left = match encoding {
        Encoding::Ascii => rest.iter().any(|b| !b.is_ascii_whitespace()),
        _ => !rest.is_empty(),
    };
    if left {
        return Err(CloudFileError::CountMismatch(
            F,
            format!("{} bytes follow the header's {count} vertices", rest.len()),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const ASCII: &str = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n0.1 0.2 0.3 255 0 10\n-1 2.5 3 1 2 3\n";

    fn binary(count_in_header: usize, vertices: usize) -> Vec<u8> {
        let mut out = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {count_in_header}\nproperty double x\n\
property double y\nproperty double z\nproperty uchar r\nproperty uchar g\nproperty uchar b\nend_header\n"
        )
        .into_bytes();
        for i in 0..vertices {
            for v in [i as f64, 0.5, -0.25] {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(&[10, 20, 30]);
        }
        out
    }

    #[test]
    fn ascii_and_binary_vertices_read_with_colour() {
        let p = read_ply(ASCII.as_bytes(), 100).expect("ascii");
        assert_eq!(
            p,
            [PointXyzRgb::new([0.1, 0.2, 0.3], [255, 0, 10]), PointXyzRgb::new([-1.0, 2.5, 3.0], [1, 2, 3])]
        );
        let p = read_ply(&binary(3, 3), 100).expect("binary");
        assert_eq!(p.len(), 3);
        assert_eq!(p[2], PointXyzRgb::new([2.0, 0.5, -0.25], [10, 20, 30]));
    }

    #[test]
    fn malformed_files_are_refused_with_the_reason() {
        let truncated = read_ply(&binary(3, 2), 100);
        assert!(matches!(truncated, Err(CloudFileError::Truncated(..))), "{truncated:?}");
        let extra = read_ply(&binary(2, 3), 100);
        assert!(matches!(extra, Err(CloudFileError::CountMismatch(..))), "{extra:?}");
        let huge = read_ply(&binary(1_000_000_000_000, 1), usize::MAX);
        assert!(matches!(huge, Err(CloudFileError::Truncated(..))), "{huge:?}");
        let limited = read_ply(&binary(3, 3), 2);
        assert!(matches!(limited, Err(CloudFileError::TooManyPoints { count: 3, max: 2, .. })));
        let no_colour =
            ASCII.replace("property uchar blue\n", "").replace(" 10\n", "\n").replace(" 3\n", "\n");
        assert!(matches!(read_ply(no_colour.as_bytes(), 100), Err(CloudFileError::MissingField(..))));
        let no_z = ASCII.replace("property float z\n", "");
        assert!(matches!(read_ply(no_z.as_bytes(), 100), Err(CloudFileError::MissingField(..))));
        let bad_header = ASCII.replace("format ascii 1.0", "format zip 1.0");
        assert!(matches!(read_ply(bad_header.as_bytes(), 100), Err(CloudFileError::Header(..))));
        let short_ascii = ASCII.replace("-1 2.5 3 1 2 3\n", "");
        assert!(matches!(read_ply(short_ascii.as_bytes(), 100), Err(CloudFileError::Truncated(..))));
        let bad_value = ASCII.replace("2.5", "two");
        assert!(matches!(read_ply(bad_value.as_bytes(), 100), Err(CloudFileError::Body(..))));
    }
}

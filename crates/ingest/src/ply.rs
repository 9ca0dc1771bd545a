//! PLY (Stanford polygon) files: the `vertex` element's `x`, `y`, `z`.
//!
//! Supported: `format ascii 1.0`, `binary_little_endian 1.0` and
//! `binary_big_endian 1.0`; `x`, `y`, `z` of type `float`/`float32` or
//! `double`/`float64` at any position among the vertex properties; other
//! properties (colour, normals, intensity, of any scalar type) skipped; other
//! elements (faces with `property list …`, edges) before or after the
//! vertices skipped. ASCII files have one element per line.

use glam::Vec3;

use crate::error::{IngestError, Scalar};
use crate::pcd::parse_float_token;

/// The `format` of a PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyFormat {
    /// Text, one element per line.
    Ascii,
    /// Little-endian binary.
    BinaryLittleEndian,
    /// Big-endian binary.
    BinaryBigEndian,
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    line: usize,
    properties: Vec<Property>,
}

fn scalar(name: &str) -> Option<Scalar> {
    Some(match name {
        "char" | "int8" => Scalar::I8,
        "uchar" | "uint8" => Scalar::U8,
        "short" | "int16" => Scalar::I16,
        "ushort" | "uint16" => Scalar::U16,
        "int" | "int32" => Scalar::I32,
        "uint" | "uint32" => Scalar::U32,
        "float" | "float32" => Scalar::F32,
        "double" | "float64" => Scalar::F64,
        _ => return None,
    })
}

/// Parses a PLY file's bytes into its vertices (sensor frame, file units).
/// `file` names it in errors. Returns the points and the format.
pub fn parse_ply(file: &str, bytes: &[u8]) -> Result<(Vec<Vec3>, PlyFormat), IngestError> {
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let next_line = |pos: &mut usize, line_no: &mut usize| -> Option<(usize, String)> {
        if *pos >= bytes.len() {
            return None;
        }
        let end = bytes[*pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| *pos + i);
        *line_no += 1;
        let text = String::from_utf8_lossy(&bytes[*pos..end])
            .trim_end_matches('\r')
            .to_owned();
        *pos = (end + 1).min(bytes.len());
        Some((*line_no, text))
    };
    match next_line(&mut pos, &mut line_no) {
        Some((_, l)) if l.trim() == "ply" => {}
        _ => {
            return Err(IngestError::line(
                file,
                1,
                "not a PLY file: the first line must be `ply`",
            ))
        }
    }
    loop {
        let Some((line, text)) = next_line(&mut pos, &mut line_no) else {
            return Err(IngestError::line(
                file,
                line_no,
                "header ends without `end_header`",
            ));
        };
        let words: Vec<&str> = text.split_whitespace().collect();
        match words.as_slice() {
            [] => {}
            ["end_header"] => break,
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, version] => {
                if *version != "1.0" {
                    return Err(IngestError::line(
                        file,
                        line,
                        format!("format version {version:?} is not 1.0"),
                    ));
                }
                format = Some(match *f {
                    "ascii" => PlyFormat::Ascii,
                    "binary_little_endian" => PlyFormat::BinaryLittleEndian,
                    "binary_big_endian" => PlyFormat::BinaryBigEndian,
                    other => {
                        return Err(IngestError::line(
                            file,
                            line,
                            format!("format {other:?} is not ascii, binary_little_endian or binary_big_endian"),
                        ))
                    }
                });
            }
            ["element", name, count] => {
                let count = count.parse::<usize>().map_err(|_| {
                    IngestError::line(
                        file,
                        line,
                        format!("element {name}: count {count:?} is not a non-negative integer"),
                    )
                })?;
                elements.push(Element {
                    name: (*name).to_owned(),
                    count,
                    line,
                    properties: Vec::new(),
                });
            }
            ["property", "list", count_ty, item_ty, _name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| IngestError::line(file, line, "property before any element"))?;
                let count = scalar(count_ty).filter(|s| !s.is_float()).ok_or_else(|| {
                    IngestError::line(
                        file,
                        line,
                        format!("list count type {count_ty:?} is not an integer type"),
                    )
                })?;
                let item = scalar(item_ty).ok_or_else(|| {
                    IngestError::line(file, line, format!("unknown type {item_ty:?}"))
                })?;
                el.properties.push(Property::List { count, item });
            }
            ["property", ty, name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| IngestError::line(file, line, "property before any element"))?;
                let ty = scalar(ty)
                    .ok_or_else(|| IngestError::line(file, line, format!("unknown type {ty:?}")))?;
                if el.name == "vertex" && matches!(*name, "x" | "y" | "z") && !ty.is_float() {
                    return Err(IngestError::line(
                        file,
                        line,
                        format!("vertex {name} must be float or double"),
                    ));
                }
                el.properties.push(Property::Scalar {
                    name: (*name).to_owned(),
                    ty,
                });
            }
            _ => {
                return Err(IngestError::line(
                    file,
                    line,
                    format!("unknown header line {text:?}"),
                ))
            }
        }
    }
    let format =
        format.ok_or_else(|| IngestError::line(file, line_no, "no `format` line in the header"))?;
    let vertex_index = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| IngestError::line(file, line_no, "no `element vertex` in the header"))?;
    let vertex = &elements[vertex_index];
    let mut axes = [usize::MAX; 3];
    for (i, p) in vertex.properties.iter().enumerate() {
        if let Property::Scalar { name, .. } = p {
            if let Some(a) = ["x", "y", "z"].iter().position(|n| n == name) {
                axes[a] = i;
            }
        }
    }
    if let Some(a) = axes.iter().position(|&i| i == usize::MAX) {
        return Err(IngestError::line(
            file,
            vertex.line,
            format!("element vertex has no property {:?}", ["x", "y", "z"][a]),
        ));
    }

    let points = match format {
        PlyFormat::Ascii => {
            let mut points = Vec::with_capacity(vertex.count.min(bytes.len() / 6 + 1));
            for el in &elements[..=vertex_index] {
                for _ in 0..el.count {
                    let Some((line, text)) = next_line(&mut pos, &mut line_no) else {
                        return Err(IngestError::line(
                            file,
                            line_no,
                            format!(
                                "file ends inside element {} (header says {})",
                                el.name, el.count
                            ),
                        ));
                    };
                    if el.name != "vertex" {
                        continue;
                    }
                    let tokens: Vec<&str> = text.split_whitespace().collect();
                    let mut values = [0.0f32; 3];
                    let mut t = 0usize;
                    for (pi, p) in el.properties.iter().enumerate() {
                        match p {
                            Property::Scalar { .. } => {
                                let tok = tokens.get(t).ok_or_else(|| {
                                    IngestError::line(
                                        file,
                                        line,
                                        format!(
                                            "vertex has {} values, the properties need more",
                                            tokens.len()
                                        ),
                                    )
                                })?;
                                if let Some(a) = axes.iter().position(|&i| i == pi) {
                                    values[a] = parse_float_token(tok).ok_or_else(|| {
                                        IngestError::line(
                                            file,
                                            line,
                                            format!(
                                                "{}: {tok:?} is not a number",
                                                ["x", "y", "z"][a]
                                            ),
                                        )
                                    })?;
                                }
                                t += 1;
                            }
                            Property::List { .. } => {
                                let n: usize = tokens
                                    .get(t)
                                    .and_then(|s| s.parse().ok())
                                    .ok_or_else(|| {
                                        IngestError::line(
                                            file,
                                            line,
                                            "list count is not a non-negative integer",
                                        )
                                    })?;
                                t += 1 + n;
                            }
                        }
                    }
                    if t != tokens.len() {
                        return Err(IngestError::line(
                            file,
                            line,
                            format!(
                                "vertex has {} values, the properties need {t}",
                                tokens.len()
                            ),
                        ));
                    }
                    points.push(Vec3::from_array(values));
                }
            }
            points
        }
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let be = format == PlyFormat::BinaryBigEndian;
            let mut points = Vec::with_capacity(vertex.count.min(bytes.len() / 12 + 1));
            let truncated = |at: usize, el: &Element, i: usize| {
                IngestError::byte(
                    file,
                    at,
                    format!(
                        "binary data ends inside {} {i} of {} (header line {})",
                        el.name, el.count, el.line
                    ),
                )
            };
            for el in &elements[..=vertex_index] {
                for i in 0..el.count {
                    let mut values = [0.0f32; 3];
                    for (pi, p) in el.properties.iter().enumerate() {
                        match p {
                            Property::Scalar { ty, .. } => {
                                let end = pos + ty.size();
                                if end > bytes.len() {
                                    return Err(truncated(pos, el, i));
                                }
                                if let Some(a) = axes.iter().position(|&ai| ai == pi) {
                                    if el.name == "vertex" {
                                        values[a] = ty.read_float(&bytes[pos..], be);
                                    }
                                }
                                pos = end;
                            }
                            Property::List { count, item } => {
                                if pos + count.size() > bytes.len() {
                                    return Err(truncated(pos, el, i));
                                }
                                let n = count.read_count(&bytes[pos..], be).ok_or_else(|| {
                                    IngestError::byte(file, pos, "negative list count")
                                })?;
                                pos += count.size();
                                let skip = usize::try_from(n)
                                    .ok()
                                    .and_then(|n| n.checked_mul(item.size()))
                                    .filter(|s| pos + s <= bytes.len())
                                    .ok_or_else(|| truncated(pos, el, i))?;
                                pos += skip;
                            }
                        }
                    }
                    if el.name == "vertex" {
                        points.push(Vec3::from_array(values));
                    }
                }
            }
            points
        }
    };
    Ok((points, format))
}

/// Writes a PLY file of vertices `x y z` (float) in `format` — for tests and
/// conversions.
pub fn write_ply(points: &[Vec3], format: PlyFormat) -> Vec<u8> {
    let name = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
        PlyFormat::BinaryBigEndian => "binary_big_endian",
    };
    let mut out = format!(
        "ply\nformat {name} 1.0\ncomment written by sepf-ingest\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    )
    .into_bytes();
    for p in points {
        match format {
            PlyFormat::Ascii => {
                out.extend_from_slice(format!("{} {} {}\n", p.x, p.y, p.z).as_bytes())
            }
            PlyFormat::BinaryLittleEndian => {
                for c in p.to_array() {
                    out.extend_from_slice(&c.to_le_bytes());
                }
            }
            PlyFormat::BinaryBigEndian => {
                for c in p.to_array() {
                    out.extend_from_slice(&c.to_be_bytes());
                }
            }
        }
    }
    out
}

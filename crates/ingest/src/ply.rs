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

/// The lines of a file, one at a time, with their 1-based numbers; `pos`
/// is where the next line (or, after the header, the binary data) starts.
struct Lines<'a> {
    bytes: &'a [u8],
    pos: usize,
    line_no: usize,
}

impl Lines<'_> {
    /// The next line (without `\n` or `\r`) and its number.
    fn next_line(&mut self) -> Option<(usize, String)> {
        if self.pos >= self.bytes.len() {
            return None;
        }
        let end = self.bytes[self.pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(self.bytes.len(), |i| self.pos + i);
        self.line_no += 1;
        let text = String::from_utf8_lossy(&self.bytes[self.pos..end])
            .trim_end_matches('\r')
            .to_owned();
        self.pos = (end + 1).min(self.bytes.len());
        Some((self.line_no, text))
    }
}

/// What the header declares.
#[derive(Debug, Default)]
struct Header {
    format: Option<PlyFormat>,
    elements: Vec<Element>,
}

/// The vertex element and where its `x`, `y`, `z` are among its properties.
struct Vertices {
    /// Index of the vertex element: the elements up to it are read.
    element: usize,
    /// Property index of `x`, `y` and `z`.
    axes: [usize; 3],
}

const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

/// Parses a PLY file's bytes into its vertices (sensor frame, file units).
/// `file` names it in errors. Returns the points and the format.
pub fn parse_ply(file: &str, bytes: &[u8]) -> Result<(Vec<Vec3>, PlyFormat), IngestError> {
    let mut lines = Lines {
        bytes,
        pos: 0,
        line_no: 0,
    };
    let header = read_header(file, &mut lines)?;
    let format = header
        .format
        .ok_or_else(|| IngestError::line(file, lines.line_no, "no `format` line in the header"))?;
    let vertices = locate_xyz(file, &header.elements, lines.line_no)?;
    let elements = &header.elements[..=vertices.element];
    let points = match format {
        PlyFormat::Ascii => read_ascii(file, &mut lines, elements, &vertices.axes)?,
        PlyFormat::BinaryLittleEndian | PlyFormat::BinaryBigEndian => {
            let big_endian = format == PlyFormat::BinaryBigEndian;
            read_binary(file, bytes, lines.pos, elements, &vertices.axes, big_endian)?
        }
    };
    Ok((points, format))
}

/// Reads the header from the `ply` line through `end_header`.
fn read_header(file: &str, lines: &mut Lines) -> Result<Header, IngestError> {
    match lines.next_line() {
        Some((_, l)) if l.trim() == "ply" => {}
        _ => {
            return Err(IngestError::line(
                file,
                1,
                "not a PLY file: the first line must be `ply`",
            ))
        }
    }
    let mut header = Header::default();
    loop {
        let Some((line, text)) = lines.next_line() else {
            return Err(IngestError::line(
                file,
                lines.line_no,
                "header ends without `end_header`",
            ));
        };
        if header.read_line(file, line, &text)? {
            return Ok(header);
        }
    }
}

impl Header {
    /// Takes in one header line; `true` at `end_header`.
    fn read_line(&mut self, file: &str, line: usize, text: &str) -> Result<bool, IngestError> {
        let words: Vec<&str> = text.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["end_header"] => return Ok(true),
            ["format", f, version] => self.format = Some(parse_format(file, line, f, version)?),
            ["element", name, count] => {
                let count = count.parse::<usize>().map_err(|_| {
                    IngestError::line(
                        file,
                        line,
                        format!("element {name}: count {count:?} is not a non-negative integer"),
                    )
                })?;
                self.elements.push(Element {
                    name: (*name).to_owned(),
                    count,
                    line,
                    properties: Vec::new(),
                });
            }
            ["property", "list", count_ty, item_ty, _name] => {
                let el = self.last_element(file, line)?;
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
                let el = self.last_element(file, line)?;
                let ty = scalar(ty)
                    .ok_or_else(|| IngestError::line(file, line, format!("unknown type {ty:?}")))?;
                if el.name == "vertex" && AXIS_NAMES.contains(name) && !ty.is_float() {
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
        Ok(false)
    }

    /// The element a `property` line belongs to.
    fn last_element(&mut self, file: &str, line: usize) -> Result<&mut Element, IngestError> {
        self.elements
            .last_mut()
            .ok_or_else(|| IngestError::line(file, line, "property before any element"))
    }
}

/// The `format` line's format (version 1.0 only).
fn parse_format(
    file: &str,
    line: usize,
    format: &str,
    version: &str,
) -> Result<PlyFormat, IngestError> {
    if version != "1.0" {
        return Err(IngestError::line(
            file,
            line,
            format!("format version {version:?} is not 1.0"),
        ));
    }
    match format {
        "ascii" => Ok(PlyFormat::Ascii),
        "binary_little_endian" => Ok(PlyFormat::BinaryLittleEndian),
        "binary_big_endian" => Ok(PlyFormat::BinaryBigEndian),
        other => Err(IngestError::line(
            file,
            line,
            format!("format {other:?} is not ascii, binary_little_endian or binary_big_endian"),
        )),
    }
}

/// The vertex element and its `x`, `y`, `z` properties; `end_line` (the
/// header's last) is where a missing vertex element is reported.
fn locate_xyz(file: &str, elements: &[Element], end_line: usize) -> Result<Vertices, IngestError> {
    let element = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| IngestError::line(file, end_line, "no `element vertex` in the header"))?;
    let vertex = &elements[element];
    let mut axes = [usize::MAX; 3];
    for (i, p) in vertex.properties.iter().enumerate() {
        if let Property::Scalar { name, .. } = p {
            if let Some(a) = AXIS_NAMES.iter().position(|n| n == name) {
                axes[a] = i;
            }
        }
    }
    if let Some(a) = axes.iter().position(|&i| i == usize::MAX) {
        return Err(IngestError::line(
            file,
            vertex.line,
            format!("element vertex has no property {:?}", AXIS_NAMES[a]),
        ));
    }
    Ok(Vertices { element, axes })
}

/// ASCII data: one line per element, for `elements` (through the vertices).
fn read_ascii(
    file: &str,
    lines: &mut Lines,
    elements: &[Element],
    axes: &[usize; 3],
) -> Result<Vec<Vec3>, IngestError> {
    let vertex_count = elements.last().map_or(0, |e| e.count);
    let mut points = Vec::with_capacity(vertex_count.min(lines.bytes.len() / 6 + 1));
    for el in elements {
        for _ in 0..el.count {
            let Some((line, text)) = lines.next_line() else {
                return Err(IngestError::line(
                    file,
                    lines.line_no,
                    format!(
                        "file ends inside element {} (header says {})",
                        el.name, el.count
                    ),
                ));
            };
            if el.name == "vertex" {
                points.push(ascii_vertex(file, line, &text, el, axes)?);
            }
        }
    }
    Ok(points)
}

/// One vertex from its ascii line.
fn ascii_vertex(
    file: &str,
    line: usize,
    text: &str,
    vertex: &Element,
    axes: &[usize; 3],
) -> Result<Vec3, IngestError> {
    let tokens: Vec<&str> = text.split_whitespace().collect();
    let mut values = [0.0f32; 3];
    let mut t = 0usize;
    for (pi, p) in vertex.properties.iter().enumerate() {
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
                            format!("{}: {tok:?} is not a number", AXIS_NAMES[a]),
                        )
                    })?;
                }
                t += 1;
            }
            Property::List { .. } => {
                let n: usize = tokens.get(t).and_then(|s| s.parse().ok()).ok_or_else(|| {
                    IngestError::line(file, line, "list count is not a non-negative integer")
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
    Ok(Vec3::from_array(values))
}

/// Binary data from `pos` on: `elements` (through the vertices) packed one
/// after the other.
fn read_binary(
    file: &str,
    bytes: &[u8],
    mut pos: usize,
    elements: &[Element],
    axes: &[usize; 3],
    big_endian: bool,
) -> Result<Vec<Vec3>, IngestError> {
    let vertex_count = elements.last().map_or(0, |e| e.count);
    let mut points = Vec::with_capacity(vertex_count.min(bytes.len() / 12 + 1));
    for el in elements {
        for i in 0..el.count {
            let element = BinaryElement {
                file,
                bytes,
                el,
                index: i,
                big_endian,
            };
            let values = element.read(&mut pos, axes)?;
            if el.name == "vertex" {
                points.push(Vec3::from_array(values));
            }
        }
    }
    Ok(points)
}

/// Element `index` of `el` in a binary file.
struct BinaryElement<'a> {
    file: &'a str,
    bytes: &'a [u8],
    el: &'a Element,
    index: usize,
    big_endian: bool,
}

impl BinaryElement<'_> {
    /// Reads the element at `*pos` and moves past it; its `x y z` when it
    /// is a vertex (zeros otherwise).
    fn read(&self, pos: &mut usize, axes: &[usize; 3]) -> Result<[f32; 3], IngestError> {
        let bytes = self.bytes;
        let mut values = [0.0f32; 3];
        for (pi, p) in self.el.properties.iter().enumerate() {
            match p {
                Property::Scalar { ty, .. } => {
                    let end = *pos + ty.size();
                    if end > bytes.len() {
                        return Err(self.truncated(*pos));
                    }
                    if let Some(a) = axes.iter().position(|&ai| ai == pi) {
                        if self.el.name == "vertex" {
                            values[a] = ty.read_float(&bytes[*pos..], self.big_endian);
                        }
                    }
                    *pos = end;
                }
                Property::List { count, item } => {
                    if *pos + count.size() > bytes.len() {
                        return Err(self.truncated(*pos));
                    }
                    let n = count
                        .read_count(&bytes[*pos..], self.big_endian)
                        .ok_or_else(|| IngestError::byte(self.file, *pos, "negative list count"))?;
                    *pos += count.size();
                    let skip = usize::try_from(n)
                        .ok()
                        .and_then(|n| n.checked_mul(item.size()))
                        .filter(|s| *pos + s <= bytes.len())
                        .ok_or_else(|| self.truncated(*pos))?;
                    *pos += skip;
                }
            }
        }
        Ok(values)
    }

    fn truncated(&self, at: usize) -> IngestError {
        IngestError::byte(
            self.file,
            at,
            format!(
                "binary data ends inside {} {} of {} (header line {})",
                self.el.name, self.index, self.el.count, self.el.line
            ),
        )
    }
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

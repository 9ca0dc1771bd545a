//! PCD (Point Cloud Library) files, versions 0.5–0.7.
//!
//! Supported: `DATA ascii`, `DATA binary` (little endian, points packed
//! back to back, as PCL writes them) and `DATA binary_compressed` (PCL's
//! `savePCDFileBinaryCompressed`: two u32 sizes, then LZF holding each
//! field's values for all points, field after field). Fields `x`, `y`, `z`
//! are required, of `TYPE F` with `SIZE 4` or `8` and `COUNT 1`, at any
//! position among the fields; every other field (intensity, rgb, ring,
//! time, …, of any type and count) is skipped.
//! `VIEWPOINT` is ignored: give the sensor pose as the mount transform
//! instead. `POINTS` defaults to `WIDTH × HEIGHT`.
//!
//! Timestamps: a header comment `# timestamp <value>` gives the frame's
//! recorded time for `--timing recorded`: an integer is nanoseconds, a
//! number with a decimal point is seconds (e.g. `# timestamp 1700000000.05`).
//! Only differences between frames are used.

use glam::Vec3;

use crate::error::{IngestError, Scalar};
use crate::timing::parse_time_ns;

/// The `DATA` encodings of a PCD file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdData {
    /// One point per text line.
    Ascii,
    /// Packed little-endian records.
    Binary,
    /// LZF-compressed fields, one after the other (PCL's
    /// `savePCDFileBinaryCompressed`).
    BinaryCompressed,
}

/// A parsed PCD file.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdCloud {
    /// The points (`x y z` of each record, sensor frame, file units, usually
    /// m), NaN records kept as they are.
    pub points: Vec<Vec3>,
    /// The `DATA` encoding.
    pub data: PcdData,
    /// From a `# timestamp` header comment, ns (see module docs).
    pub timestamp_ns: Option<u64>,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

/// A header line with its 1-based line number (for errors).
type Lined<T> = Option<(usize, T)>;

/// The header as read, keyword by keyword, before its lines are checked
/// against each other.
#[derive(Debug, Default)]
struct HeaderLines {
    names: Lined<Vec<String>>,
    sizes: Lined<Vec<usize>>,
    types: Lined<Vec<u8>>,
    counts: Lined<Vec<usize>>,
    width: Option<usize>,
    height: Option<usize>,
    points: Option<usize>,
    timestamp_ns: Option<u64>,
}

/// Where the data starts and how it is encoded.
#[derive(Debug, Clone, Copy)]
struct DataStart {
    data: PcdData,
    /// The line of `DATA`.
    line: usize,
    /// Byte offset of the first data byte.
    pos: usize,
}

/// Where `x`, `y` or `z` sits in a record.
#[derive(Debug, Clone, Copy)]
struct Axis {
    /// Index of its value among an ascii line's tokens.
    token: usize,
    /// Byte offset in a packed record (and, times the point count, of the
    /// field's block in `binary_compressed` data).
    byte: usize,
    scalar: Scalar,
}

/// The record layout the header describes.
#[derive(Debug, Clone, Copy)]
struct Layout {
    axes: [Axis; 3],
    /// Values on an ascii line.
    record_tokens: usize,
    /// Bytes of a packed record.
    record_bytes: usize,
}

const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

/// Parses a PCD file's bytes. `file` names it in errors.
pub fn parse_pcd(file: &str, bytes: &[u8]) -> Result<PcdCloud, IngestError> {
    let (header, start) = read_header(file, bytes)?;
    let (fields, fields_line) = check_fields(file, &header, start.line)?;
    let layout = locate_xyz(file, &fields, fields_line)?;
    let n = point_count(file, &header, start.line)?;
    let points = match start.data {
        PcdData::Ascii => read_ascii(file, bytes, start, &layout, n)?,
        PcdData::Binary => read_binary(file, bytes, start.pos, &layout, n)?,
        PcdData::BinaryCompressed => read_binary_compressed(file, bytes, start.pos, &layout, n)?,
    };
    Ok(PcdCloud {
        points,
        data: start.data,
        timestamp_ns: header.timestamp_ns,
    })
}

/// Reads header lines up to and including `DATA`.
fn read_header(file: &str, bytes: &[u8]) -> Result<(HeaderLines, DataStart), IngestError> {
    let mut header = HeaderLines::default();
    let mut pos = 0usize;
    let mut line_no = 0usize;
    loop {
        if pos >= bytes.len() {
            return Err(IngestError::line(
                file,
                line_no.max(1),
                "header ends without a DATA line",
            ));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        line_no += 1;
        let raw = &bytes[pos..end];
        pos = (end + 1).min(bytes.len());
        let line = std::str::from_utf8(raw)
            .map_err(|_| IngestError::line(file, line_no, "header line is not valid UTF-8"))?
            .trim();
        if let Some(data) = header.read_line(file, line_no, line)? {
            return Ok((
                header,
                DataStart {
                    data,
                    line: line_no,
                    pos,
                },
            ));
        }
    }
}

impl HeaderLines {
    /// Takes in one trimmed header line; `Some` at the `DATA` line.
    fn read_line(
        &mut self,
        file: &str,
        line_no: usize,
        line: &str,
    ) -> Result<Option<PcdData>, IngestError> {
        if line.is_empty() {
            return Ok(None);
        }
        if let Some(comment) = line.strip_prefix('#') {
            self.read_comment(file, line_no, comment)?;
            return Ok(None);
        }
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or("").to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        let num = |w: &str, what: &str| -> Result<usize, IngestError> {
            w.parse::<usize>().map_err(|_| {
                IngestError::line(
                    file,
                    line_no,
                    format!("{what}: {w:?} is not a non-negative integer"),
                )
            })
        };
        let first = rest.first().copied().unwrap_or("");
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => self.names = Some((line_no, rest.iter().map(|s| s.to_string()).collect())),
            "SIZE" => {
                let v = rest
                    .iter()
                    .map(|w| num(w, "SIZE"))
                    .collect::<Result<_, _>>()?;
                self.sizes = Some((line_no, v));
            }
            "TYPE" => self.types = Some((line_no, parse_types(file, line_no, &rest)?)),
            "COUNT" => {
                let v = rest
                    .iter()
                    .map(|w| num(w, "COUNT"))
                    .collect::<Result<_, _>>()?;
                self.counts = Some((line_no, v));
            }
            "WIDTH" => self.width = Some(num(first, "WIDTH")?),
            "HEIGHT" => self.height = Some(num(first, "HEIGHT")?),
            "POINTS" => self.points = Some(num(first, "POINTS")?),
            "DATA" => return data_encoding(file, line_no, first).map(Some),
            other => {
                return Err(IngestError::line(
                    file,
                    line_no,
                    format!("unknown header keyword {other:?}"),
                ))
            }
        }
        Ok(None)
    }

    /// A `# ...` line: only `# timestamp <value>` means anything.
    fn read_comment(
        &mut self,
        file: &str,
        line_no: usize,
        comment: &str,
    ) -> Result<(), IngestError> {
        let mut words = comment.split_whitespace();
        if words.next() == Some("timestamp") {
            let value = words.next().unwrap_or("");
            self.timestamp_ns = Some(parse_time_ns(value).ok_or_else(|| {
                IngestError::line(
                    file,
                    line_no,
                    format!("`# timestamp {value}`: expected integer ns or decimal seconds"),
                )
            })?);
        }
        Ok(())
    }
}

/// The `TYPE` line's letters.
fn parse_types(file: &str, line_no: usize, words: &[&str]) -> Result<Vec<u8>, IngestError> {
    words
        .iter()
        .map(|w| match *w {
            "F" | "I" | "U" => Ok(w.as_bytes()[0]),
            _ => Err(IngestError::line(
                file,
                line_no,
                format!("TYPE: {w:?} is not F, I or U"),
            )),
        })
        .collect()
}

/// The `DATA` line's encoding.
fn data_encoding(file: &str, line_no: usize, kind: &str) -> Result<PcdData, IngestError> {
    match kind {
        "ascii" => Ok(PcdData::Ascii),
        "binary" => Ok(PcdData::Binary),
        "binary_compressed" => Ok(PcdData::BinaryCompressed),
        other => Err(IngestError::line(
            file,
            line_no,
            format!("DATA: {other:?} is not ascii, binary or binary_compressed"),
        )),
    }
}

/// `FIELDS`, `SIZE`, `TYPE` and `COUNT` checked against each other: one
/// [`Field`] per name, and the line of `FIELDS`.
fn check_fields(
    file: &str,
    header: &HeaderLines,
    data_line: usize,
) -> Result<(Vec<Field>, usize), IngestError> {
    let (fields_line, names) = header
        .names
        .as_ref()
        .ok_or_else(|| IngestError::line(file, data_line, "no FIELDS line before DATA"))?;
    let n_fields = names.len();
    let check_len = |what: &str, line: usize, len: usize| {
        if len == n_fields {
            Ok(())
        } else {
            Err(IngestError::line(
                file,
                line,
                format!("{what} has {len} entries but FIELDS has {n_fields}"),
            ))
        }
    };
    let (size_line, sizes) = header
        .sizes
        .as_ref()
        .ok_or_else(|| IngestError::line(file, data_line, "no SIZE line before DATA"))?;
    check_len("SIZE", *size_line, sizes.len())?;
    let (type_line, types) = header
        .types
        .as_ref()
        .ok_or_else(|| IngestError::line(file, data_line, "no TYPE line before DATA"))?;
    check_len("TYPE", *type_line, types.len())?;
    let default_counts = (data_line, vec![1; n_fields]);
    let (count_line, counts) = header.counts.as_ref().unwrap_or(&default_counts);
    check_len("COUNT", *count_line, counts.len())?;

    let mut fields = Vec::with_capacity(n_fields);
    for i in 0..n_fields {
        let ok_size = match types[i] {
            b'F' => matches!(sizes[i], 4 | 8),
            _ => matches!(sizes[i], 1 | 2 | 4 | 8),
        };
        if !ok_size {
            return Err(IngestError::line(
                file,
                *size_line,
                format!(
                    "field {:?}: SIZE {} is invalid for TYPE {}",
                    names[i], sizes[i], types[i] as char
                ),
            ));
        }
        fields.push(Field {
            name: names[i].clone(),
            size: sizes[i],
            kind: types[i],
            count: counts[i],
        });
    }
    Ok((fields, *fields_line))
}

/// Where `x`, `y` and `z` are in a record, and the record's size.
fn locate_xyz(file: &str, fields: &[Field], fields_line: usize) -> Result<Layout, IngestError> {
    let mut token = 0usize;
    let mut byte = 0usize;
    let mut xyz: [Option<Axis>; 3] = [None; 3];
    for f in fields {
        if let Some(axis) = AXIS_NAMES.iter().position(|a| *a == f.name) {
            if f.kind != b'F' || f.count != 1 {
                return Err(IngestError::line(
                    file,
                    fields_line,
                    format!(
                        "field {:?} must be TYPE F (SIZE 4 or 8) with COUNT 1, is TYPE {} SIZE {} COUNT {}",
                        f.name, f.kind as char, f.size, f.count
                    ),
                ));
            }
            let scalar = if f.size == 8 {
                Scalar::F64
            } else {
                Scalar::F32
            };
            xyz[axis] = Some(Axis {
                token,
                byte,
                scalar,
            });
        }
        // Overflow-safe: SIZE is at most 8, and a COUNT this large cannot
        // describe data in a file anyway.
        token = token.saturating_add(f.count);
        byte = byte.saturating_add(f.size.saturating_mul(f.count));
    }
    let mut axes = [Axis {
        token: 0,
        byte: 0,
        scalar: Scalar::F32,
    }; 3];
    for (axis, slot) in xyz.iter().enumerate() {
        axes[axis] = slot.ok_or_else(|| {
            IngestError::line(
                file,
                fields_line,
                format!(
                    "FIELDS has no {:?}; x, y and z are required",
                    AXIS_NAMES[axis]
                ),
            )
        })?;
    }
    Ok(Layout {
        axes,
        record_tokens: token,
        record_bytes: byte,
    })
}

/// `POINTS`, or `WIDTH × HEIGHT` without it; both must agree when given.
fn point_count(file: &str, header: &HeaderLines, data_line: usize) -> Result<usize, IngestError> {
    match (header.points, header.width, header.height) {
        (Some(p), Some(w), Some(h)) if p != w.saturating_mul(h) => Err(IngestError::line(
            file,
            data_line,
            format!("POINTS {p} differs from WIDTH × HEIGHT = {w} × {h}"),
        )),
        (Some(p), _, _) => Ok(p),
        (None, Some(w), h) => Ok(w.saturating_mul(h.unwrap_or(1))),
        (None, None, _) => Err(IngestError::line(
            file,
            data_line,
            "neither POINTS nor WIDTH given",
        )),
    }
}

/// `DATA binary`: `n` packed records from `pos` on.
fn read_binary(
    file: &str,
    bytes: &[u8],
    pos: usize,
    layout: &Layout,
    n: usize,
) -> Result<Vec<Vec3>, IngestError> {
    let record_bytes = layout.record_bytes;
    let need = n
        .checked_mul(record_bytes)
        .ok_or_else(|| IngestError::byte(file, pos, format!("POINTS {n} is implausibly large")))?;
    let available = bytes.len() - pos;
    if available < need {
        let full = available / record_bytes.max(1);
        return Err(IngestError::byte(
            file,
            pos + full * record_bytes,
            format!(
                "binary data ends inside point {full}: POINTS {n} × {record_bytes} bytes \
                 needs {need} bytes after the header, the file has {available}"
            ),
        ));
    }
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let rec = &bytes[pos + i * record_bytes..pos + (i + 1) * record_bytes];
        let v = layout
            .axes
            .map(|a| a.scalar.read_float(&rec[a.byte..], false));
        out.push(Vec3::from_array(v));
    }
    Ok(out)
}

/// `DATA ascii`: one point per non-empty line from `start.pos` on.
fn read_ascii(
    file: &str,
    bytes: &[u8],
    start: DataStart,
    layout: &Layout,
    n: usize,
) -> Result<Vec<Vec3>, IngestError> {
    let text = std::str::from_utf8(&bytes[start.pos..]).map_err(|e| {
        IngestError::byte(
            file,
            start.pos + e.valid_up_to(),
            "ascii data is not valid UTF-8",
        )
    })?;
    // Capacity from the data, not the header: a lying POINTS must not
    // allocate (or abort) before the data proves it.
    let mut out = Vec::with_capacity(n.min(text.len() / 6 + 1));
    let mut line = start.line;
    for raw in text.lines() {
        line += 1;
        let raw = raw.trim();
        if raw.is_empty() {
            continue;
        }
        if out.len() == n {
            return Err(IngestError::line(
                file,
                line,
                format!("more data lines than POINTS {n}"),
            ));
        }
        out.push(ascii_point(file, line, raw, layout, out.len())?);
    }
    if out.len() != n {
        return Err(IngestError::line(
            file,
            line.max(start.line),
            format!("ascii data has {} points, POINTS says {n}", out.len()),
        ));
    }
    Ok(out)
}

/// Point `index` from its ascii data line.
fn ascii_point(
    file: &str,
    line: usize,
    raw: &str,
    layout: &Layout,
    index: usize,
) -> Result<Vec3, IngestError> {
    let tokens: Vec<&str> = raw.split_whitespace().collect();
    if tokens.len() != layout.record_tokens {
        return Err(IngestError::line(
            file,
            line,
            format!(
                "point {index} has {} values, the fields need {}",
                tokens.len(),
                layout.record_tokens
            ),
        ));
    }
    let mut v = [0.0f32; 3];
    for (axis, a) in layout.axes.iter().enumerate() {
        v[axis] = parse_float_token(tokens[a.token]).ok_or_else(|| {
            IngestError::line(
                file,
                line,
                format!(
                    "{}: {:?} is not a number",
                    AXIS_NAMES[axis], tokens[a.token]
                ),
            )
        })?;
    }
    Ok(Vec3::from_array(v))
}

/// The most bytes LZF can make of one input byte: a 3-byte back-reference
/// copies at most 264 bytes.
const LZF_MAX_EXPANSION: usize = 88;

/// `DATA binary_compressed` as PCL writes it: the compressed and the
/// uncompressed size (u32, little endian), then that many bytes of LZF
/// holding the fields one after the other (all points' first field, then
/// all points' second, …), each field's values packed as in `binary`.
fn read_binary_compressed(
    file: &str,
    bytes: &[u8],
    pos: usize,
    layout: &Layout,
    n: usize,
) -> Result<Vec<Vec3>, IngestError> {
    let rest = &bytes[pos..];
    if n == 0 && rest.is_empty() {
        // Writers put no size words after the header of an empty cloud.
        return Ok(Vec::new());
    }
    let Some((sizes, compressed)) = rest.split_first_chunk::<8>() else {
        return Err(IngestError::byte(
            file,
            pos,
            format!(
                "DATA binary_compressed: the data starts with two u32 sizes (compressed, \
                 uncompressed; 8 bytes), the file has {} bytes after the header",
                rest.len()
            ),
        ));
    };
    let compressed_size = u32::from_le_bytes([sizes[0], sizes[1], sizes[2], sizes[3]]) as usize;
    let uncompressed_size = u32::from_le_bytes([sizes[4], sizes[5], sizes[6], sizes[7]]) as usize;
    let need = n.checked_mul(layout.record_bytes);
    if need != Some(uncompressed_size) {
        return Err(IngestError::byte(
            file,
            pos + 4,
            format!(
                "DATA binary_compressed: uncompressed size {uncompressed_size} differs from \
                 POINTS {n} × {} bytes per point",
                layout.record_bytes
            ),
        ));
    }
    if compressed.len() < compressed_size {
        return Err(IngestError::byte(
            file,
            pos,
            format!(
                "DATA binary_compressed: compressed size {compressed_size} but the file has \
                 {} bytes after the size words (truncated?)",
                compressed.len()
            ),
        ));
    }
    if uncompressed_size > compressed_size.saturating_mul(LZF_MAX_EXPANSION) {
        return Err(IngestError::byte(
            file,
            pos + 4,
            format!(
                "DATA binary_compressed: uncompressed size {uncompressed_size} is more than \
                 LZF makes of {compressed_size} bytes (at most {LZF_MAX_EXPANSION}×)"
            ),
        ));
    }
    let data_pos = pos + 8;
    let unpacked =
        lzf_decompress(&compressed[..compressed_size], uncompressed_size).map_err(|e| {
            IngestError::byte(
                file,
                data_pos + e.at,
                format!("DATA binary_compressed: LZF data: {}", e.rule),
            )
        })?;
    let points = (0..n)
        .map(|i| {
            Vec3::from_array(layout.axes.map(|a| {
                let at = n * a.byte + i * a.scalar.size();
                a.scalar.read_float(&unpacked[at..], false)
            }))
        })
        .collect();
    Ok(points)
}

/// Why LZF data does not decode: `at` is the offset of the offending token
/// in the compressed bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct LzfError {
    pub at: usize,
    pub rule: String,
}

/// Decompresses LZF (liblzf's format, which PCL uses) into exactly
/// `size` bytes, or says why not.
///
/// The stream is a sequence of tokens, each starting with a control byte
/// `c`: below 32, a literal run of the next `c + 1` bytes; otherwise a
/// back-reference copying `len + 2` bytes from `offset + 1` bytes behind
/// the output's end, where `len = c >> 5` (7 means one more length byte
/// follows, added) and `offset` is `c & 31` as the high byte and the next
/// byte as the low one. A back-reference may overlap the bytes it writes
/// (a run). Every read and write is checked: a token that runs past the
/// input, writes past `size` or refers before the output's start is an
/// error, never a panic.
pub(crate) fn lzf_decompress(input: &[u8], size: usize) -> Result<Vec<u8>, LzfError> {
    let mut out = Vec::with_capacity(size);
    let mut ip = 0usize;
    let fail = |at: usize, rule: String| Err(LzfError { at, rule });
    while ip < input.len() {
        let token = ip;
        let ctrl = usize::from(input[ip]);
        ip += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            let Some(literal) = input.get(ip..ip + len) else {
                return fail(
                    token,
                    format!(
                        "a literal run of {len} bytes at byte {token} runs past the end of the \
                         compressed data ({} bytes)",
                        input.len()
                    ),
                );
            };
            if out.len() + len > size {
                return fail(token, overrun(token, out.len() + len, size));
            }
            out.extend_from_slice(literal);
            ip += len;
            continue;
        }
        let mut len = ctrl >> 5;
        if len == 7 {
            let Some(&more) = input.get(ip) else {
                return fail(token, truncated_reference(token));
            };
            len += usize::from(more);
            ip += 1;
        }
        let Some(&low) = input.get(ip) else {
            return fail(token, truncated_reference(token));
        };
        ip += 1;
        let back = ((ctrl & 0x1f) << 8 | usize::from(low)) + 1;
        let copy = len + 2;
        if back > out.len() {
            return fail(
                token,
                format!(
                    "the back-reference at byte {token} reaches {back} bytes back, before the \
                     start of the output ({} bytes so far)",
                    out.len()
                ),
            );
        }
        if out.len() + copy > size {
            return fail(token, overrun(token, out.len() + copy, size));
        }
        let from = out.len() - back;
        // Byte by byte: the source may overlap what this copy writes.
        for k in 0..copy {
            let b = out[from + k];
            out.push(b);
        }
    }
    if out.len() != size {
        return fail(
            input.len(),
            format!(
                "the compressed data ends after {} bytes of output, the uncompressed size is {size}",
                out.len()
            ),
        );
    }
    Ok(out)
}

fn overrun(token: usize, end: usize, size: usize) -> String {
    format!(
        "the token at byte {token} writes up to byte {end} of the output, past the uncompressed \
         size {size}"
    )
}

fn truncated_reference(token: usize) -> String {
    format!("the back-reference at byte {token} is cut off by the end of the compressed data")
}

/// `bytes` as LZF literal runs only: valid LZF that every reader decodes,
/// no smaller than the input (the writer's `binary_compressed`, for tests
/// and examples; it does not compress).
fn lzf_literal_runs(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(bytes.len() + bytes.len() / 32 + 1);
    for run in bytes.chunks(32) {
        out.push((run.len() - 1) as u8);
        out.extend_from_slice(run);
    }
    out
}

/// A float of an ascii file: decimal, exponent, or `nan`/`inf` in any case.
pub(crate) fn parse_float_token(t: &str) -> Option<f32> {
    t.parse::<f32>()
        .ok()
        .or_else(|| match t.to_ascii_lowercase().as_str() {
            "nan" | "-nan" | "+nan" => Some(f32::NAN),
            _ => None,
        })
}

/// Writes a PCD file (fields `x y z` as F4, any encoding; `binary_compressed`
/// stores its LZF as literal runs, so it is no smaller) — for tests,
/// examples and converting other sources into recordings.
pub fn write_pcd(points: &[Vec3], data: PcdData, timestamp_ns: Option<u64>) -> Vec<u8> {
    let mut out = String::from("# .PCD v0.7 - Point Cloud Data file format\n");
    if let Some(t) = timestamp_ns {
        out.push_str(&format!("# timestamp {t}\n"));
    }
    out.push_str(&format!(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n\
         VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n",
        n = points.len()
    ));
    match data {
        PcdData::Ascii => {
            out.push_str("DATA ascii\n");
            for p in points {
                out.push_str(&format!("{} {} {}\n", p.x, p.y, p.z));
            }
            out.into_bytes()
        }
        PcdData::Binary => {
            out.push_str("DATA binary\n");
            let mut bytes = out.into_bytes();
            for p in points {
                for c in p.to_array() {
                    bytes.extend_from_slice(&c.to_le_bytes());
                }
            }
            bytes
        }
        PcdData::BinaryCompressed => {
            out.push_str("DATA binary_compressed\n");
            let mut fields = Vec::with_capacity(points.len() * 12);
            for axis in 0..3 {
                for p in points {
                    fields.extend_from_slice(&p[axis].to_le_bytes());
                }
            }
            let lzf = lzf_literal_runs(&fields);
            let mut bytes = out.into_bytes();
            if !points.is_empty() {
                bytes.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
                bytes.extend_from_slice(&(fields.len() as u32).to_le_bytes());
                bytes.extend_from_slice(&lzf);
            }
            bytes
        }
    }
}

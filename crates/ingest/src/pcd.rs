//! PCD (Point Cloud Library) files, versions 0.5–0.7.
//!
//! Supported: `DATA ascii` and `DATA binary` (little endian, points packed
//! back to back, as PCL writes them). Fields `x`, `y`, `z` are required, of
//! `TYPE F` with `SIZE 4` or `8` and `COUNT 1`, at any position among the
//! fields; every other field (intensity, rgb, ring, time, …, of any type and
//! count) is skipped. `DATA binary_compressed` (LZF) is refused with a
//! message saying how to convert it (`pcl_convert_pcd_ascii_binary`).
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

/// Parses a PCD file's bytes. `file` names it in errors.
pub fn parse_pcd(file: &str, bytes: &[u8]) -> Result<PcdCloud, IngestError> {
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<(usize, Vec<usize>)> = None;
    let mut types: Option<(usize, Vec<u8>)> = None;
    let mut counts: Option<(usize, Vec<usize>)> = None;
    let mut width: Option<usize> = None;
    let mut height: Option<usize> = None;
    let mut points_n: Option<usize> = None;
    let mut timestamp_ns = None;
    let mut fields_line = 0usize;

    let (data, data_line) = loop {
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
        if line.is_empty() {
            continue;
        }
        if let Some(comment) = line.strip_prefix('#') {
            let mut words = comment.split_whitespace();
            if words.next() == Some("timestamp") {
                let value = words.next().unwrap_or("");
                timestamp_ns = Some(parse_time_ns(value).ok_or_else(|| {
                    IngestError::line(
                        file,
                        line_no,
                        format!("`# timestamp {value}`: expected integer ns or decimal seconds"),
                    )
                })?);
            }
            continue;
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
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => {
                names = Some(rest.iter().map(|s| s.to_string()).collect());
                fields_line = line_no;
            }
            "SIZE" => {
                let v = rest
                    .iter()
                    .map(|w| num(w, "SIZE"))
                    .collect::<Result<_, _>>()?;
                sizes = Some((line_no, v));
            }
            "TYPE" => {
                let mut v = Vec::new();
                for w in &rest {
                    match *w {
                        "F" | "I" | "U" => v.push(w.as_bytes()[0]),
                        _ => {
                            return Err(IngestError::line(
                                file,
                                line_no,
                                format!("TYPE: {w:?} is not F, I or U"),
                            ))
                        }
                    }
                }
                types = Some((line_no, v));
            }
            "COUNT" => {
                let v = rest
                    .iter()
                    .map(|w| num(w, "COUNT"))
                    .collect::<Result<_, _>>()?;
                counts = Some((line_no, v));
            }
            "WIDTH" => width = Some(num(rest.first().unwrap_or(&""), "WIDTH")?),
            "HEIGHT" => height = Some(num(rest.first().unwrap_or(&""), "HEIGHT")?),
            "POINTS" => points_n = Some(num(rest.first().unwrap_or(&""), "POINTS")?),
            "DATA" => {
                let kind = rest.first().copied().unwrap_or("");
                match kind {
                    "ascii" => break (PcdData::Ascii, line_no),
                    "binary" => break (PcdData::Binary, line_no),
                    "binary_compressed" => {
                        return Err(IngestError::line(
                            file,
                            line_no,
                            "DATA binary_compressed is not supported; convert the file to \
                             binary or ascii first (e.g. `pcl_convert_pcd_ascii_binary IN OUT 1`)",
                        ))
                    }
                    other => {
                        return Err(IngestError::line(
                            file,
                            line_no,
                            format!("DATA: {other:?} is not ascii, binary or binary_compressed"),
                        ))
                    }
                }
            }
            other => {
                return Err(IngestError::line(
                    file,
                    line_no,
                    format!("unknown header keyword {other:?}"),
                ))
            }
        }
    };

    let names =
        names.ok_or_else(|| IngestError::line(file, data_line, "no FIELDS line before DATA"))?;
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
    let (size_line, sizes) =
        sizes.ok_or_else(|| IngestError::line(file, data_line, "no SIZE line before DATA"))?;
    check_len("SIZE", size_line, sizes.len())?;
    let (type_line, types) =
        types.ok_or_else(|| IngestError::line(file, data_line, "no TYPE line before DATA"))?;
    check_len("TYPE", type_line, types.len())?;
    let (count_line, counts) = counts.unwrap_or((data_line, vec![1; n_fields]));
    check_len("COUNT", count_line, counts.len())?;

    let mut fields = Vec::with_capacity(n_fields);
    for i in 0..n_fields {
        let ok_size = match types[i] {
            b'F' => matches!(sizes[i], 4 | 8),
            _ => matches!(sizes[i], 1 | 2 | 4 | 8),
        };
        if !ok_size {
            return Err(IngestError::line(
                file,
                size_line,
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

    // Element offset (ascii: token index) and byte offset of x, y, z.
    let mut token = 0usize;
    let mut byte = 0usize;
    let mut xyz: [Option<(usize, usize, Scalar)>; 3] = [None; 3];
    for f in &fields {
        if let Some(axis) = ["x", "y", "z"].iter().position(|a| *a == f.name) {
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
            xyz[axis] = Some((token, byte, scalar));
        }
        token += f.count;
        byte += f.size * f.count;
    }
    let record_tokens = token;
    let record_bytes = byte;
    let mut axes = [(0usize, 0usize, Scalar::F32); 3];
    for (axis, slot) in xyz.iter().enumerate() {
        axes[axis] = slot.ok_or_else(|| {
            IngestError::line(
                file,
                fields_line,
                format!(
                    "FIELDS has no {:?}; x, y and z are required",
                    ["x", "y", "z"][axis]
                ),
            )
        })?;
    }

    let n = match (points_n, width, height) {
        (Some(p), Some(w), Some(h)) if p != w.saturating_mul(h) => {
            return Err(IngestError::line(
                file,
                data_line,
                format!("POINTS {p} differs from WIDTH × HEIGHT = {w} × {h}"),
            ))
        }
        (Some(p), _, _) => p,
        (None, Some(w), h) => w.saturating_mul(h.unwrap_or(1)),
        (None, None, _) => {
            return Err(IngestError::line(
                file,
                data_line,
                "neither POINTS nor WIDTH given",
            ))
        }
    };

    let points = match data {
        PcdData::Binary => {
            let need = n.checked_mul(record_bytes).ok_or_else(|| {
                IngestError::byte(file, pos, format!("POINTS {n} is implausibly large"))
            })?;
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
                let v = axes.map(|(_, off, s)| s.read_float(&rec[off..], false));
                out.push(Vec3::from_array(v));
            }
            out
        }
        PcdData::Ascii => {
            let text = std::str::from_utf8(&bytes[pos..]).map_err(|e| {
                IngestError::byte(file, pos + e.valid_up_to(), "ascii data is not valid UTF-8")
            })?;
            // Capacity from the data, not the header: a lying POINTS must not
            // allocate (or abort) before the data proves it.
            let mut out = Vec::with_capacity(n.min(text.len() / 6 + 1));
            let mut line = data_line;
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
                let tokens: Vec<&str> = raw.split_whitespace().collect();
                if tokens.len() != record_tokens {
                    return Err(IngestError::line(
                        file,
                        line,
                        format!(
                            "point {} has {} values, the fields need {record_tokens}",
                            out.len(),
                            tokens.len()
                        ),
                    ));
                }
                let mut v = [0.0f32; 3];
                for (axis, (tok, _, _)) in axes.iter().enumerate() {
                    v[axis] = parse_float_token(tokens[*tok]).ok_or_else(|| {
                        IngestError::line(
                            file,
                            line,
                            format!(
                                "{}: {:?} is not a number",
                                ["x", "y", "z"][axis],
                                tokens[*tok]
                            ),
                        )
                    })?;
                }
                out.push(Vec3::from_array(v));
            }
            if out.len() != n {
                return Err(IngestError::line(
                    file,
                    line.max(data_line),
                    format!("ascii data has {} points, POINTS says {n}", out.len()),
                ));
            }
            out
        }
    };
    Ok(PcdCloud {
        points,
        data,
        timestamp_ns,
    })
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

/// Writes a PCD file (ascii or binary, fields `x y z` as F4) — for tests,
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
    }
}

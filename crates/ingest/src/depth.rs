//! 16-bit depth images (what a RealSense-style camera records) into points.
//!
//! Image: single-channel 16-bit PNG, each pixel the depth along the camera's
//! optical axis (z, not the ray length) in units of `depth_scale` metres
//! (RealSense and most recorders: millimetres, `depth_scale = 0.001`);
//! **0 means no return** and yields no point.
//!
//! Pinhole model, OpenCV convention: pixel `(u, v)` (column, row, 0-based,
//! pixel centres at integer coordinates) with depth `z` is, in the **camera
//! optical frame** (x right, y down, z forward):
//! `x = (u − cx) · z / fx`, `y = (v − cy) · z / fy`, `z = z`.
//! That is turned into the camera's FLU frame (x forward, y left, z up) as
//! `(z, −x, −y)`; the mount transform then takes camera FLU to body FLU (the
//! mount of a forward-looking camera is therefore just its position).

use std::io::Cursor;

use glam::Vec3;
use serde::Deserialize;

use crate::error::IngestError;

/// Pinhole intrinsics in pixels (OpenCV's `K`: `fx, fy` focal lengths,
/// `cx, cy` principal point).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length along image x (columns), px.
    pub fx: f32,
    /// Focal length along image y (rows), px.
    pub fy: f32,
    /// Principal point column, px.
    pub cx: f32,
    /// Principal point row, px.
    pub cy: f32,
}

impl Intrinsics {
    /// Checks that the focal lengths are positive and all values finite.
    pub fn validate(&self) -> Result<(), String> {
        let all = [self.fx, self.fy, self.cx, self.cy];
        if !all.iter().all(|v| v.is_finite()) {
            return Err(format!("intrinsics must be finite, got {all:?}"));
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(format!(
                "focal lengths must be > 0 px, got fx {} fy {}",
                self.fx, self.fy
            ));
        }
        Ok(())
    }

    /// Parses `"fx,fy,cx,cy"` (pixels).
    pub fn parse_list(s: &str) -> Result<Self, String> {
        let v: Vec<f32> = s
            .split(',')
            .map(|p| p.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("expected fx,fy,cx,cy (numbers, px), got {s:?}"))?;
        let [fx, fy, cx, cy] = v[..] else {
            return Err(format!("expected four numbers fx,fy,cx,cy, got {s:?}"));
        };
        let k = Self { fx, fy, cx, cy };
        k.validate()?;
        Ok(k)
    }

    /// Parses a small TOML (`fx = 615.0` …) or JSON (`{"fx": 615.0, …}`)
    /// document; `file` names it in errors. JSON if it starts with `{`.
    pub fn parse_file(file: &str, text: &str) -> Result<Self, IngestError> {
        let k: Self = if text.trim_start().starts_with('{') {
            serde_json::from_str(text)
                .map_err(|e| IngestError::line(file, e.line(), format!("intrinsics JSON: {e}")))?
        } else {
            toml::from_str(text).map_err(|e| {
                let line = e.span().map_or(1, |s| {
                    1 + text.as_bytes()[..s.start.min(text.len())]
                        .iter()
                        .filter(|&&b| b == b'\n')
                        .count()
                });
                IngestError::line(file, line, format!("intrinsics TOML: {}", e.message()))
            })?
        };
        k.validate().map_err(|rule| IngestError::file(file, rule))?;
        Ok(k)
    }
}

/// A decoded depth image: row-major raw values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DepthImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width × height` raw depth values, row-major (0 = no return).
    pub data: Vec<u16>,
}

/// Options of the projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthOptions {
    /// Metres per raw unit (0.001 for millimetres).
    pub depth_scale: f32,
    /// Depths beyond this (m) are dropped (the far end of a depth camera is
    /// noise); `None` keeps all.
    pub max_depth_m: Option<f32>,
}

impl Default for DepthOptions {
    fn default() -> Self {
        Self {
            depth_scale: 0.001,
            max_depth_m: None,
        }
    }
}

/// Decodes a 16-bit grayscale PNG. `file` names it in errors.
pub fn decode_depth_png(file: &str, bytes: &[u8]) -> Result<DepthImage, IngestError> {
    let decoder = png::Decoder::new(Cursor::new(bytes));
    let mut reader = decoder
        .read_info()
        .map_err(|e| IngestError::file(file, format!("PNG: {e}")))?;
    let info = reader.info();
    let (width, height) = (info.width, info.height);
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Sixteen {
        return Err(IngestError::file(
            file,
            format!(
                "depth PNG must be 16-bit grayscale, is {:?} {:?}-bit",
                info.color_type, info.bit_depth
            ),
        ));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| IngestError::file(file, "PNG too large"))?;
    let mut buf = vec![0u8; size];
    let frame = reader
        .next_frame(&mut buf)
        .map_err(|e| IngestError::file(file, format!("PNG data: {e}")))?;
    let row = frame.line_size;
    let mut data = Vec::with_capacity(width as usize * height as usize);
    for r in 0..height as usize {
        let line = &buf[r * row..r * row + width as usize * 2];
        // PNG stores 16-bit samples big endian.
        data.extend(
            line.chunks_exact(2)
                .map(|c| u16::from_be_bytes([c[0], c[1]])),
        );
    }
    Ok(DepthImage {
        width,
        height,
        data,
    })
}

/// Encodes a depth image as a 16-bit grayscale PNG (tests, conversions).
pub fn encode_depth_png(image: &DepthImage) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, image.width, image.height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc.write_header().expect("writing to a Vec cannot fail");
        let bytes: Vec<u8> = image.data.iter().flat_map(|d| d.to_be_bytes()).collect();
        w.write_image_data(&bytes)
            .expect("the buffer has width × height samples");
    }
    out
}

/// Projects every pixel with a return into camera FLU (see module docs), m.
/// Output order: row-major over the pixels kept.
pub fn depth_to_points(image: &DepthImage, k: &Intrinsics, options: &DepthOptions) -> Vec<Vec3> {
    let mut out = Vec::with_capacity(image.data.len());
    let max = options.max_depth_m.unwrap_or(f32::INFINITY);
    let (inv_fx, inv_fy) = (1.0 / k.fx, 1.0 / k.fy);
    for v in 0..image.height as usize {
        let row = &image.data[v * image.width as usize..(v + 1) * image.width as usize];
        let yn = (v as f32 - k.cy) * inv_fy;
        for (u, &raw) in row.iter().enumerate() {
            if raw == 0 {
                continue;
            }
            let z = f32::from(raw) * options.depth_scale;
            if z > max {
                continue;
            }
            let x = (u as f32 - k.cx) * inv_fx * z;
            let y = yn * z;
            out.push(Vec3::new(z, -x, -y));
        }
    }
    out
}

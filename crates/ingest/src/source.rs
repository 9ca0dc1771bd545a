//! Files on disk into frames: format by extension, directories of frames in
//! natural order, recorded timestamps.

use std::path::{Path, PathBuf};

use glam::Vec3;

use crate::depth::{decode_depth_png, depth_to_points, DepthOptions, Intrinsics};
use crate::error::IngestError;
use crate::pcd::parse_pcd;
use crate::ply::parse_ply;
use crate::timing::{natural_cmp, parse_timestamps, time_from_name, TimeUnit};

/// A supported frame file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `.pcd`
    Pcd,
    /// `.ply`
    Ply,
    /// `.png`: a 16-bit depth image (needs intrinsics).
    DepthPng,
}

impl Format {
    /// From a file's extension (case-insensitive), `None` if unsupported.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_string_lossy().to_ascii_lowercase();
        match ext.as_str() {
            "pcd" => Some(Self::Pcd),
            "ply" => Some(Self::Ply),
            "png" => Some(Self::DepthPng),
            _ => None,
        }
    }
}

/// How to read frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoadOptions {
    /// Camera intrinsics, required for depth PNGs.
    pub intrinsics: Option<Intrinsics>,
    /// Depth scale and range for depth PNGs.
    pub depth: DepthOptions,
}

/// One frame read from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Where it came from.
    pub path: PathBuf,
    /// Points in the sensor frame (camera FLU for depth images), m.
    pub points: Vec<Vec3>,
    /// The time recorded in the file itself (PCD `# timestamp`), ns.
    pub timestamp_ns: Option<u64>,
}

/// Reads one frame file; the format comes from the extension.
pub fn load_frame(path: &Path, options: &LoadOptions) -> Result<Frame, IngestError> {
    let name = path.display().to_string();
    let format = Format::from_path(path).ok_or_else(|| {
        IngestError::file(&name, "unsupported extension: expected .pcd, .ply or .png")
    })?;
    let bytes =
        std::fs::read(path).map_err(|e| IngestError::file(&name, format!("cannot read: {e}")))?;
    let (points, timestamp_ns) = match format {
        Format::Pcd => {
            let c = parse_pcd(&name, &bytes)?;
            (c.points, c.timestamp_ns)
        }
        Format::Ply => (parse_ply(&name, &bytes)?.0, None),
        Format::DepthPng => {
            let k = options.intrinsics.ok_or_else(|| {
                IngestError::file(&name, "a depth PNG needs camera intrinsics (--intrinsics)")
            })?;
            let image = decode_depth_png(&name, &bytes)?;
            (depth_to_points(&image, &k, &options.depth), None)
        }
    };
    Ok(Frame {
        path: path.to_owned(),
        points,
        timestamp_ns,
    })
}

/// The frame files of a directory (supported extensions only, not
/// recursing), in natural file-name order. Errors if there are none.
pub fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, IngestError> {
    let name = dir.display().to_string();
    let entries = std::fs::read_dir(dir)
        .map_err(|e| IngestError::file(&name, format!("cannot list: {e}")))?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| IngestError::file(&name, format!("cannot list: {e}")))?;
        let path = entry.path();
        if path.is_file() && Format::from_path(&path).is_some() {
            files.push(path);
        }
    }
    files.sort_by(|a, b| {
        natural_cmp(
            &a.file_name().unwrap_or_default().to_string_lossy(),
            &b.file_name().unwrap_or_default().to_string_lossy(),
        )
    });
    if files.is_empty() {
        return Err(IngestError::file(
            name,
            "no .pcd, .ply or .png frames in this directory",
        ));
    }
    Ok(files)
}

/// Where recorded times come from (see [`crate::timing`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StampSource {
    /// A timestamps file.
    File(PathBuf),
    /// PCD `# timestamp` comments, else file-name numbers in this unit.
    InFrames(TimeUnit),
}

/// Recorded times (ns) of `frames` (already loaded, in order).
pub fn recorded_times(frames: &[Frame], source: &StampSource) -> Result<Vec<u64>, IngestError> {
    let file_name = |f: &Frame| {
        f.path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned()
    };
    match source {
        StampSource::File(path) => {
            let label = path.display().to_string();
            let text = std::fs::read_to_string(path)
                .map_err(|e| IngestError::file(&label, format!("cannot read: {e}")))?;
            let lines = parse_timestamps(&label, &text)?;
            if lines.first().is_some_and(|l| l.name.is_some()) {
                frames
                    .iter()
                    .map(|f| {
                        let n = file_name(f);
                        lines
                            .iter()
                            .find(|l| l.name.as_deref() == Some(n.as_str()))
                            .map(|l| l.time_ns)
                            .ok_or_else(|| IngestError::file(&label, format!("no line for frame {n:?}")))
                    })
                    .collect()
            } else {
                if lines.len() != frames.len() {
                    return Err(IngestError::file(
                        &label,
                        format!("has {} times for {} frames", lines.len(), frames.len()),
                    ));
                }
                Ok(lines.iter().map(|l| l.time_ns).collect())
            }
        }
        StampSource::InFrames(unit) => frames
            .iter()
            .map(|f| {
                f.timestamp_ns
                    .or_else(|| time_from_name(&f.path.file_stem().unwrap_or_default().to_string_lossy(), *unit))
                    .ok_or_else(|| {
                        IngestError::file(
                            f.path.display().to_string(),
                            "no recorded time: no timestamps file, no `# timestamp` comment, no number in the file name",
                        )
                    })
            })
            .collect(),
    }
}

//! A small Wavefront OBJ reader for obstacle meshes.
//!
//! Only what a collision world needs is read: vertex positions (`v`) and
//! faces (`f`). Everything else that is harmless for geometry (texture
//! coordinates, normals, groups, materials, smoothing, lines and points) is
//! skipped; free-form geometry (`curv`, `surf`, ...) and anything unknown is an
//! error, so a file that would silently lose its shape is refused.
//!
//! Supported forms:
//! - `v x y z [w]` (and `v x y z r g b`, vertex colours, ignored); `w` ignored.
//! - `f a b c ...` with each corner written `v`, `v/vt`, `v//vn` or `v/vt/vn`;
//!   indices are 1-based, negative indices count back from the last vertex
//!   defined so far (`-1` is the latest). Polygons with more than three
//!   corners are triangulated as a fan around their first corner
//!   (`(0,1,2), (0,2,3), ...`), which is exact for convex planar polygons,
//!   the form exporters write.
//! - `#` comments (also at the end of a line) and `\` line continuations.
//!
//! Every error names the file and the 1-based line (`file:line: message`).

use std::fmt;
use std::path::{Path, PathBuf};

use glam::Vec3;

/// A triangle mesh as read from an OBJ file, in the file's own units and
/// frame (no scaling or placement applied).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObjMesh {
    /// Vertex positions, in the order of the file's `v` statements.
    pub vertices: Vec<Vec3>,
    /// Triangles as 0-based indices into `vertices`, winding as in the file
    /// (counter-clockwise seen from outside is the OBJ convention).
    pub triangles: Vec<[u32; 3]>,
}

/// Why an OBJ file could not be read.
#[derive(Debug)]
pub enum ObjError {
    /// The file could not be read at all.
    Io {
        /// The file that was opened.
        file: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A statement in the file is malformed or unsupported.
    Parse {
        /// The file being parsed (as given by the caller).
        file: PathBuf,
        /// 1-based line number where the offending statement starts.
        line: usize,
        /// What is wrong, in words.
        message: String,
    },
}

impl fmt::Display for ObjError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ObjError::Io { file, source } => {
                write!(f, "{}: cannot read OBJ file: {source}", file.display())
            }
            ObjError::Parse {
                file,
                line,
                message,
            } => write!(f, "{}:{line}: {message}", file.display()),
        }
    }
}

impl std::error::Error for ObjError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ObjError::Io { source, .. } => Some(source),
            ObjError::Parse { .. } => None,
        }
    }
}

/// Statements that carry no solid geometry and are skipped.
const IGNORED: &[&str] = &[
    "vt",
    "vn",
    "vp",
    "o",
    "g",
    "s",
    "mg",
    "usemtl",
    "mtllib",
    "l",
    "p",
    "maplib",
    "usemap",
    "lod",
    "shadow_obj",
    "trace_obj",
];

/// Reads and parses the OBJ file at `path`.
pub fn load_obj(path: &Path) -> Result<ObjMesh, ObjError> {
    let text = std::fs::read_to_string(path).map_err(|source| ObjError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    parse_obj(&text, path)
}

/// Parses OBJ text. `file` is only used to name the source in errors.
pub fn parse_obj(text: &str, file: &Path) -> Result<ObjMesh, ObjError> {
    let mut mesh = ObjMesh::default();
    let err = |line: usize, message: String| ObjError::Parse {
        file: file.to_path_buf(),
        line,
        message,
    };

    // Joined logical line (continuations) and the number of its first line.
    let mut logical = String::new();
    let mut start_line = 0usize;
    let mut corners: Vec<u32> = Vec::new();

    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        if logical.is_empty() {
            start_line = line_no;
        }
        let content = raw.split('#').next().unwrap_or("");
        let content = content.trim_end();
        if let Some(stripped) = content.strip_suffix('\\') {
            logical.push_str(stripped);
            logical.push(' ');
            continue;
        }
        logical.push_str(content);
        let stmt = std::mem::take(&mut logical);
        parse_statement(&stmt, start_line, &mut mesh, &mut corners, &err)?;
    }
    if !logical.is_empty() {
        parse_statement(&logical, start_line, &mut mesh, &mut corners, &err)?;
    }
    Ok(mesh)
}

fn parse_statement(
    stmt: &str,
    line: usize,
    mesh: &mut ObjMesh,
    corners: &mut Vec<u32>,
    err: &impl Fn(usize, String) -> ObjError,
) -> Result<(), ObjError> {
    let mut tokens = stmt.split_whitespace();
    let Some(keyword) = tokens.next() else {
        return Ok(());
    };
    match keyword {
        "v" => {
            let values: Vec<&str> = tokens.collect();
            if !matches!(values.len(), 3 | 4 | 6) {
                return Err(err(
                    line,
                    format!(
                        "vertex needs 3 coordinates (optionally w, or r g b), found {} values",
                        values.len()
                    ),
                ));
            }
            let mut xyz = [0.0f32; 3];
            for (k, tok) in values.iter().take(3).enumerate() {
                let value: f32 = tok
                    .parse()
                    .map_err(|_| err(line, format!("vertex coordinate `{tok}` is not a number")))?;
                if !value.is_finite() {
                    return Err(err(
                        line,
                        format!("vertex coordinate `{tok}` is not finite"),
                    ));
                }
                xyz[k] = value;
            }
            mesh.vertices.push(Vec3::from_array(xyz));
        }
        "f" => {
            corners.clear();
            let defined = mesh.vertices.len();
            for tok in tokens {
                let index_text = tok.split('/').next().unwrap_or("");
                let index: i64 = index_text.parse().map_err(|_| {
                    err(
                        line,
                        format!("face corner `{tok}` does not start with a vertex index"),
                    )
                })?;
                let resolved = if index > 0 {
                    index - 1
                } else if index < 0 {
                    defined as i64 + index
                } else {
                    return Err(err(
                        line,
                        format!(
                            "face corner `{tok}`: vertex index 0 is invalid (indices start at 1)"
                        ),
                    ));
                };
                if resolved < 0 || resolved >= defined as i64 {
                    return Err(err(
                        line,
                        format!(
                            "face corner `{tok}`: vertex index {index} out of range ({defined} vertices defined so far)"
                        ),
                    ));
                }
                let resolved = u32::try_from(resolved)
                    .map_err(|_| err(line, format!("face corner `{tok}`: index too large")))?;
                corners.push(resolved);
            }
            if corners.len() < 3 {
                return Err(err(
                    line,
                    format!("face needs at least 3 corners, found {}", corners.len()),
                ));
            }
            for k in 1..corners.len() - 1 {
                mesh.triangles
                    .push([corners[0], corners[k], corners[k + 1]]);
            }
        }
        other if IGNORED.contains(&other) => {}
        other => {
            return Err(err(
                line,
                format!("unsupported OBJ statement `{other}` (only v and f carry geometry here)"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ObjMesh, ObjError> {
        parse_obj(text, Path::new("t.obj"))
    }

    #[test]
    fn comments_and_trailing_comments_are_ignored() {
        let m = parse("# hi\nv 0 0 0 # a\nv 1 0 0\nv 0 1 0\nf 1 2 3 # tri\n").unwrap();
        assert_eq!(m.vertices.len(), 3);
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn line_continuation_joins_and_reports_first_line() {
        let m = parse("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 \\\n 2 3\n").unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        let e = parse("v 0 0 0\nf 1 \\\n 2 9\n").unwrap_err();
        assert!(e.to_string().starts_with("t.obj:2:"), "{e}");
    }

    #[test]
    fn vertex_w_and_colours_accepted_but_two_values_refused() {
        let m = parse("v 1 2 3 1\nv 1 2 3 0.5 0.5 0.5\n").unwrap();
        assert_eq!(m.vertices, vec![Vec3::new(1.0, 2.0, 3.0); 2]);
        let e = parse("v 1 2\n").unwrap_err();
        assert!(e.to_string().starts_with("t.obj:1:"), "{e}");
    }

    #[test]
    fn unsupported_statement_is_an_error() {
        let e = parse("v 0 0 0\ncurv 0 1 1 2\n").unwrap_err();
        let s = e.to_string();
        assert!(s.starts_with("t.obj:2:") && s.contains("curv"), "{s}");
    }
}

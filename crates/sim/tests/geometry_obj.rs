//! The OBJ reader: face forms, fan triangulation, negative indices, and
//! errors that name the file and line.

use std::path::{Path, PathBuf};

use glam::Vec3;
use proptest::prelude::*;
use sepf_sim::obj::{load_obj, parse_obj, ObjError};

fn parse(text: &str) -> Result<sepf_sim::obj::ObjMesh, ObjError> {
    parse_obj(text, Path::new("dir/m.obj"))
}

fn line_of(e: &ObjError) -> usize {
    match e {
        ObjError::Parse { line, .. } => *line,
        ObjError::Io { .. } => panic!("expected a parse error, got {e}"),
    }
}

#[test]
fn quads_and_polygons_are_fan_triangulated() {
    let m =
        parse("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv -1 1 0\nf 1 2 3 4\nf 1 2 3 4 5\n").unwrap();
    assert_eq!(
        m.triangles,
        vec![[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 3], [0, 3, 4]]
    );
}

#[test]
fn all_corner_forms_use_the_vertex_index() {
    let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n\
                f 1/1/1 2/2/1 3/3/1\nf 1//1 2//1 3//1\nf 1/1 2/2 3/3\nf 1 2 3\n";
    let m = parse(text).unwrap();
    assert_eq!(m.triangles, vec![[0, 1, 2]; 4]);
    assert_eq!(m.vertices[1], Vec3::X);
}

#[test]
fn negative_indices_count_back_from_the_latest_vertex() {
    let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 5 5 5\nf -4 -1 -2\nf -3/1/1 -2//1 1\n";
    let m = parse(text).unwrap();
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 3, 2], [1, 2, 0]]);
}

#[test]
fn errors_name_file_and_line() {
    let cases: &[(&str, usize, &str)] = &[
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", 4, "index 0"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 4\n", 5, "out of range"),
        ("v 0 0 0\nf -2 1 1\n", 2, "out of range"),
        ("v 0 0 0\nv 1 0 0\nf 1 2\n", 3, "at least 3"),
        ("v 0 x 0\n", 1, "not a number"),
        ("v 0 inf 0\n", 1, "not finite"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 a 3\n", 4, "vertex index"),
        ("# c\n\ncstype bspline\n", 3, "unsupported"),
    ];
    for (text, line, what) in cases {
        let e = parse(text).unwrap_err();
        let msg = e.to_string();
        assert_eq!(line_of(&e), *line, "{msg}");
        assert!(
            msg.starts_with(&format!("dir/m.obj:{line}: ")),
            "{msg} should start with the file and line"
        );
        assert!(msg.contains(what), "{msg} should mention {what}");
    }
}

#[test]
fn load_reads_files_and_names_missing_ones() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/assets");
    let m = load_obj(&dir.join("cube.obj")).unwrap();
    assert_eq!(m.vertices.len(), 8);
    assert_eq!(m.triangles.len(), 12);
    // Every face of the file is wound outward: the signed volume is that of
    // the 2×2×2 cube.
    let volume: f32 = m
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| m.vertices[i as usize]);
            a.dot(b.cross(c)) / 6.0
        })
        .sum();
    assert!((volume - 8.0).abs() < 1e-5, "{volume}");
    let missing: PathBuf = dir.join("nope.obj");
    let e = load_obj(&missing).unwrap_err();
    assert!(matches!(e, ObjError::Io { .. }));
    assert!(e.to_string().contains("nope.obj"), "{e}");
}

proptest! {
    /// An n-gon gives n-2 triangles, all sharing its first corner, covering
    /// consecutive corner pairs in order.
    #[test]
    fn ngon_fan(n in 3usize..12, negative in any::<bool>()) {
        let mut text = String::new();
        for k in 0..n {
            let a = k as f32 / n as f32 * std::f32::consts::TAU;
            text.push_str(&format!("v {} {} 0\n", a.cos(), a.sin()));
        }
        text.push('f');
        for k in 0..n {
            if negative {
                text.push_str(&format!(" {}", k as i64 - n as i64));
            } else {
                text.push_str(&format!(" {}", k + 1));
            }
        }
        let m = parse(&text).unwrap();
        prop_assert_eq!(m.triangles.len(), n - 2);
        for (k, t) in m.triangles.iter().enumerate() {
            prop_assert_eq!(*t, [0, k as u32 + 1, k as u32 + 2]);
        }
    }
}

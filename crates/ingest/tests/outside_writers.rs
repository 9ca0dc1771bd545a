//! Files written by libraries that are not sepf's: PCD by `pypcd4` (ascii,
//! binary, binary_compressed) and PLY by `plyfile` (ascii, binary little
//! and big endian), from PyPI, with fields around x y z in shuffled orders
//! and other elements after the vertices (`fixtures/outside_writers.py`).
//! Each file is loaded the way `sepf-replay` loads a frame
//! ([`load_frame`]) and its points must equal, bit for bit, what the
//! writing library reads back from its own file.
//!
//! The wheels go into the project-local venv `.venv/` at the repository
//! root (gitignored), the one `tests/python_publisher.rs` uses: created on
//! first run with `python3 -m venv`, the pinned wheels installed with pip
//! when missing; later runs reuse it. Without `python3` the test fails and
//! says so (it does not skip).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use sepf_ingest::source::{load_frame, LoadOptions};

/// The wheels the script is written against (name, version).
const WHEELS: [(&str, &str); 2] = [("pypcd4", "1.5.1"), ("plyfile", "1.1.5")];

/// The files the script writes.
const FILES: [&str; 6] = [
    "pypcd4_ascii.pcd",
    "pypcd4_binary.pcd",
    "pypcd4_binary_compressed.pcd",
    "plyfile_ascii.ply",
    "plyfile_binary_little_endian.ply",
    "plyfile_binary_big_endian.ply",
];

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("repository root")
}

fn run_ok(cmd: &mut Command, what: &str) -> Vec<u8> {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// The venv's python with `WHEELS` installed (the venv made on first use).
fn venv_python(root: &Path) -> PathBuf {
    sepf_node::testing::python_venv(root, &WHEELS)
}

#[test]
fn clouds_written_by_pypcd4_and_plyfile_load_with_their_points() {
    let root = repo_root();
    let python = venv_python(&root);
    let dir = tempfile::tempdir().unwrap();
    let script = root.join("crates/ingest/tests/fixtures/outside_writers.py");
    let stdout = run_ok(
        Command::new(&python).arg(&script).arg(dir.path()),
        "fixtures/outside_writers.py",
    );
    let written: BTreeMap<String, Vec<[f64; 3]>> =
        serde_json::from_slice(&stdout).expect("the script's JSON");
    assert_eq!(
        written.keys().map(String::as_str).collect::<Vec<_>>(),
        {
            let mut names = FILES.to_vec();
            names.sort();
            names
        },
        "the script wrote every file"
    );
    for name in FILES {
        let path = dir.path().join(name);
        let frame =
            load_frame(&path, &LoadOptions::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let want = &written[name];
        assert_eq!(want.len(), 2000, "{name}");
        assert_eq!(frame.points.len(), want.len(), "{name}");
        for (i, (got, want)) in frame.points.iter().zip(want).enumerate() {
            // JSON holds the f32 values exactly (as f64).
            let want = want.map(|c| c as f32);
            assert_eq!(
                got.to_array().map(f32::to_bits),
                want.map(f32::to_bits),
                "{name}: point {i}: {got:?} vs {want:?}"
            );
        }
    }
    // The compressed file really is LZF and smaller than the plain one.
    let size = |name: &str| std::fs::metadata(dir.path().join(name)).unwrap().len();
    assert!(size("pypcd4_binary_compressed.pcd") < size("pypcd4_binary.pcd"));
}

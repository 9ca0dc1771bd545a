use std::path::Path;
use std::time::Duration;

use clap::Parser;
use sepf_ingest::depth::{encode_depth_png, DepthImage};
use sepf_ingest::pcd::{write_pcd, PcdData};
use sepf_ingest::ply::{write_ply, PlyFormat};
use sepf_ingest::Vec3;

use super::*;

fn args(extra: &[&str]) -> Args {
    let mut v = vec!["sepf-replay", "--domain", "replay_unit"];
    v.extend_from_slice(extra);
    Args::try_parse_from(v).expect("valid arguments")
}

fn write(dir: &Path, name: &str, bytes: Vec<u8>) {
    std::fs::write(dir.join(name), bytes).unwrap();
}

fn frame(i: usize) -> Vec<Vec3> {
    (0..=i)
        .map(|k| Vec3::new(i as f32, k as f32, 0.5))
        .collect()
}

#[test]
fn directory_in_natural_order_with_mount() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "f10.pcd",
        write_pcd(&frame(2), PcdData::Binary, None),
    );
    write(
        dir.path(),
        "f2.ply",
        write_ply(&frame(1), PlyFormat::BinaryLittleEndian),
    );
    write(
        dir.path(),
        "f1.pcd",
        write_pcd(&frame(0), PcdData::Ascii, None),
    );
    write(dir.path(), "notes.txt", b"ignored".to_vec());
    let d = dir.path().to_str().unwrap();
    let p = plan(&args(&[
        d,
        "--mount-xyz",
        "0.5,0,-0.1",
        "--mount-rpy-deg",
        "0,0,90",
        "--rate-hz",
        "20",
    ]))
    .unwrap();
    assert_eq!(p.frames.len(), 3);
    assert_eq!(
        p.frames.iter().map(Vec::len).collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
    assert_eq!(p.max_points, 3);
    assert_eq!(p.gaps_ns, vec![50_000_000; 3]);
    assert_eq!(p.tick, Duration::from_millis(50));
    // Frame 2 point (2, 1, 0.5) → yaw 90: (-1, 2, 0.5) → + (0.5, 0, -0.1).
    let q = p.frames[2][1];
    assert!(
        (q.x + 0.5).abs() < 1e-6 && (q.y - 2.0).abs() < 1e-6 && (q.z - 0.4).abs() < 1e-6,
        "{q:?}"
    );
    assert!(p.names[0].ends_with("f1.pcd") && p.names[2].ends_with("f10.pcd"));
}

#[test]
fn recorded_timing_from_each_source() {
    let dir = tempfile::tempdir().unwrap();
    // PCD comments (ns) win over the names.
    write(
        dir.path(),
        "a_1.pcd",
        write_pcd(&frame(0), PcdData::Ascii, Some(1_000_000_000)),
    );
    write(
        dir.path(),
        "a_2.pcd",
        write_pcd(&frame(0), PcdData::Ascii, Some(1_040_000_000)),
    );
    write(
        dir.path(),
        "a_3.pcd",
        write_pcd(&frame(0), PcdData::Ascii, Some(1_100_000_000)),
    );
    let d = dir.path().to_str().unwrap();
    let p = plan(&args(&[d, "--timing", "recorded"])).unwrap();
    assert_eq!(
        p.gaps_ns,
        vec![40_000_000, 60_000_000, 50_000_000],
        "wrap = mean gap"
    );
    assert_eq!(p.tick, RECORDED_TICK);

    // A timestamps.txt in the directory wins over the comments.
    write(dir.path(), "timestamps.txt", b"0.0\n0.5\n0.75\n".to_vec());
    let p = plan(&args(&[d, "--timing", "recorded"])).unwrap();
    assert_eq!(p.gaps_ns, vec![500_000_000, 250_000_000, 375_000_000]);

    // File-name numbers in the stated unit.
    let dir2 = tempfile::tempdir().unwrap();
    write(
        dir2.path(),
        "0100.ply",
        write_ply(&frame(0), PlyFormat::Ascii),
    );
    write(
        dir2.path(),
        "0130.ply",
        write_ply(&frame(0), PlyFormat::Ascii),
    );
    let d2 = dir2.path().to_str().unwrap();
    let p = plan(&args(&[
        d2,
        "--timing",
        "recorded",
        "--name-time-unit",
        "ms",
    ]))
    .unwrap();
    assert_eq!(p.gaps_ns, vec![30_000_000, 30_000_000]);

    // Backwards time is refused, naming the frame.
    write(
        dir2.path(),
        "timestamps.txt",
        b"0130.ply 3.0\n0100.ply 2.0\n".to_vec(),
    );
    let p = plan(&args(&[d2, "--timing", "recorded"])).unwrap();
    assert_eq!(p.gaps_ns, vec![1_000_000_000, 1_000_000_000]);
    write(dir2.path(), "timestamps.txt", b"2.0\n1.0\n".to_vec());
    let e = plan(&args(&[d2, "--timing", "recorded"]))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("0130.ply") && e.contains("before the previous frame"),
        "{e}"
    );
}

#[test]
fn depth_directory_with_intrinsics_and_voxels() {
    let dir = tempfile::tempdir().unwrap();
    let image = DepthImage {
        width: 40,
        height: 30,
        data: vec![2000; 1200],
    };
    write(dir.path(), "depth_0001.png", encode_depth_png(&image));
    let d = dir.path().to_str().unwrap();
    let e = plan(&args(&[d])).unwrap_err().to_string();
    assert!(
        e.contains("depth_0001.png") && e.contains("intrinsics"),
        "{e}"
    );
    let p = plan(&args(&[d, "--intrinsics", "40,40,19.5,14.5"])).unwrap();
    assert_eq!(p.frames[0].len(), 1200);
    assert!(p.frames[0].iter().all(|q| (q.x - 2.0).abs() < 1e-6));
    // 2 m wall, ±0.975 m wide, ±0.725 m high: 0.5 m voxels → 4 × 4 cells
    // (y from -0.975 to 0.975 spans 4 cells; z from -0.725 to 0.725 spans 4).
    let p = plan(&args(&[
        d,
        "--intrinsics",
        "40,40,19.5,14.5",
        "--voxel-m",
        "0.5",
    ]))
    .unwrap();
    assert_eq!(p.frames[0].len(), 16);
    // Intrinsics from a TOML file.
    let k = dir.path().join("k.toml");
    std::fs::write(&k, "fx = 40.0\nfy = 40.0\ncx = 19.5\ncy = 14.5\n").unwrap();
    let p = plan(&args(&[
        d,
        "--intrinsics",
        k.to_str().unwrap(),
        "--max-depth-m",
        "1.0",
    ]))
    .unwrap();
    assert_eq!(p.frames[0].len(), 0, "all beyond --max-depth-m");
    assert_eq!(p.max_points, 1, "the segment is never sized 0");
}

#[test]
fn refusals_name_flag_or_file() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("one.pcd");
    std::fs::write(&f, write_pcd(&frame(3), PcdData::Binary, None)).unwrap();
    let f = f.to_str().unwrap();
    let single = plan(&args(&[f])).unwrap();
    assert_eq!(single.frames.len(), 1);
    let err = |extra: &[&str]| plan(&args(extra)).unwrap_err().to_string();
    assert!(err(&[f, "--mount-xyz", "1,2"]).starts_with("--mount-xyz: "));
    assert!(err(&[f, "--mount-rpy-deg", "1,2,x"]).starts_with("--mount-rpy-deg: "));
    assert!(err(&[f, "--rate-hz", "0"]).starts_with("--rate-hz: "));
    assert!(err(&[f, "--voxel-m", "-1"]).starts_with("--voxel-m: "));
    assert!(err(&[f, "--intrinsics", "1,2,3"]).starts_with("--intrinsics: "));
    assert!(err(&[f, "--max-memory-mb", "0"]).starts_with("--max-memory-mb: "));
    assert!(err(&["/nonexistent/frames"]).contains("no such file"));
    let e = plan(&Args::try_parse_from(["r", f, "--domain", "a.b"]).unwrap()).unwrap_err();
    assert!(e.to_string().starts_with("--domain: "), "{e}");
    let empty = tempfile::tempdir().unwrap();
    let e = err(&[empty.path().to_str().unwrap()]);
    assert!(e.contains("no .pcd, .ply or .png frames"), "{e}");
    let bad = dir.path().join("bad.pcd");
    std::fs::write(&bad, b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA binary_compressed\n").unwrap();
    let e = err(&[bad.to_str().unwrap()]);
    assert!(
        e.contains("bad.pcd: byte 87: DATA binary_compressed: the data starts with two u32 sizes"),
        "{e}"
    );
    let e = plan(&args(&[f, "--timing", "recorded"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no recorded time"), "{e}");
}

#[test]
fn schedule_keeps_gaps_loops_and_never_bunches() {
    let mut s = Schedule::new(vec![10, 20, 30], false, 100);
    assert_eq!(s.poll(99), Step::Wait);
    assert_eq!(
        s.poll(100),
        Step::Send {
            index: 0,
            stamp_ns: 100
        }
    );
    assert_eq!(s.poll(105), Step::Wait);
    assert_eq!(
        s.poll(111),
        Step::Send {
            index: 1,
            stamp_ns: 110
        }
    );
    assert_eq!(s.poll(129), Step::Wait);
    assert_eq!(
        s.poll(130),
        Step::Send {
            index: 2,
            stamp_ns: 130
        }
    );
    // Far behind: one frame now, then the schedule restarts from now.
    assert_eq!(
        s.poll(1000),
        Step::Send {
            index: 0,
            stamp_ns: 160
        }
    );
    assert_eq!(
        s.poll(1000),
        Step::Send {
            index: 1,
            stamp_ns: 1000
        }
    );
    assert_eq!(s.poll(1019), Step::Wait);
    assert_eq!(s.sent(), 5);

    let mut once = Schedule::new(vec![5, 5], true, 0);
    assert!(matches!(once.poll(0), Step::Send { index: 0, .. }));
    assert!(matches!(once.poll(5), Step::Send { index: 1, .. }));
    assert_eq!(once.poll(100), Step::Done);
    assert_eq!(Schedule::new(vec![], false, 0).poll(0), Step::Done);
}

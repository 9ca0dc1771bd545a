//! The real binary over real iceoryx2: a directory of PCD frames goes out in
//! order with increasing seq and heartbeats; SIGTERM ends it with status 0;
//! `--once` ends by itself after the last frame; nothing is left behind.

use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use sepf_ingest::pcd::{write_pcd, PcdData};
use sepf_ingest::ply::{write_ply, PlyFormat};
use sepf_ingest::Vec3;
use sepf_msgs::Heartbeat;
use sepf_node::testing::TestDomain;
use sepf_node::NodeContext;

/// Frame `i` has `i + 1` points, all with x = i: its index and length are
/// visible in every received cloud.
fn frame(i: usize) -> Vec<Vec3> {
    (0..=i)
        .map(|k| Vec3::new(i as f32, k as f32 * 0.1, 0.0))
        .collect()
}

fn write_frames(dir: &Path) {
    // Natural order puts 2 before 10; mixed formats in one directory.
    std::fs::write(
        dir.join("scan_1.pcd"),
        write_pcd(&frame(0), PcdData::Ascii, None),
    )
    .unwrap();
    std::fs::write(
        dir.join("scan_2.pcd"),
        write_pcd(&frame(1), PcdData::Binary, None),
    )
    .unwrap();
    std::fs::write(
        dir.join("scan_10.ply"),
        write_ply(&frame(2), PlyFormat::BinaryBigEndian),
    )
    .unwrap();
}

fn spawn(domain: &str, dir: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sepf-replay"))
        .arg(dir)
        .args(["--domain", domain, "--id", "replay"])
        .args(extra)
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn sepf-replay")
}

fn wait(child: &mut Child, timeout: Duration) -> ExitStatus {
    let end = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > end {
            let _ = child.kill();
            panic!("sepf-replay did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn publishes_frames_in_order_with_increasing_seq_then_exits_0_on_sigterm() {
    let domain = TestDomain::new("replay");
    let dir = tempfile::tempdir().unwrap();
    write_frames(dir.path());

    let ctx = NodeContext::new(&domain.name, "test").unwrap();
    let clouds = ctx.cloud_subscriber().unwrap();
    let health = ctx.subscriber::<Heartbeat>().unwrap();
    let mut child = spawn(
        &domain.name,
        dir.path(),
        &["--rate-hz", "25", "--heartbeat-ms", "50"],
    );

    let mut got: Vec<(u64, usize, usize)> = Vec::new(); // (seq, frame, len)
    let mut beats = 0;
    let end = Instant::now() + Duration::from_secs(10);
    while got.len() < 9 && Instant::now() < end {
        if let Some(cloud) = clouds.take_latest().unwrap() {
            let h = *cloud.header();
            let pts = cloud.points();
            assert_eq!(
                h.num_points as usize,
                pts.len(),
                "num_points matches the slice"
            );
            assert!(h.stamp_published_ns >= h.stamp_taken_ns && h.stamp_taken_ns > 0);
            assert_eq!(h.frame, sepf_msgs::FRAME_BODY_FLU);
            let index = pts[0].x as usize;
            assert!(
                pts.iter().all(|p| p.x as usize == index),
                "one frame per cloud"
            );
            got.push((h.seq, index, pts.len()));
        }
        health
            .for_each(|b| {
                if b.msg.process_id_str() == Some("replay") {
                    beats += 1;
                }
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(4));
    }
    assert!(got.len() >= 9, "received only {got:?}");
    for w in got.windows(2) {
        assert!(w[1].0 > w[0].0, "seq increases: {got:?}");
    }
    for &(seq, index, len) in &got {
        assert_eq!(
            index,
            (seq % 3) as usize,
            "frame order scan_1, scan_2, scan_10: {got:?}"
        );
        assert_eq!(len, index + 1);
    }
    // 25 Hz with a 4 ms poll: nearly every cloud is seen.
    let span = got.last().unwrap().0 - got[0].0 + 1;
    assert!(
        span <= got.len() as u64 + 2,
        "few gaps at this rate: {got:?}"
    );
    assert!(beats >= 2, "heartbeats seen: {beats}");

    // SAFETY: plain kill(2) of our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = wait(&mut child, Duration::from_secs(5));
    assert_eq!(status.code(), Some(0), "SIGTERM is a clean stop");
    drop((clouds, health, ctx));
    let left = domain.unexpected_leftovers();
    assert!(left.is_empty(), "clean shutdown leaves nothing: {left:?}");
}

#[test]
fn once_publishes_each_frame_then_exits_0_and_bad_input_exits_2() {
    let domain = TestDomain::new("replay1");
    let dir = tempfile::tempdir().unwrap();
    write_frames(dir.path());
    let ctx = NodeContext::new(&domain.name, "test").unwrap();
    let clouds = ctx.cloud_subscriber().unwrap();
    // Slow enough that the test sees each one.
    let mut child = spawn(&domain.name, dir.path(), &["--rate-hz", "10", "--once"]);
    let mut lens = Vec::new();
    let end = Instant::now() + Duration::from_secs(10);
    while Instant::now() < end {
        if let Some(c) = clouds.take_latest().unwrap() {
            lens.push((c.header().seq, c.points().len()));
        }
        if child.try_wait().unwrap().is_some() && lens.len() >= 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(3));
    }
    let status = wait(&mut child, Duration::from_secs(5));
    assert_eq!(status.code(), Some(0));
    assert_eq!(lens, vec![(0, 1), (1, 2), (2, 3)]);

    // A compressed frame cut short: refused with file, byte and rule.
    let compressed = write_pcd(&frame(3), PcdData::BinaryCompressed, None);
    std::fs::write(
        dir.path().join("scan_3.pcd"),
        &compressed[..compressed.len() - 10],
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sepf-replay"))
        .arg(dir.path())
        .args(["--domain", &domain.name])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("scan_3.pcd: byte ")
            && stderr.contains("DATA binary_compressed: compressed size"),
        "{stderr}"
    );
}

//! Smoke test of `sepf-bench latency` with real processes: the real
//! `sepf-filter` and `sepf-dynamics` under the supervisor library, the
//! harness's publisher, the ping-pong baseline and one CPU hog, for two
//! seconds; and once more with `--record` (the real `sepf-recorder` in the
//! stack). Asserts that samples arrive and none are lost, and that the
//! recording is there; never a latency threshold (CI machines are too noisy
//! for that).

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The runs take turns: two stacks at once on a small CI machine would make
/// the zero-loss assertion a test of the machine.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn bench_exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_sepf-bench"))
}

/// The services next to `sepf-bench` (target/<profile>/), or the multi-call
/// `sepf`; a clear failure otherwise.
fn require_services(dir: &Path) {
    let direct = ["sepf-filter", "sepf-dynamics", "sepf-recorder"]
        .iter()
        .all(|b| dir.join(b).is_file());
    assert!(
        direct || dir.join("sepf").is_file(),
        "neither sepf-filter + sepf-dynamics nor the multi-call `sepf` is in {}: build them \
         with the same profile and target dir first (`cargo test --workspace` does, or \
         `cargo build --workspace`)",
        dir.display()
    );
}

/// Waits for `child`, at most 120 s.
fn wait(mut child: std::process::Child) -> ExitStatus {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("sepf-bench latency did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn a_short_run_delivers_every_cloud_and_writes_json_and_svg() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let exe = bench_exe();
    let dir = exe.parent().expect("target dir").to_path_buf();
    require_services(&dir);
    let work = std::env::temp_dir().join(format!("sepf-latency-smoke-{}", std::process::id()));
    std::fs::create_dir_all(&work).unwrap();
    let json = work.join("latency.json");
    let svg = work.join("latency.svg");
    let child = Command::new(&exe)
        .args([
            "latency",
            "--points",
            "10000",
            "--rate-hz",
            "20",
            "--duration-s",
            "2",
            "--warmup-s",
            "0.5",
            "--baseline-s",
            "1",
            "--load",
            "1",
        ])
        .arg("--json")
        .arg(&json)
        .arg("--plot")
        .arg(&svg)
        .spawn()
        .expect("start sepf-bench latency");
    let status = wait(child);
    assert!(status.success(), "sepf-bench latency failed: {status}");

    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).expect("the JSON report")).unwrap();
    let u = |v: &serde_json::Value| v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"));
    assert!(
        u(&report["samples"]) > 0,
        "no end-to-end samples: {report:#}"
    );
    assert_eq!(u(&report["lost"]), 0, "lost samples: {report:#}");
    let counts = &report["counts"];
    assert!(u(&counts["clouds_with_reference"]) > 0, "{counts:#}");
    assert_eq!(u(&counts["clouds_without_reference"]), 0, "{counts:#}");
    assert_eq!(u(&counts["references_lost_by_dynamics"]), 0, "{counts:#}");
    assert_eq!(
        u(&report["baseline"]["lost"]),
        0,
        "baseline: {:#}",
        report["baseline"]
    );
    for key in ["p50", "p90", "p99", "p999", "max"] {
        assert!(
            report["end_to_end_us"][key].is_number(),
            "end_to_end_us.{key}"
        );
        assert!(report["kernel_us"][key].is_number(), "kernel_us.{key}");
        assert!(
            report["baseline"]["one_way_us"][key].is_number(),
            "baseline.{key}"
        );
        for hop in ["sensor_to_filter", "filter_compute", "filter_to_dynamics"] {
            assert!(report["hops"][hop][key].is_number(), "hops.{hop}.{key}");
        }
    }
    let svg_text = std::fs::read_to_string(&svg).expect("the SVG plot");
    assert!(svg_text.contains("<svg"), "not an SVG");
    std::fs::remove_dir_all(&work).unwrap();
}

#[test]
fn a_run_with_the_recorder_records_every_topic_into_the_file() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let exe = bench_exe();
    let dir = exe.parent().expect("target dir").to_path_buf();
    require_services(&dir);
    let work = std::env::temp_dir().join(format!("sepf-latency-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let json = work.join("latency.json");
    let recording = work.join("flight.mcap");
    let keep = work.join("keep");
    let child = Command::new(&exe)
        .args([
            "latency",
            "--points",
            "2000",
            "--rate-hz",
            "20",
            "--duration-s",
            "1.5",
            "--warmup-s",
            "0.5",
            "--baseline-s",
            "0.5",
        ])
        .arg("--record")
        .arg(&recording)
        .arg("--keep")
        .arg(&keep)
        .arg("--json")
        .arg(&json)
        .spawn()
        .expect("start sepf-bench latency --record");
    let status = wait(child);
    assert!(
        status.success(),
        "sepf-bench latency --record failed: {status}"
    );

    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).expect("the JSON report")).unwrap();
    let u = |v: &serde_json::Value| v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"));
    assert!(u(&report["samples"]) > 0, "{report:#}");
    let rec = &report["recorder"];
    assert_eq!(
        rec["file"].as_str(),
        Some(recording.to_str().unwrap()),
        "{rec:#}"
    );
    assert_eq!(rec["finished"], true, "{rec:#}");
    let len = std::fs::metadata(&recording).expect("the recording").len();
    assert!(len > 0);
    assert_eq!(u(&rec["file_bytes"]), len, "{rec:#}");
    for topic in [
        "sensor/points",
        "filter/reference",
        "vehicle/state",
        "operator/command",
    ] {
        assert!(u(&rec["topics"][topic]["recorded"]) > 0, "{topic}: {rec:#}");
    }
    // The figures are the recorder's own stats file, kept with --keep.
    let stats: Vec<PathBuf> = std::fs::read_dir(keep.join("stats"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("recorder.") && n.ends_with(".json"))
        })
        .collect();
    assert_eq!(stats.len(), 1, "{stats:?}");
    let file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&stats[0]).unwrap()).unwrap();
    assert_eq!(
        file["topics"]["filter/reference"]["recorded"],
        rec["topics"]["filter/reference"]["recorded"]
    );
    std::fs::remove_dir_all(&work).unwrap();
}

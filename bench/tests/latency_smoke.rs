//! Smoke test of `sepf-bench latency` with real processes: the real
//! `sepf-filter` and `sepf-dynamics` under the supervisor library, the
//! harness's publisher, the ping-pong baseline and one CPU hog, for two
//! seconds. Asserts that samples arrive and none are lost; never a latency
//! threshold (CI machines are too noisy for that).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn bench_exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_sepf-bench"))
}

/// The services next to `sepf-bench` (target/<profile>/), or the multi-call
/// `sepf`; a clear failure otherwise.
fn require_services(dir: &Path) {
    let direct = ["sepf-filter", "sepf-dynamics"]
        .iter()
        .all(|b| dir.join(b).is_file());
    assert!(
        direct || dir.join("sepf").is_file(),
        "neither sepf-filter + sepf-dynamics nor the multi-call `sepf` is in {}: build them \
         with the same profile and target dir first (`cargo test --workspace` does, or \
         `cargo build -p sepf-filter -p sepf-dynamics`)",
        dir.display()
    );
}

#[test]
fn a_short_run_delivers_every_cloud_and_writes_json_and_svg() {
    let exe = bench_exe();
    let dir = exe.parent().expect("target dir").to_path_buf();
    require_services(&dir);
    let work = std::env::temp_dir().join(format!("sepf-latency-smoke-{}", std::process::id()));
    std::fs::create_dir_all(&work).unwrap();
    let json = work.join("latency.json");
    let svg = work.join("latency.svg");
    let mut child = Command::new(&exe)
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
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("sepf-bench latency did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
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

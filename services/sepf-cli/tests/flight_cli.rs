//! Flight recordings as a user makes and reads them: the demo stack with
//! the recorder run by the real supervisor (`sepf up`), read back by `sepf
//! flight info` and by an outside reader, Python's `mcap` library
//! (`examples/python/read_recording.py`), in the project-local venv
//! (`.venv/` at the repository root, as the Python publisher test makes it;
//! `mcap` is installed into it on first run). Without `python3` the test
//! fails and says so.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use sepf_node::testing::{poll, ServiceProcess, TestDomain};
use serde_json::Value;

const SEPF: &str = env!("CARGO_BIN_EXE_sepf");
/// The reader library's version the example is written against.
const MCAP_PY_VERSION: &str = "1.6.0";

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("repository root")
}

fn run_ok(cmd: &mut Command, what: &str) -> String {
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
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The venv's python with `mcap` installed (the venv made on first use).
fn venv_python() -> PathBuf {
    sepf_node::testing::python_venv(&repo_root(), &[("mcap", MCAP_PY_VERSION)])
}

/// `examples/python/read_recording.py FILE [--cloud-seq N]` as JSON.
fn python_read(file: &Path, cloud_seq: Option<u64>) -> Value {
    let script = repo_root().join("examples/python/read_recording.py");
    let mut cmd = Command::new(venv_python());
    cmd.arg(script).arg(file);
    if let Some(seq) = cloud_seq {
        cmd.args(["--cloud-seq", &seq.to_string()]);
    }
    serde_json::from_str(&run_ok(&mut cmd, "the Python reader")).expect("the reader's JSON")
}

fn flight_info(file: &Path) -> Value {
    let out = run_ok(
        Command::new(SEPF)
            .args(["flight", "info", "--json"])
            .arg(file),
        "sepf flight info",
    );
    serde_json::from_str(&out).unwrap()
}

/// The first cloud of the recording as the `mcap` crate reads it: seq and
/// points.
fn first_cloud(file: &Path) -> (u64, Vec<[f32; 3]>) {
    let bytes = std::fs::read(file).unwrap();
    let options = mcap::read::Options::IgnoreEndMagic.into();
    for message in mcap::MessageStream::new_with_options(&bytes, options).unwrap() {
        let Ok(message) = message else { break };
        if message.channel.topic == "sensor/points" {
            let seq = u64::from_le_bytes(message.data[0..8].try_into().unwrap());
            let n = u32::from_le_bytes(message.data[24..28].try_into().unwrap()) as usize;
            let f = |at: usize| f32::from_le_bytes(message.data[at..at + 4].try_into().unwrap());
            let points = (0..n)
                .map(|i| [0, 4, 8].map(|o| f(40 + 12 * i + o)))
                .collect();
            return (seq, points);
        }
    }
    panic!("no cloud in {}", file.display());
}

fn assert_python_cloud_is(python: &Value, seq: u64, points: &[[f32; 3]]) {
    let cloud = &python["cloud"];
    assert_eq!(cloud["seq"].as_u64(), Some(seq));
    assert_eq!(cloud["num_points"].as_u64(), Some(points.len() as u64));
    let decoded = cloud["points"].as_array().unwrap();
    assert_eq!(decoded.len(), points.len());
    for (i, (got, want)) in decoded.iter().zip(points).enumerate() {
        let got = [0, 1, 2].map(|k| got[k].as_f64().unwrap() as f32);
        assert_eq!(got, *want, "point {i}");
    }
}

#[test]
fn the_demo_stack_recorded_reads_back_in_sepf_and_in_python() {
    let domain = TestDomain::new("flight");
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("flight.mcap");
    let stack = std::fs::read_to_string(repo_root().join("deploy/stacks/demo-recorded.toml"))
        .unwrap()
        .replace("/tmp/sepf-demo-flight.mcap", output.to_str().unwrap());
    let stack_file = dir.path().join("demo-recorded.toml");
    std::fs::write(&stack_file, stack).unwrap();
    let report = dir.path().join("report");
    run_ok(
        Command::new(SEPF)
            .arg("up")
            .arg(&stack_file)
            .args([
                "--domain",
                &domain.name,
                "--quiet",
                "--duration",
                "4",
                "--report",
            ])
            .arg(&report),
        "sepf up demo-recorded",
    );

    // The recorder's own account (its stats file, written at its clean stop).
    let stats_file = std::fs::read_dir(report.join("stats"))
        .unwrap()
        .flatten()
        .find(|e| e.file_name().to_string_lossy().starts_with("recorder."))
        .expect("the recorder's stats file");
    let stats: Value =
        serde_json::from_str(&std::fs::read_to_string(stats_file.path()).unwrap()).unwrap();
    assert_eq!(stats["finished"], true, "{stats}");
    assert_eq!(stats["file"], output.to_str().unwrap());

    let info = flight_info(&output);
    let python = python_read(&output, None);
    assert_eq!(python["complete"], true);
    assert_eq!(info["complete"], true);
    for topic in [
        "sensor/points",
        "operator/command",
        "vehicle/state",
        "filter/reference",
        "stack/health",
    ] {
        let recorded = stats["topics"][topic]["recorded"].as_u64().unwrap();
        assert!(recorded > 0, "{topic}: nothing recorded: {stats}");
        assert_eq!(
            python["counts"][topic].as_u64(),
            Some(recorded),
            "{topic}: Python"
        );
        assert_eq!(
            info["topics"][topic]["count"].as_u64(),
            Some(recorded),
            "{topic}: info"
        );
    }
    assert_eq!(
        python["schemas"]["filter/reference"],
        "sepf.VelocityReference.v1"
    );
    assert_eq!(
        info["metadata"]["sepf.recording"]["filter.scenario"],
        "builtin:demo_room"
    );

    // A cloud decoded from its contract bytes in Python is the cloud the
    // sensor published, point for point: the simulated room seen from
    // inside, every point finite and within the sensor's 10 m range.
    let (seq, points) = first_cloud(&output);
    assert!(!points.is_empty());
    for p in &points {
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        assert!(r.is_finite() && r <= 10.0 + 1e-3, "{p:?}");
    }
    assert_python_cloud_is(&python_read(&output, Some(seq)), seq, &points);

    // Re-run: the recorded parameters give back every reference bit for
    // bit; a larger safety distance changes them.
    let replay = |extra: &[&str]| {
        let out = dir.path().join("replay.json");
        let status = Command::new(SEPF)
            .args(["flight", "replay"])
            .arg(&output)
            .args(extra)
            .arg("--json")
            .arg(&out)
            .output()
            .unwrap();
        let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap_or_default())
            .unwrap_or(Value::Null);
        (status, doc)
    };
    let (status, same) = replay(&[]);
    let sum = &same["summary"];
    assert!(
        status.status.success(),
        "{sum}\n{}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert!(sum["replayed"].as_u64().unwrap() > 10, "{sum}");
    assert_eq!(sum["differing"], 0, "{sum}");
    assert_eq!(sum["identical"], sum["replayed"]);
    let params = dir.path().join("wider.toml");
    std::fs::write(&params, "d_s = 1.5\n").unwrap();
    let (status, other) = replay(&["--params", params.to_str().unwrap()]);
    let sum = &other["summary"];
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert!(sum["differing"].as_u64().unwrap() > 0, "{sum}");
    assert!(
        sum["v_ref_diff_mps"]["max"].as_f64().unwrap() > 0.0,
        "{sum}"
    );
}

#[test]
fn a_sigkilled_recorder_file_reads_back_in_sepf_and_in_python() {
    let domain = TestDomain::new("flightk");
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("killed.mcap");
    let service = |args: &[&str]| {
        let mut all = vec!["__service"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--domain", &domain.name]);
        ServiceProcess::spawn(SEPF, &all, &[])
    };
    let mut recorder = service(&[
        "sepf-recorder",
        "--output",
        output.to_str().unwrap(),
        "--chunk-ms",
        "100",
    ]);
    recorder.wait_for_log("ready", Duration::from_secs(20));
    let header_len = std::fs::metadata(&output).unwrap().len();
    let _sensor = service(&[
        "sepf-sensor-sim",
        "--scenario",
        "builtin:demo_room",
        "--rate-hz",
        "30",
    ]);
    // Some chunks of clouds are in the file: kill the recorder mid-flight.
    poll(Duration::from_secs(30), || {
        (std::fs::metadata(&output).unwrap().len() > header_len + 100_000).then_some(())
    })
    .expect("chunks reach the file");
    recorder.signal(libc::SIGKILL);
    assert!(!recorder.wait(Duration::from_secs(10)).success());

    let info = flight_info(&output);
    assert_eq!(info["complete"], false, "{info}");
    let python = python_read(&output, None);
    assert_eq!(python["complete"], false);
    let clouds = python["counts"]["sensor/points"].as_u64().unwrap();
    assert!(clouds > 0, "{python}");
    assert_eq!(
        info["topics"]["sensor/points"]["count"].as_u64(),
        Some(clouds)
    );
    let (seq, points) = first_cloud(&output);
    assert_python_cloud_is(&python, seq, &points);
}

//! Flight recordings as a user makes and reads them: the demo stack with
//! the recorder run by the real supervisor (`sepf up`), read back by `sepf
//! flight info` and by an outside reader, Python's `mcap` library
//! (`examples/python/read_recording.py`), in the project-local venv
//! (`.venv/` at the repository root, as the Python publisher test makes it;
//! `mcap` is installed into it on first run). Without `python3` the test
//! fails and says so.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Duration;

use sepf_node::testing::{poll, ServiceProcess, TestDomain};
use serde_json::Value;

mod common;
use common::{repo_root, run_ok};

const SEPF: &str = env!("CARGO_BIN_EXE_sepf");
/// The reader library's version the example is written against.
const MCAP_PY_VERSION: &str = "1.6.0";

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
    common::contract_clouds(file)
        .into_iter()
        .next()
        .unwrap_or_else(|| panic!("no cloud in {}", file.display()))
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

/// The demo stack's recording, made once per test process by the real
/// supervisor (`sepf up deploy/stacks/demo-recorded.toml`, 4 s), in a
/// directory of the target's tmp (remade on each run).
struct Demo {
    dir: PathBuf,
    /// The MCAP file.
    output: PathBuf,
    /// `sepf up --report` directory.
    report: PathBuf,
}

fn demo() -> &'static Demo {
    static DEMO: OnceLock<Demo> = OnceLock::new();
    DEMO.get_or_init(|| {
        let domain = TestDomain::new("flight");
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("flight_cli-demo");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let output = dir.join("flight.mcap");
        let stack = std::fs::read_to_string(repo_root().join("deploy/stacks/demo-recorded.toml"))
            .unwrap()
            .replace("/tmp/sepf-demo-flight.mcap", output.to_str().unwrap());
        let stack_file = dir.join("demo-recorded.toml");
        std::fs::write(&stack_file, stack).unwrap();
        let report = dir.join("report");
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
        Demo {
            dir,
            output,
            report,
        }
    })
}

#[test]
fn the_demo_stack_recorded_reads_back_in_sepf_and_in_python() {
    let Demo {
        dir,
        output,
        report,
    } = demo();
    let dir = tempfile::tempdir_in(dir).unwrap();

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

    let info = flight_info(output);
    let python = python_read(output, None);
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
    let (seq, points) = first_cloud(output);
    assert!(!points.is_empty());
    for p in &points {
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        assert!(r.is_finite() && r <= 10.0 + 1e-3, "{p:?}");
    }
    assert_python_cloud_is(&python_read(output, Some(seq)), seq, &points);

    // Re-run: the recorded parameters give back every reference bit for
    // bit; a larger safety distance changes them.
    let replay = |extra: &[&str]| {
        let out = dir.path().join("replay.json");
        let status = Command::new(SEPF)
            .args(["flight", "replay"])
            .arg(output)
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

/// Runs `sepf ARGS`: (exit code, stdout, stderr).
fn sepf(args: &[&std::ffi::OsStr]) -> (Option<i32>, String, String) {
    let out = Command::new(SEPF).args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The `*.svg` files of `dir`, by name, with their text.
fn svgs(dir: &Path) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".svg"))
        .map(|n| {
            let text = std::fs::read_to_string(dir.join(&n)).unwrap();
            (n, text)
        })
        .collect();
    out.sort();
    out
}

/// An SVG as plotters writes it: one `<svg ...>` element, closed.
fn assert_svg(name: &str, text: &str) {
    let body = text.trim_start_matches(|c: char| c != '<');
    assert!(
        body.starts_with("<svg") || body.starts_with("<?xml"),
        "{name}: {}",
        &text[..text.len().min(200)]
    );
    assert!(text.contains("<svg"), "{name}");
    assert!(text.trim_end().ends_with("</svg>"), "{name}: not closed");
}

#[test]
fn flight_report_draws_the_demo_flight_into_an_index() {
    let demo = demo();
    let dir = tempfile::tempdir_in(&demo.dir).unwrap();
    let out = dir.path().join("report/nested");
    let (code, _, stderr) = sepf(&[
        "flight".as_ref(),
        "report".as_ref(),
        demo.output.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, Some(0), "{stderr}");
    let index = std::fs::read_to_string(out.join("index.html")).expect("index.html");
    let svgs = svgs(&out);
    let names: Vec<&str> = svgs.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "command.svg",
            "latency.svg",
            "path.svg",
            "speed.svg",
            "status.svg"
        ],
        "{stderr}"
    );
    // Every SVG is embedded, by a relative link, and said to be written.
    for (name, text) in &svgs {
        assert_svg(name, text);
        assert!(index.contains(&format!("<img src=\"{name}\"")), "{name}");
        assert!(stderr.contains(&format!("wrote {}", out.join(name).display())));
    }
    assert!(!index.contains("http://") && !index.contains("https://"));
    // The header is the file's `flight info`: its topics with their counts.
    let info = flight_info(&demo.output);
    for topic in ["sensor/points", "vehicle/state", "filter/reference"] {
        let count = info["topics"][topic]["count"].as_u64().unwrap();
        assert!(
            index.contains(&format!("<tr><td>{topic}</td><td>{count}</td>")),
            "{topic} {count}"
        );
    }
    let svg = |name: &str| &svgs.iter().find(|(n, _)| n == name).unwrap().1;
    // The path: the track and a few thousand cloud points at most, coloured
    // by height (the legend's swatches).
    let path = svg("path.svg");
    assert!(path.contains("path (vehicle/state position)"));
    assert!(path.contains("cloud point at z"));
    let dots = path.matches("<circle").count();
    assert!(dots > 200 && dots < 4_100, "{dots} circles");
    assert!(svg("speed.svg").contains("|velocity_body| (vehicle/state)"));
    assert!(svg("speed.svg").contains("nearest_distance_m (filter/reference)"));
    assert!(svg("command.svg").contains("v_in (the command as the filter used it)"));
    assert!(svg("command.svg").contains("v_ref = v_in − v_ca"));
    // The demo flies with a command: the status legend names ok, with its
    // share of the references.
    let status = svg("status.svg");
    assert!(status.contains("ok ("), "{status}");
    assert!(index.contains("statuses seen: "));
    assert!(svg("latency.svg").contains("end to end: reference received (recorder log_time)"));
    assert!(index.contains("cloud_stamp_taken_ns"));
}

#[test]
fn flight_report_names_a_missing_file_and_an_empty_recording() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.mcap");
    let out = dir.path().join("out");
    let (code, _, stderr) = sepf(&[
        "flight".as_ref(),
        "report".as_ref(),
        missing.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, Some(2));
    assert!(stderr.contains(missing.to_str().unwrap()), "{stderr}");
    assert!(!out.exists());

    let not_mcap = dir.path().join("text.mcap");
    std::fs::write(&not_mcap, "hello").unwrap();
    let (code, _, stderr) = sepf(&[
        "flight".as_ref(),
        "report".as_ref(),
        not_mcap.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, Some(2));
    assert!(stderr.contains("not an MCAP file"), "{stderr}");

    // A valid MCAP file without a message.
    let empty = dir.path().join("empty.mcap");
    let mut writer = mcap::Writer::new(std::fs::File::create(&empty).unwrap()).unwrap();
    writer.finish().unwrap();
    drop(writer);
    let (code, _, stderr) = sepf(&[
        "flight".as_ref(),
        "report".as_ref(),
        empty.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(code, Some(2));
    assert!(
        stderr.contains(empty.to_str().unwrap()) && stderr.contains("no messages"),
        "{stderr}"
    );
    assert!(stderr.contains("vehicle/state"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn flight_replay_with_another_rule_plots_and_reports_the_differences() {
    let demo = demo();
    let dir = tempfile::tempdir_in(&demo.dir).unwrap();
    let replay = |rule: &str, plot: Option<&Path>| {
        let json = dir.path().join(format!("{rule}.json"));
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "flight".as_ref(),
            "replay".as_ref(),
            demo.output.as_os_str(),
            "--aggregate".as_ref(),
            rule.as_ref(),
            "--json".as_ref(),
            json.as_os_str(),
        ];
        if let Some(p) = plot {
            args.extend(["--plot".as_ref(), p.as_os_str()]);
        }
        let (code, stdout, stderr) = sepf(&args);
        assert_eq!(code, Some(0), "{stdout}\n{stderr}");
        let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        (doc, stderr)
    };
    // The recorded rule (demo_room: axial) given again: the references of
    // the plain replay, whose own fidelity the test above checks.
    let (same, _) = replay("axial", None);
    assert_eq!(same["params"]["aggregate"], "axial");
    let plain = dir.path().join("plain.json");
    sepf(&[
        "flight".as_ref(),
        "replay".as_ref(),
        demo.output.as_os_str(),
        "--json".as_ref(),
        plain.as_os_str(),
    ]);
    let plain: Value = serde_json::from_str(&std::fs::read_to_string(&plain).unwrap()).unwrap();
    assert_eq!(same["steps"], plain["steps"]);
    assert_eq!(
        same["summary"]["v_ref_diff_mps"]["max"], 0.0,
        "{}",
        same["summary"]
    );

    // The sum of all vectors: in the room there are always several active
    // points, so the references move.
    let plot = dir.path().join("figures");
    let (doc, stderr) = replay("sum", Some(&plot));
    assert_eq!(doc["params"]["aggregate"], "sum");
    let sum = &doc["summary"];
    assert!(
        sum["differing"].as_u64().unwrap() > same["summary"]["differing"].as_u64().unwrap(),
        "{sum}"
    );
    let max = |key: &str| sum[key]["max"].as_f64().unwrap();
    assert!(max("v_ref_diff_mps") > 0.0, "{sum}");
    assert!(max("braking_diff_mps") > 0.0, "{sum}");
    assert!(max("speed_diff_mps") > 0.0, "{sum}");
    assert!(sum["nearest_diff_m"]["max"].is_number(), "{sum}");
    // The largest differences, with their times, largest first.
    let largest = sum["largest_v_ref_diffs"].as_array().unwrap();
    assert!(!largest.is_empty());
    assert_eq!(
        largest[0]["v_ref_diff_mps"].as_f64(),
        Some(max("v_ref_diff_mps"))
    );
    let span = sum["differing_span_s"].as_array().unwrap();
    assert!(span[0].as_f64().unwrap() <= largest[0]["t_s"].as_f64().unwrap());
    // Per step: speed, braking and nearest distance of both, and the
    // differences.
    let steps = doc["steps"].as_array().unwrap();
    let moved = steps
        .iter()
        .find(|s| s["identical"] == false && s["missing"].is_null())
        .expect("a differing step");
    assert!(
        moved["diff"]["v_ref_mps"].as_f64().unwrap() > 0.0,
        "{moved}"
    );
    for key in ["speed_mps", "braking_mps", "nearest_m"] {
        assert_eq!(
            moved[key].as_array().map(Vec::len),
            Some(2),
            "{key}: {moved}"
        );
        assert!(moved["diff"].get(key).is_some(), "{key}: {moved}");
    }

    // The figures: recorded against re-run, and the summary.
    let svgs = svgs(&plot);
    let names: Vec<&str> = svgs.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "replay-braking.svg",
            "replay-diff.svg",
            "replay-nearest.svg",
            "replay-speed.svg",
            "replay-v_ref.svg"
        ]
    );
    for (name, text) in &svgs {
        assert_svg(name, text);
        assert!(stderr.contains(&format!("wrote {}", plot.join(name).display())));
        if name != "replay-diff.svg" {
            // plotters writes a text element's content on its own line.
            let label = |l: &str| text.lines().any(|line| line.trim() == l);
            assert!(label("recorded") && label("re-run"), "{name}");
        }
    }
    let diff = &svgs.iter().find(|(n, _)| n == "replay-diff.svg").unwrap().1;
    assert!(diff.contains(&format!(
        "{} of {} steps differ",
        sum["differing"],
        steps.len()
    )));
    let text = std::fs::read_to_string(plot.join("summary.txt")).unwrap();
    assert!(
        text.contains(&format!("{} differ", sum["differing"])),
        "{text}"
    );
    assert!(text.contains("differing steps from t ="), "{text}");
}

#[test]
fn flight_replay_refuses_an_unknown_rule_naming_the_flag() {
    // Refused before the file is read.
    let (code, _, stderr) = sepf(&[
        "flight".as_ref(),
        "replay".as_ref(),
        "any.mcap".as_ref(),
        "--aggregate".as_ref(),
        "median".as_ref(),
    ]);
    assert_eq!(code, Some(2));
    assert!(stderr.contains("--aggregate"), "{stderr}");
    assert!(stderr.contains("median"), "{stderr}");
    assert!(stderr.contains("axial, extremal, sum, mean"), "{stderr}");
}

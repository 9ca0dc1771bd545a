//! The Foxglove side of a flight, checked with outside clients: the demo
//! recorded with one flag (`sepf up --record`) and read by Python's `mcap`
//! with `mcap-protobuf-support` (the schemas in the file, Google's protobuf
//! runtime: `examples/python/read_foxglove.py`), and the live view
//! (`sepf up --view`) watched by Foxglove's own WebSocket protocol client
//! `@foxglove/ws-protocol` on Node.js (`examples/foxglove/watch.mjs`),
//! next to a client that stops reading.

use std::collections::BTreeSet;
use std::process::Command;
use std::time::Duration;

use sepf_node::testing::{ServiceProcess, TestDomain};
use serde_json::Value;

mod common;
use common::{contract_clouds, repo_root, run_ok};

const SEPF: &str = env!("CARGO_BIN_EXE_sepf");

/// The stacks and the lockstep runs of this file one at a time: on two
/// cores, two stacks side by side starve each other's filter.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn json_of(text: &str, what: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{what}: not JSON ({e}): {text}"))
}

#[test]
fn the_demo_recorded_with_one_flag_shows_in_foxglove_schemas_and_replays_bit_for_bit() {
    let _serial = one_at_a_time();
    let domain = TestDomain::new("fxrec");
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("demo.mcap");
    let report = dir.path().join("report");
    run_ok(
        Command::new(SEPF)
            .args(["up", "--domain", &domain.name, "--quiet", "--duration", "4"])
            .arg("--record")
            .arg(&output)
            .arg("--report")
            .arg(&report),
        "sepf up --record (the embedded demo)",
    );
    let python = sepf_node::testing::python_venv(
        &repo_root(),
        &[
            ("mcap", "1.6.0"),
            ("mcap-protobuf-support", "0.6.0"),
            ("protobuf", "7.37.1"),
        ],
    );
    let read = json_of(
        &run_ok(
            Command::new(python)
                .arg(repo_root().join("examples/python/read_foxglove.py"))
                .arg(&output),
            "examples/python/read_foxglove.py",
        ),
        "the Python reader",
    );
    let channels = &read["channels"];
    let count = |topic: &str| channels[topic]["count"].as_u64().unwrap_or(0);

    // Every contract sample has its Foxglove messages beside it.
    assert!(count("sensor/points") > 10, "{channels}");
    assert_eq!(count("/sepf/cloud/0"), count("sensor/points"));
    assert_eq!(count("/tf"), count("vehicle/state"));
    assert_eq!(count("/sepf/vehicle"), count("vehicle/state"));
    assert_eq!(count("/sepf/velocities"), count("filter/reference"));
    assert_eq!(count("/sepf/reference"), count("filter/reference"));
    assert_eq!(count("/sepf/command"), count("operator/command"));
    // The surfaces are for the live view only.
    assert_eq!(count("/sepf/surfaces"), 0);
    for (topic, schema, encoding) in [
        ("/sepf/cloud/0", "foxglove.PointCloud", "protobuf"),
        ("/tf", "foxglove.FrameTransforms", "protobuf"),
        ("/sepf/velocities", "foxglove.SceneUpdate", "protobuf"),
        ("/sepf/log", "foxglove.Log", "protobuf"),
        ("/sepf/reference", "sepf.VelocityReference.json", "json"),
    ] {
        assert_eq!(channels[topic]["schema"], schema, "{topic}");
        assert_eq!(channels[topic]["message_encoding"], encoding, "{topic}");
    }

    // The first PointCloud, decoded by the protobuf runtime from the
    // schema in the file, holds the contract cloud's points, exactly.
    let cloud = &read["cloud"];
    assert_eq!(cloud["frame_id"], "base_link");
    assert_eq!(cloud["point_stride"], 12);
    let seq = cloud["contract_seq"]
        .as_u64()
        .expect("a contract cloud at its log time");
    let clouds = contract_clouds(&output);
    let (_, want) = clouds.iter().find(|(s, _)| *s == seq).unwrap();
    let got: Vec<[f32; 3]> = cloud["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| [0, 1, 2].map(|k| p[k].as_f64().unwrap() as f32))
        .collect();
    assert!(!got.is_empty());
    assert_eq!(&got, want);

    // The pose: world -> base_link at the demo's start (the room's centre
    // area, 1 m up or more), a unit quaternion.
    let tf = &read["tf"];
    assert_eq!(
        (tf["parent"].as_str(), tf["child"].as_str()),
        (Some("world"), Some("base_link"))
    );
    let q: f64 = (0..4)
        .map(|i| tf["rotation"][i].as_f64().unwrap().powi(2))
        .sum();
    assert!((q - 1.0).abs() < 1e-5, "{tf}");

    // Readable diagnostics and arrows.
    let reference = &read["reference"];
    assert!(reference["status"].is_string(), "{reference}");
    assert!(reference["points"]["used"].is_u64(), "{reference}");
    assert_eq!(read["velocities"]["frame_id"], "base_link");
    // Health as logs: each service's start, once each (not every beat).
    let logs = read["logs"].as_array().unwrap();
    let ready: BTreeSet<&str> = logs
        .iter()
        .filter(|l| l[2].as_str().is_some_and(|m| m.ends_with("is ready")))
        .map(|l| l[1].as_str().unwrap())
        .collect();
    for id in ["filter", "dynamics", "sensor", "operator"] {
        assert!(ready.contains(id), "{id} not logged ready: {logs:?}");
    }
    assert!(
        (logs.len() as u64) < count("stack/health") / 4,
        "a log line per change, not per heartbeat: {} lines for {} beats",
        logs.len(),
        count("stack/health")
    );

    // `--record` told the recorder what the filter runs with: the re-run
    // gives back every reference bit for bit.
    let replay = dir.path().join("replay.json");
    run_ok(
        Command::new(SEPF)
            .args(["flight", "replay"])
            .arg(&output)
            .arg("--json")
            .arg(&replay),
        "sepf flight replay",
    );
    let replay = json_of(&std::fs::read_to_string(&replay).unwrap(), "replay JSON");
    let sum = &replay["summary"];
    assert!(sum["replayed"].as_u64().unwrap() > 10, "{sum}");
    assert_eq!(sum["differing"], 0, "{sum}");

    // Seq gaps are counted on the contract channels only.
    let info = json_of(
        &run_ok(
            Command::new(SEPF)
                .args(["flight", "info", "--json"])
                .arg(&output),
            "sepf flight info",
        ),
        "flight info",
    );
    assert_eq!(
        info["topics"]["/sepf/reference"]["lost"]
            .as_u64()
            .unwrap_or(0),
        0,
        "{info}"
    );
}

/// The port the recorder's view listens on, from its log line
/// `view: ws://HOST:PORT`.
fn view_port(up: &ServiceProcess) -> u16 {
    up.wait_for_log("view: ws://", Duration::from_secs(60));
    let log = up.log();
    let line = log.lines().find(|l| l.contains("view: ws://")).unwrap();
    let rest = &line[line.find("view: ws://").unwrap() + "view: ws://".len()..];
    let port = rest
        .split(|c: char| c.is_whitespace() || c == ' ')
        .next()
        .and_then(|hp| hp.rsplit_once(':'))
        .map(|(_, p)| p.trim_end_matches(|c: char| !c.is_ascii_digit()))
        .unwrap();
    port.parse()
        .unwrap_or_else(|_| panic!("no port in {line:?}"))
}

#[test]
fn the_live_view_reaches_a_foxglove_client_and_a_stalled_one_costs_the_flight_nothing() {
    let _serial = one_at_a_time();
    let node_dir = sepf_node::testing::node_packages(
        &repo_root(),
        &[("@foxglove/ws-protocol", "0.8.0"), ("ws", "8.18.3")],
    );
    let script = node_dir.join("watch.mjs");
    std::fs::copy(repo_root().join("examples/foxglove/watch.mjs"), &script).unwrap();

    let domain = TestDomain::new("fxview");
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("report");
    let report_arg = report.display().to_string();
    // The demo with a denser lidar (360 x 32 rays, about 140 kB a cloud in
    // the closed room, 4 MB/s): a stalled client's socket buffers fill
    // within a few seconds, then the server's own queue for it overflows.
    let scenario =
        std::fs::read_to_string(repo_root().join("crates/scenarios/builtin/demo_room.toml"))
            .unwrap()
            .replace("h_rays = 180", "h_rays = 360")
            .replace("v_rays = 15", "v_rays = 32");
    let scenario_file = dir.path().join("dense_room.toml");
    std::fs::write(&scenario_file, scenario).unwrap();
    let stack = std::fs::read_to_string(repo_root().join("deploy/stacks/demo.toml"))
        .unwrap()
        .replace("builtin:demo_room", scenario_file.to_str().unwrap());
    let stack_file = dir.path().join("dense.toml");
    std::fs::write(&stack_file, stack).unwrap();
    let mut up = ServiceProcess::spawn(
        SEPF,
        &[
            "up",
            stack_file.to_str().unwrap(),
            "--domain",
            &domain.name,
            "--quiet",
            "--duration",
            "16",
            "--view",
            "127.0.0.1:0",
            "--report",
            &report_arg,
        ],
        &[],
    );
    let port = view_port(&up);
    // Let the stack start (the operator is last), then watch for 6 s with
    // a second client frozen from the start.
    up.wait_for_log("operator", Duration::from_secs(30));
    std::thread::sleep(Duration::from_secs(2));
    let watched = json_of(
        &run_ok(
            Command::new("node")
                .arg(&script)
                .arg(format!("ws://127.0.0.1:{port}"))
                .args(["--seconds", "8", "--stall-client"]),
            "examples/foxglove/watch.mjs",
        ),
        "the watch client",
    );
    let status = up.wait(Duration::from_secs(60));
    assert!(status.success(), "sepf up: {status}\n{}", up.log());

    let topics = &watched["topics"];
    let count = |t: &str| topics[t]["count"].as_u64().unwrap_or(0);
    assert_eq!(
        topics["/sepf/cloud/0"]["schema"], "foxglove.PointCloud",
        "{topics}"
    );
    assert_eq!(topics["/sepf/surfaces"]["schema"], "foxglove.SceneUpdate");
    // 8 s of the demo: 30 Hz clouds, the surfaces at most 10 Hz.
    assert!(count("/sepf/cloud/0") >= 30, "{topics}");
    assert!(count("/sepf/reference") >= 30, "{topics}");
    assert!(count("/tf") >= 30, "{topics}");
    assert!(count("/sepf/surfaces") >= 10, "{topics}");
    assert!(count("/sepf/surfaces") <= 81, "{topics}");
    assert!(
        watched["firstCloudPoints"].as_u64().unwrap() > 5_000,
        "{watched}"
    );
    // The stall did bite: the SDK's server says it dropped for that client.
    assert!(
        up.log().contains("outbox for client"),
        "the stalled client never filled its queue:\n{}",
        up.log()
    );
    assert!(watched["firstReference"]["status"].is_string(), "{watched}");

    // The frozen client cost the flight nothing: the filter lost no
    // queued input. (The recorder runs at SCHED_IDLE: on a busy machine it
    // may drop samples itself, counted; that is its design, not the view's.)
    let summary = json_of(
        &std::fs::read_to_string(report.join("summary.json")).unwrap(),
        "summary.json",
    );
    let stats_of = |service: &str| -> Value {
        let entries = std::fs::read_dir(report.join("stats")).unwrap();
        for e in entries
            .flatten()
            .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
        {
            let v = json_of(&std::fs::read_to_string(e.path()).unwrap(), "stats");
            if v["service"] == service || v["id"] == service {
                return v;
            }
        }
        panic!("no stats of {service}: {summary}");
    };
    let recorder = stats_of("sepf-recorder");
    assert_eq!(
        recorder["file"],
        Value::Null,
        "a view without --record writes no file"
    );
    // Clouds are latest-wins (a busy debug build may skip one); commands
    // and states are queued: none may be lost.
    let filter = stats_of("filter");
    for topic in ["operator/command", "vehicle/state"] {
        assert_eq!(
            filter["lost"][topic], 0,
            "the filter lost {topic}: {filter}"
        );
    }
}

#[test]
fn a_lockstep_run_is_recorded_like_a_flight_with_its_world() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let out = run_ok(
        Command::new(SEPF)
            .args([
                "scenario",
                "run",
                "builtin:head_on",
                "builtin:under_bridge",
                "--record",
            ])
            .arg(dir.path()),
        "sepf scenario run --record",
    );
    assert!(out.contains("2 of 2 passed"), "{out}");
    let python = sepf_node::testing::python_venv(
        &repo_root(),
        &[
            ("mcap", "1.6.0"),
            ("mcap-protobuf-support", "0.6.0"),
            ("protobuf", "7.37.1"),
        ],
    );
    for (stem, meshes) in [("head_on", 1), ("under_bridge", 2)] {
        let file = dir.path().join(format!("{stem}.mcap"));
        let read = json_of(
            &run_ok(
                Command::new(&python)
                    .arg(repo_root().join("examples/python/read_foxglove.py"))
                    .arg(&file),
                "examples/python/read_foxglove.py",
            ),
            "the Python reader",
        );
        let channels = &read["channels"];
        let count = |topic: &str| channels[topic]["count"].as_u64().unwrap_or(0);
        assert_eq!(count("/sepf/world"), 1, "{stem}: {channels}");
        let world = &read["world"];
        assert_eq!(world["frame_id"], "world");
        assert!(
            world["meshes"].as_u64().unwrap() >= meshes,
            "{stem}: {world}"
        );
        assert!(
            world["triangles"].as_u64().unwrap() >= 12,
            "{stem}: {world}"
        );
        assert!(count("sensor/points") > 10, "{stem}: {channels}");
        assert_eq!(count("/sepf/cloud/0"), count("sensor/points"), "{stem}");
        assert_eq!(
            count("/sepf/reference"),
            count("filter/reference"),
            "{stem}"
        );
        assert_eq!(count("/tf"), count("vehicle/state"), "{stem}");
        // The simulated clearance is in the states, as the dynamics
        // service reports it.
        let vehicle = &read["vehicle"];
        assert_eq!(vehicle["simulated"], true, "{stem}: {vehicle}");
        assert!(
            vehicle["clearance_m"].as_f64().unwrap() > 0.5,
            "{stem}: {vehicle}"
        );
        let (_, points) = contract_clouds(&file).into_iter().next().unwrap();
        let got: Vec<[f32; 3]> = read["cloud"]["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [0, 1, 2].map(|k| p[k].as_f64().unwrap() as f32))
            .collect();
        assert_eq!(got, points, "{stem}: the first cloud");
    }
}

#[test]
fn the_layout_names_only_channels_that_exist() {
    let text =
        std::fs::read_to_string(repo_root().join("deploy/foxglove/sepf-layout.json")).unwrap();
    let layout = json_of(&text, "deploy/foxglove/sepf-layout.json");
    let mut named = BTreeSet::new();
    fn walk(v: &Value, out: &mut BTreeSet<String>) {
        match v {
            Value::String(s) if s.starts_with('/') => {
                out.insert(s.split('.').next().unwrap().to_owned());
            }
            Value::Object(m) => m.iter().for_each(|(k, v)| {
                if k.starts_with('/') {
                    out.insert(k.clone());
                }
                walk(v, out)
            }),
            Value::Array(a) => a.iter().for_each(|v| walk(v, out)),
            _ => {}
        }
    }
    walk(&layout["configById"], &mut named);
    let known: BTreeSet<String> = sepf_foxglove::FoxgloveChannel::FIXED
        .iter()
        .map(|c| c.topic().into_owned())
        .chain((0..3).map(|s| format!("/sepf/cloud/{s}")))
        .collect();
    assert!(named.len() >= 8, "{named:?}");
    for topic in &named {
        assert!(
            known.contains(topic),
            "the layout names {topic}, which sepf does not publish"
        );
    }
}

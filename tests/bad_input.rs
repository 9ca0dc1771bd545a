//! Bad input across real processes: the real filter (`sepf __service
//! sepf-filter`) fed bad clouds by the fault fixture's raw iceoryx2
//! publisher, mismatched payload types refused by iceoryx2 inside a running
//! stack, and malformed stack, scenario and parameter files refused by the
//! real binaries with the file, the field and the rule named.

use sepf_system_tests as common;

use common::{fault_fixture, fault_fixture_bin, service, Domain, LiveUp};
use sepf_msgs::{
    monotonic_ns, HeartbeatState, OperatorCommand, ReferenceStatus, VehicleState,
    VelocityReference, COMMAND_FLAG_VALID, REFERENCE_FLAG_COMMAND_CLAMPED,
};
use sepf_node::NodeContext;
use serde_json::Value;
use std::io::Read;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

fn read_all(mut r: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut s = String::new();
        let _ = r.read_to_string(&mut s);
        s
    })
}

fn stop(child: &mut Child) -> Option<i32> {
    common::kill(child.id() as i32, libc::SIGTERM);
    let deadline = Instant::now() + Duration::from_secs(15);
    while Instant::now() < deadline {
        if let Some(st) = child.try_wait().unwrap() {
            return st.code();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    panic!("no exit within 15 s of SIGTERM");
}

/// Every kind of bad cloud, one after another between good ones, while
/// the pilot asks for 50 m/s: the filter keeps going (its last references
/// are `ok` again), refuses or repairs each, counts each kind in its stats
/// file and in the reference diagnostics, and clamps the command to v_max.
#[test]
fn bad_clouds_are_counted_and_the_filter_keeps_going() {
    let domain = Domain::new("badcloud");
    let stats_dir = tempfile::tempdir().unwrap();
    let mut filter = service("sepf-filter")
        .args([
            "--domain",
            &domain.name,
            "--id",
            "filter",
            "--max-points",
            "500",
        ])
        .env("SEPF_STATS_DIR", stats_dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let filter_log = read_all(filter.stderr.take().unwrap());

    let ctx = NodeContext::new(&domain.name, "peer").unwrap();
    let states = ctx.publisher::<VehicleState>().unwrap();
    let commands = ctx.publisher::<OperatorCommand>().unwrap();
    let refs = ctx.subscriber::<VelocityReference>().unwrap();
    let beats = ctx.subscriber::<sepf_msgs::Heartbeat>().unwrap();
    let feed = || {
        states
            .publish(VehicleState {
                stamp_taken_ns: monotonic_ns(),
                orientation: [0.0, 0.0, 0.0, 1.0],
                clearance_m: f32::NAN,
                reference_seq: sepf_msgs::NO_SEQ,
                ..Default::default()
            })
            .unwrap();
        commands
            .publish(OperatorCommand {
                stamp_taken_ns: monotonic_ns(),
                v_in: [50.0, 0.0, 0.0],
                flags: COMMAND_FLAG_VALID,
                ..Default::default()
            })
            .unwrap();
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut ready = false;
    while !ready && Instant::now() < deadline {
        feed();
        beats
            .for_each(|b| {
                ready |= b.msg.process_id_str() == Some("filter")
                    && b.msg.state() == Ok(HeartbeatState::Ready)
            })
            .unwrap();
        assert!(filter.try_wait().unwrap().is_none(), "filter exited early");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(ready, "filter ready");

    let mut fixture = fault_fixture(fault_fixture_bin!())
        .args(["--domain", &domain.name, "--id", "badpub"])
        .args(["bad-clouds", "--oversize", "800"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let fixture_out = read_all(fixture.stdout.take().unwrap());
    let fixture_err = read_all(fixture.stderr.take().unwrap());
    let mut got: Vec<VelocityReference> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut fixture_done_at = None;
    while Instant::now() < deadline {
        feed();
        refs.for_each(|r| got.push(r.msg)).unwrap();
        if fixture_done_at.is_none() {
            if let Some(st) = fixture.try_wait().unwrap() {
                assert!(st.success(), "fixture: {st}");
                fixture_done_at = Some(Instant::now());
            }
        }
        if fixture_done_at.is_some_and(|t| t.elapsed() > Duration::from_millis(300)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if fixture_done_at.is_none() {
        let _ = fixture.kill();
    }
    let _ = fixture.wait();
    let sent: Value = serde_json::from_str(fixture_out.join().unwrap().trim())
        .unwrap_or_else(|e| panic!("fixture output: {e}\n{}", fixture_err.join().unwrap()));
    let seqs = |kind: &str| -> Vec<u64> {
        sent[kind]
            .as_array()
            .unwrap_or_else(|| panic!("{kind} in {sent}"))
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect()
    };
    let of = |kind: &str| -> Vec<VelocityReference> {
        let s = seqs(kind);
        got.iter()
            .filter(|r| s.contains(&r.cloud_seq))
            .copied()
            .collect()
    };
    let first = |kind: &str| -> VelocityReference {
        *of(kind)
            .first()
            .unwrap_or_else(|| panic!("no reference for the {kind} cloud"))
    };
    let status = |r: &VelocityReference| r.status().unwrap();

    let r = first("nonfinite");
    assert_eq!(status(&r), ReferenceStatus::Ok, "{r:?}");
    assert_eq!((r.skipped_nonfinite, r.points_used), (8, 100), "{r:?}");
    let r = first("empty");
    assert_eq!(status(&r), ReferenceStatus::Ok, "{r:?}");
    assert_eq!(r.points_used, 0);
    let r = first("oversize");
    assert_eq!(status(&r), ReferenceStatus::Ok, "{r:?}");
    assert_eq!(r.points_truncated, 300, "{r:?}");
    assert_eq!(r.points_used + r.points_skipped, 500);
    assert_eq!(status(&first("stale")), ReferenceStatus::StaleCloud);
    assert_eq!(status(&first("future")), ReferenceStatus::Ok);
    assert_eq!(
        status(&first("unknown_frame")),
        ReferenceStatus::InvalidInput
    );
    // Keeps going: the good clouds at the end are stepped normally.
    let last_good = *seqs("good").last().unwrap();
    let r = got
        .iter()
        .rev()
        .find(|r| r.cloud_seq == last_good)
        .expect("a reference for the last cloud");
    assert_eq!(status(r), ReferenceStatus::Ok, "{r:?}");
    assert_eq!(r.points_used, 100);
    // The 50 m/s command arrives clamped to v_max.
    let v_max = sepf::Params::default().v_max;
    for r in got.iter().filter(|r| status(r) == ReferenceStatus::Ok) {
        let v_in = glam::Vec3::from_array(r.v_in).length();
        assert!((v_in - v_max).abs() < 1e-4, "{r:?}");
        assert!(r.flags & REFERENCE_FLAG_COMMAND_CLAMPED != 0);
        assert!(glam::Vec3::from_array(r.v_ref).length() <= v_max + 1e-4);
    }

    let code = stop(&mut filter);
    let log = filter_log.join().unwrap();
    assert_eq!(code, Some(0), "{log}");
    let stats_file = std::fs::read_dir(stats_dir.path())
        .unwrap()
        .flatten()
        .find(|e| e.path().extension().is_some_and(|x| x == "json"))
        .expect("stats file written");
    let stats: Value =
        serde_json::from_str(&std::fs::read_to_string(stats_file.path()).unwrap()).unwrap();
    let total: usize = sent
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_array().unwrap().len())
        .sum();
    assert_eq!(stats["received"]["sensor/points"], total as u64, "{stats}");
    assert_eq!(stats["lost"]["sensor/points"], 100, "seq jump: {stats}");
    assert!(stats["points_nonfinite"].as_u64().unwrap() >= 8, "{stats}");
    assert_eq!(stats["empty_clouds"], 1, "{stats}");
    assert_eq!(stats["clouds_truncated"], 1, "{stats}");
    assert_eq!(stats["points_truncated"], 300, "{stats}");
    assert_eq!(stats["stale_stamps"]["sensor/points"], 1, "{stats}");
    assert_eq!(stats["future_stamps"]["sensor/points"], 1, "{stats}");
    assert_eq!(stats["header_mismatch"], 1, "{stats}");
    assert_eq!(stats["unknown_frame"], 1, "{stats}");
    assert!(stats["statuses"]["invalid-input"].as_u64().unwrap() >= 1);
    assert!(log.contains("non-finite points skipped"), "{log}");
    assert!(log.contains("beyond --max-points 500"), "{log}");
    drop((states, commands, refs, beats, ctx));
    // Only iceoryx2's per-domain counter may remain after clean exits.
    let left: Vec<_> = domain
        .leftovers()
        .into_iter()
        .filter(|p| !sepf_node::is_global_mgmt_segment(p))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Publishers of `sensor/points` with a 16-byte point under the real type
/// name, or the real layout under another name, are refused by iceoryx2
/// (`IncompatibleTypes`); the stack's log says so plainly, the filter is
/// untouched.
#[test]
fn mismatched_payload_types_are_refused_and_logged() {
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::new("mismatch");
    let stack = dir.path().join("mismatch.toml");
    // The fixture is named by its path: `sepf` does not carry it.
    let text = r#"
name = "mismatch"
domain = "placeholder"
[[process]]
id = "filter"
bin = "sepf-filter"
critical = true
[[process]]
id = "badlayout"
bin = "sepf-fault-fixture"
args = ["wrong-layout"]
heartbeat = false
restart = { policy = "never" }
after = ["filter"]
[[process]]
id = "badname"
bin = "sepf-fault-fixture"
args = ["wrong-type-name"]
heartbeat = false
restart = { policy = "never" }
after = ["filter"]
"#
    .replace("sepf-fault-fixture", fault_fixture_bin!());
    std::fs::write(&stack, text).unwrap();
    let report = dir.path().join("report");
    let mut up = LiveUp::spawn(Some(&stack), &domain, &report, &["--duration", "4"]);
    let code = up.wait_exit(Duration::from_secs(60));
    let log = up.log();
    assert_eq!(code, 0, "{log}");
    for (id, what) in [
        ("badlayout", "16-byte points named sepf.Point.v1"),
        ("badname", "12-byte points named sepf.Point.v0"),
    ] {
        let line = log
            .lines()
            .find(|l| l.starts_with(&format!("[{id}] ")) && l.contains("refused"))
            .unwrap_or_else(|| panic!("{id} refusal logged:\n{log}"));
        assert!(line.contains("sensor/points"), "{line}");
        assert!(line.contains(what), "{line}");
        assert!(line.contains("IncompatibleTypes"), "{line}");
        assert!(
            log.contains(&format!("{id} exited: exit code 3 (failure)")),
            "{log}"
        );
    }
    assert!(!log.contains("ACCEPTED"), "{log}");
    assert_eq!(up.summary()["restarts"]["filter"], 0);
    assert!(!log.contains("filter exited"), "{log}");
    up.assert_no_survivor();
    drop(up);
    domain.assert_nothing_left();
}

/// One malformed file through a real binary: the error names the file, the
/// field and the rule.
struct Golden {
    what: &'static str,
    /// The command after `sepf`, `{}` replaced by the file's path.
    args: &'static [&'static str],
    file_name: &'static str,
    text: &'static str,
    field: &'static str,
    rule: &'static str,
}

const GOLDEN: &[Golden] = &[
    Golden {
        what: "stack: unknown field",
        args: &["validate", "{}"],
        file_name: "typo.toml",
        text: "name = \"x\"\ndomain = \"d\"\n[[process]]\nid = \"a\"\nbin = \"b\"\ncritcal = true\n",
        field: "line 6",
        rule: "unknown field `critcal`",
    },
    Golden {
        what: "stack: domain with a dot",
        args: &["validate", "{}"],
        file_name: "dot.toml",
        text: "name = \"x\"\ndomain = \"a.b\"\n[[process]]\nid = \"a\"\nbin = \"b\"\n",
        field: "domain",
        rule: "only ASCII letters",
    },
    Golden {
        what: "stack: cycle",
        args: &["validate", "{}"],
        file_name: "cycle.toml",
        text: "name = \"x\"\ndomain = \"d\"\n[[process]]\nid = \"a\"\nbin = \"b\"\nafter = [\"c\"]\n\
               [[process]]\nid = \"c\"\nbin = \"b\"\nafter = [\"a\"]\n",
        field: "process[0].after",
        rule: "cycle",
    },
    Golden {
        what: "stack: backoff order",
        args: &["up", "{}"],
        file_name: "backoff.toml",
        text: "name = \"x\"\ndomain = \"d\"\n[[process]]\nid = \"a\"\nbin = \"b\"\n\
               restart = { backoff_ms = [500, 100] }\n",
        field: "process[0].restart.backoff_ms",
        rule: "0 < first <= largest",
    },
    Golden {
        what: "stack: negative grace",
        args: &["up", "{}"],
        file_name: "grace.toml",
        text: "name = \"x\"\ndomain = \"d\"\n[[process]]\nid = \"a\"\nbin = \"b\"\n\
               health = { stop_grace_ms = -1 }\n",
        field: "process[0].health.stop_grace_ms",
        rule: "must be > 0",
    },
    Golden {
        what: "stack: empty file",
        args: &["validate", "{}"],
        file_name: "empty.toml",
        text: "",
        field: "name",
        rule: "required",
    },
    Golden {
        what: "scenario: negative duration",
        args: &["scenario", "run", "{}"],
        file_name: "dur.toml",
        text: "name = \"g\"\nduration_s = -2.0\n[vehicle]\nstart = [0.0, 0.0, 1.5]\n\
               [sensor]\nkind = \"lidar\"\n[[command]]\nfrom_s = 0.0\nv = [0.5, 0.0, 0.0]\n",
        field: "duration_s",
        rule: "must be finite, > 0 and <= 3600",
    },
    Golden {
        what: "scenario: unknown shape",
        args: &["scenario", "run", "{}"],
        file_name: "shape.toml",
        text: "name = \"g\"\nduration_s = 2.0\n[vehicle]\nstart = [0.0, 0.0, 1.5]\n\
               [sensor]\nkind = \"lidar\"\n[[obstacle]]\nshape = \"cone\"\ncenter = [6.0, 0.0, 1.5]\n",
        field: "obstacle[0]",
        rule: "cone",
    },
    Golden {
        what: "scenario: filter parameter rule",
        args: &["scenario", "run", "{}"],
        file_name: "filter_n.toml",
        text: "name = \"g\"\nduration_s = 2.0\n[vehicle]\nstart = [0.0, 0.0, 1.5]\n[filter]\nn = 1.0\n\
               [sensor]\nkind = \"lidar\"\n[[command]]\nfrom_s = 0.0\nv = [0.5, 0.0, 0.0]\n",
        field: "filter.n",
        rule: ">= 2",
    },
    Golden {
        what: "scenario: unknown field",
        args: &["scenario", "run", "{}"],
        file_name: "field.toml",
        text: "name = \"g\"\nduration_s = 2.0\nspeed = 3\n[vehicle]\nstart = [0.0, 0.0, 1.5]\n\
               [sensor]\nkind = \"lidar\"\n",
        field: "speed",
        rule: "unknown field",
    },
    Golden {
        what: "scenario through the filter: --scenario",
        args: &["__service", "sepf-filter", "--domain", "golden_x", "--scenario", "{}"],
        file_name: "filter_scn.toml",
        text: "name = \"g\"\nduration_s = 2.0\n[vehicle]\nstart = [0.0, 0.0, 1.5]\n[filter]\nv_max = 0.0\n\
               [sensor]\nkind = \"lidar\"\n[[command]]\nfrom_s = 0.0\nv = [0.5, 0.0, 0.0]\n",
        field: "v_max",
        rule: "> 0",
    },
    Golden {
        what: "params: r_s inside the vehicle",
        args: &["__service", "sepf-filter", "--domain", "golden_x", "--params", "{}"],
        file_name: "rs.toml",
        text: "r_s = 0.5\n",
        field: "r_s",
        rule: "must be > r_u + d_s + margin",
    },
    Golden {
        what: "params: unknown name",
        args: &["__service", "sepf-filter", "--domain", "golden_x", "--params", "{}"],
        file_name: "unknown.toml",
        text: "r_s = 10.0\nvmax = 3.0\n",
        field: "vmax",
        rule: "unknown",
    },
    Golden {
        what: "params: wrong type",
        args: &["__service", "sepf-filter", "--domain", "golden_x", "--params", "{}"],
        file_name: "type.toml",
        text: "aggregate = 3\n",
        field: "aggregate",
        rule: "invalid type",
    },
    Golden {
        what: "params: sepf eval --params",
        args: &["eval", "--params", "{}"],
        file_name: "eval.toml",
        text: "b_i = 6.0\n",
        field: "b_i",
        rule: "must be < b_o",
    },
];

/// Malformed stack, scenario and parameter files through the real
/// binaries (`sepf validate`, `sepf up`, `sepf scenario run`, the filter's
/// `--params` and `--scenario`, `sepf eval --params`): a usage error
/// (status 2) naming the file, the field and the rule.
#[test]
fn malformed_files_are_refused_naming_file_field_and_rule() {
    let dir = tempfile::tempdir().unwrap();
    // The scenario base the scenario cases start from is itself valid.
    let ok = dir.path().join("ok.toml");
    std::fs::copy(common::fixture("scenario_ok.toml"), &ok).unwrap();
    let out = common::sepf()
        .args(["scenario", "run"])
        .arg(&ok)
        .output()
        .unwrap();
    assert_ne!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut failures = Vec::new();
    for g in GOLDEN {
        // An empty expectation would make `contains` true of anything.
        assert!(
            !g.field.is_empty() && !g.rule.is_empty(),
            "{}: field and rule must be named",
            g.what
        );
        let path = dir.path().join(g.file_name);
        std::fs::write(&path, g.text).unwrap();
        let p = path.to_str().unwrap();
        let args: Vec<&str> = g
            .args
            .iter()
            .map(|a| if *a == "{}" { p } else { a })
            .collect();
        let mut cmd = common::sepf();
        cmd.args(&args).stdin(Stdio::null());
        let out = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        let ok = out.status.code() == Some(2)
            && err.contains(g.file_name)
            && err.contains(g.field)
            && err.contains(g.rule);
        if !ok {
            failures.push(format!(
                "{}: status {:?}, want file {:?} field {:?} rule {:?}, got:\n{err}",
                g.what,
                out.status.code(),
                g.file_name,
                g.field,
                g.rule
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// One identity rule for every service, checked before it starts: an id
/// with a '/' cannot name a stats file, so each service refuses it with
/// exit status 2 and a message naming the flag, the value and the rule,
/// and opens nothing in the domain (it never got as far as iceoryx2).
#[test]
fn every_service_refuses_an_id_with_a_slash_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("out.mcap");
    let recording = recording.to_str().unwrap();
    let cases: [(&str, &[&str]); 6] = [
        ("sepf-filter", &[]),
        ("sepf-dynamics", &["--scenario", "builtin:head_on"]),
        ("sepf-sensor-sim", &["--scenario", "builtin:head_on"]),
        ("sepf-operator", &["--scenario", "builtin:head_on"]),
        ("sepf-replay", &["/no/such/frames"]),
        ("sepf-recorder", &["--output", recording]),
    ];
    for (bin, extra) in cases {
        let domain = Domain::new("idslash");
        let out = service(bin)
            .args(extra)
            .args(["--domain", &domain.name, "--id", "a/b"])
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bin}: {stderr}");
        assert!(
            stderr.contains(r#"--id: "a/b": 1..=32 bytes, no NUL or '/'"#),
            "{bin} names the flag, the value and the rule: {stderr}"
        );
        assert!(
            !stderr.contains("started"),
            "{bin} refused before it started: {stderr}"
        );
        domain.assert_nothing_left();
    }
    assert!(
        !std::path::Path::new(recording).exists(),
        "the recorder refused before creating its output"
    );
}

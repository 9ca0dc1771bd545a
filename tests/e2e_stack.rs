//! End-to-end: the real `sepf` supervisor running the real services as
//! separate processes over iceoryx2 shared memory, each test under a fresh
//! random domain that it cleans up.
//!
//! The binary under test is `sepf_system_tests::sepf_bin` (built by Cargo
//! for these tests); it runs the services through its own multi-call entry.

use sepf_system_tests::{alive, leftovers, repo_root, sepf};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

/// A domain no other test (or stack) uses.
fn fresh_domain(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    format!("e2e_{tag}_{}_{nanos}", std::process::id())
}

/// Pids the supervisor reported as started ("started X (pid N)").
fn started_pids(stderr: &str) -> Vec<i32> {
    stderr
        .lines()
        .filter_map(|l| l.split("(pid ").nth(1))
        .filter_map(|r| r.trim_end_matches(')').parse().ok())
        .collect()
}

fn write_stack(dir: &Path, name: &str, scenario: &str, extra_filter_args: &[&str]) -> PathBuf {
    let filter_args: Vec<String> = ["--scenario", scenario]
        .iter()
        .map(|s| s.to_string())
        .chain(extra_filter_args.iter().map(|s| s.to_string()))
        .collect();
    let text = format!(
        r#"
name = "{name}"
domain = "placeholder"
[defaults]
health = {{ startup_timeout_ms = 10000, heartbeat_timeout_ms = 2000 }}
[[process]]
id = "dynamics"
bin = "sepf-dynamics"
args = ["--scenario", "{scenario}"]
critical = true
[[process]]
id = "sensor"
bin = "sepf-sensor-sim"
args = ["--scenario", "{scenario}"]
after = ["dynamics"]
[[process]]
id = "filter"
bin = "sepf-filter"
args = {filter_args:?}
critical = true
after = ["sensor"]
[[process]]
id = "operator"
bin = "sepf-operator"
args = ["--scenario", "{scenario}"]
after = ["filter"]
"#
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

struct Run {
    code: i32,
    stderr: String,
    stdout: String,
    summary: Value,
    trajectory: String,
}

fn up(stack: Option<&Path>, domain: &str, duration_s: f64, report: &Path) -> Run {
    let mut cmd = sepf();
    cmd.arg("up");
    if let Some(s) = stack {
        cmd.arg(s);
    }
    let out = cmd
        .args(["--domain", domain, "--quiet", "--duration"])
        .arg(duration_s.to_string())
        .arg("--report")
        .arg(report)
        .output()
        .expect("run sepf up");
    let summary = std::fs::read_to_string(report.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    Run {
        code: out.status.code().unwrap_or(-1),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        summary,
        trajectory: std::fs::read_to_string(report.join("trajectory.csv")).unwrap_or_default(),
    }
}

fn assert_clean_end(run: &Run, domain: &str) {
    assert_eq!(
        run.code, 0,
        "sepf up failed:\n{}\n{}",
        run.stdout, run.stderr
    );
    let pids = started_pids(&run.stderr);
    assert!(pids.len() >= 4, "four services started:\n{}", run.stderr);
    for pid in pids {
        assert!(!alive(pid), "pid {pid} outlived `sepf up`");
    }
    let left = leftovers(domain);
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

/// The demo, as the README's first command runs it (shortened), flies the
/// room in real time without touching anything and ends cleanly.
#[test]
fn demo_stack_flies_without_collision_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let domain = fresh_domain("demo");
    let run = up(None, &domain, 20.0, dir.path());
    assert_clean_end(&run, &domain);
    let s = &run.summary;
    assert_eq!(s["stack"], "demo");
    assert_eq!(s["collisions"], 0, "{s}");
    let min_clear = s["min_clearance_m"].as_f64().expect("clearance measured");
    assert!(min_clear > 0.0, "{s}");
    for id in ["dynamics", "sensor", "filter", "operator"] {
        assert_eq!(s["restarts"][id], 0, "{id} restarted: {s}");
    }
    let ok_refs = s["references"]["ok"].as_u64().unwrap_or(0);
    assert!(ok_refs > 100, "references flowed: {s}");
    assert!(
        s["latency_us"]["end_to_end"]["p50"].as_u64().is_some(),
        "{s}"
    );
    // The pilot flew forward: the trajectory moved towards the front wall.
    let xs: Vec<f64> = run
        .trajectory
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(1)?.parse().ok())
        .collect();
    assert!(xs.len() > 100, "trajectory recorded");
    let max_x = xs.iter().cloned().fold(f64::MIN, f64::max);
    assert!(max_x > 5.0, "flew towards the front wall (max x {max_x})");
    assert!(
        max_x < 14.0 - 0.5,
        "never reached the front wall face (max x {max_x})"
    );
}

/// The stack and the lockstep runner fly the same scenario to the same rest
/// position. Head-on at v_max: the vehicle stops where the inner SEPF meets
/// the wall, which depends on the geometry, not on timing; real-time jitter
/// (scheduling, 30 Hz cloud phase) moves that point by centimetres, so 0.25 m
/// is a tolerance that still catches any behavioural difference (a wrong
/// frame, a missed brake, a different rule end metres apart).
#[test]
fn stack_and_lockstep_agree_on_head_on() {
    let dir = tempfile::tempdir().unwrap();
    let stack = write_stack(dir.path(), "headon", "builtin:head_on", &[]);
    let domain = fresh_domain("headon");
    let scenario = sepf_sim::resolve::load_scenario_arg("builtin:head_on").unwrap();
    let lockstep = sepf_sim::run_scenario(&scenario, &sepf_sim::RunOptions::default());
    let run = up(
        Some(&stack),
        &domain,
        scenario.duration_s,
        &dir.path().join("report"),
    );
    assert_clean_end(&run, &domain);
    assert_eq!(run.summary["collisions"], 0);
    let pos: Vec<f64> = run.summary["final_position"]
        .as_array()
        .expect("final position")
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let want = lockstep.final_position;
    let d = ((pos[0] - want[0] as f64).powi(2)
        + (pos[1] - want[1] as f64).powi(2)
        + (pos[2] - want[2] as f64).powi(2))
    .sqrt();
    assert!(
        d < 0.25,
        "stack {pos:?} vs lockstep {want:?}: {d:.3} m apart"
    );
}

#[test]
fn malformed_stack_file_is_refused_with_the_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"x\"\ndomain = \"d\"\n[[process]]\nid = \"a\"\nbin = \"sepf-filter\"\nafter = [\"ghost\"]\n",
    )
    .unwrap();
    for sub in ["up", "validate"] {
        let out = sepf().arg(sub).arg(&bad).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{sub}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("bad.toml")
                && err.contains("process[0].after[0]")
                && err.contains("ghost"),
            "{sub}: {err}"
        );
    }
    let out = sepf()
        .args(["validate"])
        .arg(repo_root().join("deploy/stacks/demo.toml"))
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// SIGKILL the supervisor itself: no child survives a second, and the next
/// stack in the domain finds the shared memory cleaned up.
#[test]
fn sigkilled_supervisor_takes_its_children_along() {
    let domain = fresh_domain("kill");
    let mut child = sepf()
        .args(["up", "--domain", &domain, "--quiet", "--duration", "60"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut pids = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut ready = 0;
    while ready < 4 && Instant::now() < deadline {
        if let Ok(line) = rx.recv_timeout(Duration::from_millis(200)) {
            pids.extend(started_pids(&line));
            if line.contains(" ready after ") {
                ready += 1;
            }
        }
    }
    assert_eq!(ready, 4, "the demo came up");
    // Without the pids the survivor check below would pass having watched
    // nothing: the four services were seen starting, and are alive now.
    assert_eq!(pids.len(), 4, "one `started` line per service: {pids:?}");
    assert!(pids.iter().all(|p| alive(*p)), "all running: {pids:?}");
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    let _ = child.wait();
    let t = Instant::now();
    while pids.iter().any(|p| alive(*p)) && t.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let survivors: Vec<i32> = pids.iter().copied().filter(|p| alive(*p)).collect();
    assert!(
        survivors.is_empty(),
        "children outlived the SIGKILLed supervisor by 1 s: {survivors:?}"
    );
    // Their shared memory is gone once anyone opens the domain again.
    let ctx = sepf_node::NodeContext::new(&domain, "inspector").unwrap();
    let _ = ctx.cleanup_dead_nodes();
    drop(ctx);
    sepf_node::remove_domain_leftovers(&domain).unwrap();
    assert!(leftovers(&domain).is_empty());
}

/// Every service `sepf` says it carries is really dispatched by it.
#[test]
fn every_carried_service_runs_from_the_multi_call_entry() {
    let out = sepf().args(["__service", "sepf-nope"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let listed = String::from_utf8_lossy(&out.stderr).to_string();
    let names: Vec<&str> = listed
        .split("have: ")
        .nth(1)
        .expect("the error lists the carried services")
        .trim()
        .trim_end_matches(')')
        .split(", ")
        .collect();
    for required in [
        "sepf-filter",
        "sepf-dynamics",
        "sepf-sensor-sim",
        "sepf-operator",
        "sepf-replay",
    ] {
        assert!(
            names.contains(&required),
            "{required} not carried: {listed}"
        );
    }
    // The fault fixture is a test-only binary, never part of `sepf`.
    assert!(!names.contains(&"sepf-fault-fixture"), "{listed}");
    for name in names {
        let out = sepf().args(["__service", name, "--help"]).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            out.status.code(),
            Some(0),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(text.contains(name), "{name} --help printed {text:?}");
    }
}

/// Several sensors, one process each: `deploy/stacks/camera-pair.toml` runs
/// a front and a rear camera as two `sepf-sensor-sim --sensor ID`
/// processes. The pilot flies backwards: only the rear camera's clouds make
/// that space covered (with the front camera alone, `block` keeps the
/// vehicle from backing at all), and only they show the wall behind, where
/// it stops. The filter's stats list both sensors, declared, with clouds
/// from each.
#[test]
fn the_camera_pair_stack_flies_backwards_on_its_rear_camera() {
    let dir = tempfile::tempdir().unwrap();
    let domain = fresh_domain("campair");
    let stack = repo_root().join("deploy/stacks/camera-pair.toml");
    let run = up(Some(&stack), &domain, 14.0, dir.path());
    assert_clean_end(&run, &domain);
    let s = &run.summary;
    assert_eq!(s["collisions"], 0, "{s}");
    let x = s["final_position"][0].as_f64().expect("final position");
    assert!(
        x < -4.0,
        "backed more than 4 m towards the wall: x {x} ({s})"
    );
    assert!(
        x > -8.0 + 0.3,
        "stopped before the wall face at x = -8: x {x}"
    );
    let stats_dir = dir.path().join("stats");
    let filter: Value = std::fs::read_dir(&stats_dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("filter."))
        })
        .map(|p| serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap())
        .next()
        .expect("the filter's stats file");
    let per = filter["sensors"]["per_sensor"]
        .as_array()
        .unwrap_or_else(|| panic!("per-sensor stats: {filter}"));
    let ids: Vec<u64> = per.iter().filter_map(|p| p["id"].as_u64()).collect();
    assert_eq!(ids, [0, 1], "{per:?}");
    for p in per {
        assert_eq!(p["declared"], true, "{p}");
        assert!(p["received"].as_u64().unwrap_or(0) > 0, "{p}");
    }
}

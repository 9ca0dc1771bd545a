//! Faults across real processes: the `sepf` supervisor running the fault
//! fixture (`sepf-fault-fixture`, a test-only binary) and the real services, each
//! test under a fresh random domain that it checks is left empty.
//!
//! (The SIGKILLed supervisor is covered by `tests/e2e_stack.rs`.)
//!
//! The soak (`soak_ten_sigkills_of_each_service`, ignored here) is run by
//! `tests/soak/run.sh`; the CI version kills each service once.

use sepf_system_tests as common;

use common::{demo_stack, fault_fixture_bin, kill, quantile, Domain, LiveUp};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A stack process running the fault fixture (named by its path: `sepf`
/// does not carry it).
fn fixture_process(id: &str, args: &str, extra: &str) -> String {
    let bin = fault_fixture_bin!();
    format!("[[process]]\nid = \"{id}\"\nbin = \"{bin}\"\nargs = [{args}]\n{extra}\n")
}

/// A main loop that stops beating is seen by its heartbeat and restarted;
/// one that never gets ready is killed at its startup timeout and
/// restarted; a non-zero exit code is a failure that is restarted; a clean
/// exit 0 is not (on-failure).
#[test]
fn hung_loops_and_failed_exits_are_detected_and_restarted() {
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::new("hang");
    let mut text = String::from(
        "name = \"faults\"\ndomain = \"placeholder\"\n[defaults]\n\
         restart = { policy = \"on-failure\", max = 2, window_s = 60, backoff_ms = [50, 100] }\n\
         health = { startup_timeout_ms = 5000, heartbeat_timeout_ms = 400, stop_grace_ms = 1000 }\n",
    );
    text += &fixture_process("hang", "\"hang-after-ready\", \"6\"", "");
    text += &fixture_process("exit7", "\"exit-code\", \"7\", \"--after\", \"4\"", "");
    text += &fixture_process("exit0", "\"exit-code\", \"0\", \"--after\", \"2\"", "");
    text += &fixture_process(
        "nostart",
        "\"hang-before-ready\"",
        "health = { startup_timeout_ms = 600 }\nrestart = { max = 1 }",
    );
    let stack = write(dir.path(), "faults.toml", &text);
    let report = dir.path().join("report");
    let mut up = LiveUp::spawn(Some(&stack), &domain, &report, &["--duration", "8"]);
    let code = up.wait_exit(Duration::from_secs(60));
    let log = up.log();
    let s = up.summary();
    assert_eq!(code, 0, "non-critical faults do not stop the stack:\n{log}");
    assert!(
        log.contains("hang missed its heartbeat"),
        "hang detected by heartbeat:\n{log}"
    );
    assert!(log.contains("main loop hangs now"), "{log}");
    assert_eq!(s["restarts"]["hang"], 2, "{s}");
    assert!(log.contains("hang gave up"), "limit reached:\n{log}");
    let hang_rtr = s["restart_to_ready_s"]["hang"].as_array().unwrap();
    assert_eq!(hang_rtr.len(), 2, "{s}");
    assert!(log.contains("exit7 exited: exit code 7 (failure)"), "{log}");
    assert_eq!(s["restarts"]["exit7"], 2, "{s}");
    assert!(log.contains("exit0 exited: exit code 0\n"), "{log}");
    assert_eq!(s["restarts"]["exit0"], 0, "{s}");
    assert!(
        log.contains("nostart did not become ready in time: killed"),
        "{log}"
    );
    assert_eq!(s["restarts"]["nostart"], 1, "{s}");
    up.assert_no_survivor();
    drop(up);
    domain.assert_nothing_left();
}

/// A process that ignores SIGTERM is SIGKILLed after its grace time when
/// the stack stops; the stop is still clean and says so.
#[test]
fn a_process_ignoring_sigterm_is_killed_after_the_grace_time() {
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::new("term");
    let mut text = String::from("name = \"term\"\ndomain = \"placeholder\"\n");
    text += &fixture_process(
        "stubborn",
        "\"ignore-sigterm\"",
        "health = { stop_grace_ms = 700 }",
    );
    text += &fixture_process("polite", "\"beat\"", "");
    let stack = write(dir.path(), "term.toml", &text);
    let report = dir.path().join("report");
    let mut up = LiveUp::spawn(Some(&stack), &domain, &report, &[]);
    assert!(
        up.wait_ready(&["stubborn", "polite"], Duration::from_secs(20)),
        "{}",
        up.log()
    );
    let stubborn = up.pid_of("stubborn").unwrap();
    // Before the stop: SIGTERM alone does nothing to it.
    kill(stubborn, libc::SIGTERM);
    std::thread::sleep(Duration::from_millis(300));
    assert!(common::alive(stubborn), "it ignores SIGTERM");
    let code = up.stop();
    let log = up.log();
    let s = up.summary();
    assert_eq!(code, 0, "{log}");
    assert!(
        log.contains("stubborn stopped (SIGKILL after the grace time)"),
        "{log}"
    );
    assert!(log.contains("polite stopped\n"), "{log}");
    assert_eq!(s["killed_at_stop"], serde_json::json!(["stubborn"]), "{s}");
    up.assert_no_survivor();
    drop(up);
    domain.assert_nothing_left();
}

/// A critical program that cannot be executed (here: not executable) stops
/// `sepf up` at its first start: exit 1, the exec error in the log and in
/// `summary.json`, no retries, nothing left.
#[test]
fn a_critical_program_that_cannot_exec_stops_the_stack_with_the_reason() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::new("noexec");
    let program = write(dir.path(), "plain.sh", "#!/bin/sh\nexec sleep 30\n");
    std::fs::set_permissions(&program, std::fs::Permissions::from_mode(0o644)).unwrap();
    let mut text = String::from("name = \"noexec\"\ndomain = \"placeholder\"\n");
    text += &fixture_process("bystander", "\"beat\"", "");
    text += "[[process]]\nid = \"broken\"\nbin = \"./plain.sh\"\nheartbeat = false\n\
             critical = true\nrestart = { policy = \"always\", max = 5, window_s = 60, backoff_ms = [50, 100] }\n";
    let stack = write(dir.path(), "noexec.toml", &text);
    let report = dir.path().join("report");
    let mut up = LiveUp::spawn(Some(&stack), &domain, &report, &["--duration", "60"]);
    let code = up.wait_exit(Duration::from_secs(60));
    let log = up.log();
    let s = up.summary();
    assert_eq!(code, 1, "{log}");
    let want = format!(
        "critical process `broken` cannot start: exec {}: Permission denied (os error 13)",
        // The stack's directory is taken canonical (TMPDIR may be a link).
        program.canonicalize().unwrap().display()
    );
    assert_eq!(s["stop_reason"], want.as_str(), "{s}");
    assert!(
        log.contains(&format!("the stack stopped because {want}")),
        "{log}"
    );
    assert_eq!(s["clean"], false, "{s}");
    assert_eq!(s["restarts"]["broken"], 0, "{s}");
    assert_eq!(log.matches("cannot start `broken`").count(), 1, "{log}");
    up.assert_no_survivor();
    drop(up);
    domain.assert_nothing_left();
}

/// A critical process over its restart limit stops the whole stack: exit
/// status 1, the reason in the log and in `summary.json`, nothing left.
#[test]
fn a_critical_process_over_its_restart_limit_stops_the_stack() {
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::new("crit");
    let mut text = String::from("name = \"crit\"\ndomain = \"placeholder\"\n");
    text += &fixture_process("bystander", "\"beat\"", "");
    text += &fixture_process(
        "crasher",
        "\"crash-after\", \"3\"",
        "critical = true\nrestart = { max = 2, window_s = 60, backoff_ms = [50, 100] }",
    );
    let stack = write(dir.path(), "crit.toml", &text);
    let report = dir.path().join("report");
    let mut up = LiveUp::spawn(Some(&stack), &domain, &report, &["--duration", "60"]);
    let code = up.wait_exit(Duration::from_secs(60));
    let log = up.log();
    let s = up.summary();
    assert_eq!(code, 1, "{log}");
    assert!(
        log.contains("crasher gave up (critical: stopping the stack)"),
        "{log}"
    );
    assert!(
        log.contains(
            "the stack stopped because critical process `crasher` exceeded its restart limit"
        ),
        "{log}"
    );
    assert_eq!(s["clean"], false, "{s}");
    assert_eq!(
        s["stop_reason"],
        "critical process `crasher` exceeded its restart limit"
    );
    assert_eq!(s["restarts"]["crasher"], 2, "{s}");
    assert_eq!(
        log.matches("crasher exited: exit code 1 (failure)").count(),
        3
    );
    up.assert_no_survivor();
    drop(up);
    domain.assert_nothing_left();
}

/// What a run of kills measured.
#[derive(Debug)]
struct KillFigures {
    kills: usize,
    restarts: Value,
    restart_to_ready_s: Vec<f64>,
    collisions: u64,
    min_clearance_m: f64,
    leftovers: usize,
    summary: Value,
}

const SERVICES: [&str; 4] = ["filter", "dynamics", "sensor", "operator"];

/// Runs the demo stack, SIGKILLs each service `rounds` times in flight
/// (round robin, each restart ready before the next kill, 0.7 s of flight
/// in between), then stops it with SIGTERM.
fn kill_services_in_flight(tag: &str, rounds: usize, restart_max: u32) -> KillFigures {
    let dir = tempfile::tempdir().unwrap();
    let domain = Domain::new(tag);
    let restart = format!(
        "restart = {{ policy = \"on-failure\", max = {restart_max}, window_s = 60, backoff_ms = [100, 5000] }}"
    );
    let stack = demo_stack(
        dir.path(),
        &[(
            "restart = { policy = \"on-failure\", max = 5, window_s = 60, backoff_ms = [100, 5000] }",
            &restart,
        )],
    );
    let report = dir.path().join("report");
    let mut up = LiveUp::spawn(Some(&stack), &domain, &report, &["--duration", "900"]);
    assert!(
        up.wait_ready(&SERVICES, Duration::from_secs(60)),
        "the demo came up:\n{}",
        up.log()
    );
    std::thread::sleep(Duration::from_secs(2));
    let mut kills = 0;
    for round in 0..rounds {
        for id in SERVICES {
            let pid = up.pid_of(id).unwrap();
            kill(pid, libc::SIGKILL);
            kills += 1;
            let t = Instant::now();
            let back = up.wait_ready(&[id], Duration::from_secs(60));
            assert!(
                back,
                "round {round}: {id} (pid {pid}) did not come back ({:?}):\n{}",
                t.elapsed(),
                up.log()
            );
            assert_ne!(up.pid_of(id), Some(pid), "a new {id} process");
            std::thread::sleep(Duration::from_millis(700));
        }
    }
    std::thread::sleep(Duration::from_secs(1));
    let code = up.stop();
    let log = up.log();
    assert_eq!(code, 0, "the stack survived every kill:\n{log}");
    up.assert_no_survivor();
    let s = up.summary();
    assert!(s.is_object(), "summary written:\n{log}");
    let mut rtr = Vec::new();
    for id in SERVICES {
        assert_eq!(s["restarts"][id], rounds as u64, "{id}: {s}");
        let v = s["restart_to_ready_s"][id]
            .as_array()
            .unwrap_or_else(|| panic!("restart_to_ready_s.{id}: {s}"));
        assert_eq!(v.len(), rounds, "{id}: {s}");
        rtr.extend(v.iter().map(|x| x.as_f64().unwrap()));
        assert_eq!(
            log.matches(&format!("{id} exited: killed by signal 9 (failure)"))
                .count(),
            rounds,
            "{log}"
        );
    }
    drop(up);
    let leftovers = domain.leftovers().len();
    KillFigures {
        kills,
        restarts: s["restarts"].clone(),
        restart_to_ready_s: rtr,
        collisions: s["collisions"].as_u64().unwrap_or(u64::MAX),
        min_clearance_m: s["min_clearance_m"].as_f64().unwrap_or(f64::NAN),
        leftovers,
        summary: s,
    }
}

fn print_figures(what: &str, f: &KillFigures) {
    eprintln!(
        "{what}: kills {} restarts {} restart-to-ready p50 {:.3} s max {:.3} s, collisions {}, \
         min clearance {:.3} m, leftovers {}, lost {}, references {}",
        f.kills,
        f.restarts,
        quantile(&f.restart_to_ready_s, 0.5),
        quantile(&f.restart_to_ready_s, 1.0),
        f.collisions,
        f.min_clearance_m,
        f.leftovers,
        f.summary["lost"],
        f.summary["references"],
    );
}

/// Each real service SIGKILLed once in flight: the supervisor restarts it,
/// the others fail safe meanwhile (no collision), restart-to-ready is
/// reported, and nothing is left in shared memory.
#[test]
fn each_service_sigkilled_in_flight_is_restarted_without_collision() {
    let f = kill_services_in_flight("kill1", 1, 5);
    print_figures("one kill per service", &f);
    assert_eq!(f.collisions, 0, "{}", f.summary);
    assert!(f.min_clearance_m > 0.0, "{}", f.summary);
    assert!(f.restart_to_ready_s.iter().all(|t| *t > 0.0));
    assert_eq!(f.leftovers, 0);
}

/// The soak: ten SIGKILLs of each service during one demo run. Run with
/// `tests/soak/run.sh` (writes the figures to `$SEPF_SOAK_OUT` if set).
#[test]
#[ignore = "soak: several minutes; run tests/soak/run.sh"]
fn soak_ten_sigkills_of_each_service() {
    let f = kill_services_in_flight("soak", 10, 50);
    print_figures("soak", &f);
    if let Some(out) = std::env::var_os("SEPF_SOAK_OUT") {
        let doc = serde_json::json!({
            "kills": f.kills,
            "restarts": f.restarts,
            "restart_to_ready_s": {
                "p50": quantile(&f.restart_to_ready_s, 0.5),
                "p90": quantile(&f.restart_to_ready_s, 0.9),
                "max": quantile(&f.restart_to_ready_s, 1.0),
                "all": f.restart_to_ready_s,
            },
            "collisions": f.collisions,
            "min_clearance_m": f.min_clearance_m,
            "leftovers": f.leftovers,
            "summary": f.summary,
        });
        std::fs::write(out, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    }
    assert_eq!(f.collisions, 0, "{}", f.summary);
    assert!(f.min_clearance_m > 0.0);
    assert_eq!(f.leftovers, 0);
}

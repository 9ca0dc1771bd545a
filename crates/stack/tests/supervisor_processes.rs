//! The supervisor on real processes (shell scripts, no heartbeats): restart
//! policies and limits, clean stop with grace and SIGKILL, log prefixes, no
//! process left behind.

mod common;

use common::{opts, Sink};
use sepf_stack::{parse_stack, run, Event, NoHeartbeats, StopReason};
use std::path::Path;
use std::time::Duration;

fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks for existence.
    unsafe { libc::kill(pid as libc::pid_t, 0) == 0 }
}

fn stack(body: &str) -> sepf_stack::Stack {
    let text = format!("name = \"t\"\ndomain = \"t_sup\"\n{body}");
    parse_stack(&text, "test.toml", Path::new("/tmp")).unwrap()
}

#[test]
fn failing_critical_process_is_restarted_then_stops_the_stack() {
    let s = stack(
        r#"
[[process]]
id = "crasher"
bin = "sh"
args = ["-c", "echo starting; exit 3"]
critical = true
heartbeat = false
restart = { policy = "on-failure", max = 3, window_s = 60, backoff_ms = [10, 40] }
"#,
    );
    let (report, events, log) = run_recording(&s, 20_000);
    assert_eq!(report.reason, StopReason::CriticalGaveUp("crasher".into()));
    assert!(!report.reason.is_clean());
    assert_eq!(report.restarts["crasher"], 3);
    let exits = events
        .iter()
        .filter(|e| matches!(e, Event::Exited { failure: true, .. }))
        .count();
    assert_eq!(exits, 4, "first run + 3 restarts");
    let delays: Vec<Duration> = events
        .iter()
        .filter_map(|e| match e {
            Event::Restarting { delay, .. } => Some(*delay),
            _ => None,
        })
        .collect();
    assert_eq!(
        delays,
        [10, 20, 40].map(Duration::from_millis),
        "doubling backoff, capped"
    );
    assert!(events
        .iter()
        .any(|e| matches!(e, Event::GaveUp { critical: true, .. })));
    assert_eq!(log.matches("[crasher] starting").count(), 4, "{log}");
}

#[test]
fn clean_exit_is_not_restarted_on_failure_policy() {
    let s = stack(
        r#"
[[process]]
id = "oneshot"
bin = "sh"
args = ["-c", "exit 0"]
heartbeat = false
"#,
    );
    let sink = Sink::default();
    let report = run(&s, &mut NoHeartbeats::new(), &opts(&sink, 10_000), |_| {}).unwrap();
    assert_eq!(report.reason, StopReason::AllExited);
    assert_eq!(report.restarts["oneshot"], 0);
}

#[test]
fn stop_terms_then_kills_what_ignores_sigterm_and_leaves_nothing() {
    let s = stack(
        r#"
[[process]]
id = "polite"
bin = "sleep"
args = ["30"]
heartbeat = false

[[process]]
id = "stubborn"
bin = "sh"
args = ["-c", "trap '' TERM; echo ready; while true; do sleep 0.05; done"]
heartbeat = false
health = { stop_grace_ms = 300 }
"#,
    );
    let sink = Sink::default();
    let mut pids = Vec::new();
    let report = run(&s, &mut NoHeartbeats::new(), &opts(&sink, 600), |e| {
        if let Event::Spawned { pid, .. } = e {
            pids.push(*pid)
        }
    })
    .unwrap();
    assert_eq!(report.reason, StopReason::Duration);
    assert!(report.reason.is_clean());
    assert_eq!(report.killed_at_stop, vec!["stubborn".to_string()]);
    assert_eq!(pids.len(), 2);
    for pid in pids {
        assert!(!alive(pid), "pid {pid} survived the stop");
    }
    // The stubborn one's `sleep` children were in its process group: gone too.
    let out = std::process::Command::new("pgrep")
        .args(["-f", "trap '' TERM"])
        .output()
        .unwrap();
    assert!(
        out.stdout.is_empty(),
        "leftover: {}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn always_policy_restarts_clean_exits_until_the_limit() {
    let s = stack(
        r#"
[[process]]
id = "looper"
bin = "sh"
args = ["-c", "exit 0"]
heartbeat = false
restart = { policy = "always", max = 2, backoff_ms = [5, 5] }
"#,
    );
    let sink = Sink::default();
    let report = run(&s, &mut NoHeartbeats::new(), &opts(&sink, 10_000), |_| {}).unwrap();
    assert_eq!(report.restarts["looper"], 2);
    assert_eq!(
        report.reason,
        StopReason::AllExited,
        "not critical: the stack runs on until empty"
    );
}

#[test]
fn missing_binary_is_refused_before_anything_starts() {
    let s = stack("[[process]]\nid = \"x\"\nbin = \"no-such-binary-sepf\"\n");
    let sink = Sink::default();
    let e = run(&s, &mut NoHeartbeats::new(), &opts(&sink, 1000), |_| {}).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("test.toml")
            && msg.contains("process[0].bin")
            && msg.contains("no-such-binary-sepf"),
        "{msg}"
    );
}

/// Writes `text` as `name` in `dir` with the given mode; returns its path.
fn program(dir: &Path, name: &str, text: &str, mode: u32) -> String {
    use std::os::unix::fs::PermissionsExt;
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    p.display().to_string()
}

/// A stack of three: `first` (runs), `broken` (runs `bin`, restart policy
/// `always`, so only the supervisor's own judgement keeps it from being
/// retried) and `after`. Runs it for up to `duration_ms`; returns the report,
/// the events, and the log.
fn run_with_broken(
    bin: &str,
    critical: bool,
    duration_ms: u64,
) -> (sepf_stack::Report, Vec<Event>, String) {
    let s = stack(&format!(
        r#"
[[process]]
id = "first"
bin = "sh"
args = ["-c", "exec sleep 30"]
heartbeat = false

[[process]]
id = "broken"
bin = "{bin}"
critical = {critical}
heartbeat = false
restart = {{ policy = "always", max = 5, window_s = 60, backoff_ms = [10, 10] }}

[[process]]
id = "after"
bin = "sh"
args = ["-c", "exec sleep 30"]
heartbeat = false
"#
    ));
    run_recording(&s, duration_ms)
}

/// Runs `s` for up to `duration_ms`; returns the report, every event, and
/// the supervisor's log.
fn run_recording(
    s: &sepf_stack::Stack,
    duration_ms: u64,
) -> (sepf_stack::Report, Vec<Event>, String) {
    let sink = Sink::default();
    let mut events = Vec::new();
    let report = run(
        s,
        &mut NoHeartbeats::new(),
        &opts(&sink, duration_ms),
        |e| events.push(e.clone()),
    )
    .unwrap();
    (report, events, sink.text())
}

/// The ids of the processes started, in order.
fn spawned(events: &[Event]) -> Vec<&str> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::Spawned { id, .. } => Some(id.as_str()),
            _ => None,
        })
        .collect()
}

/// A critical program that cannot be executed (not executable, or its `#!`
/// interpreter missing) stops the stack at its first start, with the reason:
/// retrying the same exec would only end in "exceeded its restart limit".
/// The processes after it are never started.
#[test]
fn a_critical_program_that_cannot_exec_stops_the_stack_at_once_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            program(dir.path(), "plain.sh", "#!/bin/sh\nsleep 30\n", 0o644),
            "Permission denied",
        ),
        (
            program(dir.path(), "lost.sh", "#!/nonexistent/sepf-interp\n", 0o755),
            "interpreter on its `#!` line",
        ),
    ];
    for (bin, rule) in cases {
        // Were it retried, it would run into the 20 s duration or the limit.
        let (report, events, log) = run_with_broken(&bin, true, 20_000);
        match &report.reason {
            StopReason::CriticalCannotStart { id, why } => {
                assert_eq!(id, "broken");
                assert!(why.starts_with(&format!("exec {bin}: ")), "{why}");
                assert!(why.contains(rule), "{why}");
            }
            other => panic!("{other:?}\n{log}"),
        }
        assert!(!report.reason.is_clean());
        assert!(
            report
                .reason
                .to_string()
                .starts_with("critical process `broken` cannot start: exec "),
            "{}",
            report.reason
        );
        assert!(
            !events.iter().any(|e| matches!(e, Event::Restarting { .. })),
            "{events:?}"
        );
        assert_eq!(spawned(&events), ["first"], "{events:?}");
        assert_eq!(
            log.matches("[supervisor] cannot start `broken`: exec ")
                .count(),
            1,
            "{log}"
        );
    }
}

/// The same failure in a non-critical process: it is given up at once (no
/// retry loop), the rest of the stack starts and runs.
#[test]
fn a_non_critical_program_that_cannot_exec_is_given_up_and_the_stack_runs() {
    let dir = tempfile::tempdir().unwrap();
    let bin = program(dir.path(), "lost.sh", "#!/nonexistent/sepf-interp\n", 0o755);
    let (report, events, log) = run_with_broken(&bin, false, 600);
    assert_eq!(report.reason, StopReason::Duration, "{log}");
    assert!(events.contains(&Event::GaveUp {
        id: "broken".into(),
        critical: false
    }));
    assert!(
        !events.iter().any(|e| matches!(e, Event::Restarting { .. })),
        "{events:?}"
    );
    assert_eq!(spawned(&events), ["first", "after"], "{events:?}");
}

/// A missing working directory fails the start the way a missing program
/// does (the child chdirs before exec), but is said as what it is, and is
/// left to the restart policy: the directory may yet be made.
#[test]
fn a_missing_cwd_is_named_and_left_to_the_restart_policy() {
    let s = stack(
        r#"
[[process]]
id = "lost"
bin = "sh"
args = ["-c", "exec sleep 30"]
cwd = "/nonexistent/sepf-cwd"
critical = true
heartbeat = false
restart = { policy = "on-failure", max = 1, window_s = 60, backoff_ms = [10, 10] }
"#,
    );
    let (report, events, log) = run_recording(&s, 20_000);
    assert_eq!(
        report.reason,
        StopReason::CriticalGaveUp("lost".into()),
        "{log}"
    );
    let want = "[supervisor] cannot start `lost`: cwd /nonexistent/sepf-cwd: No such file or \
                directory (os error 2); the working directory is missing or not a directory";
    assert_eq!(
        log.matches(want).count(),
        2,
        "first start and one restart:\n{log}"
    );
    assert_eq!(
        events
            .iter()
            .filter(|e| matches!(e, Event::Restarting { .. }))
            .count(),
        1
    );
}

/// A program that has run once is known to be startable: if its restart
/// then fails to exec (here it deleted itself, as a non-atomic redeploy
/// might for a moment), the restart policy decides, not the errno.
#[test]
fn a_failed_exec_after_a_first_run_is_left_to_the_restart_policy() {
    let dir = tempfile::tempdir().unwrap();
    let bin = program(
        dir.path(),
        "once.sh",
        "#!/bin/sh\nrm -f \"$0\"\nexit 1\n",
        0o755,
    );
    let s = stack(&format!(
        r#"
[[process]]
id = "once"
bin = "{bin}"
critical = true
heartbeat = false
restart = {{ policy = "on-failure", max = 2, window_s = 60, backoff_ms = [10, 10] }}
"#
    ));
    let (report, events, log) = run_recording(&s, 20_000);
    assert_eq!(
        report.reason,
        StopReason::CriticalGaveUp("once".into()),
        "{log}"
    );
    assert_eq!(spawned(&events), ["once"], "{events:?}");
    assert_eq!(report.restarts["once"], 2, "{log}");
    assert_eq!(
        log.matches("[supervisor] cannot start `once`: exec ")
            .count(),
        2,
        "{log}"
    );
}

/// A critical process that fails under `policy = "never"` stops the stack
/// and the reason says so: it was never restarted, so no "restart limit".
#[test]
fn a_critical_failure_under_policy_never_is_said_as_such() {
    let s = stack(
        r#"
[[process]]
id = "once"
bin = "sh"
args = ["-c", "exit 3"]
critical = true
heartbeat = false
restart = { policy = "never" }
"#,
    );
    let (report, events, log) = run_recording(&s, 20_000);
    assert_eq!(
        report.reason,
        StopReason::CriticalFailed("once".into()),
        "{log}"
    );
    assert!(!report.reason.is_clean());
    assert_eq!(
        report.reason.to_string(),
        "critical process `once` failed and its restart policy is `never`"
    );
    assert_eq!(report.restarts["once"], 0);
    assert!(events.contains(&Event::GaveUp {
        id: "once".into(),
        critical: true
    }));
}

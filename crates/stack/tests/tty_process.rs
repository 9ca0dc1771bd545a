//! `tty = true`: the schema (default off, at most one per stack) and the
//! supervisor (stdin/stdout passed through, stderr still prefixed, a clean
//! exit stops the stack). The terminal hand-off itself is exercised through
//! a pseudo-terminal by the operator's `teleop_pty` test.

mod common;

use common::{opts, Sink};
use sepf_stack::{parse_stack, run, NoHeartbeats, StopReason};
use std::path::Path;

fn text(body: &str) -> String {
    format!("name = \"t\"\ndomain = \"t_tty\"\n{body}")
}

#[test]
fn tty_defaults_off_and_only_one_process_may_have_it() {
    let s = parse_stack(
        &text(
            r#"
[[process]]
id = "a"
bin = "sh"
[[process]]
id = "ui"
bin = "sh"
tty = true
"#,
        ),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap();
    assert!(!s.processes[0].tty);
    assert!(s.processes[1].tty);
    assert_eq!(s.tty_process().map(|p| p.id.as_str()), Some("ui"));

    let e = parse_stack(
        &text(
            r#"
[[process]]
id = "a"
bin = "sh"
tty = true
[[process]]
id = "b"
bin = "sh"
tty = true
"#,
        ),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap_err();
    assert_eq!(e.file, "t.toml");
    assert_eq!(e.field, "process[1].tty");
    assert!(e.rule.contains("only one process"), "{e}");

    let e = parse_stack(
        &text("[[process]]\nid = \"a\"\nbin = \"sh\"\ntty = \"yes\"\n"),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap_err();
    assert!(e.rule.contains("bool"), "{e}");
}

/// For its life, this test process's stdin (fd 0) reads `path`; the old
/// stdin comes back on drop. A tty child inherits fd 0, so what it reads
/// tells whether it got ours: under CI our own stdin is `/dev/null`, the
/// very thing a child must not get, so it cannot be the witness. Only the
/// test below uses stdin in this test binary.
struct StdinFrom {
    saved: libc::c_int,
}

impl StdinFrom {
    fn file(path: &Path) -> StdinFrom {
        use std::os::fd::AsRawFd;
        let file = std::fs::File::open(path).unwrap();
        // SAFETY: dup/dup2 on fd 0 and on a file this function holds open;
        // the results are checked.
        let saved = unsafe { libc::dup(0) };
        assert!(saved >= 0, "dup(0): {}", std::io::Error::last_os_error());
        // SAFETY: as above.
        let r = unsafe { libc::dup2(file.as_raw_fd(), 0) };
        assert_eq!(r, 0, "dup2: {}", std::io::Error::last_os_error());
        StdinFrom { saved }
    }
}

impl Drop for StdinFrom {
    fn drop(&mut self) {
        // SAFETY: puts back the fd 0 saved by `file` and closes the copy.
        unsafe {
            libc::dup2(self.saved, 0);
            libc::close(self.saved);
        }
    }
}

#[test]
fn the_tty_process_keeps_stdout_its_stderr_is_prefixed_and_its_exit_stops_the_stack() {
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().join("stdin");
    let given = dir.path().join("given");
    std::fs::write(&given, "typed at the terminal\n").unwrap();
    let s = parse_stack(
        &text(&format!(
            r#"
[[process]]
id = "worker"
bin = "sh"
args = ["-c", "echo worker-out; exec sleep 30"]
heartbeat = false

[[process]]
id = "ui"
bin = "sh"
# stdin is passed through (not /dev/null): copy what it reads, then quit.
args = ["-c", "cat > {}; echo ui-out; echo ui-err >&2; sleep 0.3; exit 0"]
heartbeat = false
tty = true
after = ["worker"]
"#,
            marker.display()
        )),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap();
    let sink = Sink::default();
    let report = {
        let _stdin = StdinFrom::file(&given);
        run(&s, &mut NoHeartbeats::new(), &opts(&sink, 20_000), |_| {}).unwrap()
    };
    assert_eq!(report.reason, StopReason::TtyExited("ui".into()));
    // Stopped by the tty process's exit, not by the 20 s duration.
    assert!(report.reason.is_clean());
    let log = sink.text();
    assert!(log.contains("[worker] worker-out"), "{log}");
    assert!(log.contains("[ui] ui-err"), "{log}");
    // Its stdout went to ours, not into the log.
    assert!(!log.contains("ui-out"), "{log}");
    // It read our stdin, not /dev/null.
    let read = std::fs::read_to_string(&marker).unwrap();
    assert_eq!(read, "typed at the terminal\n");
}

#[test]
fn a_failing_tty_process_is_restarted_by_policy_not_a_stop() {
    let s = parse_stack(
        &text(
            r#"
[[process]]
id = "ui"
bin = "sh"
args = ["-c", "exit 3"]
heartbeat = false
tty = true
restart = { policy = "on-failure", max = 2, window_s = 60, backoff_ms = [10, 20] }
"#,
        ),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap();
    let report = run(
        &s,
        &mut NoHeartbeats::new(),
        &opts(&Sink::default(), 20_000),
        |_| {},
    )
    .unwrap();
    assert_eq!(report.restarts["ui"], 2);
    assert_eq!(report.reason, StopReason::AllExited);
}

//! One domain, one stack (issue 16), with the real `sepf` supervisor and the
//! real services: a second `sepf up` in a live domain is refused (run after,
//! and raced against, the first); a `sepf-dynamics` started by hand into a
//! live stack makes its filter brake instead of flying on two vehicles'
//! states; the end-of-stack cleanup leaves another live node's files alone.
//! Each checks that the first stack's references stay computed from its own
//! vehicle's state and that no file of a live node disappears.

use serde_json::Value;
use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sepf_system_tests::sepf;

/// A domain no other test (or stack) uses.
fn fresh_domain(tag: &str) -> String {
    format!("od_{tag}_{:012x}", rand_u64() >> 16)
}

fn rand_u64() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap();
    t.as_nanos() as u64 ^ (u64::from(std::process::id()) << 32)
}

/// Every file of the domain now (a failed listing fails the test).
fn files_of(domain: &str) -> BTreeSet<PathBuf> {
    sepf_node::domain_leftovers(domain)
        .expect("listing the domain's files")
        .into_iter()
        .collect()
}

/// Files of `before` that are gone now.
fn vanished(before: &BTreeSet<PathBuf>) -> Vec<&PathBuf> {
    before.iter().filter(|p| !p.exists()).collect()
}

/// A `sepf up` running in the background, its stderr collected line by line.
struct Stack {
    child: Child,
    lines: Receiver<String>,
    stderr: Arc<Mutex<String>>,
    report: PathBuf,
}

impl Stack {
    fn start(domain: &str, duration_s: u32, report: &Path) -> Stack {
        Self::start_with(domain, duration_s, report, &["--quiet"])
    }

    fn start_with(domain: &str, duration_s: u32, report: &Path, extra: &[&str]) -> Stack {
        let mut child = sepf()
            .args(["up", "--domain", domain, "--duration"])
            .arg(duration_s.to_string())
            .arg("--report")
            .arg(report)
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start sepf up");
        let (lines, stderr) = collect(child.stderr.take().unwrap());
        Stack {
            child,
            lines,
            stderr,
            report: report.to_path_buf(),
        }
    }

    /// Waits until a line containing `needle` was logged (`count` times).
    fn wait_for(&self, needle: &str, count: usize) {
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut seen = 0;
        while seen < count {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.contains(needle) => seen += 1,
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => panic!(
                    "`{needle}` logged {seen} of {count} times:\n{}",
                    self.stderr.lock().unwrap()
                ),
            }
        }
    }

    fn wait_ready(&self) {
        self.wait_for(" ready after ", 4);
    }

    /// Waits for the end; exit status, summary, stderr.
    fn finish(mut self) -> (i32, Value, String) {
        let status = self.child.wait().expect("wait for sepf up");
        // The reader thread ends with the pipe.
        while self.lines.recv_timeout(Duration::from_secs(5)).is_ok() {}
        let summary = std::fs::read_to_string(self.report.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(Value::Null);
        let stderr = self.stderr.lock().unwrap().clone();
        (status.code().unwrap_or(-1), summary, stderr)
    }
}

fn collect(stream: impl std::io::Read + Send + 'static) -> (Receiver<String>, Arc<Mutex<String>>) {
    let (tx, rx) = std::sync::mpsc::channel();
    let all = Arc::new(Mutex::new(String::new()));
    let sink = Arc::clone(&all);
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines().map_while(Result::ok) {
            let mut s = sink.lock().unwrap();
            s.push_str(&line);
            s.push('\n');
            drop(s);
            let _ = tx.send(line);
        }
    });
    (rx, all)
}

/// The first stack ran as if alone: exit 0, clean, its references computed
/// from its own vehicle (no foreign sample counted, no collision, clearance
/// well outside `d_s`), and it left nothing.
fn assert_ran_alone(code: i32, summary: &Value, stderr: &str, domain: &str) {
    assert_eq!(code, 0, "first stack:\n{stderr}");
    assert_eq!(summary["clean"], true, "{summary}");
    assert_eq!(summary["collisions"], 0, "{summary}");
    assert!(
        summary["min_clearance_m"].as_f64().unwrap() > 0.5,
        "clearance stayed outside d_s: {summary}"
    );
    assert!(
        summary["references"]["ok"].as_u64().unwrap_or(0) > 50,
        "{summary}"
    );
    assert_eq!(
        summary["foreign_samples"],
        serde_json::json!({}),
        "{summary}"
    );
    assert!(
        !stderr.contains("publisher restarted or replaced"),
        "the filter saw another publisher:\n{stderr}"
    );
    assert_eq!(files_of(domain), BTreeSet::new(), "the stack left files");
}

/// The refusal names the domain, what is alive there and how to choose
/// another; nothing was started and no report written.
fn assert_refused(code: i32, stderr: &str, report: &Path, domain: &str) {
    assert_eq!(code, 2, "second supervisor:\n{stderr}");
    assert!(
        stderr.contains(&format!("domain `{domain}` is in use")) && stderr.contains("--domain"),
        "{stderr}"
    );
    assert!(
        stderr.contains("nothing was started or removed"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("sepf up: started "),
        "it started something:\n{stderr}"
    );
    assert!(!report.join("summary.json").exists());
}

/// The reproduction: the demo running, then the same command again.
#[test]
fn a_second_stack_in_a_live_domain_is_refused_and_removes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let domain = fresh_domain("seq");
    let first = Stack::start(&domain, 12, &dir.path().join("first"));
    first.wait_ready();
    let live = files_of(&domain);
    assert!(!live.is_empty());

    let second_report = dir.path().join("second");
    let out = sepf()
        .args(["up", "--domain", &domain, "--quiet", "--duration", "5"])
        .arg("--report")
        .arg(&second_report)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_refused(
        out.status.code().unwrap_or(-1),
        &stderr,
        &second_report,
        &domain,
    );
    // It named the live stack: the first supervisor's pid and its nodes.
    let first_pid = first.child.id();
    assert!(
        stderr.contains(&format!("another supervisor (pid {first_pid})")),
        "{stderr}"
    );
    for node in [
        "`supervisor`",
        "`dynamics`",
        "`filter`",
        "`sensor`",
        "`operator`",
    ] {
        assert!(stderr.contains(node), "{node} not named: {stderr}");
    }
    assert_eq!(
        vanished(&live),
        Vec::<&PathBuf>::new(),
        "live files removed"
    );

    let (code, summary, stderr) = first.finish();
    assert_ran_alone(code, &summary, &stderr, &domain);
}

/// Three supervisors started at once for one domain: the lock lets exactly
/// one run; the others are refused before they start anything.
#[test]
fn racing_supervisors_for_one_domain_exactly_one_wins() {
    let dir = tempfile::tempdir().unwrap();
    let domain = fresh_domain("race");
    let racers: Vec<(PathBuf, Child)> = (0..3)
        .map(|i| {
            let report = dir.path().join(format!("racer{i}"));
            let child = sepf()
                .args(["up", "--domain", &domain, "--quiet", "--duration", "6"])
                .arg("--report")
                .arg(&report)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (report, child)
        })
        .collect();
    let mut winners = Vec::new();
    let mut refused = 0;
    for (report, child) in racers {
        let out = child.wait_with_output().unwrap();
        let code = out.status.code().unwrap_or(-1);
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        if code == 2 {
            assert_refused(code, &stderr, &report, &domain);
            refused += 1;
        } else {
            let summary: Value = serde_json::from_str(
                &std::fs::read_to_string(report.join("summary.json")).unwrap(),
            )
            .unwrap();
            winners.push((code, summary, stderr));
        }
    }
    assert_eq!((winners.len(), refused), (1, 2), "exactly one wins");
    let (code, summary, stderr) = winners.pop().unwrap();
    assert_ran_alone(code, &summary, &stderr, &domain);
}

/// A second vehicle started by hand into a live stack: the filter sees two
/// `vehicle/state` publishers and brakes, saying why, instead of computing
/// references from two vehicles' states in turn; when it leaves, the stack
/// flies on. The monitor leaves the intruder's states out of the summary.
#[test]
fn a_hand_started_dynamics_makes_the_filter_brake_until_it_leaves() {
    let dir = tempfile::tempdir().unwrap();
    let domain = fresh_domain("hand");
    // With the status line (not a terminal: one line every 0.5 s), which
    // counts the foreign samples the monitor left out.
    let stack = Stack::start_with(&domain, 14, &dir.path().join("report"), &[]);
    stack.wait_ready();
    let live = files_of(&domain);

    let mut intruder = sepf()
        .args([
            "__service",
            "sepf-dynamics",
            "--domain",
            &domain,
            "--id",
            "intruder",
        ])
        .args(["--scenario", "builtin:demo_room"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (_intruder_lines, intruder_stderr) = collect(intruder.stderr.take().unwrap());
    stack.wait_for(
        // The supervisor's prefix, then the event's level and message.
        "[filter]  WARN second producer: vehicle/state has 2 live publishers",
        1,
    );
    // The intruder's states reached the stack (the monitor saw them).
    stack.wait_for(" foreign samples ignored", 2);
    // The stack's files are all still there while both run.
    assert_eq!(
        vanished(&live),
        Vec::<&PathBuf>::new(),
        "live files removed"
    );
    // SAFETY: kill(2) on our own child; SIGTERM ends it cleanly.
    unsafe { libc::kill(intruder.id() as i32, libc::SIGTERM) };
    let status = intruder.wait().unwrap();
    assert!(
        status.success(),
        "intruder: {status}\n{}",
        intruder_stderr.lock().unwrap()
    );
    stack.wait_for(
        "[filter]  INFO second producer gone (vehicle/state back to one)",
        1,
    );
    // The intruder's clean exit removed its own files only.
    assert_eq!(
        vanished(&live),
        Vec::<&PathBuf>::new(),
        "live files removed"
    );

    let (code, summary, stderr) = stack.finish();
    // Braked while two vehicles published: references said why.
    let braked = summary["references"]["second-producer"]
        .as_u64()
        .unwrap_or(0);
    assert!(braked > 0, "{summary}");
    // The intruder's states were seen and left out of every figure, so the
    // run is not clean (exit 1), though it ran its time.
    assert!(
        summary["foreign_samples"]["vehicle/state"]
            .as_u64()
            .unwrap_or(0)
            > 0,
        "{summary}"
    );
    assert_eq!(summary["clean"], false, "{summary}");
    assert_eq!(code, 1, "{stderr}");
    assert_eq!(summary["stop_reason"], "duration elapsed", "{summary}");
    // Its own vehicle flew on after the intruder left, never near a wall.
    assert_eq!(summary["collisions"], 0, "{summary}");
    assert!(
        summary["min_clearance_m"].as_f64().unwrap() > 0.5,
        "{summary}"
    );
    let trajectory = std::fs::read_to_string(dir.path().join("report/trajectory.csv")).unwrap();
    let last_status = trajectory
        .lines()
        .last()
        .unwrap()
        .rsplit(',')
        .next()
        .unwrap();
    assert_ne!(last_status, "second-producer", "still braking at the end");
    assert_eq!(files_of(&domain), BTreeSet::new(), "the stack left files");
}

/// A node of another program lives in the domain when the stack ends: the
/// end-of-stack cleanup removes what the stack's dead left and nothing of
/// the live node, whose ports keep working.
#[test]
fn the_end_of_stack_cleanup_leaves_a_live_nodes_files() {
    use sepf_msgs::OperatorCommand;
    let dir = tempfile::tempdir().unwrap();
    let domain = fresh_domain("end");
    let stack = Stack::start(&domain, 8, &dir.path().join("report"));
    stack.wait_ready();
    let before_bystander = files_of(&domain);
    // A bystander node in this process, with a port of its own.
    let bystander = sepf_node::NodeContext::new(&domain, "bystander").unwrap();
    let own_topic = bystander.subscriber::<OperatorCommand>().unwrap();
    let with_bystander = files_of(&domain);
    let bystander_files: BTreeSet<PathBuf> = with_bystander
        .difference(&before_bystander)
        .cloned()
        .collect();
    assert!(!bystander_files.is_empty(), "the bystander made files");

    let (code, summary, stderr) = stack.finish();
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(summary["clean"], true, "{summary}");
    assert!(
        stderr.contains("not of this stack still live in domain") && stderr.contains("`bystander`"),
        "{stderr}"
    );
    assert_eq!(
        vanished(&bystander_files),
        Vec::<&PathBuf>::new(),
        "the bystander's files were removed under it"
    );
    let alive = sepf_node::nodes_in_use(&domain).unwrap();
    assert_eq!(alive.len(), 1, "{alive:?}");
    assert_eq!(alive[0].name.as_deref(), Some("bystander"));
    assert_eq!(alive[0].pid, Some(std::process::id() as i32));
    // Its shared memory still works: a sample goes through.
    let publisher = bystander.publisher::<OperatorCommand>().unwrap();
    publisher.publish(OperatorCommand::default()).unwrap();
    assert!(own_topic.take_latest().unwrap().is_some());
    drop(publisher);
    drop(own_topic);
    drop(bystander);
    // The last node gone, the domain is empty, its counter included.
    assert_eq!(files_of(&domain), BTreeSet::new());
}

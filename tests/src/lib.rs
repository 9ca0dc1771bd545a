//! What the system tests (`tests/*.rs`) share: the `sepf` binary under test,
//! fresh random domains swept on drop, a live `sepf up` whose log lines a
//! test reads as they come, the leftover checks, and the fixture files.
//!
//! # The binary under test
//! A test of this package cannot name another package's binary
//! (`CARGO_BIN_EXE_sepf` exists only inside `sepf-cli`), and artifact
//! dependencies are not stable Cargo. So [`sepf_bin`] asks Cargo for it, once
//! per test process: `cargo test --workspace --no-run` on this workspace,
//! same profile, same target directory, and takes the `sepf` executable
//! from Cargo's own JSON report, so a test never runs a stale or missing
//! binary. Under the suite's own command (`cargo test --workspace`) every
//! unit is fresh by then, so this costs a few seconds of fingerprint checks
//! and runs the very `sepf` that `sepf-cli`'s own tests run (a narrower
//! `cargo build -p sepf-cli` would resolve features without the
//! dev-dependencies and build a second `sepf`). Run alone (`cargo test -p
//! sepf-system-tests`) it builds the workspace's tests first. Cargo does not
//! hold the build lock while tests run, so this cannot deadlock.
//! `SEPF_BIN=/path/sepf` runs the tests against that binary instead (an
//! installed one), and builds nothing.
//!
//! The fault fixture is a binary of this package (never of `sepf`): tests
//! run it by its path ([`fault_fixture_bin!`]), and stacks name it so.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// The repository's root directory.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// A file of `tests/fixtures/`.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
}

/// The text of a file of `tests/fixtures/`.
pub fn fixture_text(name: &str) -> String {
    let path = fixture(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The binary under test: the supervisor and, behind `sepf __service`,
/// every service it carries (see the crate doc for how it is found).
pub fn sepf_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| match std::env::var_os("SEPF_BIN") {
        Some(bin) => PathBuf::from(bin),
        None => build_sepf(),
    })
}

/// `cargo test --workspace --no-run` in the profile and target directory
/// this test was built in; the `sepf` executable Cargo reports.
fn build_sepf() -> PathBuf {
    // This test runs as <target dir>/<profile dir>/deps/<test>-<hash>.
    let exe = std::env::current_exe().expect("the test's own path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test runs from <target>/<profile>/deps");
    let target_dir = profile_dir.parent().expect("<target>/<profile>");
    let profile: &[&str] = match profile_dir.file_name().and_then(|n| n.to_str()) {
        // `cargo test`'s default (the test profile, in debug/).
        Some("debug") => &[],
        Some("release") => &["--release"],
        Some(other) => &["--profile", other],
        None => panic!("profile directory {}", profile_dir.display()),
    };
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(&cargo)
        .args(["test", "--workspace", "--no-run", "--quiet"])
        .arg("--message-format=json")
        .args(profile)
        .arg("--target-dir")
        .arg(target_dir)
        .arg("--manifest-path")
        .arg(repo_root().join("Cargo.toml"))
        .stderr(Stdio::inherit())
        .output()
        .unwrap_or_else(|e| panic!("run {cargo:?} to build sepf: {e}"));
    assert!(
        out.status.success(),
        "cargo test --workspace --no-run failed"
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|m| {
            m["reason"] == "compiler-artifact"
                && m["target"]["name"] == "sepf"
                && m["target"]["kind"][0] == "bin"
                // Not the unit-test harness of the same target.
                && m["profile"]["test"] == false
        })
        .find_map(|m| m["executable"].as_str().map(PathBuf::from))
        .expect("cargo reported no `sepf` executable")
}

/// The `sepf` binary under test as a command, without the `SEPF_DOMAIN`,
/// `SEPF_STATS_DIR` and `SEPF_PROCESS_ID` the test's own environment may
/// carry.
pub fn sepf() -> Command {
    let mut c = Command::new(sepf_bin());
    c.env_remove("SEPF_DOMAIN")
        .env_remove("SEPF_STATS_DIR")
        .env_remove("SEPF_PROCESS_ID");
    c
}

/// The fault fixture's path; a macro because only a test target of this
/// package sees `CARGO_BIN_EXE_sepf-fault-fixture`.
#[macro_export]
macro_rules! fault_fixture_bin {
    () => {
        env!("CARGO_BIN_EXE_sepf-fault-fixture")
    };
}

/// The fault fixture `bin` (see [`fault_fixture_bin`]) as its own process,
/// with the environment `sepf` would not pass either.
pub fn fault_fixture(bin: &str) -> Command {
    let mut c = Command::new(bin);
    c.env_remove("SEPF_DOMAIN")
        .env_remove("SEPF_STATS_DIR")
        .env_remove("SEPF_PROCESS_ID");
    c
}

/// `sepf __service <bin>`: one service, as its own process.
pub fn service(bin: &str) -> Command {
    let mut c = sepf();
    c.args(["__service", bin]);
    c
}

/// A loopback TCP port free now (the OS picks it; the test binds it next).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("bind a loopback port")
        .port()
}

/// A domain no other test uses; its files are removed on drop.
pub struct Domain {
    /// The domain (`rel_<tag>_<12 hex digits>`).
    pub name: String,
}

impl Domain {
    /// A new domain named after `tag` (keep it short: a domain has at most
    /// `sepf_msgs::DOMAIN_MAX_LEN` bytes).
    pub fn new(tag: &str) -> Domain {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        let mix = (nanos as u64) ^ ((std::process::id() as u64) << 32);
        Domain {
            name: format!("rel_{tag}_{:012x}", mix & 0xffff_ffff_ffff),
        }
    }

    /// Everything of the domain on disk now, except iceoryx2's persistent
    /// per-domain counter (a clean shutdown leaves it by design; `sepf up`
    /// removes it too, so this is usually empty anyway).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        leftovers(&self.name)
    }

    /// Fails the test, naming them, if the domain has files left.
    pub fn assert_nothing_left(&self) {
        let left = self.leftovers();
        assert!(
            left.is_empty(),
            "files of domain {} left behind: {left:?}",
            self.name
        );
    }
}

/// Everything of `domain` on disk now. A listing that fails is a failed
/// test, never "nothing left".
pub fn leftovers(domain: &str) -> Vec<PathBuf> {
    sepf_node::domain_leftovers(domain)
        .unwrap_or_else(|e| panic!("cannot list the files of domain {domain}: {e}"))
}

impl Drop for Domain {
    fn drop(&mut self) {
        let _ = sepf_node::remove_domain_leftovers(&self.name);
    }
}

/// Whether `pid` exists and is not a zombie.
pub fn alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks existence.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0
        && std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|s| s.split(' ').nth(2).is_none_or(|st| st != "Z"))
            .unwrap_or(false)
}

/// Sends `sig` to `pid` (its result ignored: the process may be gone).
pub fn kill(pid: i32, sig: libc::c_int) {
    // SAFETY: kill(2) of a pid this test started (directly or through the
    // supervisor it started).
    unsafe {
        libc::kill(pid, sig);
    }
}

/// "started ID (pid N)" → (ID, N).
pub fn parse_started(line: &str) -> Option<(String, i32)> {
    let rest = line.split("sepf up: started ").nth(1)?;
    let (id, pid) = rest.split_once(" (pid ")?;
    Some((id.to_string(), pid.trim_end_matches(')').parse().ok()?))
}

/// "ID ready after X s" → ID.
pub fn parse_ready(line: &str) -> Option<String> {
    let rest = line.split("sepf up: ").nth(1)?;
    let (id, _) = rest.split_once(" ready after ")?;
    Some(id.to_string())
}

/// A running `sepf up`, its stderr read line by line.
pub struct LiveUp {
    /// The `sepf up` process.
    pub child: Child,
    lines: Receiver<String>,
    /// Its stderr so far.
    pub log: Arc<Mutex<String>>,
    /// Every pid the supervisor reported starting, with its id.
    pub started: Vec<(String, i32)>,
    /// The `--report` directory (summary.json, trajectory.csv).
    pub report: PathBuf,
}

impl LiveUp {
    /// `sepf up [stack] --domain D --quiet --report DIR [extra...]`.
    pub fn spawn(stack: Option<&Path>, domain: &Domain, report: &Path, extra: &[&str]) -> LiveUp {
        let mut cmd = sepf();
        cmd.arg("up");
        if let Some(s) = stack {
            cmd.arg(s);
        }
        cmd.args(["--domain", &domain.name, "--quiet", "--report"])
            .arg(report)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().expect("spawn sepf up");
        let (tx, rx) = std::sync::mpsc::channel();
        let log = Arc::new(Mutex::new(String::new()));
        let sink = Arc::clone(&log);
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                {
                    let mut l = sink.lock().unwrap();
                    l.push_str(&line);
                    l.push('\n');
                }
                let _ = tx.send(line);
            }
        });
        let stdout = child.stdout.take().unwrap();
        let sink = Arc::clone(&log);
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let mut l = sink.lock().unwrap();
                l.push_str("[stdout] ");
                l.push_str(&line);
                l.push('\n');
            }
        });
        LiveUp {
            child,
            lines: rx,
            log,
            started: Vec::new(),
            report: report.to_path_buf(),
        }
    }

    /// A copy of its stderr so far.
    pub fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    /// Reads lines until `pred` holds for one (true) or `timeout` (false).
    pub fn wait_for(&mut self, timeout: Duration, mut pred: impl FnMut(&str) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            match self
                .lines
                .recv_timeout(left.min(Duration::from_millis(200)))
            {
                Ok(line) => {
                    if let Some(s) = parse_started(&line) {
                        self.started.push(s);
                    }
                    if pred(&line) {
                        return true;
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return false,
            }
        }
    }

    /// Waits until every id in `ids` reported ready (once more each).
    pub fn wait_ready(&mut self, ids: &[&str], timeout: Duration) -> bool {
        let mut missing: Vec<String> = ids.iter().map(|s| s.to_string()).collect();
        self.wait_for(timeout, |line| {
            if let Some(id) = parse_ready(line) {
                missing.retain(|m| *m != id);
            }
            missing.is_empty()
        })
    }

    /// The newest pid of `id`.
    pub fn pid_of(&self, id: &str) -> Option<i32> {
        self.started
            .iter()
            .rev()
            .find(|(i, _)| i == id)
            .map(|(_, p)| *p)
    }

    /// SIGTERM to the supervisor, then its exit code (panics after 30 s).
    pub fn stop(&mut self) -> i32 {
        kill(self.child.id() as i32, libc::SIGTERM);
        self.wait_exit(Duration::from_secs(30))
    }

    /// Its exit code once it exits (-1 for a signal); panics with the log
    /// after `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> i32 {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                // Let the reader threads catch the last lines.
                std::thread::sleep(Duration::from_millis(100));
                while let Ok(line) = self.lines.try_recv() {
                    if let Some(s) = parse_started(&line) {
                        self.started.push(s);
                    }
                }
                return st.code().unwrap_or(-1);
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("sepf up did not exit in time:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The report's summary.json (`Null` when missing or not JSON).
    pub fn summary(&self) -> Value {
        std::fs::read_to_string(self.report.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(Value::Null)
    }

    /// Every process the supervisor started is gone.
    pub fn assert_no_survivor(&self) {
        let survivors: Vec<&(String, i32)> =
            self.started.iter().filter(|(_, p)| alive(*p)).collect();
        assert!(
            survivors.is_empty(),
            "outlived sepf up: {survivors:?}\n{}",
            self.log()
        );
    }
}

impl Drop for LiveUp {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The demo stack file of the repository, with `replace` applied
/// (`(from, to)` text substitutions), written to `dir`.
pub fn demo_stack(dir: &Path, replace: &[(&str, &str)]) -> PathBuf {
    let src = repo_root().join("deploy/stacks/demo.toml");
    let mut text = std::fs::read_to_string(&src).unwrap();
    for (from, to) in replace {
        assert!(text.contains(from), "demo.toml has no {from:?}");
        text = text.replace(from, to);
    }
    let path = dir.join("demo.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// p-quantile (0..=1) of `v` (sorted copy), nearest rank.
pub fn quantile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let rank = ((p * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[rank - 1]
}

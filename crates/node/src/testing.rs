//! Support for the integration tests of this crate and of the services
//! (feature `testing`, enabled only as a dev-dependency feature): a fresh
//! random iceoryx2 domain swept on drop, a service binary as a child process
//! whose stderr is kept, a copy of the running test binary as a child, and
//! polling with a deadline.
//!
//! Kept here, next to the cleanup functions it relies on, so every test
//! suite shares one definition of "a clean shutdown leaves nothing".

use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::{domain_leftovers, is_global_mgmt_segment, remove_domain_leftovers};

/// A random domain for one test; its files are removed on drop, so a failed
/// test leaves nothing for the next run.
pub struct TestDomain {
    /// The domain (`sepft_<tag>_<12 hex digits>`).
    pub name: String,
}

impl TestDomain {
    /// A new domain named after `tag` (keep it short: a domain has at most
    /// `sepf_msgs::DOMAIN_MAX_LEN` bytes).
    pub fn new(tag: &str) -> Self {
        Self {
            name: format!("sepft_{tag}_{:012x}", rand::random::<u64>() >> 16),
        }
    }

    /// Every file of the domain.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        domain_leftovers(&self.name).expect("listing leftovers")
    }

    /// Files of the domain other than iceoryx2's persistent per-domain
    /// counter: what a clean shutdown must not leave.
    pub fn unexpected_leftovers(&self) -> Vec<PathBuf> {
        self.leftovers()
            .into_iter()
            .filter(|p| !is_global_mgmt_segment(p))
            .collect()
    }

    /// Asserts a clean shutdown left only the counter, sweeps, and asserts
    /// nothing is left at all.
    pub fn assert_clean_then_sweep(&self) {
        assert_eq!(self.unexpected_leftovers(), Vec::<PathBuf>::new());
        remove_domain_leftovers(&self.name).expect("sweep");
        assert_eq!(self.leftovers(), Vec::<PathBuf>::new());
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        let _ = remove_domain_leftovers(&self.name);
    }
}

/// Sends `signal` to the process `pid` (a child of the test).
fn kill(pid: u32, signal: i32) {
    let pid = libc::pid_t::try_from(pid).expect("a pid fits in pid_t");
    // SAFETY: kill(2) of our own child, by its pid; no memory involved.
    assert_eq!(unsafe { libc::kill(pid, signal) }, 0);
}

/// A service binary as a child process; its stderr is collected for
/// assertions and for the failure message. Killed (SIGKILL) on drop if still
/// running.
pub struct ServiceProcess {
    /// The child while it runs (`None` once [`Self::wait`] saw it exit).
    pub child: Option<Child>,
    pid: u32,
    /// Everything it wrote to stderr so far, line by line.
    pub stderr: Arc<Mutex<String>>,
}

impl ServiceProcess {
    /// Starts `bin` with `args` and `envs`. The stack's variables
    /// (`SEPF_DOMAIN`, `SEPF_PROCESS_ID`, `SEPF_STATS_DIR`) the test itself
    /// may have inherited are removed, so only what the test passes counts.
    pub fn spawn(bin: &str, args: &[&str], envs: &[(&str, &str)]) -> Self {
        let mut cmd = Command::new(bin);
        cmd.args(args)
            .env_remove("SEPF_DOMAIN")
            .env_remove("SEPF_PROCESS_ID")
            .env_remove("SEPF_STATS_DIR")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (k, v) in envs {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("spawning the service");
        let pid = child.id();
        let pipe = child.stderr.take().unwrap();
        let stderr = Arc::new(Mutex::new(String::new()));
        let sink = stderr.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(pipe).lines() {
                let Ok(line) = line else { break };
                let mut s = sink.lock().unwrap();
                s.push_str(&line);
                s.push('\n');
            }
        });
        Self {
            child: Some(child),
            pid,
            stderr,
        }
    }

    /// The OS pid (also after the exit).
    pub fn pid(&self) -> u32 {
        self.pid
    }

    /// Its stderr so far.
    pub fn log(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    /// Sends `signal` (e.g. `libc::SIGTERM`).
    pub fn signal(&self, signal: i32) {
        kill(self.pid(), signal);
    }

    /// Waits up to `timeout` for the exit; panics (with the log) otherwise.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().unwrap();
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                self.child = None;
                // Let the reader thread take the last lines.
                std::thread::sleep(Duration::from_millis(50));
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "service did not exit; log:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits for a log line containing `needle`.
    pub fn wait_for_log(&self, needle: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while !self.log().contains(needle) {
            assert!(
                Instant::now() < deadline,
                "no log line with {needle:?}; log:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for ServiceProcess {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
            eprintln!("service log:\n{}", self.log());
        }
    }
}

/// Polls `f` every millisecond until it returns `Some`, at most `timeout`.
pub fn poll<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The environment variable that hands a [`ChildProcess`] its domain.
pub const CHILD_ENV: &str = "SEPF_NODE_TEST_CHILD_DOMAIN";

/// A copy of the running test binary running one ignored "child body" test
/// with the domain in [`CHILD_ENV`] (a second process without a second
/// binary); its stdout lines arrive on `lines`.
pub struct ChildProcess {
    /// The child.
    pub child: Child,
    /// Its stdout, a line at a time.
    pub lines: Receiver<String>,
    /// Everything it printed so far.
    pub output: Arc<Mutex<String>>,
}

impl ChildProcess {
    /// Runs the test `test_name` of this binary (`--exact --ignored`) in a
    /// child with `domain`.
    pub fn spawn(test_name: &str, domain: &TestDomain) -> Self {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                test_name,
                "--ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_ENV, &domain.name)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        let output = Arc::new(Mutex::new(String::new()));
        let out = output.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                out.lock().unwrap().push_str(&line);
                out.lock().unwrap().push('\n');
                let _ = tx.send(line);
            }
        });
        Self {
            child,
            lines,
            output,
        }
    }

    /// Waits (at most 10 s) for a line containing `needle`.
    pub fn wait_for_line(&self, needle: &str) {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return,
                Ok(_) => {}
                Err(_) => panic!(
                    "child never printed {needle:?}; output:\n{}",
                    self.output.lock().unwrap()
                ),
            }
        }
    }

    /// Sends `signal` (e.g. `libc::SIGTERM`).
    pub fn signal(&self, signal: i32) {
        kill(self.child.id(), signal);
    }

    /// Waits for the exit; returns the status and everything it printed.
    pub fn wait(mut self) -> (ExitStatus, String) {
        let status = self.child.wait().unwrap();
        // Let the reader thread take the last lines.
        while self.lines.recv_timeout(Duration::from_millis(200)).is_ok() {}
        let out = self.output.lock().unwrap().clone();
        (status, out)
    }
}

/// `path` opened (created if missing) and locked with an exclusive
/// `flock`, waiting for another holder; unlocked when the file is dropped.
fn exclusive_lock(path: &std::path::Path) -> std::fs::File {
    use std::os::fd::AsRawFd;
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
        .unwrap_or_else(|e| panic!("cannot open {}: {e}", path.display()));
    // SAFETY: flock on a descriptor the returned file owns; the lock is
    // released when that file is dropped (closed).
    let rc = unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) };
    assert_eq!(rc, 0, "flock {}", path.display());
    lock
}

/// The repository's test venv (`ROOT/.venv`) with `packages` (name,
/// exact version) installed, created on first use; its `python`.
///
/// Several test binaries and their parallel tests share the one venv, so the
/// whole check-create-install runs under an exclusive `flock` on
/// `ROOT/.venv.lock`: a second caller waits, then finds the work done. A
/// venv without a working pip (one cut short by a killed run) is made again.
/// Panics with what is missing (python3, its venv module, PyPI access once).
pub fn python_venv(root: &std::path::Path, packages: &[(&str, &str)]) -> PathBuf {
    let lock = exclusive_lock(&root.join(".venv.lock"));

    let venv = root.join(".venv");
    let python = venv.join("bin/python");
    let works = |args: &[&str]| {
        Command::new(&python)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if !works(&["-m", "pip", "--version"]) {
        let _ = std::fs::remove_dir_all(&venv);
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .output()
            .unwrap_or_else(|e| {
                panic!("python3 is required by this test and could not be run: {e}")
            });
        assert!(
            made.status.success(),
            "python3 -m venv {} failed (python3 with its venv module is required): {}",
            venv.display(),
            String::from_utf8_lossy(&made.stderr)
        );
    }
    let missing: Vec<String> = packages
        .iter()
        .filter(|(name, version)| {
            let probe = format!(
                "import importlib.metadata as m, sys; \
                 sys.exit(m.version('{name}') != '{version}')"
            );
            !works(&["-c", &probe])
        })
        .map(|(name, version)| format!("{name}=={version}"))
        .collect();
    if !missing.is_empty() {
        let out = Command::new(&python)
            .args(["-m", "pip", "install", "--quiet"])
            .args(&missing)
            .output()
            .unwrap_or_else(|e| panic!("cannot run pip in {}: {e}", venv.display()));
        assert!(
            out.status.success(),
            "pip install {} into {} failed (needs access to PyPI once): {}",
            missing.join(" "),
            venv.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    drop(lock);
    python
}

/// The repository's test Node.js packages (`ROOT/.node`, with
/// `node_modules/` in it) with `packages` (name, exact version) installed
/// by npm on first use; returns `ROOT/.node`. A script copied there
/// resolves its imports from them (ES modules ignore `NODE_PATH`).
///
/// Runs under an exclusive `flock` on `ROOT/.node.lock`, like
/// [`python_venv`]. Panics with what is missing (node and npm, the npm
/// registry once).
pub fn node_packages(root: &std::path::Path, packages: &[(&str, &str)]) -> PathBuf {
    let lock = exclusive_lock(&root.join(".node.lock"));

    let dir = root.join(".node");
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let installed = |name: &str, version: &str| {
        std::fs::read_to_string(dir.join("node_modules").join(name).join("package.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| v["version"] == version)
    };
    let missing: Vec<String> = packages
        .iter()
        .filter(|(name, version)| !installed(name, version))
        .map(|(name, version)| format!("{name}@{version}"))
        .collect();
    if !missing.is_empty() {
        let out = Command::new("npm")
            .args(["install", "--no-audit", "--no-fund", "--silent", "--prefix"])
            .arg(&dir)
            .args(&missing)
            .output()
            .unwrap_or_else(|e| panic!("npm is required by this test and could not be run: {e}"));
        assert!(
            out.status.success(),
            "npm install {} into {} failed (needs the npm registry once): {}",
            missing.join(" "),
            dir.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    drop(lock);
    dir
}

//! Shared by the integration tests: a fresh random iceoryx2 domain swept on
//! drop, and the service binary as a child process whose stderr is kept.

#![allow(dead_code)]

use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sepf_node::{domain_leftovers, is_global_mgmt_segment, remove_domain_leftovers};

/// A random domain for one test; its files are removed on drop, so a failed
/// test leaves nothing for the next run.
pub struct TestDomain {
    pub name: String,
}

impl TestDomain {
    pub fn new(tag: &str) -> Self {
        Self {
            name: format!("sepft_{tag}_{:012x}", rand::random::<u64>() >> 16),
        }
    }

    /// Files of the domain other than iceoryx2's persistent per-domain
    /// counter: what a clean shutdown must not leave.
    pub fn unexpected_leftovers(&self) -> Vec<PathBuf> {
        domain_leftovers(&self.name)
            .expect("listing leftovers")
            .into_iter()
            .filter(|p| !is_global_mgmt_segment(p))
            .collect()
    }

    /// Asserts a clean shutdown left only the counter, sweeps, and asserts
    /// nothing is left at all.
    pub fn assert_clean_then_sweep(&self) {
        assert_eq!(self.unexpected_leftovers(), Vec::<PathBuf>::new());
        remove_domain_leftovers(&self.name).expect("sweep");
        assert_eq!(domain_leftovers(&self.name).unwrap(), Vec::<PathBuf>::new());
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        let _ = remove_domain_leftovers(&self.name);
    }
}

/// A service process; its stderr is collected for assertions and for the
/// failure message. Killed (SIGKILL) on drop if still running.
pub struct Service {
    pub child: Option<Child>,
    pid: u32,
    pub stderr: Arc<Mutex<String>>,
}

impl Service {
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

    pub fn log(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) of our own child, by its pid.
        assert_eq!(unsafe { libc::kill(self.pid() as i32, signal) }, 0);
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

impl Drop for Service {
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

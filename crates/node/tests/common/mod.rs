//! Shared by the integration tests: a fresh random domain per test that is
//! swept on drop, so a failing test does not leave files for the next run.

#![allow(dead_code)]

use sepf_node::{domain_leftovers, is_global_mgmt_segment, remove_domain_leftovers};

pub struct TestDomain {
    pub name: String,
}

impl TestDomain {
    pub fn new(tag: &str) -> Self {
        Self {
            name: format!("sepft_{tag}_{:012x}", rand::random::<u64>() >> 16),
        }
    }

    pub fn leftovers(&self) -> Vec<std::path::PathBuf> {
        domain_leftovers(&self.name).expect("listing leftovers")
    }

    /// Leftovers other than iceoryx2's persistent per-domain counter: what
    /// a clean shutdown must not leave.
    pub fn unexpected_leftovers(&self) -> Vec<std::path::PathBuf> {
        self.leftovers()
            .into_iter()
            .filter(|p| !is_global_mgmt_segment(p))
            .collect()
    }

    /// Asserts a clean shutdown left only the persistent counter, and that
    /// the sweep removes it.
    pub fn assert_clean_then_sweep(&self) {
        assert_eq!(
            self.unexpected_leftovers(),
            Vec::<std::path::PathBuf>::new()
        );
        remove_domain_leftovers(&self.name).expect("sweep");
        assert_eq!(self.leftovers(), Vec::<std::path::PathBuf>::new());
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        let _ = remove_domain_leftovers(&self.name);
    }
}

pub const CHILD_ENV: &str = "SEPF_NODE_TEST_CHILD_DOMAIN";

/// A copy of this test binary running one ignored "child body" test with
/// the domain in [`CHILD_ENV`]; its stdout lines arrive on `lines`.
pub struct ChildProcess {
    pub child: std::process::Child,
    pub lines: std::sync::mpsc::Receiver<String>,
    pub output: std::sync::Arc<std::sync::Mutex<String>>,
}

impl ChildProcess {
    pub fn spawn(test_name: &str, domain: &TestDomain) -> Self {
        use std::io::BufRead;
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                test_name,
                "--ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD_ENV, &domain.name)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        let output = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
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
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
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

    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) of our own child, by pid.
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, signal) }, 0);
    }

    /// Waits for the exit; returns the status and everything it printed.
    pub fn wait(mut self) -> (std::process::ExitStatus, String) {
        let status = self.child.wait().unwrap();
        // Let the reader thread take the last lines.
        while self
            .lines
            .recv_timeout(std::time::Duration::from_millis(200))
            .is_ok()
        {}
        let out = self.output.lock().unwrap().clone();
        (status, out)
    }
}

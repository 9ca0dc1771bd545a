//! Shared by the filter's IPC tests: the real `sepf-filter` binary as a
//! child process, and a peer that plays sensor, operator and dynamics from
//! the test thread (the random domain is `sepf_node::testing::TestDomain`).

#![allow(dead_code)]

use std::io::BufRead;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sepf_msgs::{
    monotonic_ns, CloudHeader, Heartbeat, HeartbeatState, OperatorCommand, Point, VehicleState,
    VelocityReference, COMMAND_FLAG_VALID,
};
use sepf_node::{CloudPublisher, NodeContext, Publisher, Subscriber};

pub use sepf_node::testing::TestDomain;

/// The `sepf-filter` binary running under a test domain.
pub struct FilterProcess {
    pub child: Child,
    pub id: String,
    stderr: Arc<Mutex<String>>,
    pub stats_dir: tempfile::TempDir,
}

impl FilterProcess {
    pub fn spawn(domain: &TestDomain, id: &str, args: &[&str]) -> Self {
        let stats_dir = tempfile::tempdir().unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_sepf-filter"))
            .args(["--domain", &domain.name, "--id", id])
            .args(args)
            .env("SEPF_STATS_DIR", stats_dir.path())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = Arc::new(Mutex::new(String::new()));
        let sink = Arc::clone(&stderr);
        let pipe = child.stderr.take().unwrap();
        let tag = id.to_string();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(pipe).lines() {
                let Ok(line) = line else { break };
                eprintln!("[{tag}] {line}");
                let mut s = sink.lock().unwrap();
                s.push_str(&line);
                s.push('\n');
            }
        });
        Self {
            child,
            id: id.to_string(),
            stderr,
            stats_dir,
        }
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait().unwrap() {
                // Let the stderr thread catch up with the last lines.
                std::thread::sleep(Duration::from_millis(50));
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// SIGTERM, then the exit status (the test fails if it takes > 10 s).
    pub fn terminate(&mut self) -> ExitStatus {
        let pid = libc::pid_t::try_from(self.child.id()).unwrap();
        // SAFETY: plain kill(2) of our own child's pid.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
        match self.wait_timeout(Duration::from_secs(10)) {
            Some(status) => status,
            None => {
                let _ = self.child.kill();
                panic!("no exit within 10 s of SIGTERM:\n{}", self.stderr());
            }
        }
    }

    /// The stats file the process wrote at exit.
    pub fn stats(&self) -> serde_json::Value {
        let path = self
            .stats_dir
            .path()
            .join(format!("{}.{}.json", self.id, self.child.id()));
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e}\n{}", path.display(), self.stderr()));
        serde_json::from_str(&text).unwrap()
    }
}

impl Drop for FilterProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A reference as the test received it.
#[derive(Debug, Clone, Copy)]
pub struct Got {
    pub r: VelocityReference,
    /// Test-side receive time, monotonic ns.
    pub at_ns: u64,
}

/// Sensor, operator and dynamics in one: publishes the filter's inputs and
/// collects its references.
pub struct Peer {
    pub ctx: NodeContext,
    pub clouds: CloudPublisher,
    pub states: Publisher<VehicleState>,
    pub commands: Publisher<OperatorCommand>,
    pub references: Subscriber<VelocityReference>,
    pub beats: Subscriber<Heartbeat>,
    pub got: Vec<Got>,
}

impl Peer {
    pub fn new(domain: &TestDomain) -> Self {
        let ctx = NodeContext::new(&domain.name, "peer").unwrap();
        Self {
            clouds: ctx.cloud_publisher(4096).unwrap(),
            states: ctx.publisher().unwrap(),
            commands: ctx.publisher().unwrap(),
            references: ctx.subscriber().unwrap(),
            beats: ctx.subscriber().unwrap(),
            got: Vec::new(),
            ctx,
        }
    }

    /// Waits for a `Ready` heartbeat of `id`.
    pub fn wait_ready(&mut self, process: &mut FilterProcess, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            let mut ready = false;
            self.beats
                .for_each(|b| {
                    ready |= b.msg.process_id_str() == Some(process.id.as_str())
                        && b.msg.state() == Ok(HeartbeatState::Ready);
                })
                .unwrap();
            if ready {
                return;
            }
            if let Some(status) = process.child.try_wait().unwrap() {
                panic!(
                    "filter exited with {status} before ready:\n{}",
                    process.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        panic!("filter not ready within {timeout:?}:\n{}", process.stderr());
    }

    /// Publishes a cloud stamped `stamp_taken_ns` (0: now); returns its seq.
    pub fn cloud_at(&self, points: &[Point], stamp_taken_ns: u64) -> u64 {
        let stamp = if stamp_taken_ns == 0 {
            monotonic_ns()
        } else {
            stamp_taken_ns
        };
        self.clouds
            .publish_from_slice(
                CloudHeader {
                    stamp_taken_ns: stamp,
                    ..Default::default()
                },
                points,
            )
            .unwrap()
    }

    pub fn cloud(&self, points: &[Point]) -> u64 {
        self.cloud_at(points, 0)
    }

    pub fn state(&self, v: [f32; 3]) -> u64 {
        self.states
            .publish(VehicleState {
                stamp_taken_ns: monotonic_ns(),
                orientation: [0.0, 0.0, 0.0, 1.0],
                velocity_body: v,
                clearance_m: f32::NAN,
                reference_seq: sepf_msgs::NO_SEQ,
                ..Default::default()
            })
            .unwrap()
    }

    pub fn command(&self, v: [f32; 3], yaw_rate: f32, deadman: bool) -> u64 {
        self.commands
            .publish(OperatorCommand {
                stamp_taken_ns: monotonic_ns(),
                v_in: v,
                yaw_rate,
                flags: if deadman { COMMAND_FLAG_VALID } else { 0 },
                ..Default::default()
            })
            .unwrap()
    }

    /// Collects what arrived into `got`; returns how many.
    pub fn collect(&mut self) -> usize {
        let mut n = 0;
        let got = &mut self.got;
        self.references
            .for_each(|r| {
                got.push(Got {
                    r: r.msg,
                    at_ns: r.received_ns,
                });
                n += 1;
            })
            .unwrap();
        n
    }

    /// Runs `tick(self, k)` every 10 ms for `duration` (k = tick number
    /// from 0), collecting references in between.
    pub fn pump(&mut self, duration: Duration, tick: impl FnMut(&Self, u64)) {
        self.pump_until(duration, tick, |_| false);
    }

    /// [`Self::pump`] that also stops as soon as `done` holds for the
    /// references received so far: a test that needs `n` of something waits
    /// for them (up to `duration`) instead of counting what a fixed time
    /// gave on a loaded machine.
    pub fn pump_until(
        &mut self,
        duration: Duration,
        mut tick: impl FnMut(&Self, u64),
        done: impl Fn(&[Got]) -> bool,
    ) {
        let start = Instant::now();
        let mut k = 0;
        while start.elapsed() < duration && !done(&self.got) {
            tick(self, k);
            k += 1;
            let next = start + Duration::from_millis(10 * k);
            while Instant::now() < next {
                self.collect();
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        self.collect();
    }

    /// References received since index `from`.
    pub fn since(&self, from: usize) -> &[Got] {
        &self.got[from..]
    }
}

/// A wall `x` m ahead: 41 x 41 points over 4 m x 4 m.
pub fn wall(x: f32) -> Vec<Point> {
    (-20..=20)
        .flat_map(|i| (-20..=20).map(move |j| Point::new(x, i as f32 * 0.1, j as f32 * 0.1)))
        .collect()
}

//! When each frame goes out: a pure state machine over the monotonic clock
//! (no IPC), so the timing rules are unit-tested on an injected clock.

/// Which frame goes out when: a pure state machine over the monotonic
/// clock, so the timing rules are unit-tested without IPC.
#[derive(Debug, Clone)]
pub struct Schedule {
    gaps_ns: Vec<u64>,
    next: usize,
    due_ns: u64,
    sent: u64,
    once: bool,
}

/// What [`Schedule::poll`] says to do now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Send frame `index`, stamped `stamp_ns` (its scheduled time).
    Send {
        /// The frame.
        index: usize,
        /// Scheduled time, monotonic ns.
        stamp_ns: u64,
    },
    /// Nothing due yet.
    Wait,
    /// `--once` and every frame went out.
    Done,
}

impl Schedule {
    /// Starts with frame 0 due at `start_ns`.
    pub fn new(gaps_ns: Vec<u64>, once: bool, start_ns: u64) -> Self {
        Self {
            gaps_ns,
            next: 0,
            due_ns: start_ns,
            sent: 0,
            once,
        }
    }

    /// At `now_ns`: the frame to send, if one is due. At most one per call
    /// (latest wins downstream, so a burst would only be dropped); when the
    /// loop fell behind by more than a gap, the schedule restarts from now
    /// instead of catching up.
    pub fn poll(&mut self, now_ns: u64) -> Step {
        let n = self.gaps_ns.len();
        if n == 0 || (self.once && self.sent >= n as u64) {
            return Step::Done;
        }
        if now_ns < self.due_ns {
            return Step::Wait;
        }
        let index = self.next;
        let stamp_ns = self.due_ns;
        self.sent += 1;
        self.next = (index + 1) % n;
        self.due_ns = self.due_ns.saturating_add(self.gaps_ns[index]);
        if self.due_ns < now_ns {
            self.due_ns = now_ns;
        }
        Step::Send { index, stamp_ns }
    }

    /// Clouds handed out so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

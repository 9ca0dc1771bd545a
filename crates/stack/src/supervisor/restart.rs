//! The restart policy: whether a process that ended starts again, and after
//! how long. `never`, `on-failure` (any end but exit 0, a hang or a start
//! timeout) or `always`; at most `max` restarts within `window_s`, each
//! after a doubling backoff from `backoff_ms[0]` up to `backoff_ms[1]`.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::config::{Restart, RestartPolicy};

/// What follows the end of a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Decision {
    /// Not restarted: it ended well and its policy restarts only failures.
    Ended,
    /// Not restarted: it failed and its policy is `never`.
    NotRestarted,
    /// Not restarted: it failed `max` times within the window.
    OverLimit,
    /// Restarted after `delay`; `attempt` counts every restart so far.
    Restart {
        /// Restarts of this process, this one included.
        attempt: u32,
        /// The backoff before it.
        delay: Duration,
    },
}

/// The restarts of one process.
#[derive(Debug, Default)]
pub(super) struct RestartHistory {
    /// Instants of the restarts within the window.
    recent: VecDeque<Instant>,
    /// Every restart so far.
    pub restarts: u32,
}

impl RestartHistory {
    /// Decides, at `now`, what follows an end (`failure`: not exit 0) under
    /// `policy`, and records a restart when there is one.
    pub(super) fn decide(&mut self, policy: &Restart, failure: bool, now: Instant) -> Decision {
        let restart = match policy.policy {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => failure,
            RestartPolicy::Always => true,
        };
        if !restart {
            return if failure {
                Decision::NotRestarted
            } else {
                Decision::Ended
            };
        }
        let window = Duration::from_secs(policy.window_s);
        while self
            .recent
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            self.recent.pop_front();
        }
        if self.recent.len() as u32 >= policy.max {
            return Decision::OverLimit;
        }
        let [first, largest] = policy.backoff_ms;
        let shift = (self.recent.len() as u32).min(20);
        let delay = Duration::from_millis(first.saturating_mul(1u64 << shift).min(largest));
        self.recent.push_back(now);
        self.restarts += 1;
        Decision::Restart {
            attempt: self.restarts,
            delay,
        }
    }
}

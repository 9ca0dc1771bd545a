//! Heartbeats on `stack/health`, sent from the main loop so a stuck loop
//! stops beating, carrying the process's per-topic loss counters.

use core::cell::{Cell, RefCell};
use std::rc::Rc;

use sepf_msgs::{
    encode_process_id, monotonic_ns, Heartbeat, HeartbeatState, TopicId, HEARTBEAT_FLAG_DEGRADED,
    HEARTBEAT_TOPIC_SLOTS, PROCESS_ID_LEN,
};

use crate::ports::{CloudSubscriber, Message, PortError, PublishError, Publisher, Subscriber};
use crate::seq::SeqTracker;
use crate::NodeContext;

/// Sends this process's [`Heartbeat`]s. Usually owned by an
/// [`crate::EventLoop`], which beats at a fixed period.
pub struct HeartbeatPublisher {
    publisher: Publisher<Heartbeat>,
    process_id: [u8; PROCESS_ID_LEN],
    pid: u32,
    state: Cell<HeartbeatState>,
    degraded: Cell<bool>,
    tracked: RefCell<Vec<(TopicId, Rc<Cell<SeqTracker>>)>>,
}

impl core::fmt::Debug for HeartbeatPublisher {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("HeartbeatPublisher")
            .field("state", &self.state.get())
            .field("degraded", &self.degraded.get())
            .finish_non_exhaustive()
    }
}

impl HeartbeatPublisher {
    /// A heartbeat publisher for `ctx`'s process, in state `Starting`.
    pub fn new(ctx: &NodeContext) -> Result<Self, PortError> {
        Ok(Self {
            publisher: ctx.publisher::<Heartbeat>()?,
            // NodeContext::new validated the id against the same rule.
            process_id: encode_process_id(ctx.process_id()).unwrap_or([0; PROCESS_ID_LEN]),
            pid: std::process::id(),
            state: Cell::new(HeartbeatState::Starting),
            degraded: Cell::new(false),
            tracked: RefCell::new(Vec::new()),
        })
    }

    /// Sets the state the next beats report.
    pub fn set_state(&self, state: HeartbeatState) {
        self.state.set(state);
    }

    /// The state the next beats report.
    pub fn state(&self) -> HeartbeatState {
        self.state.get()
    }

    /// Reports that a fail-safe is active (or no longer is).
    pub fn set_degraded(&self, degraded: bool) {
        self.degraded.set(degraded);
    }

    /// Includes `subscriber`'s received/lost counters in every beat (setup
    /// time: allocates once).
    pub fn track<T: Message>(&self, subscriber: &Subscriber<T>) {
        self.tracked
            .borrow_mut()
            .push((T::TOPIC.id, subscriber.shared_tracker()));
    }

    /// Includes the cloud subscriber's counters in every beat.
    pub fn track_cloud(&self, subscriber: &CloudSubscriber) {
        self.tracked
            .borrow_mut()
            .push((TopicId::SensorPoints, subscriber.shared_tracker()));
    }

    /// Sends one beat; `stamp_taken_ns` is the start of the loop iteration
    /// that sends it. Returns its `seq`.
    pub fn beat(&self, loop_count: u64, stamp_taken_ns: u64) -> Result<u64, PublishError> {
        let mut received = [0u64; HEARTBEAT_TOPIC_SLOTS];
        let mut lost = [0u64; HEARTBEAT_TOPIC_SLOTS];
        for (id, tracker) in self.tracked.borrow().iter() {
            let stats = tracker.get().stats();
            received[id.index()] += stats.received;
            lost[id.index()] += stats.lost;
        }
        self.publisher.publish(Heartbeat {
            stamp_taken_ns,
            loop_count,
            received,
            lost,
            pid: self.pid,
            state: self.state.get() as u32,
            process_id: self.process_id,
            flags: if self.degraded.get() {
                HEARTBEAT_FLAG_DEGRADED
            } else {
                0
            },
            ..Default::default()
        })
    }

    /// Sends a beat stamped now.
    pub fn beat_now(&self, loop_count: u64) -> Result<u64, PublishError> {
        self.beat(loop_count, monotonic_ns())
    }
}

//! The main loop of every service: an iceoryx2 `WaitSet` with listeners
//! (notifications), deadlines (staleness) and intervals (fixed rates).
//!
//! Waiting in the `WaitSet` is also what makes SIGINT/SIGTERM end a process
//! cleanly: iceoryx2 handles those signals only while the process waits in a
//! `WaitSet` (or `Node::wait`), so a service must never block anywhere else;
//! callbacks do their work and return.

use core::cell::Cell;
use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{
    CallbackProgression, SignalHandlingMode, WaitSet, WaitSetAttachmentId, WaitSetBuilder,
    WaitSetGuard,
};
use iceoryx2::waitset::{
    WaitSetAttachmentError, WaitSetCreateError, WaitSetRunError, WaitSetRunResult,
};
use sepf_msgs::{monotonic_ns, HeartbeatState};

use crate::heartbeat::HeartbeatPublisher;
use crate::ports::{CloudSubscriber, HasListener, Message, PortError, PublishError, Subscriber};
use crate::{Ipc, NodeContext};

/// What a callback wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep running.
    Continue,
    /// Leave the loop ([`LoopExit::Stopped`]).
    Stop,
}

/// Why [`EventLoop::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopExit {
    /// SIGINT or SIGTERM.
    TerminationRequested,
    /// A callback returned [`Flow::Stop`].
    Stopped,
}

impl LoopExit {
    /// The process exit status for this exit: [`crate::exit_code::OK`] for
    /// both, since a signal is the normal way to stop a service (the
    /// supervisor tells its own SIGTERM from a crash by the status).
    pub const fn exit_code(self) -> i32 {
        crate::exit_code::OK
    }
}

/// The main loop failed.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// The `WaitSet` could not be created.
    #[error("cannot create the WaitSet: {0:?}")]
    Create(WaitSetCreateError),
    /// Attaching a listener, deadline or interval failed.
    #[error("cannot attach to the WaitSet: {0:?}")]
    Attach(WaitSetAttachmentError),
    /// Waiting failed (e.g. nothing attached).
    #[error("WaitSet wait failed: {0:?}")]
    Run(WaitSetRunError),
    /// The heartbeat publisher could not be created.
    #[error(transparent)]
    HeartbeatPort(#[from] PortError),
    /// Sending a heartbeat failed.
    #[error("heartbeat failed: {0}")]
    Heartbeat(PublishError),
}

/// One attached source of wake-ups. Keep it alive as long as it should
/// wake the loop (dropping it detaches).
pub struct Attachment<'w, 'a> {
    guard: WaitSetGuard<'w, 'a, Ipc>,
    listener: Option<&'a Listener<Ipc>>,
}

impl core::fmt::Debug for Attachment<'_, '_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Attachment")
            .field("has_listener", &self.listener.is_some())
            .finish_non_exhaustive()
    }
}

/// The reason for one callback: which attachment woke the loop.
pub struct Wake<'i> {
    id: &'i WaitSetAttachmentId<Ipc>,
}

impl core::fmt::Debug for Wake<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Wake").finish_non_exhaustive()
    }
}

impl Wake<'_> {
    /// Whether `attachment` (its listener notified, or its interval ticked)
    /// caused this wake-up. For a listener it also drains the listener's
    /// pending events, so the loop does not fire again for them; read the
    /// subscriber afterwards (its `take_latest`/`for_each` drain too).
    pub fn fired(&self, attachment: &Attachment<'_, '_>) -> bool {
        let fired = self.id.has_event_from(&attachment.guard);
        if fired {
            if let Some(listener) = attachment.listener {
                // A failed drain only means the loop wakes once more.
                let _ = listener.try_wait(|_| {});
            }
        }
        fired
    }

    /// Whether `attachment`'s deadline passed with no notification: its
    /// input is stale. Fires once per missed deadline period.
    pub fn missed_deadline(&self, attachment: &Attachment<'_, '_>) -> bool {
        self.id.has_missed_deadline(&attachment.guard)
    }
}

/// A service's main loop: attach listeners, deadlines and intervals, then
/// [`run`](Self::run). Optionally beats on `stack/health` at a fixed period
/// from inside the loop.
pub struct EventLoop {
    waitset: WaitSet<Ipc>,
    heartbeat: Option<(HeartbeatPublisher, Duration)>,
    next_beat_ns: Cell<u64>,
    loop_count: Cell<u64>,
}

impl core::fmt::Debug for EventLoop {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EventLoop")
            .field("attachments", &self.waitset.len())
            .field("loop_count", &self.loop_count.get())
            .finish_non_exhaustive()
    }
}

fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl EventLoop {
    /// A loop without heartbeats (tests, tools).
    pub fn new() -> Result<Self, LoopError> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(LoopError::Create)?;
        Ok(Self {
            waitset,
            heartbeat: None,
            next_beat_ns: Cell::new(0),
            loop_count: Cell::new(0),
        })
    }

    /// A loop that publishes a heartbeat every `period` (the first at once,
    /// state `Starting` until [`set_ready`](Self::set_ready), a last one with
    /// `Stopping` when the loop ends).
    pub fn with_heartbeat(ctx: &NodeContext, period: Duration) -> Result<Self, LoopError> {
        let mut event_loop = Self::new()?;
        event_loop.heartbeat = Some((HeartbeatPublisher::new(ctx)?, period));
        Ok(event_loop)
    }

    /// The heartbeat publisher, when there is one.
    pub fn heartbeat(&self) -> Option<&HeartbeatPublisher> {
        self.heartbeat.as_ref().map(|(h, _)| h)
    }

    /// Reports `Ready` in the following heartbeats.
    pub fn set_ready(&self) {
        if let Some(h) = self.heartbeat() {
            h.set_state(HeartbeatState::Ready);
        }
    }

    /// Reports a fail-safe as active (or not) in the following heartbeats.
    pub fn set_degraded(&self, degraded: bool) {
        if let Some(h) = self.heartbeat() {
            h.set_degraded(degraded);
        }
    }

    /// Includes the subscriber's loss counters in the heartbeats.
    pub fn track<T: Message>(&self, subscriber: &Subscriber<T>) {
        if let Some(h) = self.heartbeat() {
            h.track(subscriber);
        }
    }

    /// Includes the cloud subscriber's loss counters in the heartbeats.
    pub fn track_cloud(&self, subscriber: &CloudSubscriber) {
        if let Some(h) = self.heartbeat() {
            h.track_cloud(subscriber);
        }
    }

    /// Main-loop iterations so far (one per wake-up).
    pub fn loop_count(&self) -> u64 {
        self.loop_count.get()
    }

    /// Wakes the loop when the port's publisher notifies.
    pub fn attach<'w, 'a>(
        &'w self,
        port: &'a impl HasListener,
    ) -> Result<Attachment<'w, 'a>, LoopError> {
        self.attach_listener(port.listener())
    }

    /// Wakes the loop on notifications, and reports a missed deadline when
    /// none came for `deadline` (staleness of that input).
    pub fn attach_deadline<'w, 'a>(
        &'w self,
        port: &'a impl HasListener,
        deadline: Duration,
    ) -> Result<Attachment<'w, 'a>, LoopError> {
        let listener = port.listener();
        let guard = self
            .waitset
            .attach_deadline(listener, deadline)
            .map_err(LoopError::Attach)?;
        Ok(Attachment {
            guard,
            listener: Some(listener),
        })
    }

    /// Wakes the loop on a raw iceoryx2 listener's notifications (e.g. a
    /// supervisor watching an event service directly).
    pub fn attach_listener<'w, 'a>(
        &'w self,
        listener: &'a Listener<Ipc>,
    ) -> Result<Attachment<'w, 'a>, LoopError> {
        let guard = self
            .waitset
            .attach_notification(listener)
            .map_err(LoopError::Attach)?;
        Ok(Attachment {
            guard,
            listener: Some(listener),
        })
    }

    /// Wakes the loop every `interval` (fixed rate).
    pub fn attach_interval(
        &self,
        interval: Duration,
    ) -> Result<Attachment<'_, 'static>, LoopError> {
        let guard = self
            .waitset
            .attach_interval(interval)
            .map_err(LoopError::Attach)?;
        Ok(Attachment {
            guard,
            listener: None,
        })
    }

    fn beat_if_due(&self, now_ns: u64) -> Result<(), LoopError> {
        if let Some((heartbeat, period)) = &self.heartbeat {
            if now_ns >= self.next_beat_ns.get() {
                heartbeat
                    .beat(self.loop_count.get(), now_ns)
                    .map_err(LoopError::Heartbeat)?;
                self.next_beat_ns
                    .set(now_ns.saturating_add(duration_ns(*period)));
            }
        }
        Ok(())
    }

    fn time_to_next_beat(&self) -> Duration {
        match &self.heartbeat {
            Some(_) => Duration::from_nanos(self.next_beat_ns.get().saturating_sub(monotonic_ns())),
            None => Duration::MAX,
        }
    }

    /// Waits and calls `on_wake` once per attachment that woke the loop,
    /// until SIGINT/SIGTERM or a callback returns [`Flow::Stop`]. Other
    /// signals (e.g. SIGCHLD in the supervisor) only interrupt the wait and
    /// the loop goes on. Heartbeats are sent between wake-ups.
    pub fn run<F: FnMut(&Wake<'_>) -> Flow>(&self, mut on_wake: F) -> Result<LoopExit, LoopError> {
        let exit = loop {
            self.beat_if_due(monotonic_ns())?;
            let mut stop = false;
            let result = self.waitset.wait_and_process_once_with_timeout(
                |id| {
                    let wake = Wake { id: &id };
                    match on_wake(&wake) {
                        Flow::Continue => CallbackProgression::Continue,
                        Flow::Stop => {
                            stop = true;
                            CallbackProgression::Stop
                        }
                    }
                },
                self.time_to_next_beat(),
            );
            self.loop_count.set(self.loop_count.get() + 1);
            match result.map_err(LoopError::Run)? {
                WaitSetRunResult::TerminationRequest => break LoopExit::TerminationRequested,
                WaitSetRunResult::StopRequest => break LoopExit::Stopped,
                WaitSetRunResult::Interrupt | WaitSetRunResult::AllEventsHandled => {
                    if stop {
                        break LoopExit::Stopped;
                    }
                }
            }
        };
        if let Some((heartbeat, _)) = &self.heartbeat {
            heartbeat.set_state(HeartbeatState::Stopping);
            heartbeat
                .beat_now(self.loop_count.get())
                .map_err(LoopError::Heartbeat)?;
        }
        Ok(exit)
    }
}

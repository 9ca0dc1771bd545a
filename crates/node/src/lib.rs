//! What every sepf service shares: the iceoryx2 node under the stack's domain,
//! typed ports paired with their twin event services, the `WaitSet` main
//! loop (notifications, deadlines, intervals, clean exit on SIGINT/SIGTERM),
//! heartbeats, seq-gap (loss) tracking and the leftover-file cleanup tests
//! use; around a service's own logic, the argument checks, exit statuses,
//! stats file and `main` flow they all share ([`service`]); logging with
//! levels and once-then-counted repeats ([`logging`]); and, with the
//! `testing` feature (dev-dependencies only), the integration tests' support
//! (`testing`).
//!
//! Threading: iceoryx2 `ipc::Service` ports are not `Send`, and the types
//! here hold them, so they stay on the thread that made them (they use `Cell`
//! for their counters for the same reason). Compute may go to other threads;
//! ports do not.
//!
//! A typical service:
//! ```no_run
//! use std::time::Duration;
//! use sepf_msgs::{OperatorCommand, VelocityReference};
//! use sepf_node::{EventLoop, Flow, NodeContext};
//!
//! let ctx = NodeContext::new("sepf_demo", "filter")?;
//! let commands = ctx.subscriber::<OperatorCommand>()?;
//! let references = ctx.publisher::<VelocityReference>()?;
//! let event_loop = EventLoop::with_heartbeat(&ctx, Duration::from_millis(100))?;
//! event_loop.track(&commands);
//! let command_wake = event_loop.attach_deadline(&commands, Duration::from_millis(500))?;
//! let tick = event_loop.attach_interval(Duration::from_millis(10))?;
//! event_loop.set_ready();
//! let exit = event_loop.run(|wake| {
//!     if wake.fired(&command_wake) {
//!         let _newest = commands.take_latest();
//!     }
//!     if wake.missed_deadline(&command_wake) { /* treat as v_in = 0 */ }
//!     if wake.fired(&tick) {
//!         let _ = references.publish(VelocityReference::default());
//!     }
//!     Flow::Continue
//! })?;
//! std::process::exit(exit.exit_code());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#[cfg(feature = "testing")]
pub mod alloc_counter;
mod census;
mod cleanup;
mod context;
mod event_loop;
mod heartbeat;
pub mod logging;
mod ports;
mod seq;
pub mod service;
mod staleness;
pub mod stats;
#[cfg(feature = "testing")]
pub mod testing;

pub use census::{
    cleanup_dead_nodes_of, domain_config, domain_nodes, nodes_in_use, release_unused_counter,
    CensusError, DomainNode, Liveness,
};
pub use cleanup::{
    domain_leftovers, is_global_mgmt_segment, remove_domain_leftovers, GLOBAL_MGMT_SUFFIX, SHM_DIR,
};
pub use context::{Ipc, NodeContext, NodeContextError};
pub use event_loop::{Attachment, EventLoop, Flow, LoopError, LoopExit, Wake};
pub use heartbeat::HeartbeatPublisher;
pub use ports::{
    with_event_qos, with_pubsub_qos, CloudPublisher, CloudSample, CloudSubscriber, HasListener,
    Message, PortError, PortErrorKind, ProducerId, PublishError, Publisher, Received, Subscriber,
    TakeError,
};
pub use sepf_msgs::{age_ns, is_stale};
pub use seq::{SeqEvent, SeqStats, SeqTracker};
pub use staleness::exit_code;

/// Re-exported so services need not depend on iceoryx2 for these.
pub use iceoryx2::node::CleanupState;
pub use iceoryx2::prelude::AllocationStrategy;

//! Liveness over iceoryx2: the supervisor's own node in the stack's domain,
//! subscribed to `stack/health`. Waiting happens in `Node::wait`, so SIGINT
//! and SIGTERM reach the supervisor as a clean stop request.

use crate::supervisor::{Beat, HealthSource, WaitOutcome};
use iceoryx2::node::NodeWaitFailure;
use sepf_msgs::{Heartbeat, HeartbeatState};
use sepf_node::{NodeContext, NodeContextError, PortError, Subscriber};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::time::Duration;

/// The newest heartbeat of every process incarnation, keyed by
/// `(process id, pid)`: its loss counters survive the process.
pub type BeatLog = Rc<RefCell<BTreeMap<(String, u32), Heartbeat>>>;

/// Why the supervisor's health port could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum HealthError {
    /// The supervisor's iceoryx2 node could not be created.
    #[error(transparent)]
    Node(#[from] NodeContextError),
    /// `stack/health` could not be subscribed to (e.g. a peer that made it
    /// with another contract).
    #[error("cannot subscribe to stack/health: {0}")]
    Port(#[from] PortError),
}

/// Work run on the supervisor's thread after every wait.
type TickHook = Box<dyn FnMut(&NodeContext)>;

/// Heartbeats of every process of the domain.
pub struct IpcHealth {
    beats: Subscriber<Heartbeat>,
    /// Extra work done after each wait (e.g. the `sepf up` monitor draining
    /// its own subscribers); it runs on the supervisor's thread.
    on_tick: Option<TickHook>,
    log: BeatLog,
    /// Last, so it drops after the ports made from it.
    ctx: NodeContext,
}

impl IpcHealth {
    /// The supervisor's node (`process_id`, e.g. "supervisor") in `domain`.
    pub fn new(domain: &str, process_id: &str) -> Result<IpcHealth, HealthError> {
        let ctx = NodeContext::new(domain, process_id)?;
        let beats = ctx.subscriber::<Heartbeat>()?;
        Ok(IpcHealth {
            beats,
            on_tick: None,
            log: BeatLog::default(),
            ctx,
        })
    }

    /// The node, to create more ports on the supervisor's thread.
    pub fn context(&self) -> &NodeContext {
        &self.ctx
    }

    /// The newest heartbeat of every process incarnation seen so far.
    pub fn beat_log(&self) -> BeatLog {
        Rc::clone(&self.log)
    }

    /// Runs `f` after every wait.
    pub fn set_on_tick(&mut self, f: impl FnMut(&NodeContext) + 'static) {
        self.on_tick = Some(Box::new(f));
    }
}

impl HealthSource for IpcHealth {
    fn wait(&mut self, timeout: Duration) -> WaitOutcome {
        let outcome = match self.ctx.node().wait(timeout) {
            Err(NodeWaitFailure::TerminationRequest) => WaitOutcome::Terminate,
            _ => WaitOutcome::Tick,
        };
        if let Some(f) = self.on_tick.as_mut() {
            f(&self.ctx);
        }
        outcome
    }

    fn drain(&mut self, out: &mut Vec<Beat>) {
        let _ = self.beats.for_each(|r| {
            let hb = r.msg;
            if let Some(id) = hb.process_id_str() {
                self.log.borrow_mut().insert((id.to_string(), hb.pid), hb);
                out.push(Beat {
                    process_id: id.to_string(),
                    pid: hb.pid,
                    ready: hb.state() == Ok(HeartbeatState::Ready),
                });
            }
        });
    }

    fn cleanup_dead(&mut self) {
        let _ = self.ctx.cleanup_dead_nodes();
    }
}

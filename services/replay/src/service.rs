//! The replay's loop over iceoryx2: on every tick, ask the [`Schedule`]
//! whether a frame is due and publish it. Everything waits in the node
//! crate's `EventLoop`, so SIGINT/SIGTERM end it cleanly.

use sepf_msgs::{monotonic_ns, CloudHeader, FRAME_BODY_FLU};
use sepf_node::service::{open_node, LoopFailure, ServiceFailure, SetupError};
use sepf_node::{
    exit_code, CloudPublisher, EventLoop, Flow, LoopExit, NodeContextError, PublishError,
};

use crate::config::Plan;
use crate::schedule::{Schedule, Step};

/// The replay could not run; each kind has its exit status
/// ([`ServiceError::exit_code`]). No input errors: [`crate::plan`] checked
/// them all.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The iceoryx2 node could not be created (exit 3).
    #[error("setup: node: {0}")]
    Node(#[source] NodeContextError),
    /// The cloud port or the event loop could not be set up (exit 3).
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// Publishing a frame failed (exit 1).
    #[error("runtime: sensor/points ({frame}): {source}")]
    Publish {
        /// Where the frame came from.
        frame: String,
        /// Why.
        #[source]
        source: PublishError,
    },
    /// The event loop failed while running (exit 1).
    #[error(transparent)]
    Loop(#[from] LoopFailure),
}

impl ServiceError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::Node(_) | Self::Setup(_) => exit_code::SETUP,
            Self::Publish { .. } | Self::Loop(_) => exit_code::FAILURE,
        }
    }
}

impl ServiceFailure for ServiceError {
    fn exit_code(&self) -> i32 {
        ServiceError::exit_code(self)
    }
}

/// The replay between wake-ups: the plan and where its schedule stands.
/// [`ReplayLoop::on_tick`] is the loop body [`run`] calls.
pub struct ReplayLoop<'p> {
    plan: &'p Plan,
    schedule: Schedule,
}

impl<'p> ReplayLoop<'p> {
    /// The plan's first frame due at `start_ns`.
    pub fn new(plan: &'p Plan, start_ns: u64) -> Self {
        Self {
            plan,
            schedule: Schedule::new(plan.gaps_ns.clone(), plan.once, start_ns),
        }
    }

    /// One tick at `now_ns`: publishes the frame due, if any; whether to go
    /// on (`Flow::Stop` once `--once` sent every frame).
    pub fn on_tick(&mut self, clouds: &CloudPublisher, now_ns: u64) -> Result<Flow, ServiceError> {
        match self.schedule.poll(now_ns) {
            Step::Wait => Ok(Flow::Continue),
            Step::Done => Ok(Flow::Stop),
            Step::Send { index, stamp_ns } => {
                let header = CloudHeader {
                    stamp_taken_ns: stamp_ns,
                    sensor_id: self.plan.sensor_id,
                    frame: FRAME_BODY_FLU,
                    ..Default::default()
                };
                clouds
                    .publish_from_slice(header, &self.plan.frames[index])
                    .map_err(|source| ServiceError::Publish {
                        frame: self.plan.names[index].clone(),
                        source,
                    })?;
                Ok(Flow::Continue)
            }
        }
    }

    /// Clouds sent so far.
    pub fn sent(&self) -> u64 {
        self.schedule.sent()
    }
}

/// Publishes the plan until SIGINT/SIGTERM (or, with `--once`, the last
/// frame). Returns the clouds sent and why it stopped (`None`: a signal
/// during setup). Never blocks outside the `EventLoop`.
pub fn run(plan: &Plan) -> Result<(u64, Option<LoopExit>), ServiceError> {
    let identity = &plan.identity;
    let Some(ctx) = open_node(&identity.domain, &identity.id).map_err(ServiceError::Node)? else {
        return Ok((0, None));
    };
    let clouds = ctx
        .cloud_publisher(plan.max_points)
        .map_err(SetupError::port(sepf_msgs::SENSOR_POINTS.service))?;
    let setup = SetupError::event_loop;
    let event_loop =
        EventLoop::with_heartbeat(&ctx, identity.heartbeat).map_err(setup("event loop"))?;
    let tick = event_loop
        .attach_interval(plan.tick)
        .map_err(setup("attach interval"))?;
    let mut replay = ReplayLoop::new(plan, monotonic_ns());
    let mut fatal = None;
    event_loop.set_ready();
    tracing::info!(
        "started: domain {} id {}: {} frame(s), largest {} points, {}",
        identity.domain,
        identity.id,
        plan.frames.len(),
        plan.max_points,
        if plan.once { "once" } else { "looped" }
    );
    let exit = event_loop
        .run(|wake| {
            if !wake.fired(&tick) {
                return Flow::Continue;
            }
            replay.on_tick(&clouds, monotonic_ns()).unwrap_or_else(|e| {
                fatal = Some(e);
                Flow::Stop
            })
        })
        .map_err(LoopFailure::Loop)?;
    if let Some(e) = fatal {
        return Err(e);
    }
    Ok((replay.sent(), Some(exit)))
}

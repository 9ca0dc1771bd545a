//! The operator's main loop: a WaitSet interval at the publishing rate;
//! each tick polls the source and publishes what it says.

use core::time::Duration;
use std::path::PathBuf;

use sepf_msgs::{monotonic_ns, OperatorCommand, COMMAND_FLAG_VALID, OPERATOR_COMMAND};
use sepf_node::{
    exit_code, EventLoop, Flow, LoopError, LoopExit, NodeContext, NodeContextError, PortError,
    Publisher,
};
use serde_json::{json, Value};

use crate::config::OperatorConfig;
use crate::source::{CommandSource, PilotCommand};

/// The service could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// iceoryx2 node creation failed.
    #[error("node setup: {0}")]
    Node(NodeContextError),
    /// A port could not be opened (e.g. a peer with another contract).
    #[error("port setup: {0}")]
    Port(#[from] PortError),
    /// The main loop failed.
    #[error("main loop: {0}")]
    Loop(#[from] LoopError),
}

impl ServiceError {
    /// The process exit status: setup failures [`exit_code::SETUP`], loop
    /// failures [`exit_code::FAILURE`].
    pub fn exit_code(&self) -> i32 {
        match self {
            ServiceError::Node(_) | ServiceError::Port(_) => exit_code::SETUP,
            ServiceError::Loop(_) => exit_code::FAILURE,
        }
    }
}

/// How a run ended, with its stats document.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Why the loop ended (`None`: a signal arrived during setup).
    pub exit: Option<LoopExit>,
    /// The stats document (also written to `$SEPF_STATS_DIR`).
    pub stats: Value,
}

/// The operator's message for `pilot`, taken at `taken_ns` (monotonic).
pub fn to_message(pilot: &PilotCommand, taken_ns: u64) -> OperatorCommand {
    OperatorCommand {
        seq: 0,
        stamp_taken_ns: taken_ns,
        stamp_published_ns: 0,
        v_in: pilot.v_in.to_array(),
        yaw_rate: pilot.yaw_rate,
        flags: if pilot.deadman { COMMAND_FLAG_VALID } else { 0 },
        _reserved: 0,
    }
}

struct Poller {
    start_ns: u64,
    published: u64,
    publish_errors: u64,
    changes: u64,
    last: Option<Option<PilotCommand>>,
    logged_error: bool,
}

impl Poller {
    fn poll(&mut self, source: &mut dyn CommandSource, publisher: &Publisher<OperatorCommand>) {
        let now_ns = monotonic_ns();
        let t = Duration::from_nanos(now_ns.saturating_sub(self.start_ns));
        let pilot = source.command(t);
        if self.last != Some(pilot) {
            self.changes += 1;
            match &pilot {
                Some(p) => eprintln!(
                    "t {:.3} s: v_in [{:.3}, {:.3}, {:.3}] m/s, yaw rate {:.4} rad/s, deadman {}",
                    t.as_secs_f64(),
                    p.v_in.x,
                    p.v_in.y,
                    p.v_in.z,
                    p.yaw_rate,
                    if p.deadman { "held" } else { "released" }
                ),
                None => eprintln!(
                    "t {:.3} s: no input from the {} source: not publishing",
                    t.as_secs_f64(),
                    source.name()
                ),
            }
            self.last = Some(pilot);
        }
        let Some(pilot) = pilot else { return };
        match publisher.publish(to_message(&pilot, now_ns)) {
            Ok(_) => self.published += 1,
            Err(e) => {
                self.publish_errors += 1;
                if !std::mem::replace(&mut self.logged_error, true) {
                    eprintln!(
                        "operator/command: publish failed: {e} (further ones counted in \
                         publish_errors)"
                    );
                }
            }
        }
    }
}

fn write_stats_file(id: &str, doc: &Value) -> std::io::Result<Option<PathBuf>> {
    let Some(dir) = std::env::var_os("SEPF_STATS_DIR") else {
        return Ok(None);
    };
    let dir = PathBuf::from(dir);
    std::fs::create_dir_all(&dir)?;
    let path = dir.join(format!("{id}.{}.json", std::process::id()));
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(doc)?)?;
    std::fs::rename(&tmp, &path)?;
    Ok(Some(path))
}

/// Runs the operator until SIGINT/SIGTERM (or a failure), then writes the
/// stats file (when `SEPF_STATS_DIR` is set) and returns the summary.
///
/// Stats: `{"id", "pid", "received": {}, "lost": {}, "published":
/// {"operator/command": n}, "publish_errors", "changes", "elapsed_s",
/// "loop_count", "config"}`.
pub fn run(mut config: OperatorConfig) -> Result<RunSummary, ServiceError> {
    eprintln!(
        "sepf-operator {}: config {}",
        env!("CARGO_PKG_VERSION"),
        config.to_json()
    );
    let ctx = match NodeContext::new(&config.domain, &config.id) {
        Ok(ctx) => ctx,
        Err(NodeContextError::TerminationRequested) => {
            eprintln!("termination requested during setup");
            return Ok(RunSummary {
                exit: None,
                stats: Value::Null,
            });
        }
        Err(e) => return Err(ServiceError::Node(e)),
    };
    let publisher = ctx.publisher::<OperatorCommand>()?;
    let event_loop = EventLoop::with_heartbeat(&ctx, config.heartbeat)?;
    let tick = event_loop.attach_interval(config.period)?;
    event_loop.set_ready();
    let mut poller = Poller {
        start_ns: monotonic_ns(),
        published: 0,
        publish_errors: 0,
        changes: 0,
        last: None,
        logged_error: false,
    };
    eprintln!("ready: {} clock started", config.source.name());
    let source = config.source.as_mut();
    poller.poll(source, &publisher);
    let exit = event_loop.run(|wake| {
        if wake.fired(&tick) {
            poller.poll(source, &publisher);
        }
        Flow::Continue
    });
    let elapsed_s = (monotonic_ns().saturating_sub(poller.start_ns)) as f64 / 1e9;
    let doc = json!({
        "id": config.id,
        "pid": std::process::id(),
        "received": {},
        "lost": {},
        "published": { OPERATOR_COMMAND.service: poller.published },
        "publish_errors": poller.publish_errors,
        "changes": poller.changes,
        "elapsed_s": elapsed_s,
        "loop_count": event_loop.loop_count(),
        "config": config.to_json(),
    });
    eprintln!(
        "stopping: {} commands published over {elapsed_s:.1} s",
        poller.published
    );
    match write_stats_file(&config.id, &doc) {
        Ok(Some(path)) => eprintln!("stats written to {}", path.display()),
        Ok(None) => {}
        Err(e) => eprintln!("cannot write the stats file: {e}"),
    }
    Ok(RunSummary {
        exit: Some(exit?),
        stats: doc,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn message_carries_the_pilot_command() {
        let m = to_message(
            &PilotCommand {
                v_in: Vec3::new(1.0, -2.0, 0.5),
                yaw_rate: 0.25,
                deadman: true,
            },
            123,
        );
        assert_eq!(m.v_in, [1.0, -2.0, 0.5]);
        assert_eq!(m.yaw_rate, 0.25);
        assert!(m.is_valid());
        assert_eq!(m.stamp_taken_ns, 123);
        assert!(!to_message(&PilotCommand::RELEASED, 0).is_valid());
    }
}

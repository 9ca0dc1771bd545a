//! The operator's main loop: a WaitSet interval at the publishing rate;
//! each tick polls the source (non-blocking) and publishes what it says.
//! With the keyboard source a second interval (20 Hz) redraws the live
//! view from the latest `sensor/points`, `filter/reference` and
//! `vehicle/state`; the terminal is restored on every way out.

use core::time::Duration;
use std::cell::RefCell;
use std::collections::VecDeque;
use std::io::IsTerminal;

use sepf_msgs::{
    monotonic_ns, OperatorCommand, VehicleState, VelocityReference, COMMAND_FLAG_VALID,
    OPERATOR_COMMAND,
};
use sepf_node::service::{open_node, write_stats_file_logged, Report, ServiceFailure};
use sepf_node::{
    exit_code, Attachment, CloudSubscriber, EventLoop, Flow, LoopError, LoopExit, NodeContext,
    NodeContextError, PortError, Publisher, Subscriber, Wake,
};
use serde_json::{json, Value};

use crate::config::{OperatorConfig, ViewOptions};
use crate::source::{CommandSource, InputError, InputFlow, PilotCommand};
use crate::tui::TerminalGuard;
use crate::view::{self, ViewData};

/// The live view's redraw period (20 Hz).
pub const REDRAW: Duration = Duration::from_millis(50);
/// Most points the view draws per cloud.
pub const VIEW_MAX_POINTS: usize = 4000;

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
    /// The terminal could not be set up or drawn to.
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
    /// The input device failed.
    #[error("{0}")]
    Input(#[from] InputError),
}

impl ServiceError {
    /// The process exit status: setup failures [`exit_code::SETUP`], loop
    /// failures [`exit_code::FAILURE`].
    pub fn exit_code(&self) -> i32 {
        match self {
            ServiceError::Node(_) | ServiceError::Port(_) => exit_code::SETUP,
            ServiceError::Loop(_) | ServiceError::Terminal(_) | ServiceError::Input(_) => {
                exit_code::FAILURE
            }
        }
    }
}

impl ServiceFailure for ServiceError {
    fn exit_code(&self) -> i32 {
        ServiceError::exit_code(self)
    }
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

/// Log lines: to stderr, or, while the live view owns a terminal that is
/// also stderr, kept (the newest shown in the view, the last few printed
/// once the terminal is restored).
struct Log {
    capture: bool,
    kept: RefCell<VecDeque<String>>,
    dropped: RefCell<u64>,
}

/// Lines kept while capturing.
const LOG_KEEP: usize = 12;

impl Log {
    fn line(&self, text: String) {
        if !self.capture {
            tracing::info!("{text}");
            return;
        }
        let mut kept = self.kept.borrow_mut();
        if kept.len() == LOG_KEEP {
            kept.pop_front();
            *self.dropped.borrow_mut() += 1;
        }
        kept.push_back(text);
    }

    fn newest(&self) -> Option<String> {
        self.kept.borrow().back().cloned()
    }

    /// Prints what was kept (after the terminal is restored).
    fn flush(&self) {
        let dropped = std::mem::take(&mut *self.dropped.borrow_mut());
        if dropped > 0 {
            tracing::info!("({dropped} earlier log lines of the teleop session not shown)");
        }
        for l in self.kept.borrow_mut().drain(..) {
            tracing::info!("{l}");
        }
    }
}

struct Poller {
    start_ns: u64,
    published: u64,
    publish_errors: u64,
    changes: u64,
    last: Option<Option<PilotCommand>>,
    current: PilotCommand,
    logged_error: bool,
}

impl Poller {
    fn poll(
        &mut self,
        source: &mut dyn CommandSource,
        publisher: &Publisher<OperatorCommand>,
        log: &Log,
    ) -> Result<InputFlow, InputError> {
        let now_ns = monotonic_ns();
        let t = Duration::from_nanos(now_ns.saturating_sub(self.start_ns));
        let flow = source.poll_input(t)?;
        let pilot = source.command(t);
        if self.last != Some(pilot) {
            self.changes += 1;
            log.line(match &pilot {
                Some(p) => format!(
                    "t {:.3} s: v_in [{:.3}, {:.3}, {:.3}] m/s, yaw rate {:.4} rad/s, deadman {}",
                    t.as_secs_f64(),
                    p.v_in.x,
                    p.v_in.y,
                    p.v_in.z,
                    p.yaw_rate,
                    if p.deadman { "held" } else { "released" }
                ),
                None => format!(
                    "t {:.3} s: no input from the {} source: not publishing",
                    t.as_secs_f64(),
                    source.name()
                ),
            });
            self.last = Some(pilot);
        }
        let Some(pilot) = pilot else {
            self.current = PilotCommand::RELEASED;
            return Ok(flow);
        };
        self.current = pilot;
        match publisher.publish(to_message(&pilot, now_ns)) {
            Ok(_) => self.published += 1,
            Err(e) => {
                self.publish_errors += 1;
                if !std::mem::replace(&mut self.logged_error, true) {
                    log.line(format!(
                        "operator/command: publish failed: {e} (further ones counted in \
                         publish_errors)"
                    ));
                }
            }
        }
        Ok(flow)
    }
}

/// The keyboard teleop's terminal and what it shows.
struct LiveView {
    guard: TerminalGuard,
    cloud: CloudSubscriber,
    refs: Subscriber<VelocityReference>,
    states: Subscriber<VehicleState>,
    data: ViewData,
}

impl LiveView {
    /// Takes the newest sample of each topic (drains the buffers).
    fn refresh(&mut self) {
        if let Ok(Some(r)) = self.refs.take_latest() {
            self.data.reference = Some(r);
        }
        if let Ok(Some(s)) = self.states.take_latest() {
            self.data.state = Some(s);
        }
        if let Ok(Some(c)) = self.cloud.take_latest() {
            let range = self.data.range_m * 2.0;
            self.data.cloud =
                view::downsample(c.points(), range, self.data.range_m / 80.0, VIEW_MAX_POINTS);
            self.data.cloud_total = c.points().len();
            self.data.cloud_received_ns = c.received_ns();
        }
    }

    fn draw(
        &mut self,
        pilot: &PilotCommand,
        source_status: &str,
        log: &Log,
    ) -> std::io::Result<()> {
        self.data.message = log.newest();
        let lines = view::status_lines(&self.data, monotonic_ns(), pilot, source_status);
        let data = &self.data;
        self.guard
            .terminal
            .draw(|frame| view::draw(frame, data, &lines, pilot))?;
        Ok(())
    }
}

/// The operator between wake-ups: the source, the `operator/command`
/// publisher, the counters, the log and (keyboard source) the live view.
/// [`OperatorLoop::on_tick`] (poll the source, publish) and
/// [`OperatorLoop::on_redraw`] (the live view) are the loop body [`run`]
/// calls.
pub struct OperatorLoop<'s> {
    source: &'s mut dyn CommandSource,
    publisher: Publisher<OperatorCommand>,
    poller: Poller,
    log: Log,
    live: Option<LiveView>,
    /// What stopped the loop, when something did.
    failure: Option<ServiceError>,
    /// The pilot asked to leave.
    quit: bool,
}

impl<'s> OperatorLoop<'s> {
    /// The operator publishing `source` on `publisher`; with `view`, it
    /// subscribes to what the live view shows and takes the terminal. The
    /// source's clock starts at [`Self::start`].
    pub fn new(
        ctx: &NodeContext,
        publisher: Publisher<OperatorCommand>,
        source: &'s mut dyn CommandSource,
        view: Option<ViewOptions>,
    ) -> Result<Self, ServiceError> {
        let live = match view {
            Some(options) => Some(open_view(ctx, options)?),
            None => None,
        };
        let log = Log {
            capture: live.is_some() && std::io::stderr().is_terminal(),
            kept: RefCell::new(VecDeque::new()),
            dropped: RefCell::new(0),
        };
        if let Some(l) = &live {
            log.line(format!(
                "terminal: {}",
                if l.guard.reports_releases() {
                    "key releases reported (kitty keyboard protocol)"
                } else {
                    "key repeats only (a key is held while its repeats keep coming)"
                }
            ));
        }
        Ok(Self {
            source,
            publisher,
            poller: Poller {
                start_ns: monotonic_ns(),
                published: 0,
                publish_errors: 0,
                changes: 0,
                last: None,
                current: PilotCommand::RELEASED,
                logged_error: false,
            },
            log,
            live,
            failure: None,
            quit: false,
        })
    }

    /// Starts the source's clock now (once the operator is ready).
    pub fn start(&mut self) {
        self.poller.start_ns = monotonic_ns();
        self.log
            .line(format!("ready: {} clock started", self.source.name()));
    }

    /// One publishing tick: reads the source (non-blocking) and publishes
    /// its command, if it has one. `Quit`: the pilot asked to leave; `Err`:
    /// the input device failed.
    pub fn on_tick(&mut self) -> Result<InputFlow, ServiceError> {
        self.poller
            .poll(&mut *self.source, &self.publisher, &self.log)
            .map_err(ServiceError::Input)
    }

    /// One redraw of the live view (nothing without one): takes the newest
    /// samples and draws.
    pub fn on_redraw(&mut self) -> Result<(), ServiceError> {
        if let Some(view) = self.live.as_mut() {
            view.refresh();
            view.draw(&self.poller.current, &self.source.status(), &self.log)?;
        }
        Ok(())
    }

    /// Commands published so far.
    pub fn published(&self) -> u64 {
        self.poller.published
    }

    /// Changes of the pilot's command so far (each one logged).
    pub fn changes(&self) -> u64 {
        self.poller.changes
    }

    /// [`Self::on_tick`] as the event loop sees it: `Stop` on quit or a
    /// device error, which are kept for [`Self::finish`].
    fn tick_flow(&mut self) -> Flow {
        match self.on_tick() {
            Ok(InputFlow::Continue) => Flow::Continue,
            Ok(InputFlow::Quit) => {
                self.quit = true;
                Flow::Stop
            }
            Err(e) => {
                self.failure = Some(e);
                Flow::Stop
            }
        }
    }

    /// One wake-up of the event loop: a publishing tick and/or a redraw.
    fn on_wake(
        &mut self,
        wake: &Wake<'_>,
        tick: &Attachment<'_, '_>,
        redraw: Option<&Attachment<'_, '_>>,
    ) -> Flow {
        if wake.fired(tick) && self.tick_flow() == Flow::Stop {
            return Flow::Stop;
        }
        if let Some(redraw) = redraw {
            if self.live.is_some() && wake.fired(redraw) {
                if let Err(e) = self.on_redraw() {
                    self.failure = Some(e);
                    return Flow::Stop;
                }
            }
        }
        Flow::Continue
    }

    /// Restores the terminal, prints the log lines it kept and says whether
    /// the pilot quit; the counters, and what stopped the loop if anything
    /// failed.
    fn finish(self) -> (Poller, Option<ServiceError>) {
        // The terminal first, so everything below prints on a normal screen.
        drop(self.live);
        self.log.flush();
        if self.quit {
            tracing::info!("the pilot quit (Esc / Ctrl-C)");
        }
        (self.poller, self.failure)
    }
}

/// Runs the operator until SIGINT/SIGTERM (or a failure), then writes the
/// stats file (when `SEPF_STATS_DIR` is set) and returns the summary.
///
/// Stats: `{"id", "pid", "received": {}, "lost": {}, "published":
/// {"operator/command": n}, "publish_errors", "changes", "elapsed_s",
/// "loop_count", "config"}`.
pub fn run(mut config: OperatorConfig) -> Result<Report, ServiceError> {
    tracing::info!(
        "sepf-operator {}: config {}",
        env!("CARGO_PKG_VERSION"),
        config.to_json()
    );
    let Some(ctx) = open_node(&config.domain, &config.id).map_err(ServiceError::Node)? else {
        tracing::info!("termination requested during setup");
        return Ok(Report::setup_interrupted(Value::Null));
    };
    let publisher = ctx.publisher::<OperatorCommand>()?;
    let event_loop = EventLoop::with_heartbeat(&ctx, config.heartbeat)?;
    let tick = event_loop.attach_interval(config.period)?;
    let redraw = match config.view {
        Some(_) => Some(event_loop.attach_interval(REDRAW)?),
        None => None,
    };
    let mut operator = OperatorLoop::new(&ctx, publisher, config.source.as_mut(), config.view)?;
    event_loop.set_ready();
    operator.start();
    let exit = if operator.tick_flow() == Flow::Stop {
        Ok(LoopExit::Stopped)
    } else {
        event_loop.run(|wake| operator.on_wake(wake, &tick, redraw.as_ref()))
    };
    let (poller, failure) = operator.finish();
    let elapsed_s = (monotonic_ns().saturating_sub(poller.start_ns)) as f64 / 1e9;
    let doc = stats_json(&config, &poller, elapsed_s, event_loop.loop_count());
    tracing::info!(
        "stopping: {} commands published over {elapsed_s:.1} s",
        poller.published
    );
    let stats_file = write_stats_file_logged(&config.id, &doc);
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(Report {
        exit: Some(exit?),
        stats: doc,
        stats_file,
    })
}

/// The stats file's content (the fields [`run`] lists).
fn stats_json(config: &OperatorConfig, poller: &Poller, elapsed_s: f64, loop_count: u64) -> Value {
    json!({
        "id": config.id,
        "pid": std::process::id(),
        "received": {},
        "lost": {},
        "published": { OPERATOR_COMMAND.service: poller.published },
        "publish_errors": poller.publish_errors,
        "changes": poller.changes,
        "elapsed_s": elapsed_s,
        "loop_count": loop_count,
        "config": config.to_json(),
    })
}

/// Subscribes to what the view shows and takes the terminal.
fn open_view(ctx: &NodeContext, options: ViewOptions) -> Result<LiveView, ServiceError> {
    let cloud = ctx.cloud_subscriber()?;
    let refs = ctx.subscriber::<VelocityReference>()?;
    let states = ctx.subscriber::<VehicleState>()?;
    // Not tracked for the heartbeats' loss counters: the view takes only
    // the newest sample at 20 Hz on purpose; what it skips is not loss.
    let guard = TerminalGuard::enter(options.keys)?;
    Ok(LiveView {
        guard,
        cloud,
        refs,
        states,
        data: ViewData {
            range_m: options.range_m,
            ..ViewData::default()
        },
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

//! The supervisor: starts a stack's processes in order, waits for each to be
//! ready (its first heartbeat), forwards their logs with a prefix, restarts
//! them by policy with backoff and limits, cleans up a dead process's
//! iceoryx2 resources before its restart, and stops everything cleanly
//! (SIGTERM to the process group, grace, SIGKILL).
//!
//! No orphans: every child is the leader of its own process group and has
//! `PR_SET_PDEATHSIG = SIGKILL`, so even a SIGKILLed supervisor takes its
//! children with it. The death signal is tied to the *thread* that spawned
//! the child: run the supervisor on a thread that lives as long as it does
//! (the main thread, in `sepf up`).
//!
//! A process with `tty = true` gets the supervisor's terminal: stdin and
//! stdout are passed through, its process group becomes the terminal's
//! foreground group (when the supervisor's is), and the supervisor takes the
//! terminal back whenever it ends. Its exit 0 stops the stack
//! ([`StopReason::TtyExited`]).
//!
//! A process with `sched` or `cpus` in the stack file gets that scheduling
//! policy and CPU affinity in the child, before exec (so every thread it
//! starts inherits them). If the kernel refuses (no CAP_SYS_NICE, RLIMIT_RTPRIO
//! too low, CPUs not available), the start fails like an exec failure would,
//! and the log says which process, what was asked, the errno and what to do.
//!
//! Parts: `spawn` starts one process (command, `pre_exec`, sched and
//! affinity, why a start failed), `terminal` hands the terminal to a
//! `tty = true` process and takes it back, `restart` is the restart
//! policy; [`Supervisor`] here holds the processes and runs the rounds.
//!
//! Liveness comes from a [`HealthSource`]: the iceoryx2 heartbeat subscriber
//! in the real stack, which is also where the supervisor waits (so SIGINT and
//! SIGTERM end it cleanly).

mod restart;
mod spawn;
mod terminal;

use crate::config::{ProcessSpec, Stack};
use restart::{Decision, RestartHistory};
use std::collections::BTreeMap;
use std::io::Write;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A heartbeat as the supervisor needs it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Beat {
    /// The process id the heartbeat names (`SEPF_PROCESS_ID`).
    pub process_id: String,
    /// The OS pid that sent it (a restarted process has a new one).
    pub pid: u32,
    /// The process says it is ready (not starting, not stopping).
    pub ready: bool,
}

/// What ended a wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// Something may have happened, or the timeout passed.
    Tick,
    /// SIGINT or SIGTERM: stop the stack.
    Terminate,
}

/// Where liveness comes from and where the supervisor waits.
pub trait HealthSource {
    /// Waits up to `timeout` for heartbeats (or a signal).
    fn wait(&mut self, timeout: Duration) -> WaitOutcome;
    /// Appends the heartbeats received since the last call.
    fn drain(&mut self, out: &mut Vec<Beat>);
    /// Removes the shared-memory resources of dead nodes of the domain.
    fn cleanup_dead(&mut self);
}

/// Maps a stack file's `bin` to a program and leading arguments.
pub type BinResolver = Arc<dyn Fn(&str) -> Option<(PathBuf, Vec<String>)> + Send + Sync>;

/// Supervisor options beyond the stack file.
#[derive(Clone)]
pub struct Options {
    /// Directories searched for a `bin` without a `/` before `PATH`
    /// (default: the directory of the running executable).
    pub bin_dirs: Vec<PathBuf>,
    /// Stop cleanly after this long (`sepf up --duration`).
    pub duration: Option<Duration>,
    /// Extra environment for every child.
    pub env: BTreeMap<String, String>,
    /// Where the children's prefixed log lines go.
    pub log: Arc<Mutex<dyn Write + Send>>,
    /// The longest single wait (bounds reaction time to exits).
    pub tick: Duration,
    /// Consulted when a `bin` is found nowhere: may name a program and
    /// leading arguments that provide it (e.g. a multi-call binary).
    pub bin_fallback: Option<BinResolver>,
    /// Consulted for every `bin` before the search, same answer shape: lets
    /// a multi-call binary that carries the services run them itself, so a
    /// supervisor never runs stale copies found next to it or on `PATH`.
    pub bin_resolver: Option<BinResolver>,
}

impl Default for Options {
    fn default() -> Self {
        let bin_dirs = std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .into_iter()
            .collect();
        Options {
            bin_dirs,
            duration: None,
            env: BTreeMap::new(),
            log: Arc::new(Mutex::new(std::io::stderr())),
            tick: Duration::from_millis(20),
            bin_fallback: None,
            bin_resolver: None,
        }
    }
}

/// What happened, as it happened (for status lines, logs and tests).
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A process was started.
    Spawned {
        /// Its process id in the stack.
        id: String,
        /// Its OS pid.
        pid: u32,
    },
    /// A process sent its first ready heartbeat.
    Ready {
        /// Its process id in the stack.
        id: String,
        /// Time from its spawn.
        after: Duration,
    },
    /// A process ended.
    Exited {
        /// Its process id in the stack.
        id: String,
        /// How, as the log says it (`exit code 3 (failure)`, `signal 9`).
        status: String,
        /// Whether it failed (anything but exit 0).
        failure: bool,
    },
    /// A ready process stopped beating for longer than its heartbeat
    /// timeout (it is killed and handled as a failure).
    Hung {
        /// Its process id in the stack.
        id: String,
        /// Time since its last heartbeat.
        silent_for: Duration,
    },
    /// A process was not ready within its startup timeout (it is killed
    /// and handled as a failure).
    StartTimeout {
        /// Its process id in the stack.
        id: String,
    },
    /// A failed process will be started again after a backoff.
    Restarting {
        /// Its process id in the stack.
        id: String,
        /// Restarts of this process so far, this one included.
        attempt: u32,
        /// The backoff before the spawn.
        delay: Duration,
    },
    /// A process exceeded its restart limit and stays down.
    GaveUp {
        /// Its process id in the stack.
        id: String,
        /// Whether it was critical (the stack stops, non-zero).
        critical: bool,
    },
    /// The stack is being stopped.
    Stopping {
        /// Why, as [`StopReason`]'s text.
        reason: String,
    },
    /// A process ended during the stop.
    Stopped {
        /// Its process id in the stack.
        id: String,
        /// Whether it had to be SIGKILLed (it ignored SIGTERM for its stop
        /// grace).
        killed: bool,
    },
}

/// Why the supervisor stopped the stack.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// `Options::duration` elapsed.
    Duration,
    /// Every process ended and none will be restarted.
    AllExited,
    /// A critical process exceeded its restart limit.
    CriticalGaveUp(String),
    /// A critical process failed and its restart policy (`never`) does not
    /// restart it.
    CriticalFailed(String),
    /// A critical process could not be started for a reason a retry does not
    /// change (its `sched` or `cpus` refused, its program or interpreter
    /// missing or not executable): `why` says which, as the log did.
    CriticalCannotStart {
        /// The process id.
        id: String,
        /// What was refused, as the log said it.
        why: String,
    },
    /// The process that had the terminal (`tty = true`) exited 0: the user
    /// quit it.
    TtyExited(String),
}

impl StopReason {
    /// True when the stack ended as asked (exit status 0).
    pub fn is_clean(&self) -> bool {
        matches!(
            self,
            StopReason::Signal
                | StopReason::Duration
                | StopReason::AllExited
                | StopReason::TtyExited(_)
        )
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::Signal => write!(f, "stop requested (signal)"),
            StopReason::Duration => write!(f, "duration elapsed"),
            StopReason::AllExited => write!(f, "all processes exited"),
            StopReason::CriticalGaveUp(id) => {
                write!(f, "critical process `{id}` exceeded its restart limit")
            }
            StopReason::CriticalFailed(id) => write!(
                f,
                "critical process `{id}` failed and its restart policy is `never`"
            ),
            StopReason::CriticalCannotStart { id, why } => {
                write!(f, "critical process `{id}` cannot start: {why}")
            }
            StopReason::TtyExited(id) => write!(f, "`{id}` (it had the terminal) exited"),
        }
    }
}

/// The outcome of a run.
#[derive(Debug, Clone)]
pub struct Report {
    /// Why the stack stopped.
    pub reason: StopReason,
    /// Restarts per process id.
    pub restarts: BTreeMap<String, u32>,
    /// Time from each failure to the restarted process being ready again.
    pub restart_to_ready: BTreeMap<String, Vec<Duration>>,
    /// Processes that had to be SIGKILLed at stop (ignored SIGTERM).
    pub killed_at_stop: Vec<String>,
    /// Critical processes that had been started but were not ready when the
    /// stop began (starting again, or waiting out a restart backoff): a
    /// stack whose vehicle-side process kept failing, e.g. because it could
    /// not open its ports, did not run as asked even if it ran its time.
    pub not_ready_at_stop: Vec<String>,
    /// Time from the start of the run to the end of the stop.
    pub elapsed: Duration,
}

/// Errors that keep a stack from starting at all.
#[derive(Debug, thiserror::Error)]
pub enum SuperviseError {
    /// A process's program is not where the stack file says, nor in the
    /// directories searched.
    #[error("{file}: process[{index}].bin: `{bin}` not found ({searched})")]
    BinNotFound {
        /// The stack file.
        file: String,
        /// The process's index in it.
        index: usize,
        /// The program as written.
        bin: String,
        /// Where it was looked for.
        searched: String,
    },
}

/// Why a process is done (ended and not started again).
#[derive(Debug, Clone, PartialEq, Eq)]
enum Done {
    /// Not started yet (later in the start order) or never.
    NotStarted,
    /// It ended and its policy does not restart that (exit 0 under
    /// `on-failure`, or the `tty = true` process quit).
    Ended,
    /// It failed and its restart policy is `never`.
    NotRestarted,
    /// It failed more than `max` times within the window.
    OverLimit,
    /// It cannot be started for a reason a retry does not change.
    CannotStart(String),
    /// The supervisor stopped it.
    Stopped,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Spawned, waiting for the first heartbeat.
    Starting {
        since: Instant,
    },
    Ready {
        last_beat: Instant,
    },
    /// Waiting out the backoff before a restart.
    Backoff {
        until: Instant,
    },
    /// Ended and will not be restarted.
    Done(Done),
}

impl Phase {
    fn is_done(&self) -> bool {
        matches!(self, Phase::Done(_))
    }
}

struct Managed {
    spec: ProcessSpec,
    program: PathBuf,
    /// Arguments before the spec's own (from `Options::bin_fallback`).
    lead_args: Vec<String>,
    child: Option<Child>,
    phase: Phase,
    history: RestartHistory,
    failed_at: Option<Instant>,
    /// It was given the terminal (`tty = true`), to take back at its end.
    has_terminal: bool,
    /// It was started at least once (so it can be started).
    started_once: bool,
}

impl Managed {
    /// Why the stack stops because of this process, when it is critical
    /// and done for a reason other than ending as asked.
    fn critical_stop(&self) -> Option<StopReason> {
        if !self.spec.critical {
            return None;
        }
        let id = self.spec.id.clone();
        match &self.phase {
            Phase::Done(Done::OverLimit) => Some(StopReason::CriticalGaveUp(id)),
            Phase::Done(Done::NotRestarted) => Some(StopReason::CriticalFailed(id)),
            Phase::Done(Done::CannotStart(why)) => Some(StopReason::CriticalCannotStart {
                id,
                why: why.clone(),
            }),
            _ => None,
        }
    }

    /// Applies the restart policy to an end (`failure`: not exit 0) at
    /// `now`: a backoff, or done.
    fn after_end(&mut self, failure: bool, now: Instant, on_event: &mut impl FnMut(&Event)) {
        let done = match self.history.decide(&self.spec.restart, failure, now) {
            Decision::Restart { attempt, delay } => {
                on_event(&Event::Restarting {
                    id: self.spec.id.clone(),
                    attempt,
                    delay,
                });
                self.phase = Phase::Backoff { until: now + delay };
                return;
            }
            Decision::Ended => Done::Ended,
            Decision::NotRestarted => Done::NotRestarted,
            Decision::OverLimit => Done::OverLimit,
        };
        if done != Done::Ended {
            on_event(&Event::GaveUp {
                id: self.spec.id.clone(),
                critical: self.spec.critical,
            });
        }
        self.phase = Phase::Done(done);
    }

    /// Kills its group and reaps it (after a hang or a start timeout).
    fn kill_now(&mut self) {
        if let Some(mut child) = self.child.take() {
            signal_group(child.id(), libc::SIGKILL);
            let _ = child.kill();
            let _ = child.wait();
        }
        terminal::reclaim(&mut self.has_terminal);
    }
}

/// The leading arguments `Options::bin_resolver` gives for `bin` (none
/// when it does not take it).
fn resolved_lead(opts: &Options, bin: &str) -> Vec<String> {
    opts.bin_resolver
        .as_ref()
        .and_then(|f| f(bin))
        .map(|r| r.1)
        .unwrap_or_default()
}

/// Resolves `bin` like a shell would, after `bin_dirs`.
pub fn resolve_bin(bin: &str, base_dir: &Path, bin_dirs: &[PathBuf]) -> Result<PathBuf, String> {
    if bin.contains('/') {
        // `components` drops the `.` of "./bin", so messages show a clean path.
        let p: PathBuf = base_dir.join(bin).components().collect();
        return if p.is_file() {
            Ok(p)
        } else {
            Err(format!("no file {}", p.display()))
        };
    }
    let path_dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect())
        .unwrap_or_default();
    for dir in bin_dirs.iter().chain(path_dirs.iter()) {
        let p = dir.join(bin);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(format!(
        "searched {} and PATH",
        bin_dirs
            .iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    ))
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "ended".into(),
    }
}

fn signal_group(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) with a negative pid signals the process group the
    // child leads (it called setpgid(0, 0) before exec); no memory involved.
    unsafe {
        libc::kill(-(pid as libc::pid_t), sig);
    }
}

/// A stack's processes under supervision: what [`run`] drives.
pub struct Supervisor<'a, H: HealthSource, F: FnMut(&Event)> {
    stack: &'a Stack,
    opts: &'a Options,
    health: &'a mut H,
    on_event: F,
    procs: Vec<Managed>,
    parent_pid: u32,
    /// Heartbeats of the current round (kept to reuse its allocation).
    beats: Vec<Beat>,
    /// Time from each failure to the restarted process being ready again.
    restart_to_ready: BTreeMap<String, Vec<Duration>>,
    started: Instant,
}

impl<'a, H: HealthSource, F: FnMut(&Event)> Supervisor<'a, H, F> {
    /// Resolves every process's program; nothing is started yet.
    pub fn new(
        stack: &'a Stack,
        health: &'a mut H,
        opts: &'a Options,
        on_event: F,
    ) -> Result<Self, SuperviseError> {
        let mut procs = Vec::new();
        for (index, spec) in stack.processes.iter().enumerate() {
            let resolved = opts.bin_resolver.as_ref().and_then(|f| f(&spec.bin));
            let searched = match resolved {
                Some(r) => Ok(r.0),
                None => resolve_bin(&spec.bin, &stack.base_dir, &opts.bin_dirs),
            };
            let lead = resolved_lead(opts, &spec.bin);
            let (program, lead_args) = match searched {
                Ok(p) => (p, lead),
                Err(searched) => opts
                    .bin_fallback
                    .as_ref()
                    .and_then(|f| f(&spec.bin))
                    .ok_or_else(|| SuperviseError::BinNotFound {
                        file: stack.file.clone(),
                        index,
                        bin: spec.bin.clone(),
                        searched,
                    })?,
            };
            procs.push(Managed {
                spec: spec.clone(),
                program,
                lead_args,
                child: None,
                phase: Phase::Done(Done::NotStarted),
                history: RestartHistory::default(),
                failed_at: None,
                has_terminal: false,
                started_once: false,
            });
        }
        Ok(Supervisor {
            stack,
            opts,
            health,
            on_event,
            procs,
            parent_pid: std::process::id(),
            beats: Vec::new(),
            restart_to_ready: BTreeMap::new(),
            started: Instant::now(),
        })
    }

    /// Starts in order, each ready before the next, then watches until the
    /// stack must stop; stops everything and reports.
    pub fn run(mut self) -> Report {
        let reason = self.start_all().unwrap_or_else(|| self.watch());
        let not_ready_at_stop = self
            .procs
            .iter()
            .filter(|p| p.spec.critical && p.started_once)
            .filter(|p| matches!(p.phase, Phase::Starting { .. } | Phase::Backoff { .. }))
            .map(|p| p.spec.id.clone())
            .collect();
        (self.on_event)(&Event::Stopping {
            reason: reason.to_string(),
        });
        let killed_at_stop = self.stop_all();
        self.health.cleanup_dead();
        let restarts = self
            .procs
            .iter()
            .map(|p| (p.spec.id.clone(), p.history.restarts))
            .collect();
        Report {
            reason,
            restarts,
            restart_to_ready: std::mem::take(&mut self.restart_to_ready),
            killed_at_stop,
            not_ready_at_stop,
            elapsed: self.started.elapsed(),
        }
    }

    /// The start phase; a stop reason if the stack must stop during it.
    fn start_all(&mut self) -> Option<StopReason> {
        for i in 0..self.procs.len() {
            self.start(i);
            if let Some(reason) = self.procs[i].critical_stop() {
                return Some(reason);
            }
            while matches!(
                self.procs[i].phase,
                Phase::Starting { .. } | Phase::Backoff { .. }
            ) {
                if let Some(reason) = self.round() {
                    return Some(reason);
                }
            }
        }
        None
    }

    /// The watch phase, until the stack must stop. When every process is
    /// done, that is the reason even if the duration elapsed meanwhile.
    fn watch(&mut self) -> StopReason {
        loop {
            if let Some(reason) = self.step() {
                return reason;
            }
            if self.procs.iter().all(|p| p.phase.is_done()) {
                return StopReason::AllExited;
            }
            if self.duration_elapsed() {
                return StopReason::Duration;
            }
        }
    }

    /// One round of the start phase: a step, then the duration check.
    fn round(&mut self) -> Option<StopReason> {
        if let Some(reason) = self.step() {
            return Some(reason);
        }
        self.duration_elapsed().then_some(StopReason::Duration)
    }

    fn duration_elapsed(&self) -> bool {
        self.opts
            .duration
            .is_some_and(|d| self.started.elapsed() >= d)
    }

    /// Starts process `i`; a failed start goes to the restart policy, or is
    /// final when a retry cannot mend it.
    fn start(&mut self, i: usize) {
        let p = &mut self.procs[i];
        let take_terminal = p.spec.tty && terminal::owns_terminal();
        let started = spawn::start(
            &p.spec,
            &p.program,
            &p.lead_args,
            self.stack,
            self.opts,
            self.parent_pid,
            take_terminal,
        );
        let on_event = &mut self.on_event;
        match started {
            Ok((child, now)) => {
                on_event(&Event::Spawned {
                    id: p.spec.id.clone(),
                    pid: child.id(),
                });
                if take_terminal {
                    // Also from here: whichever of the two runs first wins
                    // the race, the result is the same (as a job-control
                    // shell does).
                    terminal::give_terminal(child.id() as libc::pid_t);
                    p.has_terminal = true;
                }
                p.child = Some(child);
                p.started_once = true;
                p.phase = if p.spec.heartbeat {
                    Phase::Starting { since: now }
                } else {
                    on_event(&Event::Ready {
                        id: p.spec.id.clone(),
                        after: Duration::ZERO,
                    });
                    Phase::Ready { last_beat: now }
                };
            }
            Err((failure, now)) => {
                {
                    let mut log = self.opts.log.lock().unwrap_or_else(|e| e.into_inner());
                    let _ = writeln!(
                        log,
                        "[supervisor] cannot start `{}`: {}",
                        p.spec.id, failure.why
                    );
                }
                p.child = None;
                p.failed_at = Some(now);
                if failure.permanent && !p.started_once {
                    // The same start would fail the same way: retrying only
                    // hides the reason behind a restart limit. (Once it has
                    // run, a failed restart may be passing, e.g. its binary
                    // being replaced: the policy decides.)
                    p.phase = Phase::Done(Done::CannotStart(failure.why));
                    on_event(&Event::GaveUp {
                        id: p.spec.id.clone(),
                        critical: p.spec.critical,
                    });
                } else {
                    // Possibly passing (EAGAIN, ENOMEM): the policy decides.
                    p.after_end(true, now, on_event);
                }
            }
        }
    }

    /// One round: wait (no longer than the nearest backoff), take the
    /// heartbeats, then handle every process's exit, start timeout, hang
    /// or due restart. Returns a stop reason when the stack must stop.
    fn step(&mut self) -> Option<StopReason> {
        let now = Instant::now();
        let timeout = self
            .procs
            .iter()
            .filter_map(|p| match p.phase {
                Phase::Backoff { until } => Some(until.saturating_duration_since(now)),
                _ => None,
            })
            .fold(self.opts.tick, Duration::min);
        if self.health.wait(timeout) == WaitOutcome::Terminate {
            return Some(StopReason::Signal);
        }
        self.beats.clear();
        self.health.drain(&mut self.beats);
        let now = Instant::now();
        self.take_beats(now);
        for i in 0..self.procs.len() {
            if let Some(reason) = self.check(i, now) {
                return Some(reason);
            }
        }
        None
    }

    /// Moves processes to ready (or keeps them there) by this round's
    /// heartbeats.
    fn take_beats(&mut self, now: Instant) {
        for b in &self.beats {
            let Some(p) = self.procs.iter_mut().find(|p| p.spec.id == b.process_id) else {
                continue;
            };
            // A beat from an earlier incarnation (pid differs) does not count.
            if p.child.as_ref().map(|c| c.id()) != Some(b.pid) {
                continue;
            }
            match p.phase {
                Phase::Starting { since } if b.ready => {
                    p.phase = Phase::Ready { last_beat: now };
                    (self.on_event)(&Event::Ready {
                        id: p.spec.id.clone(),
                        after: now.duration_since(since),
                    });
                    if let Some(t) = p.failed_at.take() {
                        self.restart_to_ready
                            .entry(p.spec.id.clone())
                            .or_default()
                            .push(now.duration_since(t));
                    }
                }
                Phase::Ready { .. } => p.phase = Phase::Ready { last_beat: now },
                _ => {}
            }
        }
    }

    /// Process `i` at `now`: its exit, start timeout, hang, or due restart.
    fn check(&mut self, i: usize, now: Instant) -> Option<StopReason> {
        let p = &mut self.procs[i];
        let on_event = &mut self.on_event;
        if let Some(child) = p.child.as_mut() {
            if let Ok(Some(status)) = child.try_wait() {
                // Whatever is left of its group goes too.
                signal_group(child.id(), libc::SIGKILL);
                p.child = None;
                terminal::reclaim(&mut p.has_terminal);
                let failure = !status.success();
                on_event(&Event::Exited {
                    id: p.spec.id.clone(),
                    status: describe(status),
                    failure,
                });
                if p.spec.tty && !failure {
                    p.phase = Phase::Done(Done::Ended);
                    return Some(StopReason::TtyExited(p.spec.id.clone()));
                }
                p.failed_at = Some(now);
                p.after_end(failure, now, on_event);
                return p.critical_stop();
            }
        }
        match p.phase {
            Phase::Starting { since }
                if now.duration_since(since)
                    > Duration::from_millis(p.spec.health.startup_timeout_ms) =>
            {
                on_event(&Event::StartTimeout {
                    id: p.spec.id.clone(),
                });
                p.kill_now();
                p.failed_at.get_or_insert(now);
                p.after_end(true, now, on_event);
                p.critical_stop()
            }
            Phase::Ready { last_beat }
                if p.spec.heartbeat
                    && now.duration_since(last_beat)
                        > Duration::from_millis(p.spec.health.heartbeat_timeout_ms) =>
            {
                on_event(&Event::Hung {
                    id: p.spec.id.clone(),
                    silent_for: now.duration_since(last_beat),
                });
                p.kill_now();
                p.failed_at = Some(now);
                p.after_end(true, now, on_event);
                p.critical_stop()
            }
            Phase::Backoff { until } if now >= until => {
                // Its shared memory must be gone before a new one is made.
                self.health.cleanup_dead();
                self.start(i);
                self.procs[i].critical_stop()
            }
            _ => None,
        }
    }

    /// Stops every process, last started first: SIGTERM to its group, up to
    /// its grace time, then SIGKILL. Returns the ids that had to be killed.
    fn stop_all(&mut self) -> Vec<String> {
        let mut killed = Vec::new();
        for p in self.procs.iter().rev() {
            if let Some(c) = &p.child {
                signal_group(c.id(), libc::SIGTERM);
            }
        }
        for p in self.procs.iter_mut().rev() {
            let Some(mut child) = p.child.take() else {
                continue;
            };
            let deadline = Instant::now() + Duration::from_millis(p.spec.health.stop_grace_ms);
            let mut was_killed = false;
            loop {
                match child.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < deadline => {
                        // Keep draining heartbeats so the subscriber never
                        // backs up.
                        let _ = self.health.wait(Duration::from_millis(10));
                        self.beats.clear();
                        self.health.drain(&mut self.beats);
                    }
                    _ => {
                        signal_group(child.id(), libc::SIGKILL);
                        let _ = child.kill();
                        let _ = child.wait();
                        was_killed = true;
                        break;
                    }
                }
            }
            // Children of the child, if any, do not outlive it.
            signal_group(child.id(), libc::SIGKILL);
            terminal::reclaim(&mut p.has_terminal);
            p.phase = Phase::Done(Done::Stopped);
            if was_killed {
                killed.push(p.spec.id.clone());
            }
            (self.on_event)(&Event::Stopped {
                id: p.spec.id.clone(),
                killed: was_killed,
            });
        }
        killed
    }
}

/// Runs a stack until it is stopped. `on_event` sees every event as it
/// happens.
pub fn run<H: HealthSource>(
    stack: &Stack,
    health: &mut H,
    opts: &Options,
    on_event: impl FnMut(&Event),
) -> Result<Report, SuperviseError> {
    Ok(Supervisor::new(stack, health, opts, on_event)?.run())
}

/// A health source with no heartbeats: for stacks whose processes all have
/// `heartbeat = false` and for tests of process handling. It catches SIGINT
/// and SIGTERM itself.
pub struct NoHeartbeats {
    _private: (),
}

static TERMINATE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_terminate(_: libc::c_int) {
    TERMINATE.store(true, std::sync::atomic::Ordering::SeqCst);
}

impl NoHeartbeats {
    /// Installs the SIGINT/SIGTERM handlers.
    pub fn new() -> NoHeartbeats {
        // SAFETY: installs a handler that only stores to an atomic
        // (async-signal-safe); the sigaction struct is fully initialised.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_terminate as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
            libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
        }
        NoHeartbeats { _private: () }
    }
}

impl Default for NoHeartbeats {
    fn default() -> Self {
        Self::new()
    }
}

impl HealthSource for NoHeartbeats {
    fn wait(&mut self, timeout: Duration) -> WaitOutcome {
        std::thread::sleep(timeout);
        if TERMINATE.swap(false, std::sync::atomic::Ordering::SeqCst) {
            WaitOutcome::Terminate
        } else {
            WaitOutcome::Tick
        }
    }
    fn drain(&mut self, _out: &mut Vec<Beat>) {}
    fn cleanup_dead(&mut self) {}
}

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
//! Liveness comes from a [`HealthSource`]: the iceoryx2 heartbeat subscriber
//! in the real stack, which is also where the supervisor waits (so SIGINT and
//! SIGTERM end it cleanly).

use crate::config::{ProcessSpec, RestartPolicy, SchedPolicy, Stack};
use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A heartbeat as the supervisor needs it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Beat {
    pub process_id: String,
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
    Spawned {
        id: String,
        pid: u32,
    },
    Ready {
        id: String,
        after: Duration,
    },
    Exited {
        id: String,
        status: String,
        failure: bool,
    },
    Hung {
        id: String,
        silent_for: Duration,
    },
    StartTimeout {
        id: String,
    },
    Restarting {
        id: String,
        attempt: u32,
        delay: Duration,
    },
    GaveUp {
        id: String,
        critical: bool,
    },
    Stopping {
        reason: String,
    },
    Stopped {
        id: String,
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
    CriticalCannotStart { id: String, why: String },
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
    pub elapsed: Duration,
}

/// Errors that keep a stack from starting at all.
#[derive(Debug, thiserror::Error)]
pub enum SuperviseError {
    #[error("{file}: process[{index}].bin: `{bin}` not found ({searched})")]
    BinNotFound {
        file: String,
        index: usize,
        bin: String,
        searched: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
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
    Done,
}

struct Managed {
    spec: ProcessSpec,
    program: PathBuf,
    /// Arguments before the spec's own (from `Options::bin_fallback`).
    lead_args: Vec<String>,
    child: Option<Child>,
    phase: Phase,
    /// Instants of recent restarts (for the limit).
    recent: VecDeque<Instant>,
    restarts: u32,
    failed_at: Option<Instant>,
    /// It was given the terminal (`tty = true`), to take back at its end.
    has_terminal: bool,
    /// Why it cannot be started at all, once a start failed for good.
    start_error: Option<String>,
    /// It was started at least once (so it can be started).
    started_once: bool,
    /// It failed and its policy does not restart it (not a limit).
    not_restarted: bool,
}

impl Managed {
    /// Why the stack stops now that this critical process gave up.
    fn gave_up(&self) -> StopReason {
        match &self.start_error {
            Some(why) => StopReason::CriticalCannotStart {
                id: self.spec.id.clone(),
                why: why.clone(),
            },
            None if self.not_restarted => StopReason::CriticalFailed(self.spec.id.clone()),
            None => StopReason::CriticalGaveUp(self.spec.id.clone()),
        }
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

/// Whether this process's group is the foreground group of the terminal on
/// stdin (so it may hand the terminal to a `tty = true` child).
fn owns_terminal() -> bool {
    // SAFETY: isatty, tcgetpgrp and getpgrp only read process/terminal state.
    unsafe { libc::isatty(0) == 1 && libc::tcgetpgrp(0) == libc::getpgrp() }
}

/// Makes `pgrp` the foreground group of the terminal on stdin, with SIGTTOU
/// blocked on this thread (a background group calling tcsetpgrp would get
/// it). Async-signal-safe: also used between fork and exec.
fn give_terminal(pgrp: libc::pid_t) {
    // SAFETY: sigset manipulation on a local, pthread_sigmask and tcsetpgrp
    // are async-signal-safe and touch no Rust memory.
    unsafe {
        let mut block: libc::sigset_t = std::mem::zeroed();
        let mut old: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut block);
        libc::sigaddset(&mut block, libc::SIGTTOU);
        libc::pthread_sigmask(libc::SIG_BLOCK, &block, &mut old);
        libc::tcsetpgrp(0, pgrp);
        libc::pthread_sigmask(libc::SIG_SETMASK, &old, std::ptr::null_mut());
    }
}

/// Takes the terminal back after a `tty = true` child that had it ended.
fn reclaim_terminal(p: &mut Managed) {
    if std::mem::take(&mut p.has_terminal) {
        // SAFETY: getpgrp has no preconditions.
        give_terminal(unsafe { libc::getpgrp() });
    }
}

/// Which step of applying `sched` / `cpus` failed in the child, sent to the
/// supervisor over [`StepPipe`] (the errno travels through `spawn`'s error).
const STEP_AFFINITY: u8 = 1;
/// `sched_setaffinity` succeeded but the kernel kept only some of the CPUs.
const STEP_AFFINITY_NARROWED: u8 = 2;
const STEP_SCHED: u8 = 3;

/// A close-on-exec pipe on which a child that failed to apply its `sched`
/// or `cpus` writes one byte naming the step, before `spawn` fails.
struct StepPipe {
    read: OwnedFd,
    write: Option<OwnedFd>,
}

impl StepPipe {
    fn new() -> Option<StepPipe> {
        let mut fds = [-1; 2];
        // SAFETY: pipe2 fills the two-element array; the fds are ours.
        let rc = unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC | libc::O_NONBLOCK) };
        if rc != 0 {
            return None;
        }
        // SAFETY: both fds were just created and are owned by nobody else.
        unsafe {
            Some(StepPipe {
                read: OwnedFd::from_raw_fd(fds[0]),
                write: Some(OwnedFd::from_raw_fd(fds[1])),
            })
        }
    }

    /// The step a child reported, once `spawn` has returned.
    fn step(mut self) -> Option<u8> {
        drop(self.write.take());
        let mut b = [0u8; 1];
        match std::fs::File::from(self.read).read(&mut b) {
            Ok(1) => Some(b[0]),
            _ => None,
        }
    }
}

/// The `cpu_set_t` for `cpus` (validated: distinct, below `CPU_SETSIZE`).
fn cpu_set(cpus: &[usize]) -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is plain bits; CPU_ZERO/CPU_SET only index them, and
    // the indices are below CPU_SETSIZE (config.rs).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        set
    }
}

/// Why a start failed, when the child reported a `sched` / `cpus` step:
/// what was asked, the errno text and what to do about it.
fn apply_failure(spec: &ProcessSpec, step: u8, err: &std::io::Error) -> String {
    let cpus = spec
        .cpus
        .iter()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    match step {
        STEP_SCHED => {
            let sched = spec.sched.map(|s| s.to_string()).unwrap_or_default();
            let mut m = format!("sched = {sched} refused by sched_setscheduler: {err}");
            let rt = spec.sched.is_some_and(|s| s.policy != SchedPolicy::Other);
            if rt && err.raw_os_error() == Some(libc::EPERM) {
                m.push_str(&format!(
                    "; real-time scheduling needs privilege: run as root, grant CAP_SYS_NICE \
                     (setcap cap_sys_nice+ep on the supervisor's binary, or systemd \
                     AmbientCapabilities=CAP_SYS_NICE), or raise `ulimit -r` (RLIMIT_RTPRIO) \
                     to at least {}",
                    spec.sched.map_or(0, |s| s.priority)
                ));
            }
            m
        }
        STEP_AFFINITY => {
            let mut m = format!("cpus = [{cpus}] refused by sched_setaffinity: {err}");
            if err.raw_os_error() == Some(libc::EINVAL) {
                m.push_str(
                    "; none of these CPUs is online and allowed to this process (its cgroup cpuset)",
                );
            }
            m
        }
        STEP_AFFINITY_NARROWED => format!(
            "cpus = [{cpus}]: sched_setaffinity kept only some of them; the others are offline \
             or outside this process's cgroup cpuset"
        ),
        _ => err.to_string(),
    }
}

/// Forwards a child's output line by line with a `[id]` prefix.
fn forward(
    id: &str,
    stream: impl std::io::Read + Send + 'static,
    log: Arc<Mutex<dyn Write + Send>>,
) {
    let prefix = format!("[{id}] ");
    std::thread::Builder::new()
        .name(format!("log-{id}"))
        .spawn(move || {
            let mut reader = BufReader::new(stream);
            let mut line = Vec::new();
            loop {
                line.clear();
                match reader.read_until(b'\n', &mut line) {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {
                        let text = String::from_utf8_lossy(&line);
                        let mut out = log.lock().unwrap_or_else(|e| e.into_inner());
                        let _ = writeln!(out, "{prefix}{}", text.trim_end_matches(['\n', '\r']));
                    }
                }
            }
        })
        .expect("spawn log thread");
}

/// Runs a stack until it is stopped. `on_event` sees every event as it
/// happens.
pub fn run<H: HealthSource>(
    stack: &Stack,
    health: &mut H,
    opts: &Options,
    mut on_event: impl FnMut(&Event),
) -> Result<Report, SuperviseError> {
    let started = Instant::now();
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
            phase: Phase::Done,
            recent: VecDeque::new(),
            restarts: 0,
            failed_at: None,
            has_terminal: false,
            start_error: None,
            started_once: false,
            not_restarted: false,
        });
    }
    let parent_pid = std::process::id();
    let mut beats = Vec::new();
    let mut reason: Option<StopReason> = None;

    // Start in order, each ready before the next.
    for i in 0..procs.len() {
        spawn(&mut procs[i], stack, opts, parent_pid, &mut on_event);
        if procs[i].phase == Phase::Done && procs[i].spec.critical {
            reason = Some(procs[i].gave_up());
            break;
        }
        loop {
            if let Some(r) = step(
                &mut procs,
                health,
                opts,
                stack,
                parent_pid,
                &mut beats,
                &mut on_event,
            ) {
                reason = Some(r);
                break;
            }
            if let Some(d) = opts.duration {
                if started.elapsed() >= d {
                    reason = Some(StopReason::Duration);
                    break;
                }
            }
            match procs[i].phase {
                Phase::Ready { .. } | Phase::Done => break,
                _ => {}
            }
        }
        if reason.is_some() {
            break;
        }
    }
    // Watch.
    while reason.is_none() {
        if let Some(r) = step(
            &mut procs,
            health,
            opts,
            stack,
            parent_pid,
            &mut beats,
            &mut on_event,
        ) {
            reason = Some(r);
            break;
        }
        if let Some(d) = opts.duration {
            if started.elapsed() >= d {
                reason = Some(StopReason::Duration);
            }
        }
        if procs.iter().all(|p| p.phase == Phase::Done) {
            reason = Some(StopReason::AllExited);
        }
    }
    let reason = reason.expect("set above");
    let not_ready_at_stop = procs
        .iter()
        .filter(|p| p.spec.critical && p.started_once)
        .filter(|p| matches!(p.phase, Phase::Starting { .. } | Phase::Backoff { .. }))
        .map(|p| p.spec.id.clone())
        .collect();
    on_event(&Event::Stopping {
        reason: reason.to_string(),
    });
    let killed_at_stop = stop_all(&mut procs, health, &mut on_event);
    health.cleanup_dead();

    let mut restarts = BTreeMap::new();
    for p in &procs {
        restarts.insert(p.spec.id.clone(), p.restarts);
    }
    Ok(Report {
        reason,
        restarts,
        restart_to_ready: RESTART_TIMES.with(|t| std::mem::take(&mut *t.borrow_mut())),
        killed_at_stop,
        not_ready_at_stop,
        elapsed: started.elapsed(),
    })
}

thread_local! {
    static RESTART_TIMES: std::cell::RefCell<BTreeMap<String, Vec<Duration>>> =
        const { std::cell::RefCell::new(BTreeMap::new()) };
}

fn spawn(
    p: &mut Managed,
    stack: &Stack,
    opts: &Options,
    parent_pid: u32,
    on_event: &mut impl FnMut(&Event),
) {
    let mut cmd = Command::new(&p.program);
    cmd.args(&p.lead_args)
        .args(&p.spec.args)
        .current_dir(&p.spec.cwd)
        .envs(&opts.env)
        .envs(&p.spec.env)
        .env("SEPF_DOMAIN", &stack.domain)
        .env("SEPF_PROCESS_ID", &p.spec.id)
        .env("SEPF_STACK", &stack.name)
        .stderr(Stdio::piped());
    if p.spec.tty {
        cmd.stdin(Stdio::inherit()).stdout(Stdio::inherit());
    } else {
        cmd.stdin(Stdio::null()).stdout(Stdio::piped());
    }
    let take_terminal = p.spec.tty && owns_terminal();
    let ppid = parent_pid as libc::pid_t;
    // Scheduling and affinity, prepared here: nothing is allocated after fork.
    let affinity = (!p.spec.cpus.is_empty()).then(|| cpu_set(&p.spec.cpus));
    let sched = p.spec.sched.map(|s| {
        (
            s.policy.libc_policy(),
            libc::sched_param {
                sched_priority: s.priority,
            },
        )
    });
    let wants_steps = affinity.is_some() || sched.is_some();
    let steps = if wants_steps { StepPipe::new() } else { None };
    // Without the pipe (pipe2 failed: out of fds) a refused step cannot be
    // told from a failed exec.
    let steps_unknown = wants_steps && steps.is_none();
    let step_fd = steps
        .as_ref()
        .and_then(|s| s.write.as_ref())
        .map_or(-1, AsRawFd::as_raw_fd);
    // SAFETY: between fork and exec only async-signal-safe calls (setpgid,
    // tcsetpgrp, pthread_sigmask, prctl, getppid, _exit, sched_setaffinity,
    // sched_getaffinity, sched_setscheduler, write), no allocation: the
    // cpu_set_t and sched_param are copies made before fork, and an
    // io::Error from a raw errno allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            libc::setpgid(0, 0);
            if take_terminal {
                // Foreground before exec, so the program may set the
                // terminal up at once (no SIGTTOU/SIGTTIN).
                give_terminal(libc::getpid());
            }
            libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGKILL as libc::c_ulong,
                0,
                0,
                0,
            );
            // The supervisor died before prctl took effect: do not outlive it.
            if libc::getppid() != ppid {
                libc::_exit(1);
            }
            // The step that failed goes to the supervisor on the pipe, the
            // errno through spawn's own error.
            let fail = |step: u8, err: std::io::Error| {
                libc::write(step_fd, (&step as *const u8).cast(), 1);
                Err(err)
            };
            if let Some(set) = &affinity {
                let size = std::mem::size_of::<libc::cpu_set_t>();
                if libc::sched_setaffinity(0, size, set) != 0 {
                    return fail(STEP_AFFINITY, std::io::Error::last_os_error());
                }
                // The kernel silently drops offline CPUs and those outside
                // the cpuset: refuse rather than run elsewhere than asked.
                let mut got: libc::cpu_set_t = std::mem::zeroed();
                if libc::sched_getaffinity(0, size, &mut got) == 0 && !libc::CPU_EQUAL(&got, set) {
                    return fail(
                        STEP_AFFINITY_NARROWED,
                        std::io::Error::from_raw_os_error(libc::EINVAL),
                    );
                }
            }
            if let Some((policy, param)) = &sched {
                if libc::sched_setscheduler(0, *policy, param) != 0 {
                    return fail(STEP_SCHED, std::io::Error::last_os_error());
                }
            }
            Ok(())
        });
    }
    let now = Instant::now();
    let spawned = cmd.spawn();
    let step = steps.and_then(StepPipe::step);
    match spawned {
        Ok(mut child) => {
            if let Some(out) = child.stdout.take() {
                forward(&p.spec.id, out, opts.log.clone());
            }
            if let Some(err) = child.stderr.take() {
                forward(&p.spec.id, err, opts.log.clone());
            }
            on_event(&Event::Spawned {
                id: p.spec.id.clone(),
                pid: child.id(),
            });
            if take_terminal {
                // Also from here: whichever of the two runs first wins the
                // race, the result is the same (as a job-control shell does).
                give_terminal(child.id() as libc::pid_t);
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
        Err(e) => {
            let mut log = opts.log.lock().unwrap_or_else(|e| e.into_inner());
            // The child chdirs to `cwd` before exec: its errors come back
            // the same way as exec's.
            let cwd_missing = !p.spec.cwd.is_dir();
            let why = match step {
                Some(step) => apply_failure(&p.spec, step, &e),
                None if cwd_missing => format!(
                    "cwd {}: {e}; the working directory is missing or not a directory",
                    p.spec.cwd.display()
                ),
                None if steps_unknown => format!(
                    "exec {}, or its sched/cpus (the pipe that tells which could not be \
                     made): {e}",
                    p.program.display()
                ),
                None if e.raw_os_error() == Some(libc::ENOENT) && p.program.exists() => format!(
                    "exec {}: {e}; the program is there, so the interpreter on its `#!` line \
                     (or its ELF loader) is missing",
                    p.program.display()
                ),
                None => format!("exec {}: {e}", p.program.display()),
            };
            let _ = writeln!(log, "[supervisor] cannot start `{}`: {why}", p.spec.id);
            drop(log);
            p.child = None;
            p.phase = Phase::Done;
            p.failed_at = Some(now);
            let permanent = step.is_some() || (!cwd_missing && permanent_start_error(&e));
            if permanent && !p.started_once {
                // The same start would fail the same way: retrying only
                // hides the reason behind a restart limit. (Once it has run,
                // a failed restart may be passing, e.g. its binary being
                // replaced: the policy decides.)
                p.start_error = Some(why);
                on_event(&Event::GaveUp {
                    id: p.spec.id.clone(),
                    critical: p.spec.critical,
                });
            } else {
                // Possibly passing (EAGAIN, ENOMEM): the policy decides.
                schedule_restart(p, true, on_event);
            }
        }
    }
}

/// A start error a retry cannot mend: the program (or its script's
/// interpreter) is missing, not executable, or not a program.
fn permanent_start_error(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENOENT | libc::EACCES | libc::ENOEXEC | libc::ENOTDIR | libc::ELOOP)
    )
}

/// Decides what follows the end of a process. Returns false when it gave up.
fn schedule_restart(p: &mut Managed, failure: bool, on_event: &mut impl FnMut(&Event)) -> bool {
    let restart = match p.spec.restart.policy {
        RestartPolicy::Never => false,
        RestartPolicy::OnFailure => failure,
        RestartPolicy::Always => true,
    };
    if !restart {
        p.phase = Phase::Done;
        if failure {
            // Failed and its policy says never: it is gone for good.
            p.not_restarted = true;
            on_event(&Event::GaveUp {
                id: p.spec.id.clone(),
                critical: p.spec.critical,
            });
            return false;
        }
        return true;
    }
    let now = Instant::now();
    let window = Duration::from_secs(p.spec.restart.window_s);
    while p
        .recent
        .front()
        .is_some_and(|t| now.duration_since(*t) > window)
    {
        p.recent.pop_front();
    }
    if p.recent.len() as u32 >= p.spec.restart.max {
        p.phase = Phase::Done;
        on_event(&Event::GaveUp {
            id: p.spec.id.clone(),
            critical: p.spec.critical,
        });
        return false;
    }
    let [first, largest] = p.spec.restart.backoff_ms;
    let shift = (p.recent.len() as u32).min(20);
    let delay = Duration::from_millis(first.saturating_mul(1u64 << shift).min(largest));
    p.recent.push_back(now);
    p.restarts += 1;
    on_event(&Event::Restarting {
        id: p.spec.id.clone(),
        attempt: p.restarts,
        delay,
    });
    p.phase = Phase::Backoff { until: now + delay };
    true
}

/// Kills a process's group and reaps it (after a hang or a failed start).
fn kill_now(p: &mut Managed) {
    if let Some(mut child) = p.child.take() {
        signal_group(child.id(), libc::SIGKILL);
        let _ = child.kill();
        let _ = child.wait();
    }
    reclaim_terminal(p);
}

/// One round of watching. Returns a stop reason when the stack must stop.
fn step<H: HealthSource>(
    procs: &mut [Managed],
    health: &mut H,
    opts: &Options,
    stack: &Stack,
    parent_pid: u32,
    beats: &mut Vec<Beat>,
    on_event: &mut impl FnMut(&Event),
) -> Option<StopReason> {
    // Sleep no longer than the nearest deadline.
    let now = Instant::now();
    let mut timeout = opts.tick;
    for p in procs.iter() {
        if let Phase::Backoff { until } = p.phase {
            timeout = timeout.min(until.saturating_duration_since(now));
        }
    }
    if health.wait(timeout) == WaitOutcome::Terminate {
        return Some(StopReason::Signal);
    }
    beats.clear();
    health.drain(beats);
    let now = Instant::now();
    for b in beats.iter() {
        let Some(p) = procs.iter_mut().find(|p| p.spec.id == b.process_id) else {
            continue;
        };
        // A beat from an earlier incarnation (pid differs) does not count.
        if p.child.as_ref().map(|c| c.id()) != Some(b.pid) {
            continue;
        }
        match p.phase {
            Phase::Starting { since } if b.ready => {
                p.phase = Phase::Ready { last_beat: now };
                on_event(&Event::Ready {
                    id: p.spec.id.clone(),
                    after: now.duration_since(since),
                });
                if let Some(t) = p.failed_at.take() {
                    let id = p.spec.id.clone();
                    RESTART_TIMES.with(|m| {
                        m.borrow_mut()
                            .entry(id)
                            .or_default()
                            .push(now.duration_since(t))
                    });
                }
            }
            Phase::Ready { .. } => p.phase = Phase::Ready { last_beat: now },
            _ => {}
        }
    }
    for p in procs.iter_mut() {
        // Exits.
        if let Some(child) = p.child.as_mut() {
            if let Ok(Some(status)) = child.try_wait() {
                // Whatever is left of its group goes too.
                signal_group(child.id(), libc::SIGKILL);
                p.child = None;
                reclaim_terminal(p);
                let failure = !status.success();
                on_event(&Event::Exited {
                    id: p.spec.id.clone(),
                    status: describe(status),
                    failure,
                });
                if p.spec.tty && !failure {
                    p.phase = Phase::Done;
                    return Some(StopReason::TtyExited(p.spec.id.clone()));
                }
                p.failed_at = Some(now);
                if !schedule_restart(p, failure, on_event) && p.spec.critical {
                    return Some(p.gave_up());
                }
                continue;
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
                kill_now(p);
                p.failed_at.get_or_insert(now);
                if !schedule_restart(p, true, on_event) && p.spec.critical {
                    return Some(p.gave_up());
                }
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
                kill_now(p);
                p.failed_at = Some(now);
                if !schedule_restart(p, true, on_event) && p.spec.critical {
                    return Some(p.gave_up());
                }
            }
            Phase::Backoff { until } if now >= until => {
                // Its shared memory must be gone before a new one is made.
                health.cleanup_dead();
                spawn(p, stack, opts, parent_pid, on_event);
                if p.phase == Phase::Done && p.spec.critical {
                    return Some(p.gave_up());
                }
            }
            _ => {}
        }
    }
    None
}

/// Stops every process, last started first: SIGTERM to its group, up to its
/// grace time, then SIGKILL. Returns the ids that had to be killed.
fn stop_all<H: HealthSource>(
    procs: &mut [Managed],
    health: &mut H,
    on_event: &mut impl FnMut(&Event),
) -> Vec<String> {
    let mut killed = Vec::new();
    for p in procs.iter().rev() {
        if let Some(c) = &p.child {
            signal_group(c.id(), libc::SIGTERM);
        }
    }
    for p in procs.iter_mut().rev() {
        let Some(mut child) = p.child.take() else {
            continue;
        };
        let deadline = Instant::now() + Duration::from_millis(p.spec.health.stop_grace_ms);
        let mut was_killed = false;
        loop {
            match child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => {
                    // Keep draining heartbeats so the subscriber never backs up.
                    let _ = health.wait(Duration::from_millis(10));
                    let mut sink = Vec::new();
                    health.drain(&mut sink);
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
        reclaim_terminal(p);
        p.phase = Phase::Done;
        if was_killed {
            killed.push(p.spec.id.clone());
        }
        on_event(&Event::Stopped {
            id: p.spec.id.clone(),
            killed: was_killed,
        });
    }
    killed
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

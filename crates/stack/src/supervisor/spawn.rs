//! Starting one process: the command (program, arguments, environment,
//! pipes), what the child does between fork and exec (its own process
//! group, the terminal for a `tty = true` process, `PR_SET_PDEATHSIG`, its
//! `sched` and `cpus`), and why a start failed, in words a user can act on.
//! The supervisor decides what follows ([`super::restart`]).

use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::terminal::give_terminal;
use super::Options;
use crate::config::{ProcessSpec, SchedPolicy, Stack};

/// Why a start failed.
pub(super) struct StartFailure {
    /// What failed, for the log and the stop reason.
    pub why: String,
    /// The same start would fail the same way (a refused `sched`/`cpus`, a
    /// missing or non-executable program): retrying only hides the reason.
    pub permanent: bool,
}

/// Starts `spec`'s program with its log forwarded to `opts.log`; the child
/// takes the terminal when `take_terminal`. Returns the child and when it
/// was started.
pub(super) fn start(
    spec: &ProcessSpec,
    program: &Path,
    lead_args: &[String],
    stack: &Stack,
    opts: &Options,
    parent_pid: u32,
    take_terminal: bool,
) -> Result<(Child, Instant), (StartFailure, Instant)> {
    let mut cmd = command(spec, program, lead_args, stack, opts);
    let mut setup = ChildSetup::new(spec, parent_pid, take_terminal);
    let steps = if setup.has_steps() {
        StepPipe::new()
    } else {
        None
    };
    // Without the pipe (pipe2 failed: out of fds) a refused step cannot be
    // told from a failed exec.
    let steps_unknown = setup.has_steps() && steps.is_none();
    setup.step_fd = steps
        .as_ref()
        .and_then(|s| s.write.as_ref())
        .map_or(-1, AsRawFd::as_raw_fd);
    // SAFETY: the closure runs between fork and exec, where
    // `ChildSetup::in_child` is meant to run: it makes only
    // async-signal-safe calls and allocates nothing (see there).
    unsafe {
        cmd.pre_exec(move || setup.in_child());
    }
    let now = Instant::now();
    let spawned = cmd.spawn();
    let step = steps.and_then(StepPipe::step);
    match spawned {
        Ok(mut child) => {
            if let Some(out) = child.stdout.take() {
                forward(&spec.id, out, opts.log.clone());
            }
            if let Some(err) = child.stderr.take() {
                forward(&spec.id, err, opts.log.clone());
            }
            Ok((child, now))
        }
        Err(e) => Err((start_failure(spec, program, step, steps_unknown, &e), now)),
    }
}

/// The command of `spec`: `program`, `lead_args` then the spec's own, its
/// `cwd`, the supervisor's then the spec's environment and the stack's
/// `SEPF_*` variables; stderr piped to the log, and stdin/stdout the
/// terminal's for a `tty = true` process, else none and piped.
fn command(
    spec: &ProcessSpec,
    program: &Path,
    lead_args: &[String],
    stack: &Stack,
    opts: &Options,
) -> Command {
    let mut cmd = Command::new(program);
    cmd.args(lead_args)
        .args(&spec.args)
        .current_dir(&spec.cwd)
        .envs(&opts.env)
        .envs(&spec.env)
        .env("SEPF_DOMAIN", &stack.domain)
        .env("SEPF_PROCESS_ID", &spec.id)
        .env("SEPF_STACK", &stack.name)
        .stderr(Stdio::piped());
    if spec.tty {
        cmd.stdin(Stdio::inherit()).stdout(Stdio::inherit());
    } else {
        cmd.stdin(Stdio::null()).stdout(Stdio::piped());
    }
    cmd
}

/// What the child does between fork and exec, prepared in the supervisor:
/// nothing is allocated after fork, so the `cpu_set_t` and `sched_param`
/// are made here and copied into the child.
struct ChildSetup {
    /// The supervisor's pid: a child whose parent is another has outlived it.
    ppid: libc::pid_t,
    take_terminal: bool,
    /// The `cpus` to run on.
    affinity: Option<libc::cpu_set_t>,
    /// The `sched` policy and priority.
    sched: Option<(libc::c_int, libc::sched_param)>,
    /// The write end of the [`StepPipe`] (-1: none).
    step_fd: libc::c_int,
}

impl ChildSetup {
    /// `spec`'s `cpus` and `sched`, the supervisor being `parent_pid`; no
    /// step pipe yet.
    fn new(spec: &ProcessSpec, parent_pid: u32, take_terminal: bool) -> Self {
        Self {
            ppid: parent_pid as libc::pid_t,
            take_terminal,
            affinity: (!spec.cpus.is_empty()).then(|| cpu_set(&spec.cpus)),
            sched: spec.sched.map(|s| {
                (
                    s.policy.libc_policy(),
                    libc::sched_param {
                        sched_priority: s.priority,
                    },
                )
            }),
            step_fd: -1,
        }
    }

    /// Whether the child applies a step that can fail (`cpus` or `sched`),
    /// which the [`StepPipe`] then names.
    fn has_steps(&self) -> bool {
        self.affinity.is_some() || self.sched.is_some()
    }

    /// In the child: its own process group (and the terminal's foreground
    /// when it takes it), death with the supervisor, then its affinity and
    /// scheduling. A refused step is named on the step pipe and fails the
    /// spawn with its errno.
    ///
    /// # Safety
    /// Only between fork and exec (`Command::pre_exec`).
    unsafe fn in_child(&self) -> std::io::Result<()> {
        // SAFETY: setpgid, getpid, tcsetpgrp and pthread_sigmask (in
        // give_terminal), prctl, getppid and _exit are async-signal-safe
        // and touch no Rust memory.
        unsafe {
            libc::setpgid(0, 0);
            if self.take_terminal {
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
            if libc::getppid() != self.ppid {
                libc::_exit(1);
            }
        }
        if let Some(set) = &self.affinity {
            self.apply_affinity(set)?;
        }
        if let Some((policy, param)) = &self.sched {
            // SAFETY: sched_setscheduler is async-signal-safe; `param` is a
            // valid sched_param copied in before fork.
            if unsafe { libc::sched_setscheduler(0, *policy, param) } != 0 {
                return self.fail(STEP_SCHED, std::io::Error::last_os_error());
            }
        }
        Ok(())
    }

    /// Runs the child on `set`, refusing when the kernel silently dropped
    /// some of it (offline CPUs, or outside the cpuset) rather than running
    /// elsewhere than asked. Between fork and exec.
    fn apply_affinity(&self, set: &libc::cpu_set_t) -> std::io::Result<()> {
        let size = std::mem::size_of::<libc::cpu_set_t>();
        // SAFETY: sched_setaffinity and sched_getaffinity are
        // async-signal-safe and read/write `size` bytes of the cpu_set_t
        // they are given; a zeroed cpu_set_t is a valid (empty) set.
        unsafe {
            if libc::sched_setaffinity(0, size, set) != 0 {
                return self.fail(STEP_AFFINITY, std::io::Error::last_os_error());
            }
            let mut got: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, size, &mut got) == 0 && !libc::CPU_EQUAL(&got, set) {
                return self.fail(
                    STEP_AFFINITY_NARROWED,
                    std::io::Error::from_raw_os_error(libc::EINVAL),
                );
            }
        }
        Ok(())
    }

    /// The step that failed goes to the supervisor on the pipe, the errno
    /// through spawn's own error (an io::Error from a raw errno allocates
    /// nothing). Between fork and exec.
    fn fail(&self, step: u8, err: std::io::Error) -> std::io::Result<()> {
        // SAFETY: write is async-signal-safe; it reads one byte of `step`
        // (a bad fd, -1 without a pipe, only fails the call).
        unsafe { libc::write(self.step_fd, (&step as *const u8).cast(), 1) };
        Err(err)
    }
}

/// Why the spawn failed, in words a user can act on: the `sched`/`cpus`
/// step the child reported, else a missing `cwd`, an unknown step (no pipe),
/// a missing `#!` interpreter, or exec's own error. Permanent when a retry
/// would fail the same way.
fn start_failure(
    spec: &ProcessSpec,
    program: &Path,
    step: Option<u8>,
    steps_unknown: bool,
    e: &std::io::Error,
) -> StartFailure {
    // The child chdirs to `cwd` before exec: its errors come back the same
    // way as exec's.
    let cwd_missing = !spec.cwd.is_dir();
    let why = match step {
        Some(step) => apply_failure(spec, step, e),
        None if cwd_missing => format!(
            "cwd {}: {e}; the working directory is missing or not a directory",
            spec.cwd.display()
        ),
        None if steps_unknown => format!(
            "exec {}, or its sched/cpus (the pipe that tells which could not be \
             made): {e}",
            program.display()
        ),
        None if e.raw_os_error() == Some(libc::ENOENT) && program.exists() => format!(
            "exec {}: {e}; the program is there, so the interpreter on its `#!` line \
             (or its ELF loader) is missing",
            program.display()
        ),
        None => format!("exec {}: {e}", program.display()),
    };
    let permanent = step.is_some() || (!cwd_missing && permanent_start_error(e));
    StartFailure { why, permanent }
}

/// A start error a retry cannot mend: the program (or its script's
/// interpreter) is missing, not executable, or not a program.
fn permanent_start_error(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENOENT | libc::EACCES | libc::ENOEXEC | libc::ENOTDIR | libc::ELOOP)
    )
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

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
    let ppid = parent_pid as libc::pid_t;
    // Scheduling and affinity, prepared here: nothing is allocated after fork.
    let affinity = (!spec.cpus.is_empty()).then(|| cpu_set(&spec.cpus));
    let sched = spec.sched.map(|s| {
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
                forward(&spec.id, out, opts.log.clone());
            }
            if let Some(err) = child.stderr.take() {
                forward(&spec.id, err, opts.log.clone());
            }
            Ok((child, now))
        }
        Err(e) => {
            // The child chdirs to `cwd` before exec: its errors come back
            // the same way as exec's.
            let cwd_missing = !spec.cwd.is_dir();
            let why = match step {
                Some(step) => apply_failure(spec, step, &e),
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
            let permanent = step.is_some() || (!cwd_missing && permanent_start_error(&e));
            Err((StartFailure { why, permanent }, now))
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

//! The terminal of a `tty = true` process: handed to its process group
//! (before exec, and again from the supervisor: whichever runs first wins
//! the race, as a job-control shell does) and taken back when it ends.

/// Whether this process's group is the foreground group of the terminal on
/// stdin (so it may hand the terminal to a `tty = true` child).
pub(super) fn owns_terminal() -> bool {
    // SAFETY: isatty, tcgetpgrp and getpgrp only read process/terminal state.
    unsafe { libc::isatty(0) == 1 && libc::tcgetpgrp(0) == libc::getpgrp() }
}

/// Makes `pgrp` the foreground group of the terminal on stdin, with SIGTTOU
/// blocked on this thread (a background group calling tcsetpgrp would get
/// it). Async-signal-safe: also used between fork and exec.
pub(super) fn give_terminal(pgrp: libc::pid_t) {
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

/// Takes the terminal back after a `tty = true` child that had it ended
/// (`has_terminal` is cleared).
pub(super) fn reclaim(has_terminal: &mut bool) {
    if std::mem::take(has_terminal) {
        // SAFETY: getpgrp has no preconditions.
        give_terminal(unsafe { libc::getpgrp() });
    }
}

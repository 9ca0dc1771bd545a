//! `sepf-bench burn`: one CPU hog (a real process at normal priority) for
//! `latency --load K`. Spins on integer arithmetic until killed or until its
//! parent goes away.

use std::hint::black_box;

/// Burns one CPU until SIGTERM/SIGKILL or the parent's death.
pub fn run() -> ! {
    crate::latency_ipc::die_with_parent();
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    loop {
        for _ in 0..1_000_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
        }
        black_box(x);
        // SAFETY: getppid has no preconditions.
        if unsafe { libc::getppid() } == 1 {
            std::process::exit(0);
        }
    }
}

/// K hogs as child processes of this one; killed when dropped.
pub struct Load {
    children: Vec<std::process::Child>,
}

impl Load {
    /// Starts `k` `sepf-bench burn` processes from executable `exe`.
    pub fn start(exe: &std::path::Path, k: usize) -> anyhow::Result<Load> {
        let mut children = Vec::with_capacity(k);
        for _ in 0..k {
            let child = std::process::Command::new(exe)
                .arg("burn")
                .stdin(std::process::Stdio::null())
                .spawn()
                .map_err(|e| anyhow::anyhow!("cannot start a load process: {e}"))?;
            children.push(child);
        }
        Ok(Load { children })
    }

    /// The hogs' process ids.
    pub fn pids(&self) -> Vec<u32> {
        self.children.iter().map(|c| c.id()).collect()
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

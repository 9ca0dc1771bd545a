//! One domain, one stack: the claim a supervisor holds on its domain while
//! its stack runs.
//!
//! Two things make the claim. A lock file, `/dev/shm/sepf-supervisor.<domain>.lock`,
//! held with `flock(LOCK_EX | LOCK_NB)`: of two supervisors that race for
//! one domain exactly one gets it (iceoryx2 itself gives no such guarantee:
//! two nodes may always share a domain). And, once the lock is held, iceoryx2's
//! own list of the domain's nodes (`Node::list`): a domain where any node is
//! alive (another stack, or a service started by hand) is refused, so a
//! second stack never publishes into a live one. Nothing is started or
//! removed before both checks pass.
//!
//! The kernel drops the lock when its holder dies (even by SIGKILL), so a
//! stale lock file never blocks a domain. The file is removed at release,
//! while still locked; a supervisor that opened it just before checks after
//! locking that the path still names the file it locked, and starts over
//! if not, so a removed file is never locked twice.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::PathBuf;

use sepf_node::{CensusError, DomainNode, SHM_DIR};

/// Why a supervisor may not run a stack in a domain.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    /// Another supervisor holds the domain's lock, or iceoryx2 lists live
    /// nodes there (another stack, or a service started by hand).
    #[error(
        "domain `{domain}` is in use{}: {}; nothing was started or removed. Choose another \
         domain (`sepf up --domain NAME`, or `domain = ...` in the stack file), or stop \
         what runs there first",
        supervisor.map(|p| format!(" by another supervisor (pid {p})")).unwrap_or_default(),
        live_list(nodes)
    )]
    Busy {
        /// The domain.
        domain: String,
        /// The supervisor holding the lock, by the pid it wrote there.
        supervisor: Option<u32>,
        /// What iceoryx2 lists as alive there (or not knowable as dead).
        nodes: Vec<DomainNode>,
    },
    /// The lock file could not be opened or locked.
    #[error("domain `{domain}`: lock file {}: {source}", path.display())]
    Io {
        /// The domain.
        domain: String,
        /// The lock file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The domain's nodes could not be listed.
    #[error(transparent)]
    Census(#[from] CensusError),
}

fn live_list(nodes: &[DomainNode]) -> String {
    if nodes.is_empty() {
        return "no iceoryx2 node alive there yet (it is starting)".into();
    }
    let names: Vec<String> = nodes.iter().map(ToString::to_string).collect();
    format!(
        "iceoryx2 lists {} live node(s) there: {}",
        nodes.len(),
        names.join(", ")
    )
}

/// A supervisor's hold on a domain; released (and its lock file removed)
/// on drop.
#[derive(Debug)]
pub struct DomainClaim {
    file: File,
    path: PathBuf,
}

/// Who holds a domain's lock.
enum Locked {
    Ours(DomainClaim),
    /// Another supervisor, by the pid it wrote (unknown while it writes).
    Theirs(Option<u32>),
}

/// The lock file of `domain`.
pub fn lock_path(domain: &str) -> PathBuf {
    PathBuf::from(SHM_DIR).join(format!("sepf-supervisor.{domain}.lock"))
}

impl DomainClaim {
    /// Claims `domain` for one stack: takes its lock, then refuses when
    /// iceoryx2 lists any node there that may be alive.
    pub fn acquire(domain: &str) -> Result<DomainClaim, ClaimError> {
        sepf_msgs::validate_domain(domain).map_err(|source| CensusError::InvalidDomain {
            domain: domain.to_owned(),
            source,
        })?;
        let claim = match Self::lock(domain)? {
            Locked::Ours(claim) => claim,
            Locked::Theirs(pid) => {
                return Err(ClaimError::Busy {
                    domain: domain.to_owned(),
                    supervisor: pid,
                    nodes: sepf_node::nodes_in_use(domain).unwrap_or_default(),
                })
            }
        };
        let alive = sepf_node::nodes_in_use(domain)?;
        if !alive.is_empty() {
            return Err(ClaimError::Busy {
                domain: domain.to_owned(),
                supervisor: None,
                nodes: alive,
            });
        }
        Ok(claim)
    }

    fn lock(domain: &str) -> Result<Locked, ClaimError> {
        let path = lock_path(domain);
        let io = |source| ClaimError::Io {
            domain: domain.to_owned(),
            path: path.clone(),
            source,
        };
        loop {
            let mut file = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .mode(0o600)
                .custom_flags(libc::O_NOFOLLOW)
                .open(&path)
                .map_err(io)?;
            // SAFETY: flock on a descriptor this function owns; no memory.
            if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
                let err = std::io::Error::last_os_error();
                if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
                    return Err(io(err));
                }
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Ok(Locked::Theirs(text.trim().parse().ok()));
            }
            // The holder before may have removed the file between our open
            // and our lock: then we hold a lock nobody else can see.
            let locked = file.metadata().map_err(io)?;
            let current = std::fs::symlink_metadata(&path);
            let same = current.is_ok_and(|m| m.dev() == locked.dev() && m.ino() == locked.ino());
            if !same {
                continue;
            }
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            writeln!(file, "{}", std::process::id()).map_err(io)?;
            return Ok(Locked::Ours(DomainClaim { file, path }));
        }
    }

    /// The lock file.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }
}

impl Drop for DomainClaim {
    fn drop(&mut self) {
        // Removed while still locked (see the module docs), then unlocked
        // by closing.
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.flush();
    }
}

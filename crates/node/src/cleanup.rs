//! Finding and removing what a domain left on disk.
//!
//! iceoryx2 0.10 keeps a domain's resources as files named
//! `<prefix><something>` in two places: shared memory (data segments,
//! dynamic service configs, connections, node monitors) in `/dev/shm`, and
//! static service and node descriptions under its root path (`/tmp/iceoryx2`
//! by default: `services/`, `nodes/`). Dropping every port and node of a
//! domain removes them, with one exception: iceoryx2 keeps a tiny
//! persistent per-domain node counter,
//! `/dev/shm/<prefix><hash>_node.<major>_<minor>_<patch>.global_mgmt`, that no
//! drop removes (by design: it must outlive every node; sepf's last node of
//! a domain removes it, see [`crate::census`]). A SIGKILLed process leaves
//! its share until a node of the same domain runs dead-node cleanup.
//!
//! The listing here is what tests check ("a clean shutdown leaves
//! nothing"); the sweep by prefix is for a test's (or the latency bench's)
//! own private domain only: it cannot tell a live node's file from a dead
//! one's. The supervisor and the services remove only what iceoryx2's
//! dead-node cleanup attributes to a dead node ([`crate::census`]).

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use iceoryx2::config::Config;
use sepf_msgs::DomainError;

/// Where iceoryx2 puts shared memory on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Suffix of iceoryx2's persistent per-domain management segment.
pub const GLOBAL_MGMT_SUFFIX: &str = ".global_mgmt";

/// Whether `path` is iceoryx2's persistent per-domain management segment,
/// the one file a clean shutdown of every node leaves (see module docs).
pub fn is_global_mgmt_segment(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|name| name.to_string_lossy().ends_with(GLOBAL_MGMT_SUFFIX))
}

fn root_dir() -> PathBuf {
    PathBuf::from(Config::global_config().global.root_path().to_string())
}

fn collect(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) -> io::Result<()> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let entry = entry?;
        let path = entry.path();
        let matches = entry.file_name().to_string_lossy().starts_with(prefix);
        if matches {
            out.push(path);
        } else if entry.file_type()?.is_dir() {
            collect(&path, prefix, out)?;
        }
    }
    Ok(())
}

/// The files (and directories) of `domain` that exist now, in `/dev/shm`
/// and under iceoryx2's root path. Empty after a clean shutdown.
pub fn domain_leftovers(domain: &str) -> Result<Vec<PathBuf>, io::Error> {
    let prefix = sepf_msgs::iceoryx2_prefix(domain).map_err(invalid)?;
    let mut found = Vec::new();
    collect(Path::new(SHM_DIR), &prefix, &mut found)?;
    collect(&root_dir(), &prefix, &mut found)?;
    found.sort();
    Ok(found)
}

/// Removes every file and directory of `domain` (see [`domain_leftovers`]);
/// returns how many entries were removed. Node directories
/// (`<root>/nodes/<node id>/`, named without the prefix) that this empties
/// are removed too. Only for a private domain (a test's) where no process
/// runs: it pulls shared memory from under live ports.
pub fn remove_domain_leftovers(domain: &str) -> Result<usize, io::Error> {
    let found = domain_leftovers(domain)?;
    let root = root_dir();
    let mut removed = 0;
    for path in &found {
        let result = if path.is_dir() {
            fs::remove_dir_all(path)
        } else {
            fs::remove_file(path)
        };
        match result {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        // A directory below one of iceoryx2's own (`nodes/<id>/`) that is
        // now empty belonged to this domain's node; `remove_dir` refuses
        // non-empty ones, so another domain's node directory stays.
        if let Some(parent) = path.parent() {
            let below_root_subdir = parent
                .strip_prefix(&root)
                .is_ok_and(|rel| rel.components().count() >= 2);
            if below_root_subdir {
                let _ = fs::remove_dir(parent);
            }
        }
    }
    Ok(removed)
}

fn invalid(e: DomainError) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, e)
}

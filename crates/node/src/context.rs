//! The iceoryx2 node of one process under the stack's domain.

use core::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::node::{CleanupState, NodeCreationFailure, NodeWaitFailure};
use iceoryx2::prelude::{Node, NodeBuilder, NodeName, SignalHandlingMode};
use sepf_msgs::{iceoryx2_prefix, DomainError, PROCESS_ID_LEN};

/// The iceoryx2 service type every sepf port uses: inter-process, not
/// thread safe (cheaper; ports stay on their thread).
pub type Ipc = iceoryx2::prelude::ipc::Service;

/// Why a [`NodeContext`] could not be made.
#[derive(Debug, thiserror::Error)]
pub enum NodeContextError {
    /// The domain breaks the domain rule (see `sepf_msgs::validate_domain`).
    #[error("invalid domain {domain:?}: {source}")]
    InvalidDomain {
        /// The refused domain.
        domain: String,
        /// The rule it broke.
        source: DomainError,
    },
    /// The process id is empty, longer than the heartbeat's 32 bytes,
    /// contains a NUL, or is no valid iceoryx2 node name.
    #[error("invalid process id {0:?}: 1..=32 bytes, no NUL")]
    InvalidProcessId(String),
    /// iceoryx2 refused to create the node.
    #[error("iceoryx2 node creation failed: {0:?}")]
    NodeCreation(NodeCreationFailure),
    /// SIGINT/SIGTERM arrived before the node was up: the caller should exit.
    #[error("termination requested during setup")]
    TerminationRequested,
    /// A file of the domain, or a directory iceoryx2 keeps its files in, is
    /// owned or writable by another user (or is a symbolic link): another
    /// local user may have prepared it to read or steer the stack, so no
    /// node is made.
    #[error(
        "refusing domain {domain:?}: {} {why}; another local user may have \
         prepared it to read or steer the stack (remove it, or give the stack a \
         private iceoryx2 root path, see docs/threat-model.md)",
        path.display()
    )]
    ForeignFile {
        /// The domain.
        domain: String,
        /// The offending file or directory.
        path: std::path::PathBuf,
        /// What is wrong with it, e.g. "is owned by uid 1001".
        why: String,
    },
}

/// Checks what another local user could have prepared before this stack
/// starts (docs/threat-model.md, "files made before the stack"): every
/// existing entry of the domain in `/dev/shm` and under iceoryx2's
/// `services/` directory must be a regular file (or directory) owned by
/// this user, not a symbolic link; the root path and its `services/` and
/// `nodes/` directories, where they exist, must belong to this user or
/// root and must not be writable by anyone else. iceoryx2 would otherwise
/// open such a file as its own (its node counter, for one, it opens if it
/// exists).
pub(crate) fn check_domain_files(
    domain: &str,
    prefix: &str,
    root: &std::path::Path,
) -> Result<(), NodeContextError> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions and cannot fail.
    let euid = unsafe { libc::geteuid() };
    let foreign = |path: &std::path::Path, why: String| NodeContextError::ForeignFile {
        domain: domain.to_owned(),
        path: path.to_owned(),
        why,
    };
    let check_dir = |dir: &std::path::Path| -> Result<(), NodeContextError> {
        let Ok(meta) = std::fs::symlink_metadata(dir) else {
            return Ok(()); // not there yet: iceoryx2 makes it, as this user
        };
        if meta.file_type().is_symlink() {
            return Err(foreign(dir, "is a symbolic link".into()));
        }
        if meta.uid() != euid && meta.uid() != 0 {
            return Err(foreign(dir, format!("is owned by uid {}", meta.uid())));
        }
        if meta.mode() & 0o022 != 0 {
            return Err(foreign(
                dir,
                format!("is writable by others (mode {:o})", meta.mode() & 0o7777),
            ));
        }
        Ok(())
    };
    let check_entries = |dir: &std::path::Path| -> Result<(), NodeContextError> {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return Ok(());
        };
        for entry in entries.flatten() {
            if !entry.file_name().to_string_lossy().starts_with(prefix) {
                continue;
            }
            let path = entry.path();
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue; // gone meanwhile
            };
            let kind = meta.file_type();
            if kind.is_symlink() {
                return Err(foreign(&path, "is a symbolic link".into()));
            }
            if !(kind.is_file() || kind.is_dir()) {
                return Err(foreign(&path, "is not a regular file".into()));
            }
            if meta.uid() != euid {
                return Err(foreign(&path, format!("is owned by uid {}", meta.uid())));
            }
        }
        Ok(())
    };
    check_entries(std::path::Path::new(crate::SHM_DIR))?;
    check_dir(root)?;
    for sub in ["services", "nodes"] {
        check_dir(&root.join(sub))?;
    }
    check_entries(&root.join("services"))
}

/// iceoryx2 0.10 creates each domain's persistent node counter
/// (`/dev/shm/<prefix>…_node.…global_mgmt`) readable and writable by every
/// user (0666, `enable_global_access`), while every other file of a domain
/// is owner-only. A sepf stack runs as one user: the counter becomes
/// owner-only too (0600), so another local user cannot open, corrupt or
/// exhaust it. Only a file this user owns is changed; failures are ignored
/// (the node works either way).
pub(crate) fn restrict_global_mgmt(prefix: &str) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let Ok(entries) = std::fs::read_dir(crate::SHM_DIR) else {
        return;
    };
    // SAFETY: geteuid has no preconditions and cannot fail.
    let euid = unsafe { libc::geteuid() };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(prefix) && name.ends_with(crate::GLOBAL_MGMT_SUFFIX)) {
            continue;
        }
        let path = entry.path();
        if let Ok(meta) = std::fs::symlink_metadata(&path) {
            if meta.is_file() && meta.uid() == euid && meta.mode() & 0o077 != 0 {
                let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// One process's iceoryx2 node under the stack's domain.
///
/// Every port made from it lives in the domain's iceoryx2 prefix
/// (`<domain>.`), so two stacks (or two tests) with different domains never
/// see each other.
pub struct NodeContext {
    /// Dropped by hand in `Drop`, before the domain's counter is released.
    node: core::mem::ManuallyDrop<Node<Ipc>>,
    config: Config,
    domain: String,
    process_id: String,
}

impl core::fmt::Debug for NodeContext {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("NodeContext")
            .field("domain", &self.domain)
            .field("process_id", &self.process_id)
            .finish_non_exhaustive()
    }
}

impl NodeContext {
    /// Creates the node `process_id` in `domain`.
    ///
    /// Starts from iceoryx2's global config (its config file if one exists)
    /// and sets the prefix from the domain. Node creation also removes the
    /// resources of dead nodes of this domain (iceoryx2's
    /// `cleanup_dead_nodes_on_creation`, on by default; it is forced on here
    /// so a restarted service never trips over its killed predecessor). It
    /// also installs iceoryx2's SIGINT/SIGTERM handler right away, so a
    /// signal during setup is remembered instead of killing the process.
    pub fn new(domain: &str, process_id: &str) -> Result<Self, NodeContextError> {
        let prefix = iceoryx2_prefix(domain).map_err(|source| NodeContextError::InvalidDomain {
            domain: domain.to_owned(),
            source,
        })?;
        let invalid_id = || NodeContextError::InvalidProcessId(process_id.to_owned());
        if process_id.is_empty() || process_id.len() > PROCESS_ID_LEN || process_id.contains('\0') {
            return Err(invalid_id());
        }
        let node_name = NodeName::new(process_id).map_err(|_| invalid_id())?;

        crate::logging::quiet_iceoryx2_logs();
        let mut config = crate::census::domain_config(domain).map_err(|source| {
            NodeContextError::InvalidDomain {
                domain: domain.to_owned(),
                source,
            }
        })?;
        config.global.node.cleanup_dead_nodes_on_creation = true;
        let root = std::path::PathBuf::from(config.global.root_path().to_string());
        check_domain_files(domain, &prefix, &root)?;

        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(NodeContextError::NodeCreation)?;

        restrict_global_mgmt(&prefix);

        // A zero-length wait installs iceoryx2's signal handler (it is lazy)
        // and reports a signal that already arrived.
        if let Err(NodeWaitFailure::TerminationRequest) = node.wait(Duration::ZERO) {
            return Err(NodeContextError::TerminationRequested);
        }

        Ok(Self {
            node: core::mem::ManuallyDrop::new(node),
            config,
            domain: domain.to_owned(),
            process_id: process_id.to_owned(),
        })
    }

    /// The iceoryx2 node, for what this crate does not wrap.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// The iceoryx2 config with the domain's prefix.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The domain.
    pub fn domain(&self) -> &str {
        &self.domain
    }

    /// This process's id in the stack.
    pub fn process_id(&self) -> &str {
        &self.process_id
    }

    /// Removes the resources of dead nodes of this domain (a SIGKILLed
    /// process leaves its shared memory behind until someone does this).
    /// The supervisor calls it before restarting a process.
    pub fn cleanup_dead_nodes(&self) -> CleanupState {
        self.node.try_cleanup_dead_nodes()
    }
}

impl Drop for NodeContext {
    /// Drops the node, then removes the domain's persistent node counter
    /// when no node of the domain is left (the last process of a domain
    /// started by hand leaves nothing in `/dev/shm`; see
    /// the `census` module for why that is safe). Ports still alive keep the
    /// node listed, so then nothing is removed.
    fn drop(&mut self) {
        // SAFETY: `node` is dropped exactly once, here, and never used after.
        unsafe { core::mem::ManuallyDrop::drop(&mut self.node) };
        crate::census::remove_counter_if_unused(&self.config);
    }
}

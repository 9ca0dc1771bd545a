//! Who lives in a domain, as iceoryx2 itself knows it, and iceoryx2's own
//! cleanup of the nodes that died.
//!
//! Every iceoryx2 node keeps a monitor (a file lock its process holds while
//! it lives), so `Node::list` tells a live node from a dead one without
//! guessing from file names: the supervisor asks before it starts a stack
//! (one domain, one stack), and the cleanups here touch only what a dead
//! node left (`DeadNodeView::try_remove_stale_resources`), never a live
//! node's file.

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::{NodeListFailure, NodeState, NodeView};
use iceoryx2::prelude::{CallbackProgression, FileName, Node, SemanticString};
use sepf_msgs::{iceoryx2_prefix, DomainError};

use crate::Ipc;

/// What iceoryx2 says about one node of a domain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// Its process holds the node's monitor.
    Alive,
    /// Its process died without removing the node.
    Dead,
    /// This user may not read its monitor (another user's node).
    Inaccessible,
    /// Its files are incomplete or inconsistent (mid-creation or damaged).
    Undefined,
}

impl Liveness {
    /// Whether the node may be in use: everything but [`Liveness::Dead`].
    /// A node this user cannot inspect, or one being created, counts as in
    /// use, so nothing of it is touched.
    pub fn in_use(self) -> bool {
        self != Liveness::Dead
    }
}

/// One node of a domain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DomainNode {
    /// Alive, dead, or not knowable.
    pub liveness: Liveness,
    /// Its process id, when its details are readable.
    pub pid: Option<i32>,
    /// Its node name (a sepf process id, e.g. `filter`), when readable.
    pub name: Option<String>,
}

impl std::fmt::Display for DomainNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = self.name.as_deref().unwrap_or("?");
        match self.pid {
            Some(pid) => write!(f, "`{name}` (pid {pid})"),
            None => write!(f, "`{name}` (pid unknown)"),
        }
    }
}

/// Why the nodes of a domain could not be listed.
#[derive(Debug, thiserror::Error)]
pub enum CensusError {
    /// The domain breaks the domain rule.
    #[error("invalid domain {domain:?}: {source}")]
    InvalidDomain {
        /// The refused domain.
        domain: String,
        /// The rule it broke.
        source: DomainError,
    },
    /// iceoryx2 could not list the nodes.
    #[error("listing the iceoryx2 nodes of domain {domain:?} failed: {failure:?}")]
    List {
        /// The domain.
        domain: String,
        /// iceoryx2's reason.
        failure: NodeListFailure,
    },
}

/// iceoryx2's global config (its config file, if any) with the prefix of
/// `domain`: what every node of the domain is made with.
pub fn domain_config(domain: &str) -> Result<Config, DomainError> {
    let prefix = iceoryx2_prefix(domain)?;
    crate::logging::quiet_iceoryx2_logs();
    let mut config = Config::global_config().clone();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| DomainError::InvalidCharacter('?'))?;
    Ok(config)
}

fn config_for(domain: &str) -> Result<Config, CensusError> {
    domain_config(domain).map_err(|source| CensusError::InvalidDomain {
        domain: domain.to_owned(),
        source,
    })
}

fn describe(state: &NodeState<Ipc>) -> DomainNode {
    let (liveness, details) = match state {
        NodeState::Alive(view) => (Liveness::Alive, view.details().as_ref()),
        NodeState::Dead(view) => (Liveness::Dead, view.details().as_ref()),
        NodeState::Inaccessible(_) => (Liveness::Inaccessible, None),
        NodeState::Undefined(_) => (Liveness::Undefined, None),
    };
    DomainNode {
        liveness,
        pid: details.map(|d| d.process_id().value()),
        name: details.map(|d| d.name().to_string()),
    }
}

/// Every node of `domain` iceoryx2 knows of, alive or not. Empty for a
/// domain nobody used (or whose nodes all ended cleanly).
pub fn domain_nodes(domain: &str) -> Result<Vec<DomainNode>, CensusError> {
    let config = config_for(domain)?;
    nodes_of(domain, &config)
}

pub(crate) fn nodes_of(domain: &str, config: &Config) -> Result<Vec<DomainNode>, CensusError> {
    let mut nodes = Vec::new();
    Node::<Ipc>::list(config, |state| {
        nodes.push(describe(&state));
        CallbackProgression::Continue
    })
    .map_err(|failure| CensusError::List {
        domain: domain.to_owned(),
        failure,
    })?;
    Ok(nodes)
}

/// The nodes of `domain` that may be in use (see [`Liveness::in_use`]).
pub fn nodes_in_use(domain: &str) -> Result<Vec<DomainNode>, CensusError> {
    let mut nodes = domain_nodes(domain)?;
    nodes.retain(|n| n.liveness.in_use());
    Ok(nodes)
}

/// Removes what the dead nodes of `domain` left, through iceoryx2's own
/// cleanup (a live node's files are never touched); returns how many dead
/// nodes were cleaned up. Needs no node of its own, so the supervisor can
/// call it after its own node is gone.
pub fn cleanup_dead_nodes_of(domain: &str) -> Result<usize, CensusError> {
    let config = config_for(domain)?;
    let mut cleaned = 0;
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|failure| CensusError::List {
        domain: domain.to_owned(),
        failure,
    })?;
    Ok(cleaned)
}

/// The process id of the node `node_id`, when iceoryx2 lists it with
/// readable details.
pub(crate) fn pid_of_node(config: &Config, node_id: UniqueNodeId) -> Option<i32> {
    let state = Node::<Ipc>::state_of(config, node_id).ok()??;
    describe(&state).pid
}

/// Removes the domain's persistent node counter (`…global_mgmt`, see
/// [`crate::cleanup`]) when iceoryx2 lists no node of the domain at all;
/// returns whether it was removed. iceoryx2 keeps the counter on purpose
/// (no drop removes it) and allows removing it only while no process uses
/// the domain: a node that is being created between the listing and the
/// removal has already drawn its id from the counter (it opens, increments
/// and closes it in one step), and ids stay unique without it (they hold
/// the process id and the creation time), so the next node simply starts a
/// new counter.
pub(crate) fn remove_counter_if_unused(config: &Config) -> bool {
    let mut any = false;
    let listed = Node::<Ipc>::list(config, |_| {
        any = true;
        CallbackProgression::Stop
    });
    let unused = listed.is_ok() && !any;
    if !unused {
        return false;
    }
    // SAFETY: iceoryx2's precondition is that no process uses the domain:
    // it lists no node of it (see above for one being created meanwhile).
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(config) }.unwrap_or(false)
}

/// `remove_counter_if_unused` for `domain`: what the last process of a
/// domain calls once every port and node of its own is gone.
pub fn release_unused_counter(domain: &str) -> Result<bool, CensusError> {
    Ok(remove_counter_if_unused(&config_for(domain)?))
}

//! The plumbing every service binary repeats around its own logic: the
//! identity flags (`--domain`, `--id`, `--heartbeat-ms`) checked by one set
//! of rules, the setup/runtime error with its exit status, opening the node
//! when a signal may already have arrived, the stats file at exit, and the
//! flow of `main` from parsed arguments to the exit status.
//!
//! Kept out of each service so the exit statuses and the checks the
//! supervisor relies on (a usage error is not restarted, a setup error is
//! reported as such) cannot drift apart between services.

use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;

use crate::stats::write_stats;
use crate::{
    exit_code, LoopError, LoopExit, NodeContext, NodeContextError, PortError, PublishError,
    TakeError,
};

/// A bad argument (exit status 2), worded `<flag>: <rule>`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ArgError {
    /// Neither `--domain` nor `SEPF_DOMAIN`.
    #[error("--domain: not given and SEPF_DOMAIN is not set")]
    NoDomain,
    /// A flag's value breaks its rule.
    #[error("{flag}: {rule}")]
    Invalid {
        /// The flag (or environment variable).
        flag: &'static str,
        /// The rule, with the value.
        rule: String,
    },
}

impl ArgError {
    /// `flag` breaks `rule`.
    pub fn invalid(flag: &'static str, rule: impl Into<String>) -> Self {
        Self::Invalid {
            flag,
            rule: rule.into(),
        }
    }
}

/// Who a service is in the stack: its domain, its process id, how often it
/// beats.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// iceoryx2 domain.
    pub domain: String,
    /// Process id (heartbeats, logs, stats file name).
    pub id: String,
    /// Heartbeat period.
    pub heartbeat: Duration,
}

impl Identity {
    /// `--domain` else `SEPF_DOMAIN`, `--id` else `SEPF_PROCESS_ID` else
    /// `default_id` (empty values count as not given), read through `env` so
    /// tests can pass their own; then [`Identity::check`].
    pub fn resolve(
        domain: Option<String>,
        id: Option<String>,
        heartbeat_ms: u64,
        default_id: &str,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, ArgError> {
        let domain = domain
            .or_else(|| env("SEPF_DOMAIN"))
            .filter(|d| !d.is_empty())
            .ok_or(ArgError::NoDomain)?;
        let id = id
            .or_else(|| env("SEPF_PROCESS_ID"))
            .filter(|id| !id.is_empty())
            .unwrap_or_else(|| default_id.to_owned());
        Self::check(domain, id, heartbeat_ms)
    }

    /// The domain rule of `sepf_msgs::validate_domain`; an id of 1..=32
    /// bytes without NUL or '/' (it names the stats file); a heartbeat period
    /// above 0.
    pub fn check(domain: String, id: String, heartbeat_ms: u64) -> Result<Self, ArgError> {
        sepf_msgs::validate_domain(&domain)
            .map_err(|e| ArgError::invalid("--domain", format!("{domain:?}: {e}")))?;
        if id.is_empty() || id.len() > sepf_msgs::PROCESS_ID_LEN || id.contains(['\0', '/']) {
            return Err(ArgError::invalid(
                "--id",
                format!("{id:?}: 1..=32 bytes, no NUL or '/'"),
            ));
        }
        if heartbeat_ms == 0 {
            return Err(ArgError::invalid("--heartbeat-ms", "must be > 0"));
        }
        Ok(Self {
            domain,
            id,
            heartbeat: Duration::from_millis(heartbeat_ms),
        })
    }
}

/// The identity flags of every service, flattened into its clap arguments
/// (`#[command(flatten)]`): one definition of `--domain`, `--id` and
/// `--heartbeat-ms`, their environment fallbacks and one set of rules
/// ([`Identity::check`]), so no service can start with an id another
/// refuses.
#[derive(Debug, Clone, PartialEq, Eq, clap::Args)]
pub struct IdentityArgs {
    /// iceoryx2 domain of the stack [default: env SEPF_DOMAIN].
    #[arg(long)]
    pub domain: Option<String>,
    /// Process id in the stack: heartbeats, logs, stats file [default: env
    /// SEPF_PROCESS_ID, else the service's own].
    #[arg(long)]
    pub id: Option<String>,
    /// Heartbeat period on stack/health, ms.
    #[arg(long, default_value_t = 100)]
    pub heartbeat_ms: u64,
}

impl IdentityArgs {
    /// [`Identity::resolve`] of these flags, `default_id` when no id is
    /// given, the environment read through `env`.
    pub fn resolve(
        &self,
        default_id: &str,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Identity, ArgError> {
        Identity::resolve(
            self.domain.clone(),
            self.id.clone(),
            self.heartbeat_ms,
            default_id,
            env,
        )
    }
}

/// The process environment, as [`Identity::resolve`] and [`stats_dir`]
/// read it.
pub fn process_env(name: &str) -> Option<String> {
    std::env::var(name).ok()
}

/// `SEPF_STATS_DIR` read through `env`, if set and not empty.
pub fn stats_dir(env: impl Fn(&str) -> Option<String>) -> Option<PathBuf> {
    env("SEPF_STATS_DIR")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
}

/// A service's `run` failed; each kind has its exit status.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// What the arguments name cannot be used once the service starts: a
    /// file that cannot be written, a sensor that cannot be built (exit 2).
    #[error("{0}")]
    Usage(String),
    /// iceoryx2 setup failed: node, ports, WaitSet (exit 3,
    /// [`exit_code::SETUP`]).
    #[error("setup: {0}")]
    Setup(String),
    /// The main loop failed (exit 1).
    #[error("runtime: {0}")]
    Runtime(String),
}

impl RunError {
    /// A setup failure of `what` (a port, the event loop, ...).
    pub fn setup(what: &str, e: impl Display) -> Self {
        Self::Setup(format!("{what}: {e}"))
    }

    /// The process exit status for this error.
    pub const fn exit_code(&self) -> i32 {
        match self {
            Self::Usage(_) => exit_code::USAGE,
            Self::Setup(_) => exit_code::SETUP,
            Self::Runtime(_) => exit_code::FAILURE,
        }
    }
}

/// A service's iceoryx2 setup failed (exit 3, [`exit_code::SETUP`]):
/// the node, a port, the event loop. One type for every service, so the
/// message names the part the same way everywhere.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The iceoryx2 node could not be created.
    #[error("setup: {0}")]
    Node(#[source] NodeContextError),
    /// A port could not be opened, e.g. a peer made the topic with another
    /// contract.
    #[error("setup: {topic}: {source}")]
    Port {
        /// The topic.
        topic: &'static str,
        /// Why.
        #[source]
        source: PortError,
    },
    /// The event loop or one of its attachments could not be set up.
    #[error("setup: {what}: {source}")]
    EventLoop {
        /// The part of the loop (`event loop`, `attach interval`, ...).
        what: &'static str,
        /// Why.
        #[source]
        source: LoopError,
    },
}

impl SetupError {
    /// A `map_err` for opening the port of `topic`.
    pub fn port(topic: &'static str) -> impl Fn(PortError) -> Self {
        move |source| Self::Port { topic, source }
    }

    /// A `map_err` for setting up `what` of the event loop.
    pub fn event_loop(what: &'static str) -> impl Fn(LoopError) -> Self {
        move |source| Self::EventLoop { what, source }
    }
}

/// A service's loop failed while running (exit 1, [`exit_code::FAILURE`]):
/// taking from or publishing on a topic, or the event loop itself.
#[derive(Debug, thiserror::Error)]
pub enum LoopFailure {
    /// Taking samples of `topic` failed.
    #[error("runtime: {topic}: {source}")]
    Receive {
        /// The topic.
        topic: &'static str,
        /// Why.
        #[source]
        source: TakeError,
    },
    /// Publishing on `topic` failed.
    #[error("runtime: {topic}: {source}")]
    Publish {
        /// The topic.
        topic: &'static str,
        /// Why.
        #[source]
        source: PublishError,
    },
    /// The event loop failed.
    #[error("runtime: {0}")]
    Loop(#[source] LoopError),
}

impl LoopFailure {
    /// A `map_err` for taking samples of `topic`.
    pub fn receive(topic: &'static str) -> impl Fn(TakeError) -> Self {
        move |source| Self::Receive { topic, source }
    }

    /// A `map_err` for publishing on `topic`.
    pub fn publish(topic: &'static str) -> impl Fn(PublishError) -> Self {
        move |source| Self::Publish { topic, source }
    }
}

/// An error that ends a service with its own exit status.
pub trait ServiceFailure: Display {
    /// The process exit status.
    fn exit_code(&self) -> i32;
}

impl ServiceFailure for RunError {
    fn exit_code(&self) -> i32 {
        RunError::exit_code(self)
    }
}

/// What a clean run ended with.
#[derive(Debug, Clone)]
pub struct Report {
    /// Why the loop ended (`None`: a signal arrived during setup).
    pub exit: Option<LoopExit>,
    /// The stats (the file's content).
    pub stats: Value,
    /// Where the stats file went, if `SEPF_STATS_DIR` was set.
    pub stats_file: Option<PathBuf>,
}

impl Report {
    /// A signal arrived during setup: nothing ran, no stats file.
    pub fn setup_interrupted(stats: Value) -> Self {
        Self {
            exit: None,
            stats,
            stats_file: None,
        }
    }

    /// [`Report::setup_interrupted`] with the stats naming the process
    /// (`id`, `pid`, `service`), said on stderr.
    pub fn terminated_during_setup(id: &str, service: &str) -> Self {
        tracing::info!("terminated during setup");
        Self::setup_interrupted(
            serde_json::json!({"id": id, "pid": std::process::id(), "service": service}),
        )
    }
}

/// The service's node in `domain` as `id`; `Ok(None)` when SIGINT/SIGTERM
/// arrived during setup, which is a clean stop, not a failure.
pub fn open_node(domain: &str, id: &str) -> Result<Option<NodeContext>, NodeContextError> {
    match NodeContext::new(domain, id) {
        Ok(ctx) => Ok(Some(ctx)),
        Err(NodeContextError::TerminationRequested) => Ok(None),
        Err(e) => Err(e),
    }
}

/// Writes the stats file into `dir` when there is one; failing to is a
/// runtime failure (the supervisor reads the file).
pub fn write_stats_into(
    dir: Option<&Path>,
    id: &str,
    stats: &Value,
) -> Result<Option<PathBuf>, RunError> {
    let Some(dir) = dir else {
        return Ok(None);
    };
    write_stats(dir, id, std::process::id(), stats)
        .map(Some)
        .map_err(|e| RunError::Runtime(format!("stats file in {}: {e}", dir.display())))
}

/// Writes the stats file to `$SEPF_STATS_DIR` (created if missing) when
/// the variable is set, and says where on stderr; a failure is only logged,
/// since the run itself went well. Returns the path written.
pub fn write_stats_file_logged(id: &str, stats: &Value) -> Option<PathBuf> {
    let dir = PathBuf::from(std::env::var_os("SEPF_STATS_DIR")?);
    let written = std::fs::create_dir_all(&dir)
        .and_then(|()| write_stats(&dir, id, std::process::id(), stats));
    match written {
        Ok(path) => {
            tracing::info!("stats written to {}", path.display());
            Some(path)
        }
        Err(e) => {
            tracing::error!("cannot write the stats file: {e}");
            None
        }
    }
}

/// What `main` does with parsed arguments, for every service: a bad
/// configuration is printed and exits with [`exit_code::USAGE`]; otherwise
/// `run` runs; a failure is printed and exits with its own status, a clean
/// run goes to `done` for the status. Installs the log subscriber
/// ([`crate::logging::init`]) first, so every service logs the same way;
/// messages go to stderr after `prefix`.
pub fn run_main<C, R, F: ServiceFailure>(
    prefix: &str,
    config: Result<C, impl Display>,
    run: impl FnOnce(C) -> Result<R, F>,
    done: impl FnOnce(R) -> i32,
) -> i32 {
    crate::logging::init();
    let config = match config {
        Ok(config) => config,
        Err(e) => {
            // A usage error is the answer to the command line, not a log
            // event: plain on stderr, whatever the log filter.
            eprintln!("{prefix}{e}");
            return exit_code::USAGE;
        }
    };
    match run(config) {
        Ok(outcome) => done(outcome),
        Err(e) => {
            tracing::error!("{prefix}{e}");
            e.exit_code()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn no_env(_: &str) -> Option<String> {
        None
    }

    #[test]
    fn identity_from_flags_then_environment_then_default() {
        assert_eq!(
            Identity::resolve(None, None, 100, "svc", no_env),
            Err(ArgError::NoDomain)
        );
        let env = |k: &str| match k {
            "SEPF_DOMAIN" => Some("env_dom".to_string()),
            "SEPF_PROCESS_ID" => Some("env_id".to_string()),
            _ => None,
        };
        let i = Identity::resolve(None, None, 100, "svc", env).unwrap();
        assert_eq!((i.domain.as_str(), i.id.as_str()), ("env_dom", "env_id"));
        let i = Identity::resolve(Some("d".into()), Some(String::new()), 7, "svc", no_env).unwrap();
        assert_eq!(i.id, "svc");
        assert_eq!(i.heartbeat, Duration::from_millis(7));
    }

    #[test]
    fn bad_identity_names_its_flag() {
        let err = |domain: &str, id: &str, hb: u64| {
            Identity::check(domain.into(), id.into(), hb)
                .unwrap_err()
                .to_string()
        };
        assert!(err("a.b", "x", 1).starts_with("--domain: \"a.b\""));
        assert!(err("d", "", 1).starts_with("--id"));
        assert!(err("d", "a/b", 1).starts_with("--id"));
        assert!(err("d", &"x".repeat(33), 1).starts_with("--id"));
        assert_eq!(err("d", "x", 0), "--heartbeat-ms: must be > 0");
    }

    #[test]
    fn exit_statuses_by_kind() {
        let status = |r: Result<(), RunError>| run_main("", Ok::<_, String>(()), |()| r, |()| 0);
        assert_eq!(status(Ok(())), exit_code::OK);
        assert_eq!(status(Err(RunError::setup("port", "x"))), exit_code::SETUP);
        assert_eq!(status(Err(RunError::Usage("x".into()))), exit_code::USAGE);
        assert_eq!(
            status(Err(RunError::Runtime("x".into()))),
            exit_code::FAILURE
        );
        let bad = run_main("", Err::<(), _>("bad"), |()| Ok::<_, RunError>(()), |()| 0);
        assert_eq!(bad, exit_code::USAGE);
    }
}

//! The exit statuses services use, so the supervisor can tell a signal stop
//! from a failure. (Input age, [`crate::age_ns`] and [`crate::is_stale`], is
//! the contract's stamp rule and lives in `sepf-msgs`.)

/// Process exit statuses of sepf services.
pub mod exit_code {
    /// Clean stop (SIGINT/SIGTERM or a requested stop).
    pub const OK: i32 = 0;
    /// A runtime failure (IPC error in the loop): restart by policy.
    pub const FAILURE: i32 = 1;
    /// Bad arguments or config: restarting will not help.
    pub const USAGE: i32 = 2;
    /// IPC setup failed (e.g. a peer with an incompatible contract, or
    /// exhausted service limits).
    pub const SETUP: i32 = 3;
}

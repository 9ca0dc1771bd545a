//! sepf-stack: stack files (schema, validation with errors that name the
//! file, the field and the rule) and the supervisor as a library. The `sepf`
//! command's `up` and `validate` are thin layers over this crate.

pub mod claim;
pub mod config;
pub mod health;
pub mod supervisor;

pub use claim::{ClaimError, DomainClaim};
pub use config::{
    load_stack, machine_cpus, parse_stack, ProcessSpec, Restart, RestartPolicy, Sched, SchedPolicy,
    Stack, StackError,
};
pub use health::{BeatLog, HealthError, IpcHealth};
pub use supervisor::{
    run, Beat, Event, HealthSource, NoHeartbeats, Options, Report, StopReason, Supervisor,
    WaitOutcome,
};

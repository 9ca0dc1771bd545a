//! The `sepf-operator` service: the pilot's input, published on
//! `operator/command` at a fixed rate.
//!
//! The input comes from a [`source::CommandSource`]; `--source script` plays
//! a scenario's `[[command]]` script (keyboard and gamepad sources are later
//! additions of the same trait). The process id defaults to `operator`.

pub mod config;
pub mod service;
pub mod source;

pub use config::{Args, ConfigError, OperatorConfig};
pub use service::{run, RunSummary, ServiceError};
pub use source::{CommandSource, PilotCommand, ScriptSource, SourceKind};

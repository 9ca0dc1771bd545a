//! The `sepf-operator` service: the pilot's input, published on
//! `operator/command` at a fixed rate.
//!
//! The input comes from a [`source::CommandSource`]: `--source script` plays
//! a scenario's `[[command]]` script; `--source keyboard` is terminal teleop
//! with a live top-down view ([`keyboard`], [`view`], [`tui`]); `--source
//! gamepad` reads an Xbox-style pad ([`gamepad`]). The process id defaults
//! to `operator`.

pub mod command;
pub mod config;
pub mod gamepad;
pub mod keyboard;
pub mod service;
pub mod source;
pub mod tui;
pub mod view;

pub use config::{Args, ConfigError, OperatorConfig};
pub use sepf_node::service::Report;
pub use service::{run, OperatorLoop, ServiceError};
pub use source::{CommandSource, InputError, PilotCommand, ScriptSource, SourceKind};

/// What `main` does with parsed arguments: resolve, run, exit status. Also
/// the entry of `sepf __service sepf-operator` (the multi-call binary).
pub fn main_with(args: Args) -> i32 {
    sepf_node::service::run_main("sepf-operator: ", args.resolve(), run, |report| {
        report
            .exit
            .map_or(sepf_node::exit_code::OK, |exit| exit.exit_code())
    })
}

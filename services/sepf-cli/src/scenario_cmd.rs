//! `sepf scenario run|random` (being written).

use std::process::ExitCode;

#[derive(Debug, clap::Subcommand)]
pub enum ScenarioCmd {
    /// Run scenario files (default: the built-in suite) in lockstep.
    Run,
}

pub fn run(_cmd: ScenarioCmd) -> ExitCode {
    eprintln!("sepf scenario: not available in this build yet");
    ExitCode::from(1)
}

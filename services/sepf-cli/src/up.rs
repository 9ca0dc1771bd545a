//! `sepf up` and `sepf validate` (being written).

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct UpArgs {}

#[derive(Debug, clap::Args)]
pub struct ValidateArgs {}

pub fn up(_a: UpArgs) -> ExitCode {
    eprintln!("sepf up: not available in this build yet");
    ExitCode::from(1)
}

pub fn validate(_a: ValidateArgs) -> ExitCode {
    eprintln!("sepf validate: not available in this build yet");
    ExitCode::from(1)
}

//! `sepf plot field` (being written).

use std::process::ExitCode;

#[derive(Debug, clap::Subcommand)]
pub enum PlotCmd {
    /// Contour slices of the SEPF at a given speed (the paper's Fig. 2).
    Field,
}

pub fn run(_cmd: PlotCmd) -> ExitCode {
    eprintln!("sepf plot: not available in this build yet");
    ExitCode::from(1)
}

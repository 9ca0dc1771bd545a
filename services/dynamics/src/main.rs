//! `sepf-dynamics`: arguments in, exit status out; everything else is in the
//! library's [`sepf_dynamics_service::run`].

use clap::Parser;

fn main() {
    let args = sepf_dynamics_service::Args::parse();
    std::process::exit(sepf_dynamics_service::main_with(args));
}

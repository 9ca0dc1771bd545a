//! `sepf-operator`: arguments and setup; the work is in the library's `run`.

use clap::Parser;
use sepf_node::exit_code;
use sepf_operator_service::{run, Args};

fn main() {
    let args = Args::parse();
    let config = match args.resolve() {
        Ok(config) => config,
        Err(e) => {
            eprintln!("sepf-operator: {e}");
            std::process::exit(exit_code::USAGE);
        }
    };
    match run(config) {
        Ok(summary) => {
            let code = summary.exit.map_or(exit_code::OK, |exit| exit.exit_code());
            std::process::exit(code);
        }
        Err(e) => {
            eprintln!("sepf-operator: {e}");
            std::process::exit(e.exit_code());
        }
    }
}

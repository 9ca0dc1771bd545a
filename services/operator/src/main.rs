//! `sepf-operator`: arguments in, exit status out; the work is in the
//! library's [`sepf_operator_service::run`].

use clap::Parser;

fn main() {
    let args = sepf_operator_service::Args::parse();
    std::process::exit(sepf_operator_service::main_with(args));
}

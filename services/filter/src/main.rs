//! `sepf-filter`: arguments in, exit status out; the work is in the
//! library's [`sepf_filter_service::run`].

use clap::Parser;

fn main() {
    let args = sepf_filter_service::Args::parse();
    std::process::exit(sepf_filter_service::main_with(args));
}

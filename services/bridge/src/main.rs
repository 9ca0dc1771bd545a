//! `sepf-bridge`: arguments in, exit status out; the work is in the
//! library's [`sepf_bridge::run`].

use clap::Parser;

fn main() {
    let args = sepf_bridge::Args::parse();
    std::process::exit(sepf_bridge::main_with(args));
}

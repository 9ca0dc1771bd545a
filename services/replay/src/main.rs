//! `sepf-replay`: arguments in, exit status out; everything else is in the
//! library's [`sepf_replay::run`].

use clap::Parser;

fn main() {
    let args = sepf_replay::Args::parse();
    std::process::exit(sepf_replay::main_with(args));
}

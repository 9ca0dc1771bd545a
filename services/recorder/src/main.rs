//! `sepf-recorder`: arguments in, exit status out; everything else is in
//! the library's [`sepf_recorder::run`].

use clap::Parser;

fn main() {
    let args = sepf_recorder::Args::parse();
    std::process::exit(sepf_recorder::main_with(args));
}

//! `sepf-fault-fixture`: the test-only binary around [`fixture`] (see there
//! for its modes). Built as a target of the system-test package only, so the
//! shipped `sepf` never carries it.

mod fixture;

fn main() {
    use clap::Parser;
    std::process::exit(fixture::main_with(fixture::Args::parse()));
}

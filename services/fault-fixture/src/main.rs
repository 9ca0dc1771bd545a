fn main() {
    use clap::Parser;
    std::process::exit(sepf_fault_fixture::main_with(
        sepf_fault_fixture::Args::parse(),
    ));
}

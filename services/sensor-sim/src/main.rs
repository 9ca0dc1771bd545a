//! `sepf-sensor-sim`: arguments in, exit status out; everything else is in
//! the library's [`sepf_sensor_sim_service::run`].

use clap::Parser;

fn main() {
    let args = sepf_sensor_sim_service::Args::parse();
    std::process::exit(sepf_sensor_sim_service::main_with(args));
}

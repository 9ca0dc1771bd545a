//! `sepf`: the user's command. Thin `main` (arguments, I/O, exit codes) over
//! library code that the tests call directly.

use clap::{Parser, Subcommand};
use std::io::Read;
use std::process::ExitCode;

mod eval;
mod flight;
mod flight_data;
mod flight_plot;
mod link_proxy;
mod plot;
mod recording;
mod scenario_cmd;
mod scenario_record;
mod scenario_sensors;
mod services;
mod up;

#[derive(Parser)]
#[command(
    name = "sepf",
    version,
    about = "SEPF collision avoidance for teleoperated multicopters"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// One filter step: a JSON request on stdin, the JSON response on
    /// stdout (the help text, which shows the request's shape, is given
    /// verbatim below: it is plain text, not Markdown).
    #[command(
        about = "One filter step: a JSON request on stdin, the JSON response on stdout",
        long_about = "One filter step: a JSON request on stdin, the JSON response on stdout.\n\n\
                      Request: {\"points\": [[x,y,z],...], \"v\": [x,y,z], \"v_in\": [x,y,z], \
                      \"params\": {...}} (body FLU, SI units; params optional, names as in \
                      docs/specification.md; a null coordinate stands for NaN)."
    )]
    Eval {
        /// TOML file of parameters (request params override it).
        #[arg(long, value_name = "FILE")]
        params: Option<String>,
        /// Evaluation path: auto, reference, scalar, batched or parallel.
        #[arg(long, default_value = "auto")]
        path: sepf::EvalPath,
        /// Pretty-print the response.
        #[arg(long)]
        pretty: bool,
    },
    /// Lockstep simulation runs: the built-in suite, scenario files, Monte Carlo.
    #[command(subcommand)]
    Scenario(scenario_cmd::ScenarioCmd),
    /// Pictures of the SEPF itself.
    #[command(subcommand)]
    Plot(plot::PlotCmd),
    /// Run a stack (without an argument: the embedded demo) until stopped.
    Up(up::UpArgs),
    /// Check a stack file without running it.
    Validate(up::ValidateArgs),
    /// Recordings of sepf-recorder (MCAP): what a flight holds.
    #[command(subcommand)]
    Flight(flight::FlightCmd),
    /// A bad link between a ground station and a vehicle: a TCP proxy that
    /// delays, jitters, loses and fades what it forwards.
    LinkProxy(link_proxy::LinkProxyArgs),
}

fn main() -> ExitCode {
    // The multi-call entry: `sepf __service sepf-filter ARGS...` runs a
    // service (see services.rs); checked before clap so the service's own
    // parser sees its arguments untouched.
    let mut argv = std::env::args_os();
    if argv.nth(1).is_some_and(|a| a == services::SERVICE_ARG) {
        let Some(bin) = argv.next().and_then(|b| b.into_string().ok()) else {
            eprintln!("sepf {}: which service?", services::SERVICE_ARG);
            return ExitCode::from(2);
        };
        let code = services::run_service(&bin, argv.collect());
        return ExitCode::from(code.clamp(0, 255) as u8);
    }
    // Diagnostics (`sepf up`'s cleanup notes, ...) go through the log; a
    // command's own output and usage errors stay plain.
    sepf_node::logging::init();
    match Cli::parse().command {
        Command::Eval {
            params,
            path,
            pretty,
        } => {
            let file_params = match params.as_deref().map(eval::params_file).transpose() {
                Ok(p) => p,
                Err(e) => return fail("eval", &e),
            };
            let mut input = String::new();
            if let Err(e) = std::io::stdin().read_to_string(&mut input) {
                return fail("eval", &format!("cannot read stdin: {e}"));
            }
            match eval::eval(&input, file_params.as_ref(), path) {
                Ok(out) => {
                    let text = if pretty {
                        serde_json::to_string_pretty(&out).expect("serialises")
                    } else {
                        eval::response_json(&out)
                    };
                    print_output(&text)
                }
                Err(e) => fail("eval", &e),
            }
        }
        Command::Scenario(cmd) => scenario_cmd::run(cmd),
        Command::Plot(cmd) => plot::run(cmd),
        Command::Up(args) => up::up(args),
        Command::Validate(args) => up::validate(args),
        Command::Flight(cmd) => flight::run(cmd),
        Command::LinkProxy(args) => link_proxy::run(args),
    }
}

/// Prints `sepf <cmd>: error: ...` on stderr; exit status 2 (bad input).
/// Writes a command's output and a newline to stdout. A reader that closed
/// the pipe early (`sepf eval | head`) is not an error of the command.
fn print_output(text: &str) -> ExitCode {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => fail("eval", &format!("cannot write stdout: {e}")),
    }
}

fn fail(cmd: &str, e: &dyn std::fmt::Display) -> ExitCode {
    eprintln!("sepf {cmd}: error: {e}");
    ExitCode::from(2)
}

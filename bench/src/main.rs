//! `sepf-bench`: measured, not guessed. Every figure is a median over runs in
//! one invocation, reported beside a baseline measured in the same run.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cloud;
mod kernel;

#[derive(Parser)]
#[command(name = "sepf-bench", version, about = "sepf benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Filter throughput: naive, scalar, batched, parallel, beside a plain
    /// read of the same bytes (the memory floor).
    Kernel(kernel::KernelArgs),
}

fn main() {
    if let Err(e) = run() {
        eprintln!("sepf-bench: error: {e:#}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    match Cli::parse().command {
        Command::Kernel(args) => {
            let report = kernel::run(&args)?;
            kernel::print_table(&report);
            if let Some(path) = &args.json {
                std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
                    .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
                eprintln!("kernel: wrote {}", path.display());
            }
        }
    }
    Ok(())
}

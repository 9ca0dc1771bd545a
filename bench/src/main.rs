//! `sepf-bench`: measured, not guessed. Every figure is a median over runs in
//! one invocation, reported beside a baseline measured in the same run.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cloud;
mod kernel;
mod latency;
mod latency_baseline;
mod latency_burn;
mod latency_ipc;
mod latency_monitor;
mod latency_plot;
mod latency_publisher;
mod latency_record;
mod latency_report;

#[derive(Parser)]
#[command(name = "sepf-bench", version, about = "sepf benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once at start: the size of the latency arguments does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Filter throughput: naive, scalar, batched, parallel, beside a plain
    /// read of the same bytes (the memory floor).
    Kernel(kernel::KernelArgs),
    /// The real multi-process stack under K CPU hogs: every hop and end to
    /// end, beside a raw iceoryx2 ping-pong and the bare kernel, in one run.
    Latency(latency::LatencyArgs),
    /// (internal) The latency benchmark's open-loop cloud publisher.
    #[command(hide = true)]
    PublishClouds(latency_publisher::PublishArgs),
    /// (internal) The echo side of the baseline ping-pong.
    #[command(hide = true)]
    PingpongEcho(latency_baseline::EchoArgs),
    /// (internal) One CPU hog for `latency --load`.
    #[command(hide = true)]
    Burn,
}

fn main() {
    sepf_node::logging::init();
    if let Err(e) = run() {
        tracing::error!("sepf-bench: error: {e:#}");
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
                tracing::info!("kernel: wrote {}", path.display());
            }
        }
        // `--record-ab`: the interleaved runs with and without the
        // recorder, their medians and ratios.
        Command::Latency(args) if args.record_ab.is_some() => latency_record::main_ab(&args)?,
        Command::Latency(args) => latency::main(&args)?,
        Command::PublishClouds(args) => latency_publisher::run(&args)?,
        Command::PingpongEcho(args) => latency_baseline::echo(&args)?,
        Command::Burn => latency_burn::run(),
    }
    Ok(())
}

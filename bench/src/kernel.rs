//! `sepf-bench kernel`: filter throughput of every evaluation path beside a
//! plain read of the same bytes, in one run, on one cloud.
//!
//! `batched` and `parallel` run the widest lane impl the CPU has;
//! `batched@IMPL` / `parallel@IMPL` force one (`avx512`, `avx2-vl`, `avx2`,
//! `portable`: [`sepf::LaneImpl`]), so impls compare within one run.
//! `--rounds R` interleaves the variants R times (each `seconds / R` per
//! round) so that a change in the machine's load hits all of them alike.

use crate::cloud::room_scan;
use anyhow::{Context, Result};
use glam::Vec3;
use sepf::{Aggregate, EvalPath, Filter, LaneImpl, Params};
use serde::Serialize;
use std::hint::black_box;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, clap::Args)]
pub struct KernelArgs {
    /// Points per cloud.
    #[arg(long, default_value_t = 300_000)]
    pub points: usize,
    /// SEPF exponent n (4 = the default; try 3.3 for a real exponent).
    #[arg(long, default_value_t = 4.0)]
    pub n: f32,
    /// Aggregation rule.
    #[arg(long, default_value = "axial")]
    pub aggregate: Aggregate,
    /// Time spent per variant (the median of as many runs as fit is reported).
    #[arg(long, default_value_t = 1.0)]
    pub seconds: f64,
    /// Variants to run (default: all); `batched@IMPL` and `parallel@IMPL`
    /// force a lane impl (auto, avx512, avx2-vl, avx2, portable).
    #[arg(long, value_delimiter = ',')]
    pub variants: Option<Vec<String>>,
    /// Interleaved rounds over the variants (the median is over all runs of
    /// all rounds); `seconds` is split between them.
    #[arg(long, default_value_t = 1)]
    pub rounds: usize,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
}

#[derive(Debug, Clone, Serialize)]
pub struct VariantResult {
    pub variant: String,
    pub ns_per_point: f64,
    pub mpoints_per_s: f64,
    pub runs: usize,
    /// Median time of `naive` divided by this one's.
    pub speedup_vs_naive: Option<f64>,
    /// This one's median time divided by `stream`'s (1 = at the memory floor).
    pub ratio_to_stream: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct KernelReport {
    pub points: usize,
    pub rounds: usize,
    pub n: f32,
    pub aggregate: Aggregate,
    pub results: Vec<VariantResult>,
    pub machine: Machine,
}

#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cpu: String,
    pub threads: usize,
    pub avx2_fma: bool,
    pub avx512f: bool,
    /// The lane impl `batched`/`parallel` run without `@IMPL`.
    pub lanes: String,
}

pub fn machine() -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    Machine {
        cpu,
        threads: rayon::current_num_threads(),
        avx2_fma: sepf::has_avx2_fma(),
        avx512f: LaneImpl::Avx512.is_available(),
        lanes: LaneImpl::Auto.resolve().to_string(),
    }
}

/// The memory floor: read every byte of the cloud once (a vectorised sum).
fn stream(points: &[Vec3]) -> f32 {
    let flat: &[f32] = bytemuck_floats(points);
    let mut acc = [0.0f32; 16];
    let chunks = flat.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..16 {
            acc[l] += c[l];
        }
    }
    acc.iter().sum::<f32>() + rest.iter().sum::<f32>()
}

fn bytemuck_floats(points: &[Vec3]) -> &[f32] {
    // glam's Vec3 is three f32 with no padding (size 12, align 4): checked
    // at compile time.
    const _: () = assert!(std::mem::size_of::<Vec3>() == 12);
    // SAFETY: `points` is `len` Vec3s, i.e. `3 * len` contiguous, aligned
    // f32s, borrowed for the lifetime of the returned slice.
    unsafe { std::slice::from_raw_parts(points.as_ptr() as *const f32, points.len() * 3) }
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// Runs `f` repeatedly for about `budget`, at least 3 times (after one
/// warm-up), appending the times to `times`.
fn measure(budget: f64, times: &mut Vec<Duration>, mut f: impl FnMut()) {
    f();
    let start = Instant::now();
    let mut k = 0;
    while k < 3 || (start.elapsed().as_secs_f64() < budget && k < 10_000) {
        let t = Instant::now();
        f();
        times.push(t.elapsed());
        k += 1;
    }
}

/// A variant name: `stream`, or an evaluation path with an optional
/// `@IMPL` lane impl.
fn parse_variant(name: &str) -> Result<Option<(EvalPath, LaneImpl)>> {
    if name == "stream" {
        return Ok(None);
    }
    let (path, lanes) = match name.split_once('@') {
        Some((p, l)) => (p, l.parse::<LaneImpl>().map_err(anyhow::Error::msg)?),
        None => (name, LaneImpl::Auto),
    };
    let path = match path {
        "naive" => EvalPath::Reference,
        "scalar" => EvalPath::Scalar,
        "batched" => EvalPath::Batched,
        "parallel" => EvalPath::Parallel,
        _ => anyhow::bail!(
            "unknown variant `{name}` (expected one of {}, batched@IMPL or parallel@IMPL)",
            ALL_VARIANTS.join(", ")
        ),
    };
    if lanes != LaneImpl::Auto && !matches!(path, EvalPath::Batched | EvalPath::Parallel) {
        anyhow::bail!("`{name}`: only batched and parallel take a lane impl");
    }
    Ok(Some((path, lanes)))
}

pub const ALL_VARIANTS: [&str; 5] = ["naive", "scalar", "batched", "parallel", "stream"];

pub fn run(args: &KernelArgs) -> Result<KernelReport> {
    let params = Params {
        n: args.n,
        aggregate: args.aggregate,
        ..Params::default()
    };
    let filter = Filter::new(params).context("invalid --n for the filter")?;
    let points = room_scan(args.points);
    // Flying forward along the room at 1.5 m/s, the pilot pushing forward-left.
    let v = Vec3::new(1.5, 0.0, 0.0);
    let v_in = Vec3::new(1.8, 0.4, 0.0);
    let variants: Vec<String> = match &args.variants {
        Some(v) => v.clone(),
        None => ALL_VARIANTS.iter().map(|s| s.to_string()).collect(),
    };
    let parsed = variants
        .iter()
        .map(|name| {
            let p = parse_variant(name)?;
            let f = match p {
                Some((_, lanes)) => Some(
                    filter
                        .clone()
                        .with_lanes(lanes)
                        .with_context(|| format!("`{name}`: this CPU cannot run that lane impl"))?,
                ),
                None => None,
            };
            Ok((name.clone(), p.map(|p| p.0), f))
        })
        .collect::<Result<Vec<_>>>()?;
    let rounds = args.rounds.max(1);
    let budget = args.seconds / rounds as f64;
    let mut times: Vec<Vec<Duration>> = vec![Vec::new(); parsed.len()];
    for round in 0..rounds {
        for ((name, path, f), times) in parsed.iter().zip(&mut times) {
            tracing::info!(
                "kernel: {name} on {} points (round {}/{rounds}) ...",
                args.points,
                round + 1
            );
            match (path, f) {
                (Some(path), Some(f)) => measure(budget, times, || {
                    black_box(f.step_with(*path, black_box(&points), v, v_in));
                }),
                _ => measure(budget, times, || {
                    black_box(stream(black_box(&points)));
                }),
            }
        }
    }
    let timed: Vec<(String, Duration, usize)> = parsed
        .iter()
        .zip(times)
        .map(|((name, _, _), t)| (name.clone(), t.len(), median(t)))
        .map(|(name, runs, t)| (name, t, runs))
        .collect();
    let find = |n: &str| {
        timed
            .iter()
            .find(|(v, _, _)| v == n)
            .map(|(_, t, _)| t.as_secs_f64())
    };
    let naive = find("naive");
    let stream_t = find("stream");
    let results = timed
        .iter()
        .map(|(variant, t, runs)| {
            let s = t.as_secs_f64();
            VariantResult {
                variant: variant.clone(),
                ns_per_point: s * 1e9 / args.points.max(1) as f64,
                mpoints_per_s: args.points as f64 / s / 1e6,
                runs: *runs,
                speedup_vs_naive: naive.map(|n| n / s),
                ratio_to_stream: stream_t.map(|st| s / st),
            }
        })
        .collect();
    Ok(KernelReport {
        points: args.points,
        rounds,
        n: args.n,
        aggregate: args.aggregate,
        results,
        machine: machine(),
    })
}

pub fn print_table(r: &KernelReport) {
    println!(
        "kernel: {} points, n = {}, {} — {} ({} threads, AVX2+FMA: {}, AVX-512F: {}, lanes: {}), {} round(s)",
        r.points,
        r.n,
        r.aggregate,
        r.machine.cpu,
        r.machine.threads,
        r.machine.avx2_fma,
        r.machine.avx512f,
        r.machine.lanes,
        r.rounds
    );
    println!(
        "{:<18} {:>12} {:>12} {:>8} {:>10} {:>10}",
        "variant", "ns/point", "Mpoints/s", "runs", "vs naive", "vs stream"
    );
    for v in &r.results {
        let f = |x: Option<f64>| x.map(|x| format!("{x:.2}x")).unwrap_or_else(|| "-".into());
        println!(
            "{:<18} {:>12.3} {:>12.1} {:>8} {:>10} {:>10}",
            v.variant,
            v.ns_per_point,
            v.mpoints_per_s,
            v.runs,
            f(v.speedup_vs_naive),
            f(v.ratio_to_stream)
        );
    }
}

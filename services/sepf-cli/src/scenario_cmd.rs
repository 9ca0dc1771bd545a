//! `sepf scenario run | random | compare`: lockstep simulation runs.
//!
//! - `run [FILE...]`: scenario files (paths or `builtin:NAME`; without any,
//!   the built-in suite). A table on stdout, progress on stderr, `--json OUT`
//!   in the shape of docs/architecture.md, `--plot DIR` one SVG per scenario.
//!   Exit 0 when every expectation holds, 1 when one fails, 2 for a bad file
//!   or argument (the message names the file, the field and the rule).
//! - `random --count N --seed S`: Monte Carlo episodes from
//!   [`sepf_sim::montecarlo`] (episode `i` from seed `S + i`). Reports the
//!   collisions (how many, which episodes), the distribution of the minimum
//!   clearance over episodes (min, p1, p5, p50) and the command-tracking
//!   fidelity (`tracking_free`, `tracking_all`: the mean over episodes of
//!   each episode's mean of `v·v_in/|v_in|²`, over the filter steps with no
//!   obstacle inside an outer SEPF and over all steps with a command). Exit 1
//!   when an episode collided. The JSON holds no wall-clock times, so one
//!   seed always gives the same file.
//!   `--world field` (the default) draws ground, sensor sets and noise;
//!   `--world lab` the clutter-only conditions of earlier reports. The
//!   uncommanded vertical drift (p50, p99, max over episodes) is reported
//!   beside the clearance. `--shard K/N` runs the K-th of N equal slices of
//!   the episodes (its JSON names the shard); `merge` joins the N parts into
//!   the report one run gives, byte for byte.
//! - `merge PART...`: joins shard reports (see `random`).
//! - `compare`: every rule (`axial`, `extremal`, `sum`, `mean`, and `none` =
//!   no filter) on the built-in suite and on the same Monte Carlo episodes;
//!   prints a Markdown table.
//!
//! Runs go to a rayon pool (`--threads`, default: all cores); each lockstep
//! run is single-threaded and deterministic, so results do not depend on the
//! thread count and are reported in input order.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use sepf::Aggregate;
use sepf_sim::montecarlo::{self, quantile, MonteCarloConfig, WorldKind};
use sepf_sim::resolve::load_scenario_arg;
use sepf_sim::scenario::ModelKind;
use sepf_sim::{builtin_scenarios, simulate, Run, RunOptions, Scenario, ScenarioResult, Status};
use serde::{Deserialize, Deserializer, Serialize};

use crate::plot;

/// An `--aggregate` value: a filter rule, or `none` (the filter bypassed:
/// `v_ref = v_in`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// Run the filter with this aggregation rule.
    Filter(Aggregate),
    /// No filter.
    None,
}

impl Rule {
    /// Every rule of the comparison, in table order.
    pub const ALL: [Rule; 5] = [
        Rule::Filter(Aggregate::Axial),
        Rule::Filter(Aggregate::Extremal),
        Rule::Filter(Aggregate::Sum),
        Rule::Filter(Aggregate::Mean),
        Rule::None,
    ];

    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Rule::Filter(a) => a.name(),
            Rule::None => "none",
        }
    }

    fn options(rule: Option<Rule>, seed: Option<u64>) -> RunOptions {
        RunOptions {
            aggregate: match rule {
                Some(Rule::Filter(a)) => Some(a),
                _ => None,
            },
            no_filter: rule == Some(Rule::None),
            seed,
            ..RunOptions::default()
        }
    }
}

impl std::str::FromStr for Rule {
    type Err = String;
    fn from_str(s: &str) -> Result<Rule, String> {
        if s == "none" {
            return Ok(Rule::None);
        }
        s.parse::<Aggregate>()
            .map(Rule::Filter)
            .map_err(|e| format!("{e}, or none (no filter)"))
    }
}

/// `--model` of `scenario random`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelArg {
    /// The velocity-tracking point mass the paper assumes.
    PointMass,
    /// Thrust + attitude: must tilt (and lag) before it brakes.
    Quadrotor,
}

impl ModelArg {
    fn kind(self) -> ModelKind {
        match self {
            ModelArg::PointMass => ModelKind::PointMass,
            ModelArg::Quadrotor => ModelKind::Quadrotor,
        }
    }
    fn name(self) -> &'static str {
        match self {
            ModelArg::PointMass => "point_mass",
            ModelArg::Quadrotor => "quadrotor",
        }
    }
}

/// `--world` of `scenario random` and `compare`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WorldArg {
    /// Ground, a drawn sensor set, noisy returns (the real conditions).
    Field,
    /// Clutter only: no ground, one ±45° lidar, clean returns (earlier reports).
    Lab,
}

impl WorldArg {
    fn kind(self) -> WorldKind {
        match self {
            WorldArg::Field => WorldKind::Field,
            WorldArg::Lab => WorldKind::Lab,
        }
    }
}

/// `--shard K/N`: the K-th (1-based) of N slices of the episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 1-based shard number.
    pub k: u64,
    /// Number of shards.
    pub n: u64,
}

impl Shard {
    /// The episode indices of this shard out of `count`: contiguous, the
    /// N slices cover `0..count` once.
    pub fn range(self, count: u64) -> std::ops::Range<u64> {
        let cut = |i: u64| (u128::from(count) * u128::from(i) / u128::from(self.n)) as u64;
        cut(self.k - 1)..cut(self.k)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let bad = || format!("`{s}`: must be K/N with 1 <= K <= N, e.g. 2/8");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n): (u64, u64) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if k == 0 || n == 0 || k > n {
            return Err(bad());
        }
        Ok(Shard { k, n })
    }
}

#[derive(Debug, clap::Subcommand)]
pub enum ScenarioCmd {
    /// Run scenario files (default: the built-in suite) in lockstep.
    Run(RunArgs),
    /// Monte Carlo: random cluttered worlds, an operator who aims at obstacles.
    Random(RandomArgs),
    /// Join the JSON reports of `random --shard K/N` runs into one report.
    Merge(MergeArgs),
    /// Every rule (and no filter) on the suite and on Monte Carlo episodes:
    /// a Markdown table.
    Compare(CompareArgs),
    /// A scenario's sensors as the filter's `--sensor` declarations (one
    /// line each), for a stack with one sepf-sensor-sim per sensor.
    Sensors(crate::scenario_sensors::SensorsArgs),
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Scenario files, or builtin:NAME (default: the whole built-in suite).
    #[arg(value_name = "FILE")]
    pub files: Vec<String>,
    /// Aggregation rule for every scenario (axial, extremal, sum, mean), or
    /// none to bypass the filter; default: each file's `[filter] aggregate`.
    #[arg(long, value_name = "RULE")]
    pub aggregate: Option<Rule>,
    /// Write the results as JSON to this file (`-`: stdout, the table then
    /// goes to stderr).
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Write one SVG per scenario (top view, and a side view when the run
    /// moves vertically) into this directory.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Write one MCAP per scenario into this directory, as `sepf up --record`
    /// writes a flight (contract and Foxglove channels, the world as a scene),
    /// on the simulated clock.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Replaces every file's `[sensor] seed` (noise and dropout draws).
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Worker threads (0: one per core).
    #[arg(long, value_name = "T", default_value_t = 0)]
    pub threads: usize,
    /// No progress lines on stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

#[derive(Debug, clap::Args)]
pub struct RandomArgs {
    /// Number of episodes.
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub count: u64,
    /// Base seed: episode i is generated from seed S + i.
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub seed: u64,
    /// Aggregation rule (axial, extremal, sum, mean) or none; default axial.
    #[arg(long, value_name = "RULE")]
    pub aggregate: Option<Rule>,
    /// Vehicle model.
    #[arg(long, value_enum, default_value = "point-mass")]
    pub model: ModelArg,
    /// Simulated seconds per episode.
    #[arg(long, value_name = "SECS", default_value_t = 20.0)]
    pub duration: f64,
    /// Write the report as JSON to this file (`-`: stdout).
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Worker threads (0: one per core).
    #[arg(long, value_name = "T", default_value_t = 0)]
    pub threads: usize,
    /// Write the scenario TOML of every collided episode into this
    /// directory (re-run one with `sepf scenario run FILE --plot DIR`).
    #[arg(long, value_name = "DIR")]
    pub save_failures: Option<PathBuf>,
    /// Write an SVG of every collided episode into this directory.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// With --save-failures / --plot: every episode, not only collided ones.
    #[arg(long)]
    pub all: bool,
    /// Fewer progress lines on stderr (collisions only).
    #[arg(long, short)]
    pub quiet: bool,
    /// Conditions: field (ground, sensor sets, noise) or lab (clutter only).
    #[arg(long, value_enum, default_value = "field")]
    pub world: WorldArg,
    /// Run only the K-th of N equal slices of the episodes (1-based), e.g.
    /// 2/8; join the N reports with `sepf scenario merge`.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
}

#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The `--json` reports of every shard of one sweep (any order).
    #[arg(value_name = "PART", required = true)]
    pub parts: Vec<PathBuf>,
    /// Write the merged report as JSON to this file (`-`: stdout).
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Monte Carlo episodes per rule.
    #[arg(long, value_name = "N", default_value_t = 1000)]
    pub count: u64,
    /// Base seed of the Monte Carlo episodes.
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub seed: u64,
    /// Vehicle model of the Monte Carlo episodes.
    #[arg(long, value_enum, default_value = "point-mass")]
    pub model: ModelArg,
    /// Simulated seconds per Monte Carlo episode.
    #[arg(long, value_name = "SECS", default_value_t = 20.0)]
    pub duration: f64,
    /// Write every figure as JSON to this file.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Worker threads (0: one per core).
    #[arg(long, value_name = "T", default_value_t = 0)]
    pub threads: usize,
    /// Conditions of the Monte Carlo episodes.
    #[arg(long, value_enum, default_value = "field")]
    pub world: WorldArg,
}

/// Entry point of `sepf scenario ...`.
pub fn run(cmd: ScenarioCmd) -> ExitCode {
    let (threads, result) = match cmd {
        ScenarioCmd::Run(a) => (a.threads, Box::new(move || run_files(a)) as Job),
        ScenarioCmd::Random(a) => (a.threads, Box::new(move || run_random(a)) as Job),
        ScenarioCmd::Merge(a) => (1, Box::new(move || run_merge(a)) as Job),
        ScenarioCmd::Compare(a) => (a.threads, Box::new(move || run_compare(a)) as Job),
        ScenarioCmd::Sensors(a) => return crate::scenario_sensors::run(a),
    };
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
        Ok(p) => p,
        Err(e) => return fail(&format!("cannot start {threads} worker threads: {e}")),
    };
    pool.install(result)
}

type Job = Box<dyn FnOnce() -> ExitCode + Send>;

/// `sepf scenario: error: ...` on stderr, exit status 2 (bad input).
fn fail(msg: &str) -> ExitCode {
    eprintln!("sepf scenario: error: {msg}");
    ExitCode::from(2)
}

/// The `--json` document of `scenario run` (docs/architecture.md).
#[derive(Debug, Serialize)]
struct RunReport<'a> {
    scenarios: &'a [ScenarioResult],
    summary: RunSummary,
}

#[derive(Debug, Serialize)]
struct RunSummary {
    total: usize,
    passed: usize,
    collisions: usize,
    /// Marked `[expected_failure]` and failing as described.
    expected_failures: usize,
    /// Marked but passing: the mark is out of date (fails the run).
    unexpected_passes: usize,
}

fn load_all(files: &[String]) -> Result<Vec<Scenario>, String> {
    if files.is_empty() {
        return builtin_scenarios().map_err(|e| e.to_string());
    }
    files
        .iter()
        .map(|f| load_scenario_arg(f).map_err(|e| e.to_string()))
        .collect()
}

/// Writes `text` to `path` (`-`: stdout), creating parent directories.
fn write_out(path: &Path, text: &str) -> Result<(), String> {
    if path == Path::new("-") {
        println!("{text}");
        return Ok(());
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| format!("{}: {e}", parent.display()))?;
    }
    fs::write(path, text).map_err(|e| format!("{}: cannot be written: {e}", path.display()))
}

/// Runs `jobs` on the current pool, in input order, calling `progress` as
/// each one finishes with `(done, total, result, seconds)`.
fn par_run<T, R, F, P>(jobs: &[T], work: F, progress: P) -> Vec<R>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync,
    P: Fn(usize, usize, &T, &R, f64) + Sync,
{
    let done = AtomicUsize::new(0);
    let total = jobs.len();
    jobs.par_iter()
        .with_max_len(1)
        .map(|job| {
            let t0 = Instant::now();
            let r = work(job);
            let k = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(k, total, job, &r, t0.elapsed().as_secs_f64());
            r
        })
        .collect()
}

/// `sepf scenario run`: every scenario in parallel (recorded with
/// `--record`), the plots, the table and the JSON report. Exit 0 when every
/// status is as expected, 1 otherwise, 2 on an error.
fn run_files(a: RunArgs) -> ExitCode {
    let scenarios = match load_all(&a.files) {
        Ok(s) => s,
        Err(e) => return fail(&e),
    };
    for dir in [&a.plot, &a.record].into_iter().flatten() {
        if let Err(e) = fs::create_dir_all(dir) {
            return fail(&format!("{}: cannot create: {e}", dir.display()));
        }
    }
    let stems = crate::scenario_record::unique_stems(&scenarios);
    let runs = match run_all(&a, &scenarios, &stems) {
        Ok(runs) => runs,
        Err(e) => return fail(&e),
    };
    if let (Some(dir), false) = (&a.record, a.quiet) {
        eprintln!(
            "recorded {} scenarios into {} (open a file in Foxglove; layout deploy/foxglove/sepf-layout.json)",
            runs.len(),
            dir.display()
        );
    }
    if let Some(dir) = &a.plot {
        if let Err(e) = write_plots(dir, &scenarios, &runs, &stems) {
            return fail(&e);
        }
    }
    let results: Vec<ScenarioResult> = runs.into_iter().map(|r| r.result).collect();
    if let Err(e) = report_results(&results, a.json.as_deref()) {
        return fail(&e);
    }
    if results.iter().all(|r| r.status.is_ok()) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

/// Runs every scenario on the pool, in input order (with `--record`: each
/// into its file named by `stems`), saying progress on stderr unless
/// `--quiet` or a single scenario. The trajectories are kept only for
/// `--plot`. A recording that failed fails the whole run, its errors
/// joined.
fn run_all(a: &RunArgs, scenarios: &[Scenario], stems: &[String]) -> Result<Vec<Run>, String> {
    let opts = Rule::options(a.aggregate, a.seed);
    let show_progress = !a.quiet && scenarios.len() > 1;
    let keep_trajectory = a.plot.is_some();
    let jobs: Vec<(&Scenario, &String)> = scenarios.iter().zip(stems).collect();
    let record_errors = std::sync::Mutex::new(Vec::new());
    let runs: Vec<Run> = par_run(
        &jobs,
        |(s, stem)| {
            let mut run = match &a.record {
                None => simulate(s, &opts),
                Some(dir) => simulate_recorded(s, &opts, dir, stem, &record_errors),
            };
            if !keep_trajectory {
                run.trajectory = Vec::new();
            }
            run
        },
        |k, n, (s, _), r, secs| {
            if show_progress {
                eprintln!(
                    "[{k}/{n}] {} … {} ({secs:.1} s)",
                    s.name,
                    verdict(&r.result)
                );
            }
        },
    );
    let record_errors = record_errors.into_inner().unwrap_or_default();
    if record_errors.is_empty() {
        Ok(runs)
    } else {
        Err(record_errors.join("; "))
    }
}

/// Runs `s` recording it into `dir` (its file named by `stem`); a file
/// that cannot be created or finished adds its error to `errors` (the run
/// itself still counts: without a file it is simulated unrecorded).
fn simulate_recorded(
    s: &Scenario,
    opts: &RunOptions,
    dir: &Path,
    stem: &str,
    errors: &std::sync::Mutex<Vec<String>>,
) -> Run {
    let path = crate::scenario_record::record_path(dir, stem);
    let params = sepf_sim::effective_params(s, opts);
    match crate::scenario_record::ScenarioRecorder::create(&path, s, &params) {
        Ok(mut recorder) => {
            let run = sepf_sim::simulate_observed(s, opts, &mut recorder);
            if let Err(e) = recorder.finish() {
                errors.lock().unwrap().push(e);
            }
            run
        }
        Err(e) => {
            errors.lock().unwrap().push(e);
            simulate(s, opts)
        }
    }
}

/// One SVG per run into `dir`, named by `stems`; the first that cannot be
/// drawn stops, naming its file.
fn write_plots(
    dir: &Path,
    scenarios: &[Scenario],
    runs: &[Run],
    stems: &[String],
) -> Result<(), String> {
    for ((s, r), stem) in scenarios.iter().zip(runs).zip(stems) {
        let path = dir.join(format!("{stem}.svg"));
        plot::scenario_svg(s, r, &path).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}

/// The results table (on stdout, or stderr when the JSON goes to stdout)
/// and, with `--json`, the JSON report.
fn report_results(results: &[ScenarioResult], json: Option<&Path>) -> Result<(), String> {
    let summary = RunSummary::of(results);
    let table = run_table(results, &summary);
    if json == Some(Path::new("-")) {
        eprint!("{table}");
    } else {
        print!("{table}");
    }
    if let Some(path) = json {
        let doc = RunReport {
            scenarios: results,
            summary,
        };
        let text = serde_json::to_string_pretty(&doc).expect("results serialise");
        write_out(path, &text)?;
    }
    Ok(())
}

impl RunSummary {
    /// The counts of `results`.
    fn of(results: &[ScenarioResult]) -> Self {
        let count = |f: fn(&ScenarioResult) -> bool| results.iter().filter(|r| f(r)).count();
        Self {
            total: results.len(),
            passed: count(|r| r.passed),
            collisions: count(|r| r.collided),
            expected_failures: count(|r| r.status == Status::ExpectedFailure),
            unexpected_passes: count(|r| r.status == Status::UnexpectedPass),
        }
    }
}

fn verdict(r: &ScenarioResult) -> &'static str {
    match (r.status, r.collided) {
        (Status::Passed, _) => "ok",
        (Status::ExpectedFailure, _) => "expected failure",
        (Status::UnexpectedPass, _) => "UNEXPECTED PASS (remove its [expected_failure])",
        (Status::Failed, true) => "FAILED (collision)",
        (Status::Failed, false) => "FAILED",
    }
}

fn run_table(results: &[ScenarioResult], s: &RunSummary) -> String {
    let mut out = String::new();
    let w = results
        .iter()
        .map(|r| r.name.chars().count())
        .max()
        .unwrap_or(8)
        .max(8);
    out += &format!(
        "{:<w$}  {:<8}  {:<6}  {:>9}  {:>10}  {:>8}  final position (m)\n",
        "scenario", "rule", "result", "collided", "min gap m", "speed",
    );
    for r in results {
        let p = r.final_position;
        out += &format!(
            "{:<w$}  {:<8}  {:<6}  {:>9}  {:>10.3}  {:>8.3}  [{:.2}, {:.2}, {:.2}]\n",
            r.name,
            r.aggregate,
            r.status.label(),
            if r.collided { "yes" } else { "no" },
            r.min_clearance_m,
            r.final_speed_mps,
            p[0],
            p[1],
            p[2],
        );
        if let Some(reason) = &r.expected_failure {
            out += &format!("    expected to fail until #12's filter amendment: {reason}\n");
        }
        for c in r.checks.iter().filter(|c| !c.passed) {
            out += &format!("    failed {}: {}\n", c.name, c.detail);
        }
        if r.status == Status::UnexpectedPass {
            out += "    every check holds: the [expected_failure] mark is out of date\n";
        }
    }
    out += &format!(
        "{} of {} passed, {} with a collision, {} expected failures, {} unexpected passes\n",
        s.passed, s.total, s.collisions, s.expected_failures, s.unexpected_passes
    );
    out
}

/// A clearance read back from a report: `null` is how JSON writes the
/// `+∞` of a world with nothing in it.
fn f32_or_infinity<'de, D: Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
    Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::INFINITY))
}

/// A time rounded to the microsecond: a decimal that reads back to the
/// same `f64`, so a merged report equals a single run byte for byte.
fn micros(t: f64) -> f64 {
    (t * 1e6).round() / 1e6
}

/// One Monte Carlo episode's outcome.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Episode index (0-based).
    pub index: u64,
    /// Seed it was generated from.
    pub seed: u64,
    /// Ground-truth collision.
    pub collided: bool,
    /// First contact, s.
    pub first_collision_t_s: Option<f64>,
    /// Smallest clearance between vehicle sphere and obstacles, m.
    #[serde(deserialize_with = "f32_or_infinity")]
    pub min_clearance_m: f32,
    /// When it occurred, s.
    pub min_clearance_t_s: f64,
    /// Uncommanded vertical drift: vertical distance flown while the
    /// command had no vertical component, m.
    pub vertical_drift_m: f32,
    /// Tracking with no obstacle inside an outer SEPF (`None`: no such step).
    pub tracking_free: Option<f32>,
    /// Tracking over every step with a command.
    pub tracking_all: Option<f32>,
    /// Largest speed, m/s.
    pub max_speed_mps: f32,
    /// Final position, world ENU, m.
    pub final_position: [f32; 3],
    /// Features of the world.
    pub features: Vec<String>,
    /// Obstacles in the world (the clutter, not the ground).
    pub obstacles: usize,
    /// Field world: the sensor set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor_set: Option<String>,
    /// Field world: the start's altitude above the ground, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub altitude_m: Option<f32>,
    /// Field world: mean spurious returns per scan and sensor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spurious_per_frame: Option<f32>,
    /// Field world: whether the sensors saw the vehicle's own legs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub self_returns: Option<bool>,
}

/// Aggregate figures over episodes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MonteCarloSummary {
    /// `axial`, ..., or `none`.
    pub aggregate: String,
    /// Episodes run.
    pub count: u64,
    /// Base seed.
    pub seed: u64,
    /// Vehicle model.
    pub model: String,
    /// Simulated seconds per episode.
    pub duration_s: f64,
    /// `field` or `lab`.
    pub world: String,
    /// Collisions: how many and which episodes.
    pub collisions: Collisions,
    /// Distribution over episodes of each episode's minimum clearance, m.
    pub min_clearance_m: Distribution,
    /// Mean over episodes of the per-episode tracking with no obstacle in
    /// range (1 = the command is flown exactly).
    pub tracking_free: Tracking,
    /// The same over every step with a command.
    pub tracking_all: Tracking,
    /// Distribution over episodes of the uncommanded vertical drift, m.
    pub vertical_drift_m: Spread,
}

/// The upper order statistics of a quantity that should stay small.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Spread {
    pub p50: f32,
    pub p99: f32,
    pub max: f32,
}

/// How many episodes collided, and which.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Collisions {
    /// Number of episodes with a collision.
    pub count: usize,
    /// Their indices.
    pub episodes: Vec<u64>,
}

/// Order statistics of a quantity over episodes.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Distribution {
    pub min: f32,
    pub p1: f32,
    pub p5: f32,
    pub p50: f32,
}

/// A mean over the episodes that have the quantity.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Tracking {
    /// Mean (NaN → null when no episode has it).
    pub mean: Option<f32>,
    /// Episodes that contributed.
    pub episodes: usize,
}

/// What a Monte Carlo sweep was run with: the figures of two reports can
/// only be joined when these agree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepConfig {
    /// Rule name.
    pub aggregate: String,
    /// Episodes in the whole sweep.
    pub count: u64,
    /// Base seed.
    pub seed: u64,
    /// Vehicle model name.
    pub model: String,
    /// Simulated seconds per episode.
    pub duration_s: f64,
    /// `field` or `lab`.
    pub world: String,
}

fn summarise(cfg: &SweepConfig, outcomes: &[EpisodeOutcome]) -> MonteCarloSummary {
    let mut gaps: Vec<f32> = outcomes.iter().map(|o| o.min_clearance_m).collect();
    gaps.sort_by(f32::total_cmp);
    let mut drift: Vec<f32> = outcomes.iter().map(|o| o.vertical_drift_m).collect();
    drift.sort_by(f32::total_cmp);
    let mean = |f: &dyn Fn(&EpisodeOutcome) -> Option<f32>| {
        let v: Vec<f64> = outcomes.iter().filter_map(f).map(f64::from).collect();
        Tracking {
            mean: (!v.is_empty()).then(|| (v.iter().sum::<f64>() / v.len() as f64) as f32),
            episodes: v.len(),
        }
    };
    let collided: Vec<u64> = outcomes
        .iter()
        .filter(|o| o.collided)
        .map(|o| o.index)
        .collect();
    MonteCarloSummary {
        aggregate: cfg.aggregate.clone(),
        count: cfg.count,
        seed: cfg.seed,
        model: cfg.model.clone(),
        duration_s: cfg.duration_s,
        world: cfg.world.clone(),
        collisions: Collisions {
            count: collided.len(),
            episodes: collided,
        },
        min_clearance_m: Distribution {
            min: quantile(&gaps, 0.0),
            p1: quantile(&gaps, 0.01),
            p5: quantile(&gaps, 0.05),
            p50: quantile(&gaps, 0.5),
        },
        tracking_free: mean(&|o| o.tracking_free),
        tracking_all: mean(&|o| o.tracking_all),
        vertical_drift_m: Spread {
            p50: quantile(&drift, 0.5),
            p99: quantile(&drift, 0.99),
            max: quantile(&drift, 1.0),
        },
    }
}

fn outcome(e: &montecarlo::Episode, run: &Run) -> EpisodeOutcome {
    let m = &run.metrics;
    EpisodeOutcome {
        index: e.index,
        seed: e.seed,
        collided: m.collided,
        first_collision_t_s: m.first_collision_t_s.map(micros),
        min_clearance_m: m.min_clearance_m,
        min_clearance_t_s: micros(m.min_clearance_t_s),
        vertical_drift_m: m.vertical_drift_m,
        tracking_free: m.tracking_free,
        tracking_all: m.tracking_all,
        max_speed_mps: m.max_speed_mps,
        final_position: m.final_position.to_array(),
        features: e.features.iter().map(|f| f.to_string()).collect(),
        obstacles: e.scenario.obstacles.len(),
        sensor_set: e.field.as_ref().map(|f| f.sensor_set.to_string()),
        altitude_m: e.field.as_ref().map(|f| f.altitude_m),
        spurious_per_frame: e.field.as_ref().map(|f| f.spurious_per_frame),
        self_returns: e.field.as_ref().map(|f| f.self_returns),
    }
}

/// Generates the episodes with indices in `range` of a sweep.
fn generate_episodes(
    range: std::ops::Range<u64>,
    seed: u64,
    model: ModelArg,
    duration: f64,
    world: WorldArg,
) -> Vec<montecarlo::Episode> {
    let cfg = MonteCarloConfig {
        duration_s: duration,
        model: model.kind(),
        world: world.kind(),
        ..MonteCarloConfig::default()
    };
    range
        .into_par_iter()
        .map(|i| montecarlo::episode(&cfg, seed, i))
        .collect()
}

fn check_duration(d: f64) -> Result<(), String> {
    if d.is_finite() && d > 0.5 && d <= 3600.0 {
        Ok(())
    } else {
        Err(format!("--duration {d}: must be > 0.5 and <= 3600 s"))
    }
}

/// How often (in episodes) a progress line is printed for `n` episodes.
fn progress_every(n: usize) -> usize {
    (n / 40).max(1)
}

fn run_random(a: RandomArgs) -> ExitCode {
    if let Err(e) = check_duration(a.duration) {
        return fail(&e);
    }
    if a.count == 0 {
        return fail("--count must be at least 1");
    }
    let rule = a.aggregate.unwrap_or(Rule::Filter(Aggregate::Axial));
    let opts = Rule::options(Some(rule), None);
    let t0 = Instant::now();
    let range = a.shard.map_or(0..a.count, |s| s.range(a.count));
    let first = range.start;
    let episodes = generate_episodes(range, a.seed, a.model, a.duration, a.world);
    let every = progress_every(episodes.len());
    let quiet = a.quiet;
    let outcomes: Vec<EpisodeOutcome> = par_run(
        &episodes,
        |e| {
            let mut run = simulate(&e.scenario, &opts);
            run.trajectory = Vec::new();
            outcome(e, &run)
        },
        |k, n, e, o, secs| {
            if o.collided {
                eprintln!(
                    "[{k}/{n}] {} (seed {}) … COLLISION at t = {:.2} s, min gap {:.3} m ({secs:.1} s)",
                    e.scenario.name,
                    e.seed,
                    o.first_collision_t_s.unwrap_or(f64::NAN),
                    o.min_clearance_m
                );
            } else if !quiet && (k % every == 0 || k == n) {
                let elapsed = t0.elapsed().as_secs_f64();
                let left = elapsed / k as f64 * (n - k) as f64;
                eprintln!(
                    "[{k}/{n}] {} … ok, min gap {:.3} m ({secs:.1} s; {elapsed:.0} s elapsed, about {left:.0} s left)",
                    e.scenario.name, o.min_clearance_m
                );
            }
        },
    );
    let cfg = SweepConfig {
        aggregate: rule.name().to_string(),
        count: a.count,
        seed: a.seed,
        model: a.model.name().to_string(),
        duration_s: a.duration,
        world: a.world.kind().name().to_string(),
    };
    let summary = summarise(&cfg, &outcomes);
    eprintln!(
        "{} episodes in {:.1} s of wall time",
        outcomes.len(),
        t0.elapsed().as_secs_f64()
    );

    for o in outcomes.iter().filter(|o| o.collided || a.all) {
        let e = &episodes[(o.index - first) as usize];
        if let Some(dir) = &a.save_failures {
            let path = dir.join(format!("{}.toml", e.scenario.name));
            if let Err(err) = write_out(&path, &e.toml) {
                return fail(&err);
            }
        }
        if let Some(dir) = &a.plot {
            let run = simulate(&e.scenario, &opts);
            let path = dir.join(format!("{}.svg", e.scenario.name));
            if let Err(err) = fs::create_dir_all(dir)
                .map_err(|x| x.to_string())
                .and_then(|_| plot::scenario_svg(&e.scenario, &run, &path))
            {
                return fail(&format!("{}: {err}", path.display()));
            }
        }
    }

    write_random_report(&summary, a.shard, &outcomes, a.json.as_deref())
}

/// The `--json` document of `scenario random` (and of `merge`): the
/// summary's fields, the shard (only in a shard's report), the episodes.
#[derive(Serialize)]
struct RandomDoc<'a> {
    #[serde(flatten)]
    summary: &'a MonteCarloSummary,
    #[serde(skip_serializing_if = "Option::is_none")]
    shard: Option<Shard>,
    episodes: &'a [EpisodeOutcome],
}

/// A report read back by `merge`: the sweep it belongs to, its shard and
/// its episodes (the summary is recomputed from them).
#[derive(Deserialize)]
struct PartDoc {
    #[serde(flatten)]
    config: SweepConfig,
    shard: Option<Shard>,
    episodes: Vec<EpisodeOutcome>,
}

/// Prints the text report, writes the JSON; exit 1 when an episode collided.
fn write_random_report(
    summary: &MonteCarloSummary,
    shard: Option<Shard>,
    outcomes: &[EpisodeOutcome],
    json: Option<&Path>,
) -> ExitCode {
    let mut report = random_report(summary);
    if let Some(s) = shard {
        report = format!(
            "shard {}/{} (episodes {:?}): join the {} reports with `sepf scenario merge`\n{report}",
            s.k,
            s.n,
            s.range(summary.count),
            s.n
        );
    }
    if json == Some(Path::new("-")) {
        eprint!("{report}");
    } else {
        print!("{report}");
    }
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&RandomDoc {
            summary,
            shard,
            episodes: outcomes,
        })
        .expect("report serialises");
        if let Err(e) = write_out(path, &text) {
            return fail(&e);
        }
    }
    if summary.collisions.count == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

/// `sepf scenario merge`: the parts must be the N shards of one sweep (same
/// configuration, each shard once); the episodes are joined in index order
/// and summarised as one run would be.
fn run_merge(a: MergeArgs) -> ExitCode {
    match merge_parts(&a.parts) {
        Ok((summary, outcomes)) => {
            write_random_report(&summary, None, &outcomes, a.json.as_deref())
        }
        Err(e) => fail(&e),
    }
}

fn merge_parts(parts: &[PathBuf]) -> Result<(MonteCarloSummary, Vec<EpisodeOutcome>), String> {
    let mut config: Option<SweepConfig> = None;
    let mut shards_seen: Vec<u64> = Vec::new();
    let mut n_shards: Option<u64> = None;
    let mut outcomes: Vec<EpisodeOutcome> = Vec::new();
    for path in parts {
        let name = path.display();
        let text = fs::read_to_string(path).map_err(|e| format!("{name}: cannot be read: {e}"))?;
        let doc: PartDoc = serde_json::from_str(&text)
            .map_err(|e| format!("{name}: not a `sepf scenario random --json` report: {e}"))?;
        let shard = doc.shard.ok_or_else(|| {
            format!("{name}: `shard`: missing: not the report of a `--shard K/N` run")
        })?;
        match &config {
            None => config = Some(doc.config.clone()),
            Some(c) if *c != doc.config => {
                return Err(format!(
                    "{name}: its sweep ({:?}) differs from the first part's ({c:?}): only shards of one sweep can be merged",
                    doc.config
                ))
            }
            Some(_) => {}
        }
        match n_shards {
            None => n_shards = Some(shard.n),
            Some(n) if n != shard.n => {
                return Err(format!(
                    "{name}: `shard`: {}/{} is not one of the {n} shards of the first part",
                    shard.k, shard.n
                ))
            }
            Some(_) => {}
        }
        if shards_seen.contains(&shard.k) {
            return Err(format!(
                "{name}: `shard`: {}/{} given twice",
                shard.k, shard.n
            ));
        }
        shards_seen.push(shard.k);
        let want = shard.range(doc.config.count);
        let got: Vec<u64> = doc.episodes.iter().map(|e| e.index).collect();
        if !got.iter().copied().eq(want.clone()) {
            return Err(format!(
                "{name}: `episodes`: shard {}/{} must hold episodes {want:?} in order",
                shard.k, shard.n
            ));
        }
        outcomes.extend(doc.episodes);
    }
    let (config, n) = match (config, n_shards) {
        (Some(c), Some(n)) => (c, n),
        _ => return Err("no parts given".to_string()),
    };
    let mut missing: Vec<u64> = (1..=n).filter(|k| !shards_seen.contains(k)).collect();
    missing.sort_unstable();
    if !missing.is_empty() {
        return Err(format!("shards {missing:?} of {n} are missing"));
    }
    outcomes.sort_by_key(|o| o.index);
    Ok((summarise(&config, &outcomes), outcomes))
}

fn fmt_opt(x: Option<f32>) -> String {
    x.map_or("-".to_string(), |v| format!("{v:.3}"))
}

fn random_report(s: &MonteCarloSummary) -> String {
    let d = s.min_clearance_m;
    let mut out = format!(
        "Monte Carlo: {} episodes of {} s, seeds {}..{}, rule {}, model {}, world {}\n",
        s.count,
        s.duration_s,
        s.seed,
        s.seed.wrapping_add(s.count - 1),
        s.aggregate,
        s.model,
        s.world
    );
    out += &format!("collisions: {}", s.collisions.count);
    if !s.collisions.episodes.is_empty() {
        let list: Vec<String> = s
            .collisions
            .episodes
            .iter()
            .map(|i| i.to_string())
            .collect();
        out += &format!(" (episodes {})", list.join(", "));
    }
    out += "\n";
    out += &format!(
        "min clearance (m): min {:.3}  p1 {:.3}  p5 {:.3}  p50 {:.3}\n",
        d.min, d.p1, d.p5, d.p50
    );
    out += &format!(
        "uncommanded vertical drift (m): p50 {:.3}  p99 {:.3}  max {:.3}\n",
        s.vertical_drift_m.p50, s.vertical_drift_m.p99, s.vertical_drift_m.max
    );
    out += &format!(
        "tracking v·v_in/|v_in|²: free {} ({} episodes), all {} ({} episodes)\n",
        fmt_opt(s.tracking_free.mean),
        s.tracking_free.episodes,
        fmt_opt(s.tracking_all.mean),
        s.tracking_all.episodes
    );
    out
}

/// The suite part of one row of the comparison.
#[derive(Debug, Clone, Serialize)]
struct SuiteFigures {
    total: usize,
    passed: usize,
    collisions: usize,
    min_clearance_m: f32,
    failed: Vec<String>,
    collided: Vec<String>,
    tracking_free: Tracking,
}

#[derive(Debug, Clone, Serialize)]
struct CompareRow {
    rule: &'static str,
    suite: SuiteFigures,
    monte_carlo: MonteCarloSummary,
}

/// One run of `scenario compare`: a built-in scenario or a Monte Carlo
/// episode, under one rule.
enum CompareTarget<'a> {
    Suite(&'a Scenario),
    Episode(&'a montecarlo::Episode),
}

impl CompareTarget<'_> {
    fn name(&self) -> &str {
        match self {
            CompareTarget::Suite(s) => s.name.as_str(),
            CompareTarget::Episode(e) => e.scenario.name.as_str(),
        }
    }
}

/// What one compare run gives: a suite result and its free-tracking figure,
/// or an episode outcome.
type CompareRun = (Option<ScenarioResult>, Option<EpisodeOutcome>, Option<f32>);

fn run_compare(a: CompareArgs) -> ExitCode {
    if let Err(e) = check_duration(a.duration) {
        return fail(&e);
    }
    let suite = match builtin_scenarios() {
        Ok(s) => s,
        Err(e) => return fail(&e.to_string()),
    };
    let t0 = Instant::now();
    let episodes = generate_episodes(0..a.count, a.seed, a.model, a.duration, a.world);
    let jobs = compare_jobs(&suite, &episodes);
    let runs = run_compare_jobs(&jobs);
    let per_rule = suite.len() + episodes.len();
    let rows: Vec<CompareRow> = Rule::ALL
        .into_iter()
        .enumerate()
        .map(|(ri, rule)| {
            let chunk = &runs[ri * per_rule..(ri + 1) * per_rule];
            compare_row(rule, chunk, suite.len(), &a)
        })
        .collect();
    eprintln!(
        "{} runs in {:.1} s of wall time",
        runs.len(),
        t0.elapsed().as_secs_f64()
    );
    print!(
        "{}",
        compare_table(&rows, a.count, a.seed, a.model, a.duration, a.world)
    );
    if let Some(path) = &a.json {
        let text = serde_json::to_string_pretty(&rows).expect("rows serialise");
        if let Err(e) = write_out(path, &text) {
            return fail(&e);
        }
    }
    ExitCode::SUCCESS
}

/// One job per (rule, scenario) and (rule, episode), so the pool stays
/// busy; results come back in this order: per rule, the suite, then the
/// episodes.
fn compare_jobs<'a>(
    suite: &'a [Scenario],
    episodes: &'a [montecarlo::Episode],
) -> Vec<(Rule, CompareTarget<'a>)> {
    let mut jobs = Vec::new();
    for rule in Rule::ALL {
        jobs.extend(suite.iter().map(|s| (rule, CompareTarget::Suite(s))));
        jobs.extend(episodes.iter().map(|e| (rule, CompareTarget::Episode(e))));
    }
    jobs
}

/// Runs every job on the pool, progress on stderr.
fn run_compare_jobs(jobs: &[(Rule, CompareTarget<'_>)]) -> Vec<CompareRun> {
    let every = progress_every(jobs.len());
    par_run(
        jobs,
        |(rule, target)| {
            let opts = Rule::options(Some(*rule), None);
            match target {
                CompareTarget::Suite(s) => {
                    let run = simulate(s, &opts);
                    (Some(run.result), None, run.metrics.tracking_free)
                }
                CompareTarget::Episode(e) => {
                    let mut run = simulate(&e.scenario, &opts);
                    run.trajectory = Vec::new();
                    (None, Some(outcome(e, &run)), None)
                }
            }
        },
        |k, n, (rule, target), _r, secs| {
            if k % every == 0 || k == n {
                eprintln!("[{k}/{n}] {} {} ({secs:.1} s)", rule.name(), target.name());
            }
        },
    )
}

/// The row of `rule` from its runs (`suite_len` suite runs, then the
/// episodes).
fn compare_row(rule: Rule, runs: &[CompareRun], suite_len: usize, a: &CompareArgs) -> CompareRow {
    let (suite_part, mc_part) = runs.split_at(suite_len);
    let outcomes: Vec<EpisodeOutcome> = mc_part.iter().filter_map(|r| r.1.clone()).collect();
    CompareRow {
        rule: rule.name(),
        suite: suite_figures(suite_part),
        monte_carlo: summarise(
            &SweepConfig {
                aggregate: rule.name().to_string(),
                count: a.count,
                seed: a.seed,
                model: a.model.name().to_string(),
                duration_s: a.duration,
                world: a.world.kind().name().to_string(),
            },
            &outcomes,
        ),
    }
}

/// The suite columns of a row: passes, collisions, the least clearance,
/// the names that failed or collided, the mean free-tracking figure.
fn suite_figures(suite_part: &[CompareRun]) -> SuiteFigures {
    let results: Vec<&ScenarioResult> = suite_part.iter().filter_map(|r| r.0.as_ref()).collect();
    let tf: Vec<f64> = suite_part
        .iter()
        .filter_map(|r| r.2)
        .map(f64::from)
        .collect();
    SuiteFigures {
        total: results.len(),
        passed: results.iter().filter(|r| r.passed).count(),
        collisions: results.iter().filter(|r| r.collided).count(),
        min_clearance_m: results
            .iter()
            .map(|r| r.min_clearance_m)
            .fold(f32::INFINITY, f32::min),
        failed: results
            .iter()
            .filter(|r| !r.passed)
            .map(|r| r.name.clone())
            .collect(),
        collided: results
            .iter()
            .filter(|r| r.collided)
            .map(|r| r.name.clone())
            .collect(),
        tracking_free: Tracking {
            mean: (!tf.is_empty()).then(|| (tf.iter().sum::<f64>() / tf.len() as f64) as f32),
            episodes: tf.len(),
        },
    }
}

fn compare_table(
    rows: &[CompareRow],
    count: u64,
    seed: u64,
    model: ModelArg,
    dur: f64,
    world: WorldArg,
) -> String {
    let mut out = String::new();
    let n_suite = rows.first().map_or(0, |r| r.suite.total);
    out += &format!(
        "Built-in suite ({n_suite} scenarios) and {count} Monte Carlo episodes ({} s each, seeds {seed}..{}, {}, {} world).\n\n",
        dur,
        seed.wrapping_add(count.saturating_sub(1)),
        model.name(),
        world.kind().name()
    );
    out += "| rule | suite passed | suite collisions | suite min clearance (m) | MC collisions | MC min clearance (m): min / p1 / p5 / p50 | MC vertical drift (m): p50 / p99 / max | MC tracking free | MC tracking all |\n";
    out += "|---|---|---|---|---|---|---|---|---|\n";
    for r in rows {
        let m = &r.monte_carlo;
        let d = m.min_clearance_m;
        out += &format!(
            "| {} | {}/{} | {} | {:.3} | {} / {} | {:.3} / {:.3} / {:.3} / {:.3} | {:.3} / {:.3} / {:.3} | {} | {} |\n",
            r.rule,
            r.suite.passed,
            r.suite.total,
            r.suite.collisions,
            r.suite.min_clearance_m,
            m.collisions.count,
            m.count,
            d.min,
            d.p1,
            d.p5,
            d.p50,
            m.vertical_drift_m.p50,
            m.vertical_drift_m.p99,
            m.vertical_drift_m.max,
            fmt_opt(m.tracking_free.mean),
            fmt_opt(m.tracking_all.mean),
        );
    }
    out += "\n";
    for r in rows {
        if !r.suite.failed.is_empty() {
            out += &format!(
                "- `{}` fails in the suite: {}{}\n",
                r.rule,
                r.suite.failed.join(", "),
                if r.suite.collided.is_empty() {
                    String::new()
                } else {
                    format!(" (collides in {})", r.suite.collided.join(", "))
                }
            );
        }
        if !r.monte_carlo.collisions.episodes.is_empty() {
            let list: Vec<String> = r
                .monte_carlo
                .collisions
                .episodes
                .iter()
                .take(20)
                .map(|i| i.to_string())
                .collect();
            let more = r.monte_carlo.collisions.count.saturating_sub(20);
            out += &format!(
                "- `{}` collides in Monte Carlo episodes {}{}\n",
                r.rule,
                list.join(", "),
                if more > 0 {
                    format!(" and {more} more")
                } else {
                    String::new()
                }
            );
        }
    }
    out
}

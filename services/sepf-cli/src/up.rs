//! `sepf up` and `sepf validate`: run a stack under the supervisor, with a
//! live one-line status and a summary; check a stack file.
//!
//! The supervisor (crates/stack) does the process work. This module adds the
//! monitor: the `sepf up` process subscribes to `vehicle/state` and
//! `filter/reference` in the stack's domain, so the status line, the
//! trajectory CSV and the summary come from the same shared memory the
//! services use, not from guesses.

use hdrhistogram::Histogram;
use sepf_msgs::{ReferenceStatus, VehicleState, VelocityReference, NO_SEQ};
use sepf_node::{Message, NodeContext, ProducerId, Subscriber};
use sepf_stack::supervisor::{Event, Options, Report, SuperviseError};
use sepf_stack::{BeatLog, ClaimError, DomainClaim, HealthError, IpcHealth, Stack, StackError};
use serde_json::{json, Map, Value};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::rc::Rc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The demo stack, embedded so `sepf up` needs no file.
pub const DEMO_STACK: &str = include_str!("../../../deploy/stacks/demo.toml");
/// How the embedded demo is named in messages.
pub const DEMO_NAME: &str = "<embedded demo: deploy/stacks/demo.toml>";

#[derive(Debug, clap::Args)]
pub struct UpArgs {
    /// The stack file (default: the embedded demo stack).
    pub stack: Option<PathBuf>,
    /// Stop cleanly after this many seconds.
    #[arg(long, value_name = "SECS")]
    pub duration: Option<f64>,
    /// Write DIR/summary.json and DIR/trajectory.csv (and the services'
    /// stats files under DIR/stats/).
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Run under this iceoryx2 domain instead of the file's (tests use a
    /// fresh one each).
    #[arg(long)]
    pub domain: Option<String>,
    /// Where to look for the service binaries first (default: next to `sepf`).
    #[arg(long = "bin-dir", value_name = "DIR")]
    pub bin_dirs: Vec<PathBuf>,
    /// No live status line.
    #[arg(long)]
    pub quiet: bool,
    /// Record every topic into FILE.mcap (adds `sepf-recorder`, or points the
    /// stack's own recorder there): contract bytes for `sepf flight replay`,
    /// Foxglove channels for viewing.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Serve a live view for Foxglove (WebSocket) at ADDR
    /// (default 127.0.0.1:8765): cloud, pose, v_in/v_ref/v_ca, SEPF surfaces.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::recording::DEFAULT_VIEW)]
    pub view: Option<String>,
}

#[derive(Debug, clap::Args)]
pub struct ValidateArgs {
    /// The stack file to check.
    pub stack: PathBuf,
    /// Also look for the binaries here.
    #[arg(long = "bin-dir", value_name = "DIR")]
    pub bin_dirs: Vec<PathBuf>,
}

/// Loads the stack named on the command line, or the embedded demo.
pub fn load(path: Option<&Path>) -> Result<Stack, sepf_stack::StackError> {
    match path {
        Some(p) => sepf_stack::load_stack(p),
        None => {
            let cwd = std::env::current_dir().unwrap_or_else(|_| PathBuf::from("."));
            sepf_stack::parse_stack(DEMO_STACK, DEMO_NAME, &cwd)
        }
    }
}

fn default_bin_dirs(extra: &[PathBuf]) -> Vec<PathBuf> {
    let mut dirs = extra.to_vec();
    dirs.extend(Options::default().bin_dirs);
    dirs
}

/// Services this binary carries run from it, unless `--bin-dir` holds a
/// separately built one (see services.rs).
fn resolver(explicit_dirs: &[PathBuf]) -> sepf_stack::supervisor::BinResolver {
    let dirs = explicit_dirs.to_vec();
    Arc::new(move |bin: &str| {
        if dirs.iter().any(|d| d.join(bin).is_file()) {
            return None;
        }
        crate::services::carried(bin)
    })
}

/// `sepf validate STACK`: exit 0 and the start order, or 2 and the error.
pub fn validate(args: ValidateArgs) -> ExitCode {
    let stack = match load(Some(&args.stack)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("sepf validate: error: {e}");
            return ExitCode::from(2);
        }
    };
    let dirs = default_bin_dirs(&args.bin_dirs);
    let mut ok = true;
    for (i, p) in stack.processes.iter().enumerate() {
        if let Err(searched) = sepf_stack::supervisor::resolve_bin(&p.bin, &stack.base_dir, &dirs) {
            if crate::services::carried(&p.bin).is_none() {
                eprintln!(
                    "sepf validate: warning: {}: process {} (`{}`): bin `{}` not found ({searched})",
                    stack.file, i, p.id, p.bin
                );
                ok = false;
            }
        }
    }
    let order: Vec<&str> = stack.processes.iter().map(|p| p.id.as_str()).collect();
    println!(
        "{}: stack `{}`, domain `{}`, {} processes, start order: {}{}",
        stack.file,
        stack.name,
        stack.domain,
        stack.processes.len(),
        order.join(" → "),
        if ok { "" } else { " (some binaries not found)" }
    );
    ExitCode::SUCCESS
}

/// One row of the trajectory CSV.
#[derive(Debug, Clone, Copy)]
struct TrajRow {
    t_s: f64,
    state: VehicleState,
    v_ref: [f32; 3],
    status: u32,
}

/// The one end-to-end latency `sepf up` shows, on the status line and in
/// the summary: from the cloud's `stamp_taken_ns` to the filter's
/// `stamp_published_ns` of the first reference computed on that cloud, read
/// from the references' own stamps (so the monitor's polling adds nothing).
/// The dynamics' own figure (to its reception) is in the summary as
/// `latency_us.at_dynamics`.
pub const LATENCY_DEFINITION: &str = "cloud taken → reference published, first per cloud";

/// What the monitor saw, fed from the supervisor's thread after each wait.
struct Monitor {
    states: Subscriber<VehicleState>,
    refs: Subscriber<VelocityReference>,
    t0_ns: u64,
    last_row_ns: u64,
    rows: Vec<TrajRow>,
    min_clearance: f32,
    collisions: u32,
    in_collision: bool,
    last_state: Option<VehicleState>,
    last_ref: Option<VelocityReference>,
    statuses: BTreeMap<&'static str, u64>,
    /// [`LATENCY_DEFINITION`], µs.
    e2e_us: Histogram<u64>,
    last_e2e_cloud: Option<u64>,
    /// The processes this stack started (every incarnation): only their
    /// samples count.
    own_pids: HashSet<i32>,
    /// Whether a publisher port belongs to this stack, once known.
    origins: HashMap<ProducerId, bool>,
    /// Samples from publishers of anyone else, per topic: left out of every
    /// figure, and the run is not clean.
    foreign: BTreeMap<&'static str, u64>,
    last_print: Instant,
    restarts: u32,
    tty: bool,
    quiet: bool,
    log: Arc<Mutex<StatusAwareLog>>,
}

/// Whether `origin` is a publisher of one of `own_pids`: resolved through
/// the topic's publisher list once per port. A port whose process is gone
/// before it could be looked up cannot be told: it counts as own (only a
/// port seen alive in another process is foreign).
fn is_own<T: Message>(
    origins: &mut HashMap<ProducerId, bool>,
    own_pids: &HashSet<i32>,
    sub: &Subscriber<T>,
    ctx: &NodeContext,
    origin: ProducerId,
) -> bool {
    if let Some(&own) = origins.get(&origin) {
        return own;
    }
    let pid = sub
        .publisher_pids(ctx)
        .into_iter()
        .find(|(id, _)| *id == origin)
        .and_then(|(_, pid)| pid);
    match pid {
        Some(pid) => *origins.entry(origin).or_insert(own_pids.contains(&pid)),
        None => true,
    }
}

impl Monitor {
    fn poll(&mut self, ctx: &NodeContext) {
        let now_ns = sepf_msgs::monotonic_ns();
        let mut states = Vec::new();
        let _ = self.states.for_each(|r| states.push(r));
        for r in states {
            if !is_own(
                &mut self.origins,
                &self.own_pids,
                &self.states,
                ctx,
                r.origin,
            ) {
                *self
                    .foreign
                    .entry(<VehicleState as Message>::TOPIC.service)
                    .or_default() += 1;
                continue;
            }
            self.on_state(r.msg);
        }
        let mut refs = Vec::new();
        let _ = self.refs.for_each(|r| refs.push(r));
        for r in refs {
            if !is_own(&mut self.origins, &self.own_pids, &self.refs, ctx, r.origin) {
                *self
                    .foreign
                    .entry(<VelocityReference as Message>::TOPIC.service)
                    .or_default() += 1;
                continue;
            }
            self.on_reference(r.msg);
        }
        if !self.quiet && self.last_print.elapsed() >= Duration::from_millis(500) {
            self.last_print = Instant::now();
            let line = self.status_line(now_ns);
            let mut log = self.log.lock().unwrap_or_else(|e| e.into_inner());
            log.status(&line, self.tty);
        }
    }

    fn on_state(&mut self, s: VehicleState) {
        if s.clearance_m.is_finite() {
            self.min_clearance = self.min_clearance.min(s.clearance_m);
            let hit = s.clearance_m <= 0.0;
            if hit && !self.in_collision {
                self.collisions += 1;
            }
            self.in_collision = hit;
        }
        // The trajectory at 20 Hz of state time.
        if s.stamp_taken_ns >= self.last_row_ns + 50_000_000 || self.rows.is_empty() {
            self.last_row_ns = s.stamp_taken_ns;
            let (v_ref, status) = self
                .last_ref
                .map(|r| (r.v_ref, r.status))
                .unwrap_or(([0.0; 3], ReferenceStatus::NoCloud as u32));
            self.rows.push(TrajRow {
                t_s: s.stamp_taken_ns.saturating_sub(self.t0_ns) as f64 * 1e-9,
                state: s,
                v_ref,
                status,
            });
        }
        self.last_state = Some(s);
    }

    fn on_reference(&mut self, m: VelocityReference) {
        // Once per cloud: a brake refresh or a command change re-publishes
        // on the same (older) cloud, which would read as a long latency.
        let first_on_cloud = m.cloud_seq != NO_SEQ
            && m.cloud_stamp_taken_ns != 0
            && self.last_e2e_cloud.replace(m.cloud_seq) != Some(m.cloud_seq);
        if first_on_cloud && m.stamp_published_ns >= m.cloud_stamp_taken_ns {
            let _ = self
                .e2e_us
                .record(((m.stamp_published_ns - m.cloud_stamp_taken_ns) / 1000).max(1));
        }
        let name = m.status().map(|s| s.as_str()).unwrap_or("unknown");
        *self.statuses.entry(name).or_default() += 1;
        self.last_ref = Some(m);
    }

    fn foreign_total(&self) -> u64 {
        self.foreign.values().sum()
    }

    fn status_line(&self, now_ns: u64) -> String {
        let t = now_ns.saturating_sub(self.t0_ns) as f64 * 1e-9;
        let mut s = format!("sepf up {t:6.1} s");
        if let Some(st) = self.last_state {
            let v = glam::Vec3::from(st.velocity_body);
            s += &format!(
                " | pos ({:6.2}, {:6.2}, {:5.2}) | speed {:4.2} m/s | clearance {:5.2} m (min {:5.2})",
                st.position[0],
                st.position[1],
                st.position[2],
                v.length(),
                st.clearance_m,
                self.min_clearance
            );
        } else {
            s += " | waiting for vehicle/state";
        }
        if let Some(r) = self.last_ref {
            let status = r.status().map(|s| s.as_str()).unwrap_or("?");
            s += &format!(
                " | ref {status} v_ref ({:5.2}, {:5.2}, {:5.2})",
                r.v_ref[0], r.v_ref[1], r.v_ref[2]
            );
        }
        if !self.e2e_us.is_empty() {
            s += &format!(
                " | latency p50 {} µs ({LATENCY_DEFINITION})",
                self.e2e_us.value_at_quantile(0.5)
            );
        }
        s += &format!(
            " | collisions {} | restarts {}",
            self.collisions, self.restarts
        );
        if self.foreign_total() > 0 {
            s += &format!(" | {} foreign samples ignored", self.foreign_total());
        }
        s
    }
}

/// The supervisor's log sink: forwards children's lines and keeps the live
/// status line (on a terminal) below them.
struct StatusAwareLog {
    /// stderr, or the log file while a `tty = true` process has the terminal.
    out: Box<dyn Write + Send>,
    status_shown: bool,
}

impl StatusAwareLog {
    fn status(&mut self, line: &str, tty: bool) {
        if tty {
            let _ = write!(self.out, "\r\x1b[K{line}");
            self.status_shown = true;
        } else {
            let _ = writeln!(self.out, "{line}");
        }
        let _ = self.out.flush();
    }
    fn clear(&mut self) {
        if self.status_shown {
            let _ = write!(self.out, "\r\x1b[K");
            self.status_shown = false;
        }
    }
}

impl Write for StatusAwareLog {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.clear();
        self.out.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// Forwards `Write` to the shared status-aware log (the supervisor wants a
/// `dyn Write + Send`).
struct SharedLog(Arc<Mutex<StatusAwareLog>>);
impl Write for SharedLog {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).flush()
    }
}

fn percentiles(h: &Histogram<u64>) -> Value {
    if h.is_empty() {
        return json!({"p50": null, "p90": null, "p99": null, "p999": null, "max": null, "count": 0});
    }
    json!({
        "p50": h.value_at_quantile(0.5),
        "p90": h.value_at_quantile(0.9),
        "p99": h.value_at_quantile(0.99),
        "p999": h.value_at_quantile(0.999),
        "max": h.max(),
        "count": h.len(),
    })
}

/// Reads every `*.json` the services wrote into the stats directory.
fn read_stats(dir: &Path) -> Vec<Value> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<(PathBuf, Value)> = entries
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
        .filter_map(|e| {
            let text = std::fs::read_to_string(e.path()).ok()?;
            Some((e.path(), serde_json::from_str(&text).ok()?))
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out.into_iter().map(|(_, v)| v).collect()
}

/// The summary of a run (`summary.json`, docs/architecture.md).
fn summary(
    stack: &Stack,
    report: &Report,
    mon: &Monitor,
    stats: &[Value],
    beats: &BeatLog,
) -> Value {
    // Loss per topic: the newest heartbeat of every process incarnation
    // carries its subscribers' loss counters (a killed process's last beat
    // still counts); stats files add what happened after the last beat.
    let mut lost: BTreeMap<String, u64> = BTreeMap::new();
    for t in sepf_msgs::TOPICS.iter() {
        lost.insert(t.service.to_string(), 0);
    }
    let mut from_stats: BTreeMap<(String, u64), BTreeMap<String, u64>> = BTreeMap::new();
    for s in stats {
        let id = s["id"].as_str().unwrap_or("").to_string();
        let pid = s["pid"].as_u64().unwrap_or(0);
        if let Some(m) = s["lost"].as_object() {
            let entry = from_stats.entry((id, pid)).or_default();
            for (k, v) in m {
                entry.insert(k.clone(), v.as_u64().unwrap_or(0));
            }
        }
    }
    for ((id, pid), hb) in beats.borrow().iter() {
        let exact = from_stats.get(&(id.clone(), *pid as u64));
        for t in sepf_msgs::TOPICS.iter() {
            let n = exact
                .and_then(|m| m.get(t.service).copied())
                .unwrap_or(hb.lost[t.id.index()]);
            *lost.entry(t.service.to_string()).or_default() += n;
        }
    }
    // The dynamics' own figure (cloud taken → reference received there),
    // as detail; the headline is the monitor's [`LATENCY_DEFINITION`].
    let at_dynamics = stats
        .iter()
        .filter(|s| s.get("end_to_end_us").is_some())
        .max_by_key(|s| s["end_to_end_us"]["count"].as_u64().unwrap_or(0))
        .map(|s| s["end_to_end_us"].clone());
    let e2e = percentiles(&mon.e2e_us);
    let mut min_clearance = mon.min_clearance;
    let mut collisions = mon.collisions as u64;
    for s in stats {
        if let Some(c) = s["min_clearance_m"].as_f64() {
            min_clearance = min_clearance.min(c as f32);
        }
        if let Some(c) = s["collisions"].as_u64() {
            collisions = collisions.max(c);
        }
    }
    let restarts: Map<String, Value> = report
        .restarts
        .iter()
        .map(|(k, v)| (k.clone(), json!(v)))
        .collect();
    let restart_to_ready: Map<String, Value> = report
        .restart_to_ready
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                json!(v.iter().map(|d| d.as_secs_f64()).collect::<Vec<_>>()),
            )
        })
        .collect();
    json!({
        "stack": stack.name,
        "domain": stack.domain,
        "duration_s": report.elapsed.as_secs_f64(),
        "stop_reason": report.reason.to_string(),
        "clean": report.reason.is_clean()
            && mon.foreign_total() == 0
            && report.not_ready_at_stop.is_empty(),
        "not_ready_at_stop": report.not_ready_at_stop,
        "foreign_samples": mon.foreign,
        "collisions": collisions,
        "min_clearance_m": if min_clearance.is_finite() { json!(min_clearance) } else { Value::Null },
        "final_position": mon.last_state.map(|s| json!(s.position)),
        "restarts": restarts,
        "restart_to_ready_s": restart_to_ready,
        "killed_at_stop": report.killed_at_stop,
        "lost": lost,
        "latency_us": {
            "end_to_end": {"p50": e2e["p50"], "p99": e2e["p99"], "max": e2e["max"]},
            "end_to_end_detail": e2e,
            "definition": LATENCY_DEFINITION,
            "at_dynamics": at_dynamics,
        },
        "references": mon.statuses,
        "states_seen": mon.rows.len(),
    })
}

fn write_trajectory(path: &Path, rows: &[TrajRow]) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        out,
        "t_s,x,y,z,vx_body,vy_body,vz_body,yaw_rad,clearance_m,vref_x,vref_y,vref_z,status"
    )?;
    for r in rows {
        let s = &r.state;
        let q = glam::Quat::from_array(s.orientation);
        let (yaw, _, _) = q.to_euler(glam::EulerRot::ZYX);
        let status = ReferenceStatus::try_from(r.status)
            .map(|s| s.as_str())
            .unwrap_or("unknown");
        writeln!(
            out,
            "{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{}",
            r.t_s,
            s.position[0],
            s.position[1],
            s.position[2],
            s.velocity_body[0],
            s.velocity_body[1],
            s.velocity_body[2],
            yaw,
            s.clearance_m,
            r.v_ref[0],
            r.v_ref[1],
            r.v_ref[2],
            status
        )?;
    }
    out.flush()
}

fn print_summary(v: &Value) {
    let f = |x: &Value| {
        x.as_f64()
            .map(|x| format!("{x:.3}"))
            .unwrap_or_else(|| "-".into())
    };
    let us = |x: &Value| {
        x.as_u64()
            .map(|x| format!("{x} µs"))
            .unwrap_or_else(|| "-".into())
    };
    println!(
        "sepf up: stack `{}` (domain `{}`) ran {:.1} s: {}",
        v["stack"].as_str().unwrap_or(""),
        v["domain"].as_str().unwrap_or(""),
        v["duration_s"].as_f64().unwrap_or(0.0),
        v["stop_reason"].as_str().unwrap_or("")
    );
    println!(
        "  collisions: {}   min clearance: {} m",
        v["collisions"],
        f(&v["min_clearance_m"])
    );
    let e = &v["latency_us"]["end_to_end"];
    println!(
        "  latency ({}): p50 {}  p99 {}  max {}",
        v["latency_us"]["definition"].as_str().unwrap_or(""),
        us(&e["p50"]),
        us(&e["p99"]),
        us(&e["max"])
    );
    let join = |m: &Value| {
        m.as_object()
            .map(|m| {
                m.iter()
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default()
    };
    println!("  lost: {}", join(&v["lost"]));
    println!("  restarts: {}", join(&v["restarts"]));
    println!("  references: {}", join(&v["references"]));
    if v["foreign_samples"]
        .as_object()
        .is_some_and(|m| !m.is_empty())
    {
        println!(
            "  foreign samples (another program's publishers, left out above): {}",
            join(&v["foreign_samples"])
        );
    }
    if let Some(ids) = v["not_ready_at_stop"].as_array().filter(|a| !a.is_empty()) {
        let ids: Vec<&str> = ids.iter().filter_map(Value::as_str).collect();
        println!(
            "  critical processes not ready at the stop: {}",
            ids.join(", ")
        );
    }
    if v["clean"] == Value::Bool(false) {
        println!("  clean: false");
    }
}

fn describe_event(e: &Event) -> Option<String> {
    Some(match e {
        Event::Spawned { id, pid } => format!("started {id} (pid {pid})"),
        Event::Ready { id, after } => format!("{id} ready after {:.2} s", after.as_secs_f64()),
        Event::Exited {
            id,
            status,
            failure,
        } => {
            format!(
                "{id} exited: {status}{}",
                if *failure { " (failure)" } else { "" }
            )
        }
        Event::Hung { id, silent_for } => format!(
            "{id} missed its heartbeat for {:.2} s: killed",
            silent_for.as_secs_f64()
        ),
        Event::StartTimeout { id } => format!("{id} did not become ready in time: killed"),
        Event::Restarting { id, attempt, delay } => format!(
            "restarting {id} in {:.2} s (restart {attempt})",
            delay.as_secs_f64()
        ),
        Event::GaveUp { id, critical } => format!(
            "{id} gave up{}",
            if *critical {
                " (critical: stopping the stack)"
            } else {
                ""
            }
        ),
        Event::Stopping { reason } => format!("stopping: {reason}"),
        Event::Stopped { id, killed } => format!(
            "{id} stopped{}",
            if *killed {
                " (SIGKILL after the grace time)"
            } else {
                ""
            }
        ),
    })
}

/// Why `sepf up` stopped before or after running the stack.
#[derive(Debug, thiserror::Error)]
pub enum UpError {
    /// The stack file was refused.
    #[error("{0}")]
    Stack(#[from] StackError),
    /// `--domain` breaks the domain rule.
    #[error("--domain: {0}")]
    Domain(sepf_msgs::DomainError),
    /// `--duration` is not a positive number of seconds.
    #[error("--duration: must be a positive number of seconds")]
    Duration,
    /// A directory or file `sepf up` writes could not be made.
    #[error("cannot create {}: {source}", path.display())]
    Create {
        /// What could not be made.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A `tty = true` process needs a terminal `sepf up` does not have.
    #[error(
        "{file}: process `{id}` has tty = true, but stdin and stdout of `sepf up` are not \
         both a terminal: run it in a terminal (over SSH: `ssh -t`)"
    )]
    NoTerminal {
        /// The stack file.
        file: String,
        /// The process.
        id: String,
    },
    /// `--record`/`--view` cannot describe the stack's filter to the
    /// recorder.
    #[error("{file}: --record/--view: {message}")]
    Record {
        /// The stack file.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// The domain is taken or in use (one domain, one stack).
    #[error(transparent)]
    Claim(#[from] ClaimError),
    /// The supervisor's own node or health port could not be made.
    #[error("{0}")]
    Health(#[from] HealthError),
    /// The monitor's subscribers could not be made.
    #[error("{0}")]
    Monitor(#[from] sepf_node::PortError),
    /// The stack could not be started at all.
    #[error("{0}")]
    Supervise(#[from] SuperviseError),
    /// The report could not be written.
    #[error("cannot write the report to {}: {source}", dir.display())]
    Report {
        /// The report directory.
        dir: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

impl UpError {
    /// The exit status: 2 for what the user can fix in the command or the
    /// stack file (nothing was started), 3 when the node layer failed,
    /// 1 when the report could not be written after a run.
    pub fn exit_code(&self) -> u8 {
        match self {
            UpError::Health(_) | UpError::Monitor(_) => 3,
            UpError::Report { .. } => 1,
            _ => 2,
        }
    }
}

/// Where the log goes: stderr, or a file while a `tty = true` process has
/// the terminal.
struct LogSink {
    out: Box<dyn Write + Send>,
    file: Option<PathBuf>,
    /// The `tty = true` process, if any (then no status line).
    tty_id: Option<String>,
}

/// The stack as the command line asks for it: the file (or the demo), the
/// `--domain` override, a valid `--duration`.
fn resolve_stack(args: &UpArgs) -> Result<Stack, UpError> {
    let mut stack = load(args.stack.as_deref())?;
    if let Some(d) = &args.domain {
        sepf_msgs::validate_domain(d).map_err(UpError::Domain)?;
        stack.domain = d.clone();
    }
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(UpError::Duration);
        }
    }
    Ok(stack)
}

/// Where the services write their stats files.
fn make_stats_dir(args: &UpArgs) -> Result<PathBuf, UpError> {
    let dir = match &args.report {
        Some(dir) => dir.join("stats"),
        None => std::env::temp_dir().join(format!("sepf-up-{}", std::process::id())),
    };
    std::fs::create_dir_all(&dir).map_err(|source| UpError::Create {
        path: dir.clone(),
        source,
    })?;
    Ok(dir)
}

/// A `tty = true` process (a TUI) gets the terminal: no live status line,
/// and while stderr is that terminal the logs go to a file instead.
fn open_log_sink(stack: &Stack, args: &UpArgs) -> Result<LogSink, UpError> {
    let tty_id = stack.tty_process().map(|p| p.id.clone());
    let mut sink = LogSink {
        out: Box::new(std::io::stderr()),
        file: None,
        tty_id: tty_id.clone(),
    };
    let Some(id) = tty_id else {
        return Ok(sink);
    };
    if !(std::io::stdin().is_terminal() && std::io::stdout().is_terminal()) {
        return Err(UpError::NoTerminal {
            file: stack.file.clone(),
            id,
        });
    }
    if std::io::stderr().is_terminal() {
        let path = match &args.report {
            Some(dir) => dir.join("log.txt"),
            None => std::env::temp_dir().join(format!(
                "sepf-up-{}-{}.log",
                stack.name,
                std::process::id()
            )),
        };
        let file = std::fs::File::create(&path).map_err(|source| UpError::Create {
            path: path.clone(),
            source,
        })?;
        tracing::info!(
            "sepf up: `{id}` gets the terminal; the log goes to {}",
            path.display()
        );
        sink.out = Box::new(file);
        sink.file = Some(path);
    }
    Ok(sink)
}

/// The supervisor's node and the monitor on it, polled after every wait.
fn open_monitor(
    stack: &Stack,
    args: &UpArgs,
    log: &Arc<Mutex<StatusAwareLog>>,
    quiet: bool,
) -> Result<(IpcHealth, Rc<RefCell<Monitor>>), UpError> {
    let mut health = IpcHealth::new(&stack.domain, "supervisor")?;
    let states = health.context().subscriber::<VehicleState>()?;
    let refs = health.context().subscriber::<VelocityReference>()?;
    let monitor = Rc::new(RefCell::new(Monitor {
        states,
        refs,
        t0_ns: sepf_msgs::monotonic_ns(),
        last_row_ns: 0,
        rows: Vec::new(),
        min_clearance: f32::INFINITY,
        collisions: 0,
        in_collision: false,
        last_state: None,
        last_ref: None,
        statuses: BTreeMap::new(),
        e2e_us: Histogram::new_with_bounds(1, 60_000_000, 3).expect("histogram bounds"),
        last_e2e_cloud: None,
        own_pids: HashSet::new(),
        origins: HashMap::new(),
        foreign: BTreeMap::new(),
        last_print: Instant::now(),
        restarts: 0,
        tty: std::io::stderr().is_terminal(),
        quiet: args.quiet || quiet,
        log: Arc::clone(log),
    }));
    let m = Rc::clone(&monitor);
    health.set_on_tick(move |ctx: &NodeContext| m.borrow_mut().poll(ctx));
    Ok((health, monitor))
}

/// Runs the stack under the supervisor, the monitor seeing every event.
fn supervise(
    stack: &Stack,
    args: &UpArgs,
    stats_dir: &Path,
    health: &mut IpcHealth,
    monitor: &Rc<RefCell<Monitor>>,
    log: &Arc<Mutex<StatusAwareLog>>,
) -> Result<Report, UpError> {
    let mut opts = Options {
        bin_dirs: default_bin_dirs(&args.bin_dirs),
        duration: args.duration.map(Duration::from_secs_f64),
        log: Arc::new(Mutex::new(SharedLog(Arc::clone(log)))),
        bin_resolver: Some(resolver(&args.bin_dirs)),
        ..Options::default()
    };
    opts.env
        .insert("SEPF_STATS_DIR".into(), stats_dir.display().to_string());
    {
        let mut l = log.lock().unwrap_or_else(|e| e.into_inner());
        let _ = writeln!(
            l,
            "sepf up: stack `{}` from {}, domain `{}`, {} processes{}",
            stack.name,
            stack.file,
            stack.domain,
            stack.processes.len(),
            args.duration
                .map(|d| format!(", for {d} s"))
                .unwrap_or_else(|| ", until Ctrl-C".into())
        );
    }
    let log_events = Arc::clone(log);
    let mon_events = Rc::clone(monitor);
    let result = sepf_stack::run(stack, health, &opts, move |e| {
        match e {
            Event::Restarting { .. } => mon_events.borrow_mut().restarts += 1,
            Event::Spawned { pid, .. } => {
                if let Ok(pid) = i32::try_from(*pid) {
                    mon_events.borrow_mut().own_pids.insert(pid);
                }
            }
            _ => {}
        }
        if let Some(text) = describe_event(e) {
            let mut l = log_events.lock().unwrap_or_else(|e| e.into_inner());
            let _ = writeln!(l, "sepf up: {text}");
        }
    });
    log.lock().unwrap_or_else(|e| e.into_inner()).clear();
    Ok(result?)
}

/// After the stack: what the domain's dead nodes left goes, through
/// iceoryx2's own dead-node cleanup (a live node's file is never touched:
/// another program may still run in the domain); anything iceoryx2 cannot
/// attribute to a dead node is named and left alone.
fn clean_up_domain(domain: &str) {
    match sepf_node::cleanup_dead_nodes_of(domain) {
        Ok(0) => {}
        Ok(n) => tracing::info!(
            "sepf up: removed what {n} dead iceoryx2 node(s) of domain `{domain}` left \
             (iceoryx2's dead-node cleanup)"
        ),
        Err(e) => tracing::warn!("sepf up: warning: {e}"),
    }
    let live = sepf_node::nodes_in_use(domain).unwrap_or_default();
    if !live.is_empty() {
        let names: Vec<String> = live.iter().map(ToString::to_string).collect();
        tracing::warn!(
            "sepf up: {} node(s) not of this stack still live in domain `{domain}` ({}): \
             their files stay",
            live.len(),
            names.join(", ")
        );
        return;
    }
    let orphans: Vec<PathBuf> = match sepf_node::domain_leftovers(domain) {
        Ok(found) => found
            .into_iter()
            .filter(|p| !sepf_node::is_global_mgmt_segment(p))
            .collect(),
        Err(e) => {
            tracing::warn!("sepf up: warning: listing the files of domain `{domain}`: {e}");
            return;
        }
    };
    // No node left: iceoryx2's per-domain counter may go too.
    let _ = sepf_node::release_unused_counter(domain);
    if !orphans.is_empty() {
        tracing::warn!(
            "sepf up: {} file(s) of domain `{domain}` belong to no node iceoryx2 lists; left \
             in place (first: {})",
            orphans.len(),
            orphans[0].display()
        );
    }
}

/// Writes `summary.json` and `trajectory.csv` into `dir`.
fn write_report(dir: &Path, summary_json: &Value, rows: &[TrajRow]) -> Result<(), UpError> {
    let write = || -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        std::fs::write(
            dir.join("summary.json"),
            serde_json::to_string_pretty(summary_json).expect("json") + "\n",
        )?;
        write_trajectory(&dir.join("trajectory.csv"), rows)
    };
    write().map_err(|source| UpError::Report {
        dir: dir.to_path_buf(),
        source,
    })?;
    tracing::info!(
        "sepf up: wrote {} and {}",
        dir.join("summary.json").display(),
        dir.join("trajectory.csv").display()
    );
    Ok(())
}

/// `sepf up [STACK]`.
pub fn up(args: UpArgs) -> ExitCode {
    match run_up(&args) {
        Ok(clean) if clean => ExitCode::SUCCESS,
        Ok(_) => ExitCode::from(1),
        Err(e) => {
            eprintln!("sepf up: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// The steps of `sepf up`; whether the run was clean.
fn run_up(args: &UpArgs) -> Result<bool, UpError> {
    let mut stack = resolve_stack(args)?;
    // One domain, one stack: before anything is made or removed.
    let claim = DomainClaim::acquire(&stack.domain)?;
    let stats_dir = make_stats_dir(args)?;
    let request = crate::recording::RecordRequest {
        record: args.record.clone(),
        view: args.view.clone(),
    };
    // The filter's parameter file goes with the report when there is one
    // (it is what the recording was made with), else with the run's stats.
    let scratch = args.report.as_deref().unwrap_or(&stats_dir);
    crate::recording::add_recorder(&mut stack, &request, scratch).map_err(|message| {
        UpError::Record {
            file: stack.file.clone(),
            message,
        }
    })?;
    let sink = open_log_sink(&stack, args)?;
    let log = Arc::new(Mutex::new(StatusAwareLog {
        out: sink.out,
        status_shown: false,
    }));
    let (mut health, monitor) = open_monitor(&stack, args, &log, sink.tty_id.is_some())?;
    let beats = health.beat_log();
    let report = supervise(&stack, args, &stats_dir, &mut health, &monitor, &log)?;
    // Last samples published before the stop.
    monitor.borrow_mut().poll(health.context());
    let stats = read_stats(&stats_dir);
    let summary_json = summary(&stack, &report, &monitor.borrow(), &stats, &beats);
    let rows = std::mem::take(&mut monitor.borrow_mut().rows);
    // Our own ports and node go first (the monitor's subscribers live in
    // the closure held by `health` and in `monitor`), then what dead nodes
    // left; the claim is released last.
    drop(health);
    drop(monitor);
    drop(beats);
    clean_up_domain(&stack.domain);
    drop(claim);
    print_summary(&summary_json);
    if let Some(path) = &sink.file {
        println!("  log: {}", path.display());
    }
    match &args.report {
        Some(dir) => write_report(dir, &summary_json, &rows)?,
        None => {
            let _ = std::fs::remove_dir_all(&stats_dir);
        }
    }
    let clean = summary_json["clean"] == Value::Bool(true);
    if !report.reason.is_clean() {
        eprintln!("sepf up: the stack stopped because {}", report.reason);
    } else if !clean {
        eprintln!(
            "sepf up: the stack ran, but not clean: samples from another program's publishers, \
             or a critical process not ready at the stop (see the summary)"
        );
    }
    Ok(clean)
}

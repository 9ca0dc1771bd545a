//! The stack file (docs/architecture.md, "The stack file"): schema,
//! defaults and validation. Every error names the file, the field and the rule.

use serde::Deserialize;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// A stack file refused: where, which field, which rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {field}: {rule}")]
pub struct StackError {
    /// The file, as given (or `<embedded demo>`).
    pub file: String,
    /// A path to the field, e.g. `process[2].restart.backoff_ms`, or `toml`
    /// (with line and column) for a syntax error.
    pub field: String,
    /// The rule broken, in words.
    pub rule: String,
}

/// When a process that ended is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never restart.
    Never,
    /// Restart after a non-zero exit, a signal, a missed heartbeat or a
    /// failed start; not after a clean exit 0.
    OnFailure,
    /// Restart whatever the reason.
    Always,
}

/// Restart settings of one process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Restart {
    /// When an ended process is started again.
    pub policy: RestartPolicy,
    /// Most restarts within `window_s`; one more and the process gives up.
    pub max: u32,
    /// The sliding window `max` counts restarts in, s: a process that
    /// ran well for longer has its earlier restarts forgiven.
    pub window_s: u64,
    /// First and largest delay before a restart (doubling in between), ms.
    pub backoff_ms: [u64; 2],
}

/// Liveness settings of one process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Health {
    /// Time from spawn to its first heartbeat ("ready"), ms.
    pub startup_timeout_ms: u64,
    /// Longest silence between heartbeats once ready, ms.
    pub heartbeat_timeout_ms: u64,
    /// Time between SIGTERM and SIGKILL when stopping, ms.
    pub stop_grace_ms: u64,
}

/// A scheduling policy (`sched.policy`), as `sched_setscheduler(2)` knows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SchedPolicy {
    /// `SCHED_OTHER`: the normal time-shared policy (priority 0).
    Other,
    /// `SCHED_FIFO`: real-time, runs until it blocks or a higher priority
    /// wakes.
    Fifo,
    /// `SCHED_RR`: real-time, like FIFO with a time slice among equals.
    Rr,
}

/// Highest real-time priority Linux gives `SCHED_FIFO` and `SCHED_RR`.
pub const SCHED_PRIORITY_MAX: i64 = 99;

/// The scheduling a process is given before exec (`sched = {...}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sched {
    /// The policy set with `sched_setscheduler(2)`.
    pub policy: SchedPolicy,
    /// 1 to 99 for `Fifo` and `Rr`, 0 for `Other`.
    pub priority: i32,
}

/// One process of a validated stack.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessSpec {
    /// The process id in the stack (`SEPF_PROCESS_ID`): its heartbeats,
    /// its log prefix, its stats file.
    pub id: String,
    /// The program as written in the file.
    pub bin: String,
    /// Its arguments, passed as written (no shell).
    pub args: Vec<String>,
    /// Environment variables set on top of the supervisor's (and the
    /// `SEPF_*` ones the supervisor sets).
    pub env: BTreeMap<String, String>,
    /// Working directory (default: the stack file's directory).
    pub cwd: PathBuf,
    /// If it gives up (restart limit), the whole stack stops, non-zero.
    pub critical: bool,
    /// Ids started (and ready) before this one.
    pub after: Vec<String>,
    /// Whether it sends heartbeats on `stack/health`; a process that does
    /// not (a foreign publisher) is ready once spawned and watched by its
    /// exit only.
    pub heartbeat: bool,
    /// It gets the supervisor's terminal (`tty = true`): stdin and stdout
    /// are passed through and it becomes the terminal's foreground process
    /// group (a TUI such as the keyboard teleop); its stderr is still
    /// forwarded with the prefix. Its clean exit (exit 0: the user quit)
    /// stops the stack. At most one process per stack.
    pub tty: bool,
    /// When and how often it is restarted.
    pub restart: Restart,
    /// How long it may take to be ready, stay silent, and stop.
    pub health: Health,
    /// Scheduling set in the child before exec (`sched = {...}`); `None`:
    /// inherited from the supervisor.
    pub sched: Option<Sched>,
    /// CPU affinity set in the child before exec (`cpus = [...]`, distinct
    /// indices, ascending); empty: inherited from the supervisor.
    pub cpus: Vec<usize>,
}

impl Stack {
    /// The process with `tty = true`, if any.
    pub fn tty_process(&self) -> Option<&ProcessSpec> {
        self.processes.iter().find(|p| p.tty)
    }
}

/// A validated stack: what the supervisor runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Stack {
    /// The stack's name (`name =`), for the log and the summary.
    pub name: String,
    /// iceoryx2 domain (prefix) of every process of the stack.
    pub domain: String,
    /// The file it came from (for messages).
    pub file: String,
    /// The directory relative paths are resolved against.
    pub base_dir: PathBuf,
    /// In start order (dependencies first, file order otherwise).
    pub processes: Vec<ProcessSpec>,
}

// ---- raw schema, as written in the file ----

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStack {
    name: Option<String>,
    domain: Option<String>,
    #[serde(default)]
    defaults: RawDefaults,
    #[serde(default)]
    process: Vec<RawProcess>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDefaults {
    restart: Option<RawRestart>,
    health: Option<RawHealth>,
}

#[derive(Debug, Default, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRestart {
    policy: Option<RestartPolicy>,
    max: Option<i64>,
    window_s: Option<i64>,
    backoff_ms: Option<Vec<i64>>,
}

#[derive(Debug, Default, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHealth {
    startup_timeout_ms: Option<i64>,
    heartbeat_timeout_ms: Option<i64>,
    stop_grace_ms: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProcess {
    id: Option<String>,
    bin: Option<String>,
    #[serde(default)]
    args: Vec<String>,
    #[serde(default)]
    env: BTreeMap<String, String>,
    cwd: Option<String>,
    #[serde(default)]
    critical: bool,
    #[serde(default)]
    after: Vec<String>,
    heartbeat: Option<bool>,
    #[serde(default)]
    tty: bool,
    restart: Option<RawRestart>,
    health: Option<RawHealth>,
    sched: Option<RawSched>,
    cpus: Option<Vec<i64>>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSched {
    /// A string (not an enum) so an unknown policy is named by its field.
    policy: Option<String>,
    priority: Option<i64>,
}

/// Defaults when the file says nothing (docs/architecture.md, "The stack
/// file").
pub const DEFAULT_RESTART: Restart = Restart {
    policy: RestartPolicy::OnFailure,
    max: 5,
    window_s: 60,
    backoff_ms: [100, 5000],
};

/// Defaults when the file says nothing.
pub const DEFAULT_HEALTH: Health = Health {
    startup_timeout_ms: 5000,
    heartbeat_timeout_ms: 500,
    stop_grace_ms: 2000,
};

/// Longest process id: it travels in `Heartbeat::process_id`.
pub const PROCESS_ID_MAX_LEN: usize = sepf_msgs::PROCESS_ID_LEN;

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, field: impl Into<String>, rule: impl Into<String>) -> StackError {
        StackError {
            file: self.file.to_string(),
            field: field.into(),
            rule: rule.into(),
        }
    }
}

fn merge_restart(
    ctx: &Ctx,
    base: Restart,
    raw: Option<&RawRestart>,
    field: &str,
) -> Result<Restart, StackError> {
    let Some(raw) = raw else { return Ok(base) };
    let mut r = base;
    if let Some(p) = raw.policy {
        r.policy = p;
    }
    if let Some(m) = raw.max {
        if !(0..=1_000_000).contains(&m) {
            return Err(ctx.err(format!("{field}.max"), "must be between 0 and 1000000"));
        }
        r.max = m as u32;
    }
    if let Some(w) = raw.window_s {
        if w <= 0 {
            return Err(ctx.err(format!("{field}.window_s"), "must be > 0"));
        }
        r.window_s = w as u64;
    }
    if let Some(b) = &raw.backoff_ms {
        if b.len() != 2 {
            return Err(ctx.err(
                format!("{field}.backoff_ms"),
                "must be [first, largest] (two numbers, ms)",
            ));
        }
        if b[0] <= 0 || b[1] < b[0] {
            return Err(ctx.err(
                format!("{field}.backoff_ms"),
                "must satisfy 0 < first <= largest",
            ));
        }
        r.backoff_ms = [b[0] as u64, b[1] as u64];
    }
    Ok(r)
}

fn merge_health(
    ctx: &Ctx,
    base: Health,
    raw: Option<&RawHealth>,
    field: &str,
) -> Result<Health, StackError> {
    let Some(raw) = raw else { return Ok(base) };
    let mut h = base;
    let positive = |v: Option<i64>, name: &str, slot: &mut u64| -> Result<(), StackError> {
        if let Some(v) = v {
            if v <= 0 {
                return Err(ctx.err(format!("{field}.{name}"), "must be > 0"));
            }
            *slot = v as u64;
        }
        Ok(())
    };
    positive(
        raw.startup_timeout_ms,
        "startup_timeout_ms",
        &mut h.startup_timeout_ms,
    )?;
    positive(
        raw.heartbeat_timeout_ms,
        "heartbeat_timeout_ms",
        &mut h.heartbeat_timeout_ms,
    )?;
    positive(raw.stop_grace_ms, "stop_grace_ms", &mut h.stop_grace_ms)?;
    Ok(h)
}

const PRIORITY_WITH_OTHER: &str =
    "must be absent or 0 with policy \"other\" (a priority needs \"fifo\" or \"rr\")";

fn parse_sched(ctx: &Ctx, raw: &RawSched, field: &str) -> Result<Sched, StackError> {
    let policy = match raw.policy.as_deref() {
        None | Some("other") => SchedPolicy::Other,
        Some("fifo") => SchedPolicy::Fifo,
        Some("rr") => SchedPolicy::Rr,
        Some(p) => {
            return Err(ctx.err(
                format!("{field}.policy"),
                format!("`{p}` is not a policy: \"other\" (the default), \"fifo\" or \"rr\""),
            ))
        }
    };
    let at = format!("{field}.priority");
    let priority = match (policy, raw.priority) {
        (SchedPolicy::Other, None | Some(0)) => 0,
        (SchedPolicy::Other, Some(_)) => return Err(ctx.err(at, PRIORITY_WITH_OTHER)),
        (_, None) => {
            return Err(ctx.err(
                at,
                format!("required with policy \"{policy}\" (1 to {SCHED_PRIORITY_MAX})"),
            ))
        }
        (_, Some(p)) if (1..=SCHED_PRIORITY_MAX).contains(&p) => p as i32,
        (_, Some(_)) => {
            return Err(ctx.err(
                at,
                format!("must be between 1 and {SCHED_PRIORITY_MAX} with policy \"{policy}\""),
            ))
        }
    };
    Ok(Sched { policy, priority })
}

/// The number of CPUs this machine has (configured, online or not), at
/// most the `CPU_SETSIZE` an affinity mask holds: `cpus` indices must be
/// below it.
pub fn machine_cpus() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    let n = if n < 1 { 1 } else { n as usize };
    n.min(libc::CPU_SETSIZE as usize)
}

fn parse_cpus(ctx: &Ctx, raw: &[i64], field: &str) -> Result<Vec<usize>, StackError> {
    if raw.is_empty() {
        return Err(ctx.err(
            field,
            "must not be empty (leave `cpus` out to keep the supervisor's affinity)",
        ));
    }
    let have = machine_cpus();
    let mut out: Vec<usize> = Vec::with_capacity(raw.len());
    for (k, &c) in raw.iter().enumerate() {
        if c < 0 {
            return Err(ctx.err(format!("{field}[{k}]"), "must be a CPU index >= 0"));
        }
        if c as u64 >= have as u64 {
            return Err(ctx.err(
                format!("{field}[{k}]"),
                format!(
                    "CPU {c} does not exist: this machine has {have} CPUs (0 to {})",
                    have - 1
                ),
            ));
        }
        if let Some(j) = raw[..k].iter().position(|&d| d == c) {
            return Err(ctx.err(
                format!("{field}[{k}]"),
                format!("CPU {c} is listed twice (also {field}[{j}])"),
            ));
        }
        out.push(c as usize);
    }
    out.sort_unstable();
    Ok(out)
}

fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= PROCESS_ID_MAX_LEN
        && id
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-' || c == '_')
}

/// Parses and validates a stack from its text. `file` names it in errors;
/// `base_dir` resolves relative paths (cwd, bins with a `/`).
pub fn parse_stack(text: &str, file: &str, base_dir: &Path) -> Result<Stack, StackError> {
    let ctx = Ctx { file };
    let raw: RawStack = toml::from_str(text).map_err(|e| toml_error(file, text, &e))?;
    let (name, domain) = parse_name_and_domain(&ctx, &raw)?;
    let defaults = ProcessDefaults {
        restart: merge_restart(
            &ctx,
            DEFAULT_RESTART,
            raw.defaults.restart.as_ref(),
            "defaults.restart",
        )?,
        health: merge_health(
            &ctx,
            DEFAULT_HEALTH,
            raw.defaults.health.as_ref(),
            "defaults.health",
        )?,
        base_dir,
    };
    if raw.process.is_empty() {
        return Err(ctx.err("process", "at least one [[process]] is required"));
    }
    let mut seen = SeenProcesses::default();
    let processes = raw
        .process
        .iter()
        .enumerate()
        .map(|(i, p)| parse_process(&ctx, i, p, &defaults, &mut seen))
        .collect::<Result<Vec<_>, _>>()?;
    check_after(&ctx, &processes, &seen)?;
    let processes = start_order(&ctx, processes)?;
    Ok(Stack {
        name,
        domain,
        file: file.to_string(),
        base_dir: base_dir.to_path_buf(),
        processes,
    })
}

/// The stack's `name` (trimmed, not empty) and `domain` (the contract's
/// domain rule), both required.
fn parse_name_and_domain(ctx: &Ctx, raw: &RawStack) -> Result<(String, String), StackError> {
    let name = raw
        .name
        .as_deref()
        .ok_or_else(|| ctx.err("name", "required"))?
        .trim()
        .to_string();
    if name.is_empty() {
        return Err(ctx.err("name", "must not be empty"));
    }
    let domain = raw
        .domain
        .clone()
        .ok_or_else(|| ctx.err("domain", "required"))?;
    sepf_msgs::validate_domain(&domain).map_err(|e| ctx.err("domain", e.to_string()))?;
    Ok((name, domain))
}

/// What every `[[process]]` starts from: `[defaults]` and the directory
/// relative paths are resolved against.
struct ProcessDefaults<'a> {
    restart: Restart,
    health: Health,
    base_dir: &'a Path,
}

/// The processes parsed so far: their ids (with their index, to name the
/// first holder of a repeated one) and which one has the terminal.
#[derive(Default)]
struct SeenProcesses {
    ids: HashMap<String, usize>,
    tty_owner: Option<usize>,
}

/// `process[i]`, checked and with its defaults applied: the id, `bin`,
/// `env` names and `tty` rules first, then its `restart`, `health`,
/// `sched` and `cpus` tables.
fn parse_process(
    ctx: &Ctx,
    i: usize,
    p: &RawProcess,
    defaults: &ProcessDefaults<'_>,
    seen: &mut SeenProcesses,
) -> Result<ProcessSpec, StackError> {
    let f = format!("process[{i}]");
    let id = parse_process_id(ctx, &f, i, p, seen)?;
    let bin = p
        .bin
        .clone()
        .ok_or_else(|| ctx.err(format!("{f}.bin"), "required"))?;
    if bin.trim().is_empty() {
        return Err(ctx.err(format!("{f}.bin"), "must not be empty"));
    }
    if let Some(k) = p
        .env
        .keys()
        .find(|k| k.is_empty() || k.contains('=') || k.contains('\0'))
    {
        return Err(ctx.err(
            format!("{f}.env"),
            format!("`{k}` is not a valid variable name"),
        ));
    }
    if p.tty {
        if let Some(j) = seen.tty_owner {
            return Err(ctx.err(
                format!("{f}.tty"),
                format!("only one process can have the terminal; process[{j}] has tty = true"),
            ));
        }
        seen.tty_owner = Some(i);
    }
    let cwd = match &p.cwd {
        Some(c) => defaults.base_dir.join(c),
        None => defaults.base_dir.to_path_buf(),
    };
    Ok(ProcessSpec {
        id,
        bin,
        args: p.args.clone(),
        env: p.env.clone(),
        cwd,
        critical: p.critical,
        after: p.after.clone(),
        heartbeat: p.heartbeat.unwrap_or(true),
        tty: p.tty,
        restart: merge_restart(
            ctx,
            defaults.restart,
            p.restart.as_ref(),
            &format!("{f}.restart"),
        )?,
        health: merge_health(
            ctx,
            defaults.health,
            p.health.as_ref(),
            &format!("{f}.health"),
        )?,
        sched: p
            .sched
            .as_ref()
            .map(|s| parse_sched(ctx, s, &format!("{f}.sched")))
            .transpose()?,
        cpus: match &p.cpus {
            Some(c) => parse_cpus(ctx, c, &format!("{f}.cpus"))?,
            None => Vec::new(),
        },
    })
}

/// `process[i].id` (named `f` in errors): required, [`valid_id`], and not
/// the id of an earlier process; recorded in `seen`.
fn parse_process_id(
    ctx: &Ctx,
    f: &str,
    i: usize,
    p: &RawProcess,
    seen: &mut SeenProcesses,
) -> Result<String, StackError> {
    let id =
        p.id.clone()
            .ok_or_else(|| ctx.err(format!("{f}.id"), "required"))?;
    if !valid_id(&id) {
        return Err(ctx.err(
            format!("{f}.id"),
            format!("`{id}` must be 1 to {PROCESS_ID_MAX_LEN} characters of [a-z0-9_-]"),
        ));
    }
    if let Some(j) = seen.ids.insert(id.clone(), i) {
        return Err(ctx.err(
            format!("{f}.id"),
            format!("`{id}` is already the id of process[{j}]"),
        ));
    }
    Ok(id)
}

/// Every `after` entry names another process of the stack (cycles are
/// [`start_order`]'s to find).
fn check_after(
    ctx: &Ctx,
    processes: &[ProcessSpec],
    seen: &SeenProcesses,
) -> Result<(), StackError> {
    for (i, p) in processes.iter().enumerate() {
        for (k, a) in p.after.iter().enumerate() {
            if !seen.ids.contains_key(a) {
                return Err(ctx.err(
                    format!("process[{i}].after[{k}]"),
                    format!("`{a}` is not the id of any process"),
                ));
            }
            if *a == p.id {
                return Err(ctx.err(
                    format!("process[{i}].after[{k}]"),
                    "a process cannot start after itself",
                ));
            }
        }
    }
    Ok(())
}

/// Dependencies first; among the free ones, file order.
fn start_order(ctx: &Ctx, procs: Vec<ProcessSpec>) -> Result<Vec<ProcessSpec>, StackError> {
    let index: HashMap<&str, usize> = procs
        .iter()
        .enumerate()
        .map(|(i, p)| (p.id.as_str(), i))
        .collect();
    let mut done: HashSet<usize> = HashSet::new();
    let mut order = Vec::new();
    while order.len() < procs.len() {
        let next = (0..procs.len()).find(|i| {
            !done.contains(i)
                && procs[*i]
                    .after
                    .iter()
                    .all(|a| done.contains(&index[a.as_str()]))
        });
        match next {
            Some(i) => {
                done.insert(i);
                order.push(i);
            }
            None => {
                let stuck = (0..procs.len()).find(|i| !done.contains(i)).unwrap();
                return Err(ctx.err(
                    format!("process[{stuck}].after"),
                    "dependencies form a cycle",
                ));
            }
        }
    }
    let mut slots: Vec<Option<ProcessSpec>> = procs.into_iter().map(Some).collect();
    Ok(order
        .into_iter()
        .map(|i| slots[i].take().unwrap())
        .collect())
}

/// A TOML error as a `StackError` with line and column.
fn toml_error(file: &str, text: &str, e: &toml::de::Error) -> StackError {
    let msg = e.message().trim().to_string();
    let field = match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before
                .rsplit('\n')
                .next()
                .map(|l| l.chars().count())
                .unwrap_or(0)
                + 1;
            format!("line {line}, column {col}")
        }
        None => "toml".to_string(),
    };
    StackError {
        file: file.to_string(),
        field,
        rule: msg,
    }
}

/// Reads, parses and validates a stack file.
pub fn load_stack(path: &Path) -> Result<Stack, StackError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| StackError {
        file: file.clone(),
        field: "(file)".into(),
        rule: format!("cannot be read: {e}"),
    })?;
    let base = path
        .parent()
        .map(|p| {
            if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                p
            }
        })
        .unwrap_or(Path::new("."));
    let base = base.canonicalize().unwrap_or_else(|_| base.to_path_buf());
    parse_stack(&text, &file, &base)
}

impl fmt::Display for SchedPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SchedPolicy::Other => "other",
            SchedPolicy::Fifo => "fifo",
            SchedPolicy::Rr => "rr",
        })
    }
}

impl SchedPolicy {
    /// The `SCHED_*` constant for `sched_setscheduler(2)`.
    pub fn libc_policy(self) -> libc::c_int {
        match self {
            SchedPolicy::Other => libc::SCHED_OTHER,
            SchedPolicy::Fifo => libc::SCHED_FIFO,
            SchedPolicy::Rr => libc::SCHED_RR,
        }
    }
}

impl fmt::Display for Sched {
    /// `SCHED_FIFO priority 40`, as a message says what was asked.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self.policy {
            SchedPolicy::Other => "SCHED_OTHER",
            SchedPolicy::Fifo => "SCHED_FIFO",
            SchedPolicy::Rr => "SCHED_RR",
        };
        write!(f, "{name} priority {}", self.priority)
    }
}

impl fmt::Display for RestartPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RestartPolicy::Never => "never",
            RestartPolicy::OnFailure => "on-failure",
            RestartPolicy::Always => "always",
        })
    }
}

//! The command line of `sepf-recorder` and the configuration it resolves
//! to: every flag checked here and every file it names read here, so
//! [`crate::service::run`] starts only with values it can use (a bad one
//! exits 2 naming its flag and file).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Parser;

use sepf_node::service::{stats_dir, ArgError, Identity, IdentityArgs};

use crate::SERVICE;

/// Command line of `sepf-recorder`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "sepf-recorder",
    version,
    about = "Records every topic of a sepf stack into an MCAP file (contract bytes, zstd chunks)"
)]
pub struct Args {
    /// `--domain`, `--id` (default `sepf-recorder`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// The MCAP file to write (an existing one is kept: NAME-1.mcap, ... is written instead).
    #[arg(long, value_name = "FILE", required_unless_present = "view")]
    pub output: Option<PathBuf>,
    /// Serve a live view on the Foxglove WebSocket protocol at HOST:PORT
    /// (port 0: any free port, logged); open it in Foxglove with "Open connection".
    #[arg(long, value_name = "HOST:PORT")]
    pub view: Option<String>,
    /// Keep only the contract channels in the file (no Foxglove channels).
    #[arg(long)]
    pub no_foxglove: bool,
    /// Scheduling policy of every recorder thread: `idle` (SCHED_IDLE: any waking
    /// thread of the flight preempts it; on a loaded machine the recorder falls
    /// behind and drops, counted, before the flight does), `batch` or `other`.
    #[arg(long, default_value = "idle", value_parser = ["idle", "batch", "other"])]
    pub sched: String,
    /// Niceness (0..=19) with `--sched batch` or `other`.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub nice: i32,
    /// The filter's parameters (TOML, as the filter's --params; unnamed ones are the
    /// defaults): the view draws the SEPF surfaces with them. Attached to the recording.
    #[arg(long, value_name = "P.toml")]
    pub sepf_params: Option<PathBuf>,
    /// Longest time between two finished chunks, ms: at most this much is lost when killed.
    #[arg(long, default_value_t = 1000)]
    pub chunk_ms: u64,
    /// Samples queued for the disk before new ones are dropped (and counted).
    #[arg(long, default_value_t = 1024)]
    pub queue: usize,
    /// Cloud buffers in flight to the disk (each grows once to the largest cloud).
    #[arg(long, default_value_t = 8)]
    pub cloud_buffers: usize,
    /// A file to keep in the recording as an attachment (e.g. the filter's --params file).
    #[arg(long, value_name = "FILE")]
    pub attach: Vec<PathBuf>,
    /// KEY=VALUE for the recording's metadata (e.g. filter.scenario=builtin:demo_room).
    #[arg(long, value_name = "KEY=VALUE")]
    pub meta: Vec<String>,
}

/// Bad arguments (exit status 2); the message names the flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A flag's value breaks its rule (or `--domain` is missing).
    #[error(transparent)]
    Arg(#[from] ArgError),
}

/// Everything [`crate::service::run`] needs, resolved and validated.
#[derive(Debug, Clone)]
pub struct Config {
    /// Domain, process id and heartbeat period.
    pub identity: Identity,
    /// The file asked for, when recording.
    pub output: Option<PathBuf>,
    /// Where the live view listens: (host, port).
    pub view: Option<(String, u16)>,
    /// Whether the file also gets the Foxglove channels.
    pub foxglove_in_file: bool,
    /// The filter's parameters for the view's SEPF surfaces.
    pub sepf_params: sepf::Params,
    /// Scheduling policy (`libc::SCHED_*`) and niceness to take before any
    /// thread starts.
    pub sched: (i32, i32),
    /// How the writer thread runs.
    pub chunk_period: Duration,
    /// Queue length, samples.
    pub queue: usize,
    /// Cloud buffers.
    pub cloud_buffers: usize,
    /// Files to attach: (name in the recording, contents).
    pub attachments: Vec<(String, Vec<u8>)>,
    /// The `--meta` pairs.
    pub meta: BTreeMap<String, String>,
    /// `SEPF_STATS_DIR`, if set.
    pub stats_dir: Option<PathBuf>,
}

impl Config {
    /// Resolves `args` with the environment read through `env`:
    /// `SEPF_DOMAIN`, `SEPF_PROCESS_ID`, `SEPF_STATS_DIR`. Attached files
    /// are read here, so a missing one is a usage error naming it.
    pub fn resolve(args: Args, env: impl Fn(&str) -> Option<String>) -> Result<Self, ConfigError> {
        let identity = args.identity.resolve(SERVICE, &env)?;
        check_writer_flags(&args)?;
        let view = args.view.as_deref().map(parse_view).transpose()?;
        let mut attachments = Vec::new();
        let sepf_params = match &args.sepf_params {
            Some(path) => {
                let (params, text) = read_sepf_params(path)?;
                attachments.push((path.display().to_string(), text.into_bytes()));
                params
            }
            None => sepf::Params::default(),
        };
        for path in &args.attach {
            attachments.push(read_attachment(path)?);
        }
        let meta = parse_meta(&args.meta)?;
        Ok(Self {
            identity,
            output: args.output,
            view,
            foxglove_in_file: !args.no_foxglove,
            sepf_params,
            sched: (sched_policy(&args.sched), args.nice),
            chunk_period: Duration::from_millis(args.chunk_ms),
            queue: args.queue,
            cloud_buffers: args.cloud_buffers,
            attachments,
            meta,
            stats_dir: stats_dir(&env),
        })
    }
}

/// `--chunk-ms` in 1..=60000, `--queue` and `--cloud-buffers` above 0, and
/// an `--output` that names something: the writer thread takes them as
/// they are.
fn check_writer_flags(args: &Args) -> Result<(), ArgError> {
    if args.chunk_ms == 0 || args.chunk_ms > 60_000 {
        return Err(ArgError::invalid(
            "--chunk-ms",
            format!("{} must be in 1..=60000", args.chunk_ms),
        ));
    }
    if args.queue == 0 || args.cloud_buffers == 0 {
        return Err(ArgError::invalid(
            if args.queue == 0 {
                "--queue"
            } else {
                "--cloud-buffers"
            },
            "must be > 0",
        ));
    }
    if args
        .output
        .as_ref()
        .is_some_and(|o| o.as_os_str().is_empty())
    {
        return Err(ArgError::invalid("--output", "must name a file"));
    }
    Ok(())
}

/// The `--sepf-params` file, parsed and validated, with its text (it is
/// attached to the recording as it was read). Either failure names the file
/// and, on one line, the parser's or the rule's message.
fn read_sepf_params(path: &Path) -> Result<(sepf::Params, String), ArgError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ArgError::invalid(
            "--sepf-params",
            format!("{}: cannot be read: {e}", path.display()),
        )
    })?;
    let params = toml::from_str::<sepf::Params>(&text)
        .map_err(|e| e.to_string())
        .and_then(|p| p.validate().map(|()| p).map_err(|e| e.to_string()))
        .map_err(|e| {
            ArgError::invalid(
                "--sepf-params",
                format!("{}: {}", path.display(), e.trim_end().replace('\n', " ")),
            )
        })?;
    Ok((params, text))
}

/// One `--attach` file: (its name in the recording, its contents).
fn read_attachment(path: &Path) -> Result<(String, Vec<u8>), ArgError> {
    let data = std::fs::read(path).map_err(|e| {
        ArgError::invalid(
            "--attach",
            format!("{}: cannot be read: {e}", path.display()),
        )
    })?;
    Ok((path.display().to_string(), data))
}

/// The `--meta` pairs: split at the first `=` (the value may hold more),
/// the key not empty; a later key replaces an earlier one.
fn parse_meta(pairs: &[String]) -> Result<BTreeMap<String, String>, ArgError> {
    let mut meta = BTreeMap::new();
    for pair in pairs {
        let Some((key, value)) = pair.split_once('=').filter(|(k, _)| !k.is_empty()) else {
            return Err(ArgError::invalid(
                "--meta",
                format!("{pair:?}: must be KEY=VALUE"),
            ));
        };
        meta.insert(key.to_owned(), value.to_owned());
    }
    Ok(meta)
}

/// `libc::SCHED_*` of a `--sched` value (clap has checked it is one of
/// the three).
fn sched_policy(name: &str) -> i32 {
    match name {
        "idle" => libc::SCHED_IDLE,
        "batch" => libc::SCHED_BATCH,
        _ => libc::SCHED_OTHER,
    }
}

/// `HOST:PORT` of `--view` (`[::1]:PORT` for IPv6); the host must not be
/// empty, the port is 0 (any free one) to 65535.
fn parse_view(addr: &str) -> Result<(String, u16), ArgError> {
    let bad = |why: &str| ArgError::invalid("--view", format!("{addr:?}: {why}"));
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| bad("must be HOST:PORT, e.g. 127.0.0.1:8765"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(bad(
            "the host is empty (127.0.0.1 serves this machine only)",
        ));
    }
    let port = port
        .parse::<u16>()
        .map_err(|_| bad("the port must be a number in 0..=65535"))?;
    Ok((host.to_owned(), port))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resolve(extra: &[&str]) -> Result<Config, ConfigError> {
        let mut argv = vec!["sepf-recorder", "--domain", "d", "--output", "x.mcap"];
        argv.extend_from_slice(extra);
        Config::resolve(Args::try_parse_from(argv).unwrap(), |_| None)
    }

    #[test]
    fn bad_values_name_their_flag() {
        for (args, flag) in [
            (&["--chunk-ms", "0"][..], "--chunk-ms"),
            (&["--queue", "0"][..], "--queue"),
            (&["--cloud-buffers", "0"][..], "--cloud-buffers"),
            (&["--meta", "novalue"][..], "--meta"),
            (&["--meta", "=v"][..], "--meta"),
            (&["--attach", "/nonexistent/p.toml"][..], "--attach"),
        ] {
            let e = resolve(args).unwrap_err().to_string();
            assert!(e.starts_with(flag), "{args:?}: {e}");
        }
        let c = resolve(&["--meta", "a=b=c"]).unwrap();
        assert_eq!(c.meta["a"], "b=c");
        assert_eq!(c.chunk_period, Duration::from_secs(1));
    }

    #[test]
    fn view_and_parameter_flags_are_checked_and_named() {
        let c = resolve(&["--view", "127.0.0.1:0"]).unwrap();
        assert_eq!(c.view, Some(("127.0.0.1".to_owned(), 0)));
        assert!(c.foxglove_in_file);
        assert_eq!(
            resolve(&["--view", "[::1]:8765"]).unwrap().view,
            Some(("::1".to_owned(), 8765))
        );
        for bad in ["8765", ":8765", "host:99999", "host:x"] {
            let e = resolve(&["--view", bad]).unwrap_err().to_string();
            assert!(e.starts_with("--view"), "{bad}: {e}");
        }
        // A view alone needs no file; neither is refused by clap.
        let view_only = Args::try_parse_from(["sepf-recorder", "--domain", "d", "--view", "h:1"]);
        assert!(view_only.unwrap().output.is_none());
        assert!(Args::try_parse_from(["sepf-recorder", "--domain", "d"]).is_err());

        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("p.toml");
        std::fs::write(&good, "d_s = 0.8\naggregate = \"sum\"\n").unwrap();
        let c = resolve(&["--sepf-params", good.to_str().unwrap()]).unwrap();
        assert_eq!(c.sepf_params.d_s, 0.8);
        assert_eq!(c.sepf_params.r_u, sepf::Params::default().r_u);
        assert_eq!(c.attachments.len(), 1, "the parameters are attached");
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "d_s = -1.0\n").unwrap();
        let e = resolve(&["--sepf-params", bad.to_str().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--sepf-params") && e.contains("bad.toml") && e.contains("d_s"),
            "{e}"
        );
        std::fs::write(&bad, "no_such = 1\n").unwrap();
        let e = resolve(&["--sepf-params", bad.to_str().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no_such"), "{e}");
    }

    #[test]
    fn scheduling_flags_resolve_to_the_libc_policy() {
        for (name, policy) in [
            ("idle", libc::SCHED_IDLE),
            ("batch", libc::SCHED_BATCH),
            ("other", libc::SCHED_OTHER),
        ] {
            let c = resolve(&["--sched", name, "--nice", "5"]).unwrap();
            assert_eq!(c.sched, (policy, 5), "{name}");
        }
        assert_eq!(resolve(&[]).unwrap().sched.0, libc::SCHED_IDLE);
    }
}

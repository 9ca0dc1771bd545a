//! Logging for every sepf program: [`tracing`] events, one line each on
//! stderr, filtered by an environment variable a user can turn up.
//!
//! - [`init`] installs the subscriber once per process. The filter comes from
//!   `SEPF_LOG` (then `RUST_LOG`), in `tracing-subscriber`'s `EnvFilter`
//!   syntax, default `info`: `SEPF_LOG=debug` shows every repeated event,
//!   `SEPF_LOG=warn` only what needs attention, `SEPF_LOG=sepf_filter=trace`
//!   one crate in full.
//! - Lines carry the level and the message, no timestamp and no ANSI
//!   colours: under `sepf up` the supervisor prefixes each child's lines with
//!   its id, and a journal (systemd) stamps them itself.
//! - A condition that can repeat on every cycle (a stale stamp, a skipped
//!   point, a refused frame) is said once at its level and counted after:
//!   [`Tally`] keeps the count, [`Tally::note`] says whether this is the
//!   first, and the later ones go out at `debug`, so turning the level up
//!   shows each of them. The counts themselves go to the service's stats
//!   file and its exit line.
//!
//! A disabled event costs one relaxed atomic load and formats nothing, so
//! `debug!` on a hot path is free at the default level.
//!
//! ```
//! use sepf_node::logging::Tally;
//!
//! sepf_node::logging::init();
//! let mut stale = Tally::default();
//! for seq in 0..3u64 {
//!     if stale.note() {
//!         tracing::warn!("sensor/points seq {seq}: stale (further ones counted)");
//!     } else {
//!         tracing::debug!("sensor/points seq {seq}: stale");
//!     }
//! }
//! assert_eq!(stale.count(), 3);
//! ```

use tracing_subscriber::EnvFilter;

/// The environment variable read first for the filter.
pub const LOG_ENV: &str = "SEPF_LOG";

/// The filter used when neither `SEPF_LOG` nor `RUST_LOG` is set (or when
/// the one set does not parse, which is then said on stderr).
pub const DEFAULT_FILTER: &str = "info";

/// Installs the process's subscriber: stderr, one line per event, level and
/// message, filtered by `SEPF_LOG` / `RUST_LOG` (default `info`). Calling it
/// again, or after another subscriber was installed, does nothing.
pub fn init() {
    let (filter, bad) = filter_from(|var| std::env::var(var).ok());
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .without_time()
        .with_target(false)
        .with_ansi(false)
        .try_init()
        .is_ok();
    if installed {
        if let Some((var, value, err)) = bad {
            tracing::warn!("{var}={value:?} is not a log filter ({err}); using `{DEFAULT_FILTER}`");
        }
    }
}

/// The filter from `SEPF_LOG`, else `RUST_LOG`, else [`DEFAULT_FILTER`]; a
/// value that does not parse falls back to the default and is returned with
/// its error so [`init`] can say so once the subscriber is up.
/// `lookup` reads one variable (the environment, or a test's table).
fn filter_from(
    lookup: impl Fn(&str) -> Option<String>,
) -> (EnvFilter, Option<(&'static str, String, String)>) {
    for var in [LOG_ENV, "RUST_LOG"] {
        if let Some(value) = lookup(var) {
            if value.trim().is_empty() {
                continue;
            }
            return match EnvFilter::try_new(&value) {
                Ok(filter) => (filter, None),
                Err(e) => (
                    EnvFilter::new(DEFAULT_FILTER),
                    Some((var, value, e.to_string())),
                ),
            };
        }
    }
    (EnvFilter::new(DEFAULT_FILTER), None)
}

/// How often one kind of event happened: the first is logged at its own
/// level, the later ones at `debug` and counted here.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Tally {
    count: u64,
}

impl Tally {
    /// Counts one occurrence; `true` for the first one, the one to log at
    /// its level.
    pub fn note(&mut self) -> bool {
        self.count += 1;
        self.count == 1
    }

    /// Occurrences so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Occurrences after the first, the ones not said at their level.
    pub fn repeats(&self) -> u64 {
        self.count.saturating_sub(1)
    }
}

/// iceoryx2 logs a warning at every start when no config file exists (the
/// defaults are what sepf wants) and prints its own diagnostics on stderr:
/// only errors by default; `IOX2_LOG_LEVEL=warn` (or `info`, `debug`) shows
/// more. Done once per process, before the first iceoryx2 call.
pub(crate) fn quiet_iceoryx2_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error)
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tally_says_first_once_and_counts_every_occurrence() {
        let mut t = Tally::default();
        assert_eq!((t.count(), t.repeats()), (0, 0));
        assert!(t.note());
        assert!(!t.note());
        assert!(!t.note());
        assert_eq!((t.count(), t.repeats()), (3, 2));
    }

    fn from(vars: &[(&str, &str)]) -> (String, Option<&'static str>) {
        let (filter, bad) = filter_from(|var| {
            vars.iter()
                .find(|(k, _)| *k == var)
                .map(|(_, v)| v.to_string())
        });
        (filter.to_string(), bad.map(|(var, _, _)| var))
    }

    #[test]
    fn sepf_log_wins_over_rust_log_and_the_default_is_info() {
        assert_eq!(from(&[]), ("info".to_string(), None));
        assert_eq!(from(&[("RUST_LOG", "warn")]), ("warn".to_string(), None));
        assert_eq!(
            from(&[("RUST_LOG", "warn"), (LOG_ENV, "sepf_filter=debug")]),
            ("sepf_filter=debug".to_string(), None)
        );
        // An empty SEPF_LOG is as good as unset.
        assert_eq!(
            from(&[(LOG_ENV, " "), ("RUST_LOG", "error")]),
            ("error".to_string(), None)
        );
    }

    #[test]
    fn a_bad_filter_falls_back_to_the_default_and_names_its_variable() {
        assert_eq!(
            from(&[(LOG_ENV, "sepf_filter=loud")]),
            ("info".to_string(), Some(LOG_ENV))
        );
    }
}

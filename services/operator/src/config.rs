//! Command line and resolved configuration of `sepf-operator`.

use core::time::Duration;

use clap::Parser;
use sepf_node::service::{process_env, ArgError, IdentityArgs};
use serde_json::{json, Value};

use crate::keyboard::KeyboardOptions;
use crate::source::{CommandSource, SourceError, SourceKind, SourceOptions};
use crate::tui::KeyProtocol;

/// The default process id when neither `--id` nor `SEPF_PROCESS_ID` is set.
pub const DEFAULT_ID: &str = "operator";

/// `sepf-operator`: the pilot's input on `operator/command`.
///
/// Polls the selected source at `--rate-hz` from a WaitSet interval and
/// publishes every sample (seq, stamps, deadman flag). The script clock
/// starts when the operator is ready.
#[derive(Debug, Clone, Parser)]
#[command(name = "sepf-operator", version, about, long_about = None)]
pub struct Args {
    /// `--domain`, `--id` (default `operator`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// Where the pilot's input comes from.
    #[arg(long, value_enum, default_value_t = SourceKind::Script)]
    pub source: SourceKind,
    /// Scenario (`builtin:NAME` or a path) whose `[[command]]` script the
    /// `script` source plays.
    #[arg(long, value_name = "S")]
    pub scenario: Option<String>,
    /// Publishing rate, Hz (0 < rate <= 1000).
    #[arg(long, default_value_t = 50.0, value_parser = parse_rate)]
    pub rate_hz: f64,
    /// Repeat the script (long demos) instead of handing off at its end.
    #[arg(long = "loop")]
    pub looping: bool,
    /// Keyboard: the largest speed the `+` steps reach, m/s.
    #[arg(long, default_value_t = 2.0)]
    pub v_max: f32,
    /// Keyboard: the starting speed, m/s (steps of 0.25 with `+` / `-`).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f32,
    /// Keyboard: the yaw rate while Q or E is held, deg/s.
    #[arg(long, default_value_t = 45.0)]
    pub yaw_rate_dps: f32,
    /// Keyboard: a newly pressed key counts as held this long without
    /// another event (covers the terminal's initial key-repeat delay), ms.
    #[arg(long, default_value_t = 450)]
    pub key_hold_ms: u64,
    /// Keyboard: once a key repeats, it counts as held this long after each
    /// repeat (a repeat interval plus jitter), ms.
    #[arg(long, default_value_t = 150)]
    pub key_repeat_ms: u64,
    /// Keyboard: ask the terminal for real key releases (`auto`) or rely on
    /// key repeats only (`legacy`).
    #[arg(long, value_enum, default_value_t = KeyProtocol::Auto)]
    pub keys: KeyProtocol,
    /// Keyboard: half the size of the live view's map, m.
    #[arg(long, default_value_t = 5.0)]
    pub view_range: f32,
    /// Gamepad: the mapping file (TOML; default: the built-in Xbox 360
    /// mapping).
    #[arg(long, value_name = "FILE")]
    pub gamepad_map: Option<std::path::PathBuf>,
}

fn parse_rate(s: &str) -> Result<f64, String> {
    let rate: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if rate.is_finite() && rate > 0.0 && rate <= 1000.0 {
        Ok(rate)
    } else {
        Err("must be > 0 and <= 1000".into())
    }
}

/// The configuration is unusable (exit status 2).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// `--domain` or `--id` breaks its rule.
    #[error(transparent)]
    Identity(#[from] ArgError),
    /// The source cannot be built (names the file and field).
    #[error(transparent)]
    Source(#[from] SourceError),
}

/// Everything `run` needs, validated; the source already built.
pub struct OperatorConfig {
    /// iceoryx2 domain.
    pub domain: String,
    /// Process id.
    pub id: String,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// Which source.
    pub source_kind: SourceKind,
    /// The source.
    pub source: Box<dyn CommandSource>,
    /// Publishing period (1 / rate).
    pub period: Duration,
    /// The live view (keyboard source only).
    pub view: Option<ViewOptions>,
}

/// The keyboard teleop's live view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewOptions {
    /// Half the map's short side, m.
    pub range_m: f32,
    /// How keys are read.
    pub keys: KeyProtocol,
}

impl core::fmt::Debug for OperatorConfig {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("OperatorConfig")
            .field("domain", &self.domain)
            .field("id", &self.id)
            .field("source", &self.source.describe())
            .field("period", &self.period)
            .finish()
    }
}

impl Args {
    /// Checks the arguments and builds the source.
    pub fn resolve(&self) -> Result<OperatorConfig, ConfigError> {
        let identity = self.identity.resolve(DEFAULT_ID, process_env)?;
        let view = match self.source {
            SourceKind::Keyboard => {
                if !(self.view_range.is_finite() && self.view_range >= 0.5) {
                    return Err(ConfigError::Source(SourceError::Option {
                        name: "keyboard",
                        rule: format!("--view-range {}: must be >= 0.5 m", self.view_range),
                    }));
                }
                Some(ViewOptions {
                    range_m: self.view_range,
                    keys: self.keys,
                })
            }
            _ => None,
        };
        let source = self.source.build(&SourceOptions {
            scenario: self.scenario.clone(),
            looping: self.looping,
            keyboard: KeyboardOptions {
                v_max: self.v_max,
                speed: self.speed,
                yaw_rate: self.yaw_rate_dps.to_radians(),
                hold: Duration::from_millis(self.key_hold_ms),
                repeat_hold: Duration::from_millis(self.key_repeat_ms),
            },
            gamepad_map: self.gamepad_map.clone(),
        })?;
        Ok(OperatorConfig {
            domain: identity.domain,
            id: identity.id,
            heartbeat: identity.heartbeat,
            source_kind: self.source,
            source,
            period: Duration::from_secs_f64(1.0 / self.rate_hz),
            view,
        })
    }
}

impl OperatorConfig {
    /// The configuration as JSON (startup line, stats file).
    pub fn to_json(&self) -> Value {
        json!({
            "domain": self.domain,
            "source": self.source_kind.name(),
            "source_config": self.source.describe(),
            "rate_hz": 1.0 / self.period.as_secs_f64(),
            "heartbeat_ms": self.heartbeat.as_secs_f64() * 1000.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Args, clap::Error> {
        Args::try_parse_from(std::iter::once("sepf-operator").chain(args.iter().copied()))
    }

    #[test]
    fn defaults_and_errors() {
        let a = parse(&["--domain", "d", "--scenario", "builtin:head_on"]).unwrap();
        assert_eq!(a.rate_hz, 50.0);
        assert_eq!(a.source, SourceKind::Script);
        let c = a.resolve().unwrap();
        assert_eq!(c.period, Duration::from_millis(20));
        assert_eq!(c.source.name(), "script");
        for bad in [
            &["--domain", "d", "--rate-hz", "0"][..],
            &["--domain", "d", "--rate-hz", "nan"][..],
            &["--domain", "d", "--source", "telepathy"][..],
        ] {
            assert_eq!(parse(bad).unwrap_err().exit_code(), 2, "{bad:?}");
        }
        let e = parse(&["--domain", "d"]).unwrap().resolve().unwrap_err();
        assert!(e.to_string().contains("--scenario"), "{e}");
        let e = parse(&["--domain", "a.b", "--scenario", "builtin:head_on"])
            .unwrap()
            .resolve()
            .unwrap_err();
        assert!(e.to_string().contains("a.b"), "{e}");
    }

    #[test]
    fn keyboard_and_gamepad_options_are_checked() {
        // Tests run without a terminal on stdout: the keyboard refuses
        // clearly (the PTY test covers the terminal case).
        if !std::io::IsTerminal::is_terminal(&std::io::stdout()) {
            let e = parse(&["--domain", "d", "--source", "keyboard"])
                .unwrap()
                .resolve()
                .unwrap_err();
            assert!(e.to_string().contains("not a terminal"), "{e}");
        }
        let e = parse(&["--domain", "d", "--source", "keyboard", "--speed", "5"])
            .unwrap()
            .resolve()
            .unwrap_err();
        assert!(e.to_string().contains("--speed"), "{e}");
        let e = parse(&["--domain", "d", "--source", "keyboard", "--view-range", "0"])
            .unwrap()
            .resolve()
            .unwrap_err();
        assert!(e.to_string().contains("--view-range"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let map = dir.path().join("pad.toml");
        std::fs::write(&map, "deadman = \"lbx\"\n").unwrap();
        let e = parse(&["--domain", "d", "--source", "gamepad", "--gamepad-map"])
            .map(|_| ())
            .unwrap_err();
        assert_eq!(e.exit_code(), 2);
        let a = parse(&[
            "--domain",
            "d",
            "--source",
            "gamepad",
            "--gamepad-map",
            map.to_str().unwrap(),
        ])
        .unwrap();
        let e = a.resolve().unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("pad.toml") && text.contains("deadman"),
            "{text}"
        );
    }
}

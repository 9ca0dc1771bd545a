//! `sepf-bridge`'s command line and the checked configuration it becomes.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use serde_json::{json, Value};

use sepf_node::service::{process_env, ArgError, Identity, IdentityArgs};

use sepf_ingest::transform::Mount;

use crate::reduce::Budget;
use crate::ros2::{check_topic, Distro};

/// Which end of the link this bridge is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Role {
    /// On the vehicle: commands from the link into `operator/command`;
    /// state, references and the reduced cloud out to the link.
    Vehicle,
    /// On the ground station: `operator/command` out to the link;
    /// telemetry from the link into the local `vehicle/state`,
    /// `filter/reference` and `sensor/points` (the operator's live view).
    Ground,
    /// On the vehicle, towards ROS 2 over `rmw_zenoh`: `PointCloud2` into
    /// `sensor/points`, `TwistStamped` (optional) into `operator/command`,
    /// `filter/reference` out as `TwistStamped`.
    Ros2,
}

impl Role {
    /// The name in keys and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Vehicle => "vehicle",
            Role::Ground => "ground",
            Role::Ros2 => "ros2",
        }
    }

    /// The other end of the link (a ROS 2 gateway has none).
    pub fn peer(self) -> Role {
        match self {
            Role::Vehicle => Role::Ground,
            Role::Ground | Role::Ros2 => Role::Vehicle,
        }
    }
}

/// `sepf-bridge`: one end of the ground-station link over Zenoh.
#[derive(Debug, Clone, Parser)]
#[command(name = "sepf-bridge", version, about)]
pub struct Args {
    /// The stack identity flags.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// Which end this is.
    #[arg(long, value_enum)]
    pub role: Role,
    /// Zenoh endpoint to listen on (repeatable), e.g. `tcp/0.0.0.0:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable), e.g.
    /// `tcp/192.168.1.10:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A Zenoh configuration file (JSON5): TLS, authentication, scouting.
    /// `--listen`/`--connect` are added to its endpoints. Without it,
    /// multicast scouting is off (the ends meet only where told).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Key prefix of this vehicle's link (both ends must agree).
    #[arg(long, value_name = "PREFIX", default_value = "sepf/vehicle")]
    pub key: String,
    /// Vehicle: a command older than this by the pilot's stamp is refused,
    /// ms. At most the filter's command timeout.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_command_age_ms: u64,
    /// Clock probes to the other end, period, ms.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
    pub ping_ms: u64,
    /// The link is down when no probe was answered for this long, ms.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..))]
    pub link_timeout_ms: u64,
    /// Probes older than this stop counting for the clock bound, s.
    #[arg(long, default_value_t = 10.0)]
    pub clock_window_s: f64,
    /// How often the link is polled, ms (the most a message waits here).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub poll_ms: u64,
    /// Vehicle: state and reference frames per second at most.
    #[arg(long, default_value_t = 20.0)]
    pub telemetry_rate_hz: f64,
    /// Vehicle: the cloud's share of the link, kB/s (1 kB = 1000 bytes;
    /// 0: no cloud).
    #[arg(long, default_value_t = 100)]
    pub cloud_budget_kb_s: u64,
    /// Vehicle: cloud frames per second at most.
    #[arg(long, default_value_t = 5.0)]
    pub cloud_rate_hz: f64,
    /// Vehicle: one cloud point per voxel of this edge, m (0: none).
    #[arg(long, default_value_t = 0.1)]
    pub cloud_voxel_m: f32,
    /// ROS 2: the ROS domain id [default: env ROS_DOMAIN_ID, else 0].
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    pub ros_domain_id: u32,
    /// ROS 2: whose type hashes to write (Humble's rmw_zenoh writes none).
    #[arg(long, value_enum, default_value = "jazzy")]
    pub ros_distro: Distro,
    /// ROS 2: the `sensor_msgs/PointCloud2` topic fed to the filter.
    #[arg(long, default_value = "/points")]
    pub ros_cloud_topic: String,
    /// ROS 2: a `geometry_msgs/TwistStamped` topic used as the pilot's
    /// command (body FLU; its arrival is the deadman). Off by default.
    #[arg(long)]
    pub ros_command_topic: Option<String>,
    /// ROS 2: the topic the reference goes out on, as `TwistStamped`.
    #[arg(long, default_value = "/sepf/v_ref")]
    pub ros_reference_topic: String,
    /// ROS 2: the body frame: clouds in it are taken as they are, clouds
    /// in any other frame get `--ros-cloud-mount`; the reference is
    /// published in it.
    #[arg(long, default_value = "base_link")]
    pub ros_body_frame: String,
    /// ROS 2: where the cloud's frame sits on the body, `x,y,z,roll,pitch,yaw`
    /// (m, degrees), for clouds not in the body frame. Without it such
    /// clouds are refused (counted).
    #[arg(long, value_name = "X,Y,Z,R,P,Y")]
    pub ros_cloud_mount: Option<String>,
    /// ROS 2: how clouds and commands are stamped: `header` (their ROS
    /// stamp, wall clock, converted to monotonic: a late message stays
    /// late) or `receipt` (for drivers on a simulated or unsynchronised
    /// clock).
    #[arg(long, value_enum, default_value = "header")]
    pub ros_stamps: RosStamps,
    /// ROS 2: `sensor_id` of the clouds published.
    #[arg(long, default_value_t = 0)]
    pub sensor_id: u32,
}

/// How ROS messages are stamped in the monotonic clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RosStamps {
    /// The header stamp (wall clock) converted; never later than receipt.
    Header,
    /// The receipt.
    Receipt,
}

/// The ROS 2 gateway's settings.
#[derive(Debug, Clone)]
pub struct RosConfig {
    /// ROS domain id.
    pub domain_id: u32,
    /// Type hashes of.
    pub distro: Distro,
    /// Cloud topic (absolute).
    pub cloud_topic: String,
    /// Command topic (absolute), if any.
    pub command_topic: Option<String>,
    /// Reference topic (absolute).
    pub reference_topic: String,
    /// Body frame name.
    pub body_frame: String,
    /// Mount of clouds in other frames.
    pub cloud_mount: Option<Mount>,
    /// Stamping.
    pub stamps: RosStamps,
    /// `sensor_id` of published clouds.
    pub sensor_id: u32,
}

/// A bad flag or Zenoh configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A flag breaks its rule.
    #[error(transparent)]
    Arg(#[from] ArgError),
    /// A ROS 2 flag breaks its rule.
    #[error("{rule}")]
    Ros {
        /// The flag and the rule.
        rule: String,
    },
    /// The Zenoh configuration file or an endpoint was refused.
    #[error("{what}: {why}")]
    Zenoh {
        /// The file or flag.
        what: String,
        /// Zenoh's reason.
        why: String,
    },
}

/// The checked configuration.
#[derive(Debug)]
pub struct BridgeConfig {
    /// Domain, id, heartbeat.
    pub identity: Identity,
    /// Which end.
    pub role: Role,
    /// The Zenoh session's configuration.
    pub zenoh: zenoh::Config,
    /// Where it came from (for the stats): file, listen, connect.
    pub zenoh_summary: Value,
    /// Key prefix.
    pub key: String,
    /// Commands older than this are refused (vehicle).
    pub max_command_age: Duration,
    /// Probe period.
    pub ping: Duration,
    /// No answer for this long: link down.
    pub link_timeout: Duration,
    /// Clock probe window.
    pub clock_window: Duration,
    /// Poll period.
    pub poll: Duration,
    /// State/reference frame period (vehicle).
    pub telemetry_period: Duration,
    /// The cloud's budget (vehicle; `bytes_per_s == 0`: no cloud).
    pub cloud: Budget,
    /// The ROS 2 gateway (role `ros2`).
    pub ros: RosConfig,
}

fn positive(flag: &'static str, v: f64) -> Result<f64, ArgError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(ArgError::invalid(
            flag,
            format!("{v}: must be a number > 0"),
        ))
    }
}

impl Args {
    /// Checks the flags and builds the Zenoh configuration.
    pub fn resolve(&self) -> Result<BridgeConfig, ConfigError> {
        let identity = self.identity.resolve("bridge", process_env)?;
        if self.key.is_empty()
            || self.key.starts_with('/')
            || self.key.ends_with('/')
            || self.key.contains(['*', '$', '?', '#'])
        {
            return Err(ArgError::invalid(
                "--key",
                format!(
                    "{:?}: a Zenoh key prefix (no leading or trailing '/', no wildcards)",
                    self.key
                ),
            )
            .into());
        }
        let telemetry_hz = positive("--telemetry-rate-hz", self.telemetry_rate_hz)?;
        let cloud_hz = positive("--cloud-rate-hz", self.cloud_rate_hz)?;
        let clock_window_s = positive("--clock-window-s", self.clock_window_s)?;
        if !(self.cloud_voxel_m.is_finite() && self.cloud_voxel_m >= 0.0) {
            return Err(ArgError::invalid(
                "--cloud-voxel-m",
                format!("{}: must be >= 0", self.cloud_voxel_m),
            )
            .into());
        }
        let zenoh = self.zenoh_config()?;
        let ros = self.ros_config()?;
        Ok(BridgeConfig {
            identity,
            role: self.role,
            zenoh,
            zenoh_summary: json!({
                "config_file": self.zenoh_config.as_ref().map(|p| p.display().to_string()),
                "listen": self.listen,
                "connect": self.connect,
            }),
            key: self.key.clone(),
            max_command_age: Duration::from_millis(self.max_command_age_ms),
            ping: Duration::from_millis(self.ping_ms),
            link_timeout: Duration::from_millis(self.link_timeout_ms),
            clock_window: Duration::from_secs_f64(clock_window_s),
            poll: Duration::from_millis(self.poll_ms),
            telemetry_period: Duration::from_secs_f64(1.0 / telemetry_hz),
            cloud: Budget {
                bytes_per_s: self.cloud_budget_kb_s * 1000,
                frames_per_s: cloud_hz,
                voxel_m: self.cloud_voxel_m,
            },
            ros,
        })
    }

    fn ros_config(&self) -> Result<RosConfig, ConfigError> {
        let topic = |flag, t: &str| check_topic(flag, t).map_err(|rule| ConfigError::Ros { rule });
        let cloud_mount = match &self.ros_cloud_mount {
            None => None,
            Some(text) => {
                let v: Vec<f32> = text
                    .split(',')
                    .map(|s| s.trim().parse::<f32>())
                    .collect::<Result<_, _>>()
                    .ok()
                    .filter(|v: &Vec<f32>| v.len() == 6 && v.iter().all(|x| x.is_finite()))
                    .ok_or_else(|| ConfigError::Ros {
                        rule: format!(
                            "--ros-cloud-mount: {text:?}: six numbers x,y,z (m),roll,pitch,yaw (deg)"
                        ),
                    })?;
                Some(Mount::from_xyz_rpy_deg(
                    [v[0], v[1], v[2]],
                    [v[3], v[4], v[5]],
                ))
            }
        };
        if self.ros_body_frame.is_empty() {
            return Err(ConfigError::Ros {
                rule: "--ros-body-frame: must not be empty".into(),
            });
        }
        Ok(RosConfig {
            domain_id: self.ros_domain_id,
            distro: self.ros_distro,
            cloud_topic: topic("--ros-cloud-topic", &self.ros_cloud_topic)?,
            command_topic: self
                .ros_command_topic
                .as_deref()
                .map(|t| topic("--ros-command-topic", t))
                .transpose()?,
            reference_topic: topic("--ros-reference-topic", &self.ros_reference_topic)?,
            body_frame: self.ros_body_frame.clone(),
            cloud_mount,
            stamps: self.ros_stamps,
            sensor_id: self.sensor_id,
        })
    }

    fn zenoh_config(&self) -> Result<zenoh::Config, ConfigError> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| ConfigError::Zenoh {
                what: format!("--zenoh-config {}", path.display()),
                why: e.to_string(),
            })?,
            None => {
                let mut c = zenoh::Config::default();
                insert(&mut c, "scouting/multicast/enabled", "false", "defaults")?;
                c
            }
        };
        for (flag, key, endpoints) in [
            ("--listen", "listen/endpoints", &self.listen),
            ("--connect", "connect/endpoints", &self.connect),
        ] {
            if endpoints.is_empty() {
                continue;
            }
            let list = serde_json::to_string(endpoints).expect("strings serialise");
            insert(&mut config, key, &list, flag)?;
        }
        Ok(config)
    }
}

fn insert(
    config: &mut zenoh::Config,
    key: &str,
    value: &str,
    what: &str,
) -> Result<(), ConfigError> {
    config
        .insert_json5(key, value)
        .map_err(|e| ConfigError::Zenoh {
            what: format!("{what} ({key} = {value})"),
            why: e.to_string(),
        })
}

impl BridgeConfig {
    /// The configuration as the stats file shows it.
    pub fn to_json(&self) -> Value {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        json!({
            "domain": self.identity.domain,
            "id": self.identity.id,
            "role": self.role.as_str(),
            "zenoh": self.zenoh_summary,
            "key": self.key,
            "max_command_age_ms": ms(self.max_command_age),
            "ping_ms": ms(self.ping),
            "link_timeout_ms": ms(self.link_timeout),
            "clock_window_s": self.clock_window.as_secs_f64(),
            "poll_ms": ms(self.poll),
            "telemetry_period_ms": ms(self.telemetry_period),
            "cloud_budget_bytes_per_s": self.cloud.bytes_per_s,
            "cloud_rate_hz": self.cloud.frames_per_s,
            "cloud_voxel_m": self.cloud.voxel_m,
            "cloud_max_points": self.cloud.max_points(),
            "ros": {
                "domain_id": self.ros.domain_id,
                "distro": format!("{:?}", self.ros.distro).to_lowercase(),
                "cloud_topic": self.ros.cloud_topic,
                "command_topic": self.ros.command_topic,
                "reference_topic": self.ros.reference_topic,
                "body_frame": self.ros.body_frame,
                "cloud_mount": self.ros.cloud_mount.is_some(),
                "stamps": format!("{:?}", self.ros.stamps).to_lowercase(),
                "sensor_id": self.ros.sensor_id,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(extra: &[&str]) -> Result<BridgeConfig, ConfigError> {
        let mut argv = vec!["sepf-bridge", "--domain", "d", "--role", "vehicle"];
        argv.extend_from_slice(extra);
        Args::try_parse_from(argv).unwrap().resolve()
    }

    #[test]
    fn defaults_resolve() {
        let c = args(&["--listen", "tcp/127.0.0.1:17447"]).unwrap();
        assert_eq!(c.identity.id, "bridge");
        assert_eq!(c.max_command_age, Duration::from_millis(500));
        assert!(c.cloud.max_points() > 1000);
        let listen = c.zenoh.get_json("listen/endpoints").unwrap();
        assert!(listen.contains("tcp/127.0.0.1:17447"), "{listen}");
    }

    #[test]
    fn bad_values_name_their_flag() {
        let e = args(&["--key", "a/*"]).unwrap_err().to_string();
        assert!(e.starts_with("--key"), "{e}");
        let e = args(&["--cloud-rate-hz", "0"]).unwrap_err().to_string();
        assert!(e.starts_with("--cloud-rate-hz"), "{e}");
        let e = args(&["--ros-cloud-topic", "/a//b"])
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("--ros-cloud-topic"), "{e}");
        let e = args(&["--ros-cloud-mount", "1,2,3"])
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("--ros-cloud-mount"), "{e}");
        let e = args(&["--connect", "nonsense"]).unwrap_err().to_string();
        assert!(e.starts_with("--connect"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("z.json5");
        std::fs::write(&f, "{ mode: ").unwrap();
        let e = args(&["--zenoh-config", f.to_str().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("z.json5"), "{e}");
    }
}

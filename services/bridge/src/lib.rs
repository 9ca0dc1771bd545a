//! The `sepf-bridge` service: one end of the link between a ground station
//! and the vehicle, over Zenoh.
//!
//! On the ground (`--role ground`) it sends the local `operator/command` to
//! the vehicle and publishes the telemetry that comes back on the local
//! `vehicle/state`, `filter/reference` and `sensor/points`, so today's
//! operator (keyboard, gamepad, script) and its live view run unchanged. On
//! the vehicle (`--role vehicle`) it passes the pilot's commands into
//! `operator/command` and sends state, references and a cloud reduced to a
//! bandwidth budget back.
//!
//! With `--role ros2` it is a ROS 2 gateway on the vehicle instead:
//! `PointCloud2` (and optionally `TwistStamped` commands) from a ROS 2
//! system on `rmw_zenoh` in, the reference out as `TwistStamped`
//! ([`ros2`], [`ros_end`]).
//!
//! The link is part of the safety case: a command keeps the pilot's stamp
//! ([`clock`] maps it into the vehicle's clock so its age is never
//! underestimated), a command seen before or from a replaced session is
//! refused ([`gate`]), and when commands stop arriving the filter's command
//! timeout brakes the vehicle as it would for a local operator.

pub mod clock;
pub mod config;
pub mod gate;
pub mod health;
pub mod proxy;
pub mod reduce;
pub mod ros2;
pub mod ros_end;
pub mod service;
pub mod wire;

pub use config::{Args, BridgeConfig, ConfigError, Role};
pub use sepf_node::service::Report;
pub use service::{run, ServiceError};

/// What `main` does with parsed arguments: resolve, run, exit status. Also
/// the entry of `sepf __service sepf-bridge` (the multi-call binary).
pub fn main_with(args: Args) -> i32 {
    sepf_node::service::run_main("sepf-bridge: ", args.resolve(), run, |report| {
        report
            .exit
            .map_or(sepf_node::exit_code::OK, |exit| exit.exit_code())
    })
}

//! `sepf-replay`: publishes recorded clouds on `sensor/points`, standing in
//! for the sensor of a sepf stack.
//!
//! Input (`SOURCE`): one frame file, looped; or a directory of frame files
//! (`.pcd`, `.ply`, `.png` depth images; see `sepf_ingest::source`), in
//! natural file-name order, looped unless `--once`.
//!
//! Timing: `--timing rate` (default) publishes one frame per `--rate-hz`
//! tick. `--timing recorded` keeps the recorded gaps between frames; the
//! recorded time of a frame comes from `--timestamps FILE` (default
//! `SOURCE/timestamps.txt` when it exists), else the PCD `# timestamp`
//! comment, else the last number in the file name in `--name-time-unit`
//! (see `sepf_ingest::timing` for the formats). The loop from the last frame
//! back to the first waits the mean recorded gap. Recorded timing wakes on a
//! 1 ms tick, so frames go out up to ~1 ms (plus scheduling) after their
//! time; they are never bunched: a late frame moves the schedule on.
//!
//! Frames: each frame's points (sensor frame; camera FLU for depth images)
//! go through the mount `--mount-xyz x,y,z` (m, body FLU) and
//! `--mount-rpy-deg r,p,y` (URDF roll-pitch-yaw, see
//! `sepf_ingest::transform`) into body FLU, then, with `--voxel-m V`,
//! through voxel downsampling that keeps the point nearest to the sensor in
//! each voxel. All of this happens once at start: frames are held in memory
//! (bounded by `--max-memory-mb`), so publishing does no I/O and no parsing,
//! and every file is checked before the first cloud goes out.
//!
//! Publishing: `sepf_node::CloudPublisher` sized once from the largest
//! frame; `seq` from 0, +1 per cloud (across loops); `stamp_taken_ns` is the
//! frame's scheduled time on the monotonic clock (the recording's own clock
//! is not the stack's, and the filter ages clouds by this stamp), and
//! `stamp_published_ns` right before `send()`. Heartbeats on
//! `stack/health`; SIGINT/SIGTERM end it with status 0.
//!
//! Layout, the shape of every sepf service: [`config`] (arguments, frames
//! and schedule checked before any IPC), [`schedule`] (the timing rules, no
//! IPC) and [`service`] ([`run`], the iceoryx2 loop).
//!
//! Exit statuses: 0 clean stop (signal, or `--once` done), 1 runtime
//! failure, 2 bad arguments or input files, 3 IPC setup failure.

pub mod config;
pub mod schedule;
pub mod service;

use sepf_node::exit_code;
use sepf_node::service::run_main;

pub use config::{plan, Args, ConfigError, Plan, Timing, MAX_RATE_HZ, RECORDED_TICK};
pub use schedule::{Schedule, Step};
pub use service::{run, ServiceError};

/// The service's name: the default process id.
pub const SERVICE: &str = "sepf-replay";

/// The whole program: plan, run, report; returns the exit status.
pub fn main_with(args: Args) -> i32 {
    run_main(
        "sepf-replay: ",
        plan(&args),
        |plan| run(&plan),
        |(sent, exit)| {
            tracing::info!("stopped ({exit:?}): {sent} clouds published");
            exit_code::OK
        },
    )
}

#[cfg(test)]
mod tests;

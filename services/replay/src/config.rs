//! The command line of `sepf-replay` and the plan it resolves to: every
//! flag checked, every frame loaded, transformed and downsampled, and the
//! schedule's gaps computed, so a bad argument or input file exits 2 naming
//! the flag or file before any IPC.

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::{Parser, ValueEnum};
use sepf_ingest::depth::{DepthOptions, Intrinsics};
use sepf_ingest::source::{
    list_frames, load_frame, recorded_times, Frame, LoadOptions, StampSource,
};
use sepf_ingest::timing::{recorded_gaps, TimeUnit};
use sepf_ingest::transform::{parse_triple, Mount};
use sepf_ingest::voxel::voxel_downsample;
use sepf_msgs::Point;
use sepf_node::service::{process_env, ArgError, Identity, IdentityArgs};

use crate::SERVICE;

/// Highest `--rate-hz` accepted.
pub const MAX_RATE_HZ: f64 = 1_000.0;

/// The wake-up period of `--timing recorded`.
pub const RECORDED_TICK: Duration = Duration::from_millis(1);

/// `--timing`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Timing {
    /// One frame per `--rate-hz` tick.
    Rate,
    /// The recorded gaps between frames.
    Recorded,
}

/// Command line of `sepf-replay`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "sepf-replay",
    version,
    about = "Publishes recorded clouds (PCD, PLY, depth PNG) on sensor/points"
)]
pub struct Args {
    /// A frame file (looped) or a directory of frames (.pcd, .ply, .png).
    pub source: PathBuf,
    /// `--domain`, `--id` (default `sepf-replay`), `--heartbeat-ms`.
    #[command(flatten)]
    pub identity: IdentityArgs,
    /// Frames per second with `--timing rate`.
    #[arg(long, allow_hyphen_values = true, default_value_t = 10.0)]
    pub rate_hz: f64,
    /// `rate`: fixed rate; `recorded`: the recorded gaps.
    #[arg(long, value_enum, default_value_t = Timing::Rate)]
    pub timing: Timing,
    /// Timestamps file for `--timing recorded` [default: SOURCE/timestamps.txt if present].
    #[arg(long, value_name = "FILE")]
    pub timestamps: Option<PathBuf>,
    /// Unit of the numbers in file names, for `--timing recorded`: ns, us, ms, s.
    #[arg(long, default_value = "ns", value_parser = parse_unit)]
    pub name_time_unit: TimeUnit,
    /// Publish every frame once, then exit 0 (default: loop).
    #[arg(long)]
    pub once: bool,
    /// Sensor origin in body FLU, m: x,y,z.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub mount_xyz: Option<String>,
    /// Sensor orientation, URDF roll,pitch,yaw in degrees.
    #[arg(long, value_name = "R,P,Y", allow_hyphen_values = true)]
    pub mount_rpy_deg: Option<String>,
    /// Depth camera intrinsics: fx,fy,cx,cy (px), or a .toml/.json file with fx, fy, cx, cy.
    #[arg(long, value_name = "K")]
    pub intrinsics: Option<String>,
    /// Metres per depth-image unit (0.001: millimetres).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.001)]
    pub depth_scale: f32,
    /// Drop depth-image points beyond this range along the optical axis, m.
    #[arg(long, allow_hyphen_values = true)]
    pub max_depth_m: Option<f32>,
    /// Voxel edge for downsampling, m (0: off).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.0)]
    pub voxel_m: f32,
    /// CloudHeader sensor_id.
    #[arg(long, default_value_t = 0)]
    pub sensor_id: u32,
    /// Refuse recordings whose points need more memory than this, MB.
    #[arg(long, default_value_t = 2048)]
    pub max_memory_mb: u64,
}

fn parse_unit(s: &str) -> Result<TimeUnit, String> {
    s.parse()
}

/// Bad arguments or input (exit status 2); names the flag or file and the
/// rule.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A flag's value breaks its rule.
    #[error(transparent)]
    Arg(#[from] ArgError),
    /// A file could not be used (names the file, position and rule).
    #[error(transparent)]
    Input(#[from] sepf_ingest::IngestError),
}

fn invalid(flag: &'static str, rule: impl Into<String>) -> ConfigError {
    ArgError::invalid(flag, rule).into()
}

/// Everything [`crate::service::run`] needs: the frames ready to send and the schedule.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Domain, process id and heartbeat period.
    pub identity: Identity,
    /// The frames in body FLU, in order.
    pub frames: Vec<Vec<Point>>,
    /// Where each frame came from (logs).
    pub names: Vec<String>,
    /// `gaps_ns[i]`: wait after frame `i` before the next one (the last
    /// entry is the wrap back to frame 0).
    pub gaps_ns: Vec<u64>,
    /// Wake-up period of the loop.
    pub tick: Duration,
    /// Stop after the last frame.
    pub once: bool,
    /// `CloudHeader::sensor_id`.
    pub sensor_id: u32,
    /// The largest frame, points (sizes the shared memory).
    pub max_points: usize,
}

/// Resolves the arguments, loads and transforms every frame, and computes
/// the schedule. All input errors surface here, before any IPC.
pub fn plan(args: &Args) -> Result<Plan, ConfigError> {
    let identity = args.identity.resolve(SERVICE, process_env)?;
    check_numbers(args)?;
    let mount = mount(args)?;
    let options = load_options(args)?;
    let is_dir = args.source.is_dir();
    let loaded = load_frames(args, &frame_paths(args, is_dir)?, &options)?;
    let (gaps_ns, tick) = schedule(args, &loaded, is_dir)?;
    let (frames, names) = body_frames(loaded, &mount, args.voxel_m)?;
    let max_points = frames.iter().map(Vec::len).max().unwrap_or(0).max(1);
    Ok(Plan {
        identity,
        frames,
        names,
        gaps_ns,
        tick,
        once: args.once,
        sensor_id: args.sensor_id,
        max_points,
    })
}

/// The numeric flags' rules, checked before any file is read: `--rate-hz`
/// in (0, MAX_RATE_HZ], `--voxel-m` >= 0, `--depth-scale` and
/// `--max-depth-m` > 0, all finite.
fn check_numbers(args: &Args) -> Result<(), ConfigError> {
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= MAX_RATE_HZ) {
        return Err(invalid(
            "--rate-hz",
            format!("{} must be > 0 and at most {MAX_RATE_HZ}", args.rate_hz),
        ));
    }
    if !(args.voxel_m.is_finite() && args.voxel_m >= 0.0) {
        return Err(invalid(
            "--voxel-m",
            format!("{} must be >= 0", args.voxel_m),
        ));
    }
    if !(args.depth_scale.is_finite() && args.depth_scale > 0.0) {
        return Err(invalid(
            "--depth-scale",
            format!("{} must be > 0", args.depth_scale),
        ));
    }
    if let Some(m) = args.max_depth_m {
        if !(m.is_finite() && m > 0.0) {
            return Err(invalid("--max-depth-m", format!("{m} must be > 0")));
        }
    }
    Ok(())
}

/// The sensor's mount from `--mount-xyz` and `--mount-rpy-deg` (either
/// missing: zero).
fn mount(args: &Args) -> Result<Mount, ConfigError> {
    let xyz = match &args.mount_xyz {
        Some(s) => parse_triple("--mount-xyz", s).map_err(|r| invalid("--mount-xyz", r))?,
        None => [0.0; 3],
    };
    let rpy = match &args.mount_rpy_deg {
        Some(s) => parse_triple("--mount-rpy-deg", s).map_err(|r| invalid("--mount-rpy-deg", r))?,
        None => [0.0; 3],
    };
    Ok(Mount::from_xyz_rpy_deg(xyz, rpy))
}

/// How depth images become points: `--intrinsics` (an existing file is
/// read as TOML/JSON, anything else parsed as `fx,fy,cx,cy`),
/// `--depth-scale`, `--max-depth-m`.
fn load_options(args: &Args) -> Result<LoadOptions, ConfigError> {
    let intrinsics = match &args.intrinsics {
        None => None,
        Some(s) if Path::new(s).is_file() => {
            let text = std::fs::read_to_string(s)
                .map_err(|e| invalid("--intrinsics", format!("{s}: cannot read: {e}")))?;
            Some(Intrinsics::parse_file(s, &text)?)
        }
        Some(s) => Some(Intrinsics::parse_list(s).map_err(|r| {
            invalid(
                "--intrinsics",
                format!("{r} (or the path of an existing .toml/.json file)"),
            )
        })?),
    };
    Ok(LoadOptions {
        intrinsics,
        depth: DepthOptions {
            depth_scale: args.depth_scale,
            max_depth_m: args.max_depth_m,
        },
    })
}

/// The frame files of SOURCE: a directory's frames in order, or the one
/// file.
fn frame_paths(args: &Args, is_dir: bool) -> Result<Vec<PathBuf>, ConfigError> {
    if is_dir {
        Ok(list_frames(&args.source)?)
    } else if args.source.is_file() {
        Ok(vec![args.source.clone()])
    } else {
        Err(invalid(
            "SOURCE",
            format!("{}: no such file or directory", args.source.display()),
        ))
    }
}

/// Loads every frame of `paths`, stopping at the first whose points would
/// take the total over `--max-memory-mb` (the frames are all held in memory
/// while replaying).
fn load_frames(
    args: &Args,
    paths: &[PathBuf],
    options: &LoadOptions,
) -> Result<Vec<Frame>, ConfigError> {
    let budget = args.max_memory_mb.saturating_mul(1 << 20);
    let mut used = 0u64;
    let mut loaded = Vec::with_capacity(paths.len());
    for path in paths {
        let frame = load_frame(path, options)?;
        used += (frame.points.len() * std::mem::size_of::<Point>()) as u64;
        if used > budget {
            return Err(invalid(
                "--max-memory-mb",
                format!(
                    "the frames up to {} need more than {} MB; raise the limit or replay fewer frames",
                    path.display(),
                    args.max_memory_mb
                ),
            ));
        }
        loaded.push(frame);
    }
    Ok(loaded)
}

/// The gap after each frame (the last one wraps to frame 0) and the loop's
/// wake-up period: the `--rate-hz` period for every frame, or with
/// `--timing recorded` the recorded gaps read from `--timestamps`,
/// SOURCE/timestamps.txt or the frames' names, polled every
/// [`RECORDED_TICK`].
fn schedule(
    args: &Args,
    loaded: &[Frame],
    is_dir: bool,
) -> Result<(Vec<u64>, Duration), ConfigError> {
    let period_ns = (1e9 / args.rate_hz).round() as u64;
    match args.timing {
        Timing::Rate => Ok((
            vec![period_ns; loaded.len()],
            Duration::from_nanos(period_ns),
        )),
        Timing::Recorded => {
            let source = match &args.timestamps {
                Some(f) => StampSource::File(f.clone()),
                None if is_dir && args.source.join("timestamps.txt").is_file() => {
                    StampSource::File(args.source.join("timestamps.txt"))
                }
                None => StampSource::InFrames(args.name_time_unit),
            };
            let times = recorded_times(loaded, &source)?;
            let names: Vec<String> = loaded
                .iter()
                .map(|f| f.path.display().to_string())
                .collect();
            let mut gaps = recorded_gaps(&times, &names)?;
            // The wrap from the last frame to the first: the mean gap (the
            // rate period when there is a single frame).
            let wrap = if gaps.is_empty() {
                period_ns
            } else {
                gaps.iter().sum::<u64>() / gaps.len() as u64
            };
            gaps.push(wrap);
            Ok((gaps, RECORDED_TICK))
        }
    }
}

/// The frames moved into body FLU by `mount` and, with `voxel_m` > 0,
/// downsampled on a grid anchored at the sensor's origin; with their
/// names. A frame over 2^32 points cannot be sent (`num_points` is a u32).
fn body_frames(
    loaded: Vec<Frame>,
    mount: &Mount,
    voxel_m: f32,
) -> Result<(Vec<Vec<Point>>, Vec<String>), ConfigError> {
    let reference = mount.translation;
    let mut frames = Vec::with_capacity(loaded.len());
    let mut names = Vec::with_capacity(loaded.len());
    for mut f in loaded {
        mount.apply_all(&mut f.points);
        let pts = if voxel_m > 0.0 {
            voxel_downsample(&f.points, voxel_m, reference)
        } else {
            f.points
        };
        if pts.len() > u32::MAX as usize {
            return Err(invalid(
                "SOURCE",
                format!("{}: more than 2^32 points", f.path.display()),
            ));
        }
        frames.push(pts.into_iter().map(Point::from).collect::<Vec<_>>());
        names.push(f.path.display().to_string());
    }
    Ok((frames, names))
}

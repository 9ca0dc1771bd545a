//! `sepf-fault-fixture`: a process that misbehaves on purpose, for the
//! reliability and security tests (`tests/faults.rs`, `tests/bad_input.rs`,
//! `tests/security.rs`). Not part of a deployed stack.
//!
//! Stack-process modes (heartbeats through `sepf-node`, like every service):
//! - `beat`: ready, beats until SIGTERM (exit 0): the control.
//! - `crash-after N`: ready, N heartbeat periods, then exit 1.
//! - `hang-before-ready`: node up, never ready, never beats, keeps running.
//! - `hang-after-ready N`: ready, N periods, then its main loop blocks for
//!   good (no more beats, SIGTERM has no effect: iceoryx2 only acts on it
//!   while the process waits in its `WaitSet`).
//! - `ignore-sigterm`: ready, beats, and ignores SIGTERM (SIGKILL works).
//! - `exit-code N [--after N]`: ready, `--after` periods (default 3), then
//!   exit with status N.
//!
//! Publisher modes (the filter must already be up: they open, never create,
//! the services):
//! - `bad-clouds`: a sequence of bad `sensor/points` samples (NaN and inf
//!   points, an empty cloud, one longer than `--oversize`, a stale and a
//!   future stamp, a seq jump, a header whose `num_points` lies, an unknown
//!   frame) between good ones, through a raw iceoryx2 publisher so that
//!   `seq` can jump. Prints one JSON line `{"<kind>": seq, ...}`.
//! - `wrong-layout`: opens `sensor/points` as a slice of a 16-byte point
//!   under the real type name `sepf.Point.v1`; `wrong-type-name`: the real
//!   12-byte layout under `sepf.Point.v0`. Both must be refused by iceoryx2:
//!   exit 3 with the reason on stderr (exit 0 if, wrongly, accepted).
//!
//! Security mode:
//! - `probe`: run as another Unix user, tries to open the domain's files and
//!   every topic (subscribe and publish). Prints one JSON line of what was
//!   tried; exit 0 when everything was refused, 1 when anything opened.

use std::time::Duration;

use clap::{Parser, Subcommand};
use iceoryx2::prelude::{AllocationStrategy, EventId, ServiceName, ZeroCopySend};
use sepf_msgs::{
    monotonic_ns, CloudHeader, Heartbeat, OperatorCommand, Point, VehicleState, VelocityReference,
    SENSOR_POINTS,
};
use sepf_node::{exit_code, EventLoop, Flow, LoopExit, NodeContext};
use serde_json::{json, Map, Value};

/// Command line.
#[derive(Debug, Clone, Parser)]
#[command(name = "sepf-fault-fixture", about = "Misbehaves on purpose (tests)")]
pub struct Args {
    /// iceoryx2 domain.
    #[arg(long, env = "SEPF_DOMAIN")]
    pub domain: String,
    /// Process id (heartbeats).
    #[arg(long, env = "SEPF_PROCESS_ID", default_value = "fixture")]
    pub id: String,
    /// Heartbeat period, ms.
    #[arg(long, default_value_t = 50)]
    pub heartbeat_ms: u64,
    #[command(subcommand)]
    pub mode: Mode,
}

/// What to do wrong.
#[derive(Debug, Clone, Subcommand)]
pub enum Mode {
    Beat,
    CrashAfter {
        beats: u64,
    },
    HangBeforeReady,
    HangAfterReady {
        beats: u64,
    },
    IgnoreSigterm,
    ExitCode {
        code: i32,
        #[arg(long, default_value_t = 3)]
        after: u64,
    },
    BadClouds {
        /// Points of the oversize cloud (above the filter's --max-points).
        #[arg(long, default_value_t = 800)]
        oversize: usize,
        /// Time between clouds, ms.
        #[arg(long, default_value_t = 60)]
        period_ms: u64,
    },
    WrongLayout,
    WrongTypeName,
    Probe,
}

/// Runs `args`; returns the exit status.
pub fn main_with(args: Args) -> i32 {
    sepf_node::logging::init();
    let result = match &args.mode {
        Mode::Beat => beating(&args, false, |_| Step::Beat),
        Mode::CrashAfter { beats } => {
            let n = *beats;
            beating(&args, false, move |k| {
                if k >= n {
                    tracing::warn!("sepf-fault-fixture: crashing after {n} beats");
                    Step::Exit(1)
                } else {
                    Step::Beat
                }
            })
        }
        Mode::HangBeforeReady => hang_before_ready(&args),
        Mode::HangAfterReady { beats } => {
            let n = *beats;
            beating(
                &args,
                false,
                move |k| {
                    if k >= n {
                        Step::Hang
                    } else {
                        Step::Beat
                    }
                },
            )
        }
        Mode::IgnoreSigterm => {
            ignore_sigterm();
            beating(&args, true, |_| {
                // iceoryx2 may (re)install its handler when the WaitSet is
                // made: ignore again on every tick.
                ignore_sigterm();
                Step::Beat
            })
        }
        Mode::ExitCode { code, after } => {
            let (code, after) = (*code, *after);
            beating(&args, false, move |k| {
                if k >= after {
                    Step::Exit(code)
                } else {
                    Step::Beat
                }
            })
        }
        Mode::BadClouds {
            oversize,
            period_ms,
        } => bad_clouds(&args, *oversize, Duration::from_millis(*period_ms)),
        Mode::WrongLayout => Ok(wrong_payload(&args, true)),
        Mode::WrongTypeName => Ok(wrong_payload(&args, false)),
        Mode::Probe => Ok(probe(&args)),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            tracing::error!("sepf-fault-fixture: {e}");
            exit_code::SETUP
        }
    }
}

fn ignore_sigterm() {
    // SAFETY: sets the disposition of SIGTERM to "ignore"; no handler code.
    unsafe {
        libc::signal(libc::SIGTERM, libc::SIG_IGN);
    }
}

enum Step {
    Beat,
    Hang,
    Exit(i32),
}

type BoxError = Box<dyn std::error::Error>;

/// A ready, beating main loop; `each(k)` after the k-th heartbeat period.
/// With `ignore_term`, a termination request (iceoryx2's handler may catch
/// SIGTERM before `SIG_IGN` is back in place) only resumes the loop.
fn beating(
    args: &Args,
    ignore_term: bool,
    mut each: impl FnMut(u64) -> Step,
) -> Result<i32, BoxError> {
    let ctx = NodeContext::new(&args.domain, &args.id)?;
    let period = Duration::from_millis(args.heartbeat_ms.max(1));
    let event_loop = EventLoop::with_heartbeat(&ctx, period)?;
    let tick = event_loop.attach_interval(period)?;
    event_loop.set_ready();
    tracing::info!(
        "sepf-fault-fixture: {} ready (pid {})",
        args.id,
        std::process::id()
    );
    let mut k = 0u64;
    let mut code = exit_code::OK;
    let exit = loop {
        let exit = event_loop.run(|wake| {
            if !wake.fired(&tick) {
                return Flow::Continue;
            }
            k += 1;
            match each(k) {
                Step::Beat => Flow::Continue,
                Step::Hang => {
                    tracing::warn!("sepf-fault-fixture: main loop hangs now");
                    loop {
                        std::thread::sleep(Duration::from_secs(3600));
                    }
                }
                Step::Exit(c) => {
                    code = c;
                    Flow::Stop
                }
            }
        })?;
        if ignore_term && exit == LoopExit::TerminationRequested {
            tracing::warn!("sepf-fault-fixture: termination requested: ignored");
            continue;
        }
        break exit;
    };
    Ok(match exit {
        LoopExit::TerminationRequested => exit.exit_code(),
        _ => code,
    })
}

fn hang_before_ready(args: &Args) -> Result<i32, BoxError> {
    let _ctx = NodeContext::new(&args.domain, &args.id)?;
    tracing::warn!("sepf-fault-fixture: node up, never ready");
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}

type RawCloudPublisher = iceoryx2::port::publisher::Publisher<sepf_node::Ipc, [Point], CloudHeader>;

/// The bad clouds, in order, between good ones.
fn bad_clouds(args: &Args, oversize: usize, period: Duration) -> Result<i32, BoxError> {
    let ctx = NodeContext::new(&args.domain, &args.id)?;
    let topic = &SENSOR_POINTS;
    let service = ctx
        .node()
        .service_builder(&ServiceName::new(topic.service)?)
        .publish_subscribe::<[Point]>()
        .user_header::<CloudHeader>()
        .open()
        .map_err(|e| format!("cannot open {}: {e:?}", topic.service))?;
    let publisher: RawCloudPublisher = service
        .publisher_builder()
        .initial_max_slice_len(oversize.max(1))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| format!("publisher: {e:?}"))?;
    let notifier = ctx
        .node()
        .service_builder(&ServiceName::new(topic.event_service)?)
        .event()
        .open()
        .map_err(|e| format!("cannot open {}: {e:?}", topic.event_service))?
        .notifier_builder()
        .default_event_id(EventId::new(sepf_msgs::EVENT_ID_SAMPLE))
        .create()
        .map_err(|e| format!("notifier: {e:?}"))?;
    // A wall 3 m ahead, 100 points.
    let wall: Vec<Point> = (0..100)
        .map(|i| {
            Point::new(
                3.0,
                (i % 10) as f32 * 0.2 - 0.9,
                (i / 10) as f32 * 0.2 - 0.9,
            )
        })
        .collect();
    let mut dirty = wall.clone();
    dirty.extend([Point::new(f32::NAN, 0.0, 0.0); 5]);
    dirty.extend([Point::new(1.0, f32::INFINITY, f32::NEG_INFINITY); 3]);
    let long: Vec<Point> = (0..oversize).map(|i| wall[i % wall.len()]).collect();
    let ms = 1_000_000u64;
    let mut seq = 0u64;
    let mut sent: Map<String, Value> = Map::new();
    let mut send = |kind: &str, points: &[Point], header: CloudHeader, jump: u64| {
        seq += jump;
        let mut h = header;
        h.seq = seq;
        if h.stamp_taken_ns == 0 {
            h.stamp_taken_ns = monotonic_ns();
        }
        if h.num_points == u32::MAX {
            h.num_points = points.len() as u32 + 7;
        } else {
            h.num_points = points.len() as u32;
        }
        let mut sample = publisher
            .loan_slice_uninit(points.len())
            .map_err(|e| format!("loan: {e:?}"))?;
        *sample.user_header_mut() = h;
        let mut sample = sample.write_from_fn(|i| points[i]);
        sample.user_header_mut().stamp_published_ns = monotonic_ns();
        sample.send().map_err(|e| format!("send: {e:?}"))?;
        notifier.notify().map_err(|e| format!("notify: {e:?}"))?;
        match sent.get_mut(kind) {
            Some(Value::Array(v)) => v.push(json!(seq)),
            _ => {
                sent.insert(kind.to_string(), json!([seq]));
            }
        }
        seq += 1;
        std::thread::sleep(period);
        Ok::<(), String>(())
    };
    let now = CloudHeader::default;
    for _ in 0..3 {
        send("good", &wall, now(), 0)?;
    }
    send("nonfinite", &dirty, now(), 0)?;
    send("good", &wall, now(), 0)?;
    send("empty", &[], now(), 0)?;
    send("oversize", &long, now(), 0)?;
    send("good", &wall, now(), 0)?;
    let stale = CloudHeader {
        stamp_taken_ns: monotonic_ns() - 2_000 * ms,
        ..now()
    };
    send("stale", &wall, stale, 0)?;
    send("good", &wall, now(), 0)?;
    let future = CloudHeader {
        stamp_taken_ns: monotonic_ns() + 5_000 * ms,
        ..now()
    };
    send("future", &wall, future, 0)?;
    send("good", &wall, now(), 0)?;
    send("seq_jump", &wall, now(), 100)?;
    let liar = CloudHeader {
        num_points: u32::MAX,
        ..now()
    };
    send("header_mismatch", &wall, liar, 0)?;
    send("good", &wall, now(), 0)?;
    let odd_frame = CloudHeader { frame: 7, ..now() };
    send("unknown_frame", &wall, odd_frame, 0)?;
    for _ in 0..5 {
        send("good", &wall, now(), 0)?;
    }
    println!("{}", Value::Object(sent));
    Ok(exit_code::OK)
}

/// A point of 16 bytes under the real point's type name.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sepf.Point.v1")]
pub struct Point16 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub intensity: f32,
}

/// The real 12-byte layout under a type name nobody uses.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sepf.Point.v0")]
pub struct PointV0 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

fn wrong_payload(args: &Args, layout: bool) -> i32 {
    let ctx = match NodeContext::new(&args.domain, &args.id) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("sepf-fault-fixture: {e}");
            return exit_code::SETUP;
        }
    };
    let name = ServiceName::new(SENSOR_POINTS.service).expect("contract name");
    let builder = ctx.node().service_builder(&name);
    let (what, result) = if layout {
        (
            "a slice of 16-byte points named sepf.Point.v1",
            builder
                .publish_subscribe::<[Point16]>()
                .user_header::<CloudHeader>()
                .open_or_create()
                .map(|_| ()),
        )
    } else {
        (
            "a slice of 12-byte points named sepf.Point.v0",
            builder
                .publish_subscribe::<[PointV0]>()
                .user_header::<CloudHeader>()
                .open_or_create()
                .map(|_| ()),
        )
    };
    match result {
        Err(e) => {
            tracing::error!(
                "sepf-fault-fixture: iceoryx2 refused to open {} as {what}: {e:?}",
                SENSOR_POINTS.service
            );
            3
        }
        Ok(()) => {
            tracing::warn!(
                "sepf-fault-fixture: ACCEPTED: opened {} as {what}",
                SENSOR_POINTS.service
            );
            exit_code::OK
        }
    }
}

fn outcome<T, E: std::fmt::Debug>(r: Result<T, E>, opened: &mut bool) -> Value {
    match r {
        Ok(_) => {
            *opened = true;
            json!("opened")
        }
        Err(e) => json!(format!("refused: {e:?}")),
    }
}

/// What another user can do to the domain.
fn probe(args: &Args) -> i32 {
    let mut opened = false;
    let mut files = Map::new();
    let mut readable = Vec::new();
    let mut writable = Vec::new();
    // `/dev/shm` is listable by everyone; iceoryx2's root directory may not
    // be (then `domain_leftovers` fails and only the shm names are tried).
    let prefix = sepf_msgs::iceoryx2_prefix(&args.domain).unwrap_or_default();
    let mut found: Vec<std::path::PathBuf> = std::fs::read_dir(sepf_node::SHM_DIR)
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    for p in sepf_node::domain_leftovers(&args.domain).unwrap_or_default() {
        if !found.contains(&p) {
            found.push(p);
        }
    }
    for path in &found {
        if path.is_dir() {
            continue;
        }
        if std::fs::File::open(path).is_ok() {
            readable.push(path.display().to_string());
        }
        if std::fs::OpenOptions::new().write(true).open(path).is_ok() {
            writable.push(path.display().to_string());
        }
    }
    files.insert("found".into(), json!(found.len()));
    files.insert("readable".into(), json!(readable));
    files.insert("writable".into(), json!(writable));
    // Only writable files let a peer publish or corrupt: a readable data
    // segment would still leak what is published.
    opened |= !readable.is_empty() || !writable.is_empty();
    let mut topics = Map::new();
    let node = match NodeContext::new(&args.domain, "probe") {
        Ok(ctx) => {
            let mut t = |name: &str, sub: Value, publ: Value| {
                topics.insert(name.into(), json!({"subscribe": sub, "publish": publ}));
            };
            t(
                "sensor/points",
                outcome(ctx.cloud_subscriber(), &mut opened),
                outcome(ctx.cloud_publisher(16), &mut opened),
            );
            t(
                "operator/command",
                outcome(ctx.subscriber::<OperatorCommand>(), &mut opened),
                outcome(ctx.publisher::<OperatorCommand>(), &mut opened),
            );
            t(
                "vehicle/state",
                outcome(ctx.subscriber::<VehicleState>(), &mut opened),
                outcome(ctx.publisher::<VehicleState>(), &mut opened),
            );
            t(
                "filter/reference",
                outcome(ctx.subscriber::<VelocityReference>(), &mut opened),
                outcome(ctx.publisher::<VelocityReference>(), &mut opened),
            );
            t(
                "stack/health",
                outcome(ctx.subscriber::<Heartbeat>(), &mut opened),
                outcome(ctx.publisher::<Heartbeat>(), &mut opened),
            );
            json!("created")
        }
        Err(e) => json!(format!("refused: {e}")),
    };
    // SAFETY: getuid/getgid have no preconditions.
    let (uid, gid) = unsafe { (libc::getuid(), libc::getgid()) };
    println!(
        "{}",
        json!({"uid": uid, "gid": gid, "domain": args.domain, "files": files,
               "node": node, "topics": topics, "anything_opened": opened})
    );
    if opened {
        1
    } else {
        exit_code::OK
    }
}

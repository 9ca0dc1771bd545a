//! The lockstep runner: determinism, clock (rates, hold, delay), frames,
//! options (no filter, aggregate override) and the JSON result shape.

use std::path::Path;

use glam::Vec3;
use sepf::Aggregate;
use sepf_sim::{builtin_suite, simulate, Command, Run, RunOptions, Sample, Scenario, VehicleState};

fn builtin(file: &str) -> &'static str {
    builtin_suite()
        .into_iter()
        .find(|(f, _)| *f == file)
        .unwrap_or_else(|| panic!("no built-in {file}"))
        .1
}

fn parse(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "test.toml", Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

/// Every float of every sample, as bits (NaN-safe, exact).
fn bits(tr: &[Sample]) -> Vec<u64> {
    let mut out = Vec::new();
    for s in tr {
        out.push(s.t.to_bits());
        for v in [s.position, s.velocity, s.v_in, s.v_ca, s.v_ref] {
            out.extend(v.to_array().map(|x| u64::from(x.to_bits())));
        }
        out.push(u64::from(s.yaw.to_bits()));
        out.push(u64::from(s.clearance.to_bits()));
        out.push(u64::from(s.points));
        out.push(u64::from(s.points_active));
        out.push(u64::from(s.clamped));
    }
    out
}

/// A noisy, dropping, delayed, yawing quadrotor run: everything that could
/// break reproducibility at once.
const NOISY: &str = include_str!("fixtures/noisy.toml");

#[test]
fn same_file_and_seed_give_identical_output() {
    let s = parse(NOISY);
    let a = simulate(&s, &RunOptions::default());
    let b = simulate(&s, &RunOptions::default());
    assert_eq!(bits(&a.trajectory), bits(&b.trajectory));
    assert_eq!(a.metrics, b.metrics);
    assert_eq!(
        serde_json::to_string(&a.result).unwrap(),
        serde_json::to_string(&b.result).unwrap()
    );
    // Reparsing the text changes nothing either.
    let c = simulate(&parse(NOISY), &RunOptions::default());
    assert_eq!(bits(&a.trajectory), bits(&c.trajectory));
    // Another seed draws other noise: the clouds, hence the run, differ.
    let d = simulate(
        &s,
        &RunOptions {
            seed: Some(8),
            ..Default::default()
        },
    );
    assert_ne!(bits(&a.trajectory), bits(&d.trajectory));
    // The seed option replaces the file's seed: seed 7 given explicitly is the file.
    let e = simulate(
        &s,
        &RunOptions {
            seed: Some(7),
            ..Default::default()
        },
    );
    assert_eq!(bits(&a.trajectory), bits(&e.trajectory));
}

#[test]
fn sensor_rate_is_kept_when_it_does_not_divide_the_dynamics_rate() {
    // 30 Hz sensor on a 250 Hz clock for 8 s: 240 filter steps, at the first
    // tick at or after k / 30 s.
    let run = simulate(&parse(NOISY), &RunOptions::default());
    assert_eq!(run.trajectory.len(), 240);
    assert_eq!(run.metrics.filter_steps, 240);
    assert_eq!(run.metrics.dynamics_steps, 2000);
    for (k, s) in run.trajectory.iter().enumerate() {
        let due = k as f64 / 30.0;
        assert!(
            s.t + 1e-9 >= due && s.t < due + 0.004,
            "k {k}: t {} due {due}",
            s.t
        );
    }
}

/// Free space (`fixtures/free_flight.toml`) for 3 s, with the sensor's rate
/// and delay given (the fixture's `[lockstep]` is its last table).
fn head_on(delay: f64, rate: f64) -> Scenario {
    let base = include_str!("fixtures/free_flight.toml");
    let with = |text: String, from: &str, to: &str| {
        assert!(text.contains(from), "the fixture has no `{from}`");
        text.replace(from, to)
    };
    let text = with(base.to_owned(), "duration_s = 4.0", "duration_s = 3.0");
    let text = with(text, "rate_hz = 10.0", &format!("rate_hz = {rate}"));
    parse(&format!("{text}sensor_delay_s = {delay}\n"))
}

#[test]
fn references_wait_for_the_delay_and_are_held() {
    // Free space: v_ref = v_in = 1 m/s forward from the first scan on.
    let none = simulate(&head_on(0.0, 10.0), &RunOptions::default());
    let late = simulate(&head_on(0.25, 10.0), &RunOptions::default());
    // Without delay the first reference acts at t = 0: moving at the scan at 0.1 s.
    assert!(none.trajectory[1].velocity.x > 0.2);
    // With 0.25 s delay the vehicle is held at rest (v_ref = 0 fail-safe)
    // until 0.25 s: still at rest at the scans of 0.1 and 0.2 s, moving at 0.3 s.
    for s in &late.trajectory[..3] {
        assert_eq!(s.velocity, Vec3::ZERO, "t {}", s.t);
        assert_eq!(s.position, Vec3::new(0.0, 0.0, 1.5));
    }
    assert!(late.trajectory[3].velocity.x > 0.0);
    // Delaying a constant command by 0.25 s shifts the whole response: at the
    // end the delayed run is behind by 0.25 s x 1 m/s.
    let lag = none.metrics.final_position.x - late.metrics.final_position.x;
    assert!((lag - 0.25).abs() < 0.01, "lag {lag}");
}

#[test]
fn zero_order_hold_between_slow_filter_steps() {
    // A 2 Hz filter in front of a wall: the reference changes only at the
    // scans, so the dynamics sees a staircase; the run is still safe here
    // because the wall is far, but the samples show the hold.
    let s = head_on(0.0, 2.0);
    let run = simulate(&s, &RunOptions::default());
    assert_eq!(run.trajectory.len(), 6);
    assert!(run
        .trajectory
        .windows(2)
        .all(|w| (w[1].t - w[0].t - 0.5).abs() < 1e-9));
    // The hold itself: each scan's v_ref, applied on every one of the 100
    // dynamics ticks (5 ms) up to the next scan, takes the vehicle from one
    // sample exactly to the next. A reference that acted for fewer ticks
    // (or fell back to v_ref = 0 between scans) would leave it short.
    let model = s.vehicle.model;
    let dt = s.lockstep.dt_s as f32;
    let ticks = (0.5 / s.lockstep.dt_s).round() as usize;
    assert_eq!(ticks, 100);
    for w in run.trajectory.windows(2) {
        let mut state = VehicleState::at_rest(w[0].position, w[0].yaw);
        state.velocity = w[0].velocity;
        let held = Command {
            v_ref: w[0].v_ref,
            yaw_rate: 0.0,
        };
        for _ in 0..ticks {
            state = model.step(&state, &held, dt);
        }
        assert!(
            (state.position - w[1].position).length() < 1e-4
                && (state.velocity - w[1].velocity).length() < 1e-4,
            "t {}: held {:?} gives {:?} {:?}, the run has {:?} {:?}",
            w[0].t,
            held.v_ref,
            state.position,
            state.velocity,
            w[1].position,
            w[1].velocity
        );
    }
    // ... and it moves: v_ref is 1 m/s forward at every scan in free space,
    // so by the second interval the vehicle is well under way.
    assert!(run.trajectory.iter().all(|x| x.v_ref.x > 0.99));
    assert!(
        run.trajectory[2].velocity.x > 0.9,
        "{:?}",
        run.trajectory[2]
    );
}

#[test]
fn no_filter_flies_into_the_wall_the_filter_stops_short_of() {
    let s = parse(builtin("head_on.toml"));
    let raw = simulate(
        &s,
        &RunOptions {
            no_filter: true,
            ..Default::default()
        },
    );
    assert_eq!(raw.result.aggregate, "none");
    assert!(raw.result.collided && raw.metrics.min_clearance_m <= 0.0);
    assert!(!raw.result.passed);
    // v_ref = v_in at every step, and the filter's diagnostics were still kept.
    assert_eq!(raw.metrics.max_ref_deviation_mps, 0.0);
    assert!(raw.trajectory.iter().any(|x| x.points_active > 0));
    let filtered = simulate(&s, &RunOptions::default());
    assert!(filtered.result.passed && !filtered.result.collided);
}

#[test]
fn aggregate_override_is_used_and_reported() {
    let s = parse(builtin("corner_diagonal.toml"));
    let axial = simulate(&s, &RunOptions::default());
    let extremal = simulate(
        &s,
        &RunOptions {
            aggregate: Some(Aggregate::Extremal),
            ..Default::default()
        },
    );
    assert_eq!(axial.result.aggregate, "axial");
    assert_eq!(extremal.result.aggregate, "extremal");
    // As the specification says: the literal rule flies through the diagonal
    // corner, axial stops.
    assert!(axial.result.passed, "{:?}", axial.result.checks);
    assert!(extremal.result.collided, "{:?}", extremal.result.checks);
    // ... and through the end wall of the 3 m corridor.
    let s = parse(builtin("corridor_end.toml"));
    let extremal = simulate(
        &s,
        &RunOptions {
            aggregate: Some(Aggregate::Extremal),
            ..Default::default()
        },
    );
    assert!(extremal.result.collided, "{:?}", extremal.result.checks);
}

/// The same scenario turned by 90° about world z (walls, start heading)
/// gives the same run turned by 90°: body commands follow the yaw.
#[test]
fn yawed_scenario_is_the_rotated_run() {
    let east = parse(builtin("head_on.toml"));
    let text = builtin("head_on.toml")
        .replace("yaw_deg = 0.0", "yaw_deg = 90.0")
        .replace("center = [16.1, 0.0, 1.5]", "center = [0.0, 16.1, 1.5]")
        .replace(
            "half_extents = [0.1, 20.0, 10.0]",
            "half_extents = [20.0, 0.1, 10.0]",
        )
        .replace(
            "min = [14.0, -0.05, 1.45], max = [15.5, 0.05, 1.55]",
            "min = [-0.05, 14.0, 1.45], max = [0.05, 15.5, 1.55]",
        )
        .replace("direction = [1.0, 0.0, 0.0]", "direction = [0.0, 1.0, 0.0]");
    let north = parse(&text);
    let a = simulate(&east, &RunOptions::default());
    let b = simulate(&north, &RunOptions::default());
    assert!(b.result.passed, "{:?}", b.result.checks);
    let pa = a.metrics.final_position;
    let pb = b.metrics.final_position;
    assert!(
        (pa.x - pb.y).abs() < 1e-3 && (pa.y + pb.x).abs() < 1e-3,
        "{pa} vs {pb}"
    );
    assert!((a.metrics.min_clearance_m - b.metrics.min_clearance_m).abs() < 1e-3);
}

#[test]
fn result_json_has_the_architecture_shape() {
    let run: Run = simulate(
        &parse(builtin("hover_near_wall.toml")),
        &RunOptions::default(),
    );
    let v = serde_json::to_value(&run.result).unwrap();
    let obj = v.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "aggregate",
            "checks",
            "collided",
            "duration_s",
            "expected_failure",
            "file",
            "final_position",
            "final_speed_mps",
            "min_clearance_m",
            "name",
            "passed",
            "status"
        ]
    );
    assert_eq!(obj["status"], "passed");
    assert!(obj["expected_failure"].is_null());
    assert_eq!(obj["file"], "test.toml");
    assert_eq!(obj["final_position"].as_array().unwrap().len(), 3);
    assert!((obj["duration_s"].as_f64().unwrap() - 10.0).abs() < 1e-9);
    for c in obj["checks"].as_array().unwrap() {
        let mut k: Vec<&str> = c.as_object().unwrap().keys().map(String::as_str).collect();
        k.sort_unstable();
        assert_eq!(k, ["detail", "name", "passed"]);
    }
}

/// One sensor written as a one-element `[[sensors]]` list is the same run
/// as the `[sensor]` table, bit for bit (the multi-sensor path adds
/// nothing for one sensor).
#[test]
fn one_sensor_as_a_list_is_the_single_sensor_run() {
    let single = builtin("head_on.toml");
    let listed = single.replace("[sensor]", "[[sensors]]");
    assert_ne!(single, listed);
    let a = simulate(&parse(single), &RunOptions::default());
    let b = simulate(&parse(&listed), &RunOptions::default());
    assert_eq!(bits(&a.trajectory), bits(&b.trajectory));
    assert_eq!(a.metrics, b.metrics);
}

/// Two sensors at different rates: each scans on its own clock, the filter
/// steps on their union at the union of the scan instants, and the run is
/// deterministic.
#[test]
fn two_sensors_scan_on_their_own_clocks_into_one_union() {
    let text =
        builtin("camera_pair_backwards.toml").replacen("rate_hz = 30.0", "rate_hz = 20.0", 1);
    let s = parse(&text);
    assert_eq!(s.sensors.len(), 2);
    let a = simulate(&s, &RunOptions::default());
    let b = simulate(&s, &RunOptions::default());
    assert_eq!(bits(&a.trajectory), bits(&b.trajectory));
    // Scan instants of 20 Hz and 30 Hz over 25 s: k/20 and k/30 s, of which
    // those at multiples of 0.1 s coincide: 500 + 750 - 250 wake-ups.
    assert_eq!(a.metrics.filter_steps, 1000);
    // The front camera (sensor 0) looks at empty space: every point of the
    // union is the rear camera's (sensor 1), and without it there are none.
    assert!(a.trajectory.iter().any(|t| t.points > 0));
    let front_only = simulate(
        &parse(builtin("camera_backwards.toml")),
        &RunOptions::default(),
    );
    // (and the uncovered-space rule keeps it from flying backwards blind)
    assert!(front_only.trajectory.iter().all(|t| t.points == 0));
    assert!(front_only.metrics.final_position.x > -0.05);
    // Flying backwards, the rear camera's points stop it short of the wall.
    assert!(!a.metrics.collided);
    assert!(
        a.metrics.final_position.x > -7.6,
        "{}",
        a.metrics.final_position
    );
}

/// Level flight over ground with no vertical command: every metre the
/// filter climbs counts as uncommanded vertical drift; a commanded climb
/// does not.
#[test]
fn vertical_drift_counts_only_uncommanded_vertical_motion() {
    // Straight up is outside the lidar's ±45 deg: `allow` lets it climb.
    let climb = parse(&format!(
        "{}\n[fail_safe]\nuncovered = \"allow\"\n",
        builtin("head_on.toml").replace("v = [2.0, 0.0, 0.0]", "v = [0.0, 0.0, 0.5]")
    ));
    let run = simulate(&climb, &RunOptions::default());
    assert!(run.metrics.final_position.z > 10.0);
    assert_eq!(run.metrics.vertical_drift_m, 0.0);
    let level = simulate(&parse(builtin("head_on.toml")), &RunOptions::default());
    assert!(
        level.metrics.vertical_drift_m < 1e-3,
        "{}",
        level.metrics.vertical_drift_m
    );
}

/// The uncovered-space rule runs in lockstep as in the filter service: a
/// forward camera alone, the pilot flying backwards at a wall no sensor
/// sees. `block` (the default) does not move into the unseen space; `allow`
/// (today's behaviour before coverage existed) hits the wall.
#[test]
fn flying_backwards_blind_is_blocked_and_allow_hits_the_wall() {
    let text = builtin("camera_backwards.toml");
    let blocked = simulate(&parse(text), &RunOptions::default());
    assert!(!blocked.metrics.collided);
    assert!(
        blocked.metrics.final_position.x > -0.05,
        "{}",
        blocked.metrics.final_position
    );
    let allow = parse(&format!("{text}\n[fail_safe]\nuncovered = \"allow\"\n"));
    let run = simulate(&allow, &RunOptions::default());
    assert!(run.metrics.collided, "allow flies blind into the wall");
    let slow = parse(&format!("{text}\n[fail_safe]\nuncovered = \"slow:0.2\"\n"));
    let run = simulate(&slow, &RunOptions::default());
    let fastest_backwards = run
        .trajectory
        .iter()
        .map(|t| -t.v_ref.x)
        .fold(f32::NEG_INFINITY, f32::max);
    assert!(
        (0.19..=0.2001).contains(&fastest_backwards),
        "slow:0.2 caps the reference into unseen space: {fastest_backwards}"
    );
}

/// Self returns (the leg tips every scan) with the body box declared fly
/// the run without self returns, bit for bit: the box removes them before
/// any other rule. Without the box the legs are obstacles inside the
/// vehicle sphere.
#[test]
fn a_declared_body_box_removes_self_returns_bit_for_bit() {
    let clean = builtin("head_on.toml");
    let legs = clean.replacen(
        "[sensor]",
        "[sensor]\nself_returns_m = [[0.2, 0.2, -0.25], [0.2, -0.2, -0.25], [-0.2, 0.2, -0.25], [-0.2, -0.2, -0.25]]",
        1,
    );
    let boxed = format!("{legs}\n[fail_safe]\nbody_box = [-0.3, -0.3, -0.35, 0.3, 0.3, 0.1]\n");
    let a = simulate(&parse(clean), &RunOptions::default());
    let b = simulate(&parse(&boxed), &RunOptions::default());
    assert_eq!(bits(&a.trajectory), bits(&b.trajectory));
    assert_eq!(a.metrics, b.metrics);
    let unboxed = simulate(&parse(&legs), &RunOptions::default());
    assert_ne!(bits(&a.trajectory), bits(&unboxed.trajectory));
}

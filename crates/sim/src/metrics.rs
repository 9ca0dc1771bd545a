//! What a lockstep run measured, and the `[expect]` checks on it.
//!
//! Ground truth (clearance, collision, displacement, speed) is taken at every
//! dynamics step; filter quantities (command tracking, reference deviation)
//! at every filter step. [`ScenarioResult`] is the JSON shape of
//! `sepf scenario run --json` (docs/architecture.md, "JSON and CSV shapes").

use glam::Vec3;
use serde::Serialize;

use crate::scenario::{Expectations, WindowRange};

/// Commands shorter than this (m/s) do not count as a command for tracking
/// (the filter's own `EPS_SPEED`, docs/specification.md "The two SEPFs of a
/// step").
pub const COMMAND_EPS: f32 = 1.0e-3;

/// One trajectory sample, taken at every filter step (the sensor rate), just
/// before the dynamics step of that instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sample {
    /// Simulated time, s.
    pub t: f64,
    /// Vehicle position, world ENU, m.
    pub position: Vec3,
    /// Vehicle velocity, world ENU, m/s.
    pub velocity: Vec3,
    /// Vehicle yaw, rad.
    pub yaw: f32,
    /// Operator command, heading frame FLU, m/s.
    pub v_in: Vec3,
    /// The filter's avoidance vector, heading frame FLU, m/s (zero with no
    /// filter).
    pub v_ca: Vec3,
    /// The reference sent to the dynamics, heading frame FLU, m/s.
    pub v_ref: Vec3,
    /// Ground-truth gap between the vehicle sphere (`r_u`) and the nearest
    /// obstacle, m (≤ 0: collision; +∞ in an empty world).
    pub clearance: f32,
    /// Points in the cloud of this step.
    pub points: u32,
    /// Points inside the outer surface of at least one SEPF.
    pub points_active: u32,
    /// The inner front length was clamped (vehicle too fast for the range).
    pub clamped: bool,
}

/// Everything measured over one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// Smallest ground-truth clearance over all dynamics steps, m.
    pub min_clearance_m: f32,
    /// When it occurred, s.
    pub min_clearance_t_s: f64,
    /// Clearance ≤ 0 at some dynamics step.
    pub collided: bool,
    /// First time the clearance was ≤ 0, s.
    pub first_collision_t_s: Option<f64>,
    /// Position at the end, world ENU, m.
    pub final_position: Vec3,
    /// Velocity at the end, world ENU, m/s.
    pub final_velocity: Vec3,
    /// Speed at the end, m/s.
    pub final_speed_mps: f32,
    /// Highest speed over the run, m/s.
    pub max_speed_mps: f32,
    /// Largest distance from the start over the run, m.
    pub max_displacement_m: f32,
    /// Mean of `v·v_in / |v_in|²` over filter steps with a command and no
    /// point inside any outer SEPF (`None` if there were none).
    pub tracking_free: Option<f32>,
    /// The same mean over every filter step with a command.
    pub tracking_all: Option<f32>,
    /// Largest `|v_ref - v_in|` over the filter steps, m/s (`v_in` clamped
    /// to `v_max` first, as the filter does).
    pub max_ref_deviation_mps: f32,
    /// Filter steps run.
    pub filter_steps: u64,
    /// Filter steps whose inner front length was clamped.
    pub clamped_steps: u64,
    /// Dynamics steps run.
    pub dynamics_steps: u64,
    /// Uncommanded vertical drift: the vertical distance flown (sum of
    /// `|Δz|` over the dynamics steps) while the operator's command had no
    /// vertical component (`|v_in.z|` ≤ [`COMMAND_EPS`]), m. Level flight
    /// over ground that makes the filter climb shows here.
    pub vertical_drift_m: f32,
}

/// Accumulates [`Metrics`] during a run.
#[derive(Debug, Clone)]
pub struct Recorder {
    start: Vec3,
    v_max: f32,
    m: Metrics,
    free: (f64, u64),
    all: (f64, u64),
}

impl Recorder {
    /// Starts recording from `start` (world ENU, m) with ground-truth
    /// clearance `clearance0` (m) there. `v_max` (m/s) is the filter's clamp,
    /// applied to `v_in` before comparing it with `v_ref`.
    pub fn new(start: Vec3, clearance0: f32, v_max: f32) -> Recorder {
        Recorder {
            start,
            v_max,
            m: Metrics {
                min_clearance_m: clearance0,
                min_clearance_t_s: 0.0,
                collided: clearance0 <= 0.0,
                first_collision_t_s: (clearance0 <= 0.0).then_some(0.0),
                final_position: start,
                final_velocity: Vec3::ZERO,
                final_speed_mps: 0.0,
                max_speed_mps: 0.0,
                max_displacement_m: 0.0,
                tracking_free: None,
                tracking_all: None,
                max_ref_deviation_mps: 0.0,
                filter_steps: 0,
                clamped_steps: 0,
                dynamics_steps: 0,
                vertical_drift_m: 0.0,
            },
            free: (0.0, 0),
            all: (0.0, 0),
        }
    }

    /// After a dynamics step: the state at time `t` (s) and its ground-truth
    /// clearance (m). A NaN clearance counts as a collision (never as safe).
    pub fn dynamics_step(&mut self, t: f64, position: Vec3, velocity: Vec3, clearance: f32) {
        let m = &mut self.m;
        m.dynamics_steps += 1;
        if clearance < m.min_clearance_m || clearance.is_nan() {
            m.min_clearance_m = clearance;
            m.min_clearance_t_s = t;
        }
        // NaN is a collision: only a clearance known to be > 0 is safe.
        let safe = clearance > 0.0;
        if !safe && !m.collided {
            m.collided = true;
            m.first_collision_t_s = Some(t);
        }
        let speed = velocity.length();
        m.max_speed_mps = m.max_speed_mps.max(speed);
        m.max_displacement_m = m.max_displacement_m.max(position.distance(self.start));
        m.final_position = position;
        m.final_velocity = velocity;
        m.final_speed_mps = speed;
    }

    /// After a dynamics step: the vertical displacement `dz` (m) of that
    /// step, and whether the command in force asked for vertical motion.
    pub fn vertical_step(&mut self, commanded_vertical: bool, dz: f32) {
        if !commanded_vertical {
            self.m.vertical_drift_m += dz.abs();
        }
    }

    /// At a filter step: `v` is the vehicle velocity the filter was given
    /// (heading frame, m/s).
    pub fn filter_step(&mut self, s: &Sample, v: Vec3) {
        let m = &mut self.m;
        m.filter_steps += 1;
        m.clamped_steps += u64::from(s.clamped);
        let v_in = sepf::clamp_norm(s.v_in, self.v_max);
        m.max_ref_deviation_mps = m.max_ref_deviation_mps.max((s.v_ref - v_in).length());
        let n2 = s.v_in.length_squared();
        if n2.sqrt() > COMMAND_EPS {
            let f = f64::from(v.dot(s.v_in) / n2);
            self.all.0 += f;
            self.all.1 += 1;
            if s.points_active == 0 {
                self.free.0 += f;
                self.free.1 += 1;
            }
        }
    }

    /// The metrics so far.
    pub fn finish(&self) -> Metrics {
        let mean = |(sum, n): (f64, u64)| (n > 0).then(|| (sum / n as f64) as f32);
        Metrics {
            tracking_free: mean(self.free),
            tracking_all: mean(self.all),
            ..self.m.clone()
        }
    }
}

/// One expectation and its outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// The `[expect]` key (windows: `speed_window[0]`, ...).
    pub name: String,
    /// Whether it held.
    pub passed: bool,
    /// What was measured against what was required.
    pub detail: String,
}

/// The outcome of one scenario run: the `--json` shape of docs/architecture.md.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScenarioResult {
    /// Scenario `name`.
    pub name: String,
    /// The file it came from.
    pub file: String,
    /// Aggregation rule used (`none` when the filter was bypassed).
    pub aggregate: String,
    /// Every check passed.
    pub passed: bool,
    /// The scenario's `[expected_failure] reason`, if it is marked.
    pub expected_failure: Option<String>,
    /// What the suite makes of the checks and the mark.
    pub status: Status,
    /// Ground-truth collision at some dynamics step.
    pub collided: bool,
    /// Smallest ground-truth clearance, m.
    pub min_clearance_m: f32,
    /// Final position, world ENU, m.
    pub final_position: [f32; 3],
    /// Final speed, m/s.
    pub final_speed_mps: f32,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// The checks, in a fixed order.
    pub checks: Vec<Check>,
}

/// A scenario's verdict in the suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Every check held (and the scenario is not marked).
    Passed,
    /// A check failed (unmarked scenario, or a check outside the mark's list).
    Failed,
    /// Marked `[expected_failure]` and failed exactly as described: some of
    /// the listed checks failed, no other did. Does not fail the suite.
    ExpectedFailure,
    /// Marked `[expected_failure]` but every check held: the mark is out of
    /// date (the fix landed). Fails the suite until the mark is removed.
    UnexpectedPass,
}

impl Status {
    /// The verdict for `checks` of a scenario with mark `expected`.
    pub fn of(checks: &[Check], expected: Option<&crate::scenario::ExpectedFailure>) -> Status {
        let failed: Vec<&str> = checks
            .iter()
            .filter(|c| !c.passed)
            .map(|c| c.name.as_str())
            .collect();
        match (expected, failed.is_empty()) {
            (None, true) => Status::Passed,
            (None, false) => Status::Failed,
            (Some(_), true) => Status::UnexpectedPass,
            (Some(x), false) => {
                if failed.iter().all(|f| x.checks.iter().any(|c| c == f)) {
                    Status::ExpectedFailure
                } else {
                    Status::Failed
                }
            }
        }
    }

    /// Whether the suite counts this as fine.
    pub fn is_ok(self) -> bool {
        matches!(self, Status::Passed | Status::ExpectedFailure)
    }

    /// Short label for tables.
    pub fn label(self) -> &'static str {
        match self {
            Status::Passed => "ok",
            Status::Failed => "FAIL",
            Status::ExpectedFailure => "xfail",
            Status::UnexpectedPass => "XPASS",
        }
    }
}

fn window<'a>(tr: &'a [Sample], w: &WindowRange) -> impl Iterator<Item = &'a Sample> + 'a {
    let (a, b) = (w.from_s, w.to_s);
    tr.iter().filter(move |s| s.t >= a && s.t <= b)
}

fn window_check(name: String, what: &str, unit: &str, w: &WindowRange, values: Vec<f32>) -> Check {
    if values.is_empty() {
        return Check {
            name,
            passed: false,
            detail: format!("no samples in [{}, {}] s", w.from_s, w.to_s),
        };
    }
    let lo = values.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let nan = values.iter().any(|v| v.is_nan());
    Check {
        name,
        passed: !nan && lo >= w.min && hi <= w.max,
        detail: format!(
            "{what} in [{lo:.3}, {hi:.3}] {unit} over [{}, {}] s, required within [{}, {}] {unit}",
            w.from_s, w.to_s, w.min, w.max
        ),
    }
}

/// Evaluates every expectation of `x` on the metrics and trajectory of a run
/// that started at `start` (world ENU, m).
pub fn evaluate(x: &Expectations, m: &Metrics, trajectory: &[Sample], start: Vec3) -> Vec<Check> {
    let mut out = Vec::new();
    safety_checks(x, m, &mut out);
    end_state_checks(x, m, start, &mut out);
    motion_checks(x, m, &mut out);
    window_checks(x, trajectory, &mut out);
    out
}

/// One check's verdict.
fn check(name: &str, passed: bool, detail: String) -> Check {
    Check {
        name: name.to_string(),
        passed,
        detail,
    }
}

/// No collision, and the least clearance.
fn safety_checks(x: &Expectations, m: &Metrics, out: &mut Vec<Check>) {
    let mut push = |name: &str, passed: bool, detail: String| out.push(check(name, passed, detail));
    if x.no_collision {
        let detail = match m.first_collision_t_s {
            Some(t) => format!(
                "collided at t = {t:.3} s (min clearance {:.3} m)",
                m.min_clearance_m
            ),
            None => format!(
                "no contact; min clearance {:.3} m at t = {:.3} s",
                m.min_clearance_m, m.min_clearance_t_s
            ),
        };
        push("no_collision", !m.collided, detail);
    }
    if let Some(req) = x.min_clearance_m {
        push(
            "min_clearance_m",
            m.min_clearance_m >= req,
            format!(
                "min clearance {:.3} m at t = {:.3} s, required >= {req} m",
                m.min_clearance_m, m.min_clearance_t_s
            ),
        );
    }
}

/// Where and how fast the run ended, and how far it went from `start`.
fn end_state_checks(x: &Expectations, m: &Metrics, start: Vec3, out: &mut Vec<Check>) {
    let mut push = |name: &str, passed: bool, detail: String| out.push(check(name, passed, detail));
    if let Some(req) = x.final_speed_below_mps {
        push(
            "final_speed_below_mps",
            m.final_speed_mps < req,
            format!(
                "final speed {:.4} m/s, required < {req} m/s",
                m.final_speed_mps
            ),
        );
    }
    if let Some(b) = &x.final_position_within {
        let p = m.final_position;
        let inside = (0..3).all(|k| p[k] >= b.min[k] && p[k] <= b.max[k]);
        push(
            "final_position_within",
            inside,
            format!(
                "final position [{:.2}, {:.2}, {:.2}] m, required within {:?}..{:?}",
                p.x, p.y, p.z, b.min, b.max
            ),
        );
    }
    if let Some(pa) = &x.progress_along {
        let d = Vec3::from_array(pa.direction).normalize();
        let progress = (m.final_position - start).dot(d);
        push(
            "progress_along",
            progress >= pa.at_least_m,
            format!(
                "travelled {progress:.2} m along {:?}, required >= {} m",
                pa.direction, pa.at_least_m
            ),
        );
    }
    if let Some(req) = x.max_displacement_m {
        push(
            "max_displacement_m",
            m.max_displacement_m <= req,
            format!(
                "moved at most {:.4} m from the start, allowed {req} m",
                m.max_displacement_m
            ),
        );
    }
}

/// Top speed, tracking in free space, deviation of the reference.
fn motion_checks(x: &Expectations, m: &Metrics, out: &mut Vec<Check>) {
    let mut push = |name: &str, passed: bool, detail: String| out.push(check(name, passed, detail));
    if let Some(req) = x.max_speed_mps {
        push(
            "max_speed_mps",
            m.max_speed_mps <= req,
            format!("max speed {:.3} m/s, allowed {req} m/s", m.max_speed_mps),
        );
    }
    if let Some(req) = x.min_tracking_free {
        let (passed, detail) = match m.tracking_free {
            Some(f) => (
                f >= req,
                format!("tracking with no obstacle in range {f:.3}, required >= {req}"),
            ),
            None => (
                false,
                "no filter step with a command and no obstacle in range".to_string(),
            ),
        };
        push("min_tracking_free", passed, detail);
    }
    if let Some(req) = x.max_vertical_drift_m {
        push(
            "max_vertical_drift_m",
            m.vertical_drift_m <= req,
            format!(
                "uncommanded vertical drift {:.3} m, allowed {req} m",
                m.vertical_drift_m
            ),
        );
    }
    if let Some(req) = x.max_ref_deviation_mps {
        push(
            "max_ref_deviation_mps",
            m.max_ref_deviation_mps <= req,
            format!(
                "max |v_ref - v_in| {:.2e} m/s, allowed {req:.2e} m/s",
                m.max_ref_deviation_mps
            ),
        );
    }
}

/// Speed and clearance over the expectation's time windows.
fn window_checks(x: &Expectations, trajectory: &[Sample], out: &mut Vec<Check>) {
    for (i, w) in x.speed_window.iter().enumerate() {
        let v: Vec<f32> = window(trajectory, w).map(|s| s.velocity.length()).collect();
        out.push(window_check(
            format!("speed_window[{i}]"),
            "speed",
            "m/s",
            w,
            v,
        ));
    }
    for (i, w) in x.clearance_window.iter().enumerate() {
        let v: Vec<f32> = window(trajectory, w).map(|s| s.clearance).collect();
        out.push(window_check(
            format!("clearance_window[{i}]"),
            "clearance",
            "m",
            w,
            v,
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, v: Vec3, v_in: Vec3, active: u32) -> Sample {
        Sample {
            t,
            position: Vec3::ZERO,
            velocity: v,
            yaw: 0.0,
            v_in,
            v_ca: Vec3::ZERO,
            v_ref: v_in,
            clearance: 1.0,
            points: 10,
            points_active: active,
            clamped: false,
        }
    }

    #[test]
    fn tracking_means_split_free_and_all() {
        let mut r = Recorder::new(Vec3::ZERO, 5.0, 2.0);
        let cmd = Vec3::new(2.0, 0.0, 0.0);
        // Free: v = 2 (1.0) and v = 1 (0.5); active: v = 0 (0.0); no command: ignored.
        for (v, active, c) in [
            (2.0, 0, cmd),
            (1.0, 0, cmd),
            (0.0, 3, cmd),
            (0.0, 0, Vec3::ZERO),
        ] {
            let s = sample(0.0, Vec3::new(v, 0.0, 0.0), c, active);
            r.filter_step(&s, s.velocity);
        }
        let m = r.finish();
        assert!((m.tracking_free.unwrap() - 0.75).abs() < 1e-6);
        assert!((m.tracking_all.unwrap() - 0.5).abs() < 1e-6);
        assert_eq!(m.filter_steps, 4);
    }

    #[test]
    fn status_follows_the_checks_and_the_mark() {
        let c = |name: &str, passed| Check {
            name: name.into(),
            passed,
            detail: String::new(),
        };
        let mark = crate::scenario::ExpectedFailure {
            reason: "climbs".into(),
            checks: vec!["max_vertical_drift_m".into(), "speed_window[0]".into()],
        };
        let ok = [c("no_collision", true), c("max_vertical_drift_m", true)];
        let drift = [c("no_collision", true), c("max_vertical_drift_m", false)];
        let crash = [c("no_collision", false), c("max_vertical_drift_m", false)];
        assert_eq!(Status::of(&ok, None), Status::Passed);
        assert_eq!(Status::of(&drift, None), Status::Failed);
        assert_eq!(Status::of(&drift, Some(&mark)), Status::ExpectedFailure);
        assert_eq!(Status::of(&ok, Some(&mark)), Status::UnexpectedPass);
        // A failure the mark does not name is a real one.
        assert_eq!(Status::of(&crash, Some(&mark)), Status::Failed);
        assert!(Status::ExpectedFailure.is_ok() && !Status::UnexpectedPass.is_ok());
    }

    #[test]
    fn uncommanded_vertical_motion_is_summed() {
        let mut r = Recorder::new(Vec3::ZERO, 5.0, 2.0);
        r.vertical_step(false, 0.01);
        r.vertical_step(false, -0.02);
        r.vertical_step(true, 0.5);
        assert!((r.finish().vertical_drift_m - 0.03).abs() < 1e-6);
    }

    #[test]
    fn nan_clearance_is_a_collision() {
        let mut r = Recorder::new(Vec3::ZERO, 5.0, 2.0);
        r.dynamics_step(0.1, Vec3::X, Vec3::ZERO, 1.0);
        assert!(!r.finish().collided);
        r.dynamics_step(0.2, Vec3::X, Vec3::ZERO, f32::NAN);
        let m = r.finish();
        assert!(m.collided);
        assert_eq!(m.first_collision_t_s, Some(0.2));
    }

    #[test]
    fn windows_with_no_samples_fail() {
        let x = Expectations {
            speed_window: vec![WindowRange {
                from_s: 5.0,
                to_s: 6.0,
                min: 0.0,
                max: 1.0,
            }],
            ..Default::default()
        };
        let m = Recorder::new(Vec3::ZERO, 1.0, 2.0).finish();
        let checks = evaluate(
            &x,
            &m,
            &[sample(0.0, Vec3::ZERO, Vec3::ZERO, 0)],
            Vec3::ZERO,
        );
        let w = checks.iter().find(|c| c.name == "speed_window[0]").unwrap();
        assert!(!w.passed, "{w:?}");
    }
}

//! Fuzz properties. Each function takes the fuzzer's bytes and panics when
//! a property breaks; anything else (a refused file, refused parameters) is
//! a normal outcome.
//!
//! - [`stack_file`]: `sepf_stack::parse_stack` never panics; a refusal names
//!   the file, a field and a rule (all non-empty); an accepted stack has at
//!   least one process, unique ids, and a start order in which every
//!   dependency comes first.
//! - [`scenario`]: `sepf_sim::Scenario::from_toml_str` never panics; a
//!   refusal names the file and a rule.
//! - [`filter_step`]: `sepf::Filter` on an arbitrary cloud, velocity,
//!   command and parameter set: construction never panics; with valid
//!   parameters every `EvalPath` returns finite `v_ca`, `v_ref`, `v_in`,
//!   `|v_ref|, |v_in| <= v_max`, and the fast paths agree with the scalar
//!   reference (the tolerance of `crates/sepf/tests/agreement.rs`); and
//!   for `axial`, a cloud no SEPF's path passes within `r_u + d_s +
//!   PASS_RAMP_M` (ground in level flight, a wall beside) gives `v_ca = 0`
//!   exactly on every path (the pass amendment, docs/specification.md).

use std::path::Path;

use sepf::geometry::{pass_distance2, PassGate};
use sepf::{Aggregate, EvalPath, Filter, Params, StepOutput, StepSetup, Vec3};

/// Where relative paths in fuzzed files resolve: a directory that does not
/// exist, so no fuzzed mesh path reads a real file.
const NOWHERE: &str = "/nonexistent/sepf-fuzz";

/// The stack-file parser.
pub fn stack_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match sepf_stack::parse_stack(text, "fuzz.toml", Path::new(NOWHERE)) {
        Err(e) => {
            assert_eq!(e.file, "fuzz.toml", "{e}");
            assert!(!e.field.trim().is_empty(), "no field named: {e:?}");
            assert!(!e.rule.trim().is_empty(), "no rule named: {e:?}");
        }
        Ok(stack) => {
            assert!(!stack.processes.is_empty());
            sepf_msgs_domain_ok(&stack.domain);
            let mut seen = std::collections::HashSet::new();
            for p in &stack.processes {
                for a in &p.after {
                    assert!(seen.contains(a.as_str()), "`{}` before `{a}`", p.id);
                }
                assert!(seen.insert(p.id.as_str()), "duplicate id {}", p.id);
                assert!(!p.bin.trim().is_empty());
                assert!(p.restart.backoff_ms[0] > 0);
                assert!(p.restart.backoff_ms[0] <= p.restart.backoff_ms[1]);
                assert!(p.health.heartbeat_timeout_ms > 0);
            }
        }
    }
}

fn sepf_msgs_domain_ok(domain: &str) {
    assert!(!domain.is_empty() && domain.len() <= 64, "{domain:?}");
    assert!(
        domain
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-'),
        "{domain:?}"
    );
}

/// The scenario parser.
pub fn scenario(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match sepf_sim::Scenario::from_toml_str(text, "fuzz.toml", Path::new(NOWHERE)) {
        Err(e) => {
            assert_eq!(e.file, "fuzz.toml", "{e:?}");
            assert!(!e.rule.trim().is_empty(), "no rule named: {e:?}");
        }
        Ok(s) => {
            assert!(
                s.duration_s.is_finite() && s.duration_s > 0.0,
                "{}",
                s.duration_s
            );
        }
    }
}

/// Reads the fuzzer's bytes as values; zeros once they run out.
struct Bytes<'a> {
    data: &'a [u8],
}

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        match self.data.split_first() {
            Some((b, rest)) => {
                self.data = rest;
                *b
            }
            None => 0,
        }
    }
    fn raw_f32(&mut self) -> f32 {
        f32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }
    /// A value in `[-scale, scale]` from two bytes.
    fn scaled(&mut self, scale: f32) -> f32 {
        let v = i16::from_le_bytes([self.u8(), self.u8()]);
        v as f32 / i16::MAX as f32 * scale
    }
    fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// Parameter `default` scaled by a factor in `[0.25, 4.2]` (one byte), or a
/// raw f32 (four bytes) in raw mode.
fn param(b: &mut Bytes, raw: bool, default: f32) -> f32 {
    if raw {
        b.raw_f32()
    } else {
        default * (0.25 + b.u8() as f32 / 64.0)
    }
}

/// Decodes parameters, velocity, command and cloud from `data`.
/// Byte 0: bit 0 raw mode (every value a raw f32, NaN and inf included),
/// bits 1..=2 the aggregation rule, bit 3 an explicit `b_i`, bit 4 an
/// explicit `c_i`, bit 5 surface mode (scaled mode only: after `v` and
/// `v_in`, a height and a slope, then the points lie on the plane
/// `z = height + slope x`, ground or ceiling, many of them near the pass
/// ramp). Scaled mode keeps values in physical ranges so that most inputs
/// pass validation and exercise the kernels.
pub fn decode_step(data: &[u8]) -> (Params, Vec3, Vec3, Vec<Vec3>) {
    let mut b = Bytes { data };
    let flags = b.u8();
    let raw = flags & 1 != 0;
    let d = Params::default();
    let aggregate = Aggregate::ALL[((flags >> 1) & 3) as usize];
    let mut p = Params {
        r_u: param(&mut b, raw, d.r_u),
        d_s: param(&mut b, raw, d.d_s),
        a_max: param(&mut b, raw, d.a_max),
        r_s: param(&mut b, raw, d.r_s),
        n: if raw {
            b.raw_f32()
        } else {
            2.0 + b.u8() as f32 / 16.0
        },
        b_o: param(&mut b, raw, d.b_o),
        c_o: param(&mut b, raw, d.c_o),
        b_i: None,
        c_i: None,
        v_max: param(&mut b, raw, d.v_max),
        margin: param(&mut b, raw, d.margin),
        t_delay: if raw {
            b.raw_f32()
        } else {
            b.u8() as f32 / 255.0
        },
        aggregate,
    };
    if flags & 8 != 0 {
        p.b_i = Some(param(&mut b, raw, 1.0));
    }
    if flags & 16 != 0 {
        p.c_i = Some(param(&mut b, raw, 1.0));
    }
    let vec = |b: &mut Bytes, scale: f32| {
        if raw {
            Vec3::new(b.raw_f32(), b.raw_f32(), b.raw_f32())
        } else {
            Vec3::new(b.scaled(scale), b.scaled(scale), b.scaled(scale))
        }
    };
    let v = vec(&mut b, 4.0);
    let v_in = vec(&mut b, 4.0);
    let mut points = Vec::new();
    if flags & 32 != 0 && !raw {
        let height = b.scaled(2.0);
        let slope = b.scaled(0.5);
        while !b.is_empty() && points.len() < 4096 {
            let (x, y) = (b.scaled(16.0), b.scaled(16.0));
            points.push(Vec3::new(x, y, height + slope * x));
        }
    } else {
        while !b.is_empty() && points.len() < 4096 {
            points.push(vec(&mut b, 16.0));
        }
    }
    (p, v, v_in, points)
}

/// The filter step on every evaluation path, every valid parameter set.
///
/// Findings F1-F3 of docs/reliability.md (subnormal sizes, an overflowing
/// |v|, n = 17.9) were once skipped here; `crates/sepf` now refuses them
/// (`Params::validate`, invalid input), so nothing is skipped.
pub fn filter_step(data: &[u8]) {
    let (params, v, v_in, points) = decode_step(data);
    let Ok(filter) = Filter::new(params) else {
        return;
    };
    // Small clouds too must take the parallel merge path once in a while.
    let filter = filter.with_parallel_min_points(64);
    let reference = filter.step_with(EvalPath::Reference, &points, v, v_in);
    for path in [
        EvalPath::Reference,
        EvalPath::Scalar,
        EvalPath::Batched,
        EvalPath::Parallel,
        EvalPath::Auto,
    ] {
        let out = filter.step_with(path, &points, v, v_in);
        check_output(&params, &out, &points);
        check_parallel_surface(&params, &out, &points, v, v_in);
        if path != EvalPath::Reference {
            let v_used = if v.is_finite() && v_in.is_finite() {
                v
            } else {
                Vec3::ZERO
            };
            assert_agree(&params, &reference, &out, v_used, params.aggregate);
        }
    }
}

fn check_output(p: &Params, out: &StepOutput, points: &[Vec3]) {
    let path = out.diagnostics.path;
    assert!(out.v_ca.is_finite(), "{path:?}: v_ca {:?}", out.v_ca);
    assert!(out.v_ref.is_finite(), "{path:?}: v_ref {:?}", out.v_ref);
    assert!(out.v_in.is_finite(), "{path:?}: v_in {:?}", out.v_in);
    let lim = p.v_max * (1.0 + 1e-5);
    assert!(
        out.v_ref.length() <= lim,
        "{path:?}: |v_ref| {:?}",
        out.v_ref
    );
    assert!(out.v_in.length() <= lim, "{path:?}: |v_in| {:?}", out.v_in);
    let d = &out.diagnostics;
    assert_eq!(
        d.points_used + d.points_skipped,
        points.len() as u64,
        "{path:?}: every point used or skipped: {d:?}"
    );
}

/// The pass amendment: with `axial`, when every used point is passed by
/// every SEPF's path at `r_u + d_s + PASS_RAMP_M` or farther (a relative
/// 1e-4 beyond, clear of rounding), `v_ca` is exactly 0 on every path.
fn check_parallel_surface(p: &Params, out: &StepOutput, points: &[Vec3], v: Vec3, v_in: Vec3) {
    if p.aggregate != Aggregate::Axial {
        return;
    }
    let setup = StepSetup::new(p, v, v_in);
    let gate = PassGate::new(p.r_u, p.d_s);
    let clear = points
        .iter()
        .filter(|q| q.is_finite() && q.length() >= sepf::ORIGIN_LIMIT_M)
        .filter(|q| q.length() <= sepf::FAR_LIMIT_M)
        .all(|q| {
            setup.sepfs().all(|s| {
                let pass2 = pass_distance2(s.frame.to_local(*q), q.length_squared());
                pass2 >= gate.far2 * (1.0 + 1e-4)
            })
        });
    if clear {
        let path = out.diagnostics.path;
        assert_eq!(
            out.v_ca,
            Vec3::ZERO,
            "{path:?}: no point near any path, yet v_ca {:?}",
            out.v_ca
        );
    }
}

/// How ill-conditioned the linear ramp is: the largest ratio of an outer
/// half-length to its gap to the inner one, over the SEPFs the step has.
/// The ramp `(R_o - r) / (R_o - R_i)` divides by that gap, so an error of a
/// few ulps in either radius (f32 `powf` in the reference, `log2`/`exp2` in
/// the fast paths) becomes `kappa` times as large (finding F9: r_s 18.4 m
/// with a 0.0625 m margin at full braking distance, kappa = 295).
fn ramp_condition(p: &Params, out: &StepOutput) -> f32 {
    let d = &out.diagnostics;
    let inner_front = |a_fo: f32| (p.r_u + p.d_s + d.d_min).min(a_fo - p.margin);
    // Outer front lengths: the command SEPF's, and the motion SEPF's (b_o
    // when no command is given).
    let motion_front = if d.command_active { p.r_s } else { p.b_o };
    let fronts = [
        d.command_active.then_some(p.r_s),
        d.motion_active.then_some(motion_front),
    ];
    let front = fronts
        .into_iter()
        .flatten()
        .map(|a_fo| a_fo / (a_fo - inner_front(a_fo)))
        .fold(1.0f32, f32::max);
    let width = p.b_o / (p.b_o - p.inner_width());
    let height = p.c_o / (p.c_o - p.inner_height());
    front.max(width).max(height)
}

/// The relative tolerance of `crates/sepf/tests/agreement.rs` (1e-5), or
/// 4 kappa f32 ulps where the ramp is ill-conditioned ([`ramp_condition`]).
fn assert_agree(
    params: &Params,
    reference: &StepOutput,
    other: &StepOutput,
    v: Vec3,
    rule: Aggregate,
) {
    let m = reference.v_in.length().max(v.length()).max(1e-3);
    let scale = match rule {
        Aggregate::Sum => m * (2 * reference.diagnostics.points_active).max(1) as f32,
        _ => m,
    };
    let kappa = ramp_condition(params, reference);
    let tol = (1e-5f32).max(4.0 * kappa * f32::EPSILON) * scale;
    let path = other.diagnostics.path;
    let d = (reference.v_ca - other.v_ca).abs().max_element();
    assert!(
        d <= tol,
        "{path:?} v_ca {:?} vs reference {:?} (diff {d}, tol {tol}, kappa {kappa})",
        other.v_ca,
        reference.v_ca
    );
    let dr = (reference.v_ref - other.v_ref).abs().max_element();
    assert!(
        dr <= tol,
        "{path:?} v_ref {:?} vs reference {:?} (diff {dr}, tol {tol})",
        other.v_ref,
        reference.v_ref
    );
    let (a, b) = (&reference.diagnostics, &other.diagnostics);
    assert_eq!(
        a.point_accounting(),
        b.point_accounting(),
        "{path:?}: point accounting"
    );
}

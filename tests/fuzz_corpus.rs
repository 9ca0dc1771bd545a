//! The fuzz corpus, replayed through the very checks the cargo-fuzz targets
//! run: a stable-toolchain smoke of the fuzz properties in the normal test
//! suite (no nightly, no libFuzzer). The corpus is committed as one archive,
//! `fuzz/corpus.tar.gz` (`fuzz/run.sh` unpacks it to fuzz, minimises and
//! packs it again); this test unpacks it into a temporary directory with
//! the system `tar`. The minimised regressions of past findings stay plain
//! files (`fuzz/regressions/`), each with its own test below.

// The checks are the fuzz crate's own source (that crate is outside the
// workspace: it needs libFuzzer), compiled here too.
#[path = "../fuzz/src/checks.rs"]
mod checks;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use sepf_system_tests::repo_root;

fn archive() -> PathBuf {
    repo_root().join("fuzz/corpus.tar.gz")
}

/// `tar ARGS` on the corpus archive; its stdout.
fn tar(args: &[&str], dir: Option<&Path>) -> String {
    let mut cmd = std::process::Command::new("tar");
    cmd.args(args).arg(archive());
    if let Some(dir) = dir {
        cmd.arg("-C").arg(dir);
    }
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("run tar on {}: {e}", archive().display()));
    assert!(
        out.status.success(),
        "tar {args:?} {}: {}",
        archive().display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("tar lists UTF-8 names")
}

/// The corpus archive unpacked once per test process: `<dir>/corpus/<target>/`.
fn corpus() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        tar(&["-xzf"], Some(dir.path()));
        dir
    })
    .path()
}

/// Every file of the target's corpus through `check`; at least one, and as
/// many as the archive lists (a replay that read fewer would pass vacuously).
fn replay(target: &str, check: fn(&[u8])) {
    let dir: PathBuf = corpus().join("corpus").join(target);
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        let result = std::panic::catch_unwind(|| check(&data));
        assert!(
            result.is_ok(),
            "{target}: {} fails its check",
            path.display()
        );
        n += 1;
    }
    let prefix = format!("corpus/{target}/");
    let listed = tar(&["-tzf"], None)
        .lines()
        .filter(|l| l.starts_with(&prefix) && !l.ends_with('/'))
        .count();
    assert!(n > 0, "{target}: empty corpus");
    assert_eq!(
        n, listed,
        "{target}: replayed {n} of the archive's {listed}"
    );
}

#[test]
fn stack_file_corpus() {
    replay("stack_file", checks::stack_file);
}

#[test]
fn scenario_corpus() {
    replay("scenario", checks::scenario);
}

#[test]
fn filter_step_corpus() {
    replay("filter_step", checks::filter_step);
}

fn regression(name: &str) -> Vec<u8> {
    let path = repo_root().join("fuzz/regressions/filter_step").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Finding F1 (docs/reliability.md): a subnormal `r_u` once passed
/// validation and the fast paths then returned 0 where the reference
/// braked. Now `Params::validate` refuses it, naming `r_u`.
#[test]
fn filter_step_finding_f1_subnormal_size_is_refused() {
    let data = regression("f1_subnormal_r_u");
    let (params, ..) = checks::decode_step(&data);
    assert!(params.r_u != 0.0 && !params.r_u.is_normal(), "{params:?}");
    let err = sepf::Filter::new(params).expect_err("a subnormal r_u must be refused");
    assert_eq!(err.param, "r_u", "{err}");
    checks::filter_step(&data);
}

/// Finding F2 (docs/reliability.md): a finite velocity whose length
/// overflows f32 once gave NaN outputs. Now it is invalid input: the filter
/// brakes (v_ref = 0) and says so.
#[test]
fn filter_step_finding_f2_overflowing_speed_brakes() {
    let data = regression("f2_overflowing_speed");
    let (params, v, v_in, points) = checks::decode_step(&data);
    assert!(v.is_finite() && v_in.is_finite());
    assert!(!(v.length().is_finite() && v_in.length().is_finite()));
    let filter = sepf::Filter::new(params).expect("the finding's parameters are valid");
    let out = filter.step(&points, v, v_in);
    assert!(out.diagnostics.invalid_input, "{:?}", out.diagnostics);
    assert_eq!(out.v_ref, sepf::Vec3::ZERO, "invalid input brakes");
    checks::filter_step(&data);
}

/// Finding F3 (docs/reliability.md): at n = 17.9 the fast paths differed
/// from the reference by 0.7 %. Now n is bounded (n <= 12, where the fast
/// log2/exp2 keep 1e-5) and the parameter set is refused, naming `n`.
#[test]
fn filter_step_finding_f3_large_exponent_is_refused() {
    let data = regression("f3_fast_path_precision");
    let (params, ..) = checks::decode_step(&data);
    assert!(params.n > 12.0, "{params:?}");
    let err = sepf::Filter::new(params).expect_err("n > 12 must be refused");
    assert_eq!(err.param, "n", "{err}");
    checks::filter_step(&data);
}

/// Finding F4 (docs/reliability.md): subnormal inner width and height
/// (`b_i` 5.9e-39, `c_i` 8.7e-44) passed the `> 0` rule and the fast paths
/// returned 0 where the reference braked. Now refused, naming `b_i`.
#[test]
fn filter_step_finding_f4_subnormal_inner_size_is_refused() {
    let data = regression("f4_subnormal_inner_size");
    let (params, ..) = checks::decode_step(&data);
    let b_i = params.b_i.expect("the finding sets b_i");
    assert!(b_i != 0.0 && !b_i.is_normal(), "{params:?}");
    let err = sepf::Filter::new(params).expect_err("a subnormal b_i must be refused");
    assert_eq!((err.param, err.rule), ("b_i", "must be >= 1e-3"), "{err}");
    checks::filter_step(&data);
}

/// Finding F5 (docs/reliability.md): `v_max` = 1.3e-22 m/s passed the
/// `> 0` rule; the clamped command's length then squared into subnormals
/// and came out above `v_max`. Now refused: `v_max` must be at least the
/// 1 mm/s at which a command counts as given.
#[test]
fn filter_step_finding_f5_tiny_v_max_is_refused() {
    let data = regression("f5_tiny_v_max");
    let (params, ..) = checks::decode_step(&data);
    assert!(params.v_max > 0.0 && params.v_max < 1e-20, "{params:?}");
    assert!(sepf::Filter::new(params).is_err(), "{params:?}");
    // Its margin (1.3e-22) is refused too since lengths are bounded (F7);
    // with a sane margin the v_max rule itself speaks.
    let sane_margin = sepf::Params {
        margin: 0.25,
        ..params
    };
    let err = sepf::Filter::new(sane_margin).expect_err("v_max 1e-22 must be refused");
    assert_eq!((err.param, err.rule), ("v_max", "must be >= 1e-3"), "{err}");
    checks::filter_step(&data);
}

/// Finding F6 (docs/reliability.md): the first version of the pinch (the
/// `axial` amendment) counted "inside and ahead" points by a hard test, and
/// a point exactly on the command axis (lateral ±1e-8) flipped it between
/// paths (Batched 0.059 vs reference 0.024). The pinch weight is continuous
/// now; all paths agree on this input.
#[test]
fn filter_step_finding_f6_pinch_on_the_axis_agrees() {
    let data = regression("f6_pinch_point_on_the_axis");
    let (params, ..) = checks::decode_step(&data);
    assert!(sepf::Filter::new(params).is_ok(), "{params:?}");
    checks::filter_step(&data);
}

/// Finding F7 (docs/reliability.md): an outer width of 3.7e20 m made
/// `(u/b_o)^4` underflow, the outer radius infinite and the reference's
/// ramp `inf/inf` = NaN for a point behind the vehicle. Lengths are now
/// bounded to [1 mm, 1 km], which keeps every `(1/len)^n` inside f32.
#[test]
fn filter_step_finding_f7_huge_outer_width_is_refused() {
    let data = regression("f7_huge_outer_width");
    let (params, ..) = checks::decode_step(&data);
    assert!(params.b_o > 1e20, "{params:?}");
    let err = sepf::Filter::new(params).expect_err("b_o 3.7e20 must be refused");
    assert_eq!((err.param, err.rule), ("b_o", "must be <= 1000"), "{err}");
    checks::filter_step(&data);
}

/// Finding F8 (docs/reliability.md): the reference took a point's
/// direction from its vector in the SEPF frame, the kernels from the body
/// point; next to the vertical (motion straight down, 1e-4 rad off) the f32
/// frame was 4e-4 from orthonormal, and the pinch weighted by those
/// directions differed by 5e-5 relative. The frame is built in f64 now and
/// both take the direction from the body point.
#[test]
fn filter_step_finding_f8_near_vertical_pinch_agrees() {
    let data = regression("f8_near_vertical_pinch");
    let (params, v, ..) = checks::decode_step(&data);
    assert!(sepf::Filter::new(params).is_ok(), "{params:?}");
    assert!(v.z < -1.0 && v.x.abs() < 1e-3 && v.y.abs() < 1e-3, "{v:?}");
    checks::filter_step(&data);
}

/// Finding F9 (docs/reliability.md): r_s 18.4 m, margin 0.0625 m, n =
/// 2.06, |v| 6.2 m/s (full braking distance, so the inner front sits one
/// margin inside the outer one): the paths differed by 1.5e-5 relative.
/// Not a bug but f32's limit: the ramp divides by a gap 295 times smaller
/// than the radii, so a few ulps of either radius grow 295-fold in every
/// path, the reference's included. The check allows 4 kappa ulps there
/// (and 1e-5 everywhere else); this input passes it.
#[test]
fn filter_step_finding_f9_ill_conditioned_ramp_agrees_within_its_condition() {
    let data = regression("f9_ill_conditioned_ramp");
    let (params, ..) = checks::decode_step(&data);
    assert!(params.margin < 0.1 && params.r_s > 18.0, "{params:?}");
    checks::filter_step(&data);
}

/// The filter_step decoding in surface mode (flags bit 5), as the fuzzer
/// meets it: default parameters, `axial`, level flight at 2 m/s over a
/// ground grid 1.5 m below. Every used point is passed at 1.5 m, beyond
/// `r_u + d_s + PASS_RAMP_M` = 1.2 m, so the check's pass-amendment
/// property applies: `v_ca = 0` exactly on every path (before the
/// amendment this input gave `v_ref = (0.9, 0, 1.4)`-like climbs).
#[test]
fn filter_step_surface_mode_level_flight_over_ground_is_untouched() {
    let i16s = |v: f32, scale: f32| ((v / scale * i16::MAX as f32).round() as i16).to_le_bytes();
    // Flags: scaled mode, aggregate ALL[0] = axial, surface mode.
    let mut data = vec![32u8];
    // r_u, d_s, a_max, r_s, n (2 + 32/16 = 4), b_o, c_o, v_max, margin: the
    // defaults (48: a factor 0.25 + 48/64 = 1); t_delay 0.
    data.extend([48, 48, 48, 48, 32, 48, 48, 48, 48, 0]);
    for _ in 0..2 {
        data.extend(i16s(2.0, 4.0));
        data.extend(i16s(0.0, 4.0));
        data.extend(i16s(0.0, 4.0));
    }
    data.extend(i16s(-1.5, 2.0)); // height
    data.extend(i16s(0.0, 0.5)); // slope
    for i in -20..=20 {
        for j in -20..=20 {
            data.extend(i16s(i as f32 * 0.5, 16.0));
            data.extend(i16s(j as f32 * 0.5, 16.0));
        }
    }
    let (params, v, v_in, points) = checks::decode_step(&data);
    assert_eq!(params.aggregate, sepf::Aggregate::Axial);
    assert_eq!(points.len(), 41 * 41);
    assert!(
        points.iter().all(|p| (p.z + 1.5).abs() < 1e-3),
        "on the plane"
    );
    let out = sepf::Filter::new(params).unwrap().step(&points, v, v_in);
    assert_eq!(out.v_ca, sepf::Vec3::ZERO, "{:?}", out.v_ref);
    checks::filter_step(&data);
}

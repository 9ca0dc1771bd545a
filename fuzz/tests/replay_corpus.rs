//! The committed fuzz corpus (`fuzz/corpus/<target>/`), replayed through
//! the very checks the cargo-fuzz targets run: a stable-toolchain smoke of
//! the fuzz properties in the normal test suite (no nightly, no libFuzzer).
//! Registered as a test of the sepf-cli package, which has every crate the
//! checks need.

#[path = "../src/checks.rs"]
mod checks;

use std::path::Path;

fn replay(target: &str, check: fn(&[u8])) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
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
    assert!(n > 0, "{target}: empty corpus");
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

/// Finding F1 (docs/reliability.md): a subnormal `r_u` passes validation and
/// the fast paths then disagree with the reference. Fails until
/// `crates/sepf` is fixed; run with `--ignored`.
#[test]
#[ignore = "finding F1, fix belongs in crates/sepf (Params::validate or fastmath)"]
fn filter_step_finding_f1_subnormal_sizes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/filter_step");
    let data = std::fs::read(dir.join("f1_subnormal_r_u")).unwrap();
    checks::filter_step_strict(&data);
}

/// Finding F2 (docs/reliability.md): a finite velocity whose length
/// overflows f32 gives NaN outputs. Fails until `crates/sepf` is fixed.
#[test]
#[ignore = "finding F2, fix belongs in crates/sepf (StepSetup::new)"]
fn filter_step_finding_f2_overflowing_speed() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/filter_step");
    let data = std::fs::read(dir.join("f2_overflowing_speed")).unwrap();
    checks::filter_step_strict(&data);
}

/// Finding F3 (docs/reliability.md): with a large exponent (n = 17.9) the
/// fast paths differ from the reference by 0.7 % (documented: 1e-5
/// relative, tested for n <= 8). Fails until `crates/sepf` bounds `n` or
/// its fast log2/exp2 keep the precision there.
#[test]
#[ignore = "finding F3, fix belongs in crates/sepf (fastmath precision or an n range)"]
fn filter_step_finding_f3_fast_path_precision_at_large_n() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/filter_step");
    let data = std::fs::read(dir.join("f3_fast_path_precision")).unwrap();
    checks::filter_step_strict(&data);
}

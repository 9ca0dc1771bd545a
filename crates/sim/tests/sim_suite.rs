//! The built-in scenario suite with the default `axial` rule: every
//! expectation of every scenario holds, except in the scenarios marked
//! `[expected_failure]` (the desired behaviour of issue #12 that today's
//! filter does not show yet), which must fail exactly as their mark says:
//! only listed checks fail, and at least one does. When the filter amendment
//! makes one pass, this test fails until its mark is removed. Prints one
//! line per scenario (run with `--nocapture` to see the table).

use sepf::Aggregate;
use sepf_sim::{builtin_scenarios, builtin_suite, simulate, RunOptions, Status};

#[test]
fn builtin_suite_passes_with_axial_and_marked_scenarios_fail_as_described() {
    let scenarios = builtin_scenarios().expect("built-in scenarios parse and validate");
    assert_eq!(scenarios.len(), builtin_suite().len());
    assert!(scenarios.len() >= 10);
    let opts = RunOptions {
        aggregate: Some(Aggregate::Axial),
        ..Default::default()
    };
    let mut wrong = Vec::new();
    let mut expected_failures = 0;
    for s in &scenarios {
        let run = simulate(s, &opts);
        let r = &run.result;
        eprintln!(
            "{:<22} {:<10} {:<6} min_clear={:>7.3} m final_speed={:.4} m/s final=[{:.2}, {:.2}, {:.2}] drift={:.3} m track_free={:?}",
            r.name,
            s.vehicle.model.name(),
            r.status.label(),
            r.min_clearance_m,
            r.final_speed_mps,
            r.final_position[0],
            r.final_position[1],
            r.final_position[2],
            run.metrics.vertical_drift_m,
            run.metrics.tracking_free,
        );
        for c in &r.checks {
            eprintln!("    {:<24} {:<5} {}", c.name, c.passed, c.detail);
        }
        assert_eq!(r.aggregate, "axial");
        assert_eq!(r.expected_failure.is_some(), s.expected_failure.is_some());
        match r.status {
            Status::Passed => {}
            Status::ExpectedFailure => expected_failures += 1,
            Status::Failed => {
                for c in r.checks.iter().filter(|c| !c.passed) {
                    wrong.push(format!("{}: {}: {}", r.file, c.name, c.detail));
                }
            }
            Status::UnexpectedPass => wrong.push(format!(
                "{}: marked [expected_failure] ({}) but every check holds: remove the mark",
                r.file,
                r.expected_failure.as_deref().unwrap_or("")
            )),
        }
    }
    assert!(
        wrong.is_empty(),
        "unexpected results:\n{}",
        wrong.join("\n")
    );
    eprintln!("{expected_failures} expected failures");
}

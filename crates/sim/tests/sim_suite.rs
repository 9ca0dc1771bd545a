//! The built-in scenario suite with the default `axial` rule: every
//! expectation of every scenario holds. Prints one line per scenario (run
//! with `--nocapture` to see the table).

use sepf::Aggregate;
use sepf_sim::{builtin_scenarios, builtin_suite, simulate, RunOptions};

#[test]
fn builtin_suite_passes_with_axial() {
    let scenarios = builtin_scenarios().expect("built-in scenarios parse and validate");
    assert_eq!(scenarios.len(), builtin_suite().len());
    assert!(scenarios.len() >= 10);
    let opts = RunOptions {
        aggregate: Some(Aggregate::Axial),
        ..Default::default()
    };
    let mut failures = Vec::new();
    for s in &scenarios {
        let run = simulate(s, &opts);
        let r = &run.result;
        eprintln!(
            "{:<18} {:<10} passed={:<5} min_clear={:>7.3} m final_speed={:.4} m/s final=[{:.2}, {:.2}, {:.2}] track_free={:?} track_all={:?}",
            r.name,
            s.vehicle.model.name(),
            r.passed,
            r.min_clearance_m,
            r.final_speed_mps,
            r.final_position[0],
            r.final_position[1],
            r.final_position[2],
            run.metrics.tracking_free,
            run.metrics.tracking_all,
        );
        for c in &r.checks {
            eprintln!("    {:<24} {:<5} {}", c.name, c.passed, c.detail);
            if !c.passed {
                failures.push(format!("{}: {}: {}", r.file, c.name, c.detail));
            }
        }
        assert_eq!(r.aggregate, "axial");
    }
    assert!(
        failures.is_empty(),
        "failed checks:\n{}",
        failures.join("\n")
    );
}

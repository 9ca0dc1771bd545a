//! Stack files: what is accepted, and every refusal naming file, field, rule.

use sepf_stack::{parse_stack, RestartPolicy};
use std::path::Path;

const GOOD: &str = r#"
name   = "demo"
domain = "sepf_demo"

[defaults]
restart = { policy = "on-failure", max = 5, window_s = 60, backoff_ms = [100, 5000] }
health  = { startup_timeout_ms = 5000, heartbeat_timeout_ms = 500 }

[[process]]
id   = "filter"
bin  = "sepf-filter"
args = ["--config", "filter.toml"]
critical = true
after = ["dynamics"]

[[process]]
id   = "dynamics"
bin  = "sepf-dynamics"
restart = { policy = "always", max = 2 }

[[process]]
id   = "sensor"
bin  = "./my-lidar"
heartbeat = false
env = { LIDAR_PORT = "/dev/ttyUSB0" }
"#;

#[test]
fn a_good_file_parses_with_defaults_and_start_order() {
    let s = parse_stack(GOOD, "demo.toml", Path::new("/stacks")).unwrap();
    assert_eq!((s.name.as_str(), s.domain.as_str()), ("demo", "sepf_demo"));
    let ids: Vec<&str> = s.processes.iter().map(|p| p.id.as_str()).collect();
    assert_eq!(ids, ["dynamics", "filter", "sensor"], "dependencies first");
    let dynamics = &s.processes[0];
    assert_eq!(dynamics.restart.policy, RestartPolicy::Always);
    assert_eq!(dynamics.restart.max, 2);
    assert_eq!(
        dynamics.restart.backoff_ms,
        [100, 5000],
        "inherited from defaults"
    );
    let filter = &s.processes[1];
    assert!(filter.critical && filter.heartbeat);
    assert_eq!(filter.health.heartbeat_timeout_ms, 500);
    assert_eq!(filter.cwd, Path::new("/stacks"));
    let sensor = &s.processes[2];
    assert!(!sensor.heartbeat);
    assert_eq!(sensor.env["LIDAR_PORT"], "/dev/ttyUSB0");
}

fn refused(text: &str) -> (String, String, String) {
    let e = parse_stack(text, "bad.toml", Path::new(".")).expect_err("must be refused");
    assert!(e.to_string().starts_with("bad.toml: "), "{e}");
    (e.file, e.field, e.rule)
}

const HEAD: &str = "name = \"t\"\ndomain = \"t1\"\n";

#[test]
fn golden_refusals_name_file_field_and_rule() {
    let p = |body: &str| format!("{HEAD}{body}");
    let cases: Vec<(String, &str, &str)> = vec![
        ("domain = \"x\"\n[[process]]\nid=\"a\"\nbin=\"b\"\n".into(), "name", "required"),
        ("name = \"x\"\n[[process]]\nid=\"a\"\nbin=\"b\"\n".into(), "domain", "required"),
        ("name = \"x\"\ndomain = \"a b\"\n[[process]]\nid=\"a\"\nbin=\"b\"\n".into(), "domain", "only ASCII letters"),
        ("name = \"  \"\ndomain = \"d\"\n[[process]]\nid=\"a\"\nbin=\"b\"\n".into(), "name", "must not be empty"),
        (p(""), "process", "at least one"),
        (p("[[process]]\nbin=\"b\"\n"), "process[0].id", "required"),
        (p("[[process]]\nid=\"Filter\"\nbin=\"b\"\n"), "process[0].id", "[a-z0-9_-]"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\n[[process]]\nid=\"a\"\nbin=\"c\"\n"), "process[1].id", "already the id of process[0]"),
        (p("[[process]]\nid=\"a\"\n"), "process[0].bin", "required"),
        (p("[[process]]\nid=\"a\"\nbin=\" \"\n"), "process[0].bin", "must not be empty"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nafter=[\"zz\"]\n"), "process[0].after[0]", "`zz` is not the id"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nafter=[\"a\"]\n"), "process[0].after[0]", "after itself"),
        (
            p("[[process]]\nid=\"a\"\nbin=\"b\"\nafter=[\"c\"]\n[[process]]\nid=\"c\"\nbin=\"b\"\nafter=[\"a\"]\n"),
            "process[0].after",
            "cycle",
        ),
        (p("[defaults]\nrestart = { max = -1 }\n[[process]]\nid=\"a\"\nbin=\"b\"\n"), "defaults.restart.max", "between 0 and"),
        (p("[defaults]\nrestart = { window_s = 0 }\n[[process]]\nid=\"a\"\nbin=\"b\"\n"), "defaults.restart.window_s", "> 0"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nrestart = { backoff_ms = [5] }\n"), "process[0].restart.backoff_ms", "two numbers"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nrestart = { backoff_ms = [500, 100] }\n"), "process[0].restart.backoff_ms", "first <= largest"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nhealth = { heartbeat_timeout_ms = 0 }\n"), "process[0].health.heartbeat_timeout_ms", "> 0"),
        (p("[defaults]\nhealth = { startup_timeout_ms = -5 }\n[[process]]\nid=\"a\"\nbin=\"b\"\n"), "defaults.health.startup_timeout_ms", "> 0"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nenv = { \"A=B\" = \"x\" }\n"), "process[0].env", "not a valid variable name"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nrestart = { policy = \"sometimes\" }\n"), "line 6", "sometimes"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\ncritcal = true\n"), "line 6", "unknown field `critcal`"),
        (p("[[process]]\nid=\"a\"\nbin=\"b\"\nargs = \"--x\"\n"), "line 6", "invalid type"),
        (p("[[process]\n"), "line 3", "expected `]`"),
        (p("[[process]]\nid=\"a-very-long-process-identifier-xx\"\nbin=\"b\"\n"), "process[0].id", "1 to 32"),
    ];
    for (text, field, rule) in cases {
        // An empty expectation would make `contains` true of anything.
        assert!(!field.is_empty() && !rule.is_empty(), "case for:\n{text}");
        let (file, got_field, got_rule) = refused(&text);
        assert_eq!(file, "bad.toml");
        assert!(
            got_field.starts_with(field),
            "field {got_field:?} should be {field:?} for:\n{text}"
        );
        assert!(
            got_rule.contains(rule),
            "rule {got_rule:?} should contain {rule:?} for:\n{text}"
        );
    }
}

#[test]
fn load_stack_names_a_missing_file() {
    let e = sepf_stack::load_stack(Path::new("/nonexistent/stack.toml")).unwrap_err();
    assert_eq!(e.file, "/nonexistent/stack.toml");
    assert!(e.rule.contains("cannot be read"), "{e}");
}

#[test]
fn every_stack_shipped_in_deploy_is_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/stacks");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            sepf_stack::load_stack(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(
        n >= 2,
        "deploy/stacks has the demo and the external-sensor stack"
    );
}

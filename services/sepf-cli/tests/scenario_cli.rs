//! `sepf scenario run | random` and `sepf plot field`, through the real
//! binary: exit codes, the documented JSON shapes, the pictures.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn sepf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sepf"))
        .args(args)
        .output()
        .expect("the sepf binary runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn read_json(p: &Path) -> Value {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}\n{t}", p.display()))
}

/// A head-on scenario (`fixtures/cli_head_on.toml`, ending in its
/// `[expect]` table) with `expect` lines appended.
fn head_on(expect: &str) -> String {
    format!("{}{expect}\n", include_str!("fixtures/cli_head_on.toml"))
}

/// How many built-in scenarios carry an `[expected_failure]` mark.
fn v_marked() -> usize {
    sepf_sim::builtin_scenarios()
        .unwrap()
        .iter()
        .filter(|s| s.expected_failure.is_some())
        .count()
}

/// Every SVG in `dir`, as text.
fn svgs(dir: &Path) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "svg"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read_to_string(&p).unwrap(),
            )
        })
        .collect();
    out.sort();
    out
}

/// Parses as SVG in the sense that matters here: one `<svg ...>` root that
/// is closed, balanced quotes, and drawn content.
fn assert_svg(name: &str, s: &str) {
    let t = s.trim_start();
    let t = t
        .strip_prefix("<?xml")
        .map_or(t, |r| &r[r.find("?>").unwrap() + 2..]);
    assert!(t.trim_start().starts_with("<svg"), "{name}: no <svg> root");
    assert!(s.trim_end().ends_with("</svg>"), "{name}: <svg> not closed");
    assert_eq!(s.matches("<svg").count(), 1, "{name}: one root");
    assert_eq!(s.matches('"').count() % 2, 0, "{name}: unbalanced quotes");
    assert_eq!(
        s.matches('<').count(),
        s.matches('>').count(),
        "{name}: unbalanced tags"
    );
}

#[test]
fn builtin_suite_passes_with_documented_json_and_one_picture_each() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("out/suite.json");
    let plots = dir.path().join("plots");
    let out = sepf(&[
        "scenario",
        "run",
        "--json",
        json.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
    ]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{stderr}");
    let n = sepf_sim::builtin_suite().len();
    // Progress on stderr, one line per scenario; the table on stdout.
    assert_eq!(
        stderr.lines().filter(|l| l.starts_with('[')).count(),
        n,
        "{stderr}"
    );
    assert!(stderr.contains(&format!("[{n}/{n}] ")), "{stderr}");
    // Scenarios marked [expected_failure] are shown as such, with their reason.
    let marked = v_marked();
    assert!(marked > 0);
    assert!(
        stdout.contains(&format!("{} of {n} passed", n - marked)),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("{marked} expected failures, 0 unexpected passes")),
        "{stdout}"
    );
    assert!(
        stdout.contains("expected to fail until #12's filter amendment: "),
        "{stdout}"
    );

    let v = read_json(&json);
    let scenarios = v["scenarios"].as_array().expect("scenarios array");
    assert_eq!(scenarios.len(), n);
    let names: Vec<&str> = scenarios
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    for (s, (file, _)) in scenarios.iter().zip(sepf_sim::builtin_suite()) {
        for key in [
            "name",
            "file",
            "aggregate",
            "passed",
            "expected_failure",
            "status",
            "collided",
            "min_clearance_m",
            "final_position",
            "final_speed_mps",
            "duration_s",
            "checks",
        ] {
            assert!(s.get(key).is_some(), "{}: no `{key}`", s["name"]);
        }
        assert_eq!(s["file"], format!("scenarios/{file}"), "input order");
        if s["expected_failure"].is_string() {
            assert_eq!(s["status"], "expected_failure", "{}", s["name"]);
            assert_eq!(s["passed"], false);
        } else {
            assert_eq!(s["status"], "passed", "{}", s["name"]);
            assert_eq!(s["passed"], true);
            assert_eq!(s["collided"], false);
            // `null`: nothing in the world (free flight), the JSON form of
            // an infinite clearance.
            let gap = &s["min_clearance_m"];
            assert!(
                gap.as_f64().is_some_and(|g| g > 0.0) || gap.is_null(),
                "{}: min_clearance_m {gap}",
                s["name"]
            );
        }
        assert_eq!(s["final_position"].as_array().unwrap().len(), 3);
        let checks = s["checks"].as_array().unwrap();
        assert!(!checks.is_empty());
        for c in checks {
            assert!(c["name"].is_string() && c["passed"].is_boolean() && c["detail"].is_string());
        }
    }
    assert_eq!(v["summary"]["total"], n);
    assert_eq!(v["summary"]["passed"], n - marked);
    assert_eq!(v["summary"]["expected_failures"], marked);
    assert_eq!(v["summary"]["unexpected_passes"], 0);

    // One SVG per scenario, each with the trajectory drawn.
    let pics = svgs(&plots);
    assert_eq!(
        pics.len(),
        n,
        "{:?} for {names:?}",
        pics.iter().map(|p| &p.0).collect::<Vec<_>>()
    );
    for (name, s) in &pics {
        assert_svg(name, s);
        assert!(
            s.contains("<polyline") || s.contains("<path"),
            "{name}: no trajectory"
        );
        assert!(s.contains("trajectory"), "{name}: no legend");
    }
    // Vertical scenarios get a side view, level ones do not.
    let get = |f: &str| &pics.iter().find(|p| p.0 == f).unwrap().1;
    assert!(get("funnel_vertical.svg").contains("side view"));
    assert!(!get("head_on.svg").contains("side view"));
}

#[test]
fn failing_expectation_exits_1() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("too_far.toml");
    // The vehicle stops about 0.5 m from the wall: 3 m is impossible.
    std::fs::write(&f, head_on("min_clearance_m = 3.0")).unwrap();
    let json = dir.path().join("r.json");
    let out = sepf(&[
        "scenario",
        "run",
        f.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = text(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{stdout}\n{}",
        text(&out.stderr)
    );
    assert!(
        stdout.contains("FAIL") && stdout.contains("min_clearance_m"),
        "{stdout}"
    );
    let v = read_json(&json);
    assert_eq!(v["summary"]["passed"], 0);
    let checks = v["scenarios"][0]["checks"].as_array().unwrap();
    let c = checks
        .iter()
        .find(|c| c["name"] == "min_clearance_m")
        .unwrap();
    assert_eq!(c["passed"], false);
    assert_eq!(
        checks.iter().find(|c| c["name"] == "no_collision").unwrap()["passed"],
        true
    );
}

#[test]
fn malformed_file_exits_2_naming_file_field_and_rule() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("bad.toml");
    std::fs::write(
        &f,
        head_on("").replace(
            "half_extents = [0.1, 10.0, 10.0]",
            "half_extents = [0.1, -1.0, 10.0]",
        ),
    )
    .unwrap();
    let out = sepf(&["scenario", "run", "builtin:head_on", f.to_str().unwrap()]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(f.to_str().unwrap()),
        "names the file: {stderr}"
    );
    assert!(
        stderr.contains("obstacle[0].half_extents"),
        "names the field: {stderr}"
    );
    assert!(
        stderr.contains("finite and > 0"),
        "names the rule: {stderr}"
    );
    assert!(out.stdout.is_empty(), "nothing run: {}", text(&out.stdout));

    // Unknown built-in and unknown rule are bad input too.
    let out = sepf(&["scenario", "run", "builtin:nope"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("head_on"), "lists the built-ins");
    let out = sepf(&["scenario", "run", "--aggregate", "median"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("axial"));
}

#[test]
fn no_filter_rule_collides_head_on() {
    let out = sepf(&["scenario", "run", "builtin:head_on", "--aggregate", "none"]);
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("none") && stdout.contains("yes"),
        "{stdout}"
    );
}

#[test]
fn plot_field_writes_an_svg() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("field.svg");
    let out = sepf(&[
        "plot",
        "field",
        "--speed",
        "1.5",
        "--out",
        f.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let s = std::fs::read_to_string(&f).unwrap();
    assert_svg("field.svg", &s);
    assert!(
        s.contains("<polyline") || s.contains("<path"),
        "surfaces drawn"
    );
    assert!(s.contains("inner surface") && s.contains("outer surface"));
    assert!(s.contains("<rect"), "strength cells drawn");
    // A bad exponent is refused naming the rule.
    let out = sepf(&["plot", "field", "--n", "1.5", "--out", f.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("--n"), "{}", text(&out.stderr));
}

#[test]
fn random_is_reproducible_and_reports_the_documented_fields() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.json"), dir.path().join("b.json"));
    for (p, threads) in [(&a, "1"), (&b, "2")] {
        let out = sepf(&[
            "scenario",
            "random",
            "--count",
            "5",
            "--seed",
            "1",
            "--threads",
            threads,
            "--json",
            p.to_str().unwrap(),
        ]);
        let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
        assert!(
            matches!(out.status.code(), Some(0 | 1)),
            "{stdout}\n{stderr}"
        );
        assert!(
            stdout.contains("collisions:") && stdout.contains("p50"),
            "{stdout}"
        );
        assert!(stderr.contains("[5/5]"), "progress on stderr: {stderr}");
    }
    let (ta, tb) = (
        std::fs::read_to_string(&a).unwrap(),
        std::fs::read_to_string(&b).unwrap(),
    );
    assert_eq!(ta, tb, "same seed, same JSON, whatever the thread count");
    let v: Value = serde_json::from_str(&ta).unwrap();
    assert_eq!(v["count"], 5);
    assert_eq!(v["seed"], 1);
    assert_eq!(v["aggregate"], "axial");
    assert_eq!(v["model"], "point_mass");
    let collisions = v["collisions"]["count"].as_u64().unwrap();
    assert_eq!(
        v["collisions"]["episodes"].as_array().unwrap().len() as u64,
        collisions
    );
    let d = &v["min_clearance_m"];
    let q: Vec<f64> = ["min", "p1", "p5", "p50"]
        .iter()
        .map(|k| {
            d[k].as_f64()
                .unwrap_or_else(|| panic!("min_clearance_m.{k}"))
        })
        .collect();
    assert!(
        q.windows(2).all(|w| w[0] <= w[1]),
        "ordered quantiles {q:?}"
    );
    for k in ["tracking_free", "tracking_all"] {
        assert!(
            v[k].get("mean").is_some() && v[k]["episodes"].is_u64(),
            "{k}"
        );
    }
    assert!(v["tracking_all"]["mean"].as_f64().unwrap() > 0.0);
    let eps = v["episodes"].as_array().unwrap();
    assert_eq!(eps.len(), 5);
    for (i, e) in eps.iter().enumerate() {
        assert_eq!(e["index"], i);
        assert_eq!(e["seed"], 1 + i as u64);
        assert!(e["min_clearance_m"].is_number() && e["collided"].is_boolean());
        assert!(!e["features"].as_array().unwrap().is_empty());
    }
    // Another seed, other worlds.
    let c = dir.path().join("c.json");
    sepf(&[
        "scenario",
        "random",
        "--count",
        "5",
        "--seed",
        "2",
        "-q",
        "--json",
        c.to_str().unwrap(),
    ]);
    assert_ne!(std::fs::read_to_string(&c).unwrap(), ta);
}

/// `--shard K/N` + `merge`: three shards of a 7-episode field sweep (sizes
/// 2, 2, 3), merged in a shuffled order, give the JSON one run gives, byte
/// for byte; a missing shard or a part of another sweep is refused.
#[test]
fn shards_merge_to_exactly_the_single_run() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let common = [
        "scenario",
        "random",
        "--count",
        "7",
        "--seed",
        "40",
        "--duration",
        "3",
        "-q",
    ];
    let run = |extra: &[&str], json: &str| {
        let mut args: Vec<&str> = common.to_vec();
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--json", json]);
        let out = sepf(&args);
        assert!(
            matches!(out.status.code(), Some(0 | 1)),
            "{}\n{}",
            text(&out.stdout),
            text(&out.stderr)
        );
        out
    };
    run(&[], &p("one.json"));
    for k in 1..=3 {
        let out = run(
            &["--shard", &format!("{k}/3")],
            &p(&format!("part{k}.json")),
        );
        assert!(text(&out.stdout).contains(&format!("shard {k}/3")));
    }
    let part2 = read_json(Path::new(&p("part2.json")));
    assert_eq!(part2["shard"]["k"], 2);
    assert_eq!(part2["episodes"].as_array().unwrap().len(), 2);
    assert_eq!(part2["episodes"][0]["index"], 2);
    let merge = |parts: &[String], json: &str| {
        let mut args = vec!["scenario".to_string(), "merge".to_string()];
        args.extend(parts.iter().cloned());
        args.extend(["--json".to_string(), json.to_string()]);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        sepf(&refs)
    };
    let out = merge(
        &[p("part3.json"), p("part1.json"), p("part2.json")],
        &p("merged.json"),
    );
    assert!(
        matches!(out.status.code(), Some(0 | 1)),
        "{}",
        text(&out.stderr)
    );
    let one = std::fs::read_to_string(p("one.json")).unwrap();
    let merged = std::fs::read_to_string(p("merged.json")).unwrap();
    assert_eq!(one, merged, "merged shards differ from the single run");
    let v: Value = serde_json::from_str(&one).unwrap();
    assert_eq!(v["world"], "field");
    for k in ["p50", "p99", "max"] {
        assert!(v["vertical_drift_m"][k].is_number(), "vertical_drift_m.{k}");
    }
    assert!(v["episodes"][0]["sensor_set"].is_string());
    assert!(v.get("shard").is_none());

    // A shard missing, or one of another sweep: exit 2, naming what is wrong.
    let out = merge(&[p("part1.json"), p("part2.json")], &p("bad.json"));
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("shards [3] of 3 are missing"),
        "{}",
        text(&out.stderr)
    );
    let other = p("other.json");
    let mut args: Vec<&str> = common.to_vec();
    args[5] = "41";
    args.extend_from_slice(&["--shard", "3/3", "--json", &other]);
    sepf(&args);
    let out = merge(
        &[p("part1.json"), p("part2.json"), other.clone()],
        &p("bad.json"),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("differs from the first part"),
        "{}",
        text(&out.stderr)
    );
    let out = merge(&[p("one.json")], &p("bad.json"));
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("`shard`: missing"),
        "{}",
        text(&out.stderr)
    );
}

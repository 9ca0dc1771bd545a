//! `sepf eval` as a user runs it: the real binary, JSON through pipes.

use serde_json::{json, Value};
use std::io::Write;
use std::process::{Command, Stdio};

fn sepf_eval(args: &[&str], stdin: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_sepf"))
        .arg("eval")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run sepf");
    // A refusal that needs no stdin (a bad --params file) may exit before
    // reading it: a broken pipe here is that, not a failure.
    let _ = child.stdin.take().unwrap().write_all(stdin.as_bytes());
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn vec3(v: &Value) -> [f32; 3] {
    let a = v.as_array().expect("array of 3");
    [0, 1, 2].map(|i| a[i].as_f64().unwrap() as f32)
}

#[test]
fn analytic_ramp_point() {
    // At rest, command 1 m/s forward, one point half way between the inner
    // (1 m) and outer (10 m) front: v_ca = 0.5 forward.
    let (code, out, err) = sepf_eval(
        &[],
        r#"{"points": [[5.5, 0, 0]], "v": [0,0,0], "v_in": [1,0,0]}"#,
    );
    assert_eq!(code, 0, "{err}");
    let r: Value = serde_json::from_str(&out).unwrap();
    let v_ca = vec3(&r["v_ca"]);
    assert!(
        (v_ca[0] - 0.5).abs() < 1e-5 && v_ca[1] == 0.0 && v_ca[2] == 0.0,
        "{out}"
    );
    assert_eq!(r["diagnostics"]["points_used"], 1);
    assert_eq!(r["diagnostics"]["points_skipped"], 0);
    assert_eq!(r["diagnostics"]["clamped"], false);
}

#[test]
fn random_requests_match_the_library_reference() {
    let mut state = 0x1234_5678_9abc_def1u64;
    let mut rnd = move |lo: f32, hi: f32| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 40) as f32 / (1u64 << 24) as f32)
    };
    let rules = ["axial", "extremal", "sum", "mean"];
    for case in 0..40 {
        let npts = (rnd(0.0, 400.0)) as usize;
        let points: Vec<[f32; 3]> = (0..npts)
            .map(|_| [rnd(-11.0, 11.0), rnd(-11.0, 11.0), rnd(-4.0, 4.0)])
            .collect();
        let v = [rnd(-2.0, 2.0), rnd(-2.0, 2.0), rnd(-0.5, 0.5)];
        let v_in = [rnd(-2.5, 2.5), rnd(-2.5, 2.5), rnd(-0.5, 0.5)];
        let n = [2.0, 3.3, 4.0, 7.5][case % 4];
        let rule = rules[(case / 4) % 4];
        let req = json!({"points": points, "v": v, "v_in": v_in,
                         "params": {"n": n, "aggregate": rule, "t_delay": 0.05}});
        let (code, out, err) = sepf_eval(&[], &req.to_string());
        assert_eq!(code, 0, "{err}");
        let r: Value = serde_json::from_str(&out).unwrap();

        let params = sepf::Params {
            n,
            aggregate: rule.parse().unwrap(),
            t_delay: 0.05,
            ..Default::default()
        };
        let pts: Vec<sepf::Vec3> = points.iter().map(|p| sepf::Vec3::from(*p)).collect();
        let want = sepf::Filter::new(params).unwrap().step_with(
            sepf::EvalPath::Reference,
            &pts,
            v.into(),
            v_in.into(),
        );
        let scale = 2.5
            * if rule == "sum" {
                want.diagnostics.points_active.max(1) as f32 * 2.0
            } else {
                1.0
            };
        for (key, w) in [("v_ca", want.v_ca), ("v_ref", want.v_ref)] {
            let got = vec3(&r[key]);
            for j in 0..3 {
                assert!(
                    (got[j] - w[j]).abs() <= 1e-5 * scale,
                    "case {case} {key}: {got:?} vs {w:?}"
                );
            }
        }
        assert_eq!(r["diagnostics"]["points_used"], npts as u64);
    }
}

#[test]
fn params_file_then_request_overrides() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    std::fs::write(&file, "v_max = 1.0\nn = 3.3\n").unwrap();
    let f = file.to_str().unwrap();
    let req = r#"{"points": [], "v": [0,0,0], "v_in": [3,0,0]}"#;
    let (code, out, _) = sepf_eval(&["--params", f], req);
    assert_eq!(code, 0);
    let r: Value = serde_json::from_str(&out).unwrap();
    assert!(
        (vec3(&r["v_ref"])[0] - 1.0).abs() < 1e-6,
        "v_max from the file: {out}"
    );
    let req = r#"{"points": [], "v": [0,0,0], "v_in": [3,0,0], "params": {"v_max": 1.5}}"#;
    let (_, out, _) = sepf_eval(&["--params", f], req);
    let r: Value = serde_json::from_str(&out).unwrap();
    assert!(
        (vec3(&r["v_ref"])[0] - 1.5).abs() < 1e-6,
        "the request wins: {out}"
    );
    assert_eq!(r["diagnostics"]["command_clamped"], true);
}

#[test]
fn bad_input_is_refused_with_the_place_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad_toml = dir.path().join("bad.toml");
    std::fs::write(&bad_toml, "n = [\n").unwrap();
    let unknown = dir.path().join("unknown.toml");
    std::fs::write(&unknown, "radius = 3\n").unwrap();
    let ok = r#"{"points": [], "v": [0,0,0], "v_in": [1,0,0]}"#;
    let cases: Vec<(Vec<String>, &str, Vec<&str>)> = vec![
        (vec![], "{not json", vec!["request (stdin)"]),
        (
            vec![],
            r#"{"points": [], "v": [0,0]}"#,
            vec!["request (stdin)"],
        ),
        (
            vec![],
            r#"{"points": [], "v": [0,0,0], "v_in": [1,0,0], "extra": 1}"#,
            vec!["extra"],
        ),
        (
            vec![],
            r#"{"points": [], "v": [0,0,0], "v_in": [1,0,0], "params": {"nn": 4}}"#,
            vec!["request params", "nn"],
        ),
        (
            vec![],
            r#"{"points": [], "v": [0,0,0], "v_in": [1,0,0], "params": {"n": 1.5}}"#,
            vec!["request params", "`n`", "must be >= 2"],
        ),
        (
            vec![],
            r#"{"points": [], "v": [0,0,0], "v_in": [1,0,0], "params": {"b_i": 6}}"#,
            vec!["`b_i`", "must be < b_o"],
        ),
        (
            vec![],
            r#"{"points": [], "v": [0,0,0], "v_in": [1,0,0], "params": {"aggregate": "median"}}"#,
            vec!["median"],
        ),
        (
            vec!["--params".into(), bad_toml.display().to_string()],
            ok,
            vec!["bad.toml"],
        ),
        (
            vec!["--params".into(), unknown.display().to_string()],
            ok,
            vec!["unknown.toml", "radius"],
        ),
        (
            vec!["--params".into(), "/nonexistent/p.toml".into()],
            ok,
            vec!["/nonexistent/p.toml", "cannot read"],
        ),
    ];
    for (args, stdin, needles) in cases {
        let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        let (code, out, err) = sepf_eval(&args, stdin);
        assert_eq!(code, 2, "{stdin}: {err}");
        assert!(out.is_empty(), "nothing on stdout on error");
        for n in needles {
            assert!(
                err.contains(n),
                "stderr for {stdin:?} should name {n:?}: {err}"
            );
        }
    }
}

/// A reader that closed the pipe before the answer (`sepf eval | head -c0`)
/// is not an error: exit 0, no panic on stderr.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader);
    let mut child = Command::new(env!("CARGO_BIN_EXE_sepf"))
        .args(["eval", "--pretty"])
        .stdin(Stdio::piped())
        .stdout(writer)
        .stderr(Stdio::piped())
        .spawn()
        .expect("run sepf");
    let request =
        json!({"points": [[1.0, 0.0, 0.0]], "v": [0.5, 0.0, 0.0], "v_in": [1.0, 0.0, 0.0]});
    child
        .stdin
        .take()
        .unwrap()
        .write_all(request.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}

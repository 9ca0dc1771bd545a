//! The real `sepf-operator` binary under a fresh iceoryx2 domain: it
//! publishes the script's commands in order, with consecutive seqs and
//! monotonic stamps, hands off at the end, and exits 0 on SIGTERM.

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sepf_msgs::{Heartbeat, HeartbeatState, OperatorCommand};
use sepf_node::testing::TestDomain;
use sepf_node::NodeContext;

const MS: u64 = 1_000_000;

const SCRIPT: &str = include_str!("fixtures/operator_script.toml");

#[test]
fn publishes_the_script_then_hands_off_and_exits_0_on_sigterm() {
    let domain = TestDomain::new("op");
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("script.toml");
    std::fs::write(&scenario, SCRIPT).unwrap();
    let stats_dir = dir.path().join("stats");

    let ctx = NodeContext::new(&domain.name, "peer").unwrap();
    let commands = ctx.subscriber::<OperatorCommand>().unwrap();
    let beats = ctx.subscriber::<Heartbeat>().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_sepf-operator"))
        .args(["--domain", &domain.name, "--id", "op_t", "--rate-hz", "100"])
        .arg("--scenario")
        .arg(&scenario)
        .env("SEPF_STATS_DIR", &stats_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let log = Arc::new(Mutex::new(String::new()));
    let sink = Arc::clone(&log);
    let pipe = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(pipe).lines().map_while(Result::ok) {
            eprintln!("[op_t] {line}");
            sink.lock().unwrap().push_str(&(line + "\n"));
        }
    });

    // Collect until the hand-off has been seen and ten commands after it
    // (what happened, not a span of wall clock).
    let released = |c: &OperatorCommand| !c.is_valid();
    let mut got = Vec::new();
    let mut ready = false;
    let give_up = Instant::now() + Duration::from_secs(30);
    while got.iter().filter(|c| released(c)).count() < 10 {
        assert!(
            Instant::now() < give_up,
            "no hand-off in 30 s: {} commands",
            got.len()
        );
        beats
            .for_each(|b| {
                ready |= b.msg.process_id_str() == Some("op_t")
                    && b.msg.state() == Ok(HeartbeatState::Ready);
            })
            .unwrap();
        commands.for_each(|c| got.push(c.msg)).unwrap();
        if let Some(status) = child.try_wait().unwrap() {
            panic!("exited early with {status}: {}", log.lock().unwrap());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(ready, "a Ready heartbeat");
    for (i, c) in got.iter().enumerate() {
        assert_eq!(c.seq, i as u64, "consecutive from 0: nothing lost");
        assert!(c.stamp_published_ns >= c.stamp_taken_ns);
        if i > 0 {
            assert!(c.stamp_taken_ns > got[i - 1].stamp_taken_ns);
        }
    }
    // The distinct commands, in order: segment 0, segment 1, hand-off.
    let key = |c: &OperatorCommand| (c.v_in, c.yaw_rate, c.is_valid());
    type Key = ([f32; 3], f32, bool);
    let mut phases: Vec<Key> = Vec::new();
    for c in &got {
        if phases.last() != Some(&key(c)) {
            phases.push(key(c));
        }
    }
    let yaw = 45.0f32.to_radians();
    let expected = [
        ([1.0, 0.0, 0.0], 0.0, true),
        ([0.0, 0.5, 0.0], yaw, true),
        ([0.0, 0.0, 0.0], 0.0, false),
    ];
    assert_eq!(phases, expected.to_vec());
    // Each command is the script's at its own stamp. The script clock
    // starts just before the first command (at `t0 - d`, d >= 0 unknown), so
    // a command stamped at `s` is at script time `s - t0 + d >= s - t0`: one
    // at or after 0.4 s (0.8 s) past the first is in segment 1 (hand-off)
    // at the latest; one still in segment 0 (1) was before 0.4 s (0.8 s).
    let t0 = got[0].stamp_taken_ns;
    for c in &got {
        let since_first = c.stamp_taken_ns - t0;
        let phase = expected.iter().position(|e| *e == key(c)).unwrap();
        let earliest = match since_first {
            t if t >= 800 * MS => 2,
            t if t >= 400 * MS => 1,
            _ => 0,
        };
        let before_end = [400 * MS, 800 * MS, u64::MAX][phase];
        assert!(
            phase >= earliest && since_first < before_end,
            "seq {} at {} ms after the first is in segment {phase}",
            c.seq,
            since_first as f64 / MS as f64
        );
    }

    let pid = libc::pid_t::try_from(child.id()).unwrap();
    // SAFETY: plain kill(2) of our own child's pid.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "no exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(10));
    };
    reader.join().unwrap();
    assert_eq!(status.code(), Some(0), "{}", log.lock().unwrap());
    commands.for_each(|c| got.push(c.msg)).unwrap();

    let stats_file = stats_dir.join(format!("op_t.{}.json", child.id()));
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats_file).unwrap()).unwrap();
    assert_eq!(stats["id"], "op_t");
    assert_eq!(
        stats["published"]["operator/command"].as_u64().unwrap(),
        got.len() as u64
    );
    assert_eq!(stats["changes"], 3);
    let text = log.lock().unwrap().clone();
    assert!(text.contains("config"), "{text}");
    assert!(text.contains("deadman released"), "{text}");

    drop((commands, beats, ctx));
    domain.assert_clean_then_sweep();
}

#[test]
fn bad_arguments_exit_2() {
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_sepf-operator"))
            .args(args)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, err) = run(&["--domain", "sepft_op_bad"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--scenario"), "{err}");
    let (code, err) = run(&[
        "--domain",
        "sepft_op_bad",
        "--scenario",
        "/nonexistent/s.toml",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("/nonexistent/s.toml"), "{err}");
    let (code, _) = run(&["--domain", "sepft_op_bad", "--rate-hz", "-1"]);
    assert_eq!(code, Some(2));
}

//! `sched` and `cpus`: the schema's refusals (file, field, rule), and the
//! supervisor applying them to real processes before exec, read back from
//! `/proc/<pid>/stat` and `/proc/<pid>/status`. Real-time scheduling needs
//! CAP_SYS_NICE (or RLIMIT_RTPRIO): run as root, these tests fail and say so
//! otherwise. The refusal path runs a supervisor in a child without any
//! capability (securebits `noroot`, RLIMIT_RTPRIO 0), where the kernel
//! really says EPERM.

mod common;

use common::{opts, Sink};
use sepf_stack::{machine_cpus, parse_stack, run, Event, NoHeartbeats, SchedPolicy, StopReason};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::Command;

fn text(body: &str) -> String {
    format!("name = \"t\"\ndomain = \"t_sched\"\n{body}")
}

/// Field `n` (1-based, as proc(5) counts) of `/proc/<pid>/stat`.
fn stat_field(pid: u32, n: usize) -> String {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Field 2 (comm) is in parentheses and may hold spaces: count after it.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    rest.split(' ').nth(n - 3).unwrap().to_string()
}

fn cpus_allowed_list(pid: &str) -> String {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .to_string()
}

#[test]
fn sched_and_cpus_parse_and_default_to_inherited() {
    let s = parse_stack(
        &text(
            r#"
[[process]]
id = "rt"
bin = "sh"
sched = { policy = "fifo", priority = 40 }
cpus = [0]
[[process]]
id = "rr"
bin = "sh"
[process.sched]
policy = "rr"
priority = 99
[[process]]
id = "plain"
bin = "sh"
sched = { policy = "other", priority = 0 }
[[process]]
id = "inherit"
bin = "sh"
"#,
        ),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap();
    let p = &s.processes;
    let rt = p[0].sched.unwrap();
    assert_eq!((rt.policy, rt.priority), (SchedPolicy::Fifo, 40));
    assert_eq!(rt.to_string(), "SCHED_FIFO priority 40");
    assert_eq!(p[0].cpus, [0]);
    let rr = p[1].sched.unwrap();
    assert_eq!((rr.policy, rr.priority), (SchedPolicy::Rr, 99));
    let plain = p[2].sched.unwrap();
    assert_eq!((plain.policy, plain.priority), (SchedPolicy::Other, 0));
    assert!(p[3].sched.is_none() && p[3].cpus.is_empty(), "{:?}", p[3]);
}

#[test]
fn golden_sched_and_cpus_refusals_name_file_field_and_rule() {
    let n = machine_cpus();
    let proc0 = "[[process]]\nid=\"a\"\nbin=\"b\"\n";
    // process[1], so the index in the field path is checked too.
    let p = |extra: &str| {
        text(&format!(
            "{proc0}[[process]]\nid=\"c\"\nbin=\"b\"\n{extra}\n"
        ))
    };
    let cases: Vec<(String, &str, String)> = vec![
        (
            p("sched = { policy = \"deadline\", priority = 10 }"),
            "process[1].sched.policy",
            "`deadline` is not a policy: \"other\" (the default), \"fifo\" or \"rr\"".into(),
        ),
        (
            p("sched = { policy = \"FIFO\", priority = 10 }"),
            "process[1].sched.policy",
            "`FIFO` is not a policy".into(),
        ),
        (
            p("sched = { policy = \"fifo\", priority = 0 }"),
            "process[1].sched.priority",
            "must be between 1 and 99 with policy \"fifo\"".into(),
        ),
        (
            p("sched = { policy = \"rr\", priority = 100 }"),
            "process[1].sched.priority",
            "must be between 1 and 99 with policy \"rr\"".into(),
        ),
        (
            p("sched = { policy = \"fifo\", priority = -1 }"),
            "process[1].sched.priority",
            "between 1 and 99".into(),
        ),
        (
            p("sched = { policy = \"fifo\" }"),
            "process[1].sched.priority",
            "required with policy \"fifo\" (1 to 99)".into(),
        ),
        (
            p("sched = { policy = \"other\", priority = 5 }"),
            "process[1].sched.priority",
            "must be absent or 0 with policy \"other\"".into(),
        ),
        (
            p("sched = { priority = 5 }"),
            "process[1].sched.priority",
            "must be absent or 0 with policy \"other\"".into(),
        ),
        (
            p("cpus = []"),
            "process[1].cpus",
            "must not be empty".into(),
        ),
        (
            p("cpus = [0, 0]"),
            "process[1].cpus[1]",
            "CPU 0 is listed twice (also process[1].cpus[0])".into(),
        ),
        (
            p("cpus = [-1]"),
            "process[1].cpus[0]",
            "must be a CPU index >= 0".into(),
        ),
        (
            p(&format!("cpus = [0, {n}]")),
            "process[1].cpus[1]",
            format!(
                "CPU {n} does not exist: this machine has {n} CPUs (0 to {})",
                n - 1
            ),
        ),
        // Unknown keys and wrong types: refused by the schema like every
        // other field, with line and column (line 9: `sched` / `cpus`).
        (
            p("sched = { policy = \"fifo\", priority = 10, nice = 5 }"),
            "line 9",
            "unknown field `nice`".into(),
        ),
        (p("sched = \"fifo\""), "line 9", "invalid type".into()),
        (p("cpus = \"0-1\""), "line 9", "invalid type".into()),
        (p("cpu = [0]"), "line 9", "unknown field `cpu`".into()),
        (
            text(&format!(
                "[defaults]\nsched = {{ policy = \"fifo\", priority = 1 }}\n{proc0}"
            )),
            "line 4",
            "unknown field `sched`".into(),
        ),
    ];
    for (body, field, rule) in cases {
        let e = parse_stack(&body, "bad.toml", Path::new(".")).expect_err(&body);
        assert!(e.to_string().starts_with("bad.toml: "), "{e}");
        assert_eq!(e.file, "bad.toml");
        assert!(
            e.field.starts_with(field),
            "field {:?} should be {field:?} for:\n{body}",
            e.field
        );
        if !field.starts_with("line") {
            assert_eq!(e.field, field, "exact field path for:\n{body}");
        }
        assert!(
            e.rule.contains(&rule),
            "rule {:?} should contain {rule:?} for:\n{body}",
            e.rule
        );
    }
}

#[test]
fn fifo_rr_other_and_affinity_are_applied_before_exec() {
    let s = parse_stack(
        &text(
            r#"
[[process]]
id = "fifo"
bin = "sh"
args = ["-c", "exec sleep 30"]
heartbeat = false
sched = { policy = "fifo", priority = 10 }
cpus = [0]

[[process]]
id = "rr"
bin = "sh"
args = ["-c", "exec sleep 30"]
heartbeat = false
sched = { policy = "rr", priority = 3 }

[[process]]
id = "inherit"
bin = "sh"
args = ["-c", "exec sleep 30"]
heartbeat = false
"#,
        ),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap();
    let sink = Sink::default();
    // Read back at Spawned: spawn returns once exec succeeded, and each
    // process sleeps until the stop, which comes once all three are read
    // (SIGTERM to this process, caught by NoHeartbeats), not after a time.
    let mut seen = Vec::new();
    let report = run(&s, &mut NoHeartbeats::new(), &opts(&sink, 120_000), |e| {
        if let Event::Spawned { id, pid } = e {
            // SAFETY: sched_getscheduler only reads the pid's policy.
            let policy = unsafe { libc::sched_getscheduler(*pid as libc::pid_t) };
            seen.push((
                id.clone(),
                stat_field(*pid, 41),
                stat_field(*pid, 40),
                policy,
                cpus_allowed_list(&pid.to_string()),
            ));
            if seen.len() == 3 {
                // SAFETY: raise only sends a signal; its handler (installed
                // by NoHeartbeats) stores to an atomic.
                unsafe {
                    libc::raise(libc::SIGTERM);
                }
            }
        }
    })
    .unwrap();
    let log = sink.text();
    assert!(
        !log.contains("cannot start"),
        "this test needs CAP_SYS_NICE or RLIMIT_RTPRIO >= 10 (run it as root):\n{log}"
    );
    assert_eq!(report.reason, StopReason::Signal, "{log}");
    let mine = cpus_allowed_list("self");
    let want = [
        // id, stat policy (41), stat rt_priority (40), sched_getscheduler, Cpus_allowed_list
        ("fifo", "1", "10", libc::SCHED_FIFO, "0".to_string()),
        ("rr", "2", "3", libc::SCHED_RR, mine.clone()),
        ("inherit", "0", "0", libc::SCHED_OTHER, mine.clone()),
    ];
    assert_eq!(seen.len(), 3, "{seen:?}\n{log}");
    for (got, want) in seen.iter().zip(want) {
        assert_eq!(
            (
                got.0.as_str(),
                got.1.as_str(),
                got.2.as_str(),
                got.3,
                got.4.as_str()
            ),
            (want.0, want.1, want.2, want.3, want.4.as_str()),
            "{log}"
        );
    }
}

/// The supervisor side of the refusal test: runs only as the child
/// `a_refused_rt_start_names_process_request_errno_and_remedy` starts.
#[test]
#[ignore = "run by a_refused_rt_start_names_process_request_errno_and_remedy, unprivileged"]
fn unprivileged_supervisor_child() {
    if std::env::var_os("SEPF_SCHED_TEST_CHILD").is_none() {
        return;
    }
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let cap_eff = status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .unwrap()
        .trim()
        .to_string();
    println!("CHILD CapEff {cap_eff}");
    let s = parse_stack(
        &text(
            r#"
[[process]]
id = "filter"
bin = "sh"
args = ["-c", "exec sleep 30"]
heartbeat = false
critical = true
restart = { policy = "on-failure", max = 1, window_s = 60, backoff_ms = [10, 10] }
sched = { policy = "fifo", priority = 40 }
"#,
        ),
        "t.toml",
        Path::new("/tmp"),
    )
    .unwrap();
    let sink = Sink::default();
    let mut spawned = 0;
    let report = run(&s, &mut NoHeartbeats::new(), &opts(&sink, 20_000), |e| {
        if matches!(e, Event::Spawned { .. }) {
            spawned += 1;
        }
    })
    .unwrap();
    println!("CHILD reason {:?}", report.reason);
    println!("CHILD spawned {spawned}");
    for line in sink.text().lines() {
        println!("CHILD log {line}");
    }
}

#[test]
fn a_refused_rt_start_names_process_request_errno_and_remedy() {
    let exe = std::env::current_exe().unwrap();
    let mut cmd = Command::new(exe);
    cmd.args([
        "--exact",
        "unprivileged_supervisor_child",
        "--ignored",
        "--nocapture",
        "--test-threads=1",
    ])
    .env("SEPF_SCHED_TEST_CHILD", "1");
    // SAFETY: only async-signal-safe calls (prctl, setrlimit) between fork
    // and exec. With `noroot` (locked) even uid 0 gains no capabilities at
    // exec, so the child has none: no CAP_SYS_NICE, and RLIMIT_RTPRIO 0.
    unsafe {
        cmd.pre_exec(|| {
            let bits = libc::SECBIT_NOROOT | libc::SECBIT_NOROOT_LOCKED;
            if libc::prctl(libc::PR_SET_SECUREBITS, bits as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            let zero = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            if libc::setrlimit(libc::RLIMIT_RTPRIO, &zero) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let out = cmd
        .output()
        .expect("start the unprivileged child (needs CAP_SETPCAP: run as root)");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let all = format!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{all}");
    assert!(
        stdout.contains("CHILD CapEff 0000000000000000"),
        "the child must have no capabilities:\n{all}"
    );
    // A refusal is not retried: the same request would be refused again.
    assert!(
        stdout.contains("CHILD reason CriticalCannotStart { id: \"filter\", why: \"sched = SCHED_FIFO priority 40 refused by sched_setscheduler: Operation not permitted"),
        "{all}"
    );
    assert!(stdout.contains("CHILD spawned 0"), "never ran: {all}");
    let refusals: Vec<&str> = stdout
        .lines()
        .filter_map(|l| l.strip_prefix("CHILD log "))
        .filter(|l| l.starts_with("[supervisor] cannot start `filter`: "))
        .collect();
    assert_eq!(refusals.len(), 1, "the first start only:\n{all}");
    let want = "[supervisor] cannot start `filter`: sched = SCHED_FIFO priority 40 refused by \
                sched_setscheduler: Operation not permitted (os error 1); real-time scheduling \
                needs privilege: run as root, grant CAP_SYS_NICE (setcap cap_sys_nice+ep on the \
                supervisor's binary, or systemd AmbientCapabilities=CAP_SYS_NICE), or raise \
                `ulimit -r` (RLIMIT_RTPRIO) to at least 40";
    assert_eq!(refusals[0], want, "{all}");
}

#[test]
fn the_demo_stacks_commented_example_is_valid_once_uncommented() {
    let demo = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/stacks/demo.toml"),
    )
    .unwrap();
    assert!(demo.contains("\n# sched = { policy = \"fifo\", priority = 40 }\n"));
    assert!(demo.contains("\n# cpus  = [1]\n"));
    let on = demo
        .replace("\n# sched = ", "\nsched = ")
        .replace("\n# cpus  = ", "\ncpus  = ");
    let parsed = parse_stack(&on, "demo.toml", Path::new("/tmp"));
    if machine_cpus() < 2 {
        assert!(parsed.unwrap_err().rule.contains("does not exist"));
        return;
    }
    let s = parsed.unwrap();
    let filter = s.processes.iter().find(|p| p.id == "filter").unwrap();
    assert_eq!(filter.sched.unwrap().to_string(), "SCHED_FIFO priority 40");
    assert_eq!(filter.cpus, [1]);
    let off = parse_stack(&demo, "demo.toml", Path::new("/tmp")).unwrap();
    assert!(
        off.processes
            .iter()
            .all(|p| p.sched.is_none() && p.cpus.is_empty()),
        "the demo must run unprivileged"
    );
}

//! The contract in use from Python: `examples/python/publish_cloud.py`,
//! written against the `iceoryx2` wheel from PyPI, feeds the real
//! `sepf-filter` a wall ahead of a vehicle flying at it; the filter's
//! references must brake and carry the Python cloud's seq.
//!
//! The wheel goes into a project-local venv, `.venv/` at the repository
//! root (gitignored), created on first run with `python3 -m venv` and
//! `pip install iceoryx2==0.10.0`; later runs reuse it. Without `python3`
//! the test fails and says so (it does not skip).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use sepf_msgs::{
    monotonic_ns, OperatorCommand, ReferenceStatus, VehicleState, VelocityReference,
    COMMAND_FLAG_VALID, NO_SEQ,
};
use sepf_node::{remove_domain_leftovers, NodeContext};
use sepf_system_tests::repo_root;

/// The wheel version the example is written against.
const WHEEL_VERSION: &str = "0.10.0";
/// The commanded speed, m/s (forward, at the wall).
const V_CMD: f32 = 2.0;
/// The vehicle's speed towards the wall, m/s.
const V_NOW: f32 = 1.0;
/// Wall distance ahead of the vehicle centre, m.
const WALL_X: f32 = 1.2;

/// The venv's python with the wheel installed (the venv made on first use).
fn venv_python(root: &Path) -> PathBuf {
    sepf_node::testing::python_venv(root, &[("iceoryx2", WHEEL_VERSION)])
}

/// `sepf-filter` next to the test executable (a workspace build puts it
/// there), else the `sepf` multi-call entry.
/// The real filter, through the `sepf` under test.
fn filter_command() -> Command {
    sepf_system_tests::service("sepf-filter")
}

struct Killed(Option<Child>);

impl Drop for Killed {
    fn drop(&mut self) {
        if let Some(child) = self.0.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn wait_exit(child: &mut Child, timeout: Duration, what: &str) -> ExitStatus {
    let end = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        assert!(
            Instant::now() < end,
            "{what} did not exit within {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn python_wall_makes_the_real_filter_brake() {
    let root = repo_root();
    let python = venv_python(&root);
    // A fresh domain per run (pid and clock: sepf-cli has no rand).
    let domain = format!(
        "sepft_py_{:x}_{:x}",
        std::process::id(),
        monotonic_ns() & 0xff_ffff_ffff
    );

    let ctx = NodeContext::new(&domain, "pytest").expect("node");
    let states = ctx.publisher::<VehicleState>().expect("vehicle/state");
    let commands = ctx
        .publisher::<OperatorCommand>()
        .expect("operator/command");
    let references = ctx
        .subscriber::<VelocityReference>()
        .expect("filter/reference");

    let mut filter = Killed(Some(
        filter_command()
            .args(["--domain", &domain, "--id", "filter"])
            .args(["--scenario", "builtin:head_on"])
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn sepf-filter"),
    ));
    let mut publisher = Killed(Some(
        Command::new(&python)
            .arg(root.join("examples/python/publish_cloud.py"))
            .args(["--domain", &domain, "--id", "py-sensor", "--rate-hz", "20"])
            .args(["--wall-x", &WALL_X.to_string(), "--duration-s", "30"])
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn the Python publisher"),
    ));

    // Drive the vehicle forward at V_NOW with the operator pushing V_CMD at
    // the wall, and collect the filter's references.
    let start = Instant::now();
    let mut x = 0.0f64;
    let mut with_cloud: Vec<VelocityReference> = Vec::new();
    let mut last_tick = Instant::now();
    while start.elapsed() < Duration::from_secs(8) {
        let dt = last_tick.elapsed().as_secs_f64();
        last_tick = Instant::now();
        x += f64::from(V_NOW) * dt;
        let now = monotonic_ns();
        states
            .publish(VehicleState {
                stamp_taken_ns: now,
                position: [x, 0.0, 1.5],
                orientation: [0.0, 0.0, 0.0, 1.0],
                velocity_body: [V_NOW, 0.0, 0.0],
                clearance_m: f32::NAN,
                reference_seq: NO_SEQ,
                ..Default::default()
            })
            .expect("publish state");
        commands
            .publish(OperatorCommand {
                stamp_taken_ns: now,
                v_in: [V_CMD, 0.0, 0.0],
                flags: COMMAND_FLAG_VALID,
                ..Default::default()
            })
            .expect("publish command");
        references
            .for_each(|r| {
                if r.msg.cloud_seq != NO_SEQ {
                    with_cloud.push(r.msg);
                }
            })
            .expect("receive references");
        if with_cloud.len() >= 20 {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    assert!(
        with_cloud.len() >= 20,
        "the filter published only {} references from a Python cloud (Python publisher \
         status: {:?})",
        with_cloud.len(),
        publisher.0.as_mut().unwrap().try_wait()
    );
    let ok: Vec<&VelocityReference> = with_cloud
        .iter()
        .filter(|r| r.status() == Ok(ReferenceStatus::Ok))
        .collect();
    assert!(
        ok.len() >= 10,
        "status Ok with all inputs fresh; statuses: {:?}",
        with_cloud.iter().map(|r| r.status).collect::<Vec<_>>()
    );
    for r in &ok {
        assert!(
            r.v_ref[0] < 0.5 * V_CMD,
            "a wall {WALL_X} m ahead must brake the {V_CMD} m/s command: v_ref {:?}, v_in {:?}, \
             nearest {} m",
            r.v_ref,
            r.v_in,
            r.nearest_distance_m
        );
        assert!(
            (r.v_in[0] - V_CMD).abs() < 1e-3 || r.flags & 0b10 != 0,
            "{:?}",
            r.v_in
        );
        assert!(r.points_used > 0, "the Python points were used");
        assert!(
            (r.nearest_distance_m - WALL_X).abs() < 0.05,
            "nearest point is the wall's centre: {}",
            r.nearest_distance_m
        );
    }
    // The references carry the Python clouds' seq: from 0 (the Python
    // publisher counts from 0), never going back, advancing over time.
    let seqs: Vec<u64> = with_cloud.iter().map(|r| r.cloud_seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] >= w[0]), "{seqs:?}");
    assert!(seqs[0] < 40, "the first clouds of this publisher: {seqs:?}");
    assert!(
        seqs.last().unwrap() > &seqs[0],
        "clouds keep coming: {seqs:?}"
    );
    assert!(with_cloud.iter().all(
        |r| r.cloud_stamp_taken_ns > 0 && r.cloud_stamp_published_ns >= r.cloud_stamp_taken_ns
    ));

    eprintln!(
        "{} references with a Python cloud, {} Ok; e.g. v_ref {:?} for v_in {:?}, nearest {} m, \
         cloud seq {}..={}",
        with_cloud.len(),
        ok.len(),
        ok[0].v_ref,
        ok[0].v_in,
        ok[0].nearest_distance_m,
        seqs[0],
        seqs.last().unwrap()
    );

    // SIGTERM (what the supervisor sends) ends the Python loop cleanly:
    // `node.wait()` raises NodeWaitFailure, the ports are deleted, exit 0.
    let py = publisher.0.as_mut().unwrap();
    // SAFETY: plain kill(2) of our own child.
    unsafe { libc::kill(py.id() as i32, libc::SIGTERM) };
    let status = wait_exit(py, Duration::from_secs(10), "the Python publisher");
    assert_eq!(
        status.code(),
        Some(0),
        "the Python publisher ends cleanly on SIGTERM"
    );
    publisher.0 = None;

    let f = filter.0.as_mut().unwrap();
    // SAFETY: plain kill(2) of our own child.
    unsafe { libc::kill(f.id() as i32, libc::SIGTERM) };
    let status = wait_exit(f, Duration::from_secs(10), "sepf-filter");
    assert_eq!(status.code(), Some(0), "SIGTERM stops the filter cleanly");
    filter.0 = None;

    drop((states, commands, references, ctx));
    remove_domain_leftovers(&domain).expect("sweep the test domain");
}

//! The pilot on another machine: two stacks on one host, each in its own
//! domain as on two machines, joined only by `sepf-bridge` over Zenoh on
//! loopback. The vehicle stack is the shipped `deploy/stacks/vehicle-remote.toml`;
//! the ground stack is the shipped `ground-station.toml` with the scripted
//! pilot of `demo_room` in place of the keyboard.
//!
//! Watched from outside, as a ground station and a flight reviewer would:
//! a node in the vehicle's domain reads `filter/reference`, one in the
//! ground's reads the telemetry republished there.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use sepf_msgs::{monotonic_ns, ReferenceStatus, VehicleState, VelocityReference};
use sepf_node::NodeContext;
use sepf_system_tests::{free_port, kill, repo_root, Domain, LiveUp};
use serde_json::Value;

fn shipped(name: &str) -> String {
    std::fs::read_to_string(repo_root().join("deploy/stacks").join(name)).unwrap()
}

fn replaced(mut text: String, replace: &[(&str, &str)]) -> String {
    for (from, to) in replace {
        assert!(text.contains(from), "no {from:?} in the stack file");
        text = text.replace(from, to);
    }
    text
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The ground stack: the shipped file, the scripted pilot instead of the
/// keyboard, the bridge not restarted (a test kills it to cut the link).
fn ground_stack(dir: &Path, endpoint: &str) -> PathBuf {
    let text = replaced(
        shipped("ground-station.toml"),
        &[
            ("tcp/127.0.0.1:7447", endpoint),
            (
                "args     = [\"--source\", \"keyboard\", \"--rate-hz\", \"50\"]\ntty      = true\ncritical = true",
                "args     = [\"--scenario\", \"builtin:demo_room\", \"--loop\"]\ncritical = true",
            ),
            (
                "bin      = \"sepf-bridge\"",
                "bin      = \"sepf-bridge\"\nrestart  = { policy = \"never\" }",
            ),
            ("critical = true\n\n[[process]]\nid       = \"operator\"", "critical = false\n\n[[process]]\nid       = \"operator\""),
        ],
    );
    write(dir, "ground.toml", &text)
}

/// The shipped vehicle stack, its bridge listening on loopback `port`,
/// started in `domain` and ready, and a node watching its references.
fn start_vehicle(
    dir: &Path,
    port: u16,
    domain: &Domain,
) -> (
    LiveUp,
    NodeContext,
    sepf_node::Subscriber<VelocityReference>,
) {
    let file = write(
        dir,
        "vehicle.toml",
        &replaced(
            shipped("vehicle-remote.toml"),
            &[(
                "tcp/127.0.0.1:7447",
                format!("tcp/127.0.0.1:{port}").as_str(),
            )],
        ),
    );
    let mut vehicle = LiveUp::spawn(Some(&file), domain, &dir.join("v"), &[]);
    assert!(
        vehicle.wait_ready(
            &["dynamics", "sensor", "filter", "bridge"],
            Duration::from_secs(60)
        ),
        "vehicle stack not ready:\n{}",
        vehicle.log()
    );
    let watch = NodeContext::new(&domain.name, "watch").unwrap();
    let refs = watch.subscriber::<VelocityReference>().unwrap();
    (vehicle, watch, refs)
}

/// Collects the vehicle's references (with their arrival) while `until`
/// says go on, up to `timeout`.
fn collect(
    refs: &sepf_node::Subscriber<VelocityReference>,
    timeout: Duration,
    got: &mut Vec<(u64, VelocityReference)>,
    mut until: impl FnMut(&[(u64, VelocityReference)]) -> bool,
) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        let _ = refs.for_each(|r| got.push((r.received_ns, r.msg)));
        if until(got) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// Braked by the filter's command timeout: no fresh command.
fn no_command(r: &VelocityReference) -> bool {
    r.status() == Ok(ReferenceStatus::NoCommand)
}

fn flying(r: &VelocityReference) -> bool {
    r.status() == Ok(ReferenceStatus::Ok) && r.v_in.iter().any(|v| v.abs() > 1e-3)
}

/// The stats file of process `id` (`<id>.<pid>.json`, as the services
/// write them): exactly one, since a restart would be a failure here.
fn stats_of(report: &Path, id: &str) -> Value {
    let dir = report.join("stats");
    let files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(&format!("{id}.")) && name.ends_with(".json")
        })
        .collect();
    assert_eq!(
        files.len(),
        1,
        "stats files of {id} in {} (more than one: it was restarted): {files:?}",
        dir.display()
    );
    serde_json::from_str(&std::fs::read_to_string(&files[0]).unwrap()).unwrap()
}

/// Each test here runs two whole stacks (eight processes and Zenoh's
/// threads): one at a time, as two machines would, not four stacks on a
/// 2-core runner.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn the_pilot_on_the_ground_flies_the_vehicle_and_a_cut_link_brakes_it() {
    let _serial = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let vehicle_dom = Domain::new("veh");
    let ground_dom = Domain::new("gnd");
    let ground_file = ground_stack(tmp.path(), &endpoint);
    let (mut vehicle, watch, refs) = start_vehicle(tmp.path(), port, &vehicle_dom);

    let mut ground = LiveUp::spawn(Some(&ground_file), &ground_dom, &tmp.path().join("g"), &[]);
    assert!(
        ground.wait_ready(&["bridge", "operator"], Duration::from_secs(60)),
        "ground stack not ready:\n{}",
        ground.log()
    );
    let ground_watch = NodeContext::new(&ground_dom.name, "watch").unwrap();
    let ground_states = ground_watch.subscriber::<VehicleState>().unwrap();

    // 1. The pilot's commands cross the link and the vehicle flies them.
    let mut got = Vec::new();
    let flew = collect(&refs, Duration::from_secs(60), &mut got, |g| {
        g.iter().filter(|(_, r)| flying(r)).count() >= 30
    });
    assert!(
        flew,
        "the vehicle never flew the ground pilot's commands ({} references)\nvehicle:\n{}\nground:\n{}",
        got.len(),
        vehicle.log(),
        ground.log()
    );
    // ... and the telemetry comes back to the ground's own topics.
    let mut positions = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline && positions.len() < 20 {
        let _ = ground_states.for_each(|s| positions.push((s.received_ns, s.msg)));
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        positions.len() >= 20,
        "{} states reached the ground",
        positions.len()
    );
    let moved = positions
        .windows(2)
        .any(|w| w[0].1.position != w[1].1.position);
    assert!(moved, "the ground saw a vehicle that never moved");
    for (received, s) in &positions {
        assert!(
            s.stamp_taken_ns <= *received,
            "a state stamped after it arrived: the clock map made it younger than it is"
        );
    }

    // 2. The link is cut: the ground bridge is killed (not restarted).
    let bridge = ground.pid_of("bridge").expect("ground bridge pid");
    let _ = refs.for_each(|_| {});
    let mut after = Vec::new();
    let cut_ns = monotonic_ns();
    kill(bridge, libc::SIGKILL);
    let braked = collect(&refs, Duration::from_secs(30), &mut after, |g| {
        g.iter().filter(|(_, r)| no_command(r)).count() >= 20
    });
    assert!(
        braked,
        "the vehicle kept flying with the link cut\n{}",
        vehicle.log()
    );
    // Once braked, it stays braked: nothing the dead link held comes later.
    let brake_at = after.iter().position(|(_, r)| no_command(r)).unwrap();
    assert!(
        after[brake_at..]
            .iter()
            .all(|(_, r)| no_command(r) && r.v_in == [0.0; 3]),
        "a command was acted on after the brake with the link cut"
    );
    eprintln!(
        "link cut -> NoCommand (v_in = 0) after {:.0} ms ({brake_at} references with the last commands before)",
        (after[brake_at].1.stamp_published_ns.saturating_sub(cut_ns)) as f64 / 1e6,
    );

    // 3. A new ground bridge (a new session) flies it again. (The ground
    // watcher leaves first: a stack starts only in a domain nobody uses.)
    drop(ground_states);
    drop(ground_watch);
    assert_eq!(ground.stop(), 0, "ground stack:\n{}", ground.log());
    let ground_stats = stats_of(&tmp.path().join("g"), "operator");
    assert!(
        ground_stats["published"]["operator/command"]
            .as_u64()
            .unwrap()
            > 0
    );
    let mut ground2 = LiveUp::spawn(Some(&ground_file), &ground_dom, &tmp.path().join("g2"), &[]);
    assert!(
        ground2.wait_ready(&["bridge", "operator"], Duration::from_secs(60)),
        "{}",
        ground2.log()
    );
    let mut again = Vec::new();
    assert!(
        collect(&refs, Duration::from_secs(60), &mut again, |g| {
            g.iter().filter(|(_, r)| flying(r)).count() >= 10
        }),
        "a new ground session did not fly the vehicle\n{}",
        vehicle.log()
    );
    // The vehicle stack's health reaches the ground: each vehicle process
    // reported beating (waited for, not raced against the stop).
    let mut missing = vec!["dynamics", "sensor", "filter", "bridge"];
    let heard = ground2.wait_for(Duration::from_secs(30), |line| {
        missing.retain(|id| !line.contains(&format!("vehicle process {id}: beating")));
        missing.is_empty()
    });
    assert!(
        heard,
        "the ground never heard of {missing:?}\n{}",
        ground2.log()
    );
    assert_eq!(ground2.stop(), 0, "{}", ground2.log());
    let g2 = stats_of(&tmp.path().join("g2"), "bridge");
    // ... and is in its stats: every vehicle process ready, none silent.
    let health = &g2["ground"]["vehicle_health"];
    for id in ["dynamics", "sensor", "filter", "bridge"] {
        assert_eq!(health[id]["state"], "ready", "{id} on the ground: {health}");
        assert_eq!(health[id]["silent"], false, "{id} on the ground: {health}");
    }
    let rtt = &g2["ground"]["command_round_trip_ms"];
    assert!(
        rtt["n"].as_u64().unwrap_or(0) > 0,
        "no command round trip measured: {g2}"
    );
    eprintln!(
        "command round trip p50 {} ms p99 {} ms; telemetry age p50 {} ms; probe round trip p50 {} ms",
        rtt["p50"], rtt["p99"], g2["ground"]["telemetry_age_ms"]["p50"], g2["link"]["probe_round_trip_ms"]["p50"]
    );

    drop(refs);
    drop(watch);
    assert_eq!(vehicle.stop(), 0, "{}", vehicle.log());
    let v = stats_of(&tmp.path().join("v"), "bridge");
    let vehicle_end = &v["vehicle"];
    assert!(vehicle_end["commands_passed"].as_u64().unwrap() > 0, "{v}");
    eprintln!(
        "loopback: command age at the vehicle p50 {} ms p99 {} ms (judged), same clock p50 {} ms p99 {} ms",
        vehicle_end["command_age_ms"]["p50"],
        vehicle_end["command_age_ms"]["p99"],
        vehicle_end["command_age_same_clock_ms"]["p50"],
        vehicle_end["command_age_same_clock_ms"]["p99"],
    );
    // The restarted ground is a new session: nothing of the old one passed
    // after it, and the cloud stayed within its budget.
    let budget = v["config"]["cloud_budget_bytes_per_s"].as_f64().unwrap();
    let used = vehicle_end["cloud_bytes_per_s"].as_f64().unwrap();
    assert!(
        used > 0.0 && used <= budget,
        "cloud {used} B/s of a {budget} B/s budget"
    );
    eprintln!(
        "cloud telemetry {:.1} kB/s of a {:.0} kB/s budget",
        used / 1e3,
        budget / 1e3
    );
    vehicle.assert_no_survivor();
    ground.assert_no_survivor();
    ground2.assert_no_survivor();
}

/// The same pair through a bad radio link (`sepf link-proxy`: 50 ms
/// delay, ±20 ms jitter, 5 % of chunks paying a 200 ms retransmission, a
/// 2 s fade every 10 s), then the link blocked for good.
#[test]
fn through_a_bad_link_commands_are_judged_by_their_stamp_and_a_blocked_link_brakes() {
    let _serial = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let vehicle_port = free_port();
    let proxy_port = free_port();
    let vehicle_dom = Domain::new("vbad");
    let ground_dom = Domain::new("gbad");
    let ground_file = ground_stack(tmp.path(), &format!("tcp/127.0.0.1:{proxy_port}"));
    let (mut vehicle, watch, refs) = start_vehicle(tmp.path(), vehicle_port, &vehicle_dom);

    // Mid-way between two fades (8-10, 18-20, 28-30 s, ...).
    const CUT_AT_S: f64 = 35.0;
    let proxy_log = std::fs::File::create(tmp.path().join("proxy.log")).unwrap();
    let mut proxy = sepf_system_tests::sepf()
        .args(["link-proxy", "--listen"])
        .arg(format!("127.0.0.1:{proxy_port}"))
        .arg("--to")
        .arg(format!("127.0.0.1:{vehicle_port}"))
        .args(["--delay-ms", "50", "--jitter-ms", "20", "--loss", "0.05"])
        .args(["--fade-every-s", "10", "--fade-s", "2"])
        .args(["--cut-at-s", &CUT_AT_S.to_string()])
        .stderr(proxy_log)
        .spawn()
        .unwrap();
    let proxy_start_ns = monotonic_ns();
    let cut_ns = proxy_start_ns + (CUT_AT_S * 1e9) as u64;

    let mut ground = LiveUp::spawn(Some(&ground_file), &ground_dom, &tmp.path().join("g"), &[]);
    assert!(
        ground.wait_ready(&["bridge", "operator"], Duration::from_secs(60)),
        "{}",
        ground.log()
    );
    let mut got = Vec::new();
    assert!(
        collect(&refs, Duration::from_secs(30), &mut got, |g| g
            .iter()
            .any(|(_, r)| flying(r))),
        "the vehicle never flew through the bad link\n{}\n{}",
        vehicle.log(),
        ground.log()
    );
    // Until the cut: flying, braking in the fades, flying again after them.
    let until_cut = Duration::from_nanos(cut_ns.saturating_sub(monotonic_ns()));
    collect(&refs, until_cut, &mut got, |_| false);
    let before_cut: Vec<&VelocityReference> = got
        .iter()
        .filter(|(at, _)| *at < cut_ns)
        .map(|(_, r)| r)
        .collect();
    let recoveries = before_cut
        .windows(2)
        .filter(|w| no_command(w[0]) && w[1].status() == Ok(ReferenceStatus::Ok))
        .count();
    assert!(
        recoveries >= 1,
        "no fade braked the vehicle and let it fly again ({} references before the cut)",
        before_cut.len()
    );
    for r in before_cut.iter().filter(|r| no_command(r)) {
        // The filter ran without the pilot: v_in = 0, v_ref = -v_ca (only
        // the push away from what is near, no drift).
        assert_eq!(r.v_in, [0.0; 3], "a timed-out command still used");
        assert_eq!(r.v_ref, r.v_ca.map(|c| -c));
    }
    // After the cut: braked, and braked it stays.
    let mut after = Vec::new();
    assert!(
        collect(&refs, Duration::from_secs(30), &mut after, |g| g
            .iter()
            .filter(|(_, r)| no_command(r))
            .count()
            >= 60),
        "the vehicle kept flying with the link blocked"
    );
    let brake_at = after.iter().position(|(_, r)| no_command(r)).unwrap();
    assert!(
        after[brake_at..]
            .iter()
            .all(|(_, r)| no_command(r) && r.v_in == [0.0; 3]),
        "a command was flown after the link was blocked"
    );
    eprintln!(
        "bad link: link blocked -> NoCommand (v_in = 0) after {:.0} ms; {recoveries} fades braked and recovered",
        (after[brake_at].1.stamp_published_ns.saturating_sub(cut_ns)) as f64 / 1e6
    );
    let _ = proxy.kill();
    let _ = proxy.wait();
    drop(refs);
    drop(watch);
    assert_eq!(ground.stop(), 0, "{}", ground.log());
    assert_eq!(vehicle.stop(), 0, "{}", vehicle.log());
    let v = stats_of(&tmp.path().join("v"), "bridge");
    let end = &v["vehicle"];
    // What a fade held back arrived late and was refused by its stamp.
    assert!(
        end["commands_refused"]["late"].as_u64().unwrap() > 0,
        "no late command refused: {v}"
    );
    let g = stats_of(&tmp.path().join("g"), "bridge");
    eprintln!(
        "bad link: command age at the vehicle p50 {} ms p99 {} ms (judged), same clock p50 {} ms p99 {} ms; \
         command round trip p50 {} ms p99 {} ms; telemetry age p50 {} ms; refused {}; link downs {}",
        end["command_age_ms"]["p50"],
        end["command_age_ms"]["p99"],
        end["command_age_same_clock_ms"]["p50"],
        end["command_age_same_clock_ms"]["p99"],
        g["ground"]["command_round_trip_ms"]["p50"],
        g["ground"]["command_round_trip_ms"]["p99"],
        g["ground"]["telemetry_age_ms"]["p50"],
        end["commands_refused"],
        v["link"]["downs"],
    );
    vehicle.assert_no_survivor();
    ground.assert_no_survivor();
}

/// Makes a CA (`NAME-ca.pem`) and a certificate for `localhost` signed by
/// it (`NAME.pem`, `NAME.key`) with openssl, as docs/remote-pilot.md shows.
fn certificate(dir: &Path, ca: &str, name: &str) {
    let run = |args: &[&str]| {
        let out = std::process::Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl (Debian's openssl package) runs");
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let ca_pem = format!("{ca}-ca.pem");
    let ca_key = format!("{ca}-ca.key");
    if !dir.join(&ca_pem).exists() {
        run(&[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-days",
            "2",
            "-subj",
            &format!("/CN={ca}-ca"),
            "-keyout",
            &ca_key,
            "-out",
            &ca_pem,
        ]);
    }
    std::fs::write(dir.join("san.ext"), "subjectAltName=DNS:localhost\n").unwrap();
    let (key, csr, pem) = (
        format!("{name}.key"),
        format!("{name}.csr"),
        format!("{name}.pem"),
    );
    run(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        &format!("/CN={name}"),
        "-keyout",
        &key,
        "-out",
        &csr,
    ]);
    run(&[
        "x509",
        "-req",
        "-in",
        &csr,
        "-CA",
        &ca_pem,
        "-CAkey",
        &ca_key,
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        "san.ext",
        "-out",
        &pem,
    ]);
}

/// A Zenoh TLS configuration with mutual authentication.
fn tls_config(dir: &Path, file: &str, trusted_ca: &str, own: &str) -> PathBuf {
    let d = dir.display();
    let text = format!(
        r#"{{
  mode: "peer",
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{ link: {{ tls: {{
    root_ca_certificate: "{d}/{trusted_ca}-ca.pem",
    listen_certificate: "{d}/{own}.pem", listen_private_key: "{d}/{own}.key",
    connect_certificate: "{d}/{own}.pem", connect_private_key: "{d}/{own}.key",
    enable_mtls: true,
  }} }} }},
}}"#
    );
    write(dir, file, &text)
}

/// The vehicle listens on TLS with mutual authentication: a ground bridge
/// with a certificate of another CA, and one speaking plain TCP, get no
/// command through (and see no telemetry); the ground with its own
/// certificate flies.
#[test]
fn the_vehicle_refuses_a_peer_without_the_right_certificate() {
    let _serial = one_at_a_time();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    certificate(dir, "fleet", "vehicle");
    certificate(dir, "fleet", "ground");
    certificate(dir, "rogue", "intruder");
    let vehicle_cfg = tls_config(dir, "vehicle.json5", "fleet", "vehicle");
    let ground_cfg = tls_config(dir, "ground.json5", "fleet", "ground");
    // The intruder trusts the fleet's CA (it can check the vehicle) but
    // holds a certificate the vehicle does not trust.
    let intruder_cfg = tls_config(dir, "intruder.json5", "fleet", "intruder");
    let port = free_port();
    let vehicle_dom = Domain::new("vtls");
    let ground_dom = Domain::new("gtls");

    // The vehicle: its bridge alone, watched on operator/command.
    let watch = NodeContext::new(&vehicle_dom.name, "watch").unwrap();
    let commands = watch.subscriber::<sepf_msgs::OperatorCommand>().unwrap();
    let vehicle_log = dir.join("vehicle.log");
    let mut vehicle = sepf_system_tests::service("sepf-bridge")
        .args(["--domain", &vehicle_dom.name, "--role", "vehicle"])
        .arg("--zenoh-config")
        .arg(&vehicle_cfg)
        .args(["--listen", &format!("tls/localhost:{port}")])
        .stderr(std::fs::File::create(&vehicle_log).unwrap())
        .spawn()
        .unwrap();
    // The ground pilot: a test publisher on the ground domain's
    // operator/command, 50 Hz, deadman held.
    let pilot = NodeContext::new(&ground_dom.name, "pilot").unwrap();
    let out = pilot.publisher::<sepf_msgs::OperatorCommand>().unwrap();
    let publish_for = |d: Duration| {
        let end = Instant::now() + d;
        while Instant::now() < end {
            let _ = out.publish(sepf_msgs::OperatorCommand {
                stamp_taken_ns: monotonic_ns(),
                v_in: [1.0, 0.0, 0.0],
                flags: sepf_msgs::COMMAND_FLAG_VALID,
                ..Default::default()
            });
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    let ground_bridge = |cfg: Option<&Path>, endpoint: &str| {
        let mut c = sepf_system_tests::service("sepf-bridge");
        c.args([
            "--domain",
            &ground_dom.name,
            "--role",
            "ground",
            "--id",
            "gbridge",
        ]);
        if let Some(cfg) = cfg {
            c.arg("--zenoh-config").arg(cfg);
        }
        c.args(["--connect", endpoint])
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let tls_endpoint = format!("tls/localhost:{port}");
    let tcp_endpoint = format!("tcp/127.0.0.1:{port}");
    for (who, cfg, endpoint) in [
        (
            "an intruder with another CA's certificate",
            Some(intruder_cfg.as_path()),
            &tls_endpoint,
        ),
        ("a peer speaking plain TCP", None, &tcp_endpoint),
    ] {
        let mut rogue = ground_bridge(cfg, endpoint);
        publish_for(Duration::from_secs(6));
        let mut passed = 0;
        let _ = commands.for_each(|_| passed += 1);
        kill(rogue.id() as i32, libc::SIGTERM);
        let _ = rogue.wait();
        assert_eq!(
            passed, 0,
            "{who} got {passed} commands through to the vehicle"
        );
    }
    let mut ground = ground_bridge(Some(&ground_cfg), &tls_endpoint);
    let mut passed = 0;
    let deadline = Instant::now() + Duration::from_secs(30);
    while passed < 20 && Instant::now() < deadline {
        publish_for(Duration::from_millis(200));
        let _ = commands.for_each(|c| {
            assert_eq!(c.msg.v_in, [1.0, 0.0, 0.0]);
            passed += 1;
        });
    }
    kill(ground.id() as i32, libc::SIGTERM);
    let _ = ground.wait();
    kill(vehicle.id() as i32, libc::SIGTERM);
    let status = vehicle.wait().unwrap();
    let log = std::fs::read_to_string(&vehicle_log).unwrap_or_default();
    assert!(
        passed >= 20,
        "the ground with the fleet's certificate got {passed} commands through\n{log}"
    );
    assert!(status.success(), "vehicle bridge: {status}\n{log}");
}

//! ROS 2 over `rmw_zenoh`, proved by an outside client: a Python program on
//! the `eclipse-zenoh` wheel with `rosbags`' CDR serialiser plays a ROS 2
//! lidar driver (`examples/python/ros2_lidar_zenoh.py`: `PointCloud2` on
//! rmw_zenoh's key, with its attachment and liveliness tokens) into a real
//! stack whose only obstacle source is that driver, through
//! `sepf-bridge --role ros2`, and reads the filter's reference back as
//! `TwistStamped`. The pilot's command comes from the same program, as
//! `TwistStamped` on a ROS topic: the stack has no other operator.
//!
//! The wheels go into the project-local `.venv/` (made on first use).

use std::path::Path;
use std::time::Duration;

use sepf_system_tests::{free_port, repo_root, Domain, LiveUp};
use serde_json::Value;

const WHEELS: [(&str, &str); 2] = [("eclipse-zenoh", "1.10.2"), ("rosbags", "0.11.9")];

fn stack(dir: &Path, port: u16) -> std::path::PathBuf {
    let scenario = repo_root().join("tests/fixtures/ros2_forward.toml");
    let s = scenario.display();
    let text = format!(
        r#"
name = "ros2"
domain = "placeholder"
[defaults]
health = {{ startup_timeout_ms = 10000, heartbeat_timeout_ms = 2000 }}
[[process]]
id = "dynamics"
bin = "sepf-dynamics"
args = ["--scenario", "{s}"]
critical = true
[[process]]
id = "ros2"
bin = "sepf-bridge"
args = ["--role", "ros2", "--listen", "tcp/127.0.0.1:{port}", "--ros-command-topic", "/sepf/cmd_in"]
after = ["dynamics"]
[[process]]
id = "filter"
bin = "sepf-filter"
args = ["--scenario", "{s}"]
critical = true
after = ["ros2"]
"#
    );
    let p = dir.join("ros2.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_ros2_lidar_on_rmw_zenoh_feeds_the_filter_and_reads_its_reference() {
    let python = sepf_node::testing::python_venv(&repo_root(), &WHEELS);
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let domain = Domain::new("ros2");
    let mut up = LiveUp::spawn(
        Some(&stack(tmp.path(), port)),
        &domain,
        &tmp.path().join("r"),
        &[],
    );
    assert!(
        up.wait_ready(&["dynamics", "ros2", "filter"], Duration::from_secs(60)),
        "{}",
        up.log()
    );
    let out = tmp.path().join("seen.json");
    let run = std::process::Command::new(&python)
        .arg(repo_root().join("examples/python/ros2_lidar_zenoh.py"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--duration", "12", "--near-s", "6"])
        // The pilot too: TwistStamped commands at 1.5 m/s forward.
        .args(["--command-topic", "/sepf/cmd_in", "--command-vx", "1.5"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "the Python driver failed: {}\n{}",
        String::from_utf8_lossy(&run.stderr),
        up.log()
    );
    let seen: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(up.stop(), 0, "{}", up.log());

    let refs = seen["references"].as_array().unwrap();
    let phase = |p: &str| -> Vec<&Value> { refs.iter().filter(|r| r["phase"] == p).collect() };
    let (near, far) = (phase("near"), phase("far"));
    assert!(
        near.len() >= 20 && far.len() >= 20,
        "references read back: {} near, {} far\n{}",
        near.len(),
        far.len(),
        up.log()
    );
    // Every reference is a TwistStamped as rmw_zenoh sends it.
    for r in refs {
        assert_eq!(r["frame_id"], "base_link");
        assert_eq!(r["attachment_len"], 33, "{r}");
        assert_eq!(r["attachment_gid_len_byte"], 16, "{r}");
        let stamp = r["stamp_ns"].as_i64().unwrap();
        let received = r["received_wall_ns"].as_i64().unwrap();
        assert!(stamp <= received && received - stamp < 5_000_000_000, "{r}");
    }
    // The commanded 1.5 m/s: braked with the ROS wall 1.2 m ahead (once
    // the first clouds are in), flown again once it is 15 m away.
    let vx = |v: &[&Value], skip: usize| -> Vec<f64> {
        v.iter()
            .skip(skip)
            .map(|r| r["vx"].as_f64().unwrap())
            .collect()
    };
    let near_vx = vx(&near, near.len() / 3);
    assert!(
        near_vx.iter().all(|&v| v < 0.75),
        "a wall 1.2 m ahead must brake the 1.5 m/s command: {near_vx:?}"
    );
    let far_vx = vx(&far, far.len() / 3);
    assert!(
        far_vx.iter().all(|&v| v > 1.4),
        "with the wall 15 m away the command is flown: {far_vx:?}"
    );
    // The bridge declared itself as rmw_zenoh does.
    let tokens: Vec<&str> = seen["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t.as_str())
        .collect();
    let has = |kind: &str, topic: &str, ty: &str| {
        tokens.iter().any(|t| {
            t.starts_with("@ros2_lv/0/")
                && t.contains(&format!("/{kind}/%/%/sepf_bridge/{topic}/{ty}/"))
        })
    };
    assert!(
        has(
            "MP",
            "%sepf%v_ref",
            "geometry_msgs::msg::dds_::TwistStamped_"
        ),
        "{tokens:?}"
    );
    assert!(
        has("MS", "%points", "sensor_msgs::msg::dds_::PointCloud2_"),
        "{tokens:?}"
    );
    let stats_dir = tmp.path().join("r/stats");
    let stats: Value = std::fs::read_dir(&stats_dir)
        .unwrap()
        .flatten()
        .map(|e| {
            serde_json::from_str::<Value>(&std::fs::read_to_string(e.path()).unwrap()).unwrap()
        })
        .find(|v| v["id"] == "ros2")
        .expect("the gateway's stats");
    let ros = &stats["ros2"];
    assert!(ros["clouds_published"].as_u64().unwrap() >= 50, "{stats}");
    assert_eq!(ros["stamp_unset"], 0, "{stats}");
    assert!(ros["commands_in"].as_u64().unwrap() >= 100, "{stats}");
    assert_eq!(ros["commands_refused"], 0, "{stats}");
    eprintln!(
        "ros2: {} clouds in, {} published, {} references out; near vx max {:.3}, far vx min {:.3}",
        ros["clouds_in"],
        ros["clouds_published"],
        ros["references_out"],
        near_vx.iter().cloned().fold(f64::MIN, f64::max),
        far_vx.iter().cloned().fold(f64::MAX, f64::min),
    );
}

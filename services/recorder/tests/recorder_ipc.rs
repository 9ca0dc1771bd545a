//! The `sepf-recorder` binary over real iceoryx2 under a fresh domain: the
//! test publishes on every topic, and reads the MCAP file back with the
//! `mcap` crate's readers, comparing each message with the bytes published.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use sepf_msgs::{monotonic_ns, CloudHeader, OperatorCommand, Point, VehicleState, FRAME_BODY_FLU};
use sepf_node::testing::{poll, ServiceProcess, TestDomain};
use sepf_node::NodeContext;
use sepf_recorder::channels::{header_bytes, payload_bytes, point_bytes, CLOUD_SCHEMA_NAME};

const BIN: &str = env!("CARGO_BIN_EXE_sepf-recorder");

/// The cloud of `seq`: a wall whose x moves with seq, so every cloud differs.
fn cloud_points(seq: u64) -> Vec<Point> {
    (0..500)
        .map(|i| Point::new(2.0 + seq as f32 * 0.01, -1.0 + i as f32 * 0.004, 0.25))
        .collect()
}

fn spawn_recorder(
    domain: &TestDomain,
    output: &Path,
    stats: &Path,
    extra: &[&str],
) -> ServiceProcess {
    let mut args = vec![
        "--domain",
        &domain.name,
        "--id",
        "recorder",
        "--output",
        output.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let recorder =
        ServiceProcess::spawn(BIN, &args, &[("SEPF_STATS_DIR", stats.to_str().unwrap())]);
    recorder.wait_for_log("ready", Duration::from_secs(20));
    recorder
}

/// What the test published: topic → seq → the exact bytes.
type Published = BTreeMap<&'static str, BTreeMap<u64, Vec<u8>>>;

/// Publishes `rounds` of one cloud, one command and one state, paced so the
/// recorder's subscriber buffers (1 cloud, 8 of the others) keep up.
fn publish(ctx: &NodeContext, rounds: u64, published: &mut Published, between: impl Fn(u64)) {
    let clouds = ctx.cloud_publisher(1000).unwrap();
    let commands = ctx.publisher::<OperatorCommand>().unwrap();
    let states = ctx.publisher::<VehicleState>().unwrap();
    for round in 0..rounds {
        let now = monotonic_ns();
        let points = cloud_points(round);
        let header = CloudHeader {
            stamp_taken_ns: now,
            num_points: points.len() as u32,
            frame: FRAME_BODY_FLU,
            ..Default::default()
        };
        let seq = clouds
            .publish_from_fn(header, points.len(), |i| points[i])
            .unwrap();
        let cmd = OperatorCommand {
            stamp_taken_ns: now,
            v_in: [1.0, 0.0, round as f32 * 0.5],
            flags: sepf_msgs::COMMAND_FLAG_VALID,
            ..Default::default()
        };
        commands.publish(cmd).unwrap();
        let state = VehicleState {
            stamp_taken_ns: now,
            position: [round as f64, 2.0, 1.5],
            orientation: [0.0, 0.0, 0.0, 1.0],
            clearance_m: f32::NAN,
            reference_seq: sepf_msgs::NO_SEQ,
            ..Default::default()
        };
        states.publish(state).unwrap();
        // The publishers stamp seq and stamp_published_ns: rebuild what went
        // out from the seq (the recorder must have exactly these bytes but
        // the published stamp, which is compared by the recorded messages'
        // own field further down).
        published.entry("sensor/points").or_default().insert(seq, {
            let mut b = header_bytes(&header).to_vec();
            b.extend_from_slice(point_bytes(&points));
            b
        });
        published
            .entry("operator/command")
            .or_default()
            .insert(round, payload_bytes(&cmd).to_vec());
        published
            .entry("vehicle/state")
            .or_default()
            .insert(round, payload_bytes(&state).to_vec());
        between(round);
    }
}

/// Equal apart from `seq` (0..8) and `stamp_published_ns` (16..24), which
/// the publisher sets; `seq` must be the expected one.
fn assert_same_payload(topic: &str, seq: u64, recorded: &[u8], sent: &[u8]) {
    assert_eq!(recorded.len(), sent.len(), "{topic} seq {seq}: length");
    assert_eq!(&recorded[0..8], &seq.to_le_bytes(), "{topic}: seq field");
    assert_eq!(
        &recorded[8..16],
        &sent[8..16],
        "{topic} seq {seq}: stamp_taken_ns"
    );
    assert!(
        recorded[24..] == sent[24..],
        "{topic} seq {seq}: payload differs"
    );
}

fn read_stats(dir: &Path) -> serde_json::Value {
    let entry = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .find(|e| e.file_name().to_string_lossy().starts_with("recorder."))
        .expect("the recorder's stats file");
    serde_json::from_str(&std::fs::read_to_string(entry.path()).unwrap()).unwrap()
}

#[test]
fn every_sample_is_recorded_as_its_contract_bytes() {
    let domain = TestDomain::new("rec");
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("flight.mcap");
    let params = dir.path().join("params.toml");
    std::fs::write(&params, "n = 4.0\n").unwrap();
    let mut recorder = spawn_recorder(
        &domain,
        &output,
        dir.path(),
        &[
            "--attach",
            params.to_str().unwrap(),
            "--meta",
            "filter.scenario=builtin:demo_room",
        ],
    );
    let ctx = NodeContext::new(&domain.name, "test").unwrap();
    let mut published = Published::new();
    publish(&ctx, 40, &mut published, |_| {
        std::thread::sleep(Duration::from_millis(5))
    });
    // Everything sent is received before the stop: the recorder's heartbeat
    // counts what it received; wait until it has all 40 of each.
    let health = ctx.subscriber::<sepf_msgs::Heartbeat>().unwrap();
    let all_in = poll(Duration::from_secs(20), || {
        let mut done = None;
        let _ = health.for_each(|r| {
            if r.msg.process_id_str() == Some("recorder")
                && r.msg.received[..3].iter().all(|&n| n >= 40)
            {
                done = Some(());
            }
        });
        done
    });
    recorder.signal(libc::SIGTERM);
    let status = recorder.wait(Duration::from_secs(20));
    assert!(status.success(), "{status:?}\n{}", recorder.log());
    let stats = read_stats(dir.path());
    assert_eq!(stats["finished"], true, "{stats}");

    let bytes = std::fs::read(&output).unwrap();
    // A clean file has its summary: channels, schemas and counts.
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let counts = &summary.stats.as_ref().unwrap().channel_message_counts;
    let mut recorded: BTreeMap<String, u64> = BTreeMap::new();
    let mut foxglove: BTreeMap<String, (u64, String)> = BTreeMap::new();
    for (id, channel) in &summary.channels {
        let n = counts.get(id).copied().unwrap_or(0);
        if channel.message_encoding != "sepf-contract" {
            let schema = channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            foxglove.insert(channel.topic.clone(), (n, schema));
            continue;
        }
        recorded.insert(channel.topic.clone(), n);
        let schema = channel.schema.as_ref().unwrap();
        let want = match channel.topic.as_str() {
            "sensor/points" => CLOUD_SCHEMA_NAME,
            "operator/command" => "sepf.OperatorCommand.v1",
            "vehicle/state" => "sepf.VehicleState.v1",
            "filter/reference" => "sepf.VelocityReference.v1",
            "stack/health" => "sepf.Heartbeat.v1",
            other => panic!("unexpected channel {other}"),
        };
        assert_eq!(schema.name, want);
    }
    assert_eq!(recorded.len(), 5, "one contract channel per topic");
    // Beside them, each sample's Foxglove messages (crates/foxglove).
    for (contract, viewer, schema) in [
        ("sensor/points", "/sepf/cloud/0", "foxglove.PointCloud"),
        ("vehicle/state", "/tf", "foxglove.FrameTransforms"),
        ("vehicle/state", "/sepf/vehicle", "sepf.VehicleState.json"),
        (
            "operator/command",
            "/sepf/command",
            "sepf.OperatorCommand.json",
        ),
    ] {
        let (n, name) = foxglove.get(viewer).cloned().unwrap_or_default();
        assert_eq!(
            n, recorded[contract],
            "{viewer} vs {contract}: {foxglove:?}"
        );
        assert_eq!(name, schema, "{viewer}");
    }
    assert_eq!(
        stats["foxglove_written"].as_u64(),
        Some(foxglove.values().map(|(n, _)| n).sum::<u64>()),
        "{stats}"
    );
    for (topic, n) in &recorded {
        assert_eq!(
            stats["topics"][topic]["recorded"].as_u64(),
            Some(*n),
            "{topic}: summary vs stats"
        );
    }
    if all_in.is_some() {
        for topic in ["sensor/points", "operator/command", "vehicle/state"] {
            assert_eq!(recorded[topic], 40, "{topic}: {stats}");
        }
    }

    // Every message is what was published, bit for bit.
    let mut seen = 0;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let topic = message.channel.topic.as_str();
        let Some(sent) = published.get(topic) else {
            continue;
        };
        let seq = u64::from_le_bytes(message.data[0..8].try_into().unwrap());
        assert_eq!(message.sequence, seq as u32);
        assert_same_payload(topic, seq, &message.data, &sent[&seq]);
        assert_eq!(
            message.publish_time,
            u64::from_le_bytes(message.data[16..24].try_into().unwrap())
        );
        seen += 1;
    }
    assert!(seen >= 3, "messages compared: {seen}");

    // The parameters are kept: the file as an attachment, the metadata.
    let attachment = &summary.attachment_indexes[0];
    assert!(attachment.name.ends_with("params.toml"));
    let attached = mcap::read::attachment(&bytes, attachment).unwrap();
    assert_eq!(&*attached.data, b"n = 4.0\n");
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.name, "sepf.recording");
    assert_eq!(meta.metadata["filter.scenario"], "builtin:demo_room");
    assert_eq!(meta.metadata["domain"], domain.name);
}

#[test]
fn a_sigkilled_recorder_leaves_a_file_readable_up_to_its_last_chunk() {
    let domain = TestDomain::new("reck");
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("killed.mcap");
    // Short chunks, so a few are finished while the test publishes.
    let mut recorder = spawn_recorder(&domain, &output, dir.path(), &["--chunk-ms", "50"]);
    let ctx = NodeContext::new(&domain.name, "test").unwrap();
    let header_len = std::fs::metadata(&output).unwrap().len();
    let mut published = Published::new();
    // Half way, wait until chunks have reached the file; then publish the
    // rest and kill the recorder at once, most likely mid-chunk.
    publish(&ctx, 400, &mut published, |round| {
        std::thread::sleep(Duration::from_millis(2));
        if round == 200 {
            poll(Duration::from_secs(20), || {
                (std::fs::metadata(&output).unwrap().len() > header_len).then_some(())
            })
            .expect("chunks written");
        }
    });
    recorder.signal(libc::SIGKILL);
    let status = recorder.wait(Duration::from_secs(20));
    assert!(!status.success());

    let bytes = std::fs::read(&output).unwrap();
    assert!(
        mcap::Summary::read(&bytes).map_or(true, |s| s.is_none()),
        "no summary"
    );
    // Read linearly from the start, as every reader does without a summary;
    // the end is a cut record, an error after the last finished chunk.
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let mut read = 0;
    let mut clouds = 0;
    for message in mcap::MessageStream::new_with_options(&bytes, options).unwrap() {
        let Ok(message) = message else { break };
        let topic = message.channel.topic.as_str();
        if let Some(sent) = published.get(topic) {
            let seq = u64::from_le_bytes(message.data[0..8].try_into().unwrap());
            assert_same_payload(topic, seq, &message.data, &sent[&seq]);
            clouds += usize::from(topic == "sensor/points");
        }
        read += 1;
    }
    assert!(
        read > 0 && clouds > 0,
        "read {read} messages, {clouds} clouds"
    );
    // Let a Python reader check the same file when one is asked for.
    if let Ok(keep) = std::env::var("SEPF_RECORDER_KEEP_KILLED") {
        std::fs::copy(&output, keep).unwrap();
    }
}

#[test]
fn a_write_error_stops_the_recorder_with_the_file_and_the_cause() {
    let domain = TestDomain::new("recf");
    let dir = tempfile::tempdir().unwrap();
    // /dev/full: every write fails with ENOSPC, as on a full disk.
    let mut recorder = ServiceProcess::spawn(
        BIN,
        &["--domain", &domain.name, "--output", "/dev/full"],
        &[("SEPF_STATS_DIR", dir.path().to_str().unwrap())],
    );
    let status = recorder.wait(Duration::from_secs(20));
    assert_eq!(status.code(), Some(1), "{}", recorder.log());
    let log = recorder.log();
    assert!(
        log.contains("recording stopped: /dev/full:") && log.contains("No space left on device"),
        "{log}"
    );
}

//! Pins the contract: a failing test here means a peer in another language
//! would read garbage. Change the layout only together with the type name's
//! version and CONTRACT.md.

use super::*;
use core::mem::{align_of, offset_of, size_of};
use iceoryx2::prelude::ZeroCopySend;

fn type_name_of<T: ZeroCopySend>() -> &'static str {
    // SAFETY: reading the name has no preconditions; the trait marks it
    // unsafe only because implementers must keep layouts in sync.
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// Asserts size, alignment and each `field => offset`, and that the listed
/// fields tile the struct with no implicit padding (each field ends where the
/// next begins, the last ends at the size).
macro_rules! pin_layout {
    ($ty:ty, size $size:expr, align $align:expr, { $($field:ident : $fty:ty => $off:expr),+ $(,)? }) => {{
        assert_eq!(size_of::<$ty>(), $size, "size of {}", stringify!($ty));
        assert_eq!(align_of::<$ty>(), $align, "alignment of {}", stringify!($ty));
        let mut end = 0usize;
        $(
            assert_eq!(offset_of!($ty, $field), $off, "offset of {}::{}", stringify!($ty), stringify!($field));
            assert_eq!(offset_of!($ty, $field), end, "implicit padding before {}::{}", stringify!($ty), stringify!($field));
            end = $off + size_of::<$fty>();
        )+
        assert_eq!(end, $size, "implicit padding at the end of {}", stringify!($ty));
    }};
}

#[test]
fn point_layout_and_name() {
    pin_layout!(Point, size 12, align 4, { x: f32 => 0, y: f32 => 4, z: f32 => 8 });
    assert_eq!(type_name_of::<Point>(), "sepf.Point.v1");
}

#[test]
fn cloud_header_layout_and_name() {
    pin_layout!(CloudHeader, size 40, align 8, {
        seq: u64 => 0,
        stamp_taken_ns: u64 => 8,
        stamp_published_ns: u64 => 16,
        num_points: u32 => 24,
        sensor_id: u32 => 28,
        frame: u32 => 32,
        flags: u32 => 36,
    });
    assert_eq!(type_name_of::<CloudHeader>(), "sepf.CloudHeader.v1");
}

#[test]
fn operator_command_layout_and_name() {
    pin_layout!(OperatorCommand, size 48, align 8, {
        seq: u64 => 0,
        stamp_taken_ns: u64 => 8,
        stamp_published_ns: u64 => 16,
        v_in: [f32; 3] => 24,
        yaw_rate: f32 => 36,
        flags: u32 => 40,
        _reserved: u32 => 44,
    });
    assert_eq!(type_name_of::<OperatorCommand>(), "sepf.OperatorCommand.v1");
}

#[test]
fn vehicle_state_layout_and_name() {
    pin_layout!(VehicleState, size 96, align 8, {
        seq: u64 => 0,
        stamp_taken_ns: u64 => 8,
        stamp_published_ns: u64 => 16,
        position: [f64; 3] => 24,
        orientation: [f32; 4] => 48,
        velocity_body: [f32; 3] => 64,
        yaw_rate: f32 => 76,
        clearance_m: f32 => 80,
        flags: u32 => 84,
        reference_seq: u64 => 88,
    });
    assert_eq!(type_name_of::<VehicleState>(), "sepf.VehicleState.v1");
}

#[test]
fn velocity_reference_layout_and_name() {
    pin_layout!(VelocityReference, size 184, align 8, {
        seq: u64 => 0,
        stamp_taken_ns: u64 => 8,
        stamp_published_ns: u64 => 16,
        cloud_seq: u64 => 24,
        cloud_stamp_taken_ns: u64 => 32,
        cloud_stamp_published_ns: u64 => 40,
        cloud_received_ns: u64 => 48,
        command_seq: u64 => 56,
        state_seq: u64 => 64,
        v_ref: [f32; 3] => 72,
        v_ca: [f32; 3] => 84,
        v_in: [f32; 3] => 96,
        yaw_rate: f32 => 108,
        compute_ns: u32 => 112,
        status: u32 => 116,
        flags: u32 => 120,
        points_used: u32 => 124,
        points_skipped: u32 => 128,
        skipped_nonfinite: u32 => 132,
        skipped_far: u32 => 136,
        skipped_origin: u32 => 140,
        points_active: u32 => 144,
        points_truncated: u32 => 148,
        nearest_distance_m: f32 => 152,
        limiting_direction: [f32; 3] => 156,
        limiting_strength: f32 => 168,
        d_min_m: f32 => 172,
        limiting_sepf: u32 => 176,
        _reserved: u32 => 180,
    });
    assert_eq!(
        type_name_of::<VelocityReference>(),
        "sepf.VelocityReference.v1"
    );
}

#[test]
fn heartbeat_layout_and_name() {
    pin_layout!(Heartbeat, size 208, align 8, {
        seq: u64 => 0,
        stamp_taken_ns: u64 => 8,
        stamp_published_ns: u64 => 16,
        loop_count: u64 => 24,
        received: [u64; 8] => 32,
        lost: [u64; 8] => 96,
        pid: u32 => 160,
        state: u32 => 164,
        process_id: [u8; 32] => 168,
        flags: u32 => 200,
        _reserved: u32 => 204,
    });
    assert_eq!(type_name_of::<Heartbeat>(), "sepf.Heartbeat.v1");
}

#[test]
fn topic_table_matches_the_types() {
    assert_eq!(SENSOR_POINTS.payload_type_name, type_name_of::<Point>());
    assert_eq!(
        SENSOR_POINTS.user_header_type_name,
        Some(type_name_of::<CloudHeader>())
    );
    assert_eq!(
        OPERATOR_COMMAND.payload_type_name,
        type_name_of::<OperatorCommand>()
    );
    assert_eq!(
        VEHICLE_STATE.payload_type_name,
        type_name_of::<VehicleState>()
    );
    assert_eq!(
        FILTER_REFERENCE.payload_type_name,
        type_name_of::<VelocityReference>()
    );
    assert_eq!(STACK_HEALTH.payload_type_name, type_name_of::<Heartbeat>());
    const { assert!(SENSOR_POINTS.is_slice) };
    for topic in &TOPICS[1..] {
        assert!(!topic.is_slice, "{}", topic.service);
        assert_eq!(topic.user_header_type_name, None, "{}", topic.service);
    }
}

#[test]
fn topic_names_and_indices_are_pinned() {
    let expected = [
        ("sensor/points", "sensor/points/event"),
        ("operator/command", "operator/command/event"),
        ("vehicle/state", "vehicle/state/event"),
        ("filter/reference", "filter/reference/event"),
        ("stack/health", "stack/health/event"),
    ];
    assert_eq!(TopicId::ALL.len(), TOPICS.len());
    for (i, id) in TopicId::ALL.iter().enumerate() {
        assert_eq!(id.index(), i);
        assert_eq!(id.topic().id, *id);
        assert_eq!((id.topic().service, id.topic().event_service), expected[i]);
        assert_eq!(
            id.topic().event_service,
            format!("{}/event", id.topic().service)
        );
    }
    const { assert!(TOPICS.len() <= HEARTBEAT_TOPIC_SLOTS) };
}

#[test]
fn qos_is_consistent() {
    for topic in &TOPICS {
        let q = topic.pubsub;
        // Every topic is latest-wins: a publisher never blocks on a slow
        // subscriber, loss shows as a seq gap.
        assert!(q.enable_safe_overflow, "{}", topic.service);
        assert!(q.history_size <= q.subscriber_max_buffer_size);
        assert!(q.subscriber_max_buffer_size >= 1 && q.subscriber_max_borrowed_samples >= 1);
        assert_eq!(
            topic.event.max_notifiers, q.max_publishers,
            "{}",
            topic.service
        );
        assert_eq!(
            topic.event.max_listeners, q.max_subscribers,
            "{}",
            topic.service
        );
        assert_eq!(topic.event.max_nodes, q.max_nodes, "{}", topic.service);
        assert!(topic.event.notifier_dead_event <= topic.event.event_id_max_value);
        assert_ne!(topic.event.notifier_dead_event, EVENT_ID_SAMPLE);
    }
    // The spec: sensor/points is latest wins with buffer 1.
    assert_eq!(SENSOR_POINTS.pubsub.subscriber_max_buffer_size, 1);
    assert_eq!(SENSOR_POINTS.pubsub.history_size, 0);
}

#[test]
fn reference_status_round_trips_and_brakes() {
    for raw in 0..8u32 {
        let status = ReferenceStatus::try_from(raw).expect("known status");
        assert_eq!(u32::from(status), raw);
    }
    assert_eq!(ReferenceStatus::try_from(8), Err(8));
    assert!(!ReferenceStatus::Ok.is_braking());
    assert!(!ReferenceStatus::NoCommand.is_braking());
    for s in [
        ReferenceStatus::NoCloud,
        ReferenceStatus::StaleCloud,
        ReferenceStatus::InvalidInput,
        ReferenceStatus::NoState,
        ReferenceStatus::StaleState,
        ReferenceStatus::SecondProducer,
    ] {
        assert!(s.is_braking(), "{s:?}");
    }
    let reference = VelocityReference {
        status: ReferenceStatus::StaleCloud.into(),
        ..Default::default()
    };
    assert_eq!(reference.status(), Ok(ReferenceStatus::StaleCloud));
}

#[test]
fn heartbeat_state_and_process_id() {
    assert_eq!(HeartbeatState::try_from(1), Ok(HeartbeatState::Ready));
    assert_eq!(HeartbeatState::try_from(3), Err(3));
    let id = encode_process_id("filter").expect("fits");
    assert_eq!(&id[..6], b"filter");
    assert!(id[6..].iter().all(|&b| b == 0));
    let beat = Heartbeat {
        process_id: id,
        state: HeartbeatState::Stopping as u32,
        ..Default::default()
    };
    assert_eq!(beat.process_id_str(), Some("filter"));
    assert_eq!(beat.state(), Ok(HeartbeatState::Stopping));
    let full = encode_process_id(&"x".repeat(32)).expect("32 bytes fit");
    assert_eq!(
        Heartbeat {
            process_id: full,
            ..Default::default()
        }
        .process_id_str()
        .map(str::len),
        Some(32)
    );
    assert_eq!(encode_process_id(&"x".repeat(33)), None);
    assert_eq!(encode_process_id("a\0b"), None);
}

#[test]
fn monotonic_clock_advances() {
    let a = monotonic_ns();
    std::thread::sleep(std::time::Duration::from_millis(2));
    let b = monotonic_ns();
    assert!(b >= a + 2_000_000, "{a} -> {b}");
}

#[test]
fn point_converts_to_and_from_glam() {
    let p = Point::new(1.0, -2.0, 3.5);
    let v: glam::Vec3 = p.into();
    assert_eq!(v, glam::Vec3::new(1.0, -2.0, 3.5));
    assert_eq!(Point::from(v), p);
    let cmd = OperatorCommand {
        v_in: [0.5, 0.25, -1.0],
        flags: COMMAND_FLAG_VALID,
        ..Default::default()
    };
    assert!(cmd.is_valid());
    assert_eq!(cmd.v_in_vec3(), glam::Vec3::new(0.5, 0.25, -1.0));
    assert!(!OperatorCommand::default().is_valid());
}

#[test]
fn domain_rule() {
    assert_eq!(iceoryx2_prefix("sepf_demo").as_deref(), Ok("sepf_demo."));
    assert_eq!(validate_domain(""), Err(DomainError::Empty));
    assert_eq!(
        validate_domain("a.b"),
        Err(DomainError::InvalidCharacter('.'))
    );
    assert_eq!(
        validate_domain("a/b"),
        Err(DomainError::InvalidCharacter('/'))
    );
    assert_eq!(
        validate_domain(&"a".repeat(DOMAIN_MAX_LEN + 1)),
        Err(DomainError::TooLong(DOMAIN_MAX_LEN + 1))
    );
    assert!(validate_domain(&"a".repeat(DOMAIN_MAX_LEN)).is_ok());
    // No domain's prefix is a prefix of another domain's prefix.
    let a = iceoryx2_prefix("demo").unwrap();
    let b = iceoryx2_prefix("demo2").unwrap();
    assert!(!b.starts_with(&a));
}

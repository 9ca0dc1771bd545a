//! Real iceoryx2, no mocks: two nodes in one process under a fresh domain.

use iceoryx2::prelude::ZeroCopySend;
use sepf_msgs::{
    CloudHeader, Heartbeat, OperatorCommand, Point, VehicleState, VelocityReference,
    COMMAND_FLAG_VALID, NO_SEQ,
};
use sepf_node::testing::TestDomain;
use sepf_node::{Message, NodeContext, SeqEvent, SeqStats};

fn two_nodes(domain: &TestDomain) -> (NodeContext, NodeContext) {
    (
        NodeContext::new(&domain.name, "pub").expect("publisher node"),
        NodeContext::new(&domain.name, "sub").expect("subscriber node"),
    )
}

#[test]
fn cloud_slice_round_trips_with_header() {
    let domain = TestDomain::new("cloud");
    let (a, b) = two_nodes(&domain);
    let publisher = a.cloud_publisher(4096).unwrap();
    let subscriber = b.cloud_subscriber().unwrap();
    assert!(subscriber.take_latest().unwrap().is_none());

    let points: Vec<Point> = (0..3000)
        .map(|i| Point::new(i as f32, -(i as f32) * 0.5, 1.0 + i as f32 * 1e-3))
        .collect();
    let header = CloudHeader {
        stamp_taken_ns: 123,
        sensor_id: 7,
        ..Default::default()
    };
    assert_eq!(publisher.publish_from_slice(header, &points).unwrap(), 0);

    let cloud = subscriber.take_latest().unwrap().expect("a cloud");
    assert_eq!(cloud.points(), &points[..]);
    let h = *cloud.header();
    assert_eq!((h.seq, h.num_points, h.sensor_id), (0, 3000, 7));
    assert_eq!(h.stamp_taken_ns, 123);
    assert!(h.stamp_published_ns > 0 && cloud.received_ns() >= h.stamp_published_ns);
    assert_eq!(cloud.seq_event(), SeqEvent::First);
    drop(cloud);

    // Generated in place, and longer than the configured max (PowerOfTwo
    // grows the segment rather than failing).
    assert_eq!(
        publisher
            .publish_from_fn(header, 5000, |i| Point::new(i as f32, 0.0, 0.0))
            .unwrap(),
        1
    );
    let cloud = subscriber.take_latest().unwrap().expect("second cloud");
    assert_eq!(cloud.points().len(), 5000);
    assert_eq!(cloud.points()[4999], Point::new(4999.0, 0.0, 0.0));
    assert_eq!(cloud.header().num_points, 5000);
    assert_eq!(cloud.seq_event(), SeqEvent::InOrder);
}

#[test]
fn cloud_topic_is_latest_wins() {
    let domain = TestDomain::new("latest");
    let (a, b) = two_nodes(&domain);
    let publisher = a.cloud_publisher(16).unwrap();
    let subscriber = b.cloud_subscriber().unwrap();
    for seq in 0..5u64 {
        publisher
            .publish_from_fn(CloudHeader::default(), 4, |_| {
                Point::new(seq as f32, 0.0, 0.0)
            })
            .unwrap();
    }
    let cloud = subscriber.take_latest().unwrap().expect("newest cloud");
    assert_eq!(cloud.header().seq, 4, "buffer 1 keeps only the newest");
    assert_eq!(cloud.points()[0].x, 4.0);
    assert!(subscriber.take_latest().unwrap().is_none());
    drop(cloud);
    // The first one seen is seq 4: nothing counted lost yet.
    publisher
        .publish_from_fn(CloudHeader::default(), 4, |_| Point::default())
        .unwrap();
    publisher
        .publish_from_fn(CloudHeader::default(), 4, |_| Point::default())
        .unwrap();
    let cloud = subscriber.take_latest().unwrap().unwrap();
    assert_eq!(cloud.header().seq, 6);
    assert_eq!(subscriber.stats().lost, 1, "seq 5 was overwritten");
}

fn round_trip<T: Message + PartialEq>(a: &NodeContext, b: &NodeContext, mut msg: T) {
    let publisher = a.publisher::<T>().unwrap();
    let subscriber = b.subscriber::<T>().unwrap();
    let seq = publisher.publish(msg).unwrap();
    assert_eq!(seq, 0);
    let received = subscriber.take_latest().unwrap().expect("a sample");
    assert_eq!(received.msg.seq(), 0);
    // The publisher set seq and stamp_published_ns; the rest is as sent.
    msg.stamp(0, 0);
    let mut got = received.msg;
    got.stamp(0, 0);
    assert_eq!(got, msg, "{}", T::TOPIC.service);
    assert_eq!(publisher.publish(msg).unwrap(), 1);
    assert_eq!(subscriber.take_latest().unwrap().unwrap().msg.seq(), 1);
    assert_eq!(
        subscriber.stats(),
        SeqStats {
            received: 2,
            ..Default::default()
        }
    );
}

#[test]
fn every_message_type_round_trips() {
    let domain = TestDomain::new("types");
    let (a, b) = two_nodes(&domain);
    round_trip(
        &a,
        &b,
        OperatorCommand {
            stamp_taken_ns: 11,
            v_in: [1.0, -0.5, 0.25],
            yaw_rate: 0.3,
            flags: COMMAND_FLAG_VALID,
            ..Default::default()
        },
    );
    round_trip(
        &a,
        &b,
        VehicleState {
            stamp_taken_ns: 12,
            position: [1e6 + 0.001, -2.0, 1.5],
            orientation: [0.0, 0.0, 0.382_683_4, 0.923_879_5],
            velocity_body: [1.0, 0.0, -0.1],
            yaw_rate: -0.2,
            clearance_m: 0.75,
            flags: 3,
            reference_seq: 41,
            ..Default::default()
        },
    );
    round_trip(
        &a,
        &b,
        VelocityReference {
            stamp_taken_ns: 13,
            cloud_seq: 9,
            cloud_stamp_taken_ns: 100,
            cloud_stamp_published_ns: 110,
            cloud_received_ns: 120,
            command_seq: NO_SEQ,
            state_seq: 5,
            v_ref: [0.1, 0.2, 0.3],
            v_ca: [0.4, 0.5, 0.6],
            v_in: [0.7, 0.8, 0.9],
            compute_ns: 4321,
            status: 3,
            flags: 0b11010,
            points_used: 2700,
            points_skipped: 3,
            skipped_nonfinite: 1,
            skipped_far: 1,
            skipped_origin: 1,
            points_active: 40,
            points_truncated: 2,
            nearest_distance_m: 1.25,
            limiting_direction: [1.0, 0.0, 0.0],
            limiting_strength: 0.5,
            d_min_m: 2.0,
            limiting_sepf: 1,
            ..Default::default()
        },
    );
    round_trip(
        &a,
        &b,
        Heartbeat {
            stamp_taken_ns: 14,
            loop_count: 99,
            received: [1, 2, 3, 4, 5, 0, 0, 0],
            lost: [0, 1, 0, 0, 0, 0, 0, 0],
            pid: 4242,
            state: 1,
            process_id: sepf_msgs::encode_process_id("filter").unwrap(),
            ..Default::default()
        },
    );
}

#[test]
fn seq_gaps_and_restarts_are_counted_over_ipc() {
    let domain = TestDomain::new("gaps");
    let (a, b) = two_nodes(&domain);
    let subscriber = b.subscriber::<OperatorCommand>().unwrap();
    let buffer = sepf_msgs::OPERATOR_COMMAND
        .pubsub
        .subscriber_max_buffer_size as u64;
    {
        let publisher = a.publisher::<OperatorCommand>().unwrap();
        publisher.publish(OperatorCommand::default()).unwrap();
        assert_eq!(subscriber.take_latest().unwrap().unwrap().msg.seq, 0);
        // Overflow the subscriber's buffer: the oldest are overwritten.
        let burst = buffer + 4;
        for _ in 0..burst {
            publisher.publish(OperatorCommand::default()).unwrap();
        }
        let mut seen = Vec::new();
        subscriber.for_each(|r| seen.push(r.msg.seq)).unwrap();
        let first = burst + 1 - buffer;
        assert_eq!(seen, (first..=burst).collect::<Vec<_>>());
        let stats = subscriber.stats();
        assert_eq!(stats.lost, first - 1);
        assert_eq!(stats.received, 1 + buffer);
    }
    // A new publisher (a restarted operator) starts again at seq 0.
    let publisher = a.publisher::<OperatorCommand>().unwrap();
    publisher.publish(OperatorCommand::default()).unwrap();
    let received = subscriber.take_latest().unwrap().unwrap();
    assert_eq!(received.msg.seq, 0);
    assert_eq!(received.seq_event, SeqEvent::Restart);
    assert_eq!(subscriber.stats().restarts, 1);
}

#[test]
fn domains_do_not_see_each_other() {
    let one = TestDomain::new("iso_a");
    let two = TestDomain::new("iso_b");
    let a = NodeContext::new(&one.name, "pub").unwrap();
    let b = NodeContext::new(&two.name, "sub").unwrap();
    let publisher = a.publisher::<VehicleState>().unwrap();
    let subscriber = b.subscriber::<VehicleState>().unwrap();
    publisher.publish(VehicleState::default()).unwrap();
    assert!(subscriber.take_latest().unwrap().is_none());
}

/// A peer with the right size but an old type name: iceoryx2 must refuse it
/// instead of handing out garbage.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("sepf.OperatorCommand.v0")]
struct OldCommand {
    words: [u64; 6],
}

#[test]
fn a_peer_with_another_type_name_is_refused() {
    let domain = TestDomain::new("types_mismatch");
    let (a, b) = two_nodes(&domain);
    let _publisher = a.publisher::<OperatorCommand>().unwrap();
    let name = iceoryx2::prelude::ServiceName::new("operator/command").unwrap();
    let opened = b
        .node()
        .service_builder(&name)
        .publish_subscribe::<OldCommand>()
        .open_or_create();
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
    };
    assert!(
        matches!(
            opened,
            Err(
                PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::IncompatibleTypes
                )
            )
        ),
        "an old layout must not connect: {opened:?}"
    );
    // And through our API, the new layout connects fine from the other node.
    assert!(b.subscriber::<OperatorCommand>().is_ok());
}

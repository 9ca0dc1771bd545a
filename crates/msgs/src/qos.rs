//! Service names, their event twins and the QoS every peer must use.
//!
//! iceoryx2 takes a service's QoS from whoever creates it first, and checks an
//! opener's explicitly requested settings against it. So every peer (Rust,
//! Python, C++) sets exactly these values, in any start order: the first one
//! creates the service with them, the others open it and pass the check.

/// Event id a publisher notifies with after each `send()`.
pub const EVENT_ID_SAMPLE: usize = 0;
/// Event id iceoryx2 emits on an event service once a dead notifier (a
/// publisher killed without cleanup) has been cleaned up.
pub const EVENT_ID_NOTIFIER_DEAD: usize = 1;

/// Largest sample count a subscriber of `sensor/points` may hold at once:
/// the cloud it is working on plus the next one being received.
pub const CLOUD_SUBSCRIBER_MAX_BORROWED: usize = 2;

/// Sensors (distinct `CloudHeader::sensor_id`s, one publisher each) one
/// filter takes on `sensor/points`: sizes that topic's publisher slots.
pub const MAX_SENSORS: usize = 4;

/// Publish-subscribe QoS of one topic.
///
/// The publisher's shared-memory data segment holds
/// `max_subscribers * (subscriber_max_buffer_size + subscriber_max_borrowed_samples)
/// + history_size + publisher_max_loaned_samples` samples, each the size of
///   the largest slice for clouds: keep these small for `sensor/points`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubQos {
    /// `true`: a full subscriber buffer overwrites its oldest sample (latest
    /// wins, the publisher never blocks); the loss shows as a `seq` gap.
    pub enable_safe_overflow: bool,
    /// Samples queued per subscriber.
    pub subscriber_max_buffer_size: usize,
    /// Samples a late-joining subscriber gets on connect.
    pub history_size: usize,
    /// Samples a subscriber may hold (received, not yet dropped) at once.
    pub subscriber_max_borrowed_samples: usize,
    /// Samples a publisher may have loaned at once (port setting, not
    /// service: listed because it sizes the data segment).
    pub publisher_max_loaned_samples: usize,
    /// Publisher ports the service admits (a restarting publisher briefly
    /// overlaps its dead predecessor until cleanup).
    pub max_publishers: usize,
    /// Subscriber ports the service admits.
    pub max_subscribers: usize,
    /// Nodes that may open the service at once.
    pub max_nodes: usize,
}

/// Event QoS of a topic's twin event service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventQos {
    /// Notifier ports (one per publisher).
    pub max_notifiers: usize,
    /// Listener ports (one per subscriber).
    pub max_listeners: usize,
    /// Nodes that may open the service at once.
    pub max_nodes: usize,
    /// Largest event id.
    pub event_id_max_value: usize,
    /// Event id emitted when a dead notifier was cleaned up
    /// ([`EVENT_ID_NOTIFIER_DEAD`]).
    pub notifier_dead_event: usize,
}

/// Index of a topic, e.g. into [`crate::Heartbeat::lost`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TopicId {
    /// `sensor/points`
    SensorPoints = 0,
    /// `operator/command`
    OperatorCommand = 1,
    /// `vehicle/state`
    VehicleState = 2,
    /// `filter/reference`
    FilterReference = 3,
    /// `stack/health`
    StackHealth = 4,
}

impl TopicId {
    /// All topics, in index order.
    pub const ALL: [TopicId; 5] = [
        TopicId::SensorPoints,
        TopicId::OperatorCommand,
        TopicId::VehicleState,
        TopicId::FilterReference,
        TopicId::StackHealth,
    ];

    /// The slot index (`as usize`).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The topic's full description.
    pub const fn topic(self) -> &'static Topic {
        &TOPICS[self as usize]
    }
}

/// Everything a peer needs to open one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    /// Which topic.
    pub id: TopicId,
    /// The publish-subscribe service name.
    pub service: &'static str,
    /// The twin event service name: `<service>/event`.
    pub event_service: &'static str,
    /// iceoryx2 type name of the payload (of one element for slices).
    pub payload_type_name: &'static str,
    /// Whether the payload is a slice of that type (`[T]`).
    pub is_slice: bool,
    /// iceoryx2 type name of the user header; `None` means the unit type
    /// `()` (no user header).
    pub user_header_type_name: Option<&'static str>,
    /// Publish-subscribe QoS.
    pub pubsub: PubSubQos,
    /// Event QoS of the twin.
    pub event: EventQos,
}

const fn event_qos(max_notifiers: usize, max_listeners: usize, max_nodes: usize) -> EventQos {
    EventQos {
        max_notifiers,
        max_listeners,
        max_nodes,
        event_id_max_value: 15,
        notifier_dead_event: EVENT_ID_NOTIFIER_DEAD,
    }
}

/// `sensor/points`: slice of `Point` with a `CloudHeader`, latest wins per
/// sensor.
///
/// Buffer 1 with safe overflow: iceoryx2 queues per publisher-subscriber
/// connection, so each sensor's newest cloud waits in its own slot and
/// sensors never overwrite each other in the queue (the filter keeps the
/// newest cloud *per sensor id*). A small count keeps each publisher's data
/// segment small: `3 * (1 + 2) + 0 + 1 = 10` clouds of its maximum length.
/// Max publishers `2 * MAX_SENSORS`: every sensor may briefly overlap its
/// dead predecessor until cleanup.
pub const SENSOR_POINTS: Topic = Topic {
    id: TopicId::SensorPoints,
    service: "sensor/points",
    event_service: "sensor/points/event",
    payload_type_name: "sepf.Point.v1",
    is_slice: true,
    user_header_type_name: Some("sepf.CloudHeader.v1"),
    pubsub: PubSubQos {
        enable_safe_overflow: true,
        subscriber_max_buffer_size: 1,
        history_size: 0,
        subscriber_max_borrowed_samples: CLOUD_SUBSCRIBER_MAX_BORROWED,
        publisher_max_loaned_samples: 1,
        max_publishers: 2 * MAX_SENSORS,
        max_subscribers: 3,
        max_nodes: 12,
    },
    event: event_qos(2 * MAX_SENSORS, 3, 12),
};

/// `operator/command`: small messages, queue a few so the filter sees (and
/// counts) every one; no history, so a dead operator's last command is never
/// replayed to a late joiner.
pub const OPERATOR_COMMAND: Topic = Topic {
    id: TopicId::OperatorCommand,
    service: "operator/command",
    event_service: "operator/command/event",
    payload_type_name: "sepf.OperatorCommand.v1",
    is_slice: false,
    user_header_type_name: None,
    pubsub: PubSubQos {
        enable_safe_overflow: true,
        subscriber_max_buffer_size: 8,
        history_size: 0,
        subscriber_max_borrowed_samples: 2,
        publisher_max_loaned_samples: 2,
        max_publishers: 2,
        max_subscribers: 4,
        max_nodes: 8,
    },
    event: event_qos(2, 4, 8),
};

/// `vehicle/state`: history 1, so a (re)starting filter or sensor has the
/// pose at once (it is stamped, so its age is checked).
pub const VEHICLE_STATE: Topic = Topic {
    id: TopicId::VehicleState,
    service: "vehicle/state",
    event_service: "vehicle/state/event",
    payload_type_name: "sepf.VehicleState.v1",
    is_slice: false,
    user_header_type_name: None,
    pubsub: PubSubQos {
        enable_safe_overflow: true,
        subscriber_max_buffer_size: 8,
        history_size: 1,
        subscriber_max_borrowed_samples: 2,
        publisher_max_loaned_samples: 2,
        max_publishers: 2,
        max_subscribers: 4,
        max_nodes: 8,
    },
    event: event_qos(2, 4, 8),
};

/// `filter/reference`: no history (a stale reference must never be applied
/// by a restarting dynamics).
pub const FILTER_REFERENCE: Topic = Topic {
    id: TopicId::FilterReference,
    service: "filter/reference",
    event_service: "filter/reference/event",
    payload_type_name: "sepf.VelocityReference.v1",
    is_slice: false,
    user_header_type_name: None,
    pubsub: PubSubQos {
        enable_safe_overflow: true,
        subscriber_max_buffer_size: 8,
        history_size: 0,
        subscriber_max_borrowed_samples: 2,
        publisher_max_loaned_samples: 2,
        max_publishers: 2,
        max_subscribers: 4,
        max_nodes: 8,
    },
    event: event_qos(2, 4, 8),
};

/// `stack/health`: every process publishes, the supervisor (and the CLI)
/// subscribe; a deep buffer so beats of many processes survive between two
/// supervisor wake-ups.
pub const STACK_HEALTH: Topic = Topic {
    id: TopicId::StackHealth,
    service: "stack/health",
    event_service: "stack/health/event",
    payload_type_name: "sepf.Heartbeat.v1",
    is_slice: false,
    user_header_type_name: None,
    pubsub: PubSubQos {
        enable_safe_overflow: true,
        subscriber_max_buffer_size: 64,
        history_size: 0,
        subscriber_max_borrowed_samples: 2,
        publisher_max_loaned_samples: 2,
        max_publishers: 24,
        max_subscribers: 4,
        max_nodes: 32,
    },
    event: event_qos(24, 4, 32),
};

/// All topics, indexed by [`TopicId`].
pub const TOPICS: [Topic; 5] = [
    SENSOR_POINTS,
    OPERATOR_COMMAND,
    VEHICLE_STATE,
    FILTER_REFERENCE,
    STACK_HEALTH,
];

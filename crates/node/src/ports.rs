//! Typed publishers and subscribers, each paired with its topic's twin event
//! service, with the QoS of `sepf_msgs` applied.
//!
//! Publishing is loan → write → send → notify, so a subscriber woken by the
//! event always finds the sample. Receiving drains the listener first, so a
//! woken `WaitSet` does not fire again for events already handled.

use core::cell::Cell;
use core::fmt::Debug;
use std::rc::Rc;

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{AllocationStrategy, EventId, IceoryxSend, ServiceName, ZeroCopySend};
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::{Builder as EventBuilder, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    Builder as PubSubBuilder, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use sepf_msgs::{
    monotonic_ns, CloudHeader, EventQos, Heartbeat, OperatorCommand, Point, PubSubQos, Topic,
    VehicleState, VelocityReference, EVENT_ID_SAMPLE, SENSOR_POINTS,
};

use crate::seq::{SeqEvent, SeqStats, SeqTracker};
use crate::{Ipc, NodeContext};

/// A fixed-size payload with a topic: one of the `sepf_msgs` types other
/// than the cloud.
pub trait Message: ZeroCopySend + Copy + Debug + Default + 'static {
    /// The topic this type is published on.
    const TOPIC: &'static Topic;
    /// The sample's `seq`.
    fn seq(&self) -> u64;
    /// Sets `seq` and `stamp_published_ns` (done by [`Publisher::publish`]).
    fn stamp(&mut self, seq: u64, published_ns: u64);
}

macro_rules! impl_message {
    ($ty:ty, $topic:expr) => {
        impl Message for $ty {
            const TOPIC: &'static Topic = &$topic;
            fn seq(&self) -> u64 {
                self.seq
            }
            fn stamp(&mut self, seq: u64, published_ns: u64) {
                self.seq = seq;
                self.stamp_published_ns = published_ns;
            }
        }
    };
}

impl_message!(OperatorCommand, sepf_msgs::OPERATOR_COMMAND);
impl_message!(VehicleState, sepf_msgs::VEHICLE_STATE);
impl_message!(VelocityReference, sepf_msgs::FILTER_REFERENCE);
impl_message!(Heartbeat, sepf_msgs::STACK_HEALTH);

/// Which step of opening a port failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortErrorKind {
    /// The service name was refused (cannot happen for the contract's names).
    ServiceName,
    /// Opening or creating the publish-subscribe service failed (e.g.
    /// `IncompatibleTypes` from a peer with another layout or type name, or
    /// incompatible QoS).
    PubSub(PublishSubscribeOpenOrCreateError),
    /// Opening or creating the twin event service failed.
    Event(EventOpenOrCreateError),
    /// Creating the publisher port failed (e.g. too many publishers).
    Publisher(PublisherCreateError),
    /// Creating the subscriber port failed.
    Subscriber(SubscriberCreateError),
    /// Creating the notifier port failed.
    Notifier(NotifierCreateError),
    /// Creating the listener port failed.
    Listener(ListenerCreateError),
}

/// Opening a port of `topic` failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cannot open a port on {topic}: {kind:?}")]
pub struct PortError {
    /// The service name.
    pub topic: &'static str,
    /// What failed.
    pub kind: PortErrorKind,
}

/// Publishing one sample failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PublishError {
    /// No shared memory for the sample (more loans than the QoS allows, or a
    /// cloud longer than a `Static` segment holds).
    #[error("loan failed: {0:?}")]
    Loan(LoanError),
    /// `send()` failed.
    #[error("send failed: {0:?}")]
    Send(SendError),
    /// The sample was sent but the wake-up notification failed; subscribers
    /// polling still get it.
    #[error("sample sent, notify failed: {0:?}")]
    Notify(NotifierNotifyError),
}

/// Receiving failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TakeError {
    /// iceoryx2 could not deliver (connection failure, or more samples held
    /// than `subscriber_max_borrowed_samples`).
    #[error("receive failed: {0:?}")]
    Receive(ReceiveError),
    /// Draining the twin listener failed.
    #[error("draining the listener failed: {0:?}")]
    Drain(ListenerWaitError),
}

fn service_name(topic: &'static Topic, name: &str) -> Result<ServiceName, PortError> {
    ServiceName::new(name).map_err(|_| PortError {
        topic: topic.service,
        kind: PortErrorKind::ServiceName,
    })
}

/// A topic's event QoS on an event service builder. Every port of the
/// twin event service must agree on these, so the ports here and the
/// latency bench's raw iceoryx2 ports both take them from this one place.
pub fn with_event_qos(builder: EventBuilder<Ipc>, q: EventQos) -> EventBuilder<Ipc> {
    builder
        .max_notifiers(q.max_notifiers)
        .max_listeners(q.max_listeners)
        .max_nodes(q.max_nodes)
        .event_id_max_value(q.event_id_max_value)
        .notifier_dead_event(EventId::new(q.notifier_dead_event))
}

/// A topic's publish-subscribe QoS on a service builder, for fixed-size and
/// slice payloads alike. Every port of the service must agree on these (see
/// [`with_event_qos`] for why it is public).
pub fn with_pubsub_qos<P, H>(
    builder: PubSubBuilder<P, H, Ipc>,
    q: PubSubQos,
) -> PubSubBuilder<P, H, Ipc>
where
    P: Debug + IceoryxSend + ?Sized,
    H: Debug + ZeroCopySend,
{
    builder
        .enable_safe_overflow(q.enable_safe_overflow)
        .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
        .history_size(q.history_size)
        .subscriber_max_borrowed_samples(q.subscriber_max_borrowed_samples)
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
}

fn open_event(ctx: &NodeContext, topic: &'static Topic) -> Result<EventFactory<Ipc>, PortError> {
    let builder = ctx
        .node()
        .service_builder(&service_name(topic, topic.event_service)?)
        .event();
    with_event_qos(builder, topic.event)
        .open_or_create()
        .map_err(|e| PortError {
            topic: topic.service,
            kind: PortErrorKind::Event(e),
        })
}

fn pubsub_error(topic: &'static Topic) -> impl Fn(PublishSubscribeOpenOrCreateError) -> PortError {
    move |e| PortError {
        topic: topic.service,
        kind: PortErrorKind::PubSub(e),
    }
}

fn notifier_for(ctx: &NodeContext, topic: &'static Topic) -> Result<Notifier<Ipc>, PortError> {
    open_event(ctx, topic)?
        .notifier_builder()
        .default_event_id(EventId::new(EVENT_ID_SAMPLE))
        .create()
        .map_err(|e| PortError {
            topic: topic.service,
            kind: PortErrorKind::Notifier(e),
        })
}

fn listener_for(ctx: &NodeContext, topic: &'static Topic) -> Result<Listener<Ipc>, PortError> {
    open_event(ctx, topic)?
        .listener_builder()
        .create()
        .map_err(|e| PortError {
            topic: topic.service,
            kind: PortErrorKind::Listener(e),
        })
}

/// Drains every pending event of a listener without blocking; returns how
/// many notifications there were.
fn drain(listener: &Listener<Ipc>) -> Result<u64, TakeError> {
    listener.try_wait(|_| {}).map_err(TakeError::Drain)
}

/// A port whose twin listener can wake an [`crate::EventLoop`].
pub trait HasListener {
    /// The listener of the twin event service.
    fn listener(&self) -> &Listener<Ipc>;
}

/// Publisher of one [`Message`] type plus the notifier of its twin.
pub struct Publisher<T: Message> {
    service: PubSubFactory<Ipc, T, ()>,
    publisher: iceoryx2::port::publisher::Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    next_seq: Cell<u64>,
}

impl<T: Message> Debug for Publisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Publisher")
            .field("topic", &T::TOPIC.service)
            .field("next_seq", &self.next_seq.get())
            .finish_non_exhaustive()
    }
}

impl<T: Message> Publisher<T> {
    pub(crate) fn new(ctx: &NodeContext) -> Result<Self, PortError> {
        let topic = T::TOPIC;
        let service = with_pubsub_qos(
            ctx.node()
                .service_builder(&service_name(topic, topic.service)?)
                .publish_subscribe::<T>(),
            topic.pubsub,
        )
        .open_or_create()
        .map_err(pubsub_error(topic))?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(topic.pubsub.publisher_max_loaned_samples)
            .create()
            .map_err(|e| PortError {
                topic: topic.service,
                kind: PortErrorKind::Publisher(e),
            })?;
        Ok(Self {
            service,
            publisher,
            notifier: notifier_for(ctx, topic)?,
            next_seq: Cell::new(0),
        })
    }

    /// How many publishers the topic has now, this one included, as the
    /// service's shared dynamic config counts them (a dead process's port
    /// counts until its node is cleaned up). No allocation.
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// Publishes `msg` with the next `seq` and `stamp_published_ns = now`
    /// (both overwritten; the caller sets `stamp_taken_ns` and the content),
    /// then wakes the subscribers. Returns the `seq` used. No allocation.
    ///
    /// The seq advances even when a later step fails, so the failure shows
    /// as a gap at the subscribers.
    pub fn publish(&self, mut msg: T) -> Result<u64, PublishError> {
        let seq = self.next_seq.get();
        let sample = self.publisher.loan_uninit().map_err(PublishError::Loan)?;
        self.next_seq.set(seq + 1);
        msg.stamp(seq, monotonic_ns());
        sample
            .write_payload(msg)
            .send()
            .map_err(PublishError::Send)?;
        self.notifier.notify().map_err(PublishError::Notify)?;
        Ok(seq)
    }

    /// The `seq` the next sample will get.
    pub fn next_seq(&self) -> u64 {
        self.next_seq.get()
    }
}

/// A received fixed-size sample (copied out of shared memory: they are at
/// most a few hundred bytes) and when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<T> {
    /// The payload.
    pub msg: T,
    /// When this process received it, monotonic ns.
    pub received_ns: u64,
    /// What its `seq` meant.
    pub seq_event: SeqEvent,
    /// Which publisher port sent it.
    pub origin: ProducerId,
}

/// The iceoryx2 id of a publisher port (unique in the system, new with
/// every port): what tells two producers of one topic apart.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ProducerId(pub u128);

impl From<UniquePublisherId> for ProducerId {
    fn from(id: UniquePublisherId) -> Self {
        ProducerId(id.value())
    }
}

/// Tracks seq per publisher across the samples of one subscriber.
#[derive(Debug, Default)]
struct StreamState {
    tracker: Rc<Cell<SeqTracker>>,
    last_origin: Cell<Option<UniquePublisherId>>,
}

impl StreamState {
    fn observe(&self, origin: UniquePublisherId, seq: u64) -> SeqEvent {
        let mut tracker = self.tracker.get();
        let event = match self.last_origin.replace(Some(origin)) {
            Some(previous) if previous != origin => tracker.observe_new_source(seq),
            _ => tracker.observe(seq),
        };
        self.tracker.set(tracker);
        event
    }
}

/// Subscriber of one [`Message`] type plus the listener of its twin, with
/// loss counting.
pub struct Subscriber<T: Message> {
    service: PubSubFactory<Ipc, T, ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    stream: StreamState,
}

impl<T: Message> Debug for Subscriber<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Subscriber")
            .field("topic", &T::TOPIC.service)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl<T: Message> Subscriber<T> {
    pub(crate) fn new(ctx: &NodeContext) -> Result<Self, PortError> {
        let topic = T::TOPIC;
        let service = with_pubsub_qos(
            ctx.node()
                .service_builder(&service_name(topic, topic.service)?)
                .publish_subscribe::<T>(),
            topic.pubsub,
        )
        .open_or_create()
        .map_err(pubsub_error(topic))?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(topic.pubsub.subscriber_max_buffer_size)
            .create()
            .map_err(|e| PortError {
                topic: topic.service,
                kind: PortErrorKind::Subscriber(e),
            })?;
        Ok(Self {
            service,
            subscriber,
            listener: listener_for(ctx, topic)?,
            stream: StreamState::default(),
        })
    }

    /// How many publishers the topic has now, as the service's shared
    /// dynamic config counts them (a dead process's port counts until its
    /// node is cleaned up). No allocation.
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// The process id of every publisher of the topic whose node details
    /// are readable, by publisher port (for a monitor that tells its own
    /// processes' samples from anyone else's; allocates, off hot paths).
    pub fn publisher_pids(&self, ctx: &NodeContext) -> Vec<(ProducerId, Option<i32>)> {
        let mut ports = Vec::new();
        self.service.dynamic_config().list_publishers(|details| {
            ports.push((ProducerId::from(details.publisher_id), details.node_id));
            iceoryx2::prelude::CallbackProgression::Continue
        });
        ports
            .into_iter()
            .map(|(id, node)| (id, crate::census::pid_of_node(ctx.config(), node)))
            .collect()
    }

    /// Receives one sample if there is one (does not drain the listener).
    pub fn receive(&self) -> Result<Option<Received<T>>, TakeError> {
        let Some(sample) = self.subscriber.receive().map_err(TakeError::Receive)? else {
            return Ok(None);
        };
        let received_ns = monotonic_ns();
        let msg = *sample.payload();
        let origin = sample.origin();
        let seq_event = self.stream.observe(origin, msg.seq());
        Ok(Some(Received {
            msg,
            received_ns,
            seq_event,
            origin: origin.into(),
        }))
    }

    /// Drains the listener, then receives everything queued and returns the
    /// newest (all are counted). What a latest-wins consumer calls on wake.
    pub fn take_latest(&self) -> Result<Option<Received<T>>, TakeError> {
        drain(&self.listener)?;
        let mut latest = None;
        while let Some(received) = self.receive()? {
            latest = Some(received);
        }
        Ok(latest)
    }

    /// Drains the listener, then calls `each` for every queued sample in
    /// order; returns how many there were.
    pub fn for_each(&self, mut each: impl FnMut(Received<T>)) -> Result<usize, TakeError> {
        drain(&self.listener)?;
        let mut count = 0;
        while let Some(received) = self.receive()? {
            each(received);
            count += 1;
        }
        Ok(count)
    }

    /// Loss counters so far.
    pub fn stats(&self) -> SeqStats {
        self.stream.tracker.get().stats()
    }

    pub(crate) fn shared_tracker(&self) -> Rc<Cell<SeqTracker>> {
        Rc::clone(&self.stream.tracker)
    }

    /// The topic.
    pub fn topic(&self) -> &'static Topic {
        T::TOPIC
    }
}

impl<T: Message> HasListener for Subscriber<T> {
    fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

type CloudService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [Point], CloudHeader>;

fn open_cloud_service(ctx: &NodeContext) -> Result<CloudService, PortError> {
    let topic = &SENSOR_POINTS;
    with_pubsub_qos(
        ctx.node()
            .service_builder(&service_name(topic, topic.service)?)
            .publish_subscribe::<[Point]>()
            .user_header::<CloudHeader>(),
        topic.pubsub,
    )
    .open_or_create()
    .map_err(pubsub_error(topic))
}

/// Publisher of `sensor/points`: a slice of points with a [`CloudHeader`].
pub struct CloudPublisher {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, [Point], CloudHeader>,
    notifier: Notifier<Ipc>,
    next_seq: Cell<u64>,
    max_points: usize,
}

impl Debug for CloudPublisher {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CloudPublisher")
            .field("max_points", &self.max_points)
            .field("next_seq", &self.next_seq.get())
            .finish_non_exhaustive()
    }
}

impl CloudPublisher {
    /// `max_points` (from config) sizes the shared-memory segment once; with
    /// `PowerOfTwo` a longer cloud still goes out (the segment grows, a
    /// one-off cost off the nominal path) instead of failing.
    pub(crate) fn new(ctx: &NodeContext, max_points: usize) -> Result<Self, PortError> {
        let topic = &SENSOR_POINTS;
        let publisher = open_cloud_service(ctx)?
            .publisher_builder()
            .initial_max_slice_len(max_points.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(topic.pubsub.publisher_max_loaned_samples)
            .create()
            .map_err(|e| PortError {
                topic: topic.service,
                kind: PortErrorKind::Publisher(e),
            })?;
        Ok(Self {
            publisher,
            notifier: notifier_for(ctx, topic)?,
            next_seq: Cell::new(0),
            max_points: max_points.max(1),
        })
    }

    /// The configured maximum cloud length.
    pub fn max_points(&self) -> usize {
        self.max_points
    }

    /// The `seq` the next cloud will get.
    pub fn next_seq(&self) -> u64 {
        self.next_seq.get()
    }

    /// Publishes `num_points` points produced by `point(i)` straight into
    /// shared memory (no intermediate buffer), with the header's `seq`,
    /// `num_points` and `stamp_published_ns` filled in; the rest of the
    /// header comes from `header`. Returns the `seq` used.
    pub fn publish_from_fn(
        &self,
        header: CloudHeader,
        num_points: usize,
        point: impl FnMut(usize) -> Point,
    ) -> Result<u64, PublishError> {
        let seq = self.next_seq.get();
        let mut sample = self
            .publisher
            .loan_slice_uninit(num_points)
            .map_err(PublishError::Loan)?;
        self.next_seq.set(seq + 1);
        let mut sample_header = header;
        sample_header.seq = seq;
        sample_header.num_points = u32::try_from(num_points).unwrap_or(u32::MAX);
        *sample.user_header_mut() = sample_header;
        let mut sample = sample.write_from_fn(point);
        sample.user_header_mut().stamp_published_ns = monotonic_ns();
        sample.send().map_err(PublishError::Send)?;
        self.notifier.notify().map_err(PublishError::Notify)?;
        Ok(seq)
    }

    /// Publishes a copy of `points`; see [`Self::publish_from_fn`].
    pub fn publish_from_slice(
        &self,
        header: CloudHeader,
        points: &[Point],
    ) -> Result<u64, PublishError> {
        self.publish_from_fn(header, points.len(), |i| points[i])
    }
}

/// A received cloud, still in shared memory (zero copy): hold it only while
/// working on it; a subscriber may hold at most
/// `sepf_msgs::CLOUD_SUBSCRIBER_MAX_BORROWED` at once.
pub struct CloudSample {
    sample: Sample<Ipc, [Point], CloudHeader>,
    received_ns: u64,
    seq_event: SeqEvent,
}

impl Debug for CloudSample {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CloudSample")
            .field("header", self.header())
            .field("len", &self.points().len())
            .field("received_ns", &self.received_ns)
            .finish()
    }
}

impl CloudSample {
    /// The header as published.
    pub fn header(&self) -> &CloudHeader {
        self.sample.user_header()
    }

    /// The points (the slice's real length; compare with
    /// `header().num_points` to catch a broken publisher).
    pub fn points(&self) -> &[Point] {
        self.sample.payload()
    }

    /// When this process received it, monotonic ns.
    pub fn received_ns(&self) -> u64 {
        self.received_ns
    }

    /// What its `seq` meant.
    pub fn seq_event(&self) -> SeqEvent {
        self.seq_event
    }
}

/// Subscriber of `sensor/points` (latest wins, buffer 1).
pub struct CloudSubscriber {
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, [Point], CloudHeader>,
    listener: Listener<Ipc>,
    stream: StreamState,
}

impl Debug for CloudSubscriber {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CloudSubscriber")
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl CloudSubscriber {
    pub(crate) fn new(ctx: &NodeContext) -> Result<Self, PortError> {
        let topic = &SENSOR_POINTS;
        let subscriber = open_cloud_service(ctx)?
            .subscriber_builder()
            .buffer_size(topic.pubsub.subscriber_max_buffer_size)
            .create()
            .map_err(|e| PortError {
                topic: topic.service,
                kind: PortErrorKind::Subscriber(e),
            })?;
        Ok(Self {
            subscriber,
            listener: listener_for(ctx, topic)?,
            stream: StreamState::default(),
        })
    }

    /// Receives one cloud if there is one (does not drain the listener).
    pub fn receive(&self) -> Result<Option<CloudSample>, TakeError> {
        let Some(sample) = self.subscriber.receive().map_err(TakeError::Receive)? else {
            return Ok(None);
        };
        let received_ns = monotonic_ns();
        let seq_event = self
            .stream
            .observe(sample.origin(), sample.user_header().seq);
        Ok(Some(CloudSample {
            sample,
            received_ns,
            seq_event,
        }))
    }

    /// Drains the listener and returns the newest cloud, releasing older
    /// ones as it goes (so at most one extra sample is held meanwhile).
    pub fn take_latest(&self) -> Result<Option<CloudSample>, TakeError> {
        drain(&self.listener)?;
        let mut latest = None;
        while let Some(cloud) = self.receive()? {
            latest = Some(cloud);
        }
        Ok(latest)
    }

    /// Loss counters so far (with buffer 1 and latest wins, clouds the
    /// filter was too slow for show up here as lost).
    pub fn stats(&self) -> SeqStats {
        self.stream.tracker.get().stats()
    }

    pub(crate) fn shared_tracker(&self) -> Rc<Cell<SeqTracker>> {
        Rc::clone(&self.stream.tracker)
    }
}

impl HasListener for CloudSubscriber {
    fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

impl NodeContext {
    /// A publisher of `T` on its topic (the service is created if absent,
    /// with the contract's QoS).
    pub fn publisher<T: Message>(&self) -> Result<Publisher<T>, PortError> {
        Publisher::new(self)
    }

    /// A subscriber of `T` on its topic.
    pub fn subscriber<T: Message>(&self) -> Result<Subscriber<T>, PortError> {
        Subscriber::new(self)
    }

    /// A `sensor/points` publisher whose segment holds `max_points` points.
    pub fn cloud_publisher(&self, max_points: usize) -> Result<CloudPublisher, PortError> {
        CloudPublisher::new(self, max_points)
    }

    /// A `sensor/points` subscriber.
    pub fn cloud_subscriber(&self) -> Result<CloudSubscriber, PortError> {
        CloudSubscriber::new(self)
    }
}

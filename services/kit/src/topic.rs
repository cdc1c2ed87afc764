//! Typed publish+notify and subscribe+listen on a registry topic.
//!
//! Each topic is a publish-subscribe service plus an event service of the same name: the
//! publisher sends, then notifies; the subscriber's listener wakes its `Waiter`. Safe overflow
//! is on everywhere: a slow or dead subscriber never blocks a publisher.

use crate::open_error::{Classify, OpenFailure, TopicOpenError};
use crate::{Ipc, IpcNode};
use anyhow::{Context, anyhow};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use reckon_ipc_types::{Sample, SampleHeader, Topic};
use std::time::Duration;

/// Subscribers a topic allows at once (services, the logger, tools, benchmarks).
pub const MAX_SUBSCRIBERS: usize = 24;
/// Nodes that may open one service at once.
pub const MAX_NODES: usize = 48;
/// Room in a subscriber's queue beyond the topic's history depth.
const BUFFER_MARGIN: usize = 16;

/// The pub-sub service of a topic, with the registry's QoS.
pub type PubSubFactory<T> = publish_subscribe::PortFactory<Ipc, T, ()>;

fn service_name(topic: &Topic) -> anyhow::Result<ServiceName> {
    ServiceName::new(topic.name)
        .map_err(|error| anyhow!("service name {:?}: {error:?}", topic.name))
}

/// Largest queue a subscriber of `topic` may ask for.
pub fn max_buffer_size(topic: &Topic) -> usize {
    topic.history_depth + BUFFER_MARGIN
}

/// How a service is reached: made if missing (services), or only opened (tools, which must
/// never create what nobody publishes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// `open_or_create`
    OpenOrCreate,
    /// `open`
    OpenOnly,
}

/// An iceoryx2 failure, classified, with its text.
type Failure = (OpenFailure, String);

fn classified<E: Classify>(error: E) -> Failure {
    (error.class(), format!("{error:?}"))
}

/// Opens `part` of `topic`, retrying a transient iceoryx2 failure (concurrent cleanup of a
/// dead node can make an open fail for a moment, see docs/design-notes.md, "Sources"); a
/// failure is a [`TopicOpenError`].
fn with_retries<R>(
    topic: &'static Topic,
    part: &'static str,
    mut attempt: impl FnMut() -> Result<R, Failure>,
) -> anyhow::Result<R> {
    let mut round = 0;
    loop {
        let (failure, detail) = match attempt() {
            Ok(value) => return Ok(value),
            Err(failure) => failure,
        };
        if failure != OpenFailure::Transient || round == 19 {
            return Err(TopicOpenError {
                topic: topic.name,
                part,
                failure,
                detail,
            }
            .into());
        }
        tracing::debug!(
            "topic {} ({part}): transient failure {detail}, retrying",
            topic.name
        );
        std::thread::sleep(Duration::from_millis(5 + 5 * round));
        round += 1;
    }
}

/// Opens (or creates) the pub-sub service of `topic`.
pub fn pubsub_service<T: Sample>(
    node: &IpcNode,
    topic: &'static Topic,
    access: Access,
) -> anyhow::Result<PubSubFactory<T>> {
    let name = service_name(topic)?;
    with_retries(topic, "service", || {
        let builder = node
            .node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .history_size(topic.history_depth)
            .subscriber_max_buffer_size(max_buffer_size(topic))
            .subscriber_max_borrowed_samples(4)
            .max_publishers(topic.max_publishers)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES);
        match access {
            Access::OpenOrCreate => builder.open_or_create().map_err(classified),
            Access::OpenOnly => builder.open().map_err(classified),
        }
    })
}

/// Opens (or creates) the event service that goes with `topic`.
pub fn event_service(
    node: &IpcNode,
    topic: &'static Topic,
    access: Access,
) -> anyhow::Result<event::PortFactory<Ipc>> {
    let name = service_name(topic)?;
    with_retries(topic, "event service", || {
        let builder = node
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(topic.max_publishers + 2)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES);
        match access {
            Access::OpenOrCreate => builder.open_or_create().map_err(classified),
            Access::OpenOnly => builder.open().map_err(classified),
        }
    })
}

/// Publishes samples of one topic: stamps the header, sends, notifies.
pub struct TopicPublisher<T: Sample> {
    topic: &'static Topic,
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    next_sequence: u64,
    _pubsub: PubSubFactory<T>,
    _event: event::PortFactory<Ipc>,
}

impl<T: Sample> std::fmt::Debug for TopicPublisher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TopicPublisher")
            .field("topic", &self.topic.name)
            .field("next_sequence", &self.next_sequence)
            .finish()
    }
}

impl<T: Sample> TopicPublisher<T> {
    /// A publisher of `topic`; sequence numbers start at 1.
    pub fn new(node: &IpcNode, topic: &'static Topic) -> anyhow::Result<Self> {
        assert_topic_type::<T>(topic)?;
        let pubsub = pubsub_service::<T>(node, topic, Access::OpenOrCreate)?;
        let event = event_service(node, topic, Access::OpenOrCreate)?;
        let publisher = with_retries(topic, "publisher", || {
            pubsub
                .publisher_builder()
                .max_loaned_samples(2)
                .create()
                .map_err(classified)
        })?;
        let notifier = with_retries(topic, "notifier", || {
            event.notifier_builder().create().map_err(classified)
        })?;
        Ok(Self {
            topic,
            publisher,
            notifier,
            next_sequence: 1,
            _pubsub: pubsub,
            _event: event,
        })
    }

    /// Continues a sequence (e.g. after a hot restart): the next sample gets `next`.
    pub fn continue_sequence_at(&mut self, next: u64) {
        self.next_sequence = next.max(1);
    }

    /// The sequence number the next sample will carry.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence
    }

    /// The topic.
    pub fn topic(&self) -> &'static Topic {
        self.topic
    }

    /// Stamps `sample` (sequence, `acquired_ns`, publish time now), sends it and notifies the
    /// listeners. Returns the header it carried. Does not allocate.
    pub fn publish(&mut self, sample: T, acquired_ns: u64) -> anyhow::Result<SampleHeader> {
        self.send(sample, acquired_ns, true)
    }

    /// [`TopicPublisher::publish`] without the notification: the sample waits in the queues
    /// until each subscriber drains them for another reason (a heartbeat that says nothing
    /// new wakes nobody).
    pub fn publish_quietly(&mut self, sample: T, acquired_ns: u64) -> anyhow::Result<SampleHeader> {
        self.send(sample, acquired_ns, false)
    }

    fn send(
        &mut self,
        mut sample: T,
        acquired_ns: u64,
        notify: bool,
    ) -> anyhow::Result<SampleHeader> {
        let header = SampleHeader {
            sequence: self.next_sequence,
            acquired_ns,
            published_ns: crate::monotonic_ns(),
        };
        *sample.header_mut() = header;
        self.send_stamped(sample, notify)?;
        Ok(header)
    }

    /// Sends a sample whose header is already stamped (replay, relays). Advances the local
    /// sequence past the sample's.
    pub fn publish_stamped(&mut self, sample: T) -> anyhow::Result<()> {
        self.send_stamped(sample, true)
    }

    fn send_stamped(&mut self, sample: T, notify: bool) -> anyhow::Result<()> {
        self.next_sequence = sample.header().sequence + 1;
        self.publisher
            .send_copy(sample)
            .map_err(|error| anyhow!("sending on {}: {error:?}", self.topic.name))?;
        if notify {
            self.notifier
                .notify()
                .map_err(|error| anyhow!("notifying {}: {error:?}", self.topic.name))?;
        }
        Ok(())
    }

    /// Delivers history to subscribers that joined since the last send.
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        if let Err(error) = self.publisher.update_connections() {
            tracing::debug!(topic = self.topic.name, "update_connections: {error:?}");
        }
    }
}

/// How a subscriber wants its queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SubscriberOptions {
    /// Queue length; at most the topic's history depth + 16.
    pub buffer_size: usize,
    /// Samples of history to ask for when connecting.
    pub history: usize,
}

impl SubscriberOptions {
    /// A short queue and no history: for control loops that want fresh data.
    pub const LATEST: Self = Self {
        buffer_size: 8,
        history: 0,
    };

    /// The whole history and a queue that holds it: for the logger.
    pub fn everything(topic: &Topic) -> Self {
        Self {
            buffer_size: max_buffer_size(topic),
            history: topic.history_depth,
        }
    }
}

/// How often a watching tool drains its topics by default (see [`Watcher`]).
pub const WATCH_PERIOD: Duration = Duration::from_millis(20);

/// A tool's view of one topic: by default a [`TopicReader`] drained every [`WATCH_PERIOD`]
/// (no listener: the publisher wakes only the services that act on each sample, so a dozen
/// watching tools cost the control loop nothing), or, asked for (`--wake`), a
/// [`TopicSubscriber`] woken on every sample.
pub enum Watcher<T: Sample> {
    /// Drained on the tool's timer.
    Polled(TopicReader<T>),
    /// Woken per sample.
    Woken(Box<TopicSubscriber<T>>),
}

impl<T: Sample> std::fmt::Debug for Watcher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Watcher::Polled(reader) => reader.fmt(f),
            Watcher::Woken(subscriber) => subscriber.fmt(f),
        }
    }
}

impl<T: Sample> Watcher<T> {
    /// Opens `topic` (created if missing), woken per sample only if `wake`.
    pub fn new(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
        wake: bool,
    ) -> anyhow::Result<Self> {
        Self::with_access(node, topic, options, wake, Access::OpenOrCreate)
    }

    /// Opens an existing topic, woken per sample only if `wake`.
    pub fn open_existing(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
        wake: bool,
    ) -> anyhow::Result<Self> {
        Self::with_access(node, topic, options, wake, Access::OpenOnly)
    }

    fn with_access(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
        wake: bool,
        access: Access,
    ) -> anyhow::Result<Self> {
        Ok(if wake {
            Watcher::Woken(Box::new(TopicSubscriber::with_access(
                node, topic, options, access,
            )?))
        } else {
            Watcher::Polled(TopicReader::with_access(node, topic, options, access)?)
        })
    }

    /// The listener to attach, when woken per sample; `None`: attach an interval of
    /// [`WATCH_PERIOD`] instead.
    pub fn listener(&self) -> Option<&Listener<Ipc>> {
        match self {
            Watcher::Polled(_) => None,
            Watcher::Woken(subscriber) => Some(subscriber.listener()),
        }
    }

    /// Publishers connected now.
    pub fn publisher_count(&self) -> usize {
        match self {
            Watcher::Polled(reader) => reader.publisher_count(),
            Watcher::Woken(subscriber) => subscriber.publisher_count(),
        }
    }

    /// Takes every queued sample, oldest first.
    pub fn drain(&self, on_sample: impl FnMut(&T)) -> anyhow::Result<usize> {
        match self {
            Watcher::Polled(reader) => reader.drain(on_sample),
            Watcher::Woken(subscriber) => subscriber.drain(on_sample),
        }
    }

    /// [`Watcher::drain`], with each sample's origin (see [`TopicReader::drain_with_origin`]).
    pub fn drain_with_origin(&self, on_sample: impl FnMut(&T, u64)) -> anyhow::Result<usize> {
        match self {
            Watcher::Polled(reader) => reader.drain_with_origin(on_sample),
            Watcher::Woken(subscriber) => subscriber.drain_with_origin(on_sample),
        }
    }
}

/// Receives samples of one topic without waking on them: for a process that drains its
/// queues on its own timer (the Foxglove live view). It registers no listener, so the
/// publisher's notification wakes only the processes that act on each sample.
pub struct TopicReader<T: Sample> {
    topic: &'static Topic,
    subscriber: Subscriber<Ipc, T, ()>,
    pubsub: PubSubFactory<T>,
}

impl<T: Sample> std::fmt::Debug for TopicReader<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TopicReader")
            .field("topic", &self.topic.name)
            .finish()
    }
}

impl<T: Sample> TopicReader<T> {
    /// A reader of `topic` (the service is created if missing).
    pub fn new(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
    ) -> anyhow::Result<Self> {
        Self::with_access(node, topic, options, Access::OpenOrCreate)
    }

    /// A reader that only opens an existing service (for tools).
    pub fn open_existing(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
    ) -> anyhow::Result<Self> {
        Self::with_access(node, topic, options, Access::OpenOnly)
    }

    fn with_access(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
        access: Access,
    ) -> anyhow::Result<Self> {
        assert_topic_type::<T>(topic)?;
        let pubsub = pubsub_service::<T>(node, topic, access)?;
        let buffer_size = options.buffer_size.clamp(1, max_buffer_size(topic));
        let subscriber = with_retries(topic, "subscriber", || {
            pubsub
                .subscriber_builder()
                .buffer_size(buffer_size)
                .history_request(options.history.min(topic.history_depth))
                .create()
                .map_err(classified)
        })?;
        Ok(Self {
            topic,
            subscriber,
            pubsub,
        })
    }

    /// The topic.
    pub fn topic(&self) -> &'static Topic {
        self.topic
    }

    /// Publishers of the topic right now.
    pub fn publisher_count(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory;
        self.pubsub.dynamic_config().number_of_publishers()
    }

    /// Hands every queued sample to `on_sample`, oldest first. Returns how many there were.
    pub fn drain(&self, mut on_sample: impl FnMut(&T)) -> anyhow::Result<usize> {
        self.drain_with_origin(|sample, _| on_sample(sample))
    }

    /// [`TopicReader::drain`], with each sample's origin: an id of the publisher that sent
    /// it (64 bits of iceoryx2's unique publisher id), so samples of several publishers on one
    /// topic can be told apart (each has its own sequence numbers).
    pub fn drain_with_origin(&self, mut on_sample: impl FnMut(&T, u64)) -> anyhow::Result<usize> {
        let mut count = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    count += 1;
                    let id = sample.header().publisher_id().value();
                    on_sample(sample.payload(), (id ^ (id >> 64)) as u64);
                }
                Ok(None) => return Ok(count),
                Err(error) => {
                    return Err(anyhow!("receiving on {}: {error:?}", self.topic.name));
                }
            }
        }
    }
}

impl<T: Sample> TopicReader<T> {
    /// The newest queued sample, dropping older ones.
    pub fn latest(&self) -> anyhow::Result<Option<T>> {
        let mut newest = None;
        self.drain(|sample| newest = Some(*sample))?;
        Ok(newest)
    }
}

/// Receives samples of one topic; its listener wakes a `Waiter` (or a WaitSet).
pub struct TopicSubscriber<T: Sample> {
    reader: TopicReader<T>,
    listener: Listener<Ipc>,
    _event: event::PortFactory<Ipc>,
}

impl<T: Sample> std::fmt::Debug for TopicSubscriber<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TopicSubscriber")
            .field("topic", &self.reader.topic.name)
            .finish()
    }
}

impl<T: Sample> TopicSubscriber<T> {
    /// A subscriber of `topic` (the services are created if missing).
    pub fn new(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
    ) -> anyhow::Result<Self> {
        Self::with_access(node, topic, options, Access::OpenOrCreate)
    }

    /// A subscriber that only opens existing services (for tools).
    pub fn open_existing(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
    ) -> anyhow::Result<Self> {
        Self::with_access(node, topic, options, Access::OpenOnly)
    }

    fn with_access(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
        access: Access,
    ) -> anyhow::Result<Self> {
        let reader = TopicReader::with_access(node, topic, options, access)?;
        let event = event_service(node, topic, access)?;
        let listener = with_retries(topic, "listener", || {
            event.listener_builder().create().map_err(classified)
        })?;
        Ok(Self {
            reader,
            listener,
            _event: event,
        })
    }

    /// The listener, to attach to a `Waiter` (or a WaitSet).
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// The topic.
    pub fn topic(&self) -> &'static Topic {
        self.reader.topic
    }

    /// Publishers of the topic right now.
    pub fn publisher_count(&self) -> usize {
        self.reader.publisher_count()
    }

    /// Hands every queued sample to `on_sample`, oldest first, then clears the pending
    /// wake-ups and looks once more. Returns how many there were.
    pub fn drain(&self, mut on_sample: impl FnMut(&T)) -> anyhow::Result<usize> {
        self.drain_with_origin(|sample, _| on_sample(sample))
    }

    /// [`TopicSubscriber::drain`], with each sample's origin (see
    /// [`TopicReader::drain_with_origin`]).
    ///
    /// The samples come first and the wake-ups' bookkeeping (a system call) after them, so a
    /// control loop answers before it: the receive after the clearing hands on a sample that
    /// came in between, and one sent after that notifies again, so no wake-up is lost.
    pub fn drain_with_origin(&self, mut on_sample: impl FnMut(&T, u64)) -> anyhow::Result<usize> {
        let first = self.reader.drain_with_origin(&mut on_sample)?;
        let _ = self.listener.try_wait(|_| {});
        Ok(first + self.reader.drain_with_origin(&mut on_sample)?)
    }

    /// The newest queued sample, dropping older ones (and the pending wake-ups).
    pub fn latest(&self) -> anyhow::Result<Option<T>> {
        let _ = self.listener.try_wait(|_| {});
        self.reader.latest()
    }
}

fn assert_topic_type<T: Sample>(topic: &Topic) -> anyhow::Result<()> {
    struct TypeName;
    impl reckon_ipc_types::TopicVisitor for TypeName {
        type Output = &'static str;
        fn visit<U: Sample>(self, _: &'static Topic) -> &'static str {
            U::TYPE_NAME
        }
    }
    let expected = reckon_ipc_types::registry::visit(
        reckon_ipc_types::registry::find(topic.name)
            .with_context(|| format!("topic {} is not in the registry", topic.name))?,
        TypeName,
    );
    if expected != T::TYPE_NAME {
        anyhow::bail!(
            "topic {} carries {expected}, not {}",
            topic.name,
            T::TYPE_NAME
        );
    }
    Ok(())
}

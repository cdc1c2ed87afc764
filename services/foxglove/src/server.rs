//! The live view's I/O shell around [`crate::views`]: the registry topics it drains, the
//! server's channels, the callbacks for clients' setpoints and the thread that publishes them.

use crate::SCENE_TOPIC;
use crate::command::{self, Commands};
use crate::config::Settings;
use crate::gate::Gate;
use crate::views::{Emit, View, Views};
use anyhow::{Context, anyhow};
use foxglove::websocket::{ChannelView, Client, ClientChannel, ServerListener, Status};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};
use reckon_ipc_types::command::SetpointRefusal;
use reckon_ipc_types::registry::TopicVisitor;
use reckon_ipc_types::{HeadingSetpoint, Sample, TOPICS, Topic};
use reckon_kit::rate::RateLimit;
use reckon_kit::topic::{SubscriberOptions, TopicReader};
use reckon_kit::{IpcNode, Prefix, TopicPublisher};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};

/// Refusals written to the log (and the log view) per second at most, bursts of as many.
const LOGGED_REFUSALS_PER_S: f64 = 5.0;
/// Setpoints waiting for the command thread, at most.
pub const COMMAND_QUEUE: usize = 64;

/// A subscriber of any topic, as the live view drains it.
trait Drain {
    fn drain_into(
        &self,
        gate: &mut Gate,
        views: &mut Views,
        out: &mut Channels,
    ) -> anyhow::Result<usize>;
}

impl<T: Sample> Drain for TopicReader<T> {
    fn drain_into(
        &self,
        gate: &mut Gate,
        views: &mut Views,
        out: &mut Channels,
    ) -> anyhow::Result<usize> {
        let topic = self.topic();
        self.drain(|sample| {
            let forward = gate.admit(sample.header().published_ns);
            let bytes = reckon_ipc_types::layout::as_bytes(sample);
            views.on_sample(topic, bytes, sample.header(), forward, out);
        })
    }
}

struct Subscribe<'a>(&'a IpcNode);
impl TopicVisitor for Subscribe<'_> {
    type Output = anyhow::Result<Box<dyn Drain>>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> Self::Output {
        // No listener: the publishers do not wake the live view per sample. A drain every
        // 25 ms takes 2 samples of a 66.7 Hz topic: 64 leave room for a stall.
        // The daemon's recent events are worth seeing when a client connects.
        let history = if topic == reckon_ipc_types::registry::DAEMON_EVENTS {
            16
        } else {
            0
        };
        let options = SubscriberOptions {
            buffer_size: topic.history_depth.clamp(16, 64),
            history,
        };
        Ok(Box::new(TopicReader::<T>::new(self.0, topic, options)?))
    }
}

struct SchemaOf;
impl TopicVisitor for SchemaOf {
    type Output = Schema;
    fn visit<T: Sample>(self, _: &'static Topic) -> Schema {
        Schema::new(
            T::SCHEMA_NAME,
            "ros2msg",
            reckon_ipc_types::schema::ros2msg_text::<T>().into_bytes(),
        )
    }
}

/// The server's channels.
pub struct Channels {
    topics: Vec<Arc<RawChannel>>,
    views: Vec<Arc<RawChannel>>,
    scene: foxglove::Channel<foxglove::schemas::SceneUpdate>,
}

fn at(log_time_ns: u64) -> PartialMetadata {
    PartialMetadata {
        log_time: Some(log_time_ns),
    }
}

impl Emit for Channels {
    fn sample(&mut self, topic: &'static Topic, log_time_ns: u64, cdr: &[u8]) {
        if let Some(index) = TOPICS.iter().position(|t| *t == topic) {
            self.topics[index].log_with_meta(cdr, at(log_time_ns));
        }
    }

    fn view(&mut self, view: View, log_time_ns: u64, cdr: &[u8]) {
        if let Some(index) = View::ALL.iter().position(|v| *v == view) {
            self.views[index].log_with_meta(cdr, at(log_time_ns));
        }
    }

    fn scene(&mut self, log_time_ns: u64, update: &foxglove::schemas::SceneUpdate) {
        self.scene.log_with_meta(update, at(log_time_ns));
    }
}

/// The server's channels: every registry topic, every view, the scene.
pub fn channels(context: &Arc<foxglove::Context>) -> anyhow::Result<Channels> {
    let raw = |topic: String, schema: Schema| {
        ChannelBuilder::new(topic.clone())
            .message_encoding("cdr")
            .schema(schema)
            .context(context)
            .build_raw()
            .map_err(|e| anyhow!("creating the channel {topic}: {e}"))
    };
    let topics = TOPICS
        .iter()
        .map(|topic| {
            raw(
                format!("/{}", topic.name),
                reckon_ipc_types::registry::visit(topic, SchemaOf),
            )
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let views = View::ALL
        .iter()
        .map(|view| {
            let (name, text) = view.schema();
            raw(
                view.topic().to_string(),
                Schema::new(name, "ros2msg", text.into_bytes()),
            )
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let scene = ChannelBuilder::new(SCENE_TOPIC)
        .context(context)
        .build::<foxglove::schemas::SceneUpdate>();
    Ok(Channels {
        topics,
        views,
        scene,
    })
}

/// The server's callbacks: setpoints from clients, a new subscriber of the scene.
pub struct Listener {
    commands: Mutex<Commands<foxglove::websocket::ClientId>>,
    setpoints: SyncSender<HeadingSetpoint>,
    /// Lines for the log view, from the callbacks to the main loop.
    notes: Mutex<Vec<String>>,
    log_limit: Mutex<RateLimit>,
    scene_subscribed: AtomicBool,
}

impl Listener {
    fn refuse(&self, client: &Client, topic: &str, reason: SetpointRefusal, totals: String) {
        let message = format!("setpoint on {topic} refused: {reason} (refused so far: {totals})");
        client.send_status(Status::error(message.clone()));
        // The service's own log and the log view: a few a second at most, so a flooding
        // client cannot flood them (the counts in each line say what was left out).
        let logged = self
            .log_limit
            .lock()
            .is_ok_and(|mut limit| limit.admit(reckon_kit::monotonic_ns()));
        if !logged {
            return;
        }
        tracing::warn!("client {:?}: {message}", client.id());
        if let Ok(mut notes) = self.notes.lock()
            && notes.len() < 64
        {
            notes.push(message);
        }
    }
}

impl ServerListener for Listener {
    fn on_message_data(&self, client: Client, channel: &ClientChannel, payload: &[u8]) {
        let now_ns = reckon_kit::monotonic_ns();
        let Ok(mut commands) = self.commands.lock() else {
            return;
        };
        let result = if command::is_setpoint_topic(&channel.topic) {
            commands.receive(client.id(), &channel.encoding, payload, now_ns)
        } else {
            *commands
                .refused
                .entry(SetpointRefusal::Malformed)
                .or_insert(0) += 1;
            Err(SetpointRefusal::Malformed)
        };
        match result {
            Ok(setpoint) => match self.setpoints.try_send(setpoint) {
                Ok(()) => {}
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                    *commands
                        .refused
                        .entry(SetpointRefusal::RateLimited)
                        .or_insert(0) += 1;
                    let totals = commands.refusals_text();
                    drop(commands);
                    self.refuse(
                        &client,
                        &channel.topic,
                        SetpointRefusal::RateLimited,
                        totals,
                    );
                }
            },
            Err(reason) => {
                let totals = commands.refusals_text();
                drop(commands);
                self.refuse(&client, &channel.topic, reason, totals);
            }
        }
    }

    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        if channel.topic() == SCENE_TOPIC {
            self.scene_subscribed.store(true, Ordering::Relaxed);
        }
    }

    fn on_client_unadvertise(&self, client: Client, _channel: &ClientChannel) {
        if let Ok(mut commands) = self.commands.lock() {
            commands.forget(&client.id());
        }
    }
}

/// Publishes clients' setpoints into shared memory.
fn command_thread(prefix: &Prefix, setpoints: &Receiver<HeadingSetpoint>) -> anyhow::Result<()> {
    let node = IpcNode::new(prefix, "foxglove-in")?;
    let mut publisher =
        TopicPublisher::<HeadingSetpoint>::new(&node, reckon_ipc_types::registry::SETPOINT)?;
    while let Ok(setpoint) = setpoints.recv() {
        publisher.publish(setpoint, reckon_kit::monotonic_ns())?;
    }
    Ok(())
}

/// Every registry topic, drained on the live view's timer, each through its rate gate.
pub struct Topics {
    subscribers: Vec<Box<dyn Drain>>,
    gates: Vec<Gate>,
}

impl Topics {
    /// A reader (no listener) and a gate per registry topic.
    pub fn open(node: &IpcNode, settings: &Settings) -> anyhow::Result<Self> {
        let mut subscribers = Vec::new();
        let mut gates = Vec::new();
        for topic in TOPICS {
            subscribers.push(reckon_ipc_types::registry::visit(topic, Subscribe(node))?);
            gates.push(Gate::new(topic, settings.rate_of(topic)));
        }
        Ok(Self { subscribers, gates })
    }

    /// Drains every topic into the views and the channels.
    pub fn drain_into(&mut self, views: &mut Views, out: &mut Channels) -> anyhow::Result<()> {
        for (subscriber, gate) in self.subscribers.iter().zip(&mut self.gates) {
            subscriber.drain_into(gate, views, out)?;
        }
        Ok(())
    }
}

impl Listener {
    /// The callbacks of a server with `settings`; setpoints go to `setpoints`.
    pub fn new(settings: &Settings, setpoints: SyncSender<HeadingSetpoint>) -> Self {
        Self {
            commands: Mutex::new(Commands::new(
                settings.config.allow_commands,
                settings.command_validity_ns(),
                settings.config.command_rate_hz,
            )),
            setpoints,
            notes: Mutex::new(Vec::new()),
            log_limit: Mutex::new(RateLimit::new(LOGGED_REFUSALS_PER_S)),
            scene_subscribed: AtomicBool::new(false),
        }
    }

    /// The lines for the log view since the last call.
    pub fn take_notes(&self) -> Vec<String> {
        self.notes
            .lock()
            .map(|mut notes| std::mem::take(&mut *notes))
            .unwrap_or_default()
    }

    /// A client subscribed to the scene since the last call.
    pub fn scene_subscribed(&self) -> bool {
        self.scene_subscribed.swap(false, Ordering::Relaxed)
    }

    /// Logs what the clients' setpoints came to.
    pub fn log_summary(&self) {
        if let Ok(commands) = self.commands.lock() {
            tracing::info!(
                accepted = commands.accepted,
                "live view stopped; setpoints refused: {}",
                if commands.refused.is_empty() {
                    "none".to_string()
                } else {
                    commands.refusals_text()
                }
            );
        }
    }
}

/// Starts the thread that publishes clients' setpoints from `inbox` into shared memory; an
/// IPC failure in it ends the process (the daemon restarts the live view).
pub fn start_commands(prefix: &Prefix, inbox: Receiver<HeadingSetpoint>) -> anyhow::Result<()> {
    let prefix = prefix.clone();
    std::thread::Builder::new()
        .name("foxglove-in".into())
        .spawn(move || {
            if let Err(error) = command_thread(&prefix, &inbox) {
                tracing::error!("setpoints from Foxglove: {error:#}");
                std::process::exit(1);
            }
        })
        .context("starting the command thread")?;
    Ok(())
}

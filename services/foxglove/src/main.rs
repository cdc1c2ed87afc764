//! `reckon-foxglove`: the live view. Serves every reckon topic, the Foxglove views and a 3D
//! scene of the robot over the Foxglove WebSocket protocol (127.0.0.1:8765 by default), and
//! publishes clients' setpoints when `[foxglove] allow_commands = true`.
//!
//! It never holds the robot back: it drains its queues on its own timer (no per-sample
//! wake-ups on the control path), its subscribers use safe overflow, the server queues a
//! bounded backlog per client and drops a slow client's oldest messages, and it is a process
//! of its own.

use anyhow::{Context, anyhow};
use clap::Parser;
use foxglove::websocket::{Capability, ChannelView, Client, ClientChannel, ServerListener, Status};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema};
use reckon_foxglove::SCENE_TOPIC;
use reckon_foxglove::command::{self, Commands};
use reckon_foxglove::config::{self, Settings};
use reckon_foxglove::gate::Gate;
use reckon_foxglove::views::{Emit, View, ViewOptions, Views};
use reckon_ipc_types::command::SetpointRefusal;
use reckon_ipc_types::registry::TopicVisitor;
use reckon_ipc_types::{HeadingSetpoint, Sample, TOPICS, Topic, heartbeat_state, log_level};
use reckon_kit::rate::RateLimit;
use reckon_kit::topic::{SubscriberOptions, TopicReader};
use reckon_kit::{CommonArgs, HeartbeatPublisher, IpcNode, Prefix, TopicPublisher};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Live view of a reckon robot in Foxglove (WebSocket protocol, `foxglove.websocket.v1`).
///
/// Open Foxglove, "Open connection", Foxglove WebSocket, ws://127.0.0.1:8765, and load the
/// layout docs/foxglove/reckon.json. From another machine: ssh -L 8765:127.0.0.1:8765 robot.
///
/// Example: reckon-foxglove --config /etc/reckon/robot.toml   ([foxglove] table)
#[derive(Debug, Parser)]
#[command(name = "reckon-foxglove", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The daemon's configuration, whose [foxglove] table sets the address, the rate limits
    /// and whether clients may command (defaults without it: 127.0.0.1:8765, no commands).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Listen on this port instead of the configuration's (0: any free port).
    #[arg(long)]
    port: Option<u16>,
}

/// How often the queues are drained and the views updated.
const DRAIN_PERIOD: Duration = Duration::from_millis(25);
/// Refusals written to the log (and the log view) per second at most, bursts of as many.
const LOGGED_REFUSALS_PER_S: f64 = 5.0;
/// Setpoints waiting for the command thread, at most.
const COMMAND_QUEUE: usize = 64;

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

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
            if let Some(bytes) = reckon_ipc_types::layout::as_bytes(sample) {
                let forward = gate.admit(sample.header().published_ns);
                views.on_sample(topic, bytes, sample.header(), forward, out);
            }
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
struct Channels {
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

fn channels(context: &Arc<foxglove::Context>) -> anyhow::Result<Channels> {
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
struct Listener {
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

fn run(args: &Args) -> anyhow::Result<()> {
    let settings: Settings = config::load(args.config.as_deref())?;
    let prefix = args.common.prefix()?;
    let port = args.port.unwrap_or(settings.config.port);
    let node = IpcNode::new(&prefix, "foxglove")?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "foxglove")?;
    let mut subscribers = Vec::new();
    let mut gates = Vec::new();
    for topic in TOPICS {
        subscribers.push(reckon_ipc_types::registry::visit(topic, Subscribe(&node))?);
        gates.push(Gate::new(topic, settings.rate_of(topic)));
    }

    let (setpoints, inbox) = std::sync::mpsc::sync_channel(COMMAND_QUEUE);
    let listener = Arc::new(Listener {
        commands: Mutex::new(Commands::new(
            settings.config.allow_commands,
            settings.command_validity_ns(),
            settings.config.command_rate_hz,
        )),
        setpoints,
        notes: Mutex::new(Vec::new()),
        log_limit: Mutex::new(RateLimit::new(LOGGED_REFUSALS_PER_S)),
        scene_subscribed: AtomicBool::new(false),
    });
    if settings.config.allow_commands {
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
    }

    let context = foxglove::Context::new();
    let mut out = channels(&context)?;
    let capabilities: Vec<Capability> = if settings.config.allow_commands {
        vec![Capability::ClientPublish]
    } else {
        Vec::new()
    };
    let server = foxglove::WebSocketServer::new()
        .name(format!("reckon ({})", prefix.as_str()))
        .bind(settings.bind.to_string(), port)
        .context(&context)
        .capabilities(capabilities)
        .supported_encodings(["cdr", "json"])
        .message_backlog_size(settings.config.client_backlog)
        .listener(Arc::clone(&listener) as Arc<dyn ServerListener>)
        .start_blocking()
        .map_err(|e| anyhow!("cannot serve Foxglove on {}:{port}: {e}", settings.bind))?;
    let address = format!("ws://{}:{}", settings.bind, server.port());
    if !settings.bind.is_loopback() {
        tracing::warn!(
            "serving {address} beyond this machine: anyone who reaches it sees every topic{}",
            if settings.config.allow_commands {
                " and can command the robot"
            } else {
                ""
            }
        );
    }
    // One line on stdout a person (or a test) can read: where to connect.
    println!(
        "reckon-foxglove: serving {address} (commands {})",
        if settings.config.allow_commands {
            "allowed"
        } else {
            "off"
        }
    );

    let mut views = Views::new(ViewOptions {
        scene_period_ns: (1e9 / settings.config.scene_rate_hz) as u64,
        trajectory_period_ns: (1e9 / settings.config.trajectory_rate_hz) as u64,
        trajectory_spacing_m: settings.config.trajectory_spacing_m,
        trajectory_max_points: settings.config.trajectory_max_points,
    });
    let waitset = node.waitset()?;
    let drain = waitset
        .attach_interval(DRAIN_PERIOD)
        .map_err(|e| anyhow!("{e:?}"))?;
    heartbeat.beat_or_warn(heartbeat_state::RUNNING);
    let health = |_: &()| heartbeat_state::RUNNING;
    reckon_kit::event_loop::run(&waitset, &mut heartbeat, &mut (), health, |_, id| {
        if !id.has_event_from(&drain) {
            return Ok(());
        }
        for (subscriber, gate) in subscribers.iter().zip(&mut gates) {
            subscriber.drain_into(gate, &mut views, &mut out)?;
        }
        let now_ns = reckon_kit::monotonic_ns();
        let notes = listener
            .notes
            .lock()
            .map(|mut notes| std::mem::take(&mut *notes))
            .unwrap_or_default();
        for note in notes {
            views.log(now_ns, log_level::WARNING, &note, &mut out);
        }
        if listener.scene_subscribed.swap(false, Ordering::Relaxed) {
            views.resend_trajectories();
        }
        views.tick(now_ns, &mut out);
        Ok(())
    })?;
    let _ = server.stop();
    if let Ok(commands) = listener.commands.lock() {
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
    Ok(())
}

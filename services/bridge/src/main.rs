//! `reckon-bridge`: forwards the robot's topics from shared memory to Zenoh
//! (`reckon/<robot>/<topic>`, the sample bytes with the layout fingerprint attached), each
//! within its rate limit, and publishes remote setpoints from `reckon/<robot>/control/setpoint`
//! into shared memory with a deadline on the robot's clock. While it runs it holds the
//! liveliness token `reckon/<robot>/@alive` and answers `reckon/<robot>/@info` (JSON).
//!
//! It never holds the robot back: subscribers use safe overflow (a slow bridge loses its own
//! oldest samples, the publishers never wait), Zenoh drops messages under congestion instead
//! of blocking, and the bridge is a process of its own.

use anyhow::{Context, anyhow};
use clap::Parser;
use iceoryx2::port::listener::Listener;
use reckon_bridge::config::{self, Route};
use reckon_bridge::inbound::{Gate, Policy};
use reckon_bridge::info::{BridgeInfo, OutRoute};
use reckon_bridge::rate::{self, RateLimit};
use reckon_bridge::session::{self, ZenohArgs};
use reckon_bridge::wire::Envelope;
use reckon_bridge::{command, keys};
use reckon_ipc_types::command::SetpointRefusal;
use reckon_ipc_types::registry::{self, TopicVisitor};
use reckon_ipc_types::{HeadingSetpoint, Sample, Topic, heartbeat_state};
use reckon_kit::logging::Limiter;
use reckon_kit::topic::{SubscriberOptions, Watcher};
use reckon_kit::{CommonArgs, HeartbeatPublisher, Ipc, IpcNode, Prefix, TopicPublisher};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// The Zenoh bridge of one robot: its topics out to the network, setpoints in.
///
/// Example: reckon-bridge --robot-id robot1 --config /etc/reckon/robot.toml   ([bridge] table)
#[derive(Debug, Parser)]
#[command(name = "reckon-bridge", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The daemon's configuration, whose [bridge] table says what to forward (defaults
    /// without it: the pose at 10 Hz, sensors and compass at 2 Hz, the daemon's status and
    /// events; setpoints in).
    #[arg(long)]
    config: Option<PathBuf>,
    /// This robot's id, the second chunk of its keys: reckon/<robot-id>/<topic>.
    #[arg(long, env = "RECKON_ROBOT_ID")]
    robot_id: String,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

/// Counters of one outgoing topic.
#[derive(Debug, Default)]
struct OutStats {
    forwarded: AtomicU64,
    skipped: AtomicU64,
    failed: AtomicU64,
}

/// A subscriber of any topic, as the bridge forwards it.
trait Forward {
    /// The listener of a topic forwarded sample by sample; `None` for a downsampled topic,
    /// read on its timer (no listener: its publisher does not wake the bridge at all).
    fn listener(&self) -> Option<&Listener<Ipc>>;
    /// Every queued sample, within the rate limit.
    fn forward_each(&self, sender: &mut Sender, now_ns: u64);
    /// Only the newest queued sample.
    fn forward_newest(&self, sender: &mut Sender, now_ns: u64);
}

/// The Zenoh side of one outgoing topic.
struct Sender {
    publisher: zenoh::pubsub::Publisher<'static>,
    limit: RateLimit,
    envelope: Envelope,
    /// The layout fingerprint every message carries (built once; clones share it).
    attachment: zenoh::bytes::ZBytes,
    stats: Arc<OutStats>,
    warnings: Limiter,
}

impl Sender {
    /// Sends one sample; a failure is counted (and logged every 10 s), never fatal.
    fn put<T: Sample>(&mut self, sample: &T, now_ns: u64) {
        let payload = self.envelope.payload(sample).to_vec();
        match self
            .publisher
            .put(payload)
            .attachment(self.attachment.clone())
            .wait()
        {
            Ok(()) => {
                self.stats.forwarded.fetch_add(1, Ordering::Relaxed);
            }
            Err(error) => {
                self.stats.failed.fetch_add(1, Ordering::Relaxed);
                if self.warnings.allow("send", now_ns) {
                    tracing::warn!(
                        "sending {} to Zenoh failed: {error}",
                        self.publisher.key_expr()
                    );
                }
            }
        }
    }
}

impl<T: Sample> Forward for Watcher<T> {
    fn listener(&self) -> Option<&Listener<Ipc>> {
        Watcher::listener(self)
    }

    fn forward_each(&self, sender: &mut Sender, now_ns: u64) {
        let result = self.drain(|sample| {
            if sender.limit.admit(now_ns) {
                sender.put(sample, now_ns);
            } else {
                sender.stats.skipped.fetch_add(1, Ordering::Relaxed);
            }
        });
        if let Err(error) = result {
            tracing::warn!("{error:#}");
        }
    }

    fn forward_newest(&self, sender: &mut Sender, now_ns: u64) {
        let mut newest = None;
        let mut count = 0u64;
        if let Err(error) = self.drain(|sample| {
            newest = Some(*sample);
            count += 1;
        }) {
            tracing::warn!("{error:#}");
        }
        if let Some(sample) = newest {
            sender
                .stats
                .skipped
                .fetch_add(count.saturating_sub(1), Ordering::Relaxed);
            sender.put(&sample, now_ns);
        }
    }
}

struct MakeForwarder<'a> {
    node: &'a IpcNode,
    session: &'a zenoh::Session,
    robot: &'a str,
    route: Route,
    stats: Arc<OutStats>,
}

impl TopicVisitor for MakeForwarder<'_> {
    type Output = anyhow::Result<(Box<dyn Forward>, Sender)>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> Self::Output {
        let downsampled = rate::downsampled(topic, self.route.max_rate_hz);
        let options = if downsampled {
            SubscriberOptions::LATEST
        } else {
            SubscriberOptions {
                buffer_size: topic.history_depth.clamp(8, 64),
                history: 0,
            }
        };
        let subscriber = Watcher::<T>::new(self.node, topic, options, !downsampled)?;
        let key = keys::topic_key(self.robot, topic.name);
        let priority = if topic.rate_hz > 0.0 {
            Priority::Data
        } else {
            Priority::DataHigh
        };
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .priority(priority)
            .wait()
            .map_err(|e| anyhow!("declaring the Zenoh publisher {key}: {e}"))?;
        let sender = Sender {
            publisher,
            // A downsampled topic is paced by its timer.
            limit: RateLimit::new(if downsampled {
                0.0
            } else {
                self.route.max_rate_hz
            }),
            envelope: Envelope::new(),
            attachment: Envelope::new().attachment().to_vec().into(),
            stats: self.stats,
            warnings: Limiter::default(),
        };
        Ok((Box::new(subscriber), sender))
    }
}

fn run(args: &Args) -> anyhow::Result<()> {
    keys::validate_robot_id(&args.robot_id).map_err(|e| anyhow!("--robot-id: {e}"))?;
    let robot = args.robot_id.as_str();
    let settings = config::load(args.config.as_deref())?;
    let prefix = args.common.prefix()?;
    let options = args
        .zenoh
        .over(&settings.config, session::Who::Robot(robot))?;
    let session = session::open(&options)?;
    let policy = match &options.security {
        session::Security::Fleet(identity) => Policy::Fleet(identity.manifest.clone()),
        session::Security::Insecure => {
            tracing::warn!(
                "insecure: plain TCP on loopback, no certificates; anyone on this machine may command"
            );
            Policy::Insecure
        }
    };
    let node = IpcNode::new(&prefix, "bridge")?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "bridge")?;

    let mut forwarders: Vec<(Box<dyn Forward>, bool)> = Vec::new();
    let mut senders: Vec<Sender> = Vec::new();
    let mut out_stats = Vec::new();
    for route in &settings.out {
        let stats = Arc::new(OutStats::default());
        out_stats.push((*route, Arc::clone(&stats)));
        let (forwarder, sender) = registry::visit(
            route.topic,
            MakeForwarder {
                node: &node,
                session: &session,
                robot,
                route: *route,
                stats,
            },
        )?;
        forwarders.push((forwarder, rate::downsampled(route.topic, route.max_rate_hz)));
        senders.push(sender);
    }

    let gates: Vec<(Route, Arc<Mutex<Gate>>)> = settings
        .inbound
        .iter()
        .map(|route| {
            let gate = Gate::new(robot, route.topic, route.max_rate_hz, policy.clone());
            (*route, Arc::new(Mutex::new(gate)))
        })
        .collect();
    let validity_ns = reckon_ipc_types::time::ms_to_ns(settings.config.command_validity_ms);
    for (route, gate) in &gates {
        let (prefix, session, route, gate) =
            (prefix.clone(), session.clone(), *route, Arc::clone(gate));
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || {
                if let Err(error) = inbound(&prefix, &session, route, validity_ns, &gate) {
                    tracing::error!("commands from the network: {error:#}");
                    std::process::exit(1);
                }
            })
            .context("starting the command thread")?;
    }

    let info = {
        let robot = robot.to_string();
        let command_validity_ms = settings.config.command_validity_ms;
        let options = options.clone();
        move || info_json(&robot, command_validity_ms, &options, &out_stats, &gates)
    };
    let info_key = keys::info_key(robot);
    let _queryable = session
        .declare_queryable(info_key.clone())
        .callback(move |query| {
            let reply = info().json().to_string();
            if let Err(error) = query.reply(info_key.clone(), reply).wait() {
                tracing::debug!("answering an info query: {error}");
            }
        })
        .wait()
        .map_err(|e| anyhow!("declaring the info queryable: {e}"))?;
    let token = session
        .liveliness()
        .declare_token(keys::alive_key(robot))
        .wait()
        .map_err(|e| anyhow!("declaring the liveliness token: {e}"))?;
    tracing::info!(
        robot,
        zenoh_id = %session.zid(),
        out = settings.out.len(),
        identity = options.identity_name(),
        "bridge running: connect {:?}, listen {:?}, multicast {}",
        options.connect,
        options.listen,
        options.multicast
    );

    let waitset = node.waitset()?;
    let mut guards = Vec::new();
    for (forwarder, _) in &forwarders {
        let guard = match forwarder.listener() {
            Some(listener) => Some(
                waitset
                    .attach_notification(listener)
                    .map_err(|e| anyhow!("{e:?}"))?,
            ),
            None => None,
        };
        guards.push(guard);
    }
    let mut tickers = Vec::new();
    for (route, (_, downsampled)) in settings.out.iter().zip(&forwarders) {
        tickers.push(if *downsampled {
            let period = Duration::from_secs_f64(1.0 / route.max_rate_hz);
            Some(
                waitset
                    .attach_interval(period)
                    .map_err(|e| anyhow!("{e:?}"))?,
            )
        } else {
            None
        });
    }
    heartbeat.beat_or_warn(heartbeat_state::RUNNING);
    let health = |_: &()| heartbeat_state::RUNNING;
    reckon_kit::event_loop::run(&waitset, &mut heartbeat, &mut (), health, |_, id| {
        let now_ns = reckon_kit::monotonic_ns();
        for (index, ((forwarder, _), sender)) in forwarders.iter().zip(&mut senders).enumerate() {
            if guards[index]
                .as_ref()
                .is_some_and(|guard| id.has_event_from(guard))
            {
                forwarder.forward_each(sender, now_ns);
            }
            if tickers[index]
                .as_ref()
                .is_some_and(|ticker| id.has_event_from(ticker))
            {
                forwarder.forward_newest(sender, now_ns);
            }
        }
        Ok(())
    })?;
    // Leave at once, so ground stations see it now rather than at a timeout.
    drop(token);
    let _ = session.close().wait();
    Ok(())
}

/// Publishes remote setpoints into shared memory: each through the gate (sender, role, bytes,
/// values, the sender's own rate limit), refusals counted there and logged every 10 s.
fn inbound(
    prefix: &Prefix,
    session: &zenoh::Session,
    route: Route,
    validity_ns: u64,
    gate: &Mutex<Gate>,
) -> anyhow::Result<()> {
    let node = IpcNode::new(prefix, "bridge-in")?;
    let mut publisher = TopicPublisher::<HeadingSetpoint>::new(&node, route.topic)?;
    let key = gate
        .lock()
        .map_err(|_| anyhow!("the command gate is poisoned"))?
        .key_expr();
    let subscriber = session
        .declare_subscriber(key.clone())
        .wait()
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))?;
    // Refusals are logged at most every 10 s (whoever sends them: a flood from many senders
    // must not flood the log either); the counts per sender are in `@info`.
    let mut warnings = Limiter::default();
    while let Ok(sample) = subscriber.recv() {
        let now_ns = reckon_kit::monotonic_ns();
        let payload = sample.payload().to_bytes();
        let attachment = sample.attachment().map(|a| a.to_bytes());
        let verdict = gate
            .lock()
            .map_err(|_| anyhow!("the command gate is poisoned"))?
            .admit(
                sample.key_expr().as_str(),
                &payload,
                attachment.as_deref(),
                now_ns,
            );
        match verdict {
            Ok(remote) => {
                publisher.publish(command::localise(&remote, now_ns, validity_ns), now_ns)?;
            }
            Err(refused) => {
                if refused.reason != SetpointRefusal::RateLimited
                    && warnings.allow("refused", now_ns)
                {
                    tracing::warn!(
                        "refused a command from {} on {}: {}",
                        refused.sender,
                        sample.key_expr(),
                        refused.detail
                    );
                }
            }
        }
    }
    Ok(())
}

fn info_json(
    robot: &str,
    command_validity_ms: u64,
    options: &session::SessionOptions,
    out: &[(Route, Arc<OutStats>)],
    inbound: &[(Route, Arc<Mutex<Gate>>)],
) -> BridgeInfo {
    let load = |counter: &AtomicU64| counter.load(Ordering::Relaxed);
    BridgeInfo {
        robot: robot.to_string(),
        pid: std::process::id(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        layout_fingerprint: format!("{:016x}", reckon_ipc_types::layout_fingerprint()),
        command_validity_ms,
        certificate: options.identity_name().to_string(),
        security: match options.security {
            session::Security::Fleet(_) => "mutual-tls",
            session::Security::Insecure => "insecure",
        }
        .to_string(),
        connect: options.connect.clone(),
        listen: options.listen.clone(),
        multicast: options.multicast,
        out: out
            .iter()
            .map(|(route, stats)| OutRoute {
                topic: route.topic.name.to_string(),
                max_rate_hz: route.max_rate_hz,
                mode: if rate::downsampled(route.topic, route.max_rate_hz) {
                    "newest on a timer"
                } else {
                    "each sample"
                }
                .to_string(),
                forwarded: load(&stats.forwarded),
                skipped: load(&stats.skipped),
                failed: load(&stats.failed),
            })
            .collect(),
        inbound: inbound
            .iter()
            .map(|(_, gate)| gate.lock().map(|g| g.info()).unwrap_or_default())
            .collect(),
    }
}

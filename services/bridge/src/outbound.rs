//! The robot's topics out to Zenoh (I/O): a forwarder per `[bridge] out` route, each sample
//! within its rate limit or the newest on a timer, counted; and the `@info` reply built from
//! those counts and the inbound gates.

use crate::config::Route;
use crate::inbound::Gate;
use crate::info::{BridgeInfo, OutRoute};
use crate::keys;
use crate::rate::{self, RateLimit};
use crate::session;
use crate::wire::Envelope;
use anyhow::{Context, anyhow};
use iceoryx2::port::listener::Listener;
use reckon_ipc_types::heartbeat_state;
use reckon_ipc_types::registry::TopicVisitor;
use reckon_ipc_types::{Sample, Topic};
use reckon_kit::logging::Limiter;
use reckon_kit::topic::{SubscriberOptions, Watcher};
use reckon_kit::{HeartbeatPublisher, Ipc, IpcNode};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// Counters of one outgoing topic.
#[derive(Debug, Default)]
pub struct OutStats {
    /// Samples sent.
    pub forwarded: AtomicU64,
    /// Samples left out by the rate limit.
    pub skipped: AtomicU64,
    /// Sends that failed.
    pub failed: AtomicU64,
}

/// A subscriber of any topic, as the bridge forwards it.
pub trait Forward {
    /// The listener of a topic forwarded sample by sample; `None` for a downsampled topic,
    /// read on its timer (no listener: its publisher does not wake the bridge at all).
    fn listener(&self) -> Option<&Listener<Ipc>>;
    /// Every queued sample, within the rate limit.
    fn forward_each(&self, sender: &mut Sender, now_ns: u64);
    /// Only the newest queued sample.
    fn forward_newest(&self, sender: &mut Sender, now_ns: u64);
}

/// The Zenoh side of one outgoing topic.
pub struct Sender {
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
    pub fn put<T: Sample>(&mut self, sample: &T, now_ns: u64) {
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

/// Makes the forwarder and the sender of one route (a [`TopicVisitor`] over its topic).
pub struct MakeForwarder<'a> {
    /// The bridge's node.
    pub node: &'a IpcNode,
    /// The Zenoh session.
    pub session: &'a zenoh::Session,
    /// This robot's id.
    pub robot: &'a str,
    /// The route.
    pub route: Route,
    /// Its counters.
    pub stats: Arc<OutStats>,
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

/// Every `[bridge] out` route of the bridge: its forwarder, its sender and its counters.
pub struct Outbound {
    routes: Vec<Route>,
    forwarders: Vec<Box<dyn Forward>>,
    senders: Vec<Sender>,
    stats: Vec<Arc<OutStats>>,
}

impl Outbound {
    /// A forwarder and a Zenoh publisher per route.
    pub fn open(
        node: &IpcNode,
        session: &zenoh::Session,
        robot: &str,
        routes: &[Route],
    ) -> anyhow::Result<Self> {
        let mut outbound = Self {
            routes: routes.to_vec(),
            forwarders: Vec::with_capacity(routes.len()),
            senders: Vec::with_capacity(routes.len()),
            stats: Vec::with_capacity(routes.len()),
        };
        for route in routes {
            let stats = Arc::new(OutStats::default());
            let (forwarder, sender) = reckon_ipc_types::registry::visit(
                route.topic,
                MakeForwarder {
                    node,
                    session,
                    robot,
                    route: *route,
                    stats: Arc::clone(&stats),
                },
            )?;
            outbound.forwarders.push(forwarder);
            outbound.senders.push(sender);
            outbound.stats.push(stats);
        }
        Ok(outbound)
    }

    /// Each route's counters (shared with the `@info` reply).
    pub fn stats(&self) -> Vec<(Route, Arc<OutStats>)> {
        self.routes
            .iter()
            .copied()
            .zip(self.stats.iter().cloned())
            .collect()
    }

    /// Forwards until SIGTERM/SIGINT: a topic sent sample by sample wakes the bridge through
    /// its listener; a downsampled one is read on its own timer.
    pub fn run(&mut self, heartbeat: &mut HeartbeatPublisher) -> anyhow::Result<()> {
        let mut waiter = reckon_kit::Waiter::new()?;
        let mut guards = Vec::new();
        let mut tickers = Vec::new();
        for (route, forwarder) in self.routes.iter().zip(&self.forwarders) {
            guards.push(match forwarder.listener() {
                Some(listener) => Some(
                    waiter
                        .attach(listener)
                        .with_context(|| format!("attaching {}", route.topic.name))?,
                ),
                None => None,
            });
            tickers.push(if rate::downsampled(route.topic, route.max_rate_hz) {
                let period = Duration::from_secs_f64(1.0 / route.max_rate_hz);
                Some(
                    waiter
                        .attach_interval(period)
                        .with_context(|| format!("a timer for {}", route.topic.name))?,
                )
            } else {
                None
            });
        }
        heartbeat.beat_or_warn(heartbeat_state::RUNNING);
        let health = |_: &()| heartbeat_state::RUNNING;
        let (forwarders, senders) = (&self.forwarders, &mut self.senders);
        reckon_kit::event_loop::run(&mut waiter, heartbeat, &mut (), health, |_, woken| {
            let now_ns = reckon_kit::monotonic_ns();
            for (index, (forwarder, sender)) in
                forwarders.iter().zip(senders.iter_mut()).enumerate()
            {
                if guards[index].is_some_and(|source| woken.by(source)) {
                    forwarder.forward_each(sender, now_ns);
                }
                if tickers[index].is_some_and(|source| woken.by(source)) {
                    forwarder.forward_newest(sender, now_ns);
                }
            }
            Ok(())
        })
    }
}

/// The `@info` reply from the routes' counters and the inbound gates.
pub fn bridge_info(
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

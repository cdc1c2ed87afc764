//! The remote side of `reckon list|echo|hz|status|pub --remote [ROBOT]`: the same commands on
//! robots reached over Zenoh through their bridges (`reckon/<robot>/<topic>`), from a ground
//! station or another robot.

use crate::watch::{Arrival, Source};
use anyhow::{anyhow, bail};
use reckon_bridge::info::BridgeInfo;
use reckon_bridge::keys;
use reckon_bridge::session::ZenohArgs;
use reckon_bridge::wire::Envelope;
use reckon_ipc_types::registry::TopicVisitor;
use reckon_ipc_types::{DaemonStatus, Sample, Topic, registry};
use std::collections::BTreeMap;
use std::io::Write;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How long `--remote` without a robot listens for robots to answer.
pub const DISCOVERY: Duration = Duration::from_secs(2);

/// `*` or a valid robot id; a topic given where the robot goes gets a hint.
pub fn selector(robot: &str) -> anyhow::Result<&str> {
    if robot == "*" {
        return Ok(robot);
    }
    if robot.contains('/') {
        bail!(
            "--remote {robot:?}: robot ids have no '/'; to mean every robot, put --remote after the topic or write --remote='*'"
        );
    }
    keys::validate_robot_id(robot).map_err(|e| anyhow!("--remote: {e}"))?;
    Ok(robot)
}

/// Opens the ground station's Zenoh session.
pub fn open(zenoh: &ZenohArgs) -> anyhow::Result<zenoh::Session> {
    Ok(open_as(zenoh)?.0)
}

/// Opens the ground station's Zenoh session; also the name it sends under (its
/// certificate's, or `--as` / "insecure" without a fleet).
pub fn open_as(zenoh: &ZenohArgs) -> anyhow::Result<(zenoh::Session, String)> {
    let options = zenoh.options()?;
    let name = match (&options.security, &zenoh.as_name) {
        (reckon_bridge::session::Security::Insecure, Some(name)) => {
            reckon_bridge::fleet::validate_name(name).map_err(|e| anyhow!("--as: {e}"))?;
            name.clone()
        }
        _ => options.identity_name().to_string(),
    };
    Ok((reckon_bridge::session::open(&options)?, name))
}

fn nobody(robot: &str, what: &str) -> anyhow::Error {
    if robot == "*" {
        anyhow!(
            "no robot answered within {:.0} s ({what}): is a bridge running (`reckon up --robots N`, `reckon start bridge`) and reachable (multicast on this network, or --connect)?",
            DISCOVERY.as_secs_f64()
        )
    } else {
        anyhow!(
            "robot {robot} did not answer ({what}): is its bridge running and reachable (multicast on this network, or --connect)?"
        )
    }
}

/// The bridges' info, by robot: asked until `robot` answered, or for [`DISCOVERY`].
fn infos(session: &zenoh::Session, robot: &str) -> anyhow::Result<BTreeMap<String, BridgeInfo>> {
    let mut found = BTreeMap::new();
    let end = Instant::now()
        + if robot == "*" {
            DISCOVERY
        } else {
            DISCOVERY * 2
        };
    while Instant::now() < end && (robot == "*" || found.is_empty()) {
        let replies = session
            .get(keys::info_key(robot))
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| anyhow!("asking the bridges: {e}"))?;
        let asked = Instant::now();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let text = sample
                    .payload()
                    .try_to_string()
                    .unwrap_or_default()
                    .to_string();
                if let Some(info) = BridgeInfo::parse(&text) {
                    found.insert(info.robot.clone(), info);
                }
            }
        }
        // Routes to robots appear as sessions connect: ask again after a pause.
        std::thread::sleep(Duration::from_millis(300).saturating_sub(asked.elapsed()));
    }
    Ok(found)
}

/// `reckon list --remote [ROBOT]`: what each robot's bridge forwards, with its counters.
pub fn list(robot: &str, json: bool, zenoh: &ZenohArgs) -> anyhow::Result<()> {
    let robot = selector(robot)?;
    let session = open(zenoh)?;
    let infos = infos(&session, robot)?;
    if infos.is_empty() {
        return Err(nobody(robot, "bridge info"));
    }
    let mut out = std::io::stdout().lock();
    if !json {
        writeln!(
            out,
            "{:<12} {:<26} {:<4} {:>11} {:<18} {:>10} {:>9} {:>8}",
            "ROBOT", "TOPIC", "DIR", "MAX_RATE_HZ", "MODE", "FORWARDED", "SKIPPED", "REFUSED"
        )?;
    }
    for (id, info) in &infos {
        if json {
            writeln!(out, "{}", info.json())?;
            continue;
        }
        for row in &info.out {
            writeln!(
                out,
                "{:<12} {:<26} {:<4} {:>11} {:<18} {:>10} {:>9} {:>8}",
                id,
                row.topic,
                "out",
                rate_text(row.max_rate_hz),
                row.mode,
                row.forwarded,
                row.skipped,
                "-"
            )?;
        }
        for row in &info.inbound {
            writeln!(
                out,
                "{:<12} {:<26} {:<4} {:>11} {:<18} {:>10} {:>9} {:>8}",
                id,
                row.topic,
                "in",
                rate_text(row.max_rate_hz),
                "command",
                row.published,
                row.limited,
                row.rejected
            )?;
        }
    }
    Ok(())
}

fn rate_text(rate_hz: f64) -> String {
    if rate_hz > 0.0 {
        format!("{rate_hz}")
    } else {
        "every".into()
    }
}

/// `reckon status --remote [ROBOT]`: each robot's daemon status.
pub fn status(robot: &str, json: bool, zenoh: &ZenohArgs) -> anyhow::Result<()> {
    let mut remote = Remote::subscribe(robot, registry::DAEMON_STATUS, zenoh)?;
    let robot = selector(robot)?;
    let mut found: BTreeMap<String, DaemonStatus> = BTreeMap::new();
    let end = Instant::now()
        + if robot == "*" {
            DISCOVERY
        } else {
            DISCOVERY * 2
        };
    while robot == "*" || found.is_empty() {
        let Some((id, status)) = remote.next::<DaemonStatus>(end)? else {
            break;
        };
        found.insert(id, status);
    }
    if found.is_empty() {
        return Err(nobody(robot, "daemon/status"));
    }
    // The bridges' certificates and the commands they took and refused, by sender.
    let bridges = infos(&remote._session, robot).unwrap_or_default();
    for (id, status) in &found {
        let info = bridges.get(id);
        if json {
            let mut value = crate::stack::status_json(status);
            value["robot"] = id.as_str().into();
            if let Some(info) = info {
                value["bridge"] = serde_json::json!({
                    "certificate": info.certificate,
                    "security": info.security,
                    "in": info.json()["in"],
                });
            }
            println!("{value}");
        } else {
            println!("robot {id}: reckond pid {}", status.daemon_pid);
            crate::stack::print_status_table(status);
            if let Some(info) = info {
                println!("{}", bridge_summary(info));
            }
            println!();
        }
    }
    Ok(())
}

/// One line per command topic: the bridge's certificate, and each sender's commands taken
/// and refused by reason.
fn bridge_summary(info: &BridgeInfo) -> String {
    let mut text = format!(
        "bridge: certificate {} ({})",
        info.certificate, info.security
    );
    for route in &info.inbound {
        let senders: Vec<String> = route
            .senders
            .iter()
            .map(|(sender, counts)| {
                let refused: Vec<String> = counts
                    .refused
                    .iter()
                    .map(|(reason, n)| format!("{reason} {n}"))
                    .collect();
                if refused.is_empty() {
                    format!("{sender}: {} taken", counts.published)
                } else {
                    format!(
                        "{sender}: {} taken, refused {}",
                        counts.published,
                        refused.join(", ")
                    )
                }
            })
            .collect();
        text.push_str(&format!(
            "\n{}: {}",
            route.topic,
            if senders.is_empty() {
                "no commands yet".to_string()
            } else {
                senders.join("; ")
            }
        ));
    }
    text
}

/// A subscription to one topic of one robot (or of every robot): a [`Source`] for echo and hz.
pub struct Remote {
    _session: zenoh::Session,
    key: String,
    subscriber:
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    envelope: Envelope,
    /// Robots whose refused messages were reported (once each).
    warned: Vec<String>,
}

impl Remote {
    pub fn subscribe(robot: &str, topic: &Topic, zenoh: &ZenohArgs) -> anyhow::Result<Self> {
        let robot = selector(robot)?;
        let session = open(zenoh)?;
        let key = keys::topic_key(robot, topic.name);
        let subscriber = session
            .declare_subscriber(key.clone())
            .wait()
            .map_err(|e| anyhow!("subscribing to {key}: {e}"))?;
        Ok(Self {
            _session: session,
            key,
            subscriber,
            envelope: Envelope::new(),
            warned: Vec::new(),
        })
    }

    /// The next sample of `T` and its robot, waiting until `deadline`; `None` when it passed.
    /// Messages the envelope refuses are skipped, reported once per robot.
    fn next<T: Sample>(&mut self, deadline: Instant) -> anyhow::Result<Option<(String, T)>> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let sample = match self.subscriber.recv_timeout(left) {
                Ok(Some(sample)) => sample,
                Ok(None) => return Ok(None),
                Err(error) => bail!("receiving {}: {error}", self.key),
            };
            let key = sample.key_expr().as_str();
            let Some((robot, _)) = keys::parse_topic_key(key) else {
                continue;
            };
            let payload = sample.payload().to_bytes();
            let attachment = sample.attachment().map(|a| a.to_bytes());
            match self.envelope.open::<T>(&payload, attachment.as_deref()) {
                Ok(value) => return Ok(Some((robot.to_string(), value))),
                Err(rejected) => {
                    if !self.warned.iter().any(|w| w == robot) {
                        eprintln!("reckon: refusing {key}: {rejected}");
                        self.warned.push(robot.to_string());
                    }
                }
            }
        }
    }
}

impl<T: Sample> Source<T> for Remote {
    fn wait(
        &mut self,
        deadline: Instant,
        each: &mut dyn FnMut(Arrival<'_, T>),
    ) -> anyhow::Result<bool> {
        if let Some((robot, sample)) = self.next::<T>(deadline)? {
            each(Arrival {
                robot: Some(&robot),
                origin: 0,
                stamp_ns: reckon_kit::monotonic_ns(),
                sample: &sample,
            });
        }
        Ok(true)
    }

    fn silence(&self, waited: Duration) -> anyhow::Error {
        anyhow!(
            "nothing on {} for {:.1} s (is the topic in the bridge's `out` list? see `reckon list --remote`)",
            self.key,
            waited.as_secs_f64()
        )
    }
}

/// A robot's command key: ready once a route to it exists (checked before the first sample).
struct RemoteSink {
    publisher: zenoh::pubsub::Publisher<'static>,
    envelope: Envelope,
    key: String,
}

impl<T: Sample> crate::send::Sink<T> for RemoteSink {
    fn ready(&mut self) -> anyhow::Result<bool> {
        Ok(true)
    }

    fn send(&mut self, sample: &T, sequence: u64) -> anyhow::Result<()> {
        // The header is this station's: its own sequence and clock (the bridge puts the
        // deadline on the robot's clock).
        let mut sample = *sample;
        let now_ns = reckon_kit::monotonic_ns();
        *sample.header_mut() = reckon_ipc_types::SampleHeader {
            sequence,
            acquired_ns: now_ns,
            published_ns: now_ns,
        };
        self.publisher
            .put(self.envelope.payload(&sample).to_vec())
            .attachment(self.envelope.attachment().to_vec())
            .wait()
            .map_err(|e| anyhow!("sending on {}: {e}", self.key))
    }
}

/// `reckon pub TOPIC JSON --remote ROBOT`: commands over the network.
pub struct Publish<'a> {
    pub robot: &'a str,
    pub json: &'a str,
    pub rate: f64,
    pub count: Option<u64>,
    pub zenoh: &'a ZenohArgs,
}

impl TopicVisitor for Publish<'_> {
    type Output = anyhow::Result<()>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> anyhow::Result<()> {
        let robot = selector(self.robot)?;
        if !reckon_bridge::config::COMMAND_TOPICS.contains(&topic) {
            bail!(
                "{} cannot be sent to a robot over the network; bridges accept {}",
                topic.name,
                reckon_bridge::config::COMMAND_TOPICS
                    .iter()
                    .map(|t| t.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let sample: T = crate::send::parse_sample(self.json, topic)?;
        if !(self.rate > 0.0 && self.rate <= 1000.0) {
            bail!("--rate must be in (0, 1000] for a robot, got {}", self.rate);
        }
        let (session, station) = open_as(self.zenoh)?;
        // Under this station's name: the robot's access rules let only its certificate use it,
        // and the bridge limits and counts each sender on its own.
        let key = reckon_bridge::fleet::command_key(robot, topic.name, &station);
        let publisher = session
            .declare_publisher(key.clone())
            .wait()
            .map_err(|e| anyhow!("declaring {key}: {e}"))?;
        // A message sent before a route to the robot exists reaches nobody: wait for one (Zenoh
        // reports matching changes to a listener).
        let changes = publisher
            .matching_listener()
            .wait()
            .map_err(|e| anyhow!("watching {key} for subscribers: {e}"))?;
        let ready_by = Instant::now() + DISCOVERY * 2;
        let mut matching = publisher
            .matching_status()
            .wait()
            .map_err(|e| anyhow!("{e}"))?
            .matching();
        while !matching {
            let left = ready_by.saturating_duration_since(Instant::now());
            match changes.recv_timeout(left) {
                Ok(Some(status)) => matching = status.matching(),
                _ => return Err(nobody(robot, &format!("nobody subscribes to {key}"))),
            }
        }
        let mut sink = RemoteSink {
            publisher,
            envelope: Envelope::new(),
            key: key.clone(),
        };
        let sent = crate::send::publish(&mut sink, &sample, self.rate, self.count, None)?;
        eprintln!("reckon: sent {sent} samples to {key}");
        Ok(())
    }
}

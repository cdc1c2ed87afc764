//! The gate of commands from the network: who sent it (the last chunk of the key, which the
//! fleet's access rules let only that station's certificate use), whether that sender may
//! command, whether the bytes are one setpoint of this build, whether every value is sane,
//! and whether the sender is within *its own* rate limit (a flooding operator cannot starve
//! another). Every refusal is counted per sender and reason. Pure: fed messages and times.

use crate::fleet::{self, Manifest};
use crate::info::{InRoute, SenderCounts};
use crate::wire::Envelope;
use reckon_ipc_types::command::{SetpointRefusal, check_setpoint};
use reckon_ipc_types::{HeadingSetpoint, Topic};
use reckon_kit::rate::RateLimit;
use std::collections::BTreeMap;

/// At most this many senders are counted by name; the rest share one row.
pub const MAX_SENDERS: usize = 32;
/// The row of senders beyond [`MAX_SENDERS`] and of keys that name none.
pub const OTHERS: &str = "(others)";

/// Who may command.
#[derive(Debug, Clone, PartialEq)]
pub enum Policy {
    /// The fleet's operators (its access rules authenticate the sender's name).
    Fleet(Manifest),
    /// Anyone who reaches the loopback session (development only).
    Insecure,
}

/// One sender's counters and limit.
#[derive(Debug, Clone)]
pub struct SenderStats {
    limit: RateLimit,
    /// Messages received.
    pub received: u64,
    /// Setpoints published into the robot.
    pub published: u64,
    /// Refusals by reason ([`SetpointRefusal::ALL`] order).
    pub refused: [u64; SetpointRefusal::ALL.len()],
    /// The last refusal, with its detail.
    pub last_refusal: Option<String>,
}

impl SenderStats {
    fn new(max_rate_hz: f64) -> Self {
        Self {
            limit: RateLimit::new(max_rate_hz),
            received: 0,
            published: 0,
            refused: [0; SetpointRefusal::ALL.len()],
            last_refusal: None,
        }
    }

    /// Refusals of every reason.
    pub fn refused_total(&self) -> u64 {
        self.refused.iter().sum()
    }

    /// For `@info`: counters and refusals by reason (only reasons that occurred).
    pub fn counts(&self) -> SenderCounts {
        SenderCounts {
            received: self.received,
            published: self.published,
            refused: SetpointRefusal::ALL
                .iter()
                .zip(self.refused)
                .filter(|(_, n)| *n > 0)
                .map(|(reason, n)| (reason.name().to_string(), n))
                .collect(),
            last_refusal: self.last_refusal.clone(),
        }
    }
}

/// A refused command: who, why, and the detail.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    /// The sender's row.
    pub sender: String,
    /// Why.
    pub reason: SetpointRefusal,
    /// In words.
    pub detail: String,
}

/// The gate of one command topic of one robot.
#[derive(Debug, Clone)]
pub struct Gate {
    robot: String,
    topic: &'static Topic,
    max_rate_hz: f64,
    policy: Policy,
    envelope: Envelope,
    senders: BTreeMap<String, SenderStats>,
}

impl Gate {
    /// The gate of `topic` on `robot`, each sender within `max_rate_hz`.
    pub fn new(robot: &str, topic: &'static Topic, max_rate_hz: f64, policy: Policy) -> Self {
        Self {
            robot: robot.into(),
            topic,
            max_rate_hz,
            policy,
            envelope: Envelope::new(),
            senders: BTreeMap::new(),
        }
    }

    /// The key expression the bridge subscribes to: every sender's key of this topic.
    pub fn key_expr(&self) -> String {
        fleet::command_key(&self.robot, self.topic.name, "*")
    }

    /// The counters, by sender.
    pub fn senders(&self) -> &BTreeMap<String, SenderStats> {
        &self.senders
    }

    fn row(&mut self, sender: &str) -> (&mut SenderStats, String) {
        let name = if self.senders.contains_key(sender) || self.senders.len() < MAX_SENDERS {
            sender.to_string()
        } else {
            OTHERS.to_string()
        };
        let max_rate_hz = self.max_rate_hz;
        let stats = self
            .senders
            .entry(name.clone())
            .or_insert_with(|| SenderStats::new(max_rate_hz));
        (stats, name)
    }

    /// A message on `key` at `now_ns`: the setpoint to publish, or why not (counted).
    pub fn admit(
        &mut self,
        key: &str,
        payload: &[u8],
        attachment: Option<&[u8]>,
        now_ns: u64,
    ) -> Result<HeadingSetpoint, Refused> {
        let sender = fleet::command_sender(key, &self.robot, self.topic.name).unwrap_or(OTHERS);
        let permitted = match &self.policy {
            Policy::Fleet(manifest) => manifest.may_command(sender),
            Policy::Insecure => true,
        };
        let envelope = self.envelope;
        let (stats, name) = self.row(sender);
        stats.received += 1;
        let verdict = if !permitted {
            Err((
                SetpointRefusal::NotAnOperator,
                format!("{sender} is not an operator of the fleet"),
            ))
        } else {
            envelope
                .open::<HeadingSetpoint>(payload, attachment)
                .map_err(|rejected| (SetpointRefusal::Malformed, rejected.to_string()))
                .and_then(|setpoint| {
                    check_setpoint(&setpoint)
                        .map(|()| setpoint)
                        .map_err(|refusal| (refusal, refusal.to_string()))
                })
                .and_then(|setpoint| {
                    if stats.limit.admit(now_ns) {
                        Ok(setpoint)
                    } else {
                        Err((
                            SetpointRefusal::RateLimited,
                            SetpointRefusal::RateLimited.to_string(),
                        ))
                    }
                })
        };
        match verdict {
            Ok(setpoint) => {
                stats.published += 1;
                Ok(setpoint)
            }
            Err((reason, detail)) => {
                if let Some(index) = SetpointRefusal::ALL.iter().position(|r| *r == reason) {
                    stats.refused[index] += 1;
                }
                stats.last_refusal = Some(format!("{}: {detail}", reason.name()));
                Err(Refused {
                    sender: name,
                    reason,
                    detail,
                })
            }
        }
    }

    /// Totals over every sender: (received, published, refused).
    pub fn totals(&self) -> (u64, u64, u64) {
        self.senders.values().fold((0, 0, 0), |(r, p, x), s| {
            (r + s.received, p + s.published, x + s.refused_total())
        })
    }

    /// For the bridge's `@info`.
    pub fn info(&self) -> InRoute {
        let (received, published, refused) = self.totals();
        let limited: u64 = self
            .senders
            .values()
            .map(|s| s.refused[refusal_index(SetpointRefusal::RateLimited)])
            .sum();
        InRoute {
            topic: self.topic.name.to_string(),
            max_rate_hz: self.max_rate_hz,
            per_sender: true,
            received,
            published,
            rejected: refused - limited,
            limited,
            senders: self
                .senders
                .iter()
                .map(|(name, s)| (name.clone(), s.counts()))
                .collect(),
        }
    }
}

fn refusal_index(reason: SetpointRefusal) -> usize {
    SetpointRefusal::ALL
        .iter()
        .position(|r| *r == reason)
        .unwrap_or(0)
}

/// The inbound thread (I/O): subscribes to the route's command keys and publishes what the
/// gate admits into shared memory.
#[cfg(feature = "session")]
pub mod relay {
    use super::Gate;
    use crate::command;
    use crate::config::Route;
    use anyhow::anyhow;
    use reckon_ipc_types::HeadingSetpoint;
    use reckon_ipc_types::command::SetpointRefusal;
    use reckon_kit::logging::Limiter;
    use reckon_kit::{IpcNode, Prefix, TopicPublisher};
    use std::sync::Mutex;
    use zenoh::Wait;

    /// Publishes remote setpoints into shared memory: each through the gate (sender, role, bytes,
    /// values, the sender's own rate limit), refusals counted there and logged every 10 s.
    /// Starts the thread of `route`; an IPC failure in it ends the process (the daemon
    /// restarts the bridge).
    pub fn start(
        prefix: &Prefix,
        session: &zenoh::Session,
        route: Route,
        validity_ns: u64,
        gate: std::sync::Arc<Mutex<Gate>>,
    ) -> anyhow::Result<()> {
        let (prefix, session) = (prefix.clone(), session.clone());
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || {
                if let Err(error) = run(&prefix, &session, route, validity_ns, &gate) {
                    tracing::error!("commands from the network: {error:#}");
                    std::process::exit(1);
                }
            })
            .map(|_| ())
            .map_err(|e| anyhow!("starting the command thread: {e}"))
    }

    /// Relays until the session closes.
    pub fn run(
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::{Member, Role};
    use reckon_ipc_types::{registry, setpoint_mode};

    fn manifest() -> Manifest {
        let member = |name: &str, role| Member {
            name: name.into(),
            role,
        };
        Manifest {
            fleet: "t".into(),
            members: vec![
                member("r1", Role::Robot),
                member("r2", Role::Robot),
                member("op", Role::Operator),
                member("op2", Role::Operator),
                member("eye", Role::Observer),
            ],
        }
    }

    fn bytes(yaw_rad: f64) -> (Vec<u8>, [u8; 8]) {
        let envelope = Envelope::new();
        let setpoint = HeadingSetpoint {
            mode: setpoint_mode::HOLD_HEADING,
            yaw_rad,
            speed_mm_s: 100.0,
            ..HeadingSetpoint::default()
        };
        (envelope.payload(&setpoint).to_vec(), envelope.attachment())
    }

    fn key(sender: &str) -> String {
        fleet::command_key("r1", "control/setpoint", sender)
    }

    #[test]
    fn operators_pass_observers_robots_and_strangers_are_refused_and_counted() {
        let mut gate = Gate::new("r1", registry::SETPOINT, 20.0, Policy::Fleet(manifest()));
        assert_eq!(gate.key_expr(), "reckon/r1/control/setpoint/*");
        let (payload, attachment) = bytes(0.5);
        assert!(
            gate.admit(&key("op"), &payload, Some(&attachment), 0)
                .is_ok()
        );
        for sender in ["eye", "r2", "nobody"] {
            let refused = gate
                .admit(&key(sender), &payload, Some(&attachment), 0)
                .unwrap_err();
            assert_eq!(refused.reason, SetpointRefusal::NotAnOperator);
            assert_eq!(refused.sender, sender);
        }
        let info = gate.info();
        assert_eq!(info.published, 1);
        assert_eq!(info.rejected, 3);
        assert_eq!(info.senders["eye"].refused["not-an-operator"], 1);
        // A key naming no sender.
        let refused = gate
            .admit("reckon/r1/control/setpoint", &payload, Some(&attachment), 0)
            .unwrap_err();
        assert_eq!(refused.sender, OTHERS);
    }

    #[test]
    fn values_and_sizes_are_checked_after_the_sender() {
        let mut gate = Gate::new("r1", registry::SETPOINT, 20.0, Policy::Fleet(manifest()));
        let (payload, attachment) = bytes(f64::NAN);
        let refused = gate
            .admit(&key("op"), &payload, Some(&attachment), 0)
            .unwrap_err();
        assert_eq!(refused.reason, SetpointRefusal::NonFiniteYaw);
        let refused = gate
            .admit(&key("op"), &payload[1..], Some(&attachment), 0)
            .unwrap_err();
        assert_eq!(refused.reason, SetpointRefusal::Malformed);
        let refused = gate.admit(&key("op"), &payload, None, 0).unwrap_err();
        assert_eq!(refused.reason, SetpointRefusal::Malformed);
        assert!(refused.detail.contains("fingerprint"), "{}", refused.detail);
        let stats = &gate.senders()["op"];
        assert_eq!(
            (stats.received, stats.published, stats.refused_total()),
            (3, 0, 3)
        );
    }

    #[test]
    fn a_flooding_operator_does_not_starve_another() {
        let mut gate = Gate::new("r1", registry::SETPOINT, 20.0, Policy::Fleet(manifest()));
        let (payload, attachment) = bytes(0.5);
        let (mut flood_ok, mut calm_ok) = (0, 0);
        // One second: the flooder at 1 kHz, the other at 10 Hz.
        for ms in 0..1000u64 {
            let now_ns = ms * 1_000_000;
            if gate
                .admit(&key("op"), &payload, Some(&attachment), now_ns)
                .is_ok()
            {
                flood_ok += 1;
            }
            if ms % 100 == 0
                && gate
                    .admit(&key("op2"), &payload, Some(&attachment), now_ns)
                    .is_ok()
            {
                calm_ok += 1;
            }
        }
        assert_eq!(calm_ok, 10, "the calm operator lost setpoints");
        // A burst of one second's worth, then 20 Hz.
        assert!((20..=41).contains(&flood_ok), "{flood_ok}");
        assert!(gate.senders()["op"].refused[refusal_index(SetpointRefusal::RateLimited)] > 900);
    }

    #[test]
    fn senders_beyond_the_limit_share_a_row() {
        let mut gate = Gate::new("r1", registry::SETPOINT, 20.0, Policy::Insecure);
        let (payload, attachment) = bytes(0.5);
        for index in 0..(MAX_SENDERS + 10) {
            let _ = gate.admit(&key(&format!("s{index}")), &payload, Some(&attachment), 0);
        }
        assert_eq!(gate.senders().len(), MAX_SENDERS + 1);
        assert_eq!(gate.senders()[OTHERS].received, 10);
        // Insecure: anyone on the loopback session may command.
        assert_eq!(gate.totals().1, (MAX_SENDERS + 10) as u64);
    }
}

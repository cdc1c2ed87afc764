//! The ground station's view of the swarm: one row per robot seen (pose, battery, services,
//! last seen) and the moments robots are lost and come back. Pure: fed messages, liveliness
//! changes and times.
//!
//! A robot is *lost* when its bridge's liveliness token goes away (its Zenoh session closed:
//! the bridge or the whole robot died, the link broke) or when nothing was heard from it for
//! [`SILENCE_NS`] (a frozen robot, a link that keeps its connection but passes nothing). It is
//! *recovered* by the next message while its token is there.

use crate::info::BridgeInfo;
use crate::keys;
use crate::wire::Envelope;
use reckon_ipc_types::registry::{self, PayloadKind};
use reckon_ipc_types::{Create2Sensors, DaemonStatus, Pose, service_state};
use std::collections::BTreeMap;

/// Nothing heard for this long: lost [ns]. The bridge forwards the daemon's status at 2 Hz
/// and the pose at 10 Hz, so a live robot is never this quiet.
pub const SILENCE_NS: u64 = 1_000_000_000;

/// What changed for a robot.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    /// First message or token.
    Seen,
    /// Lost, and why.
    Lost(String),
    /// Back after being lost this long [ns].
    Recovered(u64),
}

/// A change, for a robot, at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Robot id.
    pub robot: String,
    /// What changed.
    pub change: Change,
    /// When [ns].
    pub at_ns: u64,
}

impl Event {
    /// As one JSON object.
    pub fn json(&self) -> serde_json::Value {
        let (kind, detail) = match &self.change {
            Change::Seen => ("seen", serde_json::Value::Null),
            Change::Lost(reason) => ("lost", reason.clone().into()),
            Change::Recovered(after_ns) => (
                "recovered",
                format!("after {:.2} s", *after_ns as f64 / 1e9).into(),
            ),
        };
        serde_json::json!({"event": kind, "robot": self.robot, "detail": detail, "at_ns": self.at_ns})
    }
}

/// One robot as the ground station knows it.
#[derive(Debug, Clone, Default)]
pub struct Robot {
    /// Its id.
    pub id: String,
    /// When anything was last heard [ns].
    pub last_seen_ns: u64,
    /// Its liveliness token: `None` before it was first seen.
    pub token: Option<bool>,
    /// Lost since [ns].
    pub lost_since_ns: Option<u64>,
    /// Times it was lost.
    pub losses: u32,
    /// The newest fused pose.
    pub pose: Option<Pose>,
    /// The newest sensor frame.
    pub sensors: Option<Create2Sensors>,
    /// The newest daemon status.
    pub status: Option<DaemonStatus>,
    /// Messages taken.
    pub messages: u64,
    /// Messages refused (layout, size), and the last reason.
    pub rejected: u64,
    /// Why the last one was refused.
    pub last_rejection: Option<String>,
    /// The common name of the certificate its bridge runs with (from its `@info`), or
    /// "insecure".
    pub certificate: Option<String>,
    /// Its bridge's certificate is not its robot id: shown as flagged, not as a robot.
    pub flagged: Option<String>,
    /// Commands its bridge refused, by sender (from its `@info`).
    pub commands_refused: BTreeMap<String, u64>,
}

impl Robot {
    /// Whether it is lost now.
    pub fn lost(&self) -> bool {
        self.lost_since_ns.is_some()
    }

    /// Services running, services in all, and those failed.
    pub fn services(&self) -> Option<(usize, usize, Vec<String>)> {
        let status = self.status.as_ref()?;
        let rows = status.rows();
        let up = rows
            .iter()
            .filter(|r| r.state == service_state::RUNNING)
            .count();
        let failed = rows
            .iter()
            .filter(|r| r.state == service_state::FAILED)
            .map(|r| r.name.as_str().to_string())
            .collect();
        Some((up, rows.len(), failed))
    }

    /// Battery charge [%].
    pub fn battery_percent(&self) -> Option<f64> {
        let sensors = self.sensors.as_ref()?;
        (sensors.battery_capacity_mah > 0).then(|| {
            100.0 * f64::from(sensors.battery_charge_mah) / f64::from(sensors.battery_capacity_mah)
        })
    }

    /// The row as JSON, at `now_ns`.
    pub fn json(&self, now_ns: u64) -> serde_json::Value {
        let services = self.services();
        serde_json::json!({
            "robot": self.id,
            "state": if self.lost() { "lost" } else { "ok" },
            "last_seen_s": now_ns.saturating_sub(self.last_seen_ns) as f64 / 1e9,
            "x_m": self.pose.map(|p| p.x_m),
            "y_m": self.pose.map(|p| p.y_m),
            "yaw_deg": self.pose.map(|p| p.yaw_rad.to_degrees()),
            "speed_m_s": self.pose.map(|p| p.linear_speed_m_s),
            "pose_sequence": self.pose.map(|p| p.header.sequence),
            "battery_pct": self.battery_percent(),
            "services_up": services.as_ref().map(|s| s.0),
            "services_total": services.as_ref().map(|s| s.1),
            "failed": services.map(|s| s.2).unwrap_or_default(),
            "messages": self.messages,
            "rejected": self.rejected,
            "last_rejection": self.last_rejection,
            "losses": self.losses,
            "certificate": self.certificate,
            "flagged": self.flagged,
            "commands_refused": self.commands_refused,
        })
    }
}

/// Every robot seen.
#[derive(Debug, Clone)]
pub struct Swarm {
    robots: BTreeMap<String, Robot>,
    silence_ns: u64,
    envelope: Envelope,
}

impl Default for Swarm {
    fn default() -> Self {
        Self::new(SILENCE_NS)
    }
}

impl Swarm {
    /// An empty table; a robot silent for `silence_ns` is lost.
    pub fn new(silence_ns: u64) -> Self {
        Self {
            robots: BTreeMap::new(),
            silence_ns,
            envelope: Envelope::new(),
        }
    }

    /// The robots, by id (not the flagged ones).
    pub fn robots(&self) -> impl Iterator<Item = &Robot> {
        self.robots.values().filter(|r| r.flagged.is_none())
    }

    /// Peers whose keys say they are a robot their certificate does not name.
    pub fn flagged(&self) -> impl Iterator<Item = &Robot> {
        self.robots.values().filter(|r| r.flagged.is_some())
    }

    /// A bridge's `@info` reply: its certificate and the commands it refused. A bridge that
    /// runs with mutual TLS under a certificate other than its robot id is flagged (the
    /// fleet's access rules keep such a robot's samples out already; this shows it).
    pub fn on_info(&mut self, info: &BridgeInfo, now_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        let id = info.robot.as_str();
        if keys::validate_robot_id(id).is_err() {
            return events;
        }
        let robot = self.entry(id, now_ns, &mut events);
        let certificate = &info.certificate;
        robot.flagged = (info.security == "mutual-tls" && certificate != id)
            .then(|| format!("its bridge's certificate is {certificate:?}, not {id:?}"));
        robot.certificate = (!certificate.is_empty()).then(|| certificate.clone());
        robot.commands_refused.clear();
        for route in &info.inbound {
            for (sender, counts) in &route.senders {
                let refused = counts.refused_total();
                if refused > 0 {
                    *robot.commands_refused.entry(sender.clone()).or_default() += refused;
                }
            }
        }
        events
    }

    /// One robot.
    pub fn robot(&self, id: &str) -> Option<&Robot> {
        self.robots.get(id)
    }

    fn entry(&mut self, id: &str, now_ns: u64, events: &mut Vec<Event>) -> &mut Robot {
        if !self.robots.contains_key(id) {
            events.push(Event {
                robot: id.into(),
                change: Change::Seen,
                at_ns: now_ns,
            });
            self.robots.insert(
                id.into(),
                Robot {
                    id: id.into(),
                    last_seen_ns: now_ns,
                    ..Robot::default()
                },
            );
        }
        self.robots.get_mut(id).expect("inserted above")
    }

    fn recover(robot: &mut Robot, now_ns: u64, events: &mut Vec<Event>) {
        if let Some(since) = robot.lost_since_ns
            && robot.token != Some(false)
        {
            robot.lost_since_ns = None;
            events.push(Event {
                robot: robot.id.clone(),
                change: Change::Recovered(now_ns.saturating_sub(since)),
                at_ns: now_ns,
            });
        }
    }

    /// A message on `key` (a `reckon/<robot>/<topic>` key), received at `now_ns`.
    pub fn on_message(
        &mut self,
        key: &str,
        payload: &[u8],
        attachment: Option<&[u8]>,
        now_ns: u64,
    ) -> Vec<Event> {
        let mut events = Vec::new();
        let Some((id, topic)) = keys::parse_topic_key(key) else {
            return events;
        };
        let envelope = self.envelope;
        let robot = self.entry(id, now_ns, &mut events);
        robot.last_seen_ns = now_ns;
        let taken = match topic.kind {
            PayloadKind::Pose if topic == registry::FUSED_POSE => envelope
                .open::<Pose>(payload, attachment)
                .map(|p| robot.pose = Some(p)),
            PayloadKind::Create2Sensors => envelope
                .open::<Create2Sensors>(payload, attachment)
                .map(|s| robot.sensors = Some(s)),
            PayloadKind::DaemonStatus => envelope
                .open::<DaemonStatus>(payload, attachment)
                .map(|s| robot.status = Some(s)),
            _ => Ok(()),
        };
        match taken {
            Ok(()) => robot.messages += 1,
            Err(rejected) => {
                robot.rejected += 1;
                robot.last_rejection = Some(format!("{}: {rejected}", topic.name));
            }
        }
        Self::recover(robot, now_ns, &mut events);
        events
    }

    /// `robot`'s liveliness token appeared (`present`) or went away.
    pub fn on_token(&mut self, id: &str, present: bool, now_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        let silence_ns = self.silence_ns;
        let robot = self.entry(id, now_ns, &mut events);
        robot.token = Some(present);
        if present {
            if now_ns.saturating_sub(robot.last_seen_ns) < silence_ns {
                Self::recover(robot, now_ns, &mut events);
            }
        } else if !robot.lost() {
            robot.lost_since_ns = Some(now_ns);
            robot.losses += 1;
            events.push(Event {
                robot: id.into(),
                change: Change::Lost("its bridge left (Zenoh session closed)".into()),
                at_ns: now_ns,
            });
        }
        events
    }

    /// Marks robots silent for too long as lost.
    pub fn tick(&mut self, now_ns: u64) -> Vec<Event> {
        let mut events = Vec::new();
        for robot in self.robots.values_mut() {
            let silent_ns = now_ns.saturating_sub(robot.last_seen_ns);
            if !robot.lost() && silent_ns > self.silence_ns {
                robot.lost_since_ns = Some(now_ns);
                robot.losses += 1;
                events.push(Event {
                    robot: robot.id.clone(),
                    change: Change::Lost(format!(
                        "nothing heard for {:.1} s",
                        silent_ns as f64 / 1e9
                    )),
                    at_ns: now_ns,
                });
            }
        }
        events
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = reckon_ipc_types::time::NS_PER_MS;

    fn pose_message(x_m: f64) -> (Vec<u8>, [u8; 8]) {
        let envelope = Envelope::new();
        let pose = Pose {
            x_m,
            ..Pose::default()
        };
        (envelope.payload(&pose).to_vec(), envelope.attachment())
    }

    #[test]
    fn a_pose_shows_and_silence_loses_the_robot() {
        let mut swarm = Swarm::default();
        let (payload, attachment) = pose_message(2.5);
        let events = swarm.on_message("reckon/sim1/odometry/fused", &payload, Some(&attachment), 0);
        assert_eq!(events[0].change, Change::Seen);
        assert_eq!(swarm.robot("sim1").unwrap().pose.unwrap().x_m, 2.5);
        assert!(swarm.tick(900 * MS).is_empty());
        let events = swarm.tick(1_100 * MS);
        assert!(matches!(&events[0].change, Change::Lost(r) if r.contains("nothing heard")));
        assert!(swarm.tick(1_200 * MS).is_empty(), "lost once");
        let events = swarm.on_message(
            "reckon/sim1/odometry/fused",
            &payload,
            Some(&attachment),
            3_000 * MS,
        );
        assert_eq!(events[0].change, Change::Recovered(1_900 * MS));
        assert_eq!(swarm.robot("sim1").unwrap().losses, 1);
    }

    #[test]
    fn a_closed_session_loses_at_once_and_a_late_message_does_not_recover() {
        let mut swarm = Swarm::default();
        let (payload, attachment) = pose_message(0.0);
        swarm.on_token("sim2", true, 0);
        swarm.on_message(
            "reckon/sim2/odometry/fused",
            &payload,
            Some(&attachment),
            10 * MS,
        );
        let events = swarm.on_token("sim2", false, 20 * MS);
        assert!(matches!(&events[0].change, Change::Lost(r) if r.contains("session closed")));
        // A message still in flight when the token went: still lost.
        assert!(
            swarm
                .on_message(
                    "reckon/sim2/odometry/fused",
                    &payload,
                    Some(&attachment),
                    21 * MS
                )
                .is_empty()
        );
        assert!(swarm.robot("sim2").unwrap().lost());
        // The bridge is back: token, then messages.
        let events = swarm.on_token("sim2", true, 600 * MS);
        assert!(matches!(events[0].change, Change::Recovered(_)));
        assert!(!swarm.robot("sim2").unwrap().lost());
    }

    #[test]
    fn other_layouts_are_counted_not_shown() {
        let mut swarm = Swarm::default();
        let (payload, _) = pose_message(9.0);
        swarm.on_message("reckon/sim3/odometry/fused", &payload, Some(&[0; 8]), 0);
        let robot = swarm.robot("sim3").unwrap();
        assert!(robot.pose.is_none());
        assert_eq!(robot.rejected, 1);
        assert!(
            robot
                .last_rejection
                .as_ref()
                .unwrap()
                .contains("layout fingerprint")
        );
        assert_eq!(robot.json(0)["state"], "ok");
    }

    #[test]
    fn a_bridge_whose_certificate_is_not_its_robot_is_flagged_and_refusals_are_shown() {
        let mut swarm = Swarm::new(1000 * MS);
        let parse = |value: serde_json::Value| BridgeInfo::parse(&value.to_string()).unwrap();
        let info = parse(serde_json::json!({
            "robot": "r1", "certificate": "r1", "security": "mutual-tls",
            "in": [{"senders": {"eye": {"refused": {"not-an-operator": 3}}, "op": {"refused": {}}}}],
        }));
        swarm.on_info(&info, 0);
        let robot = swarm.robot("r1").unwrap();
        assert_eq!(robot.flagged, None);
        assert_eq!(robot.commands_refused.get("eye"), Some(&3));
        assert_eq!(robot.commands_refused.get("op"), None);
        let forged = parse(
            serde_json::json!({"robot": "r2", "certificate": "op", "security": "mutual-tls"}),
        );
        swarm.on_info(&forged, 0);
        assert_eq!(
            swarm.robots().count(),
            1,
            "a flagged peer is not shown as a robot"
        );
        assert!(
            swarm
                .flagged()
                .next()
                .unwrap()
                .flagged
                .as_ref()
                .unwrap()
                .contains("\"op\"")
        );
        // Insecure development bridges carry no certificate to compare.
        swarm.on_info(
            &parse(serde_json::json!({"robot": "r3", "certificate": "insecure", "security": "insecure"})),
            0,
        );
        assert_eq!(swarm.robots().count(), 2);
    }
}

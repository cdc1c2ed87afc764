//! The bridge's `@info` reply, typed: the bridge builds a [`BridgeInfo`], and `reckon swarm`,
//! `status --remote` and `list --remote` parse one. It comes from the network, so it is parsed
//! whole: a field of the wrong type refuses the reply, a missing field takes its default.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What a bridge says about itself.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BridgeInfo {
    /// The robot id.
    pub robot: String,
    /// The bridge's pid.
    pub pid: u32,
    /// reckon's version.
    pub version: String,
    /// The sample layout fingerprint, hex.
    pub layout_fingerprint: String,
    /// How long a remote setpoint stays valid [ms].
    pub command_validity_ms: u64,
    /// The common name of the bridge's certificate ("insecure" without one).
    pub certificate: String,
    /// `mutual-tls` or `insecure`.
    pub security: String,
    /// Endpoints it connects to.
    pub connect: Vec<String>,
    /// Endpoints it listens on.
    pub listen: Vec<String>,
    /// Multicast discovery.
    pub multicast: bool,
    /// The topics it forwards.
    pub out: Vec<OutRoute>,
    /// The command topics it takes.
    #[serde(rename = "in")]
    pub inbound: Vec<InRoute>,
}

/// A forwarded topic and its counters.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OutRoute {
    /// The topic.
    pub topic: String,
    /// Its rate limit [Hz]; 0 for every sample.
    pub max_rate_hz: f64,
    /// "each sample" or "newest on a timer".
    pub mode: String,
    /// Samples sent.
    pub forwarded: u64,
    /// Samples skipped by the rate limit.
    pub skipped: u64,
    /// Sends that failed.
    pub failed: u64,
}

/// A command topic and what each sender had taken and refused.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct InRoute {
    /// The topic.
    pub topic: String,
    /// Each sender's rate limit [Hz].
    pub max_rate_hz: f64,
    /// The rate limit is per sender.
    pub per_sender: bool,
    /// Commands received.
    pub received: u64,
    /// Commands published into the robot.
    pub published: u64,
    /// Commands refused for anything but the rate limit.
    pub rejected: u64,
    /// Commands refused by the rate limit.
    pub limited: u64,
    /// By sender (a certificate's name, or "(others)").
    pub senders: BTreeMap<String, SenderCounts>,
}

/// One sender's commands.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SenderCounts {
    /// Received.
    pub received: u64,
    /// Published into the robot.
    pub published: u64,
    /// Refused, by reason (only reasons that occurred).
    pub refused: BTreeMap<String, u64>,
    /// The last refusal, in words.
    pub last_refusal: Option<String>,
}

impl SenderCounts {
    /// Refusals of every reason.
    pub fn refused_total(&self) -> u64 {
        self.refused
            .values()
            .fold(0, |sum, n| sum.saturating_add(*n))
    }
}

impl BridgeInfo {
    /// Parses a reply; `None` when it is not a bridge's `@info`.
    pub fn parse(text: &str) -> Option<Self> {
        serde_json::from_str::<Self>(text)
            .ok()
            .filter(|info| !info.robot.is_empty())
    }

    /// As JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reply_parses_whole_or_not_at_all() {
        let text = r#"{"robot":"sim1","certificate":"sim1","security":"mutual-tls",
            "in":[{"topic":"control/setpoint","senders":{"op":{"published":3,"refused":{"malformed":2,"non-finite-yaw":1}}}}]}"#;
        let info = BridgeInfo::parse(text).expect("a bridge's info");
        assert_eq!(info.robot, "sim1");
        let op = &info.inbound[0].senders["op"];
        assert_eq!((op.published, op.refused_total()), (3, 3));
        // Round trip through the bridge's own JSON.
        assert_eq!(BridgeInfo::parse(&info.json().to_string()), Some(info));
        // Hostile or foreign replies.
        for text in [
            r#"{"robot":"sim1","pid":"not a number"}"#,
            r#"{"robot":"sim1","in":[{"senders":{"op":{"refused":{"x":-1}}}}]}"#,
            r#"{"pid":1}"#,
            "[1,2]",
            "not json",
        ] {
            assert_eq!(BridgeInfo::parse(text), None, "{text}");
        }
    }
}

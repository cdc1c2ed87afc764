//! The logger's record of samples it saw missing: a JSON message on its own channel, so that
//! `reckon log check` (and any MCAP reader) reads the loss as data, not as prose.

use serde::{Deserialize, Serialize};

/// The MCAP topic of the loss records.
pub const TOPIC: &str = "/reckon/data_loss";

/// The schema name of [`DataLoss`].
pub const SCHEMA_NAME: &str = "reckon.DataLoss";

/// The JSON Schema of a record.
pub const SCHEMA: &str = r#"{
  "title": "reckon.DataLoss",
  "description": "Samples of one publisher stream the logger saw missing (a sequence gap)",
  "type": "object",
  "properties": {
    "topic": { "type": "string", "description": "registry topic name" },
    "publisher": { "type": "string", "description": "the publisher's origin, 16 hex digits (the channel's publisher metadata)" },
    "first_missing": { "type": "integer", "minimum": 1 },
    "last_missing": { "type": "integer", "minimum": 1 },
    "count": { "type": "integer", "minimum": 1 }
  },
  "required": ["topic", "publisher", "first_missing", "last_missing", "count"]
}"#;

/// Samples `first_missing..=last_missing` of one publisher stream did not reach the logger.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DataLoss {
    /// Registry topic name, e.g. `odometry/fused`.
    pub topic: String,
    /// The publisher's origin as 16 hex digits.
    pub publisher: String,
    /// First missing sequence number.
    pub first_missing: u64,
    /// Last missing sequence number.
    pub last_missing: u64,
    /// Samples missing.
    pub count: u64,
}

impl DataLoss {
    /// The loss of `first_missing..=last_missing` on `topic` from the publisher `origin`.
    pub fn new(topic: &str, origin: u64, first_missing: u64, last_missing: u64) -> Self {
        Self {
            topic: topic.to_string(),
            publisher: format!("{origin:016x}"),
            first_missing,
            last_missing,
            count: last_missing.saturating_sub(first_missing).saturating_add(1),
        }
    }

    /// The record as JSON.
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// A record read back; `None` unless it is well formed and consistent.
    pub fn from_json(bytes: &[u8]) -> Option<Self> {
        let loss: Self = serde_json::from_slice(bytes).ok()?;
        let consistent = loss.first_missing >= 1
            && loss.first_missing <= loss.last_missing
            && loss.count == loss.last_missing - loss.first_missing + 1
            && loss.origin().is_some();
        consistent.then_some(loss)
    }

    /// The publisher's origin.
    pub fn origin(&self) -> Option<u64> {
        (self.publisher.len() == 16)
            .then(|| u64::from_str_radix(&self.publisher, 16).ok())
            .flatten()
    }

    /// The record covers `first..=last` of `topic` from `origin`.
    pub fn covers(&self, topic: &str, origin: u64, first: u64, last: u64) -> bool {
        self.topic == topic
            && self.origin() == Some(origin)
            && self.first_missing <= first
            && last <= self.last_missing
    }

    /// The line the logger also writes to its log channel, for people.
    pub fn message(&self) -> String {
        format!(
            "data loss: {} samples of {} missing (sequence {} to {})",
            self.count, self.topic, self.first_missing, self.last_missing
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loss_record_round_trips_and_covers_only_its_own_stream_and_range() {
        let loss = DataLoss::new("odometry/fused", 0xdead_beef, 10, 12);
        assert_eq!(loss.count, 3);
        let back = DataLoss::from_json(&loss.to_json()).expect("read back");
        assert_eq!(back, loss);
        assert!(back.covers("odometry/fused", 0xdead_beef, 10, 12));
        assert!(back.covers("odometry/fused", 0xdead_beef, 11, 11));
        assert!(!back.covers("odometry/fused", 0xdead_beef, 9, 12));
        assert!(
            !back.covers("odometry/fused", 0xfeed, 10, 12),
            "another publisher"
        );
        assert!(!back.covers("create2/sensors", 0xdead_beef, 10, 12));
        assert_eq!(
            back.message(),
            "data loss: 3 samples of odometry/fused missing (sequence 10 to 12)"
        );
    }

    #[test]
    fn malformed_or_inconsistent_records_are_refused() {
        for text in [
            "",
            "nonsense",
            "{}",
            r#"{"topic":"a","publisher":"00000000000000aa","first_missing":5,"last_missing":4,"count":0}"#,
            r#"{"topic":"a","publisher":"00000000000000aa","first_missing":1,"last_missing":4,"count":9}"#,
            r#"{"topic":"a","publisher":"zz","first_missing":1,"last_missing":1,"count":1}"#,
            r#"{"topic":"a","publisher":"00000000000000aa","first_missing":0,"last_missing":1,"count":2}"#,
            r#"{"topic":"a","publisher":"00000000000000aa","first_missing":-1,"last_missing":1,"count":3}"#,
        ] {
            assert_eq!(DataLoss::from_json(text.as_bytes()), None, "{text}");
        }
    }
}

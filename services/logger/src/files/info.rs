//! `reckon log info`: what one file holds.

use super::read::{for_each_message, read_metadata};
use super::{payload_header, stream_key};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// `reckon log info` for one file.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FileInfo {
    /// The file.
    pub path: String,
    /// Has a summary and footer (finished cleanly).
    pub finished: bool,
    /// Written by a salvage of a crashed file.
    pub salvaged: bool,
    /// Messages in all.
    pub messages: u64,
    /// Per MCAP topic.
    pub topics: BTreeMap<String, TopicInfo>,
}

/// One topic of a file.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct TopicInfo {
    /// Messages.
    pub count: u64,
    /// First and last log time [s, monotonic].
    pub first_s: f64,
    /// Last log time.
    pub last_s: f64,
    /// Mean rate [Hz].
    pub rate_hz: f64,
    /// Samples missing by sequence number (reckon topics), within each publisher run.
    pub gap_samples: u64,
}

/// Reads `path` and summarises it.
pub fn info(path: &Path) -> anyhow::Result<FileInfo> {
    let mut result = FileInfo {
        path: path.display().to_string(),
        ..FileInfo::default()
    };
    let mut last: HashMap<(String, u64), reckon_ipc_types::sequence::SequenceGaps> = HashMap::new();
    let finished = for_each_message(path, |message| {
        result.messages += 1;
        let entry = result
            .topics
            .entry(message.channel.topic.clone())
            .or_default();
        let t = message.log_time as f64 * 1e-9;
        if entry.count == 0 {
            entry.first_s = t;
        }
        entry.last_s = t;
        entry.count += 1;
        if let Some(topic) = message
            .channel
            .topic
            .strip_prefix('/')
            .and_then(reckon_ipc_types::registry::find)
        {
            let payload = message.data.get(4..).unwrap_or(&[]);
            if let Some(header) = payload_header(payload) {
                let key = (
                    topic.name.to_string(),
                    stream_key(topic, &message.channel, payload),
                );
                let skipped = last.entry(key).or_default().observe(header.sequence);
                entry.gap_samples = entry.gap_samples.saturating_add(skipped);
            }
        }
    })?;
    result.finished = finished;
    let bytes = std::fs::read(path)?;
    result.salvaged = read_metadata(&bytes)
        .iter()
        .any(|m| m.name == "reckon_salvage");
    for topic in result.topics.values_mut() {
        let span = topic.last_s - topic.first_s;
        topic.rate_hz = if span > 0.0 {
            (topic.count - 1) as f64 / span
        } else {
            0.0
        };
    }
    Ok(result)
}

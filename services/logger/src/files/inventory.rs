//! The recordings of a directory, and where each publisher stream left off.

use super::read::for_each_message;
use super::{ACTIVE_SUFFIX, payload_header, stream_key};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Per topic-stream continuity: the last (sequence, published_ns) seen.
pub type LastSeen = HashMap<(String, u64), (u64, u64)>;

/// The MCAP files of `dir`, oldest first (names sort by time).
pub fn list_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// `.mcap.active` files of `dir`.
pub fn list_active(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.to_string_lossy().ends_with(ACTIVE_SUFFIX))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// The last sample of every topic stream in the newest `files` (for a restart).
pub fn last_seen(files: &[PathBuf]) -> LastSeen {
    let mut seen = LastSeen::new();
    for path in files.iter().rev().take(2).rev() {
        let _ = for_each_message(path, |message| {
            let Some(name) = message.channel.topic.strip_prefix('/') else {
                return;
            };
            let Some(topic) = reckon_ipc_types::registry::find(name) else {
                return;
            };
            let payload = message.data.get(4..).unwrap_or(&[]);
            if let Some(header) = payload_header(payload) {
                let key = (
                    topic.name.to_string(),
                    stream_key(topic, &message.channel, payload),
                );
                let entry = seen.entry(key).or_insert((0, 0));
                if header.published_ns >= entry.1 {
                    *entry = (header.sequence, header.published_ns);
                }
            }
        });
    }
    seen
}

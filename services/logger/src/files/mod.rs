//! MCAP files, one module per job:
//!
//! - [`writer`]: the crash-safe writer with rotation (`.mcap.active`, then `.mcap`);
//! - [`salvage`]: the readable prefix of a crashed `.mcap.active` into a finished file;
//! - [`read`]: the lenient reader every other part uses (damage ends a file, never a panic);
//! - [`inventory`]: the files of a directory and the last sample of each stream;
//! - [`info`]: `reckon log info`;
//! - [`loss`]: the logger's structured record of samples it saw missing;
//! - [`check`]: `reckon log check`, continuity over the union of recordings.

pub mod check;
pub mod info;
pub mod inventory;
pub mod loss;
pub mod read;
pub mod salvage;
pub mod writer;

pub use check::{SequenceGap, UnionCheck, check_union};
pub use info::{FileInfo, TopicInfo, info};
pub use inventory::{LastSeen, last_seen, list_active, list_files};
pub use loss::DataLoss;
pub use read::{for_each_message, has_footer, read_messages, read_metadata};
pub use salvage::{Salvaged, salvage};
pub use writer::{ActiveFile, Channels, FileOptions, utc_stamp};

use reckon_ipc_types::registry::PayloadKind;
use reckon_ipc_types::{SampleHeader, Topic};

/// Suffix of a file being written.
pub const ACTIVE_SUFFIX: &str = ".mcap.active";

/// The MCAP topic of a registry topic.
pub fn mcap_topic(topic: &Topic) -> String {
    format!("/{}", topic.name)
}

/// Channel metadata key naming the publisher of a channel's samples (hex of its origin).
pub const PUBLISHER_KEY: &str = "publisher";

/// Which publisher stream a message belongs to, for gap detection: each publisher has its own
/// sequence numbers, and each (topic, publisher) has its own channel, named in the channel's
/// metadata. Files without it (older ones) fall back to the pid on the heartbeat topic.
pub fn stream_key(topic: &Topic, channel: &mcap::Channel<'_>, payload: &[u8]) -> u64 {
    if let Some(origin) = channel
        .metadata
        .get(PUBLISHER_KEY)
        .and_then(|hex| u64::from_str_radix(hex, 16).ok())
    {
        return origin;
    }
    match topic.kind {
        PayloadKind::Heartbeat => payload
            .get(24..28)
            .map(|b| u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .unwrap_or(0),
        _ => 0,
    }
}

/// The header at the front of every reckon payload (CDR header stripped).
pub fn payload_header(payload: &[u8]) -> Option<SampleHeader> {
    let word = |i: usize| {
        payload
            .get(i..i + 8)
            .map(|b| u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
    };
    Some(SampleHeader {
        sequence: word(0)?,
        acquired_ns: word(8)?,
        published_ns: word(16)?,
    })
}

#[cfg(test)]
mod tests {
    /// Every input the mcap_readers fuzz target crashed on (tests/data/fuzz-crashes): read,
    /// scanned for metadata, summarised and salvaged without a panic.
    #[test]
    fn the_fuzzers_crashing_inputs_are_read_without_a_panic() {
        let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz-crashes");
        let dir =
            std::env::temp_dir().join(format!("reckon-logger-crashes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).unwrap();
        let mut inputs = 0;
        for entry in std::fs::read_dir(&data).unwrap().flatten() {
            let bytes = std::fs::read(entry.path()).unwrap();
            super::read_messages(&bytes, |_| {});
            let _ = super::read_metadata(&bytes);
            let path = dir.join("input.mcap");
            std::fs::write(&path, &bytes).unwrap();
            let _ = super::info(&path);
            let active = dir.join("crashed.mcap.active");
            std::fs::write(&active, &bytes).unwrap();
            let _ = super::salvage(&active);
            inputs += 1;
        }
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(inputs >= 6, "only {inputs} inputs in {}", data.display());
    }
}

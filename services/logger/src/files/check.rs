//! `reckon log check`: each publisher stream's continuity over the union of recordings, with
//! the losses the logger recorded told apart from the unexplained ones.

use super::loss::DataLoss;
use super::read::for_each_message;
use super::{payload_header, stream_key};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A run of samples missing from the union of some recordings.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct SequenceGap {
    /// Registry topic name.
    pub topic: String,
    /// Publisher stream within the topic (the pid on the heartbeat topic, else 0).
    pub stream: u64,
    /// First missing sequence number.
    pub first_missing: u64,
    /// Last missing sequence number.
    pub last_missing: u64,
    /// The logger recorded its loss (a [`DataLoss`]: loss it saw and could not avoid).
    pub recorded: bool,
}

/// `reckon log check`: sequence continuity across the union of recordings.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct UnionCheck {
    /// Files read.
    pub files: usize,
    /// reckon samples read (duplicates across files counted once).
    pub samples: u64,
    /// The same sample in more than one file (a restarted logger re-reading history).
    pub duplicates: u64,
    /// Publisher restarts seen (a stream's sequence starting again).
    pub publisher_restarts: u64,
    /// Every gap, in topic order.
    pub gaps: Vec<SequenceGap>,
}

impl UnionCheck {
    /// Samples missing without a record of their loss.
    pub fn unexplained_missing(&self) -> u64 {
        self.gaps
            .iter()
            .filter(|g| !g.recorded)
            .map(|g| g.last_missing - g.first_missing + 1)
            .sum()
    }

    /// Samples missing in all.
    pub fn missing(&self) -> u64 {
        self.gaps
            .iter()
            .map(|g| g.last_missing - g.first_missing + 1)
            .sum()
    }
}

/// Reads every file and checks that each publisher stream's sequence numbers have no hole in
/// the union of the files (the logger's rotation and restarts split one stream over files).
/// A stream whose sequence falls back to an earlier number started again (its publisher
/// restarted); losses the logger recorded are marked as such.
pub fn check_union(paths: &[PathBuf]) -> anyhow::Result<UnionCheck> {
    // (topic, stream) → (published_ns, sequence) of every sample.
    let mut streams: BTreeMap<(String, u64), Vec<(u64, u64)>> = BTreeMap::new();
    let mut recorded: Vec<DataLoss> = Vec::new();
    for path in paths {
        for_each_message(path, |message| {
            if message.channel.topic == super::loss::TOPIC {
                if let Some(loss) = DataLoss::from_json(&message.data) {
                    recorded.push(loss);
                }
                return;
            }
            let name = message.channel.topic.strip_prefix('/').unwrap_or("");
            let Some(topic) = reckon_ipc_types::registry::find(name) else {
                return;
            };
            let payload = message.data.get(4..).unwrap_or(&[]);
            if let Some(header) = payload_header(payload) {
                streams
                    .entry((
                        topic.name.to_string(),
                        stream_key(topic, &message.channel, payload),
                    ))
                    .or_default()
                    .push((header.published_ns, header.sequence));
            }
        })?;
    }
    let mut check = UnionCheck {
        files: paths.len(),
        ..UnionCheck::default()
    };
    for ((topic, stream), mut samples) in streams {
        samples.sort_unstable();
        let before = samples.len();
        samples.dedup();
        check.duplicates += (before - samples.len()) as u64;
        check.samples += samples.len() as u64;
        for pair in samples.windows(2) {
            let (previous, next) = (pair[0].1, pair[1].1);
            if next < previous {
                check.publisher_restarts += 1;
            } else if next > previous + 1 {
                let (first, last) = (previous + 1, next - 1);
                let was_recorded = recorded
                    .iter()
                    .any(|loss| loss.covers(&topic, stream, first, last));
                check.gaps.push(SequenceGap {
                    topic: topic.clone(),
                    stream,
                    first_missing: first,
                    last_missing: last,
                    recorded: was_recorded,
                });
            }
        }
    }
    Ok(check)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::{FileOptions, LastSeen, list_files};
    use crate::recorder::Recorder;
    use reckon_ipc_types::{Pose, SampleHeader, registry};

    fn record(recorder: &mut Recorder, origin: u64, sequence: u64) {
        let pose = Pose::default();
        let payload = reckon_ipc_types::layout::as_bytes(&pose);
        let header = SampleHeader {
            sequence,
            acquired_ns: sequence * 1_000,
            published_ns: sequence * 1_000 + origin,
        };
        // The payload's own header is what the files read back.
        let mut bytes = payload.to_vec();
        bytes[..8].copy_from_slice(&header.sequence.to_le_bytes());
        bytes[8..16].copy_from_slice(&header.acquired_ns.to_le_bytes());
        bytes[16..24].copy_from_slice(&header.published_ns.to_le_bytes());
        recorder.record(registry::FUSED_POSE, &bytes, &header, origin, sequence);
    }

    #[test]
    fn a_loss_the_logger_saw_is_recorded_and_told_apart_from_one_it_did_not() {
        let dir = std::env::temp_dir().join(format!("reckon-check-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        reckon_kit::paths::ensure_private_dir(&dir, false).unwrap();
        let options = FileOptions {
            dir: dir.clone(),
            max_file_bytes: u64::MAX,
            max_file_ns: u64::MAX,
            chunk_bytes: 1 << 16,
            metadata: Default::default(),
        };
        let mut recorder = Recorder::new(options.clone(), &LastSeen::new(), 0);
        // Publisher A: 1, 2, 3, then 7 (the logger sees 4..=6 missing and records it).
        for sequence in [1, 2, 3, 7] {
            record(&mut recorder, 0xa, sequence);
        }
        recorder.finish_file();
        // Publisher B in a second file, by a logger that never saw its 2 (e.g. it was down):
        // 1 and 3 in two files, nothing recorded.
        let mut second = Recorder::new(options.clone(), &LastSeen::new(), 1);
        record(&mut second, 0xb, 1);
        second.finish_file();
        let mut third = Recorder::new(options, &LastSeen::new(), 2);
        record(&mut third, 0xb, 3);
        third.finish_file();

        let files = list_files(&dir);
        assert_eq!(files.len(), 3);
        let check = check_union(&files).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(check.samples, 6);
        assert_eq!(
            check.gaps,
            vec![
                SequenceGap {
                    topic: "odometry/fused".into(),
                    stream: 0xa,
                    first_missing: 4,
                    last_missing: 6,
                    recorded: true,
                },
                SequenceGap {
                    topic: "odometry/fused".into(),
                    stream: 0xb,
                    first_missing: 2,
                    last_missing: 2,
                    recorded: false,
                },
            ]
        );
        assert_eq!(check.missing(), 4);
        assert_eq!(check.unexplained_missing(), 1);
    }
}

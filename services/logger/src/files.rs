//! MCAP files: the crash-safe writer with rotation, salvage of `.active` files left by a crash,
//! and the summary behind `reckon log info`.

use crate::cdr::{self, CDR_HEADER, CdrWriter};
use anyhow::{Context, bail};
use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use mcap::{Compression, WriteOptions, Writer};
use reckon_ipc_types::registry::{PayloadKind, TopicVisitor};
use reckon_ipc_types::{Sample, SampleHeader, TOPICS, Topic};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Suffix of a file being written.
pub const ACTIVE_SUFFIX: &str = ".mcap.active";

/// The MCAP topic of a registry topic.
pub fn mcap_topic(topic: &Topic) -> String {
    format!("/{}", topic.name)
}

/// Which publisher stream a sample belongs to, for gap detection: one per topic, except the
/// shared heartbeat topic, where each process (pid) has its own sequence.
pub fn stream_key(topic: &Topic, payload: &[u8]) -> u64 {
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

struct SchemaOf;
impl TopicVisitor for SchemaOf {
    type Output = (&'static str, String);
    fn visit<T: Sample>(self, _: &'static Topic) -> Self::Output {
        (
            T::SCHEMA_NAME,
            reckon_ipc_types::schema::ros2msg_text::<T>(),
        )
    }
}

/// Where and how files are written.
#[derive(Debug, Clone)]
pub struct FileOptions {
    /// The directory.
    pub dir: PathBuf,
    /// Rotate after this many bytes (approximate: flushed chunks).
    pub max_file_bytes: u64,
    /// Rotate after this long [ns].
    pub max_file_ns: u64,
    /// Chunk size cap [bytes].
    pub chunk_bytes: u64,
    /// Metadata written at the start of every file.
    pub metadata: BTreeMap<String, String>,
}

/// Channels of one file.
#[derive(Debug, Default, Clone)]
pub struct Channels {
    /// Registry topic name → channel id.
    pub topics: HashMap<&'static str, u16>,
    /// `/odometry/fused/pose`, `/odometry/dead_reckoning/pose`.
    pub fused_pose: u16,
    /// `/odometry/dead_reckoning/pose`.
    pub dead_reckoning_pose: u16,
    /// `/tf`.
    pub transforms: u16,
    /// `/daemon/events/log` and the logger's own gap reports.
    pub log: u16,
}

/// One open `.mcap.active` file.
pub struct ActiveFile {
    writer: Writer<NoSeek<BufWriter<File>>>,
    sync: File,
    /// Path while open.
    pub active_path: PathBuf,
    /// Path after `finish`.
    pub final_path: PathBuf,
    /// Its channels.
    pub channels: Channels,
    /// When it was opened [ns, monotonic].
    pub opened_ns: u64,
    /// Payload bytes written so far.
    pub bytes_written: u64,
    /// Messages written.
    pub messages: u64,
    sequences: HashMap<u16, u32>,
}

impl std::fmt::Debug for ActiveFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActiveFile")
            .field("active_path", &self.active_path)
            .field("messages", &self.messages)
            .finish()
    }
}

/// `YYYYmmddTHHMMSS` (UTC) of a wall-clock time.
pub fn utc_stamp(realtime_ns: u64) -> String {
    let seconds = (realtime_ns / 1_000_000_000) as i64;
    let days = seconds.div_euclid(86_400);
    let rem = seconds.rem_euclid(86_400);
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}",
        rem / 3600,
        (rem % 3600) / 60,
        rem % 60
    )
}

impl ActiveFile {
    /// Creates `dir/reckon-<utc>-<index>.mcap.active`, registers every channel, writes the
    /// metadata and flushes, so even an empty file names its channels.
    pub fn create(options: &FileOptions, index: u32, now_ns: u64) -> anyhow::Result<Self> {
        std::fs::create_dir_all(&options.dir)
            .with_context(|| format!("creating {}", options.dir.display()))?;
        let stem = format!(
            "reckon-{}-{index:04}",
            utc_stamp(reckon_kit::clock::realtime_ns())
        );
        let active_path = options.dir.join(format!("{stem}{ACTIVE_SUFFIX}"));
        let final_path = options.dir.join(format!("{stem}.mcap"));
        let file = File::create_new(&active_path)
            .with_context(|| format!("creating {}", active_path.display()))?;
        let sync = file.try_clone()?;
        let write_options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(options.chunk_bytes))
            .disable_seeking(true)
            .library(format!("reckon-logger {}", env!("CARGO_PKG_VERSION")));
        let mut writer = Writer::with_options(NoSeek::new(BufWriter::new(file)), write_options)?;
        let mut channels = Channels::default();
        let no_metadata = BTreeMap::new();
        for topic in TOPICS {
            let (schema_name, schema_text) = reckon_ipc_types::registry::visit(topic, SchemaOf);
            let schema = writer.add_schema(schema_name, "ros2msg", schema_text.as_bytes())?;
            let channel = writer.add_channel(schema, &mcap_topic(topic), "cdr", &no_metadata)?;
            channels.topics.insert(topic.name, channel);
        }
        let pose_schema = writer.add_schema(
            "foxglove_msgs/msg/PoseInFrame",
            "ros2msg",
            cdr::pose_in_frame_schema().as_bytes(),
        )?;
        channels.fused_pose =
            writer.add_channel(pose_schema, "/odometry/fused/pose", "cdr", &no_metadata)?;
        channels.dead_reckoning_pose = writer.add_channel(
            pose_schema,
            "/odometry/dead_reckoning/pose",
            "cdr",
            &no_metadata,
        )?;
        let tf_schema = writer.add_schema(
            "foxglove_msgs/msg/FrameTransform",
            "ros2msg",
            cdr::frame_transform_schema().as_bytes(),
        )?;
        channels.transforms = writer.add_channel(tf_schema, "/tf", "cdr", &no_metadata)?;
        let log_schema = writer.add_schema(
            "foxglove_msgs/msg/Log",
            "ros2msg",
            cdr::log_schema().as_bytes(),
        )?;
        channels.log = writer.add_channel(log_schema, "/daemon/events/log", "cdr", &no_metadata)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "reckon".into(),
            metadata: options.metadata.clone(),
        })?;
        writer.flush()?;
        sync.sync_data()?;
        Ok(Self {
            writer,
            sync,
            active_path,
            final_path,
            channels,
            opened_ns: now_ns,
            bytes_written: 0,
            messages: 0,
            sequences: HashMap::new(),
        })
    }

    /// Writes one message; `sequence` is the sample's own (or a per-channel count when 0).
    pub fn write(
        &mut self,
        channel_id: u16,
        sequence: u64,
        log_time_ns: u64,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let sequence = if sequence > 0 {
            sequence as u32
        } else {
            let next = self.sequences.entry(channel_id).or_insert(0);
            *next += 1;
            *next
        };
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer.write_to_known_channel(&header, data)?;
        self.bytes_written += data.len() as u64 + 31;
        self.messages += 1;
        Ok(())
    }

    /// Writes a registry sample (CDR header + its bytes) using `buffer`.
    pub fn write_sample(
        &mut self,
        topic: &Topic,
        payload: &[u8],
        header: &SampleHeader,
        buffer: &mut Vec<u8>,
    ) -> anyhow::Result<()> {
        let Some(channel) = self.channels.topics.get(topic.name).copied() else {
            bail!("no channel for {}", topic.name)
        };
        buffer.clear();
        buffer.extend_from_slice(&CDR_HEADER);
        buffer.extend_from_slice(payload);
        self.write(channel, header.sequence, header.published_ns, buffer)
    }

    /// Writes a Foxglove message prepared in `cdr`.
    pub fn write_cdr(
        &mut self,
        channel_id: u16,
        log_time_ns: u64,
        cdr: &CdrWriter,
    ) -> anyhow::Result<()> {
        self.write(channel_id, 0, log_time_ns, &cdr.bytes)
    }

    /// Ends the current chunk and puts it on disk.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.writer.flush()?;
        self.sync.sync_data()?;
        Ok(())
    }

    /// Finishes the file (summary, footer) and renames it to `.mcap`.
    pub fn finish(mut self) -> anyhow::Result<PathBuf> {
        self.writer.finish()?;
        drop(self.writer);
        self.sync.sync_all()?;
        std::fs::rename(&self.active_path, &self.final_path)?;
        if let Some(dir) = self.final_path.parent()
            && let Ok(dir) = File::open(dir)
        {
            let _ = dir.sync_all();
        }
        Ok(self.final_path)
    }
}

/// What a salvage did.
#[derive(Debug, Clone)]
pub struct Salvaged {
    /// The new, finished file.
    pub path: PathBuf,
    /// Messages recovered.
    pub messages: u64,
}

/// Rewrites the readable prefix of a crashed `.mcap.active` into a finished `.mcap`, checks the
/// result with a second read, and only then removes the original.
pub fn salvage(active: &Path) -> anyhow::Result<Salvaged> {
    let bytes = std::fs::read(active).with_context(|| format!("reading {}", active.display()))?;
    let name = active
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("salvaged.mcap.active");
    let stem = name.strip_suffix(ACTIVE_SUFFIX).unwrap_or(name);
    let target = active.with_file_name(format!("{stem}.mcap"));
    let temporary = active.with_file_name(format!("{stem}.salvage.tmp"));
    let mut metadata = Vec::new();
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(
        &bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    ) {
        for record in reader {
            match record {
                Ok(mcap::records::Record::Metadata(m)) => metadata.push(m),
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    let file =
        File::create(&temporary).with_context(|| format!("creating {}", temporary.display()))?;
    let options = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .library("reckon-logger salvage".to_string());
    let mut writer = Writer::with_options(BufWriter::new(file), options)?;
    let mut messages = 0u64;
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    );
    if let Ok(stream) = stream {
        for message in stream {
            match message {
                Ok(message) => {
                    writer.write(&message)?;
                    messages += 1;
                }
                Err(_) => break, // the torn end of the crashed file
            }
        }
    }
    for record in &metadata {
        writer.write_metadata(record)?;
    }
    let mut note = BTreeMap::new();
    note.insert("salvaged_from".to_string(), name.to_string());
    note.insert("messages".to_string(), messages.to_string());
    note.insert("bytes_of_original".to_string(), bytes.len().to_string());
    writer.write_metadata(&mcap::records::Metadata {
        name: "reckon_salvage".into(),
        metadata: note,
    })?;
    writer.finish()?;
    drop(writer);
    // Verify with a second, indexed read before the original goes.
    let check = std::fs::read(&temporary)?;
    let summary = mcap::read::Summary::read(&check)?.context("the salvaged file has no summary")?;
    let counted = summary.stats.map(|s| s.message_count).unwrap_or(0);
    if counted != messages {
        bail!(
            "salvage of {} wrote {messages} messages but reads back {counted}; original kept",
            active.display()
        );
    }
    File::open(&temporary)?.sync_all()?;
    std::fs::rename(&temporary, &target)?;
    std::fs::remove_file(active)?;
    Ok(Salvaged {
        path: target,
        messages,
    })
}

/// Per topic-stream continuity: the last (sequence, published_ns) seen.
pub type LastSeen = HashMap<(String, u64), (u64, u64)>;

/// Reads every message of `path` leniently (crashed files too).
pub fn for_each_message(
    path: &Path,
    mut each: impl FnMut(&mcap::Message<'_>),
) -> anyhow::Result<bool> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() < 8 || &bytes[..8] != b"\x89MCAP0\r\n" {
        bail!("{} is not an MCAP file (bad magic)", path.display());
    }
    let finished = matches!(mcap::read::Summary::read(&bytes), Ok(Some(_)));
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    )?;
    for message in stream {
        match message {
            Ok(message) => each(&message),
            Err(_) => break,
        }
    }
    Ok(finished)
}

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
                let key = (topic.name.to_string(), stream_key(topic, payload));
                let entry = seen.entry(key).or_insert((0, 0));
                if header.published_ns >= entry.1 {
                    *entry = (header.sequence, header.published_ns);
                }
            }
        });
    }
    seen
}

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
    let mut last: HashMap<(String, u64), u64> = HashMap::new();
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
                let key = (topic.name.to_string(), stream_key(topic, payload));
                if let Some(previous) = last.insert(key, header.sequence)
                    && header.sequence > previous + 1
                {
                    entry.gap_samples += header.sequence - previous - 1;
                }
            }
        }
    })?;
    result.finished = finished;
    let bytes = std::fs::read(path)?;
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(
        &bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    ) {
        for record in reader {
            match record {
                Ok(mcap::records::Record::Metadata(m)) if m.name == "reckon_salvage" => {
                    result.salvaged = true
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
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

#[cfg(test)]
mod tests {
    #[test]
    fn utc_stamps_are_civil_dates() {
        assert_eq!(super::utc_stamp(0), "19700101T000000");
        assert_eq!(
            super::utc_stamp(1_797_650_000 * 1_000_000_000),
            "20261219T031320"
        );
    }
}

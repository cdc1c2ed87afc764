//! The crash-safe MCAP writer: one `.mcap.active` file with every schema, a channel per
//! publisher, chunks flushed and synced; finished and renamed to `.mcap`.

use super::loss::DataLoss;
use super::{ACTIVE_SUFFIX, PUBLISHER_KEY, mcap_topic};
use crate::cdr::{self, CDR_HEADER, CdrWriter};
use anyhow::{Context, bail};
use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use mcap::{Compression, WriteOptions, Writer};
use reckon_ipc_types::registry::TopicVisitor;
use reckon_ipc_types::{Sample, SampleHeader, TOPICS, Topic};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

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
    /// Registry topic name → schema id.
    pub schemas: HashMap<&'static str, u16>,
    /// (registry topic name, publisher origin) → channel id, added as publishers appear.
    pub streams: HashMap<(&'static str, u64), u16>,
    /// `/odometry/fused/pose`, `/odometry/dead_reckoning/pose`.
    pub fused_pose: u16,
    /// `/odometry/dead_reckoning/pose`.
    pub dead_reckoning_pose: u16,
    /// `/tf`.
    pub transforms: u16,
    /// `/daemon/events/log` and the logger's own gap reports.
    pub log: u16,
    /// `/odometry/heading_error` (in simulation: the estimates against the truth).
    pub heading_error: u16,
    /// `/reckon/data_loss`: the losses the logger saw, as [`DataLoss`] records.
    pub data_loss: u16,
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
    /// Creates `dir/reckon-<utc>-<index>.mcap.active`, registers every schema (a channel per
    /// publisher of a topic is added with its first sample), writes the metadata and flushes.
    pub fn create(options: &FileOptions, index: u32, now_ns: u64) -> anyhow::Result<Self> {
        std::fs::create_dir_all(&options.dir)
            .with_context(|| format!("creating {}", options.dir.display()))?;
        let stem = format!(
            "reckon-{}-{index:04}",
            utc_stamp(reckon_kit::clock::realtime_ns())
        );
        let active_path = options.dir.join(format!("{stem}{ACTIVE_SUFFIX}"));
        let final_path = options.dir.join(format!("{stem}.mcap"));
        let file = new_file(&active_path)
            .with_context(|| format!("creating {}", active_path.display()))?;
        Self::start(options, file, active_path.clone(), final_path, now_ns).inspect_err(|_| {
            // A file without even its header (e.g. on a full disk) holds nothing: remove it.
            let _ = std::fs::remove_file(&active_path);
        })
    }

    fn start(
        options: &FileOptions,
        file: File,
        active_path: PathBuf,
        final_path: PathBuf,
        now_ns: u64,
    ) -> anyhow::Result<Self> {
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
            channels.schemas.insert(topic.name, schema);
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
        let error_schema = writer.add_schema(
            "reckon_msgs/msg/HeadingError",
            "ros2msg",
            cdr::heading_error_schema().as_bytes(),
        )?;
        channels.heading_error =
            writer.add_channel(error_schema, "/odometry/heading_error", "cdr", &no_metadata)?;
        let loss_schema = writer.add_schema(
            super::loss::SCHEMA_NAME,
            "jsonschema",
            super::loss::SCHEMA.as_bytes(),
        )?;
        channels.data_loss =
            writer.add_channel(loss_schema, super::loss::TOPIC, "json", &no_metadata)?;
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

    /// Writes a registry sample (CDR header + its bytes) of the publisher `origin` using
    /// `buffer`.
    pub fn write_sample(
        &mut self,
        topic: &'static Topic,
        payload: &[u8],
        header: &SampleHeader,
        origin: u64,
        buffer: &mut Vec<u8>,
    ) -> anyhow::Result<()> {
        let channel = match self.channels.streams.get(&(topic.name, origin)) {
            Some(channel) => *channel,
            None => {
                let Some(schema) = self.channels.schemas.get(topic.name).copied() else {
                    bail!("no schema for {}", topic.name)
                };
                let metadata =
                    BTreeMap::from([(PUBLISHER_KEY.to_string(), format!("{origin:016x}"))]);
                let channel =
                    self.writer
                        .add_channel(schema, &mcap_topic(topic), "cdr", &metadata)?;
                self.channels.streams.insert((topic.name, origin), channel);
                channel
            }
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

    /// Writes a loss record.
    pub fn write_loss(&mut self, loss: &DataLoss, log_time_ns: u64) -> anyhow::Result<()> {
        self.write(self.channels.data_loss, 0, log_time_ns, &loss.to_json())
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

/// A new file (`O_EXCL`, never through a link; 0640 under the umask).
pub(super) fn new_file(path: &Path) -> std::io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    reckon_kit::paths::no_follow()
        .write(true)
        .create_new(true)
        .mode(0o640)
        .open(path)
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

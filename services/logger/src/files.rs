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
    let metadata = read_metadata(&bytes);
    let _ = std::fs::remove_file(&temporary);
    let file = new_file(&temporary).with_context(|| format!("creating {}", temporary.display()))?;
    let options = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .library("reckon-logger salvage".to_string());
    let mut writer = Writer::with_options(BufWriter::new(file), options)?;
    let mut messages = 0u64;
    // Up to the torn end of the crashed file.
    let mut failure = None;
    read_messages(&bytes, |message| {
        if failure.is_none() {
            match writer.write(message) {
                Ok(()) => messages += 1,
                Err(error) => failure = Some(error),
            }
        }
    });
    if let Some(error) = failure {
        return Err(error.into());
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
pub fn for_each_message(path: &Path, each: impl FnMut(&mcap::Message<'_>)) -> anyhow::Result<bool> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() < 8 || &bytes[..8] != b"\x89MCAP0\r\n" {
        bail!("{} is not an MCAP file (bad magic)", path.display());
    }
    let finished = has_footer(&bytes);
    read_messages(&bytes, each);
    Ok(finished)
}

/// True when `bytes` end in a footer record and the closing magic: the writer finished the
/// file. Checked by hand, not with `mcap::read::Summary::read`, which parses the summary
/// section and slices out of bounds on a short attachment record in it (found by the
/// `mcap_readers` fuzz target).
pub fn has_footer(bytes: &[u8]) -> bool {
    const MAGIC: &[u8] = b"\x89MCAP0\r\n";
    // opcode (1) + length (8) + summary_start (8) + summary_offset_start (8) + crc (4).
    const FOOTER_BYTES: usize = 29;
    let Some(footer_at) = bytes.len().checked_sub(MAGIC.len() + FOOTER_BYTES) else {
        return false;
    };
    if footer_at < MAGIC.len() || !bytes.ends_with(MAGIC) {
        return false;
    }
    let footer = &bytes[footer_at..footer_at + FOOTER_BYTES];
    footer[0] == mcap::records::op::FOOTER && footer[1..9] == 20u64.to_le_bytes()
}

/// Longest record read, and longest chunk decompressed [bytes]: anything longer is damage (a
/// chunk of the logger is a few MB).
const RECORD_LIMIT_BYTES: usize = 1 << 30;

/// Calls `each` with every message of the MCAP file `bytes`, in file order, up to the first
/// damaged record. mcap's `MessageStream` is not used, nor `parse_record` on records we do not
/// need: with it a record length near `u64::MAX` overflowed, a record running past the end of
/// an uncompressed chunk underflowed a count, and a short attachment record sliced out of
/// bounds (all three found by the `mcap_readers` fuzz target). Here the top-level records come
/// from mcap's sans-io reader with a length limit and whole chunks; each chunk is
/// decompressed (bounded by its declared size) and walked as a flat record stream with checked
/// lengths; only schemas, channels, messages, metadata and the data end are parsed.
pub fn read_messages(bytes: &[u8], mut each: impl FnMut(&mcap::Message<'_>)) {
    scan(bytes, &mut each, &mut |_| {});
}

/// The metadata records of the MCAP file `bytes` (read like [`read_messages`]).
pub fn read_metadata(bytes: &[u8]) -> Vec<mcap::records::Metadata> {
    let mut found = Vec::new();
    scan(bytes, &mut |_| {}, &mut |m| found.push(m));
    found
}

/// The records the readers parse; every other opcode is skipped unread.
const READ_OPCODES: [u8; 6] = [
    mcap::records::op::SCHEMA,
    mcap::records::op::CHANNEL,
    mcap::records::op::MESSAGE,
    mcap::records::op::CHUNK,
    mcap::records::op::METADATA,
    mcap::records::op::DATA_END,
];

fn scan(
    bytes: &[u8],
    each: &mut dyn FnMut(&mcap::Message<'_>),
    on_metadata: &mut dyn FnMut(mcap::records::Metadata),
) {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(RECORD_LIMIT_BYTES),
    );
    let mut rest = bytes;
    let mut channels = ReadChannels::default();
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                if n == 0 {
                    break;
                }
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            Ok(LinearReadEvent::Record { data, opcode }) => (opcode, data),
            Err(_) => break,
        };
        if opcode != mcap::records::op::CHUNK {
            if !channels.take(opcode, data, each, on_metadata) {
                break;
            }
            continue;
        }
        let Ok(mcap::records::Record::Chunk { header, data }) = mcap::parse_record(opcode, data)
        else {
            break;
        };
        let Some(content) = decompress_chunk(&header, &data) else {
            break;
        };
        // The chunk's records: opcode, u64 length, body; each length checked against what is left.
        let mut inner: &[u8] = &content;
        let mut ok = true;
        while !inner.is_empty() {
            let Some(length) = inner
                .get(1..9)
                .and_then(|l| <[u8; 8]>::try_from(l).ok())
                .map(u64::from_le_bytes)
                .and_then(|l| usize::try_from(l).ok())
                .filter(|&l| l <= inner.len() - 9)
            else {
                ok = false;
                break;
            };
            let (record_opcode, body) = (inner[0], &inner[9..9 + length]);
            inner = &inner[9 + length..];
            // A chunk holds no chunk (and no data end).
            if record_opcode == mcap::records::op::CHUNK
                || !channels.take(record_opcode, body, each, on_metadata)
            {
                ok = false;
                break;
            }
        }
        if !ok {
            break;
        }
    }
}

/// A chunk's records, decompressed; `None` for an unknown compression or a damaged chunk.
fn decompress_chunk<'a>(
    header: &mcap::records::ChunkHeader,
    data: &'a [u8],
) -> Option<std::borrow::Cow<'a, [u8]>> {
    use std::borrow::Cow;
    let size = usize::try_from(header.uncompressed_size)
        .ok()
        .filter(|&n| n <= RECORD_LIMIT_BYTES)?;
    match header.compression.as_str() {
        "" => (data.len() == size).then_some(Cow::Borrowed(data)),
        "zstd" => zstd::bulk::decompress(data, size)
            .ok()
            .filter(|content| content.len() == size)
            .map(Cow::Owned),
        _ => None,
    }
}

/// The schemas and channels seen so far, and what a record means for the reader.
#[derive(Default)]
struct ReadChannels {
    schemas: HashMap<u16, std::sync::Arc<mcap::Schema<'static>>>,
    channels: HashMap<u16, std::sync::Arc<mcap::Channel<'static>>>,
}

impl ReadChannels {
    /// Takes one record of `opcode` (a message goes to `each`, metadata to `on_metadata`);
    /// `false` when the reading ends here (the data end, or a damaged record).
    fn take(
        &mut self,
        opcode: u8,
        body: &[u8],
        each: &mut dyn FnMut(&mcap::Message<'_>),
        on_metadata: &mut dyn FnMut(mcap::records::Metadata),
    ) -> bool {
        use std::sync::Arc;
        if !READ_OPCODES.contains(&opcode) {
            return true;
        }
        let Ok(record) = mcap::parse_record(opcode, body) else {
            return false;
        };
        match record {
            mcap::records::Record::Schema { header, data } => {
                let schema = mcap::Schema {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: std::borrow::Cow::Owned(data.into_owned()),
                };
                // An id defined again differently is damage (mcap's writer, in the salvage,
                // panics on it).
                if let Some(known) = self.schemas.get(&schema.id)
                    && (known.name != schema.name
                        || known.encoding != schema.encoding
                        || known.data != schema.data)
                {
                    return false;
                }
                self.schemas.insert(schema.id, Arc::new(schema));
            }
            mcap::records::Record::Channel(channel) => {
                // Schema 0 means none; a channel naming an unknown schema is skipped.
                let schema = match channel.schema_id {
                    0 => None,
                    id => match self.schemas.get(&id) {
                        Some(schema) => Some(Arc::clone(schema)),
                        None => return true,
                    },
                };
                let channel = mcap::Channel {
                    id: channel.id,
                    topic: channel.topic,
                    schema,
                    message_encoding: channel.message_encoding,
                    metadata: channel.metadata,
                };
                if let Some(known) = self.channels.get(&channel.id)
                    && (known.topic != channel.topic
                        || known.message_encoding != channel.message_encoding
                        || known.metadata != channel.metadata
                        || known.schema.as_ref().map(|s| s.id)
                            != channel.schema.as_ref().map(|s| s.id))
                {
                    return false;
                }
                self.channels.insert(channel.id, Arc::new(channel));
            }
            mcap::records::Record::Message { header, data } => {
                if let Some(channel) = self.channels.get(&header.channel_id) {
                    each(&mcap::Message {
                        channel: Arc::clone(channel),
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    });
                }
            }
            mcap::records::Record::Metadata(metadata) => on_metadata(metadata),
            mcap::records::Record::DataEnd(_) => return false,
            _ => {}
        }
        true
    }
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
    /// The logger wrote a "data loss" record for it (loss it saw and could not avoid).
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

/// A loss the logger recorded: "data loss: N samples of TOPIC missing (sequence A to B)".
fn parse_loss_record(text: &str) -> Option<(String, u64, u64)> {
    let rest = &text[text.find("data loss: ")? + "data loss: ".len()..];
    let (_, rest) = rest.split_once(" samples of ")?;
    let (topic, rest) = rest.split_once(" missing (sequence ")?;
    let (first, rest) = rest.split_once(" to ")?;
    let last: String = rest.chars().take_while(char::is_ascii_digit).collect();
    Some((topic.to_string(), first.parse().ok()?, last.parse().ok()?))
}

/// Reads every file and checks that each publisher stream's sequence numbers have no hole in
/// the union of the files (the logger's rotation and restarts split one stream over files).
/// A stream whose sequence falls back to an earlier number started again (its publisher
/// restarted); losses the logger recorded are marked as such.
pub fn check_union(paths: &[PathBuf]) -> anyhow::Result<UnionCheck> {
    // (topic, stream) → (published_ns, sequence) of every sample.
    let mut streams: BTreeMap<(String, u64), Vec<(u64, u64)>> = BTreeMap::new();
    let mut recorded: Vec<(String, u64, u64)> = Vec::new();
    for path in paths {
        for_each_message(path, |message| {
            let name = message.channel.topic.strip_prefix('/').unwrap_or("");
            if name == "daemon/events/log" {
                let text = String::from_utf8_lossy(&message.data);
                if let Some(loss) = parse_loss_record(&text) {
                    recorded.push(loss);
                }
                return;
            }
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
                    .any(|(t, a, b)| *t == topic && *a <= first && last <= *b);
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

/// A new file (`O_EXCL`, never through a link; 0640 under the umask).
fn new_file(path: &Path) -> std::io::Result<File> {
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
    fn a_record_length_near_u64_max_is_damage_not_a_panic() {
        // Found by the mcap_readers fuzz target: the magic, then an opcode and a length of
        // all ones (mcap's MessageStream overflowed adding the header size to it).
        let mut bytes = b"\x89MCAP0\r\n".to_vec();
        bytes.extend_from_slice(&[0xff; 20]);
        bytes.push(0x0a);
        let mut messages = 0;
        super::read_messages(&bytes, |_| messages += 1);
        assert_eq!(messages, 0);
    }

    #[test]
    fn a_record_past_the_end_of_its_chunk_is_damage_not_a_panic() {
        // Found by the mcap_readers fuzz target: an uncompressed chunk whose one record
        // claims more bytes than the chunk holds (mcap's reader underflowed its count).
        let inner: Vec<u8> = [&[0x05u8][..], &100u64.to_le_bytes(), &[0u8; 7]].concat();
        let mut body = Vec::new();
        body.extend_from_slice(&0u64.to_le_bytes()); // message start time
        body.extend_from_slice(&0u64.to_le_bytes()); // message end time
        body.extend_from_slice(&(inner.len() as u64).to_le_bytes()); // uncompressed size
        body.extend_from_slice(&0u32.to_le_bytes()); // uncompressed crc (none)
        body.extend_from_slice(&0u32.to_le_bytes()); // compression "" (length 0)
        body.extend_from_slice(&(inner.len() as u64).to_le_bytes()); // records' length
        body.extend_from_slice(&inner);
        let mut bytes = b"\x89MCAP0\r\n".to_vec();
        bytes.push(0x06);
        bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&body);
        let mut messages = 0;
        super::read_messages(&bytes, |_| messages += 1);
        assert_eq!(messages, 0);
    }

    #[test]
    fn a_short_attachment_record_is_skipped_not_a_panic() {
        // Found by the mcap_readers fuzz target: mcap's parse_record slices an attachment's
        // body before checking its length; the readers do not parse attachments at all.
        let mut bytes = b"\x89MCAP0\r\n".to_vec();
        bytes.push(0x09);
        bytes.extend_from_slice(&3u64.to_le_bytes());
        bytes.extend_from_slice(&[0, 0, 0]);
        let mut messages = 0;
        super::read_messages(&bytes, |_| messages += 1);
        assert_eq!(messages, 0);
        assert!(super::read_metadata(&bytes).is_empty());
    }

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

    #[test]
    fn a_finished_file_has_its_footer_and_a_cut_one_does_not() {
        let mut writer = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
        writer.finish().unwrap();
        let bytes = writer.into_inner().into_inner();
        assert!(super::has_footer(&bytes));
        assert!(!super::has_footer(&bytes[..bytes.len() - 1]));
        assert!(!super::has_footer(&bytes[..16]));
        assert!(!super::has_footer(b""));
    }

    #[test]
    fn loss_records_parse_back() {
        assert_eq!(
            super::parse_loss_record(
                "\u{0}\u{1}data loss: 3 samples of odometry/fused missing (sequence 10 to 12)\u{0}"
            ),
            Some(("odometry/fused".to_string(), 10, 12))
        );
        assert_eq!(super::parse_loss_record("data loss: nonsense"), None);
    }

    #[test]
    fn utc_stamps_are_civil_dates() {
        assert_eq!(super::utc_stamp(0), "19700101T000000");
        assert_eq!(
            super::utc_stamp(1_797_650_000 * 1_000_000_000),
            "20261219T031320"
        );
    }
}

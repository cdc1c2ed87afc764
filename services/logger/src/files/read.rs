//! The lenient MCAP reader: every message up to the first damaged record, crashed files too.

use anyhow::{Context, bail};
use std::collections::HashMap;
use std::path::Path;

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
}

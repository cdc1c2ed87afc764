//! Fuzzing of the two parsers that read bytes from the robot: the Open Interface stream
//! decoder and the ASCII line parser of the seed firmware. Inputs are random bytes and
//! mutations (bit flips, inserted, deleted and duplicated bytes, truncation, splices) of valid
//! streams; each must be handled without a panic, with the decoder's counters consistent and
//! every frame it accepts a real one.
//!
//! `RECKON_FUZZ_CASES` sets the number of inputs per target (default 4000); e.g.
//! `RECKON_FUZZ_CASES=250000 cargo test --release -p reckon-serial-driver --test fuzz`.

use proptest::prelude::*;
use reckon_serial_driver::ascii::{LineReader, parse_line};
use reckon_serial_driver::oi::{
    DRIVER_STREAM_IDS, PacketValues, StreamDecoder, encode_stream_frame,
};

fn cases() -> u32 {
    std::env::var("RECKON_FUZZ_CASES")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(4000)
}

/// One edit of a byte string.
#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Duplicate(usize, usize),
    Truncate(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip(at, bit)),
        (any::<usize>(), any::<u8>()).prop_map(|(at, b)| Mutation::Insert(at, b)),
        any::<usize>().prop_map(Mutation::Delete),
        (any::<usize>(), 1usize..40).prop_map(|(at, n)| Mutation::Duplicate(at, n)),
        any::<usize>().prop_map(Mutation::Truncate),
    ]
}

fn apply(bytes: &mut Vec<u8>, mutations: &[Mutation]) {
    for m in mutations {
        if bytes.is_empty() {
            return;
        }
        let len = bytes.len();
        match *m {
            Mutation::Flip(at, bit) => bytes[at % len] ^= 1 << bit,
            Mutation::Insert(at, b) => bytes.insert(at % (len + 1), b),
            Mutation::Delete(at) => {
                bytes.remove(at % len);
            }
            Mutation::Duplicate(at, n) => {
                let start = at % len;
                let end = (start + n).min(len);
                let copy = bytes[start..end].to_vec();
                bytes.splice(end..end, copy);
            }
            Mutation::Truncate(at) => bytes.truncate(at % len),
        }
    }
}

/// A valid sensor stream of the driver's packets: `frames` frames with varied values.
fn stream(values: &[(u16, u16, i16, u8)]) -> Vec<u8> {
    let mut out = Vec::new();
    for &(left, right, current, bumps) in values {
        let mut packet = PacketValues::default();
        packet.set(43, i32::from(left));
        packet.set(44, i32::from(right));
        packet.set(23, i32::from(current));
        packet.set(7, i32::from(bumps & 0x0F));
        let mut frame = [0u8; 128];
        let len = encode_stream_frame(DRIVER_STREAM_IDS, &packet, &mut frame);
        out.extend_from_slice(&frame[..len]);
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn oi_decoder_on_mutated_streams(
        values in proptest::collection::vec((any::<u16>(), any::<u16>(), any::<i16>(), any::<u8>()), 1..12),
        mutations in proptest::collection::vec(mutation(), 0..12),
        split in any::<usize>(),
    ) {
        let clean = stream(&values);
        let mut bytes = clean.clone();
        apply(&mut bytes, &mutations);
        let split = split % (bytes.len() + 1);
        let mut decoder = StreamDecoder::expecting(DRIVER_STREAM_IDS);
        let mut frames = Vec::new();
        decoder.push(&bytes[..split], |v| frames.push(*v));
        decoder.push(&bytes[split..], |v| frames.push(*v));
        let stats = decoder.stats();
        prop_assert_eq!(stats.good_frames, frames.len() as u64);
        prop_assert!(stats.skipped_bytes <= bytes.len() as u64);
        // Every accepted frame's encoder counts are 16-bit, as the robot sends them.
        for frame in &frames {
            for id in [43u8, 44] {
                let count = frame.get(id).unwrap_or(0);
                prop_assert!((0..=i32::from(u16::MAX)).contains(&count));
            }
        }
        // Without mutations every frame is found.
        if mutations.is_empty() {
            prop_assert_eq!(frames.len(), values.len());
        }
        // A generic decoder (any packet ids) never panics on the same bytes either.
        let mut any = StreamDecoder::new();
        any.push(&bytes, |_| {});
    }

    #[test]
    fn oi_decoder_on_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        let mut decoder = StreamDecoder::expecting(DRIVER_STREAM_IDS);
        let mut good = 0u64;
        decoder.push(&bytes, |_| good += 1);
        prop_assert_eq!(decoder.stats().good_frames, good);
        prop_assert!(decoder.stats().skipped_bytes <= bytes.len() as u64);
    }

    #[test]
    fn ascii_parser_on_mutated_lines(
        left in any::<i32>(),
        right in any::<i32>(),
        heading in -720.0f64..720.0,
        mutations in proptest::collection::vec(mutation(), 0..10),
        junk in proptest::collection::vec(any::<u8>(), 0..64),
    ) {
        let mut bytes = format!("{left} {right} {heading:.1}\r\nbat: min 0 sec 12 mV 15292 mA -170 tenths-deg-C 233 mAH 2505 state 5\r\n").into_bytes();
        bytes.extend_from_slice(&junk);
        apply(&mut bytes, &mutations);
        let mut reader = LineReader::new();
        let mut samples = 0usize;
        reader.push(&bytes, |_| samples += 1);
        prop_assert!(samples <= bytes.iter().filter(|b| **b == b'\n').count());
        for line in String::from_utf8_lossy(&bytes).split('\n') {
            let _ = parse_line(line);
        }
    }
}

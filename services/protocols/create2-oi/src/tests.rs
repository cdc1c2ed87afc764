use super::*;
use proptest::prelude::*;

fn decode_all(decoder: &mut StreamDecoder, bytes: &[u8]) -> Vec<PacketValues> {
    let mut frames = Vec::new();
    decoder.push(bytes, |values| frames.push(*values));
    frames
}

#[test]
fn encodes_the_spec_worked_commands() {
    assert_eq!(
        drive_direct(100, 200).as_slice(),
        [0x91, 0x00, 0xC8, 0x00, 0x64]
    );
    assert_eq!(drive(-200, 500).as_slice(), [0x89, 0xFF, 0x38, 0x01, 0xF4]);
    assert_eq!(
        drive(100, RADIUS_SPIN_CLOCKWISE).as_slice(),
        [0x89, 0x00, 0x64, 0xFF, 0xFF]
    );
    assert_eq!(
        drive(300, RADIUS_STRAIGHT).as_slice(),
        [0x89, 0x01, 0x2C, 0x80, 0x00]
    );
    assert_eq!(stream(&[43, 44]).as_slice(), [0x94, 0x02, 0x2B, 0x2C]);
    assert_eq!(query_list(&[35, 22]).as_slice(), [0x95, 0x02, 0x23, 0x16]);
    assert_eq!(pause_resume(false).as_slice(), [150, 0]);
    assert_eq!(sensors(100).as_slice(), [142, 100]);
    assert_eq!(start().as_slice(), [128]);
    assert_eq!(safe().as_slice(), [131]);
    assert_eq!(full().as_slice(), [132]);
    assert_eq!(stop().as_slice(), [173]);
    assert_eq!(reset().as_slice(), [7]);
}

#[test]
fn drive_direct_clamps_to_500_mm_s() {
    assert_eq!(
        drive_direct(-900, 900).as_slice(),
        [145, 0x01, 0xF4, 0xFE, 0x0C]
    );
}

#[test]
fn group_sizes_match_the_spec() {
    let expected = [
        (0, 26),
        (1, 10),
        (2, 6),
        (3, 10),
        (4, 14),
        (5, 12),
        (6, 52),
        (100, 80),
        (101, 28),
        (106, 12),
        (107, 9),
    ];
    for (group, size) in expected {
        assert_eq!(data_size(group), Some(size), "group {group}");
    }
    assert_eq!(data_size(43), Some(2));
    assert_eq!(data_size(59), None);
}

#[test]
fn decodes_the_spec_example_frame_as_printed() {
    // `19 5 29 2 25 13 0 163`: the spec's bytes; 2·256+25 = 537 (the text's 549 is a misprint).
    let frames = decode_all(&mut StreamDecoder::new(), &[19, 5, 29, 2, 25, 13, 0, 163]);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].get(29), Some(537));
    assert_eq!(frames[0].get(13), Some(0));
    // The frame that really carries 549.
    let frames = decode_all(&mut StreamDecoder::new(), &[19, 5, 29, 2, 37, 13, 0, 151]);
    assert_eq!(frames[0].get(29), Some(549));
}

#[test]
fn decodes_encoder_counts_as_unsigned() {
    let bytes = [0x13, 0x06, 0x2B, 0xFF, 0xDC, 0x2C, 0x00, 0x28, 0x8D];
    let frames = decode_all(&mut StreamDecoder::expecting(&[43, 44]), &bytes);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].get(43), Some(65500));
    assert_eq!(frames[0].get(44), Some(40));
}

#[test]
fn a_frame_full_of_0x13_is_not_mistaken_for_headers() {
    let frame = [19, 6, 43, 19, 19, 44, 0, 19, 87];
    let mut stream = vec![19, 19, 0x13, 7, 19];
    stream.extend_from_slice(&frame);
    stream.extend_from_slice(&frame);
    let mut decoder = StreamDecoder::expecting(&[43, 44]);
    let frames = decode_all(&mut decoder, &stream);
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[0].get(43), Some(0x1313));
    assert_eq!(frames[0].get(44), Some(0x0013));
    assert!(decoder.stats().bad_frames >= 1);
}

#[test]
fn rejects_frame_with_bad_checksum_and_counts_it() {
    let mut decoder = StreamDecoder::new();
    let frames = decode_all(
        &mut decoder,
        &[0x13, 0x06, 0x2B, 0xFF, 0xDC, 0x2C, 0x00, 0x28, 0x8E],
    );
    assert!(frames.is_empty());
    assert!(decoder.stats().bad_frames >= 1);
    assert_eq!(decoder.stats().good_frames, 0);
}

#[test]
fn frame_split_across_pushes_is_emitted_on_its_last_byte() {
    let bytes = [0x13, 0x06, 0x2B, 0xFF, 0xDC, 0x2C, 0x00, 0x28, 0x8D];
    let mut decoder = StreamDecoder::new();
    for (index, byte) in bytes.iter().enumerate() {
        let frames = decode_all(&mut decoder, &[*byte]);
        assert_eq!(frames.len(), usize::from(index == bytes.len() - 1));
    }
}

#[test]
fn stream_frames_round_trip_through_the_encoder() {
    let mut values = PacketValues::default();
    for id in 7..=58u8 {
        let size = packet_size(id).unwrap();
        let value = if size == 1 {
            i32::from(id)
        } else {
            1000 + i32::from(id)
        };
        values.set(
            id,
            if packet_is_signed(id) && id % 2 == 0 {
                -value
            } else {
                value
            },
        );
    }
    let mut out = [0u8; 200];
    let len = encode_stream_frame(DRIVER_STREAM_IDS, &values, &mut out);
    assert!(len > 0 && len <= MAX_STREAM_BODY + 3);
    let frames = decode_all(
        &mut StreamDecoder::expecting(DRIVER_STREAM_IDS),
        &out[..len],
    );
    assert_eq!(frames.len(), 1);
    for id in DRIVER_STREAM_IDS {
        assert_eq!(frames[0].get(*id), values.get(*id), "packet {id}");
    }
    // Group 100 holds every packet 7–58 in 80 bytes.
    let mut group = [0u8; 80];
    assert_eq!(values.encode_packet(100, &mut group), 80);
    let mut decoded = PacketValues::default();
    assert!(decoded.decode_packet(100, &group));
    for id in 7..=58u8 {
        let expected = values
            .get(id)
            .map(|v| match (packet_size(id), packet_is_signed(id)) {
                (Some(1), false) => v & 0xFF,
                (Some(2), false) => v & 0xFFFF,
                _ => v,
            });
        assert_eq!(decoded.get(id), expected, "packet {id}");
    }
}

#[test]
fn command_lengths_follow_the_opcode_table() {
    assert_eq!(command_data_len(opcode::DRIVE_DIRECT, &[]), Some(4));
    assert_eq!(command_data_len(opcode::STREAM, &[]), None);
    assert_eq!(command_data_len(opcode::STREAM, &[3]), Some(4));
    assert_eq!(command_data_len(opcode::SONG, &[0]), None);
    assert_eq!(command_data_len(opcode::SONG, &[0, 1]), Some(4));
    assert_eq!(command_data_len(opcode::SCHEDULE, &[]), Some(15));
    assert_eq!(command_data_len(opcode::START, &[]), Some(0));
}

fn frame_strategy() -> impl Strategy<Value = (Vec<u8>, u16, u16)> {
    (any::<u16>(), any::<u16>()).prop_map(|(left, right)| {
        let mut values = PacketValues::default();
        values.set(43, i32::from(left));
        values.set(44, i32::from(right));
        let mut out = [0u8; 16];
        let len = encode_stream_frame(&[43, 44], &values, &mut out);
        (out[..len].to_vec(), left, right)
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let mut any = StreamDecoder::new();
        any.push(&bytes, |_| {});
        let mut strict = StreamDecoder::expecting(DRIVER_STREAM_IDS);
        strict.push(&bytes, |_| {});
        let stats = any.stats();
        prop_assert!(stats.skipped_bytes <= bytes.len() as u64);
    }

    #[test]
    fn a_valid_frame_in_random_garbage_is_found(
        garbage_before in proptest::collection::vec(any::<u8>(), 0..300),
        garbage_after in proptest::collection::vec(any::<u8>(), 0..40),
        (frame, left, right) in frame_strategy(),
    ) {
        let mut bytes = garbage_before.clone();
        bytes.extend_from_slice(&frame);
        // A second copy proves the decoder is synchronised after the first.
        bytes.extend_from_slice(&frame);
        bytes.extend_from_slice(&garbage_after);
        let mut decoder = StreamDecoder::expecting(&[43, 44]);
        let frames = decode_all(&mut decoder, &bytes);
        let hits = frames.iter().filter(|f| f.get(43) == Some(i32::from(left)) && f.get(44) == Some(i32::from(right))).count();
        prop_assert!(hits >= 2, "found {} of 2 frames", hits);
    }

    #[test]
    fn split_points_do_not_matter(
        (frame, _left, _right) in frame_strategy(),
        garbage in proptest::collection::vec(any::<u8>(), 0..64),
        split in 0usize..100,
    ) {
        let mut bytes = garbage;
        bytes.extend_from_slice(&frame);
        bytes.extend_from_slice(&frame);
        let split = split.min(bytes.len());
        let mut whole = StreamDecoder::expecting(&[43, 44]);
        let mut parts = StreamDecoder::expecting(&[43, 44]);
        let a = decode_all(&mut whole, &bytes);
        let mut b = decode_all(&mut parts, &bytes[..split]);
        b.extend(decode_all(&mut parts, &bytes[split..]));
        prop_assert_eq!(a, b);
    }
}

#[test]
fn the_startup_is_start_then_the_mode_then_the_driver_stream() {
    let ids = DRIVER_STREAM_IDS;
    let mut expected = vec![128, 131, 148, ids.len() as u8];
    expected.extend_from_slice(ids);
    assert_eq!(startup(false).as_slice(), expected.as_slice());
    expected[1] = 132;
    assert_eq!(startup(true).as_slice(), expected.as_slice());
}

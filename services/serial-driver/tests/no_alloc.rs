//! The serial driver's per-frame work allocates nothing after warm-up: decoding the OI stream,
//! arbitrating the wheel commands and encoding Drive Direct, counted by
//! `reckon_kit::alloc_count`.

use reckon_ipc_types::WheelSpeedCommand;
use reckon_kit::alloc_count::{Counting, allocations};
use reckon_serial_driver::core::DriveArbiter;
use reckon_serial_driver::oi::{self, DRIVER_STREAM_IDS, PacketValues, StreamDecoder};

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn a_frame_and_a_command_allocate_nothing() {
    let mut values = PacketValues::default();
    for &id in DRIVER_STREAM_IDS {
        values.set(id, 7);
    }
    let mut frame = [0u8; 512];
    let length = oi::encode_stream_frame(DRIVER_STREAM_IDS, &values, &mut frame);
    let mut decoder = StreamDecoder::expecting(DRIVER_STREAM_IDS);
    let mut arbiter = DriveArbiter::new(250_000_000);
    let mut frames = 0u64;
    let mut step = |i: u64, decoder: &mut StreamDecoder, arbiter: &mut DriveArbiter| {
        let now = 1_000_000_000 + i * 15_000_000;
        // The frame in two reads, as a serial port delivers it.
        let (first, second) = frame[..length].split_at(length / 2);
        decoder.push(first, |_| frames += 1);
        decoder.push(second, |_| frames += 1);
        arbiter.on_command(
            &WheelSpeedCommand {
                left_mm_s: 200,
                right_mm_s: (i % 50) as i16,
                valid_until_ns: now + 100_000_000,
                ..WheelSpeedCommand::default()
            },
            now,
        );
        let (left, right, _) = arbiter.wheel_speeds(now + 1_000_000);
        std::hint::black_box(oi::drive_direct(left, right));
    };
    for i in 1..=200 {
        step(i, &mut decoder, &mut arbiter);
    }
    let before = allocations();
    for i in 201..=5200 {
        step(i, &mut decoder, &mut arbiter);
    }
    let during = allocations() - before;
    assert!(frames >= 5200, "{frames} frames decoded");
    assert_eq!(
        during, 0,
        "{during} allocations in 5000 frames after warm-up"
    );
}

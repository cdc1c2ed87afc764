//! The port's bytes turned into `create2/sensors` samples, pure: the Open Interface stream
//! or the seed paper's Arduino lines, decoded a read at a time into a batch of frames that
//! carry the link's counters, with the wheel-drop edge the driver stops on at once.

use crate::ascii::{LineReader, Odometer, compass_from_heading};
use crate::oi::{self, DRIVER_STREAM_IDS, StreamDecoder};
use reckon_config::serial::InputFormat;
use reckon_ipc_types::{Compass, Create2Sensors, link_state};

/// Most frames one read can complete (1024 bytes of the shortest lines).
pub const BATCH_CAPACITY: usize = 256;

/// What the command thread holds when a frame is stamped: the safe-stop latch and the
/// commands it ignored while latched.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LatchStamp {
    /// The safe stop is latched.
    pub latched: bool,
    /// Commands ignored while latched.
    pub commands_ignored: u32,
}

/// The frames one read completed, in order.
#[derive(Debug)]
pub struct Batch<'a> {
    /// The sensor frames, each stamped with the counters after the whole read.
    pub frames: &'a [Create2Sensors],
    /// Compass samples from the ASCII lines' headings (none from the Open Interface).
    pub compass: &'a [Compass],
    /// A wheel dropped during this read (it was down before): stop at once.
    pub drop_began: bool,
}

/// Decodes one port's bytes, across reads and reconnects.
#[derive(Debug)]
pub struct FrameReader {
    input: InputFormat,
    decoder: StreamDecoder,
    lines: LineReader,
    odometer: Odometer,
    /// The latest state of every field (a frame updates what it carries).
    sample: Create2Sensors,
    wheel_dropped: bool,
    frames: Box<[Create2Sensors; BATCH_CAPACITY]>,
    compass: Box<[Compass; BATCH_CAPACITY]>,
}

impl FrameReader {
    /// A reader of `input`; the ASCII counters wrap at `ascii_counter_modulus` (0: never).
    pub fn new(input: InputFormat, ascii_counter_modulus: u64) -> Self {
        Self {
            input,
            decoder: StreamDecoder::expecting(DRIVER_STREAM_IDS),
            lines: LineReader::new(),
            odometer: Odometer::new(ascii_counter_modulus),
            sample: Create2Sensors::default(),
            wheel_dropped: false,
            frames: Box::new([Create2Sensors::default(); BATCH_CAPACITY]),
            compass: Box::new([Compass::default(); BATCH_CAPACITY]),
        }
    }

    /// Forgets partial frames (the port was reopened); the counters and the odometer go on.
    pub fn restart(&mut self) {
        self.decoder.clear();
        self.lines.restart();
    }

    /// Good and bad frames (or lines) so far.
    pub fn counts(&self) -> (u64, u64) {
        match self.input {
            InputFormat::Oi => {
                let stats = self.decoder.stats();
                (stats.good_frames, stats.bad_frames)
            }
            InputFormat::Ascii => (self.lines.good_lines, self.lines.bad_lines),
        }
    }

    /// The latest sample with the link in `state` (published when the link is lost or silent).
    pub fn link_sample(&mut self, state: u8) -> Create2Sensors {
        self.sample.link_state = state;
        self.sample
    }

    /// Decodes one read's bytes into the frames it completed.
    pub fn push(&mut self, bytes: &[u8], stamp: LatchStamp) -> Batch<'_> {
        let mut frame_count = 0usize;
        let mut compass_count = 0usize;
        let sample = &mut self.sample;
        let frames = &mut self.frames;
        match self.input {
            InputFormat::Oi => self.decoder.push(bytes, |values| {
                oi::fill_sensors(values, sample);
                sample.link_state = link_state::UP;
                if frame_count < BATCH_CAPACITY {
                    frames[frame_count] = *sample;
                    frame_count += 1;
                }
            }),
            InputFormat::Ascii => {
                let odometer = &mut self.odometer;
                let compass = &mut self.compass;
                self.lines.push(bytes, |line| {
                    (sample.left_encoder_counts, sample.right_encoder_counts) =
                        odometer.on_counts(line.left_counts, line.right_counts);
                    sample.link_state = link_state::UP;
                    if frame_count < BATCH_CAPACITY {
                        frames[frame_count] = *sample;
                        frame_count += 1;
                    }
                    if let Some(heading) = line.heading_deg
                        && compass_count < BATCH_CAPACITY
                    {
                        compass[compass_count] = compass_from_heading(heading);
                        compass_count += 1;
                    }
                })
            }
        }
        let (good, bad) = self.counts();
        let mut drop_began = false;
        for frame in &mut self.frames[..frame_count] {
            frame.good_frames = good;
            frame.bad_frames = bad;
            frame.safe_stop_latched = u8::from(stamp.latched);
            frame.commands_ignored_latched = stamp.commands_ignored;
            let dropped = frame.wheel_dropped();
            drop_began |= dropped && !self.wheel_dropped;
            self.wheel_dropped = dropped;
        }
        Batch {
            frames: &self.frames[..frame_count],
            compass: &self.compass[..compass_count],
            drop_began,
        }
    }

    /// A wheel is down, as of the last frame.
    pub fn wheel_dropped(&self) -> bool {
        self.wheel_dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::oi::{PacketValues, encode_stream_frame};

    fn oi_frame(left_counts: u16, drops: u8) -> Vec<u8> {
        let mut values = PacketValues::default();
        values.set(43, i32::from(left_counts));
        values.set(7, i32::from(drops));
        let mut out = [0u8; 256];
        let len = encode_stream_frame(DRIVER_STREAM_IDS, &values, &mut out);
        out[..len].to_vec()
    }

    #[test]
    fn open_interface_frames_split_across_reads_come_out_whole_and_stamped() {
        let mut reader = FrameReader::new(InputFormat::Oi, 0);
        let mut bytes = oi_frame(100, 0);
        bytes.extend(oi_frame(110, 0));
        let (first, second) = bytes.split_at(bytes.len() / 2 + 3);
        let stamp = LatchStamp {
            latched: true,
            commands_ignored: 4,
        };
        let batch = reader.push(first, stamp);
        assert_eq!(batch.frames.len(), 1);
        assert_eq!(batch.frames[0].left_encoder_counts, 100);
        assert_eq!(batch.frames[0].link_state, link_state::UP);
        assert_eq!(batch.frames[0].safe_stop_latched, 1);
        assert_eq!(batch.frames[0].commands_ignored_latched, 4);
        let batch = reader.push(second, LatchStamp::default());
        assert_eq!(batch.frames.len(), 1);
        assert_eq!(batch.frames[0].left_encoder_counts, 110);
        assert_eq!(batch.frames[0].good_frames, 2);
        assert_eq!(batch.frames[0].safe_stop_latched, 0);
        assert!(batch.compass.is_empty());
    }

    #[test]
    fn garbage_is_counted_and_the_link_sample_keeps_the_last_values() {
        let mut reader = FrameReader::new(InputFormat::Oi, 0);
        let mut bytes = vec![0x55, 0x13, 0x01, 0x02];
        bytes.extend(oi_frame(7, 0));
        let batch = reader.push(&bytes, LatchStamp::default());
        assert_eq!(batch.frames.len(), 1);
        assert_eq!(batch.frames[0].bad_frames, 1);
        let lost = reader.link_sample(link_state::LOST);
        assert_eq!(lost.link_state, link_state::LOST);
        assert_eq!(lost.left_encoder_counts, 7);
        assert_eq!(reader.counts(), (1, 1));
    }

    #[test]
    fn a_wheel_drop_begins_once_and_ends_when_the_wheels_are_down() {
        let drop = Create2Sensors::DROP_LEFT;
        let mut reader = FrameReader::new(InputFormat::Oi, 0);
        assert!(
            !reader
                .push(&oi_frame(1, 0), LatchStamp::default())
                .drop_began
        );
        let mut bytes = oi_frame(2, drop);
        bytes.extend(oi_frame(3, drop));
        assert!(reader.push(&bytes, LatchStamp::default()).drop_began);
        assert!(reader.wheel_dropped());
        assert!(
            !reader
                .push(&oi_frame(4, drop), LatchStamp::default())
                .drop_began
        );
        assert!(
            !reader
                .push(&oi_frame(5, 0), LatchStamp::default())
                .drop_began
        );
        assert!(!reader.wheel_dropped());
        // A drop and a recovery within one read still counts as a drop that began.
        let mut bytes = oi_frame(6, drop);
        bytes.extend(oi_frame(7, 0));
        assert!(reader.push(&bytes, LatchStamp::default()).drop_began);
        assert!(!reader.wheel_dropped());
    }

    #[test]
    fn ascii_lines_give_wrapped_encoder_registers_and_compass_samples() {
        let mut reader = FrameReader::new(InputFormat::Ascii, 1 << 16);
        let batch = reader.push(b"partial\n90.0,65530,10\n", LatchStamp::default());
        assert_eq!(batch.frames.len(), 1);
        assert_eq!(batch.compass.len(), 1);
        assert!((batch.compass[0].heading_deg - 90.0).abs() < 1e-6);
        assert!(batch.compass[0].yaw_rad.abs() < 1e-9, "east is yaw 0");
        let batch = reader.push(b"91.0,4,20\n", LatchStamp::default());
        // 65530 -> 4 wraps forward by 10 counts.
        assert_eq!(batch.frames[0].left_encoder_counts, 10);
        assert_eq!(batch.frames[0].right_encoder_counts, 10);
        assert_eq!(batch.frames[0].good_frames, 2);
    }

    #[test]
    fn more_frames_in_one_read_than_a_batch_holds_are_counted_not_overrun() {
        let mut reader = FrameReader::new(InputFormat::Ascii, 0);
        let bytes = format!("\n{}", "0,1,1\n".repeat(BATCH_CAPACITY + 10));
        let batch = reader.push(bytes.as_bytes(), LatchStamp::default());
        assert_eq!(batch.frames.len(), BATCH_CAPACITY);
        assert_eq!(batch.frames[0].good_frames, (BATCH_CAPACITY + 10) as u64);
    }
}

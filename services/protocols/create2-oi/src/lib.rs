//! # reckon-create2-oi
//!
//! The iRobot Create 2 Open Interface, byte by byte, in one place for the serial driver and the
//! simulator: command encoders, the sensor packet
//! table, a streaming frame decoder that resynchronises after garbage, and packet encoders
//! (used by the simulator). Pure: no I/O, no clock, no allocation after construction.
//!
//! All 16-bit values on the wire are big-endian. Sources: `docs/design-notes.md`.

/// Opcodes the project sends or serves.
pub mod opcode {
    /// Reset: back to Off, prints the boot banner.
    pub const RESET: u8 = 7;
    /// Start: Off/any → Passive.
    pub const START: u8 = 128;
    /// Baud: one code byte.
    pub const BAUD: u8 = 129;
    /// Control (legacy Safe).
    pub const CONTROL: u8 = 130;
    /// Safe mode.
    pub const SAFE: u8 = 131;
    /// Full mode.
    pub const FULL: u8 = 132;
    /// Power down (→ Passive).
    pub const POWER: u8 = 133;
    /// Spot clean (→ Passive).
    pub const SPOT: u8 = 134;
    /// Clean (→ Passive).
    pub const CLEAN: u8 = 135;
    /// Max clean (→ Passive).
    pub const MAX: u8 = 136;
    /// Drive: velocity, radius.
    pub const DRIVE: u8 = 137;
    /// Motors: one bit byte.
    pub const MOTORS: u8 = 138;
    /// LEDs: three bytes.
    pub const LEDS: u8 = 139;
    /// Song: number, length, notes.
    pub const SONG: u8 = 140;
    /// Play a song.
    pub const PLAY: u8 = 141;
    /// Sensors: one packet id.
    pub const SENSORS: u8 = 142;
    /// Seek dock (→ Passive).
    pub const SEEK_DOCK: u8 = 143;
    /// PWM motors: three bytes.
    pub const PWM_MOTORS: u8 = 144;
    /// Drive Direct: right velocity, then left.
    pub const DRIVE_DIRECT: u8 = 145;
    /// Drive PWM: right, then left.
    pub const DRIVE_PWM: u8 = 146;
    /// Stream: N, ids.
    pub const STREAM: u8 = 148;
    /// Query list: N, ids.
    pub const QUERY_LIST: u8 = 149;
    /// Pause (0) or resume (1) the stream.
    pub const PAUSE_RESUME: u8 = 150;
    /// Scheduling LEDs: two bytes.
    pub const SCHEDULING_LEDS: u8 = 162;
    /// Digit LEDs raw: four bytes.
    pub const DIGIT_LEDS_RAW: u8 = 163;
    /// Digit LEDs ASCII: four bytes.
    pub const DIGIT_LEDS_ASCII: u8 = 164;
    /// Buttons: one byte.
    pub const BUTTONS: u8 = 165;
    /// Schedule: fifteen bytes.
    pub const SCHEDULE: u8 = 167;
    /// Set day/time: three bytes.
    pub const SET_DAY_TIME: u8 = 168;
    /// Stop: → Off, streams end.
    pub const STOP: u8 = 173;
}

/// The stream frame's header byte.
pub const STREAM_HEADER: u8 = 19;
/// Largest frame body (ids + data) that fits in 15 ms at 115200 baud.
pub const MAX_STREAM_BODY: usize = 172;

/// Data bytes that follow `op`, given the data bytes seen so far (`data`): `Some(total)` once
/// it is known, `None` while it depends on a byte not yet received. Unknown opcodes take none.
pub fn command_data_len(op: u8, data: &[u8]) -> Option<usize> {
    use opcode::*;
    Some(match op {
        RESET | START | CONTROL | SAFE | FULL | POWER | SPOT | CLEAN | MAX | SEEK_DOCK | STOP => 0,
        BAUD | MOTORS | PLAY | SENSORS | PAUSE_RESUME | BUTTONS => 1,
        SCHEDULING_LEDS => 2,
        LEDS | PWM_MOTORS | SET_DAY_TIME => 3,
        DRIVE | DRIVE_DIRECT | DRIVE_PWM | DIGIT_LEDS_RAW | DIGIT_LEDS_ASCII => 4,
        SCHEDULE => 15,
        STREAM | QUERY_LIST => 1 + usize::from(*data.first()?),
        SONG => 2 + 2 * usize::from(*data.get(1)?),
        _ => 0,
    })
}

/// True for opcodes the Create 2 knows.
pub fn is_known_opcode(op: u8) -> bool {
    matches!(op, 7 | 128..=146 | 148..=150 | 162..=165 | 167 | 168 | 173)
}

/// Encoded command bytes (at most 64), without allocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandBytes {
    bytes: [u8; 64],
    len: usize,
}

impl CommandBytes {
    fn new(prefix: &[u8]) -> Self {
        let mut bytes = [0u8; 64];
        bytes[..prefix.len()].copy_from_slice(prefix);
        Self {
            bytes,
            len: prefix.len(),
        }
    }

    fn push(&mut self, byte: u8) {
        if self.len < self.bytes.len() {
            self.bytes[self.len] = byte;
            self.len += 1;
        }
    }

    /// The bytes to write.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

fn be(value: i16) -> [u8; 2] {
    value.to_be_bytes()
}

/// `128` Start.
pub fn start() -> CommandBytes {
    CommandBytes::new(&[opcode::START])
}
/// `131` Safe.
pub fn safe() -> CommandBytes {
    CommandBytes::new(&[opcode::SAFE])
}
/// `132` Full.
pub fn full() -> CommandBytes {
    CommandBytes::new(&[opcode::FULL])
}
/// `173` Stop.
pub fn stop() -> CommandBytes {
    CommandBytes::new(&[opcode::STOP])
}
/// `7` Reset.
pub fn reset() -> CommandBytes {
    CommandBytes::new(&[opcode::RESET])
}

/// `137` Drive at `velocity_mm_s` (±500) on `radius_mm` (±2000, or a special value).
pub fn drive(velocity_mm_s: i16, radius_mm: i16) -> CommandBytes {
    let v = be(clamp_speed(velocity_mm_s));
    let r = be(radius_mm);
    CommandBytes::new(&[opcode::DRIVE, v[0], v[1], r[0], r[1]])
}

/// Special Drive radius: straight.
pub const RADIUS_STRAIGHT: i16 = i16::MIN; // 0x8000
/// Special Drive radius: spin clockwise.
pub const RADIUS_SPIN_CLOCKWISE: i16 = -1;
/// Special Drive radius: spin counter-clockwise.
pub const RADIUS_SPIN_COUNTER_CLOCKWISE: i16 = 1;

/// Clamps a wheel speed to the Drive Direct range.
pub fn clamp_speed(speed_mm_s: i16) -> i16 {
    let max = reckon_ipc_types::constants::MAX_WHEEL_SPEED_MM_S;
    speed_mm_s.clamp(-max, max)
}

/// `145` Drive Direct: **right wheel first**, each clamped to ±500 mm/s.
pub fn drive_direct(left_mm_s: i16, right_mm_s: i16) -> CommandBytes {
    let r = be(clamp_speed(right_mm_s));
    let l = be(clamp_speed(left_mm_s));
    CommandBytes::new(&[opcode::DRIVE_DIRECT, r[0], r[1], l[0], l[1]])
}

/// What the driver sends on every (re)connect: Start, then Safe (or Full when `full`), then
/// the Stream of [`DRIVER_STREAM_IDS`]: one write.
pub fn startup(full: bool) -> CommandBytes {
    let mut bytes = start();
    let mode = if full { self::full() } else { safe() };
    for &byte in mode
        .as_slice()
        .iter()
        .chain(stream(DRIVER_STREAM_IDS).as_slice())
    {
        bytes.push(byte);
    }
    bytes
}

/// `148` Stream of `ids` (at most 63).
pub fn stream(ids: &[u8]) -> CommandBytes {
    list_command(opcode::STREAM, ids)
}

/// `149` Query List of `ids` (at most 63).
pub fn query_list(ids: &[u8]) -> CommandBytes {
    list_command(opcode::QUERY_LIST, ids)
}

fn list_command(op: u8, ids: &[u8]) -> CommandBytes {
    let ids = &ids[..ids.len().min(62)];
    let mut bytes = CommandBytes::new(&[op, ids.len() as u8]);
    for id in ids {
        bytes.push(*id);
    }
    bytes
}

/// `150` Pause (false) or resume (true) the stream.
pub fn pause_resume(resume: bool) -> CommandBytes {
    CommandBytes::new(&[opcode::PAUSE_RESUME, u8::from(resume)])
}

/// `142` Sensors: one packet or group.
pub fn sensors(packet_id: u8) -> CommandBytes {
    CommandBytes::new(&[opcode::SENSORS, packet_id])
}

/// Data size of a single packet 7–58, `None` for groups and unknown ids.
pub fn packet_size(id: u8) -> Option<usize> {
    Some(match id {
        7..=18 | 21 | 24 | 32 | 34..=38 | 45 | 52 | 53 | 58 => 1,
        19 | 20 | 22 | 23 | 25..=31 | 33 | 39..=44 | 46..=51 | 54..=57 => 2,
        _ => return None,
    })
}

/// True for the packets decoded as two's complement.
pub fn packet_is_signed(id: u8) -> bool {
    matches!(id, 19 | 20 | 23 | 24 | 39..=42 | 54..=57)
}

/// The packets a group packet expands to, `None` for single packets and unknown ids.
pub fn group_members(id: u8) -> Option<core::ops::RangeInclusive<u8>> {
    Some(match id {
        0 => 7..=26,
        1 => 7..=16,
        2 => 17..=20,
        3 => 21..=26,
        4 => 27..=34,
        5 => 35..=42,
        6 => 7..=42,
        100 => 7..=58,
        101 => 43..=58,
        106 => 46..=51,
        107 => 54..=58,
        _ => return None,
    })
}

/// Data size of a packet or group, `None` for unknown ids.
pub fn data_size(id: u8) -> Option<usize> {
    match group_members(id) {
        Some(members) => Some(members.map(|m| packet_size(m).unwrap_or(0)).sum()),
        None => packet_size(id),
    }
}

/// Values of packets 7–58, as decoded (signed packets sign-extended, others zero-extended).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketValues {
    values: [i32; 59],
    present: u64,
}

impl Default for PacketValues {
    fn default() -> Self {
        Self {
            values: [0; 59],
            present: 0,
        }
    }
}

impl PacketValues {
    /// The value of packet `id`, if it was in the frame.
    pub fn get(&self, id: u8) -> Option<i32> {
        let index = usize::from(id);
        (index < 59 && self.present & (1 << index) != 0).then(|| self.values[index])
    }

    /// Sets packet `id` (values are cut to the packet's size on encoding).
    pub fn set(&mut self, id: u8, value: i32) {
        let index = usize::from(id);
        if index < 59 {
            self.values[index] = value;
            self.present |= 1 << index;
        }
    }

    /// Decodes the data of packet or group `id` from `data` (exactly its size).
    pub fn decode_packet(&mut self, id: u8, data: &[u8]) -> bool {
        match group_members(id) {
            Some(members) => {
                let mut offset = 0;
                for member in members {
                    let size = packet_size(member).unwrap_or(0);
                    let Some(bytes) = data.get(offset..offset + size) else {
                        return false;
                    };
                    self.decode_single(member, bytes);
                    offset += size;
                }
                offset == data.len()
            }
            None => match packet_size(id) {
                Some(size) if size == data.len() => {
                    self.decode_single(id, data);
                    true
                }
                _ => false,
            },
        }
    }

    fn decode_single(&mut self, id: u8, data: &[u8]) {
        let value = match (data.len(), packet_is_signed(id)) {
            (1, false) => i32::from(data[0]),
            (1, true) => i32::from(data[0] as i8),
            (2, false) => i32::from(u16::from_be_bytes([data[0], data[1]])),
            (2, true) => i32::from(i16::from_be_bytes([data[0], data[1]])),
            _ => return,
        };
        self.set(id, value);
    }

    /// Appends the data bytes of packet or group `id` to `out`; returns the bytes written
    /// (0 for an unknown id or when `out` is too small).
    pub fn encode_packet(&self, id: u8, out: &mut [u8]) -> usize {
        let Some(size) = data_size(id) else { return 0 };
        if out.len() < size {
            return 0;
        }
        match group_members(id) {
            Some(members) => {
                let mut offset = 0;
                for member in members {
                    offset += self.encode_single(member, &mut out[offset..]);
                }
                offset
            }
            None => self.encode_single(id, out),
        }
    }

    fn encode_single(&self, id: u8, out: &mut [u8]) -> usize {
        let value = self.values[usize::from(id)];
        match packet_size(id) {
            Some(1) => {
                out[0] = value as u8;
                1
            }
            Some(2) => {
                out[..2].copy_from_slice(&(value as u16).to_be_bytes());
                2
            }
            _ => 0,
        }
    }
}

/// Builds a stream frame `[19][n][id data…]…[checksum]` into `out`; returns its length
/// (0 if `out` is too small or an id is unknown).
pub fn encode_stream_frame(ids: &[u8], values: &PacketValues, out: &mut [u8]) -> usize {
    if out.len() < 3 {
        return 0;
    }
    let mut length = 2;
    for id in ids {
        let Some(size) = data_size(*id) else { return 0 };
        if length + 1 + size + 1 > out.len() {
            return 0;
        }
        out[length] = *id;
        length += 1;
        length += values.encode_packet(*id, &mut out[length..]);
    }
    out[0] = STREAM_HEADER;
    out[1] = (length - 2) as u8;
    let sum = out[..length]
        .iter()
        .fold(0u8, |acc, b| acc.wrapping_add(*b));
    out[length] = 0u8.wrapping_sub(sum);
    length + 1
}

/// Counters of the decoder.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames that passed every check.
    pub good_frames: u64,
    /// Frame candidates rejected (checksum, length, unknown id) plus runs of garbage skipped.
    pub bad_frames: u64,
    /// Bytes skipped while resynchronising.
    pub skipped_bytes: u64,
}

/// A streaming decoder of sensor stream frames.
///
/// A frame is accepted only when the header is 19, n-bytes is plausible (the expected length
/// when the stream's ids are known), the body parses as known packet ids with their exact
/// sizes (the expected ids, in order, when known) and the 8-bit sum of the whole frame is 0.
/// Anything else is skipped one byte at a time, so a 0x13 inside data or garbage on the line
/// cannot fool it, and a frame is emitted as soon as its last byte arrives.
#[derive(Debug, Clone)]
pub struct StreamDecoder {
    buffer: [u8; 2 * (MAX_STREAM_BODY + 3)],
    len: usize,
    expected_ids: [u8; 64],
    expected_count: usize,
    expected_body: Option<usize>,
    in_garbage: bool,
    stats: DecoderStats,
}

impl StreamDecoder {
    /// A decoder that accepts any well-formed frame of known packets.
    pub fn new() -> Self {
        Self {
            buffer: [0; 2 * (MAX_STREAM_BODY + 3)],
            len: 0,
            expected_ids: [0; 64],
            expected_count: 0,
            expected_body: None,
            in_garbage: false,
            stats: DecoderStats::default(),
        }
    }

    /// A decoder that accepts only frames of exactly `ids`, in this order (what was asked
    /// for with Stream). Sharper: a plausible-looking garbage header is rejected at once.
    pub fn expecting(ids: &[u8]) -> Self {
        let mut decoder = Self::new();
        let ids = &ids[..ids.len().min(64)];
        decoder.expected_ids[..ids.len()].copy_from_slice(ids);
        decoder.expected_count = ids.len();
        decoder.expected_body = Some(ids.iter().map(|id| 1 + data_size(*id).unwrap_or(0)).sum());
        decoder
    }

    /// The counters.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Forgets buffered bytes (after a reconnect).
    pub fn clear(&mut self) {
        self.len = 0;
        self.in_garbage = false;
    }

    /// Feeds `bytes`; calls `on_frame` with each good frame's values, in order.
    pub fn push(&mut self, mut bytes: &[u8], mut on_frame: impl FnMut(&PacketValues)) {
        while !bytes.is_empty() {
            let room = self.buffer.len() - self.len;
            let take = room.min(bytes.len());
            self.buffer[self.len..self.len + take].copy_from_slice(&bytes[..take]);
            self.len += take;
            bytes = &bytes[take..];
            self.scan(&mut on_frame);
            if self.len == self.buffer.len() {
                // Cannot happen (scan keeps at most one partial frame), but never stall.
                self.skip(1);
            }
        }
    }

    fn scan(&mut self, on_frame: &mut impl FnMut(&PacketValues)) {
        let mut start = 0;
        loop {
            if start >= self.len {
                break;
            }
            match self.check(start) {
                Check::Frame(end, values) => {
                    self.stats.good_frames += 1;
                    self.in_garbage = false;
                    on_frame(&values);
                    start = end;
                }
                Check::NeedMore => break,
                Check::Bad { candidate } => {
                    // A rejected frame candidate counts once; a run of garbage counts once.
                    if candidate || !self.in_garbage {
                        self.stats.bad_frames += 1;
                        self.in_garbage = true;
                    }
                    self.stats.skipped_bytes += 1;
                    start += 1;
                }
            }
        }
        self.buffer.copy_within(start..self.len, 0);
        self.len -= start;
    }

    fn skip(&mut self, count: usize) {
        let count = count.min(self.len);
        self.buffer.copy_within(count..self.len, 0);
        self.len -= count;
        self.stats.skipped_bytes += count as u64;
    }

    fn check(&self, start: usize) -> Check {
        let bytes = &self.buffer[start..self.len];
        if bytes[0] != STREAM_HEADER {
            return Check::Bad { candidate: false };
        }
        let Some(&n) = bytes.get(1) else {
            return Check::NeedMore;
        };
        let body = usize::from(n);
        let plausible = match self.expected_body {
            Some(expected) => body == expected,
            None => (2..=MAX_STREAM_BODY).contains(&body),
        };
        if !plausible {
            return Check::Bad { candidate: false };
        }
        // Reject early on an id that cannot be right, before waiting for the whole frame.
        if let Some(&first_id) = bytes.get(2) {
            let ok = if self.expected_count > 0 {
                first_id == self.expected_ids[0]
            } else {
                data_size(first_id).is_some()
            };
            if !ok {
                return Check::Bad { candidate: false };
            }
        }
        let total = body + 3;
        if bytes.len() < total {
            return Check::NeedMore;
        }
        let frame = &bytes[..total];
        if frame.iter().fold(0u8, |acc, b| acc.wrapping_add(*b)) != 0 {
            return Check::Bad { candidate: true };
        }
        let mut values = PacketValues::default();
        let mut offset = 2;
        let mut index = 0;
        while offset < total - 1 {
            let id = frame[offset];
            if self.expected_count > 0
                && (index >= self.expected_count || self.expected_ids[index] != id)
            {
                return Check::Bad { candidate: true };
            }
            let Some(size) = data_size(id) else {
                return Check::Bad { candidate: true };
            };
            let Some(data) = frame.get(offset + 1..offset + 1 + size) else {
                return Check::Bad { candidate: true };
            };
            if offset + 1 + size > total - 1 || !values.decode_packet(id, data) {
                return Check::Bad { candidate: true };
            }
            offset += 1 + size;
            index += 1;
        }
        if self.expected_count > 0 && index != self.expected_count {
            return Check::Bad { candidate: true };
        }
        Check::Frame(start + total, values)
    }
}

impl Default for StreamDecoder {
    fn default() -> Self {
        Self::new()
    }
}

// Frame is large, but it lives on the stack of one call and is moved out at once.
#[allow(clippy::large_enum_variant)]
enum Check {
    Frame(usize, PacketValues),
    NeedMore,
    Bad { candidate: bool },
}

/// The packets the serial driver streams: everything a `Create2Sensors` sample carries.
/// 7 bumps, 9–12 cliffs, 21 charging, 22–26 battery, 35 mode, 39–42 requested, 43–44
/// encoders, 45 light bumper, 54–55 wheel currents, 58 stasis: a 56-byte body (59-byte
/// frame), well under the 172 bytes that fit in 15 ms at 115200 baud.
pub const DRIVER_STREAM_IDS: &[u8] = &[
    7, 9, 10, 11, 12, 21, 22, 23, 24, 25, 26, 35, 39, 40, 41, 42, 43, 44, 45, 54, 55, 58,
];

/// Fills the fields of a sensors sample from decoded packet values (the header, counters
/// and link state are the driver's).
pub fn fill_sensors(values: &PacketValues, sample: &mut reckon_ipc_types::Create2Sensors) {
    let get = |id| values.get(id);
    if let Some(v) = get(7) {
        sample.bumps_wheel_drops = v as u8;
    }
    let mut cliffs = 0u8;
    for (bit, id) in [9u8, 10, 11, 12].iter().enumerate() {
        if get(*id).unwrap_or(0) != 0 {
            cliffs |= 1 << bit;
        }
    }
    sample.cliffs = cliffs;
    if let Some(v) = get(21) {
        sample.charging_state = v as u8;
    }
    if let Some(v) = get(22) {
        sample.battery_voltage_mv = v as u16;
    }
    if let Some(v) = get(23) {
        sample.battery_current_ma = v as i16;
    }
    if let Some(v) = get(24) {
        sample.battery_temperature_c = v as i8;
    }
    if let Some(v) = get(25) {
        sample.battery_charge_mah = v as u16;
    }
    if let Some(v) = get(26) {
        sample.battery_capacity_mah = v as u16;
    }
    if let Some(v) = get(35) {
        sample.oi_mode = v as u8;
    }
    if let Some(v) = get(39) {
        sample.requested_velocity_mm_s = v as i16;
    }
    if let Some(v) = get(40) {
        sample.requested_radius_mm = v as i16;
    }
    if let Some(v) = get(41) {
        sample.requested_right_mm_s = v as i16;
    }
    if let Some(v) = get(42) {
        sample.requested_left_mm_s = v as i16;
    }
    if let Some(v) = get(43) {
        sample.left_encoder_counts = v as u16;
    }
    if let Some(v) = get(44) {
        sample.right_encoder_counts = v as u16;
    }
    if let Some(v) = get(45) {
        sample.light_bumper = v as u8;
    }
    if let Some(v) = get(54) {
        sample.left_motor_current_ma = v as i16;
    }
    if let Some(v) = get(55) {
        sample.right_motor_current_ma = v as i16;
    }
    if let Some(v) = get(58) {
        sample.stasis = v as u8;
    }
}

#[cfg(test)]
mod tests;

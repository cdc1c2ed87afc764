//! The seed paper's Arduino line format: `heading,left,right` (compass heading in degrees,
//! cumulative wheel counts), as printed by `Serial.println`. Pure and panic-free on any input.

/// Longest line kept; longer input is discarded up to the next newline.
pub const MAX_LINE_BYTES: usize = 128;

/// One parsed line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AsciiSample {
    /// Milliseconds from the Arduino, when the line had a leading timestamp.
    pub millis: Option<f64>,
    /// Compass heading, clockwise from north [deg]; `None` for `nan`/`inf`/`ovf`.
    pub heading_deg: Option<f64>,
    /// Left counts, as printed.
    pub left_counts: i64,
    /// Right counts, as printed.
    pub right_counts: i64,
}

/// Why a line was skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// An empty line.
    Empty,
    /// The Create's own `bat:` telemetry.
    BatteryText,
    /// A header such as `heading,left,right`.
    Header,
    /// Not 3 or 4 numbers.
    Malformed,
    /// Longer than [`MAX_LINE_BYTES`].
    TooLong,
}

/// Splits bytes into lines (dropping the first, partial one) and parses them.
#[derive(Debug, Clone)]
pub struct LineReader {
    line: [u8; MAX_LINE_BYTES],
    len: usize,
    overflowed: bool,
    seen_first_newline: bool,
    /// Lines parsed.
    pub good_lines: u64,
    /// Lines skipped as malformed or too long.
    pub bad_lines: u64,
}

impl Default for LineReader {
    fn default() -> Self {
        Self::new()
    }
}

impl LineReader {
    /// A reader that discards everything up to the first newline (a partial line).
    pub fn new() -> Self {
        Self {
            line: [0; MAX_LINE_BYTES],
            len: 0,
            overflowed: false,
            seen_first_newline: false,
            good_lines: 0,
            bad_lines: 0,
        }
    }

    /// Forgets the partial line (after a reconnect); keeps the counters.
    pub fn restart(&mut self) {
        self.len = 0;
        self.overflowed = false;
        self.seen_first_newline = false;
    }

    /// Feeds bytes; calls `on_sample` for each good line.
    pub fn push(&mut self, bytes: &[u8], mut on_sample: impl FnMut(AsciiSample)) {
        for byte in bytes {
            if *byte == b'\n' {
                if self.seen_first_newline {
                    let result = if self.overflowed {
                        Err(SkipReason::TooLong)
                    } else {
                        parse_line(&String::from_utf8_lossy(&self.line[..self.len]))
                    };
                    match result {
                        Ok(sample) => {
                            self.good_lines += 1;
                            on_sample(sample);
                        }
                        Err(SkipReason::Malformed | SkipReason::TooLong) => self.bad_lines += 1,
                        Err(_) => {}
                    }
                }
                self.seen_first_newline = true;
                self.len = 0;
                self.overflowed = false;
            } else if self.len < MAX_LINE_BYTES {
                self.line[self.len] = *byte;
                self.len += 1;
            } else {
                self.overflowed = true;
            }
        }
    }
}

fn number(token: &str) -> Option<Option<f64>> {
    let lower = token.to_ascii_lowercase();
    if matches!(lower.as_str(), "nan" | "inf" | "-inf" | "ovf") {
        return Some(None);
    }
    token
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .map(Some)
}

/// Parses one line (without its newline).
pub fn parse_line(line: &str) -> Result<AsciiSample, SkipReason> {
    let line = line.trim_end_matches('\r').trim();
    if line.is_empty() {
        return Err(SkipReason::Empty);
    }
    if line.starts_with("bat:") {
        return Err(SkipReason::BatteryText);
    }
    let mut values: [Option<f64>; 4] = [None; 4];
    let mut count = 0;
    let mut words = 0;
    for raw in line.split([',', ';', '\t', ' ']).filter(|t| !t.is_empty()) {
        // Accept labels: `H:123.4`, `L=1023`, `heading=…`.
        let token = raw.rsplit([':', '=']).next().unwrap_or(raw);
        if token.is_empty() {
            continue;
        }
        match number(token) {
            Some(value) => {
                if count == 4 {
                    return Err(SkipReason::Malformed);
                }
                values[count] = value;
                count += 1;
            }
            None => words += 1,
        }
    }
    if count == 0 && words > 0 {
        return Err(SkipReason::Header);
    }
    let as_count = |v: Option<f64>| {
        v.filter(|x| x.fract() == 0.0 && x.abs() < 1e15)
            .map(|x| x as i64)
    };
    let (millis, heading, left, right) = match count {
        3 => (None, values[0], values[1], values[2]),
        4 => (values[0], values[1], values[2], values[3]),
        _ => return Err(SkipReason::Malformed),
    };
    match (as_count(left), as_count(right)) {
        (Some(left_counts), Some(right_counts)) => Ok(AsciiSample {
            millis,
            heading_deg: heading,
            left_counts,
            right_counts,
        }),
        _ => Err(SkipReason::Malformed),
    }
}

/// The seed paper's cumulative counters turned into the Create 2's 16-bit encoder registers
/// (which wrap), so that the estimator reads both inputs alike: each line's change since the
/// line before (the counters wrap at `modulus`) is added to the registers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Odometer {
    modulus: u64,
    last: Option<(i64, i64)>,
    registers: (u16, u16),
}

impl Odometer {
    /// Counters that wrap at `modulus` (0: they do not).
    pub fn new(modulus: u64) -> Self {
        Self {
            modulus,
            last: None,
            registers: (0, 0),
        }
    }

    /// The registers (left, right) after a line's counters; the first line only sets the base.
    pub fn on_counts(&mut self, left_counts: i64, right_counts: i64) -> (u16, u16) {
        if let Some((left_before, right_before)) = self.last {
            let left = wrapped_delta(left_counts, left_before, self.modulus);
            let right = wrapped_delta(right_counts, right_before, self.modulus);
            self.registers.0 = self.registers.0.wrapping_add(left as u16);
            self.registers.1 = self.registers.1.wrapping_add(right as u16);
        }
        self.last = Some((left_counts, right_counts));
        self.registers
    }
}

/// A compass sample from a line's heading (clockwise from north, degrees): yaw
/// counter-clockwise from east, with a 5° standard deviation, uncalibrated.
pub fn compass_from_heading(heading_deg: f64) -> reckon_ipc_types::Compass {
    let yaw = std::f64::consts::FRAC_PI_2 - heading_deg.to_radians();
    reckon_ipc_types::Compass {
        yaw_rad: yaw.sin().atan2(yaw.cos()),
        heading_deg: heading_deg.rem_euclid(360.0) as f32,
        yaw_variance_rad2: (5.0f32).to_radians().powi(2),
        field_norm_ratio: 1.0,
        valid: 1,
        flags: reckon_ipc_types::compass_flags::UNCALIBRATED,
        ..reckon_ipc_types::Compass::default()
    }
}

/// Difference of two readings of a counter that wraps at `modulus` (2^16, 2^32, or 0 = none).
pub fn wrapped_delta(current: i64, previous: i64, modulus: u64) -> i64 {
    if modulus == 0 {
        return current - previous;
    }
    let m = modulus as i128;
    let d = (i128::from(current) - i128::from(previous)).rem_euclid(m);
    (if d >= m / 2 { d - m } else { d }) as i64
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_odometer_turns_wrapping_counters_into_wrapping_registers() {
        let mut odometer = Odometer::new(1 << 16);
        assert_eq!(
            odometer.on_counts(65_530, 100),
            (0, 0),
            "the first line is the base"
        );
        // The left counter wraps forward by 10, the right one goes back by 3.
        assert_eq!(odometer.on_counts(4, 97), (10, 65_533));
        assert_eq!(odometer.on_counts(14, 97), (20, 65_533));
        let mut unwrapped = Odometer::new(0);
        unwrapped.on_counts(1_000_000, 0);
        assert_eq!(
            unwrapped.on_counts(1_070_000, -5),
            (70_000u32 as u16, 65_531)
        );
    }

    #[test]
    fn parses_the_paper_format_and_variants() {
        assert_eq!(
            parse_line("123.45,1023,1011\r"),
            Ok(AsciiSample {
                millis: None,
                heading_deg: Some(123.45),
                left_counts: 1023,
                right_counts: 1011
            })
        );
        assert_eq!(parse_line("H:10.5 L=-3 R:4").unwrap().left_counts, -3);
        assert_eq!(
            parse_line("5000,nan,1,2").unwrap(),
            AsciiSample {
                millis: Some(5000.0),
                heading_deg: None,
                left_counts: 1,
                right_counts: 2
            }
        );
        assert_eq!(parse_line("heading,left,right"), Err(SkipReason::Header));
        assert_eq!(
            parse_line("bat:   min 0  sec 10  mV 17061"),
            Err(SkipReason::BatteryText)
        );
        assert_eq!(parse_line("1,2"), Err(SkipReason::Malformed));
        assert_eq!(parse_line("1.5,2.5,3"), Err(SkipReason::Malformed));
    }

    #[test]
    fn drops_the_first_partial_line_and_long_lines() {
        let mut reader = LineReader::new();
        let mut seen = Vec::new();
        let mut long = vec![b'1'; 300];
        long.push(b'\n');
        reader.push(b"5,1,2\n10.0,3,4\n", |s| seen.push(s));
        reader.push(&long, |s| seen.push(s));
        reader.push(b"11.0,5,6\n", |s| seen.push(s));
        assert_eq!(seen.len(), 2);
        assert_eq!(seen[0].left_counts, 3);
        assert_eq!(reader.bad_lines, 1);
    }

    #[test]
    fn wraps_16_bit_avr_counters() {
        assert_eq!(wrapped_delta(-32768, 32767, 1 << 16), 1);
        assert_eq!(wrapped_delta(32767, -32768, 1 << 16), -1);
        assert_eq!(wrapped_delta(5, 3, 0), 2);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(3000))]
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1024)) {
            let mut reader = LineReader::new();
            reader.push(&bytes, |_| {});
            let _ = parse_line(&String::from_utf8_lossy(&bytes));
        }
    }
}

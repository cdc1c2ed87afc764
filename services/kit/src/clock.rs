//! The monotonic clock that stamps every sample.

use nix::time::{ClockId, clock_gettime};

/// `CLOCK_MONOTONIC` in nanoseconds. Never wall-clock time: companion computers often
/// have no real-time clock, and monotonic time never jumps.
pub fn monotonic_ns() -> u64 {
    match clock_gettime(ClockId::CLOCK_MONOTONIC) {
        Ok(spec) => spec.tv_sec() as u64 * 1_000_000_000 + spec.tv_nsec() as u64,
        // CLOCK_MONOTONIC cannot fail on Linux; 0 is an obviously wrong stamp if it did.
        Err(_) => 0,
    }
}

/// Wall-clock time in nanoseconds since the Unix epoch (for the logger's offset record only).
pub fn realtime_ns() -> u64 {
    match clock_gettime(ClockId::CLOCK_REALTIME) {
        Ok(spec) => spec.tv_sec() as u64 * 1_000_000_000 + spec.tv_nsec() as u64,
        Err(_) => 0,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_clock_does_not_go_back() {
        let first = super::monotonic_ns();
        let second = super::monotonic_ns();
        assert!(first > 0 && second >= first);
    }
}

//! Time units: every timestamp and deadline is CLOCK_MONOTONIC nanoseconds in a `u64`;
//! configuration and flags speak milliseconds. One conversion, saturating, so that a huge
//! number from a file or a flag can never wrap around into a deadline in the past.

/// Nanoseconds per millisecond.
pub const NS_PER_MS: u64 = 1_000_000;

/// `ms` milliseconds in nanoseconds, saturating at `u64::MAX`.
pub const fn ms_to_ns(ms: u64) -> u64 {
    ms.saturating_mul(NS_PER_MS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn milliseconds_convert_and_saturate() {
        assert_eq!(ms_to_ns(15), 15_000_000);
        assert_eq!(ms_to_ns(u64::MAX / 1000), u64::MAX);
    }
}

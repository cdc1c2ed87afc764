//! Samples missing by sequence number: the one rule every reader applies (the logger, `reckon
//! log check`, `hz`, `top`, the remote tools, the calibration). Each publisher numbers its
//! samples 1, 2, 3, …; within one publisher's stream a step of more than one is a gap, while a
//! step back or a repeat is a restarted (or another) publisher, not a gap.

/// The sequence numbers missing between `previous` and `sequence` of one stream, as
/// `(first, last)`; `None` when `sequence` follows on, repeats or goes back.
pub fn missing_between(previous: u64, sequence: u64) -> Option<(u64, u64)> {
    (sequence > previous.saturating_add(1)).then(|| (previous + 1, sequence - 1))
}

/// The gaps of one stream, counted as its samples are seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequenceGaps {
    last: Option<u64>,
    missing: u64,
}

impl SequenceGaps {
    /// Counts `sequence`; returns how many samples were missing just before it.
    pub fn observe(&mut self, sequence: u64) -> u64 {
        let skipped = self
            .last
            .replace(sequence)
            .and_then(|previous| missing_between(previous, sequence))
            .map_or(0, |(first, last)| last - first + 1);
        self.missing = self.missing.saturating_add(skipped);
        skipped
    }

    /// Samples missing so far.
    pub fn missing(&self) -> u64 {
        self.missing
    }

    /// Forgets the last sequence (the next sample starts a stream again), keeping the count.
    pub fn forget_last(&mut self) {
        self.last = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_skip_is_a_gap_a_step_back_or_a_repeat_is_not() {
        assert_eq!(missing_between(4, 5), None);
        assert_eq!(missing_between(4, 8), Some((5, 7)));
        assert_eq!(missing_between(9, 2), None, "a restarted publisher");
        assert_eq!(missing_between(3, 3), None);
        assert_eq!(missing_between(u64::MAX, 0), None);
        let mut gaps = SequenceGaps::default();
        let skipped: Vec<u64> = [7, 8, 11, 2, 3, 3, 5]
            .iter()
            .map(|&s| gaps.observe(s))
            .collect();
        assert_eq!(skipped, [0, 0, 2, 0, 0, 0, 1]);
        assert_eq!(gaps.missing(), 3);
        gaps.forget_last();
        assert_eq!(
            gaps.observe(100),
            0,
            "a new stream has no gap before its first sample"
        );
    }
}

//! Each topic's rate limit on the way to the clients. A topic whose nominal rate is above its
//! limit is downsampled: a sample passes when the limit's period has passed since the last
//! one that did (by the samples' own publish times, so the spacing is even). Other topics pass
//! sample by sample within a token bucket that only caps bursts (a flooding publisher cannot
//! flood the clients).

use reckon_ipc_types::Topic;
use reckon_kit::rate::{RateLimit, downsampled};

/// The rate limit of one topic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gate {
    /// Every sample, within a token bucket (or without limit).
    Each(RateLimit),
    /// One sample per period.
    Downsampled {
        /// The period [ns].
        period_ns: u64,
        /// The next sample at or after this publish time passes.
        next_ns: u64,
    },
}

impl Gate {
    /// The gate of `topic` at `max_rate_hz` (0 = none).
    pub fn new(topic: &Topic, max_rate_hz: f64) -> Self {
        if downsampled(topic, max_rate_hz) {
            Gate::Downsampled {
                period_ns: (1e9 / max_rate_hz) as u64,
                next_ns: 0,
            }
        } else {
            Gate::Each(RateLimit::new(max_rate_hz))
        }
    }

    /// Whether the sample published at `published_ns` goes out.
    pub fn admit(&mut self, published_ns: u64) -> bool {
        match self {
            Gate::Each(limit) => limit.admit(published_ns),
            Gate::Downsampled { period_ns, next_ns } => {
                if published_ns < *next_ns {
                    return false;
                }
                // Keep the cadence; after a pause start again from this sample.
                *next_ns = if published_ns - *next_ns < *period_ns {
                    *next_ns + *period_ns
                } else {
                    published_ns + *period_ns
                };
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reckon_ipc_types::registry;

    #[test]
    fn a_fast_topic_is_downsampled_evenly() {
        let mut gate = Gate::new(registry::FUSED_POSE, 10.0);
        // 66.7 Hz for 3 s: 10 Hz out.
        let passed: Vec<u64> = (0..200u64)
            .map(|i| 1_000_000_000 + i * 15_000_000)
            .filter(|t| gate.admit(*t))
            .collect();
        assert!((29..=31).contains(&passed.len()), "{}", passed.len());
        assert!(
            passed
                .windows(2)
                .all(|w| (90_000_000..=120_000_000).contains(&(w[1] - w[0])))
        );
    }

    #[test]
    fn a_topic_within_its_limit_passes_whole() {
        let mut gate = Gate::new(registry::FUSED_POSE, 100.0);
        assert!((0..200u64).all(|i| gate.admit(i * 15_000_000)));
        let mut none = Gate::new(registry::FUSED_POSE, 0.0);
        assert!((0..1000u64).all(|i| none.admit(i)));
    }

    #[test]
    fn a_flood_is_capped() {
        let mut gate = Gate::new(registry::DAEMON_EVENTS, 100.0);
        let passed = (0..10_000u64).filter(|i| gate.admit(i * 10_000)).count();
        assert!(passed <= 111, "{passed}");
    }
}

//! A token bucket: the rate limit of the bridge's and the Foxglove server's topics and of the
//! commands they take from the network. A topic faster than its limit is *downsampled*: the
//! newest sample goes at the limit (a state, like a pose, only needs its latest); a topic at or
//! below its limit is forwarded sample by sample and the bucket only caps bursts.

use reckon_ipc_types::Topic;

/// A token bucket: at most `max_rate_hz` messages per second on average, with bursts of up
/// to one second's worth (a restart's flurry of events passes whole).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimit {
    rate_per_ns: f64,
    capacity: f64,
    tokens: f64,
    last_ns: Option<u64>,
}

impl RateLimit {
    /// A limit of `max_rate_hz` (0 or less: no limit).
    pub fn new(max_rate_hz: f64) -> Self {
        let rate = if max_rate_hz > 0.0 && max_rate_hz.is_finite() {
            max_rate_hz
        } else {
            0.0
        };
        let capacity = rate.max(1.0);
        Self {
            rate_per_ns: rate / 1e9,
            capacity,
            tokens: capacity,
            last_ns: None,
        }
    }

    /// Whether a message may go at `now_ns`; counts it if so.
    pub fn admit(&mut self, now_ns: u64) -> bool {
        if self.rate_per_ns == 0.0 {
            return true;
        }
        let elapsed_ns = now_ns.saturating_sub(self.last_ns.unwrap_or(now_ns));
        self.last_ns = Some(now_ns);
        self.tokens = (self.tokens + elapsed_ns as f64 * self.rate_per_ns).min(self.capacity);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Whether `topic` under `max_rate_hz` is downsampled on a timer (its nominal rate is above
/// the limit) rather than forwarded sample by sample.
pub fn downsampled(topic: &Topic, max_rate_hz: f64) -> bool {
    max_rate_hz > 0.0 && topic.rate_hz > max_rate_hz
}

#[cfg(test)]
mod tests {
    use super::*;
    use reckon_ipc_types::registry;

    #[test]
    fn fast_topics_are_downsampled_slow_ones_forwarded() {
        assert!(downsampled(registry::FUSED_POSE, 10.0));
        assert!(!downsampled(registry::FUSED_POSE, 0.0));
        assert!(!downsampled(registry::DAEMON_STATUS, 2.0));
        assert!(!downsampled(registry::DAEMON_EVENTS, 50.0));
    }

    #[test]
    fn admits_a_burst_then_the_rate() {
        let mut limit = RateLimit::new(10.0);
        // Every 1 ms for 2 s: a burst of 10 (one second's worth), then 10 per second.
        let admitted = (0..2000u64).filter(|i| limit.admit(i * 1_000_000)).count();
        assert!((29..=31).contains(&admitted), "{admitted}");
        let mut none = RateLimit::new(0.0);
        assert!((0..100).all(|i| none.admit(i)));
    }

    #[test]
    fn a_burst_of_events_passes_whole() {
        let mut limit = RateLimit::new(50.0);
        assert!((0..40u64).all(|i| limit.admit(1_000 + i * 100_000)));
        let mut slow = RateLimit::new(0.5);
        assert!(slow.admit(0));
        assert!(!slow.admit(1_000_000_000));
        assert!(slow.admit(2_100_000_000));
    }

    #[test]
    fn non_finite_or_negative_rates_mean_no_limit() {
        for rate in [f64::NAN, f64::INFINITY, -5.0] {
            let mut limit = RateLimit::new(rate);
            assert!((0..100).all(|i| limit.admit(i)));
        }
    }
}

//! `reckon pub` over one abstraction of where samples go: this computer's shared memory or a
//! robot over Zenoh. The sample's JSON, the rate, the count, the wait for a receiver and the
//! stop on Ctrl-C exist once, here.

use anyhow::{Context, bail};
use reckon_ipc_types::{Sample, Topic};
use std::time::{Duration, Instant};

/// Where `reckon pub` sends.
pub trait Sink<T> {
    /// True once someone receives (samples sent before would reach nobody).
    fn ready(&mut self) -> anyhow::Result<bool>;
    /// Sends sample number `sequence` (from 1).
    fn send(&mut self, sample: &T, sequence: u64) -> anyhow::Result<()>;
}

/// The sample `json` says, for `topic` (fields left out are zero, the header is the sender's).
pub fn parse_sample<T: Sample>(json: &str, topic: &Topic) -> anyhow::Result<T> {
    serde_json::from_str(json)
        .with_context(|| format!("the JSON does not fit {} ({})", topic.name, T::TYPE_NAME))
}

/// Sends `sample` at `rate_hz` until `count` (or Ctrl-C), each once the sink is ready, and
/// fails when it is not within `ready_within`; returns how many were sent.
pub fn publish<T>(
    sink: &mut dyn Sink<T>,
    sample: &T,
    rate_hz: f64,
    count: Option<u64>,
    ready_within: Option<Duration>,
) -> anyhow::Result<u64> {
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 10_000.0) {
        bail!("--rate must be in (0, 10000], got {rate_hz}");
    }
    let stop = reckon_kit::signals::StopFlag::install()?;
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let limit = count.unwrap_or(u64::MAX);
    let started = Instant::now();
    let mut sent = 0;
    let mut next = Instant::now();
    while sent < limit && !stop.is_set() {
        if sink.ready()? {
            sink.send(sample, sent + 1)?;
            sent += 1;
        } else if let Some(within) = ready_within
            && started.elapsed() > within
        {
            bail!("nobody received within {:.1} s", within.as_secs_f64());
        }
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    Ok(sent)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Counting {
        ready_after: u32,
        polls: u32,
        sent: Vec<u64>,
    }

    impl Sink<u8> for Counting {
        fn ready(&mut self) -> anyhow::Result<bool> {
            self.polls += 1;
            Ok(self.polls > self.ready_after)
        }
        fn send(&mut self, _: &u8, sequence: u64) -> anyhow::Result<()> {
            self.sent.push(sequence);
            Ok(())
        }
    }

    #[test]
    fn samples_go_out_once_ready_numbered_from_one_until_the_count() {
        let mut sink = Counting {
            ready_after: 3,
            polls: 0,
            sent: Vec::new(),
        };
        assert_eq!(publish(&mut sink, &0, 1000.0, Some(4), None).unwrap(), 4);
        assert_eq!(sink.sent, [1, 2, 3, 4]);
        assert_eq!(sink.polls, 7, "three periods waited for a receiver");
    }

    #[test]
    fn no_receiver_in_time_and_bad_rates_are_errors() {
        let mut never = Counting {
            ready_after: u32::MAX,
            polls: 0,
            sent: Vec::new(),
        };
        let error = publish(&mut never, &0, 1000.0, Some(1), Some(Duration::ZERO)).unwrap_err();
        assert!(error.to_string().contains("nobody received"), "{error}");
        for rate in [0.0, -1.0, f64::NAN, f64::INFINITY, 10_001.0] {
            assert!(
                publish(&mut never, &0, rate, Some(1), None).is_err(),
                "{rate}"
            );
        }
    }
}

//! `reckon echo` and `reckon hz` over one abstraction of where samples come from: this
//! computer's shared memory ([`Local`]) or robots over Zenoh (`remote::Remote`). Printing,
//! rate statistics, gap counting and the end at a closed pipe exist once, here.

use anyhow::anyhow;
use iceoryx2::prelude::*;
use reckon_ipc_types::sequence::SequenceGaps;
use reckon_ipc_types::{Sample, Topic};
use reckon_kit::topic::{SubscriberOptions, WATCH_PERIOD, Watcher};
use reckon_kit::{Ipc, IpcNode};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::time::{Duration, Instant};

/// One sample as a source delivers it.
#[derive(Debug)]
pub struct Arrival<'a, T> {
    /// The robot it came from, when it came over the network.
    pub robot: Option<&'a str>,
    /// Its publisher (each has its own sequence numbers); 0 when unknown.
    pub origin: u64,
    /// When it counts for the rate [ns, monotonic]: its publication here, its arrival when it
    /// came over the network (the other computer's clock is not this one's).
    pub stamp_ns: u64,
    /// The sample.
    pub sample: &'a T,
}

/// Where a watching tool's samples come from.
pub trait Source<T> {
    /// Hands every sample that is there, or that arrives before `deadline`, to `each`.
    /// `Ok(false)`: the tool was asked to stop (SIGINT, SIGTERM).
    fn wait(
        &mut self,
        deadline: Instant,
        each: &mut dyn FnMut(Arrival<'_, T>),
    ) -> anyhow::Result<bool>;

    /// Why nothing arrived for `waited`.
    fn silence(&self, waited: Duration) -> anyhow::Error;
}

/// A topic of this computer's stack, drained on the tool's timer (or woken per sample).
pub struct Local<'a, T: Sample> {
    topic: &'static Topic,
    watcher: &'a Watcher<T>,
    waitset: &'a WaitSet<Ipc>,
}

impl<T: Sample> Local<'_, T> {
    /// Opens `topic` (it must exist) and runs `body` with it as a source.
    pub fn with<R>(
        node: &IpcNode,
        topic: &'static Topic,
        options: SubscriberOptions,
        wake: bool,
        body: impl FnOnce(&mut dyn Source<T>) -> anyhow::Result<R>,
    ) -> anyhow::Result<R> {
        let watcher = Watcher::<T>::open_existing(node, topic, options, wake)?;
        let waitset = reckon_kit::node::waitset()?;
        // Woken per sample, or on the timer: the periods come from the publishers' stamps
        // either way.
        let _woken = match watcher.listener() {
            Some(listener) => Some(
                waitset
                    .attach_notification(listener)
                    .map_err(|e| anyhow!("attaching the listener: {e:?}"))?,
            ),
            None => None,
        };
        let _timer = match watcher.listener() {
            Some(_) => None,
            None => Some(
                waitset
                    .attach_interval(WATCH_PERIOD)
                    .map_err(|e| anyhow!("attaching a timer: {e:?}"))?,
            ),
        };
        let mut source = Local {
            topic,
            watcher: &watcher,
            waitset: &waitset,
        };
        body(&mut source)
    }

    fn drain(&self, each: &mut dyn FnMut(Arrival<'_, T>)) -> anyhow::Result<usize> {
        self.watcher.drain_with_origin(|sample, origin| {
            each(Arrival {
                robot: None,
                origin,
                stamp_ns: sample.header().published_ns,
                sample,
            })
        })
    }
}

impl<T: Sample> Source<T> for Local<'_, T> {
    fn wait(
        &mut self,
        deadline: Instant,
        each: &mut dyn FnMut(Arrival<'_, T>),
    ) -> anyhow::Result<bool> {
        // What is queued (e.g. the history) first, without waiting for a wake-up.
        if self.drain(each)? > 0 {
            return Ok(true);
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(true);
        }
        let result = self
            .waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, left);
        if !reckon_kit::node::keep_running(result)? {
            return Ok(false);
        }
        self.drain(each)?;
        Ok(true)
    }

    fn silence(&self, waited: Duration) -> anyhow::Error {
        if self.watcher.publisher_count() == 0 {
            anyhow!(
                "no publisher on {} (waited {:.1} s)",
                self.topic.name,
                waited.as_secs_f64()
            )
        } else {
            anyhow!(
                "no sample on {} for {:.1} s",
                self.topic.name,
                waited.as_secs_f64()
            )
        }
    }
}

/// True when `error` is stdout closed by its reader (`| head`): a normal end for a printing
/// tool.
pub fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error
        .downcast_ref::<std::io::Error>()
        .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
}

/// Prints one sample: a JSON object per line (with its robot, when it has one), or the
/// readable form under a `--- [ROBOT] TOPIC #SEQUENCE` line.
pub fn print_sample<T: Sample>(
    out: &mut impl Write,
    topic: &Topic,
    arrival: &Arrival<'_, T>,
    json: bool,
) -> anyhow::Result<()> {
    let value = serde_json::to_value(arrival.sample)?;
    if json {
        match arrival.robot {
            Some(robot) => {
                let mut object = serde_json::Map::new();
                object.insert("robot".into(), robot.into());
                if let serde_json::Value::Object(fields) = value {
                    object.extend(fields);
                }
                writeln!(out, "{}", serde_json::Value::Object(object))?;
            }
            None => writeln!(out, "{value}")?,
        }
    } else {
        let sequence = arrival.sample.header().sequence;
        match arrival.robot {
            Some(robot) => writeln!(out, "--- {robot} {} #{sequence}", topic.name)?,
            None => writeln!(out, "--- {} #{sequence}", topic.name)?,
        }
        write_readable(out, &value, 0)?;
    }
    out.flush()?;
    Ok(())
}

/// A JSON value as indented `key: value` lines.
pub fn write_readable(
    out: &mut impl Write,
    value: &serde_json::Value,
    indent: usize,
) -> std::io::Result<()> {
    if let serde_json::Value::Object(map) = value {
        for (key, value) in map {
            match value {
                serde_json::Value::Object(_) => {
                    writeln!(out, "{:indent$}{key}:", "", indent = indent)?;
                    write_readable(out, value, indent + 2)?;
                }
                serde_json::Value::Array(items) if items.iter().any(|v| v.is_object()) => {
                    writeln!(out, "{:indent$}{key}:", "", indent = indent)?;
                    for (index, item) in items.iter().enumerate() {
                        writeln!(out, "{:indent$}- [{index}]", "", indent = indent + 2)?;
                        write_readable(out, item, indent + 4)?;
                    }
                }
                other => writeln!(out, "{:indent$}{key}: {other}", "", indent = indent)?,
            }
        }
    }
    Ok(())
}

/// `reckon echo`: prints samples until `count` (or forever); fails after `timeout` without one.
pub fn echo<T: Sample>(
    source: &mut dyn Source<T>,
    topic: &Topic,
    json: bool,
    count: Option<u64>,
    timeout: Duration,
) -> anyhow::Result<()> {
    let limit = count.unwrap_or(u64::MAX);
    let mut printed = 0u64;
    let mut out = std::io::stdout().lock();
    let mut last_sample = Instant::now();
    let mut failure: Option<anyhow::Error> = None;
    while printed < limit {
        let deadline = last_sample + timeout;
        let before = printed;
        let keep_going = source.wait(deadline, &mut |arrival| {
            if printed < limit && failure.is_none() {
                if let Err(error) = print_sample(&mut out, topic, &arrival, json) {
                    failure = Some(error);
                }
                printed += 1;
            }
        })?;
        if let Some(error) = failure {
            return if is_broken_pipe(&error) {
                Ok(())
            } else {
                Err(error)
            };
        }
        if !keep_going {
            break;
        }
        if printed > before {
            last_sample = Instant::now();
        } else if Instant::now() >= deadline {
            return Err(source.silence(timeout));
        }
    }
    Ok(())
}

/// The rate of one stream of arrivals (one robot's, or the local topic's).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Rate {
    /// Samples seen.
    pub samples: usize,
    /// Mean rate [Hz].
    pub rate_hz: f64,
    /// Shortest period [ms].
    pub min_period_ms: f64,
    /// Longest period [ms].
    pub max_period_ms: f64,
    /// Standard deviation of the period [ms].
    pub jitter_ms: f64,
    /// Samples missing by sequence, per publisher.
    pub gaps: u64,
}

/// Stamps and sequence gaps of one stream, per publisher.
#[derive(Debug, Default)]
pub struct RateMeter {
    stamps_ns: Vec<u64>,
    gaps: HashMap<u64, SequenceGaps>,
}

impl RateMeter {
    /// One sample of publisher `origin`, counted at `stamp_ns`.
    pub fn observe(&mut self, origin: u64, stamp_ns: u64, sequence: u64) {
        self.stamps_ns.push(stamp_ns);
        self.gaps.entry(origin).or_default().observe(sequence);
    }

    /// The rate, when at least two samples came.
    pub fn rate(&self) -> Option<Rate> {
        let mut stamps = self.stamps_ns.clone();
        stamps.sort_unstable();
        if stamps.len() < 2 {
            return None;
        }
        let periods_ms: Vec<f64> = stamps
            .windows(2)
            .map(|w| (w[1] - w[0]) as f64 / 1e6)
            .collect();
        let mean_ms = periods_ms.iter().sum::<f64>() / periods_ms.len() as f64;
        let jitter_ms = (periods_ms
            .iter()
            .map(|p| (p - mean_ms).powi(2))
            .sum::<f64>()
            / periods_ms.len() as f64)
            .sqrt();
        Some(Rate {
            samples: stamps.len(),
            rate_hz: if mean_ms > 0.0 { 1000.0 / mean_ms } else { 0.0 },
            min_period_ms: periods_ms.iter().copied().fold(f64::INFINITY, f64::min),
            max_period_ms: periods_ms.iter().copied().fold(0.0, f64::max),
            jitter_ms,
            gaps: self.gaps.values().map(SequenceGaps::missing).sum(),
        })
    }

    /// Samples seen.
    pub fn samples(&self) -> usize {
        self.stamps_ns.len()
    }
}

/// `reckon hz`: the rate of each stream over `window` (the local topic, or each robot's).
pub fn hz<T: Sample>(
    source: &mut dyn Source<T>,
    topic: &Topic,
    window: Duration,
    json: bool,
) -> anyhow::Result<()> {
    // Keyed by robot ("" for the local topic).
    let mut meters: BTreeMap<String, RateMeter> = BTreeMap::new();
    let mut remote = false;
    let end = Instant::now() + window;
    while Instant::now() < end {
        let keep_going = source.wait(end, &mut |arrival| {
            remote |= arrival.robot.is_some();
            let meter = match meters.get_mut(arrival.robot.unwrap_or("")) {
                Some(meter) => meter,
                None => meters
                    .entry(arrival.robot.unwrap_or("").to_string())
                    .or_default(),
            };
            meter.observe(
                arrival.origin,
                arrival.stamp_ns,
                arrival.sample.header().sequence,
            );
        })?;
        if !keep_going {
            break;
        }
    }
    if meters.is_empty() {
        return Err(source.silence(window));
    }
    let mut out = std::io::stdout().lock();
    let printed = (|| -> anyhow::Result<()> {
        for (robot, meter) in &meters {
            let Some(rate) = meter.rate() else {
                anyhow::bail!(
                    "{} samples on {}{} in {:.1} s: too few to measure a rate",
                    meter.samples(),
                    topic.name,
                    if remote {
                        format!(" from {robot}")
                    } else {
                        String::new()
                    },
                    window.as_secs_f64()
                );
            };
            writeln!(
                out,
                "{}",
                hz_line(topic, remote.then_some(robot), &rate, json)
            )?;
        }
        Ok(())
    })();
    match printed {
        Err(error) if is_broken_pipe(&error) => Ok(()),
        other => other,
    }
}

/// One line of `reckon hz` output.
fn hz_line(topic: &Topic, robot: Option<&str>, rate: &Rate, json: bool) -> String {
    if json {
        let mut value = serde_json::json!({"topic": topic.name});
        if let (Some(map), serde_json::Value::Object(fields)) = (
            value.as_object_mut(),
            serde_json::to_value(rate).unwrap_or_default(),
        ) {
            if let Some(robot) = robot {
                map.insert("robot".into(), robot.into());
            }
            map.extend(fields);
        }
        return value.to_string();
    }
    let periods = format!(
        "period min {:.2} ms max {:.2} ms, jitter (sd) {:.2} ms",
        rate.min_period_ms, rate.max_period_ms, rate.jitter_ms
    );
    match robot {
        Some(robot) => format!(
            "{robot} {}: {:.2} Hz at this station over {} samples, {periods}; {} not received by sequence (the bridge's rate limit skips some by design)",
            topic.name, rate.rate_hz, rate.samples, rate.gaps
        ),
        None => format!(
            "{}: {:.2} Hz over {} samples (nominal {}), {periods}, {} missing by sequence",
            topic.name,
            rate.rate_hz,
            rate.samples,
            if topic.rate_hz > 0.0 {
                format!("{:.1} Hz", topic.rate_hz)
            } else {
                "on demand".into()
            },
            rate.gaps
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rate_comes_from_sorted_stamps_with_gaps_per_publisher() {
        let mut meter = RateMeter::default();
        assert_eq!(meter.rate(), None);
        // Two publishers interleaved, 10 ms apart in all; publisher 2 skips sequence 3.
        for (i, (origin, sequence)) in [(1, 1), (2, 1), (1, 2), (2, 2), (1, 3), (2, 4)]
            .into_iter()
            .enumerate()
        {
            meter.observe(origin, 1_000_000_000 + i as u64 * 10_000_000, sequence);
        }
        let rate = meter.rate().unwrap();
        assert_eq!(rate.samples, 6);
        assert!((rate.rate_hz - 100.0).abs() < 1e-9, "{rate:?}");
        assert!((rate.min_period_ms - 10.0).abs() < 1e-9);
        assert!((rate.max_period_ms - 10.0).abs() < 1e-9);
        assert!(rate.jitter_ms.abs() < 1e-9);
        assert_eq!(rate.gaps, 1, "publisher 2's sequence 3");
    }

    #[test]
    fn stamps_out_of_order_do_not_underflow() {
        let mut meter = RateMeter::default();
        meter.observe(0, 30_000_000, 1);
        meter.observe(0, 10_000_000, 2);
        meter.observe(0, 20_000_000, 3);
        let rate = meter.rate().unwrap();
        assert!((rate.rate_hz - 100.0).abs() < 1e-9);
    }

    #[test]
    fn a_sample_prints_with_its_robot_when_it_has_one() {
        let topic = reckon_ipc_types::registry::SETPOINT;
        let sample = reckon_ipc_types::HeadingSetpoint::default();
        let arrival = |robot| Arrival {
            robot,
            origin: 0,
            stamp_ns: 0,
            sample: &sample,
        };
        let mut out = Vec::new();
        print_sample(&mut out, topic, &arrival(Some("sim1")), true).unwrap();
        let value: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(value["robot"], "sim1");
        assert_eq!(value["mode"], 0);
        out.clear();
        print_sample(&mut out, topic, &arrival(None), false).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert!(text.starts_with("--- control/setpoint #0\n"), "{text}");
        assert!(text.contains("mode: 0"), "{text}");
    }
}

//! `reckon list`, `reckon echo`, `reckon pub`.

use anyhow::{Context, anyhow, bail};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use reckon_ipc_types::registry::{self, TopicVisitor};
use reckon_ipc_types::sequence::SequenceGaps;
use reckon_ipc_types::{Sample, TOPICS, Topic};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::{Access, SubscriberOptions, Watcher, pubsub_service};
use reckon_kit::{IpcNode, Prefix, TopicPublisher};
use std::io::Write;
use std::time::{Duration, Instant};

/// Finds `name` in the registry, or says which topics exist.
pub fn find_topic(name: &str) -> anyhow::Result<&'static Topic> {
    registry::find(name).ok_or_else(|| {
        let known: Vec<&str> = TOPICS.iter().map(|t| t.name).collect();
        anyhow!("unknown topic {name:?}; known topics: {}", known.join(", "))
    })
}

fn tool_node(prefix: &Prefix, tool: &str) -> anyhow::Result<IpcNode> {
    IpcNode::attach(prefix, &format!("reckon-{tool}-{}", std::process::id()))
}

#[derive(Debug, clap::Args)]
pub struct ListArgs {
    /// One JSON object per topic instead of a table.
    #[arg(long)]
    json: bool,
    /// What robots on the network forward (their bridges' topics, rates and counters):
    /// every robot seen, or ROBOT.
    #[arg(long, value_name = "ROBOT", num_args = 0..=1, default_missing_value = "*")]
    remote: Option<String>,
    #[command(flatten)]
    zenoh: reckon_bridge::session::ZenohArgs,
}

struct Counts;
impl TopicVisitor for Counts {
    type Output = Box<dyn Fn(&IpcNode) -> Option<(usize, usize)>>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> Self::Output {
        Box::new(move |node| {
            let service = pubsub_service::<T>(node, topic, Access::OpenOnly).ok()?;
            let dynamic = service.dynamic_config();
            Some((
                dynamic.number_of_publishers(),
                dynamic.number_of_subscribers(),
            ))
        })
    }
}

struct TypeNameOf;
impl TopicVisitor for TypeNameOf {
    type Output = &'static str;
    fn visit<T: Sample>(self, _: &'static Topic) -> &'static str {
        T::TYPE_NAME
    }
}

pub fn list(prefix: &Prefix, args: &ListArgs) -> anyhow::Result<()> {
    if let Some(robot) = &args.remote {
        return crate::remote::list(robot, args.json, &args.zenoh);
    }
    let node = tool_node(prefix, "list")?;
    let mut out = std::io::stdout().lock();
    if !args.json {
        writeln!(
            out,
            "{:<26} {:<24} {:>8} {:>4} {:>4}  DESCRIPTION",
            "TOPIC", "TYPE", "RATE_HZ", "PUB", "SUB"
        )?;
    }
    for topic in TOPICS {
        let counts = registry::visit(topic, Counts)(&node);
        let type_name = registry::visit(topic, TypeNameOf);
        // The tool's own node does not count: list opens services, it creates no port.
        let (publishers, subscribers) = counts.unwrap_or((0, 0));
        if args.json {
            let row = serde_json::json!({
                "topic": topic.name,
                "type": type_name,
                "nominal_rate_hz": topic.rate_hz,
                "history_depth": topic.history_depth,
                "exists": counts.is_some(),
                "publishers": publishers,
                "subscribers": subscribers,
                "published_by": topic.publisher,
            });
            writeln!(out, "{row}")?;
        } else {
            let rate = if topic.rate_hz > 0.0 {
                format!("{:.1}", topic.rate_hz)
            } else {
                "event".into()
            };
            let (p, s) = match counts {
                Some((p, s)) => (p.to_string(), s.to_string()),
                None => ("-".into(), "-".into()),
            };
            writeln!(
                out,
                "{:<26} {:<24} {:>8} {:>4} {:>4}  {}",
                topic.name, type_name, rate, p, s, topic.description
            )?;
        }
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    /// Topic name, e.g. `create2/sensors` (see `reckon list`).
    topic: String,
    /// One JSON object per line instead of the readable form.
    #[arg(long)]
    json: bool,
    /// Stop after this many samples.
    #[arg(long, short = 'n')]
    count: Option<u64>,
    /// Fail when no sample arrives for this long [s].
    #[arg(long, default_value_t = 5.0, value_parser = f64_in(0.001, 86_400.0))]
    timeout_s: f64,
    /// Also print the samples the publisher still holds (its history).
    #[arg(long)]
    history: bool,
    /// Wake on every sample (a listener the publisher notifies) instead of draining every
    /// 20 ms: lower latency, at a cost to the control loop per watching tool.
    #[arg(long)]
    wake: bool,
    /// On robots over the network (through their bridges): every robot seen, or ROBOT.
    /// Put it after the topic, or write --remote=ROBOT.
    #[arg(long, value_name = "ROBOT", num_args = 0..=1, default_missing_value = "*")]
    remote: Option<String>,
    #[command(flatten)]
    zenoh: reckon_bridge::session::ZenohArgs,
}

struct Echo<'a> {
    node: &'a IpcNode,
    args: &'a EchoArgs,
}

impl TopicVisitor for Echo<'_> {
    type Output = anyhow::Result<()>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> anyhow::Result<()> {
        let options = SubscriberOptions {
            buffer_size: reckon_kit::topic::max_buffer_size(topic),
            history: if self.args.history {
                topic.history_depth
            } else {
                0
            },
        };
        let timeout = Duration::from_secs_f64(self.args.timeout_s.max(0.001));
        // Like `ros2 topic echo`, wait (up to the timeout) for the topic to appear: a tool
        // started together with the stack should not fail for being a few ms early.
        let appear_by = Instant::now() + timeout;
        let subscriber = loop {
            match Watcher::<T>::open_existing(self.node, topic, options, self.args.wake) {
                Ok(subscriber) => break subscriber,
                Err(error) if not_found(&error) && Instant::now() < appear_by => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(error) => return Err(open_failure(error, topic, self.node)),
            }
        };
        let waitset = reckon_kit::node::waitset()?;
        // Woken: the listener with the timeout as its deadline; polled: a timer, the timeout
        // counted here from the last sample.
        let woken = match subscriber.listener() {
            Some(listener) => Some(
                waitset
                    .attach_deadline(listener, timeout)
                    .map_err(|error| anyhow!("attaching the listener: {error:?}"))?,
            ),
            None => None,
        };
        let timer = match woken {
            Some(_) => None,
            None => Some(
                waitset
                    .attach_interval(reckon_kit::topic::WATCH_PERIOD)
                    .map_err(|error| anyhow!("attaching a timer: {error:?}"))?,
            ),
        };
        let mut last_sample = Instant::now();
        let mut printed = 0u64;
        let mut out = std::io::stdout().lock();
        let mut failure: Option<anyhow::Error> = None;
        let started = Instant::now();
        let print = |sample: &T, out: &mut std::io::StdoutLock<'_>| -> anyhow::Result<()> {
            if self.args.json {
                serde_json::to_writer(&mut *out, sample)?;
                writeln!(out)?;
            } else {
                writeln!(out, "--- {} #{}", topic.name, sample.header().sequence)?;
                write_readable(out, &serde_json::to_value(sample)?, 0)?;
            }
            out.flush()?;
            Ok(())
        };
        // Samples queued before the wait (history) are printed first.
        let limit = self.args.count.unwrap_or(u64::MAX);
        subscriber.drain(|sample| {
            if printed < limit && failure.is_none() {
                if let Err(error) = print(sample, &mut out) {
                    failure = Some(error);
                }
                printed += 1;
            }
        })?;
        while printed < limit && failure.is_none() {
            let result = waitset.wait_and_process_once(|id| {
                let silent = match (&woken, &timer) {
                    (Some(guard), _) => id.has_missed_deadline(guard),
                    (None, Some(guard)) => {
                        id.has_event_from(guard) && last_sample.elapsed() > timeout
                    }
                    (None, None) => false,
                };
                if silent {
                    failure = Some(if subscriber.publisher_count() == 0 {
                        anyhow!(
                            "no publisher on {} (waited {:.1} s)",
                            topic.name,
                            timeout.as_secs_f64()
                        )
                    } else {
                        anyhow!(
                            "no sample on {} for {:.1} s",
                            topic.name,
                            timeout.as_secs_f64()
                        )
                    });
                    return CallbackProgression::Stop;
                }
                match subscriber.drain(|sample| {
                    if printed < limit && failure.is_none() {
                        if let Err(error) = print(sample, &mut out) {
                            failure = Some(error);
                        }
                        printed += 1;
                    }
                }) {
                    Ok(0) => {}
                    Ok(_) => last_sample = Instant::now(),
                    Err(error) => failure = Some(error),
                }
                CallbackProgression::Continue
            });
            if !reckon_kit::node::keep_running(result)? {
                break;
            }
        }
        if let Some(error) = failure {
            // A closed stdout (`| head`) is a normal end for a printing tool.
            if error
                .downcast_ref::<std::io::Error>()
                .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
            {
                return Ok(());
            }
            return Err(error);
        }
        tracing::debug!("echo printed {printed} samples in {:?}", started.elapsed());
        Ok(())
    }
}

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

pub fn echo(prefix: &Prefix, args: &EchoArgs) -> anyhow::Result<()> {
    let topic = find_topic(&args.topic)?;
    if let Some(robot) = &args.remote {
        return registry::visit(
            topic,
            crate::remote::Echo {
                robot,
                json: args.json,
                count: args.count,
                timeout: Duration::from_secs_f64(args.timeout_s.max(0.001)),
                zenoh: &args.zenoh,
            },
        );
    }
    let node = tool_node(prefix, "echo")?;
    registry::visit(topic, Echo { node: &node, args })
}

#[derive(Debug, clap::Args)]
pub struct PubArgs {
    /// Topic name, e.g. `control/setpoint`.
    topic: String,
    /// The sample as JSON; fields left out are zero, the header is stamped by the tool.
    #[arg(default_value = "{}")]
    json: String,
    /// Samples per second.
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.001, 10_000.0))]
    rate: f64,
    /// Stop after this many samples (default: until Ctrl-C).
    #[arg(long, short = 'n')]
    count: Option<u64>,
    /// Wait until this many subscribers are connected before the first sample.
    #[arg(long, default_value_t = 0, value_parser = clap::builder::TypedValueParser::map(clap::value_parser!(u16).range(0..=64), usize::from))]
    wait_for_subscribers: usize,
    /// Send to ROBOT over the network, through its bridge (commands only: control/setpoint;
    /// the bridge bounds how long each stays valid).
    #[arg(long, value_name = "ROBOT")]
    remote: Option<String>,
    #[command(flatten)]
    zenoh: reckon_bridge::session::ZenohArgs,
}

struct Publish<'a> {
    node: &'a IpcNode,
    args: &'a PubArgs,
}

impl TopicVisitor for Publish<'_> {
    type Output = anyhow::Result<()>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> anyhow::Result<()> {
        let sample: T = serde_json::from_str(&self.args.json)
            .with_context(|| format!("the JSON does not fit {} ({})", topic.name, T::TYPE_NAME))?;
        if !(self.args.rate > 0.0 && self.args.rate <= 10_000.0) {
            bail!("--rate must be in (0, 10000], got {}", self.args.rate);
        }
        let mut publisher = TopicPublisher::<T>::new(self.node, topic)?;
        let pubsub = pubsub_service::<T>(self.node, topic, Access::OpenOnly)?;
        let waitset = reckon_kit::node::waitset()?;
        let period = Duration::from_secs_f64(1.0 / self.args.rate);
        let tick = waitset
            .attach_interval(period)
            .map_err(|error| anyhow!("{error:?}"))?;
        let limit = self.args.count.unwrap_or(u64::MAX);
        let mut sent = 0u64;
        let mut failure = None;
        while sent < limit {
            let result = waitset.wait_and_process_once(|id| {
                if id.has_event_from(&tick) {
                    if pubsub.dynamic_config().number_of_subscribers()
                        < self.args.wait_for_subscribers
                    {
                        return CallbackProgression::Continue;
                    }
                    match publisher.publish(sample, reckon_kit::monotonic_ns()) {
                        Ok(_) => sent += 1,
                        Err(error) => {
                            failure = Some(error);
                            return CallbackProgression::Stop;
                        }
                    }
                }
                CallbackProgression::Continue
            });
            if let Some(error) = failure.take() {
                return Err(error);
            }
            if !reckon_kit::node::keep_running(result)? {
                break;
            }
        }
        Ok(())
    }
}

pub fn publish(prefix: &Prefix, args: &PubArgs) -> anyhow::Result<()> {
    let topic = find_topic(&args.topic)?;
    if let Some(robot) = &args.remote {
        return registry::visit(
            topic,
            crate::remote::Publish {
                robot,
                json: &args.json,
                rate: args.rate,
                count: args.count,
                zenoh: &args.zenoh,
            },
        );
    }
    let node = tool_node(prefix, "pub")?;
    registry::visit(topic, Publish { node: &node, args })
}

#[derive(Debug, clap::Args)]
pub struct HzArgs {
    /// Topic name, e.g. `create2/sensors`.
    topic: String,
    /// Measure for this long [s].
    #[arg(long, default_value_t = 5.0, value_parser = f64_in(0.1, 3600.0))]
    window_s: f64,
    /// One JSON object instead of the text.
    #[arg(long)]
    json: bool,
    /// Wake on every sample instead of draining every 20 ms (the periods come from the
    /// publishers' stamps either way).
    #[arg(long)]
    wake: bool,
    /// On robots over the network (through their bridges): every robot seen, or ROBOT.
    /// Put it after the topic, or write --remote=ROBOT.
    #[arg(long, value_name = "ROBOT", num_args = 0..=1, default_missing_value = "*")]
    remote: Option<String>,
    #[command(flatten)]
    zenoh: reckon_bridge::session::ZenohArgs,
}

struct Hz<'a> {
    node: &'a IpcNode,
    args: &'a HzArgs,
}

impl TopicVisitor for Hz<'_> {
    type Output = anyhow::Result<()>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> anyhow::Result<()> {
        let window = Duration::from_secs_f64(self.args.window_s.clamp(0.1, 3600.0));
        let subscriber = Watcher::<T>::open_existing(
            self.node,
            topic,
            SubscriberOptions {
                buffer_size: reckon_kit::topic::max_buffer_size(topic),
                history: 0,
            },
            self.args.wake,
        )
        .map_err(|error| open_failure(error, topic, self.node))?;
        // Periods come from the publishers' stamps, so a reader drained on a timer measures
        // them as well as one woken per sample.
        let waitset = reckon_kit::node::waitset()?;
        let _woken = match subscriber.listener() {
            Some(listener) => Some(
                waitset
                    .attach_notification(listener)
                    .map_err(|e| anyhow!("{e:?}"))?,
            ),
            None => None,
        };
        let _timer = match subscriber.listener() {
            Some(_) => None,
            None => Some(
                waitset
                    .attach_interval(reckon_kit::topic::WATCH_PERIOD)
                    .map_err(|e| anyhow!("{e:?}"))?,
            ),
        };
        let mut stamps: Vec<u64> = Vec::new();
        // Gaps by sequence, per publisher (a restarted publisher is another stream).
        let mut streams: std::collections::HashMap<u64, SequenceGaps> = Default::default();
        let end = Instant::now() + window;
        while Instant::now() < end {
            let left = end.saturating_duration_since(Instant::now());
            let result =
                waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, left);
            if !reckon_kit::node::keep_running(result)? {
                break;
            }
            subscriber.drain_with_origin(|sample, origin| {
                let header = sample.header();
                stamps.push(header.published_ns);
                streams.entry(origin).or_default().observe(header.sequence);
            })?;
        }
        let gaps: u64 = streams.values().map(SequenceGaps::missing).sum();
        if stamps.len() < 2 {
            bail!(
                "{} samples on {} in {:.1} s: too few to measure a rate",
                stamps.len(),
                topic.name,
                window.as_secs_f64()
            );
        }
        let mut periods_ms: Vec<f64> = stamps
            .windows(2)
            .map(|w| (w[1].saturating_sub(w[0])) as f64 / 1e6)
            .collect();
        let mean = periods_ms.iter().sum::<f64>() / periods_ms.len() as f64;
        let jitter = (periods_ms.iter().map(|p| (p - mean).powi(2)).sum::<f64>()
            / periods_ms.len() as f64)
            .sqrt();
        periods_ms.sort_by(|a, b| a.total_cmp(b));
        let rate = 1000.0 / mean;
        let (min, max) = (periods_ms[0], periods_ms[periods_ms.len() - 1]);
        if self.args.json {
            println!(
                "{}",
                serde_json::json!({"topic": topic.name, "samples": stamps.len(), "rate_hz": rate, "min_period_ms": min, "max_period_ms": max, "jitter_ms": jitter, "gaps": gaps})
            );
        } else {
            println!(
                "{}: {rate:.2} Hz over {} samples (nominal {}), period min {min:.2} ms max {max:.2} ms, jitter (sd) {jitter:.2} ms, {} missing by sequence",
                topic.name,
                stamps.len(),
                if topic.rate_hz > 0.0 {
                    format!("{:.1} Hz", topic.rate_hz)
                } else {
                    "on demand".into()
                },
                gaps
            );
        }
        Ok(())
    }
}

pub fn hz(prefix: &Prefix, args: &HzArgs) -> anyhow::Result<()> {
    let topic = find_topic(&args.topic)?;
    if let Some(robot) = &args.remote {
        return registry::visit(
            topic,
            crate::remote::Hz {
                robot,
                window: Duration::from_secs_f64(args.window_s.clamp(0.1, 3600.0)),
                json: args.json,
                zenoh: &args.zenoh,
            },
        );
    }
    let node = tool_node(prefix, "hz")?;
    registry::visit(topic, Hz { node: &node, args })
}

/// True when `error` is a topic that does not exist (yet).
fn not_found(error: &anyhow::Error) -> bool {
    reckon_kit::open_error::topic_open_error(error)
        .is_some_and(|e| e.failure == reckon_kit::open_error::OpenFailure::NotFound)
}

/// What a tool says when it cannot open `topic`: "no publisher" only when that is the cause.
fn open_failure(
    error: anyhow::Error,
    topic: &reckon_ipc_types::Topic,
    node: &reckon_kit::IpcNode,
) -> anyhow::Error {
    if not_found(&error) {
        anyhow!(
            "no publisher on {}: the topic does not exist under prefix {:?} (is the stack running?)",
            topic.name,
            node.prefix.as_str()
        )
    } else {
        error
    }
}

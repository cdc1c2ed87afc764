//! `reckon list`, `reckon echo`, `reckon hz`, `reckon pub`: here or (`--remote`) on robots over
//! the network; echo and hz run over [`crate::watch`].

use crate::remote::Remote;
use crate::send::{self, Sink};
use crate::watch::{self, Local};
use anyhow::anyhow;
use iceoryx2::service::port_factory::PortFactory;
use reckon_ipc_types::registry::{self, TopicVisitor};
use reckon_ipc_types::{Sample, TOPICS, Topic};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::{Access, SubscriberOptions, pubsub_service};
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
    prefix: &'a Prefix,
    args: &'a EchoArgs,
}

impl TopicVisitor for Echo<'_> {
    type Output = anyhow::Result<()>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> anyhow::Result<()> {
        let args = self.args;
        let timeout = Duration::from_secs_f64(args.timeout_s.max(0.001));
        if let Some(robot) = &args.remote {
            let mut remote = Remote::subscribe(robot, topic, &args.zenoh)?;
            return watch::echo::<T>(&mut remote, topic, args.json, args.count, timeout);
        }
        let node = tool_node(self.prefix, "echo")?;
        let options = SubscriberOptions {
            buffer_size: reckon_kit::topic::max_buffer_size(topic),
            history: if args.history { topic.history_depth } else { 0 },
        };
        // Like `ros2 topic echo`, wait (up to the timeout) for the topic to appear: a tool
        // started together with the stack should not fail for being a few ms early.
        let appear_by = Instant::now() + timeout;
        loop {
            let echoed = Local::<T>::with(&node, topic, options, args.wake, |source| {
                watch::echo(source, topic, args.json, args.count, timeout)
            });
            match echoed {
                Err(error) if not_found(&error) && Instant::now() < appear_by => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(error) => return Err(open_failure(error, topic, &node)),
                Ok(()) => return Ok(()),
            }
        }
    }
}

pub fn echo(prefix: &Prefix, args: &EchoArgs) -> anyhow::Result<()> {
    let topic = find_topic(&args.topic)?;
    registry::visit(topic, Echo { prefix, args })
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

/// A topic of this computer's stack, ready once enough subscribers are connected.
struct LocalSink<T: Sample> {
    publisher: TopicPublisher<T>,
    subscribers_wanted: usize,
    service: reckon_kit::topic::PubSubFactory<T>,
}

impl<T: Sample> Sink<T> for LocalSink<T> {
    fn ready(&mut self) -> anyhow::Result<bool> {
        Ok(self.service.dynamic_config().number_of_subscribers() >= self.subscribers_wanted)
    }

    fn send(&mut self, sample: &T, _sequence: u64) -> anyhow::Result<()> {
        // The publisher stamps the header (its own sequence, this computer's clock).
        self.publisher
            .publish(*sample, reckon_kit::monotonic_ns())
            .map(|_| ())
    }
}

impl TopicVisitor for Publish<'_> {
    type Output = anyhow::Result<()>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> anyhow::Result<()> {
        let sample: T = send::parse_sample(&self.args.json, topic)?;
        let mut sink = LocalSink {
            publisher: TopicPublisher::<T>::new(self.node, topic)?,
            subscribers_wanted: self.args.wait_for_subscribers,
            service: pubsub_service::<T>(self.node, topic, Access::OpenOnly)?,
        };
        send::publish(&mut sink, &sample, self.args.rate, self.args.count, None)?;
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
    prefix: &'a Prefix,
    args: &'a HzArgs,
}

impl TopicVisitor for Hz<'_> {
    type Output = anyhow::Result<()>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> anyhow::Result<()> {
        let args = self.args;
        let window = Duration::from_secs_f64(args.window_s.clamp(0.1, 3600.0));
        if let Some(robot) = &args.remote {
            let mut remote = Remote::subscribe(robot, topic, &args.zenoh)?;
            return watch::hz::<T>(&mut remote, topic, window, args.json);
        }
        let node = tool_node(self.prefix, "hz")?;
        let options = SubscriberOptions {
            buffer_size: reckon_kit::topic::max_buffer_size(topic),
            history: 0,
        };
        Local::<T>::with(&node, topic, options, args.wake, |source| {
            watch::hz(source, topic, window, args.json)
        })
        .map_err(|error| open_failure(error, topic, &node))
    }
}

pub fn hz(prefix: &Prefix, args: &HzArgs) -> anyhow::Result<()> {
    let topic = find_topic(&args.topic)?;
    registry::visit(topic, Hz { prefix, args })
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

//! The Zenoh bridge: the latency from a sample's publication on the robot to its arrival at a
//! ground station, and what bridging costs the robot (CPU, memory) against the same stack
//! without it. Robot and station are on one machine (loopback TCP), so both ends read the same
//! CLOCK_MONOTONIC and a sample's `published_ns` dates its arrival directly.

use crate::cost::{ProcessCost, StackExtras, whole_stack};
use crate::stats::{Summary, summarise};
use reckon_bridge::keys;
use reckon_bridge::session::SessionOptions;
use reckon_bridge::wire::Envelope;
use reckon_ipc_types::{DaemonStatus, Pose, Sample, registry};
use reckon_kit::monotonic_ns;
use std::path::Path;
use std::sync::{Arc, Mutex};
use zenoh::Wait;

/// What the station received.
#[derive(Debug, Default)]
struct Received {
    /// Publication → arrival of each fused pose [µs].
    pose_us: Vec<f64>,
    /// The same for the daemon's status (forwarded sample by sample).
    status_us: Vec<f64>,
    messages: u64,
    bytes: u64,
    first_ns: u64,
    last_ns: u64,
}

/// A ground station listening on loopback, subscribed to every robot's every topic.
struct Station {
    _session: zenoh::Session,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    received: Arc<Mutex<Received>>,
}

fn age_us<T: Sample>(
    envelope: &Envelope,
    payload: &[u8],
    attachment: Option<&[u8]>,
    now_ns: u64,
) -> Option<f64> {
    let sample = envelope.open::<T>(payload, attachment).ok()?;
    Some(now_ns.saturating_sub(sample.header().published_ns) as f64 / 1e3)
}

/// How the robot and the station talk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Link {
    /// Plain TCP (`insecure`, loopback).
    Plain,
    /// Mutual TLS with a fleet's certificates and its access rules (the default).
    Tls,
}

/// A throw-away fleet for the TLS runs: robot `bench1` and station `bench`.
struct BenchFleet(std::path::PathBuf);

impl BenchFleet {
    fn new() -> anyhow::Result<Self> {
        use reckon_bridge::fleet::{self, Role};
        let dir = std::env::temp_dir().join(format!("reckon-bench-fleet-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        fleet::init(&dir, "bench")?;
        fleet::issue(&dir, "bench1", Role::Robot, 1)?;
        fleet::issue(&dir, "bench", Role::Operator, 1)?;
        Ok(Self(dir))
    }
}

impl Drop for BenchFleet {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn station(port: u16, link: Link, fleet: &BenchFleet) -> anyhow::Result<Station> {
    use reckon_bridge::session::Security;
    let (protocol, security) = match link {
        Link::Plain => ("tcp", Security::Insecure),
        Link::Tls => (
            "tls",
            Security::Fleet(reckon_bridge::fleet::identity(
                &fleet.0,
                Some("bench"),
                &[reckon_bridge::fleet::Role::Operator],
            )?),
        ),
    };
    let session = reckon_bridge::session::open(&SessionOptions {
        connect: Vec::new(),
        listen: vec![format!("{protocol}/127.0.0.1:{port}")],
        multicast: false,
        zenoh_config: None,
        security,
    })?;
    let received: Arc<Mutex<Received>> = Arc::default();
    let sink = Arc::clone(&received);
    let envelope = Envelope::new();
    let subscriber = session
        .declare_subscriber(keys::topic_key("*", "**"))
        .callback(move |sample| {
            let now_ns = monotonic_ns();
            let payload = sample.payload().to_bytes();
            let attachment = sample.attachment().map(|a| a.to_bytes());
            let Ok(mut received) = sink.lock() else {
                return;
            };
            received.messages += 1;
            received.bytes += payload.len() as u64;
            if received.first_ns == 0 {
                received.first_ns = now_ns;
            }
            received.last_ns = now_ns;
            match keys::parse_topic_key(sample.key_expr().as_str()) {
                Some((_, topic)) if topic == registry::FUSED_POSE => {
                    if let Some(us) =
                        age_us::<Pose>(&envelope, &payload, attachment.as_deref(), now_ns)
                    {
                        received.pose_us.push(us);
                    }
                }
                Some((_, topic)) if topic == registry::DAEMON_STATUS => {
                    if let Some(us) =
                        age_us::<DaemonStatus>(&envelope, &payload, attachment.as_deref(), now_ns)
                    {
                        received.status_us.push(us);
                    }
                }
                _ => {}
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing: {e}"))?;
    Ok(Station {
        _session: session,
        _subscriber: subscriber,
        received,
    })
}

/// A free TCP port on loopback.
pub fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// One bridged run: the stack's costs and what the station got.
struct Run {
    costs: Vec<ProcessCost>,
    pose: Summary,
    status: Summary,
    messages_per_s: f64,
    bytes_per_s: f64,
}

/// The stack with its bridge (`config`: a configuration file, or the embedded one) sending to
/// a station on loopback, for `seconds`.
fn bridged(
    bin_dir: &Path,
    seconds: f64,
    config: Option<&Path>,
    link: Link,
    fleet: &BenchFleet,
) -> anyhow::Result<Run> {
    let port = free_port()?;
    let station = station(port, link, fleet)?;
    let mut args: Vec<String> = config.iter().map(|c| c.display().to_string()).collect();
    args.extend([
        "--enable".into(),
        "bridge".into(),
        "--robot-id".into(),
        "bench1".into(),
    ]);
    let protocol = if link == Link::Tls { "tls" } else { "tcp" };
    let mut env = vec![
        (
            "RECKON_ZENOH_CONNECT".into(),
            format!("{protocol}/127.0.0.1:{port}"),
        ),
        (
            "RECKON_ZENOH_LISTEN".into(),
            format!("{protocol}/127.0.0.1:0"),
        ),
        ("RECKON_ZENOH_NO_MULTICAST".into(), "true".into()),
    ];
    match link {
        Link::Plain => env.push(("RECKON_ZENOH_INSECURE".into(), "true".into())),
        Link::Tls => env.push(("RECKON_FLEET".into(), fleet.0.display().to_string())),
    }
    let (costs, _) = whole_stack(
        bin_dir,
        seconds,
        crate::pipeline::Watchers::NONE,
        &StackExtras {
            args,
            env,
            tools: Vec::new(),
        },
    )?;
    let mut received = station
        .received
        .lock()
        .map_err(|_| anyhow::anyhow!("station poisoned"))?;
    anyhow::ensure!(
        received.pose_us.len() > 20,
        "the station received only {} poses",
        received.pose_us.len()
    );
    let span_s = (received.last_ns - received.first_ns) as f64 / 1e9;
    // The first second is the bridge connecting: not counted.
    let skip = received.pose_us.len() / 20;
    let mut pose = received.pose_us.split_off(skip);
    let mut status = std::mem::take(&mut received.status_us);
    Ok(Run {
        costs,
        pose: summarise(&mut pose),
        status: summarise(&mut status),
        messages_per_s: received.messages as f64 / span_s,
        bytes_per_s: received.bytes as f64 / span_s,
    })
}

fn robot_cpu(costs: &[ProcessCost]) -> f64 {
    crate::cost::robot_cpu(costs, &["reckon-sim"])
}

fn bridge_cost(costs: &[ProcessCost]) -> (f64, u64) {
    crate::cost::process_cost(costs, "reckon-bridge")
}

/// The Markdown section.
pub fn report(bin_dir: &Path, seconds: f64) -> anyhow::Result<String> {
    eprintln!("  the stack without the bridge, {seconds:.0} s");
    let (plain, _) = whole_stack(
        bin_dir,
        seconds,
        crate::pipeline::Watchers::NONE,
        &StackExtras::default(),
    )?;
    let fleet = BenchFleet::new()?;
    eprintln!("  with the bridge (shipped rates), plain TCP, {seconds:.0} s");
    let shipped = bridged(bin_dir, seconds, None, Link::Plain, &fleet)?;
    eprintln!("  with the bridge (shipped rates), mutual TLS, {seconds:.0} s");
    let shipped_tls = bridged(bin_dir, seconds, None, Link::Tls, &fleet)?;
    eprintln!(
        "  with the bridge forwarding every pose, plain TCP and mutual TLS, {seconds:.0} s each"
    );
    let every_pose =
        std::env::temp_dir().join(format!("reckon-bench-bridge-{}.toml", std::process::id()));
    let text = include_str!("../../../config/sim.toml").replace(
        "{ topic = \"odometry/fused\", max_rate_hz = 10 }",
        "{ topic = \"odometry/fused\", max_rate_hz = 0 }",
    );
    std::fs::write(&every_pose, text)?;
    let every = bridged(bin_dir, seconds, Some(&every_pose), Link::Plain, &fleet);
    let every_tls = bridged(bin_dir, seconds, Some(&every_pose), Link::Tls, &fleet);
    let _ = std::fs::remove_file(&every_pose);
    let (every, every_tls) = (every?, every_tls?);
    let base = robot_cpu(&plain);
    let mut rows = vec![
        "| run | robot's processes CPU | of which the bridge | bridge RSS | at the station | pose: publish → station, median / p99 | daemon status: median / p99 |".to_string(),
        "|---|---|---|---|---|---|---|".to_string(),
        format!("| without the bridge | {base:.2} % | – | – | – | – | – |"),
    ];
    for (name, run) in [
        (
            "bridge, shipped rates (pose downsampled to 10 Hz), plain TCP",
            &shipped,
        ),
        (
            "bridge, shipped rates, **mutual TLS** and access rules",
            &shipped_tls,
        ),
        ("bridge, every pose (66.7 Hz), plain TCP", &every),
        (
            "bridge, every pose, **mutual TLS** and access rules",
            &every_tls,
        ),
    ] {
        let (cpu, rss) = bridge_cost(&run.costs);
        rows.push(format!(
            "| {name} | {:.2} % (+{:.2}) | {cpu:.2} % | {rss} KiB | {:.1} msg/s, {:.1} KiB/s | {:.0} / {:.0} µs | {:.0} / {:.0} µs |",
            robot_cpu(&run.costs),
            robot_cpu(&run.costs) - base,
            run.messages_per_s,
            run.bytes_per_s / 1024.0,
            run.pose.median,
            run.pose.p99,
            run.status.median,
            run.status.p99,
        ));
    }
    Ok(format!(
        "The whole simulator stack driving a square (as in the cost section) for {seconds:.0} s each: without \
the bridge, with it at the shipped rates (`config/sim.toml` `[bridge]`: the fused pose at 10 Hz, dead \
reckoning, sensors and compass at 2 Hz, the daemon's status and events as they come), and with every fused \
pose forwarded; each over plain TCP (`insecure`) and over mutual TLS with a fleet's certificates and the \
access rules generated from it (the default). The ground station is this process: a Zenoh peer listening \
on loopback, subscribed to `reckon/*/**`; the bridge connects to it. Latency: a sample's `published_ns` (when the robot's publisher \
sent it into shared memory) to its arrival in the station's callback, on the same CLOCK_MONOTONIC \
({} / {} / {} / {} poses). A downsampled pose waits for the bridge's 10 Hz timer, so its latency \
includes up to one pose period (15 ms) of age; forwarded sample by sample, it is the bridge's wake-up plus \
Zenoh. Robot CPU: every process under the daemon but the simulator, % of one core.\n\n{}\n",
        shipped.pose.count,
        shipped_tls.pose.count,
        every.pose.count,
        every_tls.pose.count,
        rows.join("\n")
    ))
}

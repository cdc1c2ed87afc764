//! `reckon replay`: a recording through the estimator in lock-step (`--through odometry
//! --check`), or republished on the topics at its recorded pace (`--publish`).

use anyhow::{Context, anyhow, bail};
use reckon_ipc_types::layout::from_bytes;
use reckon_ipc_types::registry::{self, Sample, Topic, TopicVisitor};
use reckon_kit::cli::f64_in;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, monotonic_ns};
use reckon_odometry::replay::{Recording, replay};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// MCAP files of one run, in order (e.g. /tmp/reckon-reckon_/mcap/*.mcap).
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Feed the recorded inputs through this service's core (only `odometry`).
    #[arg(long, value_parser = ["odometry"])]
    through: Option<String>,
    /// With --through: compare every output with the recorded one, bit for bit.
    #[arg(long)]
    check: bool,
    /// With --through odometry: the configuration file of the stack that recorded the run
    /// (its `[odometry]` table: calibration, wheel noise); without it, the defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Republish the recorded topics at their recorded pace (use a prefix of its own).
    #[arg(long, conflicts_with = "through")]
    publish: bool,
    /// With --publish: speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.001, 100.0))]
    rate: f64,
    /// With --publish: topics to republish (default: every sensor and estimate topic).
    #[arg(long)]
    topic: Vec<String>,
    /// With --publish: also republish the command topics (control/*, sim/faults), each
    /// deadline restamped to now + its recorded validity. Off by default: a replay must not
    /// drive a robot by surprise.
    #[arg(long)]
    include_commands: bool,
}

pub fn replay_command(prefix: &Prefix, args: &ReplayArgs) -> anyhow::Result<()> {
    match (&args.through, args.publish) {
        (Some(_), _) => through_odometry(args),
        (None, true) => publish(prefix, args),
        (None, false) => bail!("say what to do: --through odometry --check, or --publish"),
    }
}

/// Every registry message of the files, in file order: (topic, log time, payload bytes);
/// progress on stderr.
pub fn read_messages(files: &[PathBuf]) -> anyhow::Result<Vec<(&'static Topic, u64, Vec<u8>)>> {
    let mut messages = Vec::new();
    for (index, path) in files.iter().enumerate() {
        eprintln!(
            "reading {} ({} of {})",
            path.display(),
            index + 1,
            files.len()
        );
        reckon_logger::files::for_each_message(path, |message| {
            if (messages.len() + 1).is_multiple_of(200_000) {
                eprintln!("  {} messages", messages.len() + 1);
            }
            if let Some(topic) = message
                .channel
                .topic
                .strip_prefix('/')
                .and_then(registry::find)
            {
                let payload = message.data.get(4..).unwrap_or(&[]).to_vec();
                messages.push((topic, message.log_time, payload));
            }
        })
        .with_context(|| format!("{}: not a readable MCAP recording", path.display()))?;
    }
    Ok(messages)
}

pub fn decode<T: Sample>(payload: &[u8], topic: &Topic) -> anyhow::Result<T> {
    from_bytes::<T>(payload).ok_or_else(|| {
        anyhow!(
            "a {} message of {} bytes does not fit its type ({} bytes): recorded by another build?",
            topic.name,
            payload.len(),
            core::mem::size_of::<T>()
        )
    })
}

fn through_odometry(args: &ReplayArgs) -> anyhow::Result<()> {
    if !args.check {
        bail!("--through odometry needs --check (compare the outputs with the recording)");
    }
    let mut recording = Recording::default();
    for (topic, _, payload) in read_messages(&args.files)? {
        match topic.name {
            name if name == registry::CREATE2_SENSORS.name => {
                recording.sensors.push(decode(&payload, topic)?)
            }
            name if name == registry::COMPASS_HEADING.name => {
                recording.compass.push(decode(&payload, topic)?)
            }
            name if name == registry::FUSED_POSE.name => {
                recording.fused.push(decode(&payload, topic)?)
            }
            name if name == registry::DEAD_RECKONING.name => {
                recording.dead_reckoning.push(decode(&payload, topic)?)
            }
            _ => {}
        }
    }
    if recording.sensors.is_empty() {
        bail!("no create2/sensors messages in the recording: nothing to replay");
    }
    if recording.fused.is_empty() {
        bail!("no odometry/fused messages in the recording: nothing to compare with");
    }
    // Within each publisher the file order is the publish order; sort to be sure.
    recording.sensors.sort_by_key(|s| s.header.published_ns);
    recording.compass.sort_by_key(|s| s.header.published_ns);
    let config = reckon_config::odometry::load(args.config.as_deref())?;
    if args.config.is_none()
        && let Some(first) = recording.dead_reckoning.first()
        && (first.diameter_ratio != 1.0 || first.wheelbase_scale != 1.0)
    {
        eprintln!(
            "note: the recording's dead reckoning ran with a calibration (E_d {}, E_b {}); give --config FILE of the stack that recorded it",
            first.diameter_ratio, first.wheelbase_scale
        );
    }
    let outcome = replay(
        reckon_odometry::estimator::Estimator::configured(&config),
        &recording,
    );
    println!(
        "replayed {} sensor frames and {} compass samples through the odometry core; compared {} poses ({} frames without a recorded pose)",
        outcome.frames, outcome.compass, outcome.compared, outcome.unmatched
    );
    match outcome.difference {
        None => {
            println!("bit-identical: every replayed pose equals the recorded one");
            Ok(())
        }
        Some(d) => bail!(
            "first difference at {} #{} (frame {}, acquired {:.3} s): {} recorded {} replayed {}",
            d.topic,
            d.sequence,
            d.frame,
            d.acquired_ns as f64 * 1e-9,
            d.field,
            d.recorded,
            d.replayed
        ),
    }
}

/// The control plane stays live: only data topics are republished.
const NOT_REPUBLISHED: &[&str] = &["reckon/heartbeat", "daemon/status", "daemon/events"];

/// Topics that command the robot or the simulator: republished only with --include-commands.
fn is_command(topic: &Topic) -> bool {
    topic.name.starts_with("control/") || topic.name == registry::SIM_FAULTS.name
}

/// A recorded command's validity, carried over: its deadline moves with its acquisition time
/// by `shift_ns`; a command valid "forever" (deadline 0) gets one second.
fn restamp_deadline(deadline_ns: u64, recorded_acquired_ns: u64, shift_ns: u64) -> u64 {
    let acquired = recorded_acquired_ns.saturating_add(shift_ns);
    if deadline_ns == 0 {
        return acquired.saturating_add(1_000_000_000);
    }
    acquired.saturating_add(deadline_ns.saturating_sub(recorded_acquired_ns))
}

/// Restamps the deadline a command sample carries (`T` is any sample type).
fn restamp<T: Sample>(sample: &mut T, shift_ns: u64) {
    let acquired = sample.header().acquired_ns;
    let any = sample as &mut dyn std::any::Any;
    if let Some(command) = any.downcast_mut::<reckon_ipc_types::WheelSpeedCommand>() {
        command.valid_until_ns = restamp_deadline(command.valid_until_ns, acquired, shift_ns);
    } else if let Some(setpoint) = any.downcast_mut::<reckon_ipc_types::HeadingSetpoint>() {
        setpoint.deadline_ns = restamp_deadline(setpoint.deadline_ns, acquired, shift_ns);
    }
}

/// Publishes one recorded payload, restamped, on its topic.
type Republish = Box<dyn FnMut(&[u8], u64) -> anyhow::Result<()>>;

struct MakePublisher<'a>(&'a IpcNode);
impl TopicVisitor for MakePublisher<'_> {
    type Output = anyhow::Result<Republish>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> Self::Output {
        let mut publisher = TopicPublisher::<T>::new(self.0, topic)?;
        Ok(Box::new(move |payload, shift_ns| {
            let mut sample: T = decode(payload, topic)?;
            restamp(&mut sample, shift_ns);
            let acquired = sample.header().acquired_ns.saturating_add(shift_ns);
            publisher.publish(sample, acquired)?;
            Ok(())
        }))
    }
}

fn publish(prefix: &Prefix, args: &ReplayArgs) -> anyhow::Result<()> {
    if !(args.rate > 0.0 && args.rate <= 100.0) {
        bail!("--rate {}: must be within (0, 100]", args.rate);
    }
    for name in &args.topic {
        match registry::find(name) {
            None => bail!("unknown topic {name:?} (see `reckon list`)"),
            Some(topic) if is_command(topic) && !args.include_commands => {
                bail!("{name} commands the robot: add --include-commands to republish it")
            }
            Some(_) => {}
        }
    }
    let wanted = |topic: &Topic| {
        if is_command(topic) && !args.include_commands {
            return false;
        }
        if args.topic.is_empty() {
            !NOT_REPUBLISHED.contains(&topic.name)
        } else {
            args.topic.iter().any(|t| t == topic.name)
        }
    };
    let explicit_prefix = std::env::var_os("RECKON_PREFIX").is_some()
        || std::env::args().any(|a| a == "--prefix" || a.starts_with("--prefix="));
    let node = IpcNode::new(prefix, &format!("reckon-replay-{}", std::process::id()))?;
    let daemon_runs =
        reckon_kit::topic::TopicReader::<reckon_ipc_types::DaemonStatus>::open_existing(
            &node,
            registry::DAEMON_STATUS,
            reckon_kit::topic::SubscriberOptions::LATEST,
        )
        .is_ok_and(|status| status.publisher_count() > 0);
    if daemon_runs && !explicit_prefix {
        bail!(
            "a daemon runs under the default prefix {:?}: republishing there would mix a recording into a live stack; give --prefix (or RECKON_PREFIX) to mean it",
            prefix.as_str()
        );
    }
    let mut messages: Vec<_> = read_messages(&args.files)?
        .into_iter()
        .filter(|(topic, _, _)| wanted(topic))
        .collect();
    // The logger writes each topic's batch in turn, so a file is not in time order (and a
    // restarted logger's files overlap): republish in log-time order.
    messages.sort_by_key(|(_, log_ns, _)| *log_ns);
    let (Some(first), Some(last)) = (messages.first(), messages.last()) else {
        bail!("nothing to republish in the recording");
    };
    let (first_ns, last_ns) = (first.1, last.1);
    let mut publishers: std::collections::HashMap<&str, Republish> = Default::default();
    let stop = reckon_kit::signals::StopFlag::install()?;
    let start_ns = monotonic_ns();
    let shift_ns = start_ns.saturating_sub(first_ns);
    eprintln!(
        "republishing {} messages ({:.1} s recorded) at {}× under prefix {:?}; Ctrl-C stops",
        messages.len(),
        (last_ns - first_ns) as f64 * 1e-9,
        args.rate,
        prefix.as_str()
    );
    // Every topic of the recording exists from the start, so tools can attach at once.
    for (topic, _, _) in &messages {
        if !publishers.contains_key(topic.name) {
            publishers.insert(topic.name, registry::visit(topic, MakePublisher(&node))?);
        }
    }
    let mut next_report_ns = start_ns + 1_000_000_000;
    for (index, (topic, log_ns, payload)) in messages.iter().enumerate() {
        if stop.is_set() {
            bail!("interrupted after {index} messages");
        }
        let due_ns = start_ns + (log_ns.saturating_sub(first_ns) as f64 / args.rate) as u64;
        let now = monotonic_ns();
        if due_ns > now {
            std::thread::sleep(Duration::from_nanos(due_ns - now));
        }
        if let Some(republish) = publishers.get_mut(topic.name) {
            republish(payload, shift_ns)?;
        }
        if monotonic_ns() >= next_report_ns {
            eprintln!(
                "  {:.0} % ({} of {} messages)",
                100.0 * index as f64 / messages.len() as f64,
                index,
                messages.len()
            );
            next_report_ns += 1_000_000_000;
        }
    }
    println!("republished {} messages", messages.len());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_deadlines_move_with_the_replay_and_forever_becomes_one_second() {
        // Recorded at 100 s, valid until 100.5 s; replayed 1000 s later.
        let shift = 1_000_000_000_000;
        assert_eq!(
            restamp_deadline(100_500_000_000, 100_000_000_000, shift),
            1_100_500_000_000
        );
        assert_eq!(
            restamp_deadline(0, 100_000_000_000, shift),
            1_101_000_000_000
        );
        // Already expired when recorded: expired when replayed.
        assert_eq!(
            restamp_deadline(90_000_000_000, 100_000_000_000, shift),
            1_100_000_000_000
        );
        let mut command = reckon_ipc_types::WheelSpeedCommand {
            valid_until_ns: 0,
            ..Default::default()
        };
        command.header.acquired_ns = 5;
        restamp(&mut command, 10);
        assert_eq!(command.valid_until_ns, 1_000_000_015);
        assert!(is_command(registry::WHEEL_SPEEDS) && is_command(registry::SETPOINT));
        assert!(is_command(registry::SIM_FAULTS) && !is_command(registry::FUSED_POSE));
    }
}

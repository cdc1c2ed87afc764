//! `reckon-logger`: records every registered topic to MCAP. Salvages crashed files at start,
//! continues after what they hold (from the publishers' history), finishes its file on SIGTERM.

use anyhow::Context;
use clap::Parser;
use reckon_ipc_types::registry::TopicVisitor;
use reckon_ipc_types::{Sample, TOPICS, Topic, heartbeat_state};
use reckon_kit::topic::{SubscriberOptions, TopicReader};
use reckon_kit::{CommonArgs, HeartbeatPublisher, IpcNode};
use reckon_logger::files::{self, FileOptions};
use reckon_logger::recorder::Recorder;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// MCAP logger of every reckon topic (CDR + ros2msg, Foxglove-ready, crash-safe).
///
/// Example: reckon-logger --dir /var/log/reckon/mcap --max-file-mb 64
#[derive(Debug, Parser)]
#[command(name = "reckon-logger", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Directory of the MCAP files (default: `mcap` in the logs dir, `$LOGS_DIRECTORY` or the stack's private run dir).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Rotate files after this many MiB.
    #[arg(long, default_value_t = 64)]
    max_file_mb: u64,
    /// Rotate files after this many seconds.
    #[arg(long, default_value_t = 600)]
    max_file_s: u64,
    /// Robot configuration to embed in each file's metadata.
    #[arg(long)]
    robot_config: Option<PathBuf>,
}

/// How often the logger drains its queues.
const BATCH_PERIOD: std::time::Duration = std::time::Duration::from_millis(50);

/// A subscriber of any topic, as the logger sees it.
trait Recordable {
    fn drain_into(&self, recorder: &mut Recorder) -> anyhow::Result<usize>;
}

impl<T: Sample> Recordable for TopicReader<T> {
    fn drain_into(&self, recorder: &mut Recorder) -> anyhow::Result<usize> {
        let topic = self.topic();
        self.drain_with_origin(|sample, origin| {
            if let Some(bytes) = reckon_ipc_types::layout::as_bytes(sample) {
                recorder.record(
                    topic,
                    bytes,
                    sample.header(),
                    origin,
                    reckon_kit::monotonic_ns(),
                );
            }
        })
    }
}

struct Subscribe<'a>(&'a IpcNode);
impl TopicVisitor for Subscribe<'_> {
    type Output = anyhow::Result<Box<dyn Recordable>>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> Self::Output {
        let subscriber =
            TopicReader::<T>::new(self.0, topic, SubscriberOptions::everything(topic))?;
        Ok(Box::new(subscriber))
    }
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

fn run(args: &Args) -> anyhow::Result<()> {
    let prefix = args.common.prefix()?;
    let dir = args
        .dir
        .clone()
        .unwrap_or_else(|| reckon_kit::paths::logs_dir(&prefix).join("mcap"));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    for active in files::list_active(&dir) {
        match files::salvage(&active) {
            Ok(salvaged) => tracing::warn!(
                messages = salvaged.messages,
                "salvaged {} (left by a crash) into {}",
                active.display(),
                salvaged.path.display()
            ),
            Err(error) => tracing::error!(
                "could not salvage {}: {error:#}; it is kept",
                active.display()
            ),
        }
    }
    let existing = files::list_files(&dir);
    let previous = files::last_seen(&existing);
    if !previous.is_empty() {
        tracing::info!(
            streams = previous.len(),
            "continuing after the {} files already in {}",
            existing.len(),
            dir.display()
        );
    }
    let mut metadata = BTreeMap::new();
    let mono = reckon_kit::monotonic_ns();
    let wall = reckon_kit::clock::realtime_ns();
    metadata.insert("reckon_version".into(), env!("CARGO_PKG_VERSION").into());
    metadata.insert(
        "iceoryx2_version".into(),
        reckon_kit::build_info::ICEORYX2_VERSION.into(),
    );
    metadata.insert(
        "layout_fingerprint".into(),
        format!("{:016x}", reckon_ipc_types::layout_fingerprint()),
    );
    metadata.insert("prefix".into(), prefix.as_str().into());
    metadata.insert("monotonic_ns".into(), mono.to_string());
    metadata.insert("realtime_ns".into(), wall.to_string());
    metadata.insert(
        "realtime_minus_monotonic_ns".into(),
        (i128::from(wall) - i128::from(mono)).to_string(),
    );
    metadata.insert(
        "log_time_clock".into(),
        "CLOCK_MONOTONIC (add realtime_minus_monotonic_ns for wall time)".into(),
    );
    if let Some(path) = &args.robot_config {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        metadata.insert("robot_config".into(), text);
    }
    let options = FileOptions {
        dir: dir.clone(),
        max_file_bytes: args.max_file_mb.max(1) * 1024 * 1024,
        max_file_ns: args.max_file_s.max(1) * 1_000_000_000,
        chunk_bytes: 256 * 1024,
        metadata,
    };
    let mut recorder = Recorder::new(
        options,
        &previous,
        existing.len() as u32 + files::list_active(&dir).len() as u32,
    );

    let node = IpcNode::new(&prefix, "logger")?;
    let mut subscribers = Vec::new();
    for topic in TOPICS {
        subscribers.push(reckon_ipc_types::registry::visit(topic, Subscribe(&node))?);
    }
    let mut heartbeat = HeartbeatPublisher::new(&node, "logger")?;
    // The logger is not on the control path: it wakes every 50 ms and drains every queue in
    // one batch (each holds 5 s), instead of once per sample on ~10 topics. Its readers have
    // no listeners, so the publishers do not notify it per sample either.
    let waitset = node.waitset()?;
    let batch = waitset
        .attach_interval(BATCH_PERIOD)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    // History first: what publishers still hold from before this start.
    for subscriber in &subscribers {
        subscriber.drain_into(&mut recorder)?;
    }
    let health = |recorder: &Recorder| {
        if recorder.stats.write_errors > 0 {
            heartbeat_state::DEGRADED
        } else {
            heartbeat_state::RUNNING
        }
    };
    let ran = reckon_kit::event_loop::run(
        &waitset,
        &mut heartbeat,
        &mut recorder,
        health,
        |recorder, id| {
            if id.has_event_from(&batch) {
                for subscriber in &subscribers {
                    subscriber.drain_into(recorder)?;
                }
                recorder.tick(reckon_kit::monotonic_ns());
            }
            Ok(())
        },
    );
    if let Err(error) = ran {
        recorder.finish_file();
        return Err(error);
    }
    // Take what arrived during the stop, then finish the file.
    for subscriber in &subscribers {
        let _ = subscriber.drain_into(&mut recorder);
    }
    recorder.finish_file();
    let stats = recorder.stats;
    tracing::info!(
        written = stats.written,
        skipped = stats.skipped,
        lost = stats.lost,
        "logger stopped"
    );
    Ok(())
}

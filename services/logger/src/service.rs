//! The logger's I/O shell around the [`Recorder`]: the salvage and inventory of its directory
//! at start, the files' metadata, and the loop that drains every topic on a timer.

use crate::files::{self, LastSeen};
use crate::recorder::Recorder;
use anyhow::Context;
use reckon_ipc_types::registry::TopicVisitor;
use reckon_ipc_types::{Sample, TOPICS, Topic, heartbeat_state};
use reckon_kit::topic::{SubscriberOptions, TopicReader};
use reckon_kit::{HeartbeatPublisher, IpcNode, Prefix};
use std::collections::BTreeMap;
use std::path::Path;

/// How often the logger drains its queues.
const BATCH_PERIOD: std::time::Duration = std::time::Duration::from_millis(100);

/// A subscriber of any topic, as the logger sees it.
trait Recordable {
    fn drain_into(&self, recorder: &mut Recorder) -> anyhow::Result<usize>;
}

impl<T: Sample> Recordable for TopicReader<T> {
    fn drain_into(&self, recorder: &mut Recorder) -> anyhow::Result<usize> {
        let topic = self.topic();
        self.drain_with_origin(|sample, origin| {
            let bytes = reckon_ipc_types::layout::as_bytes(sample);
            recorder.record(
                topic,
                bytes,
                sample.header(),
                origin,
                reckon_kit::monotonic_ns(),
            );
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

/// Salvages the `.mcap.active` files a crash left in `dir`, then reads where each publisher
/// stream left off; returns that and the index of the next file.
pub fn prepare(dir: &Path) -> anyhow::Result<(LastSeen, u32)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for active in files::list_active(dir) {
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
    let existing = files::list_files(dir);
    let previous = files::last_seen(&existing);
    if !previous.is_empty() {
        tracing::info!(
            streams = previous.len(),
            "continuing after the {} files already in {}",
            existing.len(),
            dir.display()
        );
    }
    let next_index = existing.len() as u32 + files::list_active(dir).len() as u32;
    Ok((previous, next_index))
}

/// The metadata every file starts with: versions, the layout fingerprint, the prefix, both
/// clocks (to turn log times into wall time), and the robot's configuration when given.
pub fn file_metadata(
    prefix: &Prefix,
    robot_config: Option<&Path>,
) -> anyhow::Result<BTreeMap<String, String>> {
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
    if let Some(path) = robot_config {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        metadata.insert("robot_config".into(), text);
    }
    Ok(metadata)
}

/// Records every registry topic until SIGTERM/SIGINT, then finishes the file.
pub fn run(prefix: &Prefix, mut recorder: Recorder) -> anyhow::Result<()> {
    let node = IpcNode::new(prefix, "logger")?;
    let mut subscribers = Vec::new();
    for topic in TOPICS {
        subscribers.push(reckon_ipc_types::registry::visit(topic, Subscribe(&node))?);
    }
    let mut heartbeat = HeartbeatPublisher::new(&node, "logger")?;
    // The logger is not on the control path: it wakes every 100 ms (its heartbeat rides on
    // that) and drains every queue in one batch (the 66.7 Hz topics' hold 6 s), instead of once
    // per sample on ~10 topics. Its readers have
    // no listeners, so the publishers do not notify it per sample either.
    let mut waiter = reckon_kit::Waiter::new()?;
    let batch = waiter.attach_interval(BATCH_PERIOD)?;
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
        &mut waiter,
        &mut heartbeat,
        &mut recorder,
        health,
        |recorder, woken| {
            if woken.by(batch) {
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

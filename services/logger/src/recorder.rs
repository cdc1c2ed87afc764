//! The recorder: samples in, files out. Skips what an earlier run already wrote, reports
//! sequence gaps explicitly, adds the Foxglove views, flushes every second, rotates.

use crate::cdr::{self, CdrWriter};
use crate::files::{ActiveFile, DataLoss, FileOptions, LastSeen};
use crate::truth::ErrorTracker;
use reckon_ipc_types::{SampleHeader, Topic, registry};
use std::collections::HashMap;

/// Flush (and fsync) at most this far apart [ns].
pub const FLUSH_PERIOD_NS: u64 = 1_000_000_000;

/// Counters of the recorder.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// Samples written.
    pub written: u64,
    /// Samples skipped because an earlier run already had them (history after a restart).
    pub skipped: u64,
    /// Samples known lost (sequence gaps).
    pub lost: u64,
    /// Write failures (disk full, I/O errors).
    pub write_errors: u64,
    /// Files finished.
    pub files_finished: u64,
}

/// The recorder.
pub struct Recorder {
    options: FileOptions,
    file: Option<ActiveFile>,
    next_index: u32,
    last: HashMap<(&'static str, u64), (u64, u64)>,
    /// `last` as of the last successful flush: after a write error the recorder falls back to
    /// it, so what the failed file did not keep is reported as lost in the next file.
    durable: HashMap<(&'static str, u64), (u64, u64)>,
    /// What earlier runs already wrote: the last publish time per topic stream. Samples at or
    /// before it (the publishers' history after a restart) are skipped.
    already_written: HashMap<(&'static str, u64), u64>,
    last_flush_ns: u64,
    retry_after_ns: u64,
    buffer: Vec<u8>,
    cdr: CdrWriter,
    errors: ErrorTracker,
    /// Counters.
    pub stats: RecorderStats,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("stats", &self.stats)
            .finish()
    }
}

impl Recorder {
    /// A recorder that continues after what `previous` (from earlier files) already holds.
    pub fn new(options: FileOptions, previous: &LastSeen, first_index: u32) -> Self {
        let mut last = HashMap::new();
        let mut already_written = HashMap::new();
        for ((name, key), (sequence, published)) in previous {
            if let Some(topic) = registry::find(name) {
                last.insert((topic.name, *key), (*sequence, *published));
                already_written.insert((topic.name, *key), *published);
            }
        }
        Self {
            options,
            file: None,
            next_index: first_index,
            durable: last.clone(),
            last,
            already_written,
            last_flush_ns: 0,
            retry_after_ns: 0,
            buffer: Vec::with_capacity(2048),
            cdr: CdrWriter::default(),
            errors: ErrorTracker::default(),
            stats: RecorderStats::default(),
        }
    }

    fn ensure_file(&mut self, now_ns: u64) -> bool {
        if self.file.is_none() && now_ns >= self.retry_after_ns {
            match ActiveFile::create(&self.options, self.next_index, now_ns) {
                Ok(file) => {
                    tracing::info!(path = %file.active_path.display(), "recording");
                    self.next_index += 1;
                    self.file = Some(file);
                    self.last_flush_ns = now_ns;
                }
                Err(error) => {
                    tracing::error!(
                        "cannot open a log file in {}: {error:#}; retrying in 5 s (samples are being lost)",
                        self.options.dir.display()
                    );
                    self.retry_after_ns = now_ns + 5_000_000_000;
                }
            }
        }
        self.file.is_some()
    }

    fn fail(&mut self, error: anyhow::Error, now_ns: u64) {
        self.stats.write_errors += 1;
        self.last.clone_from(&self.durable);
        tracing::error!(
            "writing the log failed: {error:#} (disk full?); this file is closed as it is, a new one is tried in 5 s"
        );
        // Keep what is on disk: the file stays `.active` and is salvaged at the next start.
        self.file = None;
        self.retry_after_ns = now_ns + 5_000_000_000;
    }

    /// Records one sample of `topic` from the publisher `origin` (see
    /// `TopicSubscriber::drain_with_origin`): `payload` is its bytes.
    pub fn record(
        &mut self,
        topic: &'static Topic,
        payload: &[u8],
        header: &SampleHeader,
        origin: u64,
        now_ns: u64,
    ) {
        let key = origin;
        if self
            .already_written
            .get(&(topic.name, key))
            .is_some_and(|last| header.published_ns <= *last)
        {
            self.stats.skipped += 1;
            return;
        }
        let gap = self.last.get(&(topic.name, key)).and_then(|(previous, _)| {
            reckon_ipc_types::sequence::missing_between(*previous, header.sequence)
        });
        if !self.ensure_file(now_ns) {
            // Counted (and recorded) as a gap when a file can be written again.
            return;
        }
        self.last
            .insert((topic.name, key), (header.sequence, header.published_ns));
        let Some(file) = self.file.as_mut() else {
            return;
        };
        let mut result = file.write_sample(topic, payload, header, origin, &mut self.buffer);
        if let Some((first, last)) = gap {
            let loss = DataLoss::new(topic.name, origin, first, last);
            self.stats.lost += loss.count;
            let message = loss.message();
            tracing::error!("{message}");
            cdr::log(
                &mut self.cdr,
                header.published_ns,
                reckon_ipc_types::log_level::ERROR,
                &message,
                "reckon-logger",
            );
            result = result
                .and_then(|_| file.write_cdr(file.channels.log, header.published_ns, &self.cdr))
                .and_then(|_| file.write_loss(&loss, header.published_ns));
        }
        // Foxglove views.
        if matches!(topic.name, "odometry/fused" | "odometry/dead_reckoning")
            && let Some(pose) =
                reckon_ipc_types::layout::from_bytes::<reckon_ipc_types::Pose>(payload)
        {
            let fused = topic.name == "odometry/fused";
            let stamp = header.acquired_ns;
            cdr::pose_in_frame(&mut self.cdr, stamp, pose.x_m, pose.y_m, pose.yaw_rad);
            let channel = if fused {
                file.channels.fused_pose
            } else {
                file.channels.dead_reckoning_pose
            };
            result = result.and_then(|_| file.write_cdr(channel, header.published_ns, &self.cdr));
            let child = if fused {
                "base_link"
            } else {
                "base_link_dead_reckoning"
            };
            cdr::frame_transform(
                &mut self.cdr,
                stamp,
                child,
                pose.x_m,
                pose.y_m,
                pose.yaw_rad,
            );
            result = result.and_then(|_| {
                file.write_cdr(file.channels.transforms, header.published_ns, &self.cdr)
            });
        }
        // In simulation: the estimates against the truth.
        match topic.name {
            "sim/truth" => {
                if let Some(truth) =
                    reckon_ipc_types::layout::from_bytes::<reckon_ipc_types::SimTruth>(payload)
                {
                    self.errors.truth(header, &truth);
                }
            }
            "odometry/dead_reckoning" | "odometry/fused" => {
                if let Some(pose) =
                    reckon_ipc_types::layout::from_bytes::<reckon_ipc_types::Pose>(payload)
                {
                    if topic.name == "odometry/fused" {
                        self.errors.fused(&pose, header.published_ns);
                    } else {
                        self.errors.dead_reckoning(&pose);
                    }
                }
            }
            _ => {}
        }
        if matches!(topic.name, "sim/truth" | "odometry/fused") {
            let (cdr, channel) = (&mut self.cdr, file.channels.heading_error);
            self.errors.resolve(|stamp_ns, published_ns, errors| {
                cdr::heading_error(cdr, stamp_ns, errors);
                if result.is_ok() {
                    result = file.write_cdr(channel, published_ns, cdr);
                }
            });
        }
        if topic.name == "daemon/events"
            && let Some(event) =
                reckon_ipc_types::layout::from_bytes::<reckon_ipc_types::DaemonEvent>(payload)
        {
            cdr::daemon_event_log(&mut self.cdr, header.published_ns, &event);
            result = result
                .and_then(|_| file.write_cdr(file.channels.log, header.published_ns, &self.cdr));
        }
        match result {
            Ok(()) => self.stats.written += 1,
            Err(error) => self.fail(error, now_ns),
        }
        self.rotate_if_due(now_ns);
    }

    fn rotate_if_due(&mut self, now_ns: u64) {
        let due = self.file.as_ref().is_some_and(|f| {
            f.bytes_written >= self.options.max_file_bytes
                || now_ns.saturating_sub(f.opened_ns) >= self.options.max_file_ns
        });
        if due {
            self.finish_file();
        }
    }

    /// Flushes when a second has passed, and rotates by time. Call at least once a second.
    pub fn tick(&mut self, now_ns: u64) {
        if now_ns.saturating_sub(self.last_flush_ns) >= FLUSH_PERIOD_NS {
            self.last_flush_ns = now_ns;
            if let Some(file) = self.file.as_mut() {
                match file.flush() {
                    Ok(()) => {
                        for (key, value) in &self.last {
                            self.durable.insert(*key, *value);
                        }
                    }
                    Err(error) => self.fail(error, now_ns),
                }
            }
        }
        self.rotate_if_due(now_ns);
    }

    /// Finishes the open file (SIGTERM, rotation).
    pub fn finish_file(&mut self) {
        if let Some(file) = self.file.take() {
            let messages = file.messages;
            match file.finish() {
                Ok(path) => {
                    for (key, value) in &self.last {
                        self.durable.insert(*key, *value);
                    }
                    self.stats.files_finished += 1;
                    tracing::info!(path = %path.display(), messages, "log file finished");
                }
                Err(error) => {
                    self.stats.write_errors += 1;
                    tracing::error!(
                        "finishing the log file failed: {error:#}; it stays .active and will be salvaged"
                    );
                }
            }
        }
    }
}

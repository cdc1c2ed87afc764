//! The estimator's loop (I/O): wakes on `create2/sensors` (and fuses the `compass/heading`
//! samples queued since the last frame first), publishes
//! both poses stamped with the input's acquisition time, and stores its checkpoint (a mapped
//! file: a memory copy per step) so that a restart resumes it.

use crate::checkpoint_file::{self, CheckpointFile, Resumed};
use crate::ekf::EkfParams;
use crate::estimator::{CalibrationPrior, Checkpoint, Estimator};
use reckon_ipc_types::{Compass, Create2Sensors, Pose, heartbeat_state, registry};
use reckon_kit::topic::{SubscriberOptions, TopicReader};
use reckon_kit::{HeartbeatPublisher, IpcNode, Prefix, TopicPublisher, TopicSubscriber};
use std::path::Path;

/// Where the estimator starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// From the checkpoint, if it is usable.
    Resume,
    /// From the origin.
    Fresh,
    /// From the origin at the daemon's first start of the service, else from the checkpoint.
    FreshOnFirstStart,
}

/// The checkpoint to resume from and the file slot it came from (0 when none), logged.
pub fn restore(
    path: &std::path::Path,
    fresh: bool,
    params: EkfParams,
    prior: CalibrationPrior,
) -> (Checkpoint, usize) {
    let (checkpoint, slot, resumed) = checkpoint_file::load_or_origin(path, fresh, params, prior);
    let path = path.display();
    match resumed {
        Resumed::Checkpoint { recalibrated, .. } => {
            if recalibrated {
                let c = prior.calibration;
                tracing::info!(
                    diameter_ratio = c.diameter_ratio,
                    wheelbase_scale = c.wheelbase_scale,
                    "the configured calibration changed since the checkpoint: applying it"
                );
            }
            let dr = &checkpoint.estimator.dead_reckoning;
            tracing::info!(
                x_m = dr.x_m,
                y_m = dr.y_m,
                odometer_m = dr.odometer_m,
                "resuming from checkpoint {path}"
            );
        }
        Resumed::Fresh => tracing::info!("starting at the origin (--fresh)"),
        Resumed::NoFile => tracing::info!("no checkpoint at {path}: starting at the origin"),
        Resumed::Unusable(why) => {
            tracing::warn!("checkpoint {path} unusable ({why}): starting at the origin")
        }
    }
    (checkpoint, slot)
}

/// Runs the estimator configured by `config` until SIGTERM/SIGINT, checkpointing at `path`.
pub fn run(
    prefix: &Prefix,
    config: &reckon_config::odometry::OdometryConfig,
    path: &Path,
    start: Start,
) -> anyhow::Result<()> {
    let configured = Estimator::configured(config);
    let (params, prior) = (configured.ekf_params, configured.prior);
    tracing::info!(
        diameter_ratio = prior.calibration.diameter_ratio,
        wheelbase_scale = prior.calibration.wheelbase_scale,
        online = config.online_calibration,
        "odometry calibration"
    );
    let node = IpcNode::new(prefix, "odometry")?;
    let sensors = TopicSubscriber::<Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions {
            buffer_size: 64,
            history: 0,
        },
    )?;
    // Not woken by the compass (75 Hz): its samples wait in the queue and are fused, in
    // order, at the next sensor frame, before it. That is the order in which they would have
    // been fused on arrival too (nothing else happens in between), at half the wake-ups.
    let compass = TopicReader::<Compass>::new(
        &node,
        registry::COMPASS_HEADING,
        SubscriberOptions {
            buffer_size: 64,
            history: 0,
        },
    )?;
    let mut dead_reckoning = TopicPublisher::<Pose>::new(&node, registry::DEAD_RECKONING)?;
    let mut fused = TopicPublisher::<Pose>::new(&node, registry::FUSED_POSE)?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "odometry")?;

    // A standby waits here, its ports open, until the active estimator is gone: the
    // checkpoint is that one's until then. (A standby never starts at the origin.)
    reckon_kit::standby::hold(&mut heartbeat)?;
    // After the hold: the waiter's SIGTERM handler would keep a standby from being retired.
    let mut waiter = reckon_kit::Waiter::new()?;
    let sensor_frames = waiter.attach(sensors.listener())?;
    let first_start = !reckon_kit::standby::is_standby()
        && std::env::var("RECKON_RESTART").is_ok_and(|n| n == "0");
    let fresh = match start {
        Start::Resume => false,
        Start::Fresh => true,
        Start::FreshOnFirstStart => first_start,
    };
    let (checkpoint, slot) = restore(path, fresh, params, prior);
    let mut estimator = checkpoint.estimator;
    // Mapped: each step's checkpoint is a memory copy, not a system call.
    let mut file = CheckpointFile::open(path, slot)?;
    dead_reckoning.continue_sequence_at(checkpoint.next_dead_reckoning_sequence);
    fused.continue_sequence_at(checkpoint.next_fused_sequence);
    // The time of the last sensor frame used, for the heartbeat: no input for 500 ms is
    // DEGRADED.
    let mut last_input_ns = 0u64;
    let health = |last_input_ns: &u64| {
        if reckon_kit::monotonic_ns().saturating_sub(*last_input_ns) > 500_000_000 {
            heartbeat_state::DEGRADED
        } else {
            heartbeat_state::RUNNING
        }
    };
    reckon_kit::event_loop::run(
        &mut waiter,
        &mut heartbeat,
        &mut last_input_ns,
        health,
        |last_input_ns, woken| {
            if !woken.by(sensor_frames) {
                return Ok(());
            }
            compass.drain(|sample| {
                estimator.on_compass(sample);
            })?;
            let mut failure = None;
            sensors.drain(|sample| {
                let Some(estimates) = estimator.on_sensors(sample) else {
                    return;
                };
                *last_input_ns = sample.header.acquired_ns;
                let acquired = sample.header.acquired_ns;
                // The fused pose first: the controller waits on it.
                if let Err(error) = fused
                    .publish(estimates.fused, acquired)
                    .and_then(|_| dead_reckoning.publish(estimates.dead_reckoning, acquired))
                {
                    failure = Some(error);
                    return;
                }
                file.store(&Checkpoint {
                    estimator,
                    next_dead_reckoning_sequence: dead_reckoning.next_sequence(),
                    next_fused_sequence: fused.next_sequence(),
                });
            })?;
            failure.map_or(Ok(()), Err)
        },
    )?;
    if let Err(error) = file.sync() {
        tracing::warn!(
            "checkpoint {}: flushing at the stop: {error}",
            path.display()
        );
    }
    Ok(())
}

//! `reckon-odometry`: the estimator service. Wakes on `create2/sensors` and `compass/heading`,
//! publishes `odometry/dead_reckoning` and `odometry/fused` stamped with the input's
//! acquisition time, and checkpoints its state after every step so a restart resumes it.

use anyhow::Context;
use clap::Parser;
use reckon_ipc_types::{Compass, Create2Sensors, Pose, heartbeat_state, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{CommonArgs, HeartbeatPublisher, IpcNode, TopicPublisher, TopicSubscriber};
use reckon_odometry::checkpoint_file::{self, CheckpointFile, Resumed};
use reckon_odometry::ekf::EkfParams;
use reckon_odometry::estimator::{CalibrationPrior, Checkpoint, Estimator};
use std::path::PathBuf;

/// Odometry estimator: corrected dead reckoning, glitch rejection, EKF with the compass.
///
/// The calibration of the systematic errors (wheel-diameter ratio, effective wheelbase) comes
/// from `[odometry.calibration]` of the configuration file, written by
/// `reckon calibrate odometry`; dead reckoning applies it, the EKF starts from it and, unless
/// `[odometry] online_calibration = false`, refines it with the compass.
///
/// Example: reckon-odometry --config /etc/reckon/robot.toml --checkpoint /var/lib/reckon/odometry.checkpoint
#[derive(Debug, Parser)]
#[command(name = "reckon-odometry", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The configuration file whose `[odometry]` table to read (the daemon's `{config}`);
    /// without it, the nominal calibration with online estimation.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where the state is checkpointed after every step (default: the state dir, `$STATE_DIRECTORY` or the stack's private run dir).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Start from the origin, ignoring any checkpoint.
    #[arg(long)]
    fresh: bool,
    /// Start from the origin when the daemon starts this service for the first time
    /// (RECKON_RESTART=0), and resume from the checkpoint after a restart.
    #[arg(long)]
    fresh_on_first_start: bool,
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

/// The checkpoint to resume from and the file slot it came from (0 when none), logged.
fn restore(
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

fn run(args: &Args) -> anyhow::Result<()> {
    let prefix = args.common.prefix()?;
    let path = args
        .checkpoint
        .clone()
        .unwrap_or_else(|| reckon_kit::paths::state_dir(&prefix).join("odometry.checkpoint"));
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let config = reckon_config::odometry::load(args.config.as_deref())?;
    let configured = Estimator::configured(&config);
    let (params, prior) = (configured.ekf_params, configured.prior);
    tracing::info!(
        diameter_ratio = prior.calibration.diameter_ratio,
        wheelbase_scale = prior.calibration.wheelbase_scale,
        online = config.online_calibration,
        "odometry calibration"
    );
    let node = IpcNode::new(&prefix, "odometry")?;
    let sensors = TopicSubscriber::<Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions {
            buffer_size: 64,
            history: 0,
        },
    )?;
    let compass = TopicSubscriber::<Compass>::new(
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

    let waitset = node.waitset()?;
    let sensors_guard = waitset
        .attach_notification(sensors.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let compass_guard = waitset
        .attach_notification(compass.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    // A standby waits here, its ports open, until the active estimator is gone: the
    // checkpoint is that one's until then. (A standby never starts at the origin.)
    reckon_kit::standby::hold(&mut heartbeat)?;
    let first_start = !reckon_kit::standby::is_standby()
        && std::env::var("RECKON_RESTART").is_ok_and(|n| n == "0");
    let (checkpoint, slot) = restore(
        &path,
        args.fresh || (args.fresh_on_first_start && first_start),
        params,
        prior,
    );
    let mut estimator = checkpoint.estimator;
    // Mapped: each step's checkpoint is a memory copy, not a system call.
    let mut file = CheckpointFile::open(&path, slot)?;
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
        &waitset,
        &mut heartbeat,
        &mut last_input_ns,
        health,
        |last_input_ns, id| {
            if id.has_event_from(&compass_guard) {
                compass.drain(|sample| {
                    estimator.on_compass(sample);
                })?;
            }
            if !id.has_event_from(&sensors_guard) {
                return Ok(());
            }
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

//! The controller's loop (I/O): wakes on `odometry/fused` (with the stale-pose deadline) and
//! `control/setpoint`, publishes `control/wheel_speeds` with a valid-until time as the
//! [`Controller`] decides, and sends a stop last.

use crate::mission::{Controller, StopReason};
use crate::pid::PidGains;
use reckon_ipc_types::{HeadingSetpoint, Pose, WheelSpeedCommand, heartbeat_state, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{HeartbeatPublisher, IpcNode, Prefix, TopicPublisher, TopicSubscriber};
use std::time::Duration;

/// How long a wheel command stays valid after it was sent [ns].
const COMMAND_VALIDITY_NS: u64 = 150_000_000;

/// Runs with `gains` until SIGTERM/SIGINT; stops the robot when no pose came for
/// `stale_pose_ms`.
pub fn run(prefix: &Prefix, gains: PidGains, stale_pose_ms: u64) -> anyhow::Result<()> {
    let node = IpcNode::new(prefix, "heading-controller")?;
    let poses = TopicSubscriber::<Pose>::new(
        &node,
        registry::FUSED_POSE,
        SubscriberOptions {
            buffer_size: 16,
            history: 0,
        },
    )?;
    let setpoints = TopicSubscriber::<HeadingSetpoint>::new(
        &node,
        registry::SETPOINT,
        SubscriberOptions {
            buffer_size: 8,
            history: 1,
        },
    )?;
    let mut wheels = TopicPublisher::<WheelSpeedCommand>::new(&node, registry::WHEEL_SPEEDS)?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "heading-controller")?;
    let mut controller = Controller {
        gains,
        ..Controller::default()
    };
    tracing::info!(
        kp = gains.kp,
        ki = gains.ki,
        kd = gains.kd,
        "heading controller running"
    );

    // A standby waits here, its ports open, until it is promoted.
    reckon_kit::standby::hold(&mut heartbeat)?;
    // After the hold: the waiter's SIGTERM handler would keep a standby from being retired.
    // The pose's deadline counts from here, the promotion.
    let mut waiter = reckon_kit::Waiter::new()?;
    let pose_source =
        waiter.attach_deadline(poses.listener(), Duration::from_millis(stale_pose_ms))?;
    let setpoint_source = waiter.attach(setpoints.listener())?;
    let mut last_stop: Option<StopReason> = None;
    // No pose within --stale-pose-ms: stopped, and DEGRADED.
    let mut stale = false;

    let send = |wheels: &mut TopicPublisher<WheelSpeedCommand>, left: i16, right: i16| {
        let now = reckon_kit::monotonic_ns();
        let command = WheelSpeedCommand {
            left_mm_s: left,
            right_mm_s: right,
            valid_until_ns: now + COMMAND_VALIDITY_NS,
            ..WheelSpeedCommand::default()
        };
        wheels.publish(command, now).map(|_| ())
    };
    let health = |stale: &bool| {
        if *stale {
            heartbeat_state::DEGRADED
        } else {
            heartbeat_state::RUNNING
        }
    };

    reckon_kit::event_loop::run(
        &mut waiter,
        &mut heartbeat,
        &mut stale,
        health,
        |stale, woken| {
            if woken.by(setpoint_source) {
                setpoints.drain(|setpoint| {
                    if let Err(refusal) = controller.on_setpoint(setpoint) {
                        // Every 100th after the first: a flood must not flood the log.
                        if controller.refused_setpoints % 100 == 1 {
                            tracing::warn!(
                                "refused a setpoint ({refusal}); stopping ({} refused so far)",
                                controller.refused_setpoints
                            );
                        }
                    }
                })?;
            }
            if woken.by(pose_source) {
                *stale = false;
                let mut failure = None;
                poses.drain(|pose| {
                    let now = reckon_kit::monotonic_ns();
                    let (left, right) = match controller.on_pose(pose, now) {
                        Ok(speeds) => {
                            last_stop = None;
                            speeds
                        }
                        Err(reason) => {
                            if last_stop != Some(reason) {
                                tracing::info!("stopping: {reason:?}");
                                last_stop = Some(reason);
                            }
                            (0, 0)
                        }
                    };
                    if let Err(error) = send(&mut wheels, left, right) {
                        failure = Some(error);
                    }
                })?;
                failure.map_or(Ok(()), Err)?;
            }
            if woken.missed(pose_source) {
                let reason = controller.on_stale_pose();
                if !*stale {
                    tracing::warn!(
                        "no pose for {} ms: commanding a stop ({reason:?})",
                        stale_pose_ms
                    );
                    *stale = true;
                }
                send(&mut wheels, 0, 0)?;
            }
            Ok(())
        },
    )?;
    // SIGTERM: the last word is a stop.
    send(&mut wheels, 0, 0)?;
    tracing::info!("stopped the robot; exiting");
    Ok(())
}

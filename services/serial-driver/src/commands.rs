//! The command thread (I/O): waits on a [`Waiter`] for wheel commands, the daemon's safe-stop
//! latch and the dead-man deadline, writes Drive Direct as the [`Commander`] decides, and
//! beats the heartbeat on those wake-ups (on its own only when none came).

use crate::core::{Commander, LatchChange, Notice};
use crate::frames::LatchStamp;
use crate::oi;
use crate::port::Shared;
use reckon_config::serial::SerialConfig;
use reckon_ipc_types::{SafeStop, WheelSpeedCommand, heartbeat_state, link_state, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{HeartbeatPublisher, IpcNode, TopicSubscriber, Wait, Waiter};
use std::time::Duration;

/// Runs until SIGTERM/SIGINT; returns the heartbeat for the final STOPPING beat.
pub fn run(
    node: &IpcNode,
    config: &SerialConfig,
    shared: &Shared,
) -> anyhow::Result<HeartbeatPublisher> {
    let commands = TopicSubscriber::<WheelSpeedCommand>::new(
        node,
        registry::WHEEL_SPEEDS,
        SubscriberOptions::LATEST,
    )?;
    // The daemon's safe-stop latch (its latest state comes from the history on connect).
    let latch =
        TopicSubscriber::<SafeStop>::new(node, registry::SAFE_STOP, SubscriberOptions::LATEST)?;
    let mut heartbeat = HeartbeatPublisher::new(node, "serial-driver")?;
    let mut commander = Commander::new(reckon_ipc_types::time::ms_to_ns(config.dead_man_ms));

    // Every port of both threads is open; a standby waits here until promoted, then the
    // reader opens the serial port.
    shared.start.wait();
    reckon_kit::standby::hold(&mut heartbeat)?;
    shared.start.wait();
    // After the hold: the waiter's SIGTERM handler would keep a standby from being retired.
    // The dead-man is the commander's (`wait_ns`): a plain notification here.
    let mut waiter = Waiter::new()?;
    let command_source = waiter.attach(commands.listener())?;
    let latch_source = waiter.attach(latch.listener())?;
    let drain_latch = |commander: &mut Commander| {
        latch.drain(
            |sample| match commander.on_latch(sample.latched == 1, sample.cleared_at_ns) {
                Some(LatchChange::Latched) => tracing::warn!(
                    "safe stop latched by the daemon ({} failed): wheels stopped, commands ignored",
                    sample.cause.as_str()
                ),
                Some(LatchChange::Cleared) => tracing::info!("safe stop cleared by the daemon"),
                None => {}
            },
        )
    };

    loop {
        // Wake for a command, the latch, or the moment the current command stops being
        // followed (its validity or the dead-man), at the latest when a beat is due.
        let now = reckon_kit::monotonic_ns();
        let timeout = Duration::from_nanos(commander.wait_ns(now, heartbeat.wait_ns(now)));
        let stop = match waiter.wait(timeout)? {
            Wait::Woken(woken) => {
                let now = reckon_kit::monotonic_ns();
                // The latch first: a command that arrives with it is already ignored.
                if woken.by(latch_source) {
                    drain_latch(&mut commander)?;
                }
                if woken.by(command_source) {
                    commands.drain(|command| commander.on_command(command, now))?;
                }
                false
            }
            Wait::Stop => true,
        };
        if heartbeat.due(reckon_kit::monotonic_ns()) {
            // With each beat the latch is read again too, notified or not.
            drain_latch(&mut commander)?;
            heartbeat.beat_or_warn(match shared.link() {
                link_state::UP => heartbeat_state::RUNNING,
                _ => heartbeat_state::DEGRADED,
            });
        }
        let step = commander.step(
            reckon_kit::monotonic_ns(),
            shared.wheel_dropped(),
            commands.publisher_count(),
            latch.publisher_count() > 0,
        );
        shared.set_latch_stamp(LatchStamp {
            latched: step.latched,
            commands_ignored: commander.arbiter().ignored_while_latched(),
        });
        match step.notice {
            Some(Notice::DeadMan) => tracing::warn!(
                "no wheel command for {} ms: stopping the wheels",
                config.dead_man_ms
            ),
            Some(Notice::Expired) => tracing::info!("wheel command expired: stopping the wheels"),
            Some(Notice::WheelDrop) => tracing::warn!("wheel drop: wheels stopped"),
            Some(Notice::OwnLatch) => tracing::warn!(
                "no wheel command for {} ms and no controller left: safe stop latched until the daemon starts one",
                config.dead_man_ms
            ),
            None => {}
        }
        if let Some((left, right)) = step.send
            && shared.write(oi::drive_direct(left, right).as_slice())
        {
            commander.sent((left, right));
        }
        if stop {
            tracing::info!("termination requested, stopping");
            return Ok(heartbeat);
        }
    }
}

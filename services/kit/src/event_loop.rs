//! The loop of an event-driven service: wait on the WaitSet, hand every wake to the service,
//! beat on the heartbeat tick, stop at the first error or on SIGTERM/SIGINT, and say
//! `STOPPING` last.
//!
//! ```ignore
//! let waitset = node.waitset()?;
//! let poses = waitset.attach_notification(subscriber.listener())?;
//! let mut health = Health::default();
//! reckon_kit::event_loop::run(&waitset, &mut heartbeat, &mut health, Health::state, |health, id| {
//!     if id.has_event_from(&poses) { /* drain, step, publish: `?` ends the loop */ }
//!     Ok(())
//! })?;
//! ```

use crate::heartbeat::HEARTBEAT_PERIOD;
use crate::{HeartbeatPublisher, Ipc};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetAttachmentId;
use reckon_ipc_types::heartbeat_state;

/// Runs until SIGTERM/SIGINT (then beats `STOPPING` and returns `Ok`) or until `on_wake`
/// fails (returns that error at once, without another beat: the daemon counts the exit).
///
/// `on_wake` gets every attachment that woke the WaitSet, with the service's `state`; every
/// [`HEARTBEAT_PERIOD`] the service beats `health(state)` (a `heartbeat_state`).
pub fn run<S>(
    waitset: &WaitSet<Ipc>,
    heartbeat: &mut HeartbeatPublisher,
    state: &mut S,
    health: impl Fn(&S) -> u8,
    mut on_wake: impl FnMut(&mut S, &WaitSetAttachmentId<Ipc>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let tick = waitset
        .attach_interval(HEARTBEAT_PERIOD)
        .map_err(|error| anyhow::anyhow!("attaching the heartbeat tick: {error:?}"))?;
    let mut failure = None;
    loop {
        let result = waitset.wait_and_process_once(|id| {
            if id.has_event_from(&tick) {
                heartbeat.beat_or_warn(health(state));
                return CallbackProgression::Continue;
            }
            match on_wake(state, &id) {
                Ok(()) => CallbackProgression::Continue,
                Err(error) => {
                    failure = Some(error);
                    CallbackProgression::Stop
                }
            }
        });
        if let Some(error) = failure.take() {
            return Err(error);
        }
        if !crate::node::keep_running(result)? {
            break;
        }
    }
    heartbeat.beat_or_warn(heartbeat_state::STOPPING);
    Ok(())
}

//! The loop of an event-driven service: wait on the WaitSet, hand every wake to the service,
//! beat when a beat is due (on the service's own wake-ups; the wait ends for a beat only when
//! none came), stop at the first error or on SIGTERM/SIGINT, and say `STOPPING` last.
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

use crate::{HeartbeatPublisher, Ipc};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetAttachmentId;
use reckon_ipc_types::heartbeat_state;
use std::time::Duration;

/// Runs until SIGTERM/SIGINT (then beats `STOPPING` and returns `Ok`) or until `on_wake`
/// fails (returns that error at once, without another beat: the daemon counts the exit).
///
/// `on_wake` gets every attachment that woke the WaitSet, with the service's `state`; every
/// [`HEARTBEAT_PERIOD`](crate::heartbeat::HEARTBEAT_PERIOD) (see [`crate::heartbeat`]) the
/// service beats `health(state)` (a `heartbeat_state`).
pub fn run<S>(
    waitset: &WaitSet<Ipc>,
    heartbeat: &mut HeartbeatPublisher,
    state: &mut S,
    health: impl Fn(&S) -> u8,
    mut on_wake: impl FnMut(&mut S, &WaitSetAttachmentId<Ipc>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut failure = None;
    loop {
        let timeout = Duration::from_nanos(heartbeat.wait_ns(crate::monotonic_ns()));
        let result = waitset.wait_and_process_once_with_timeout(
            |id| match on_wake(state, &id) {
                Ok(()) => CallbackProgression::Continue,
                Err(error) => {
                    failure = Some(error);
                    CallbackProgression::Stop
                }
            },
            timeout,
        );
        if let Some(error) = failure.take() {
            return Err(error);
        }
        heartbeat.beat_if_due(health(state), crate::monotonic_ns());
        if !crate::node::keep_running(result)? {
            break;
        }
    }
    heartbeat.beat_or_warn(heartbeat_state::STOPPING);
    Ok(())
}

//! The loop of an event-driven service: wait on its [`Waiter`], hand every wake to the
//! service, beat when a beat is due (on the service's own wake-ups; the wait ends for a beat
//! only when none came), stop at the first error or on SIGTERM/SIGINT, and say `STOPPING` last.
//!
//! ```ignore
//! let mut waiter = Waiter::new()?;
//! let poses = waiter.attach(subscriber.listener())?;
//! let mut health = Health::default();
//! reckon_kit::event_loop::run(&mut waiter, &mut heartbeat, &mut health, Health::state, |health, woken| {
//!     if woken.by(poses) { /* drain, step, publish: `?` ends the loop */ }
//!     Ok(())
//! })?;
//! ```

use crate::HeartbeatPublisher;
use crate::wait::{Wait, Waiter, Woken};
use reckon_ipc_types::heartbeat_state;
use std::time::Duration;

/// Runs until SIGTERM/SIGINT (then beats `STOPPING` and returns `Ok`) or until `on_wake`
/// fails (returns that error at once, without another beat: the daemon counts the exit).
///
/// `on_wake` gets what woke the wait (empty for a timeout), with the service's `state`; every
/// [`HEARTBEAT_PERIOD`](crate::heartbeat::HEARTBEAT_PERIOD) (see [`crate::heartbeat`]) the
/// service beats `health(state)` (a `heartbeat_state`).
pub fn run<S>(
    waiter: &mut Waiter<'_>,
    heartbeat: &mut HeartbeatPublisher,
    state: &mut S,
    health: impl Fn(&S) -> u8,
    mut on_wake: impl FnMut(&mut S, Woken) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    loop {
        let timeout = Duration::from_nanos(heartbeat.wait_ns(crate::monotonic_ns()));
        match waiter.wait(timeout)? {
            Wait::Woken(woken) => {
                if !woken.is_empty() {
                    on_wake(state, woken)?;
                }
            }
            Wait::Stop => break,
        }
        heartbeat.beat_if_due(health(state), crate::monotonic_ns());
    }
    tracing::info!("termination requested, stopping");
    heartbeat.beat_or_warn(heartbeat_state::STOPPING);
    Ok(())
}

//! Warm standby: a second process of a service that the daemon starts while the first one
//! runs, so that a crash is answered by a promotion instead of a cold start.
//!
//! A standby runs its `main` like any process: it loads its configuration, creates its node
//! and opens every port (its heartbeat publisher sends nothing yet), then calls [`hold`]
//! before it touches the hardware or any state the active process still owns (the serial
//! port, the checkpoint). There it beats `heartbeat_state::STANDBY` at once and every
//! [`STANDBY_BEAT_PERIOD`] and waits for [`PROMOTE_SIGNAL`] from its parent (the daemon): the
//! signal from any other process is ignored and logged, so that nothing but the daemon can make
//! a second active driver or estimator;
//! on it, it beats `STARTING` at once and goes on as a started process would. The daemon
//! blocks the signal between fork and exec, so no thread of the standby can die of it before
//! [`hold`] waits for it; SIGTERM while held ends the standby (nothing was opened yet).
//!
//! Outside a standby (`RECKON_STANDBY` unset) [`hold`] returns at once.

use crate::HeartbeatPublisher;
use anyhow::Context;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::signal::{SigSet, Signal};
use nix::sys::signalfd::{SfdFlags, SignalFd};
use reckon_ipc_types::heartbeat_state;
use std::os::fd::AsFd;
use std::time::Duration;

/// The environment variable that makes a process a standby (`1`).
pub const STANDBY_ENV: &str = "RECKON_STANDBY";

/// How often a held standby beats: less often than an active process
/// ([`crate::heartbeat::HEARTBEAT_PERIOD`]), since it only has to show it is alive, and each
/// beat is a wake-up of an otherwise idle process.
pub const STANDBY_BEAT_PERIOD: Duration = Duration::from_millis(500);

/// How long the daemon lets a standby be silent before it counts as hung [ms]: the service's
/// `heartbeat_timeout_ms`, but never less than three standby beats.
pub fn standby_silence_ms(heartbeat_timeout_ms: u64) -> u64 {
    heartbeat_timeout_ms.max(3 * STANDBY_BEAT_PERIOD.as_millis() as u64)
}

/// The signal that promotes a standby.
pub const PROMOTE_SIGNAL: Signal = Signal::SIGUSR1;

/// True when the daemon started this process as a standby.
pub fn is_standby() -> bool {
    std::env::var(STANDBY_ENV).is_ok_and(|value| value == "1")
}

/// The signal set of [`PROMOTE_SIGNAL`], for the daemon to block in a standby before exec.
pub fn promote_set() -> SigSet {
    let mut set = SigSet::empty();
    set.add(PROMOTE_SIGNAL);
    set
}

/// In a standby: beats `STANDBY` and waits until promoted, then beats `STARTING` and returns
/// how long it waited [ns]. Otherwise returns 0 at once.
///
/// SIGTERM ends a held standby by its default action, so call this before anything installs
/// a handler for it (a [`crate::wait::Waiter`], a [`crate::signals::StopFlag`]): with one, the
/// standby would go on holding until the daemon's SIGKILL.
pub fn hold(heartbeat: &mut HeartbeatPublisher) -> anyhow::Result<u64> {
    if !heartbeat.is_standby() {
        return Ok(0);
    }
    let set = promote_set();
    // Blocked since exec (the daemon's doing); blocking it again costs nothing and makes a
    // standby started by hand safe too.
    set.thread_block()
        .context("blocking the promotion signal")?;
    let promotions = SignalFd::with_flags(&set, SfdFlags::SFD_NONBLOCK | SfdFlags::SFD_CLOEXEC)
        .context("opening a signalfd for the promotion signal")?;
    let since = crate::monotonic_ns();
    // The daemon takes this first beat as "ready to take over".
    heartbeat.beat(heartbeat_state::STANDBY)?;
    tracing::info!("warm standby: ports open, waiting to be promoted");
    let period_ms = u16::try_from(STANDBY_BEAT_PERIOD.as_millis()).unwrap_or(u16::MAX);
    let daemon = nix::unistd::getppid().as_raw();
    loop {
        let mut fds = [PollFd::new(promotions.as_fd(), PollFlags::POLLIN)];
        match poll(&mut fds, PollTimeout::from(period_ms)) {
            Ok(0) | Err(nix::errno::Errno::EINTR) => {
                heartbeat.beat_or_warn(heartbeat_state::STANDBY)
            }
            Ok(_) => match promotions.read_signal() {
                Ok(Some(info)) if i64::from(info.ssi_pid) == i64::from(daemon) => break,
                Ok(Some(info)) => tracing::warn!(
                    "ignored a promotion signal from pid {} (only the daemon, pid {daemon}, promotes)",
                    info.ssi_pid
                ),
                _ => {}
            },
            Err(error) => return Err(error).context("waiting to be promoted"),
        }
    }
    heartbeat.promote()?;
    let waited_ns = crate::monotonic_ns().saturating_sub(since);
    tracing::info!(
        "promoted after {:.1} s as a standby: taking over",
        waited_ns as f64 * 1e-9
    );
    Ok(waited_ns)
}

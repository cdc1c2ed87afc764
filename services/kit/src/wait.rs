//! What a service waits on: its listeners, deadlines and timers, in one `ppoll`.
//!
//! iceoryx2's `WaitSet` does the same over epoll, but each of its waits also allocates (the
//! list of ready descriptors) and makes a `fcntl` per ready descriptor. On the control path
//! that is an allocation and a system call per hop, every 15 ms. A [`Waiter`] keeps its
//! `pollfd`s in a fixed array, so a wait is one `ppoll` and nothing else: no allocation, no
//! other system call (the clock is the vDSO's).
//!
//! SIGTERM/SIGINT end the wait ([`Wait::Stop`]) through a [`StopFlag`]: the handler sets the
//! flag and the signal interrupts `ppoll`. A signal taken by another thread, or one that comes
//! between the flag's check and the `ppoll`, is seen at the end of that wait, at most the
//! timeout later (the heartbeat's bound, 125 ms). Other interruptions (SIGCONT after SIGSTOP, a
//! debugger attaching) are a wake with nothing in it.
//!
//! ```ignore
//! let mut waiter = Waiter::new()?;
//! let poses = waiter.attach_deadline(subscriber.listener(), stale)?;
//! match waiter.wait(timeout)? {
//!     Wait::Woken(woken) if woken.by(poses) => { /* drain */ }
//!     Wait::Woken(woken) if woken.missed(poses) => { /* no pose for `stale` */ }
//!     Wait::Woken(_) => {}
//!     Wait::Stop => { /* SIGTERM */ }
//! }
//! ```

use crate::Ipc;
use crate::signals::StopFlag;
use anyhow::bail;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::FileDescriptorBased;
use std::marker::PhantomData;
use std::time::Duration;

/// Most sources one waiter holds (the bridge's routes are the most: a listener and a timer
/// each).
pub const MAX_SOURCES: usize = 64;

/// One attached source; ask a [`Woken`] about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Source(u8);

/// What woke a wait: the sources with an event (a notification or a timer's tick) and the
/// deadlines that passed without one.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Woken {
    events: u64,
    missed: u64,
}

impl Woken {
    /// A notification came from `source` (it has samples to drain), or its timer ticked.
    pub fn by(&self, source: Source) -> bool {
        self.events & bit(source) != 0
    }

    /// `source`'s deadline passed without a notification.
    pub fn missed(&self, source: Source) -> bool {
        self.missed & bit(source) != 0
    }

    /// Nothing: the wait timed out or was interrupted.
    pub fn is_empty(&self) -> bool {
        self.events == 0 && self.missed == 0
    }
}

fn bit(source: Source) -> u64 {
    1 << source.0
}

/// The end of one wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// The wait ended (see [`Woken`]; empty when it timed out or was interrupted).
    Woken(Woken),
    /// SIGTERM or SIGINT: stop.
    Stop,
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    /// Woken by its listener.
    Notification,
    /// Woken by its listener; missed when none came by `due_ns`, then due a period later.
    Deadline { period_ns: u64, due_ns: u64 },
    /// Ticks every period (no descriptor).
    Interval { period_ns: u64, due_ns: u64 },
}

/// Listeners, deadlines and timers, waited on together (see the module's docs).
pub struct Waiter<'a> {
    fds: [libc::pollfd; MAX_SOURCES],
    kinds: [Kind; MAX_SOURCES],
    len: usize,
    stop: StopFlag,
    _listeners: PhantomData<&'a Listener<Ipc>>,
}

impl std::fmt::Debug for Waiter<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Waiter")
            .field("sources", &&self.kinds[..self.len])
            .finish()
    }
}

fn period_ns(period: Duration) -> anyhow::Result<u64> {
    match u64::try_from(period.as_nanos()) {
        Ok(0) => bail!("a period of 0 would wake without end"),
        Ok(ns) => Ok(ns),
        Err(_) => bail!("a period of {period:?} is too long"),
    }
}

impl<'a> Waiter<'a> {
    /// A waiter that SIGTERM/SIGINT stop (it installs their handlers, see [`StopFlag`]).
    pub fn new() -> anyhow::Result<Self> {
        Ok(Self::with_stop(StopFlag::install()?))
    }

    /// A waiter that `stop` stops.
    pub fn with_stop(stop: StopFlag) -> Self {
        Self {
            fds: [libc::pollfd {
                fd: -1,
                events: 0,
                revents: 0,
            }; MAX_SOURCES],
            kinds: [Kind::Notification; MAX_SOURCES],
            len: 0,
            stop,
            _listeners: PhantomData,
        }
    }

    fn push(&mut self, fd: libc::c_int, kind: Kind) -> anyhow::Result<Source> {
        if self.len == MAX_SOURCES {
            bail!("a waiter holds at most {MAX_SOURCES} sources");
        }
        let index = self.len;
        self.fds[index] = libc::pollfd {
            fd,
            events: if fd < 0 { 0 } else { libc::POLLIN },
            revents: 0,
        };
        self.kinds[index] = kind;
        self.len += 1;
        Ok(Source(index as u8))
    }

    #[allow(unsafe_code)]
    fn listener_fd(listener: &Listener<Ipc>) -> libc::c_int {
        // SAFETY: the descriptor is only polled, and only while the listener, borrowed for
        // the waiter's life, keeps it open.
        unsafe { listener.file_descriptor().native_handle() }
    }

    /// Wakes when `listener` is notified.
    pub fn attach(&mut self, listener: &'a Listener<Ipc>) -> anyhow::Result<Source> {
        self.push(Self::listener_fd(listener), Kind::Notification)
    }

    /// Wakes when `listener` is notified, and reports a miss when `deadline` passes without a
    /// notification (then again every `deadline`). The first deadline counts from now.
    pub fn attach_deadline(
        &mut self,
        listener: &'a Listener<Ipc>,
        deadline: Duration,
    ) -> anyhow::Result<Source> {
        let period_ns = period_ns(deadline)?;
        let due_ns = crate::monotonic_ns().saturating_add(period_ns);
        self.push(
            Self::listener_fd(listener),
            Kind::Deadline { period_ns, due_ns },
        )
    }

    /// Ticks every `period`, the first a period from now. A tick missed while the service was
    /// busy is not made up: the next comes a period after the late one.
    pub fn attach_interval(&mut self, period: Duration) -> anyhow::Result<Source> {
        let period_ns = period_ns(period)?;
        let due_ns = crate::monotonic_ns().saturating_add(period_ns);
        self.push(-1, Kind::Interval { period_ns, due_ns })
    }

    /// Waits at most `timeout` (less when a deadline or a tick comes first) for any source.
    /// One `ppoll`; allocates nothing.
    pub fn wait(&mut self, timeout: Duration) -> anyhow::Result<Wait> {
        if self.stop.is_set() {
            return Ok(Wait::Stop);
        }
        let now_ns = crate::monotonic_ns();
        let mut wait_ns = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX);
        for kind in &self.kinds[..self.len] {
            if let Kind::Deadline { due_ns, .. } | Kind::Interval { due_ns, .. } = kind {
                wait_ns = wait_ns.min(due_ns.saturating_sub(now_ns));
            }
        }
        // Beyond a day is "no timeout" for every purpose here, and fits any time_t.
        let wait_ns = wait_ns.min(86_400_000_000_000);
        let timeout = libc::timespec {
            tv_sec: (wait_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (wait_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: `fds` holds `len` initialised pollfds and outlives the call; a null sigmask
        // leaves the thread's mask as it is.
        #[allow(unsafe_code)]
        let ready = unsafe {
            libc::ppoll(
                self.fds.as_mut_ptr(),
                self.len as libc::nfds_t,
                &timeout,
                std::ptr::null(),
            )
        };
        if ready < 0 {
            let error = std::io::Error::last_os_error();
            if error.kind() != std::io::ErrorKind::Interrupted {
                bail!("waiting (ppoll): {error}");
            }
            if self.stop.is_set() {
                return Ok(Wait::Stop);
            }
            return Ok(Wait::Woken(Woken::default()));
        }
        Ok(Wait::Woken(self.collect(crate::monotonic_ns())?))
    }

    /// Reads the `revents` and the clocks after a `ppoll`.
    fn collect(&mut self, now_ns: u64) -> anyhow::Result<Woken> {
        let mut woken = Woken::default();
        for index in 0..self.len {
            let revents = std::mem::take(&mut self.fds[index].revents);
            if revents & libc::POLLNVAL != 0 {
                bail!("waiting: source {index} has no open descriptor (its listener is gone)");
            }
            let notified = revents & (libc::POLLIN | libc::POLLERR | libc::POLLHUP) != 0;
            let bit = 1u64 << index;
            match &mut self.kinds[index] {
                Kind::Notification => {
                    if notified {
                        woken.events |= bit;
                    }
                }
                Kind::Deadline { period_ns, due_ns } => {
                    if notified {
                        woken.events |= bit;
                        *due_ns = now_ns.saturating_add(*period_ns);
                    } else if now_ns >= *due_ns {
                        woken.missed |= bit;
                        *due_ns = now_ns.saturating_add(*period_ns);
                    }
                }
                Kind::Interval { period_ns, due_ns } => {
                    if now_ns >= *due_ns {
                        woken.events |= bit;
                        *due_ns = due_ns.saturating_add(*period_ns);
                        if *due_ns <= now_ns {
                            *due_ns = now_ns.saturating_add(*period_ns);
                        }
                    }
                }
            }
        }
        Ok(woken)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn woken(wait: Wait) -> Woken {
        match wait {
            Wait::Woken(woken) => woken,
            Wait::Stop => panic!("stopped"),
        }
    }

    #[test]
    fn an_interval_ticks_once_per_period_and_skips_what_it_missed() {
        let mut waiter = Waiter::with_stop(StopFlag::manual());
        let tick = waiter.attach_interval(Duration::from_millis(20)).unwrap();
        // A long timeout: the tick ends the wait.
        let start = crate::monotonic_ns();
        let first = woken(waiter.wait(Duration::from_secs(5)).unwrap());
        assert!(first.by(tick));
        assert!(crate::monotonic_ns() - start >= 20_000_000);
        // Busy for three periods: one tick, not three.
        std::thread::sleep(Duration::from_millis(65));
        assert!(woken(waiter.wait(Duration::ZERO).unwrap()).by(tick));
        assert!(woken(waiter.wait(Duration::ZERO).unwrap()).is_empty());
    }

    #[test]
    fn a_stop_ends_the_wait() {
        let stop = StopFlag::manual();
        let mut waiter = Waiter::with_stop(stop.clone());
        waiter.attach_interval(Duration::from_secs(60)).unwrap();
        assert!(woken(waiter.wait(Duration::from_millis(1)).unwrap()).is_empty());
        stop.set();
        assert_eq!(waiter.wait(Duration::from_secs(60)).unwrap(), Wait::Stop);
    }

    #[test]
    fn periods_of_zero_and_too_many_sources_are_refused() {
        let mut waiter = Waiter::with_stop(StopFlag::manual());
        assert!(waiter.attach_interval(Duration::ZERO).is_err());
        for _ in 0..MAX_SOURCES {
            waiter.attach_interval(Duration::from_secs(1)).unwrap();
        }
        let error = waiter.attach_interval(Duration::from_secs(1)).unwrap_err();
        assert!(error.to_string().contains("at most 64"), "{error}");
    }
}

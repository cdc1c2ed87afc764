//! When the driver talks to the HMC5883L, pure: (re)connect with backoff, poll once per
//! output period, a device that gives no new data for a few periods or fails a few reads in a
//! row is configured again. The service performs what [`Acquisition::due`] says and reports
//! what happened; the times here are the service's monotonic nanoseconds.
//!
//! The polls follow the device's own clock (its output rate is only typical): after data
//! found at once, the next poll comes one period minus a step later, so the polls creep
//! towards the moment the data becomes ready; a poll that finds no data yet is retried
//! [`NOT_READY_RETRY_NS`] later, and the data found then sets the phase again. Most samples
//! take one poll. A device faster than the step follows is caught up with by doubling the
//! step after every [`STEP_DOUBLES_AFTER`] polls in a row that found data at once.

use reckon_ipc_types::time::ms_to_ns;

/// Retry delays after a failed (re)configuration [ms].
pub const RETRY_INITIAL_MS: u64 = 100;
/// The longest retry delay [ms].
pub const RETRY_MAX_MS: u64 = 1000;
/// Consecutive failed reads after which the device is identified and configured again.
pub const MAX_READ_FAILURES: u32 = 3;
/// Periods without new data after which the device counts as stuck.
pub const STUCK_AFTER_PERIODS: u64 = 5;
/// Poll again this soon when the data is not ready yet [ns].
pub const NOT_READY_RETRY_NS: u64 = 1_000_000;
/// Polls in a row that found data at once after which the step doubles.
pub const STEP_DOUBLES_AFTER: u32 = 8;
/// Poll again this soon after a failed read [ns].
pub const READ_RETRY_NS: u64 = 1_000_000;

/// What the driver should do now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Due {
    /// Open the bus, identify and configure the device.
    Connect,
    /// Read the status and, when ready, the data.
    Poll,
    /// Nothing until [`Acquisition::wake_ns`].
    Wait,
}

/// Why the device is dropped and configured again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dropped {
    /// No new data for this many ms.
    Stuck { silent_ms: u64 },
    /// [`MAX_READ_FAILURES`] reads failed in a row.
    ReadFailures,
}

/// The acquisition schedule of one device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Acquisition {
    period_ns: u64,
    connected: bool,
    retry_ms: u64,
    next_attempt_ns: u64,
    next_poll_ns: u64,
    last_data_ns: u64,
    read_failures: u32,
    /// How much earlier than one period after the last data the next poll comes [ns].
    step_ns: u64,
    /// Polls in a row that found data at once.
    found_at_once: u32,
    /// The current sample needed more than one poll.
    retried: bool,
}

impl Acquisition {
    /// A device read at `rate_hz` (its output rate, > 0), not connected yet.
    pub fn new(rate_hz: f64) -> Self {
        let period_ns = (1e9 / rate_hz.max(0.1)) as u64;
        Self {
            period_ns,
            connected: false,
            retry_ms: RETRY_INITIAL_MS,
            next_attempt_ns: 0,
            next_poll_ns: 0,
            last_data_ns: 0,
            read_failures: 0,
            step_ns: Self::first_step(period_ns),
            found_at_once: 0,
            retried: false,
        }
    }

    /// The step after data that needed a retry: 1/128 of a period (the device's rate within
    /// 0.8 % of ours needs no doubling).
    fn first_step(period_ns: u64) -> u64 {
        period_ns / 128
    }

    /// True while the device is configured and being read.
    pub fn connected(&self) -> bool {
        self.connected
    }

    /// What to do at `now_ns`.
    pub fn due(&self, now_ns: u64) -> Due {
        match self.connected {
            false if now_ns >= self.next_attempt_ns => Due::Connect,
            true if now_ns >= self.next_poll_ns => Due::Poll,
            _ => Due::Wait,
        }
    }

    /// When something is next due [ns].
    pub fn wake_ns(&self) -> u64 {
        if self.connected {
            self.next_poll_ns
        } else {
            self.next_attempt_ns
        }
    }

    /// The device is configured: its first data is due one period later.
    pub fn on_connected(&mut self, now_ns: u64) {
        self.connected = true;
        self.retry_ms = RETRY_INITIAL_MS;
        self.read_failures = 0;
        self.last_data_ns = now_ns;
        self.next_poll_ns = now_ns + self.period_ns;
        // A new connection, a new phase: nothing of the old schedule carries over.
        self.step_ns = Self::first_step(self.period_ns);
        self.found_at_once = 0;
        self.retried = false;
    }

    /// The (re)configuration failed: tried again after a delay that doubles up to
    /// [`RETRY_MAX_MS`]; returns that delay [ms].
    pub fn on_connect_failed(&mut self, now_ns: u64) -> u64 {
        let delay_ms = self.retry_ms;
        self.next_attempt_ns = now_ns + ms_to_ns(delay_ms);
        self.retry_ms = (self.retry_ms * 2).min(RETRY_MAX_MS);
        delay_ms
    }

    /// New data was read: the next measurement is one period after the moment this one
    /// became ready, which was at most one retry before now if it needed one (the next poll
    /// comes one period later), and at some unknown time before now if not (the next poll
    /// comes a step earlier than that, the step doubling while the data keeps being there).
    pub fn on_data(&mut self, now_ns: u64) {
        self.read_failures = 0;
        self.last_data_ns = now_ns;
        let early_ns = if self.retried {
            self.step_ns = Self::first_step(self.period_ns);
            self.found_at_once = 0;
            0
        } else {
            self.found_at_once += 1;
            if self.found_at_once >= STEP_DOUBLES_AFTER {
                self.found_at_once = 0;
                self.step_ns = (self.step_ns * 2).min(self.period_ns / 8);
            }
            self.step_ns
        };
        self.retried = false;
        self.next_poll_ns = now_ns + self.period_ns - early_ns;
    }

    /// The data was not ready: poll again soon, or drop a stuck device.
    pub fn on_not_ready(&mut self, now_ns: u64) -> Option<Dropped> {
        self.retried = true;
        let silent_ns = now_ns.saturating_sub(self.last_data_ns);
        if silent_ns > STUCK_AFTER_PERIODS * self.period_ns {
            self.connected = false;
            self.next_attempt_ns = now_ns;
            return Some(Dropped::Stuck {
                silent_ms: silent_ns / 1_000_000,
            });
        }
        self.next_poll_ns = now_ns + NOT_READY_RETRY_NS;
        None
    }

    /// A read failed: retried soon, the device dropped after [`MAX_READ_FAILURES`] in a row.
    pub fn on_read_failed(&mut self, now_ns: u64) -> Option<Dropped> {
        self.read_failures += 1;
        if self.read_failures >= MAX_READ_FAILURES {
            self.connected = false;
            self.next_attempt_ns = now_ns + ms_to_ns(self.retry_ms);
            return Some(Dropped::ReadFailures);
        }
        self.next_poll_ns = now_ns + READ_RETRY_NS;
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = reckon_ipc_types::time::NS_PER_MS;

    #[test]
    fn connection_retries_back_off_and_a_connection_is_polled_once_per_period() {
        let mut acq = Acquisition::new(75.0);
        assert_eq!(acq.due(0), Due::Connect);
        let delays: Vec<u64> = (0..6).map(|_| acq.on_connect_failed(0)).collect();
        assert_eq!(delays, [100, 200, 400, 800, 1000, 1000]);
        assert_eq!(acq.due(999 * MS), Due::Wait);
        assert_eq!(acq.due(1000 * MS), Due::Connect);
        acq.on_connected(1000 * MS);
        let period = 13_333_333;
        assert_eq!(acq.wake_ns(), 1000 * MS + period);
        assert_eq!(acq.due(1000 * MS + period - 1), Due::Wait);
        acq.on_data(1000 * MS + period);
        assert_eq!(acq.wake_ns(), 1000 * MS + 2 * period - period / 128);
        // A new connection starts the backoff again.
        assert!(acq.connected());
        assert_eq!(acq.on_read_failed(0), None);
        assert_eq!(acq.on_read_failed(0), None);
        assert_eq!(acq.on_read_failed(0), Some(Dropped::ReadFailures));
        assert!(!acq.connected());
        assert_eq!(acq.wake_ns(), 100 * MS);
        // A poll that found nothing before the drop does not count for the new connection.
        assert_eq!(acq.on_not_ready(0), None);
        acq.on_connected(2000 * MS);
        acq.on_data(2000 * MS + period);
        assert_eq!(acq.wake_ns(), 2000 * MS + 2 * period - period / 128);
    }

    /// A device at `device_hz` whose data becomes ready at `phase + k / device_hz`, polled
    /// as [`Acquisition`] says, each poll waking `late_ns` after its time: (samples read,
    /// samples missed, polls) over `seconds`.
    fn follow(device_hz: f64, phase_ns: u64, late_ns: u64, seconds: u64) -> (u64, u64, u64) {
        let device_period = 1e9 / device_hz;
        let ready_index = |t: u64| ((t as f64 - phase_ns as f64) / device_period).floor();
        let mut acq = Acquisition::new(75.0);
        acq.on_connected(0);
        let (mut read, mut missed, mut polls) = (0, 0, 0);
        let mut last: Option<f64> = None;
        while acq.wake_ns() < seconds * 1_000_000_000 {
            let now = acq.wake_ns() + late_ns;
            polls += 1;
            let newest = ready_index(now);
            if newest >= 0.0 && last.is_none_or(|l| newest > l) {
                if let Some(l) = last {
                    missed += (newest - l - 1.0) as u64;
                }
                last = Some(newest);
                read += 1;
                acq.on_data(now);
            } else {
                assert_eq!(acq.on_not_ready(now), None, "not stuck");
            }
        }
        (read, missed, polls)
    }

    #[test]
    fn the_polls_follow_the_devices_clock_with_about_one_poll_per_sample() {
        // The nominal rate, a device 0.5 % slow, 0.5 % and 3 % fast; each at two phases and
        // with the poll waking 0 or 80 µs late.
        for device_hz in [75.0, 74.625, 75.375, 77.25] {
            for (phase, late) in [(0, 0), (7_000_000, 80_000)] {
                let (read, missed, polls) = follow(device_hz, phase, late, 60);
                let expected = (device_hz * 60.0) as u64;
                assert!(
                    read + 2 >= expected && missed == 0,
                    "{device_hz} Hz: read {read} of {expected}, missed {missed}"
                );
                let per_sample = polls as f64 / read as f64;
                assert!(
                    per_sample < 1.25,
                    "{device_hz} Hz, phase {phase}, {late} ns late: {per_sample:.2} polls per sample"
                );
            }
        }
    }

    #[test]
    fn a_device_without_new_data_for_five_periods_is_configured_again() {
        let mut acq = Acquisition::new(75.0);
        acq.on_connected(0);
        let period = 13_333_333u64;
        assert_eq!(acq.on_not_ready(5 * period), None);
        assert_eq!(acq.wake_ns(), 5 * period + NOT_READY_RETRY_NS);
        assert_eq!(
            acq.on_not_ready(5 * period + 1),
            Some(Dropped::Stuck { silent_ms: 66 })
        );
        assert_eq!(acq.due(5 * period + 1), Due::Connect);
        // A read in between resets the count of failures.
        acq.on_connected(0);
        acq.on_read_failed(0);
        acq.on_read_failed(0);
        acq.on_data(1);
        assert_eq!(acq.on_read_failed(2), None);
    }
}

//! The heartbeat every service publishes, which the daemon uses for readiness and hangs.
//!
//! A beat that changes the state (the first, a promotion, RUNNING ↔ DEGRADED, STOPPING)
//! notifies and so wakes the daemon at once; a beat that repeats the state is sent quietly
//! and read at the daemon's next wake (its liveness counts from the beat's publish time).
//! A loop beats on whatever wakes it once a beat is due ([`HeartbeatPublisher::beat_if_due`])
//! and waits at most [`HeartbeatPublisher::wait_ns`]: a service that wakes per sample never
//! wakes for its heartbeat alone.

use crate::{IpcNode, TopicPublisher};
use reckon_ipc_types::{FixedText, Heartbeat, registry};
use std::time::Duration;

/// How often a service beats.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);

/// How long a due beat may wait for another wake-up to ride on before the loop wakes for it
/// alone.
pub const BEAT_SLACK: Duration = Duration::from_millis(25);

/// How early a wake-up may carry the next beat: a loop woken by a timer of the beat's own
/// period (the logger's 100 ms batch) comes a little before the beat is due, as the beat was
/// sent a little after the previous tick. Beats are [`HEARTBEAT_PERIOD`] − this to
/// [`HEARTBEAT_PERIOD`] + [`BEAT_SLACK`] apart.
pub const BEAT_EARLY: Duration = Duration::from_millis(5);

/// The environment variable in which the daemon hands a service its spawn generation.
pub const GENERATION_ENV: &str = "RECKON_GENERATION";

/// This process's spawn generation (0 without one: started by hand, not by the daemon).
pub fn spawn_generation() -> u32 {
    std::env::var(GENERATION_ENV)
        .ok()
        .and_then(|text| text.parse().ok())
        .unwrap_or(0)
}

/// Publishes this process's heartbeat on `reckon/heartbeat`.
#[derive(Debug)]
pub struct HeartbeatPublisher {
    publisher: TopicPublisher<Heartbeat>,
    template: Heartbeat,
    /// A warm standby not promoted yet ([`crate::standby`]).
    standby: bool,
    /// The state of the last beat sent (`None` before the first).
    last_state: Option<u8>,
    schedule: BeatSchedule,
}

/// When beats are due (the pure part of [`HeartbeatPublisher`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BeatSchedule {
    /// When the next beat is due [ns, monotonic].
    next_due_ns: u64,
}

impl BeatSchedule {
    /// A beat went out at `now_ns`.
    pub fn sent(&mut self, now_ns: u64) {
        self.next_due_ns = now_ns.saturating_add(HEARTBEAT_PERIOD.as_nanos() as u64);
    }

    /// True once the next beat is due at `now_ns`, or [`BEAT_EARLY`] before.
    pub fn due(&self, now_ns: u64) -> bool {
        now_ns.saturating_add(BEAT_EARLY.as_nanos() as u64) >= self.next_due_ns
    }

    /// How long a loop may wait at `now_ns` before it must wake to beat [ns]: until the due
    /// time and [`BEAT_SLACK`] more, for a wake-up of the loop's own to carry the beat.
    pub fn wait_ns(&self, now_ns: u64) -> u64 {
        self.next_due_ns
            .saturating_add(BEAT_SLACK.as_nanos() as u64)
            .saturating_sub(now_ns)
    }
}

impl HeartbeatPublisher {
    /// A heartbeat for `service_name`.
    pub fn new(node: &IpcNode, service_name: &str) -> anyhow::Result<Self> {
        let publisher = TopicPublisher::new(node, registry::HEARTBEAT)?;
        let template = Heartbeat {
            pid: std::process::id(),
            generation: spawn_generation(),
            service: FixedText::new(service_name),
            ..Heartbeat::default()
        };
        let standby = crate::standby::is_standby();
        let mut heartbeat = Self {
            publisher,
            template,
            standby,
            last_state: None,
            schedule: BeatSchedule::default(),
        };
        // The first beat at once: the daemon takes it as "ready" and times restarts by it. A
        // standby's first beat comes from `standby::hold`, once every port is open.
        if !standby {
            heartbeat.beat(reckon_ipc_types::heartbeat_state::STARTING)?;
        }
        Ok(heartbeat)
    }

    /// True while this process is a standby waiting to be promoted.
    pub fn is_standby(&self) -> bool {
        self.standby
    }

    /// Ends the standby: the first beat as the active process, at once.
    pub(crate) fn promote(&mut self) -> anyhow::Result<()> {
        self.standby = false;
        self.beat(reckon_ipc_types::heartbeat_state::STARTING)
    }

    /// Beats in `state`, logging (not returning) a failure: a lost beat is the daemon's to
    /// notice, not a reason for the service to stop.
    pub fn beat_or_warn(&mut self, state: u8) {
        if let Err(error) = self.beat(state) {
            tracing::warn!("heartbeat: {error:#}");
        }
    }

    /// Publishes one beat in `state` (see `heartbeat_state`) now, notifying the daemon when
    /// the state is not the last beat's.
    pub fn beat(&mut self, state: u8) -> anyhow::Result<()> {
        let sample = Heartbeat {
            state,
            ..self.template
        };
        let now = crate::monotonic_ns();
        if self.last_state == Some(state) {
            self.publisher.publish_quietly(sample, now)?;
        } else {
            self.publisher.publish(sample, now)?;
        }
        self.last_state = Some(state);
        self.schedule.sent(now);
        Ok(())
    }

    /// True once the next beat is due at `now_ns` (see [`BeatSchedule::due`]).
    pub fn due(&self, now_ns: u64) -> bool {
        self.schedule.due(now_ns)
    }

    /// Beats in `state` if a beat is due at `now_ns` (a failure is logged).
    pub fn beat_if_due(&mut self, state: u8, now_ns: u64) {
        if self.due(now_ns) {
            self.beat_or_warn(state);
        }
    }

    /// How long a loop may wait at `now_ns` before it must wake to beat [ns] (see
    /// [`BeatSchedule::wait_ns`]).
    pub fn wait_ns(&self, now_ns: u64) -> u64 {
        self.schedule.wait_ns(now_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_timer_of_the_beats_own_period_carries_every_beat() {
        // The logger's batch: a tick every 100 ms; each beat goes out a little after its tick
        // (the wake's latency, 0.1 to 0.3 ms), so the next tick can come a little before the
        // beat is due.
        let mut schedule = BeatSchedule::default();
        schedule.sent(0);
        let (mut beats, mut lone_wakes, mut now) = (0, 0, 0);
        for tick in 1..=100u64 {
            let tick_ns = tick * 100 * MS;
            // Nothing else wakes the loop: it wakes alone if the beat's wait ends first.
            if now + schedule.wait_ns(now) < tick_ns {
                lone_wakes += 1;
            }
            now = tick_ns + if tick % 2 == 0 { 100_000 } else { 300_000 };
            if schedule.due(now) {
                schedule.sent(now);
                beats += 1;
            }
        }
        assert_eq!((beats, lone_wakes), (100, 0));
    }

    #[test]
    fn beats_are_a_period_less_the_early_margin_to_a_period_and_the_slack_apart() {
        let mut schedule = BeatSchedule::default();
        schedule.sent(1000 * MS);
        assert!(!schedule.due(1094 * MS));
        assert!(schedule.due(1095 * MS));
        assert_eq!(schedule.wait_ns(1000 * MS), 125 * MS);
        assert_eq!(schedule.wait_ns(1200 * MS), 0);
    }
}

//! Restart decisions, pure: backoff with jitter, reset after a stable run, and the
//! Erlang-style restart intensity (at most N restarts in T seconds, then give up).

use crate::config::{RestartPolicy, ServiceConfig};
use std::collections::VecDeque;

/// How a process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitKind {
    /// Exit code 0.
    Clean,
    /// A non-zero exit code.
    Code(i32),
    /// Ended by a signal.
    Signal(i32),
    /// Killed by the daemon because it stopped sending heartbeats (or never became ready).
    Hung,
}

impl ExitKind {
    /// True for anything but a clean exit.
    pub fn is_failure(self) -> bool {
        self != ExitKind::Clean
    }
}

/// What to do after an exit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// Start it again after this many nanoseconds.
    RestartAfterNs(u64),
    /// Too many restarts within the window: mark failed and escalate.
    GiveUp,
    /// The policy says it stays down.
    StayDown,
}

/// Per-service restart bookkeeping.
#[derive(Debug, Clone, Default)]
pub struct RestartTracker {
    recent_restarts_ns: VecDeque<u64>,
    consecutive: u32,
}

impl RestartTracker {
    /// Decides after an exit at `now_ns` of a process that ran for `ran_for_ns`; `jitter_unit`
    /// is a uniform random number in [0, 1).
    pub fn on_exit(
        &mut self,
        config: &ServiceConfig,
        exit: ExitKind,
        now_ns: u64,
        ran_for_ns: u64,
        jitter_unit: f64,
    ) -> Decision {
        match config.restart {
            RestartPolicy::Never => return Decision::StayDown,
            RestartPolicy::OnFailure if !exit.is_failure() => return Decision::StayDown,
            _ => {}
        }
        if ran_for_ns as f64 >= config.stable_after_s * 1e9 {
            self.consecutive = 0;
        }
        let window_ns = (config.period_s * 1e9) as u64;
        while self
            .recent_restarts_ns
            .front()
            .is_some_and(|t| now_ns.saturating_sub(*t) > window_ns)
        {
            self.recent_restarts_ns.pop_front();
        }
        if self.recent_restarts_ns.len() >= config.max_restarts as usize {
            return Decision::GiveUp;
        }
        self.recent_restarts_ns.push_back(now_ns);
        let exponent = self.consecutive.min(20);
        self.consecutive += 1;
        let base_ms = (config.backoff_initial_ms as f64 * 2f64.powi(exponent as i32))
            .min(config.backoff_max_ms as f64);
        let spread = 1.0 + config.backoff_jitter * (2.0 * jitter_unit - 1.0);
        Decision::RestartAfterNs((base_ms * spread * 1e6).max(0.0) as u64)
    }

    /// Restarts in a row since the last stable run (1 right after the first crash).
    pub fn in_a_row(&self) -> u32 {
        self.consecutive
    }

    /// Forgets past restarts (an operator restarted the service).
    pub fn reset(&mut self) {
        self.recent_restarts_ns.clear();
        self.consecutive = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn service(text: &str) -> ServiceConfig {
        toml::from_str(&format!("command = \"x\"\n{text}")).unwrap()
    }

    const S: u64 = 1_000_000_000;

    #[test]
    fn backoff_doubles_up_to_its_maximum_and_resets_after_a_stable_run() {
        let config = service(
            "backoff_initial_ms = 100\nbackoff_max_ms = 500\nbackoff_jitter = 0.0\nmax_restarts = 100\nstable_after_s = 10",
        );
        let mut tracker = RestartTracker::default();
        let delays: Vec<Decision> = (0..5)
            .map(|i| tracker.on_exit(&config, ExitKind::Code(1), i * S, S, 0.5))
            .collect();
        let ms = |d: &Decision| match d {
            Decision::RestartAfterNs(ns) => ns / 1_000_000,
            _ => 0,
        };
        assert_eq!(
            delays.iter().map(ms).collect::<Vec<_>>(),
            [100, 200, 400, 500, 500]
        );
        assert_eq!(
            ms(&tracker.on_exit(&config, ExitKind::Code(1), 10 * S, 20 * S, 0.5)),
            100
        );
    }

    #[test]
    fn gives_up_when_restarts_exceed_the_intensity_window() {
        let config = service(
            "max_restarts = 3\nperiod_s = 10\nbackoff_initial_ms = 0\nbackoff_jitter = 0.0",
        );
        let mut tracker = RestartTracker::default();
        for i in 0..3 {
            assert!(matches!(
                tracker.on_exit(&config, ExitKind::Signal(9), i * S, 0, 0.0),
                Decision::RestartAfterNs(0)
            ));
        }
        assert_eq!(
            tracker.on_exit(&config, ExitKind::Signal(9), 3 * S, 0, 0.0),
            Decision::GiveUp
        );
        // Outside the window the count starts afresh.
        let mut tracker = RestartTracker::default();
        for i in 0..10 {
            assert!(matches!(
                tracker.on_exit(&config, ExitKind::Hung, i * 6 * S, 0, 0.0),
                Decision::RestartAfterNs(_)
            ));
        }
    }

    #[test]
    fn policies_decide_whether_a_clean_exit_restarts() {
        let mut tracker = RestartTracker::default();
        assert_eq!(
            tracker.on_exit(
                &service("restart = \"never\""),
                ExitKind::Code(1),
                0,
                0,
                0.0
            ),
            Decision::StayDown
        );
        assert_eq!(
            tracker.on_exit(
                &service("restart = \"on-failure\""),
                ExitKind::Clean,
                0,
                0,
                0.0
            ),
            Decision::StayDown
        );
        assert!(matches!(
            tracker.on_exit(
                &service("restart = \"on-failure\""),
                ExitKind::Hung,
                0,
                0,
                0.0
            ),
            Decision::RestartAfterNs(_)
        ));
        assert!(matches!(
            tracker.on_exit(&service("restart = \"always\""), ExitKind::Clean, 0, 0, 0.0),
            Decision::RestartAfterNs(_)
        ));
    }

    #[test]
    fn jitter_spreads_the_delay() {
        let config = service("backoff_initial_ms = 1000\nbackoff_jitter = 0.2");
        let low = RestartTracker::default().on_exit(&config, ExitKind::Code(1), 0, 0, 0.0);
        let high = RestartTracker::default().on_exit(&config, ExitKind::Code(1), 0, 0, 0.999);
        assert_eq!(low, Decision::RestartAfterNs(800_000_000));
        assert!(matches!(high, Decision::RestartAfterNs(ns) if ns > 1_190_000_000));
    }
}

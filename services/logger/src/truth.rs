//! The estimates' errors against the simulator's truth, for Foxglove's plot panel (live in
//! `reckon-foxglove`, recorded by the logger: one layout works for both). Each fused pose
//! waits for the truth of its own instant (the truth comes from another process and may be a
//! step behind), interpolated between the truth samples around it.

use crate::cdr::EstimateErrors;
use reckon_ipc_types::constants::wrap_angle;
use reckon_ipc_types::{Pose, SampleHeader, SimTruth};
use std::collections::VecDeque;

/// Truth samples kept to interpolate at an estimate's time (~0.5 s at 66.7 Hz).
const TRUTH_KEPT: usize = 32;
/// Fused poses waiting for the truth of their instant.
const PENDING_KEPT: usize = 32;

/// The true pose at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TruthAt {
    time_ns: u64,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
}

/// Pairs estimates with the truth.
#[derive(Debug, Default)]
pub struct ErrorTracker {
    truth: VecDeque<TruthAt>,
    /// Fused poses (with their publish time) waiting for the truth.
    pending: VecDeque<(u64, Pose)>,
    last_dead_reckoning: Option<Pose>,
}

impl ErrorTracker {
    /// A truth sample.
    pub fn truth(&mut self, header: &SampleHeader, truth: &SimTruth) {
        if self.truth.len() == TRUTH_KEPT {
            self.truth.pop_front();
        }
        self.truth.push_back(TruthAt {
            time_ns: header.acquired_ns,
            x_m: truth.x_m,
            y_m: truth.y_m,
            yaw_rad: truth.yaw_rad,
        });
    }

    /// A dead-reckoning pose (paired with the next fused one).
    pub fn dead_reckoning(&mut self, pose: &Pose) {
        self.last_dead_reckoning = Some(*pose);
    }

    /// A fused pose, published at `published_ns`.
    pub fn fused(&mut self, pose: &Pose, published_ns: u64) {
        if self.pending.len() == PENDING_KEPT {
            self.pending.pop_front();
        }
        self.pending.push_back((published_ns, *pose));
    }

    /// The truth at `time_ns`, interpolated between the samples around it.
    fn truth_at(&self, time_ns: u64) -> Option<TruthAt> {
        let after = self.truth.iter().position(|t| t.time_ns >= time_ns)?;
        let next = self.truth[after];
        if after == 0 {
            return (next.time_ns == time_ns).then_some(next);
        }
        let previous = self.truth[after - 1];
        let span = (next.time_ns - previous.time_ns) as f64;
        let f = if span > 0.0 {
            (time_ns - previous.time_ns) as f64 / span
        } else {
            0.0
        };
        Some(TruthAt {
            time_ns,
            x_m: previous.x_m + f * (next.x_m - previous.x_m),
            y_m: previous.y_m + f * (next.y_m - previous.y_m),
            yaw_rad: previous.yaw_rad + f * wrap_angle(next.yaw_rad - previous.yaw_rad),
        })
    }

    /// Hands `(fused pose's acquisition time, its publish time, errors)` to `on_errors` for
    /// every waiting pose the truth has reached; without any truth (no simulator) forgets them.
    pub fn resolve(&mut self, mut on_errors: impl FnMut(u64, u64, &EstimateErrors)) {
        let Some(newest_truth_ns) = self.truth.back().map(|t| t.time_ns) else {
            self.pending.clear();
            return;
        };
        while let Some(&(published_ns, pose)) = self.pending.front() {
            let stamp_ns = pose.header.acquired_ns;
            if newest_truth_ns < stamp_ns {
                break;
            }
            self.pending.pop_front();
            let Some(truth) = self.truth_at(stamp_ns) else {
                continue;
            };
            let dead = self.last_dead_reckoning.unwrap_or(pose);
            let errors = EstimateErrors {
                fused_heading_deg: wrap_angle(pose.yaw_rad - truth.yaw_rad).to_degrees(),
                dead_reckoning_heading_deg: wrap_angle(dead.yaw_rad - truth.yaw_rad).to_degrees(),
                fused_position_m: (pose.x_m - truth.x_m).hypot(pose.y_m - truth.y_m),
                dead_reckoning_position_m: (dead.x_m - truth.x_m).hypot(dead.y_m - truth.y_m),
            };
            on_errors(stamp_ns, published_ns, &errors);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(acquired_ns: u64) -> SampleHeader {
        SampleHeader {
            sequence: 1,
            acquired_ns,
            published_ns: acquired_ns + 1000,
        }
    }

    fn pose(at_ns: u64, x_m: f64, yaw_rad: f64) -> Pose {
        Pose {
            header: header(at_ns),
            x_m,
            yaw_rad,
            ..Pose::default()
        }
    }

    fn truth(x_m: f64, yaw_rad: f64) -> SimTruth {
        SimTruth {
            x_m,
            yaw_rad,
            ..SimTruth::default()
        }
    }

    #[test]
    fn errors_are_interpolated_at_the_estimates_instant() {
        let mut tracker = ErrorTracker::default();
        tracker.truth(&header(0), &truth(0.0, 0.0));
        tracker.dead_reckoning(&pose(10_000_000, 1.5, 0.1));
        tracker.fused(&pose(10_000_000, 1.0, 0.15), 10_001_000);
        let mut seen = Vec::new();
        tracker.resolve(|stamp, published, errors| seen.push((stamp, published, *errors)));
        assert!(seen.is_empty(), "waits for the truth of its instant");
        // Truth at 20 ms: yaw 0.2 rad, x 2 m; at 10 ms it was 0.1 rad, 1 m.
        tracker.truth(&header(20_000_000), &truth(2.0, 0.2));
        tracker.resolve(|stamp, published, errors| seen.push((stamp, published, *errors)));
        let (stamp, published, errors) = seen[0];
        assert_eq!((stamp, published), (10_000_000, 10_001_000));
        assert!((errors.fused_heading_deg - 0.05f64.to_degrees()).abs() < 1e-9);
        assert!(errors.dead_reckoning_heading_deg.abs() < 1e-9);
        assert!(errors.fused_position_m.abs() < 1e-9);
        assert!((errors.dead_reckoning_position_m - 0.5).abs() < 1e-9);
    }

    #[test]
    fn headings_wrap_across_pi() {
        let mut tracker = ErrorTracker::default();
        tracker.truth(&header(0), &truth(0.0, 3.1));
        tracker.truth(&header(20_000_000), &truth(0.0, -3.1));
        tracker.fused(&pose(10_000_000, 0.0, 3.1), 0);
        let mut heading = f64::NAN;
        tracker.resolve(|_, _, errors| heading = errors.fused_heading_deg);
        // Truth at 10 ms is ±π; the estimate 3.1 is 0.04 rad (2.4°) short of it.
        assert!(
            (heading + (core::f64::consts::PI - 3.1).to_degrees()).abs() < 1e-6,
            "{heading}"
        );
    }

    #[test]
    fn without_truth_nothing_waits() {
        let mut tracker = ErrorTracker::default();
        for i in 0..100 {
            tracker.fused(&pose(i, 0.0, 0.0), i);
        }
        let mut count = 0;
        tracker.resolve(|_, _, _| count += 1);
        assert_eq!(count, 0);
        assert!(tracker.pending.is_empty());
    }
}

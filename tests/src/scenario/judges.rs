//! What must hold, judged on the timeline a run recorded.

use super::Outcome;
use super::file::{Counter, LogLoss, Scenario};
use super::runner::{AT_REST_MM_S, CONTROL_CHAIN, Timeline};
use crate::Harness;
use reckon_ipc_types::{DaemonEvent, event_kind};
use std::collections::BTreeMap;

fn ready_after<'a>(
    timeline: &'a Timeline,
    service: &str,
    after_ns: u64,
) -> Option<(u64, &'a DaemonEvent)> {
    timeline
        .events
        .iter()
        .find(|(seen, e)| {
            e.kind == event_kind::READY && e.service.as_str() == service && *seen >= after_ns
        })
        .map(|(seen, e)| (*seen, e))
}

pub(super) fn restarts(
    scenario: &Scenario,
    timeline: &Timeline,
    before: &BTreeMap<String, u64>,
    after: &BTreeMap<String, u64>,
    status: &Option<serde_json::Value>,
    outcome: &mut Outcome,
) {
    let state = |service: &str| {
        status
            .as_ref()
            .and_then(|s| s["services"].as_array().cloned())
            .unwrap_or_default()
            .iter()
            .find(|r| r["name"] == service)
            .map(|r| r["state"].as_str().unwrap_or("").to_string())
            .unwrap_or_else(|| "absent".into())
    };
    for service in &scenario.check.restarted {
        let latencies: Vec<f64> = timeline
            .events
            .iter()
            .filter(|(_, e)| {
                e.kind == event_kind::READY && e.service.as_str() == service && e.value > 0
            })
            .map(|(_, e)| e.value as f64 / 1000.0)
            .collect();
        if before.get(service) == after.get(service) {
            outcome
                .failures
                .push(format!("{service} was not restarted (same pid)"));
        }
        if state(service) != "running" {
            outcome
                .failures
                .push(format!("{service} is {} at the end", state(service)));
        }
        if let Some(worst) = latencies.iter().copied().reduce(f64::max) {
            outcome
                .figures
                .push(format!("{service} restart {worst:.0} ms"));
        }
        outcome.restart_latencies_ms.extend(latencies);
    }
    for service in &scenario.check.failed {
        if state(service) != "failed" {
            outcome.failures.push(format!(
                "{service} is {} at the end, not failed",
                state(service)
            ));
        }
        let escalated = timeline
            .events
            .iter()
            .any(|(_, e)| e.kind == event_kind::ESCALATED);
        if !escalated {
            outcome.failures.push("no escalation event".into());
        }
        let last = timeline.truth.last().copied().unwrap_or_default();
        let moving = last.left_speed_mm_s.abs().max(last.right_speed_mm_s.abs());
        if moving > AT_REST_MM_S {
            outcome.failures.push(format!(
                "the robot still moves at {moving:.0} mm/s after the failure"
            ));
        }
        outcome
            .figures
            .push(format!("{service} failed, escalated, robot at rest"));
    }
    if scenario.check.failed.is_empty() {
        let down: Vec<String> = after
            .keys()
            .filter(|s| state(s) != "running")
            .cloned()
            .collect();
        if !down.is_empty() || after.is_empty() {
            outcome
                .failures
                .push(format!("not running at the end: {down:?}"));
        }
    }
}

pub(super) fn stops(
    scenario: &Scenario,
    timeline: &Timeline,
    taken: &[(String, u64)],
    outcome: &mut Outcome,
) {
    let Some(limit_ms) = scenario.check.robot_stops_within_ms else {
        return;
    };
    for (service, gone_ns) in taken {
        if !CONTROL_CHAIN.contains(&service.as_str()) {
            continue;
        }
        let back_ns = ready_after(timeline, service, *gone_ns).map(|(t, _)| t);
        let absent_ms = back_ns.map_or(f64::INFINITY, |b| (b - gone_ns) as f64 / 1e6);
        let stopped = timeline.truth.iter().find(|t| {
            t.header.published_ns >= *gone_ns
                && t.left_speed_mm_s.abs().max(t.right_speed_mm_s.abs()) < AT_REST_MM_S
        });
        let stop_ms = stopped.map(|t| (t.header.published_ns - gone_ns) as f64 / 1e6);
        match stop_ms {
            Some(ms) if ms <= absent_ms => {
                outcome.figures.push(format!("robot stopped {ms:.0} ms after {service} went"));
                if ms > limit_ms {
                    outcome.failures.push(format!(
                        "the robot stopped {ms:.0} ms after {service} went (limit {limit_ms} ms)"
                    ));
                }
            }
            _ if absent_ms <= limit_ms => outcome.figures.push(format!(
                "{service} back in {absent_ms:.0} ms, before a stop was due"
            )),
            _ => outcome.failures.push(format!(
                "{service} was gone {absent_ms:.0} ms and the robot did not stop within {limit_ms} ms"
            )),
        }
    }
}

pub(super) fn pose(
    scenario: &Scenario,
    timeline: &Timeline,
    taken: &[(String, u64)],
    outcome: &mut Outcome,
) {
    let Some(limit_m) = scenario.check.pose_continuous_m else {
        return;
    };
    let mut worst: Option<f64> = None;
    for (_, gone_ns) in taken.iter().filter(|(s, _)| s == "odometry") {
        let before = timeline
            .fused
            .iter()
            .rev()
            .find(|p| p.header.acquired_ns < *gone_ns && p.valid == 1);
        let after = timeline
            .fused
            .iter()
            .find(|p| p.header.acquired_ns > *gone_ns + 1_000_000 && p.valid == 1);
        let (Some(a), Some(b)) = (before, after) else {
            outcome
                .failures
                .push("no fused pose on both sides of the estimator's restart".into());
            continue;
        };
        let (Some(ta), Some(tb)) = (
            timeline.truth_at(a.header.acquired_ns),
            timeline.truth_at(b.header.acquired_ns),
        ) else {
            outcome.failures.push("no simulator truth".into());
            continue;
        };
        // The truth's displacement in the estimator's frame.
        let rotation = a.yaw_rad - ta.yaw_rad;
        let (dx, dy) = (tb.x_m - ta.x_m, tb.y_m - ta.y_m);
        let (ex, ey) = (
            dx * rotation.cos() - dy * rotation.sin(),
            dx * rotation.sin() + dy * rotation.cos(),
        );
        let error = ((b.x_m - a.x_m - ex).powi(2) + (b.y_m - a.y_m - ey).powi(2)).sqrt();
        worst = Some(worst.map_or(error, |w: f64| w.max(error)));
    }
    if let Some(error) = worst {
        outcome
            .figures
            .push(format!("pose continues within {:.1} mm", error * 1000.0));
        if error > limit_m {
            outcome.failures.push(format!(
                "the fused pose jumped {:.1} mm across the restart (limit {:.0} mm)",
                error * 1000.0,
                limit_m * 1000.0
            ));
        }
    } else if taken.iter().any(|(s, _)| s == "odometry") {
        outcome.failures.push("pose continuity not measured".into());
    }
}

pub(super) fn counters(scenario: &Scenario, timeline: &Timeline, outcome: &mut Outcome) {
    if scenario.check.link_lost {
        let up_again = timeline
            .sensors
            .is_some_and(|s| s.link_state == reckon_ipc_types::link_state::UP);
        if timeline.link_went_down && up_again {
            outcome.figures.push("link lost and up again".into());
        } else {
            outcome.failures.push(format!(
                "link went down: {}, up at the end: {up_again}",
                timeline.link_went_down
            ));
        }
    }
    if let Some(limit_m) = scenario.check.truth_error_max_m {
        let last = timeline.fused.iter().rev().find(|p| p.valid == 1);
        let truth = last.and_then(|p| timeline.truth_at(p.header.acquired_ns));
        match (last, truth) {
            (Some(p), Some(t)) => {
                let error = ((p.x_m - t.x_m).powi(2) + (p.y_m - t.y_m).powi(2)).sqrt();
                outcome.figures.push(format!(
                    "{:.1} mm from the truth after {:.2} m",
                    error * 1000.0,
                    p.odometer_m
                ));
                if error > limit_m {
                    outcome.failures.push(format!(
                        "the estimate is {:.1} mm from the truth (limit {:.0} mm)",
                        error * 1000.0,
                        limit_m * 1000.0
                    ));
                }
            }
            _ => outcome
                .failures
                .push("no fused pose or truth to compare".into()),
        }
    }
    for counter in &scenario.check.counters {
        let (first, last) = match counter {
            Counter::BadFrames => (
                timeline.first_sensors.map(|s| s.bad_frames),
                timeline.sensors.map(|s| s.bad_frames),
            ),
            Counter::GlitchesRejected => (
                timeline.first_fused.map(|p| u64::from(p.glitches_rejected)),
                timeline
                    .fused
                    .iter()
                    .map(|p| u64::from(p.glitches_rejected))
                    .max(),
            ),
            Counter::CompassRejected => (
                timeline.first_fused.map(|p| u64::from(p.compass_rejected)),
                timeline
                    .fused
                    .iter()
                    .map(|p| u64::from(p.compass_rejected))
                    .max(),
            ),
        };
        let grew = first.zip(last).map(|(a, b)| b.saturating_sub(a));
        match grew {
            Some(n) if n > 0 => outcome.figures.push(format!("{counter:?} +{n}")),
            _ => outcome
                .failures
                .push(format!("{counter:?} did not grow ({first:?} → {last:?})")),
        }
    }
}

pub(super) fn log(harness: &Harness, scenario: &Scenario, outcome: &mut Outcome) {
    let dir = match scenario.small_fs_kib {
        Some(_) => harness.dir.join("small-fs"),
        None => harness.mcap_dir(),
    };
    let files = crate::mcap_files(&dir, true);
    if files.is_empty() {
        outcome
            .failures
            .push(format!("no log file in {}", dir.display()));
        return;
    }
    let log = match harness.log_check(&files) {
        Ok(log) => log,
        Err(error) => {
            outcome.failures.push(error);
            return;
        }
    };
    outcome.figures.push(format!(
        "log {} samples, {} missing ({} recorded)",
        log.samples, log.missing, log.recorded
    ));
    if log.samples < scenario.check.log_min_samples {
        outcome.failures.push(format!(
            "the log holds {} samples, fewer than {}",
            log.samples, scenario.check.log_min_samples
        ));
    }
    match scenario.check.log_loss {
        LogLoss::None if log.missing > 0 => outcome.failures.push(format!(
            "log has sequence gaps: {} missing, unrecorded: {:?}",
            log.missing, log.unexplained
        )),
        LogLoss::Recorded if !log.unexplained.is_empty() => outcome.failures.push(format!(
            "log gaps the logger did not record: {:?}",
            log.unexplained
        )),
        _ => {}
    }
}

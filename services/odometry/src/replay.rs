//! Lock-step replay: recorded sensor and compass samples through a fresh estimator, each output
//! compared bit for bit with the pose recorded for the same input. Pure.
//!
//! Lock-step means the compass samples are fed in exactly the interleaving the live service
//! saw: before the sensor frame of a recorded pose, as many compass samples as that pose's
//! counters say were processed (accepted + rejected).

use crate::estimator::Estimator;
use reckon_ipc_types::layout::{Field, Layout, as_bytes};
use reckon_ipc_types::{Compass, Create2Sensors, Pose};
use std::collections::HashMap;

/// What was recorded.
#[derive(Debug, Default, Clone)]
pub struct Recording {
    /// `create2/sensors`, in order.
    pub sensors: Vec<Create2Sensors>,
    /// `compass/heading`, in order.
    pub compass: Vec<Compass>,
    /// `odometry/fused`, in order.
    pub fused: Vec<Pose>,
    /// `odometry/dead_reckoning`, in order.
    pub dead_reckoning: Vec<Pose>,
}

/// The first output that is not bit-identical.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// `odometry/fused` or `odometry/dead_reckoning`.
    pub topic: &'static str,
    /// Sequence number of the recorded pose.
    pub sequence: u64,
    /// Its acquisition time [ns].
    pub acquired_ns: u64,
    /// Index of the sensor frame among those replayed.
    pub frame: usize,
    /// The first field that differs.
    pub field: &'static str,
    /// Recorded value, as text.
    pub recorded: String,
    /// Replayed value, as text.
    pub replayed: String,
}

/// The outcome of a replay.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Sensor frames fed.
    pub frames: usize,
    /// Compass samples fed.
    pub compass: usize,
    /// Poses compared (both topics).
    pub compared: usize,
    /// Frames with no recorded pose to compare with.
    pub unmatched: usize,
    /// The first difference, if any.
    pub difference: Option<Difference>,
}

/// Replays `recording` through `estimator` (fresh, as the service starts). Which compass
/// sample the live estimator saw first is only known to ±2 (samples published while it
/// started): each candidate is tried and the best replay (bit-identical, else the latest first
/// difference) is returned.
pub fn replay(estimator: Estimator, recording: &Recording) -> Outcome {
    let mut best: Option<Outcome> = None;
    for shift in [0i64, -1, 1, -2, 2] {
        let outcome = replay_from(estimator, recording, shift);
        if outcome.difference.is_none() {
            return outcome;
        }
        let further = |o: &Outcome| o.difference.as_ref().map_or(usize::MAX, |d| d.frame);
        if best.as_ref().is_none_or(|b| further(&outcome) > further(b)) {
            best = Some(outcome);
        }
    }
    best.unwrap_or_else(|| replay_from(estimator, recording, 0))
}

fn replay_from(mut estimator: Estimator, recording: &Recording, compass_shift: i64) -> Outcome {
    let by_time = |poses: &[Pose]| -> HashMap<u64, Pose> {
        poses.iter().map(|p| (p.header.acquired_ns, *p)).collect()
    };
    let fused = by_time(&recording.fused);
    let dead_reckoning = by_time(&recording.dead_reckoning);
    let mut outcome = Outcome {
        frames: 0,
        compass: 0,
        compared: 0,
        unmatched: 0,
        difference: None,
    };
    // The live estimator may have started after the recording did: begin with the frame of its
    // first pose (its baseline, which already yields a pose), and with the compass samples that
    // pose had counted (the latest ones published before it).
    let (first_frame, compass_start) = match recording.fused.first() {
        Some(first) => {
            let frame = recording
                .sensors
                .iter()
                .position(|s| s.header.acquired_ns == first.header.acquired_ns)
                .unwrap_or(0);
            let counted = (first.compass_accepted + first.compass_rejected) as usize;
            let before = recording
                .compass
                .iter()
                .filter(|c| c.header.published_ns < first.header.published_ns)
                .count();
            let start = before as i64 - counted as i64 + compass_shift;
            (
                frame,
                start.clamp(0, recording.compass.len() as i64) as usize,
            )
        }
        None => (0, 0),
    };
    let mut next_compass = compass_start;
    for (frame, sample) in recording.sensors.iter().enumerate().skip(first_frame) {
        let recorded = fused.get(&sample.header.acquired_ns);
        // Feed the compass samples the live estimator had seen by this frame: the recorded
        // pose's counters; without one, those published before the frame.
        let compass_due = match recorded {
            Some(pose) => compass_start + (pose.compass_accepted + pose.compass_rejected) as usize,
            None => {
                next_compass
                    + recording.compass[next_compass.min(recording.compass.len())..]
                        .iter()
                        .take_while(|c| c.header.published_ns <= sample.header.published_ns)
                        .count()
            }
        };
        while next_compass < compass_due.min(recording.compass.len()) {
            estimator.on_compass(&recording.compass[next_compass]);
            next_compass += 1;
            outcome.compass += 1;
        }
        outcome.frames += 1;
        let Some(mut estimates) = estimator.on_sensors(sample) else {
            continue;
        };
        // The service publishes both stamped with the input's acquisition time.
        estimates.fused.header.acquired_ns = sample.header.acquired_ns;
        estimates.dead_reckoning.header.acquired_ns = sample.header.acquired_ns;
        let pairs = [
            ("odometry/fused", recorded, estimates.fused),
            (
                "odometry/dead_reckoning",
                dead_reckoning.get(&sample.header.acquired_ns),
                estimates.dead_reckoning,
            ),
        ];
        for (topic, recorded, replayed) in pairs {
            let Some(recorded) = recorded else {
                outcome.unmatched += 1;
                continue;
            };
            outcome.compared += 1;
            if let Some((field, recorded_text, replayed_text)) =
                first_difference(recorded, &replayed)
            {
                outcome.difference = Some(Difference {
                    topic,
                    sequence: recorded.header.sequence,
                    acquired_ns: recorded.header.acquired_ns,
                    frame,
                    field,
                    recorded: recorded_text,
                    replayed: replayed_text,
                });
                return outcome;
            }
        }
    }
    outcome
}

/// The first field (other than the header's sequence and publish time, which the publisher
/// stamps) whose bytes differ.
fn first_difference(recorded: &Pose, replayed: &Pose) -> Option<(&'static str, String, String)> {
    if recorded.header.acquired_ns != replayed.header.acquired_ns {
        return Some((
            "header.acquired_ns",
            recorded.header.acquired_ns.to_string(),
            replayed.header.acquired_ns.to_string(),
        ));
    }
    let (a, b) = (as_bytes(recorded), as_bytes(replayed));
    Pose::FIELDS
        .iter()
        .filter(|f| f.name != "header")
        .find(|f| a[f.offset..f.offset + f.size] != b[f.offset..f.offset + f.size])
        .map(|f| (f.name, show(f, a), show(f, b)))
}

fn show(field: &Field, bytes: &[u8]) -> String {
    let raw = &bytes[field.offset..field.offset + field.size];
    match raw.len() {
        8 => {
            let value = f64::from_le_bytes(raw.try_into().unwrap_or([0; 8]));
            format!("{value:e} (bits {:#018x})", value.to_bits())
        }
        4 => u32::from_le_bytes(raw.try_into().unwrap_or([0; 4])).to_string(),
        _ => format!("{raw:02x?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reckon_ipc_types::{SampleHeader, link_state};

    fn frame(i: u64, left: u16, right: u16) -> Create2Sensors {
        Create2Sensors {
            header: SampleHeader {
                sequence: i,
                acquired_ns: 1_000_000_000 + i * 15_000_000,
                published_ns: 1_000_050_000 + i * 15_000_000,
            },
            left_encoder_counts: left,
            right_encoder_counts: right,
            requested_left_mm_s: 100,
            requested_right_mm_s: 110,
            link_state: link_state::UP,
            ..Create2Sensors::default()
        }
    }

    /// Records what a live estimator would: inputs and its outputs.
    fn live_run() -> Recording {
        let mut live = Estimator::default();
        let mut recording = Recording::default();
        for i in 0..400u64 {
            if i % 5 == 2 {
                let compass = Compass {
                    header: SampleHeader {
                        sequence: i,
                        acquired_ns: 1_000_000_000 + i * 15_000_000 - 5_000_000,
                        published_ns: 1_000_000_000 + i * 15_000_000 - 4_000_000,
                    },
                    yaw_rad: 0.002 * i as f64,
                    yaw_variance_rad2: 0.001,
                    field_norm_ratio: 1.0,
                    valid: 1,
                    ..Compass::default()
                };
                live.on_compass(&compass);
                recording.compass.push(compass);
            }
            let sample = frame(i, (i * 7) as u16, (i * 8) as u16);
            if let Some(mut estimates) = live.on_sensors(&sample) {
                for pose in [&mut estimates.fused, &mut estimates.dead_reckoning] {
                    pose.header.acquired_ns = sample.header.acquired_ns;
                    pose.header.published_ns = sample.header.published_ns + 20_000;
                }
                recording.fused.push(estimates.fused);
                recording.dead_reckoning.push(estimates.dead_reckoning);
            }
            recording.sensors.push(sample);
        }
        recording
    }

    #[test]
    fn a_replay_of_a_recording_is_bit_identical() {
        let recording = live_run();
        let outcome = replay(Estimator::default(), &recording);
        assert_eq!(outcome.difference, None);
        assert_eq!(outcome.frames, 400);
        assert_eq!(outcome.compass, 80);
        assert!(outcome.compared >= 2 * 399, "{outcome:?}");
    }

    #[test]
    fn a_recording_that_began_before_the_estimator_replays_from_its_first_pose() {
        let live = live_run();
        // The recording holds 30 frames and some compass samples the estimator never saw.
        let mut early = Recording::default();
        for i in 0..30u64 {
            early.sensors.push(frame(1000 + i, 0, 0));
            early.compass.push(Compass {
                header: SampleHeader {
                    published_ns: i,
                    ..SampleHeader::default()
                },
                valid: 1,
                yaw_rad: 1.0,
                field_norm_ratio: 1.0,
                ..Compass::default()
            });
        }
        early
            .sensors
            .iter_mut()
            .for_each(|s| s.header.acquired_ns -= 600_000_000);
        early.sensors.extend(live.sensors.iter().copied());
        early.compass.extend(live.compass.iter().copied());
        early.fused = live.fused.clone();
        early.dead_reckoning = live.dead_reckoning.clone();
        let outcome = replay(Estimator::default(), &early);
        assert_eq!(outcome.difference, None, "{outcome:?}");
        assert_eq!(outcome.frames, 400);
    }

    #[test]
    fn the_first_difference_is_named() {
        let mut recording = live_run();
        recording.fused[100].x_m += 1e-12;
        let outcome = replay(Estimator::default(), &recording);
        let difference = outcome.difference.expect("a difference");
        assert_eq!(difference.topic, "odometry/fused");
        assert_eq!(difference.field, "x_m");
        assert_eq!(difference.sequence, recording.fused[100].header.sequence);
    }
}

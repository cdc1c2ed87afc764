//! The UMBmark square (Borenstein and Feng): four straight legs of one length, each followed by
//! a 90° turn in place, all clockwise or all counter-clockwise, steered by the pose it is fed.
//! Pure: fed poses and times, it says which setpoint to send; `reckon calibrate odometry`
//! drives it on the live stack and `reckon-bench calibration` in the offline simulator.

use reckon_ipc_types::constants::wrap_angle;
use reckon_ipc_types::{HeadingSetpoint, Pose, setpoint_mode};

/// The robot stands still this long between a leg and a turn [ns], so that motor lag does not
/// couple them.
const PAUSE_NS: u64 = 500_000_000;
/// A turn is done when within this of its heading [rad] …
const TURN_DONE_RAD: f64 = 0.5 * core::f64::consts::PI / 180.0;
/// … turning slower than this [rad/s] …
const TURN_DONE_RATE_RAD_S: f64 = 0.05;
/// … for this long [ns].
const TURN_SETTLE_NS: u64 = 300_000_000;
/// A turn that has not settled after this long fails [ns].
const TURN_TIMEOUT_NS: u64 = 30_000_000_000;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Start,
    Straight,
    PauseBeforeTurn,
    Turn,
    PauseAfterTurn,
    Done,
}

/// What to do after a pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Step {
    /// Publish this setpoint (its deadline is set from the `now_ns` given).
    Send(HeadingSetpoint),
    /// Keep going.
    Wait,
    /// The square is finished; the robot was told to stop.
    Done,
    /// A turn did not settle within 30 s (the robot was told to stop).
    TurnTimedOut,
}

/// One square.
#[derive(Debug, Clone, Copy)]
pub struct Square {
    side_m: f64,
    speed_mm_s: f64,
    turn_rad: f64,
    leg: u8,
    phase: Phase,
    heading_rad: f64,
    leg_start_m: (f64, f64),
    since_ns: u64,
    settled_since_ns: Option<u64>,
}

impl Square {
    /// A square of `side_m` at `speed_mm_s`, counter-clockwise (left turns) or clockwise.
    pub fn new(side_m: f64, speed_mm_s: f64, counter_clockwise: bool) -> Self {
        let quarter = core::f64::consts::FRAC_PI_2;
        Self {
            side_m: side_m.abs(),
            speed_mm_s: speed_mm_s.abs(),
            turn_rad: if counter_clockwise { quarter } else { -quarter },
            leg: 0,
            phase: Phase::Start,
            heading_rad: 0.0,
            leg_start_m: (0.0, 0.0),
            since_ns: 0,
            settled_since_ns: None,
        }
    }

    /// Legs finished (0–4) and what the robot does now.
    pub fn progress(&self) -> (u8, &'static str) {
        let doing = match self.phase {
            Phase::Start => "starting",
            Phase::Straight => "straight",
            Phase::PauseBeforeTurn | Phase::PauseAfterTurn => "pausing",
            Phase::Turn => "turning",
            Phase::Done => "done",
        };
        (self.leg, doing)
    }

    fn setpoint(mode: u8, yaw_rad: f64, speed_mm_s: f64, deadline_ns: u64) -> Step {
        Step::Send(HeadingSetpoint {
            mode,
            yaw_rad,
            speed_mm_s,
            deadline_ns,
            ..HeadingSetpoint::default()
        })
    }

    fn straight(&mut self, pose: &Pose, now_ns: u64) -> Step {
        self.phase = Phase::Straight;
        self.leg_start_m = (pose.x_m, pose.y_m);
        // Twice the leg's time and 2 s more: a dead tool stops the robot soon.
        let leg_ns = (2.0 * self.side_m * 1000.0 / self.speed_mm_s.max(1.0) * 1e9) as u64;
        Self::setpoint(
            setpoint_mode::HOLD_HEADING,
            self.heading_rad,
            self.speed_mm_s,
            now_ns + leg_ns + 2_000_000_000,
        )
    }

    fn stop(&mut self, next: Phase, now_ns: u64) -> Step {
        self.phase = next;
        self.since_ns = now_ns;
        Self::setpoint(setpoint_mode::STOP, 0.0, 0.0, now_ns + 1_000_000_000)
    }

    /// The next step after `pose` at `now_ns` (CLOCK_MONOTONIC).
    pub fn step(&mut self, pose: &Pose, now_ns: u64) -> Step {
        match self.phase {
            Phase::Start => {
                self.heading_rad = pose.yaw_rad;
                self.straight(pose, now_ns)
            }
            Phase::Straight => {
                let (dx, dy) = (pose.x_m - self.leg_start_m.0, pose.y_m - self.leg_start_m.1);
                if dx.hypot(dy) >= self.side_m {
                    self.stop(Phase::PauseBeforeTurn, now_ns)
                } else {
                    Step::Wait
                }
            }
            Phase::PauseBeforeTurn if now_ns.saturating_sub(self.since_ns) >= PAUSE_NS => {
                self.heading_rad = wrap_angle(self.heading_rad + self.turn_rad);
                self.phase = Phase::Turn;
                self.since_ns = now_ns;
                self.settled_since_ns = None;
                Self::setpoint(
                    setpoint_mode::TURN_IN_PLACE,
                    self.heading_rad,
                    0.0,
                    now_ns + TURN_TIMEOUT_NS,
                )
            }
            Phase::Turn => {
                let error = wrap_angle(self.heading_rad - pose.yaw_rad);
                if error.abs() < TURN_DONE_RAD && pose.yaw_rate_rad_s.abs() < TURN_DONE_RATE_RAD_S {
                    let since = *self.settled_since_ns.get_or_insert(now_ns);
                    if now_ns.saturating_sub(since) >= TURN_SETTLE_NS {
                        return self.stop(Phase::PauseAfterTurn, now_ns);
                    }
                } else {
                    self.settled_since_ns = None;
                }
                if now_ns.saturating_sub(self.since_ns) > TURN_TIMEOUT_NS {
                    let _ = self.stop(Phase::Done, now_ns);
                    return Step::TurnTimedOut;
                }
                Step::Wait
            }
            Phase::PauseAfterTurn if now_ns.saturating_sub(self.since_ns) >= PAUSE_NS => {
                self.leg += 1;
                if self.leg >= 4 {
                    self.phase = Phase::Done;
                    Step::Done
                } else {
                    self.straight(pose, now_ns)
                }
            }
            Phase::PauseBeforeTurn | Phase::PauseAfterTurn => Step::Wait,
            Phase::Done => Step::Done,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A perfect robot: follows each setpoint exactly, one pose every 15 ms.
    fn drive(counter_clockwise: bool) -> (Pose, Vec<u8>) {
        let mut square = Square::new(1.0, 200.0, counter_clockwise);
        let mut pose = Pose {
            valid: 1,
            ..Pose::default()
        };
        let mut setpoint = HeadingSetpoint::default();
        let mut modes = Vec::new();
        for step in 0..100_000u64 {
            let now = step * 15_000_000;
            match square.step(&pose, now) {
                Step::Send(s) => {
                    assert!(s.deadline_ns > now);
                    modes.push(s.mode);
                    setpoint = s;
                }
                Step::Wait => {}
                Step::Done => return (pose, modes),
                Step::TurnTimedOut => panic!("timed out"),
            }
            pose.yaw_rate_rad_s = 0.0;
            match setpoint.mode {
                setpoint_mode::HOLD_HEADING => {
                    let ds = setpoint.speed_mm_s * 0.015 / 1000.0;
                    pose.x_m += ds * setpoint.yaw_rad.cos();
                    pose.y_m += ds * setpoint.yaw_rad.sin();
                    pose.yaw_rad = setpoint.yaw_rad;
                }
                setpoint_mode::TURN_IN_PLACE => {
                    let error = wrap_angle(setpoint.yaw_rad - pose.yaw_rad);
                    let turn = error.clamp(-0.02, 0.02);
                    pose.yaw_rad = wrap_angle(pose.yaw_rad + turn);
                    pose.yaw_rate_rad_s = turn / 0.015;
                }
                _ => {}
            }
        }
        panic!("the square never finished");
    }

    #[test]
    fn four_legs_and_four_turns_return_to_the_start_facing_the_same_way() {
        for counter_clockwise in [false, true] {
            let (end, modes) = drive(counter_clockwise);
            assert!(end.x_m.hypot(end.y_m) < 0.02, "{end:?}");
            assert!(end.yaw_rad.abs() < 0.01, "{end:?}");
            use setpoint_mode::{HOLD_HEADING, STOP, TURN_IN_PLACE};
            let leg = [HOLD_HEADING, STOP, TURN_IN_PLACE, STOP];
            assert_eq!(modes, leg.repeat(4));
        }
    }

    #[test]
    fn the_first_turn_goes_the_chosen_way() {
        let mut square = Square::new(0.1, 100.0, false);
        let mut pose = Pose::default();
        let _ = square.step(&pose, 0);
        pose.x_m = 0.2;
        let _ = square.step(&pose, 15_000_000);
        match square.step(&pose, 1_000_000_000) {
            Step::Send(s) => {
                assert_eq!(s.mode, setpoint_mode::TURN_IN_PLACE);
                assert!((s.yaw_rad + core::f64::consts::FRAC_PI_2).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
    }
}

//! What the controller does with a setpoint, fed poses, setpoints and times.

use crate::pid::{HeadingPid, PidGains, wheel_speeds, wrap_angle};
use reckon_ipc_types::command::{SetpointRefusal, check_setpoint};
use reckon_ipc_types::constants::{MAX_WHEEL_SPEED_MM_S, WHEEL_SPEED_STEP_MM_S};
use reckon_ipc_types::{HeadingSetpoint, Pose, setpoint_mode};

/// Why the controller commands a stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// No setpoint yet, or a stop setpoint.
    Idle,
    /// The setpoint's deadline passed.
    Expired,
    /// The pose is older than the staleness limit.
    StalePose,
    /// The pose is flagged invalid.
    InvalidPose,
    /// A turn in place reached its heading.
    TurnDone,
}

/// Tolerance of a finished turn [rad].
pub const TURN_TOLERANCE_RAD: f64 = 0.5 * core::f64::consts::PI / 180.0;

/// The controller.
#[derive(Debug, Clone, Copy, Default)]
pub struct Controller {
    /// Gains.
    pub gains: PidGains,
    /// The PID.
    pub pid: HeadingPid,
    /// The setpoint being followed.
    pub setpoint: Option<HeadingSetpoint>,
    /// Last pose time [ns] (its acquisition time).
    pub last_pose_ns: u64,
    /// A turn in place has been inside its tolerance since [ns].
    pub settled_since_ns: Option<u64>,
    /// Setpoints refused by [`check_setpoint`] (each one stopped the robot).
    pub refused_setpoints: u64,
}

impl Controller {
    /// A new setpoint replaces the old one.
    ///
    /// A setpoint that fails [`check_setpoint`] (a NaN heading, an unknown mode: whoever let
    /// it through, the bridge checks too) is refused: the robot stops and it is counted.
    pub fn on_setpoint(&mut self, setpoint: &HeadingSetpoint) -> Result<(), SetpointRefusal> {
        if let Err(refusal) = check_setpoint(setpoint) {
            self.refused_setpoints += 1;
            self.setpoint = None;
            self.settled_since_ns = None;
            self.pid.reset();
            return Err(refusal);
        }
        let mode_changed = self.setpoint.is_none_or(|s| s.mode != setpoint.mode);
        if mode_changed {
            self.pid.reset();
        }
        self.setpoint = Some(*setpoint);
        self.settled_since_ns = None;
        Ok(())
    }

    /// Wheel speeds for `pose` at `now_ns`, or why the robot must stop.
    pub fn on_pose(&mut self, pose: &Pose, now_ns: u64) -> Result<(i16, i16), StopReason> {
        let dt_s = if self.last_pose_ns == 0 {
            0.015
        } else {
            pose.header.acquired_ns.saturating_sub(self.last_pose_ns) as f64 * 1e-9
        };
        self.last_pose_ns = pose.header.acquired_ns;
        if pose.valid != 1 {
            self.pid.reset();
            return Err(StopReason::InvalidPose);
        }
        let Some(setpoint) = self.setpoint else {
            return Err(StopReason::Idle);
        };
        if setpoint.deadline_ns != 0 && now_ns > setpoint.deadline_ns {
            self.setpoint = None;
            self.pid.reset();
            return Err(StopReason::Expired);
        }
        match setpoint.mode {
            setpoint_mode::HOLD_HEADING => {
                let yaw_rate = self
                    .pid
                    .step(&self.gains, setpoint.yaw_rad, pose.yaw_rad, dt_s);
                Ok(wheel_speeds(setpoint.speed_mm_s, yaw_rate))
            }
            setpoint_mode::TURN_IN_PLACE => {
                let error = wrap_angle(setpoint.yaw_rad - pose.yaw_rad);
                if error.abs() < TURN_TOLERANCE_RAD && pose.yaw_rate_rad_s.abs() < 0.05 {
                    let since = *self.settled_since_ns.get_or_insert(now_ns);
                    if now_ns.saturating_sub(since) > 300_000_000 {
                        self.setpoint = None;
                        self.pid.reset();
                        return Err(StopReason::TurnDone);
                    }
                } else {
                    self.settled_since_ns = None;
                }
                let yaw_rate = self
                    .pid
                    .step(&self.gains, setpoint.yaw_rad, pose.yaw_rad, dt_s);
                let (left, right) = wheel_speeds(0.0, yaw_rate);
                // The Create's speed controller rounds to ~28.5 mm/s steps: a turn that is still
                // outside its tolerance but asks for less than half a step would stand still in
                // that dead band until the integral grew. Ask for one step instead.
                let half_step = (0.5 * WHEEL_SPEED_STEP_MM_S) as i16;
                if error.abs() >= TURN_TOLERANCE_RAD && right.abs() <= half_step {
                    let step = WHEEL_SPEED_STEP_MM_S.ceil() as i16;
                    let step = if error > 0.0 { step } else { -step };
                    return Ok((-step, step));
                }
                Ok((left, right))
            }
            setpoint_mode::SPIN => {
                self.pid.reset();
                let speed = setpoint.speed_mm_s.clamp(
                    -f64::from(MAX_WHEEL_SPEED_MM_S),
                    f64::from(MAX_WHEEL_SPEED_MM_S),
                ) as i16;
                Ok((-speed, speed))
            }
            _ => {
                self.pid.reset();
                Err(StopReason::Idle)
            }
        }
    }

    /// Called when no pose arrived within the staleness limit.
    pub fn on_stale_pose(&mut self) -> StopReason {
        self.pid.reset();
        StopReason::StalePose
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(acquired_ns: u64) -> Pose {
        Pose {
            header: reckon_ipc_types::SampleHeader {
                acquired_ns,
                ..Default::default()
            },
            valid: 1,
            ..Pose::default()
        }
    }

    #[test]
    fn a_spin_turns_the_wheels_opposite_until_its_deadline() {
        let mut controller = Controller::default();
        controller
            .on_setpoint(&HeadingSetpoint {
                mode: setpoint_mode::SPIN,
                speed_mm_s: 60.0,
                deadline_ns: 1_000_000_000,
                ..HeadingSetpoint::default()
            })
            .expect("a valid setpoint");
        assert_eq!(controller.on_pose(&pose(10), 10), Ok((-60, 60)));
        assert_eq!(
            controller.on_pose(&pose(2_000_000_000), 2_000_000_000),
            Err(StopReason::Expired)
        );
        controller
            .on_setpoint(&HeadingSetpoint {
                mode: setpoint_mode::SPIN,
                speed_mm_s: -500.0,
                ..HeadingSetpoint::default()
            })
            .expect("a valid setpoint");
        assert_eq!(
            controller.on_pose(&pose(2_100_000_000), 2_100_000_000),
            Ok((500, -500)),
            "the Create's limit"
        );
    }

    #[test]
    fn a_setpoint_out_of_range_or_not_finite_is_refused_and_stops_the_robot() {
        let mut controller = Controller::default();
        let spin = |speed_mm_s: f64, yaw_rad: f64| HeadingSetpoint {
            mode: setpoint_mode::SPIN,
            speed_mm_s,
            yaw_rad,
            ..HeadingSetpoint::default()
        };
        controller.on_setpoint(&spin(200.0, 0.0)).unwrap();
        assert!(controller.on_pose(&pose(10), 10).is_ok());
        assert_eq!(
            controller.on_setpoint(&spin(-900.0, 0.0)),
            Err(SetpointRefusal::SpeedOutOfRange)
        );
        assert_eq!(controller.on_pose(&pose(20), 20), Err(StopReason::Idle));
        assert_eq!(
            controller.on_setpoint(&spin(100.0, f64::NAN)),
            Err(SetpointRefusal::NonFiniteYaw)
        );
        assert_eq!(controller.refused_setpoints, 2);
        assert_eq!(controller.on_pose(&pose(30), 30), Err(StopReason::Idle));
    }

    #[test]
    fn a_turn_just_outside_its_tolerance_asks_for_one_speed_step_not_a_dead_band_zero() {
        let mut controller = Controller::default();
        controller
            .on_setpoint(&HeadingSetpoint {
                mode: setpoint_mode::TURN_IN_PLACE,
                yaw_rad: 0.8f64.to_radians(),
                ..HeadingSetpoint::default()
            })
            .expect("a valid setpoint");
        // 0.8° short: the PID alone asks for a few mm/s, which the Create rounds to zero.
        assert_eq!(
            controller.on_pose(&pose(15_000_000), 15_000_000),
            Ok((-29, 29))
        );
        let mut past = pose(30_000_000);
        past.yaw_rad = 1.6f64.to_radians();
        assert_eq!(controller.on_pose(&past, 30_000_000), Ok((29, -29)));
        // Inside the tolerance: no push.
        let mut close = pose(45_000_000);
        close.yaw_rad = 0.6f64.to_radians();
        let (left, right) = controller.on_pose(&close, 45_000_000).unwrap();
        assert!(left.abs() < 29 && right.abs() < 29, "{left} {right}");
    }

    mod properties {
        //! Arbitrary setpoints and poses (NaN, ±inf, ±1e308, any mode and deadline, time going
        //! backwards): never a panic, wheel speeds always within the Create's limits.
        use super::*;
        use proptest::prelude::*;
        use reckon_ipc_types::constants::MAX_WHEEL_SPEED_MM_S;
        use reckon_ipc_types::hostile::f64_around;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(100_000))]

            #[test]
            fn the_controller_never_panics_and_commands_within_limits(
                mode in 0u8..6,
                yaw in f64_around(-4.0, 4.0),
                speed in f64_around(-4.0, 4.0),
                deadline in prop_oneof![Just(0u64), any::<u64>()],
                poses in proptest::collection::vec((f64_around(-4.0, 4.0), f64_around(-4.0, 4.0), any::<u64>(), 0u8..3), 1..5),
            ) {
                let mut controller = Controller::default();
                let taken = controller.on_setpoint(&HeadingSetpoint {
                    mode,
                    yaw_rad: yaw,
                    speed_mm_s: speed,
                    deadline_ns: deadline,
                    ..HeadingSetpoint::default()
                });
                // A refused setpoint leaves the robot stopped.
                prop_assert!(taken.is_ok() || controller.setpoint.is_none());
                for (pose_yaw, yaw_rate, now, valid) in poses {
                    let mut pose = Pose { yaw_rad: pose_yaw, yaw_rate_rad_s: yaw_rate, valid, ..Pose::default() };
                    pose.header.acquired_ns = now;
                    if let Ok((left, right)) = controller.on_pose(&pose, now) {
                        prop_assert!(left.abs() <= MAX_WHEEL_SPEED_MM_S && right.abs() <= MAX_WHEEL_SPEED_MM_S);
                    }
                }
            }
        }
    }
}

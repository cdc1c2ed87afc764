//! The one check of a setpoint that came from outside the robot's own processes (a Zenoh
//! ground station, a Foxglove client): every number finite and in range, a known mode. The
//! processes that take commands from the network call it before anything is published.

use crate::constants::MAX_WHEEL_SPEED_MM_S;
use crate::{HeadingSetpoint, setpoint_mode};

/// A heading beyond this many radians is refused (the controller wraps any finite heading,
/// but nobody means to ask for sixteen turns).
pub const MAX_SETPOINT_YAW_RAD: f64 = 32.0 * core::f64::consts::PI;

/// Why a setpoint from outside was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SetpointRefusal {
    /// `yaw_rad` is NaN or infinite.
    NonFiniteYaw,
    /// `|yaw_rad|` is above [`MAX_SETPOINT_YAW_RAD`].
    YawOutOfRange,
    /// `speed_mm_s` is NaN or infinite.
    NonFiniteSpeed,
    /// `|speed_mm_s|` is above the wheels' limit.
    SpeedOutOfRange,
    /// `mode` is none of [`setpoint_mode`].
    UnknownMode,
    /// The bytes are not one setpoint (wrong size, bad encoding).
    Malformed,
    /// The receiver does not take commands (its configuration says so).
    CommandsOff,
    /// More setpoints than the receiver's rate limit.
    RateLimited,
    /// The sender may not command (an observer, a robot, not in the fleet).
    NotAnOperator,
}

impl SetpointRefusal {
    /// Every reason, for counters and tables.
    pub const ALL: [SetpointRefusal; 9] = [
        Self::NonFiniteYaw,
        Self::YawOutOfRange,
        Self::NonFiniteSpeed,
        Self::SpeedOutOfRange,
        Self::UnknownMode,
        Self::Malformed,
        Self::CommandsOff,
        Self::RateLimited,
        Self::NotAnOperator,
    ];

    /// A short name, for counters (`non-finite-yaw`, …).
    pub fn name(self) -> &'static str {
        match self {
            Self::NonFiniteYaw => "non-finite-yaw",
            Self::YawOutOfRange => "yaw-out-of-range",
            Self::NonFiniteSpeed => "non-finite-speed",
            Self::SpeedOutOfRange => "speed-out-of-range",
            Self::UnknownMode => "unknown-mode",
            Self::Malformed => "malformed",
            Self::CommandsOff => "commands-off",
            Self::RateLimited => "rate-limited",
            Self::NotAnOperator => "not-an-operator",
        }
    }
}

impl core::fmt::Display for SetpointRefusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let limit = MAX_WHEEL_SPEED_MM_S;
        let text = match self {
            Self::NonFiniteYaw => "yaw_rad is not a finite number".to_string(),
            Self::YawOutOfRange => format!("|yaw_rad| is above {MAX_SETPOINT_YAW_RAD:.1}"),
            Self::NonFiniteSpeed => "speed_mm_s is not a finite number".to_string(),
            Self::SpeedOutOfRange => format!("speed_mm_s is outside ±{limit} mm/s"),
            Self::UnknownMode => {
                "mode is not stop (0), hold-heading (1), turn-in-place (2) or spin (3)".to_string()
            }
            Self::Malformed => "not one reckon.HeadingSetpoint".to_string(),
            Self::CommandsOff => "this receiver takes no commands".to_string(),
            Self::RateLimited => "too many setpoints (rate limit)".to_string(),
            Self::NotAnOperator => "the sender is not an operator of the fleet".to_string(),
        };
        f.write_str(&text)
    }
}

/// Checks the values of `setpoint`: the mode first, then the heading, then the speed.
pub fn check_setpoint(setpoint: &HeadingSetpoint) -> Result<(), SetpointRefusal> {
    if !matches!(
        setpoint.mode,
        setpoint_mode::STOP
            | setpoint_mode::HOLD_HEADING
            | setpoint_mode::TURN_IN_PLACE
            | setpoint_mode::SPIN
    ) {
        return Err(SetpointRefusal::UnknownMode);
    }
    if !setpoint.yaw_rad.is_finite() {
        return Err(SetpointRefusal::NonFiniteYaw);
    }
    if setpoint.yaw_rad.abs() > MAX_SETPOINT_YAW_RAD {
        return Err(SetpointRefusal::YawOutOfRange);
    }
    if !setpoint.speed_mm_s.is_finite() {
        return Err(SetpointRefusal::NonFiniteSpeed);
    }
    if setpoint.speed_mm_s.abs() > f64::from(MAX_WHEEL_SPEED_MM_S) {
        return Err(SetpointRefusal::SpeedOutOfRange);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setpoint(mode: u8, yaw_rad: f64, speed_mm_s: f64) -> HeadingSetpoint {
        HeadingSetpoint {
            mode,
            yaw_rad,
            speed_mm_s,
            ..HeadingSetpoint::default()
        }
    }

    #[test]
    fn accepts_every_known_mode_within_range() {
        for mode in 0..=3 {
            assert_eq!(check_setpoint(&setpoint(mode, 1.5, -500.0)), Ok(()));
        }
        assert_eq!(
            check_setpoint(&setpoint(1, -MAX_SETPOINT_YAW_RAD, 0.0)),
            Ok(())
        );
    }

    #[test]
    fn refuses_non_finite_and_out_of_range_values() {
        use SetpointRefusal::*;
        let cases = [
            (setpoint(1, f64::NAN, 0.0), NonFiniteYaw),
            (setpoint(1, f64::INFINITY, 0.0), NonFiniteYaw),
            (setpoint(1, f64::NEG_INFINITY, 0.0), NonFiniteYaw),
            (setpoint(1, 1e308, 0.0), YawOutOfRange),
            (setpoint(1, 0.0, f64::NAN), NonFiniteSpeed),
            (setpoint(3, 0.0, f64::INFINITY), NonFiniteSpeed),
            (setpoint(1, 0.0, 500.5), SpeedOutOfRange),
            (setpoint(1, 0.0, -1e9), SpeedOutOfRange),
            (setpoint(4, 0.0, 0.0), UnknownMode),
            (setpoint(255, f64::NAN, f64::NAN), UnknownMode),
        ];
        for (input, reason) in cases {
            assert_eq!(check_setpoint(&input), Err(reason), "{input:?}");
        }
    }

    #[test]
    fn every_reason_has_a_distinct_name() {
        let mut names: Vec<_> = SetpointRefusal::ALL.iter().map(|r| r.name()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), SetpointRefusal::ALL.len());
    }
}

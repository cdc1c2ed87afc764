//! Heading PID: error wrapped to (−π, π], derivative on the measurement (no derivative kick on
//! a setpoint step), conditional-integration anti-windup, output and rate limits.

use reckon_ipc_types::constants::{MAX_WHEEL_SPEED_MM_S, WHEEL_BASE_MM};

pub use reckon_ipc_types::constants::wrap_angle;

/// Gains and limits: the `[pid]` table, checked in `reckon-config`.
pub use reckon_config::pid::PidGains;

/// The controller's state (explicit, so a restart could resume it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct HeadingPid {
    /// Integral of the error [rad·s].
    pub integral: f64,
    /// Last measurement [rad], for the derivative.
    pub last_measurement_rad: Option<f64>,
    /// Last output [rad/s], for the rate limit.
    pub last_output_rad_s: f64,
}

impl HeadingPid {
    /// Forgets the integral and history (new setpoint mode, or after a stop).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// One step: the yaw rate [rad/s] that steers `measurement_rad` toward `setpoint_rad`.
    pub fn step(
        &mut self,
        gains: &PidGains,
        setpoint_rad: f64,
        measurement_rad: f64,
        dt_s: f64,
    ) -> f64 {
        // A non-finite input says nothing about where to steer: no turn, and no history that
        // would carry it into the next step (a NaN kept in the rate limit's bounds would
        // poison every later output).
        if !(setpoint_rad.is_finite() && measurement_rad.is_finite() && dt_s.is_finite()) {
            self.reset();
            return 0.0;
        }
        // Wrapped before subtracting, so even ±1e308 cannot overflow to infinity; a step of
        // more than a second is a stalled loop, not a longer integration.
        let (setpoint_rad, measurement_rad) =
            (wrap_angle(setpoint_rad), wrap_angle(measurement_rad));
        let dt_s = dt_s.clamp(0.0, 1.0);
        let error = wrap_angle(setpoint_rad - measurement_rad);
        let derivative = match self.last_measurement_rad {
            Some(last) if dt_s > 0.0 => -wrap_angle(measurement_rad - last) / dt_s,
            _ => 0.0,
        };
        self.last_measurement_rad = Some(measurement_rad);
        let unsaturated = gains.kp * error + gains.ki * self.integral + gains.kd * derivative;
        let limited = unsaturated.clamp(-gains.max_yaw_rate_rad_s, gains.max_yaw_rate_rad_s);
        // Anti-windup: integrate only when the output is not saturated in the error's direction.
        let saturated_same_way = limited != unsaturated && unsaturated.signum() == error.signum();
        if !saturated_same_way && dt_s > 0.0 {
            self.integral += error * dt_s;
            if gains.ki > 0.0 {
                let bound = gains.max_integral_rad_s / gains.ki;
                self.integral = self.integral.clamp(-bound, bound);
            }
        }
        let max_change = gains.max_yaw_accel_rad_s2 * dt_s.max(0.0);
        let output = limited.clamp(
            self.last_output_rad_s - max_change,
            self.last_output_rad_s + max_change,
        );
        self.last_output_rad_s = output;
        output
    }
}

/// Wheel speeds (left, right) [mm/s] for a forward speed and a yaw rate, base 235 mm. When a
/// wheel would exceed ±500 mm/s the forward speed gives way first, so the turn is kept.
/// A non-finite speed or rate counts as 0.
pub fn wheel_speeds(speed_mm_s: f64, yaw_rate_rad_s: f64) -> (i16, i16) {
    let finite_or_zero = |value: f64| if value.is_finite() { value } else { 0.0 };
    let (speed_mm_s, yaw_rate_rad_s) = (finite_or_zero(speed_mm_s), finite_or_zero(yaw_rate_rad_s));
    let max = f64::from(MAX_WHEEL_SPEED_MM_S);
    let mut half_difference = yaw_rate_rad_s * WHEEL_BASE_MM / 2.0;
    half_difference = half_difference.clamp(-max, max);
    let room = max - half_difference.abs();
    let forward = speed_mm_s.clamp(-room, room);
    let left = (forward - half_difference).round().clamp(-max, max);
    let right = (forward + half_difference).round().clamp(-max, max);
    (left as i16, right as i16)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_is_wrapped_the_short_way_round() {
        let mut pid = HeadingPid::default();
        let gains = PidGains {
            ki: 0.0,
            kd: 0.0,
            max_yaw_accel_rad_s2: 1e9,
            ..PidGains::default()
        };
        // From 175° to −175°: turn left by 10°, not right by 350°.
        let output = pid.step(&gains, (-175f64).to_radians(), 175f64.to_radians(), 0.015);
        assert!(
            output > 0.0 && (output - gains.kp * 10f64.to_radians()).abs() < 1e-9,
            "{output}"
        );
    }

    #[test]
    fn no_derivative_kick_on_a_setpoint_step() {
        let gains = PidGains {
            ki: 0.0,
            max_yaw_accel_rad_s2: 1e9,
            ..PidGains::default()
        };
        let mut pid = HeadingPid::default();
        pid.step(&gains, 0.0, 0.0, 0.015);
        let output = pid.step(&gains, 0.2, 0.0, 0.015);
        assert!(
            (output - gains.kp * 0.2).abs() < 1e-12,
            "only P acts: {output}"
        );
    }

    #[test]
    fn integral_does_not_wind_up_while_saturated_and_output_is_rate_limited() {
        let gains = PidGains::default();
        let mut pid = HeadingPid::default();
        let mut last = 0.0;
        for _ in 0..1000 {
            let out = pid.step(&gains, 3.0, 0.0, 0.015);
            assert!((out - last).abs() <= gains.max_yaw_accel_rad_s2 * 0.015 + 1e-12);
            assert!(out.abs() <= gains.max_yaw_rate_rad_s + 1e-12);
            last = out;
        }
        assert!(
            pid.integral.abs() < 1e-9,
            "saturated the whole time: {}",
            pid.integral
        );
    }

    #[test]
    fn wheel_speeds_keep_the_turn_when_saturating() {
        assert_eq!(wheel_speeds(100.0, 0.0), (100, 100));
        let (l, r) = wheel_speeds(0.0, 1.0);
        assert_eq!((l, r), (-118, 118));
        // 480 mm/s forward and a turn: the forward speed gives way, the difference stays.
        let (l, r) = wheel_speeds(480.0, 1.0);
        assert_eq!(r, 500);
        assert_eq!((l, r), (265, 500));
        let (l, r) = wheel_speeds(-480.0, -1.0);
        assert_eq!((l, r), (-265, -500));
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;
        use reckon_ipc_types::hostile::f64_around;

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(100_000))]

            #[test]
            fn the_pid_never_panics_and_stays_within_its_limits(
                steps in proptest::collection::vec((f64_around(-10.0, 10.0), f64_around(-10.0, 10.0), f64_around(-10.0, 10.0)), 1..4),
            ) {
                let gains = PidGains::default();
                let mut pid = HeadingPid::default();
                for (setpoint, measurement, dt) in steps {
                    let output = pid.step(&gains, setpoint, measurement, dt);
                    prop_assert!(output.is_finite(), "{output}");
                    prop_assert!(output.abs() <= gains.max_yaw_rate_rad_s + 1e-12);
                    prop_assert!(pid.last_output_rad_s.is_finite() && pid.integral.is_finite());
                }
            }

            #[test]
            fn wheel_speeds_are_within_the_wheels_limits(speed in f64_around(-10.0, 10.0), rate in f64_around(-10.0, 10.0)) {
                let (left, right) = wheel_speeds(speed, rate);
                prop_assert!(left.abs() <= MAX_WHEEL_SPEED_MM_S && right.abs() <= MAX_WHEEL_SPEED_MM_S);
                if !(speed.is_finite() && rate.is_finite()) {
                    let (l, r) = wheel_speeds(
                        if speed.is_finite() { speed } else { 0.0 },
                        if rate.is_finite() { rate } else { 0.0 },
                    );
                    prop_assert_eq!((left, right), (l, r), "a non-finite input counts as 0");
                }
            }
        }
    }
}

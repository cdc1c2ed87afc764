//! Heading PID: error wrapped to (−π, π], derivative on the measurement (no derivative kick on
//! a setpoint step), conditional-integration anti-windup, output and rate limits.

use reckon_ipc_types::constants::{MAX_WHEEL_SPEED_MM_S, WHEEL_BASE_MM};

pub use reckon_ipc_types::constants::wrap_angle;

/// Gains and limits. The defaults come from the tuning run in `reckon-bench controller`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidGains {
    /// Proportional gain [(rad/s)/rad].
    pub kp: f64,
    /// Integral gain [(rad/s)/(rad·s)].
    pub ki: f64,
    /// Derivative gain [(rad/s)/(rad/s)].
    pub kd: f64,
    /// Largest yaw rate commanded [rad/s].
    pub max_yaw_rate_rad_s: f64,
    /// Largest change of the yaw rate [rad/s²].
    pub max_yaw_accel_rad_s2: f64,
    /// Largest integral contribution [rad/s].
    pub max_integral_rad_s: f64,
}

impl Default for PidGains {
    fn default() -> Self {
        Self {
            kp: 5.0,
            ki: 0.4,
            kd: 0.15,
            max_yaw_rate_rad_s: 1.5,
            max_yaw_accel_rad_s2: 6.0,
            max_integral_rad_s: 0.3,
        }
    }
}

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
pub fn wheel_speeds(speed_mm_s: f64, yaw_rate_rad_s: f64) -> (i16, i16) {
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
}

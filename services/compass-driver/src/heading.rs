//! From a raw reading to the heading sample: hard- and soft-iron calibration, field-strength
//! check, declination, and the conversion to ENU yaw. Pure.
//!
//! Sensor axes: X forward; Y to the right (`y_axis = "right"`, the board the right way up) or to
//! the left. Magnetic heading ψ = atan2(−Y, X) (Y right), clockwise from magnetic north; true
//! heading = ψ + declination (east positive); ENU yaw = π/2 − true heading.

use crate::hmc5883l::Reading;
use reckon_ipc_types::constants::wrap_angle;
use reckon_ipc_types::{Compass, compass_flags};

/// Hard- and soft-iron correction for the horizontal axes: `corrected = soft_iron · (p − hard_iron)`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Centre of the field ellipse, sensor (x, y) [gauss].
    pub hard_iron_gauss: [f64; 2],
    /// Maps the ellipse onto a circle, row-major 2×2.
    pub soft_iron: [[f64; 2]; 2],
    /// Radius of that circle: the horizontal field strength while calibrating [gauss].
    pub reference_field_gauss: f64,
}

impl Calibration {
    /// Applies the correction to a sensor (x, y) field [gauss].
    pub fn apply(&self, x_gauss: f64, y_gauss: f64) -> (f64, f64) {
        let dx = x_gauss - self.hard_iron_gauss[0];
        let dy = y_gauss - self.hard_iron_gauss[1];
        let m = &self.soft_iron;
        (m[0][0] * dx + m[0][1] * dy, m[1][0] * dx + m[1][1] * dy)
    }

    /// Checks that the numbers make sense (finite, an invertible matrix, a positive radius).
    pub fn check(&self) -> Result<(), String> {
        let m = &self.soft_iron;
        let values = [
            self.hard_iron_gauss[0],
            self.hard_iron_gauss[1],
            m[0][0],
            m[0][1],
            m[1][0],
            m[1][1],
            self.reference_field_gauss,
        ];
        if values.iter().any(|v| !v.is_finite()) {
            return Err("calibration values must be finite numbers".into());
        }
        let determinant = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        if determinant.abs() < 1e-6 {
            return Err(format!(
                "soft_iron matrix is singular (determinant {determinant:.3e})"
            ));
        }
        if self.reference_field_gauss <= 0.0 || self.reference_field_gauss > 2.0 {
            return Err(format!(
                "reference_field_gauss {} is not a plausible horizontal field (0 < B ≤ 2 G)",
                self.reference_field_gauss
            ));
        }
        Ok(())
    }
}

/// Which way the board's Y axis points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum YAxis {
    /// To the robot's right (X forward, Z down).
    #[default]
    Right,
    /// To the robot's left (X forward, Z up).
    Left,
}

/// How readings become headings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingParams {
    /// Calibration; `None` = uncalibrated (samples are published but not valid).
    pub calibration: Option<Calibration>,
    /// Magnetic declination, east positive [deg].
    pub declination_deg: f64,
    /// Board orientation.
    pub y_axis: YAxis,
    /// A horizontal field off the reference by more than this fraction marks the sample
    /// disturbed (and not valid).
    pub field_tolerance: f64,
    /// Standard deviation of one heading [deg].
    pub yaw_sigma_deg: f64,
}

impl Default for HeadingParams {
    fn default() -> Self {
        Self {
            calibration: None,
            declination_deg: 0.0,
            y_axis: YAxis::Right,
            field_tolerance: 0.15,
            yaw_sigma_deg: 2.0,
        }
    }
}

/// The compass sample for `reading` (header and `overflow_count` left for the caller).
pub fn compass_sample(reading: &Reading, params: &HeadingParams) -> Compass {
    let [raw_x, raw_y, raw_z] = reading.field_gauss();
    let (x, y) = match &params.calibration {
        Some(calibration) => calibration.apply(raw_x, raw_y),
        None => (raw_x, raw_y),
    };
    let right = match params.y_axis {
        YAxis::Right => y,
        YAxis::Left => -y,
    };
    let magnetic_heading_rad = (-right).atan2(x);
    let true_heading_rad = magnetic_heading_rad + params.declination_deg.to_radians();
    let yaw_rad = wrap_angle(core::f64::consts::FRAC_PI_2 - true_heading_rad);
    let horizontal_gauss = x.hypot(y);

    let mut flags = 0u8;
    let mut ratio = 0.0;
    match &params.calibration {
        Some(calibration) => {
            ratio = horizontal_gauss / calibration.reference_field_gauss;
            if !ratio.is_finite() || (ratio - 1.0).abs() > params.field_tolerance {
                flags |= compass_flags::FIELD_DISTURBED;
            }
        }
        None => flags |= compass_flags::UNCALIBRATED,
    }
    if reading.overflow {
        flags |= compass_flags::OVERFLOW;
    }
    let valid = flags == 0 && yaw_rad.is_finite();
    Compass {
        yaw_rad,
        heading_deg: true_heading_rad.to_degrees().rem_euclid(360.0) as f32,
        yaw_variance_rad2: params.yaw_sigma_deg.to_radians().powi(2) as f32,
        field_x_gauss: x as f32,
        field_y_gauss: y as f32,
        field_z_gauss: raw_z as f32,
        field_norm_ratio: ratio as f32,
        raw_x_counts: reading.x_counts,
        raw_y_counts: reading.y_counts,
        raw_z_counts: reading.z_counts,
        gain_lsb_per_gauss: reading.gain.lsb_per_gauss(),
        valid: u8::from(valid),
        flags,
        ..Compass::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmc5883l::Gain;

    fn reading(x: f64, y: f64) -> Reading {
        let gain = Gain::DEFAULT;
        let k = f64::from(gain.lsb_per_gauss());
        Reading {
            x_counts: (x * k).round() as i16,
            y_counts: (y * k).round() as i16,
            z_counts: 400,
            gain,
            overflow: false,
        }
    }

    fn calibrated() -> HeadingParams {
        HeadingParams {
            calibration: Some(Calibration {
                hard_iron_gauss: [0.0, 0.0],
                soft_iron: [[1.0, 0.0], [0.0, 1.0]],
                reference_field_gauss: 0.25,
            }),
            ..HeadingParams::default()
        }
    }

    #[test]
    fn headings_follow_the_compass_rose_and_enu_yaw() {
        let params = calibrated();
        // Facing north: the field is along +X; ENU yaw is +90°.
        let north = compass_sample(&reading(0.25, 0.0), &params);
        assert!(north.heading_deg.abs() < 0.1, "{}", north.heading_deg);
        assert!((north.yaw_rad - core::f64::consts::FRAC_PI_2).abs() < 1e-3);
        // Facing east: north is to the left, so the field is along −Y (Y points right).
        let east = compass_sample(&reading(0.0, -0.25), &params);
        assert!(
            (east.heading_deg - 90.0).abs() < 0.1,
            "{}",
            east.heading_deg
        );
        assert!(east.yaw_rad.abs() < 1e-3);
        assert_eq!(east.valid, 1);
        // With the board's Y to the left, the same field means facing west.
        let left = HeadingParams {
            y_axis: YAxis::Left,
            ..params
        };
        let west = compass_sample(&reading(0.0, -0.25), &left);
        assert!(
            (west.heading_deg - 270.0).abs() < 0.1,
            "{}",
            west.heading_deg
        );
        // Declination east: true heading = magnetic + declination.
        let declined = HeadingParams {
            declination_deg: 10.0,
            ..params
        };
        let sample = compass_sample(&reading(0.25, 0.0), &declined);
        assert!((sample.heading_deg - 10.0).abs() < 0.1);
    }

    #[test]
    fn a_field_off_the_reference_or_an_overflow_is_not_valid() {
        let params = calibrated();
        let strong = compass_sample(&reading(0.40, 0.0), &params);
        assert_eq!(strong.valid, 0);
        assert_ne!(strong.flags & compass_flags::FIELD_DISTURBED, 0);
        let mut overflowed = reading(0.25, 0.0);
        overflowed.overflow = true;
        let sample = compass_sample(&overflowed, &params);
        assert_eq!(sample.valid, 0);
        assert_ne!(sample.flags & compass_flags::OVERFLOW, 0);
        let raw = compass_sample(&reading(0.25, 0.0), &HeadingParams::default());
        assert_eq!(raw.valid, 0);
        assert_ne!(raw.flags & compass_flags::UNCALIBRATED, 0);
    }
}

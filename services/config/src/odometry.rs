//! `[odometry]`: the estimator's calibration of the systematic odometry errors and whether the
//! EKF estimates them online. Every error names the file, the line and the key.
//!
//! ```toml
//! [odometry]
//! online_calibration = true     # the EKF learns E_d and E_b from the compass
//! wheel_noise_fraction = 0.02   # random wheel travel error per step (slip, floor), 1σ
//!
//! # Written by `reckon calibrate odometry` (UMBmark).
//! [odometry.calibration]
//! diameter_ratio = 1.0081       # E_d = D_R / D_L
//! wheelbase_scale = 1.0302      # E_b = b_actual / b_nominal
//! diameter_ratio_sigma = 0.001  # how sure: where the online estimation starts
//! wheelbase_scale_sigma = 0.003
//! ```

use crate::in_range;
use reckon_ipc_types::constants::{DIAMETER_RATIO_RANGE, WHEELBASE_SCALE_RANGE};
use reckon_kit::config::{ConfigError, Loaded};
use serde::Deserialize;
use std::path::Path;

/// `[odometry.calibration]`: UMBmark's two systematic errors, and their uncertainty.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationTable {
    /// E_d = D_R / D_L.
    pub diameter_ratio: f64,
    /// E_b = b_actual / b_nominal.
    pub wheelbase_scale: f64,
    /// Standard deviation of E_d (1σ).
    pub diameter_ratio_sigma: f64,
    /// Standard deviation of E_b (1σ).
    pub wheelbase_scale_sigma: f64,
}

impl Default for CalibrationTable {
    /// Uncalibrated: nominal, E_d within ±1 % and E_b within ±5 %.
    fn default() -> Self {
        Self {
            diameter_ratio: 1.0,
            wheelbase_scale: 1.0,
            diameter_ratio_sigma: 0.01,
            wheelbase_scale_sigma: 0.05,
        }
    }
}

/// The `[odometry]` table.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryConfig {
    /// The EKF carries E_d and E_b as slowly varying states, observed through the compass.
    pub online_calibration: bool,
    /// The EKF's random wheel travel error, a fraction of each step's travel (1σ): slip and
    /// the floor; smaller trusts the encoders more.
    pub wheel_noise_fraction: f64,
    /// The configured calibration.
    pub calibration: CalibrationTable,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self {
            online_calibration: true,
            wheel_noise_fraction: 0.02,
            calibration: CalibrationTable::default(),
        }
    }
}

#[derive(Debug, Default, Deserialize)]
struct File {
    #[serde(default)]
    odometry: OdometryConfig,
}

/// Reads `[odometry]` from `path` (defaults without a file or a table).
pub fn load(path: Option<&Path>) -> Result<OdometryConfig, ConfigError> {
    check(&reckon_kit::config::load_or_default::<File>(path)?)
}

/// Reads `[odometry]` from the text of the file `path`.
pub fn parse(path: &Path, text: &str) -> Result<OdometryConfig, ConfigError> {
    check(&reckon_kit::config::parse_loaded::<File>(path, text)?)
}

fn check(loaded: &Loaded<File>) -> Result<OdometryConfig, ConfigError> {
    let config = loaded.value.odometry;
    let table = config.calibration;
    let rules: [(&str, f64, (f64, f64)); 4] = [
        ("diameter_ratio", table.diameter_ratio, DIAMETER_RATIO_RANGE),
        (
            "wheelbase_scale",
            table.wheelbase_scale,
            WHEELBASE_SCALE_RANGE,
        ),
        (
            "diameter_ratio_sigma",
            table.diameter_ratio_sigma,
            (0.0, 0.05),
        ),
        (
            "wheelbase_scale_sigma",
            table.wheelbase_scale_sigma,
            (0.0, 0.2),
        ),
    ];
    if !in_range(config.wheel_noise_fraction, 0.0, 0.2) {
        return Err(loaded.reject(
            "odometry.wheel_noise_fraction",
            format!(
                "must be a number from 0 to 0.2, got {}",
                config.wheel_noise_fraction
            ),
        ));
    }
    for (key, value, (low, high)) in rules {
        if !in_range(value, low, high) {
            return Err(loaded.reject(
                &format!("odometry.calibration.{key}"),
                format!("must be a number from {low} to {high}, got {value}"),
            ));
        }
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_a_written_table_pass() {
        let path = Path::new("robot.toml");
        assert_eq!(parse(path, "").unwrap(), OdometryConfig::default());
        let config = parse(
            path,
            "[odometry]\nonline_calibration = false\n[odometry.calibration]\ndiameter_ratio = 1.008\nwheelbase_scale = 1.03\n",
        )
        .unwrap();
        assert!(!config.online_calibration);
        assert_eq!(config.calibration.diameter_ratio, 1.008);
        assert_eq!(config.calibration.wheelbase_scale, 1.03);
        assert_eq!(config.calibration.wheelbase_scale_sigma, 0.05);
    }

    #[test]
    fn out_of_range_or_non_finite_values_name_the_line_and_key() {
        let path = Path::new("robot.toml");
        for (text, key) in [
            (
                "[odometry.calibration]\ndiameter_ratio = nan\n",
                "odometry.calibration.diameter_ratio",
            ),
            (
                "[odometry.calibration]\ndiameter_ratio = 1.2\n",
                "odometry.calibration.diameter_ratio",
            ),
            (
                "[odometry.calibration]\nwheelbase_scale = -1\n",
                "odometry.calibration.wheelbase_scale",
            ),
            (
                "[odometry.calibration]\nwheelbase_scale = inf\n",
                "odometry.calibration.wheelbase_scale",
            ),
            (
                "[odometry.calibration]\ndiameter_ratio_sigma = -0.1\n",
                "odometry.calibration.diameter_ratio_sigma",
            ),
        ] {
            match parse(path, text) {
                Err(ConfigError::Rejected { key: k, line, .. }) => {
                    assert_eq!((k.as_str(), line), (key, 2), "{text}");
                }
                other => panic!("{text}: {other:?}"),
            }
        }
        assert!(parse(path, "[odometry]\ncalibrated = true\n").is_err());
        assert!(matches!(
            parse(path, "[odometry]\nwheel_noise_fraction = -1\n"),
            Err(ConfigError::Rejected { line: 2, .. })
        ));
    }
}

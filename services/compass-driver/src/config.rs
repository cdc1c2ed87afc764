//! The `[compass]` table of a configuration file (other tables are left to their services).

use crate::heading::{Calibration, HeadingParams, YAxis};
use crate::hmc5883l::{Averaging, Config, DataRate, Gain};
use reckon_kit::config::{ConfigError, Loaded};
use std::path::Path;

/// `[compass]`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompassConfig {
    /// `sim:/path/to/socket` for the simulator, or an i2c-dev node such as `/dev/i2c-1`.
    pub bus: String,
    /// Output rate [Hz]: 0.75, 1.5, 3, 7.5, 15, 30 or 75.
    pub rate_hz: f64,
    /// Samples averaged per measurement: 1, 2, 4 or 8.
    pub averaging: u32,
    /// Field range [gauss]: 0.88, 1.3, 1.9, 2.5, 4.0, 4.7, 5.6 or 8.1.
    pub range_gauss: f64,
    /// Magnetic declination, east positive [deg].
    pub declination_deg: f64,
    /// Which way the board's Y axis points: "right" or "left".
    pub y_axis: YAxis,
    /// Fraction by which the horizontal field may differ from the calibration's reference.
    pub field_tolerance: f64,
    /// Standard deviation of one heading [deg].
    pub yaw_sigma_deg: f64,
    /// Run the datasheet's self test each time the device is (re)configured.
    pub self_test: bool,
    /// Written by `reckon calibrate compass`.
    pub calibration: Option<Calibration>,
}

impl Default for CompassConfig {
    fn default() -> Self {
        Self {
            bus: "/dev/i2c-1".into(),
            rate_hz: 75.0,
            averaging: 8,
            range_gauss: 1.3,
            declination_deg: 0.0,
            y_axis: YAxis::Right,
            field_tolerance: 0.15,
            yaw_sigma_deg: 2.0,
            self_test: false,
            calibration: None,
        }
    }
}

#[derive(Debug, Default, serde::Deserialize)]
struct File {
    #[serde(default)]
    compass: CompassConfig,
}

/// The compass configuration and what it means for the device and the heading.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// As written.
    pub file: CompassConfig,
    /// Device registers.
    pub device: Config,
    /// Heading computation.
    pub heading: HeadingParams,
}

/// Reads the `[compass]` table of `path`, or the defaults when `None`.
pub fn load(path: Option<&Path>) -> Result<Settings, ConfigError> {
    settings(&reckon_kit::config::load_or_default::<File>(path)?)
}

/// Parses the `[compass]` table of `text` (named `path` in errors).
pub fn parse(path: &Path, text: &str) -> Result<Settings, ConfigError> {
    settings(&reckon_kit::config::parse_loaded::<File>(path, text)?)
}

fn settings(loaded: &Loaded<File>) -> Result<Settings, ConfigError> {
    let file = &loaded.value.compass;
    let rate = DataRate::from_hz(file.rate_hz).ok_or_else(|| {
        loaded.reject(
            "compass.rate_hz",
            format!(
                "{} Hz is not an HMC5883L output rate (0.75, 1.5, 3, 7.5, 15, 30, 75)",
                file.rate_hz
            ),
        )
    })?;
    let averaging = Averaging::from_count(file.averaging).ok_or_else(|| {
        loaded.reject(
            "compass.averaging",
            format!("{} samples: must be 1, 2, 4 or 8", file.averaging),
        )
    })?;
    let gain = Gain::from_range_gauss(file.range_gauss).ok_or_else(|| {
        loaded.reject(
            "compass.range_gauss",
            format!(
                "±{} Ga is not a range of the HMC5883L (0.88, 1.3, 1.9, 2.5, 4.0, 4.7, 5.6, 8.1)",
                file.range_gauss
            ),
        )
    })?;
    if !(0.0..=1.0).contains(&file.field_tolerance) {
        return Err(loaded.reject("compass.field_tolerance", "must be within 0..=1"));
    }
    if !(file.yaw_sigma_deg > 0.0 && file.yaw_sigma_deg < 90.0) {
        return Err(loaded.reject("compass.yaw_sigma_deg", "must be within (0, 90)"));
    }
    if !(-180.0..=180.0).contains(&file.declination_deg) {
        return Err(loaded.reject("compass.declination_deg", "must be within −180..=180"));
    }
    if let Some(calibration) = &file.calibration
        && let Err(message) = calibration.check()
    {
        return Err(loaded.reject("compass.calibration", message));
    }
    Ok(Settings {
        file: file.clone(),
        device: Config {
            averaging,
            rate,
            gain,
        },
        heading: HeadingParams {
            calibration: file.calibration,
            declination_deg: file.declination_deg,
            y_axis: file.y_axis,
            field_tolerance: file.field_tolerance,
            yaw_sigma_deg: file.yaw_sigma_deg,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Settings, ConfigError> {
        super::parse(Path::new("c.toml"), text)
    }

    #[test]
    fn defaults_and_a_calibration_parse() {
        let settings = parse(
            "[services.x]\ncommand = \"y\"\n[compass]\nrate_hz = 15\n[compass.calibration]\nhard_iron_gauss = [0.1, -0.05]\nsoft_iron = [[1.0, 0.0], [0.0, 1.0]]\nreference_field_gauss = 0.25\n",
        )
        .unwrap();
        assert_eq!(settings.device.rate, DataRate::Hz15);
        assert!(settings.heading.calibration.is_some());
        assert_eq!(parse("").unwrap().device, Config::default());
    }

    #[test]
    fn bad_values_name_their_line_and_key() {
        let error = parse("[compass]\n\nrate_hz = 60\n")
            .unwrap_err()
            .to_string();
        assert!(error.contains("c.toml:3"), "{error}");
        assert!(error.contains("compass.rate_hz"), "{error}");
        let error = parse("[compass]\nrange_gauss = 2.0\n")
            .unwrap_err()
            .to_string();
        assert!(error.contains("compass.range_gauss"), "{error}");
        let error = parse("[compass]\nbogus = 1\n").unwrap_err().to_string();
        assert!(error.contains("bogus"), "{error}");
        let error = parse(
            "[compass.calibration]\nhard_iron_gauss = [0, 0]\nsoft_iron = [[0, 0], [0, 0]]\nreference_field_gauss = 0.2\n",
        )
        .unwrap_err()
        .to_string();
        assert!(error.contains("singular"), "{error}");
    }
}

//! `[pid]`: the heading controller's gains and limits. Gains are finite and not negative,
//! limits finite and positive (a negative limit would make the controller's clamps invert).

use crate::in_range;
use reckon_kit::config::{ConfigError, Loaded};
use std::path::Path;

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

#[derive(Debug, Default, serde::Deserialize)]
struct File {
    #[serde(default)]
    pid: PidGains,
}

/// Reads `[pid]` from `path` (defaults without a file or a table).
pub fn load(path: Option<&Path>) -> Result<PidGains, ConfigError> {
    check(&reckon_kit::config::load_or_default::<File>(path)?)
}

/// Reads `[pid]` from the text of the file `path`.
pub fn parse(path: &Path, text: &str) -> Result<PidGains, ConfigError> {
    check(&reckon_kit::config::parse_loaded::<File>(path, text)?)
}

fn check(loaded: &Loaded<File>) -> Result<PidGains, ConfigError> {
    let gains = loaded.value.pid;
    let rules: [(&str, f64, f64, f64); 6] = [
        ("kp", gains.kp, 0.0, 1e3),
        ("ki", gains.ki, 0.0, 1e3),
        ("kd", gains.kd, 0.0, 1e3),
        ("max_yaw_rate_rad_s", gains.max_yaw_rate_rad_s, 1e-3, 20.0),
        (
            "max_yaw_accel_rad_s2",
            gains.max_yaw_accel_rad_s2,
            1e-3,
            1e3,
        ),
        ("max_integral_rad_s", gains.max_integral_rad_s, 0.0, 20.0),
    ];
    for (key, value, low, high) in rules {
        if !in_range(value, low, high) {
            return Err(loaded.reject(
                &format!("pid.{key}"),
                format!("must be a number from {low} to {high}, got {value}"),
            ));
        }
    }
    Ok(gains)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_a_full_table_pass() {
        let path = Path::new("robot.toml");
        assert_eq!(parse(path, "").unwrap(), PidGains::default());
        let gains = parse(
            path,
            "[services.x]\ncommand = \"x\"\n[pid]\nkp = 3\nmax_yaw_rate_rad_s = 1.0\n",
        )
        .unwrap();
        assert_eq!((gains.kp, gains.max_yaw_rate_rad_s), (3.0, 1.0));
    }

    #[test]
    fn negative_or_non_finite_limits_name_the_line_and_key() {
        let path = Path::new("robot.toml");
        for (text, key) in [
            ("[pid]\nmax_yaw_rate_rad_s = -1\n", "pid.max_yaw_rate_rad_s"),
            (
                "[pid]\nmax_yaw_accel_rad_s2 = -6\n",
                "pid.max_yaw_accel_rad_s2",
            ),
            (
                "[pid]\nmax_integral_rad_s = -0.3\n",
                "pid.max_integral_rad_s",
            ),
            ("[pid]\nkp = nan\n", "pid.kp"),
            ("[pid]\nki = inf\n", "pid.ki"),
            ("[pid]\nkd = -1\n", "pid.kd"),
        ] {
            match parse(path, text) {
                Err(ConfigError::Rejected { key: k, line, .. }) => {
                    assert_eq!((k.as_str(), line), (key, 2), "{text}");
                }
                other => panic!("{text}: {other:?}"),
            }
        }
        let error = parse(path, "[pid]\nkq = 1\n").unwrap_err().to_string();
        assert!(error.contains("kq"), "{error}");
    }
}

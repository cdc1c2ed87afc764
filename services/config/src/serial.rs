//! `[serial]`: the serial driver's port, Open Interface mode, input format and timings.

use reckon_kit::config::{ConfigError, Loaded};
use std::path::{Path, PathBuf};

/// The OI mode to drive in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DriveMode {
    /// Safe mode: the robot stops itself on a cliff or wheel drop.
    Safe,
    /// Full mode: no safety stops of the robot's own.
    Full,
}

/// What the port speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputFormat {
    /// The Create's Open Interface.
    Oi,
    /// The seed paper's Arduino lines.
    Ascii,
}

/// `[serial]`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SerialConfig {
    /// The serial port.
    pub port: PathBuf,
    /// OI mode.
    pub mode: DriveMode,
    /// What the port speaks.
    pub input: InputFormat,
    /// Stop the wheels after this long without a valid command [ms].
    pub dead_man_ms: u64,
    /// First wait before reopening a lost port [ms].
    pub reconnect_initial_ms: u64,
    /// Longest wait between reopening attempts [ms].
    pub reconnect_max_ms: u64,
    /// The link is lost after this long without a frame [ms].
    pub link_timeout_ms: u64,
    /// Counter modulus of the ASCII input's wheel counts: 65536 (AVR int), 4294967296, or 0.
    pub ascii_counter_modulus: u64,
}

impl Default for SerialConfig {
    fn default() -> Self {
        Self {
            port: PathBuf::from("/dev/ttyUSB0"),
            mode: DriveMode::Safe,
            input: InputFormat::Oi,
            dead_man_ms: 250,
            reconnect_initial_ms: 100,
            reconnect_max_ms: 2000,
            link_timeout_ms: 500,
            ascii_counter_modulus: 1 << 16,
        }
    }
}

#[derive(Debug, Default, serde::Deserialize)]
struct File {
    #[serde(default)]
    serial: SerialConfig,
}

/// Reads `[serial]` from `path` (defaults without a file or a table).
pub fn load(path: Option<&Path>) -> Result<SerialConfig, ConfigError> {
    check(&reckon_kit::config::load_or_default::<File>(path)?)
}

/// Reads `[serial]` from the text of the file `path`.
pub fn parse(path: &Path, text: &str) -> Result<SerialConfig, ConfigError> {
    check(&reckon_kit::config::parse_loaded::<File>(path, text)?)
}

/// The rules of `[serial]` on a configuration (also after the driver's flags changed it).
pub fn check_values(config: &SerialConfig) -> Result<(), (&'static str, String)> {
    let ms_rules: [(&'static str, u64, u64, u64); 4] = [
        ("dead_man_ms", config.dead_man_ms, 20, 10_000),
        (
            "reconnect_initial_ms",
            config.reconnect_initial_ms,
            1,
            60_000,
        ),
        ("reconnect_max_ms", config.reconnect_max_ms, 1, 600_000),
        ("link_timeout_ms", config.link_timeout_ms, 50, 60_000),
    ];
    for (key, value, low, high) in ms_rules {
        if !(low..=high).contains(&value) {
            return Err((key, format!("must be from {low} to {high} ms, got {value}")));
        }
    }
    if config.reconnect_initial_ms > config.reconnect_max_ms {
        return Err((
            "reconnect_initial_ms",
            format!(
                "{} is larger than reconnect_max_ms ({})",
                config.reconnect_initial_ms, config.reconnect_max_ms
            ),
        ));
    }
    if !matches!(config.ascii_counter_modulus, 0 | 65_536 | 4_294_967_296) {
        return Err((
            "ascii_counter_modulus",
            format!(
                "must be 65536, 4294967296 or 0 (no wrap), got {}",
                config.ascii_counter_modulus
            ),
        ));
    }
    if config.port.as_os_str().is_empty() {
        return Err(("port", "empty".to_string()));
    }
    Ok(())
}

fn check(loaded: &Loaded<File>) -> Result<SerialConfig, ConfigError> {
    let config = &loaded.value.serial;
    check_values(config)
        .map_err(|(key, message)| loaded.reject(&format!("serial.{key}"), message))?;
    Ok(config.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_name_the_line_and_key() {
        let path = Path::new("robot.toml");
        assert_eq!(parse(path, "").unwrap(), SerialConfig::default());
        for (text, key) in [
            ("[serial]\ndead_man_ms = 0\n", "serial.dead_man_ms"),
            (
                "[serial]\nreconnect_initial_ms = 5000\nreconnect_max_ms = 100\n",
                "serial.reconnect_initial_ms",
            ),
            (
                "[serial]\nascii_counter_modulus = 7\n",
                "serial.ascii_counter_modulus",
            ),
            ("[serial]\nlink_timeout_ms = 1\n", "serial.link_timeout_ms"),
        ] {
            match parse(path, text) {
                Err(ConfigError::Rejected { key: k, line, .. }) => {
                    assert_eq!(k, key, "{text}");
                    assert_eq!(line, 2, "{text}");
                }
                other => panic!("{text}: {other:?}"),
            }
        }
        assert!(parse(path, "[serial]\nmode = \"turbo\"\n").is_err());
    }
}

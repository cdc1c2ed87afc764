//! The `[foxglove]` table of the daemon's configuration (the service reads it through
//! `--config {config}`); every error names the file, the line and the key.
//!
//! ```toml
//! [foxglove]
//! bind = "127.0.0.1"        # loopback only: view from elsewhere through an SSH tunnel
//! port = 8765               # Foxglove's default
//! allow_commands = false    # Foxglove's Publish panel → control/setpoint when true
//! max_rate_hz = 100         # every topic at most this often (0 = no limit)
//! rates = [{ topic = "create2/sensors", max_rate_hz = 10 }]   # per-topic limits
//! ```

use crate::in_range;
use reckon_ipc_types::{Topic, registry};
use reckon_kit::config::{ConfigError, Loaded};
use serde::Deserialize;
use std::net::IpAddr;
use std::path::Path;

/// A per-topic rate limit as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicRate {
    /// Registry topic name.
    pub topic: String,
    /// At most this many messages per second (0 = every sample).
    pub max_rate_hz: f64,
}

/// The `[foxglove]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FoxgloveConfig {
    /// Address to listen on (an IP address; loopback by default).
    pub bind: String,
    /// TCP port (0 = any free port, logged at start).
    pub port: u16,
    /// Whether clients may publish setpoints (Foxglove's Publish panel).
    pub allow_commands: bool,
    /// How long a client's setpoint stays valid after it arrived [ms].
    pub command_validity_ms: u64,
    /// Setpoints per second one client may send.
    pub command_rate_hz: f64,
    /// Every registry topic is sent at most this often (0 = every sample).
    pub max_rate_hz: f64,
    /// Per-topic limits in place of `max_rate_hz`.
    pub rates: Vec<TopicRate>,
    /// How often the robot's scene (body, compass arrow) is sent [Hz].
    pub scene_rate_hz: f64,
    /// How often the trajectories are sent [Hz].
    pub trajectory_rate_hz: f64,
    /// Points kept per trajectory (older halves are thinned beyond it).
    pub trajectory_max_points: usize,
    /// A trajectory point is added after the robot moved this far [m].
    pub trajectory_spacing_m: f64,
    /// Messages queued per client; a slower client loses its oldest.
    pub client_backlog: usize,
}

impl Default for FoxgloveConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1".into(),
            port: 8765,
            allow_commands: false,
            command_validity_ms: 1000,
            command_rate_hz: 20.0,
            max_rate_hz: 100.0,
            rates: Vec::new(),
            scene_rate_hz: 10.0,
            trajectory_rate_hz: 1.0,
            trajectory_max_points: 4000,
            trajectory_spacing_m: 0.02,
            client_backlog: 1024,
        }
    }
}

/// The checked table.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// As written (defaults filled in).
    pub config: FoxgloveConfig,
    /// The address to bind.
    pub bind: IpAddr,
    /// Each registry topic's limit (0 = none), in registry order.
    pub topic_rates: Vec<(&'static Topic, f64)>,
}

impl Settings {
    /// The limit of `topic` (0 = none).
    pub fn rate_of(&self, topic: &Topic) -> f64 {
        self.topic_rates
            .iter()
            .find(|(t, _)| t.name == topic.name)
            .map_or(self.config.max_rate_hz, |(_, rate)| *rate)
    }

    /// How long a client's setpoint stays valid [ns].
    pub fn command_validity_ns(&self) -> u64 {
        reckon_ipc_types::time::ms_to_ns(self.config.command_validity_ms)
    }
}

#[derive(Debug, Default, Deserialize)]
struct File {
    #[serde(default)]
    foxglove: FoxgloveConfig,
}

/// Reads `[foxglove]` from `path` (defaults for what is missing; all defaults without a file).
/// Other tables of the file are the daemon's and other services'.
pub fn load(path: Option<&Path>) -> Result<Settings, ConfigError> {
    check(&reckon_kit::config::load_or_default::<File>(path)?)
}

/// Reads `[foxglove]` from the text of the file `path` (defaults for what is missing).
pub fn parse(path: &Path, text: &str) -> Result<Settings, ConfigError> {
    check(&reckon_kit::config::parse_loaded::<File>(path, text)?)
}

/// Checks a parsed file.
fn check(loaded: &Loaded<File>) -> Result<Settings, ConfigError> {
    let config = &loaded.value.foxglove;
    let reject = |key: &str, message: String| loaded.reject(&format!("foxglove.{key}"), message);
    let bind: IpAddr = config.bind.parse().map_err(|_| {
        reject(
            "bind",
            format!(
                "{:?} is not an IP address (e.g. \"127.0.0.1\")",
                config.bind
            ),
        )
    })?;
    if !(1..=60_000).contains(&config.command_validity_ms) {
        return Err(reject(
            "command_validity_ms",
            format!(
                "must be between 1 and 60000 ms, got {}",
                config.command_validity_ms
            ),
        ));
    }
    let checks: [(&str, f64, f64, f64); 4] = [
        ("command_rate_hz", config.command_rate_hz, 0.1, 1000.0),
        ("max_rate_hz", config.max_rate_hz, 0.0, 10_000.0),
        ("scene_rate_hz", config.scene_rate_hz, 0.1, 100.0),
        ("trajectory_rate_hz", config.trajectory_rate_hz, 0.01, 100.0),
    ];
    for (key, value, low, high) in checks {
        if !in_range(value, low, high) {
            return Err(reject(
                key,
                format!("must be between {low} and {high}, got {value}"),
            ));
        }
    }
    if !in_range(config.trajectory_spacing_m, 0.001, 10.0) {
        return Err(reject(
            "trajectory_spacing_m",
            format!(
                "must be between 0.001 and 10 m, got {}",
                config.trajectory_spacing_m
            ),
        ));
    }
    if !(2..=1_000_000).contains(&config.trajectory_max_points) {
        return Err(reject(
            "trajectory_max_points",
            format!(
                "must be between 2 and 1000000, got {}",
                config.trajectory_max_points
            ),
        ));
    }
    if !(16..=1_000_000).contains(&config.client_backlog) {
        return Err(reject(
            "client_backlog",
            format!(
                "must be between 16 and 1000000 messages, got {}",
                config.client_backlog
            ),
        ));
    }
    let mut topic_rates: Vec<(&'static Topic, f64)> = Vec::new();
    for entry in &config.rates {
        let topic = registry::find(&entry.topic).ok_or_else(|| {
            reject(
                "rates",
                format!("unknown topic {:?} (see `reckon list`)", entry.topic),
            )
        })?;
        if !in_range(entry.max_rate_hz, 0.0, 10_000.0) {
            return Err(reject(
                "rates",
                format!(
                    "{}: max_rate_hz must be between 0 (every sample) and 10000, got {}",
                    entry.topic, entry.max_rate_hz
                ),
            ));
        }
        if topic_rates.iter().any(|(t, _)| *t == topic) {
            return Err(reject("rates", format!("{} is listed twice", entry.topic)));
        }
        topic_rates.push((topic, entry.max_rate_hz));
    }
    Ok(Settings {
        config: config.clone(),
        bind,
        topic_rates,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Settings, ConfigError> {
        let path = Path::new("robot.toml");
        let value: File = reckon_kit::config::parse(path, text)?;
        check(&Loaded {
            value,
            path: path.to_path_buf(),
            text: text.to_string(),
        })
    }

    #[test]
    fn defaults_are_loopback_without_commands() {
        let settings = parse("").unwrap();
        assert_eq!(settings.bind.to_string(), "127.0.0.1");
        assert_eq!(settings.config.port, 8765);
        assert!(!settings.config.allow_commands);
        assert_eq!(settings.rate_of(registry::FUSED_POSE), 100.0);
    }

    #[test]
    fn per_topic_rates_replace_the_default() {
        let settings = parse(
            "[foxglove]\nmax_rate_hz = 50\nrates = [{ topic = \"create2/sensors\", max_rate_hz = 10 }]\n",
        )
        .unwrap();
        assert_eq!(settings.rate_of(registry::CREATE2_SENSORS), 10.0);
        assert_eq!(settings.rate_of(registry::FUSED_POSE), 50.0);
    }

    #[test]
    fn bad_values_name_the_line_and_key() {
        let cases = [
            (
                "[foxglove]\nbind = \"localhost:8765\"\n",
                "foxglove.bind",
                2,
            ),
            (
                "[foxglove]\nport = 8765\nmax_rate_hz = nan\n",
                "foxglove.max_rate_hz",
                3,
            ),
            (
                "[foxglove]\nscene_rate_hz = -1\n",
                "foxglove.scene_rate_hz",
                2,
            ),
            (
                "[foxglove]\ncommand_validity_ms = 0\n",
                "foxglove.command_validity_ms",
                2,
            ),
            (
                "[foxglove]\ntrajectory_spacing_m = inf\n",
                "foxglove.trajectory_spacing_m",
                2,
            ),
            (
                "[foxglove]\nrates = [{ topic = \"nope\", max_rate_hz = 1 }]\n",
                "foxglove.rates",
                2,
            ),
            (
                "[foxglove]\nrates = [{ topic = \"sim/truth\", max_rate_hz = 1e300 }]\n",
                "foxglove.rates",
                2,
            ),
        ];
        for (text, key, line) in cases {
            match parse(text) {
                Err(ConfigError::Rejected {
                    key: k, line: l, ..
                }) => {
                    assert_eq!((k.as_str(), l), (key, line), "{text}");
                }
                other => panic!("{text}: {other:?}"),
            }
        }
    }

    #[test]
    fn unknown_keys_are_errors() {
        let error = parse("[foxglove]\nallow_comands = true\n").unwrap_err();
        assert!(error.to_string().contains("allow_comands"), "{error}");
    }

    #[test]
    fn the_table_is_read_from_the_daemons_file() {
        let dir =
            std::env::temp_dir().join(format!("reckon-foxglove-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("sim.toml");
        std::fs::write(
            &path,
            "log_dir = \"/x\"\n[services.a]\ncommand = \"a\"\n[foxglove]\nport = 9000\nallow_commands = true\n",
        )
        .unwrap();
        let settings = load(Some(&path)).unwrap();
        assert_eq!(settings.config.port, 9000);
        assert!(settings.config.allow_commands);
        std::fs::write(
            &path,
            "[foxglove]\nport = 9000\nbind = \"::1\"\nmax_rate_hz = -3\n",
        )
        .unwrap();
        let error = load(Some(&path)).unwrap_err().to_string();
        assert!(
            error.contains("sim.toml:4") && error.contains("foxglove.max_rate_hz"),
            "{error}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

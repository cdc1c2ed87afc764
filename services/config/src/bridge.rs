//! The `[bridge]` table of the daemon's configuration (the bridge reads it through
//! `--config {config}`); every error names the file, the line and the key.
//!
//! ```toml
//! [bridge]
//! fleet = "/etc/reckon/fleet"          # this robot's key and certificate (`reckon fleet`)
//! connect = ["tls/192.168.1.10:7447"]   # routers or peers to reach; default: none
//! listen = ["tls/192.168.1.20:7447"]    # default: tls/127.0.0.1:0 (loopback only)
//! multicast = false                     # Zenoh's discovery on the local network (default off)
//! insecure = false                      # plain TCP, no certificates: loopback only
//! command_validity_ms = 1000            # a remote setpoint expires this long after arrival
//! out = [{ topic = "odometry/fused", max_rate_hz = 10 }]   # robot → network (0 = every sample)
//! in = [{ topic = "control/setpoint", max_rate_hz = 20 }]  # network → robot
//! ```

use reckon_ipc_types::{Topic, registry};
use reckon_kit::config::{ConfigError, Loaded};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// One forwarded topic as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicEntry {
    /// Registry topic name.
    pub topic: String,
    /// At most this many messages per second (0 = every sample).
    #[serde(default)]
    pub max_rate_hz: f64,
}

/// The `[bridge]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Zenoh endpoints to connect to (routers or peers), for routed setups.
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on; empty = loopback only (`tls/127.0.0.1:0`).
    pub listen: Vec<String>,
    /// Zenoh multicast discovery on the local network (off unless asked for).
    pub multicast: bool,
    /// The fleet directory holding this robot's key and certificate (mutual TLS and the
    /// fleet's access rules).
    pub fleet: Option<PathBuf>,
    /// Plain TCP without certificates or access rules; refused on anything but loopback.
    pub insecure: bool,
    /// A Zenoh configuration file (JSON5) to start from.
    pub zenoh_config: Option<PathBuf>,
    /// How long a remote setpoint stays valid after it arrived, at most [ms].
    pub command_validity_ms: u64,
    /// Topics from the robot to the network.
    pub out: Vec<TopicEntry>,
    /// Topics from the network to the robot (commands).
    #[serde(rename = "in")]
    pub inbound: Vec<TopicEntry>,
}

fn entry(topic: &Topic, max_rate_hz: f64) -> TopicEntry {
    TopicEntry {
        topic: topic.name.into(),
        max_rate_hz,
    }
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            connect: Vec::new(),
            listen: Vec::new(),
            multicast: false,
            fleet: None,
            insecure: false,
            zenoh_config: None,
            command_validity_ms: 1000,
            out: vec![
                entry(registry::FUSED_POSE, 10.0),
                entry(registry::DEAD_RECKONING, 2.0),
                entry(registry::CREATE2_SENSORS, 2.0),
                entry(registry::COMPASS_HEADING, 2.0),
                entry(registry::DAEMON_STATUS, 0.0),
                entry(registry::DAEMON_EVENTS, 50.0),
            ],
            inbound: vec![entry(registry::SETPOINT, 20.0)],
        }
    }
}

/// Topics the network may command: the bridge publishes these into the robot's memory.
pub const COMMAND_TOPICS: &[&Topic] = &[registry::SETPOINT];

/// A checked forwarding rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Route {
    /// The topic.
    pub topic: &'static Topic,
    /// Its limit (0 = none).
    pub max_rate_hz: f64,
}

/// The checked table.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// As written (defaults filled in).
    pub config: BridgeConfig,
    /// `out`, resolved.
    pub out: Vec<Route>,
    /// `in`, resolved.
    pub inbound: Vec<Route>,
}

#[derive(Debug, Default, Deserialize)]
struct File {
    #[serde(default)]
    bridge: BridgeConfig,
}

/// Reads `[bridge]` from `path` (defaults for what is missing; all defaults without a file).
pub fn load(path: Option<&Path>) -> Result<Settings, ConfigError> {
    check(&reckon_kit::config::load_or_default::<File>(path)?)
}

/// Reads `[bridge]` from the text of the file `path` (defaults for what is missing).
pub fn parse(path: &Path, text: &str) -> Result<Settings, ConfigError> {
    check(&reckon_kit::config::parse_loaded::<File>(path, text)?)
}

/// Checks a parsed file.
fn check(loaded: &Loaded<File>) -> Result<Settings, ConfigError> {
    let config = &loaded.value.bridge;
    let resolve = |entries: &[TopicEntry], key: &str| -> Result<Vec<Route>, ConfigError> {
        let mut routes: Vec<Route> = Vec::new();
        for entry in entries {
            let topic = registry::find(&entry.topic).ok_or_else(|| {
                loaded.reject(
                    &format!("bridge.{key}"),
                    format!("unknown topic {:?} (see `reckon list`)", entry.topic),
                )
            })?;
            if !(entry.max_rate_hz.is_finite() && (0.0..=10_000.0).contains(&entry.max_rate_hz)) {
                return Err(loaded.reject(
                    &format!("bridge.{key}"),
                    format!(
                        "{}: max_rate_hz must be between 0 (every sample) and 10000, got {}",
                        entry.topic, entry.max_rate_hz
                    ),
                ));
            }
            if routes.iter().any(|route| route.topic == topic) {
                return Err(loaded.reject(
                    &format!("bridge.{key}"),
                    format!("{} is listed twice", entry.topic),
                ));
            }
            routes.push(Route {
                topic,
                max_rate_hz: entry.max_rate_hz,
            });
        }
        Ok(routes)
    };
    let out = resolve(&config.out, "out")?;
    let inbound = resolve(&config.inbound, "in")?;
    for route in &inbound {
        if !COMMAND_TOPICS.contains(&route.topic) {
            let allowed: Vec<&str> = COMMAND_TOPICS.iter().map(|t| t.name).collect();
            return Err(loaded.reject(
                "bridge.in",
                format!(
                    "{} cannot be commanded from the network (allowed: {})",
                    route.topic.name,
                    allowed.join(", ")
                ),
            ));
        }
        if !(route.max_rate_hz > 0.0 && route.max_rate_hz <= 1000.0) {
            return Err(loaded.reject(
                "bridge.in",
                format!(
                    "{}: max_rate_hz must be above 0 and at most 1000 (each sender's limit; commands are never unlimited), got {}",
                    route.topic.name, route.max_rate_hz
                ),
            ));
        }
        if out.iter().any(|o| o.topic == route.topic) {
            return Err(loaded.reject(
                "bridge.in",
                format!(
                    "{} is in both `out` and `in`: the bridge would send its own commands back",
                    route.topic.name
                ),
            ));
        }
    }
    if !(1..=60_000).contains(&config.command_validity_ms) {
        return Err(loaded.reject("bridge.command_validity_ms", "must be between 1 and 60000"));
    }
    for (key, endpoints) in [("connect", &config.connect), ("listen", &config.listen)] {
        if let Some(bad) = endpoints.iter().find(|e| !e.contains('/')) {
            return Err(loaded.reject(
                &format!("bridge.{key}"),
                format!("{bad:?} is not a Zenoh endpoint (like \"tcp/192.168.1.10:7447\")"),
            ));
        }
    }
    Ok(Settings {
        config: config.clone(),
        out,
        inbound,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Settings, String> {
        let path = Path::new("robot.toml");
        let value = reckon_kit::config::parse::<File>(path, text).map_err(|e| e.to_string())?;
        check(&Loaded {
            value,
            path: path.into(),
            text: text.into(),
        })
        .map_err(|e| e.to_string())
    }

    #[test]
    fn defaults_forward_the_pose_and_accept_setpoints() {
        let settings = parse("[services.x]\ncommand = \"y\"\n").unwrap();
        assert!(!settings.config.multicast);
        assert!(!settings.config.insecure);
        assert_eq!(settings.out[0].topic, registry::FUSED_POSE);
        assert_eq!(settings.inbound[0].topic, registry::SETPOINT);
        let shipped = parse(include_str!("../../../config/sim.toml")).unwrap();
        assert!(!shipped.out.is_empty());
    }

    #[test]
    fn errors_name_the_line_and_the_key() {
        let error = parse("[bridge]\nout = [{ topic = \"no/such\" }]\n").unwrap_err();
        assert!(error.starts_with("robot.toml:2:"), "{error}");
        assert!(
            error.contains("bridge.out") && error.contains("no/such"),
            "{error}"
        );
        let error =
            parse("[bridge]\nmulticast = true\nin = [{ topic = \"sim/faults\" }]\n").unwrap_err();
        assert!(error.starts_with("robot.toml:3:"), "{error}");
        assert!(error.contains("cannot be commanded"), "{error}");
        let error = parse("[bridge]\nout = [{ topic = \"odometry/fused\", max_rate_hz = -1 }]\n")
            .unwrap_err();
        assert!(error.contains("max_rate_hz"), "{error}");
        let error = parse("[bridge]\nin = [{ topic = \"control/setpoint\", max_rate_hz = 0 }]\n")
            .unwrap_err();
        assert!(error.contains("never unlimited"), "{error}");
        let error = parse("[bridge]\nconnect = [\"192.168.1.1\"]\n").unwrap_err();
        assert!(error.contains("not a Zenoh endpoint"), "{error}");
        let error = parse("[bridge]\nmulticats = false\n").unwrap_err();
        assert!(
            error.contains("robot.toml:2") && error.contains("multicats"),
            "{error}"
        );
        let error = parse(
            "[bridge]\nout = [{ topic = \"control/setpoint\" }]\nin = [{ topic = \"control/setpoint\", max_rate_hz = 20 }]\n",
        )
        .unwrap_err();
        assert!(error.contains("both"), "{error}");
    }
}

//! The Zenoh session every reckon process opens alike: peer mode, Zenoh's multicast discovery
//! on the local network unless turned off, endpoints to connect to for routed setups.

use anyhow::{Context, anyhow};
use std::path::PathBuf;
use zenoh::Wait;

/// How to reach the other robots and the ground station. Flags override the environment,
/// which overrides the `[bridge]` table.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh endpoints to connect to (routers or peers), e.g. tcp/192.168.1.10:7447; repeat
    /// or separate with commas.
    #[arg(long = "connect", env = "RECKON_ZENOH_CONNECT", value_delimiter = ',')]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on, e.g. tcp/0.0.0.0:7447 (default: Zenoh's, tcp on every
    /// interface, any port).
    #[arg(long = "listen", env = "RECKON_ZENOH_LISTEN", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// No multicast discovery on the local network (then give --connect).
    #[arg(
        long,
        env = "RECKON_ZENOH_NO_MULTICAST",
        value_parser = clap::builder::BoolishValueParser::new()
    )]
    pub no_multicast: bool,
    /// A Zenoh configuration file (JSON5) to start from; the options above override it.
    #[arg(long, env = "RECKON_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
}

/// What the session is opened with, after merging flags, environment and configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionOptions {
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Endpoints to listen on (empty = Zenoh's default).
    pub listen: Vec<String>,
    /// Multicast discovery.
    pub multicast: bool,
    /// Base configuration file.
    pub zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    /// The options of a tool (no configuration file behind them).
    pub fn options(&self) -> SessionOptions {
        self.over(&crate::config::BridgeConfig::default())
    }

    /// These arguments over the `[bridge]` table: each list given here replaces the table's.
    pub fn over(&self, config: &crate::config::BridgeConfig) -> SessionOptions {
        let pick = |mine: &Vec<String>, theirs: &Vec<String>| {
            let mine: Vec<String> = mine
                .iter()
                .map(|e| e.trim().to_string())
                .filter(|e| !e.is_empty())
                .collect();
            if mine.is_empty() {
                theirs.clone()
            } else {
                mine
            }
        };
        SessionOptions {
            connect: pick(&self.connect, &config.connect),
            listen: pick(&self.listen, &config.listen),
            multicast: config.multicast && !self.no_multicast,
            zenoh_config: self
                .zenoh_config
                .clone()
                .or_else(|| config.zenoh_config.clone()),
        }
    }
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// The Zenoh configuration of `options`.
pub fn zenoh_config(options: &SessionOptions) -> anyhow::Result<zenoh::Config> {
    let mut config = match &options.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| anyhow!("Zenoh configuration {}: {e}", path.display()))?,
        None => zenoh::Config::default(),
    };
    let mut set = |key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| anyhow!("Zenoh setting {key} = {value}: {e}"))
    };
    set("mode", "\"peer\"".into())?;
    if !options.connect.is_empty() {
        set("connect/endpoints", json_list(&options.connect))?;
    }
    if !options.listen.is_empty() {
        set("listen/endpoints", json_list(&options.listen))?;
    }
    set("scouting/multicast/enabled", options.multicast.to_string())?;
    Ok(config)
}

/// Opens the session.
pub fn open(options: &SessionOptions) -> anyhow::Result<zenoh::Session> {
    let config = zenoh_config(options)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| {
            format!(
                "opening the Zenoh session (connect {:?}, listen {:?}, multicast {})",
                options.connect, options.listen, options.multicast
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_replace_the_table_and_can_turn_multicast_off() {
        let config = crate::config::BridgeConfig {
            connect: vec!["tcp/10.0.0.1:7447".into()],
            ..Default::default()
        };
        let none = ZenohArgs::default();
        assert_eq!(none.over(&config).connect, ["tcp/10.0.0.1:7447"]);
        assert!(none.over(&config).multicast);
        let args = ZenohArgs {
            connect: vec!["tcp/127.0.0.1:7000".into(), " ".into()],
            no_multicast: true,
            ..Default::default()
        };
        let options = args.over(&config);
        assert_eq!(options.connect, ["tcp/127.0.0.1:7000"]);
        assert!(!options.multicast);
        assert!(zenoh_config(&options).is_ok());
    }

    #[test]
    fn a_bad_endpoint_is_a_clear_error() {
        let options = SessionOptions {
            connect: vec!["nonsense".into()],
            listen: vec![],
            multicast: false,
            zenoh_config: None,
        };
        let error = zenoh_config(&options)
            .and_then(|c| zenoh::open(c).wait().map_err(|e| anyhow!("{e}")))
            .unwrap_err();
        assert!(format!("{error:#}").contains("nonsense"), "{error:#}");
    }
}

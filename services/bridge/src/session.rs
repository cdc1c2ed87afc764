//! The Zenoh session every reckon process opens alike: peer mode, mutual TLS with the fleet's
//! certificates and the access rules generated from the fleet ([`crate::fleet`]), explicit
//! endpoints (loopback unless configured), no multicast discovery unless configured, a
//! message-size limit of a few KiB. Plain TCP only with `insecure`, and then only on loopback.
//!
//! A user's own Zenoh file (`zenoh_config`) is a base: a key in it that one of reckon's
//! settings would set to something else is an error naming both, never silently overridden.

use crate::fleet::{self, Identity, Role};
use anyhow::{Context, anyhow, bail};
use std::path::{Path, PathBuf};
use zenoh::Wait;

/// Largest message a reckon session takes or sends [bytes]: the largest sample (the daemon's
/// status, 1184 bytes) and the bridge's info with room to spare. Zenoh's default is 1 GiB.
pub const MAX_MESSAGE_BYTES: usize = 8192;

/// The name of the dev fleet directory inside a stack's runtime directory
/// (`reckon up --robots N` makes it; tools on the same machine find it).
pub const DEV_FLEET: &str = "fleet";
/// In a dev fleet: the endpoints its robots listen on, one per line.
pub const DEV_ENDPOINTS: &str = "endpoints";

/// How to reach the other robots and the ground station. Flags override the environment,
/// which overrides the `[bridge]` table.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh endpoints to connect to (routers or peers), e.g. tls/192.168.1.10:7447; repeat
    /// or separate with commas.
    #[arg(long = "connect", env = "RECKON_ZENOH_CONNECT", value_delimiter = ',')]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on (default: a robot's bridge tls/127.0.0.1:0, loopback only,
    /// any port; a tool none, it only connects); e.g. tls/192.168.1.20:7447 to be reachable.
    #[arg(long = "listen", env = "RECKON_ZENOH_LISTEN", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// Zenoh's multicast discovery on the local network (off by default: give --connect).
    #[arg(
        long,
        env = "RECKON_ZENOH_MULTICAST",
        value_parser = clap::builder::BoolishValueParser::new()
    )]
    pub multicast: bool,
    /// No multicast discovery, even when the [bridge] table turns it on.
    #[arg(
        long,
        env = "RECKON_ZENOH_NO_MULTICAST",
        value_parser = clap::builder::BoolishValueParser::new(),
        conflicts_with = "multicast"
    )]
    pub no_multicast: bool,
    /// A Zenoh configuration file (JSON5) to start from; a key in it that reckon sets
    /// differently is an error.
    #[arg(long, env = "RECKON_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// The fleet directory with this member's key and certificate (`reckon fleet init`);
    /// default: the [bridge] table's, else the fleet of a `reckon up --robots N` on this machine.
    #[arg(long, env = "RECKON_FLEET")]
    pub fleet: Option<PathBuf>,
    /// Which station of the fleet this is (default: the only station whose key is there).
    #[arg(long = "as", env = "RECKON_FLEET_AS", value_name = "NAME")]
    pub as_name: Option<String>,
    /// Plain TCP without certificates or access rules: loopback endpoints only, for
    /// development.
    #[arg(
        long,
        env = "RECKON_ZENOH_INSECURE",
        value_parser = clap::builder::BoolishValueParser::new()
    )]
    pub insecure: bool,
}

/// Who opens the session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Who<'a> {
    /// The bridge of the robot with this id.
    Robot(&'a str),
    /// A ground station's tool (or a tool on a robot reaching others).
    Station,
}

/// How the session is secured.
#[derive(Debug, Clone, PartialEq)]
pub enum Security {
    /// Mutual TLS with a fleet identity, access rules generated from the fleet.
    Fleet(Identity),
    /// Plain TCP on loopback, no access rules.
    Insecure,
}

/// What the session is opened with, after merging flags, environment and configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionOptions {
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Multicast discovery.
    pub multicast: bool,
    /// Base configuration file.
    pub zenoh_config: Option<PathBuf>,
    /// Certificates and access rules, or none.
    pub security: Security,
}

impl SessionOptions {
    /// The name this session's certificate carries, or "insecure".
    pub fn identity_name(&self) -> &str {
        match &self.security {
            Security::Fleet(identity) => &identity.name,
            Security::Insecure => "insecure",
        }
    }
}

/// The runtime directory of the stack under `RECKON_PREFIX` (or the default prefix).
fn local_runtime_dir() -> Option<PathBuf> {
    let prefix = std::env::var("RECKON_PREFIX")
        .unwrap_or_else(|_| reckon_kit::node::DEFAULT_PREFIX.to_string());
    let prefix = reckon_kit::Prefix::new(&prefix).ok()?;
    Some(reckon_kit::paths::runtime_dir(&prefix))
}

/// The dev fleet of a `reckon up --robots N` on this machine, if there is one.
pub fn local_dev_fleet() -> Option<PathBuf> {
    let dir = local_runtime_dir()?.join(DEV_FLEET);
    dir.join(fleet::MANIFEST).is_file().then_some(dir)
}

/// The endpoints the robots of a dev fleet listen on.
pub fn dev_endpoints(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join(DEV_ENDPOINTS))
        .map(|text| {
            text.lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with('#'))
                .map(String::from)
                .collect()
        })
        .unwrap_or_default()
}

fn clean(list: &[String]) -> Vec<String> {
    list.iter()
        .map(|e| e.trim().to_string())
        .filter(|e| !e.is_empty())
        .collect()
}

/// Whether `endpoint` (`proto/HOST:PORT[#…]`) names a loopback address.
pub fn is_loopback(endpoint: &str) -> bool {
    let Some((_, address)) = endpoint.split_once('/') else {
        return false;
    };
    let address = address.split(['#', '?']).next().unwrap_or("");
    let host = match address.rsplit_once(':') {
        Some((host, _port)) => host,
        None => address,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Checks every endpoint against the security mode.
pub fn check_endpoints(options: &SessionOptions) -> anyhow::Result<()> {
    for (what, list) in [("connect", &options.connect), ("listen", &options.listen)] {
        for endpoint in list {
            let Some((protocol, _)) = endpoint.split_once('/') else {
                bail!(
                    "{what} {endpoint:?} is not a Zenoh endpoint (like \"tls/192.168.1.10:7447\")"
                );
            };
            match &options.security {
                Security::Fleet(_) if protocol != "tls" => bail!(
                    "{what} {endpoint:?}: the fleet's sessions use mutual TLS (tls/HOST:PORT); plain {protocol} only with insecure = true, and only on loopback"
                ),
                Security::Insecure if protocol != "tcp" || !is_loopback(endpoint) => bail!(
                    "{what} {endpoint:?}: insecure sessions (no certificates) are for loopback only (tcp/127.0.0.1:PORT); use a fleet (`reckon fleet init`) for anything else"
                ),
                _ => {}
            }
        }
    }
    Ok(())
}

impl ZenohArgs {
    /// The options of a ground station's tool (no configuration file behind them).
    pub fn options(&self) -> anyhow::Result<SessionOptions> {
        self.over(&crate::config::BridgeConfig::default(), Who::Station)
    }

    /// These arguments over the `[bridge]` table: each list given here replaces the table's.
    pub fn over(
        &self,
        config: &crate::config::BridgeConfig,
        who: Who<'_>,
    ) -> anyhow::Result<SessionOptions> {
        let pick = |mine: &[String], theirs: &[String]| {
            let mine = clean(mine);
            if mine.is_empty() { clean(theirs) } else { mine }
        };
        let mut connect = pick(&self.connect, &config.connect);
        let mut listen = pick(&self.listen, &config.listen);
        let insecure = self.insecure || config.insecure;
        let fleet_dir = self.fleet.clone().or_else(|| config.fleet.clone());
        let security = if insecure {
            if self.fleet.is_some() {
                bail!("--insecure and --fleet exclude each other");
            }
            Security::Insecure
        } else {
            let (dir, dev) = match fleet_dir {
                Some(dir) => (dir, false),
                None => match (who, local_dev_fleet()) {
                    (Who::Station, Some(dir)) => (dir, true),
                    _ => bail!(
                        "no fleet: give --fleet DIR (or RECKON_FLEET, or [bridge] fleet) with this {}'s certificate (`reckon fleet init DIR`, `reckon fleet issue …`), or insecure = true for loopback only",
                        if matches!(who, Who::Robot(_)) {
                            "robot"
                        } else {
                            "station"
                        }
                    ),
                },
            };
            let identity = match who {
                Who::Robot(id) => fleet::identity(&dir, Some(id), &[Role::Robot])?,
                Who::Station => fleet::identity(
                    &dir,
                    self.as_name.as_deref(),
                    &[Role::Operator, Role::Observer],
                )?,
            };
            if dev && connect.is_empty() {
                connect = dev_endpoints(&dir);
            }
            Security::Fleet(identity)
        };
        // A robot listens on loopback unless told otherwise; a station's tool only connects
        // (nothing listens, nothing to advertise) unless told to listen.
        if listen.is_empty() && matches!(who, Who::Robot(_)) {
            listen = vec![if insecure {
                "tcp/127.0.0.1:0".to_string()
            } else {
                "tls/127.0.0.1:0".to_string()
            }];
        }
        let options = SessionOptions {
            connect,
            listen,
            multicast: (config.multicast || self.multicast) && !self.no_multicast,
            zenoh_config: self
                .zenoh_config
                .clone()
                .or_else(|| config.zenoh_config.clone()),
            security,
        };
        check_endpoints(&options)?;
        Ok(options)
    }
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

fn json_path(path: &Path) -> String {
    serde_json::to_string(&path.to_string_lossy()).unwrap_or_default()
}

/// What reckon sets over Zenoh's defaults for `options`, as one JSON object by key path
/// (`reckon fleet acl` prints it).
pub fn generated(options: &SessionOptions) -> serde_json::Value {
    settings(options)
        .into_iter()
        .map(|(key, value, _)| {
            let value = serde_json::from_str(&value).unwrap_or(serde_json::Value::String(value));
            (key.to_string(), value)
        })
        .collect::<serde_json::Map<_, _>>()
        .into()
}

/// The keys reckon sets, with the setting that asks for each (for conflict messages).
fn settings(options: &SessionOptions) -> Vec<(&'static str, String, &'static str)> {
    let mut out = vec![
        ("mode", "\"peer\"".to_string(), "reckon (peer mode)"),
        (
            "listen/endpoints",
            json_list(&options.listen),
            "[bridge] listen / --listen",
        ),
        (
            "scouting/multicast/enabled",
            options.multicast.to_string(),
            "[bridge] multicast / --multicast",
        ),
        (
            "transport/link/rx/max_message_size",
            MAX_MESSAGE_BYTES.to_string(),
            "reckon's message-size limit",
        ),
        (
            "transport/link/tx/batch_size",
            MAX_MESSAGE_BYTES.to_string(),
            "reckon's message-size limit",
        ),
    ];
    if !options.connect.is_empty() {
        out.push((
            "connect/endpoints",
            json_list(&options.connect),
            "[bridge] connect / --connect",
        ));
    }
    if let Security::Fleet(identity) = &options.security {
        let fleet = "the fleet's identity (--fleet, [bridge] fleet)";
        let (ca, cert, key) = (identity.ca(), identity.cert(), identity.key());
        for (name, path) in [
            ("root_ca_certificate", &ca),
            ("listen_certificate", &cert),
            ("listen_private_key", &key),
            ("connect_certificate", &cert),
            ("connect_private_key", &key),
        ] {
            out.push((tls_key(name), json_path(path), fleet));
        }
        out.push((tls_key("enable_mtls"), "true".into(), fleet));
        // The certificate's common name is the identity the access rules check; host names
        // are not (robots are reached by address).
        out.push((tls_key("verify_name_on_connect"), "false".into(), fleet));
        let commands: Vec<&str> = crate::config::COMMAND_TOPICS
            .iter()
            .map(|t| t.name)
            .collect();
        out.push((
            "access_control",
            identity.acl(&commands).to_string(),
            "the fleet's access rules (`reckon fleet acl`)",
        ));
    }
    out
}

fn tls_key(name: &str) -> &'static str {
    match name {
        "root_ca_certificate" => "transport/link/tls/root_ca_certificate",
        "listen_certificate" => "transport/link/tls/listen_certificate",
        "listen_private_key" => "transport/link/tls/listen_private_key",
        "connect_certificate" => "transport/link/tls/connect_certificate",
        "connect_private_key" => "transport/link/tls/connect_private_key",
        "enable_mtls" => "transport/link/tls/enable_mtls",
        _ => "transport/link/tls/verify_name_on_connect",
    }
}

fn get(config: &zenoh::Config, key: &str) -> serde_json::Value {
    config
        .get_json(key)
        .ok()
        .and_then(|text| serde_json::from_str(&text).ok())
        .unwrap_or(serde_json::Value::Null)
}

/// The Zenoh configuration of `options`.
pub fn zenoh_config(options: &SessionOptions) -> anyhow::Result<zenoh::Config> {
    let (mut config, base) = match &options.zenoh_config {
        Some(path) => (
            zenoh::Config::from_file(path)
                .map_err(|e| anyhow!("Zenoh configuration {}: {e}", path.display()))?,
            Some(path),
        ),
        None => (zenoh::Config::default(), None),
    };
    let default = zenoh::Config::default();
    for (key, value, setting) in settings(options) {
        if let Some(path) = base {
            let theirs = get(&config, key);
            let ours: serde_json::Value = serde_json::from_str(&value).unwrap_or_default();
            if theirs != get(&default, key) && theirs != ours {
                bail!(
                    "{} sets {key} = {theirs}, but {setting} needs {ours}: remove it from the file or change the reckon setting",
                    path.display()
                );
            }
        }
        config
            .insert_json5(key, &value)
            .map_err(|e| anyhow!("Zenoh setting {key} = {value}: {e}"))?;
    }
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
                "opening the Zenoh session as {} (connect {:?}, listen {:?}, multicast {})",
                options.identity_name(),
                options.connect,
                options.listen,
                options.multicast
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn insecure(connect: &[&str]) -> SessionOptions {
        SessionOptions {
            connect: connect.iter().map(|s| s.to_string()).collect(),
            listen: vec!["tcp/127.0.0.1:0".into()],
            multicast: false,
            zenoh_config: None,
            security: Security::Insecure,
        }
    }

    #[test]
    fn flags_replace_the_table_and_multicast_is_off_unless_asked() {
        let config = crate::config::BridgeConfig {
            connect: vec!["tcp/127.0.0.2:7447".into()],
            insecure: true,
            ..Default::default()
        };
        let none = ZenohArgs::default();
        let options = none.over(&config, Who::Robot("r1")).unwrap();
        assert_eq!(options.connect, ["tcp/127.0.0.2:7447"]);
        assert_eq!(options.listen, ["tcp/127.0.0.1:0"]);
        assert!(!options.multicast);
        let args = ZenohArgs {
            connect: vec!["tcp/127.0.0.1:7000".into(), " ".into()],
            multicast: true,
            ..Default::default()
        };
        let options = args.over(&config, Who::Robot("r1")).unwrap();
        assert_eq!(options.connect, ["tcp/127.0.0.1:7000"]);
        assert!(options.multicast);
        assert!(zenoh_config(&options).is_ok());
    }

    #[test]
    fn insecure_is_loopback_only_and_a_fleet_is_tls_only() {
        assert!(is_loopback("tcp/127.0.0.1:7447"));
        assert!(is_loopback("tcp/[::1]:7447#so_sndbuf=1"));
        assert!(is_loopback("tcp/localhost:1"));
        assert!(!is_loopback("tcp/0.0.0.0:7447"));
        assert!(!is_loopback("tcp/[::]:0"));
        assert!(!is_loopback("tcp/10.0.0.1:7447"));
        let error = check_endpoints(&insecure(&["tcp/10.0.0.1:7447"])).unwrap_err();
        assert!(error.to_string().contains("loopback only"), "{error}");
        let error = check_endpoints(&insecure(&["tls/127.0.0.1:7447"])).unwrap_err();
        assert!(error.to_string().contains("loopback only"), "{error}");
        let args = ZenohArgs {
            listen: vec!["tcp/[::]:0".into()],
            insecure: true,
            ..Default::default()
        };
        assert!(args.options().is_err());
        // No fleet anywhere: a clear error, not an open session.
        let lost = ZenohArgs {
            fleet: Some("/nonexistent/fleet".into()),
            ..Default::default()
        };
        let error = lost.options().unwrap_err();
        assert!(format!("{error:#}").contains("fleet init"), "{error:#}");
    }

    #[test]
    fn a_users_file_is_never_silently_overridden() {
        let dir = std::env::temp_dir().join(format!("reckon-zconf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("zenoh.json5");
        std::fs::write(&file, "{ scouting: { multicast: { enabled: true } } }").unwrap();
        let mut options = insecure(&[]);
        options.zenoh_config = Some(file.clone());
        let error = zenoh_config(&options).unwrap_err().to_string();
        assert!(
            error.contains("scouting/multicast/enabled") && error.contains("[bridge] multicast"),
            "{error}"
        );
        // Agreeing is fine; keys reckon does not set are the user's.
        options.multicast = true;
        assert!(zenoh_config(&options).is_ok());
        std::fs::write(&file, "{ transport: { link: { tx: { lease: 3000 } } } }").unwrap();
        options.multicast = false;
        let config = zenoh_config(&options).unwrap();
        assert_eq!(get(&config, "transport/link/tx/lease"), 3000);
        assert_eq!(
            get(&config, "transport/link/rx/max_message_size"),
            MAX_MESSAGE_BYTES
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_bad_endpoint_is_a_clear_error() {
        let error = check_endpoints(&insecure(&["nonsense"])).unwrap_err();
        assert!(format!("{error:#}").contains("nonsense"), "{error:#}");
    }
}

//! The daemon's configuration: services, restart policy, escalation. Validated before anything
//! starts; every error names the file, the line and the key.

use reckon_kit::config::{ConfigError, Loaded};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The configuration shipped for the simulator (`config/sim.toml`), used when none is given.
pub const EMBEDDED_SIM_CONFIG: &str = include_str!("../../config/sim.toml");

/// When a service that ended is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Always (even after a clean exit).
    Always,
    /// Only after a failure: non-zero exit, a signal, or a hang.
    OnFailure,
    /// Never.
    Never,
}

/// What happens when a service gives up (exceeds its restart intensity).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Escalation {
    /// Command the robot to zero speed and keep it stopped until an operator restarts.
    SafeStop,
    /// Stop the whole stack and end the daemon.
    Shutdown,
    /// Only report it.
    None,
}

/// One supervised service, as written in the file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceConfig {
    /// Program: a reckon binary name (looked up next to the daemon first), or a path.
    pub command: String,
    /// Arguments; `{prefix}`, `{run_dir}`, `{state_dir}`, `{logs_dir}`, `{config}` (this file's path) and `{robot_id}` are
    /// replaced.
    #[serde(default)]
    pub args: Vec<String>,
    /// Extra environment.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Services that must be ready before this one starts.
    #[serde(default)]
    pub depends_on: Vec<String>,
    /// Started with the stack; `false`: configured, but started only by `reckon start NAME`
    /// or `reckond --enable NAME` (an optional service, like the bridge).
    #[serde(default = "default_enabled")]
    pub enabled: bool,
    /// Restart policy.
    #[serde(default = "default_restart")]
    pub restart: RestartPolicy,
    /// First restart delay [ms].
    #[serde(default = "default_backoff_initial_ms")]
    pub backoff_initial_ms: u64,
    /// Largest restart delay [ms].
    #[serde(default = "default_backoff_max_ms")]
    pub backoff_max_ms: u64,
    /// Random spread of each delay, as a fraction (0.2 = ±20%).
    #[serde(default = "default_backoff_jitter")]
    pub backoff_jitter: f64,
    /// Restarts allowed within `period_s` before the service is marked failed.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// The restart-intensity window [s].
    #[serde(default = "default_period_s")]
    pub period_s: f64,
    /// After running this long, the backoff starts again from its initial value [s].
    #[serde(default = "default_stable_after_s")]
    pub stable_after_s: f64,
    /// The first heartbeat must come within this [ms].
    #[serde(default = "default_ready_timeout_ms")]
    pub ready_timeout_ms: u64,
    /// No heartbeat for this long means hung: SIGKILL and restart [ms]; at least
    /// [`MIN_HEARTBEAT_TIMEOUT_MS`].
    #[serde(default = "default_heartbeat_timeout_ms")]
    pub heartbeat_timeout_ms: u64,
    /// After SIGTERM, SIGKILL when still alive after this long [ms].
    #[serde(default = "default_stop_timeout_ms")]
    pub stop_timeout_ms: u64,
    /// What to do when it fails for good; default: safe stop for the services that move the
    /// robot (serial-driver, odometry, heading-controller), none for the others.
    pub escalation: Option<Escalation>,
    /// Scheduling policy: `other` (default), `batch`, `idle`, `fifo` or `rr`
    /// ([`crate::scheduling`]); a realtime one the daemon may not grant falls back to `other`
    /// with one warning.
    #[serde(default)]
    pub sched_policy: crate::scheduling::Policy,
    /// Realtime priority 1..=99, for `fifo` and `rr` (the unit's `LimitRTPRIO=` caps it).
    pub sched_priority: Option<i64>,
    /// Nice value −20..=19, for `other` and `batch`.
    pub nice: Option<i64>,
    /// CPUs it may run on; default: all.
    #[serde(default)]
    pub cpus: Vec<i64>,
    /// Lock its memory (`mlockall`) and pre-fault its stack: for the control path.
    #[serde(default)]
    pub lock_memory: bool,
    /// Keep a warm standby: a second process, started while the first runs, with its node and
    /// ports open, waiting (`reckon_kit::standby`); a crash promotes it instead of starting
    /// a new process. The first restart after a stable run is then immediate; later ones in a
    /// row still wait their backoff. The service must call `reckon_kit::standby::hold`.
    #[serde(default)]
    pub standby: bool,
}

/// The daemon's own scheduling (`[daemon]`); its children do not inherit it.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonSelf {
    /// As a service's `sched_policy`.
    #[serde(default)]
    pub sched_policy: crate::scheduling::Policy,
    /// As a service's `sched_priority`.
    pub sched_priority: Option<i64>,
    /// As a service's `nice`.
    pub nice: Option<i64>,
    // No CPU set: the children would inherit it (pin reckond with the unit's CPUAffinity=).
}

fn default_enabled() -> bool {
    true
}
fn default_restart() -> RestartPolicy {
    RestartPolicy::Always
}
fn default_backoff_initial_ms() -> u64 {
    100
}
fn default_backoff_max_ms() -> u64 {
    5000
}
fn default_backoff_jitter() -> f64 {
    0.2
}
fn default_max_restarts() -> u32 {
    5
}
fn default_period_s() -> f64 {
    30.0
}
fn default_stable_after_s() -> f64 {
    10.0
}
fn default_ready_timeout_ms() -> u64 {
    5000
}
/// The shortest `heartbeat_timeout_ms` taken: three heartbeat periods.
pub const MIN_HEARTBEAT_TIMEOUT_MS: u64 =
    3 * reckon_kit::heartbeat::HEARTBEAT_PERIOD.as_millis() as u64;

fn default_heartbeat_timeout_ms() -> u64 {
    1000
}
fn default_stop_timeout_ms() -> u64 {
    2000
}

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    /// iceoryx2 prefix (the `--prefix` flag and RECKON_PREFIX override it).
    pub prefix: Option<String>,
    /// This robot's id on the network (`{robot_id}`; `--robot-id` and RECKON_ROBOT_ID
    /// override it; default: the host name).
    pub robot_id: Option<String>,
    /// Whether the control API takes fault injections (`reckon fault kill`, `hang`): on in
    /// simulation, off on a robot (the default). Stop, start, restart and shutdown stay.
    #[serde(default)]
    pub allow_fault_injection: bool,
    /// Where the daemon writes its log; relative paths are relative to the config file.
    /// Default: the logs dir (`$LOGS_DIRECTORY`, else the stack's private runtime dir).
    #[serde(default)]
    pub log_dir: Option<PathBuf>,
    /// The daemon's own scheduling.
    pub daemon: Option<DaemonSelf>,
    /// Services by name.
    pub services: BTreeMap<String, ServiceConfig>,
    /// Settings of the serial driver, read by it when started with `--config {config}`.
    pub serial: Option<toml::Table>,
    /// Settings of the heading controller (`--config {config}`).
    pub pid: Option<toml::Table>,
    /// Settings of the compass driver (`--config {config}`); `reckon calibrate compass`
    /// writes `[compass.calibration]`.
    pub compass: Option<toml::Table>,
    /// Settings of the Zenoh bridge (`--config {config}`).
    pub bridge: Option<toml::Table>,
    /// Settings of the Foxglove live view (`--config {config}`).
    pub foxglove: Option<toml::Table>,
    /// Settings of the estimator (`--config {config}`); `reckon calibrate odometry` writes
    /// `[odometry.calibration]`.
    pub odometry: Option<toml::Table>,
}

/// Services whose failure leaves the robot uncontrolled: they escalate to a safe stop.
pub const MOTION_SERVICES: &[&str] = &["serial-driver", "odometry", "heading-controller"];

impl ServiceConfig {
    /// Its scheduling (checked by [`validate`]; the default when the keys are wrong).
    pub fn scheduling(&self) -> crate::scheduling::Scheduling {
        crate::scheduling::Scheduling::new(
            self.sched_policy,
            self.sched_priority,
            self.nice,
            &self.cpus,
        )
        .unwrap_or_default()
    }

    /// The escalation that applies.
    pub fn effective_escalation(&self, name: &str) -> Escalation {
        self.escalation
            .unwrap_or(if MOTION_SERVICES.contains(&name) {
                Escalation::SafeStop
            } else {
                Escalation::None
            })
    }
}

/// A validated configuration, with services in start order.
#[derive(Debug, Clone)]
pub struct Validated {
    /// The parsed file.
    pub config: DaemonConfig,
    /// Service names in dependency order (dependencies first).
    pub start_order: Vec<String>,
    /// The file (or `<embedded sim.toml>`).
    pub path: PathBuf,
}

/// Loads and validates `path`, or the embedded sim configuration when `None`.
pub fn load(path: Option<&Path>) -> Result<Validated, ConfigError> {
    let loaded: Loaded<DaemonConfig> = match path {
        Some(path) => reckon_kit::config::load(path)?,
        None => {
            let path = PathBuf::from("<embedded config/sim.toml>");
            let value = reckon_kit::config::parse(&path, EMBEDDED_SIM_CONFIG)?;
            Loaded {
                value,
                path,
                text: EMBEDDED_SIM_CONFIG.to_string(),
            }
        }
    };
    validate(loaded)
}

/// Checks values, names and dependencies.
pub fn validate(loaded: Loaded<DaemonConfig>) -> Result<Validated, ConfigError> {
    let config = &loaded.value;
    if config.services.is_empty() {
        return Err(loaded.reject("services", "no services configured"));
    }
    if config.services.len() > reckon_ipc_types::MAX_SERVICES {
        return Err(loaded.reject(
            "services",
            format!(
                "{} services; at most {} are supported",
                config.services.len(),
                reckon_ipc_types::MAX_SERVICES
            ),
        ));
    }
    if let Some(prefix) = &config.prefix
        && let Err(error) = reckon_kit::Prefix::new(prefix)
    {
        return Err(loaded.reject("prefix", error.to_string()));
    }
    if let Some(id) = &config.robot_id
        && let Err(error) = reckon_kit::validate_robot_id(id)
    {
        return Err(loaded.reject("robot_id", error));
    }
    if let Some(daemon) = &config.daemon
        && let Err((field, message)) = crate::scheduling::Scheduling::new(
            daemon.sched_policy,
            daemon.sched_priority,
            daemon.nice,
            &[],
        )
    {
        return Err(loaded.reject(&format!("daemon.{field}"), message));
    }
    for (name, service) in &config.services {
        let key = |field: &str| format!("services.{name}.{field}");
        if name.is_empty()
            || name.len() > 32
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(loaded.reject(
                &format!("services.{name}"),
                "service names have 1 to 32 letters, digits, '-' or '_'",
            ));
        }
        if service.command.trim().is_empty() {
            return Err(loaded.reject(&key("command"), "empty command"));
        }
        if let Err((field, message)) = crate::scheduling::Scheduling::new(
            service.sched_policy,
            service.sched_priority,
            service.nice,
            &service.cpus,
        ) {
            return Err(loaded.reject(&key(field), message));
        }
        if service.standby && service.restart == RestartPolicy::Never {
            return Err(loaded.reject(
                &key("standby"),
                "a standby is only ever promoted by a restart: restart = \"never\" never uses it",
            ));
        }
        if service.backoff_initial_ms > service.backoff_max_ms {
            return Err(loaded.reject(&key("backoff_initial_ms"), "larger than backoff_max_ms"));
        }
        if !(0.0..=1.0).contains(&service.backoff_jitter) {
            return Err(loaded.reject(&key("backoff_jitter"), "must be between 0 and 1"));
        }
        if service.period_s.is_nan() || service.period_s <= 0.0 {
            return Err(loaded.reject(&key("period_s"), "must be positive"));
        }
        for (field, value) in [
            ("ready_timeout_ms", service.ready_timeout_ms),
            ("heartbeat_timeout_ms", service.heartbeat_timeout_ms),
            ("stop_timeout_ms", service.stop_timeout_ms),
        ] {
            if value == 0 {
                return Err(loaded.reject(&key(field), "must be positive"));
            }
        }
        if service.heartbeat_timeout_ms < MIN_HEARTBEAT_TIMEOUT_MS {
            return Err(loaded.reject(
                &key("heartbeat_timeout_ms"),
                format!(
                    "must be at least {MIN_HEARTBEAT_TIMEOUT_MS} ms: services beat every {} ms, \
                     later when a beat waits for a wake-up to ride on",
                    reckon_kit::heartbeat::HEARTBEAT_PERIOD.as_millis()
                ),
            ));
        }
        for dependency in &service.depends_on {
            if !config.services.contains_key(dependency) {
                return Err(loaded.reject(
                    &key("depends_on"),
                    format!("unknown service {dependency:?}"),
                ));
            }
            if dependency == name {
                return Err(loaded.reject(&key("depends_on"), "a service cannot depend on itself"));
            }
        }
    }
    let start_order = topological_order(config).map_err(|cycle| {
        loaded.reject(
            &format!("services.{}.depends_on", cycle[0]),
            format!("dependency cycle: {}", cycle.join(" -> ")),
        )
    })?;
    // The services' own tables, typed and checked here too: a bad [pid], [serial], [compass],
    // [bridge] or [foxglove] is refused before anything starts.
    reckon_config::check_tables(&loaded.path, &loaded.text)?;
    reckon_compass_driver::config::parse(&loaded.path, &loaded.text)?;
    Ok(Validated {
        start_order,
        path: loaded.path.clone(),
        config: loaded.value,
    })
}

/// The robot id to run with: `explicit` (flag or environment), else the file's, else the
/// host name made into a valid id.
pub fn robot_id(explicit: Option<&str>, config: &DaemonConfig) -> Result<String, String> {
    if let Some(id) = explicit.or(config.robot_id.as_deref()) {
        reckon_kit::validate_robot_id(id)?;
        return Ok(id.to_string());
    }
    let host = nix::unistd::gethostname()
        .ok()
        .and_then(|h| h.into_string().ok())
        .unwrap_or_default();
    let id: String = host
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '-'
            }
        })
        .take(32)
        .collect();
    Ok(if id.is_empty() { "robot".into() } else { id })
}

/// Dependencies first; on a cycle, the services on it.
fn topological_order(config: &DaemonConfig) -> Result<Vec<String>, Vec<String>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Visiting,
        Done,
    }
    fn visit(
        name: &str,
        config: &DaemonConfig,
        marks: &mut BTreeMap<String, Mark>,
        stack: &mut Vec<String>,
        order: &mut Vec<String>,
    ) -> Result<(), Vec<String>> {
        match marks.get(name).copied().unwrap_or(Mark::New) {
            Mark::Done => return Ok(()),
            Mark::Visiting => {
                let start = stack.iter().position(|s| s == name).unwrap_or(0);
                let mut cycle = stack[start..].to_vec();
                cycle.push(name.to_string());
                return Err(cycle);
            }
            Mark::New => {}
        }
        marks.insert(name.to_string(), Mark::Visiting);
        stack.push(name.to_string());
        for dependency in &config.services[name].depends_on {
            visit(dependency, config, marks, stack, order)?;
        }
        stack.pop();
        marks.insert(name.to_string(), Mark::Done);
        order.push(name.to_string());
        Ok(())
    }
    let mut marks = BTreeMap::new();
    let mut order = Vec::new();
    for name in config.services.keys() {
        visit(name, config, &mut marks, &mut Vec::new(), &mut order)?;
    }
    Ok(order)
}

/// What the file allows but will not work, said by `reckond --check` and at the start
/// without refusing the file. Today: a bridge that starts with the stack (in the file, or by
/// `enabled_extra`, the `--enable` list) with no way to its certificate: no `[bridge] fleet`,
/// no `insecure`, no `--fleet`/`--insecure` in its args and no `RECKON_FLEET` or
/// `RECKON_ZENOH_INSECURE` in its environment or (`told_by_env`) the daemon's. It would refuse
/// to start ("no fleet").
pub fn warnings(config: &DaemonConfig, enabled_extra: &[String], told_by_env: bool) -> Vec<String> {
    let bridge = config.bridge.as_ref();
    let has_fleet = bridge.is_some_and(|table| table.contains_key("fleet"));
    let insecure = bridge
        .and_then(|table| table.get("insecure"))
        .and_then(toml::Value::as_bool)
        .unwrap_or(false);
    if has_fleet || insecure || told_by_env {
        return Vec::new();
    }
    config
        .services
        .iter()
        .filter(|(name, service)| {
            let is_bridge = service.command.rsplit('/').next() == Some("reckon-bridge");
            let starts = service.enabled || enabled_extra.iter().any(|e| e == *name);
            let told = service
                .args
                .iter()
                .any(|a| a == "--fleet" || a.starts_with("--fleet=") || a == "--insecure")
                || service.env.contains_key("RECKON_FLEET")
                || service.env.contains_key("RECKON_ZENOH_INSECURE");
            is_bridge && starts && !told
        })
        .map(|(name, _)| {
            format!(
                "services.{name}: the bridge starts with the stack but has no fleet ([bridge] fleet, --fleet or RECKON_FLEET) and is not insecure: it will refuse to start; make one with `reckon fleet init DIR` and `reckon fleet issue robot ID`, or use `reckon up --bridge` for a dev fleet"
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bridge_that_starts_without_a_fleet_is_pointed_out() {
        let warned = |text: &str, extra: &[&str]| {
            let config: DaemonConfig =
                reckon_kit::config::parse::<DaemonConfig>(Path::new("test.toml"), text).unwrap();
            let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
            warnings(&config, &extra, false).len()
        };
        let bridge = "[services.bridge]\ncommand = \"reckon-bridge\"\n";
        assert_eq!(warned(bridge, &[]), 1);
        assert_eq!(warned(&format!("{bridge}enabled = false\n"), &[]), 0);
        assert_eq!(
            warned(&format!("{bridge}enabled = false\n"), &["bridge"]),
            1
        );
        assert_eq!(
            warned(
                &format!("{bridge}args = [\"--fleet\", \"/etc/reckon/fleet\"]\n"),
                &[]
            ),
            0
        );
        assert_eq!(
            warned(
                &format!("[bridge]\nfleet = \"/etc/reckon/fleet\"\n\n{bridge}"),
                &[]
            ),
            0
        );
        assert_eq!(
            warned(&format!("[bridge]\ninsecure = true\n\n{bridge}"), &[]),
            0
        );
        // The shipped configurations: the simulator's bridge is off, the robot's has a fleet.
        for file in ["../config/sim.toml", "../config/robot.toml"] {
            let text =
                std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(file)).unwrap();
            assert_eq!(warned(&text, &[]), 0, "{file}");
        }
    }

    fn check(text: &str) -> Result<Validated, String> {
        let path = Path::new("test.toml");
        let value =
            reckon_kit::config::parse::<DaemonConfig>(path, text).map_err(|e| e.to_string())?;
        validate(Loaded {
            value,
            path: path.to_path_buf(),
            text: text.to_string(),
        })
        .map_err(|e| e.to_string())
    }

    #[test]
    fn the_shipped_configs_are_valid() {
        let sim = check(EMBEDDED_SIM_CONFIG).unwrap();
        let at = |name: &str| sim.start_order.iter().position(|s| s == name).unwrap();
        // The simulator comes up before the drivers that talk to it.
        assert!(
            at("simulator") < at("serial-driver"),
            "{:?}",
            sim.start_order
        );
        assert!(
            at("simulator") < at("compass-driver"),
            "{:?}",
            sim.start_order
        );
        assert!(!sim.config.services["bridge"].enabled);
        check(include_str!("../../config/robot.toml")).unwrap();
    }

    #[test]
    fn orders_services_by_dependency() {
        let text =
            "[services.b]\ncommand = \"x\"\ndepends_on = [\"a\"]\n[services.a]\ncommand = \"y\"\n";
        assert_eq!(check(text).unwrap().start_order, ["a", "b"]);
    }

    #[test]
    fn reports_a_dependency_cycle_with_its_line() {
        let text = "[services.a]\ncommand = \"x\"\ndepends_on = [\"b\"]\n[services.b]\ncommand = \"y\"\ndepends_on = [\"a\"]\n";
        let error = check(text).unwrap_err();
        assert!(error.starts_with("test.toml:3:"), "{error}");
        assert!(error.contains("dependency cycle: a -> b -> a"), "{error}");
    }

    #[test]
    fn reports_unknown_keys_bad_values_and_unknown_dependencies() {
        let error = check("[services.a]\ncommand = \"x\"\nrestrat = \"always\"\n").unwrap_err();
        assert!(
            error.starts_with("test.toml:3:") && error.contains("services.a.restrat"),
            "{error}"
        );
        let error = check("[services.a]\ncommand = \"x\"\nrestart = \"sometimes\"\n").unwrap_err();
        assert!(
            error.starts_with("test.toml:3:") && error.contains("services.a.restart"),
            "{error}"
        );
        let error = check("[services.a]\ncommand = \"x\"\ndepends_on = [\"ghost\"]\n").unwrap_err();
        assert!(
            error.contains("test.toml:3") && error.contains("unknown service \"ghost\""),
            "{error}"
        );
        let error = check("[services.a]\ncommand = \"x\"\nbackoff_jitter = 3.0\n").unwrap_err();
        assert!(
            error.contains("test.toml:3") && error.contains("backoff_jitter"),
            "{error}"
        );
        let error =
            check("[services.a]\ncommand = \"x\"\nheartbeat_timeout_ms = 150\n").unwrap_err();
        assert!(
            error.contains("test.toml:3") && error.contains("at least 300 ms"),
            "{error}"
        );
        check("[services.a]\ncommand = \"x\"\nheartbeat_timeout_ms = 300\n").unwrap();
    }
}

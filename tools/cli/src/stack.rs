//! `reckon up`, `status`, `start`/`stop`/`restart`, `fault`, `down`: the stack under the daemon.

use anyhow::{Context, anyhow, bail};
use iceoryx2::prelude::*;
use reckon_ipc_types::{
    DaemonEvent, DaemonStatus, SimFault, control_operation, event_kind, registry, service_state,
    sim_fault_kind,
};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, monotonic_ns};
use reckond::control::ControlClient;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct UpArgs {
    /// Configuration file; default: the whole stack on the simulator (config/sim.toml).
    config: Option<PathBuf>,
    /// Start the Zenoh bridge too (the robot's topics on reckon/<robot-id>/<topic>).
    #[arg(long)]
    bridge: bool,
    /// Start the Foxglove live view too (ws://127.0.0.1:8765; see the [foxglove] table). One
    /// robot only: its port is the configuration's.
    #[arg(long, conflicts_with = "robots")]
    foxglove: bool,
    /// Run N robots, each its own stack with its bridge: robot ids <robot-name>1…N, iceoryx2
    /// prefixes <prefix><robot-id>_ (e.g. `reckon status --prefix reckon_sim2_`). A robot
    /// whose daemon dies is started again; Ctrl-C stops them all. Watch them with `reckon swarm`.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=32))]
    robots: Option<u32>,
    /// With --robots: the robot ids begin with this.
    #[arg(long, default_value = "sim")]
    robot_name: String,
}

fn daemon_path() -> anyhow::Result<PathBuf> {
    let daemon = std::env::current_exe()?.with_file_name("reckond");
    if !daemon.exists() {
        bail!(
            "{} is missing: build every binary with `cargo build --release`",
            daemon.display()
        );
    }
    Ok(daemon)
}

/// Runs `reckond` (next to this binary) in the foreground, in place of this process; with
/// `--robots N`, N daemons under this process.
pub fn up(prefix: &Prefix, args: &UpArgs) -> anyhow::Result<()> {
    use std::os::unix::process::CommandExt;
    if let Some(robots) = args.robots {
        return up_robots(prefix, args, robots);
    }
    let daemon = daemon_path()?;
    let mut command = std::process::Command::new(&daemon);
    command.env("RECKON_PREFIX", prefix.as_str());
    if let Some(config) = &args.config {
        command.arg(config);
    }
    if args.bridge {
        command.args(["--enable", "bridge"]);
        // The secure path here too: a development fleet with this robot's certificate.
        if let Some((dir, endpoints)) = dev_fleet_for_up(prefix, args)? {
            command.env("RECKON_FLEET", &dir);
            if let Some(endpoint) = endpoints.first() {
                command.env("RECKON_ZENOH_LISTEN", endpoint);
            }
        }
    }
    if args.foxglove {
        command.args(["--enable", "foxglove"]);
    }
    let error = command.exec();
    Err(anyhow!("starting {}: {error}", daemon.display()))
}

/// A robot of `reckon up --robots N`.
struct Robot {
    /// Its place among the robots (0-based).
    index: usize,
    id: String,
    prefix: Prefix,
    child: Option<std::process::Child>,
    started: std::time::Instant,
}

/// Copies `input` line by line to stdout (or stderr), each line after `label`.
fn prefix_lines(input: impl std::io::Read, label: &str, to_stderr: bool) {
    use std::io::{BufRead, Write};
    for line in std::io::BufReader::new(input).lines() {
        let Ok(line) = line else { break };
        let written = if to_stderr {
            writeln!(std::io::stderr().lock(), "{label} {line}")
        } else {
            writeln!(std::io::stdout().lock(), "{label} {line}")
        };
        if written.is_err() {
            break;
        }
    }
}

/// The name of the operator station of a `reckon up --robots N`'s development fleet.
pub const DEV_STATION: &str = "ground";

/// The development fleet of `reckon up --robots N` under `prefix`: in the stack's runtime
/// directory (private), made on first use, with a certificate for each robot id and one
/// operator station ([`DEV_STATION`]) that the tools on this machine use by themselves.
/// Returns its directory and, unless `listen_given`, the endpoint each robot listens on
/// (loopback, a free port; written to the fleet's `endpoints` for the tools).
fn dev_fleet(
    prefix: &Prefix,
    ids: &[String],
    listen_given: bool,
) -> anyhow::Result<(PathBuf, Vec<String>)> {
    use reckon_bridge::fleet::{self, Role};
    use reckon_bridge::session::{DEV_ENDPOINTS, DEV_FLEET};
    let run_dir = reckon_kit::paths::runtime_dir(prefix);
    reckon_kit::paths::ensure_private_dir(&run_dir, true)?;
    let dir = run_dir.join(DEV_FLEET);
    if !dir.join(fleet::MANIFEST).exists() {
        fleet::init(&dir, "dev")?;
    }
    let manifest = fleet::read_manifest(&dir)?;
    for (name, role) in ids
        .iter()
        .map(|id| (id.as_str(), Role::Robot))
        .chain([(DEV_STATION, Role::Operator)])
    {
        match manifest.member(name) {
            Some(member) if member.role == role => {}
            Some(member) => bail!(
                "{}: {name:?} is a {} there, not a {}",
                dir.display(),
                member.role.name(),
                role.name()
            ),
            None => {
                fleet::issue(&dir, name, role, 1)?;
            }
        }
    }
    let mut endpoints = Vec::new();
    for _ in ids.iter().filter(|_| !listen_given) {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|listener| listener.local_addr())
            .context("finding a free loopback port")?
            .port();
        endpoints.push(format!("tls/127.0.0.1:{port}"));
    }
    let text = format!(
        "# The robots of `reckon up --robots {}` listen here (tools on this machine connect to them).\n{}\n",
        ids.len(),
        endpoints.join("\n")
    );
    reckon_kit::paths::write_atomic(&dir.join(DEV_ENDPOINTS), text.as_bytes())?;
    Ok((dir, endpoints))
}

/// `reckon up --bridge`: the development fleet for the one robot (its id as the daemon will
/// resolve it), unless a fleet is given or the session is insecure.
fn dev_fleet_for_up(
    prefix: &Prefix,
    args: &UpArgs,
) -> anyhow::Result<Option<(PathBuf, Vec<String>)>> {
    if insecure_env() || std::env::var_os("RECKON_FLEET").is_some() {
        return Ok(None);
    }
    let validated = reckond::config::load(args.config.as_deref()).map_err(|e| anyhow!("{e}"))?;
    let explicit = std::env::var("RECKON_ROBOT_ID").ok();
    let id = reckond::config::robot_id(explicit.as_deref(), &validated.config)
        .map_err(|e| anyhow!("robot id: {e}"))?;
    let listen_given = std::env::var_os("RECKON_ZENOH_LISTEN").is_some();
    let (dir, endpoints) = dev_fleet(prefix, std::slice::from_ref(&id), listen_given)?;
    eprintln!(
        "reckon: development fleet in {} (robot {id}, operator station {DEV_STATION})",
        dir.display()
    );
    Ok(Some((dir, endpoints)))
}

/// `RECKON_ZENOH_INSECURE` set to a true value.
fn insecure_env() -> bool {
    std::env::var("RECKON_ZENOH_INSECURE")
        .is_ok_and(|v| matches!(v.as_str(), "1" | "true" | "yes" | "on"))
}

fn up_robots(prefix: &Prefix, args: &UpArgs, count: u32) -> anyhow::Result<()> {
    use signal_hook::consts::{SIGCHLD, SIGINT, SIGTERM};
    let daemon = daemon_path()?;
    let ids: Vec<String> = (1..=count)
        .map(|index| format!("{}{index}", args.robot_name))
        .collect();
    for id in &ids {
        reckon_kit::validate_robot_id(id).map_err(|e| anyhow!("--robot-name: {e}"))?;
    }
    let insecure = insecure_env();
    let explicit_fleet = std::env::var_os("RECKON_FLEET").is_some();
    let explicit_listen = std::env::var_os("RECKON_ZENOH_LISTEN").is_some();
    // The secure path by default: a development fleet (unless one is given, or insecure).
    let (fleet_dir, endpoints) = if insecure || explicit_fleet {
        (None, Vec::new())
    } else {
        let (dir, endpoints) = dev_fleet(prefix, &ids, explicit_listen)?;
        eprintln!(
            "reckon: development fleet in {} (robots {}, operator station {DEV_STATION}); `reckon swarm` on this machine uses it",
            dir.display(),
            ids.join(", ")
        );
        (Some(dir), endpoints)
    };
    let mut signals = signal_hook::iterator::Signals::new([SIGCHLD, SIGINT, SIGTERM])?;
    let spawn = |robot: &Robot| -> anyhow::Result<std::process::Child> {
        let mut command = std::process::Command::new(&daemon);
        command.env("RECKON_PREFIX", robot.prefix.as_str()).args([
            "--enable",
            "bridge",
            "--robot-id",
            &robot.id,
        ]);
        if let Some(config) = &args.config {
            command.arg(config);
        }
        if let Some(dir) = &fleet_dir {
            command.env("RECKON_FLEET", dir);
            if let Some(endpoint) = endpoints.get(robot.index) {
                command.env("RECKON_ZENOH_LISTEN", endpoint);
            }
        }
        command
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        let mut child = command
            .spawn()
            .with_context(|| format!("starting {} for robot {}", daemon.display(), robot.id))?;
        // Each robot's lines, marked with its id.
        let label = format!("{:<6}", robot.id);
        if let Some(stdout) = child.stdout.take() {
            let label = label.clone();
            std::thread::spawn(move || prefix_lines(stdout, &label, false));
        }
        if let Some(stderr) = child.stderr.take() {
            std::thread::spawn(move || prefix_lines(stderr, &label, true));
        }
        Ok(child)
    };
    let mut robots = Vec::new();
    for (index, id) in ids.into_iter().enumerate() {
        let robot_prefix = Prefix::new(&format!("{}{id}_", prefix.as_str()))?;
        let mut robot = Robot {
            index,
            id,
            prefix: robot_prefix,
            child: None,
            started: std::time::Instant::now(),
        };
        robot.child = Some(spawn(&robot)?);
        eprintln!(
            "reckon: robot {} runs under prefix {} (reckond pid {}); `reckon status --prefix {}`",
            robot.id,
            robot.prefix.as_str(),
            robot.child.as_ref().map_or(0, |c| c.id()),
            robot.prefix.as_str()
        );
        robots.push(robot);
    }
    eprintln!("reckon: {count} robots up; watch them with `reckon swarm`, Ctrl-C stops them all");
    'watch: for signal in signals.forever() {
        if signal != SIGCHLD {
            break;
        }
        for robot in &mut robots {
            let Some(child) = robot.child.as_mut() else {
                continue;
            };
            let Ok(Some(status)) = child.try_wait() else {
                continue;
            };
            robot.child = None;
            if status.success() {
                eprintln!(
                    "reckon: robot {}'s daemon was shut down (`reckon down`); not starting it again",
                    robot.id
                );
                continue;
            }
            if robot.started.elapsed() < Duration::from_secs(3) {
                eprintln!(
                    "reckon: robot {}'s daemon ended at start ({status}); not starting it again",
                    robot.id
                );
                continue;
            }
            eprintln!(
                "reckon: robot {}'s daemon ended ({status}); starting it again in 1 s",
                robot.id
            );
            std::thread::sleep(Duration::from_secs(1));
            robot.started = std::time::Instant::now();
            match spawn(robot) {
                Ok(child) => {
                    eprintln!(
                        "reckon: robot {} restarted (reckond pid {})",
                        robot.id,
                        child.id()
                    );
                    robot.child = Some(child);
                }
                Err(error) => eprintln!("reckon: {error:#}"),
            }
        }
        if robots.iter().all(|r| r.child.is_none()) {
            break 'watch;
        }
    }
    eprintln!("reckon: stopping {} robots", robots.len());
    for robot in &robots {
        if let Some(child) = &robot.child {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(child.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
    }
    let deadline = std::time::Instant::now() + Duration::from_secs(15);
    for robot in &mut robots {
        if let Some(child) = robot.child.as_mut() {
            while std::time::Instant::now() < deadline {
                if let Ok(Some(_)) = child.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
    Ok(())
}

fn client(prefix: &Prefix) -> anyhow::Result<(IpcNode, ControlClient)> {
    let node = IpcNode::attach(prefix, &format!("reckon-control-{}", std::process::id()))?;
    let client = ControlClient::connect(&node)?;
    Ok((node, client))
}

pub fn call(
    prefix: &Prefix,
    operation: u8,
    service: &str,
    signal: i32,
    duration_ms: u32,
) -> anyhow::Result<()> {
    let (_node, client) = client(prefix)?;
    let response = client.call(
        operation,
        service,
        signal,
        duration_ms,
        Duration::from_secs(5),
    )?;
    if response.ok == 1 {
        println!("{}", response.message.as_str());
        Ok(())
    } else {
        bail!("{}", response.message.as_str())
    }
}

#[derive(Debug, clap::Args)]
pub struct ServiceArgs {
    /// Service name, as in the daemon's configuration (see `reckon status`).
    service: String,
}

pub fn start(prefix: &Prefix, args: &ServiceArgs) -> anyhow::Result<()> {
    call(prefix, control_operation::START, &args.service, 0, 0)
}

pub fn stop(prefix: &Prefix, args: &ServiceArgs) -> anyhow::Result<()> {
    call(prefix, control_operation::STOP, &args.service, 0, 0)
}

pub fn restart(prefix: &Prefix, args: &ServiceArgs) -> anyhow::Result<()> {
    call(prefix, control_operation::RESTART, &args.service, 0, 0)
}

#[derive(Debug, clap::Args)]
pub struct DownArgs {
    /// Without a daemon under the prefix: stop the robots of a `reckon up --robots N` whose
    /// ids begin with this (prefixes <prefix><robot-name><n>_).
    #[arg(long, default_value = "sim")]
    robot_name: String,
}

/// The prefixes of the robots of a `reckon up --robots N` under `prefix` with ids beginning
/// with `robot_name`, found from their files (nothing is created to look).
fn robot_prefixes(prefix: &Prefix, robot_name: &str) -> Vec<String> {
    let start = format!("{}{robot_name}", prefix.as_str());
    let mut found: Vec<String> = reckon_kit::node::prefix_files(&start)
        .iter()
        .filter_map(|path| {
            let name = path.file_name()?.to_string_lossy().to_string();
            let rest = name.strip_prefix(&start)?;
            let digits = rest.len() - rest.trim_start_matches(|c: char| c.is_ascii_digit()).len();
            (digits > 0 && rest[digits..].starts_with('_'))
                .then(|| format!("{start}{}_", &rest[..digits]))
        })
        .collect();
    found.sort();
    found.dedup();
    found
}

pub fn down(prefix: &Prefix, args: &DownArgs) -> anyhow::Result<()> {
    let Err(error) = call(prefix, control_operation::SHUTDOWN, "", 0, 0) else {
        return Ok(());
    };
    // No daemon here: the robots of a `reckon up --robots N`?
    let mut stopped = 0;
    for robot in robot_prefixes(prefix, &args.robot_name) {
        let robot_prefix = Prefix::new(&robot)?;
        match call(&robot_prefix, control_operation::SHUTDOWN, "", 0, 0) {
            Ok(()) => stopped += 1,
            Err(error) => tracing::debug!("{robot}: {error:#}"),
        }
    }
    if stopped == 0 {
        return Err(error);
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// One JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// The status of robots on the network (through their bridges) instead of the local
    /// stack: every robot seen, or ROBOT.
    #[arg(long, value_name = "ROBOT", num_args = 0..=1, default_missing_value = "*")]
    remote: Option<String>,
    #[command(flatten)]
    zenoh: reckon_bridge::session::ZenohArgs,
}

/// The daemon's latest status sample, waiting up to 2 s for one.
pub fn latest_status(node: &IpcNode) -> anyhow::Result<DaemonStatus> {
    let no_daemon = || {
        anyhow!(
            "no daemon is running under prefix {:?} (start one with `reckon up`)",
            node.prefix.as_str()
        )
    };
    let subscriber = TopicSubscriber::<DaemonStatus>::open_existing(
        node,
        registry::DAEMON_STATUS,
        SubscriberOptions {
            buffer_size: 4,
            history: 1,
        },
    )
    .map_err(|_| no_daemon())?;
    let waitset = reckon_kit::node::waitset()?;
    let guard = waitset
        .attach_deadline(subscriber.listener(), Duration::from_secs(2))
        .map_err(|e| anyhow!("{e:?}"))?;
    if let Some(status) = subscriber.latest()? {
        return Ok(status);
    }
    let mut status = None;
    let mut timed_out = false;
    while status.is_none() && !timed_out {
        waitset
            .wait_and_process_once(|id| {
                if id.has_missed_deadline(&guard) {
                    timed_out = true;
                }
                if let Ok(Some(s)) = subscriber.latest() {
                    status = Some(s);
                }
                CallbackProgression::Continue
            })
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    status.ok_or_else(no_daemon)
}

pub fn status(prefix: &Prefix, args: &StatusArgs) -> anyhow::Result<()> {
    if let Some(robot) = &args.remote {
        return crate::remote::status(robot, args.json, &args.zenoh);
    }
    let node = IpcNode::attach(prefix, &format!("reckon-status-{}", std::process::id()))?;
    let status = latest_status(&node)?;
    let latch = safe_stop_state(&node);
    if args.json {
        let mut json = status_json(&status);
        if let Some((latched, cause, ignored)) = &latch {
            json["safe_stop"] = serde_json::json!({
                "latched": latched,
                "cause": cause,
                "commands_ignored": ignored,
            });
        }
        println!("{json}");
        return Ok(());
    }
    println!(
        "reckond pid {} (prefix {:?})",
        status.daemon_pid,
        prefix.as_str()
    );
    print_status_table(&status);
    if let Some((latched, cause, ignored)) = latch {
        if latched && cause == DEAD_MAN_CAUSE {
            println!(
                "SAFE STOP latched by the serial driver's dead-man (no controller left): the wheels are stopped; {ignored} wheel commands ignored. Starting a service (`reckon start heading-controller`) clears it."
            );
        } else if latched {
            println!(
                "SAFE STOP latched ({cause} failed): the wheels are stopped; {ignored} wheel commands ignored. `reckon start {cause}` clears it."
            );
        } else if ignored > 0 {
            println!("safe stop: not latched ({ignored} wheel commands were ignored while it was)");
        }
    }
    Ok(())
}

/// The cause shown when the serial driver latched by itself (its dead-man, no controller).
pub const DEAD_MAN_CAUSE: &str = "dead-man";

/// The safe-stop latch as the daemon publishes it and the serial driver holds it: (latched,
/// cause, moving wheel commands the driver ignored), when the stack publishes them. Latched
/// when either holds it; the cause is the failed service, or [`DEAD_MAN_CAUSE`] when the
/// driver latched on its own dead-man.
pub fn safe_stop_state(node: &IpcNode) -> Option<(bool, String, u32)> {
    use reckon_kit::topic::TopicReader;
    let latch = TopicReader::<reckon_ipc_types::SafeStop>::open_existing(
        node,
        registry::SAFE_STOP,
        SubscriberOptions::LATEST,
    )
    .ok()?;
    let sensors = TopicReader::<reckon_ipc_types::Create2Sensors>::open_existing(
        node,
        registry::CREATE2_SENSORS,
        SubscriberOptions::LATEST,
    )
    .ok();
    // The history arrives shortly after connecting.
    let deadline = monotonic_ns() + 300_000_000;
    let mut state = None;
    let mut driver = None;
    while monotonic_ns() < deadline && (state.is_none() || (sensors.is_some() && driver.is_none()))
    {
        if let Ok(Some(sample)) = latch.latest() {
            state = Some((sample.latched == 1, sample.cause.as_str().to_string()));
        }
        if let Some(Ok(Some(sample))) = sensors.as_ref().map(|s| s.latest()) {
            driver = Some((
                sample.safe_stop_latched == 1,
                sample.commands_ignored_latched,
            ));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let (daemon_latched, cause) = state?;
    let (driver_latched, ignored) = driver.unwrap_or((false, 0));
    if !daemon_latched && driver_latched {
        return Some((true, DEAD_MAN_CAUSE.to_string(), ignored));
    }
    Some((daemon_latched, cause, ignored))
}

/// The status as one JSON object.
pub fn status_json(status: &DaemonStatus) -> serde_json::Value {
    serde_json::json!({
        "daemon_pid": status.daemon_pid,
        "services": status.rows().iter().map(|row| serde_json::json!({
            "name": row.name.as_str(),
            "state": service_state::name(row.state),
            "pid": row.pid,
            "uptime_ms": row.uptime_ms,
            "restarts": row.restarts,
            "last_exit_code": row.last_exit_code,
            "last_exit_signal": row.last_exit_signal,
            "last_restart_latency_us": row.last_restart_latency_us,
            "sched_policy": reckon_ipc_types::sched_policy::name(row.sched_policy),
            "sched_priority": row.sched_priority,
            "nice": row.nice,
            "standby_pid": row.standby_pid,
        })).collect::<Vec<_>>(),
    })
}

/// The table of `reckon status`.
pub fn print_status_table(status: &DaemonStatus) {
    println!(
        "{:<20} {:<9} {:>7} {:>10} {:>8} {:>10} {:>12} {:>8}  SCHED",
        "SERVICE", "STATE", "PID", "UPTIME_S", "RESTARTS", "LAST_EXIT", "RESTART_MS", "STANDBY"
    );
    for row in status.rows() {
        let last_exit = match (row.last_exit_signal, row.last_exit_code) {
            (0, -1) => "-".to_string(),
            (0, code) => format!("code {code}"),
            (signal, _) => format!("sig {signal}"),
        };
        let latency = if row.last_restart_latency_us > 0 {
            format!("{:.1}", row.last_restart_latency_us as f64 / 1000.0)
        } else {
            "-".into()
        };
        let standby = if row.standby_pid > 0 {
            row.standby_pid.to_string()
        } else {
            "-".into()
        };
        println!(
            "{:<20} {:<9} {:>7} {:>10.1} {:>8} {:>10} {:>12} {:>8}  {}",
            row.name.as_str(),
            service_state::name(row.state),
            if row.pid > 0 {
                row.pid.to_string()
            } else {
                "-".into()
            },
            row.uptime_ms as f64 / 1000.0,
            row.restarts,
            last_exit,
            latency,
            standby,
            sched_text(row)
        );
    }
}

/// "fifo 40", "other", "batch nice 5"; "-" when not running.
pub fn sched_text(row: &reckon_ipc_types::ServiceStatusRow) -> String {
    if row.pid == 0 {
        return "-".into();
    }
    let mut text = reckon_ipc_types::sched_policy::name(row.sched_policy).to_string();
    if row.sched_priority > 0 {
        text += &format!(" {}", row.sched_priority);
    }
    if row.nice != 0 {
        text += &format!(" nice {}", row.nice);
    }
    text
}

#[derive(Debug, clap::Subcommand)]
pub enum FaultCommand {
    /// Send a signal to a service's process (default SIGKILL).
    ///
    /// Example: reckon fault kill odometry --signal TERM
    Kill {
        /// Service name.
        service: String,
        /// Signal name or number (KILL, TERM, SEGV, 9, …).
        #[arg(long, default_value = "KILL")]
        signal: String,
    },
    /// Freeze a service (SIGSTOP) for a while; the daemon should notice the missing heartbeat.
    ///
    /// Example: reckon fault hang serial-driver --for 3000
    Hang {
        /// Service name.
        service: String,
        /// How long [ms].
        #[arg(long = "for", default_value_t = 3000, value_parser = clap::value_parser!(u32).range(1..=600_000))]
        for_ms: u32,
    },
    /// Serial link faults in the simulator.
    ///
    /// Example: reckon fault serial garbage --for 2000 --rate 0.01
    Serial {
        /// garbage (corrupted bytes), drop, insert, text (`bat:` lines) or unplug.
        #[arg(value_parser = ["garbage", "drop", "insert", "text", "unplug"])]
        kind: String,
        /// How long [ms].
        #[arg(long = "for", default_value_t = 2000, value_parser = clap::value_parser!(u32).range(1..=600_000))]
        for_ms: u32,
        /// Probability per byte.
        #[arg(long, default_value_t = 0.01, value_parser = f64_in(0.0, 1.0))]
        rate: f64,
    },
    /// Encoder faults in the simulator.
    ///
    /// Example: reckon fault encoder glitch --persistent
    Encoder {
        /// glitch: the left encoder's next reading jumps by 350 counts.
        #[arg(value_parser = ["glitch"])]
        kind: String,
        /// Keep the counter shifted (a persistent jump).
        #[arg(long)]
        persistent: bool,
    },
    /// Compass faults in the simulator.
    ///
    /// Example: reckon fault compass emi --for 2000     |     reckon fault compass bus-error --rate 0.5
    Compass {
        /// emi (a burst of magnetic interference) or bus-error (failing I2C transactions).
        #[arg(value_parser = ["emi", "bus-error"])]
        kind: String,
        /// How long [ms].
        #[arg(long = "for", default_value_t = 2000, value_parser = clap::value_parser!(u32).range(1..=600_000))]
        for_ms: u32,
        /// With bus-error: probability per transaction.
        #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.0, 1.0))]
        rate: f64,
    },
}

fn parse_signal(text: &str) -> anyhow::Result<i32> {
    if let Ok(number) = text.parse::<i32>() {
        nix::sys::signal::Signal::try_from(number)
            .map_err(|_| anyhow!("unknown signal {number}"))?;
        return Ok(number);
    }
    let upper = text.to_ascii_uppercase();
    let name = if upper.starts_with("SIG") {
        upper
    } else {
        format!("SIG{upper}")
    };
    name.parse::<nix::sys::signal::Signal>()
        .map(|s| s as i32)
        .map_err(|_| anyhow!("unknown signal {text:?}"))
}

pub fn fault(prefix: &Prefix, command: &FaultCommand) -> anyhow::Result<()> {
    match command {
        FaultCommand::Kill { service, signal } => call(
            prefix,
            control_operation::KILL,
            service,
            parse_signal(signal)?,
            0,
        ),
        FaultCommand::Hang { service, for_ms } => {
            call(prefix, control_operation::HANG, service, 0, *for_ms)
        }
        FaultCommand::Serial { kind, for_ms, rate } => {
            let kind = match kind.as_str() {
                "garbage" => sim_fault_kind::SERIAL_CORRUPT,
                "drop" => sim_fault_kind::SERIAL_DROP,
                "insert" => sim_fault_kind::SERIAL_INSERT,
                "text" => sim_fault_kind::SERIAL_BAT_TEXT,
                _ => sim_fault_kind::SERIAL_UNPLUG,
            };
            sim_fault(
                prefix,
                SimFault {
                    kind,
                    rate: *rate,
                    duration_ms: *for_ms,
                    ..SimFault::default()
                },
            )
        }
        FaultCommand::Compass { kind, for_ms, rate } => sim_fault(
            prefix,
            SimFault {
                kind: if kind == "emi" {
                    sim_fault_kind::COMPASS_EMI
                } else {
                    sim_fault_kind::COMPASS_BUS_ERROR
                },
                rate: *rate,
                duration_ms: *for_ms,
                ..SimFault::default()
            },
        ),
        FaultCommand::Encoder { persistent, .. } => sim_fault(
            prefix,
            SimFault {
                kind: sim_fault_kind::ENCODER_GLITCH,
                rate: if *persistent { 1.0 } else { 0.0 },
                ..SimFault::default()
            },
        ),
    }
}

fn sim_fault(prefix: &Prefix, fault: SimFault) -> anyhow::Result<()> {
    let node = IpcNode::attach(prefix, &format!("reckon-fault-{}", std::process::id()))?;
    let mut faults = TopicPublisher::<SimFault>::new(&node, registry::SIM_FAULTS)?;
    // Only the simulator subscribes to faults: without it, nothing would happen.
    let subscribers = reckon_kit::topic::pubsub_service::<SimFault>(
        &node,
        registry::SIM_FAULTS,
        reckon_kit::topic::Access::OpenOnly,
    )?;
    use iceoryx2::service::port_factory::PortFactory;
    if subscribers.dynamic_config().number_of_subscribers() == 0 {
        bail!(
            "no simulator is running under prefix {:?}: link and sensor faults need reckon-sim",
            prefix.as_str()
        );
    }
    let name = sim_fault_kind::name(fault.kind);
    // The simulator confirms each fault it applied with an event on daemon/events.
    let events = TopicSubscriber::<DaemonEvent>::new(
        &node,
        registry::DAEMON_EVENTS,
        SubscriberOptions {
            buffer_size: 16,
            history: 0,
        },
    )?;
    faults
        .publish(fault, reckon_kit::monotonic_ns())
        .context("sending the fault")?;
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    let mut confirmation = None;
    while confirmation.is_none() && std::time::Instant::now() < deadline {
        events.drain(|event| {
            if event.kind == event_kind::FAULT_INJECTED
                && event.service.as_str() == "simulator"
                && event.message.as_str().contains(name)
            {
                confirmation = Some(event.message.as_str().to_string());
            }
        })?;
        std::thread::sleep(Duration::from_millis(5));
    }
    match confirmation {
        Some(message) => println!("{message} (applied by the simulator)"),
        None => bail!("the simulator did not confirm the {name} fault within 2 s"),
    }
    Ok(())
}

//! `reckon up`: the stack in the foreground under a daemon, or `--robots N` of them.

use anyhow::{Context, anyhow, bail};
use reckon_kit::Prefix;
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

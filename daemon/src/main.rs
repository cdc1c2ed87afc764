//! `reckond`: runs the reckon stack in the foreground and supervises it.

use clap::Parser;
use reckon_kit::CommonArgs;
use reckond::logsink::LogSink;
use reckond::process::ChildSignals;
use reckond::supervisor::{Options, Supervisor};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// reckond: start, watch, restart and stop reckon's services.
///
/// Without CONFIG it runs the whole stack on the simulator (the embedded config/sim.toml).
/// Example: reckond config/robot.toml --prefix robot1_
#[derive(Debug, Parser)]
#[command(name = "reckond", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Configuration file (TOML); default: the simulator stack.
    config: Option<PathBuf>,
    /// Validate the configuration and exit.
    #[arg(long)]
    check: bool,
    /// This robot's id on the network (`{robot_id}` in the configuration); default: the
    /// file's `robot_id`, else the host name.
    #[arg(long, env = "RECKON_ROBOT_ID")]
    robot_id: Option<String>,
    /// Also start this service although its configuration says `enabled = false` (repeat or
    /// separate with commas), e.g. --enable bridge.
    #[arg(long, value_delimiter = ',')]
    enable: Vec<String>,
}

fn main() {
    reckon_kit::paths::restrict_umask();
    reckon_kit::build_info::answer_query();
    // SIGCHLD must be blocked before any thread exists, so only the signalfd receives it.
    let child_signals = match ChildSignals::new() {
        Ok(signals) => signals,
        Err(error) => {
            eprintln!("reckond: cannot watch child processes: {error:#}");
            std::process::exit(1);
        }
    };
    reckon_kit::logging::init();
    let args = Args::parse();
    let config = match reckond::config::load(args.config.as_deref()) {
        Ok(config) => config,
        Err(error) => {
            eprintln!("reckond: {error}");
            eprintln!("reckond: nothing was started");
            std::process::exit(2);
        }
    };
    if let Some(unknown) = args
        .enable
        .iter()
        .find(|name| !config.config.services.contains_key(*name))
    {
        eprintln!(
            "reckond: --enable {unknown}: no such service in {} (it has: {})",
            config.path.display(),
            config.start_order.join(", ")
        );
        std::process::exit(2);
    }
    let robot_id = match reckond::config::robot_id(args.robot_id.as_deref(), &config.config) {
        Ok(id) => id,
        Err(error) => {
            eprintln!("reckond: --robot-id: {error}");
            std::process::exit(2);
        }
    };
    // What the bridge reads from the environment it inherits.
    let told_by_env = std::env::var_os("RECKON_FLEET").is_some()
        || std::env::var("RECKON_ZENOH_INSECURE")
            .is_ok_and(|v| matches!(v.as_str(), "1" | "true" | "yes" | "on"));
    for warning in reckond::config::warnings(&config.config, &args.enable, told_by_env) {
        if args.check {
            eprintln!("reckond: warning: {warning}");
        } else {
            tracing::warn!("{warning}");
        }
    }
    if args.check {
        println!(
            "{}: ok ({} services: {})",
            config.path.display(),
            config.start_order.len(),
            config.start_order.join(", ")
        );
        return;
    }
    // The daemon's own scheduling, before any thread starts (its threads inherit it).
    if let Some(daemon) = &config.config.daemon {
        let scheduling = reckond::scheduling::Scheduling::new(
            daemon.sched_policy,
            daemon.sched_priority,
            daemon.nice,
            &[],
        )
        .unwrap_or_default();
        match scheduling.apply_to_daemon() {
            Ok(()) => tracing::info!("reckond runs at {}", scheduling.describe()),
            Err(error) => tracing::warn!("{error}; running at other"),
        }
    }
    if let Err(error) = run(args, config, robot_id, child_signals) {
        eprintln!("reckond: {error:#}");
        std::process::exit(1);
    }
}

fn run(
    args: Args,
    config: reckond::config::Validated,
    robot_id: String,
    child_signals: ChildSignals,
) -> anyhow::Result<()> {
    let explicit_prefix = std::env::var_os("RECKON_PREFIX").is_some()
        || std::env::args().any(|a| a.starts_with("--prefix"));
    let prefix = match (&config.config.prefix, explicit_prefix) {
        (Some(prefix), false) => reckon_kit::Prefix::new(prefix)?,
        _ => args.common.prefix()?,
    };
    // Private directories (see reckon_kit::paths): refused, with the owner named, when someone
    // else made them first.
    let run_dir = reckon_kit::paths::runtime_dir(&prefix);
    reckon_kit::paths::ensure_private_dir(&run_dir, false)?;
    let state_dir = reckon_kit::paths::state_dir(&prefix);
    let logs_dir = reckon_kit::paths::logs_dir(&prefix);
    for dir in [&state_dir, &logs_dir] {
        if dir != &run_dir {
            reckon_kit::paths::ensure_private_dir(dir, true)?;
        }
    }
    let _lock = lock(&run_dir, prefix.as_str())?;
    // Holding the lock, no stack of this prefix runs: a damaged or foreign management segment
    // would make node creation hang.
    for removed in reckon_kit::node::check_management_segments(&prefix)? {
        tracing::warn!("removed the management segment {removed}");
    }
    let base = config
        .path
        .parent()
        .filter(|p| !p.as_os_str().is_empty() && p.exists())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let log_dir = match &config.config.log_dir {
        Some(dir) if dir.is_absolute() => dir.clone(),
        Some(dir) => base.join(dir),
        None => logs_dir.clone(),
    };
    let log = LogSink::open(&log_dir.join(format!("reckond-{}.log", prefix.as_str())));
    let (base_path, base_text) = if config.path.is_file() {
        let path = std::fs::canonicalize(&config.path).unwrap_or_else(|_| config.path.clone());
        let text = std::fs::read_to_string(&path)
            .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", path.display()))?;
        (path, text)
    } else {
        // The embedded configuration: services given `--config {config}` read this copy.
        let copy = run_dir.join("embedded-sim.toml");
        reckon_kit::paths::write_atomic(&copy, reckond::config::EMBEDDED_SIM_CONFIG.as_bytes())?;
        (copy, reckond::config::EMBEDDED_SIM_CONFIG.to_string())
    };
    // The calibration override of `reckon calibrate`, merged over the file.
    let config_source =
        reckond::overlay::ConfigSource::new(base_path, base_text, &state_dir, &run_dir)
            .map_err(anyhow::Error::msg)?;
    if config_source.is_merged() {
        tracing::info!(
            "calibration override {} merged: services read {}",
            config_source.override_path().display(),
            config_source.path().display()
        );
    }
    let bin_dir = std::env::current_exe()?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let options = Options {
        config,
        prefix: prefix.clone(),
        bin_dir,
        run_dir,
        state_dir,
        logs_dir,
        config_source,
        robot_id,
        enable: args.enable,
        log,
    };
    let result = Supervisor::new(options)?.run(child_signals);
    // The supervisor's node is gone; with no node of the prefix left, neither is its segment.
    for removed in reckon_kit::node::remove_unused_management_segments(&prefix) {
        tracing::debug!("removed {}", removed.display());
    }
    result
}

/// One daemon per prefix: an exclusive lock on `run_dir/reckond.lock` holding the pid.
fn lock(run_dir: &Path, prefix: &str) -> anyhow::Result<nix::fcntl::Flock<std::fs::File>> {
    let path = run_dir.join("reckond.lock");
    let file = reckon_kit::paths::open_rw(&path)?;
    match nix::fcntl::Flock::lock(file, nix::fcntl::FlockArg::LockExclusiveNonblock) {
        Ok(mut locked) => {
            locked.set_len(0)?;
            locked.rewind()?;
            write!(locked, "{}", std::process::id())?;
            locked.flush()?;
            Ok(locked)
        }
        Err((mut file, _)) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            anyhow::bail!(
                "another reckond (pid {}) already runs under prefix {prefix:?} ({})",
                holder.trim(),
                path.display()
            )
        }
    }
}

//! `reckon up`, `status`, `start`/`stop`/`restart`, `fault`, `down`: the stack under the daemon.

use anyhow::{Context, anyhow, bail};
use iceoryx2::prelude::*;
use reckon_ipc_types::{
    DaemonEvent, DaemonStatus, SimFault, control_operation, event_kind, registry, service_state,
    sim_fault_kind,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber};
use reckond::control::ControlClient;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct UpArgs {
    /// Configuration file; default: the whole stack on the simulator (config/sim.toml).
    config: Option<PathBuf>,
}

/// Runs `reckond` (next to this binary) in the foreground, in place of this process.
pub fn up(prefix: &Prefix, args: &UpArgs) -> anyhow::Result<()> {
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe()?;
    let daemon = exe.with_file_name("reckond");
    if !daemon.exists() {
        bail!(
            "{} is missing: build every binary with `cargo build --release`",
            daemon.display()
        );
    }
    let mut command = std::process::Command::new(&daemon);
    command.env("RECKON_PREFIX", prefix.as_str());
    if let Some(config) = &args.config {
        command.arg(config);
    }
    let error = command.exec();
    Err(anyhow!("starting {}: {error}", daemon.display()))
}

fn client(prefix: &Prefix) -> anyhow::Result<(IpcNode, ControlClient)> {
    let node = IpcNode::new(prefix, &format!("reckon-control-{}", std::process::id()))?;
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

pub fn down(prefix: &Prefix) -> anyhow::Result<()> {
    call(prefix, control_operation::SHUTDOWN, "", 0, 0)
}

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// One JSON object instead of the table.
    #[arg(long)]
    json: bool,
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
    let node = IpcNode::new(prefix, &format!("reckon-status-{}", std::process::id()))?;
    let status = latest_status(&node)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({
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
                })).collect::<Vec<_>>(),
            }))?
        );
        return Ok(());
    }
    println!(
        "reckond pid {} (prefix {:?})",
        status.daemon_pid,
        prefix.as_str()
    );
    println!(
        "{:<20} {:<9} {:>7} {:>10} {:>8} {:>10} {:>12}",
        "SERVICE", "STATE", "PID", "UPTIME_S", "RESTARTS", "LAST_EXIT", "RESTART_MS"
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
        println!(
            "{:<20} {:<9} {:>7} {:>10.1} {:>8} {:>10} {:>12}",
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
            latency
        );
    }
    Ok(())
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
        #[arg(long = "for", default_value_t = 3000)]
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
        #[arg(long = "for", default_value_t = 2000)]
        for_ms: u32,
        /// Probability per byte.
        #[arg(long, default_value_t = 0.01)]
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
        #[arg(long = "for", default_value_t = 2000)]
        for_ms: u32,
        /// With bus-error: probability per transaction.
        #[arg(long, default_value_t = 1.0)]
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
    let node = IpcNode::new(prefix, &format!("reckon-fault-{}", std::process::id()))?;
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

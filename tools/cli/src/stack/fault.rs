//! `reckon fault`: signals through the daemon, and the simulator's faults.

use super::control::call;
use anyhow::{Context, anyhow, bail};
use reckon_ipc_types::{
    DaemonEvent, SimFault, control_operation, event_kind, registry, sim_fault_kind,
};
use reckon_kit::cli::f64_in;
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber};
use std::time::Duration;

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

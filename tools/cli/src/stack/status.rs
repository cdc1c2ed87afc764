//! `reckon status`: the daemon's status sample as a table or JSON, and the safe-stop state.

use anyhow::anyhow;
use iceoryx2::prelude::*;
use reckon_ipc_types::{DaemonStatus, registry, service_state};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicSubscriber, monotonic_ns};
use std::time::Duration;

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
    // A late subscriber gets the latch's history when the daemon next wakes (it updates the
    // latch's connections then) or publishes it, which it does at least every
    // LATCH_PERIOD_NS: wait that long and a little more.
    let deadline = monotonic_ns() + reckond::lifecycle::LATCH_PERIOD_NS + 200_000_000;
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

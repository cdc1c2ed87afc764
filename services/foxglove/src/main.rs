//! `reckon-foxglove`: the live view. Serves every reckon topic, the Foxglove views and a 3D
//! scene of the robot over the Foxglove WebSocket protocol (127.0.0.1:8765 by default), and
//! publishes clients' setpoints when `[foxglove] allow_commands = true`.
//!
//! It never holds the robot back: it drains its queues on its own timer (no per-sample
//! wake-ups on the control path), its subscribers use safe overflow, the server queues a
//! bounded backlog per client and drops a slow client's oldest messages, and it is a process
//! of its own.

use anyhow::anyhow;
use clap::Parser;
use foxglove::websocket::{Capability, ServerListener};
use reckon_foxglove::config::{self, Settings};
use reckon_foxglove::server::{COMMAND_QUEUE, Listener, Topics, channels, start_commands};
use reckon_foxglove::views::{ViewOptions, Views};
use reckon_ipc_types::{heartbeat_state, log_level};
use reckon_kit::{CommonArgs, HeartbeatPublisher, IpcNode};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Live view of a reckon robot in Foxglove (WebSocket protocol, `foxglove.websocket.v1`).
///
/// Open Foxglove, "Open connection", Foxglove WebSocket, ws://127.0.0.1:8765, and load the
/// layout docs/foxglove/reckon.json. From another machine: ssh -L 8765:127.0.0.1:8765 robot.
///
/// Example: reckon-foxglove --config /etc/reckon/robot.toml   ([foxglove] table)
#[derive(Debug, Parser)]
#[command(name = "reckon-foxglove", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The daemon's configuration, whose [foxglove] table sets the address, the rate limits
    /// and whether clients may command (defaults without it: 127.0.0.1:8765, no commands).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Listen on this port instead of the configuration's (0: any free port).
    #[arg(long)]
    port: Option<u16>,
}

/// How often the queues are drained and the views updated.
const DRAIN_PERIOD: Duration = Duration::from_millis(25);
fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

fn run(args: &Args) -> anyhow::Result<()> {
    let settings: Settings = config::load(args.config.as_deref())?;
    let prefix = args.common.prefix()?;
    let port = args.port.unwrap_or(settings.config.port);
    let node = IpcNode::new(&prefix, "foxglove")?;
    let mut heartbeat = HeartbeatPublisher::new(&node, "foxglove")?;
    let mut topics = Topics::open(&node, &settings)?;
    let (setpoints, inbox) = std::sync::mpsc::sync_channel(COMMAND_QUEUE);
    let listener = Arc::new(Listener::new(&settings, setpoints));
    if settings.config.allow_commands {
        start_commands(&prefix, inbox)?;
    }

    let context = foxglove::Context::new();
    let mut out = channels(&context)?;
    let capabilities: Vec<Capability> = if settings.config.allow_commands {
        vec![Capability::ClientPublish]
    } else {
        Vec::new()
    };
    let server = foxglove::WebSocketServer::new()
        .name(format!("reckon ({})", prefix.as_str()))
        .bind(settings.bind.to_string(), port)
        .context(&context)
        .capabilities(capabilities)
        .supported_encodings(["cdr", "json"])
        .message_backlog_size(settings.config.client_backlog)
        .listener(Arc::clone(&listener) as Arc<dyn ServerListener>)
        .start_blocking()
        .map_err(|e| anyhow!("cannot serve Foxglove on {}:{port}: {e}", settings.bind))?;
    let address = format!("ws://{}:{}", settings.bind, server.port());
    if !settings.bind.is_loopback() {
        tracing::warn!(
            "serving {address} beyond this machine: anyone who reaches it sees every topic{}",
            if settings.config.allow_commands {
                " and can command the robot"
            } else {
                ""
            }
        );
    }
    // One line on stdout a person (or a test) can read: where to connect.
    println!(
        "reckon-foxglove: serving {address} (commands {})",
        if settings.config.allow_commands {
            "allowed"
        } else {
            "off"
        }
    );

    let mut views = Views::new(ViewOptions {
        scene_period_ns: (1e9 / settings.config.scene_rate_hz) as u64,
        trajectory_period_ns: (1e9 / settings.config.trajectory_rate_hz) as u64,
        trajectory_spacing_m: settings.config.trajectory_spacing_m,
        trajectory_max_points: settings.config.trajectory_max_points,
    });
    let mut waiter = reckon_kit::Waiter::new()?;
    let drain = waiter.attach_interval(DRAIN_PERIOD)?;
    heartbeat.beat_or_warn(heartbeat_state::RUNNING);
    let health = |_: &()| heartbeat_state::RUNNING;
    reckon_kit::event_loop::run(&mut waiter, &mut heartbeat, &mut (), health, |_, woken| {
        if !woken.by(drain) {
            return Ok(());
        }
        topics.drain_into(&mut views, &mut out)?;
        let now_ns = reckon_kit::monotonic_ns();
        for note in listener.take_notes() {
            views.log(now_ns, log_level::WARNING, &note, &mut out);
        }
        if listener.scene_subscribed() {
            views.resend_trajectories();
        }
        views.tick(now_ns, &mut out);
        Ok(())
    })?;
    let _ = server.stop();
    listener.log_summary();
    Ok(())
}

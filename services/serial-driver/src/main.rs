//! `reckon-serial-driver`: the Create 2 serial driver service.
//!
//! A reader thread owns the port ([`reckon_serial_driver::reader`]); the main thread is the
//! command thread ([`reckon_serial_driver::commands`]). On SIGTERM the wheels are stopped and
//! the robot returned to Passive.

use clap::Parser;
use reckon_config::serial::{DriveMode, InputFormat, SerialConfig};
use reckon_ipc_types::heartbeat_state;
use reckon_kit::{CommonArgs, IpcNode};
use reckon_serial_driver::port::Shared;
use reckon_serial_driver::{commands, reader};
use std::path::PathBuf;
use std::sync::Arc;

/// Serial driver of the iRobot Create 2 (Open Interface over 115200 8N1).
///
/// Example: reckon-serial-driver --port /dev/ttyUSB0 --mode safe
#[derive(Debug, Parser)]
#[command(name = "reckon-serial-driver", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Configuration file ([serial] table); flags given here override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Serial port (default /dev/ttyUSB0, or the config's).
    #[arg(long)]
    port: Option<PathBuf>,
    /// OI mode to drive in.
    #[arg(long, value_enum)]
    mode: Option<DriveMode>,
    /// What the port speaks: the Create's Open Interface, or the seed paper's Arduino lines.
    #[arg(long, value_enum)]
    input: Option<InputFormat>,
    /// Stop the wheels after this long without a valid command [ms].
    #[arg(long)]
    dead_man_ms: Option<u64>,
}

fn main() {
    reckon_kit::service::main(run);
}

fn load_config(args: &Args) -> anyhow::Result<SerialConfig> {
    // The [serial] table of the daemon's file (`--config {config}`), then the flags.
    let mut config = reckon_config::serial::load(args.config.as_deref())?;
    if let Some(port) = &args.port {
        config.port = port.clone();
    }
    if let Some(mode) = args.mode {
        config.mode = mode;
    }
    if let Some(input) = args.input {
        config.input = input;
    }
    if let Some(ms) = args.dead_man_ms {
        config.dead_man_ms = ms;
    }
    if let Err((key, message)) = reckon_config::serial::check_values(&config) {
        anyhow::bail!("{key} (after the command-line flags): {message}");
    }
    Ok(config)
}

fn run(args: Args) -> anyhow::Result<()> {
    let config = load_config(&args)?;
    let prefix = args.common.prefix()?;
    tracing::info!(port = %config.port.display(), mode = ?config.mode, input = ?config.input, "serial driver starting");
    let shared = Arc::new(Shared::default());
    let reader = {
        let shared = Arc::clone(&shared);
        let config = config.clone();
        let prefix = prefix.clone();
        std::thread::Builder::new()
            .name("serial-reader".into())
            .spawn(move || {
                if let Err(error) = reader::run(&prefix, &config, &shared) {
                    tracing::error!("serial reader failed: {error:#}");
                    std::process::exit(1);
                }
            })?
    };
    let node = IpcNode::new(&prefix, "serial-driver")?;
    let mut heartbeat = commands::run(&node, &config, &shared)?;

    // Clean stop: wheels stopped, stream paused, robot back to Passive.
    let _ = heartbeat.beat(heartbeat_state::STOPPING);
    shared.stop();
    if shared.stop_robot() {
        tracing::info!("wheels stopped, robot back in Passive mode");
    } else {
        tracing::warn!("could not reach the robot to stop it (port not open)");
    }
    let _ = reader.join();
    Ok(())
}

//! `reckon start`/`stop`/`restart` through the daemon's control service, and `reckon down`.

use anyhow::bail;
use reckon_ipc_types::control_operation;
use reckon_kit::{IpcNode, Prefix};
use reckond::control::ControlClient;
use std::time::Duration;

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

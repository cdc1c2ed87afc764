//! `reckon-heading-controller`: wakes on `odometry/fused`, follows `control/setpoint`, publishes
//! `control/wheel_speeds` at the pose rate with a valid-until time. Stops the robot when the
//! setpoint expires, when the pose is stale (no pose for 100 ms) or invalid, and on SIGTERM.

use clap::Parser;
use reckon_heading_controller::service;
use reckon_kit::CommonArgs;
use std::path::PathBuf;

/// PID heading controller.
///
/// Example: reckon-heading-controller --config controller.toml   ([pid] kp, ki, kd, …)
#[derive(Debug, Parser)]
#[command(name = "reckon-heading-controller", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Configuration file with a [pid] table (kp, ki, kd, max_yaw_rate_rad_s, …).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Stop when no pose arrived for this long [ms].
    #[arg(long, default_value_t = 100)]
    stale_pose_ms: u64,
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

fn run(args: &Args) -> anyhow::Result<()> {
    // The [pid] table of the daemon's file (`--config {config}`), or the defaults.
    let gains = reckon_config::pid::load(args.config.as_deref())?;
    service::run(&args.common.prefix()?, gains, args.stale_pose_ms)
}

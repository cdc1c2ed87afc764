//! `reckon-odometry`: the estimator service. Wakes on `create2/sensors` and `compass/heading`,
//! publishes `odometry/dead_reckoning` and `odometry/fused` stamped with the input's
//! acquisition time, and checkpoints its state after every step so a restart resumes it.

use anyhow::Context;
use clap::Parser;
use reckon_kit::CommonArgs;
use reckon_odometry::service::{self, Start};
use std::path::PathBuf;

/// Odometry estimator: corrected dead reckoning, glitch rejection, EKF with the compass.
///
/// The calibration of the systematic errors (wheel-diameter ratio, effective wheelbase) comes
/// from `[odometry.calibration]` of the configuration file, written by
/// `reckon calibrate odometry`; dead reckoning applies it, the EKF starts from it and, unless
/// `[odometry] online_calibration = false`, refines it with the compass.
///
/// Example: reckon-odometry --config /etc/reckon/robot.toml --checkpoint /var/lib/reckon/odometry.checkpoint
#[derive(Debug, Parser)]
#[command(name = "reckon-odometry", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// The configuration file whose `[odometry]` table to read (the daemon's `{config}`);
    /// without it, the nominal calibration with online estimation.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where the state is checkpointed after every step (default: the state dir, `$STATE_DIRECTORY` or the stack's private run dir).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Start from the origin, ignoring any checkpoint.
    #[arg(long)]
    fresh: bool,
    /// Start from the origin when the daemon starts this service for the first time
    /// (RECKON_RESTART=0), and resume from the checkpoint after a restart.
    #[arg(long)]
    fresh_on_first_start: bool,
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

fn run(args: &Args) -> anyhow::Result<()> {
    let prefix = args.common.prefix()?;
    let path = args
        .checkpoint
        .clone()
        .unwrap_or_else(|| reckon_kit::paths::state_dir(&prefix).join("odometry.checkpoint"));
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let config = reckon_config::odometry::load(args.config.as_deref())?;
    let start = if args.fresh {
        Start::Fresh
    } else if args.fresh_on_first_start {
        Start::FreshOnFirstStart
    } else {
        Start::Resume
    };
    service::run(&prefix, &config, &path, start)
}

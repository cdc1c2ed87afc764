//! `reckon-logger`: records every registered topic to MCAP. Salvages crashed files at start,
//! continues after what they hold (from the publishers' history), finishes its file on SIGTERM.

use clap::Parser;
use reckon_kit::CommonArgs;
use reckon_logger::files::FileOptions;
use reckon_logger::recorder::Recorder;
use reckon_logger::service;
use std::path::PathBuf;

/// MCAP logger of every reckon topic (CDR + ros2msg, Foxglove-ready, crash-safe).
///
/// Example: reckon-logger --dir /var/log/reckon/mcap --max-file-mb 64
#[derive(Debug, Parser)]
#[command(name = "reckon-logger", version)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    /// Directory of the MCAP files (default: `mcap` in the logs dir, `$LOGS_DIRECTORY` or the stack's private run dir).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Rotate files after this many MiB.
    #[arg(long, default_value_t = 64)]
    max_file_mb: u64,
    /// Rotate files after this many seconds.
    #[arg(long, default_value_t = 600)]
    max_file_s: u64,
    /// Robot configuration to embed in each file's metadata.
    #[arg(long)]
    robot_config: Option<PathBuf>,
}

fn main() {
    reckon_kit::service::main(|args: Args| run(&args));
}

fn run(args: &Args) -> anyhow::Result<()> {
    let prefix = args.common.prefix()?;
    let dir = args
        .dir
        .clone()
        .unwrap_or_else(|| reckon_kit::paths::logs_dir(&prefix).join("mcap"));
    let (previous, next_index) = service::prepare(&dir)?;
    let metadata = service::file_metadata(&prefix, args.robot_config.as_deref())?;
    let options = FileOptions {
        dir,
        max_file_bytes: args.max_file_mb.max(1) * 1024 * 1024,
        max_file_ns: args.max_file_s.max(1) * 1_000_000_000,
        chunk_bytes: 256 * 1024,
        metadata,
    };
    service::run(&prefix, Recorder::new(options, &previous, next_index))
}

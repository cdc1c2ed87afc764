//! `reckon log info FILE…`: what a recording holds.

use anyhow::bail;
use std::path::PathBuf;

#[derive(Debug, clap::Subcommand)]
pub enum LogCommand {
    /// Topics, message counts, time range, rates, sequence gaps, finished or salvaged.
    ///
    /// Example: reckon log info /tmp/reckon-reckon_/mcap/*.mcap --json
    Info {
        /// MCAP files (finished, salvaged or still `.active`).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// One JSON object per file.
        #[arg(long)]
        json: bool,
    },
}

pub fn log(command: &LogCommand) -> anyhow::Result<()> {
    let LogCommand::Info { files, json } = command;
    let mut failures = 0;
    for path in files {
        match reckon_logger::files::info(path) {
            Ok(info) => {
                if *json {
                    println!("{}", serde_json::to_string(&info)?);
                    continue;
                }
                let state = match (info.finished, info.salvaged) {
                    (true, true) => "finished (salvaged from a crashed file)",
                    (true, false) => "finished",
                    (false, _) => {
                        "NOT finished (crashed or still being written; readable up to its last whole chunk)"
                    }
                };
                println!("{}: {} messages, {state}", info.path, info.messages);
                println!(
                    "  {:<34} {:>8} {:>10} {:>10} {:>9} {:>6}",
                    "TOPIC", "COUNT", "FIRST_S", "LAST_S", "RATE_HZ", "GAPS"
                );
                for (topic, t) in &info.topics {
                    println!(
                        "  {topic:<34} {:>8} {:>10.3} {:>10.3} {:>9.2} {:>6}",
                        t.count, t.first_s, t.last_s, t.rate_hz, t.gap_samples
                    );
                }
            }
            Err(error) => {
                eprintln!("reckon: {}: {error:#}", path.display());
                failures += 1;
            }
        }
    }
    if failures > 0 {
        bail!("{failures} of {} files could not be read", files.len());
    }
    Ok(())
}

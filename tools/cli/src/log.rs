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
    /// Check that nothing is missing across the union of some recordings: every publisher
    /// stream's sequence numbers without a hole over all the files (rotation and logger
    /// restarts split a stream over files). Exits 1 if samples are missing that the logger did
    /// not record as lost.
    ///
    /// Example: reckon log check /tmp/reckon-reckon_/mcap/*.mcap*
    Check {
        /// MCAP files (finished, salvaged or still `.active`), in any order.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// The result as one JSON object.
        #[arg(long)]
        json: bool,
    },
}

pub fn log(command: &LogCommand) -> anyhow::Result<()> {
    let (files, json) = match command {
        LogCommand::Info { files, json } => (files, json),
        LogCommand::Check { files, json } => return check(files, *json),
    };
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

fn check(files: &[PathBuf], json: bool) -> anyhow::Result<()> {
    let check = reckon_logger::files::check_union(files)?;
    if json {
        println!("{}", serde_json::to_string(&check)?);
    } else {
        println!(
            "{} samples in {} files ({} duplicates, {} publisher restarts)",
            check.samples, check.files, check.duplicates, check.publisher_restarts
        );
        for gap in &check.gaps {
            println!(
                "  {:<24} stream {:<8} sequence {} to {} missing{}",
                gap.topic,
                gap.stream,
                gap.first_missing,
                gap.last_missing,
                if gap.recorded {
                    " (recorded by the logger as lost)"
                } else {
                    ""
                }
            );
        }
        if check.gaps.is_empty() {
            println!("no sequence gap");
        }
    }
    let unexplained = check.unexplained_missing();
    if unexplained > 0 {
        bail!("{unexplained} samples missing without a record of their loss");
    }
    Ok(())
}

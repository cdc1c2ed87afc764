//! Salvage of a `.mcap.active` file left by a crash.

use super::ACTIVE_SUFFIX;
use super::read::{read_messages, read_metadata};
use super::writer::new_file;
use anyhow::{Context, bail};
use mcap::{Compression, WriteOptions, Writer};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// What a salvage did.
#[derive(Debug, Clone)]
pub struct Salvaged {
    /// The new, finished file.
    pub path: PathBuf,
    /// Messages recovered.
    pub messages: u64,
}

/// Rewrites the readable prefix of a crashed `.mcap.active` into a finished `.mcap`, checks the
/// result with a second read, and only then removes the original.
pub fn salvage(active: &Path) -> anyhow::Result<Salvaged> {
    let bytes = std::fs::read(active).with_context(|| format!("reading {}", active.display()))?;
    let name = active
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("salvaged.mcap.active");
    let stem = name.strip_suffix(ACTIVE_SUFFIX).unwrap_or(name);
    let target = active.with_file_name(format!("{stem}.mcap"));
    let temporary = active.with_file_name(format!("{stem}.salvage.tmp"));
    let metadata = read_metadata(&bytes);
    let _ = std::fs::remove_file(&temporary);
    let file = new_file(&temporary).with_context(|| format!("creating {}", temporary.display()))?;
    let options = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_threads(0)
        .library("reckon-logger salvage".to_string());
    let mut writer = Writer::with_options(BufWriter::new(file), options)?;
    let mut messages = 0u64;
    // Up to the torn end of the crashed file.
    let mut failure = None;
    read_messages(&bytes, |message| {
        if failure.is_none() {
            match writer.write(message) {
                Ok(()) => messages += 1,
                Err(error) => failure = Some(error),
            }
        }
    });
    if let Some(error) = failure {
        return Err(error.into());
    }
    for record in &metadata {
        writer.write_metadata(record)?;
    }
    let mut note = BTreeMap::new();
    note.insert("salvaged_from".to_string(), name.to_string());
    note.insert("messages".to_string(), messages.to_string());
    note.insert("bytes_of_original".to_string(), bytes.len().to_string());
    writer.write_metadata(&mcap::records::Metadata {
        name: "reckon_salvage".into(),
        metadata: note,
    })?;
    writer.finish()?;
    drop(writer);
    // Verify with a second, indexed read before the original goes.
    let check = std::fs::read(&temporary)?;
    let summary = mcap::read::Summary::read(&check)?.context("the salvaged file has no summary")?;
    let counted = summary.stats.map(|s| s.message_count).unwrap_or(0);
    if counted != messages {
        bail!(
            "salvage of {} wrote {messages} messages but reads back {counted}; original kept",
            active.display()
        );
    }
    File::open(&temporary)?.sync_all()?;
    std::fs::rename(&temporary, &target)?;
    std::fs::remove_file(active)?;
    Ok(Salvaged {
        path: target,
        messages,
    })
}

//! Where the daemon's and its services' lines go: stderr and the log file.

use std::io::Write;
use std::sync::{Arc, Mutex};

/// The daemon's log: every line to stderr and, when it could be opened, to the file.
#[derive(Clone)]
pub struct LogSink(Arc<Mutex<Option<std::fs::File>>>);

impl LogSink {
    /// Appends to `path` (created with its directory) and echoes to stderr.
    pub fn open(path: &std::path::Path) -> Self {
        let file = path
            .parent()
            .map(std::fs::create_dir_all)
            .transpose()
            .ok()
            .and_then(|_| reckon_kit::paths::open_append(path).ok());
        if file.is_none() {
            tracing::error!(
                "cannot write the log file {}; logging to stderr only",
                path.display()
            );
        }
        Self(Arc::new(Mutex::new(file)))
    }

    /// Writes one line `name | text`.
    pub fn line(&self, name: &str, text: &str) {
        let line = format!("{name:>18} | {text}\n");
        let _ = std::io::stderr().write_all(line.as_bytes());
        if let Ok(mut file) = self.0.lock()
            && let Some(file) = file.as_mut()
        {
            let _ = file.write_all(line.as_bytes());
        }
    }
}

//! The calibration override: `reckon calibrate` writes `[compass.calibration]` and
//! `[odometry.calibration]` into `<state_dir>/calibration.toml` (the service user can write
//! the state directory, never `/etc/reckon`), and the daemon merges it over its configuration
//! file. The override may hold those two tables and nothing else: a key anywhere else is
//! refused, so whoever can write the state directory cannot change the commands the daemon
//! runs.
//!
//! With an override, services given `--config {config}` read the merged file
//! `<run_dir>/config.toml`; the daemon merges again before each spawn when the override
//! changed, so `reckon calibrate … ` followed by a restart of the service applies it.

use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// The override's file name in the state directory.
pub const OVERRIDE_FILE: &str = "calibration.toml";
/// The tables an override may set: `[<table>.calibration]`.
pub const OVERRIDE_TABLES: &[&str] = &["compass", "odometry"];
/// Largest override read [bytes].
const OVERRIDE_MAX_BYTES: u64 = 64 * 1024;

/// Checks an override's text: only `[compass.calibration]` and `[odometry.calibration]`.
pub fn parse_override(path: &Path, text: &str) -> Result<toml::Table, String> {
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        format!("{}: not valid TOML: {}", path.display(), e.message())
    })?;
    for (key, value) in &table {
        let inner = match (OVERRIDE_TABLES.contains(&key.as_str()), value.as_table()) {
            (true, Some(inner)) => inner,
            _ => {
                return Err(format!(
                    "{}: {key:?} is not allowed in a calibration override (only [compass.calibration] and [odometry.calibration])",
                    path.display()
                ));
            }
        };
        for (inner_key, inner_value) in inner {
            if inner_key != "calibration" || !inner_value.is_table() {
                return Err(format!(
                    "{}: \"{key}.{inner_key}\" is not allowed in a calibration override (only [{key}.calibration])",
                    path.display()
                ));
            }
        }
    }
    Ok(table)
}

/// `base` (a daemon configuration's text) with the override's calibration tables in place of
/// its own. Pure.
pub fn merge(base: &str, overrides: &toml::Table) -> Result<String, String> {
    let mut document: toml::Table = base
        .parse()
        .map_err(|e: toml::de::Error| format!("not valid TOML: {}", e.message()))?;
    for (key, value) in overrides {
        let Some(calibration) = value.get("calibration") else {
            continue;
        };
        let entry = document
            .entry(key.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let Some(table) = entry.as_table_mut() else {
            return Err(format!("[{key}] of the configuration is not a table"));
        };
        table.insert("calibration".into(), calibration.clone());
    }
    toml::to_string(&document).map_err(|e| format!("writing the merged configuration: {e}"))
}

/// Reads the override at `path`: `Ok(None)` when there is none.
pub fn read_override(path: &Path) -> Result<Option<toml::Table>, String> {
    use std::io::Read;
    let file = match reckon_kit::paths::no_follow().read(true).open(path) {
        Ok(file) => file,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(error) => return Err(format!("{}: {error}", path.display())),
    };
    let mut text = String::new();
    file.take(OVERRIDE_MAX_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    if text.len() as u64 > OVERRIDE_MAX_BYTES {
        return Err(format!(
            "{}: larger than {OVERRIDE_MAX_BYTES} bytes",
            path.display()
        ));
    }
    parse_override(path, &text).map(Some)
}

/// The configuration file the services read, kept merged with the override.
#[derive(Debug)]
pub struct ConfigSource {
    /// The daemon's own file (or the embedded config's copy), never written.
    base_path: PathBuf,
    base_text: String,
    override_path: PathBuf,
    merged_path: PathBuf,
    /// The file `{config}` names now: the base, or the merged copy.
    current: PathBuf,
    /// The override's modification time when it was last merged (None: no override).
    merged_stamp: Option<SystemTime>,
}

impl ConfigSource {
    /// The source for a daemon whose configuration is `base_path` (text `base_text`), whose
    /// state dir is `state_dir` and run dir `run_dir`. Merges the override if there is one;
    /// a refused override is an error (the daemon does not start on a configuration it was
    /// not given).
    pub fn new(
        base_path: PathBuf,
        base_text: String,
        state_dir: &Path,
        run_dir: &Path,
    ) -> Result<Self, String> {
        let mut source = Self {
            current: base_path.clone(),
            base_path,
            base_text,
            override_path: state_dir.join(OVERRIDE_FILE),
            merged_path: run_dir.join("config.toml"),
            merged_stamp: None,
        };
        source.merge_now()?;
        Ok(source)
    }

    /// What `{config}` is now.
    pub fn path(&self) -> &Path {
        &self.current
    }

    /// The override's path.
    pub fn override_path(&self) -> &Path {
        &self.override_path
    }

    /// Whether an override is merged (services read the merged copy).
    pub fn is_merged(&self) -> bool {
        self.merged_stamp.is_some()
    }

    /// Merges again when the override changed since the last merge. Returns a line for the
    /// log when something happened; on a refused override the last good file stays.
    pub fn refresh(&mut self) -> Option<String> {
        let stamp = std::fs::symlink_metadata(&self.override_path)
            .and_then(|m| m.modified())
            .ok();
        if stamp == self.merged_stamp {
            return None;
        }
        Some(match self.merge_now() {
            Ok(()) if self.merged_stamp.is_some() => format!(
                "merged the calibration override {} (services read {})",
                self.override_path.display(),
                self.merged_path.display()
            ),
            Ok(()) => format!(
                "the calibration override {} is gone: services read {}",
                self.override_path.display(),
                self.base_path.display()
            ),
            Err(error) => {
                // Do not try the same file again.
                self.merged_stamp = stamp;
                format!("calibration override refused, keeping the last configuration: {error}")
            }
        })
    }

    fn merge_now(&mut self) -> Result<(), String> {
        let stamp = std::fs::symlink_metadata(&self.override_path)
            .and_then(|m| m.modified())
            .ok();
        let Some(overrides) = read_override(&self.override_path)? else {
            self.current = self.base_path.clone();
            self.merged_stamp = None;
            return Ok(());
        };
        let merged = merge(&self.base_text, &overrides)
            .map_err(|e| format!("{}: {e}", self.base_path.display()))?;
        // The merged file must still be a valid configuration (values in range).
        let loaded =
            reckon_kit::config::parse::<crate::config::DaemonConfig>(&self.merged_path, &merged)
                .map(|value| reckon_kit::config::Loaded {
                    value,
                    path: self.merged_path.clone(),
                    text: merged.clone(),
                })
                .map_err(|e| {
                    format!(
                        "{} merged over {}: {e}",
                        self.override_path.display(),
                        self.base_path.display()
                    )
                })?;
        crate::config::validate(loaded).map_err(|e| {
            format!(
                "{} merged over {}: {e}",
                self.override_path.display(),
                self.base_path.display()
            )
        })?;
        reckon_kit::paths::write_atomic(&self.merged_path, merged.as_bytes())
            .map_err(|e| format!("{e:#}"))?;
        self.current = self.merged_path.clone();
        self.merged_stamp = stamp.or(Some(SystemTime::UNIX_EPOCH));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = "[services.a]\ncommand = \"a\"\n\n[odometry]\nonline_calibration = true\n\n[odometry.calibration]\ndiameter_ratio = 1.0\n";

    #[test]
    fn an_override_replaces_only_the_calibration_tables() {
        let path = Path::new("calibration.toml");
        let overrides = parse_override(
            path,
            "[odometry.calibration]\ndiameter_ratio = 0.99\nwheelbase_scale = 1.02\n\n[compass.calibration]\nhard_iron_gauss = [0.1, 0.0, 0.0]\n",
        )
        .unwrap();
        let merged: toml::Table = merge(BASE, &overrides).unwrap().parse().unwrap();
        assert_eq!(
            merged["odometry"]["calibration"]["diameter_ratio"].as_float(),
            Some(0.99)
        );
        assert_eq!(
            merged["odometry"]["online_calibration"].as_bool(),
            Some(true)
        );
        assert_eq!(merged["services"]["a"]["command"].as_str(), Some("a"));
        assert!(merged["compass"]["calibration"]["hard_iron_gauss"].is_array());
    }

    #[test]
    fn an_override_cannot_touch_anything_else() {
        let path = Path::new("calibration.toml");
        for (text, named) in [
            ("[services.a]\ncommand = \"/bin/sh\"\n", "\"services\""),
            ("log_dir = \"/etc\"\n", "\"log_dir\""),
            (
                "[odometry]\nonline_calibration = false\n",
                "odometry.online_calibration",
            ),
            ("[compass.device]\nrate_hz = 75\n", "compass.device"),
            ("[odometry]\ncalibration = 3\n", "odometry.calibration"),
        ] {
            let error = parse_override(path, text).unwrap_err();
            assert!(error.contains(named), "{text}: {error}");
        }
        assert!(
            parse_override(path, "not toml [")
                .unwrap_err()
                .contains("not valid TOML")
        );
    }
}

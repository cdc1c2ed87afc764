//! TOML configuration whose errors name the file, the line and the key.

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// A configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or a key or value is wrong.
    #[error("{path}:{line}:{column}: {key_text}{message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line of the problem.
        line: usize,
        /// 1-based column of the problem.
        column: usize,
        /// Dotted key at the problem, e.g. `services.odometry.restart`; empty if unknown.
        key: String,
        /// `key `…`: ` or empty, for the message.
        key_text: String,
        /// What is wrong.
        message: String,
    },
    /// A value is well-formed but not acceptable (checked after parsing).
    #[error("{path}:{line}: key `{key}`: {message}")]
    Rejected {
        /// The file.
        path: PathBuf,
        /// 1-based line of the key, 0 when it is not in the file.
        line: usize,
        /// Dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
}

/// A parsed configuration together with its text, to point at keys in later checks.
#[derive(Debug, Clone)]
pub struct Loaded<T> {
    /// The configuration.
    pub value: T,
    /// The file it came from.
    pub path: PathBuf,
    /// Its text.
    pub text: String,
}

impl<T> Loaded<T> {
    /// An error about `dotted_key` (e.g. `services.odometry.depends_on`) at its line.
    pub fn reject(&self, dotted_key: &str, message: impl Into<String>) -> ConfigError {
        ConfigError::Rejected {
            path: self.path.clone(),
            line: line_of_key(&self.text, dotted_key),
            key: dotted_key.to_string(),
            message: message.into(),
        }
    }
}

/// Reads and parses `path`. Unknown keys are errors when `T` has `deny_unknown_fields`.
pub fn load<T: DeserializeOwned>(path: &Path) -> Result<Loaded<T>, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let value = parse(path, &text)?;
    Ok(Loaded {
        value,
        path: path.to_path_buf(),
        text,
    })
}

/// Reads and parses `path`, or, without one, the defaults (named `<defaults>` in errors).
pub fn load_or_default<T: DeserializeOwned + Default>(
    path: Option<&Path>,
) -> Result<Loaded<T>, ConfigError> {
    match path {
        Some(path) => load(path),
        None => Ok(Loaded {
            value: T::default(),
            path: PathBuf::from("<defaults>"),
            text: String::new(),
        }),
    }
}

/// Parses `text` as if read from `path`, keeping the text to point at keys in later checks.
pub fn parse_loaded<T: DeserializeOwned>(
    path: &Path,
    text: &str,
) -> Result<Loaded<T>, ConfigError> {
    Ok(Loaded {
        value: parse(path, text)?,
        path: path.to_path_buf(),
        text: text.to_string(),
    })
}

/// Parses `text` as if read from `path`.
pub fn parse<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|error| {
        let offset = error
            .span()
            .map(|span| span.start)
            .unwrap_or(0)
            .min(text.len());
        let (line, column) = line_column(text, offset);
        let key = key_at(text, offset);
        let key_text = if key.is_empty() {
            String::new()
        } else {
            format!("key `{key}`: ")
        };
        ConfigError::Invalid {
            path: path.to_path_buf(),
            line,
            column,
            key,
            key_text,
            message: error.message().trim().to_string(),
        }
    })
}

fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..floor_char_boundary(text, offset)];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rsplit('\n')
        .next()
        .map(|s| s.chars().count())
        .unwrap_or(0)
        + 1;
    (line, column)
}

fn floor_char_boundary(text: &str, mut offset: usize) -> usize {
    while offset > 0 && !text.is_char_boundary(offset) {
        offset -= 1;
    }
    offset
}

/// The dotted key at `offset`: the innermost `[table]` above it plus the key on its line.
fn key_at(text: &str, offset: usize) -> String {
    let offset = floor_char_boundary(text, offset);
    let line_start = text[..offset].rfind('\n').map(|i| i + 1).unwrap_or(0);
    let line_end = text[offset..]
        .find('\n')
        .map(|i| offset + i)
        .unwrap_or(text.len());
    let line = text[line_start..line_end].trim();
    let mut table = String::new();
    for previous in text[..line_start].lines() {
        let previous = previous.trim();
        if previous.starts_with('[') {
            table = previous
                .trim_matches(|c| c == '[' || c == ']')
                .trim()
                .to_string();
        }
    }
    if line.starts_with('[') {
        return line
            .trim_matches(|c| c == '[' || c == ']')
            .trim()
            .to_string();
    }
    let key = line
        .split('=')
        .next()
        .unwrap_or("")
        .trim()
        .trim_matches('"');
    match (table.is_empty(), key.is_empty()) {
        (_, true) => table,
        (true, false) => key.to_string(),
        (false, false) => format!("{table}.{key}"),
    }
}

/// 1-based line of `dotted_key` in `text` (its `[table]` header, then the key under it);
/// 0 when it cannot be found.
pub fn line_of_key(text: &str, dotted_key: &str) -> usize {
    let (table, key) = match dotted_key.rsplit_once('.') {
        Some((table, key)) => (table, key),
        None => ("", dotted_key),
    };
    let mut current_table = String::new();
    let mut table_line = 0;
    for (index, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.starts_with('[') {
            current_table = line
                .trim_matches(|c| c == '[' || c == ']')
                .trim()
                .to_string();
            if current_table == dotted_key {
                return index + 1;
            }
            if current_table == table {
                table_line = index + 1;
            }
            continue;
        }
        if current_table == table {
            let this_key = line
                .split('=')
                .next()
                .unwrap_or("")
                .trim()
                .trim_matches('"');
            if this_key == key {
                return index + 1;
            }
        }
    }
    table_line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Example {
        name: String,
        limits: Limits,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Limits {
        speed_mm_s: u16,
    }

    #[test]
    fn names_file_line_and_key_of_an_unknown_key() {
        let text = "name = \"a\"\n\n[limits]\nspeed_mm_s = 200\nsped = 3\n";
        let error = parse::<Example>(Path::new("robot.toml"), text)
            .unwrap_err()
            .to_string();
        assert!(error.starts_with("robot.toml:5:"), "{error}");
        assert!(error.contains("limits.sped"), "{error}");
        assert!(error.contains("unknown field"), "{error}");
    }

    #[test]
    fn names_the_key_of_a_bad_value() {
        let text = "name = \"a\"\n[limits]\nspeed_mm_s = -4\n";
        let error = parse::<Example>(Path::new("c.toml"), text)
            .unwrap_err()
            .to_string();
        assert!(error.starts_with("c.toml:3:"), "{error}");
        assert!(error.contains("limits.speed_mm_s"), "{error}");
    }

    #[test]
    fn reports_broken_toml_with_its_line() {
        let text = "name = \"a\"\n[limits\n";
        let error = parse::<Example>(Path::new("c.toml"), text)
            .unwrap_err()
            .to_string();
        assert!(error.starts_with("c.toml:2:"), "{error}");
    }

    #[test]
    fn finds_the_line_of_a_dotted_key() {
        let text = "a = 1\n[services.odometry]\nrestart = \"always\"\ndepends_on = [\"x\"]\n";
        assert_eq!(line_of_key(text, "services.odometry.depends_on"), 4);
        assert_eq!(line_of_key(text, "services.odometry"), 2);
        assert_eq!(line_of_key(text, "a"), 1);
        assert_eq!(line_of_key(text, "nope.nope"), 0);
    }
}

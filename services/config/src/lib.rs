//! # reckon-config: the services' tables of the configuration file
//!
//! One file configures a robot: the daemon's `[services.*]` and, beside them, a table per
//! service that the service reads through `--config {config}`. Each table is typed and checked
//! here — numbers finite and in range, limits positive, cross-field rules — with errors that
//! name the file, the line and the key, so `reckond --check` (and `reckond` at start, and
//! `reckon doctor`) refuse a bad table before anything starts, and every service reads the same
//! file. (`[compass]` is the compass driver's, `reckon_compass_driver::config`.)
//!
//! - [`pid`]: the heading controller's gains and limits;
//! - [`serial`]: the serial driver's port, mode and timings;
//! - [`bridge`]: the Zenoh bridge's routes and rates;
//! - [`foxglove`]: the Foxglove live view's address, rates and command policy;
//! - [`odometry`]: the estimator's calibration (UMBmark) and online estimation.

pub mod bridge;
pub mod foxglove;
pub mod odometry;
pub mod pid;
pub mod serial;

use reckon_kit::config::ConfigError;
use std::path::Path;

/// Checks every table of this crate in the file `path` whose text is `text`.
pub fn check_tables(path: &Path, text: &str) -> Result<(), ConfigError> {
    pid::parse(path, text)?;
    serial::parse(path, text)?;
    bridge::parse(path, text)?;
    foxglove::parse(path, text)?;
    odometry::parse(path, text)?;
    Ok(())
}

/// `value` is finite and within `[low, high]`.
pub(crate) fn in_range(value: f64, low: f64, high: f64) -> bool {
    value.is_finite() && (low..=high).contains(&value)
}

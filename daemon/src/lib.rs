//! # reckond: the supervisor
//!
//! - [`config`]: the TOML configuration, validated before anything starts;
//! - [`overlay`]: the calibration override in the state directory, merged over the file;
//! - [`policy`]: restart decisions (backoff, jitter, intensity), pure;
//! - [`supervisor`]: spawning, watching (SIGCHLD, heartbeats), restarting, stopping;
//! - [`control`]: the request-response control API and its client (used by `reckon`).

pub mod config;
pub mod control;
pub mod overlay;
pub mod policy;
pub mod supervisor;

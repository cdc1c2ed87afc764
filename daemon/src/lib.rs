//! # reckond: the supervisor
//!
//! - [`config`]: the TOML configuration, validated before anything starts;
//! - [`policy`]: restart decisions (backoff, jitter, intensity), pure;
//! - [`supervisor`]: spawning, watching (SIGCHLD, heartbeats), restarting, stopping;
//! - [`control`]: the request-response control API and its client (used by `reckon`).

pub mod config;
pub mod control;
pub mod policy;
pub mod supervisor;

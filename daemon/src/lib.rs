//! # reckond: the supervisor
//!
//! - [`config`]: the TOML configuration, validated before anything starts;
//! - [`overlay`]: the calibration override in the state directory, merged over the file;
//! - [`policy`]: restart decisions (backoff, jitter, intensity), pure;
//! - [`lifecycle`]: every service's phase and what to do about it (restart, kill, escalate,
//!   shut down), pure;
//! - [`supervisor`]: the loop around it: waits, feeds the core, performs its actions;
//! - [`process`]: how a service is spawned, and the SIGCHLD source;
//! - [`cleaner`]: iceoryx2's dead-node cleanup, off the loop;
//! - [`logsink`]: the daemon's log;
//! - [`scheduling`]: each service's policy, priority, nice value and CPUs;
//! - [`control`]: the request-response control API and its client (used by `reckon`).

pub mod cleaner;
pub mod config;
pub mod control;
pub mod lifecycle;
pub mod logsink;
pub mod overlay;
pub mod policy;
pub mod process;
pub mod scheduling;
pub mod supervisor;

//! The stack under the daemon:
//!
//! - [`up`]: `reckon up` (one robot, or `--robots N` with their bridges and a ground station);
//! - [`control`]: `start`/`stop`/`restart` through the daemon's control service, and `down`;
//! - [`status`]: `reckon status` and the status table other commands share;
//! - [`fault`]: `reckon fault` (signals through the daemon, the simulator's faults).

pub mod control;
pub mod fault;
pub mod status;
pub mod up;

pub use control::{DownArgs, ServiceArgs, call, down, restart, start, stop};
pub use fault::{FaultCommand, fault};
pub use status::{StatusArgs, print_status_table, sched_text, status, status_json};
pub use up::{UpArgs, up};

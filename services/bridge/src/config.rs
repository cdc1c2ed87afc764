//! The `[bridge]` table: typed and checked in `reckon-config` (the daemon checks it before
//! anything starts), re-exported here for the bridge and its tools.

pub use reckon_config::bridge::*;

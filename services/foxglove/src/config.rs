//! The `[foxglove]` table: typed and checked in `reckon-config` (the daemon checks it before
//! anything starts), re-exported here.

pub use reckon_config::foxglove::*;

//! # reckon-kit: what every reckon process does alike
//!
//! - [`node`]: iceoryx2 node creation under the configurable prefix (`--prefix`,
//!   `RECKON_PREFIX`, default `reckon_`), so tests and robots on one machine never collide;
//! - [`topic`]: a typed publisher that stamps the header and notifies, and a typed
//!   subscriber with its listener, both opened with the registry's QoS;
//! - [`heartbeat`]: the 10 Hz sign of life the daemon watches;
//! - [`config`]: TOML loading whose errors name the file, the line and the key;
//! - [`clock`]: `CLOCK_MONOTONIC` nanoseconds, the only clock that stamps samples;
//! - [`logging`]: `tracing` to stderr, filtered by `RUST_LOG`;
//! - [`paths`]: the stack's private runtime, state and logs directories, checked before use;
//! - [`signals`]: SIGTERM/SIGINT as a clean stop, for loops without a WaitSet (and the [`wait::Waiter`]);
//! - [`standby`]: a warm standby's wait to be promoted;
//! - [`wait`]: a service's listeners, deadlines and timers in one `ppoll`, allocating nothing.
//!
//! Services wait on a [`wait::Waiter`], never by polling; tools and the daemon may use
//! iceoryx2's `WaitSet` (see [`node::waitset`]).

pub mod alloc_count;
pub mod build_info;
pub mod cli;
pub mod clock;
pub mod config;
pub mod event_loop;
pub mod heartbeat;
pub mod logging;
pub mod mapped;
pub mod node;
pub mod open_error;
pub mod paths;
pub mod procfs;
pub mod rate;
pub mod realtime;
pub mod service;
pub mod signals;
pub mod standby;
pub mod topic;
pub mod wait;

pub use clock::monotonic_ns;
pub use heartbeat::HeartbeatPublisher;
pub use node::{CommonArgs, IpcNode, Prefix, validate_robot_id};
pub use topic::{TopicPublisher, TopicSubscriber};
pub use wait::{Wait, Waiter, Woken};

/// The iceoryx2 service flavour every reckon process uses: inter-process, single-threaded ports.
pub type Ipc = iceoryx2::prelude::ipc::Service;

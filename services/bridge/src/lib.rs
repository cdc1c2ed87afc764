//! The Zenoh bridge between one robot's shared memory and the network, and what the ground
//! station's tools share with it.
//!
//! - [`keys`]: `reckon/<robot>/<topic>` for samples, `reckon/<robot>/@alive` (a liveliness
//!   token while the bridge runs) and `reckon/<robot>/@info` (the bridge's JSON info).
//! - [`wire`]: a Zenoh payload is the sample's bytes as they are in shared memory (its CDR
//!   body, as in the logs); the attachment carries the layout fingerprint, checked on receipt.
//! - [`rate`]: per-topic rate limits and the rule for which topics are downsampled.
//! - [`config`]: the `[bridge]` table of the daemon's configuration.
//! - [`fleet`]: the fleet's identities (a CA, a certificate per robot and station) and the
//!   access rules made from them.
//! - [`inbound`]: the gate of commands from the network (sender, role, bytes, values, a rate
//!   limit per sender), counting each refusal per sender and reason.
//! - [`info`]: the bridge's `@info` reply, typed, built by the bridge and parsed by the tools.
//! - [`command`]: a remote setpoint made safe on the robot (its deadline on the robot's clock,
//!   bounded).
//! - [`session`]: the Zenoh session options every reckon process takes alike.
//! - [`outbound`]: the forwarders of the robot's topics to Zenoh and the `@info` reply;
//!   `inbound::relay`: the thread that publishes admitted commands (both I/O).
//! - [`swarm`]: the ground station's table of robots (pose, battery, services, lost/recovered).
//!
//! All but [`session`], [`outbound`], `inbound::relay` and [`fleet`]'s `init` and `issue` are
//! pure.

pub mod command;
pub mod config;
pub mod fleet;
pub mod inbound;
pub mod info;
pub mod keys;
#[cfg(feature = "session")]
pub mod outbound;
pub mod rate;
#[cfg(feature = "session")]
pub mod session;
pub mod swarm;
pub mod wire;

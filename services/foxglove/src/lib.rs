//! # reckon-foxglove: the live view
//!
//! Every registry topic over the Foxglove WebSocket protocol with the same schemas and
//! encodings as the MCAP files (ros2msg + CDR), the logger's Foxglove views (poses in `odom`,
//! `/tf`, daemon events as log lines), the estimates' errors against the simulator's truth,
//! and a 3D scene of the robot. Clients may publish setpoints only when the configuration
//! allows it, and then every value is checked.
//!
//! - [`config`]: the `[foxglove]` table;
//! - [`views`]: samples in, messages out (pure);
//! - [`scene`]: the robot, the compass arrow and the trajectories as `foxglove.SceneUpdate`;
//! - [`command`]: clients' setpoints, checked and rate-limited per client;
//! - [`gate`]: each topic's rate limit.

pub mod command;
pub mod config;
pub mod gate;
pub mod scene;
pub mod views;

//! # reckon-heading-controller
//!
//! [`pid`]: the heading PID (pure: `step(setpoint, measurement, dt) -> yaw rate`) and the
//! conversion of (speed, yaw rate) to wheel speeds; [`mission`]: what the controller does with
//! a setpoint (hold, turn in place, stop) and when it stops by itself; [`square`]: the
//! UMBmark square as setpoints, for `reckon calibrate odometry` and the benchmarks; [`service`]:
//! the loop that wires them to iceoryx2 (`main.rs` starts it).

pub mod mission;
pub mod pid;
pub mod service;
pub mod square;
